//! Offline calibration of one vehicle from a set of messages: align, build, gate
//! outliers, solve. The online calibrator runs the same pieces incrementally.

use std::collections::BTreeMap;

use boresight_schemas::fate::{Count, FrameCounts, FrameFate, FrameReject, SampleCounts};
use boresight_schemas::settings::{InvalidSetting, Table};
use boresight_schemas::{Message, Track, VehicleId};

use crate::align::{Aligner, RejectReason, SyncConfig};
use crate::diagnose::{Diagnosis, Lateness};
use crate::frames::Frames;
use crate::geodesy::GeodesyModel;
use crate::observation::{Observation, WeightConfig, build_observation};
use crate::residual::{MaeAccumulator, ResidualMae, residual_angle_rad};
use crate::statistical::{StatisticalAccumulator, StatisticalSolution};
use crate::suspect::{SuspectTarget, find_suspects};
use crate::time_offset::{MAX_OFFSET_STEP_S, OffsetEstimate, OffsetFit, StreamOffsets};
use crate::wahba::{BiasSensitivity, Prior, Solution, SolveConfig, SolveError, WahbaAccumulator};

/// Most re-alignments of the time-offset estimate ([`Prepared::with_time_offsets`]).
pub const MAX_OFFSET_ITERATIONS: usize = 6;
/// The offsets have settled when a step moves neither by more than this, ns (a tenth of
/// a millisecond: a tenth of the smallest offset the targets ask to resolve).
pub const OFFSET_SETTLED_NS: i64 = 100_000;

/// Every setting of a calibration, with documented defaults (see `docs/CONFIG.md`).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CalibrationConfig {
    /// Stream alignment limits.
    pub sync: SyncConfig,
    /// Observation weighting.
    pub weights: WeightConfig,
    /// Solver and observability.
    pub solve: SolveConfig,
    /// Line-of-sight geodesy (default exact WGS84).
    pub geodesy: GeodesyModel,
    /// Fewest usable observations for a calibration (default 20).
    pub min_observations: usize,
    /// Outlier gate, in robust standard deviations of the normalised residual (default 5).
    pub outlier_gate_sigma: f64,
    /// Residuals below this angle are never outliers, radians (default 0.01°): keeps
    /// near-noise-free data from gating itself on rounding.
    pub outlier_floor_rad: f64,
    /// Contiguous time blocks of the delete-a-block jackknife that checks σ against
    /// time-correlated errors (default 10; 0 trusts the white-noise σ).
    pub jackknife_blocks: usize,
    /// Add the covariance of a GNSS bias that stays constant over the data, from each
    /// fix's reported accuracy (default true). See [`BiasSensitivity`].
    pub consider_gnss_bias: bool,
    /// How the GNSS consider term models the error's persistence (default: the worst of a
    /// constant bias and Gauss–Markov drifts, see [`BiasSensitivity`]).
    pub gnss_error_persistence: GnssErrorPersistence,
    /// Re-align every frame with the tracker's and the gimbal's offsets when the frames
    /// put them beyond 5σ ([`crate::time_offset`]; default true). Off, they are estimated
    /// and reported, not applied.
    pub apply_time_offsets: bool,
}

/// What the GNSS consider covariance assumes about how long a position error persists.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GnssErrorPersistence {
    /// Constant over the whole log (too optimistic when the
    /// error drifts over the flight: it partly cancels, a drift does not).
    Constant,
    /// The worst of a constant bias and first-order Gauss–Markov errors of each correlation
    /// time in [`crate::wahba::GNSS_CORRELATION_TIMES_S`].
    #[default]
    WorstCorrelationTime,
}

impl GnssErrorPersistence {
    /// The consider covariance of `sensitivity` under this assumption.
    pub fn covariance(
        self,
        sensitivity: &BiasSensitivity,
        information: &nalgebra::Matrix3<f64>,
        held_axis: Option<&nalgebra::Vector3<f64>>,
    ) -> nalgebra::Matrix3<f64> {
        match self {
            Self::Constant => sensitivity.covariance_for(0, information, held_axis),
            Self::WorstCorrelationTime => sensitivity.covariance(information, held_axis),
        }
    }
}

impl Default for CalibrationConfig {
    fn default() -> Self {
        Self {
            sync: SyncConfig::default(),
            weights: WeightConfig::default(),
            solve: SolveConfig::default(),
            geodesy: GeodesyModel::Wgs84,
            min_observations: 20,
            outlier_gate_sigma: 5.0,
            outlier_floor_rad: 0.01f64.to_radians(),
            jackknife_blocks: 10,
            consider_gnss_bias: true,
            gnss_error_persistence: GnssErrorPersistence::default(),
            apply_time_offsets: true,
        }
    }
}

