//! The configuration file: serde structs whose defaults are documented in
//! `services/boresight/boresight.toml` (a test keeps that file and these defaults in step).

use std::path::Path;

use anyhow::Context;
use boresight_engine::calibrate::CalibrationConfig;

/// Everything `boresight` reads from its TOML file.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    /// Engine settings.
    pub calibration: CalibrationConfig,
    /// The prior an unobservable axis is held at.
    pub prior: PriorConfig,
}

/// The prior, in degrees (the edge of the system).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PriorConfig {
    /// Prior installation error [yaw, pitch, roll], degrees (default zero: the pod
    /// mounted as designed).
    pub mount_deg: [f64; 3],
    /// 1σ of the prior about any axis, degrees (default 5): what a held axis reports.
    pub sigma_deg: f64,
}

impl Default for PriorConfig {
    fn default() -> Self {
        Self {
            mount_deg: [0.0; 3],
            sigma_deg: 5.0,
        }
    }
}

impl Config {
    /// Reads a TOML file; unknown keys are errors so a typo cannot silently do nothing.
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read config {}", path.display()))?;
        toml::from_str(&text).with_context(|| format!("invalid config {}", path.display()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_default_file_equals_the_defaults() {
        let text = include_str!("../boresight.toml");
        let parsed: Config = toml::from_str(text).expect("shipped config parses");
        assert_eq!(parsed, Config::default());
    }

    #[test]
    fn unknown_keys_are_rejected() {
        assert!(toml::from_str::<Config>("[calibration]\nmin_observatons = 3\n").is_err());
    }
}
