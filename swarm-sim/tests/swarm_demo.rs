//! The swarm demo (`scenarios/swarm-demo.toml`, embedded as `DEMO_SCENARIO`) and target
//! schedules: every UAV calibrates to its truth with the engine, switching shows in the
//! log, and bad schedules are errors that name their field.

mod common;

use std::collections::{BTreeMap, BTreeSet};

use boresight_engine::calibrate::{CalibrationConfig, calibrate_messages};
use boresight_engine::wahba::Prior;
use boresight_schemas::{Message, VehicleId};
use swarm_sim::scenario::{DEMO_SCENARIO, Scenario, demo_scenario};
use swarm_sim::{SimError, simulate};

const SEED: u64 = 1;

/// Per-axis tolerance: 4σ of the engine's reported σ, plus a floor of 0.02°. The floor
/// covers what σ cannot: the GNSS error is Gauss–Markov with τ = 60 s over a 75 s flight,
/// so each relative-position error is close to one constant draw (σ ≈ 0.5 m per end);
/// 0.5 m at the demo's 1.5–2 km ranges is ≈ 0.02°. A mount error of the demo's size
/// (0.4–2.9° per axis) or a sign error is 10–100× this tolerance.
const SIGMA_FACTOR: f64 = 4.0;
const FLOOR_DEG: f64 = 0.02;

fn wrap_deg(a: f64) -> f64 {
    (a + 180.0).rem_euclid(360.0) - 180.0
}

#[test]
fn every_uav_of_the_demo_calibrates_to_its_truth() {
    let scenario = Scenario::from_toml(DEMO_SCENARIO).expect("the demo scenario is valid");
    let out = simulate(&scenario, SEED).expect("simulates");

    let uavs: Vec<&str> = scenario
        .vehicles
        .iter()
        .filter(|v| v.pod.is_some())
        .map(|v| v.id.as_str())
        .collect();
    let ground = scenario
        .vehicles
        .iter()
        .filter(|v| v.kind == swarm_sim::scenario::VehicleKind::Ground)
        .count();
    assert!(uavs.len() >= 6, "the demo needs >= 6 UAVs: {uavs:?}");
    assert!(ground >= 2, "the demo needs >= 2 ground units");

    // Every vehicle's GNSS is in the log (peers track UAVs by it).
    let geo_from: BTreeSet<&str> = out
        .messages
        .iter()
        .filter_map(|m| match m {
            Message::Geo(g) => Some(g.vehicle.as_str()),
            _ => None,
        })
        .collect();
    for v in &scenario.vehicles {
        assert!(
            geo_from.contains(v.id.as_str()),
            "{} publishes no geo",
            v.id
        );
    }

    let mut switching = 0;
    let mut tracks_peer_uav = 0;
    for id in &uavs {
        let spec = scenario
            .vehicles
            .iter()
            .find(|v| v.id == *id)
            .and_then(|v| v.pod.as_ref())
            .expect("pod");
        let scheduled = spec.tracker.targets();
        if scheduled.iter().any(|t| uavs.contains(&t.as_str())) {
            tracks_peer_uav += 1;
        }
        let vehicle = VehicleId::new(*id).expect("id");
        let report = calibrate_messages(
            &out.messages,
            &vehicle,
            &CalibrationConfig::default(),
            &Prior::default(),
        )
        .unwrap_or_else(|e| panic!("{id}: {e}"));
        let o = &report.optimal;
        let estimate = [o.euler.yaw_rad, o.euler.pitch_rad, o.euler.roll_rad].map(f64::to_degrees);
        let sigma = o.sigma_rad.map(f64::to_degrees);
        let truth = out.truth.vehicles[*id].mount_deg;
        eprintln!(
            "{id}: truth {truth:?} estimate [{:.4}, {:.4}, {:.4}] σ [{:.4}, {:.4}, {:.4}] targets {:?}",
            estimate[0], estimate[1], estimate[2], sigma[0], sigma[1], sigma[2], report.targets
        );
        assert!(o.observable, "{id}: not observable ({o:?})");
        for (axis, name) in ["yaw", "pitch"].iter().enumerate() {
            assert!(
                sigma[axis] <= 0.1,
                "{id}: σ {name} {:.4}° > 0.1°: the demo does not converge",
                sigma[axis]
            );
        }
        for (axis, name) in ["yaw", "pitch", "roll"].iter().enumerate() {
            let error = wrap_deg(estimate[axis] - truth[axis]).abs();
            let tolerance = SIGMA_FACTOR * sigma[axis] + FLOOR_DEG;
            assert!(
                error <= tolerance,
                "{id}: {name} error {error:.4}° > {tolerance:.4}° (σ {:.4}°)",
                sigma[axis]
            );
        }
        let used: BTreeSet<&str> = report.targets.keys().map(VehicleId::as_str).collect();
        assert_eq!(
            used,
            scheduled.iter().map(String::as_str).collect(),
            "{id}: calibrated on other targets than its schedule"
        );
        if scheduled.len() >= 2 {
            switching += 1;
            assert!(
                used.len() >= 2,
                "{id}: switches targets but calibrated on {used:?}"
            );
            // Each target contributes a real share, not a handful of frames.
            for (target, n) in &report.targets {
                assert!(*n >= 500, "{id}: only {n} observations of {target}");
            }
        }
    }
    assert!(
        switching * 2 >= uavs.len(),
        "at least half of the UAVs switch target: {switching} of {}",
        uavs.len()
    );
    assert!(
        tracks_peer_uav >= 3,
        "UAVs track each other too: {tracks_peer_uav}"
    );
}

