//! The reported uncertainty against the Monte Carlo spread and the Cramér–Rao bound.
//!
//! Geometry is fixed; each trial draws fresh white angular noise. With 2000 trials the
//! sample standard deviation of each Euler angle is known to ±1.6 % (1σ), so a 25 %
//! band around the reported σ and a 1.1× ceiling over the bound are many standard errors
//! wide: a failure means the estimator or its σ is wrong, not bad luck.

mod common;

use boresight_engine::observation::Observation;
use boresight_engine::rotation::{from_euler_321, to_euler_321, wrap_pi};
use boresight_engine::wahba::{Prior, SolveConfig, WahbaAccumulator};
use common::{perturb, pod_like_los};
use nalgebra::{Matrix3, Rotation3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const TRIALS: usize = 2000;
const N_OBS: usize = 150;

struct Spread {
    empirical_sigma_rad: [f64; 3],
    mean_reported_sigma_rad: [f64; 3],
    crb_sigma_rad: [f64; 3],
}

/// Runs the trials for lines of sight `los` with per-observation noise `sigma_rad`.
fn run(los: &[Vector3<f64>], sigma_rad: &[f64], truth: &Rotation3<f64>, seed: u64) -> Spread {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let true_euler = to_euler_321(truth);
    let mut sum_sq = [0.0; 3];
    let mut sum_reported = [0.0; 3];
    for _ in 0..TRIALS {
        let mut acc = WahbaAccumulator::default();
        for (l, s) in los.iter().zip(sigma_rad) {
            let p = perturb(&mut rng, &(truth * l), *s);
            acc.add(&Observation::pair(p, *l, 1.0 / (s * s)));
        }
        let sol = acc
            .solve(&SolveConfig::default(), &Prior::default())
            .expect("solvable");
        let err = [
            wrap_pi(sol.euler.yaw_rad - true_euler.yaw_rad),
            sol.euler.pitch_rad - true_euler.pitch_rad,
            wrap_pi(sol.euler.roll_rad - true_euler.roll_rad),
        ];
        for k in 0..3 {
            sum_sq[k] += err[k] * err[k];
            sum_reported[k] += sol.sigma_rad[k];
        }
    }
    // The bound: F = Σ (1/σ²)(I − l lᵀ) in the body frame (MODEL.md), mapped to Euler
    // angles through the Jacobian of R·exp([δ]×), computed here by its own differences.
    let mut fisher = Matrix3::zeros();
    for (l, s) in los.iter().zip(sigma_rad) {
        fisher += (Matrix3::identity() - l * l.transpose()) / (s * s);
    }
    let cov = fisher.try_inverse().expect("observable geometry");
    let mut jac = Matrix3::zeros();
    let h = 1e-7;
    for axis in 0..3 {
        let mut d = Vector3::zeros();
        d[axis] = h;
        let plus = to_euler_321(&(truth * Rotation3::new(d)));
        let minus = to_euler_321(&(truth * Rotation3::new(-d)));
        jac[(0, axis)] = (plus.yaw_rad - minus.yaw_rad) / (2.0 * h);
        jac[(1, axis)] = (plus.pitch_rad - minus.pitch_rad) / (2.0 * h);
        jac[(2, axis)] = (plus.roll_rad - minus.roll_rad) / (2.0 * h);
    }
    let euler_cov = jac * cov * jac.transpose();
    let n = TRIALS as f64;
    Spread {
        empirical_sigma_rad: sum_sq.map(|v| (v / n).sqrt()),
        mean_reported_sigma_rad: sum_reported.map(|v| v / n),
        crb_sigma_rad: [0, 1, 2].map(|k| euler_cov[(k, k)].sqrt()),
    }
}

fn check(spread: &Spread, label: &str) {
    for (k, axis) in ["yaw", "pitch", "roll"].iter().enumerate() {
        let emp = spread.empirical_sigma_rad[k];
        let rep = spread.mean_reported_sigma_rad[k];
        let crb = spread.crb_sigma_rad[k];
        eprintln!("{label} {axis}: empirical {emp:.3e}  reported {rep:.3e}  CRB {crb:.3e}");
        assert!(
            (rep / emp - 1.0).abs() < 0.25,
            "{label} {axis}: reported σ {rep:e} vs spread {emp:e}"
        );
        assert!(
            emp <= 1.1 * crb,
            "{label} {axis}: spread {emp:e} above 1.1 × CRB {crb:e}"
        );
    }
}

#[test]
fn reported_sigma_matches_spread_and_bound_with_equal_noise() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let los: Vec<_> = (0..N_OBS)
        .map(|_| pod_like_los(&mut rng, 45.0, (-70.0, -10.0)))
        .collect();
    let sigma = vec![5e-4; N_OBS];
    let truth = from_euler_321(4f64.to_radians(), -8f64.to_radians(), 2f64.to_radians());
    check(&run(&los, &sigma, &truth, 2), "equal");
}

