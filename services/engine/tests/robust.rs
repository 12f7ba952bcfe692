//! The consensus that outlier gating starts from (`boresight_engine::robust`): wrong frames
//! that agree with each other within a stretch but not across stretches (a decoy seen
//! from a changing geometry) lose to the right ones even when they are the majority.

mod common;

use boresight_engine::observation::Observation;
use boresight_engine::robust::consensus;
use boresight_engine::rotation::from_euler_321;
use common::{angle_between, perturb, random_rotation};
use nalgebra::{Rotation3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const SIGMA_RAD: f64 = 1e-4;

/// 40 stretches of 25 frames along a turning line of sight; `wrong[k]` stretches see the
/// truth rotated by their own small rotation (a decoy's offset, different per stretch).
fn frames(wrong: &[bool], seed: u64) -> (Rotation3<f64>, Vec<Observation>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let truth = from_euler_321(0.03, -0.02, 0.01);
    let mut out = Vec::new();
    for (k, w) in wrong.iter().enumerate() {
        // A decoy 1–2° away, in a direction that changes from stretch to stretch.
        let offset = if *w {
            let axis = random_rotation(&mut rng, std::f64::consts::PI) * Vector3::x();
            Rotation3::from_axis_angle(
                &nalgebra::Unit::new_normalize(axis),
                rng.random_range(0.0175..0.035),
            )
        } else {
            Rotation3::identity()
        };
        for i in 0..25 {
            let t = (k * 25 + i) as f64 / 1000.0;
            let l = Vector3::new(1.0, 0.6 * (3.0 * t).sin(), 0.3 + 0.2 * t).normalize();
            let p = perturb(&mut rng, &(offset * truth * l), SIGMA_RAD);
            let mut o = Observation::pair(p, l, 1.0 / (SIGMA_RAD * SIGMA_RAD));
            o.stamp_ns = ((k * 25 + i) as u64) * 16_666_667;
            out.push(o);
        }
    }
    (truth, out)
}

#[test]
fn inconsistent_wrong_stretches_lose_even_as_the_majority() {
    // 60 % wrong: 3 of every 5 stretches.
    let wrong: Vec<bool> = (0..40).map(|k| k % 5 < 3).collect();
    for seed in 0..5 {
        let (truth, obs) = frames(&wrong, seed);
        let (rotation, members) = consensus(&obs, &Rotation3::identity()).expect("a consensus");
        assert!(
            angle_between(&rotation, &truth) < 0.1f64.to_radians(),
            "seed {seed}: {:.3}° from the truth",
            angle_between(&rotation, &truth).to_degrees()
        );
        // Members are the right frames: none of a wrong stretch, most of the right ones.
        for (k, w) in wrong.iter().enumerate() {
            let inside = members[k * 25..(k + 1) * 25].iter().filter(|m| **m).count();
            if *w {
                assert_eq!(inside, 0, "seed {seed}: wrong stretch {k} kept");
            }
        }
        let right_kept = members
            .iter()
            .zip(0..)
            .filter(|(m, i)| **m && !wrong[i / 25])
            .count();
        assert!(
            right_kept >= 16 * 25 * 8 / 10,
            "seed {seed}: {right_kept} right frames kept"
        );
    }
}

#[test]
fn clean_frames_are_all_in_the_consensus() {
    let (truth, obs) = frames(&[false; 40], 9);
    let (rotation, members) = consensus(&obs, &Rotation3::identity()).expect("a consensus");
    assert!(angle_between(&rotation, &truth) < 0.05f64.to_radians());
    assert!(members.iter().all(|m| *m));
}

#[test]
fn too_few_frames_give_no_consensus_rather_than_a_panic() {
    assert!(consensus(&[], &Rotation3::identity()).is_none());
    let (_, obs) = frames(&[false], 1);
    assert!(consensus(&obs[..7], &Rotation3::identity()).is_none());
}

/// 50 stretches of 25 frames along the turning line of sight; the target is tracked on one
/// stretch in five, a decoy on the others, and the decoy's offset stays put over each half
/// of the sweep (one rotation explains 20 of its stretches, 500 frames, against the
/// target's 250): a decoy seen from a geometry that changes slowly.
fn frames_with_a_steady_decoy(seed: u64) -> (Rotation3<f64>, Vec<Observation>, Vec<bool>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let truth = from_euler_321(0.03, -0.02, 0.01);
    let halves: Vec<Rotation3<f64>> = (0..2)
        .map(|_| {
            let axis = random_rotation(&mut rng, std::f64::consts::PI) * Vector3::x();
            Rotation3::from_axis_angle(
                &nalgebra::Unit::new_normalize(axis),
                rng.random_range(0.0175..0.035),
            )
        })
        .collect();
    let (mut out, mut wrong) = (Vec::new(), Vec::new());
    for k in 0..50 {
        let on_decoy = k % 5 != 0;
        let offset = if on_decoy {
            halves[k / 25]
        } else {
            Rotation3::identity()
        };
        for i in 0..25 {
            let t = (k * 25 + i) as f64 / 1000.0;
            let l = Vector3::new(1.0, 0.6 * (3.0 * t).sin(), 0.3 + 0.2 * t).normalize();
            let p = perturb(&mut rng, &(offset * truth * l), SIGMA_RAD);
            let mut o = Observation::pair(p, l, 1.0 / (SIGMA_RAD * SIGMA_RAD));
            o.stamp_ns = ((k * 25 + i) as u64) * 16_666_667;
            out.push(o);
            wrong.push(on_decoy);
        }
    }
    (truth, out, wrong)
}

#[test]
fn a_steady_decoy_with_more_frames_loses_to_the_target_seen_over_the_whole_sweep() {
    for seed in 0..5 {
        let (truth, obs, wrong) = frames_with_a_steady_decoy(seed);
        let (rotation, members) = consensus(&obs, &Rotation3::identity()).expect("a consensus");
        assert!(
            angle_between(&rotation, &truth) < 0.05f64.to_radians(),
            "seed {seed}: {:.3}° from the truth",
            angle_between(&rotation, &truth).to_degrees()
        );
        // Decoy frames that the true rotation explains too may be kept; none that it does
        // not.
        let decoy_kept = (0..obs.len())
            .filter(|&i| members[i] && wrong[i])
            .filter(|&i| {
                let predicted = truth * obs[i].l_body;
                let off = predicted
                    .cross(&obs[i].p_pod)
                    .norm()
                    .atan2(predicted.dot(&obs[i].p_pod));
                off > 0.1f64.to_radians()
            })
            .count();
        let target_kept = members
            .iter()
            .zip(&wrong)
            .filter(|(m, w)| **m && !**w)
            .count();
        assert_eq!(decoy_kept, 0, "seed {seed}: decoy frames in the consensus");
        assert!(
            target_kept >= 200,
            "seed {seed}: {target_kept} of 250 target frames"
        );
    }
}
