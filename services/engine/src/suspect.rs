//! Suspect targets: a cooperative target whose broadcast positions disagree with what the
//! pod sees (a spoofed or wrongly-datumed fix, a receiver that jumped mid-flight).
//!
//! Why it needs its own test: a constant offset of tens of metres on one target's fixes is,
//! within one geometry, indistinguishable from a mounting error, and its frames agree with
//! each other — a second cluster, like a decoy, that the outlier gate either rejects frame
//! by frame (and keeps feeding to the online rival) or, if it dominates, accepts. With at
//! least two targets the others fix the rotation: under it, every frame of an honest target
//! fits within its own σ (tracker and GNSS, the weight's) plus the estimate's σ along the
//! ray, whereas a displaced target's frames do not, *persistently*: from some time on (the
//! start of the flight for a wrong datum, the jump for a receiver jump) nearly all of them.
//! A wrong lock also fails the test, but for seconds at a time, and the tracker comes back;
//! the persistence (at least [`SUSPECT_MIN_S`] of the target's frames with at least
//! [`SUSPECT_SHARE`] of them inconsistent, up to its newest frame) is what tells a
//! broadcast that is wrong from a tracker that was briefly wrong.
//!
//! A suspect is excluded as a whole (all its frames, before the jump too: a receiver that
//! jumped once is not trusted again) and named. A single target cannot be judged this way:
//! nothing independent fixes the rotation, and its offset is partly absorbed by it.

use boresight_schemas::VehicleId;
use boresight_schemas::fate::FrameCounts;

use crate::calibrate::{CalibrationConfig, Failed, solve_with_gating, with_sigma_layers};
use crate::frames::Frames;
use crate::observation::Observation;
use crate::residual::{prediction_sigma_rad, residual_angle_rad};
use crate::wahba::{Prior, Solution};

/// Share of a target's judged frames, from some time to its newest, that must be
/// inconsistent for it to be a suspect.
pub const SUSPECT_SHARE: f64 = 0.8;
/// …over at least this span of its frames, s (wrong locks last seconds; the demo's and
/// the coverage campaign's last 0.5 s, the decoy windows of the breakdown test up to 7 s).
pub const SUSPECT_MIN_S: f64 = 10.0;
/// …and at least this many frames.
pub const SUSPECT_MIN_FRAMES: usize = 100;
/// Online, a run of inconsistent frames is broken when, after this many frames, fewer than
/// [`SUSPECT_SHARE`] of them are inconsistent.
const RUN_MIN_FRAMES: u64 = 20;

/// A target whose broadcast positions disagree with the pod.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SuspectTarget {
    /// The target.
    pub target: VehicleId,
    /// Its frames, all excluded from the estimate.
    pub observations: usize,
    /// Exposure time of its first frame of the inconsistent stretch, ns since the epoch
    /// (the jump, or the first frame for an offset present from the start).
    pub inconsistent_from_ns: u64,
    /// Share of its frames from then on that the other targets' rotation does not explain.
    pub inconsistent_share: f64,
    /// Median residual angle of those frames under that rotation, radians.
    pub median_residual_rad: f64,
}

/// Whether `obs` is inconsistent with `solution`: its residual beyond `gate_sigma` times
/// its own σ (scaled by the unit-weight σ, never below 1, as the outlier gate does) and the
/// estimate's σ along its ray in quadrature, and above `floor_rad`. Returns the residual
/// angle and the verdict.
pub fn inconsistent(
    obs: &Observation,
    solution: &Solution,
    gate_sigma: f64,
    floor_rad: f64,
) -> (f64, bool) {
    let angle = residual_angle_rad(obs, &solution.pod_from_body.to_rotation_matrix());
    let own = solution.unit_weight_sigma.max(1.0) / obs.weight.sqrt();
    let predicted = prediction_sigma_rad(&obs.l_body, &solution.covariance_body_rad2);
    (
        angle,
        angle > gate_sigma * own.hypot(predicted) && angle > floor_rad,
    )
}

