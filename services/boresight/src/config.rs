//! The configuration file: serde structs whose defaults are documented in
//! `services/boresight/boresight.toml` (a test keeps that file and these defaults in step).

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::Context;
pub use boresight_bridge::PointConfig;
pub use boresight_calibrator::{HostConfig, InputShape, ServeConfig};
use boresight_engine::calibrate::CalibrationConfig;
use boresight_engine::online::OnlineConfig;
use boresight_engine::rotation::from_euler_321;
use boresight_engine::wahba::Prior;
use boresight_inputs::vehicle::VehicleSettings;
use boresight_schemas::VehicleId;
use boresight_schemas::settings::{InvalidSetting, Table};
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
    /// What the files of an exercise do not carry about each vehicle (`[vehicles.<id>]`:
    /// the gimbal's kind, the lever arm, the camera; docs/INPUTS.md).
    pub vehicles: BTreeMap<VehicleId, VehicleSettings>,
    /// ROS 2: what the calibrator hosts publish over rmw_zenoh (docs/INTEGRATION.md), and
    /// the topics a bag is read from (docs/inputs/ros2.md).
    pub ros2: Ros2Table,
    /// `boresight view`: what it serves besides the page.
    pub view: ViewTable,
}

/// The `[view]` table.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ViewTable {
    /// Serve Foxglove live (the Foxglove WebSocket protocol) on this address, e.g.
    /// `"127.0.0.1:8765"`, Foxglove's usual port (off unless set; docs/INTEGRATION.md).
    pub foxglove_listen: Option<std::net::SocketAddr>,
}

/// The `[ros2]` table.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Ros2Table {
    /// Publish `/tf_static` and `/diagnostics` (off by default).
    pub enabled: bool,
    /// `ROS_DOMAIN_ID` of the graph (0).
    pub domain_id: u32,
    /// Put before every frame name (empty).
    pub frame_prefix: String,
    /// The topics of a ROS 2 bag, under each vehicle's namespace (`[ros2.topics]`).
    pub topics: boresight_inputs::ros2::Topics,
}

