//! Locating a tracked target of known height from the compensated line of sight, frame by
//! frame, as a vehicle's streams arrive: what the bridge publishes as target fixes and
//! what the geolocation experiment measures against the simulator's truth.
//!
//! A track waits until the vehicle's own streams pass its exposure, so the pose and the
//! gimbal angles are interpolated there rather than taken at arrival (at a 5°/s
//! line-of-sight rate the tracker's 50 ms would be 0.25°, 30 m on the ground at 7 km).
//!
//! # Examples
//!
//! ```
//! use boresight_engine::align::{Aligner, SyncConfig};
//! use boresight_engine::locate::Locator;
//! use boresight_schemas::VehicleId;
//!
//! let uav = VehicleId::new("uav-1").expect("a valid id");
//! let car = VehicleId::new("car-1").expect("a valid id");
//! let mut locator = Locator::new(Aligner::new(uav, SyncConfig::default()), car, 520.0);
//! // Feed it the vehicle's messages with `push`; then, with the calibration in force,
//! // `locate(now_ns, Some(&calibration))` returns the fixes of the tracks that are ready.
//! let (fixes, failed) = locator.locate(0, None);
//! assert!(fixes.is_empty() && failed == 0);
//! ```

use std::collections::VecDeque;

use boresight_schemas::{Calibration, Geo, Message, VehicleId};
use nalgebra::{Quaternion, Rotation3, UnitQuaternion};

use crate::align::Aligner;
use crate::compensate::{VehiclePose, geolocate};
use crate::time_offset::applied_lateness_ns;

/// A track waits at most this long (stream time) for the streams to pass it, ns.
pub const LOCATE_WAIT_NS: u64 = 500_000_000;
/// Tracks waiting at most (a stalled attitude stream must not grow the queue), 10 s at 50 Hz.
pub const LOCATE_MAX_PENDING: usize = 500;
/// Streams are pruned this often, ns.
const PRUNE_EVERY_NS: u64 = 1_000_000_000;
/// Streams are kept this far behind the oldest waiting track (brackets and rate
/// baselines for all of them), ns.
const KEEP_BEHIND_NS: u64 = 2_000_000_000;

/// `pod_from_body` of a calibration.
pub fn pod_from_body(calibration: &Calibration) -> Rotation3<f64> {
    let [w, x, y, z] = calibration.pod_from_body_wxyz;
    UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z)).to_rotation_matrix()
}

/// The tracks of one vehicle (the one whose streams the aligner holds), located at a
/// known ellipsoidal height once its streams pass their exposure.
pub struct Locator {
    aligner: Aligner,
    /// (stamp ns, pixel), oldest first.
    pending: VecDeque<(u64, [f64; 2])>,
    last_prune_ns: u64,
    target: VehicleId,
    target_alt_m: f64,
}

impl Locator {
    /// Locates `target`'s tracks at ellipsoidal height `target_alt_m` with the streams
    /// `aligner` is given.
    pub fn new(aligner: Aligner, target: VehicleId, target_alt_m: f64) -> Self {
        Self {
            aligner,
            pending: VecDeque::new(),
            last_prune_ns: 0,
            target,
            target_alt_m,
        }
    }

    /// The vehicle whose tracks are located.
    pub fn vehicle(&self) -> &VehicleId {
        self.aligner.vehicle()
    }

    /// Takes one message of the located vehicle; false if it was a track and the queue is
    /// full (a failed geolocation to count).
    pub fn push(&mut self, message: &Message) -> bool {
        match message {
            Message::Track(t) if self.pending.len() < LOCATE_MAX_PENDING => {
                self.pending.push_back((t.stamp_ns, t.pixel));
                true
            }
            Message::Track(_) => false,
            other => {
                self.aligner.push(other);
                true
            }
        }
    }

    /// Locates the tracks whose exposure the streams have passed (or that waited
    /// [`LOCATE_WAIT_NS`] by `now_ns`) with `calibration`: the fixes, and how many tracks
    /// could not be located. Without a calibration, tracks are let go.
    pub fn locate(&mut self, now_ns: u64, calibration: Option<&Calibration>) -> (Vec<Geo>, u64) {
        let (mut fixes, mut failed) = (Vec::new(), 0);
        let rotation = calibration.map(pod_from_body);
        // The stream offsets the calibration found, as its calibrator aligns with them: a
        // track describes its stamp less the tracker's, the gimbal is read at the gimbal's.
        let [track_late_ns, gimbal_late_ns] = calibration
            .and_then(|c| c.time_offsets_s.as_ref())
            .map_or([0; 2], applied_lateness_ns);
        self.aligner.set_gimbal_late_ns(gimbal_late_ns);
        while let Some(&(stamp_ns, pixel)) = self.pending.front() {
            let instant_ns = stamp_ns.saturating_add_signed(-track_late_ns);
            if !self.aligner.own_ready(instant_ns)
                && now_ns.saturating_sub(instant_ns) < LOCATE_WAIT_NS
            {
                break;
            }
            self.pending.pop_front();
            let Some(rotation) = rotation.as_ref() else {
                continue;
            };
            match self.locate_one(rotation, instant_ns, pixel) {
                Some(geo) if Message::Geo(geo.clone()).validate().is_ok() => fixes.push(geo),
                Some(_) => {}
                None => failed += 1,
            }
        }
        if now_ns.saturating_sub(self.last_prune_ns) >= PRUNE_EVERY_NS {
            self.last_prune_ns = now_ns;
            let oldest = self.pending.front().map_or(now_ns, |(t, _)| *t);
            self.aligner
                .prune_before(oldest.saturating_sub(KEEP_BEHIND_NS));
        }
        (fixes, failed)
    }

    fn locate_one(
        &mut self,
        pod_from_body: &Rotation3<f64>,
        stamp_ns: u64,
        pixel: [f64; 2],
    ) -> Option<Geo> {
        let own = self.aligner.own_at(stamp_ns).ok()?;
        let pose = VehiclePose {
            antenna: own.own,
            body_from_ned: own.body_from_ned,
            lever_arm_body_m: own.lever_arm_body_m,
        };
        let p = geolocate(
            pod_from_body,
            &pose,
            &own.cam_from_pod,
            &own.camera,
            pixel,
            self.target_alt_m,
        )
        .ok()?;
        Some(Geo {
            vehicle: self.target.clone(),
            stamp_ns,
            lat_deg: p.lat_rad.to_degrees(),
            lon_deg: p.lon_rad.to_degrees(),
            alt_m: p.alt_m,
            vel_ned_mps: None,
            h_acc_m: None,
            v_acc_m: None,
        })
    }
}