/// The persistent inconsistency of one target's frames, in time order, each with its
/// stamp, residual angle and verdict: the index of the step, its share of inconsistent
/// frames from there to the newest, and their median residual angle. `None` unless some
/// suffix has at least [`SUSPECT_SHARE`] inconsistent, spanning [`SUSPECT_MIN_S`] and
/// [`SUSPECT_MIN_FRAMES`]. Among those suffixes the step is the most likely change point of
/// a two-segment Bernoulli model (maximum log-likelihood, the earliest on a tie), so a jump
/// is placed where it happened, not as early as the share allows.
pub fn persistent_step(frames: &[(u64, f64, bool)]) -> Option<(usize, f64, f64)> {
    let newest_ns = frames.last()?.0;
    let total_bad = frames.iter().filter(|f| f.2).count();
    let mut scan = StepScan::new(newest_ns, frames.len(), total_bad);
    for (stamp_ns, _, inconsistent) in frames {
        scan.push(*stamp_ns, *inconsistent);
    }
    let (k, share, _) = scan.step()?;
    Some((k, share, median(frames[k..].iter().map(|f| f.1).collect())))
}

/// The median (the upper one of an even count) of `values`, by total order.
fn median(mut values: Vec<f64>) -> f64 {
    let middle = values.len() / 2;
    if values.is_empty() {
        return f64::NAN;
    }
    // Selection gives the element a full sort would put there (values equal under the
    // total order are the same bits).
    values.select_nth_unstable_by(middle, f64::total_cmp);
    values[middle]
}

/// [`persistent_step`]'s scan, one frame at a time, given the target's frame count, its
/// inconsistent frames and its newest frame's stamp (from an earlier pass).
#[derive(Clone, Copy, Debug)]
struct StepScan {
    newest_ns: u64,
    n: usize,
    total_bad: usize,
    seen: usize,
    bad_before: usize,
    /// Log-likelihood, step, share, the step's stamp.
    best: Option<(f64, usize, f64, u64)>,
}

impl StepScan {
    fn new(newest_ns: u64, n: usize, total_bad: usize) -> Self {
        Self {
            newest_ns,
            n,
            total_bad,
            seen: 0,
            bad_before: 0,
            best: None,
        }
    }

    fn push(&mut self, stamp_ns: u64, inconsistent: bool) {
        let entropy = |bad: usize, count: usize| -> f64 {
            if count == 0 || bad == 0 || bad == count {
                return 0.0;
            }
            let p = bad as f64 / count as f64;
            count as f64 * (p * p.ln() + (1.0 - p) * (1.0 - p).ln())
        };
        let k = self.seen;
        let after = self.n - k;
        let bad_after = self.total_bad - self.bad_before;
        let share = bad_after as f64 / after as f64;
        let span_s = self.newest_ns.saturating_sub(stamp_ns) as f64 * 1e-9;
        if share >= SUSPECT_SHARE && after >= SUSPECT_MIN_FRAMES && span_s >= SUSPECT_MIN_S {
            let ll = entropy(self.bad_before, k) + entropy(bad_after, after);
            if self.best.is_none_or(|(b, _, _, _)| ll > b) {
                self.best = Some((ll, k, share, stamp_ns));
            }
        }
        self.bad_before += usize::from(inconsistent);
        self.seen += 1;
    }

    /// The step, its share and its stamp, if there is one.
    fn step(&self) -> Option<(usize, f64, u64)> {
        self.best
            .map(|(_, k, share, stamp_ns)| (k, share, stamp_ns))
    }
}

