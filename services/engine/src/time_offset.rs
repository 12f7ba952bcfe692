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

use nalgebra::{Matrix3, Quaternion, Rotation3, SMatrix, SVector, UnitQuaternion};

use crate::wahba::WahbaAccumulator;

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

/// The lateness `[track, gimbal]`, ns, a user of a published calibration aligns with: each
/// stream's offset beyond [`OFFSET_SIGNIFICANCE`] σ, the others 0 (the calibrator's own
/// rule, without its memory of having applied one).
pub fn applied_lateness_ns(offsets: &boresight_schemas::TimeOffsets) -> [i64; 2] {
    [offsets.track, offsets.gimbal].map(|[late_s, sigma_s]| {
        if late_s.is_finite() && late_s.abs() > OFFSET_SIGNIFICANCE * sigma_s {
            (late_s.clamp(-1.0, 1.0) * 1e9).round() as i64
        } else {
            0
        }
    })
}

/// The tracker's and the gimbal's lateness against the flight controller's clock.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StreamOffsets {
    /// The tracker (CAMERA_TRACKING_IMAGE_STATUS carries no stamp of its own).
    pub track: OffsetEstimate,
    /// The gimbal encoders.
    pub gimbal: OffsetEstimate,
    /// Whether the calibration reported was aligned with a lateness other than as stamped:
    /// these offsets' significant ones, or a tracker offset the misfit diagnosis applied
    /// ([`crate::diagnose`]).
    pub applied: bool,
}

/// Normal equations of one set of frames, in the offsets themselves (not in the step from
/// the lateness each frame was aligned with), so that frames aligned with different
/// offsets (online, as the estimate moves) add to one system.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub(crate) struct Normal {
    /// `Σ w·AᵀA`, less the rates' noise.
    h: Matrix5,
    /// `−Σ w·Aᵀ·(e₀ − A·d)`, with the same `AᵀA` less noise in the `A·d` part.
    g: Vector5,
    /// `−Σ w·Aᵀ·e₀`: about each frame's own lateness, for the unit-weight variance.
    g_step: Vector5,
    /// `Σ w·|e₀|²`.
    rss: f64,
    n: f64,
    /// `Σ w·Aᵀ·J_b`: how the right-hand side moves with a relative GNSS position error `b`
    /// (target minus vehicle, NED, m) constant over the frames.
    #[serde(default = "zero53")]
    bias: SMatrix<f64, 5, 3>,
    /// `Σ w·σ_b²` and `Σ w`: the frames' relative position variance, weighted.
    #[serde(default)]
    bias_var_w: f64,
    #[serde(default)]
    sum_w: f64,
}

fn zero53() -> SMatrix<f64, 5, 3> {
    SMatrix::zeros()
}

impl Default for Normal {
    fn default() -> Self {
        Self {
            h: Matrix5::zeros(),
            g: Vector5::zeros(),
            g_step: Vector5::zeros(),
            rss: 0.0,
            n: 0.0,
            bias: SMatrix::zeros(),
            bias_var_w: 0.0,
            sum_w: 0.0,
        }
    }
}

impl Normal {
    /// `h` with no negative eigenvalue: taking the rates' estimated noise out can leave
    /// less than nothing where there is no signal (a stare: the corrected offsets' block
    /// scatters about zero), and information below zero is none. `None` if not finite.
    fn information(&self) -> Option<Matrix5> {
        if !self.h.iter().all(|v| v.is_finite()) {
            return None;
        }
        let eigen = nalgebra::SymmetricEigen::new(self.h);
        if eigen.eigenvalues.iter().all(|l| *l >= 0.0) {
            return Some(self.h);
        }
        let floored = eigen.eigenvalues.map(|l| l.max(0.0));
        Some(eigen.eigenvectors * Matrix5::from_diagonal(&floored) * eigen.eigenvectors.transpose())
    }

