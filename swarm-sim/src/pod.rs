//! One pod in closed loop, advanced tick by tick: the servo follows the tracker's delayed
//! measurements (or geocoordinates while acquiring), each camera frame is projected and
//! tracked, and the encoders sample the servo's angle.
//!
//! The run is a state machine rather than a loop over the whole flight, so that a
//! stream can advance it only as far as the messages it needs, and it keeps only the last
//! few ticks of gimbal history (the encoders and the frames interpolate between the two
//! ticks around their instant; both are produced as soon as those ticks exist).

use std::collections::VecDeque;

use boresight_schemas::{Gimbal as GimbalMsg, Message, Track, VehicleId};
use nalgebra::{Matrix3, Vector3};
use rand::Rng;
use rand_chacha::ChaCha20Rng;

use crate::camera::{Intrinsics, los_body_m};
use crate::gimbal::{Gimbal, ServoParams};
use crate::kinematics::VehicleModel;
use crate::rotation::{azimuth_elevation, from_euler_321};
use crate::scenario::{PodSpec, TrackStamp, TrackerSpec};
use crate::sensors::{NS_PER_S, Sampler, secs};
use crate::sim::{FrameTruth, TrackerStats, gauss, rng_for};

/// With no tracker output for this long, the pod re-acquires by geocoordinates, s.
const REACQUIRE_S: f64 = 1.0;
/// Ticks of gimbal history kept behind the newest. Frames and encoder samples need the
/// two ticks around their instant, which are at most two behind the newest when they
/// are produced; the margin covers floating-point rounding of `t / tick`.
const HISTORY_KEPT: usize = 16;

/// One tracking interval of a pod, its target resolved to a vehicle index.
pub(crate) struct Segment {
    pub(crate) from_s: f64,
    pub(crate) to_s: f64,
    pub(crate) target_id: VehicleId,
    pub(crate) target: usize,
}

/// The newest ticks of the servo's (yaw, pitch), indexed by tick number.
struct History {
    /// Tick number of `angles[0]`.
    base: usize,
    angles: VecDeque<[f64; 2]>,
    /// Ticks kept: [`HISTORY_KEPT`] plus the encoders' delay.
    kept: usize,
}

impl History {
    /// Number of ticks recorded so far (kept or not).
    fn len(&self) -> usize {
        self.base + self.angles.len()
    }

    fn push(&mut self, angle: [f64; 2]) {
        self.angles.push_back(angle);
        while self.angles.len() > self.kept {
            self.angles.pop_front();
            self.base += 1;
        }
    }

    fn get(&self, tick: usize) -> [f64; 2] {
        // Never below `base` while HISTORY_KEPT holds (see its doc); clamped rather than
        // panicking all the same.
        let i = tick.saturating_sub(self.base).min(self.angles.len() - 1);
        self.angles[i]
    }

    /// The index of the tick at or before `t_s` that interpolation would use given the
    /// history recorded so far (clamped to the last pair of ticks).
    fn floor_index(tick_s: f64, t_s: f64) -> usize {
        (t_s / tick_s).max(0.0).floor() as usize
    }

    /// Angles at `t_s`, linear between ticks, clamped to the recorded span.
    fn interpolate(&self, tick_s: f64, t_s: f64) -> [f64; 2] {
        let x = (t_s / tick_s).max(0.0);
        let k = (x.floor() as usize).min(self.len().saturating_sub(2));
        let f = (x - k as f64).clamp(0.0, 1.0);
        let (a, b) = (self.get(k), self.get(k + 1));
        [a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1])]
    }
}