impl CalibrationConfig {
    /// Refuses a setting outside its range, naming its key under `prefix`
    /// (`"calibration"` in boresight.toml).
    pub fn validate(&self, prefix: &str) -> Result<(), InvalidSetting> {
        let t = Table::new(prefix);
        t.at_least("min_observations", self.min_observations as u64, 3)?;
        // Under 1σ the gate rejects most good frames (0 rejects all but the best few).
        t.within("outlier_gate_sigma", self.outlier_gate_sigma, 1.0, 1e6)?;
        t.within(
            "outlier_floor_rad",
            self.outlier_floor_rad,
            0.0,
            std::f64::consts::PI,
        )?;
        t.require(
            "jackknife_blocks",
            self.jackknife_blocks,
            self.jackknife_blocks != 1 && self.jackknife_blocks <= 10_000,
            "must be 0 (no jackknife) or between 2 and 10000",
        )?;
        let s = &self.sync;
        let sync_prefix = t.key("sync");
        let sync = Table::new(&sync_prefix);
        sync.positive("max_attitude_gap_s", s.max_attitude_gap_s)?;
        sync.positive("max_gimbal_gap_s", s.max_gimbal_gap_s)?;
        sync.positive("max_own_geo_gap_s", s.max_own_geo_gap_s)?;
        sync.positive("max_target_geo_gap_s", s.max_target_geo_gap_s)?;
        sync.non_negative("max_target_extrapolation_s", s.max_target_extrapolation_s)?;
        sync.positive("default_position_sigma_m", s.default_position_sigma_m)?;
        sync.positive("max_geo_stamp_skew_s", s.max_geo_stamp_skew_s)?;
        sync.positive("max_geo_speed_mps", s.max_geo_speed_mps)?;
        let weights_prefix = t.key("weights");
        let weights = Table::new(&weights_prefix);
        weights.positive("tracker_sigma_px", self.weights.tracker_sigma_px)?;
        weights.non_negative("min_range_m", self.weights.min_range_m)?;
        let solve_prefix = t.key("solve");
        Table::new(&solve_prefix).within(
            "min_los_spread_rad",
            self.solve.min_los_spread_rad,
            0.0,
            std::f64::consts::PI,
        )
    }
}

/// The result of an offline calibration.
#[derive(Clone, Debug, PartialEq)]
pub struct CalibrationReport {
    /// The calibrated vehicle.
    pub vehicle: VehicleId,
    /// The optimal (Wahba) solution.
    pub optimal: Solution,
    /// The paper's statistical yaw/pitch.
    pub statistical: StatisticalSolution,
    /// The paper's accuracy figure for the optimal solution.
    pub residual_mae: ResidualMae,
    /// Frames rejected, by reason.
    pub rejected: FrameCounts,
    /// Stream samples left out, by reason (a fix stamped far from the frames or
    /// implausibly far from the previous one, same-stamp samples that disagree).
    pub rejected_samples: SampleCounts,
    /// Observations used, per target.
    pub targets: BTreeMap<VehicleId, usize>,
    /// Number of observations used.
    pub used: usize,
    /// The observations used, when the calibration kept them: the in-memory ones
    /// ([`calibrate_messages`], the streaming pass without a spill) do; the streaming pass
    /// with a spill does not (its solve reads the frames back from the spill on every
    /// pass and holds a few bytes per frame), so this is then empty: a report's plots
    /// recalibrate the one vehicle from its messages.
    pub observations: Vec<Observation>,
    /// Targets whose broadcast positions disagree with the pod, excluded (worst first).
    pub suspect_targets: Vec<SuspectTarget>,
    /// When the residuals are far above the noise: by how much and the likely causes the
    /// data show. `None`: the model fits.
    pub diagnosis: Option<Diagnosis>,
    /// How late the tracker's and the gimbal's stamps are, as the kept frames determine it
    /// ([`crate::time_offset`]), with whether the calibration was aligned with them.
    /// `None` with too few frames.
    pub time_offsets: Option<StreamOffsets>,
}

impl CalibrationReport {
    /// Number of observations used.
    pub fn used(&self) -> usize {
        self.used
    }

    /// Number of frames rejected.
    pub fn rejected_total(&self) -> Count {
        self.rejected.values().sum()
    }
}

/// Why a calibration could not be made.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum CalibrateError {
    /// The vehicle has no track in the data.
    #[error("no track messages for vehicle {0}")]
    NoTracks(VehicleId),
    /// Too few frames survived alignment and gating.
    #[error("only {used} usable observations (need {needed}); rejected frames: {}", summarise(.rejected))]
    TooFewObservations {
        /// Usable observations.
        used: usize,
        /// The configured minimum.
        needed: usize,
        /// Rejections by reason.
        rejected: FrameCounts,
    },
    /// The solve of this vehicle panicked (a bug): reported for it, the other vehicles
    /// of the pass go on.
    #[error("the calibration of {0} failed internally (a bug: please report it with the log)")]
    Panicked(VehicleId),
    /// The solver failed.
    #[error(transparent)]
    Solve(#[from] SolveError),
}

