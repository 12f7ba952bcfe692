//! MAVLink quaternions to MODEL.md's 3-2-1 angles.
//!
//! A MAVLink attitude quaternion (w, x, y, z) rotates vectors from the child frame (body,
//! camera) into the parent frame (NED, gimbal base, gimbal reference): it is
//! `R_parent_child`. MODEL.md's angles are those of `R_child_parent`, its transpose, and
//! coincide with the aerospace yaw/pitch/roll that MAVLink's ATTITUDE reports.

use boresight_engine::rotation::{Euler321, to_euler_321};
use nalgebra::{Quaternion, Rotation3, UnitQuaternion};

/// Largest accepted deviation of |q| from 1 (a corrupt or unset quaternion is refused,
/// a slightly unnormalised float one is normalised).
pub const MAX_QUATERNION_NORM_ERROR: f64 = 0.01;

/// Why a quaternion is unusable.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum QuaternionError {
    /// A component is NaN or infinite.
    #[error("quaternion has a non-finite component")]
    NonFinite,
    /// |q| is too far from 1 (e.g. all zeros for "unknown").
    #[error("quaternion norm {0} is not 1")]
    NotUnit(f64),
}

/// `R_child_parent` of a MAVLink quaternion `[w, x, y, z]`.
pub fn child_from_parent(q: [f32; 4]) -> Result<Rotation3<f64>, QuaternionError> {
    let [w, x, y, z] = q.map(f64::from);
    if ![w, x, y, z].iter().all(|c| c.is_finite()) {
        return Err(QuaternionError::NonFinite);
    }
    let quaternion = Quaternion::new(w, x, y, z);
    let norm = quaternion.norm();
    if (norm - 1.0).abs() > MAX_QUATERNION_NORM_ERROR {
        return Err(QuaternionError::NotUnit(norm));
    }
    let parent_from_child = UnitQuaternion::from_quaternion(quaternion).to_rotation_matrix();
    Ok(parent_from_child.inverse())
}

/// 3-2-1 angles of `R_child_parent` for a MAVLink quaternion.
pub fn euler_of(q: [f32; 4]) -> Result<Euler321, QuaternionError> {
    child_from_parent(q).map(|r| to_euler_321(&r))
}

#[cfg(test)]
mod tests {
    use super::*;
    use boresight_engine::rotation::from_euler_321;

    /// The quaternion of `R_parent_child` for 3-2-1 angles, from the textbook formula
    /// (independent of nalgebra's conversion).
    fn textbook_q(yaw: f64, pitch: f64, roll: f64) -> [f32; 4] {
        let (sy, cy) = (yaw / 2.0).sin_cos();
        let (sp, cp) = (pitch / 2.0).sin_cos();
        let (sr, cr) = (roll / 2.0).sin_cos();
        [
            (cr * cp * cy + sr * sp * sy) as f32,
            (sr * cp * cy - cr * sp * sy) as f32,
            (cr * sp * cy + sr * cp * sy) as f32,
            (cr * cp * sy - sr * sp * cy) as f32,
        ]
    }

    #[test]
    fn recovers_the_angles_the_quaternion_was_built_from() {
        for (y, p, r) in [(0.3, -0.2, 0.1), (-2.9, 1.2, -0.7), (1.5, 0.0, 3.0)] {
            let e = euler_of(textbook_q(y, p, r)).expect("unit");
            assert!((e.yaw_rad - y).abs() < 1e-6, "yaw {} vs {y}", e.yaw_rad);
            assert!((e.pitch_rad - p).abs() < 1e-6);
            assert!((e.roll_rad - r).abs() < 1e-6);
            let m = child_from_parent(textbook_q(y, p, r)).expect("unit");
            assert!((m.matrix() - from_euler_321(y, p, r).matrix()).abs().max() < 1e-6);
        }
    }

    #[test]
    fn refuses_unset_and_corrupt_quaternions() {
        assert!(matches!(
            child_from_parent([0.0; 4]),
            Err(QuaternionError::NotUnit(_))
        ));
        assert_eq!(
            child_from_parent([f32::NAN, 0.0, 0.0, 0.0]),
            Err(QuaternionError::NonFinite)
        );
        assert!(child_from_parent([1.004, 0.0, 0.0, 0.0]).is_ok());
    }
}
