//! Whenever a calibration says `converged`, its σ can be believed. A
//! Monte Carlo campaign over varied flights (`boresight_eval::coverage`; the full
//! 210-flight version is `boresight-eval coverage`, docs/ESTIMATOR.md) judges every
//! solve, online and offline, against the simulation's truth.
//!
//! Tolerances: an honest Gaussian σ puts 95.4 % of errors within 2σ and 99.73 % within 3σ
//! per axis. The issue asks for ≥ 90 % and ≥ 99 %. Consecutive solves of one flight are
//! strongly correlated (they share most of their data), so the campaign's effective sample
//! is closer to its number of converging flights than to its number of solves; the bars
//! are the issue's, not tightened to the Gaussian's. Not timid either: the RMS of error/σ
//! is 1 for an honest σ; the issue asks ≥ 0.6 per axis (σ at most ~1.7× the real spread).

use boresight_engine::calibrate::GnssErrorPersistence;
use boresight_engine::online::OnlineConfig;
use boresight_eval::coverage::{
    Coverage, FlightResult, Positioning, VEHICLE, campaign, coverage, demo_campaign,
    flight_scenario, judge_messages, run_flight, truth_yaw_pitch,
};
use boresight_schemas::Message;

/// The least RMS of error/σ per axis (the issue's).
const LEAST_RMS_Z: f64 = 0.6;

/// Flights in the CI campaign: four of each of the seven geometries (debug build: ~1 min
/// on 2 cores).
const FLIGHTS: u64 = 28;
const SEED: u64 = 1;

fn check(name: &str, c: &Coverage, least_solves: usize) {
    eprintln!("{name}: {c:?}");
    assert!(
        c.converged >= least_solves && c.flights_converging * 4 >= c.flights,
        "{name}: too few converged solves to judge ({c:?})"
    );
    assert!(
        c.share_within(1) >= 0.99,
        "{name}: only {:.2} % of converged solves within 3σ on the worse axis ({c:?})",
        100.0 * c.share_within(1)
    );
    assert!(
        c.share_within(0) >= 0.90,
        "{name}: only {:.2} % within 2σ on the worse axis ({c:?})",
        100.0 * c.share_within(0)
    );
    for (axis, rms) in ["yaw", "pitch"].into_iter().zip(c.rms_z) {
        assert!(
            rms >= LEAST_RMS_Z,
            "{name}: RMS error/σ of {axis} {rms:.2}: σ is timid ({c:?})"
        );
    }
}

fn run(config: &OnlineConfig, flights: u64, offline_step_s: f64) -> Vec<FlightResult> {
    run_with(Positioning::Standard, config, flights, offline_step_s)
}

fn run_with(
    positioning: Positioning,
    config: &OnlineConfig,
    flights: u64,
    offline_step_s: f64,
) -> Vec<FlightResult> {
    campaign(SEED, flights, 2, offline_step_s, positioning, config).expect("the campaign runs")
}

#[test]
fn sigma_is_honest_at_every_converged_solve_online_and_offline() {
    let results = run(&OnlineConfig::default(), FLIGHTS, 15.0);
    // Online solves once a second, offline every 15 s of tracking.
    check("online", &coverage(&results, |f| &f.online), 300);
    check("offline", &coverage(&results, |f| &f.offline), 30);
    no_offset_applied(&results);
}

/// None of these flights has a stream time offset: none may be applied (online, flight 2,
/// a full orbit, applied a gimbal 89 ± 16 ms late when the estimate was linearised about a
/// rotation free to turn about its unobservable axis).
fn no_offset_applied(results: &[FlightResult]) {
    for f in results {
        assert_eq!(
            f.offsets_applied, [false; 2],
            "flight {} ({:?}) applies a stream offset it does not have",
            f.index, f.kind
        );
    }
}

/// A straight approach with RTK (flight 112) whose online estimate applied a gimbal
/// 24 ± 4 ms late (offline: 5 ± 3.5 ms; truth 0) and then said converged at 5.1σ: the
/// offsets were fitted about a rotation taken before the approach's lines of sight spread.
#[test]
fn an_rtk_approach_applies_no_offset_and_stays_within_3_sigma() {
    let config = OnlineConfig::default();
    let f = run_flight(
        SEED,
        112,
        Positioning::Rtk,
        &config,
        &config.calibration,
        0.0,
    )
    .expect("the flight runs");
    let c = coverage([&f], |f| &f.online);
    eprintln!("flight 112, RTK: {c:?}");
    assert!(c.converged > 0, "{c:?}");
    assert_eq!(c.flights_with_miss_3sigma, 0, "{c:?}");
    no_offset_applied(std::slice::from_ref(&f));
}