/// The pod of one vehicle, mid-flight.
pub(crate) struct PodRun {
    /// Index of the carrying vehicle.
    vehicle: usize,
    id: VehicleId,
    tracker: TrackerSpec,
    cam: Intrinsics,
    pod_from_body: Matrix3<f64>,
    lever_arm_body_m: Vector3<f64>,
    /// Tracking intervals in time order (at least one).
    segments: Vec<Segment>,
    tick_s: f64,
    n_ticks: usize,
    /// The last tick integrated (0 before the first).
    k: usize,
    finished: bool,
    gimbal: Gimbal,
    history: History,
    frames: Sampler,
    p_drop: f64,
    p_wrong: f64,
    rng: ChaCha20Rng,
    stats: TrackerStats,
    dropout_until_s: f64,
    wrong_until_s: f64,
    /// Measurements in the tracker's pipeline: (available at, exposure, (az, el)).
    pending: VecDeque<(f64, f64, [f64; 2])>,
    /// Outside tracking windows the pod is slewed by geocoordinates (acquisition),
    /// refreshed every this many ticks.
    handover_every: usize,
    was_tracking: bool,
    was_target: Option<usize>,
    last_command_s: f64,
    encoder: Sampler,
    encoder_rng: ChaCha20Rng,
    encoder_noise_rad: f64,
    /// How long before its stamp an encoder sample's angles are, s.
    encoder_delay_s: f64,
    start_ns: u64,
    latency_ns: u64,
    /// Produced but not yet yielded, each in stamp order.
    pub(crate) tracks: VecDeque<Message>,
    pub(crate) encoders: VecDeque<Message>,
    /// Truth behind every track, when recorded.
    pub(crate) frame_truth: Option<Vec<FrameTruth>>,
}

/// Where the gimbal loop holds the target off the image centre at `t_s`, px (u, v):
/// [`crate::scenario::TrackerSpec::aim_wander_px`].
fn aim_wander_px(tracker: &crate::scenario::TrackerSpec, t_s: f64) -> [f64; 2] {
    let phase = std::f64::consts::TAU * t_s / tracker.aim_wander_period_s;
    [
        tracker.aim_wander_px[0] * phase.sin(),
        tracker.aim_wander_px[1] * (phase / 1.37).sin(),
    ]
}

/// The true intrinsics (what the camera does, not necessarily what the log says).
pub(crate) fn intrinsics(pod: &PodSpec) -> Intrinsics {
    let c = &pod.camera;
    Intrinsics {
        focal_length_m: c.focal_length_m,
        pixel_pitch_m: c.pixel_pitch_m,
        resolution_px: c.resolution_px,
        principal_point_px: c.principal_point_px.unwrap_or([
            (f64::from(c.resolution_px[0]) - 1.0) / 2.0,
            (f64::from(c.resolution_px[1]) - 1.0) / 2.0,
        ]),
    }
}

/// What a pod run needs to know about the flight.
pub(crate) struct Flight<'a> {
    pub(crate) models: &'a [VehicleModel],
    pub(crate) tick_s: f64,
    pub(crate) duration_s: f64,
    pub(crate) start_ns: u64,
    pub(crate) end_ns: u64,
    pub(crate) seed: u64,
}