fn summarise(rejected: &FrameCounts) -> String {
    if rejected.is_empty() {
        return "none".into();
    }
    rejected
        .iter()
        .map(|(k, v)| format!("{k}={v}"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// Calibrates `vehicle` from `messages` (any order). When the residuals are far above the
/// noise the report carries a [`Diagnosis`] (and, if the data determine a time offset
/// between the tracker and the other streams, the calibration with it applied).
pub fn calibrate_messages<'a>(
    messages: impl IntoIterator<Item = &'a Message>,
    vehicle: &VehicleId,
    config: &CalibrationConfig,
    prior: &Prior,
) -> Result<CalibrationReport, CalibrateError> {
    let mut prepared = Prepared::new(messages, vehicle, config)?;
    let report = prepared.calibrate(config, prior, Lateness::default(), None)?;
    let (report, late) = prepared.with_time_offsets(report, config, prior);
    let (mut report, _) = crate::diagnose::diagnose(&mut prepared, report, late, config, prior);
    report.rejected_samples = prepared.aligner.rejected_samples();
    Ok(report)
}

/// One camera frame of a calibration, in stamp order, and what became of it.
#[derive(Clone, Debug, PartialEq)]
pub struct LedgerEntry {
    /// The track's stamp as logged, ns since the epoch.
    pub stamp_ns: u64,
    /// The target it tracked.
    pub target: VehicleId,
    /// Its observation, when it made one (a frame its streams do not bracket makes none).
    pub observation: Option<Observation>,
    /// In the estimate, or left out and why.
    pub fate: FrameFate,
    /// The angle between its line of sight in the pod frame and the calibrated
    /// prediction, rad, when it made an observation.
    pub residual_rad: Option<f64>,
}

/// [`calibrate_messages`] with each frame's fate: the ledger, in stamp order, whose used
/// frames are the report's observations and whose rejections are its counts.
///
/// # Examples
///
/// ```
/// use boresight_engine::calibrate::{CalibrationConfig, calibrate_messages_with_ledger};
/// use boresight_engine::wahba::Prior;
/// use boresight_schemas::VehicleId;
///
/// let uav = VehicleId::new("uav-1").unwrap();
/// // No messages: no tracks, so no calibration and no ledger.
/// let none = calibrate_messages_with_ledger([], &uav, &CalibrationConfig::default(), &Prior::default());
/// assert!(none.is_err());
/// ```
pub fn calibrate_messages_with_ledger<'a>(
    messages: impl IntoIterator<Item = &'a Message>,
    vehicle: &VehicleId,
    config: &CalibrationConfig,
    prior: &Prior,
) -> Result<(CalibrationReport, Vec<LedgerEntry>), CalibrateError> {
    let mut prepared = Prepared::new(messages, vehicle, config)?;
    let mut ledger = Vec::new();
    let first = prepared.calibrate(config, prior, Lateness::default(), Some(&mut ledger))?;
    let (offset, late) = prepared.with_time_offsets(first, config, prior);
    let (mut report, diagnosed) =
        crate::diagnose::diagnose(&mut prepared, offset, late, config, prior);
    if diagnosed != Lateness::default() {
        // The report was recalibrated with time offsets applied: the same steps once more
        // with that lateness record its frames' fates (the same arithmetic on the same
        // inputs, so the same report).
        let diagnosis = report.diagnosis.take();
        let time_offsets = report.time_offsets;
        report = prepared.calibrate(config, prior, diagnosed, Some(&mut ledger))?;
        report.diagnosis = diagnosis;
        report.time_offsets = time_offsets;
    }
    report.rejected_samples = prepared.aligner.rejected_samples();
    Ok((report, ledger))
}

/// One vehicle's messages, ready to calibrate (again, with another track time offset).
pub(crate) struct Prepared<'a> {
    pub(crate) vehicle: VehicleId,
    pub(crate) aligner: Aligner,
    /// The vehicle's tracks, in stamp order.
    pub(crate) tracks: Vec<&'a Track>,
    /// The vehicle's reported attitude yaw, radians, by stamp (in message order).
    pub(crate) yaw_rad: Vec<(u64, f64)>,
    /// The vehicle's GNSS velocity, NED m/s, by stamp (in message order).
    pub(crate) velocity_ned_mps: Vec<(u64, [f64; 3])>,
}

