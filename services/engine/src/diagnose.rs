//! Diagnosis when the model does not fit: the residuals are far above what the tracker and
//! the GNSS accuracy predict, so the calibration's σ (which scales with them) is honest
//! about the spread but the estimate may be biased by something the model leaves out.
//!
//! Why a diagnosis and not just a number: the misfits that matter in practice have causes
//! the data can show, and each calls for a different fix —
//!
//! * **a time offset** between the tracker's stamps and the gimbal/attitude streams (a
//!   tracker that stamps its output, not the exposure): estimated by a 1-D search of the
//!   weighted residual sum over the offset, its σ the larger of the curvature's and a
//!   delete-a-block jackknife's, and applied when the data determine it;
//! * **yaw that follows the GNSS course** (single-GNSS autopilots report the course as the
//!   heading): the reported yaw agrees with the course of the vehicle's own GNSS velocity
//!   to within a tenth of a degree, which a real heading does not do with any wind or
//!   sideslip (in still air the two agree and the substitution does no harm, but then it is
//!   not what the residuals come from either);
//! * **a lever arm that does not match**: a correction of the pod's offset from the antenna
//!   fitted with the rotation (residuals that scale with 1/range) explains most of the
//!   residual sum;
//! * **a camera model that does not match** (a focal length a few % off the logged one, a
//!   principal point elsewhere): in the image plane the residuals grow linearly with the
//!   pixel's offset from the principal point (`m = k·x + b`: a focal scale `k` and a
//!   principal-point shift `b`), which a mounting rotation cannot absorb once the tracked
//!   pixel wanders off-centre; fitted with a small rotation, the focal scale with its σ.
//!
//! Nothing is named when none of these explains the residuals: `Unexplained` (an attitude
//! error that depends on the manoeuvre, a decoy on many frames…).

use std::collections::BTreeSet;

use nalgebra::{Matrix3, Rotation3, SMatrix, SVector, Vector3};

use boresight_schemas::VehicleId;

use crate::calibrate::{CalibrationConfig, CalibrationReport, Prepared};
use crate::observation::Observation;
use crate::residual::residual_angle_rad;
use crate::rotation::wrap_pi;
use crate::wahba::{Prior, WahbaAccumulator};
use boresight_schemas::fate::{Count, FrameReject};

/// …or when the outlier gate rejects more than this share of the frames. A model error
/// that depends on the regime makes the gate keep one regime and reject the others: 46 %
/// of the course-as-heading flight, ~10 % (the turns) of a flight whose attitude is 0.05 s
/// late. Clean flights with the simulator's wrong locks: at most 2.2 % (34 flights, in
/// `docs/ESTIMATOR.md`).
pub const MISFIT_OUTLIER_SHARE: f64 = 0.05;
/// A fitted lever-arm correction larger than this, m, is not a lever arm (a pod sits
/// within a metre or two of the antenna) but the fit absorbing another error.
pub const MAX_LEVER_ARM_CORRECTION_M: f64 = 2.0;
/// The residuals do not fit the model when their unit-weight σ (RMS of the residuals over
/// the σ each frame's weight predicts) is above this. Clean flights: 0.3–1.2 (measured in
/// `docs/ESTIMATOR.md`, the fit absorbs part of the GNSS error); the course-as-heading
/// flight: ~20.
pub const MISFIT_UNIT_WEIGHT_SIGMA: f64 = 3.0;
/// The time-offset search covers ± this, s.
pub const OFFSET_SEARCH_S: f64 = 0.5;
/// …first in steps of this, s…
pub const OFFSET_COARSE_STEP_S: f64 = 0.05;
/// …then, within one coarse step of the coarse minimum, in steps of this, s.
pub const OFFSET_STEP_S: f64 = 0.005;
/// An offset is applied when it is at least this many of its σ from zero…
pub const OFFSET_SIGNIFICANCE: f64 = 3.0;
/// …and, applied, it leaves no misfit or at most this share of the outliers.
pub const OFFSET_OUTLIER_RATIO: f64 = 0.5;
/// A fitted focal scale further than this from 1 is not a lens a few % off its data sheet
/// but the fit absorbing another error.
pub const MAX_FOCAL_SCALE_ERROR: f64 = 0.2;
/// A lever-arm correction is named when it leaves at most this share of the residual sum.
pub const EXPLAINED_RSS_RATIO: f64 = 0.5;
/// The reported yaw follows the course when their median absolute difference is below
/// this, radians (0.1°; a real heading differs from the course by the crab angle, degrees
/// in a few m/s of wind).
pub const COURSE_MATCH_RAD: f64 = 0.1 * std::f64::consts::PI / 180.0;
/// Velocity samples slower than this, m/s, have no meaningful course.
pub const MIN_COURSE_SPEED_MPS: f64 = 5.0;
/// Most frames the coarse time-offset grid uses (evenly spaced; the fine grid uses all).
pub const MAX_COARSE_FRAMES: usize = 2000;
/// Contiguous blocks of the time-offset jackknife.
const JACKKNIFE_BLOCKS: usize = 10;

