//! Offline calibration of one vehicle from a set of messages: align, build, gate
//! outliers, solve. The online calibrator runs the same pieces incrementally.

use std::collections::BTreeMap;

use boresight_schemas::{Message, Track, VehicleId};

use crate::align::{Aligner, RejectReason, SyncConfig};
use crate::diagnose::{Diagnosis, Lateness};
use crate::geodesy::GeodesyModel;
use crate::observation::{Observation, WeightConfig, build_observation};
use crate::residual::{ResidualMae, residual_angle_rad, residual_mae};
use crate::statistical::{StatisticalAccumulator, StatisticalSolution};
use crate::suspect::{SuspectTarget, find_suspects};
use crate::wahba::{BiasSensitivity, Prior, Solution, SolveConfig, SolveError, WahbaAccumulator};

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
}

/// What the GNSS consider covariance assumes about how long a position error persists.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GnssErrorPersistence {
    /// Constant over the whole log (the model before issue 10; too optimistic when the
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
        }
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
    /// Frames rejected, by reason key.
    pub rejected: BTreeMap<String, usize>,
    /// Stream samples left out, by [`crate::align::SampleRejectReason::key`] (a fix stamped
    /// far from the frames or implausibly far from the previous one, same-stamp samples
    /// that disagree).
    pub rejected_samples: BTreeMap<String, u64>,
    /// Observations used, per target.
    pub targets: BTreeMap<VehicleId, usize>,
    /// The observations used.
    pub observations: Vec<Observation>,
    /// Targets whose broadcast positions disagree with the pod, excluded (worst first).
    pub suspect_targets: Vec<SuspectTarget>,
    /// When the residuals are far above the noise: by how much and the likely causes the
    /// data show. `None`: the model fits.
    pub diagnosis: Option<Diagnosis>,
}

impl CalibrationReport {
    /// Number of observations used.
    pub fn used(&self) -> usize {
        self.observations.len()
    }

    /// Number of frames rejected.
    pub fn rejected_total(&self) -> usize {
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
        rejected: BTreeMap<String, usize>,
    },
    /// The solve of this vehicle panicked (a bug): reported for it, the other vehicles
    /// of the pass go on.
    #[error("the calibration of {0} failed internally (a bug: please report it with the log)")]
    Panicked(VehicleId),
    /// The solver failed.
    #[error(transparent)]
    Solve(#[from] SolveError),
}

fn summarise(rejected: &BTreeMap<String, usize>) -> String {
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
    let report = prepared.calibrate(config, prior, Lateness::default())?;
    let mut report = crate::diagnose::diagnose(&mut prepared, report, config, prior);
    report.rejected_samples = prepared.aligner.rejected_samples();
    Ok(report)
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
        self.inputs(track, late)
            .and_then(|inputs| Ok(build_observation(&inputs, config.geodesy, &config.weights)?))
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
        self.aligner.align(track)
    }

    /// The calibration with the streams' stamps read as `late` says.
    pub(crate) fn calibrate(
        &mut self,
        config: &CalibrationConfig,
        prior: &Prior,
        late: Lateness,
    ) -> Result<CalibrationReport, CalibrateError> {
        let vehicle = &self.vehicle.clone();
        let tracks = self.tracks.clone();
        let mut rejected: BTreeMap<String, usize> = BTreeMap::new();
        let mut candidates: Vec<(Observation, &VehicleId)> = Vec::with_capacity(tracks.len());
        for track in tracks {
            match self.observe(track, late, config) {
                Ok(obs) => candidates.push((obs, &track.target)),
                Err(reason) => *rejected.entry(reason.key()).or_default() += 1,
            }
        }
        calibrate_candidates(vehicle, candidates, rejected, config, prior)
    }
}

pub(crate) fn calibrate_candidates(
    vehicle: &VehicleId,
    mut candidates: Tagged<'_>,
    mut rejected: BTreeMap<String, usize>,
    config: &CalibrationConfig,
    prior: &Prior,
) -> Result<CalibrationReport, CalibrateError> {
    let too_few =
        |used: usize, rejected: &BTreeMap<String, usize>| CalibrateError::TooFewObservations {
            used,
            needed: config.min_observations,
            rejected: rejected.clone(),
        };
    if candidates.len() < config.min_observations.max(2) {
        return Err(too_few(candidates.len(), &rejected));
    }

    let suspect_targets = find_suspects(&candidates, config, prior);
    if !suspect_targets.is_empty() {
        let before = candidates.len();
        candidates.retain(|(_, t)| !suspect_targets.iter().any(|s| &s.target == *t));
        *rejected
            .entry(RejectReason::SuspectTarget.key())
            .or_default() += before - candidates.len();
    }

    let (solution, kept) = solve_with_gating(&candidates, config, prior, &mut rejected)?;
    // The frames kept are a copy: the candidates' memory is not needed any more.
    drop(candidates);
    if kept.len() < config.min_observations.max(2) {
        return Err(too_few(kept.len(), &rejected));
    }
    let solution = with_sigma_layers(&kept, solution, config, prior);

    let mut statistical = StatisticalAccumulator::default();
    let mut targets: BTreeMap<VehicleId, usize> = BTreeMap::new();
    for (obs, target) in &kept {
        statistical.add(obs);
        *targets.entry((*target).clone()).or_default() += 1;
    }
    let observations: Vec<Observation> = kept.into_iter().map(|(o, _)| o).collect();
    let residual = residual_mae(&observations, &solution.pod_from_body.to_rotation_matrix());
    Ok(CalibrationReport {
        vehicle: vehicle.clone(),
        optimal: solution,
        statistical: statistical.solve().unwrap_or(StatisticalSolution {
            yaw_rad: f64::NAN,
            pitch_rad: f64::NAN,
            count: 0,
        }),
        residual_mae: residual,
        rejected,
        rejected_samples: BTreeMap::new(),
        targets,
        observations,
        suspect_targets,
        diagnosis: None,
    })
}

