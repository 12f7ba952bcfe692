//! Using a calibration: pointing the gimbal at a geocoordinate, and locating a tracked
//! target of known height ("compensate immediately").

use nalgebra::{Rotation3, UnitQuaternion, Vector3};

use crate::camera::CameraModel;
use crate::geodesy::{GeodesyModel, Geodetic};
use crate::rotation::azimuth_elevation;

/// Gimbal angles (`R_cam_pod` 3-2-1, roll 0) that put a point on the optical axis.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PointingAngles {
    /// Gimbal yaw, radians.
    pub yaw_rad: f64,
    /// Gimbal pitch, radians.
    pub pitch_rad: f64,
}

/// The vehicle's state when a calibration is used.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VehiclePose {
    /// GNSS antenna position.
    pub antenna: Geodetic,
    /// Attitude `R_body_ned`.
    pub body_from_ned: UnitQuaternion<f64>,
    /// Pod centre relative to the antenna, body axes, metres.
    pub lever_arm_body_m: Vector3<f64>,
}

/// Gimbal angles that point the optical axis at `target`, compensated by `pod_from_body`.
pub fn pointing_angles(
    pod_from_body: &Rotation3<f64>,
    pose: &VehiclePose,
    target: &Geodetic,
    geodesy: GeodesyModel,
) -> PointingAngles {
    let l_ned = pose.antenna.ned_to(target, geodesy);
    let l_body = pose.body_from_ned * l_ned - pose.lever_arm_body_m;
    let (yaw_rad, pitch_rad) = azimuth_elevation(&(pod_from_body * l_body));
    PointingAngles { yaw_rad, pitch_rad }
}

/// Why a tracked pixel could not be located on the ground.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum GeolocateError {
    /// The ray never reaches the requested height (it points above the horizon, or
    /// starts below the surface it should hit from above).
    #[error("the line of sight does not reach height {0} m")]
    NoIntersection(f64),
    /// The height iteration did not settle (a grazing ray).
    #[error("the intersection did not converge (grazing line of sight)")]
    NotConverged,
}

/// Where the target seen at `pixel` is, given that it lies at ellipsoidal height
/// `target_alt_m`: the camera ray, rotated by the calibration into NED, intersected with
/// the surface of that height (exact to well under a millimetre).
pub fn geolocate(
    pod_from_body: &Rotation3<f64>,
    pose: &VehiclePose,
    cam_from_pod: &Rotation3<f64>,
    camera: &CameraModel,
    pixel: [f64; 2],
    target_alt_m: f64,
) -> Result<Geodetic, GeolocateError> {
    let p_pod = cam_from_pod.transpose() * camera.ray_cam(pixel).into_inner();
    let ned_from_body = pose.body_from_ned.inverse();
    let d_ned = ned_from_body * (pod_from_body.transpose() * p_pod);
    let ecef_from_ned = pose.antenna.ned_from_ecef().inverse();
    let origin = pose.antenna.to_ecef() + ecef_from_ned * (ned_from_body * pose.lever_arm_body_m);
    let dir = ecef_from_ned * d_ned;

    // Start from the ellipsoid with both semi-axes grown by the height, then correct with
    // Newton steps on the true ellipsoidal height along the ray.
    let a = 6_378_137.0 + target_alt_m;
    let b = 6_356_752.314_245_179 + target_alt_m;
    let scale = Vector3::new(1.0 / a, 1.0 / a, 1.0 / b);
    let o = origin.component_mul(&scale);
    let d = dir.component_mul(&scale);
    let qa = d.dot(&d);
    let qb = 2.0 * o.dot(&d);
    let qc = o.dot(&o) - 1.0;
    let disc = qb * qb - 4.0 * qa * qc;
    if disc < 0.0 {
        return Err(GeolocateError::NoIntersection(target_alt_m));
    }
    let root = disc.sqrt();
    let near = (-qb - root) / (2.0 * qa);
    let far = (-qb + root) / (2.0 * qa);
    let mut s = if near > 0.0 { near } else { far };
    if s <= 0.0 {
        return Err(GeolocateError::NoIntersection(target_alt_m));
    }
    for _ in 0..20 {
        let point = Geodetic::from_ecef(&(origin + dir * s));
        let error_m = point.alt_m - target_alt_m;
        if error_m.abs() < 1e-6 {
            return Ok(point);
        }
        let up = -point.ned_from_ecef().matrix().row(2).transpose();
        let rate = up.dot(&dir);
        if rate.abs() < 1e-9 {
            return Err(GeolocateError::NotConverged);
        }
        s -= error_m / rate;
        if s <= 0.0 {
            return Err(GeolocateError::NoIntersection(target_alt_m));
        }
    }
    Err(GeolocateError::NotConverged)
}
