//! The optimal estimator: weighted Wahba/Kabsch with the determinant correction, as a
//! constant-size accumulator, with its covariance and observability verdict.

use nalgebra::{Matrix3, Rotation3, SymmetricEigen, UnitQuaternion, Vector3};

use crate::observation::Observation;
use crate::rotation::{Euler321, to_euler_321};

/// Sufficient statistics of a set of observations: everything the solution, its
/// residual and its covariance need, in 19 numbers.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct WahbaAccumulator {
    /// `B = Σ w·p_pod·l_bodyᵀ`.
    b: Matrix3<f64>,
    /// Upper triangle of the symmetric `S = Σ w·l_body·l_bodyᵀ` (xx, xy, xz, yy, yz,
    /// zz); the Fisher information is `W·I − S`.
    s: [f64; 6],
    /// `Σ w·l_body`, to orient a held axis deterministically.
    sum_wl: Vector3<f64>,
    /// `W = Σ w`.
    sum_w: f64,
    /// Effective number of observations (decays with forgetting).
    n_eff: f64,
}

impl Default for WahbaAccumulator {
    fn default() -> Self {
        Self {
            b: Matrix3::zeros(),
            s: [0.0; 6],
            sum_wl: Vector3::zeros(),
            sum_w: 0.0,
            n_eff: 0.0,
        }
    }
}

/// A prior on the rotation, used to hold an axis the data do not determine.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Prior {
    /// The prior `R_pod_body` (the previous calibration, or identity).
    pub pod_from_body: UnitQuaternion<f64>,
    /// Its 1σ uncertainty about any axis, radians: what a held axis reports as σ.
    pub sigma_rad: f64,
}

impl Default for Prior {
    fn default() -> Self {
        Self {
            pod_from_body: UnitQuaternion::identity(),
            sigma_rad: 5f64.to_radians(),
        }
    }
}

/// Solver settings.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SolveConfig {
    /// Below this spread of the lines of sight about their least-constrained axis the
    /// rotation about that axis is declared unobservable and held at the prior, radians
    /// (default 2°). The threshold is about systematic errors, not noise: a spread of s
    /// amplifies any unmodelled bias about that axis by roughly 1/s.
    pub min_los_spread_rad: f64,
}

impl Default for SolveConfig {
    fn default() -> Self {
        Self {
            min_los_spread_rad: 2f64.to_radians(),
        }
    }
}

/// The optimal estimate and what is known about it.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Solution {
    /// The estimated installation error `R_pod_body`.
    pub pod_from_body: UnitQuaternion<f64>,
    /// Its 3-2-1 angles (e_yaw, e_pitch, e_roll).
    pub euler: Euler321,
    /// 1σ of yaw, pitch, roll, radians.
    pub sigma_rad: [f64; 3],
    /// Covariance of a small rotation `R = R̂·exp([δ]×)`, body frame, rad².
    pub covariance_body_rad2: Matrix3<f64>,
    /// Square root of the unit-weight variance estimated from the residuals: the factor
    /// by which the predicted per-observation σ must be scaled to match the data (about 1
    /// when the weights are right).
    pub unit_weight_sigma: f64,
    /// RMS angular residual per axis, radians (weighted).
    pub rms_residual_rad: f64,
    /// Whether all three axes are determined by the data.
    pub observable: bool,
    /// The axis held at the prior when not observable, body frame (unit).
    pub held_axis_body: Option<Vector3<f64>>,
    /// Spread of the lines of sight about their least-constrained axis, radians.
    pub los_spread_rad: f64,
    /// Effective number of observations.
    pub n_eff: f64,
    /// Factor by which σ was inflated because the residuals are correlated in time
    /// (1 for white noise; see [`Solution::inflate`]).
    pub correlation_inflation: f64,
}

impl Solution {
    /// Scales the data part of the covariance by `kappa²` (≥ 1), leaving a held axis at
    /// its prior σ, and recomputes the Euler σ. Used when time-correlated errors (GNSS
    /// drift, attitude bias) make the white-noise covariance too optimistic.
    pub fn inflate(&mut self, kappa: f64, prior: &Prior) {
        let kappa = kappa.max(1.0);
        let held = self
            .held_axis_body
            .map(|a| a * a.transpose() * prior.sigma_rad.powi(2));
        let data = self.covariance_body_rad2 - held.unwrap_or_else(Matrix3::zeros);
        self.covariance_body_rad2 = data * (kappa * kappa) + held.unwrap_or_else(Matrix3::zeros);
        self.sigma_rad = euler_sigma(
            &self.pod_from_body.to_rotation_matrix(),
            &self.covariance_body_rad2,
        );
        self.correlation_inflation *= kappa;
    }

