//! A tracker that follows a decoy 47 m from the cooperative target for
//! contiguous stretches of seconds (`boresight_eval::breakdown`; the full curve is
//! `boresight-eval breakdown`, docs/ESTIMATOR.md).
//!
//! Tolerances: the clean flight's error is ~0.015° (GNSS-limited); a calibration pulled by
//! the decoy is off by a good part of the decoy's 1.2–2.2° (47 m at 1.2–2.2 km), so a bar
//! of 0.1° separates the two by a factor of 10 either way. Beyond 70 % the bar is issue
//! 24's: 1.5 times the clean flight's own error, the clean flight being the same seed's
//! flight without the decoy (the same mount, route and GNSS error; only the tracker's
//! wrong locks differ), offline against offline and online against online.

use boresight_eval::breakdown::{self, Run};

const BAR_DEG: f64 = 0.1;

fn worst_deg(p: &boresight_eval::coverage::SolvePoint) -> f64 {
    p.error_rad[0].abs().max(p.error_rad[1].abs()).to_degrees()
}

fn runs(shares: &[f64]) -> Vec<Run> {
    breakdown::run(shares, 2).expect("the breakdown runs")
}

#[test]
fn offline_calibration_survives_a_decoy_on_up_to_70_percent_of_the_frames() {
    for r in runs(&[0.0, 0.5, 0.7]) {
        let p = r.offline.expect("calibrates");
        eprintln!(
            "share {} seed {}: {p:?} rejected {}",
            r.share, r.seed, r.offline_rejected
        );
        assert!(
            (r.measured_share - r.share).abs() < 0.03,
            "decoy share {} asked, {} flown",
            r.share,
            r.measured_share
        );
        assert!(
            worst_deg(&p) < BAR_DEG,
            "share {} seed {}: {:.3}° off ({p:?})",
            r.share,
            r.seed,
            worst_deg(&p)
        );
        assert!(p.converged, "share {} seed {}: {p:?}", r.share, r.seed);
        assert!(p.z()[0] <= 3.0 && p.z()[1] <= 3.0, "{p:?}");
    }
}

#[test]
fn online_calibration_survives_60_percent_and_never_says_converged_when_wrong() {
    for r in runs(&[0.5, 0.6, 0.7]) {
        let last = r.online.last().copied().expect("solves");
        eprintln!("share {} seed {}: end {last:?}", r.share, r.seed);
        if r.share <= 0.6 {
            assert!(
                last.converged && worst_deg(&last) < BAR_DEG,
                "share {}: {last:?}",
                r.share
            );
        }
        // Whatever the share: a wrong lock that survives shows in σ.
        assert_online_honest(&r);
    }
}

/// A decoy that dominates the start and then disappears. On 22 of the first 26 s (three
/// stretches) the warm-up's consensus picks the target's frames at once; on 25 of them
/// (the target seen for half a second in every ten) the estimate starts on the decoy, and
/// the frames its gate rejects, agreeing among themselves, outgrow it and take over
/// (without that rival the estimate stayed 0.6–1.4° off).
#[test]
fn online_calibration_recovers_from_a_decoy_that_dominates_the_start() {
    use boresight_engine::online::{OnlineCalibrator, OnlineConfig};
    use boresight_engine::wahba::Prior;
    use boresight_schemas::VehicleId;
    let cases: [(&[[f64; 2]], bool); 2] = [
        (&[[0.0, 8.0], [10.0, 18.0], [20.0, 26.0]], false),
        (&[[0.0, 9.5], [10.0, 19.5], [20.0, 26.0]], true),
    ];
    for (windows, take_over) in cases {
        for seed in [1, 3] {
            let scenario = breakdown::scenario_with_windows(windows, seed).expect("valid");
            let out = swarm_sim::simulate(&scenario, seed).expect("simulates");
            let truth = &out.truth.vehicles["uav-1"].mount_deg;
            let uav = VehicleId::new("uav-1").expect("id");
            let mut online = OnlineCalibrator::new(uav, OnlineConfig::default(), Prior::default());
            for m in &out.messages {
                online.push(m);
                online.process();
            }
            online.flush();
            let c = online.solve().expect("a calibration");
            let err = [
                c.yaw_rad.to_degrees() - truth[0],
                c.pitch_rad.to_degrees() - truth[1],
            ];
            eprintln!(
                "{windows:?} seed {seed}: swaps {} error {err:?} {c:?}",
                online.rival_swaps()
            );
            if take_over {
                assert!(online.rival_swaps() >= 1, "seed {seed}: no take-over");
            }
            assert!(
                c.converged && err[0].abs() < BAR_DEG && err[1].abs() < BAR_DEG,
                "{windows:?} seed {seed}: {err:?}"
            );
        }
    }
}

