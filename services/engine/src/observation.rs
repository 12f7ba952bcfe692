//! One observation: the pair of unit vectors of MODEL.md steps 1–5.

use nalgebra::{Rotation3, UnitQuaternion, Vector3};

use crate::camera::CameraModel;
use crate::geodesy::{GeodesyModel, Geodetic};

/// Everything one camera frame needs, already interpolated to its exposure time.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameInputs {
    /// Exposure time, ns since the Unix epoch.
    pub stamp_ns: u64,
    /// Vehicle attitude `R_body_ned`.
    pub body_from_ned: UnitQuaternion<f64>,
    /// Gimbal encoder rotation `R_cam_pod`.
    pub cam_from_pod: Rotation3<f64>,
    /// The vehicle's GNSS antenna.
    pub own: Geodetic,
    /// The target's GNSS antenna.
    pub target: Geodetic,
    /// Tracked pixel.
    pub pixel: [f64; 2],
    /// Camera intrinsics in force.
    pub camera: CameraModel,
    /// Pod centre relative to the antenna, body axes, metres.
    pub lever_arm_body_m: Vector3<f64>,
    /// 1σ position error per axis of the vehicle's fix, metres.
    pub own_position_sigma_m: f64,
    /// 1σ position error per axis of the target's fix, metres.
    pub target_position_sigma_m: f64,
}

/// One pair of unit vectors and its weight.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Observation {
    /// Exposure time, ns since the Unix epoch.
    pub stamp_ns: u64,
    /// Measured line of sight, pod frame (unit).
    pub p_pod: Vector3<f64>,
    /// Reference line of sight from the pod centre, body frame (unit).
    pub l_body: Vector3<f64>,
    /// Distance from the pod centre to the target, metres.
    pub range_m: f64,
    /// Weight: the inverse of the predicted angular variance per axis, rad⁻².
    pub weight: f64,
    /// Vehicle attitude `R_body_ned` at the frame (for the GNSS-bias consider analysis).
    pub body_from_ned: UnitQuaternion<f64>,
    /// Per-axis 1σ of the target-minus-vehicle GNSS position error, metres.
    pub relative_position_sigma_m: f64,
}

impl Observation {
    /// A bare pair of unit vectors with a weight (analytic tests, benchmarks).
    pub fn pair(p_pod: Vector3<f64>, l_body: Vector3<f64>, weight: f64) -> Self {
        Self {
            stamp_ns: 0,
            p_pod,
            l_body,
            range_m: f64::INFINITY,
            weight,
            body_from_ned: UnitQuaternion::identity(),
            relative_position_sigma_m: 0.0,
        }
    }
}

/// Why a frame does not give an observation.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum ObservationError {
    /// The tracked pixel lies outside the sensor.
    #[error("tracked pixel {0:?} lies outside the image")]
    PixelOutsideImage([f64; 2]),
    /// The target is closer to the pod than the minimum range.
    #[error("target only {0:.2} m from the pod")]
    TooClose(f64),
}

/// How much each source of error weighs in an observation.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WeightConfig {
    /// Tracker 1σ error, pixels (default 1.0).
    pub tracker_sigma_px: f64,
    /// Observations closer than this are rejected, metres (default 5.0): there the
    /// unmodelled camera offset and GNSS error dominate.
    pub min_range_m: f64,
}

impl Default for WeightConfig {
    fn default() -> Self {
        Self {
            tracker_sigma_px: 1.0,
            min_range_m: 5.0,
        }
    }
}

/// Builds the observation of one frame (MODEL.md steps 1–5, with the lever arm).
pub fn build_observation(
    inputs: &FrameInputs,
    geodesy: GeodesyModel,
    weights: &WeightConfig,
) -> Result<Observation, ObservationError> {
    if !inputs.camera.contains(inputs.pixel) {
        return Err(ObservationError::PixelOutsideImage(inputs.pixel));
    }
    let p_cam = inputs.camera.ray_cam(inputs.pixel);
    let p_pod = inputs.cam_from_pod.transpose() * p_cam.into_inner();
    let l_ned = inputs.own.ned_to(&inputs.target, geodesy);
    let l_body_m = inputs.body_from_ned * l_ned - inputs.lever_arm_body_m;
    let range_m = l_body_m.norm();
    if range_m.is_nan() || range_m < weights.min_range_m {
        return Err(ObservationError::TooClose(range_m));
    }
    // Tracker error is an angle; GNSS error is a distance seen from the range.
    let tracker_rad = weights.tracker_sigma_px * inputs.camera.pixel_angle_rad();
    let position_var_m2 =
        inputs.own_position_sigma_m.powi(2) + inputs.target_position_sigma_m.powi(2);
    let variance = tracker_rad * tracker_rad + position_var_m2 / (range_m * range_m);
    Ok(Observation {
        stamp_ns: inputs.stamp_ns,
        p_pod,
        l_body: l_body_m / range_m,
        range_m,
        weight: 1.0 / variance.max(1e-18),
        body_from_ned: inputs.body_from_ned,
        relative_position_sigma_m: position_var_m2.sqrt(),
    })
}