impl<'a> Prepared<'a> {
    fn new(
        messages: impl IntoIterator<Item = &'a Message>,
        vehicle: &VehicleId,
        config: &CalibrationConfig,
    ) -> Result<Self, CalibrateError> {
        let mut me = Self {
            vehicle: vehicle.clone(),
            aligner: Aligner::new(vehicle.clone(), config.sync),
            tracks: Vec::new(),
            yaw_rad: Vec::new(),
            velocity_ned_mps: Vec::new(),
        };
        let messages: Vec<&'a Message> = messages.into_iter().collect();
        // Fix stamps are judged against the frames' span: all of it but the extreme 0.5 %
        // at each end, so that a track stamped days off does not stretch it.
        let mut stamps: Vec<u64> = messages
            .iter()
            .filter_map(|m| match m {
                Message::Track(t) if &t.vehicle == vehicle => Some(t.stamp_ns),
                _ => None,
            })
            .collect();
        stamps.sort_unstable();
        let trim = stamps.len() / 200;
        if let (Some(first), Some(last)) = (
            stamps.get(trim),
            stamps
                .len()
                .checked_sub(1 + trim)
                .and_then(|i| stamps.get(i)),
        ) {
            me.aligner.set_frames_span_ns(*first, *last);
        }
        for message in messages {
            match message {
                Message::Track(t) if &t.vehicle == vehicle => me.tracks.push(t),
                other => {
                    match other {
                        Message::Attitude(a) if &a.vehicle == vehicle => {
                            me.yaw_rad.push((a.stamp_ns, a.yaw_rad));
                        }
                        Message::Geo(g) if &g.vehicle == vehicle => {
                            if let Some(v) = g.vel_ned_mps {
                                me.velocity_ned_mps.push((g.stamp_ns, v));
                            }
                        }
                        _ => {}
                    }
                    me.aligner.push(other);
                }
            }
        }
        if me.tracks.is_empty() {
            return Err(CalibrateError::NoTracks(vehicle.clone()));
        }
        me.tracks.sort_by_key(|t| t.stamp_ns);
        Ok(me)
    }

    /// The observation of `track` with the tracker's and the attitude's stamps read as
    /// `late` says (a tracker or a flight controller whose stamps are late).
    pub(crate) fn observe(
        &mut self,
        track: &Track,
        late: Lateness,
        config: &CalibrationConfig,
    ) -> Result<Observation, RejectReason> {
        let mut obs = self
            .inputs(track, late)
            .and_then(|inputs| Ok(build_observation(&inputs, config.geodesy, &config.weights)?))?;
        obs.aligned_late_s = [late.tracker_ns as f64 * 1e-9, late.gimbal_ns as f64 * 1e-9];
        Ok(obs)
    }

    /// The aligned inputs of `track` (its pixel, the camera model and gimbal angles in
    /// force), the streams' stamps read as `late` says.
    pub(crate) fn inputs(
        &mut self,
        track: &Track,
        late: Lateness,
    ) -> Result<crate::observation::FrameInputs, RejectReason> {
        let shifted;
        let track = if late.tracker_ns == 0 {
            track
        } else {
            shifted = Track {
                stamp_ns: track.stamp_ns.saturating_add_signed(-late.tracker_ns),
                ..track.clone()
            };
            &shifted
        };
        self.aligner.set_attitude_late_ns(late.attitude_ns);
        self.aligner.set_gimbal_late_ns(late.gimbal_ns);
        self.aligner.align(track)
    }

    /// `report` (calibrated as stamped) with the tracker's and the gimbal's offsets: when
    /// the kept frames put one beyond [`crate::time_offset::OFFSET_SIGNIFICANCE`] σ, every frame is re-aligned
    /// with the significant ones and calibrated again, until they settle (Gauss–Newton,
    /// the linearisation renewed by an exact re-alignment each step), and the report so
    /// made is returned with the lateness it was aligned with. A re-aligned calibration
    /// whose unit-weight σ is larger than as stamped is not taken: the offsets are then
    /// reported, not applied.
    pub(crate) fn with_time_offsets(
        &mut self,
        report: CalibrationReport,
        config: &CalibrationConfig,
        prior: &Prior,
    ) -> (CalibrationReport, Lateness) {
        let as_stamped = Lateness::default();
        let Some(first) = report.time_offsets.filter(|_| config.apply_time_offsets) else {
            return (report, as_stamped);
        };
        if !first.track.significant() && !first.gimbal.significant() {
            return (report, as_stamped);
        }
        let to_ns = |s: f64| (s * 1e9).round() as i64;
        let mut late = as_stamped;
        let mut current = report.clone();
        for _ in 0..MAX_OFFSET_ITERATIONS {
            let Some(found) = current.time_offsets else {
                break;
            };
            // The next lateness: each significant stream moved by its step from the
            // lateness in force (clamped to what the linearisation is trusted for); once
            // applied, a stream's offset is kept and re-estimated even if a step finds it
            // less significant.
            let step = |e: &OffsetEstimate, now_ns: i64| {
                let step_s = e.late_s - now_ns as f64 * 1e-9;
                if e.significant() || now_ns != 0 {
                    now_ns + to_ns(step_s.clamp(-MAX_OFFSET_STEP_S, MAX_OFFSET_STEP_S))
                } else {
                    0
                }
            };
            let next = Lateness {
                tracker_ns: step(&found.track, late.tracker_ns),
                gimbal_ns: step(&found.gimbal, late.gimbal_ns),
                ..late
            };
            if (next.tracker_ns - late.tracker_ns).abs() < OFFSET_SETTLED_NS
                && (next.gimbal_ns - late.gimbal_ns).abs() < OFFSET_SETTLED_NS
            {
                break;
            }
            let Ok(shifted) = self.calibrate(config, prior, next, None) else {
                break;
            };
            late = next;
            current = shifted;
        }
        if late == as_stamped
            || current.optimal.unit_weight_sigma > report.optimal.unit_weight_sigma
        {
            return (report, as_stamped);
        }
        (current, late)
    }

