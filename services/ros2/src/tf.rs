//! `/tf_static`: one `TFMessage` holding every converged vehicle's
//! `<vehicle>/base_link` → `<vehicle>/pod_mount`, and when to send it again.

use std::time::Duration;

use boresight_schemas::VehicleId;
use nalgebra::{UnitQuaternion, Vector3};

use crate::cdr::{Header, TransformStamped};
use crate::frames;

/// One vehicle's mounting, as the calibrator knows it.
#[derive(Clone, Debug, PartialEq)]
pub struct VehicleMount {
    /// The vehicle.
    pub vehicle: VehicleId,
    /// `R_pod_body` (MODEL.md), FRD.
    pub pod_from_body: UnitQuaternion<f64>,
    /// The pod centre from the GNSS antenna (base_link's origin), body FRD axes, metres.
    pub lever_arm_body_m: Vector3<f64>,
    /// The calibration's newest frame, GNSS ns since the Unix epoch.
    pub stamp_gnss_ns: u64,
}

impl VehicleMount {
    /// The mount of a converged calibration (`None` while it is not converged, or when its
    /// quaternion is not finite and non-zero), with the vehicle's lever arm from its
    /// settings.
    pub fn from_calibration(
        calibration: &boresight_schemas::Calibration,
        lever_arm_body_m: Vector3<f64>,
    ) -> Option<Self> {
        let [w, x, y, z] = calibration.pod_from_body_wxyz;
        let q = nalgebra::Quaternion::new(w, x, y, z);
        let norm = q.norm();
        if !calibration.converged || !norm.is_finite() || norm < 0.5 {
            return None;
        }
        Some(Self {
            vehicle: calibration.vehicle.clone(),
            pod_from_body: UnitQuaternion::from_quaternion(q),
            lever_arm_body_m,
            stamp_gnss_ns: calibration.stamp_ns,
        })
    }
}

/// A mount whose stamp cannot be ROS time (before 1970 + 18 s or after 2038).
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("vehicle {0}: stamp {1} ns is outside ROS time")]
pub struct StampOutOfRange(pub VehicleId, pub u64);

/// The transform of one vehicle: parent `<prefix><vehicle>/base_link`, child
/// `<prefix><vehicle>/pod_mount`, rotation `C · pod_from_bodyᵀ · C`, translation the lever
/// arm in FLU, stamp the newest frame in UTC.
pub fn transform(
    frame_prefix: &str,
    m: &VehicleMount,
) -> Result<TransformStamped, StampOutOfRange> {
    let stamp = frames::gnss_to_utc_ns(m.stamp_gnss_ns)
        .and_then(frames::ros_time)
        .ok_or_else(|| StampOutOfRange(m.vehicle.clone(), m.stamp_gnss_ns))?;
    let q = frames::pod_mount_in_base_link(&m.pod_from_body);
    let t = frames::vector_frd_to_flu(&m.lever_arm_body_m);
    Ok(TransformStamped {
        header: Header {
            stamp,
            frame_id: format!("{frame_prefix}{}/base_link", m.vehicle),
        },
        child_frame_id: format!("{frame_prefix}{}/pod_mount", m.vehicle),
        translation_m: [t.x, t.y, t.z],
        rotation_xyzw: [q.i, q.j, q.k, q.w],
    })
}

/// A change smaller than this is not worth a new `/tf_static` (rad).
pub const ROTATION_TOLERANCE_RAD: f64 = 1e-6;
/// Nor a lever-arm change under this (m).
pub const TRANSLATION_TOLERANCE_M: f64 = 1e-3;
/// At most one `/tf_static` per this.
pub const MIN_INTERVAL: Duration = Duration::from_secs(1);

/// Decides when `/tf_static` is sent again: at most once per [`MIN_INTERVAL`], and only
/// when a vehicle appeared, left, or moved by more than the tolerances since the last
/// message sent (stamps alone do not count: a late joiner's tf is the same).
#[derive(Clone, Debug, Default)]
pub struct TfThrottle {
    sent: Option<(Duration, Vec<VehicleMount>)>,
}

impl TfThrottle {
    /// Whether `mounts` (sorted by vehicle) should go out at `now` (any monotonic clock).
    pub fn should_send(&self, now: Duration, mounts: &[VehicleMount]) -> bool {
        match &self.sent {
            None => !mounts.is_empty(),
            Some((at, last)) => now.saturating_sub(*at) >= MIN_INTERVAL && changed(last, mounts),
        }
    }