#[test]
fn reported_sigma_matches_spread_and_bound_with_unequal_noise() {
    // Near and far targets: GNSS error makes near observations noisier; the weights carry it.
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let los: Vec<_> = (0..N_OBS)
        .map(|_| pod_like_los(&mut rng, 60.0, (-50.0, -5.0)))
        .collect();
    let sigma: Vec<f64> = (0..N_OBS).map(|_| rng.random_range(2e-4..3e-3)).collect();
    let truth = from_euler_321(-20f64.to_radians(), 10f64.to_radians(), -5f64.to_radians());
    check(&run(&los, &sigma, &truth, 4), "weighted");
}

#[test]
fn consider_covariance_matches_the_spread_of_a_constant_gnss_bias() {
    use boresight_engine::wahba::BiasSensitivity;
    use nalgebra::UnitQuaternion;
    use rand_distr::{Distribution, StandardNormal};
    // A pass at 300–1200 m with the attitude turning, and a GNSS bias of σ = 1.5 m per
    // axis that is the same for every frame of a trial (drawn afresh per trial).
    let sigma_b = 1.5;
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let frames: Vec<(Vector3<f64>, f64, UnitQuaternion<f64>)> = (0..200)
        .map(|_| {
            let l = pod_like_los(&mut rng, 50.0, (-60.0, -10.0));
            let q = UnitQuaternion::from_euler_angles(
                rng.random_range(-0.3..0.3),
                rng.random_range(-0.1..0.1),
                rng.random_range(-3.0..3.0),
            );
            (l, rng.random_range(300.0..1200.0), q)
        })
        .collect();
    let truth = from_euler_321(0.05, -0.1, 0.02);
    let weight = 1.0 / (1e-4f64 * 1e-4);
    let make = |l: &Vector3<f64>, range: f64, q: &UnitQuaternion<f64>, bias: &Vector3<f64>| {
        let reference = (l * range + q * bias).normalize();
        let mut o = Observation::pair(truth * l, reference, weight);
        o.range_m = range;
        o.body_from_ned = *q;
        o.relative_position_sigma_m = sigma_b;
        o
    };
    let mut sum_sq = Vector3::zeros();
    let trials = 2000;
    for _ in 0..trials {
        let bias = Vector3::new(
            StandardNormal.sample(&mut rng),
            StandardNormal.sample(&mut rng),
            StandardNormal.sample(&mut rng),
        ) * sigma_b;
        let mut acc = WahbaAccumulator::default();
        for (l, r, q) in &frames {
            acc.add(&make(l, *r, q, &bias));
        }
        let est = acc
            .solve(&SolveConfig::default(), &Prior::default())
            .unwrap();
        let d = (truth.inverse() * est.pod_from_body.to_rotation_matrix()).scaled_axis();
        sum_sq += d.component_mul(&d);
    }
    let mut acc = WahbaAccumulator::default();
    let mut sens = BiasSensitivity::default();
    for (l, r, q) in &frames {
        let o = make(l, *r, q, &Vector3::zeros());
        acc.add(&o);
        sens.add(&o);
    }
    let predicted = sens.covariance(&acc.information(), None);
    for k in 0..3 {
        let emp = (sum_sq[k] / trials as f64).sqrt();
        let pred = predicted[(k, k)].sqrt();
        eprintln!("bias axis {k}: empirical {emp:.3e} predicted {pred:.3e}");
        assert!(
            (pred / emp - 1.0).abs() < 0.25,
            "axis {k}: predicted {pred:e} vs {emp:e}"
        );
    }
}

