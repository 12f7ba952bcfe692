//! The configuration file: serde structs whose defaults are documented in
//! `services/boresight/boresight.toml` (a test keeps that file and these defaults in step).

use std::path::Path;

use anyhow::Context;
pub use boresight_bridge::PointConfig;
pub use boresight_calibrator::{HostConfig, InputShape, ServeConfig};
use boresight_engine::calibrate::CalibrationConfig;
use boresight_engine::online::OnlineConfig;
use boresight_engine::rotation::from_euler_321;
use boresight_engine::wahba::Prior;
use boresight_transport::names::Names;
use boresight_transport::zconfig::ZenohSettings;

/// Everything `boresight` reads from its TOML file.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    /// Engine settings, shared by `calibrate` and `serve`.
    pub calibration: CalibrationConfig,
    /// The prior an unobservable axis is held at.
    pub prior: PriorConfig,
    /// Online-only settings of `serve`.
    pub online: OnlineConfig,
    /// The calibrator daemon.
    pub serve: ServeConfig,
    /// How to join the zenoh network.
    pub zenoh: ZenohSettings,
    /// Gimbal pointing by `boresight mavlink` (`point` requests).
    pub point: PointConfig,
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

impl PriorConfig {
    /// As the engine's prior.
    pub fn to_prior(&self) -> Prior {
        let [y, p, r] = self.mount_deg.map(f64::to_radians);
        Prior {
            pod_from_body: nalgebra::UnitQuaternion::from_rotation_matrix(&from_euler_321(y, p, r)),
            sigma_rad: self.sigma_deg.to_radians(),
        }
    }
}

impl Config {
    /// Reads a TOML file; unknown keys are errors so a typo cannot silently do nothing.
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read config {}", path.display()))?;
        let mut config: Self =
            toml::from_str(&text).with_context(|| format!("invalid config {}", path.display()))?;
        config.fill_access_root();
        Ok(config)
    }

    /// The access-control table protects the keys of this file's namespace unless it
    /// names a root of its own.
    fn fill_access_root(&mut self) {
        if let Some(access) = &mut self.zenoh.access {
            access.root.get_or_insert_with(|| self.serve.root.clone());
        }
    }

    /// The file if given, else the defaults.
    pub fn load_or_default(path: Option<&Path>) -> anyhow::Result<Self> {
        path.map_or_else(|| Ok(Self::default()), Self::load)
    }

    /// The online settings with the shared `[calibration]` table filled in.
    pub fn online(&self) -> OnlineConfig {
        OnlineConfig {
            calibration: self.calibration,
            ..self.online
        }
    }

    /// The namespace of keys and services.
    pub fn names(&self) -> Names {
        self.serve.names()
    }

    /// What a calibrator host needs.
    pub fn host(&self) -> HostConfig {
        HostConfig {
            serve: self.serve.clone(),
            online: self.online(),
            prior: self.prior.to_prior(),
            zenoh: self.zenoh.clone(),
        }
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
    fn access_control_protects_the_files_root() {
        let text = "[serve]\nroot = \"bs/x\"\n[zenoh.access]\nvehicles = [\"uav-1\"]\n";
        let mut config: Config = toml::from_str(text).unwrap();
        config.fill_access_root();
        let acl = config.zenoh.access.as_ref().unwrap().to_acl().unwrap();
        assert!(acl.to_string().contains("bs/x/uav-1/**"), "{acl}");
        // An explicit root is kept.
        let text =
            "[serve]\nroot = \"bs/x\"\n[zenoh.access]\nroot = \"bs/y\"\nvehicles = [\"uav-1\"]\n";
        let mut config: Config = toml::from_str(text).unwrap();
        config.fill_access_root();
        assert_eq!(config.zenoh.access.unwrap().root.as_deref(), Some("bs/y"));
    }

    #[test]
    fn unknown_keys_are_rejected() {
        assert!(toml::from_str::<Config>("[calibration]\nmin_observatons = 3\n").is_err());
        assert!(toml::from_str::<Config>("[serve]\nsolve_hz = 2\nbogus = 1\n").is_err());
    }
}
