//! The pointing rule: the GIMBAL_MANAGER_SET_PITCHYAW that puts a geocoordinate on a
//! gimbal's optical axis, compensated by the calibration, for each kind of gimbal
//! (`docs/MAVLINK.md`, "Gimbal kinds" and `boresight point`). Pure: no clock, no link.
//!
//! | [`GimbalFrame`] | the calibration is | line of sight from | rotated into | flags |
//! |---|---|---|---|---|
//! | `PodBase` (joint angles) | `R_pod_body` of the vehicle | antenna, lever arm in body axes | `R_pod_body · R_body_ned` | YAW_IN_VEHICLE_FRAME |
//! | `HorizonVehicleYaw` | `E` of the reference vehicle | pod centre | `E · Rz(ψ)` | ROLL_LOCK, PITCH_LOCK, YAW_IN_VEHICLE_FRAME |
//! | `HorizonEarthYaw` | `E` of the reference vehicle | pod centre | `E` | ROLL_LOCK, PITCH_LOCK, YAW_LOCK, YAW_IN_EARTH_FRAME |
//!
//! The angles are yaw and pitch of the rotated line of sight, roll 0 (MODEL.md "Pointing at
//! a geocoordinate"). For a joint-angle pod this is exactly
//! [`boresight_engine::compensate::pointing_angles`], the inverse of the model it was
//! calibrated with. For a horizon-stabilised gimbal the frame and the position are those
//! the bridge gives its reference vehicle (`attitude` = `Rz(ψ)` or identity, `geo` = pod
//! centre, no lever arm), so `E` is applied in the frame it was estimated in. The pod
//! centre is placed with the pose's own attitude, i.e. at the moment the pose is
//! predicted to.
//!
//! # Examples
//!
//! A pod bolted 1° right of the nose, level flight north, a target 1 km ahead and 100 m
//! below: the pod must turn 1° left of where it would without the calibration.
//!
//! ```
//! use boresight_engine::compensate::VehiclePose;
//! use boresight_engine::geodesy::{GeodesyModel, Geodetic};
//! use boresight_engine::rotation::from_euler_321;
//! use boresight_mavlink::pointing::{GimbalFrame, pitch_yaw};
//! use nalgebra::{UnitQuaternion, Vector3};
//!
//! let antenna = Geodetic::from_degrees(47.0, 8.0, 600.0);
//! let pose = VehiclePose {
//!     antenna,
//!     body_from_ned: UnitQuaternion::identity(),
//!     lever_arm_body_m: Vector3::zeros(),
//! };
//! let target = antenna.offset_ned(&Vector3::new(1000.0, 0.0, 100.0));
//! let pod_from_body = from_euler_321(1f64.to_radians(), 0.0, 0.0);
//!
//! let command = pitch_yaw(GimbalFrame::PodBase, &pod_from_body, &pose, &target, GeodesyModel::Wgs84);
//! assert!(command.uncompensated.yaw_rad.abs() < 1e-9);
//! assert!((command.angles.yaw_rad.to_degrees() + 1.0).abs() < 1e-9);
//! assert!((command.angles.pitch_rad.to_degrees() + 100f64.atan2(1000.0).to_degrees()).abs() < 1e-6);
//! ```

use boresight_engine::compensate::{PointingAngles, VehiclePose, pointing_angles};
use boresight_engine::geodesy::{GeodesyModel, Geodetic};
use boresight_engine::rotation::{azimuth_elevation, from_euler_321, to_euler_321};
use mavlink::dialects::common::{GIMBAL_MANAGER_SET_PITCHYAW_DATA, GimbalManagerFlags, MavMessage};
use nalgebra::{Rotation3, Vector3};

use crate::config::GimbalKind;

/// The frame a gimbal's commanded angles are in, and whose calibration applies.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GimbalFrame {
    /// A joint-angle pod: angles relative to the pod base, which the installation error
    /// `R_pod_body` turns away from the body.
    PodBase,
    /// Horizon-stabilised, yaw relative to the vehicle heading: angles in level + heading,
    /// corrected by the gimbal's reference error `E`.
    HorizonVehicleYaw,
    /// Horizon-stabilised, yaw relative to north: angles in level + north, corrected by `E`.
    HorizonEarthYaw,
}

impl GimbalFrame {
    /// The frame of a configured gimbal. A horizon-stabilised gimbal's yaw frame is what
    /// the bridge resolved from its status ([`crate::Bridge::reference_yaw_is_earth`]):
    /// `None` until it has said, and then there is no frame to aim in.
    pub fn of(kind: &GimbalKind, yaw_is_earth: Option<bool>) -> Option<Self> {
        match kind {
            GimbalKind::JointAngles => Some(Self::PodBase),
            GimbalKind::HorizonStabilised { .. } => yaw_is_earth.map(|earth| {
                if earth {
                    Self::HorizonEarthYaw
                } else {
                    Self::HorizonVehicleYaw
                }
            }),
        }
    }

