//! Bridge configuration (serde, TOML-friendly), with documented defaults. See
//! `docs/MAVLINK.md` for what each setting means physically.

use boresight_schemas::{Camera, Mount, ValidationError, VehicleId, VehicleIdError};
pub use boresight_schemas::{GimbalKind, YawFrame};
use serde::{Deserialize, Serialize};

/// Everything the bridge needs to know that MAVLink does not say.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BridgeConfig {
    /// MAVLink systems and the vehicles they are (default none).
    pub systems: Vec<SystemConfig>,
    /// Give unlisted systems that send positions the vehicle id `mav-<sysid>`, so any
    /// MAVLink peer can be a cooperative target (default true). Their other messages
    /// are dropped and counted as `unmapped_system`.
    pub auto_name_peers: bool,
    /// Vertical datum handling.
    pub datum: DatumConfig,
    /// Clock mapping.
    pub time: TimeConfig,
    /// Which attitude message to use when a system sends both.
    pub attitude_source: AttitudeSource,
    /// MAVLink 2 signing of the live link (default none: frames are taken unsigned).
    /// Offline (tlogs) it is not used: a log records what was received.
    pub signing: Option<crate::signing::SigningSettings>,
}

impl Default for BridgeConfig {
    fn default() -> Self {
        Self {
            systems: Vec::new(),
            auto_name_peers: true,
            datum: DatumConfig::default(),
            time: TimeConfig::default(),
            attitude_source: AttitudeSource::default(),
            signing: None,
        }
    }
}

/// One MAVLink system (one `sysid`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SystemConfig {
    /// MAVLink system id.
    pub system_id: u8,
    /// The boresight vehicle id it publishes as.
    pub vehicle: VehicleId,
    /// Pod camera intrinsics, needed to turn a tracker's normalised point into pixels.
    #[serde(default)]
    pub camera: Option<CameraConfig>,
    /// Pod rotation centre relative to the GNSS antenna, body FRD, metres (default 0).
    #[serde(default)]
    pub lever_arm_body_m: [f64; 3],
    /// The tracker on this system, if any.
    #[serde(default)]
    pub tracker: Option<TrackerConfig>,
    /// Gimbal devices on this system and what their quaternion means (default none:
    /// gimbal status from an unlisted component is dropped, never guessed).
    #[serde(default)]
    pub gimbals: Vec<GimbalConfig>,
}

/// Pinhole intrinsics of a pod camera (MODEL.md step 1).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    /// Focal length, metres.
    pub focal_length_m: f64,
    /// Pixel pitch along u and v, metres.
    pub pixel_pitch_m: [f64; 2],
    /// Image width and height, pixels.
    pub resolution_px: [u32; 2],
    /// Principal point, pixels, (0,0) = centre of the top-left pixel (default the image
    /// centre, ((W−1)/2, (H−1)/2)).
    #[serde(default)]
    pub principal_point_px: Option<[f64; 2]>,
}

impl CameraConfig {
    /// The log-format camera message for `vehicle`, valid from the epoch on.
    pub fn to_message(&self, vehicle: &VehicleId) -> Camera {
        let [w, h] = self.resolution_px;
        Camera {
            vehicle: vehicle.clone(),
            stamp_ns: 0,
            focal_length_m: self.focal_length_m,
            pixel_pitch_m: self.pixel_pitch_m,
            resolution_px: self.resolution_px,
            principal_point_px: self
                .principal_point_px
                .unwrap_or([(f64::from(w) - 1.0) / 2.0, (f64::from(h) - 1.0) / 2.0]),
        }
    }
}

/// A CAMERA_TRACKING_IMAGE_STATUS source.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrackerConfig {
    /// Only accept status from this component (default any component of the system).
    #[serde(default)]
    pub component_id: Option<u8>,
    /// The vehicle the tracker is following: the message cannot say.
    pub target: VehicleId,
    /// Time from the frame's exposure to the status's arrival, seconds (default 0.05).
    /// The message carries no timestamp, so a track is stamped at receipt minus this.
    #[serde(default = "default_track_latency_s")]
    pub latency_s: f64,
    /// Accept statuses flagged COASTING (target obscured, position predicted by the
    /// tracker) (default false: a prediction is not a measurement).
    #[serde(default)]
    pub accept_coasting: bool,
    /// WGS84 ellipsoidal height of the tracked object, metres, when it is known (a ground
    /// target on a surveyed site): `boresight mavlink` then locates every track with the
    /// calibration applied and publishes the fix (default none: no geolocation).
    #[serde(default)]
    pub target_alt_m: Option<f64>,
}

