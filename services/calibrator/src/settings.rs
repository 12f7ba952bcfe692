//! The `[serve]` table and everything else a calibrator host is configured with.

use std::path::PathBuf;

use boresight_engine::online::OnlineConfig;
use boresight_engine::wahba::Prior;
use boresight_schemas::VehicleId;
use boresight_transport::names::{DEFAULT_ROOT, Names};
use boresight_transport::zconfig::ZenohSettings;

/// Where a host takes its vehicles' own streams from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum InputShape {
    /// Each vehicle's own iceoryx2 services (`<root>/<vehicle>/…`): a real UAV's bridge.
    #[default]
    Vehicle,
    /// The fleet services (`<root>/@fleet/…`): many simulated or downlinked vehicles.
    Fleet,
}

/// The calibrator host's settings.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ServeConfig {
    /// Root of every zenoh key and iceoryx2 service name (default `boresight/v1`).
    pub root: String,
    /// Where the calibration is persisted, one file per vehicle (default
    /// `boresight-state` in the working directory).
    pub state_dir: PathBuf,
    /// Vehicles this host calibrates, besides those named with `--vehicle` (default
    /// none). With `inputs = "fleet"` and no vehicle at all, every vehicle that appears
    /// on the fleet services is calibrated.
    pub vehicles: Vec<VehicleId>,
    /// Where the own streams come from (default `"vehicle"`).
    pub inputs: InputShape,
    /// Solves (and publishes the calibration and status) per second (default 2; at
    /// least 1 so that the calibration is published at ≥ 1 Hz).
    pub solve_hz: f64,
    /// Each vehicle's state file is rewritten at most this often, s (default 5): a crash
    /// loses at most this much of the estimate (a few seconds of a calibration that
    /// takes minutes), and every write costs two flushes to disk (at 2 s, a seventh of
    /// the CPU of a host of hundreds).
    pub persist_period_s: f64,
    /// The own streams are drained on every producer's wake-up; this is how often they
    /// are drained anyway, for producers that publish without notifying, ms (default 100).
    pub fallback_poll_ms: u64,
    /// A target's geo subscription is dropped when no frame named it for this long, s
    /// (default 30).
    pub target_idle_s: f64,
    /// A subscribed target whose geo has been silent this long (or whose liveliness
    /// token went away) is reported lost, s (default 5).
    pub target_silence_s: f64,
    /// Republish the vehicle's own GNSS on zenoh for its peers (default true).
    pub share_own_geo: bool,
}

impl ServeConfig {
    /// Refuses a `[serve]` setting outside its range, naming its key under `prefix`.
    pub fn validate(
        &self,
        prefix: &str,
    ) -> Result<(), boresight_schemas::settings::InvalidSetting> {
        let t = boresight_schemas::settings::Table::new(prefix);
        t.within("solve_hz", self.solve_hz, 1e-3, 1000.0)?;
        t.positive("persist_period_s", self.persist_period_s)?;
        t.at_least("fallback_poll_ms", self.fallback_poll_ms, 1)?;
        t.positive("target_idle_s", self.target_idle_s)?;
        t.positive("target_silence_s", self.target_silence_s)
    }
}

impl Default for ServeConfig {
    fn default() -> Self {
        Self {
            root: DEFAULT_ROOT.into(),
            state_dir: PathBuf::from("boresight-state"),
            vehicles: Vec::new(),
            inputs: InputShape::Vehicle,
            solve_hz: 2.0,
            persist_period_s: 5.0,
            fallback_poll_ms: 100,
            target_idle_s: 30.0,
            target_silence_s: 5.0,
            share_own_geo: true,
        }
    }
}

impl ServeConfig {
    /// The namespace of keys and services.
    pub fn names(&self) -> Names {
        Names::new(self.root.clone())
    }
}

/// Everything a host needs.
#[derive(Clone, Debug)]
pub struct HostConfig {
    /// The `[serve]` table.
    pub serve: ServeConfig,
    /// The engine's online settings (with `[calibration]` filled in).
    pub online: OnlineConfig,
    /// The prior an unobservable axis is held at.
    pub prior: Prior,
    /// How to join the zenoh network.
    pub zenoh: ZenohSettings,
    /// What is published to a ROS 2 graph over rmw_zenoh (`[ros2]`).
    pub ros2: boresight_ros2::Ros2Settings,
}
