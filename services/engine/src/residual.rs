//! The paper's accuracy figure and the per-observation residual used to gate outliers.

use nalgebra::{Matrix3, Rotation3, Vector3};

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
    let mut mae = MaeAccumulator::default();
    for obs in observations {
        mae.add(obs, pod_from_body);
    }
    mae.mae()
}

/// [`residual_mae`] one observation at a time (the same sums in the same order, so the
/// same bits).
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct MaeAccumulator {
    azimuth_rad: f64,
    elevation_rad: f64,
    count: usize,
}

impl MaeAccumulator {
    /// Adds `obs`'s residual under `pod_from_body`.
    pub fn add(&mut self, obs: &Observation, pod_from_body: &Rotation3<f64>) {
        let (az_pred, el_pred) = azimuth_elevation(&(pod_from_body * obs.l_body));
        let (az_meas, el_meas) = azimuth_elevation(&obs.p_pod);
        self.azimuth_rad += wrap_pi(az_pred - az_meas).abs();
        self.elevation_rad += (el_pred - el_meas).abs();
        self.count += 1;
    }

    /// The means (zero without observations).
    pub fn mae(&self) -> ResidualMae {
        if self.count == 0 {
            return ResidualMae::default();
        }
        let n = self.count as f64;
        ResidualMae {
            azimuth_rad: self.azimuth_rad / n,
            elevation_rad: self.elevation_rad / n,
        }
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

/// Per-axis 1σ that the estimate's own uncertainty puts on the predicted line of sight
/// `R̂·l_body`, radians. A small rotation error δ (body frame, covariance `C`) moves the
/// ray by `δ × l`, whose mean squared length is `tr C − lᵀ C l`, shared by the two axes
/// across the ray. A streaming gate must add this to the observation's own σ: early on,
/// with one geometry, an "observable" estimate can still be uncertain by far more than
/// one frame's noise along some directions, and good frames from a new geometry would
/// otherwise be thrown away as outliers exactly when they are most informative.
pub fn prediction_sigma_rad(l_body: &Vector3<f64>, covariance_body_rad2: &Matrix3<f64>) -> f64 {
    let along = (l_body.transpose() * covariance_body_rad2 * l_body)[0];
    ((covariance_body_rad2.trace() - along) / 2.0)
        .max(0.0)
        .sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn prediction_sigma_counts_only_rotations_that_move_the_ray() {
        let c = Matrix3::from_diagonal(&Vector3::new(4e-6, 9e-6, 16e-6));
        // Along x: the x-rotation spins the ray in place; y and z move it.
        let sx = prediction_sigma_rad(&Vector3::x(), &c);
        assert!((sx - ((9e-6 + 16e-6) / 2.0f64).sqrt()).abs() < 1e-15);
        let sz = prediction_sigma_rad(&Vector3::z(), &c);
        assert!((sz - ((4e-6 + 9e-6) / 2.0f64).sqrt()).abs() < 1e-15);
        // An isotropic σ² per axis gives σ per axis across any ray.
        let iso = Matrix3::identity() * 1e-6;
        let l = Vector3::new(1.0, -2.0, 0.5).normalize();
        assert!((prediction_sigma_rad(&l, &iso) - 1e-3).abs() < 1e-15);
    }
}
