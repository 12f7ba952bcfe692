//! A tracker that follows a decoy 47 m from the cooperative target for
//! contiguous stretches of seconds (`boresight_eval::breakdown`; the full curve is
//! `boresight-eval breakdown`, docs/ESTIMATOR.md).
//!
//! Tolerances: the clean flight's error is ~0.015° (GNSS-limited); a calibration pulled by
//! the decoy is off by a good part of the decoy's 1.2–2.2° (47 m at 1.2–2.2 km), so a bar
//! of 0.1° separates the two by a factor of 10 either way.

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
}

/// A decoy that dominates the start (22 of the first 26 s) and then disappears: the online
/// estimate starts on it, and the frames its gate rejects, agreeing among themselves,
/// outgrow it and take over (without that rival the estimate stayed 0.6–1.4° off).
#[test]
fn online_calibration_recovers_from_a_decoy_that_dominates_the_start() {
    use boresight_engine::online::{OnlineCalibrator, OnlineConfig};
    use boresight_engine::wahba::Prior;
    use boresight_schemas::VehicleId;
    for seed in [1, 3] {
        let scenario =
            breakdown::scenario_with_windows(&[[0.0, 8.0], [10.0, 18.0], [20.0, 26.0]], seed)
                .expect("valid");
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
            "seed {seed}: swaps {} error {err:?} {c:?}",
            online.rival_swaps()
        );
        assert!(online.rival_swaps() >= 1, "seed {seed}: no take-over");
        assert!(
            c.converged && err[0].abs() < BAR_DEG && err[1].abs() < BAR_DEG,
            "seed {seed}: {err:?}"
        );
    }
}
