//! The online calibrator: the offline pipeline's pieces fed one message at a time, with
//! constant memory per vehicle. `boresight serve` wraps it in transports; it does no I/O.
//!
//! Frames wait until their streams have passed them (or a wait limit), then go through
//! the same [`Aligner`], [`build_observation`], [`WahbaAccumulator`] and σ layers as
//! `calibrate`. Outliers: the first `warmup_observations` are gated together, like the
//! offline pipeline does; later frames are gated one by one against the current
//! estimate, with its own σ along the ray added to the frame's. The jackknife uses time
//! blocks that merge pairwise as the mission grows.

use std::collections::{BTreeMap, VecDeque};

use boresight_schemas::fate::{Count, FrameCounts, SampleCounts};
use boresight_schemas::{Calibration, Message, TargetCount, TimeOffsets, Track, VehicleId};

use crate::align::{Aligner, RejectReason};
use crate::calibrate::CalibrationConfig;
use crate::observation::{Observation, build_observation};
use crate::residual::prediction_sigma_rad;
use crate::statistical::StatisticalAccumulator;
use crate::suspect::{SuspectWatch, inconsistent};
use crate::time_offset::{OnlineOffsetFit, StreamOffsets};
use crate::wahba::{BiasSensitivity, Prior, Solution, WahbaAccumulator};

/// Largest offset the online calibrator applies, s (the frames' wait covers it).
pub const MAX_ONLINE_OFFSET_S: f64 = 0.5;

/// Online settings, with documented defaults.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OnlineConfig {
    /// The offline settings the online path shares (alignment, weights, gating, σ).
    /// Not read from the `[online]` table: applications fill it from `[calibration]`.
    #[serde(skip)]
    pub calibration: CalibrationConfig,
    /// Converged when the 1σ of yaw and of pitch are both at or below this, radians
    /// (default 0.05°, the paper's emergency-protocol criterion).
    pub converge_sigma_rad: f64,
    /// Longest a frame waits for its streams to pass it before it is aligned anyway
    /// (and probably rejected), s of stream time (default 1.5: a 1 Hz target plus margin).
    pub frame_wait_s: f64,
    /// Stream history kept for alignment, s (default 10).
    pub history_s: f64,
    /// Fewest observations gated together before streaming gating starts (default 200).
    /// The warm-up set keeps growing (and is gated together again) until the estimate is
    /// observable and its own σ along the newest ray is at most that frame's σ
    /// ([`WARMUP_SETTLED_RATIO`] times it), or until `warmup_max_observations`: gating one
    /// frame at a time against an estimate that is itself uncertain by more than a frame's
    /// noise opens the gate so wide that wrong locks pass (an honest σ is wide this early:
    /// the demo's uav-1 would take in every one of its early wrong-lock frames).
    pub warmup_observations: usize,
    /// Most observations held in the warm-up set (default 1800: 30 s of 60 Hz frames,
    /// ~200 kB).
    pub warmup_max_observations: usize,
    /// Initial duration of a jackknife block, s (default 0.25). Beyond 20 blocks,
    /// neighbours merge pairwise (each twice as long), so a flight of any length has 10–20
    /// blocks: a young flight gets a jackknife too (with 5 s blocks the first 25 s had
    /// fewer than the 5 a jackknife needs, and σ was the white-noise one).
    pub block_s: f64,
    /// Fresh data that disagree with the persisted calibration by more than this many
    /// combined σ on any axis mean the pod moved (default 3).
    pub change_gate_sigma: f64,
    /// Fresh observations needed before judging a change (default 300).
    pub change_min_observations: u64,
    /// The estimate frames are gated against is refreshed every this long, s of stream
    /// time (default 0.5). Stream time, not the caller's clock, so that when and how
    /// often a service calls [`OnlineCalibrator::solve`] never changes the estimate: the
    /// same messages give the same calibration in one process or in a host of a thousand.
    pub gate_refresh_s: f64,
}

impl OnlineConfig {
    /// Refuses an `[online]` setting outside its range, naming its key under `prefix`
    /// (`"online"`). The shared `calibration` part is checked by its own table.
    pub fn validate(
        &self,
        prefix: &str,
    ) -> Result<(), boresight_schemas::settings::InvalidSetting> {
        let t = boresight_schemas::settings::Table::new(prefix);
        t.within(
            "converge_sigma_rad",
            self.converge_sigma_rad,
            1e-9,
            std::f64::consts::PI,
        )?;
        t.non_negative("frame_wait_s", self.frame_wait_s)?;
        t.positive("history_s", self.history_s)?;
        t.at_least("warmup_observations", self.warmup_observations as u64, 3)?;
        t.require(
            "warmup_max_observations",
            self.warmup_max_observations,
            self.warmup_max_observations >= self.warmup_observations,
            "must be at least online.warmup_observations",
        )?;
        t.positive("block_s", self.block_s)?;
        t.within("change_gate_sigma", self.change_gate_sigma, 1.0, 1e6)?;
        t.at_least("change_min_observations", self.change_min_observations, 1)?;
        t.positive("gate_refresh_s", self.gate_refresh_s)
    }
}

