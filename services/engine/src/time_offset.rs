//! How late the tracker's and the gimbal's stamps are, estimated with the rotation.
//!
//! A frame's observation depends on when its streams are read. A tracker stamped `δ_T`
//! late describes the instant `stamp − δ_T`: every stream is read `δ_T` too late. Gimbal
//! encoders stamped `δ_G` late describe `stamp − δ_G`: only the gimbal is read too early
//! against the rest. The attitude and the GNSS (the flight controller's clock) are the
//! reference. To first order in the offsets, with `ṗ` the pod-frame line of sight's rate
//! from the gimbal's motion (the pixel held) and `l̇` the body-frame one's from the
//! vehicle's rotation and the relative motion ([`crate::observation::Observation`]'s
//! rates), a frame's residual `e = p − R·l` moves as
//!
//! `e(θ, Δ_T, Δ_G) ≈ e₀ + [R·l]×·θ + (R·l̇ − ṗ)·Δ_T + ṗ·Δ_G`
//!
//! for a small rotation `θ` on the left of `R`. Both columns are zero when the line of
//! sight stands still in the pod frame; the tracker's is zero whenever the pod holds the
//! target at one pixel (`ṗ = R·l̇`): only the target's motion in the image shows a late
//! tracker, only the gimbal's motion a late gimbal. So a flight whose line of sight sweeps
//! in the pod (a close pass, slews, turbulence) determines them, and a steady stare
//! reports a large σ rather than a confident zero.
//!
//! [`OffsetFit`] accumulates the five-parameter normal equations of the kept frames in
//! time blocks; the estimate's σ is the larger of the least-squares one and the
//! delete-a-block jackknife's, as the rotation's is. The offline pipeline
//! ([`crate::calibrate`]) re-aligns every frame with the offsets found and solves again
//! until they settle (Gauss–Newton with exact re-alignment).

use nalgebra::{Rotation3, SMatrix, SVector};

use crate::observation::Observation;

/// The five parameters: a small rotation (3), the tracker's and the gimbal's lateness.
type Matrix5 = SMatrix<f64, 5, 5>;
type Vector5 = SVector<f64, 5>;

/// An estimate is significant, and applied, beyond this many σ from zero. Not 3: on the
/// swarm demo's clean flights (seed 3) one gimbal estimate came out at 3.6σ (−23 ± 6.5 ms,
/// uav-2, tracking another UAV), so σ is not yet to be trusted at 3 on every geometry; an
/// offset that matters on a sweeping flight is at 100σ and more.
pub const OFFSET_SIGNIFICANCE: f64 = 5.0;
/// The weak prior on each offset about the lateness in force, s: it keeps an offset the
/// geometry does not show finite (its σ then about this) without pulling one it shows.
pub const OFFSET_PRIOR_SIGMA_S: f64 = 1.0;
/// Added in quadrature to each offset's σ, s: what the model leaves out at this scale
/// (interpolation between samples 10–20 ms apart, the rates' baseline) and no residual
/// shows. The clean sweeping flight of `swarm-sim/eval/tests/diagnosis.rs` finds −0.2 and
/// −0.3 ms at a statistical σ of 0.13–0.18 ms; a tenth of the 3 ms the estimate is for.
pub const OFFSET_SIGMA_FLOOR_S: f64 = 0.5e-3;
/// Delete-a-block jackknife blocks of the offset estimate.
pub const OFFSET_JACKKNIFE_BLOCKS: usize = 10;
/// Largest step the linearisation is trusted for in one iteration, s: beyond it the
/// offline pipeline re-aligns at the clamped step and solves again.
pub const MAX_OFFSET_STEP_S: f64 = 0.25;

/// The split rates' noise variance over the rates' own ([`crate::observation::FrameMotion`]).
const SPLIT_NOISE_RATIO: f64 = 12.0;

/// One stream's lateness: value and 1σ, s.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct OffsetEstimate {
    /// How much later the stream's stamps are than the instant they describe, s
    /// (positive: stamped late).
    pub late_s: f64,
    /// 1σ, s.
    pub sigma_s: f64,
}

impl OffsetEstimate {
    /// Whether the data put it away from zero ([`OFFSET_SIGNIFICANCE`]).
    pub fn significant(&self) -> bool {
        self.late_s.abs() > OFFSET_SIGNIFICANCE * self.sigma_s
    }
}

/// The tracker's and the gimbal's lateness against the flight controller's clock.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StreamOffsets {
    /// The tracker (CAMERA_TRACKING_IMAGE_STATUS carries no stamp of its own).
    pub track: OffsetEstimate,
    /// The gimbal encoders.
    pub gimbal: OffsetEstimate,
    /// Whether the calibration reported was aligned with them (the significant ones).
    pub applied: bool,
}