    /// Records that `mounts` went out at `now`.
    pub fn sent(&mut self, now: Duration, mounts: &[VehicleMount]) {
        self.sent = Some((now, mounts.to_vec()));
    }
}

fn changed(last: &[VehicleMount], now: &[VehicleMount]) -> bool {
    last.len() != now.len()
        || last.iter().zip(now).any(|(a, b)| {
            a.vehicle != b.vehicle
                || a.pod_from_body.angle_to(&b.pod_from_body) > ROTATION_TOLERANCE_RAD
                || (a.lever_arm_body_m - b.lever_arm_body_m).norm() > TRANSLATION_TOLERANCE_M
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mount(v: &str, yaw_rad: f64) -> VehicleMount {
        VehicleMount {
            vehicle: VehicleId::new(v).unwrap(),
            pod_from_body: UnitQuaternion::from_euler_angles(0.0, 0.0, yaw_rad),
            lever_arm_body_m: Vector3::new(0.10, 0.02, 0.15),
            stamp_gnss_ns: 1_704_067_218_500_000_000,
        }
    }

    #[test]
    fn transform_names_frames_converts_lever_arm_and_stamp() {
        let t = transform("swarm/", &mount("uav-1", 0.0)).unwrap();
        assert_eq!(t.header.frame_id, "swarm/uav-1/base_link");
        assert_eq!(t.child_frame_id, "swarm/uav-1/pod_mount");
        // 0.10 forward, 0.02 right, 0.15 down → 0.10 forward, −0.02 left, −0.15 up.
        assert_eq!(t.translation_m, [0.10, -0.02, -0.15]);
        // GNSS 1 704 067 218.5 s is UTC 1 704 067 200.5 s.
        assert_eq!(
            (t.header.stamp.sec, t.header.stamp.nanosec),
            (1_704_067_200, 500_000_000)
        );
        let mut early = mount("uav-1", 0.0);
        early.stamp_gnss_ns = 1;
        assert!(transform("", &early).is_err());
    }

    #[test]
    fn only_converged_calibrations_are_mounts() {
        let mut c = crate::diagnostics::tests::calibration("uav-1");
        c.pod_from_body_wxyz = [0.5f64.cos(), 0.0, 0.0, 0.5f64.sin()];
        let m = VehicleMount::from_calibration(&c, Vector3::zeros()).unwrap();
        assert!((m.pod_from_body.angle() - 1.0).abs() < 1e-12);
        assert_eq!(m.stamp_gnss_ns, c.stamp_ns);
        c.pod_from_body_wxyz = [f64::NAN, 0.0, 0.0, 0.0];
        assert!(VehicleMount::from_calibration(&c, Vector3::zeros()).is_none());
        c.pod_from_body_wxyz = [1.0, 0.0, 0.0, 0.0];
        c.converged = false;
        assert!(VehicleMount::from_calibration(&c, Vector3::zeros()).is_none());
    }

    #[test]
    fn throttle_sends_changes_at_most_once_a_second() {
        let s = Duration::from_secs;
        let mut th = TfThrottle::default();
        assert!(!th.should_send(s(0), &[]));
        let a = vec![mount("uav-1", 0.01)];
        assert!(th.should_send(s(0), &a));
        th.sent(s(0), &a);
        // Changed but too soon; unchanged (within 1e-6 rad) later.
        let moved = vec![mount("uav-1", 0.01 + 1e-5)];
        assert!(!th.should_send(Duration::from_millis(500), &moved));
        assert!(!th.should_send(s(5), &[mount("uav-1", 0.01 + 5e-7)]));
        assert!(th.should_send(s(1), &moved));
        // A new vehicle counts as a change; so does a lever arm moved 2 mm.
        assert!(th.should_send(s(2), &[mount("uav-1", 0.01), mount("uav-2", 0.0)]));
        let mut lever = mount("uav-1", 0.01);
        lever.lever_arm_body_m.x += 0.002;
        assert!(th.should_send(s(2), &[lever]));
        // A newer stamp alone is not.
        let mut restamped = mount("uav-1", 0.01);
        restamped.stamp_gnss_ns += 10_000_000_000;
        assert!(!th.should_send(s(3), &[restamped]));
    }
}
