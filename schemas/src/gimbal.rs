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
        /// Vehicle id of the reference frame's stream (default `<vehicle>-g<component>`
        /// from the MAVLink bridge, `<vehicle>-gimbal` from a file).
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

/// GIMBAL_DEVICE_FLAGS bits (MAVLink common.xml) that say a gimbal's yaw frame; PX4's
/// `gimbal_device_attitude_status.device_flags` carries the same bits.
pub mod device_flags {
    /// Yaw follows north rather than the vehicle (older devices: the only yaw-frame bit).
    pub const YAW_LOCK: u16 = 16;
    /// Yaw is relative to the vehicle heading.
    pub const YAW_IN_VEHICLE_FRAME: u16 = 32;
    /// Yaw is relative to north.
    pub const YAW_IN_EARTH_FRAME: u16 = 64;
}

/// The yaw frame of one horizon-stabilised gimbal sample, once resolved.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GimbalYaw {
    /// Level + the vehicle's heading.
    Vehicle,
    /// Level + north.
    Earth,
}

impl YawFrame {
    /// The frame this setting forces, `None` for [`YawFrame::FromFlags`].
    pub fn forced(self) -> Option<GimbalYaw> {
        match self {
            YawFrame::FromFlags => None,
            YawFrame::Vehicle => Some(GimbalYaw::Vehicle),
            YawFrame::Earth => Some(GimbalYaw::Earth),
        }
    }

    /// The frame of a sample with these GIMBAL_DEVICE_FLAGS: the forced one, else the
    /// explicit frame bits, else (older devices) YAW_LOCK = earth and no lock = vehicle,
    /// as the message definition says.
    pub fn resolve(self, flags: u16) -> GimbalYaw {
        use device_flags::{YAW_IN_EARTH_FRAME, YAW_IN_VEHICLE_FRAME, YAW_LOCK};
        if let Some(forced) = self.forced() {
            forced
        } else if flags & YAW_IN_EARTH_FRAME != 0 {
            GimbalYaw::Earth
        } else if flags & YAW_IN_VEHICLE_FRAME != 0 || flags & YAW_LOCK == 0 {
            GimbalYaw::Vehicle
        } else {
            GimbalYaw::Earth
        }
    }
}

#[cfg(test)]
mod tests {
    use super::device_flags::{YAW_IN_EARTH_FRAME, YAW_IN_VEHICLE_FRAME, YAW_LOCK};
    use super::*;

    #[test]
    fn the_yaw_frame_follows_the_explicit_bits_then_the_lock() {
        let f = YawFrame::FromFlags;
        assert_eq!(f.resolve(YAW_IN_EARTH_FRAME), GimbalYaw::Earth);
        assert_eq!(f.resolve(YAW_IN_VEHICLE_FRAME), GimbalYaw::Vehicle);
        // The explicit frame wins over the lock in both directions.
        assert_eq!(
            f.resolve(YAW_IN_VEHICLE_FRAME | YAW_LOCK),
            GimbalYaw::Vehicle
        );
        assert_eq!(f.resolve(YAW_IN_EARTH_FRAME | YAW_LOCK), GimbalYaw::Earth);
        // Older devices: the lock alone.
        assert_eq!(f.resolve(YAW_LOCK), GimbalYaw::Earth);
        assert_eq!(f.resolve(4 | 8), GimbalYaw::Vehicle);
        assert_eq!(f.forced(), None);
    }

    #[test]
    fn a_forced_yaw_frame_ignores_the_flags() {
        for flags in [0, YAW_LOCK, YAW_IN_EARTH_FRAME, YAW_IN_VEHICLE_FRAME] {
            assert_eq!(YawFrame::Vehicle.resolve(flags), GimbalYaw::Vehicle);
            assert_eq!(YawFrame::Earth.resolve(flags), GimbalYaw::Earth);
        }
        assert_eq!(YawFrame::Earth.forced(), Some(GimbalYaw::Earth));
    }
}