impl Ros2Table {
    /// What the publisher needs.
    pub fn publisher(&self) -> boresight_ros2::Ros2Settings {
        boresight_ros2::Ros2Settings {
            enabled: self.enabled,
            domain_id: self.domain_id,
            frame_prefix: self.frame_prefix.clone(),
        }
    }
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
        config.validate().with_context(|| {
            format!(
                "invalid config {}: every key, its default and its range are in \
                 services/boresight/boresight.toml",
                path.display()
            )
        })?;
        config.fill_access_root();
        Ok(config)
    }

    /// Refuses any setting outside its range, naming its key.
    pub fn validate(&self) -> Result<(), InvalidSetting> {
        self.calibration.validate("calibration")?;
        let prior = Table::new("prior");
        for (i, angle) in self.prior.mount_deg.iter().enumerate() {
            prior.within(&format!("mount_deg[{i}]"), *angle, -180.0, 180.0)?;
        }
        prior.within("sigma_deg", self.prior.sigma_deg, 1e-6, 180.0)?;
        self.online.validate("online")?;
        self.serve.validate("serve")?;
        self.point.validate("point")?;
        // ROS 2 maps a domain id to UDP ports; 232 is the largest that fits (ROS 2's
        // "The ROS_DOMAIN_ID" concept page).
        Table::new("ros2").require(
            "domain_id",
            self.ros2.domain_id,
            self.ros2.domain_id <= 232,
            "must be at most 232",
        )?;
        for (vehicle, settings) in &self.vehicles {
            settings.validate(&format!("vehicles.{vehicle}"))?;
        }
        Ok(())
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
            ros2: self.ros2.publisher(),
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

    /// Every number of the shipped file, set to a value outside any sensible range (NaN,
    /// infinity, −1, and 0 where 0 means nothing), must be refused with its key named;
    /// the keys where such a value is meaningful are listed with the reason.
    #[test]
    fn every_numeric_key_is_range_checked() {
        let text = include_str!("../boresight.toml");
        let shipped: toml::Table = toml::from_str(text).unwrap();
        // (key, values that are valid there) — zero or negative on purpose.
        let valid: &[(&str, &[f64])] = &[
            ("prior.mount_deg", &[-1.0, 0.0]), // installation angles are signed
            ("calibration.jackknife_blocks", &[0.0]), // 0 trusts the white-noise σ
            ("calibration.outlier_floor_rad", &[0.0]),
            ("calibration.weights.min_range_m", &[0.0]),
            ("calibration.solve.min_los_spread_rad", &[0.0]),
            ("calibration.sync.max_target_extrapolation_s", &[0.0]),
            ("online.frame_wait_s", &[0.0]),
            ("point.lead_s", &[0.0]),
            ("point.max_hold_s", &[0.0]),
            ("point.predict.max_extrapolation_s", &[0.0]),
            ("ros2.domain_id", &[0.0]), // ROS_DOMAIN_ID 0 is the default graph
        ];
        let mut leaves = Vec::new();
        fn walk(table: &toml::Table, path: &str, out: &mut Vec<(String, bool)>) {
            for (k, v) in table {
                let key = if path.is_empty() {
                    k.clone()
                } else {
                    format!("{path}.{k}")
                };
                match v {
                    toml::Value::Table(t) => walk(t, &key, out),
                    toml::Value::Integer(_) => out.push((key, true)),
                    toml::Value::Float(_) => out.push((key, false)),
                    toml::Value::Array(a)
                        if a.iter().all(|x| x.is_float() || x.is_integer()) && !a.is_empty() =>
                    {
                        out.push((key, false))
                    }
                    _ => {}
                }
            }
        }
        walk(&shipped, "", &mut leaves);
        assert!(
            leaves.len() >= 40,
            "the walk found only {} numeric keys",
            leaves.len()
        );
        let set = |key: &str, value: toml::Value| -> toml::Table {
            let mut t = shipped.clone();
            let mut parts: Vec<&str> = key.split('.').collect();
            let last = parts.pop().unwrap();
            let mut cur = &mut t;
            for p in parts {
                cur = cur.get_mut(p).unwrap().as_table_mut().unwrap();
            }
            let value = match cur.get(last) {
                Some(toml::Value::Array(a)) => toml::Value::Array(vec![value; a.len()]),
                _ => value,
            };
            cur.insert(last.to_string(), value);
            t
        };
        for (key, integer) in &leaves {
            let allowed = valid
                .iter()
                .find(|(k, _)| k == key)
                .map_or(&[][..], |(_, v)| *v);
            let mut candidates: Vec<f64> = vec![-1.0, 0.0];
            if !integer {
                candidates.extend([f64::NAN, f64::INFINITY]);
            }
            for bad in candidates {
                if allowed.contains(&bad) {
                    continue;
                }
                let value = if *integer {
                    toml::Value::Integer(bad as i64)
                } else {
                    toml::Value::Float(bad)
                };
                let text = toml::to_string(&set(key, value)).unwrap();
                let refused = match toml::from_str::<Config>(&text) {
                    Err(_) => true,
                    Ok(config) => match config.validate() {
                        Err(e) => {
                            assert!(
                                e.key.starts_with(key.as_str()),
                                "{key} = {bad}: refused under another key: {e}"
                            );
                            true
                        }
                        Ok(()) => false,
                    },
                };
                // Zero is a meaningful value for some counts and limits not listed: they
                // are listed above, so every other refusal is required.
                assert!(refused, "{key} = {bad} was accepted");
            }
        }
    }

    #[test]
    fn the_issue_cases_are_refused_with_the_key_named() {
        for (text, key) in [
            (
                "[calibration.weights]\ntracker_sigma_px = 0\n",
                "calibration.weights.tracker_sigma_px",
            ),
            (
                "[calibration.weights]\ntracker_sigma_px = -3\n",
                "calibration.weights.tracker_sigma_px",
            ),
            (
                "[calibration]\noutlier_gate_sigma = 0\n",
                "calibration.outlier_gate_sigma",
            ),
            (
                "[calibration.sync]\nmax_attitude_gap_s = -1\n",
                "calibration.sync.max_attitude_gap_s",
            ),
        ] {
            let dir = tempfile::tempdir().unwrap();
            let path = dir.path().join("b.toml");
            std::fs::write(&path, text).unwrap();
            let e = format!("{:#}", Config::load(&path).unwrap_err());
            assert!(e.contains(key), "{text}: {e}");
            assert!(e.contains("b.toml"), "the file is named: {e}");
        }
    }

    #[test]
    fn unknown_keys_are_rejected() {
        assert!(toml::from_str::<Config>("[calibration]\nmin_observatons = 3\n").is_err());
        assert!(toml::from_str::<Config>("[serve]\nsolve_hz = 2\nbogus = 1\n").is_err());
    }
}