    /// Adds a body-frame covariance (e.g. the GNSS-bias consider term) and recomputes σ.
    pub fn add_covariance(&mut self, extra_body_rad2: &Matrix3<f64>) {
        self.covariance_body_rad2 += extra_body_rad2;
        self.sigma_rad = euler_sigma(
            &self.pod_from_body.to_rotation_matrix(),
            &self.covariance_body_rad2,
        );
    }
}

/// Correlation times of GNSS position error the consider covariance is evaluated for,
/// seconds, besides a bias constant over the whole log. Receivers report an accuracy
/// (`h_acc_m`), not how long their error persists: multipath decorrelates in seconds,
/// ionosphere and orbit errors over minutes. The reported covariance is the worst of these.
pub const GNSS_CORRELATION_TIMES_S: [f64; 4] = [10.0, 30.0, 100.0, 300.0];

/// One Gauss–Markov hypothesis of [`BiasSensitivity`]: `a = Σ_{j≤i} g_j·e^{−(t_i−t_j)/τ}`
/// (the correlated past, decayed to the newest frame) and `c = Σ_ij g_i g_jᵀ e^{−|t_i−t_j|/τ}`.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
struct DriftTerm {
    a: Matrix3<f64>,
    c: Matrix3<f64>,
}

impl Default for DriftTerm {
    fn default() -> Self {
        Self {
            a: Matrix3::zeros(),
            c: Matrix3::zeros(),
        }
    }
}

/// Sensitivity of the estimate to GNSS position error that is correlated in time.
///
/// An error Δb_t (NED, metres) of the target relative to the vehicle tilts each reference
/// line of sight by `(I − l lᵀ)·R_body_ned·Δb_t/ρ`. Through the normal equations the
/// estimate moves by `δ = F⁻¹·Σ_t g_t·u_t`, with `g_t = w/ρ·σ_t·[l]×ᵀ·R_body_ned` and
/// `u_t = Δb_t/σ_t` of unit variance per axis. Noise averages down with more frames; a
/// correlated error does not, which is why the white-noise σ alone is dishonest for a
/// short flight near a target. Schmidt's "consider" covariance adds it back:
/// `F⁻¹·(Σ_ij g_i g_jᵀ ρ_ij)·F⁻¹` with `ρ_ij` the error's correlation between frames i
/// and j.
///
/// For a bias constant over the log (`ρ_ij = 1`) that is `F⁻¹·G·Gᵀ·F⁻¹`, `G = Σ g_t`. A
/// bias that drifts (first-order Gauss–Markov, `ρ_ij = e^{−|t_i−t_j|/τ}`) is often worse:
/// a constant bias partly cancels between frames seen from different directions (and
/// partly looks like a rotation the data can tell apart), a drifting one does not. The
/// double sum has an O(1) recursion in time order, so each τ of
/// [`GNSS_CORRELATION_TIMES_S`] costs two 3×3 matrices. Constant size, like the estimator.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BiasSensitivity {
    g: Matrix3<f64>,
    #[serde(default)]
    drift: [DriftTerm; GNSS_CORRELATION_TIMES_S.len()],
    #[serde(default)]
    newest_ns: Option<u64>,
}

impl Default for BiasSensitivity {
    fn default() -> Self {
        Self {
            g: Matrix3::zeros(),
            drift: [DriftTerm::default(); GNSS_CORRELATION_TIMES_S.len()],
            newest_ns: None,
        }
    }
}

impl BiasSensitivity {
    /// Adds one observation, its error scaled by its own relative-position σ. Frames are
    /// expected in time order (out-of-order frames are decayed by their distance in time,
    /// an approximation).
    pub fn add(&mut self, obs: &Observation) {
        if !(obs.range_m.is_finite() && obs.range_m > 0.0) {
            return;
        }
        let scale = obs.weight * obs.relative_position_sigma_m / obs.range_m;
        let g = obs.l_body.cross_matrix().transpose()
            * obs.body_from_ned.to_rotation_matrix().matrix()
            * scale;
        if !g.iter().all(|v| v.is_finite()) {
            return;
        }
        self.g += g;
        let dt_s = self
            .newest_ns
            .map_or(0.0, |t| obs.stamp_ns.abs_diff(t) as f64 * 1e-9);
        self.newest_ns = Some(self.newest_ns.map_or(obs.stamp_ns, |t| t.max(obs.stamp_ns)));
        for (term, tau_s) in self.drift.iter_mut().zip(GNSS_CORRELATION_TIMES_S) {
            term.a = term.a * (-dt_s / tau_s).exp() + g;
            term.c += g * term.a.transpose() + term.a * g.transpose() - g * g.transpose();
        }
    }