/// The same flights with RTK-grade positioning: σ is then mostly the attitude's, pixel's
/// and encoders' white noise and the jackknife's, centimetre GNSS adding little.
#[test]
fn sigma_is_honest_with_rtk_positioning() {
    let results = run_with(Positioning::Rtk, &OnlineConfig::default(), FLIGHTS, 15.0);
    check("online, RTK", &coverage(&results, |f| &f.online), 1000);
    check("offline, RTK", &coverage(&results, |f| &f.offline), 100);
    no_offset_applied(&results);
}

/// The RMS bar can fail: receivers that report their accuracy three times too large (a
/// conservative `h_acc`/`v_acc`) make the GNSS consider term, and σ, timid.
#[test]
fn the_campaign_catches_a_timid_sigma() {
    let mut results = Vec::new();
    for index in 0..14 {
        let (_, scenario) = flight_scenario(SEED, index).expect("builds");
        let out = swarm_sim::simulate(&scenario, SEED + index).expect("simulates");
        let messages: Vec<Message> = out
            .messages
            .iter()
            .cloned()
            .map(|mut m| {
                if let Message::Geo(g) = &mut m {
                    g.h_acc_m = g.h_acc_m.map(|a| 3.0 * a);
                    g.v_acc_m = g.v_acc_m.map(|a| 3.0 * a);
                }
                m
            })
            .collect();
        let truth = truth_yaw_pitch(&out, VEHICLE).expect("truth");
        let config = OnlineConfig::default();
        let (online, _) =
            judge_messages(&messages, VEHICLE, truth, &config, &config.calibration, 0.0)
                .expect("judges");
        results.push(FlightResult {
            index,
            kind: flight_scenario(SEED, index).expect("builds").0,
            online,
            offline: Vec::new(),
            wrong_lock_share: 0.0,
            offsets_applied: [false; 2],
        });
    }
    let online = coverage(&results, |f| &f.online);
    eprintln!("accuracy reported 3x: {online:?}");
    assert!(online.converged > 0, "{online:?}");
    assert!(
        online.rms_z.iter().any(|z| *z < LEAST_RMS_Z),
        "a timid σ passes: {online:?}"
    );
}

/// The campaign can fail: with a naive σ (5 s jackknife
/// blocks, so none in a flight's first 25 s, and a GNSS consider term for a constant bias
/// only) the same flights miss the bars.
#[test]
fn the_campaign_catches_the_overconfident_sigma_of_before() {
    let mut config = OnlineConfig {
        block_s: 5.0,
        ..OnlineConfig::default()
    };
    config.calibration.gnss_error_persistence = GnssErrorPersistence::Constant;
    let results = run(&config, 14, 0.0);
    let online = coverage(&results, |f| &f.online);
    eprintln!("before: {online:?}");
    assert!(
        online.share_within(0) < 0.90 || online.share_within(1) < 0.99,
        "the old σ passes: {online:?}"
    );
    assert!(online.flights_with_miss_3sigma >= 2, "{online:?}");
}

/// The README's demo (`boresight demo` flies `scenarios/swarm-demo.toml`): every UAV's
/// live calibration, solved once a second, over seeds 1–2 (`boresight-eval coverage`
/// does seeds 1–6 in the docs; docs/ESTIMATOR.md has what a naive σ scores there).
#[test]
fn the_demos_live_rows_that_say_converged_are_within_3_sigma() {
    demo_rows_within_3_sigma(1..=2);
}

/// Seed 6: its uav-1 said converged at 3.03σ in yaw (t = 49 s, σ 0.0146° for an error of
/// 0.044°) while the GNSS consider term took one hypothesis for yaw and pitch together
/// (the one worst for pitch, the mildest for yaw); on each axis its own worst, 2.0σ.
#[test]
fn the_demo_row_of_seed_6_that_was_beyond_3_sigma_is_within() {
    demo_rows_within_3_sigma(6..=6);
}

fn demo_rows_within_3_sigma(seeds: std::ops::RangeInclusive<u64>) {
    let results = demo_campaign(seeds, &OnlineConfig::default()).expect("the demo runs");
    let flights: Vec<&FlightResult> = results.iter().map(|(_, _, f)| f).collect();
    let c = coverage(flights.iter().copied(), |f| &f.online);
    eprintln!("demo: {c:?}");
    for (seed, vehicle, f) in &results {
        assert!(
            f.online.last().is_some_and(|p| p.converged),
            "seed {seed} {vehicle} does not converge by the end"
        );
        for p in f.online.iter().filter(|p| p.converged) {
            let z = p.z();
            assert!(
                z[0] <= 3.0 && z[1] <= 3.0,
                "seed {seed} {vehicle} at {:.0} s: {z:?} ({p:?})",
                p.t_s
            );
        }
    }
    assert!(c.share_within(0) >= 0.90, "{c:?}");
}