impl StreamOffsets {
    /// These estimates, shifted by the lateness in force when they were made (the fit
    /// estimates the step from it), in s.
    pub fn plus(mut self, track_s: f64, gimbal_s: f64) -> Self {
        self.track.late_s += track_s;
        self.gimbal.late_s += gimbal_s;
        self
    }
}

/// Normal equations of one set of frames.
#[derive(Clone, Copy, Debug)]
struct Normal {
    h: Matrix5,
    g: Vector5,
    rss: f64,
    n: f64,
}

impl Default for Normal {
    fn default() -> Self {
        Self {
            h: Matrix5::zeros(),
            g: Vector5::zeros(),
            rss: 0.0,
            n: 0.0,
        }
    }
}

impl Normal {
    fn add(&mut self, obs: &Observation, rotation: &Rotation3<f64>) {
        let q = rotation * obs.l_body;
        let e0 = obs.p_pod - q;
        let track = rotation * obs.l_body_rate - obs.p_pod_rate;
        let gimbal = obs.p_pod_rate;
        let mut a = SMatrix::<f64, 3, 5>::zeros();
        a.fixed_view_mut::<3, 3>(0, 0).copy_from(&q.cross_matrix());
        a.set_column(3, &track);
        a.set_column(4, &gimbal);
        let at = a.transpose() * obs.weight;
        self.h += at * a;
        // The rates' noise adds to the offsets' block of `AᵀA` what the data do not know:
        // its part, estimated from the split rates (12 times the rates' noise variance),
        // is taken out, so that an offset only noise would show gets no information from
        // it (and no pull toward zero where the signal is weak).
        let track_noise = rotation * obs.l_body_rate_split - obs.p_pod_rate_split;
        let gimbal_noise = obs.p_pod_rate_split;
        let w = obs.weight / SPLIT_NOISE_RATIO;
        self.h[(3, 3)] -= w * track_noise.norm_squared();
        self.h[(4, 4)] -= w * gimbal_noise.norm_squared();
        let cross = w * track_noise.dot(&gimbal_noise);
        self.h[(3, 4)] -= cross;
        self.h[(4, 3)] -= cross;
        self.g -= at * e0;
        self.rss += obs.weight * e0.norm_squared();
        self.n += 1.0;
    }

    fn merge(&mut self, other: &Normal) {
        self.h += other.h;
        self.g += other.g;
        self.rss += other.rss;
        self.n += other.n;
    }

    /// The step and its covariance, the data's part scaled by the unit-weight variance
    /// `s2` (never below 1: the weights already say what the noise should be).
    fn solve(&self, s2: f64) -> Option<(Vector5, Matrix5)> {
        let mut information = self.h / s2.max(1.0);
        let prior = 1.0 / (OFFSET_PRIOR_SIGMA_S * OFFSET_PRIOR_SIGMA_S);
        information[(3, 3)] += prior;
        information[(4, 4)] += prior;
        let covariance = information.try_inverse()?;
        let step = covariance * (self.g / s2.max(1.0));
        (step.iter().chain(covariance.iter()).all(|v| v.is_finite())).then_some((step, covariance))
    }
}

/// The offset fit of one calibration's kept frames, added in time order.
#[derive(Clone, Debug)]
pub struct OffsetFit {
    rotation: Rotation3<f64>,
    blocks: Vec<Normal>,
    frames: usize,
    added: usize,
}

impl OffsetFit {
    /// A fit about `rotation` (the calibration's) for `frames` frames to come.
    pub fn new(rotation: Rotation3<f64>, frames: usize) -> Self {
        Self {
            rotation,
            blocks: vec![Normal::default(); OFFSET_JACKKNIFE_BLOCKS],
            frames: frames.max(1),
            added: 0,
        }
    }

    /// Adds the next kept frame (in time order: the jackknife's blocks are stretches of
    /// the flight).
    pub fn add(&mut self, obs: &Observation) {
        let block =
            (self.added * OFFSET_JACKKNIFE_BLOCKS / self.frames).min(OFFSET_JACKKNIFE_BLOCKS - 1);
        if let Some(b) = self.blocks.get_mut(block) {
            b.add(obs, &self.rotation);
        }
        self.added += 1;
    }

