//! What a file does not carry about its vehicle: the `[vehicles.<id>]` table of
//! boresight.toml (the gimbal's kind, the lever arm, the camera), and the conversions every
//! reader shares (a gimbal quaternion to log format v1 angles, heights above mean sea level
//! to the ellipsoid).

use boresight_engine::rotation::to_euler_321;
use boresight_schemas::{Camera, Mount, VehicleId};
pub use boresight_schemas::{GimbalKind, YawFrame};
use nalgebra::{Quaternion, UnitQuaternion};
use serde::{Deserialize, Serialize};

use crate::source::OpenError;

/// One vehicle's `[vehicles.<id>]` table. What a file carries wins over these; they fill
/// what it lacks.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VehicleSettings {
    /// What the logged gimbal attitude means (`{ type = "joint_angles" }`, or
    /// `horizon_stabilised` with its yaw frame, as docs/MAVLINK.md's gimbal kinds). A
    /// gimbal stream with no kind configured is refused: nothing is guessed.
    pub gimbal: Option<GimbalKind>,
    /// Pod rotation centre relative to the GNSS antenna, body FRD, metres.
    pub lever_arm_m: Option<[f64; 3]>,
    /// Camera focal length, metres.
    pub focal_length_m: Option<f64>,
    /// Pixel pitch along u and v, metres.
    pub pixel_pitch_m: Option<[f64; 2]>,
    /// Image width and height, pixels.
    pub resolution_px: Option<[u32; 2]>,
    /// Principal point, pixels, (0,0) = centre of the top-left pixel (default the image
    /// centre).
    pub principal_point_px: Option<[f64; 2]>,
    /// Which instance of a multi-instance GNSS topic or message gives the clock and the
    /// raw position (ULog multi-id, DataFlash `I`), default 0.
    pub gps_instance: u8,
    /// Which instance of the gimbal topic or `MNT` message is the pod, default 0.
    pub gimbal_instance: u8,
}

impl VehicleSettings {
    /// The camera message these settings give, valid from the start; `None` unless focal
    /// length, pixel pitch and resolution are all set.
    pub fn camera(&self, vehicle: &VehicleId) -> Option<Camera> {
        let (focal_length_m, pixel_pitch_m, resolution_px) = (
            self.focal_length_m?,
            self.pixel_pitch_m?,
            self.resolution_px?,
        );
        let [w, h] = resolution_px;
        Some(Camera {
            vehicle: vehicle.clone(),
            stamp_ns: 0,
            focal_length_m,
            pixel_pitch_m,
            resolution_px,
            principal_point_px: self
                .principal_point_px
                .unwrap_or([(f64::from(w) - 1.0) / 2.0, (f64::from(h) - 1.0) / 2.0]),
        })
    }

    /// The mount message these settings give, valid from the start.
    pub fn mount(&self, vehicle: &VehicleId) -> Option<Mount> {
        self.lever_arm_m.map(|lever_arm_m| Mount {
            vehicle: vehicle.clone(),
            stamp_ns: 0,
            lever_arm_m,
        })
    }

    /// Refuses a value outside its range, naming its key under `prefix`
    /// (`"vehicles.uav-1"`).
    pub fn validate(
        &self,
        prefix: &str,
    ) -> Result<(), boresight_schemas::settings::InvalidSetting> {
        let t = boresight_schemas::settings::Table::new(prefix);
        if let Some(arm) = self.lever_arm_m {
            for (i, v) in arm.iter().enumerate() {
                t.within(&format!("lever_arm_m[{i}]"), *v, -100.0, 100.0)?;
            }
        }
        if let Some(f) = self.focal_length_m {
            t.within("focal_length_m", f, 1e-5, 10.0)?;
        }
        if let Some(pitch) = self.pixel_pitch_m {
            for (i, v) in pitch.iter().enumerate() {
                t.within(&format!("pixel_pitch_m[{i}]"), *v, 1e-8, 1e-3)?;
            }
        }
        if let Some([w, h]) = self.resolution_px {
            t.at_least("resolution_px[0]", u64::from(w), 1)?;
            t.at_least("resolution_px[1]", u64::from(h), 1)?;
            if let Some([u, v]) = self.principal_point_px {
                t.within("principal_point_px[0]", u, -0.5, f64::from(w) - 0.5)?;
                t.within("principal_point_px[1]", v, -0.5, f64::from(h) - 0.5)?;
            }
        }
        Ok(())
    }