impl PodRun {
    pub(crate) fn new(
        flight: &Flight<'_>,
        vehicle: usize,
        id: &VehicleId,
        pod: &PodSpec,
        segments: Vec<Segment>,
        record_frames: bool,
    ) -> Self {
        let tick = flight.tick_s;
        let tracker = pod.tracker.clone();
        let [my, mp, mr] = pod.mount_deg.map(f64::to_radians);
        let g = &pod.gimbal;
        let params = ServoParams {
            omega_rad_s: std::f64::consts::TAU * g.servo_bandwidth_hz,
            damping: g.servo_damping,
            max_rate_rad_s: g.max_rate_dps.to_radians(),
            yaw_limits_rad: g.yaw_limits_deg.map(f64::to_radians),
            pitch_limits_rad: g.pitch_limits_deg.map(f64::to_radians),
        };
        let frame_dt = 1.0 / pod.camera.frame_rate_hz;
        let history_kept = HISTORY_KEPT + (g.delay_s / tick).ceil() as usize;
        let mut run = Self {
            vehicle,
            id: id.clone(),
            cam: intrinsics(pod),
            pod_from_body: from_euler_321(my, mp, mr),
            lever_arm_body_m: Vector3::from(pod.lever_arm_m),
            segments,
            tick_s: tick,
            n_ticks: (flight.duration_s / tick).ceil() as usize + 1,
            k: 0,
            finished: false,
            gimbal: Gimbal::new(params, [0.0, 0.0]),
            history: History {
                base: 0,
                angles: VecDeque::with_capacity(history_kept + 1),
                kept: history_kept,
            },
            frames: Sampler::new(pod.camera.frame_rate_hz, pod.camera.phase_s, flight.end_ns),
            p_drop: 1.0 - (-tracker.dropout_rate_hz * frame_dt).exp(),
            p_wrong: 1.0 - (-tracker.wrong_lock_rate_hz * frame_dt).exp(),
            rng: rng_for(flight.seed, id.as_str(), "tracker"),
            stats: TrackerStats::default(),
            dropout_until_s: f64::NEG_INFINITY,
            wrong_until_s: f64::NEG_INFINITY,
            pending: VecDeque::new(),
            handover_every: ((0.01 / tick).round() as usize).max(1),
            was_tracking: false,
            was_target: None,
            last_command_s: 0.0,
            encoder: Sampler::new(pod.gimbal.rate_hz, pod.gimbal.phase_s, flight.end_ns),
            encoder_rng: rng_for(flight.seed, id.as_str(), "encoder"),
            encoder_noise_rad: pod.gimbal.noise_deg.to_radians(),
            encoder_delay_s: pod.gimbal.delay_s,
            start_ns: flight.start_ns,
            latency_ns: (tracker.latency_s * NS_PER_S).round() as u64,
            tracker,
            tracks: VecDeque::new(),
            encoders: VecDeque::new(),
            frame_truth: record_frames.then(Vec::new),
        };
        // At rest, pointing at the first target by its geocoordinates.
        let (dir0, _) = run.true_direction(flight.models, run.pointing(0.0), 0.0);
        let (az0, el0) = azimuth_elevation(&dir0);
        run.gimbal = Gimbal::new(params, [az0, el0]);
        run.history.push(run.gimbal.angle_rad());
        run
    }

    /// The tracker's statistics so far.
    pub(crate) fn stats(&self) -> &TrackerStats {
        &self.stats
    }

    /// The segment being tracked at `t_s`, if any (the earlier one where two touch).
    fn active(&self, t_s: f64) -> Option<usize> {
        self.segments
            .iter()
            .position(|s| t_s >= s.from_s && t_s <= s.to_s)
    }

    /// The segment whose target the pod points at: the active one, else the next one
    /// (acquisition by geocoordinates before it starts), else the last.
    fn pointing(&self, t_s: f64) -> usize {
        self.active(t_s)
            .or_else(|| self.segments.iter().position(|s| s.from_s > t_s))
            .unwrap_or(self.segments.len() - 1)
    }

    /// True pod-frame line of sight to the target of `segment` at `t_s`, and its length.
    fn true_direction(
        &self,
        models: &[VehicleModel],
        segment: usize,
        t_s: f64,
    ) -> (Vector3<f64>, f64) {
        let own = models[self.vehicle].pose(t_s);
        let target = models[self.segments[segment].target].geodetic(t_s);
        let los = los_body_m(
            &own.geodetic,
            &own.body_from_ned,
            &self.lever_arm_body_m,
            &target,
        );
        (self.pod_from_body * los, los.norm())
    }

    /// True pod-frame line of sight (unit) to a decoy at `offset_m` (local north, east,
    /// up) from the target of `segment` at `t_s`.
    fn decoy_direction(
        &self,
        models: &[VehicleModel],
        segment: usize,
        t_s: f64,
        offset_m: &[f64; 3],
    ) -> Vector3<f64> {
        let own = models[self.vehicle].pose(t_s);
        let target = models[self.segments[segment].target].geodetic(t_s);
        let ned = Vector3::new(offset_m[0], offset_m[1], -offset_m[2]);
        let ecef = target.to_ecef()
            + crate::geodesy::ned_from_ecef(target.lat_rad, target.lon_rad).transpose() * ned;
        let decoy = crate::geodesy::Geodetic::from_ecef(&ecef);
        let los = los_body_m(
            &own.geodetic,
            &own.body_from_ned,
            &self.lever_arm_body_m,
            &decoy,
        );
        (self.pod_from_body * los).normalize()
    }