    /// The calibration with the streams' stamps read as `late` says; with `ledger`, each
    /// track's fate, in track order.
    pub(crate) fn calibrate(
        &mut self,
        config: &CalibrationConfig,
        prior: &Prior,
        late: Lateness,
        ledger: Option<&mut Vec<LedgerEntry>>,
    ) -> Result<CalibrationReport, CalibrateError> {
        let vehicle = &self.vehicle.clone();
        let tracks = self.tracks.clone();
        let mut rejected = FrameCounts::new();
        let mut candidates: Vec<(Observation, &VehicleId)> = Vec::with_capacity(tracks.len());
        // Each track's observation or why it made none, kept only for a ledger.
        let mut observed: Vec<Result<Observation, FrameReject>> = Vec::new();
        for track in &tracks {
            let result = self.observe(track, late, config).map_err(|r| r.fate());
            match result {
                Ok(obs) => candidates.push((obs, &track.target)),
                Err(reason) => *rejected.entry(reason).or_default() += 1,
            }
            if ledger.is_some() {
                observed.push(result);
            }
        }
        let absolute = |mut report: CalibrationReport| {
            report.time_offsets = report.time_offsets.map(|o| StreamOffsets {
                applied: late.tracker_ns != 0 || late.gimbal_ns != 0,
                ..o
            });
            report
        };
        let Some(ledger) = ledger else {
            return calibrate_candidates(vehicle, candidates, rejected, config, prior, None)
                .map(absolute);
        };
        let mut fates = Vec::with_capacity(candidates.len());
        let report = absolute(calibrate_candidates(
            vehicle,
            candidates,
            rejected,
            config,
            prior,
            Some(&mut fates),
        )?);
        let rotation = report.optimal.pod_from_body.to_rotation_matrix();
        // The candidates' fates, in candidate order: one per observation made.
        let mut fates = fates.into_iter();
        ledger.clear();
        for (track, result) in tracks.iter().zip(observed) {
            let (observation, fate) = match result {
                Ok(obs) => (
                    Some(obs),
                    fates
                        .next()
                        .unwrap_or(FrameFate::Rejected(FrameReject::Outlier)),
                ),
                Err(reason) => (None, FrameFate::Rejected(reason)),
            };
            ledger.push(LedgerEntry {
                stamp_ns: track.stamp_ns,
                target: track.target.clone(),
                residual_rad: observation.map(|o| residual_angle_rad(&o, &rotation)),
                observation,
                fate,
            });
        }
        Ok(report)
    }
}

pub(crate) fn calibrate_candidates(
    vehicle: &VehicleId,
    candidates: Tagged<'_>,
    rejected: FrameCounts,
    config: &CalibrationConfig,
    prior: &Prior,
    fates: Option<&mut Vec<FrameFate>>,
) -> Result<CalibrationReport, CalibrateError> {
    // Targets by index, in the order they first appear.
    let mut targets: Vec<VehicleId> = Vec::new();
    let mut index: BTreeMap<&VehicleId, u32> = BTreeMap::new();
    let frames: Vec<(Observation, u32)> = candidates
        .iter()
        .map(|(o, t)| {
            let i = *index.entry(*t).or_insert_with(|| {
                targets.push((*t).clone());
                (targets.len() - 1) as u32
            });
            (*o, i)
        })
        .collect();
    drop(candidates);
    calibrate_held(vehicle, &frames, &targets, rejected, config, prior, fates)
}

/// [`calibrate_frames`] of frames held in memory (which cannot fail to be read), the
/// report carrying its observations.
pub(crate) fn calibrate_held(
    vehicle: &VehicleId,
    frames: &[(Observation, u32)],
    targets: &[VehicleId],
    rejected: FrameCounts,
    config: &CalibrationConfig,
    prior: &Prior,
    fates: Option<&mut Vec<FrameFate>>,
) -> Result<CalibrationReport, CalibrateError> {
    match calibrate_frames(
        vehicle, frames, targets, rejected, config, prior, true, fates,
    ) {
        Ok(result) => result,
        Err(never) => match never {},
    }
}