    pub(crate) fn add(&mut self, obs: &Observation, rotation: &Rotation3<f64>) {
        let q = rotation * obs.l_body;
        let e0 = obs.p_pod - q;
        let track = rotation * obs.l_body_rate - obs.p_pod_rate;
        let gimbal = obs.p_pod_rate;
        let mut a = SMatrix::<f64, 3, 5>::zeros();
        a.fixed_view_mut::<3, 3>(0, 0).copy_from(&q.cross_matrix());
        a.set_column(3, &track);
        a.set_column(4, &gimbal);
        let at = a.transpose() * obs.weight;
        let mut h = at * a;
        // The rates' noise adds to the offsets' block of `AᵀA` what the data do not know:
        // its part, estimated from the split rates (12 times the rates' noise variance),
        // is taken out, so that an offset only noise would show gets no information from
        // it (and no pull toward zero where the signal is weak).
        let track_noise = rotation * obs.l_body_rate_split - obs.p_pod_rate_split;
        let gimbal_noise = obs.p_pod_rate_split;
        let w = obs.weight / SPLIT_NOISE_RATIO;
        h[(3, 3)] -= w * track_noise.norm_squared();
        h[(4, 4)] -= w * gimbal_noise.norm_squared();
        let cross = w * track_noise.dot(&gimbal_noise);
        h[(3, 4)] -= cross;
        h[(4, 3)] -= cross;
        // e₀ + A·(x − d): the lateness `d` the frame was aligned with moves to the
        // right-hand side through the same (noise-corrected) information.
        let d = Vector5::new(0.0, 0.0, 0.0, obs.aligned_late_s[0], obs.aligned_late_s[1]);
        let g_step = -(at * e0);
        self.h += h;
        self.g += g_step + h * d;
        self.g_step += g_step;
        self.rss += obs.weight * e0.norm_squared();
        self.n += 1.0;
        // A relative position error b moves l by (I − l·lᵀ)·R_body_ned·b / range, and e by
        // −R times that.
        if obs.range_m.is_finite() && obs.range_m > 0.0 {
            let across = nalgebra::Matrix3::identity() - obs.l_body * obs.l_body.transpose();
            let j_b =
                -(rotation.matrix() * across * obs.body_from_ned.to_rotation_matrix().matrix())
                    / obs.range_m;
            self.bias += at * j_b;
            self.bias_var_w += obs.weight * obs.relative_position_sigma_m.powi(2);
            self.sum_w += obs.weight;
        }
    }

    pub(crate) fn merge(&mut self, other: &Normal) {
        self.h += other.h;
        self.g += other.g;
        self.g_step += other.g_step;
        self.rss += other.rss;
        self.n += other.n;
        self.bias += other.bias;
        self.bias_var_w += other.bias_var_w;
        self.sum_w += other.sum_w;
    }

