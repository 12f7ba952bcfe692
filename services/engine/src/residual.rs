//! The paper's accuracy figure and the per-observation residual used to gate outliers.

use nalgebra::Rotation3;

use crate::observation::Observation;
use crate::rotation::{azimuth_elevation, wrap_pi};

/// Mean absolute azimuth and elevation differences between `R̂·l_body` and `p_pod`.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ResidualMae {
    /// Azimuth MAE, radians.
    pub azimuth_rad: f64,
    /// Elevation MAE, radians.
    pub elevation_rad: f64,
}

/// The paper's figure of merit over `observations` for the estimate `pod_from_body`.
pub fn residual_mae(observations: &[Observation], pod_from_body: &Rotation3<f64>) -> ResidualMae {
    if observations.is_empty() {
        return ResidualMae::default();
    }
    let (mut az, mut el) = (0.0, 0.0);
    for obs in observations {
        let (az_pred, el_pred) = azimuth_elevation(&(pod_from_body * obs.l_body));
        let (az_meas, el_meas) = azimuth_elevation(&obs.p_pod);
        az += wrap_pi(az_pred - az_meas).abs();
        el += (el_pred - el_meas).abs();
    }
    let n = observations.len() as f64;
    ResidualMae {
        azimuth_rad: az / n,
        elevation_rad: el / n,
    }
}

/// Angle between the measured and the predicted line of sight, radians.
pub fn residual_angle_rad(obs: &Observation, pod_from_body: &Rotation3<f64>) -> f64 {
    let predicted = pod_from_body * obs.l_body;
    predicted
        .cross(&obs.p_pod)
        .norm()
        .atan2(predicted.dot(&obs.p_pod))
}