/// Calibrates `vehicle` from its candidate `frames` (batch order; `targets`: ids by target
/// index): the suspect-target search, the gated robust solve and its σ layers, each a few
/// passes over the frames. With `keep_observations` the report carries the observations
/// used (what the plots of a report need); without, only their count, and the solve holds
/// a few bytes per frame besides what `frames` does. With `fates`, each frame's fate, in
/// frame order. Fails only if reading `frames` does.
#[allow(clippy::too_many_arguments)]
pub(crate) fn calibrate_frames<F: Frames + ?Sized>(
    vehicle: &VehicleId,
    frames: &F,
    targets: &[VehicleId],
    mut rejected: FrameCounts,
    config: &CalibrationConfig,
    prior: &Prior,
    keep_observations: bool,
    fates: Option<&mut Vec<FrameFate>>,
) -> Result<Result<CalibrationReport, CalibrateError>, F::Error> {
    let too_few = |used: usize, rejected: &FrameCounts| CalibrateError::TooFewObservations {
        used,
        needed: config.min_observations,
        rejected: rejected.clone(),
    };
    if frames.len() < config.min_observations.max(2) {
        return Ok(Err(too_few(frames.len(), &rejected)));
    }

    let (suspect_targets, all_frames) = find_suspects(frames, targets, config, prior)?;
    let mut pool = vec![true; frames.len()];
    if !suspect_targets.is_empty() {
        let excluded: Vec<bool> = targets
            .iter()
            .map(|t| suspect_targets.iter().any(|s| &s.target == t))
            .collect();
        let mut dropped: Count = 0;
        frames.for_each(|i, _, t| {
            if excluded.get(t as usize).copied().unwrap_or(false) {
                pool[i] = false;
                dropped += 1;
            }
        })?;
        *rejected.entry(FrameReject::SuspectTarget).or_default() += dropped;
    }

    let (solution, kept) = match all_frames {
        // No suspect: the search's first round solved these very frames (the same calls on
        // the same frames, so the same bits), σ layers included.
        Some(all) => {
            for (reason, n) in all.rejected {
                *rejected.entry(reason).or_default() += n;
            }
            let used = all.kept.iter().filter(|k| **k).count();
            if used < config.min_observations.max(2) {
                return Ok(Err(too_few(used, &rejected)));
            }
            (all.solution, all.kept)
        }
        None => {
            let (solution, kept) =
                match solve_with_gating(frames, &pool, config, prior, &mut rejected) {
                    Ok(solved) => solved,
                    Err(Failed::Read(e)) => return Err(e),
                    Err(Failed::Calibrate(e)) => return Ok(Err(e)),
                };
            let used = kept.iter().filter(|k| **k).count();
            if used < config.min_observations.max(2) {
                return Ok(Err(too_few(used, &rejected)));
            }
            (
                with_sigma_layers(frames, &kept, solution, config, prior)?,
                kept,
            )
        }
    };
    if let Some(fates) = fates {
        // A frame out of the pool belongs to a suspect target; one in it but not kept is
        // the outlier gate's (the counts above, frame by frame).
        fates.clear();
        fates.extend(kept.iter().zip(&pool).map(|(&kept, &pooled)| {
            if kept {
                FrameFate::Used
            } else if pooled {
                FrameFate::Rejected(FrameReject::Outlier)
            } else {
                FrameFate::Rejected(FrameReject::SuspectTarget)
            }
        }));
    }
    drop(pool);
    let used = kept.iter().filter(|k| **k).count();

    let rotation = solution.pod_from_body.to_rotation_matrix();
    let mut statistical = StatisticalAccumulator::default();
    let mut per_target = vec![0usize; targets.len()];
    let mut mae = MaeAccumulator::default();
    let mut observations = Vec::with_capacity(if keep_observations { used } else { 0 });
    let mut offsets = OffsetFit::new(rotation, used);
    frames.for_each(|i, o, t| {
        if kept[i] {
            offsets.add(o);
            statistical.add(o);
            if let Some(c) = per_target.get_mut(t as usize) {
                *c += 1;
            }
            mae.add(o, &rotation);
            if keep_observations {
                observations.push(*o);
            }
        }
    })?;
    let targets: BTreeMap<VehicleId, usize> = targets
        .iter()
        .zip(per_target)
        .filter(|(_, n)| *n > 0)
        .map(|(t, n)| (t.clone(), n))
        .collect();
    Ok(Ok(CalibrationReport {
        vehicle: vehicle.clone(),
        optimal: solution,
        statistical: statistical.solve().unwrap_or(StatisticalSolution {
            yaw_rad: f64::NAN,
            pitch_rad: f64::NAN,
            count: 0,
        }),
        residual_mae: mae.mae(),
        rejected,
        rejected_samples: BTreeMap::new(),
        targets,
        used,
        observations,
        suspect_targets,
        diagnosis: None,
        time_offsets: offsets.estimate(),
    }))
}