/// `solution` (of `kept`) with the σ layers beyond white noise: the jackknife's inflation
/// and the GNSS consider covariance.
pub(crate) fn with_sigma_layers(
    kept: &[(Observation, &VehicleId)],
    mut solution: Solution,
    config: &CalibrationConfig,
    prior: &Prior,
) -> Solution {
    let kappa = jackknife_inflation(kept, &solution, config, prior);
    solution.inflate(kappa, prior);
    if config.consider_gnss_bias {
        let mut information = WahbaAccumulator::default();
        let mut sensitivity = BiasSensitivity::default();
        for (obs, _) in kept {
            information.add(obs);
            sensitivity.add(obs);
        }
        let consider = config.gnss_error_persistence.covariance(
            &sensitivity,
            &information.information(),
            solution.held_axis_body.as_ref(),
        );
        solution.add_covariance(&consider);
    }
    solution
}

/// Observations with the target each came from.
pub(crate) type Tagged<'t> = Vec<(Observation, &'t VehicleId)>;

/// Solves, rejects residuals beyond the robust gate, and solves again until stable.
///
/// The first solve is on the frames of the largest consensus ([`crate::robust`]), not on
/// all of them: wrong frames that agree with each other (a decoy followed for seconds)
/// would otherwise drag it between the two and hide themselves in the residuals' scale.
/// Each round then re-judges every frame against the latest solution, so a good frame left
/// out of the consensus (a block that straddles a wrong-lock stretch) comes back.
pub(crate) fn solve_with_gating<'t>(
    candidates: &[(Observation, &'t VehicleId)],
    config: &CalibrationConfig,
    prior: &Prior,
    rejected: &mut BTreeMap<String, usize>,
) -> Result<(Solution, Tagged<'t>), CalibrateError> {
    // Median of a 2-D Gaussian residual's magnitude is σ·√(2 ln 2).
    const RAYLEIGH_MEDIAN: f64 = 1.177_410_022_515_474_6;
    const MAX_ROUNDS: usize = 8;
    let accumulate = |members: &[bool]| {
        let mut acc = WahbaAccumulator::default();
        for ((o, _), _) in candidates.iter().zip(members).filter(|(_, m)| **m) {
            acc.add(o);
        }
        acc
    };
    let observations: Vec<Observation> = candidates.iter().map(|(o, _)| *o).collect();
    let mut members =
        match crate::robust::consensus(&observations, &prior.pod_from_body.to_rotation_matrix()) {
            Some((_, m)) if m.iter().filter(|x| **x).count() >= 2 => m,
            _ => vec![true; candidates.len()],
        };
    let mut acc = accumulate(&members);
    let mut solution = acc.solve(&config.solve, prior)?;
    for _ in 0..MAX_ROUNDS {
        // Residuals against the data's best fit, not against a solution with an axis held
        // at the prior: the frames that make a weak axis observable (the first turn) would
        // disagree with the held angle and be thrown away.
        let rotation = if solution.observable {
            solution.pod_from_body.to_rotation_matrix()
        } else {
            acc.best_fit()
        };
        let normalised: Vec<f64> = observations
            .iter()
            .map(|o| residual_angle_rad(o, &rotation) * o.weight.sqrt())
            .collect();
        let mut sorted: Vec<f64> = normalised
            .iter()
            .zip(&members)
            .filter(|(_, m)| **m)
            .map(|(z, _)| *z)
            .collect();
        sorted.sort_by(f64::total_cmp);
        // Never tighter than the weights' own σ (unit weight 1), which counts the GNSS
        // error seen from the frame's range: within one geometry the fit absorbs most of
        // that error, so the residuals' median can be well below it (0.56 in the demo's
        // uav-6 before its first turn), and the frames of a new geometry, which see the
        // same GNSS error from another direction, would fall outside a gate set by it.
        let robust_sigma =
            (sorted.get(sorted.len() / 2).copied().unwrap_or(0.0) / RAYLEIGH_MEDIAN).max(1.0);
        let gate = config.outlier_gate_sigma * robust_sigma;
        let next: Vec<bool> = observations
            .iter()
            .zip(&normalised)
            .map(|(o, z)| !(*z > gate && z / o.weight.sqrt() > config.outlier_floor_rad))
            .collect();
        if next == members || next.iter().filter(|m| **m).count() < 2 {
            break;
        }
        members = next;
        acc = accumulate(&members);
        solution = acc.solve(&config.solve, prior)?;
    }
    let before = candidates.len();
    let kept: Tagged<'t> = candidates
        .iter()
        .zip(&members)
        .filter(|(_, m)| **m)
        .map(|(c, _)| *c)
        .collect();
    let dropped = before - kept.len();
    if dropped > 0 {
        *rejected.entry(RejectReason::Outlier.key()).or_default() += dropped;
    }
    Ok((solution, kept))
}

/// How much the delete-a-block jackknife says σ must grow (offline: equal-count blocks).
fn jackknife_inflation(
    kept: &[(Observation, &VehicleId)],
    solution: &Solution,
    config: &CalibrationConfig,
    prior: &Prior,
) -> f64 {
    let k = config.jackknife_blocks;
    if k < 2 || kept.len() < 10 * k {
        return 1.0;
    }
    let mut blocks = vec![WahbaAccumulator::default(); k];
    for (i, (obs, _)) in kept.iter().enumerate() {
        blocks[i * k / kept.len()].add(obs);
    }
    jackknife_kappa(&blocks, solution, config, prior)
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
