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
    /// How the inputs change at the instant.
    pub motion: FrameMotion,
}

/// The rates of a frame's inputs at its instant (the slopes of the interpolated streams):
/// what moving the instant, or one stream against the others, does to the observation.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FrameMotion {
    /// Rotation rate of `R_cam_pod` as a rotation vector per second on the right
    /// (`R(t + h) ≈ R(t)·exp([ω h]×)`, ω in pod axes).
    pub cam_from_pod_rate_rad_s: Vector3<f64>,
    /// Rotation rate of `R_body_ned` as a rotation vector per second on the left
    /// (`R(t + h) ≈ exp([ω h]×)·R(t)`).
    pub body_from_ned_rate_rad_s: Vector3<f64>,
    /// Target velocity minus own velocity, NED, m/s.
    pub relative_velocity_ned_mps: Vector3<f64>,
    /// The gimbal rate over the rate baseline's second half minus over its first, rad/s.
    /// For motion smooth over the baseline it is noise, 12 times the variance of the rate's
    /// own (three samples, `x₊ − 2x₀ + x₋` over `h`, against `x₊ − x₋` over `2h`): how
    /// much of the rates' apparent information is their noise's.
    pub cam_from_pod_rate_split_rad_s: Vector3<f64>,
    /// The same of the attitude rate, rad/s.
    pub body_from_ned_rate_split_rad_s: Vector3<f64>,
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
    /// `dp_pod/dt` from the gimbal's motion (the pixel held), 1/s.
    #[serde(default)]
    pub p_pod_rate: Vector3<f64>,
    /// `dl_body/dt` from the vehicle's rotation and the relative motion, 1/s.
    #[serde(default)]
    pub l_body_rate: Vector3<f64>,
    /// `p_pod_rate` from the gimbal's split rate ([`FrameMotion`]): its noise, 1/s.
    #[serde(default)]
    pub p_pod_rate_split: Vector3<f64>,
    /// `l_body_rate` from the attitude's split rate (the relative motion held): its
    /// noise, 1/s.
    #[serde(default)]
    pub l_body_rate_split: Vector3<f64>,
    /// The tracker's and the gimbal's lateness the frame was aligned with, s
    /// ([`crate::time_offset`]; zero: as stamped).
    #[serde(default)]
    pub aligned_late_s: [f64; 2],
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
            p_pod_rate: Vector3::zeros(),
            l_body_rate: Vector3::zeros(),
            p_pod_rate_split: Vector3::zeros(),
            l_body_rate_split: Vector3::zeros(),
            aligned_late_s: [0.0; 2],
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
    let l_ned_body = inputs.body_from_ned * l_ned;
    let l_body_m = l_ned_body - inputs.lever_arm_body_m;
    let range_m = l_body_m.norm();
    if range_m.is_nan() || range_m < weights.min_range_m {
        return Err(ObservationError::TooClose(range_m));
    }
    let l_body = l_body_m / range_m;
    let motion = &inputs.motion;
    // d/dt (R·l_ned − lever) = ω × (R·l_ned) + R·v_rel; of the unit vector, the part
    // across it over the range.
    let l_body_m_rate = motion.body_from_ned_rate_rad_s.cross(&l_ned_body)
        + inputs.body_from_ned * motion.relative_velocity_ned_mps;
    let l_body_rate = (l_body_m_rate - l_body * l_body.dot(&l_body_m_rate)) / range_m;
    // p_pod = R_cam_podᵀ·p_cam, and R(t + h)ᵀ = exp(−[ω h]×)·R(t)ᵀ.
    let p_pod_rate = -motion.cam_from_pod_rate_rad_s.cross(&p_pod);
    let p_pod_rate_split = -motion.cam_from_pod_rate_split_rad_s.cross(&p_pod);
    let across = |v: Vector3<f64>| (v - l_body * l_body.dot(&v)) / range_m;
    let l_body_rate_split = across(motion.body_from_ned_rate_split_rad_s.cross(&l_ned_body));
    // Tracker error is an angle; GNSS error is a distance seen from the range.
    let tracker_rad = weights.tracker_sigma_px * inputs.camera.pixel_angle_rad();
    let position_var_m2 =
        inputs.own_position_sigma_m.powi(2) + inputs.target_position_sigma_m.powi(2);
    let variance = tracker_rad * tracker_rad + position_var_m2 / (range_m * range_m);
    // A rate that is not a number (a fix claiming an absurd velocity) carries no offset
    // information; it must not reach the sums the offsets are fitted from.
    let rates = [p_pod_rate, l_body_rate, p_pod_rate_split, l_body_rate_split];
    let [p_pod_rate, l_body_rate, p_pod_rate_split, l_body_rate_split] =
        if rates.iter().all(|r| r.iter().all(|v| v.is_finite())) {
            rates
        } else {
            [Vector3::zeros(); 4]
        };
    Ok(Observation {
        stamp_ns: inputs.stamp_ns,
        p_pod,
        l_body,
        range_m,
        weight: 1.0 / variance.max(1e-18),
        body_from_ned: inputs.body_from_ned,
        relative_position_sigma_m: position_var_m2.sqrt(),
        p_pod_rate,
        l_body_rate,
        p_pod_rate_split,
        l_body_rate_split,
        aligned_late_s: [0.0; 2],
    })
}
