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

use std::collections::{BTreeMap, BTreeSet};

use boresight_schemas::VehicleId;

use crate::calibrate::{CalibrationConfig, Tagged, solve_with_gating, with_sigma_layers};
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
    let n = frames.len();
    let total_bad = frames.iter().filter(|f| f.2).count();
    let entropy = |bad: usize, count: usize| -> f64 {
        if count == 0 || bad == 0 || bad == count {
            return 0.0;
        }
        let p = bad as f64 / count as f64;
        count as f64 * (p * p.ln() + (1.0 - p) * (1.0 - p).ln())
    };
    let mut bad_before = 0usize;
    let mut best: Option<(f64, usize, f64)> = None;
    for (k, (stamp_ns, _, inconsistent)) in frames.iter().enumerate() {
        let after = n - k;
        let bad_after = total_bad - bad_before;
        let share = bad_after as f64 / after as f64;
        let span_s = newest_ns.saturating_sub(*stamp_ns) as f64 * 1e-9;
        if share >= SUSPECT_SHARE && after >= SUSPECT_MIN_FRAMES && span_s >= SUSPECT_MIN_S {
            let ll = entropy(bad_before, k) + entropy(bad_after, after);
            if best.is_none_or(|(b, _, _)| ll > b) {
                best = Some((ll, k, share));
            }
        }
        bad_before += usize::from(*inconsistent);
    }
    let (_, k, share) = best?;
    let mut angles: Vec<f64> = frames[k..].iter().map(|f| f.1).collect();
    angles.sort_by(f64::total_cmp);
    Some((k, share, angles[angles.len() / 2]))
}

/// The suspects among `candidates` (time order), worst first: while at least two targets
/// remain, each remaining target's frames are judged against the robust estimate (consensus
/// start, gating, σ layers) of all remaining frames, and the target with the most
/// persistently inconsistent frames, if any, becomes a suspect and leaves the pool. The
/// estimate is observable or nothing is judged (a held axis is not known well enough).
pub(crate) fn find_suspects(
    candidates: &Tagged<'_>,
    config: &CalibrationConfig,
    prior: &Prior,
) -> Vec<SuspectTarget> {
    let mut suspects: Vec<SuspectTarget> = Vec::new();
    loop {
        // Borrowed while no target is suspect (the first round, and the only one of most
        // logs): a copy of every frame would double what the solve holds.
        let pool: std::borrow::Cow<'_, [(Observation, &VehicleId)]> = if suspects.is_empty() {
            std::borrow::Cow::Borrowed(candidates.as_slice())
        } else {
            candidates
                .iter()
                .filter(|(_, t)| !suspects.iter().any(|s| &s.target == *t))
                .copied()
                .collect::<Vec<_>>()
                .into()
        };
        let targets: BTreeSet<&VehicleId> = pool.iter().map(|(_, t)| *t).collect();
        if targets.len() < 2 || pool.len() < config.min_observations.max(2) {
            break;
        }
        let mut scratch = BTreeMap::new();
        let Ok((solution, kept)) = solve_with_gating(&pool, config, prior, &mut scratch) else {
            break;
        };
        let solution = with_sigma_layers(&kept, solution, config, prior);
        drop(kept);
        if !solution.observable {
            break;
        }
        let mut worst: Option<(usize, SuspectTarget)> = None;
        for target in targets {
            let frames: Vec<(u64, f64, bool)> = pool
                .iter()
                .filter(|(_, t)| *t == target)
                .map(|(o, _)| {
                    let (angle, bad) = inconsistent(
                        o,
                        &solution,
                        config.outlier_gate_sigma,
                        config.outlier_floor_rad,
                    );
                    (o.stamp_ns, angle, bad)
                })
                .collect();
            let Some((k, share, median_residual_rad)) = persistent_step(&frames) else {
                continue;
            };
            let bad = ((frames.len() - k) as f64 * share).round() as usize;
            if worst.as_ref().is_none_or(|(b, _)| bad > *b) {
                worst = Some((
                    bad,
                    SuspectTarget {
                        target: target.clone(),
                        observations: frames.len(),
                        inconsistent_from_ns: frames[k].0,
                        inconsistent_share: share,
                        median_residual_rad,
                    },
                ));
            }
        }
        match worst {
            Some((_, s)) => suspects.push(s),
            None => break,
        }
    }
    suspects
}

/// The online form of [`persistent_step`] for one target: a run of inconsistent frames,
/// broken when its share falls below [`SUSPECT_SHARE`].
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SuspectWatch {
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