fn default_track_latency_s() -> f64 {
    0.05
}

/// One gimbal device (a component of the system).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GimbalConfig {
    /// Component id of the GIMBAL_DEVICE_ATTITUDE_STATUS sender.
    pub component_id: u8,
    /// `gimbal_device_id` when the autopilot speaks for a non-MAVLink gimbal (1–6; default
    /// any).
    #[serde(default)]
    pub gimbal_device_id: Option<u8>,
    /// What the reported quaternion means.
    pub kind: GimbalKind,
}

/// Vertical datum handling for GLOBAL_POSITION_INT and FOLLOW_TARGET, whose altitudes are
/// above mean sea level while log format v1 wants WGS84 ellipsoidal height.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DatumConfig {
    /// Learn the geoid undulation N = alt_ellipsoid − alt from GPS_RAW_INT (MAVLink 2
    /// extension field) of the same system (default true).
    pub use_gps_raw_int: bool,
    /// A system that has no undulation of its own uses the latest one any system
    /// measured (default true): the geoid changes by centimetres over kilometres, while
    /// mixing datums between the vehicle and its target costs tens of metres.
    pub share_undulation: bool,
    /// The geoid model for systems without an undulation of their own (default
    /// `egm96`). It comes before `share_undulation` and the fallback, which only apply
    /// with `none`.
    pub geoid_model: GeoidModel,
    /// A system's model undulation is recomputed when its fix has moved this far,
    /// metres (default 500: EGM96 slopes are ≲ 10 cm/km, so ≤ 5 cm).
    pub model_recompute_m: f64,
    /// Undulation to use when none was measured, metres (default none).
    pub fallback_undulation_m: Option<f64>,
    /// What to do when no undulation is known at all (default `treat_msl_as_ellipsoid`).
    pub when_unknown: UnknownDatum,
    /// Largest accepted |N|, metres (default 120; the real geoid spans −107 to +86 m).
    pub max_undulation_m: f64,
}

impl Default for DatumConfig {
    fn default() -> Self {
        Self {
            use_gps_raw_int: true,
            share_undulation: true,
            geoid_model: GeoidModel::Egm96,
            model_recompute_m: 500.0,
            fallback_undulation_m: None,
            when_unknown: UnknownDatum::TreatMslAsEllipsoid,
            max_undulation_m: 120.0,
        }
    }
}

/// A geoid model evaluated at the fix.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GeoidModel {
    /// EGM96 to degree and order 360 (the `egm96` crate's spherical-harmonic series;
    /// NGA's test values to 3 mm). What most GNSS receivers report MSL against.
    #[default]
    Egm96,
    /// No model: the shared undulation, the fallback, then `when_unknown`.
    None,
}

/// Policy when no geoid undulation is known.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum UnknownDatum {
    /// Use the MSL altitude as if it were ellipsoidal, for every system alike. The common
    /// offset N cancels in the vehicle-to-target line of sight to first order; what is
    /// left is the difference of N between the two (docs/MAVLINK.md, "Vertical datum").
    #[default]
    TreatMslAsEllipsoid,
    /// Drop the fix (counted as `datum_unknown`).
    Drop,
}

/// Clock mapping: every system's `time_boot_ms` to UTC.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TimeConfig {
    /// Weight of a new SYSTEM_TIME/TIMESYNC offset in the running average, 1/n (default
    /// 8): smooths the 1 ms quantisation of `time_boot_ms` while following crystal drift.
    pub smoothing: u32,
    /// A new offset further than this from the running one restarts it, seconds (default
    /// 0.2: a reboot, or the autopilot setting its clock from GNSS).
    pub reset_threshold_s: f64,
    /// A component without its own clock source borrows its system's only if the result
    /// is this close to the receipt-time bound, seconds (default 1.0): a separately
    /// booted gimbal or camera has a different `time_boot_ms` and must not borrow.
    pub max_link_latency_s: f64,
    /// Receipt before the sender's stamp tolerated when borrowing, seconds (default 0.05:
    /// the receiver's clock may be ahead of GNSS time by this much).
    pub clock_slack_s: f64,
    /// TIMESYNC round trips longer than this are ignored, seconds (default 0.2).
    pub timesync_max_rtt_s: f64,
    /// Prefer TIMESYNC (receiver's UTC clock) over SYSTEM_TIME (autopilot's GNSS UTC)
    /// (default false: the log format's time is GNSS time).
    pub prefer_timesync: bool,
    /// Without SYSTEM_TIME or TIMESYNC, stamp at the earliest-arrival bound (the smallest
    /// receipt − boot seen, i.e. the fastest delivery) minus this link latency, seconds
    /// (default 0.0).
    pub assumed_link_latency_s: f64,
    /// Drop messages from components with no SYSTEM_TIME/TIMESYNC instead of using the
    /// receipt-time bound (default false; counted as `no_clock`).
    pub require_clock_source: bool,
}