impl Default for OnlineConfig {
    fn default() -> Self {
        Self {
            calibration: CalibrationConfig::default(),
            converge_sigma_rad: 0.05f64.to_radians(),
            frame_wait_s: 1.5,
            history_s: 10.0,
            warmup_observations: 200,
            warmup_max_observations: 1800,
            block_s: 0.25,
            change_gate_sigma: 3.0,
            change_min_observations: 300,
            gate_refresh_s: 0.5,
        }
    }
}

const MAX_BLOCKS: usize = 20;

/// The block a frame stamped `stamp_ns` goes into, of a mission's time blocks: a new one
/// every `span_ns` of stream time (`first_span_ns` at first), and beyond `max` blocks
/// neighbours merge pairwise, each twice as long, so that a mission of any length has
/// between `max / 2` and `max` of them (the online jackknives').
#[allow(clippy::too_many_arguments)]
pub(crate) fn time_block<'b, T: Copy + Default>(
    blocks: &'b mut Vec<T>,
    start_ns: &mut u64,
    span_ns: &mut u64,
    stamp_ns: u64,
    first_span_ns: u64,
    max: usize,
    merge: fn(&mut T, &T),
) -> Option<&'b mut T> {
    if *span_ns == 0 {
        *span_ns = first_span_ns.max(1);
    }
    if blocks.is_empty() || stamp_ns >= *start_ns + *span_ns {
        blocks.push(T::default());
        *start_ns = stamp_ns;
        if blocks.len() > max {
            *blocks = blocks
                .chunks(2)
                .map(|pair| {
                    let mut a = pair[0];
                    if let Some(b) = pair.get(1) {
                        merge(&mut a, b);
                    }
                    a
                })
                .collect();
            *span_ns *= 2;
        }
    }
    blocks.last_mut()
}

/// The warm-up set is settled when the estimate's σ along the newest ray is at most this
/// many times that frame's own σ (see [`OnlineConfig::warmup_observations`]).
pub const WARMUP_SETTLED_RATIO: f64 = 3.0;

/// The warm-up set's provisional estimate is refreshed at most this often, s of stream
/// time (each refresh gates the whole set together).
pub const WARMUP_REFRESH_S: f64 = 1.0;

/// The rival replaces the estimate when its precision is this many times the estimate's.
pub const RIVAL_TAKEOVER_RATIO: f64 = 2.0;

/// …and when gating the warm-up set together rejects at most this share of it.
pub const WARMUP_MAX_OUTLIER_SHARE: f64 = 0.1;

/// Everything one estimate is made of: constant size.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Segment {
    acc: WahbaAccumulator,
    sensitivity: BiasSensitivity,
    statistical: StatisticalAccumulator,
    blocks: Vec<WahbaAccumulator>,
    block_start_ns: u64,
    block_span_ns: u64,
    used: u64,
    targets: BTreeMap<VehicleId, u64>,
    newest_ns: u64,
    /// The tracker's and the gimbal's offsets, fitted from these frames.
    #[serde(default)]
    offsets: OnlineOffsetFit,
    /// The lateness `[track, gimbal]`, s, the estimate counts every frame as aligned with
    /// (the calibrator's, [`OnlineCalibrator`]).
    #[serde(default)]
    late_s: [f64; 2],
}

impl Segment {
    fn add(&mut self, obs: &Observation, target: &VehicleId, block_ns: u64) {
        self.acc.add(obs);
        self.offsets.add(obs, &self.acc, block_ns);
        self.sensitivity.add(obs);
        self.statistical.add(obs);
        if let Some(block) = time_block(
            &mut self.blocks,
            &mut self.block_start_ns,
            &mut self.block_span_ns,
            obs.stamp_ns,
            block_ns,
            MAX_BLOCKS,
            WahbaAccumulator::merge,
        ) {
            block.add(obs);
        }
        self.used += 1;
        *self.targets.entry(target.clone()).or_default() += 1;
        self.newest_ns = self.newest_ns.max(obs.stamp_ns);
    }

    fn solve(&self, config: &CalibrationConfig, prior: &Prior) -> Option<Solution> {
        self.solve_layers(config, prior, true)
    }