/// A likely cause of residuals far above the noise.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MisfitCause {
    /// The tracker's stamps are offset from the gimbal/attitude streams (estimated, see
    /// [`Diagnosis::time_offsets`]).
    TimeOffset,
    /// The reported yaw is the GNSS course, not the heading.
    YawFollowsCourse,
    /// The logged lever arm does not match (see [`Diagnosis::lever_arm_correction_body_m`]).
    LeverArm,
    /// The logged camera model (focal length, principal point) does not match the camera
    /// (see [`Diagnosis::camera`]).
    CameraModel,
    /// None of the causes above explains the residuals (an attitude error that depends on
    /// the manoeuvre, a decoy on many frames, …).
    Unexplained,
}

impl MisfitCause {
    /// What the cause means, in a sentence for a person (the calibrate table, the report).
    pub fn describe(self) -> &'static str {
        match self {
            Self::TimeOffset => "a time offset between the tracker and the gimbal/attitude streams",
            Self::YawFollowsCourse => {
                "the reported yaw follows the GNSS course: the autopilot reports course as \
                 heading (the estimate is biased by the crab angle; log the true heading)"
            }
            Self::LeverArm => "the logged lever arm does not match",
            Self::CameraModel => {
                "the logged camera model does not match: residuals grow with the pixel's \
                 offset from the principal point (check the focal length and intrinsics)"
            }
            Self::Unexplained => "none the data can show (manoeuvre-dependent attitude error, …)",
        }
    }
}

/// How the camera differs from its logged model, as the residuals show it: measured
/// normalised image coordinates `m = k·x + b` of the true ones `x`.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CameraMismatch {
    /// True focal length over the logged one, `k` (1: as logged).
    pub focal_scale: f64,
    /// 1σ of that: the larger of the least-squares σ and a 10-block delete-a-block
    /// jackknife's (the residuals are correlated in time).
    pub focal_scale_sigma: f64,
    /// True principal point minus the logged one, px (u, v).
    pub principal_point_offset_px: [f64; 2],
    /// 1σ of that, px (as for the focal scale).
    pub principal_point_offset_sigma_px: [f64; 2],
    /// The residual sum left by a rotation and the focal scale over that left by the
    /// rotation alone.
    pub rss_ratio: f64,
    /// RMS offset of the kept frames' pixels from the principal point, px: what makes a
    /// focal error visible (and harmful).
    pub rms_pixel_offset_px: f64,
}

/// A stream whose stamps may be offset against the others.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OffsetStream {
    /// The tracker (against the gimbal, attitude and GNSS): a tracker that stamps its
    /// output, not the exposure. The pixel moves little while the gimbal follows the
    /// target, so this offset is often small in effect and poorly determined.
    Tracker,
    /// The flight controller's attitude (against the tracker, gimbal and GNSS): attitude
    /// stamped on arrival. Its effect is the body rate times the offset (a degree for
    /// 0.1 s in a 10°/s turn).
    Attitude,
}

/// How late the tracker's, the attitude's and the gimbal's stamps are read, ns (0: as
/// stamped).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub(crate) struct Lateness {
    pub(crate) tracker_ns: i64,
    pub(crate) attitude_ns: i64,
    pub(crate) gimbal_ns: i64,
}

impl Lateness {
    /// This one with `stream`'s lateness set to `late_ns`.
    fn with(mut self, stream: OffsetStream, late_ns: i64) -> Self {
        match stream {
            OffsetStream::Tracker => self.tracker_ns = late_ns,
            OffsetStream::Attitude => self.attitude_ns = late_ns,
        }
        self
    }
}

/// A stream's time offset against the others, as the data determine it.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TimeOffset {
    /// The stream.
    pub stream: OffsetStream,
    /// How much later its stamps are than the instant its samples show, s (a tracker that
    /// stamps its output: its latency; an attitude stamped on arrival: the link's delay).
    pub late_s: f64,
    /// 1σ of that, s: the larger of the residual curvature's and the jackknife's.
    pub sigma_s: f64,
    /// The residual sum at the coarse grid's minimum over that at zero offset.
    pub rss_ratio: f64,
    /// Whether the calibration reported is the one with the offset applied.
    pub applied: bool,
}