#[test]
fn the_demo_constant_is_the_shipped_file_and_is_deterministic() {
    let path =
        std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("scenarios/swarm-demo.toml");
    assert_eq!(std::fs::read_to_string(path).expect("file"), DEMO_SCENARIO);
    let scenario = demo_scenario().expect("valid");
    let a = swarm_sim::output::log_text(&simulate(&scenario, 5).expect("runs")).expect("log");
    let b = swarm_sim::output::log_text(&simulate(&scenario, 5).expect("runs")).expect("log");
    assert!(a == b, "same seed, different bytes");
}

/// A surveyed car, a second marker and a peer UAV around `uav-1`, whose tracker is
/// `tracker` (an inline TOML table).
fn switching_scenario(tracker: &str) -> String {
    let uav = common::noise_free_uav(
        r#"{ type = "level_pass", start_m = [-1500.0, 300.0, 300.0], course_deg = 0.0, speed_mps = 25.0 }"#,
        [1.0, -0.5, 0.3],
    );
    let uav = uav
        .lines()
        .map(|l| {
            if l.starts_with("tracker = ") {
                format!("tracker = {tracker}")
            } else {
                l.to_string()
            }
        })
        .collect::<Vec<_>>()
        .join("\n");
    format!(
        "{}\n{}",
        common::scenario(60.0, [0.0; 3], &uav),
        r#"
[[vehicle]]
id = "car-2"
kind = "marker"
trajectory = { type = "static", position_m = [600.0, -500.0, 0.0] }
gnss = { mode = "surveyed", rate_hz = 1.0 }

[[vehicle]]
id = "uav-2"
kind = "fixed_wing"
trajectory = { type = "level_pass", start_m = [-800.0, -700.0, 350.0], course_deg = 10.0, speed_mps = 22.0 }
gnss = { rate_hz = 5.0 }

[[vehicle]]
id = "post-1"
kind = "marker"
trajectory = { type = "static", position_m = [0.0, 100.0, 0.0] }
"#
    )
}

const SCHEDULE: &str = r#"{ schedule = [{ target = "car-1", from_s = 1.0, to_s = 20.0 }, { target = "uav-2", from_s = 22.0, to_s = 40.0 }, { target = "car-2", from_s = 40.0, to_s = 60.0 }] }"#;