#[test]
fn consider_covariance_matches_the_spread_of_a_drifting_gnss_error() {
    use boresight_engine::wahba::{BiasSensitivity, GNSS_CORRELATION_TIMES_S};
    use nalgebra::UnitQuaternion;
    use rand_distr::{Distribution, StandardNormal};
    // 240 frames over 120 s while the attitude turns slowly, range 300–1200 m, and a GNSS
    // error that is first-order Gauss–Markov with τ = 30 s (σ = 1.5 m per axis), drawn
    // afresh per trial: the hypothesis `covariance_for(2)` must predict its spread.
    let tau_s = 30.0;
    let index = 1 + GNSS_CORRELATION_TIMES_S
        .iter()
        .position(|t| *t == tau_s)
        .expect("30 s is on the grid");
    let sigma_b = 1.5;
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let dt_s = 0.5;
    let frames: Vec<(Vector3<f64>, f64, UnitQuaternion<f64>, u64)> = (0..240)
        .map(|i| {
            let t = i as f64 * dt_s;
            let l = pod_like_los(&mut rng, 50.0, (-60.0, -10.0));
            let q = UnitQuaternion::from_euler_angles(0.05, -0.02, 0.03 * t);
            (l, 300.0 + 900.0 * (t / 120.0), q, (t * 1e9) as u64)
        })
        .collect();
    let truth = from_euler_321(0.05, -0.1, 0.02);
    let weight = 1.0 / (1e-4f64 * 1e-4);
    let make = |(l, range, q, stamp): &(Vector3<f64>, f64, UnitQuaternion<f64>, u64),
                bias: &Vector3<f64>| {
        let reference = (l * *range + q * bias).normalize();
        let mut o = Observation::pair(truth * l, reference, weight);
        o.range_m = *range;
        o.body_from_ned = *q;
        o.relative_position_sigma_m = sigma_b;
        o.stamp_ns = *stamp;
        o
    };
    let phi = (-dt_s / tau_s).exp();
    let drive = sigma_b * (1.0 - phi * phi).sqrt();
    let gauss3 = |rng: &mut ChaCha8Rng| {
        Vector3::new(
            StandardNormal.sample(&mut *rng),
            StandardNormal.sample(&mut *rng),
            StandardNormal.sample(&mut *rng),
        )
    };
    let mut sum_sq = Vector3::zeros();
    let trials = 2000;
    for _ in 0..trials {
        let mut bias = gauss3(&mut rng) * sigma_b;
        let mut acc = WahbaAccumulator::default();
        for f in &frames {
            acc.add(&make(f, &bias));
            bias = bias * phi + gauss3(&mut rng) * drive;
        }
        let est = acc
            .solve(&SolveConfig::default(), &Prior::default())
            .unwrap();
        let d = (truth.inverse() * est.pod_from_body.to_rotation_matrix()).scaled_axis();
        sum_sq += d.component_mul(&d);
    }
    let mut acc = WahbaAccumulator::default();
    let mut sens = BiasSensitivity::default();
    for f in &frames {
        let o = make(f, &Vector3::zeros());
        acc.add(&o);
        sens.add(&o);
    }
    let info = acc.information();
    let predicted = sens.covariance_for(index, &info, None);
    let constant = sens.covariance_for(0, &info, None);
    let worst = sens.covariance(&info, None);
    for k in 0..3 {
        let emp = (sum_sq[k] / trials as f64).sqrt();
        let pred = predicted[(k, k)].sqrt();
        eprintln!(
            "drift axis {k}: empirical {emp:.3e} predicted {pred:.3e} (constant-bias model {:.3e})",
            constant[(k, k)].sqrt()
        );
        assert!(
            (pred / emp - 1.0).abs() < 0.25,
            "axis {k}: predicted {pred:e} vs {emp:e}"
        );
    }
    // The reported term is, on each of yaw and pitch (body z, y) separately, at least every
    // hypothesis: one hypothesis chosen by the sum of the two let pitch's worst decide and
    // gave yaw its mildest (the demo's seed 6 uav-1 at 3.03σ, docs/ESTIMATOR.md).
    let mut disagree = false;
    let mut worst_axis = [0usize; 3];
    for k in [1, 2] {
        let mut best = 0.0;
        for index in 0..BiasSensitivity::HYPOTHESES {
            let c = sens.covariance_for(index, &info, None);
            if c[(k, k)] > best {
                best = c[(k, k)];
                worst_axis[k] = index;
            }
            assert!(
                worst[(k, k)] >= c[(k, k)] * (1.0 - 1e-12),
                "axis {k}: reported {:e} below hypothesis {index}'s {:e}",
                worst[(k, k)],
                c[(k, k)]
            );
        }
    }
    disagree |= worst_axis[1] != worst_axis[2];
    // The geometry is one where the hypotheses disagree, so that the check can fail.
    assert!(
        disagree,
        "the same hypothesis is worst on both axes: {worst_axis:?}"
    );
    // Still a covariance: symmetric, positive semi-definite.
    assert!((worst - worst.transpose()).norm() <= 1e-12 * worst.norm());
    let eigen = nalgebra::SymmetricEigen::new(worst);
    assert!(
        eigen
            .eigenvalues
            .iter()
            .all(|e| *e >= -1e-12 * worst.norm())
    );
}