/// Why the model does not fit, when it does not.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Diagnosis {
    /// Unit-weight σ of the residuals of the calibration as first solved.
    pub unit_weight_sigma: f64,
    /// Share of its frames the outlier gate rejected.
    pub outlier_share: f64,
    /// Likely causes, most likely first.
    pub causes: Vec<MisfitCause>,
    /// The time-offset searches' results (the stream that explains most first; a second
    /// only after the first was applied), when the data determine an offset.
    pub time_offsets: Vec<TimeOffset>,
    /// Median |reported yaw − GNSS course|, radians, when the log has GNSS velocity.
    pub yaw_minus_course_rad: Option<f64>,
    /// The lever-arm correction fitted with the rotation (to add to the logged one), body
    /// axes, m, when it explains most of the residuals.
    pub lever_arm_correction_body_m: Option<[f64; 3]>,
    /// The camera's mismatch with its logged model, when it explains most of the residuals.
    #[serde(default)]
    pub camera: Option<CameraMismatch>,
}

/// Diagnoses `report` (made by `prepared` as stamped) and returns it with the diagnosis,
/// recalibrated with a time offset applied when the data determine one, and the streams'
/// lateness it was calibrated with.
pub(crate) fn diagnose(
    prepared: &mut Prepared<'_>,
    report: CalibrationReport,
    late: Lateness,
    config: &CalibrationConfig,
    prior: &Prior,
) -> (CalibrationReport, Lateness) {
    let unit_weight_sigma = report.optimal.unit_weight_sigma;
    let first_outlier_share = outlier_share(&report);
    if !misfit(&report) {
        return (report, late);
    }
    let mut causes = Vec::new();
    let excluded: BTreeSet<VehicleId> = report
        .suspect_targets
        .iter()
        .map(|s| s.target.clone())
        .collect();
    // The stream whose offset explains most, if the data determine it and it is what the
    // misfit came from (with it, the misfit is gone or the gate rejects at most half as
    // many frames); then, if the misfit remains, the other stream's, the first held.
    let mut report = report;
    let mut time_offsets: Vec<TimeOffset> = Vec::new();
    let mut late = late;
    for _ in 0..2 {
        if !misfit(&report) {
            break;
        }
        // The kept frames by their tracks' stamps (an applied tracker offset moved them).
        let kept: BTreeSet<u64> = report
            .observations
            .iter()
            .map(|o| o.stamp_ns.saturating_add_signed(late.tracker_ns))
            .collect();
        let truncate = config.outlier_gate_sigma * report.optimal.unit_weight_sigma.max(1.0);
        let mut best: Option<TimeOffset> = None;
        for stream in [OffsetStream::Attitude, OffsetStream::Tracker] {
            if time_offsets.iter().any(|t| t.stream == stream) {
                continue;
            }
            let Some(t) =
                estimate_time_offset(prepared, stream, late, &kept, &excluded, truncate, config)
            else {
                continue;
            };
            if best.is_none_or(|b| t.rss_ratio < b.rss_ratio) {
                best = Some(t);
            }
        }
        let Some(mut t) = best else {
            break;
        };
        let mut applied = false;
        if t.late_s.abs() > OFFSET_SIGNIFICANCE * t.sigma_s {
            let with = late.with(t.stream, (t.late_s * 1e9).round() as i64);
            if let Ok(shifted) = prepared.calibrate(config, prior, with, None)
                && (!misfit(&shifted)
                    || outlier_share(&shifted) <= OFFSET_OUTLIER_RATIO * outlier_share(&report))
            {
                report = shifted;
                late = with;
                applied = true;
            }
        }
        t.applied = applied;
        time_offsets.push(t);
        if !applied {
            break;
        }
        causes.push(MisfitCause::TimeOffset);
    }
    let still_misfit = misfit(&report);
    let yaw_minus_course_rad = median_yaw_minus_course(prepared);
    if still_misfit && yaw_minus_course_rad.is_some_and(|d| d < COURSE_MATCH_RAD) {
        causes.push(MisfitCause::YawFollowsCourse);
    }
    let rotation = report.optimal.pod_from_body.to_rotation_matrix();
    let mut lever_arm = if still_misfit {
        lever_arm_fit(&report.observations, &rotation)
    } else {
        None
    };
    let mut camera = if still_misfit {
        camera_fit(prepared, &report, late, &rotation)
    } else {
        None
    };
    // Both can absorb some of the other's signature; the one that leaves less is the
    // cause, the other the fit bending toward it.
    if let (Some((_, arm_ratio)), Some(cam)) = (lever_arm, camera) {
        if cam.rss_ratio <= arm_ratio {
            lever_arm = None;
        } else {
            camera = None;
        }
    }
    if lever_arm.is_some() {
        causes.push(MisfitCause::LeverArm);
    }
    if camera.is_some() {
        causes.push(MisfitCause::CameraModel);
    }
    if causes.is_empty() {
        causes.push(MisfitCause::Unexplained);
    }
    report.diagnosis = Some(Diagnosis {
        unit_weight_sigma,
        outlier_share: first_outlier_share,
        causes,
        time_offsets,
        yaw_minus_course_rad,
        lever_arm_correction_body_m: lever_arm.map(|(v, _)| [v.x, v.y, v.z]),
        camera,
    });
    (report, late)
}