#[test]
fn target_switching_shows_in_the_log() {
    let scenario = Scenario::from_toml(&switching_scenario(SCHEDULE)).expect("valid");
    let out = simulate(&scenario, 1).expect("simulates");
    let start = scenario.start_unix_ns;
    // Per target: (first, last, count) of uav-1's track exposure times, s.
    let mut seen: BTreeMap<String, (f64, f64, usize)> = BTreeMap::new();
    for m in &out.messages {
        if let Message::Track(t) = m
            && t.vehicle.as_str() == "uav-1"
        {
            let s = (t.stamp_ns - start) as f64 / 1e9;
            let e =
                seen.entry(t.target.to_string())
                    .or_insert((f64::INFINITY, f64::NEG_INFINITY, 0));
            e.0 = e.0.min(s);
            e.1 = e.1.max(s);
            e.2 += 1;
        }
    }
    eprintln!("uav-1 tracks (first s, last s, frames) by target: {seen:?}");
    let names: Vec<&str> = seen.keys().map(String::as_str).collect();
    assert_eq!(names, ["car-1", "car-2", "uav-2"], "{seen:?}");
    let within = |id: &str, from: f64, to: f64| {
        let (first, last, n) = seen[id];
        assert!(
            first >= from - 1e-9 && last <= to + 1e-9,
            "{id}: tracked {first}..{last} s outside its schedule {from}..{to}"
        );
        // 50 Hz over the entry, minus the re-acquisition slew after a switch.
        let expected = (to - from) * 50.0;
        assert!(n as f64 > 0.8 * expected, "{id}: {n} frames of ~{expected}");
        first
    };
    within("car-1", 1.0, 20.0);
    within("uav-2", 22.0, 40.0);
    // Back-to-back switch at 40 s: the pod slews from the peer to car-2 first, so car-2's
    // first frame comes after the switch, not at it.
    let first_car2 = within("car-2", 40.0, 60.0);
    assert!(first_car2 >= 40.1, "no re-acquisition slew: {first_car2}");

    // Each track is of the target it names: its frame truth says the same target, and the
    // noise-free pixel is where that target projects (the engine agrees to 1e-4° below).
    for f in out.frames.iter().filter(|f| f.vehicle == "uav-1") {
        let s = (f.exposure_ns - start) as f64 / 1e9;
        let expected = if s <= 20.0 {
            "car-1"
        } else if s <= 40.0 {
            "uav-2"
        } else {
            "car-2"
        };
        assert_eq!(f.target, expected, "frame at {s} s");
    }
    let report = calibrate_messages(
        &out.messages,
        &VehicleId::new("uav-1").expect("id"),
        &CalibrationConfig::default(),
        &Prior::default(),
    )
    .expect("calibrates");
    assert_eq!(report.targets.len(), 3, "{:?}", report.targets);
    assert!(report.optimal.observable);
    let e = report.optimal.euler;
    let estimate = [e.yaw_rad, e.pitch_rad, e.roll_rad].map(f64::to_degrees);
    for (axis, truth) in [1.0, -0.5, 0.3].iter().enumerate() {
        // Noise-free sensors: only the model can be wrong (engine_agreement's 1e-4° bar,
        // loosened 10× for the peer's 5 Hz geo interpolated along a straight line).
        assert!(
            (estimate[axis] - truth).abs() < 1e-3,
            "axis {axis}: {} vs {truth}",
            estimate[axis]
        );
    }
}

fn field_of(text: &str) -> String {
    match Scenario::from_toml(text) {
        Err(SimError::Invalid { field, .. }) => field,
        Err(other) => format!("other: {other}"),
        Ok(_) => "accepted".into(),
    }
}