/// The suspects among `frames` (batch order; `targets`: ids by target index), worst first:
/// while at least two targets remain, each remaining target's frames are judged against
/// the robust estimate (consensus start, gating, σ layers) of all remaining frames, and the
/// target with the most persistently inconsistent frames, if any, becomes a suspect and
/// leaves the pool. The estimate is observable or nothing is judged (a held axis is not
/// known well enough). Each round is a few passes over the frames, holding a mask bit per
/// frame and, for the worst target, its residual angles (for their median).
///
/// When no target is suspect, the first round's estimate (its solution with the σ layers,
/// the frames it kept and the outliers it rejected) is the calibration of all the frames,
/// and is handed back so that it is not made twice.
pub(crate) fn find_suspects<F: Frames + ?Sized>(
    frames: &F,
    targets: &[VehicleId],
    config: &CalibrationConfig,
    prior: &Prior,
) -> Result<(Vec<SuspectTarget>, Option<AllFrames>), F::Error> {
    let mut suspects: Vec<SuspectTarget> = Vec::new();
    let mut first: Option<AllFrames> = None;
    let mut excluded = vec![false; targets.len()];
    // Targets in id order (ties go to the first).
    let mut by_id: Vec<usize> = (0..targets.len()).collect();
    by_id.sort_by(|a, b| targets[*a].cmp(&targets[*b]));
    loop {
        let mut pool = vec![false; frames.len()];
        let mut in_pool = 0usize;
        let mut present = vec![false; targets.len()];
        frames.for_each(|i, _, t| {
            let t = t as usize;
            if !excluded.get(t).copied().unwrap_or(true) {
                pool[i] = true;
                in_pool += 1;
                present[t] = true;
            }
        })?;
        if present.iter().filter(|p| **p).count() < 2 || in_pool < config.min_observations.max(2) {
            break;
        }
        let mut scratch = FrameCounts::new();
        let (solution, kept) = match solve_with_gating(frames, &pool, config, prior, &mut scratch) {
            Ok(solved) => solved,
            Err(Failed::Read(e)) => return Err(e),
            Err(Failed::Calibrate(_)) => break,
        };
        let solution = with_sigma_layers(frames, &kept, solution, config, prior)?;
        if suspects.is_empty() && in_pool == frames.len() {
            first = Some(AllFrames {
                solution,
                kept,
                rejected: scratch,
            });
        } else {
            drop(kept);
        }
        if !solution.observable {
            break;
        }
        let judge = |o: &Observation| {
            inconsistent(
                o,
                &solution,
                config.outlier_gate_sigma,
                config.outlier_floor_rad,
            )
        };
        // Each target's frames, inconsistent frames and newest stamp…
        let mut counts = vec![(0usize, 0usize, 0u64); targets.len()];
        frames.for_each(|i, o, t| {
            if pool[i] {
                let c = &mut counts[t as usize];
                c.0 += 1;
                c.1 += usize::from(judge(o).1);
                c.2 = o.stamp_ns;
            }
        })?;
        // …then the scan for each target's step…
        let mut scans: Vec<StepScan> = counts
            .iter()
            .map(|&(n, bad, newest_ns)| StepScan::new(newest_ns, n, bad))
            .collect();
        frames.for_each(|i, o, t| {
            if pool[i] {
                scans[t as usize].push(o.stamp_ns, judge(o).1);
            }
        })?;
        let mut worst: Option<(usize, usize, usize, f64, u64)> = None;
        for &t in &by_id {
            if !present[t] {
                continue;
            }
            let Some((k, share, stamp_ns)) = scans[t].step() else {
                continue;
            };
            let bad = ((counts[t].0 - k) as f64 * share).round() as usize;
            if worst.as_ref().is_none_or(|w| bad > w.0) {
                worst = Some((bad, t, k, share, stamp_ns));
            }
        }
        let Some((_, t, k, share, stamp_ns)) = worst else {
            break;
        };
        // …and the worst one's residual angles from its step on.
        let mut angles = Vec::with_capacity(counts[t].0 - k);
        let mut seen = 0usize;
        frames.for_each(|i, o, target| {
            if pool[i] && target as usize == t {
                if seen >= k {
                    angles.push(judge(o).0);
                }
                seen += 1;
            }
        })?;
        suspects.push(SuspectTarget {
            target: targets[t].clone(),
            observations: counts[t].0,
            inconsistent_from_ns: stamp_ns,
            inconsistent_share: share,
            median_residual_rad: median(angles),
        });
        excluded[t] = true;
    }
    let first = if suspects.is_empty() { first } else { None };
    Ok((suspects, first))
}