/// Share of the frames that made observations that the outlier gate rejected.
fn outlier_share(report: &CalibrationReport) -> f64 {
    let outliers = report
        .rejected
        .get(&FrameReject::Outlier)
        .copied()
        .unwrap_or(0);
    outliers as f64 / (outliers + report.used() as Count).max(1) as f64
}

/// Whether `report`'s residuals are far above the noise ([`MISFIT_UNIT_WEIGHT_SIGMA`],
/// [`MISFIT_OUTLIER_SHARE`]).
pub(crate) fn misfit(report: &CalibrationReport) -> bool {
    report.optimal.unit_weight_sigma > MISFIT_UNIT_WEIGHT_SIGMA
        || outlier_share(report) > MISFIT_OUTLIER_SHARE
}

/// The vertex and curvature `a` (of `y ≈ y₀ + a(x − x₀)²`) of a least-squares parabola
/// through the points around the smallest `ys`; `None` at the grid's edge or when not
/// convex.
fn parabola_min(xs: &[f64], ys: &[f64]) -> Option<(f64, f64, f64)> {
    let (i, _) = ys.iter().enumerate().min_by(|a, b| a.1.total_cmp(b.1))?;
    if i < 2 || i + 2 >= ys.len() {
        return None;
    }
    // Centred on xs[i] for conditioning: y = c0 + c1·u + c2·u², u = x − xs[i].
    let mut m = Matrix3::zeros();
    let mut r = Vector3::zeros();
    for j in i - 2..=i + 2 {
        let u = xs[j] - xs[i];
        let row = Vector3::new(1.0, u, u * u);
        m += row * row.transpose();
        r += row * ys[j];
    }
    let c = m.lu().solve(&r)?;
    // Not convex, or not a number: no minimum.
    if c[2].is_nan() || c[2] <= 0.0 {
        return None;
    }
    let vertex = -c[1] / (2.0 * c[2]);
    Some((xs[i] + vertex, c[2], c[0] - c[1] * c[1] / (4.0 * c[2])))
}