    /// The solution with its σ layers; without the jackknife's inflation (`jackknife =
    /// false`) for gating: the jackknife grows when wrong frames get in, and a gate that
    /// widened with it would let in more of them.
    fn solve_layers(
        &self,
        config: &CalibrationConfig,
        prior: &Prior,
        jackknife: bool,
    ) -> Option<Solution> {
        // Every frame counted as aligned with the offsets in force (the frames taken in
        // before they were known, moved to first order).
        let acc = self.acc.with_b_added(&self.offsets.b_shift(self.late_s));
        let mut solution = acc.solve(&config.solve, prior).ok()?;
        if jackknife {
            let kappa = crate::calibrate::jackknife_kappa(&self.blocks, &solution, config, prior);
            solution.inflate(kappa, prior);
        }
        if config.consider_gnss_bias {
            let consider = config.gnss_error_persistence.covariance(
                &self.sensitivity,
                &self.acc.information(),
                solution.held_axis_body.as_ref(),
            );
            solution.add_covariance(&consider);
        }
        Some(solution)
    }
}

/// A segment with its own outlier gate: a warm-up set gated together (as offline), then
/// frame-by-frame gating against its own latest solution.
#[derive(Clone, Debug, Default)]
struct Gated {
    segment: Segment,
    latest: Option<Solution>,
    warmup: Vec<(Observation, VehicleId)>,
    /// Stream time at which `latest` (or, during the warm-up, `provisional`) is next
    /// refreshed.
    refresh_at_ns: u64,
    /// During the warm-up: the estimate of the warm-up set gated together, refreshed on
    /// the gate's schedule.
    provisional: Option<Solution>,
    /// The warm-up set's estimate is good enough to gate frames one by one.
    settled: bool,
    /// Size of the warm-up set at the last refresh of `provisional`.
    refreshed_len: usize,
    /// Observations `provisional` rests on (the accumulated ones and the warm-up set's
    /// that its gate kept), and the newest one's stamp.
    provisional_used: u64,
    provisional_newest_ns: u64,
}

/// What a gate did with an observation.
enum Offer {
    Added,
    Buffered,
    Outlier,
}

impl Gated {
    fn from_segment(segment: Segment, config: &OnlineConfig, prior: &Prior) -> Self {
        let latest = segment.solve(&config.calibration, prior);
        Self {
            segment,
            latest,
            warmup: Vec::new(),
            refresh_at_ns: 0,
            provisional: None,
            settled: false,
            refreshed_len: 0,
            provisional_used: 0,
            provisional_newest_ns: 0,
        }
    }

    /// What the estimate rests on: its frames' weights (accumulated and in the warm-up
    /// set) over its unit-weight variance (at least 1). 0 without an estimate.
    fn precision(&self) -> f64 {
        let Some(uw) = self
            .latest
            .or(self.provisional)
            .map(|s| s.unit_weight_sigma.max(1.0))
        else {
            return 0.0;
        };
        let waiting: f64 = self.warmup.iter().map(|(o, _)| o.weight).sum();
        (self.segment.acc.sum_w() + waiting) / (uw * uw)
    }

    /// Whether the warm-up set should now be gated together for good.
    fn warmup_done(&self, config: &OnlineConfig) -> bool {
        let n = self.warmup.len();
        n >= config.warmup_observations
            && (self.settled
                || n >= config
                    .warmup_max_observations
                    .max(config.warmup_observations))
    }

    /// Re-gates the warm-up set (without consuming it) and judges whether it is settled.
    fn refresh_provisional(&mut self, config: &OnlineConfig, prior: &Prior) {
        if self.warmup.len() < config.calibration.min_observations.max(2) {
            return;
        }
        let mut trial = Gated {
            segment: self.segment.clone(),
            warmup: self.warmup.clone(),
            ..Gated::default()
        };
        let rejected: Count = trial.flush_warmup(config, prior).values().sum();
        let solution = trial.segment.solve(&config.calibration, prior);
        // Many outliers mean wrong frames that agree with each other (a decoy followed for
        // seconds) may be competing with the right ones: keep gating them together until
        // the geometry has changed enough to tell them apart (or the cap).
        let contested = rejected as f64 > WARMUP_MAX_OUTLIER_SHARE * self.warmup.len() as f64;
        self.settled = match (&solution, self.warmup.last()) {
            (Some(s), Some((newest, _))) if s.observable && !contested => {
                // The frame's σ from its weight alone, not scaled by the estimate's
                // unit-weight σ: an estimate that took in a decoy and the target together has
                // a large one, which would make its own uncertainty look small beside it.
                let own = 1.0 / newest.weight.sqrt();
                prediction_sigma_rad(&newest.l_body, &s.covariance_body_rad2)
                    <= WARMUP_SETTLED_RATIO * own
            }
            _ => false,
        };
        self.provisional = solution;
        self.provisional_used = trial.segment.used;
        self.provisional_newest_ns = trial.segment.newest_ns;
    }

    /// Whether [`Self::solve`] gives the warm-up set's provisional estimate.
    fn provisional_in_use(&self) -> bool {
        self.latest.is_none() && !self.warmup.is_empty() && self.provisional.is_some()
    }