    /// GIMBAL_MANAGER_FLAGS that tell the gimbal manager this frame.
    pub fn flags(self) -> GimbalManagerFlags {
        match self {
            // Joint angles of a pod: relative to its base, i.e. to the vehicle.
            Self::PodBase => GimbalManagerFlags::GIMBAL_MANAGER_FLAGS_YAW_IN_VEHICLE_FRAME,
            Self::HorizonVehicleYaw => {
                GimbalManagerFlags::GIMBAL_MANAGER_FLAGS_ROLL_LOCK
                    | GimbalManagerFlags::GIMBAL_MANAGER_FLAGS_PITCH_LOCK
                    | GimbalManagerFlags::GIMBAL_MANAGER_FLAGS_YAW_IN_VEHICLE_FRAME
            }
            Self::HorizonEarthYaw => {
                GimbalManagerFlags::GIMBAL_MANAGER_FLAGS_ROLL_LOCK
                    | GimbalManagerFlags::GIMBAL_MANAGER_FLAGS_PITCH_LOCK
                    | GimbalManagerFlags::GIMBAL_MANAGER_FLAGS_YAW_LOCK
                    | GimbalManagerFlags::GIMBAL_MANAGER_FLAGS_YAW_IN_EARTH_FRAME
            }
        }
    }
}

/// A gimbal command: what to send and what it would have been without the calibration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PitchYaw {
    /// The frame the angles are in.
    pub frame: GimbalFrame,
    /// The compensated angles: these go out.
    pub angles: PointingAngles,
    /// The same rule with an identity calibration (for the reply and the logs).
    pub uncompensated: PointingAngles,
}

impl PitchYaw {
    /// GIMBAL_MANAGER_FLAGS of the command.
    pub fn flags(&self) -> GimbalManagerFlags {
        self.frame.flags()
    }

    /// GIMBAL_MANAGER_SET_PITCHYAW for `gimbal_device_id` (the gimbal's component id) of
    /// `target_system`, to component 1 (MAV_COMP_ID_AUTOPILOT1, the usual gimbal manager).
    /// Rates are NaN: an angle command, no rate feed-forward.
    pub fn message(&self, target_system: u8, gimbal_device_id: u8) -> MavMessage {
        MavMessage::GIMBAL_MANAGER_SET_PITCHYAW(GIMBAL_MANAGER_SET_PITCHYAW_DATA {
            flags: self.flags(),
            pitch: self.angles.pitch_rad as f32,
            yaw: self.angles.yaw_rad as f32,
            pitch_rate: f32::NAN,
            yaw_rate: f32::NAN,
            target_system,
            target_component: 1,
            gimbal_device_id,
        })
    }
}

/// The pointing rule. `pod_from_body` is the calibration of the gimbal's frame: the
/// vehicle's `R_pod_body` for [`GimbalFrame::PodBase`], the reference vehicle's
/// (`E = R_G_Gnom`, stored as its `pod_from_body`) for a horizon-stabilised gimbal.
/// `pose` is the vehicle's own (antenna, `R_body_ned`, lever arm), predicted to when the
/// command acts. Finite inputs give finite angles (a target straight above or below gives
/// yaw from `atan2(0, 0)` = 0: any yaw is right there).
pub fn pitch_yaw(
    frame: GimbalFrame,
    pod_from_body: &Rotation3<f64>,
    pose: &VehiclePose,
    target: &Geodetic,
    geodesy: GeodesyModel,
) -> PitchYaw {
    let angles = |calibration: &Rotation3<f64>| match frame {
        GimbalFrame::PodBase => pointing_angles(calibration, pose, target, geodesy),
        GimbalFrame::HorizonVehicleYaw | GimbalFrame::HorizonEarthYaw => {
            let (pod, nominal_from_ned) = horizon_reference(frame, pose);
            let (yaw_rad, pitch_rad) = azimuth_elevation(
                &(calibration * (nominal_from_ned * pod.ned_to(target, geodesy))),
            );
            PointingAngles { yaw_rad, pitch_rad }
        }
    };
    PitchYaw {
        frame,
        angles: angles(pod_from_body),
        uncompensated: angles(&Rotation3::identity()),
    }
}

/// Where a horizon-stabilised gimbal's nominal frame is and how it is turned: the pod
/// centre (antenna + `R_ned_body · lever arm`), and `R_Gnom_ned` = `Rz(ψ)` of the vehicle's
/// heading or the identity. This is the pose the bridge publishes for the gimbal's
/// reference vehicle, whose calibration is `E`.
fn horizon_reference(frame: GimbalFrame, pose: &VehiclePose) -> (Geodetic, Rotation3<f64>) {
    let ned_from_body = pose.body_from_ned.inverse();
    let pod = if pose.lever_arm_body_m == Vector3::zeros() {
        pose.antenna
    } else {
        pose.antenna
            .offset_ned(&(ned_from_body * pose.lever_arm_body_m))
    };
    let nominal_from_ned = match frame {
        GimbalFrame::HorizonVehicleYaw => {
            let heading = to_euler_321(&pose.body_from_ned.to_rotation_matrix());
            from_euler_321(heading.yaw_rad, 0.0, 0.0)
        }
        GimbalFrame::PodBase | GimbalFrame::HorizonEarthYaw => Rotation3::identity(),
    };
    (pod, nominal_from_ned)
}

#[cfg(test)]
mod tests;