    /// Whether nothing more will be produced (queues may still hold messages).
    pub(crate) fn is_exhausted(&self) -> bool {
        self.finished || (self.frames.peek().is_none() && self.encoder.peek().is_none())
    }

    /// Integrates until every track and encoder message with offset < `until_ns` has
    /// been produced into the queues.
    pub(crate) fn advance(&mut self, models: &[VehicleModel], until_ns: u64) {
        while !self.finished {
            let frames_due = self.frames.peek().is_some_and(|o| o < until_ns);
            let encoder_due = self.encoder.peek().is_some_and(|o| o < until_ns);
            if !frames_due && !encoder_due {
                break;
            }
            if self.k < self.n_ticks {
                self.tick(models);
            } else {
                // After the last tick the final angle is recorded once more (the span
                // interpolation is clamped to), and the encoders drain.
                self.history.push(self.gimbal.angle_rad());
                self.finished = true;
                self.sample_encoders();
            }
        }
    }

    /// One servo tick and the frames exposed up to it.
    fn tick(&mut self, models: &[VehicleModel]) {
        self.k += 1;
        let k = self.k;
        let tick = self.tick_s;
        let t = k as f64 * tick;
        let active = self.active(t);
        let tracking = active.is_some();
        let target = active.map(|i| self.segments[i].target);
        // A target switch: the old target's measurements still in the tracker's
        // pipeline no longer steer the pod, which slews to the new target by its
        // geocoordinates (re-acquisition).
        let switched = tracking && self.was_tracking && target != self.was_target;
        if switched {
            self.pending.clear();
        }
        while let Some((avail, exposure, dir)) = self.pending.front().copied() {
            if avail > t - tick {
                break;
            }
            self.gimbal.measure(exposure, dir);
            self.last_command_s = t;
            self.pending.pop_front();
        }
        let lost = tracking && t - self.last_command_s > REACQUIRE_S;
        if (!tracking && (k.is_multiple_of(self.handover_every) || self.was_tracking))
            || lost
            || switched
        {
            self.last_command_s = t;
            let segment = self.pointing(t);
            let (d0, _) = self.true_direction(models, segment, t);
            let (d1, _) = self.true_direction(models, segment, t + 0.05);
            let (a0, e0) = azimuth_elevation(&d0);
            let (a1, e1) = azimuth_elevation(&d1);
            let rate = [crate::rotation::wrap_pi(a1 - a0) / 0.05, (e1 - e0) / 0.05];
            self.gimbal.hand_over(t, [a0, e0], rate);
        }
        self.was_target = target;
        self.was_tracking = tracking;
        self.gimbal.step(t, tick);
        self.history.push(self.gimbal.angle_rad());

        while let Some(offset) = self.frames.peek().filter(|o| secs(*o) <= t) {
            self.frames.next_before(u64::MAX);
            let te = secs(offset);
            if self.active(te).is_some() {
                self.frame(models, offset);
            }
        }
        self.sample_encoders();
    }