    /// Observations in the estimate [`Self::solve`] gives.
    fn used(&self) -> u64 {
        if self.provisional_in_use() {
            self.provisional_used
        } else {
            self.segment.used
        }
    }

    /// Exposure time of the newest frame in the estimate [`Self::solve`] gives, ns.
    fn newest_ns(&self) -> u64 {
        if self.provisional_in_use() {
            self.provisional_newest_ns
        } else {
            self.segment.newest_ns
        }
    }

    fn offer(
        &mut self,
        obs: Observation,
        target: &VehicleId,
        config: &OnlineConfig,
        prior: &Prior,
    ) -> Offer {
        if self.latest.is_some() && obs.stamp_ns >= self.refresh_at_ns {
            if let Some(fresh) = self.segment.solve_layers(&config.calibration, prior, false) {
                self.latest = Some(fresh);
            }
            self.refresh_at_ns = obs.stamp_ns + (config.gate_refresh_s.max(0.0) * 1e9) as u64;
        }
        let Some(solution) = &self.latest else {
            let stamp_ns = obs.stamp_ns;
            self.warmup.push((obs, target.clone()));
            // Each refresh re-gates the whole warm-up set: at most once a second, and only
            // once the set has grown by a quarter (a handful of refreshes in all, so the
            // warm-up costs O(n log n), not O(n²)).
            let grown = self.warmup.len() >= self.refreshed_len + (self.refreshed_len / 4).max(1);
            if stamp_ns >= self.refresh_at_ns && grown {
                self.refresh_provisional(config, prior);
                self.refreshed_len = self.warmup.len();
                self.refresh_at_ns =
                    stamp_ns + (config.gate_refresh_s.max(WARMUP_REFRESH_S) * 1e9) as u64;
            }
            return Offer::Buffered;
        };
        if !solution.observable {
            // An axis is held at the prior, not known: frames from a new geometry (a
            // new target, a turn) would look like outliers and be thrown away exactly
            // when they make the axis observable.
            self.segment.add(&obs, target, block_ns(config));
            return Offer::Added;
        }
        if Self::judge(solution, &obs, config) == Some(true) {
            return Offer::Outlier;
        }
        self.segment.add(&obs, target, block_ns(config));
        Offer::Added
    }

    /// Whether `obs` is an outlier for `solution` (`None`: not judged, an axis is held).
    /// The innovation's σ: the frame's own (scaled by the unit-weight σ, the scale the
    /// offline gate estimates robustly, and never below the weights' own, as there) and
    /// the estimate's along the ray, in quadrature.
    fn judge(solution: &Solution, obs: &Observation, config: &OnlineConfig) -> Option<bool> {
        let cal = &config.calibration;
        solution
            .observable
            .then(|| inconsistent(obs, solution, cal.outlier_gate_sigma, cal.outlier_floor_rad).1)
    }

    /// Gates the warm-up set together and accumulates it; returns rejections by reason.
    fn flush_warmup(&mut self, config: &OnlineConfig, prior: &Prior) -> FrameCounts {
        let warmup = std::mem::take(&mut self.warmup);
        let mut rejected = FrameCounts::new();
        let tagged: Vec<(Observation, &VehicleId)> = warmup.iter().map(|(o, t)| (*o, t)).collect();
        match crate::calibrate::solve_with_gating_held(
            &tagged,
            &config.calibration,
            prior,
            &mut rejected,
        ) {
            Ok((solution, kept)) => {
                let newest_ns = kept.iter().map(|(o, _)| o.stamp_ns).max().unwrap_or(0);
                for (obs, target) in kept {
                    self.segment.add(&obs, target, block_ns(config));
                }
                self.latest = Some(solution);
                self.refresh_at_ns = newest_ns + (config.gate_refresh_s.max(0.0) * 1e9) as u64;
                self.provisional = None;
            }
            // Too degenerate to gate yet (e.g. all frames at one instant): keep them.
            Err(_) => {
                for (obs, target) in &warmup {
                    self.segment.add(obs, target, block_ns(config));
                }
            }
        }
        rejected
    }

    /// The estimate now, changing nothing: before the warm-up set is gated for good, the
    /// provisional estimate of the warm-up set gated together (refreshed on the gate's
    /// stream-time schedule, so how often a service solves never changes it).
    fn solve(&self, config: &OnlineConfig, prior: &Prior) -> Option<Solution> {
        if self.latest.is_none() && !self.warmup.is_empty() {
            return self.provisional;
        }
        self.segment.solve(&config.calibration, prior)
    }
}

fn block_ns(config: &OnlineConfig) -> u64 {
    (config.block_s * 1e9) as u64
}