impl Default for TimeConfig {
    fn default() -> Self {
        Self {
            smoothing: 8,
            reset_threshold_s: 0.2,
            max_link_latency_s: 1.0,
            clock_slack_s: 0.05,
            timesync_max_rtt_s: 0.2,
            prefer_timesync: false,
            assumed_link_latency_s: 0.0,
            require_clock_source: false,
        }
    }
}

/// Which attitude message a system's attitude comes from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AttitudeSource {
    /// ATTITUDE_QUATERNION once one has been seen from the system, ATTITUDE until then
    /// (default; the duplicates are counted as `attitude_duplicate`).
    #[default]
    Auto,
    /// ATTITUDE (30) only.
    Euler,
    /// ATTITUDE_QUATERNION (31) only.
    Quaternion,
}

/// Why a configuration is unusable.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ConfigError {
    /// Two entries claim the same system id.
    #[error("system id {0} is configured twice")]
    DuplicateSystem(u8),
    /// Two entries (systems or gimbal reference frames) publish as the same vehicle.
    #[error("vehicle id {0} is used by two systems or gimbals")]
    DuplicateVehicle(VehicleId),
    /// A camera's intrinsics fail validation.
    #[error("camera of {vehicle}: {source}")]
    Camera {
        /// The vehicle.
        vehicle: VehicleId,
        /// Why.
        source: ValidationError,
    },
    /// A lever arm fails validation.
    #[error("lever arm of {vehicle}: {source}")]
    LeverArm {
        /// The vehicle.
        vehicle: VehicleId,
        /// Why.
        source: ValidationError,
    },
    /// A tracker is configured on a system without a camera.
    #[error("system {0} has a tracker but no camera: pixels need intrinsics")]
    TrackerWithoutCamera(u8),
    /// A tracker latency is negative or not finite.
    #[error("tracker latency {0} s of system {1} is not a finite non-negative number")]
    BadLatency(f64, u8),
    /// A tracker names its own vehicle as the target.
    #[error("the tracker of {0} names its own vehicle as the target")]
    SelfTarget(VehicleId),
    /// The default reference-vehicle name is not a valid vehicle id (too long).
    #[error("reference vehicle name for gimbal {component} of {vehicle}: {source}")]
    ReferenceName {
        /// The vehicle.
        vehicle: VehicleId,
        /// The gimbal component.
        component: u8,
        /// Why.
        source: VehicleIdError,
    },
    /// A numeric setting is out of its range.
    #[error("{0} is out of range")]
    OutOfRange(&'static str),
}

impl SystemConfig {
    /// The log-format mount message for this system's vehicle.
    pub fn mount(&self) -> Mount {
        Mount {
            vehicle: self.vehicle.clone(),
            stamp_ns: 0,
            lever_arm_m: self.lever_arm_body_m,
        }
    }
}

impl GimbalConfig {
    /// The reference vehicle of a horizon-stabilised gimbal on `vehicle` (None for joint
    /// angles).
    pub fn reference_vehicle(&self, vehicle: &VehicleId) -> Result<Option<VehicleId>, ConfigError> {
        match &self.kind {
            GimbalKind::JointAngles => Ok(None),
            GimbalKind::HorizonStabilised {
                reference_vehicle: Some(id),
                ..
            } => Ok(Some(id.clone())),
            GimbalKind::HorizonStabilised {
                reference_vehicle: None,
                ..
            } => VehicleId::new(format!("{vehicle}-g{}", self.component_id))
                .map(Some)
                .map_err(|source| ConfigError::ReferenceName {
                    vehicle: vehicle.clone(),
                    component: self.component_id,
                    source,
                }),
        }
    }
}