    /// The steps from the lateness the frames were aligned with, with σ; `None` with too
    /// few frames for the jackknife or a singular system.
    pub fn estimate(&self) -> Option<StreamOffsets> {
        if self.added < 10 * OFFSET_JACKKNIFE_BLOCKS {
            return None;
        }
        let mut all = Normal::default();
        for b in &self.blocks {
            all.merge(b);
        }
        // Two residual components per frame, five parameters.
        let s2 = all_unit_variance(&all);
        let (step, covariance) = all.solve(s2)?;
        let mut partial: Vec<Vector5> = Vec::with_capacity(self.blocks.len());
        for leave in 0..self.blocks.len() {
            let mut rest = Normal::default();
            for (j, b) in self.blocks.iter().enumerate() {
                if j != leave {
                    rest.merge(b);
                }
            }
            partial.push(rest.solve(all_unit_variance(&rest))?.0);
        }
        let k = partial.len() as f64;
        let jackknife_sigma = |i: usize| {
            let mean = partial.iter().map(|p| p[i]).sum::<f64>() / k;
            ((k - 1.0) / k * partial.iter().map(|p| (p[i] - mean).powi(2)).sum::<f64>()).sqrt()
        };
        let estimate = |i: usize| OffsetEstimate {
            late_s: step[i],
            sigma_s: covariance[(i, i)]
                .max(0.0)
                .sqrt()
                .max(jackknife_sigma(i))
                .hypot(OFFSET_SIGMA_FLOOR_S),
        };
        Some(StreamOffsets {
            track: estimate(3),
            gimbal: estimate(4),
            applied: false,
        })
    }
}

/// Unit-weight variance of the residuals after the linear fit.
fn all_unit_variance(n: &Normal) -> f64 {
    // rss after the fit = rss₀ − gᵀ H⁻¹ g (the part the five parameters explain).
    let explained =
        n.h.try_inverse()
            .map(|inv| (n.g.transpose() * inv * n.g)[(0, 0)])
            .unwrap_or(0.0);
    ((n.rss - explained).max(0.0) / (2.0 * n.n - 5.0).max(1.0)).max(f64::MIN_POSITIVE)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rotation::from_euler_321;
    use nalgebra::Vector3;

    /// Frames of a line of sight sweeping in the pod at 0.3 rad/s about a varying axis,
    /// with a body rotating at 0.2 rad/s, built with known offsets: the linear model's
    /// own inverse problem.
    fn frames(track_s: f64, gimbal_s: f64, sweep: bool) -> (Rotation3<f64>, Vec<Observation>) {
        let truth = from_euler_321(0.02, -0.015, 0.01);
        let mut out = Vec::new();
        for i in 0..2000 {
            let t = i as f64 * 0.02;
            let l =
                Vector3::new(1.0, 0.3 * (0.4 * t).sin(), 0.2 + 0.2 * (0.3 * t).cos()).normalize();
            let l_rate = if sweep {
                let w = Vector3::new(0.1 * (0.7 * t).cos(), 0.2, 0.15 * (0.5 * t).sin());
                w.cross_matrix() * l
            } else {
                Vector3::zeros()
            };
            // The pod follows the target with a lag and a wobble of its own, so the target
            // moves in the image too (what shows a late tracker).
            let p_true = truth * l;
            let wobble = if sweep {
                Vector3::new(0.0, 0.05 * (1.3 * t).cos(), 0.04 * (0.9 * t).sin())
            } else {
                Vector3::zeros()
            };
            let p_rate = truth * l_rate * 0.6 + wobble - p_true * p_true.dot(&wobble);
            // What the misaligned streams give: tracker late by δ_T (frame read δ_T
            // later: both lines of sight advanced), gimbal late by δ_G (its angles read
            // δ_G early against the rest).
            let p = (p_true + p_rate * (track_s - gimbal_s)).normalize();
            let l_meas = (l + l_rate * track_s).normalize();
            let mut o = Observation::pair(p, l_meas, 1e8);
            o.p_pod_rate = p_rate;
            o.l_body_rate = l_rate;
            out.push(o);
        }
        (truth, out)
    }

    fn fit(track_s: f64, gimbal_s: f64, sweep: bool) -> StreamOffsets {
        let (truth, obs) = frames(track_s, gimbal_s, sweep);
        let mut fit = OffsetFit::new(truth, obs.len());
        for o in &obs {
            fit.add(o);
        }
        fit.estimate().expect("enough frames")
    }

    #[test]
    fn known_offsets_come_back_with_the_right_sign() {
        // The model says: aligned with nothing, the step to the truth is the truth.
        let got = fit(0.08, 0.04, true);
        assert!((got.track.late_s - 0.08).abs() < 2e-3, "{got:?}");
        assert!((got.gimbal.late_s - 0.04).abs() < 2e-3, "{got:?}");
        assert!(got.track.significant() && got.gimbal.significant());
    }

    #[test]
    fn no_offset_gives_zero_and_no_motion_gives_a_large_sigma() {
        let zero = fit(0.0, 0.0, true);
        assert!(zero.track.late_s.abs() < 1e-3 && zero.gimbal.late_s.abs() < 1e-3);
        let still = fit(0.0, 0.0, false);
        assert!(
            still.track.sigma_s > 0.5 && still.gimbal.sigma_s > 0.5,
            "{still:?}"
        );
        assert!(!still.track.significant() && !still.gimbal.significant());
    }
}
