//! From boresight's frames (MODEL.md: body FRD, `pod_from_body` = `R_pod_body`, GNSS
//! time) to ROS's (REP-103: base_link x forward, y left, z up; REP-105 tf semantics;
//! ROS time is UTC).

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

/// `C = diag(1, −1, −1)`: FRD ↔ FLU (forward stays, right ↔ left, down ↔ up). It is its
/// own inverse.
fn c() -> Matrix3<f64> {
    Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0))
}

/// A rotation between two FRD frames expressed between the same frames' FLU
/// counterparts: `C · R · C`.
pub fn frd_to_flu(rotation_frd: &Rotation3<f64>) -> Rotation3<f64> {
    // C·R·C is proper (det C² = 1) and orthogonal, so no renormalisation is needed.
    Rotation3::from_matrix_unchecked(c() * rotation_frd.matrix() * c())
}

/// The inverse of [`frd_to_flu`] (the same conjugation, C being its own inverse).
pub fn flu_to_frd(rotation_flu: &Rotation3<f64>) -> Rotation3<f64> {
    Rotation3::from_matrix_unchecked(c() * rotation_flu.matrix() * c())
}

/// A vector in FRD axes in the corresponding FLU axes.
pub fn vector_frd_to_flu(v_frd: &Vector3<f64>) -> Vector3<f64> {
    Vector3::new(v_frd.x, -v_frd.y, -v_frd.z)
}

/// The tf rotation from `<vehicle>/base_link` to `<vehicle>/pod_mount`: the pod mount's
/// orientation in base_link, i.e. `R_base_link_pod_mount = C · pod_from_bodyᵀ · C` (a tf
/// is the child's pose in the parent, the rotation taking child coordinates to parent
/// coordinates).
pub fn pod_mount_in_base_link(pod_from_body: &UnitQuaternion<f64>) -> UnitQuaternion<f64> {
    let body_from_pod = pod_from_body.inverse().to_rotation_matrix();
    UnitQuaternion::from_rotation_matrix(&frd_to_flu(&body_from_pod))
}

/// Back from a tf rotation to `pod_from_body` (FRD).
pub fn pod_from_body_of(pod_mount_in_base_link: &UnitQuaternion<f64>) -> UnitQuaternion<f64> {
    let body_from_pod = flu_to_frd(&pod_mount_in_base_link.to_rotation_matrix());
    UnitQuaternion::from_rotation_matrix(&body_from_pod).inverse()
}

/// GNSS (GPS) time runs ahead of UTC by the leap seconds since 1980: 18 s since
/// 2017-01-01 (IERS Bulletin C announces none since). `boresight_inputs::clock` holds the
/// whole table for older files; a live calibration is always after 2017.
pub const GNSS_MINUS_UTC_NS: u64 = 18_000_000_000;

/// UTC ns since the Unix epoch of a GNSS stamp: `UTC = GNSS − 18 s`; `None` before the
/// epoch.
pub fn gnss_to_utc_ns(gnss_ns: u64) -> Option<u64> {
    gnss_ns.checked_sub(GNSS_MINUS_UTC_NS)
}

/// GNSS ns of a UTC stamp: `GNSS = UTC + 18 s`; `None` past u64.
pub fn utc_to_gnss_ns(utc_ns: u64) -> Option<u64> {
    utc_ns.checked_add(GNSS_MINUS_UTC_NS)
}