    /// The gimbal's kind, or the sentence that says how to give it.
    pub fn gimbal_kind(
        &self,
        file: &std::path::Path,
        vehicle: &VehicleId,
    ) -> Result<&GimbalKind, OpenError> {
        self.gimbal.as_ref().ok_or_else(|| OpenError::Settings {
            path: file.to_path_buf(),
            why: format!(
                "it logs gimbal attitude, but the kind of {vehicle}'s gimbal is not configured: \
                 add `gimbal = {{ type = \"joint_angles\" }}` (encoder angles of the camera \
                 against the pod) or `gimbal = {{ type = \"horizon_stabilised\" }}` to \
                 [vehicles.{vehicle}] of boresight.toml (docs/INPUTS.md, \"Gimbal kinds\")"
            ),
        })
    }
}

/// Options every reader takes.
#[derive(Clone, Debug)]
pub struct ReadOptions {
    /// The vehicle a single-vehicle file belongs to (`ID=PATH`, else the file stem).
    pub vehicle: VehicleId,
    /// Its `[vehicles.<id>]` settings.
    pub settings: VehicleSettings,
    /// GNSS time minus the file's own clock, ns, given by hand (`--clock-offset`): used
    /// instead of what the file carries.
    pub clock_offset_ns: Option<i128>,
}

/// Largest accepted deviation of |q| from 1, as the bridge's: a corrupt or unset (all
/// zero) quaternion is refused, a slightly unnormalised float one is normalised.
pub const MAX_QUATERNION_NORM_ERROR: f64 = 0.01;

/// 3-2-1 angles of `R_child_parent` for a quaternion `[w, x, y, z]` that rotates child
/// vectors into the parent frame (`R_parent_child`), the convention of MAVLink, PX4 and
/// ROS. `Err(true)` for a non-finite component, `Err(false)` for |q| off 1.
fn child_from_parent_angles(q_wxyz: [f32; 4]) -> Result<[f64; 3], bool> {
    let [w, x, y, z] = q_wxyz.map(f64::from);
    if ![w, x, y, z].iter().all(|c| c.is_finite()) {
        return Err(true);
    }
    let q = Quaternion::new(w, x, y, z);
    if (q.norm() - 1.0).abs() > MAX_QUATERNION_NORM_ERROR {
        return Err(false);
    }
    let parent_from_child = UnitQuaternion::from_quaternion(q).to_rotation_matrix();
    let e = to_euler_321(&parent_from_child.inverse());
    Ok([e.yaw_rad, e.pitch_rad, e.roll_rad])
}

/// Gimbal angles of log format v1 (3-2-1 angles of `R_cam_pod`) from a logged gimbal
/// quaternion `[w, x, y, z]` that rotates camera vectors into the parent frame, as
/// MAVLink's GIMBAL_DEVICE_ATTITUDE_STATUS (and PX4's `gimbal_device_attitude_status`,
/// ROS 2's px4_msgs twin) carry it. For a `joint_angles` gimbal the parent is the pod
/// base, exactly as the bridge maps it. Returns the reason key when refused.
pub fn joint_gimbal_angles(q_wxyz: [f32; 4]) -> Result<[f64; 3], &'static str> {
    child_from_parent_angles(q_wxyz).map_err(|non_finite| {
        if non_finite {
            "gimbal_not_finite"
        } else {
            "gimbal_not_unit"
        }
    })
}