    /// The step and its covariance, the data's part scaled by the unit-weight variance
    /// `s2` (never below 1: the weights already say what the noise should be).
    fn solve(&self, s2: f64) -> Option<(Vector5, Matrix5)> {
        let mut information = self.information()? / s2.max(1.0);
        let prior = 1.0 / (OFFSET_PRIOR_SIGMA_S * OFFSET_PRIOR_SIGMA_S);
        information[(3, 3)] += prior;
        information[(4, 4)] += prior;
        let information_inverse = information.try_inverse()?;
        let step = information_inverse * (self.g / s2.max(1.0));
        // The GNSS consider covariance: a relative position error constant over the frames,
        // of the frames' mean variance per axis, moves the estimate by
        // −(H/s²)⁻¹·(Σ w·Aᵀ·J_b)/s²·b. Its signature (1/range, like a pass's line-of-sight
        // rate) is what an offset absorbs on a single pass with metre-grade GNSS.
        let bias_var = if self.sum_w > 0.0 {
            self.bias_var_w / self.sum_w
        } else {
            0.0
        };
        let sensitivity = information_inverse * self.bias / s2.max(1.0);
        let covariance = information_inverse + sensitivity * sensitivity.transpose() * bias_var;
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

    /// The offsets with σ; `None` with too few frames for the jackknife or a singular
    /// system.
    pub fn estimate(&self) -> Option<StreamOffsets> {
        if self.added < 10 * OFFSET_JACKKNIFE_BLOCKS {
            return None;
        }
        estimate_from_blocks(&self.blocks)
    }
}

/// The offsets and their σ from time blocks of normal equations: the least-squares σ or
/// the delete-a-block jackknife's, the larger, with [`OFFSET_SIGMA_FLOOR_S`].
fn estimate_from_blocks(blocks: &[Normal]) -> Option<StreamOffsets> {
    let mut all = Normal::default();
    for b in blocks {
        all.merge(b);
    }
    let (x, covariance) = all.solve(all_unit_variance(&all))?;
    let mut partial: Vec<Vector5> = Vec::with_capacity(blocks.len());
    for leave in 0..blocks.len() {
        let mut rest = Normal::default();
        for (j, b) in blocks.iter().enumerate() {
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
        late_s: x[i],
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

/// Frames an online estimate takes before its linearisation rotation is fixed (the best
/// fit of those frames): about 3 s at 60 Hz.
pub const ONLINE_REFERENCE_FRAMES: f64 = 200.0;
/// …and the spread of their lines of sight it needs (the smallest eigenvalue of `F/Σw`,
/// the square of the spread; 2°, the engine's default observability threshold): before
/// that, the best fit turns freely about the least-determined axis.
const ONLINE_REFERENCE_SPREAD_RAD: f64 = 2.0 * std::f64::consts::PI / 180.0;
/// The best fit is compared with the reference every this many frames (about a second)…
const ONLINE_REFERENCE_CHECK_FRAMES: u32 = 64;
/// …and when it has moved further than this, the fit starts again about it, radians
/// (0.2°). The residual is linear in the rotation only near the reference: a reference 3°
/// off leaves 1.4e-3 rad of second-order residual, which the fit puts into the offsets as
/// tens of milliseconds (a straight approach with RTK applied a gimbal 24 ± 4 ms late,
/// offline 5 ± 3.5 ms, truth 0); 0.2° leaves 6e-6 rad.
const ONLINE_REFERENCE_TOLERANCE_RAD: f64 = 0.2 * std::f64::consts::PI / 180.0;
/// Most time blocks of the online fit; beyond, neighbours merge pairwise.
const ONLINE_MAX_BLOCKS: usize = 20;
/// Fewest time blocks of an online estimate.
const ONLINE_MIN_BLOCKS: usize = 10;
/// Fewest frames of an online estimate: 10 s at 60 Hz. Sooner, a jackknife of blocks a
/// fraction of a second long sees little time-correlated error; later, more of the frames
/// are aligned far from the offsets (80 ms off for the first 30 s of the sweeping flight
/// put its online tracker estimate 1.4 ms low at the end, against 0.1 ms from 10 s).
pub const ONLINE_MIN_FRAMES: u64 = 600;

/// The online offset fit of one estimate's frames, constant size: the normal equations in
/// time blocks that merge pairwise as the mission grows, about the best fit of the
/// estimate once it has [`ONLINE_REFERENCE_FRAMES`] spread over 2° (taken again, the blocks
/// emptied, if the best fit moves 0.2° away from it), and the sums that move the Wahba `B` to other offsets
/// than the frames were aligned with ([`OnlineOffsetFit::b_shift`]): the frames taken in
/// before the offsets were known count as if aligned with them.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct OnlineOffsetFit {
    reference_wxyz: Option<[f64; 4]>,
    blocks: Vec<Normal>,
    block_start_ns: u64,
    block_span_ns: u64,
    frames: u64,
    /// `Σ w·ṗ·lᵀ`, `Σ w·p·l̇ᵀ`, and the same weighted by each frame's `d_G − d_T` and `d_T`.
    b_rate_pod: [f64; 9],
    b_rate_body: [f64; 9],
    b_rate_pod_aligned: [f64; 9],
    b_rate_body_aligned: [f64; 9],
    /// Frames since the best fit was last compared with the reference.
    #[serde(default)]
    since_check: u32,
}

fn add9(sum: &mut [f64; 9], m: &Matrix3<f64>) {
    for (a, b) in sum.iter_mut().zip(m.iter()) {
        *a += b;
    }
}

fn matrix9(sum: &[f64; 9]) -> Matrix3<f64> {
    Matrix3::from_column_slice(sum)
}

impl OnlineOffsetFit {
    /// Adds a frame taken into the estimate `acc` (already holding it); `block_ns`: the
    /// first blocks' length.
    pub fn add(&mut self, obs: &Observation, acc: &WahbaAccumulator, block_ns: u64) {
        let w = obs.weight;
        let pod = obs.p_pod_rate * obs.l_body.transpose() * w;
        let body = obs.p_pod * obs.l_body_rate.transpose() * w;
        let [d_track, d_gimbal] = obs.aligned_late_s;
        add9(&mut self.b_rate_pod, &pod);
        add9(&mut self.b_rate_body, &body);
        add9(&mut self.b_rate_pod_aligned, &(pod * (d_gimbal - d_track)));
        add9(&mut self.b_rate_body_aligned, &(body * d_track));
        self.since_check = self.since_check.saturating_add(1);
        if (self.reference_wxyz.is_none() || self.since_check >= ONLINE_REFERENCE_CHECK_FRAMES)
            && acc.n_eff() >= ONLINE_REFERENCE_FRAMES
        {
            self.since_check = 0;
            self.check_reference(acc);
        }
        let Some([qw, qx, qy, qz]) = self.reference_wxyz else {
            return;
        };
        let rotation =
            UnitQuaternion::from_quaternion(Quaternion::new(qw, qx, qy, qz)).to_rotation_matrix();
        if let Some(block) = crate::online::time_block(
            &mut self.blocks,
            &mut self.block_start_ns,
            &mut self.block_span_ns,
            obs.stamp_ns,
            block_ns,
            ONLINE_MAX_BLOCKS,
            Normal::merge,
        ) {
            block.add(obs, &rotation);
        }
        self.frames += 1;
    }

    /// Takes the estimate's best fit as the reference once the lines of sight spread over
    /// [`ONLINE_REFERENCE_SPREAD_RAD`], and again, with the blocks emptied, once it has
    /// moved [`ONLINE_REFERENCE_TOLERANCE_RAD`] from the reference.
    fn check_reference(&mut self, acc: &WahbaAccumulator) {
        let sum_w = acc.sum_w();
        if sum_w <= 0.0 {
            return;
        }
        let spread2 = (acc.information() / sum_w).symmetric_eigenvalues().min();
        // NaN (a degenerate information matrix) is not spread either.
        if spread2.is_nan() || spread2 < ONLINE_REFERENCE_SPREAD_RAD.powi(2) {
            return;
        }
        let fit = UnitQuaternion::from_rotation_matrix(&acc.best_fit());
        let moved = self.reference_wxyz.is_none_or(|[w, x, y, z]| {
            let reference = UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z));
            reference.angle_to(&fit) > ONLINE_REFERENCE_TOLERANCE_RAD
        });
        if moved {
            if self.reference_wxyz.is_some() {
                self.blocks.clear();
                self.block_start_ns = 0;
                self.block_span_ns = 0;
                self.frames = 0;
            }
            self.reference_wxyz = Some([fit.w, fit.i, fit.j, fit.k]);
        }
    }

    /// The offsets so far with σ (`None`: too few frames or blocks yet, or a fit beyond
    /// [`crate::online::MAX_ONLINE_OFFSET_S`]: that is not an offset but frames the linear
    /// model does not fit — a decoy among them, a reference far from the truth — and
    /// applied, clamped, it would misalign every frame after it: on a flight with a decoy
    /// on 90 % of the frames the fit said 5 100 ± 970 s, 5σ).
    pub fn estimate(&self) -> Option<StreamOffsets> {
        if self.blocks.len() < ONLINE_MIN_BLOCKS || self.frames < ONLINE_MIN_FRAMES {
            return None;
        }
        estimate_from_blocks(&self.blocks).filter(|o| {
            [o.track, o.gimbal]
                .iter()
                .all(|e| e.late_s.abs() <= crate::online::MAX_ONLINE_OFFSET_S)
        })
    }

    /// What to add to the estimate's `B = Σ w·p·lᵀ` to have every frame aligned with the
    /// lateness `late_s` (`[track, gimbal]`, s), to first order: a frame aligned with `d`
    /// has `p + ṗ·((x_G − d_G) − (x_T − d_T))` and `l − l̇·(x_T − d_T)` at `x`.
    pub fn b_shift(&self, late_s: [f64; 2]) -> Matrix3<f64> {
        let [x_track, x_gimbal] = late_s;
        matrix9(&self.b_rate_pod) * (x_gimbal - x_track)
            - matrix9(&self.b_rate_body) * x_track
            - matrix9(&self.b_rate_pod_aligned)
            + matrix9(&self.b_rate_body_aligned)
    }
}

/// Unit-weight variance of the residuals after the linear fit.
fn all_unit_variance(n: &Normal) -> f64 {
    // rss after the fit = rss₀ − gᵀ H⁻¹ g (the part the five parameters explain), about
    // the lateness each frame was aligned with (`g_step`: `g` itself carries `H·d`).
    let prior = 1.0 / (OFFSET_PRIOR_SIGMA_S * OFFSET_PRIOR_SIGMA_S);
    let explained = n
        .information()
        .map(|mut h| {
            h[(3, 3)] += prior;
            h[(4, 4)] += prior;
            h
        })
        .and_then(|h| h.try_inverse())
        .map(|inv| (n.g_step.transpose() * inv * n.g_step)[(0, 0)])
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
        frames_aligned(track_s, gimbal_s, sweep, |_| [0.0; 2])
    }

