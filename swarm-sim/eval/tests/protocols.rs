//! The rotary take-off protocol (`scenarios/rotary-takeoff.toml`) flown
//! through the engine's online calibrator with standard and with RTK positioning
//! (`boresight_eval::protocols`; the full table is `swarm-sim experiment
//! protocols`, docs/EXPERIMENTS.md).
//!
//! Measured (release, seeds 1–10): RTK converges at 21–26 s of tracking with truth yaw and
//! pitch errors ≤ 1.4σ; standard GNSS (0.3 m on the UAV) never does in the 39 s of
//! tracking (σ yaw 0.11° at the end); RTK with half the positioning error converges at
//! 3 s, RTK with half the tracker pixel noise at the same 21–26 s: σ is positioning-bound.
//! The bars below leave room (30 s, 3σ, 10 s) but fail if any of these turns.

use boresight_eval::protocols::{Positioning, Variant, run_online_one};
use swarm_sim::scenario::{GnssMode, GnssSpec, Scenario};

/// Index of the rotary take-off in `PROTOCOLS`.
const ROTARY: usize = 0;
const SEEDS: [u64; 3] = [1, 2, 3];

#[test]
fn rtk_rotary_takeoff_converges_within_30_s_and_within_3_sigma_standard_does_not() {
    for seed in SEEDS {
        let rtk = run_online_one(ROTARY, &Variant::RTK, seed).expect("RTK flight runs");
        let standard =
            run_online_one(ROTARY, &Variant::STANDARD, seed).expect("standard flight runs");
        eprintln!(
            "seed {seed}: RTK {:?}, standard {:?}",
            rtk.first_converged, standard.first_converged
        );
        let p = rtk
            .first_converged
            .unwrap_or_else(|| panic!("seed {seed}: RTK never converged ({:?})", rtk.last));
        assert!(
            p.t_s <= 30.0,
            "seed {seed}: RTK converged only at {} s",
            p.t_s
        );
        let z = p.z();
        assert!(
            z[0] <= 3.0 && z[1] <= 3.0,
            "seed {seed}: truth error beyond 3σ at convergence: {p:?}"
        );
        // No later than standard (which, measured, never converges in this flight).
        if let Some(s) = standard.first_converged {
            assert!(
                p.t_s <= s.t_s,
                "seed {seed}: RTK at {} s, standard at {} s",
                p.t_s,
                s.t_s
            );
        }
        assert!(
            standard.first_converged.is_none(),
            "seed {seed}: standard positioning converged ({:?}); update docs/EXPERIMENTS.md",
            standard.first_converged
        );
    }
}

#[test]
fn rtk_rotary_takeoff_sigma_is_positioning_bound_not_pixel_bound() {
    let seed = 1;
    let rtk = run_online_one(ROTARY, &Variant::RTK, seed).expect("runs");
    let half_gnss = Variant {
        gnss_scale: 0.5,
        ..Variant::RTK
    };
    let half_pixel = Variant {
        pixel_noise_scale: 0.5,
        ..Variant::RTK
    };
    let t = |v: &Variant| {
        run_online_one(ROTARY, v, seed)
            .expect("runs")
            .first_converged
            .map(|p| p.t_s)
    };
    let t_rtk = rtk.first_converged.map(|p| p.t_s).expect("RTK converges");
    let t_gnss = t(&half_gnss).expect("half GNSS error converges");
    let t_pixel = t(&half_pixel).expect("half pixel noise converges");
    eprintln!("RTK {t_rtk} s, half GNSS {t_gnss} s, half pixel {t_pixel} s");
    assert!(
        t_gnss + 10.0 <= t_rtk,
        "halving the GNSS error should converge ≥ 10 s sooner: {t_gnss} vs {t_rtk}"
    );
    assert!(
        (t_pixel - t_rtk).abs() <= 2.0,
        "halving the pixel noise should not matter: {t_pixel} vs {t_rtk}"
    );
}

#[test]
fn rtk_preset_reports_centimetre_accuracy_honestly() {
    let text = include_str!("../../scenarios/rotary-takeoff.toml");
    let scenario = Scenario::from_toml(text).expect("builds");
    let rtk = Variant::RTK.apply(&scenario, "uav-1");
    assert_eq!(Variant::RTK.positioning, Positioning::Rtk);
    for v in &rtk.vehicles {
        let g: &GnssSpec = v.gnss.as_ref().expect("every vehicle has GNSS");
        assert!(g.sigma_m.hypot(g.white_sigma_m) <= 0.02, "{}: {g:?}", v.id);
        assert!((g.vertical_scale - 2.0).abs() < 1e-12);
    }
    let out = swarm_sim::simulate(&rtk, 1).expect("simulates");
    let mut n = 0;
    for m in &out.messages {
        if let boresight_schemas::Message::Geo(g) = m {
            let (h, v) = (g.h_acc_m.expect("h_acc"), g.v_acc_m.expect("v_acc"));
            assert!(h > 0.005 && h < 0.02, "{}: h_acc {h}", g.vehicle);
            assert!(
                (v - 2.0 * h).abs() < 1e-9,
                "{}: v_acc {v} vs h_acc {h}",
                g.vehicle
            );
            n += 1;
        }
    }
    assert!(n > 100, "{n} fixes");
    // The marker is a surveyed point: its preset keeps the mode.
    let marker = rtk
        .vehicles
        .iter()
        .find(|v| v.id == "marker-1")
        .expect("marker");
    assert!(matches!(
        marker.gnss.as_ref().map(|g| g.mode),
        Some(GnssMode::Surveyed)
    ));
}
