//! What a logged or streamed gimbal attitude means: the kinds shared by the MAVLink bridge
//! (docs/MAVLINK.md, "Gimbal kinds") and the file readers (docs/INPUTS.md).

use serde::{Deserialize, Serialize};

use crate::VehicleId;

/// What a gimbal's GIMBAL_DEVICE_ATTITUDE_STATUS quaternion means. The bridge never
/// guesses this: see `docs/MAVLINK.md`, "Gimbal kinds".
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum GimbalKind {
    /// (a) Joint angles: the camera relative to the gimbal base, `R_cam_pod`. Emitted as
    /// the vehicle's `gimbal`; calibrating the vehicle gives the pod installation error.
    JointAngles,
    /// (b) Horizon-stabilised (gimbal protocol v2): roll/pitch relative to the horizon,
    /// yaw relative to the vehicle heading or to north. Emitted under a separate
    /// reference vehicle whose calibration is the gimbal's attitude-reference error.
    HorizonStabilised {
        /// Which frame the yaw is in (default: from the message's flags).
        #[serde(default)]
        yaw_frame: YawFrame,
        /// Vehicle id of the reference frame's stream (default `<vehicle>-g<component>`).
        #[serde(default)]
        reference_vehicle: Option<VehicleId>,
    },
}

/// The yaw reference of a horizon-stabilised gimbal.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum YawFrame {
    /// From the flags: YAW_IN_VEHICLE_FRAME, YAW_IN_EARTH_FRAME, else (older devices)
    /// YAW_LOCK means earth and its absence vehicle, as the message definition says.
    #[default]
    FromFlags,
    /// Yaw relative to the vehicle heading (earth frame rotated by the vehicle's yaw).
    Vehicle,
    /// Yaw relative to north.
    Earth,
}