    /// [`frames`] with frame `i` aligned with the lateness `aligned(i)` (`[track, gimbal]`).
    fn frames_aligned(
        track_s: f64,
        gimbal_s: f64,
        sweep: bool,
        aligned: impl Fn(usize) -> [f64; 2],
    ) -> (Rotation3<f64>, Vec<Observation>) {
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
            let [dt, dg] = aligned(i);
            let p = (p_true + p_rate * ((track_s - dt) - (gimbal_s - dg))).normalize();
            let l_meas = (l + l_rate * (track_s - dt)).normalize();
            let mut o = Observation::pair(p, l_meas, 1e8);
            o.p_pod_rate = p_rate;
            o.l_body_rate = l_rate;
            o.aligned_late_s = [dt, dg];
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
    fn frames_aligned_with_different_offsets_add_to_one_estimate() {
        // The first half as stamped, the second with an estimate part of the way there.
        let (truth, obs) = frames_aligned(0.08, 0.04, true, |i| {
            if i < 1000 { [0.0, 0.0] } else { [0.06, 0.03] }
        });
        let mut fit = OffsetFit::new(truth, obs.len());
        for o in &obs {
            fit.add(o);
        }
        let got = fit.estimate().expect("enough frames");
        assert!((got.track.late_s - 0.08).abs() < 2e-3, "{got:?}");
        assert!((got.gimbal.late_s - 0.04).abs() < 2e-3, "{got:?}");
    }

    #[test]
    fn a_user_applies_only_the_significant_offsets() {
        let offsets =
            |track: [f64; 2], gimbal: [f64; 2]| boresight_schemas::TimeOffsets { track, gimbal };
        // 80 ms at 0.6 ms is applied; 10 ms at 5 ms (2σ) is not.
        assert_eq!(
            applied_lateness_ns(&offsets([0.08, 0.0006], [0.01, 0.005])),
            [80_000_000, 0]
        );
        assert_eq!(
            applied_lateness_ns(&offsets([-0.04, 0.001], [0.2, 0.01])),
            [-40_000_000, 200_000_000]
        );
        // Not a number, or beyond a second: never more than a second, never NaN.
        assert_eq!(
            applied_lateness_ns(&offsets([f64::NAN, 0.001], [7.0, 0.1])),
            [0, 1_000_000_000]
        );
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