/// A calibration persisted across restarts.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PersistedState {
    /// Format version of this file.
    pub version: u32,
    /// The vehicle.
    pub vehicle: VehicleId,
    /// The accumulated estimate.
    pub segment: Segment,
    /// Frames rejected, by reason.
    pub rejected: FrameCounts,
    /// The last published calibration.
    pub calibration: Option<Calibration>,
}

impl PersistedState {
    /// Observations in the persisted estimate.
    pub fn segment_used(&self) -> u64 {
        self.segment.used
    }
}

/// Version of [`PersistedState`] this build writes.
pub const PERSISTED_VERSION: u32 = 1;

/// What happened to a pushed message.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pushed {
    /// Kept (a stream sample, or a frame queued).
    Kept,
    /// Not this calibrator's business (another vehicle's non-geo message).
    Ignored,
}

/// The per-vehicle online calibrator.
#[derive(Clone, Debug)]
pub struct OnlineCalibrator {
    vehicle: VehicleId,
    config: OnlineConfig,
    prior: Prior,
    aligner: Aligner,
    pending: VecDeque<Track>,
    total: Gated,
    /// The frames `total`'s gate rejects, gated on their own: a rival hypothesis. When
    /// the first frames are dominated by wrong ones that agree with each other (a decoy
    /// followed for seconds), `total` can start on the wrong object and reject the right
    /// one from then on; the rejected right frames agree with each other and outgrow it,
    /// and the two swap (checked on the gate's stream-time schedule).
    rival: Gated,
    /// Data since this process started, gated on its own, when resumed from a persisted
    /// state: after a re-mount the old estimate would gate every new frame out.
    fresh: Option<Gated>,
    persisted: Option<Calibration>,
    rejected: FrameCounts,
    change_detected: bool,
    /// Stream time of the next change check (on the gate's schedule, not the caller's).
    change_check_at_ns: u64,
    /// Stream time of the next comparison of `total` with `rival`.
    rival_check_at_ns: u64,
    /// How often `rival` has taken over.
    rival_swaps: u64,
    current_target: Option<VehicleId>,
    /// Each target's run of frames inconsistent with the estimate ([`crate::suspect`]).
    watches: BTreeMap<VehicleId, SuspectWatch>,
    /// Targets found suspect, excluded from then on.
    suspects: std::collections::BTreeSet<VehicleId>,
    /// Targets found suspect since the last [`OnlineCalibrator::take_new_suspects`].
    new_suspects: Vec<VehicleId>,
    /// The lateness frames are aligned with, `[track, gimbal]`, ns: each stream's offset
    /// once the estimate's frames put it beyond [`crate::time_offset::OFFSET_SIGNIFICANCE`]
    /// σ, following the estimate from then on.
    late_ns: [i64; 2],
    /// The offsets as last estimated (on the gate's stream-time schedule).
    offsets: Option<StreamOffsets>,
    /// Stream time of the next offset estimate.
    offsets_at_ns: u64,
}

impl OnlineCalibrator {
    /// A calibrator with no history.
    pub fn new(vehicle: VehicleId, config: OnlineConfig, prior: Prior) -> Self {
        Self {
            aligner: Aligner::new(vehicle.clone(), config.calibration.sync),
            vehicle,
            config,
            prior,
            pending: VecDeque::new(),
            total: Gated::default(),
            rival: Gated::default(),
            fresh: None,
            persisted: None,
            rejected: FrameCounts::new(),
            change_detected: false,
            change_check_at_ns: 0,
            rival_check_at_ns: 0,
            rival_swaps: 0,
            current_target: None,
            watches: BTreeMap::new(),
            suspects: std::collections::BTreeSet::new(),
            new_suspects: Vec::new(),
            late_ns: [0; 2],
            offsets: None,
            offsets_at_ns: 0,
        }
    }

