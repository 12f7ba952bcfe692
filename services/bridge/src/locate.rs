//! Tracks of the geolocated vehicle, located once its own streams pass their exposure.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use boresight_engine::align::Aligner;
use boresight_engine::compensate::{VehiclePose, geolocate};
use boresight_engine::time_offset::applied_lateness_ns;
use boresight_schemas::{Calibration, Geo, Message, VehicleId};
use nalgebra::Rotation3;

use crate::rotation_of;

/// A track waits at most this long for the streams to pass it, ns.
const LOCATE_WAIT_NS: u64 = 500_000_000;
/// Tracks waiting at most (a stalled attitude stream must not grow the queue), 10 s at 50 Hz.
const LOCATE_MAX_PENDING: usize = 500;

/// Tracks of the geolocated vehicle waiting until its own streams pass their exposure
/// time: the pose and gimbal angles are interpolated there, not taken at arrival (at a
/// 5°/s line-of-sight rate the tracker's 50 ms would be 0.25°, 30 m on the ground).
pub(crate) struct Locator {
    /// The streams of the first gimbal's frame (the vehicle, or its reference vehicle).
    pub(crate) aligner: Aligner,
    /// (exposure ns, pixel), oldest first.
    pub(crate) pending: VecDeque<(u64, [f64; 2])>,
    pub(crate) last_prune: Instant,
    /// The tracked object and its ellipsoidal height, metres.
    pub(crate) target: VehicleId,
    pub(crate) target_alt_m: f64,
}

impl Locator {
    /// Takes one message of the located frame; false if it was a track and the queue is
    /// full (counted as a failed geolocation).
    pub(crate) fn push(&mut self, message: &Message) -> bool {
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
    /// [`LOCATE_WAIT_NS`]) with `calibration` of the located frame: the fixes to publish
    /// and how many tracks could not be located. Without a calibration, tracks are let go.
    pub(crate) fn locate(
        &mut self,
        now_ns: u64,
        calibration: Option<&Calibration>,
    ) -> (Vec<Geo>, u64) {
        let (mut fixes, mut failed) = (Vec::new(), 0);
        let rotation = calibration.map(rotation_of);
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
        if self.last_prune.elapsed() >= Duration::from_secs(1) {
            self.last_prune = Instant::now();
            // Two seconds behind the oldest waiting track: brackets for all of them.
            let oldest = self.pending.front().map_or(now_ns, |(t, _)| *t);
            self.aligner
                .prune_before(oldest.saturating_sub(2_000_000_000));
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