/// The offset of `stream` against the others that minimises the residuals, over
/// ±[`OFFSET_SEARCH_S`]. At each offset every frame is re-aligned; the rotation is the best
/// fit of the frames the zero-offset calibration kept (`kept`, by stamp), and the objective
/// is the truncated residual sum of all frames (`Σ min(w·r², c²)`, c the outlier gate):
/// the frames an offset spoils most (turns) are the ones the zero-offset gate rejected, and
/// wrong locks, beyond the gate at any offset, add a constant. `None` when the minimum is
/// at the edge of the search or the frames are too few.
fn estimate_time_offset(
    prepared: &mut Prepared<'_>,
    stream: OffsetStream,
    late: Lateness,
    kept: &BTreeSet<u64>,
    excluded: &BTreeSet<VehicleId>,
    truncate: f64,
    config: &CalibrationConfig,
) -> Option<TimeOffset> {
    let tracks: Vec<_> = prepared
        .tracks
        .iter()
        .filter(|t| !excluded.contains(&t.target))
        .copied()
        .collect();
    let search = Search {
        tracks: &tracks,
        is_kept: tracks.iter().map(|t| kept.contains(&t.stamp_ns)).collect(),
        stream,
        late,
        cap: truncate * truncate,
    };
    // Coarse, then fine around the coarse minimum (the parabola is fitted on the fine grid).
    let grid = |centre: f64, half: f64, step: f64| -> Vec<f64> {
        let n = (half / step).round() as i64;
        (-n..=n).map(|i| centre + i as f64 * step).collect()
    };
    let coarse = grid(0.0, OFFSET_SEARCH_S, OFFSET_COARSE_STEP_S);
    // The coarse grid only locates the minimum: every k-th frame (at most
    // MAX_COARSE_FRAMES) and no jackknife; the fine grid, which gives the estimate and its
    // σ, uses every frame.
    let stride = tracks.len().div_ceil(MAX_COARSE_FRAMES).max(1);
    let coarse_search = Search {
        tracks: &search
            .tracks
            .iter()
            .step_by(stride)
            .copied()
            .collect::<Vec<_>>(),
        is_kept: search.is_kept.iter().step_by(stride).copied().collect(),
        ..search
    };
    let (coarse_full, _, _) = coarse_search.objectives(prepared, &coarse, false, config)?;
    let (i_min, rss_coarse_min) = coarse_full
        .iter()
        .copied()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(&b.1))?;
    let fine = grid(coarse[i_min], OFFSET_COARSE_STEP_S, OFFSET_STEP_S);
    let (full, leave_out, n) = search.objectives(prepared, &fine, true, config)?;
    prepared.aligner.set_attitude_late_ns(late.attitude_ns);
    prepared.aligner.set_gimbal_late_ns(late.gimbal_ns);
    let (estimate_s, curvature, rss_min) = parabola_min(&fine, &full)?;
    if estimate_s.abs() > OFFSET_SEARCH_S {
        return None;
    }
    // Least squares in one parameter: var = s² / a, with s² the unit-weight variance at the
    // minimum (2 residual components per frame, 3 + 1 parameters).
    let s2 = rss_min.max(0.0) / (2.0 * n as f64 - 4.0).max(1.0);
    let sigma_curvature_s = (s2 / curvature).sqrt();
    let mut partial = Vec::with_capacity(JACKKNIFE_BLOCKS);
    for out in &leave_out {
        partial.push(parabola_min(&fine, out)?.0);
    }
    let k = partial.len() as f64;
    let mean = partial.iter().sum::<f64>() / k;
    let sigma_jackknife_s =
        ((k - 1.0) / k * partial.iter().map(|d| (d - mean).powi(2)).sum::<f64>()).sqrt();
    let at_zero = coarse_full[coarse.len() / 2];
    Some(TimeOffset {
        stream,
        late_s: estimate_s,
        sigma_s: sigma_curvature_s.max(sigma_jackknife_s),
        rss_ratio: if at_zero > 0.0 {
            rss_coarse_min / at_zero
        } else {
            1.0
        },
        applied: false,
    })
}

/// One stream's time-offset search over a set of frames.
struct Search<'s, 't> {
    tracks: &'s [&'t boresight_schemas::Track],
    /// Whether each frame was kept by the calibration as stamped (the rotation's frames).
    is_kept: Vec<bool>,
    stream: OffsetStream,
    /// The other stream's lateness, held.
    late: Lateness,
    /// Truncation of a frame's normalised squared residual.
    cap: f64,
}

impl Search<'_, '_> {
    /// At each of `offsets_s`: the truncated residual sum of the frames that align at every
    /// offset, and (with `jackknife`) the same without each jackknife block; and how many
    /// frames.
    #[allow(clippy::type_complexity)]
    fn objectives(
        &self,
        prepared: &mut Prepared<'_>,
        offsets_s: &[f64],
        jackknife: bool,
        config: &CalibrationConfig,
    ) -> Option<(Vec<f64>, Vec<Vec<f64>>, usize)> {
        let mut built: Vec<Vec<Option<Observation>>> = Vec::with_capacity(offsets_s.len());
        let mut usable = vec![true; self.tracks.len()];
        for offset_s in offsets_s {
            let at = self.late.with(self.stream, (offset_s * 1e9).round() as i64);
            let row: Vec<Option<Observation>> = self
                .tracks
                .iter()
                .map(|t| prepared.observe(t, at, config).ok())
                .collect();
            for (u, o) in usable.iter_mut().zip(&row) {
                *u &= o.is_some();
            }
            built.push(row);
        }
        let n = usable.iter().filter(|u| **u).count();
        if n < 10 * JACKKNIFE_BLOCKS {
            return None;
        }
        let mut full = Vec::with_capacity(offsets_s.len());
        let mut leave_out: Vec<Vec<f64>> = (0..JACKKNIFE_BLOCKS)
            .map(|_| Vec::with_capacity(offsets_s.len()))
            .collect();
        for row in &built {
            // (observation, block, kept) of the usable frames.
            let frames: Vec<(&Observation, usize, bool)> = row
                .iter()
                .zip(&usable)
                .zip(&self.is_kept)
                .filter(|((_, u), _)| **u)
                .filter_map(|((o, _), k)| o.as_ref().map(|o| (o, *k)))
                .enumerate()
                .map(|(i, (o, k))| (o, i * JACKKNIFE_BLOCKS / n, k))
                .collect();
            let mut blocks = vec![WahbaAccumulator::default(); JACKKNIFE_BLOCKS];
            for (o, b, k) in &frames {
                if *k {
                    blocks[*b].add(o);
                }
            }
            let objective = |leave: Option<usize>| -> f64 {
                let mut acc = WahbaAccumulator::default();
                for (j, b) in blocks.iter().enumerate() {
                    if Some(j) != leave {
                        acc.merge(b);
                    }
                }
                let rotation = acc.best_fit();
                frames
                    .iter()
                    .filter(|(_, b, _)| Some(*b) != leave)
                    .map(|(o, _, _)| {
                        (o.weight * residual_angle_rad(o, &rotation).powi(2)).min(self.cap)
                    })
                    .sum()
            };
            full.push(objective(None));
            if jackknife {
                for (leave, out) in leave_out.iter_mut().enumerate() {
                    out.push(objective(Some(leave)));
                }
            }
        }
        Some((full, leave_out, n))
    }
}