/// `solution` (of the frames `kept` selects) with the σ layers beyond white noise: the
/// jackknife's inflation and the GNSS consider covariance (one pass).
pub(crate) fn with_sigma_layers<F: Frames + ?Sized>(
    frames: &F,
    kept: &[bool],
    mut solution: Solution,
    config: &CalibrationConfig,
    prior: &Prior,
) -> Result<Solution, F::Error> {
    // The delete-a-block jackknife (offline: equal-count blocks of the kept frames).
    let k = config.jackknife_blocks;
    let used = kept.iter().filter(|m| **m).count();
    let jackknife = k >= 2 && used >= 10 * k;
    let mut blocks = vec![WahbaAccumulator::default(); if jackknife { k } else { 0 }];
    let mut information = WahbaAccumulator::default();
    let mut sensitivity = BiasSensitivity::default();
    if jackknife || config.consider_gnss_bias {
        let mut i = 0usize;
        frames.for_each(|j, obs, _| {
            if !kept[j] {
                return;
            }
            if jackknife {
                blocks[i * k / used].add(obs);
            }
            if config.consider_gnss_bias {
                information.add(obs);
                sensitivity.add(obs);
            }
            i += 1;
        })?;
    }
    let kappa = if jackknife {
        jackknife_kappa(&blocks, &solution, config, prior)
    } else {
        1.0
    };
    solution.inflate(kappa, prior);
    if config.consider_gnss_bias {
        let consider = config.gnss_error_persistence.covariance(
            &sensitivity,
            &information.information(),
            solution.held_axis_body.as_ref(),
        );
        solution.add_covariance(&consider);
    }
    Ok(solution)
}

/// Observations with the target each came from.
pub(crate) type Tagged<'t> = Vec<(Observation, &'t VehicleId)>;

/// Why a solve over [`Frames`] stopped.
pub(crate) enum Failed<E> {
    /// The calibration cannot be made (the solver failed).
    Calibrate(CalibrateError),
    /// The frames could not be read.
    Read(E),
}

impl<E> From<SolveError> for Failed<E> {
    fn from(e: SolveError) -> Self {
        Self::Calibrate(e.into())
    }
}