#[test]
fn bad_schedules_name_their_field() {
    assert_eq!(field_of(&switching_scenario(SCHEDULE)), "accepted");
    let t = "vehicle[1].pod.tracker";
    let cases = [
        (
            SCHEDULE.replace("\"uav-2\"", "\"nobody\""),
            format!("{t}.schedule[1].target"),
        ),
        (
            SCHEDULE.replace("\"car-2\"", "\"uav-1\""),
            format!("{t}.schedule[2].target"),
        ),
        (
            SCHEDULE.replace("\"car-2\"", "\"post-1\""),
            format!("{t}.schedule[2].target"),
        ),
        (
            SCHEDULE.replace("from_s = 22.0", "from_s = 19.0"),
            format!("{t}.schedule[1].from_s"),
        ),
        (
            SCHEDULE.replace("to_s = 20.0", "to_s = 0.5"),
            format!("{t}.schedule[0].to_s"),
        ),
        (
            SCHEDULE.replace("from_s = 1.0", "from_s = -1.0"),
            format!("{t}.schedule[0].from_s"),
        ),
        (
            SCHEDULE.replace("{ schedule", "{ target = \"car-1\", schedule"),
            format!("{t}.schedule"),
        ),
        (
            SCHEDULE.replace("{ schedule", "{ windows_s = [[0.0, 5.0]], schedule"),
            format!("{t}.windows_s"),
        ),
        (
            "{ pixel_noise_px = 1.0 }".to_string(),
            format!("{t}.target"),
        ),
        ("{ target = \"uav-1\" }".to_string(), format!("{t}.target")),
    ];
    for (tracker, field) in cases {
        assert_ne!(tracker, SCHEDULE, "case for {field} did not apply");
        assert_eq!(field_of(&switching_scenario(&tracker)), field, "{tracker}");
    }
    // The message says what is wrong.
    let err = Scenario::from_toml(&switching_scenario(
        &SCHEDULE.replace("from_s = 22.0", "from_s = 19.0"),
    ))
    .expect_err("overlap accepted");
    assert!(err.to_string().contains("overlap"), "{err}");
    let err = Scenario::from_toml(&switching_scenario(
        &SCHEDULE.replace("\"car-2\"", "\"uav-1\""),
    ))
    .expect_err("self-tracking accepted");
    assert!(err.to_string().contains("itself"), "{err}");
}

/// What `boresight serve` does with the demo, without its transport: messages in stamp
/// order into the online calibrator, one solve per second of flight (serve solves at
/// 2 Hz and the e2e test replays at twice real time). Frames between solves are gated
/// against an estimate up to a second old; early in uav-6's flight that estimate is
/// observable yet uncertain by ~0.9° about one axis, and its first turn must not cost it
/// frames the offline pipeline keeps (it lost 3% before the gate counted the estimate's
/// own σ, and the e2e test failed on it under load).
#[test]
fn the_online_gate_keeps_the_frames_the_offline_one_keeps() {
    use boresight_engine::online::{OnlineCalibrator, OnlineConfig};

    let scenario = Scenario::from_toml(DEMO_SCENARIO).expect("the demo scenario is valid");
    let out = simulate(&scenario, SEED).expect("simulates");
    for v in scenario.vehicles.iter().filter(|v| v.pod.is_some()) {
        let uav = VehicleId::new(v.id.clone()).unwrap();
        let offline = calibrate_messages(
            &out.messages,
            &uav,
            &CalibrationConfig::default(),
            &Prior::default(),
        )
        .unwrap();
        let mut online =
            OnlineCalibrator::new(uav.clone(), OnlineConfig::default(), Prior::default());
        let mut next_solve_ns = 0;
        for m in &out.messages {
            online.push(m);
            if m.stamp_ns() >= next_solve_ns {
                online.process();
                online.solve();
                next_solve_ns = m.stamp_ns() + 1_000_000_000;
            }
        }
        online.flush();
        let live = online.solve().expect("a calibration");
        // The two gate differently (all at once vs warm-up then one by one), so a few
        // borderline frames may go either way: 0.5% of ~4200 is 21 frames, a sixth of
        // what the blind gate threw away.
        let used = offline.used() as f64;
        assert!(
            (live.observations_used as f64 - used).abs() <= 0.005 * used,
            "{uav}: live {} offline {used}; live rejected {:?}",
            live.observations_used,
            online.rejected()
        );
    }
}