/// Median |reported yaw − course of the GNSS velocity| over the attitude samples bracketed
/// by two velocity samples (linearly interpolated) faster than [`MIN_COURSE_SPEED_MPS`].
fn median_yaw_minus_course(prepared: &Prepared<'_>) -> Option<f64> {
    let mut velocity = prepared.velocity_ned_mps.clone();
    velocity.sort_by_key(|(t, _)| *t);
    let mut differences = Vec::new();
    for (t, yaw) in &prepared.yaw_rad {
        let after = velocity.partition_point(|(tv, _)| tv < t);
        let (Some((t0, v0)), Some((t1, v1))) = (
            after.checked_sub(1).and_then(|i| velocity.get(i)),
            velocity.get(after),
        ) else {
            continue;
        };
        let f = if t1 > t0 {
            (t - t0) as f64 / (t1 - t0) as f64
        } else {
            0.0
        };
        let north = v0[0] + f * (v1[0] - v0[0]);
        let east = v0[1] + f * (v1[1] - v0[1]);
        if north.hypot(east) < MIN_COURSE_SPEED_MPS {
            continue;
        }
        differences.push(wrap_pi(yaw - east.atan2(north)).abs());
    }
    if differences.is_empty() {
        return None;
    }
    differences.sort_by(f64::total_cmp);
    Some(differences[differences.len() / 2])
}

/// A lever-arm correction fitted with a small rotation correction (linearised about
/// `rotation`), when it leaves at most [`EXPLAINED_RSS_RATIO`] of the rotation-only
/// residual sum and is at least [`OFFSET_SIGNIFICANCE`] σ from zero on some axis. The
/// residual `Rᵀp − l` of a frame is `δθ × l − (I − l lᵀ)·Δt/ρ` to first order, Δt the
/// correction to the logged lever arm (body axes).
fn lever_arm_fit(
    observations: &[Observation],
    rotation: &Rotation3<f64>,
) -> Option<(Vector3<f64>, f64)> {
    type M6 = SMatrix<f64, 6, 6>;
    type V6 = SVector<f64, 6>;
    let (mut normal, mut rhs) = (M6::zeros(), V6::zeros());
    let (mut normal3, mut rhs3) = (Matrix3::zeros(), Vector3::zeros());
    let mut rss0 = 0.0;
    for o in observations {
        if !o.range_m.is_finite() {
            return None;
        }
        let l = o.l_body;
        let e = rotation.transpose() * o.p_pod - l;
        let rot = -l.cross_matrix();
        let arm = -(Matrix3::identity() - l * l.transpose()) / o.range_m;
        let mut a = SMatrix::<f64, 3, 6>::zeros();
        a.fixed_view_mut::<3, 3>(0, 0).copy_from(&rot);
        a.fixed_view_mut::<3, 3>(0, 3).copy_from(&arm);
        normal += a.transpose() * a * o.weight;
        rhs += a.transpose() * e * o.weight;
        normal3 += rot.transpose() * rot * o.weight;
        rhs3 += rot.transpose() * e * o.weight;
        rss0 += o.weight * e.norm_squared();
    }
    let inverse = normal.try_inverse()?;
    let x = inverse * rhs;
    let x3 = normal3.try_inverse()? * rhs3;
    // RSS after a linear fit: rss0 − xᵀ·rhs.
    let rss6 = (rss0 - x.dot(&rhs)).max(0.0);
    let rss3 = (rss0 - x3.dot(&rhs3)).max(f64::MIN_POSITIVE);
    let dof = (2.0 * observations.len() as f64 - 6.0).max(1.0);
    let s2 = rss6 / dof;
    let correction = Vector3::new(x[3], x[4], x[5]);
    let significant = (0..3)
        .any(|k| correction[k].abs() > OFFSET_SIGNIFICANCE * (s2 * inverse[(3 + k, 3 + k)]).sqrt());
    (rss6 <= EXPLAINED_RSS_RATIO * rss3
        && significant
        && correction.norm() <= MAX_LEVER_ARM_CORRECTION_M)
        .then_some((correction, rss6 / rss3))
}