    /// Number of error hypotheses: index 0 is the constant bias, index k ≥ 1 the
    /// Gauss–Markov error of correlation time `GNSS_CORRELATION_TIMES_S[k − 1]`.
    pub const HYPOTHESES: usize = 1 + GNSS_CORRELATION_TIMES_S.len();

    /// The consider covariance of hypothesis `index` (see [`Self::HYPOTHESES`]) for
    /// `information` (the accumulator's `Σ w (I − l lᵀ)`), restricted to the axes the data
    /// determine (a held axis keeps its prior). Zero for an index out of range.
    pub fn covariance_for(
        &self,
        index: usize,
        information: &Matrix3<f64>,
        held_axis: Option<&Vector3<f64>>,
    ) -> Matrix3<f64> {
        let middle = match index {
            0 => self.g * self.g.transpose(),
            k => match self.drift.get(k - 1) {
                Some(term) => (term.c + term.c.transpose()) / 2.0,
                None => return Matrix3::zeros(),
            },
        };
        let eigen = SymmetricEigen::new(*information);
        let mut inverse = Matrix3::zeros();
        for i in 0..3 {
            let v: Vector3<f64> = eigen.eigenvectors.column(i).into_owned();
            if held_axis.is_some_and(|a| a.dot(&v).abs() > 0.9) || eigen.eigenvalues[i] <= 0.0 {
                continue;
            }
            inverse += v * v.transpose() / eigen.eigenvalues[i];
        }
        inverse * middle * inverse
    }

    /// The consider covariance: on each body axis the worst hypothesis (constant bias, or
    /// Gauss–Markov over each of [`GNSS_CORRELATION_TIMES_S`]), yaw and pitch (≈ body z
    /// and y for a mounting error of a few degrees) each judged on its own.
    ///
    /// Why per axis: the hypotheses differ in
    /// *which* axis they hurt. A short correlation time hurts pitch most, a long or
    /// constant one yaw; choosing one hypothesis by the sum of the two variances let the
    /// larger (pitch) decide, and yaw got the mildest hypothesis for yaw — there σ yaw
    /// 0.0146° (τ = 10 s) where a constant bias gives 0.022°, against a true error of
    /// 0.044° from GNSS errors with τ = 60 s. The result is the hypothesis worst overall
    /// (largest yaw + pitch variance) scaled by a congruence `S·C·S`, `S` diagonal, so that
    /// each body axis' variance is the largest any hypothesis gives it (still a covariance:
    /// positive semi-definite, its correlations kept).
    pub fn covariance(
        &self,
        information: &Matrix3<f64>,
        held_axis: Option<&Vector3<f64>>,
    ) -> Matrix3<f64> {
        let mut worst = Matrix3::zeros();
        let mut worst_score = f64::NEG_INFINITY;
        let mut axis_max = [0.0f64; 3];
        for index in 0..Self::HYPOTHESES {
            let c = self.covariance_for(index, information, held_axis);
            if !c.iter().all(|v| v.is_finite()) {
                continue;
            }
            for (k, m) in axis_max.iter_mut().enumerate() {
                *m = m.max(c[(k, k)]);
            }
            let score = c[(1, 1)] + c[(2, 2)];
            if score > worst_score {
                worst = c;
                worst_score = score;
            }
        }
        let scale = Vector3::from_fn(|k, _| {
            if worst[(k, k)] > 0.0 {
                (axis_max[k] / worst[(k, k)]).sqrt().max(1.0)
            } else {
                1.0
            }
        });
        let s = Matrix3::from_diagonal(&scale);
        s * worst * s
    }
}

fn euler_sigma(rotation: &Rotation3<f64>, covariance: &Matrix3<f64>) -> [f64; 3] {
    let jacobian = euler_jacobian(rotation);
    let euler_cov = jacobian * covariance * jacobian.transpose();
    [
        euler_cov[(0, 0)].sqrt(),
        euler_cov[(1, 1)].sqrt(),
        euler_cov[(2, 2)].sqrt(),
    ]
}

/// Why there is no solution.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum SolveError {
    /// Fewer than two observations carry weight.
    #[error("only {0:.0} observations; at least 2 are needed")]
    TooFewObservations(f64),
    /// The accumulated sums are not finite (never happens with validated input).
    #[error("accumulated sums are not finite")]
    NonFinite,
}