    /// A calibrator that continues a persisted state (after a crash or power cycle). The
    /// persisted calibration becomes the prior and the reference for change detection.
    pub fn resume(state: PersistedState, config: OnlineConfig, mut prior: Prior) -> Self {
        if let Some(c) = &state.calibration {
            let [w, x, y, z] = c.pod_from_body_wxyz;
            prior.pod_from_body =
                nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z));
        }
        let mut me = Self::new(state.vehicle, config, prior);
        // A lateness from the file is used only within the range this build applies.
        let mut segment = state.segment;
        segment.late_s = segment.late_s.map(|s| {
            if s.is_finite() {
                s.clamp(-MAX_ONLINE_OFFSET_S, MAX_ONLINE_OFFSET_S)
            } else {
                0.0
            }
        });
        me.late_ns = segment.late_s.map(|s| (s * 1e9).round() as i64);
        me.aligner.set_gimbal_late_ns(me.late_ns[1]);
        me.offsets = segment.offsets.estimate();
        me.total = Gated::from_segment(segment, &config, &prior);
        me.rival = me.new_gated();
        me.rejected = state.rejected;
        me.persisted = state.calibration;
        me.fresh = Some(me.new_gated());
        me
    }

    /// The vehicle.
    pub fn vehicle(&self) -> &VehicleId {
        &self.vehicle
    }

    /// The target the newest frame named.
    pub fn current_target(&self) -> Option<&VehicleId> {
        self.current_target.as_ref()
    }

    /// Takes in one message.
    pub fn push(&mut self, message: &Message) -> Pushed {
        match message {
            Message::Track(t) if t.vehicle == self.vehicle => {
                self.current_target = Some(t.target.clone());
                // Frames arrive nearly in order: insert from the back.
                let at = self
                    .pending
                    .iter()
                    .rposition(|p| p.stamp_ns <= t.stamp_ns)
                    .map_or(0, |i| i + 1);
                self.pending.insert(at, t.clone());
                Pushed::Kept
            }
            Message::Track(_) => Pushed::Ignored,
            other => {
                if self.aligner.push(other) {
                    Pushed::Kept
                } else {
                    Pushed::Ignored
                }
            }
        }
    }

    /// Aligns and accumulates every frame that is ready (or has waited long enough).
    /// Returns the number of frames consumed.
    pub fn process(&mut self) -> usize {
        let wait_ns = (self.config.frame_wait_s * 1e9) as u64;
        let newest_own = self.aligner.newest_own_ns().unwrap_or(0);
        let mut consumed = 0;
        while let Some(front) = self.pending.front() {
            // A tracker stamped late describes an earlier instant.
            let instant_ns = front.stamp_ns.saturating_add_signed(-self.late_ns[0]);
            let waited_out = newest_own.saturating_sub(instant_ns) > wait_ns;
            let ready = self.aligner.is_ready_at(front, instant_ns);
            if !(ready || waited_out) {
                break;
            }
            let Some(mut track) = self.pending.pop_front() else {
                break;
            };
            track.stamp_ns = instant_ns;
            consumed += 1;
            let late_s = self.late_ns.map(|ns| ns as f64 * 1e-9);
            let built = self.aligner.align(&track).and_then(|inputs| {
                Ok(build_observation(
                    &inputs,
                    self.config.calibration.geodesy,
                    &self.config.calibration.weights,
                )?)
            });
            match built {
                Ok(mut obs) => {
                    obs.aligned_late_s = late_s;
                    let stamp_ns = obs.stamp_ns;
                    self.accept(obs, track.target);
                    self.update_offsets(stamp_ns);
                }
                Err(reason) => self.reject(reason),
            }
        }
        let history_ns = (self.config.history_s * 1e9) as u64;
        if consumed > 0 {
            // What the waiting frames need: their instants (a late tracker's are earlier
            // than its stamps) less the rates' baseline and a late gimbal's reach.
            let reach_ns = self.late_ns.map(i64::unsigned_abs).into_iter().sum::<u64>()
                + crate::align::RATE_HALF_BASELINE_NS;
            let keep_from = self
                .pending
                .front()
                .map_or(newest_own, |t| t.stamp_ns.min(newest_own));
            self.aligner.prune_before(
                keep_from
                    .saturating_sub(reach_ns)
                    .saturating_sub(history_ns),
            );
        }
        consumed
    }

    /// On the gate's stream-time schedule: the offsets from the estimate's frames; a
    /// stream's is applied (frames from now on aligned with it, the estimate counting its
    /// earlier frames as aligned with it too) once beyond
    /// [`crate::time_offset::OFFSET_SIGNIFICANCE`] σ, and
    /// follows the estimate from then on.
    fn update_offsets(&mut self, stamp_ns: u64) {
        if stamp_ns < self.offsets_at_ns {
            return;
        }
        self.offsets_at_ns = stamp_ns + (self.config.gate_refresh_s.max(0.0) * 1e9) as u64;
        let Some(found) = self.total.segment.offsets.estimate() else {
            return;
        };
        let mut late_ns = self.late_ns;
        if self.config.calibration.apply_time_offsets {
            for (late, e) in late_ns.iter_mut().zip([found.track, found.gimbal]) {
                if *late != 0 || e.significant() {
                    *late = (e.late_s.clamp(-MAX_ONLINE_OFFSET_S, MAX_ONLINE_OFFSET_S) * 1e9)
                        .round() as i64;
                }
            }
        }
        self.offsets = Some(StreamOffsets {
            applied: late_ns != [0; 2],
            ..found
        });
        if late_ns != self.late_ns {
            self.late_ns = late_ns;
            self.aligner.set_gimbal_late_ns(late_ns[1]);
            let late_s = late_ns.map(|ns| ns as f64 * 1e-9);
            for gated in [&mut self.total, &mut self.rival]
                .into_iter()
                .chain(self.fresh.as_mut())
            {
                gated.segment.late_s = late_s;
            }
        }
    }

    /// An empty estimate that counts its frames as aligned with the lateness in force.
    fn new_gated(&self) -> Gated {
        let mut gated = Gated::default();
        gated.segment.late_s = self.late_ns.map(|ns| ns as f64 * 1e-9);
        gated
    }

    /// The stream offsets as last estimated, with whether frames are aligned with them.
    pub fn time_offsets(&self) -> Option<StreamOffsets> {
        self.offsets
    }

    fn reject(&mut self, reason: RejectReason) {
        *self.rejected.entry(reason.fate()).or_default() += 1;
    }

    fn accept(&mut self, obs: Observation, target: VehicleId) {
        if self.suspects.contains(&target) {
            self.reject(RejectReason::SuspectTarget);
            return;
        }
        if self.watch_target(&obs, &target) {
            return;
        }
        if self.fresh.is_some() && obs.stamp_ns >= self.change_check_at_ns {
            self.detect_change();
            self.change_check_at_ns =
                obs.stamp_ns + (self.config.gate_refresh_s.max(0.0) * 1e9) as u64;
        }
        if let Some(fresh) = &mut self.fresh {
            // Its own outliers are counted through the total's gate below.
            if let Offer::Buffered = fresh.offer(obs, &target, &self.config, &self.prior)
                && fresh.warmup_done(&self.config)
            {
                fresh.flush_warmup(&self.config, &self.prior);
            }
        }
        match self.total.offer(obs, &target, &self.config, &self.prior) {
            Offer::Added => {}
            Offer::Outlier => {
                self.reject(RejectReason::Outlier);
                if let Offer::Buffered = self.rival.offer(obs, &target, &self.config, &self.prior)
                    && self.rival.warmup_done(&self.config)
                {
                    self.rival.flush_warmup(&self.config, &self.prior);
                }
            }
            Offer::Buffered => {
                if self.total.warmup_done(&self.config) {
                    self.flush_total_warmup();
                }
            }
        }
        if obs.stamp_ns >= self.rival_check_at_ns {
            self.rival_check_at_ns =
                obs.stamp_ns + (self.config.gate_refresh_s.max(0.0) * 1e9) as u64;
            // Support is precision, not a count: the weights over the unit-weight variance.
            // An estimate that started between a decoy and the target takes in both, its
            // residuals grow (unit-weight σ 6 → 27 in a run with the decoy on half the
            // frames) and so does its gate; counting frames, it would always stay ahead.
            let rival_observable = self
                .rival
                .latest
                .or(self.rival.provisional)
                .is_some_and(|s| s.observable);
            if rival_observable
                && self.rival.precision() > RIVAL_TAKEOVER_RATIO * self.total.precision()
            {
                if self.rival.latest.is_none() {
                    self.rival.flush_warmup(&self.config, &self.prior);
                }
                std::mem::swap(&mut self.total, &mut self.rival);
                self.rival_swaps += 1;
            }
        }
    }

    /// Judges `obs` against the estimate for its target's persistence test; when the
    /// target becomes a suspect, excludes it (returns true). Only while another target has
    /// frames in the estimate: a single target cannot be judged against itself.
    fn watch_target(&mut self, obs: &Observation, target: &VehicleId) -> bool {
        let Some(solution) = &self.total.latest else {
            return false;
        };
        let others = self
            .total
            .segment
            .targets
            .iter()
            .any(|(t, n)| t != target && *n >= self.config.calibration.min_observations as u64);
        let Some(bad) = Gated::judge(solution, obs, &self.config).filter(|_| others) else {
            return false;
        };
        let watch = self.watches.entry(target.clone()).or_default();
        if !watch.judge(obs.stamp_ns, bad) {
            return false;
        }
        // From now on its frames are left out. The rival is rebuilt: it holds the frames the
        // gate rejected, most of them probably the suspect's.
        self.suspects.insert(target.clone());
        self.new_suspects.push(target.clone());
        self.rival = self.new_gated();
        self.reject(RejectReason::SuspectTarget);
        true
    }

    /// Targets found suspect so far (excluded from then on), in id order.
    pub fn suspect_targets(&self) -> impl Iterator<Item = &VehicleId> {
        self.suspects.iter()
    }

    /// Targets found suspect since the last call, in the order found (for a service to log
    /// each once).
    pub fn take_new_suspects(&mut self) -> Vec<VehicleId> {
        std::mem::take(&mut self.new_suspects)
    }

    fn flush_total_warmup(&mut self) {
        for (reason, n) in self.total.flush_warmup(&self.config, &self.prior) {
            *self.rejected.entry(reason).or_default() += n;
        }
    }

    /// The estimate now: the calibration, its σ, convergence and change detection. It
    /// changes nothing, so a service may call it as often as it publishes.
    pub fn solve(&self) -> Option<Calibration> {
        let solution = self.total.solve(&self.config, &self.prior)?;
        Some(self.calibration_of(&solution))
    }

    fn detect_change(&mut self) {
        let (Some(fresh), Some(persisted)) = (&mut self.fresh, &self.persisted) else {
            return;
        };
        if fresh.segment.used < self.config.change_min_observations {
            return;
        }
        let Some(now) = fresh.solve(&self.config, &self.prior) else {
            return;
        };
        if !now.observable {
            return;
        }
        let before = [persisted.yaw_rad, persisted.pitch_rad, persisted.roll_rad];
        let after = [now.euler.yaw_rad, now.euler.pitch_rad, now.euler.roll_rad];
        let moved = (0..3).any(|k| {
            let combined = (persisted.sigma_rad[k].powi(2) + now.sigma_rad[k].powi(2)).sqrt();
            crate::rotation::wrap_pi(after[k] - before[k]).abs()
                > self.config.change_gate_sigma * combined
        });
        if moved {
            // The pod moved: the old data describe another mounting. Start over from the
            // fresh data alone, and let the new estimate be the prior from now on.
            self.change_detected = true;
            if let Some(fresh) = self.fresh.take() {
                self.total = fresh;
            }
            self.prior.pod_from_body = now.pod_from_body;
            self.persisted = None;
        }
    }

    fn calibration_of(&self, s: &Solution) -> Calibration {
        let q = s.pod_from_body;
        let segment = &self.total.segment;
        let stat = segment.statistical.solve();
        Calibration {
            vehicle: self.vehicle.clone(),
            stamp_ns: self.total.newest_ns(),
            pod_from_body_wxyz: [q.w, q.i, q.j, q.k],
            yaw_rad: s.euler.yaw_rad,
            pitch_rad: s.euler.pitch_rad,
            roll_rad: s.euler.roll_rad,
            sigma_rad: s.sigma_rad,
            observable: s.observable,
            held_axis_body: s.held_axis_body.map(|a| [a.x, a.y, a.z]),
            converged: s.sigma_rad[0] <= self.config.converge_sigma_rad
                && s.sigma_rad[1] <= self.config.converge_sigma_rad,
            change_detected: self.change_detected,
            observations_used: self.total.used(),
            observations_rejected: self.rejected.values().sum(),
            statistical_yaw_rad: stat.map_or(f64::NAN, |s| s.yaw_rad),
            statistical_pitch_rad: stat.map_or(f64::NAN, |s| s.pitch_rad),
            targets: segment
                .targets
                .iter()
                .map(|(target, n)| TargetCount {
                    target: target.clone(),
                    observations: *n,
                })
                .collect(),
            suspect_targets: self.suspects.iter().cloned().collect(),
            time_offsets_s: self.offsets.map(|o| TimeOffsets {
                track: [o.track.late_s, o.track.sigma_s],
                gimbal: [o.gimbal.late_s, o.gimbal.sigma_s],
            }),
        }
    }

    /// How often the frames the gate had rejected, agreeing among themselves, outgrew the
    /// estimate and replaced it (a wrong lock that dominated the start of a flight).
    pub fn rival_swaps(&self) -> u64 {
        self.rival_swaps
    }

    /// Frames rejected so far, by reason.
    pub fn rejected(&self) -> &FrameCounts {
        &self.rejected
    }

    /// Stream samples left out so far, by reason (a fix stamped far from the frames or
    /// implausibly far from the previous one, same-stamp samples that disagree): counted
    /// apart from frames, which they do not block.
    pub fn rejected_samples(&self) -> SampleCounts {
        self.aligner.rejected_samples()
    }

    /// Frames waiting for their streams.
    pub fn pending(&self) -> usize {
        self.pending.len() + self.total.warmup.len()
    }

    /// Everything needed to resume after a restart.
    pub fn snapshot(&self, calibration: Option<Calibration>) -> PersistedState {
        PersistedState {
            version: PERSISTED_VERSION,
            vehicle: self.vehicle.clone(),
            segment: self.total.segment.clone(),
            rejected: self.rejected.clone(),
            calibration,
        }
    }

    /// Forces every queued frame through (end of a replay, shutdown).
    pub fn flush(&mut self) {
        let wait = self.config.frame_wait_s;
        self.config.frame_wait_s = -1.0;
        self.process();
        self.config.frame_wait_s = wait;
        if !self.total.warmup.is_empty() {
            self.flush_total_warmup();
        }
        if let Some(fresh) = &mut self.fresh
            && !fresh.warmup.is_empty()
        {
            fresh.flush_warmup(&self.config, &self.prior);
        }
        self.detect_change();
    }
}
