//! MODEL.md's rotation conventions: `R_a_b` maps frame-b coordinates to frame a;
//! Euler angles are aerospace 3-2-1 and give `R_child_parent = Rx(φ)·Ry(θ)·Rz(ψ)`.

use nalgebra::{Matrix3, Rotation3, Vector3};

/// 3-2-1 Euler angles of a `R_child_parent` rotation, radians.
#[derive(Clone, Copy, Debug, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Euler321 {
    /// Yaw ψ about Z, radians, positive turns the child's X axis to the right.
    pub yaw_rad: f64,
    /// Pitch θ about the new Y, radians, positive raises the child's X axis.
    pub pitch_rad: f64,
    /// Roll φ about the new X, radians.
    pub roll_rad: f64,
}

impl Euler321 {
    /// Builds from radians.
    pub fn new(yaw_rad: f64, pitch_rad: f64, roll_rad: f64) -> Self {
        Self {
            yaw_rad,
            pitch_rad,
            roll_rad,
        }
    }

    /// Builds from degrees (for the edges: CLI, reports, scenario files).
    pub fn from_degrees(yaw_deg: f64, pitch_deg: f64, roll_deg: f64) -> Self {
        Self::new(
            yaw_deg.to_radians(),
            pitch_deg.to_radians(),
            roll_deg.to_radians(),
        )
    }

    /// `[yaw, pitch, roll]` in degrees.
    pub fn to_degrees(self) -> [f64; 3] {
        [
            self.yaw_rad.to_degrees(),
            self.pitch_rad.to_degrees(),
            self.roll_rad.to_degrees(),
        ]
    }

    /// The rotation `R_child_parent`.
    pub fn to_rotation(self) -> Rotation3<f64> {
        from_euler_321(self.yaw_rad, self.pitch_rad, self.roll_rad)
    }
}

/// `R_child_parent = Rx(roll)·Ry(pitch)·Rz(yaw)` with MODEL.md's frame-rotation matrices.
pub fn from_euler_321(yaw_rad: f64, pitch_rad: f64, roll_rad: f64) -> Rotation3<f64> {
    let (sy, cy) = yaw_rad.sin_cos();
    let (sp, cp) = pitch_rad.sin_cos();
    let (sr, cr) = roll_rad.sin_cos();
    let rz = Matrix3::new(cy, sy, 0.0, -sy, cy, 0.0, 0.0, 0.0, 1.0);
    let ry = Matrix3::new(cp, 0.0, -sp, 0.0, 1.0, 0.0, sp, 0.0, cp);
    let rx = Matrix3::new(1.0, 0.0, 0.0, 0.0, cr, sr, 0.0, -sr, cr);
    Rotation3::from_matrix_unchecked(rx * ry * rz)
}

/// The 3-2-1 angles of `R_child_parent`: ψ = atan2(R01, R00), θ = −asin(R02),
/// φ = atan2(R12, R22).
pub fn to_euler_321(rotation: &Rotation3<f64>) -> Euler321 {
    let m = rotation.matrix();
    Euler321 {
        yaw_rad: m[(0, 1)].atan2(m[(0, 0)]),
        pitch_rad: -m[(0, 2)].clamp(-1.0, 1.0).asin(),
        roll_rad: m[(1, 2)].atan2(m[(2, 2)]),
    }
}

/// Azimuth and elevation of a direction in a forward-right-down frame, radians:
/// az = atan2(y, x), el = atan2(−z, hypot(x, y)).
pub fn azimuth_elevation(v: &Vector3<f64>) -> (f64, f64) {
    (v.y.atan2(v.x), (-v.z).atan2(v.x.hypot(v.y)))
}

/// Wraps an angle difference to (−π, π].
pub fn wrap_pi(angle_rad: f64) -> f64 {
    let wrapped =
        (angle_rad + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
    if wrapped <= -std::f64::consts::PI {
        wrapped + std::f64::consts::TAU
    } else {
        wrapped
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_nalgebra_active_convention_transposed() {
        // nalgebra's from_euler_angles is the active R_parent_child = Rz·Ry·Rx.
        let (y, p, r) = (0.7, -0.3, 1.1);
        let ours = from_euler_321(y, p, r);
        let theirs = Rotation3::from_euler_angles(r, p, y).inverse();
        assert!((ours.matrix() - theirs.matrix()).abs().max() < 1e-15);
    }

    #[test]
    fn round_trips_and_signs_follow_model() {
        let e = Euler321::new(0.4, -0.2, 0.9);
        let back = to_euler_321(&e.to_rotation());
        assert!((back.yaw_rad - e.yaw_rad).abs() < 1e-14);
        assert!((back.pitch_rad - e.pitch_rad).abs() < 1e-14);
        assert!((back.roll_rad - e.roll_rad).abs() < 1e-14);
        // A pod turned 1° right sees a target dead ahead at azimuth −1° (MODEL.md).
        let pod_from_body = from_euler_321(1f64.to_radians(), 0.0, 0.0);
        let (az, _) = azimuth_elevation(&(pod_from_body * Vector3::x()));
        assert!((az + 1f64.to_radians()).abs() < 1e-15);
        // Positive pitch raises the axis: the same target appears lower (negative elevation).
        let pod_from_body = from_euler_321(0.0, 2f64.to_radians(), 0.0);
        let (_, el) = azimuth_elevation(&(pod_from_body * Vector3::x()));
        assert!((el + 2f64.to_radians()).abs() < 1e-15);
    }

    #[test]
    fn wraps_to_half_open_interval() {
        use std::f64::consts::PI;
        assert!((wrap_pi(3.0 * PI) - PI).abs() < 1e-12);
        assert!((wrap_pi(-PI) - PI).abs() < 1e-12);
        assert!((wrap_pi(0.5) - 0.5).abs() < 1e-15);
        assert!((wrap_pi(-2.0 * PI + 0.1) - 0.1).abs() < 1e-12);
    }
}