/// The robust estimate of all of a vehicle's frames, as the suspect search's first round
/// made it.
pub(crate) struct AllFrames {
    /// The solution, with its σ layers.
    pub(crate) solution: Solution,
    /// The frames kept (a mask).
    pub(crate) kept: Vec<bool>,
    /// The frames rejected, by reason (the outliers).
    pub(crate) rejected: FrameCounts,
}

/// The online form of [`persistent_step`] for one target: a run of inconsistent frames,
/// broken when its share falls below [`SUSPECT_SHARE`].
#[derive(Clone, Debug, Default, PartialEq)]
pub(crate) struct SuspectWatch {
    run_start_ns: Option<u64>,
    frames: u64,
    inconsistent: u64,
}

impl SuspectWatch {
    /// Takes one judged frame; returns whether the target is now a suspect.
    pub fn judge(&mut self, stamp_ns: u64, inconsistent: bool) -> bool {
        match self.run_start_ns {
            None if inconsistent => {
                self.run_start_ns = Some(stamp_ns);
                self.frames = 1;
                self.inconsistent = 1;
            }
            None => {}
            Some(start_ns) => {
                self.frames += 1;
                self.inconsistent += u64::from(inconsistent);
                let share = self.inconsistent as f64 / self.frames as f64;
                if self.frames >= RUN_MIN_FRAMES && share < SUSPECT_SHARE {
                    *self = Self::default();
                    return false;
                }
                let span_s = stamp_ns.saturating_sub(start_ns) as f64 * 1e-9;
                return share >= SUSPECT_SHARE
                    && self.frames >= SUSPECT_MIN_FRAMES as u64
                    && span_s >= SUSPECT_MIN_S;
            }
        }
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn series(n: usize, hz: f64, bad: impl Fn(usize) -> bool) -> Vec<(u64, f64, bool)> {
        (0..n)
            .map(|i| {
                (
                    (i as f64 / hz * 1e9) as u64,
                    if bad(i) { 0.01 } else { 0.0 },
                    bad(i),
                )
            })
            .collect()
    }

    #[test]
    fn a_step_that_stays_is_found_at_the_jump() {
        // 60 Hz, 40 s, inconsistent from 25 s on (frame 1500) except one frame in ten.
        let frames = series(2400, 60.0, |i| i >= 1500 && i % 10 != 0);
        let (k, share, median) = persistent_step(&frames).expect("a step");
        assert!((1500..1510).contains(&k), "step found at {k}");
        assert!((share - 0.9).abs() < 0.01, "share {share}");
        assert!((median - 0.01).abs() < 1e-12);
    }

    #[test]
    fn wrong_locks_of_seconds_are_not_a_step() {
        // 7 s of every 10 s inconsistent (the breakdown test's 70 % decoy): never 80 %.
        let frames = series(6000, 60.0, |i| (i % 600) < 420);
        assert_eq!(persistent_step(&frames), None);
        // A stretch of 5 s at the end, 100 % inconsistent: a 10 s suffix is only half.
        let frames = series(6000, 60.0, |i| i >= 6000 - 300);
        assert_eq!(persistent_step(&frames), None);
        let mut watch = SuspectWatch::default();
        assert!(!(0..6000).any(|i| watch.judge((i as f64 / 60.0 * 1e9) as u64, (i % 600) < 420)));
    }

    #[test]
    fn the_online_watch_flags_after_ten_seconds_of_a_persistent_offset() {
        let mut watch = SuspectWatch::default();
        let flagged = (0..2400)
            .position(|i| watch.judge((i as f64 / 60.0 * 1e9) as u64, i >= 300 && i % 10 != 0));
        // The run starts at frame 301 (5 s) and is flagged 10 s later.
        let at = flagged.expect("flagged");
        assert!((900..=905).contains(&at), "flagged at frame {at}");
    }
}