impl WahbaAccumulator {
    /// Adds one observation: O(1).
    #[inline]
    pub fn add(&mut self, obs: &Observation) {
        self.add_pair(&obs.p_pod, &obs.l_body, obs.weight);
    }

    /// Adds a pair of unit vectors with weight `w`.
    #[inline]
    pub fn add_pair(&mut self, p_pod: &Vector3<f64>, l_body: &Vector3<f64>, w: f64) {
        let wl = l_body * w;
        self.b += p_pod * wl.transpose();
        // S is symmetric: six products, not nine.
        self.s[0] += l_body.x * wl.x;
        self.s[1] += l_body.x * wl.y;
        self.s[2] += l_body.x * wl.z;
        self.s[3] += l_body.y * wl.y;
        self.s[4] += l_body.y * wl.z;
        self.s[5] += l_body.z * wl.z;
        self.sum_wl += wl;
        self.sum_w += w;
        self.n_eff += 1.0;
    }

    /// Adds everything another accumulator holds.
    pub fn merge(&mut self, other: &WahbaAccumulator) {
        self.b += other.b;
        for (a, b) in self.s.iter_mut().zip(other.s) {
            *a += b;
        }
        self.sum_wl += other.sum_wl;
        self.sum_w += other.sum_w;
        self.n_eff += other.n_eff;
    }

    /// Multiplies the past by `factor` in (0, 1]: exponential forgetting.
    pub fn scale(&mut self, factor: f64) {
        self.b *= factor;
        for a in &mut self.s {
            *a *= factor;
        }
        self.sum_wl *= factor;
        self.sum_w *= factor;
        self.n_eff *= factor;
    }

    /// This accumulator with `delta` added to `B` (the frames moved to other stream time
    /// offsets, [`crate::time_offset::OnlineOffsetFit::b_shift`]).
    pub(crate) fn with_b_added(mut self, delta: &Matrix3<f64>) -> Self {
        self.b += delta;
        self
    }

    /// Effective number of observations.
    pub fn n_eff(&self) -> f64 {
        self.n_eff
    }

    /// Sum of weights.
    pub fn sum_w(&self) -> f64 {
        self.sum_w
    }

    /// The Fisher information of a small body-frame rotation per unit-weight variance:
    /// `Σ w (I − l lᵀ)`.
    pub fn information(&self) -> Matrix3<f64> {
        let [xx, xy, xz, yy, yz, zz] = self.s;
        Matrix3::identity() * self.sum_w - Matrix3::new(xx, xy, xz, xy, yy, yz, xz, yz, zz)
    }

    /// Weighted residual sum of squares `Σ w |p − R l|²` of a rotation, from B alone.
    pub fn weighted_rss(&self, pod_from_body: &Rotation3<f64>) -> f64 {
        let trace = (pod_from_body.matrix().transpose() * self.b).trace();
        (2.0 * (self.sum_w - trace)).max(0.0)
    }

    /// The rotation that fits the data best, `argmax tr(Rᵀ B)`, whether or not every axis
    /// is observable (no axis held at the prior). What residuals should be judged against:
    /// where an axis is held, frames from a new geometry (a turn, a new target) disagree
    /// with the held angle, not with the data.
    pub fn best_fit(&self) -> Rotation3<f64> {
        kabsch(&self.b)
    }