/// [`solve_with_gating`] of frames held in memory; the frames kept, copied.
pub(crate) fn solve_with_gating_held<'t>(
    candidates: &[(Observation, &'t VehicleId)],
    config: &CalibrationConfig,
    prior: &Prior,
    rejected: &mut FrameCounts,
) -> Result<(Solution, Tagged<'t>), CalibrateError> {
    let observations: Vec<Observation> = candidates.iter().map(|(o, _)| *o).collect();
    let pool = vec![true; candidates.len()];
    match solve_with_gating(observations.as_slice(), &pool, config, prior, rejected) {
        Ok((solution, kept)) => Ok((
            solution,
            candidates
                .iter()
                .zip(&kept)
                .filter(|(_, k)| **k)
                .map(|(c, _)| *c)
                .collect(),
        )),
        Err(Failed::Calibrate(e)) => Err(e),
        Err(Failed::Read(never)) => match never {},
    }
}

/// Solves, rejects residuals beyond the robust gate, and solves again until stable; the
/// candidates are the frames `pool` selects, and the frames kept are returned as a mask.
///
/// The first solve is on the frames of the consensus ([`crate::robust`]: the pieces that
/// the rotation explaining the widest geometry explains), not on all of them: wrong frames
/// that agree with each other (a decoy followed for seconds) would otherwise drag it
/// between the two and hide themselves in the residuals' scale.
/// Each round then re-judges every frame against the latest solution, so a good frame left
/// out of the consensus (in a piece too small to take part, or one the tracker changed lock
/// in more often than a block's pieces allow) comes back. A round
/// is two passes: the members' normalised residuals (held, 8 bytes a member, for their
/// median), then the new gate's members, accumulated.
pub(crate) fn solve_with_gating<F: Frames + ?Sized>(
    frames: &F,
    pool: &[bool],
    config: &CalibrationConfig,
    prior: &Prior,
    rejected: &mut FrameCounts,
) -> Result<(Solution, Vec<bool>), Failed<F::Error>> {
    // Median of a 2-D Gaussian residual's magnitude is σ·√(2 ln 2).
    const RAYLEIGH_MEDIAN: f64 = 1.177_410_022_515_474_6;
    const MAX_ROUNDS: usize = 8;
    let count = |mask: &[bool]| mask.iter().filter(|m| **m).count();
    let accumulate = |members: &[bool]| -> Result<WahbaAccumulator, F::Error> {
        let mut acc = WahbaAccumulator::default();
        frames.for_each(|i, o, _| {
            if members[i] {
                acc.add(o);
            }
        })?;
        Ok(acc)
    };
    let candidates = count(pool);
    let mut members = match crate::robust::consensus_of(
        frames,
        pool,
        candidates,
        &prior.pod_from_body.to_rotation_matrix(),
    )
    .map_err(Failed::Read)?
    {
        Some((_, m)) if count(&m) >= 2 => m,
        _ => pool.to_vec(),
    };
    let mut acc = accumulate(&members).map_err(Failed::Read)?;
    let mut solution = acc.solve(&config.solve, prior)?;
    // Each round's residuals, computed once for both the median and the gate.
    let mut pool_z = vec![0.0; pool.len()];
    for _ in 0..MAX_ROUNDS {
        // Residuals against the data's best fit, not against a solution with an axis held
        // at the prior: the frames that make a weak axis observable (the first turn) would
        // disagree with the held angle and be thrown away.
        let rotation = if solution.observable {
            solution.pod_from_body.to_rotation_matrix()
        } else {
            acc.best_fit()
        };
        let normalised = |o: &Observation| residual_angle_rad(o, &rotation) * o.weight.sqrt();
        let mut members_z: Vec<f64> = Vec::with_capacity(count(&members));
        frames
            .for_each(|i, o, _| {
                if pool[i] || members[i] {
                    let z = normalised(o);
                    pool_z[i] = z;
                    if members[i] {
                        members_z.push(z);
                    }
                }
            })
            .map_err(Failed::Read)?;
        // The median by selection: the element a full sort would put there.
        let middle = members_z.len() / 2;
        let median = if members_z.is_empty() {
            0.0
        } else {
            *members_z.select_nth_unstable_by(middle, f64::total_cmp).1
        };
        drop(members_z);
        // Never tighter than the weights' own σ (unit weight 1), which counts the GNSS
        // error seen from the frame's range: within one geometry the fit absorbs most of
        // that error, so the residuals' median can be well below it (0.56 in the demo's
        // uav-6 before its first turn), and the frames of a new geometry, which see the
        // same GNSS error from another direction, would fall outside a gate set by it.
        let robust_sigma = (median / RAYLEIGH_MEDIAN).max(1.0);
        let gate = config.outlier_gate_sigma * robust_sigma;
        let mut next = vec![false; pool.len()];
        let mut next_acc = WahbaAccumulator::default();
        frames
            .for_each(|i, o, _| {
                if pool[i] {
                    let z = pool_z[i];
                    if !(z > gate && z / o.weight.sqrt() > config.outlier_floor_rad) {
                        next[i] = true;
                        next_acc.add(o);
                    }
                }
            })
            .map_err(Failed::Read)?;
        if next == members || count(&next) < 2 {
            break;
        }
        members = next;
        acc = next_acc;
        solution = acc.solve(&config.solve, prior)?;
    }
    let dropped = candidates - count(&members);
    if dropped > 0 {
        *rejected.entry(FrameReject::Outlier).or_default() += dropped as Count;
    }
    Ok((solution, members))
}

/// The delete-a-block jackknife over contiguous time `blocks`.
///
/// The white-noise covariance assumes independent frames; GNSS error is correlated over
/// tens of seconds and attitude biases over a whole regime, so frames are not
/// independent. Leaving out one contiguous block at a time and re-solving (cheap: the
/// blocks are constant-size accumulators) measures the estimate's real variability,
/// geometry included. The ratio over each well-determined direction, largest first, is
/// the inflation factor (never below 1). Errors correlated over longer than a block still
/// escape it (the GNSS-bias consider term covers the constant part).
pub(crate) fn jackknife_kappa(
    blocks: &[WahbaAccumulator],
    solution: &Solution,
    config: &CalibrationConfig,
    prior: &Prior,
) -> f64 {
    let k = blocks.len();
    if config.jackknife_blocks < 2 || k < 5 {
        return 1.0;
    }
    let full = solution.pod_from_body;
    let mut deltas = Vec::with_capacity(k);
    for leave in 0..k {
        let mut acc = WahbaAccumulator::default();
        for (j, b) in blocks.iter().enumerate() {
            if j != leave {
                acc.merge(b);
            }
        }
        let Ok(partial) = acc.solve(&config.solve, prior) else {
            return 1.0;
        };
        deltas.push((full.inverse() * partial.pod_from_body).scaled_axis());
    }
    let mean = deltas.iter().sum::<nalgebra::Vector3<f64>>() / k as f64;
    let mut jack = nalgebra::Matrix3::zeros();
    for d in &deltas {
        jack += (d - mean) * (d - mean).transpose();
    }
    jack *= (k as f64 - 1.0) / k as f64;
    let white = solution.covariance_body_rad2;
    let eigen = nalgebra::SymmetricEigen::new(white);
    let mut ratio: f64 = 1.0;
    for i in 0..3 {
        let v = eigen.eigenvectors.column(i).into_owned();
        if solution
            .held_axis_body
            .is_some_and(|a| a.dot(&v).abs() > 0.9)
        {
            continue;
        }
        let w = eigen.eigenvalues[i];
        if w > 0.0 {
            ratio = ratio.max((v.transpose() * jack * v)[(0, 0)] / w);
        }
    }
    ratio.sqrt()
}