/// The issue-24 bar: within this many times the clean flight's error.
const CLEAN_RATIO: f64 = 1.5;

fn clean_of(runs: &[Run], seed: u64) -> &Run {
    runs.iter()
        .find(|r| r.share == 0.0 && r.seed == seed)
        .expect("a clean run per seed")
}

/// Every online solve that says converged is within 3σ.
fn assert_online_honest(r: &Run) {
    for p in r.online.iter().filter(|p| p.converged) {
        assert!(
            p.z()[0] <= 3.0 && p.z()[1] <= 3.0,
            "share {} seed {} at {:.0} s: converged but {:?}σ off",
            r.share,
            r.seed,
            p.t_s,
            p.z()
        );
    }
}

/// On this geometry the 10–25 % of frames on the target come from every 10 s of the flight
/// and determine the rotation alone; the decoy's frames agree with one rotation only over
/// part of it. Offline the calibration stays within 1.5× the clean flight's error up to
/// 90 %, online up to 80 %; at 90 % the online estimate, whose 30 s warm-up can settle on
/// the decoy, either meets the same bar or says it has not converged.
#[test]
fn calibration_survives_a_decoy_on_75_to_90_percent_of_the_frames() {
    let runs = runs(&[0.0, 0.75, 0.8, 0.9]);
    for r in runs.iter().filter(|r| r.share > 0.0) {
        let clean = clean_of(&runs, r.seed);
        let clean_offline = worst_deg(&clean.offline.expect("the clean flight calibrates"));
        let clean_online = worst_deg(clean.online.last().expect("the clean flight solves"));
        let p = r.offline.expect("calibrates");
        let last = r.online.last().copied().expect("solves");
        eprintln!(
            "share {} seed {}: offline {:.4}° (clean {clean_offline:.4}°) {p:?}; online end {:.4}° (clean {clean_online:.4}°) {last:?}",
            r.share,
            r.seed,
            worst_deg(&p),
            worst_deg(&last)
        );
        assert!(
            p.converged && worst_deg(&p) <= CLEAN_RATIO * clean_offline,
            "share {} seed {}: offline {:.4}° against the clean {clean_offline:.4}° ({p:?})",
            r.share,
            r.seed,
            worst_deg(&p)
        );
        let online_within = last.converged && worst_deg(&last) <= CLEAN_RATIO * clean_online;
        if r.share <= 0.8 {
            assert!(
                online_within,
                "share {} seed {}: online {:.4}° against the clean {clean_online:.4}° ({last:?})",
                r.share,
                r.seed,
                worst_deg(&last)
            );
        } else {
            assert!(
                online_within || !last.converged,
                "share {} seed {}: online converged {:.4}° off against the clean {clean_online:.4}°",
                r.share,
                r.seed,
                worst_deg(&last)
            );
        }
        assert_online_honest(r);
    }
}

/// Where the target's frames alone cannot determine the rotation (the tracker on the
/// target for the first 9 s of a straight leg, then on the decoy to the end: 89 % of the
/// frames), σ says so: with the decoy's frames left out the calibration does not converge,
/// and with them no solve, offline or online, says converged while beyond 3σ.
#[test]
fn where_the_true_frames_cannot_determine_the_rotation_sigma_says_so() {
    for seed in 1..=3 {
        let scenario =
            breakdown::scenario_with_windows(&[[10.0, 90.0]], seed).expect("valid scenario");
        let alone = breakdown::evaluate(&scenario, 0.89, seed, true).expect("runs");
        let alone_offline = alone.offline.expect("the target's frames calibrate");
        assert!(
            !alone_offline.converged,
            "seed {seed}: the target's frames alone determine the rotation ({alone_offline:?})"
        );
        let r = breakdown::evaluate(&scenario, 0.89, seed, false).expect("runs");
        let p = r.offline.expect("calibrates");
        eprintln!(
            "seed {seed}: target alone {alone_offline:?}; offline {p:?}; online end {:?}",
            r.online.last()
        );
        assert!(
            !p.converged || (p.z()[0] <= 3.0 && p.z()[1] <= 3.0),
            "seed {seed}: offline converged but {:?}σ off",
            p.z()
        );
        assert_online_honest(&r);
    }
}
