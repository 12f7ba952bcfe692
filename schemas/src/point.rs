//! The gimbal pointing request and its reply (`<root>/<vehicle>/point`, JSON): what
//! `boresight point` and other ground-station clients send to a vehicle's MAVLink bridge.
//! Degrees and metres: this is an edge of the system.

use serde::{Deserialize, Serialize};

/// A point request (`<root>/<vehicle>/point`, JSON payload). Degrees and metres: an edge.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PointRequest {
    /// Target latitude, degrees.
    pub lat_deg: f64,
    /// Target longitude, degrees.
    pub lon_deg: f64,
    /// Target WGS84 ellipsoidal height, metres.
    pub alt_m: f64,
    /// The gimbal device to aim (default: the first configured gimbal of the vehicle).
    #[serde(default)]
    pub gimbal_component: Option<u8>,
    /// Keep the geocoordinate in the image centre for this long, seconds, re-sending the
    /// command at `[point] rate_hz` from the newest pose (default 0: one command). A new
    /// request for the same gimbal that is sent replaces the hold, 0 ends it; a refused one
    /// leaves it running.
    #[serde(default)]
    pub hold_s: f64,
}

/// The reply: the angles sent in GIMBAL_MANAGER_SET_PITCHYAW.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PointReply {
    /// The vehicle.
    pub vehicle: String,
    /// The gimbal device aimed.
    pub gimbal_component: u8,
    /// Whose calibration was applied (the vehicle, or a gimbal's reference vehicle).
    pub calibration_vehicle: String,
    /// Whether that calibration had converged.
    pub calibration_converged: bool,
    /// Commanded yaw, degrees, in the frame `flags` say.
    pub yaw_deg: f64,
    /// Commanded pitch, degrees.
    pub pitch_deg: f64,
    /// What the angles would be without the calibration, degrees `[yaw, pitch]`.
    pub uncompensated_deg: [f64; 2],
    /// GIMBAL_MANAGER_FLAGS sent.
    pub flags: u32,
    /// Age of the newest attitude when the angles were computed, seconds: the pose was
    /// predicted over it (plus `[point] lead_s`).
    pub pose_age_s: f64,
    /// How long the bridge keeps re-sending the command, seconds (0: sent once).
    pub hold_s: f64,
    /// The seconds that were left of the gimbal's previous hold, which this request
    /// replaced (or ended, with `hold_s` 0); `None` when none was running.
    #[serde(default)]
    pub replaced_hold_s: Option<f64>,
}
