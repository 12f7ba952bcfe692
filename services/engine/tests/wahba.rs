//! The optimal estimator against analytic truth.

mod common;

use boresight_engine::observation::Observation;
use boresight_engine::rotation::from_euler_321;
use boresight_engine::wahba::{Prior, SolveConfig, WahbaAccumulator, kabsch};
use common::{angle_between, perturb, pod_like_los, random_rotation};
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use proptest::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn obs(p_pod: Vector3<f64>, l_body: Vector3<f64>, weight: f64) -> Observation {
    Observation::pair(p_pod, l_body, weight)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    /// Noise-free observations recover any rotation up to 30° to 1e-6 rad.
    #[test]
    fn noise_free_recovers_rotation(seed in any::<u64>(), n in 3usize..200) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let truth = random_rotation(&mut rng, 30f64.to_radians());
        let mut acc = WahbaAccumulator::default();
        for _ in 0..n {
            let l = pod_like_los(&mut rng, 70.0, (-80.0, 10.0));
            acc.add(&obs(truth * l, l, rng.random_range(0.5..2.0)));
        }
        let solution = acc.solve(&SolveConfig { min_los_spread_rad: 0.0 }, &Prior::default());
        let solution = solution.map_err(|e| TestCaseError::fail(e.to_string()))?;
        let error = angle_between(&solution.pod_from_body.to_rotation_matrix(), &truth);
        prop_assert!(error < 1e-6, "error {error} rad");
        prop_assert!(solution.observable || n < 10);
    }
}

use rand::Rng;

#[test]
fn merge_and_forgetting_preserve_the_solution() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let truth = from_euler_321(0.07, -0.14, 0.035);
    let (mut all, mut first, mut second) = (
        WahbaAccumulator::default(),
        WahbaAccumulator::default(),
        WahbaAccumulator::default(),
    );
    for i in 0..400 {
        let l = pod_like_los(&mut rng, 60.0, (-70.0, -5.0));
        let o = obs(perturb(&mut rng, &(truth * l), 1e-3), l, 1e6);
        all.add(&o);
        if i % 2 == 0 {
            first.add(&o)
        } else {
            second.add(&o)
        }
    }
    first.merge(&second);
    let cfg = SolveConfig::default();
    let prior = Prior::default();
    let a = all.solve(&cfg, &prior).unwrap();
    let b = first.solve(&cfg, &prior).unwrap();
    assert!(a.pod_from_body.angle_to(&b.pod_from_body) < 1e-12);
    // Forgetting by λ keeps the rotation and discounts the information: σ grows by
    // √((2N − 3)/(2λN − 3)) (N − 3 degrees of freedom shrink with the effective count).
    let (lambda, n) = (0.25, 400.0);
    let mut scaled = all;
    scaled.scale(lambda);
    let c = scaled.solve(&cfg, &prior).unwrap();
    assert!(a.pod_from_body.angle_to(&c.pod_from_body) < 1e-12);
    let expected = ((2.0 * n - 3.0) / (2.0 * lambda * n - 3.0)).sqrt();
    for k in 0..3 {
        assert!((c.sigma_rad[k] / a.sigma_rad[k] / expected - 1.0).abs() < 1e-9);
    }
}

#[test]
fn determinant_correction_never_returns_a_reflection() {
    // Measured vectors that are a mirror image of the reference: plain V·Uᵀ would be a
    // reflection (det −1).
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mirror = Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, -1.0));
    let mut b = Matrix3::zeros();
    for _ in 0..50 {
        let l = common::random_unit(&mut rng);
        b += (mirror * l) * l.transpose();
    }
    let svd = b.svd(true, true);
    let naive = svd.u.unwrap() * svd.v_t.unwrap();
    assert!(
        naive.determinant() < 0.0,
        "the case must exercise the correction"
    );
    let r = kabsch(&b);
    assert!((r.matrix().determinant() - 1.0).abs() < 1e-12);
    assert!(
        (r.matrix() * r.matrix().transpose() - Matrix3::identity())
            .abs()
            .max()
            < 1e-12
    );
}

#[test]
fn parallel_lines_of_sight_hold_the_unobservable_axis_at_the_prior() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let truth = from_euler_321(4f64.to_radians(), -8f64.to_radians(), 2f64.to_radians());
    let los = Vector3::new(0.8, 0.1, 0.6).normalize();
    let mut acc = WahbaAccumulator::default();
    for _ in 0..500 {
        // A steady orbit: the body-frame line of sight wanders by noise only.
        let l = perturb(&mut rng, &los, 2e-4);
        acc.add(&obs(perturb(&mut rng, &(truth * l), 1e-4), l, 1e8));
    }
    let prior = Prior {
        pod_from_body: UnitQuaternion::identity(),
        sigma_rad: 5f64.to_radians(),
    };
    let s = acc.solve(&SolveConfig::default(), &prior).unwrap();
    assert!(!s.observable);
    let axis = s.held_axis_body.expect("a held axis is reported");
    assert!(
        axis.dot(&los) > 0.999,
        "held axis {axis:?} is the line of sight"
    );
    // The data still fix where the line of sight points...
    let estimated = s.pod_from_body.to_rotation_matrix();
    assert!(((estimated * los) - (truth * los)).norm() < 1e-4);
    // ...and the rotation about it is the one nearest the prior, not noise: the
    // rotation vector from prior to estimate has no component along the axis.
    let delta = (prior.pod_from_body.to_rotation_matrix().inverse() * estimated).scaled_axis();
    assert!(delta.dot(&axis).abs() < 1e-3 * delta.norm().max(1e-3));
    // The held axis reports the prior's σ, not a precise-looking number.
    let worst = s.sigma_rad.iter().cloned().fold(0.0, f64::max);
    assert!(worst > 1f64.to_radians(), "σ {:?}", s.sigma_rad);

    // The same data with the lines of sight varied are observable and accurate.
    let mut varied = WahbaAccumulator::default();
    for _ in 0..500 {
        let l = pod_like_los(&mut rng, 40.0, (-60.0, -10.0));
        varied.add(&obs(perturb(&mut rng, &(truth * l), 1e-4), l, 1e8));
    }
    let v = varied.solve(&SolveConfig::default(), &prior).unwrap();
    assert!(v.observable && v.held_axis_body.is_none());
    assert!(angle_between(&v.pod_from_body.to_rotation_matrix(), &truth) < 1e-4);
}

#[test]
fn too_few_observations_is_an_error_not_a_number() {
    let mut acc = WahbaAccumulator::default();
    assert!(
        acc.solve(&SolveConfig::default(), &Prior::default())
            .is_err()
    );
    acc.add(&obs(Vector3::x(), Vector3::x(), 1.0));
    assert!(
        acc.solve(&SolveConfig::default(), &Prior::default())
            .is_err()
    );
    let _ = Rotation3::<f64>::identity();
}