/// Attitude of log format v1 (3-2-1 angles of `R_body_ned`) from a quaternion
/// `[w, x, y, z]` rotating body FRD vectors into NED (PX4's `vehicle_attitude.q`,
/// MAVLink's ATTITUDE_QUATERNION). Returns the reason key when refused.
pub fn attitude_angles(q_wxyz: [f32; 4]) -> Result<[f64; 3], &'static str> {
    child_from_parent_angles(q_wxyz).map_err(|non_finite| {
        if non_finite {
            "attitude_not_finite"
        } else {
            "attitude_not_unit"
        }
    })
}

/// EGM96 geoid undulation N at a point (ellipsoid height = AMSL + N), metres: the exact
/// degree-360 series (~0.7 ms). The readers use [`crate::geoid::GeoidGrid`], which
/// interpolates it.
pub fn egm96_undulation_m(lat_deg: f64, lon_deg: f64) -> f64 {
    egm96::egm96_compute_altitude_offset(lat_deg, lon_deg)
}

/// Height above the WGS84 ellipsoid of a height above mean sea level, through EGM96.
pub fn amsl_to_ellipsoid_m(lat_deg: f64, lon_deg: f64, amsl_m: f64) -> f64 {
    amsl_m + egm96_undulation_m(lat_deg, lon_deg)
}

/// Height above mean sea level (EGM96) of a WGS84 ellipsoidal height.
pub fn ellipsoid_to_amsl_m(lat_deg: f64, lon_deg: f64, ellipsoid_m: f64) -> f64 {
    ellipsoid_m - egm96_undulation_m(lat_deg, lon_deg)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn heights_both_ways_and_a_published_undulation() {
        // EGM96 at 0°N 0°E is +17.16 m (NGA's calculator gives 17.16).
        assert!((egm96_undulation_m(0.0, 0.0) - 17.16).abs() < 0.05);
        let h = amsl_to_ellipsoid_m(31.46, 104.68, 500.0);
        assert!((ellipsoid_to_amsl_m(31.46, 104.68, h) - 500.0).abs() < 1e-9);
        assert!((h - 500.0 - egm96_undulation_m(31.46, 104.68)).abs() < 1e-12);
    }

    #[test]
    fn settings_parse_the_documented_table_and_refuse_typos() {
        let text = "gimbal = { type = \"joint_angles\" }\nlever_arm_m = [0.1, 0.0, 0.2]\n\
                    focal_length_m = 0.025\npixel_pitch_m = [2.9e-6, 2.9e-6]\n\
                    resolution_px = [1920, 1080]\n";
        let s: VehicleSettings = toml_like(text);
        assert_eq!(s.gimbal, Some(GimbalKind::JointAngles));
        let id = VehicleId::new("uav-1").unwrap();
        let camera = s.camera(&id).unwrap();
        assert_eq!(camera.principal_point_px, [959.5, 539.5]);
        assert_eq!(s.mount(&id).unwrap().lever_arm_m, [0.1, 0.0, 0.2]);
        let none = VehicleSettings::default();
        assert!(none.camera(&id).is_none());
        let err = none
            .gimbal_kind(std::path::Path::new("f.ulg"), &id)
            .unwrap_err();
        assert!(err.to_string().contains("[vehicles.uav-1]"), "{err}");
    }

    #[test]
    fn a_level_joint_quaternion_is_zero_angles_and_garbage_is_refused() {
        assert_eq!(
            joint_gimbal_angles([1.0, 0.0, 0.0, 0.0]),
            Ok([0.0, 0.0, 0.0])
        );
        assert_eq!(joint_gimbal_angles([0.0; 4]), Err("gimbal_not_unit"));
        assert_eq!(
            attitude_angles([f32::NAN, 0.0, 0.0, 0.0]),
            Err("attitude_not_finite")
        );
        // 90° about down: body x points east, yaw +90°.
        let h = std::f32::consts::FRAC_1_SQRT_2;
        let [yaw, pitch, roll] = attitude_angles([h, 0.0, 0.0, h]).unwrap();
        assert!(
            (yaw - std::f64::consts::FRAC_PI_2).abs() < 1e-6
                && pitch.abs() < 1e-6
                && roll.abs() < 1e-6
        );
    }

    fn toml_like(text: &str) -> VehicleSettings {
        toml::from_str(text).expect("parses")
    }
}
