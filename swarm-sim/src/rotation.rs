//! Aerospace 3-2-1 Euler angles and frame rotations, written from MODEL.md.
//!
//! Kept here (not borrowed from the engine) so that the simulator's forward model is
//! an independent implementation of the contract the engine is judged against.

use nalgebra::{Matrix3, Vector3};

/// Frame rotation `R_child_parent = Rx(roll) · Ry(pitch) · Rz(yaw)` (MODEL.md).
pub fn from_euler_321(yaw_rad: f64, pitch_rad: f64, roll_rad: f64) -> Matrix3<f64> {
    let (sy, cy) = yaw_rad.sin_cos();
    let (sp, cp) = pitch_rad.sin_cos();
    let (sr, cr) = roll_rad.sin_cos();
    let rz = Matrix3::new(cy, sy, 0.0, -sy, cy, 0.0, 0.0, 0.0, 1.0);
    let ry = Matrix3::new(cp, 0.0, -sp, 0.0, 1.0, 0.0, sp, 0.0, cp);
    let rx = Matrix3::new(1.0, 0.0, 0.0, 0.0, cr, sr, 0.0, -sr, cr);
    rx * ry * rz
}

/// The 3-2-1 angles `(yaw, pitch, roll)` of a frame rotation (MODEL.md inverse formulas).
pub fn to_euler_321(r: &Matrix3<f64>) -> [f64; 3] {
    let yaw = r[(0, 1)].atan2(r[(0, 0)]);
    let pitch = -r[(0, 2)].clamp(-1.0, 1.0).asin();
    let roll = r[(1, 2)].atan2(r[(2, 2)]);
    [yaw, pitch, roll]
}

/// Azimuth (atan2(y, x)) and elevation (atan2(−z, hypot(x, y))) of a direction in an FRD frame.
pub fn azimuth_elevation(v: &Vector3<f64>) -> (f64, f64) {
    (v.y.atan2(v.x), (-v.z).atan2(v.x.hypot(v.y)))
}

/// Wraps an angle to (−π, π].
pub fn wrap_pi(angle_rad: f64) -> f64 {
    let two_pi = std::f64::consts::TAU;
    let mut a = rem_euclid_tau(angle_rad);
    if a > std::f64::consts::PI {
        a -= two_pi;
    }
    a
}

/// `x.rem_euclid(TAU)`, bit for bit, without the `fmod` call in the common case: the
/// servo wraps five angles per 1 ms tick, almost all already within one turn, where
/// `fmod(x, TAU)` is exactly `x` (C99 §7.12.10.1; NaN and ±∞ still go through `%`).
fn rem_euclid_tau(x: f64) -> f64 {
    let two_pi = std::f64::consts::TAU;
    let r = if x.abs() < two_pi { x } else { x % two_pi };
    if r < 0.0 { r + two_pi } else { r }
}

/// Angle of the rotation `a · bᵀ`, radians: the distance between two rotations.
pub fn rotation_distance_rad(a: &Matrix3<f64>, b: &Matrix3<f64>) -> f64 {
    let d = a * b.transpose();
    ((d.trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_rem_euclid_is_bit_for_bit_std() {
        let tau = std::f64::consts::TAU;
        let mut cases = vec![0.0, -0.0, tau, -tau, 1e300, -1e300, f64::NAN, f64::INFINITY];
        cases.extend([
            tau.next_down(),
            (-tau).next_up(),
            f64::MIN_POSITIVE,
            -f64::MIN_POSITIVE,
        ]);
        let mut x = 0.5f64;
        for k in 0..10_000 {
            x = (x * 3.987_654_321 + 0.317).fract();
            cases.push((x - 0.5) * f64::from(k % 40));
        }
        for c in cases {
            assert_eq!(
                rem_euclid_tau(c).to_bits(),
                c.rem_euclid(tau).to_bits(),
                "{c}"
            );
        }
    }

    #[test]
    fn euler_round_trip_and_positive_yaw_turns_right() {
        let angles = [0.3, -0.2, 0.1];
        let r = from_euler_321(angles[0], angles[1], angles[2]);
        let back = to_euler_321(&r);
        for (a, b) in angles.iter().zip(back) {
            assert!((a - b).abs() < 1e-12);
        }
        // A pod turned 1° right sees a target dead ahead of the airframe at azimuth −1°.
        let pod_from_body = from_euler_321(1f64.to_radians(), 0.0, 0.0);
        let (az, _) = azimuth_elevation(&(pod_from_body * Vector3::x()));
        assert!((az + 1f64.to_radians()).abs() < 1e-12);
        // Positive pitch raises the optical axis: a direction 5° up has pitch +5°.
        let cam_from_pod = from_euler_321(0.0, 5f64.to_radians(), 0.0);
        let up5 = Vector3::new(5f64.to_radians().cos(), 0.0, -5f64.to_radians().sin());
        assert!((cam_from_pod * up5 - Vector3::x()).norm() < 1e-12);
    }

    #[test]
    fn wrap_is_half_open() {
        assert!((wrap_pi(3.0 * std::f64::consts::PI) - std::f64::consts::PI).abs() < 1e-12);
        assert!((wrap_pi(-0.5) + 0.5).abs() < 1e-15);
    }
}