    /// One camera frame exposed at `offset` inside a tracking window.
    fn frame(&mut self, models: &[VehicleModel], offset: u64) {
        let te = secs(offset);
        self.stats.frames += 1;
        let [gy, gp] = self.history.interpolate(self.tick_s, te);
        let cam_from_pod = from_euler_321(gy, gp, 0.0);
        let Some(segment) = self.active(te) else {
            return;
        };
        let (dir_pod, range_m) = self.true_direction(models, segment, te);
        let cam = self.cam;
        let Some(true_pixel) = cam.project(&(cam_from_pod * dir_pod)) else {
            self.stats.out_of_view += 1;
            return;
        };
        let tracker = &self.tracker;
        // Episodes start as Poisson events and last a fixed time.
        if te >= self.dropout_until_s
            && te >= self.wrong_until_s
            && self.rng.random::<f64>() < self.p_drop
        {
            self.dropout_until_s = te + tracker.dropout_duration_s;
        }
        if te < self.dropout_until_s {
            self.stats.dropped += 1;
            return;
        }
        if te >= self.wrong_until_s && self.rng.random::<f64>() < self.p_wrong {
            self.wrong_until_s = te + tracker.wrong_lock_duration_s;
        }
        let wrong = te < self.wrong_until_s
            || tracker
                .wrong_lock_windows_s
                .iter()
                .any(|w| te >= w[0] && te <= w[1]);
        let mut pixel = true_pixel;
        if wrong {
            match tracker.decoy_offset_m {
                Some(offset) => {
                    let decoy = self.decoy_direction(models, segment, te, &offset);
                    let Some(decoy_pixel) = cam.project(&(cam_from_pod * decoy)) else {
                        self.stats.out_of_view += 1;
                        return;
                    };
                    pixel = decoy_pixel;
                }
                None => {
                    pixel[0] += tracker.wrong_lock_offset_px[0];
                    pixel[1] += tracker.wrong_lock_offset_px[1];
                }
            }
        }
        if tracker.pixel_noise_px > 0.0 {
            pixel[0] += tracker.pixel_noise_px * gauss(&mut self.rng);
            pixel[1] += tracker.pixel_noise_px * gauss(&mut self.rng);
        }
        if !cam.contains(pixel) {
            self.stats.out_of_view += 1;
            return;
        }
        let stamp_ns = match tracker.stamp {
            TrackStamp::Exposure => self.start_ns + offset,
            TrackStamp::Output => self.start_ns + offset + self.latency_ns,
        };
        let latency_s = tracker.latency_s;
        let target = &self.segments[segment].target_id;
        self.tracks.push_back(Message::Track(Track {
            vehicle: self.id.clone(),
            stamp_ns,
            target: target.clone(),
            pixel,
        }));
        self.stats.tracked += 1;
        if wrong {
            self.stats.wrong_lock += 1;
        }
        if let Some(frames) = &mut self.frame_truth {
            frames.push(FrameTruth {
                vehicle: self.id.to_string(),
                exposure_ns: self.start_ns + offset,
                stamp_ns,
                target: target.to_string(),
                true_pixel,
                range_m,
                wrong_lock: wrong,
            });
        }
        // The controller gets the measurement after the tracker's latency, and converts
        // it with the encoder angles of the frame. It aims at the point `aim_wander_px`
        // from the target, so that the target sits that far off the image centre.
        let wander = aim_wander_px(&self.tracker, te);
        let aim = [pixel[0] - wander[0], pixel[1] - wander[1]];
        let measured_pod = cam_from_pod.transpose() * cam.ray(aim);
        let (az, el) = azimuth_elevation(&measured_pod);
        self.pending.push_back((te + latency_s, te, [az, el]));
    }

    /// Encoder samples whose two surrounding ticks exist (all of them once finished).
    fn sample_encoders(&mut self) {
        while let Some(offset) = self.encoder.peek() {
            // A delayed encoder shows, under its stamp, the angles of `delay_s` before.
            let t = (secs(offset) - self.encoder_delay_s).max(0.0);
            if !self.finished && History::floor_index(self.tick_s, t) + 2 > self.history.len() {
                break;
            }
            self.encoder.next_before(u64::MAX);
            let [mut yaw, mut pitch] = self.history.interpolate(self.tick_s, t);
            let mut roll = 0.0;
            let noise = self.encoder_noise_rad;
            if noise > 0.0 {
                yaw += noise * gauss(&mut self.encoder_rng);
                pitch += noise * gauss(&mut self.encoder_rng);
                roll += noise * gauss(&mut self.encoder_rng);
            }
            self.encoders.push_back(Message::Gimbal(GimbalMsg {
                vehicle: self.id.clone(),
                stamp_ns: self.start_ns + offset,
                yaw_rad: yaw,
                pitch_rad: pitch,
                roll_rad: roll,
            }));
        }
    }
}