/// A focal-scale and principal-point correction fitted with a small rotation of the pod
/// (linearised about `rotation`, in normalised image coordinates of the logged camera
/// model), when it leaves at most [`EXPLAINED_RSS_RATIO`] of the rotation-only residual
/// sum and the focal scale or the principal point is at least [`OFFSET_SIGNIFICANCE`] σ
/// from the logged one. A frame's residual `m − x̂` (measured minus predicted, `x̂` the
/// projection of `R_cam_pod·R̂·l`) is `J·δθ + (k − 1)·x̂ + b` to first order.
fn camera_fit(
    prepared: &mut Prepared<'_>,
    report: &CalibrationReport,
    late: Lateness,
    rotation: &Rotation3<f64>,
) -> Option<CameraMismatch> {
    type M6 = SMatrix<f64, 6, 6>;
    type V6 = SVector<f64, 6>;
    // The kept frames, by their tracks' stamps (an applied tracker offset moved them).
    let kept: std::collections::BTreeMap<u64, &Observation> = report
        .observations
        .iter()
        .map(|o| (o.stamp_ns.saturating_add_signed(late.tracker_ns), o))
        .collect();
    let tracks: Vec<_> = prepared
        .tracks
        .iter()
        .filter(|t| kept.contains_key(&t.stamp_ns))
        .copied()
        .collect();
    // Per frame: the 2×6 design rows, the residual, the weight.
    let mut rows: Vec<(SMatrix<f64, 2, 6>, nalgebra::Vector2<f64>, f64)> = Vec::new();
    let mut sum_offset2 = 0.0;
    let mut focal_over_pitch = [0.0; 2];
    for track in tracks {
        let (Some(observation), Ok(inputs)) =
            (kept.get(&track.stamp_ns), prepared.inputs(track, late))
        else {
            continue;
        };
        let camera = inputs.camera;
        let weight = observation.weight;
        let scale = [
            camera.pixel_pitch_m[0] / camera.focal_length_m,
            camera.pixel_pitch_m[1] / camera.focal_length_m,
        ];
        let measured = nalgebra::Vector2::new(
            (inputs.pixel[0] - camera.principal_point_px[0]) * scale[0],
            (inputs.pixel[1] - camera.principal_point_px[1]) * scale[1],
        );
        let q = rotation * observation.l_body;
        let d = inputs.cam_from_pod * q;
        if d.x <= 0.0 {
            continue;
        }
        let predicted = nalgebra::Vector2::new(d.y / d.x, d.z / d.x);
        let projection = SMatrix::<f64, 2, 3>::new(
            -d.y / (d.x * d.x),
            1.0 / d.x,
            0.0,
            -d.z / (d.x * d.x),
            0.0,
            1.0 / d.x,
        );
        // p = exp([δ]×)·q ≈ q + δ × q, so δd = −C·[q]×·δ.
        let rot = projection * (-(inputs.cam_from_pod.matrix() * q.cross_matrix()));
        let mut a = SMatrix::<f64, 2, 6>::zeros();
        a.fixed_view_mut::<2, 3>(0, 0).copy_from(&rot);
        a[(0, 3)] = predicted.x;
        a[(1, 3)] = predicted.y;
        a[(0, 4)] = 1.0;
        a[(1, 5)] = 1.0;
        rows.push((a, measured - predicted, weight));
        sum_offset2 += (measured.x / scale[0]).powi(2) + (measured.y / scale[1]).powi(2);
        focal_over_pitch = [1.0 / scale[0], 1.0 / scale[1]];
    }
    let n = rows.len();
    if n < 10 * JACKKNIFE_BLOCKS {
        return None;
    }
    // Normal equations per contiguous block (time order), for the jackknife.
    let mut blocks = vec![(M6::zeros(), V6::zeros(), 0.0); JACKKNIFE_BLOCKS];
    let (mut normal3, mut rhs3) = (Matrix3::zeros(), Vector3::zeros());
    for (i, (a, r, w)) in rows.iter().enumerate() {
        let b = &mut blocks[i * JACKKNIFE_BLOCKS / n];
        b.0 += a.transpose() * a * *w;
        b.1 += a.transpose() * r * *w;
        b.2 += *w * r.norm_squared();
        let a3 = a.fixed_view::<2, 3>(0, 0);
        normal3 += a3.transpose() * a3 * *w;
        rhs3 += a3.transpose() * r * *w;
    }
    let solve = |leave: Option<usize>| -> Option<(V6, M6, f64, f64)> {
        let (mut normal, mut rhs, mut rss0) = (M6::zeros(), V6::zeros(), 0.0);
        for (j, b) in blocks.iter().enumerate() {
            if Some(j) != leave {
                normal += b.0;
                rhs += b.1;
                rss0 += b.2;
            }
        }
        let inverse = normal.try_inverse()?;
        let x = inverse * rhs;
        Some((x, inverse, (rss0 - x.dot(&rhs)).max(0.0), rss0))
    };
    let (x, inverse, rss6, rss0) = solve(None)?;
    let x3 = normal3.try_inverse()? * rhs3;
    let rss3 = (rss0 - x3.dot(&rhs3)).max(f64::MIN_POSITIVE);
    let s2 = rss6 / (2.0 * n as f64 - 6.0).max(1.0);
    let mut partial = Vec::with_capacity(JACKKNIFE_BLOCKS);
    for leave in 0..JACKKNIFE_BLOCKS {
        partial.push(solve(Some(leave))?.0);
    }
    let k = partial.len() as f64;
    let sigma = |index: usize| {
        let mean = partial.iter().map(|p| p[index]).sum::<f64>() / k;
        let jackknife = ((k - 1.0) / k
            * partial
                .iter()
                .map(|p| (p[index] - mean).powi(2))
                .sum::<f64>())
        .sqrt();
        (s2 * inverse[(index, index)]).sqrt().max(jackknife)
    };
    let (sigma_focal, sigma_u, sigma_v) = (sigma(3), sigma(4), sigma(5));
    // The cause is named on the focal scale alone: rotation and scale must explain most of
    // the residual sum. A principal-point shift is, to first order, a mounting rotation (a
    // shift along the image's u axis turns about the pan axis): alone it barely changes
    // the residuals, and with the shift free the fit absorbs other systematic errors into
    // it (the course-as-heading flight: a "shift" of 40 ± 11 px and a "scale" of 0.35).
    let (mut normal4, mut rhs4, mut rss0_all) = (
        SMatrix::<f64, 4, 4>::zeros(),
        SVector::<f64, 4>::zeros(),
        0.0,
    );
    for b in &blocks {
        normal4 += b.0.fixed_view::<4, 4>(0, 0);
        rhs4 += b.1.fixed_rows::<4>(0);
        rss0_all += b.2;
    }
    let x4 = normal4.try_inverse()? * rhs4;
    let rss4 = (rss0_all - x4.dot(&rhs4)).max(0.0);
    let significant = x[3].abs() > OFFSET_SIGNIFICANCE * sigma_focal;
    let plausible = x[3].abs() <= MAX_FOCAL_SCALE_ERROR;
    let rss_ratio = rss4 / rss3;
    (rss6 <= rss0 && rss_ratio <= EXPLAINED_RSS_RATIO && significant && plausible).then_some(
        CameraMismatch {
            focal_scale: 1.0 + x[3],
            focal_scale_sigma: sigma_focal,
            // m = k·x + b with b = (c_true − c_logged)·pitch/f.
            principal_point_offset_px: [x[4] * focal_over_pitch[0], x[5] * focal_over_pitch[1]],
            principal_point_offset_sigma_px: [
                sigma_u * focal_over_pitch[0],
                sigma_v * focal_over_pitch[1],
            ],
            rss_ratio,
            rms_pixel_offset_px: (sum_offset2 / n as f64).sqrt(),
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_parabola_finds_a_vertex_between_grid_points() {
        let xs: Vec<f64> = (-10..=10).map(|i| f64::from(i) * 0.01).collect();
        let ys: Vec<f64> = xs
            .iter()
            .map(|x| 5.0 + 300.0 * (x - 0.0337).powi(2))
            .collect();
        let (x0, a, y0) = parabola_min(&xs, &ys).expect("a minimum");
        assert!((x0 - 0.0337).abs() < 1e-12 && (a - 300.0).abs() < 1e-9 && (y0 - 5.0).abs() < 1e-9);
        // At the grid's edge: not determined.
        let ys: Vec<f64> = xs.iter().map(|x| (x - 0.2).powi(2)).collect();
        assert_eq!(parabola_min(&xs, &ys), None);
    }
}