/// ROS time (`builtin_interfaces/msg/Time`) of UTC ns; `None` past 2038 (i32 seconds).
pub fn ros_time(utc_ns: u64) -> Option<crate::cdr::Time> {
    let sec = i32::try_from(utc_ns / 1_000_000_000).ok()?;
    // The remainder is below 10⁹, so it fits in u32.
    let nanosec = (utc_ns % 1_000_000_000) as u32;
    Some(crate::cdr::Time { sec, nanosec })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// MODEL.md's frame rotation about Z: `Rz(ψ) = [[c, s, 0], [−s, c, 0], [0, 0, 1]]`.
    fn rz_frame(psi: f64) -> Rotation3<f64> {
        let (s, c) = psi.sin_cos();
        Rotation3::from_matrix_unchecked(Matrix3::new(c, s, 0.0, -s, c, 0.0, 0.0, 0.0, 1.0))
    }

    /// A pod turned 2° to the right (MODEL.md: e_yaw = +2°, `R_pod_body = Rz(+2°)`).
    /// By hand: the pod's forward axis in body FRD is column 0 of `R_pod_bodyᵀ` =
    /// (cos 2°, sin 2°, 0), forward and to the right. In FLU that is (cos 2°, −sin 2°, 0):
    /// base_link's y points left, so "right" is −y, and the pod mount is base_link turned
    /// by −2° about z up. Its quaternion, xyzw, is (0, 0, −sin 1°, cos 1°).
    #[test]
    fn pod_yawed_right_is_a_negative_yaw_about_z_up() {
        let psi = 2f64.to_radians();
        let pod_from_body = UnitQuaternion::from_rotation_matrix(&rz_frame(psi));
        let q = pod_mount_in_base_link(&pod_from_body);
        let want = [
            0.0,
            0.0,
            -(1f64.to_radians()).sin(),
            (1f64.to_radians()).cos(),
        ];
        let got = [q.i, q.j, q.k, q.w];
        let sign = if got[3] < 0.0 { -1.0 } else { 1.0 };
        for (g, w) in got.iter().zip(want) {
            assert!((sign * g - w).abs() < 1e-15, "{got:?} vs {want:?}");
        }
        // And the pod's forward axis seen in base_link.
        let x_pod_in_base = q * Vector3::x();
        assert!((x_pod_in_base - Vector3::new(psi.cos(), -psi.sin(), 0.0)).norm() < 1e-15);
    }

    /// Pitch up is positive in FRD (MODEL.md); in FLU a nose-up rotation is negative
    /// about y (y left: right-handed about y left turns x toward −z, i.e. down).
    #[test]
    fn pod_pitched_up_is_a_negative_rotation_about_y_left() {
        let theta = 3f64.to_radians();
        let (s, c) = theta.sin_cos();
        // MODEL.md's Ry(θ) = [[c, 0, −s], [0, 1, 0], [s, 0, c]].
        let ry =
            Rotation3::from_matrix_unchecked(Matrix3::new(c, 0.0, -s, 0.0, 1.0, 0.0, s, 0.0, c));
        let q = pod_mount_in_base_link(&UnitQuaternion::from_rotation_matrix(&ry));
        // Pod forward in FRD: (c, 0, −s) — up is −z (down). In FLU: (c, 0, +s), up.
        let x = q * Vector3::x();
        assert!((x - Vector3::new(c, 0.0, s)).norm() < 1e-15);
        let (axis, angle) = q.axis_angle().unwrap();
        assert!((angle - theta).abs() < 1e-12);
        assert!((axis.into_inner() - Vector3::new(0.0, -1.0, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn frd_to_flu_and_back_are_inverse() {
        let r = Rotation3::from_euler_angles(0.3, -0.2, 1.1);
        let flu = frd_to_flu(&r);
        assert!((flu_to_frd(&flu).matrix() - r.matrix()).norm() < 1e-15);
        // A vector rotated in FRD then mapped equals mapped then rotated in FLU.
        let v = Vector3::new(1.0, 2.0, 3.0);
        let a = vector_frd_to_flu(&(r * v));
        let b = flu * vector_frd_to_flu(&v);
        assert!((a - b).norm() < 1e-14);
        let q = UnitQuaternion::from_euler_angles(0.01, 0.02, -0.03);
        assert!(pod_from_body_of(&pod_mount_in_base_link(&q)).angle_to(&q) < 1e-15);
    }

    #[test]
    fn gnss_is_utc_plus_18_s() {
        // 2024-01-01T00:00:00Z is 1 704 067 200 s UTC; GNSS reads 18 s more.
        let utc = 1_704_067_200_000_000_000u64;
        assert_eq!(utc_to_gnss_ns(utc), Some(1_704_067_218_000_000_000));
        assert_eq!(gnss_to_utc_ns(1_704_067_218_000_000_000), Some(utc));
        assert_eq!(gnss_to_utc_ns(17_999_999_999), None);
        assert_eq!(utc_to_gnss_ns(u64::MAX), None);
    }

    #[test]
    fn ros_time_splits_seconds_and_nanoseconds() {
        let t = ros_time(1_704_067_200_123_456_789).unwrap();
        assert_eq!((t.sec, t.nanosec), (1_704_067_200, 123_456_789));
        assert_eq!(ros_time(1u64 << 31 << 30), None);
    }
}