    /// Solves for `R_pod_body`, its covariance and observability.
    pub fn solve(&self, config: &SolveConfig, prior: &Prior) -> Result<Solution, SolveError> {
        if self.n_eff < 2.0 || self.sum_w <= 0.0 {
            return Err(SolveError::TooFewObservations(self.n_eff));
        }
        if !self.b.iter().chain(self.s.iter()).all(|v| v.is_finite()) || !self.sum_w.is_finite() {
            return Err(SolveError::NonFinite);
        }
        let unconstrained = kabsch(&self.b);

        let info = self.information();
        let eigen = SymmetricEigen::new(info);
        let (i_min, lambda_min) = eigen.eigenvalues.iter().copied().enumerate().fold(
            (0, f64::INFINITY),
            |acc, (i, v)| if v < acc.1 { (i, v) } else { acc },
        );
        let los_spread_rad = (lambda_min.max(0.0) / self.sum_w).sqrt();
        let observable = los_spread_rad >= config.min_los_spread_rad;

        let mut weak_axis: Vector3<f64> = eigen.eigenvectors.column(i_min).into_owned();
        if weak_axis.dot(&self.sum_wl) < 0.0 {
            weak_axis = -weak_axis;
        }

        let rotation = if observable {
            unconstrained
        } else {
            hold_axis_at_prior(
                &unconstrained,
                &weak_axis,
                prior.pod_from_body.to_rotation_matrix(),
            )
        };

        // Unit-weight variance from the residuals: 2 residual axes per observation, 3
        // parameters (or 2 when one axis is held).
        let params = if observable { 3.0 } else { 2.0 };
        let dof = (2.0 * self.n_eff - params).max(1.0);
        let rss = self.weighted_rss(&rotation);
        let unit_var = rss / dof;

        let mut covariance = Matrix3::zeros();
        for i in 0..3 {
            let v: Vector3<f64> = eigen.eigenvectors.column(i).into_owned();
            let variance = if !observable && i == i_min {
                prior.sigma_rad * prior.sigma_rad
            } else if eigen.eigenvalues[i] > 0.0 {
                unit_var / eigen.eigenvalues[i]
            } else {
                f64::INFINITY
            };
            covariance += v * v.transpose() * variance;
        }
        let euler = to_euler_321(&rotation);
        let sigma_rad = euler_sigma(&rotation, &covariance);

        Ok(Solution {
            pod_from_body: UnitQuaternion::from_rotation_matrix(&rotation),
            euler,
            sigma_rad,
            covariance_body_rad2: covariance,
            unit_weight_sigma: unit_var.sqrt(),
            rms_residual_rad: (rss / (2.0 * self.sum_w)).sqrt(),
            observable,
            held_axis_body: (!observable).then_some(weak_axis),
            los_spread_rad,
            n_eff: self.n_eff,
            correlation_inflation: 1.0,
        })
    }
}

/// `argmax tr(Rᵀ B)` over proper rotations: `U·diag(1, 1, det(U)·det(V))·Vᵀ`, the sign
/// on the smallest singular value.
pub fn kabsch(b: &Matrix3<f64>) -> Rotation3<f64> {
    let svd = b.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        // nalgebra always returns U and Vᵀ when asked; identity keeps this total.
        return Rotation3::identity();
    };
    let d = (u.determinant() * v_t.determinant()).signum();
    let mut i_min = 0;
    for i in 1..3 {
        if svd.singular_values[i] < svd.singular_values[i_min] {
            i_min = i;
        }
    }
    let mut diag = Vector3::new(1.0, 1.0, 1.0);
    diag[i_min] = if d == 0.0 { 1.0 } else { d };
    Rotation3::from_matrix_unchecked(u * Matrix3::from_diagonal(&diag) * v_t)
}

/// Replaces the rotation about `axis_body` (body frame, right perturbation) by the one
/// closest to the prior. All rotations `R̂·exp(s·[a]×)` fit lines of sight parallel to
/// `a` equally well; among them pick the one maximising `tr(R₀ᵀ·R̂·exp(s·[a]×))`, which
/// has the closed form `s = atan2(tr(M·K), −tr(M·K²))`, `M = R₀ᵀR̂`, `K = [a]×`.
pub(crate) fn hold_axis_at_prior(
    estimate: &Rotation3<f64>,
    axis_body: &Vector3<f64>,
    prior: Rotation3<f64>,
) -> Rotation3<f64> {
    let m = prior.matrix().transpose() * estimate.matrix();
    let k = axis_body.cross_matrix();
    let alpha = (m * k).trace();
    let beta = (m * k * k).trace();
    let s = alpha.atan2(-beta);
    let axis = nalgebra::Unit::new_normalize(*axis_body);
    estimate * Rotation3::from_axis_angle(&axis, s)
}

/// ∂(yaw, pitch, roll)/∂δ for `R·exp([δ]×)`, by central differences (the angles are
/// smooth away from ±90° pitch, which no mounting error approaches).
fn euler_jacobian(rotation: &Rotation3<f64>) -> Matrix3<f64> {
    const H: f64 = 1e-6;
    let mut j = Matrix3::zeros();
    for axis in 0..3 {
        let mut d = Vector3::zeros();
        d[axis] = H;
        let plus = to_euler_321(&(rotation * Rotation3::new(d)));
        let minus = to_euler_321(&(rotation * Rotation3::new(-d)));
        let diff = [
            crate::rotation::wrap_pi(plus.yaw_rad - minus.yaw_rad),
            plus.pitch_rad - minus.pitch_rad,
            crate::rotation::wrap_pi(plus.roll_rad - minus.roll_rad),
        ];
        for row in 0..3 {
            j[(row, axis)] = diff[row] / (2.0 * H);
        }
    }
    j
}