impl BridgeConfig {
    /// Checks the configuration as a whole.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let mut sysids = std::collections::BTreeSet::new();
        let mut vehicles = std::collections::BTreeSet::new();
        for system in &self.systems {
            if !sysids.insert(system.system_id) {
                return Err(ConfigError::DuplicateSystem(system.system_id));
            }
            if !vehicles.insert(system.vehicle.clone()) {
                return Err(ConfigError::DuplicateVehicle(system.vehicle.clone()));
            }
            if let Some(camera) = &system.camera {
                camera
                    .to_message(&system.vehicle)
                    .validate()
                    .map_err(|source| ConfigError::Camera {
                        vehicle: system.vehicle.clone(),
                        source,
                    })?;
            }
            system
                .mount()
                .validate()
                .map_err(|source| ConfigError::LeverArm {
                    vehicle: system.vehicle.clone(),
                    source,
                })?;
            if let Some(tracker) = &system.tracker {
                if system.camera.is_none() {
                    return Err(ConfigError::TrackerWithoutCamera(system.system_id));
                }
                if !(tracker.latency_s.is_finite() && tracker.latency_s >= 0.0) {
                    return Err(ConfigError::BadLatency(tracker.latency_s, system.system_id));
                }
                if tracker
                    .target_alt_m
                    .is_some_and(|h| !(h.is_finite() && h.abs() < 20_000.0))
                {
                    return Err(ConfigError::OutOfRange("tracker.target_alt_m"));
                }
                if tracker.target == system.vehicle {
                    return Err(ConfigError::SelfTarget(system.vehicle.clone()));
                }
            }
            for gimbal in &system.gimbals {
                if let Some(reference) = gimbal.reference_vehicle(&system.vehicle)?
                    && !vehicles.insert(reference.clone())
                {
                    return Err(ConfigError::DuplicateVehicle(reference));
                }
            }
        }
        let d = &self.datum;
        if !(d.max_undulation_m.is_finite() && d.max_undulation_m > 0.0) {
            return Err(ConfigError::OutOfRange("datum.max_undulation_m"));
        }
        if let Some(n) = d.fallback_undulation_m
            && !(n.is_finite() && n.abs() <= d.max_undulation_m)
        {
            return Err(ConfigError::OutOfRange("datum.fallback_undulation_m"));
        }
        let t = &self.time;
        let seconds = [
            (t.reset_threshold_s, "time.reset_threshold_s"),
            (t.max_link_latency_s, "time.max_link_latency_s"),
            (t.clock_slack_s, "time.clock_slack_s"),
            (t.timesync_max_rtt_s, "time.timesync_max_rtt_s"),
            (t.assumed_link_latency_s, "time.assumed_link_latency_s"),
        ];
        for (value, name) in seconds {
            if !(value.is_finite() && value >= 0.0) {
                return Err(ConfigError::OutOfRange(name));
            }
        }
        if t.smoothing == 0 {
            return Err(ConfigError::OutOfRange("time.smoothing"));
        }
        Ok(())
    }

    /// The configuration of `system_id`, if listed.
    pub fn system(&self, system_id: u8) -> Option<&SystemConfig> {
        self.systems.iter().find(|s| s.system_id == system_id)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const EXAMPLE: &str = include_str!("../bridge.example.toml");
    const GUIDE: &str = include_str!("../../../docs/MAVLINK.md");

    /// The shipped example is a configuration the bridge takes, and the guide shows it as
    /// it is: neither can drift from the other or from the config types.
    #[test]
    fn the_shipped_example_parses_validates_and_is_the_guides() {
        let config: BridgeConfig = toml::from_str(EXAMPLE).expect("example parses");
        config.validate().expect("example validates");
        assert_eq!(config.systems.len(), 2);
        let uav = config.system(1).expect("system 1");
        assert_eq!(uav.vehicle.as_str(), "uav-1");
        assert_eq!(uav.gimbals.len(), 2);
        assert!(config.signing.is_some());
        let lines: String = EXAMPLE
            .lines()
            .skip_while(|l| l.starts_with('#'))
            .map(|l| format!("{l}\n"))
            .collect();
        assert!(
            GUIDE.contains(&format!("```toml\n{lines}```")),
            "docs/MAVLINK.md's Configuration block differs from bridge.example.toml"
        );
    }
}
