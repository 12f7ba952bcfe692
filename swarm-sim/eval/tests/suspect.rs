//! A cooperative target whose broadcast positions disagree with what the
//! pod sees is named in `suspect_targets`, left out, and the calibration is the honest
//! target's; honest targets are never named.
//!
//! The flight (`scenarios/spoofed-target.toml`): two surveyed markers tracked alternately
//! 15 s each from 1.2–2.2 km; car-2's broadcast displaced 32 m (0.8–1.5° seen from there),
//! from the start (a wrong datum) or from 60 s (a receiver jump). Tolerances: the truth is
//! the simulator's; a calibration is judged within 3σ of it (its own σ, which the coverage
//! test shows honest), and the spoofed target alone pulls the estimate by far more (checked,
//! so the test can fail).

use boresight_engine::calibrate::{CalibrationConfig, CalibrationReport, calibrate_messages};
use boresight_engine::online::{OnlineCalibrator, OnlineConfig};
use boresight_engine::wahba::Prior;
use boresight_eval::coverage::{flight_scenario, truth_yaw_pitch};
use boresight_schemas::fate::FrameReject;
use boresight_schemas::{Calibration, Message, VehicleId};
use swarm_sim::scenario::{Scenario, SpoofSpec, demo_scenario};
use swarm_sim::{SimOutput, simulate};

const SCENARIO: &str = include_str!("../../scenarios/spoofed-target.toml");

fn id(s: &str) -> VehicleId {
    VehicleId::new(s).expect("id")
}

/// The shipped flight with car-2's spoof replaced by `spoof`.
fn fly(spoof: Option<SpoofSpec>, seed: u64) -> SimOutput {
    let mut scenario = Scenario::from_toml(SCENARIO).expect("scenario");
    for v in &mut scenario.vehicles {
        if v.id == "car-2" {
            v.gnss.as_mut().expect("gnss").spoof = spoof.clone();
        }
    }
    simulate(&scenario, seed).expect("simulates")
}

fn spoof(from_s: f64) -> Option<SpoofSpec> {
    Some(SpoofSpec {
        offset_m: [25.0, -20.0, 0.0],
        from_s,
    })
}

fn offline(out: &SimOutput, vehicle: &str) -> CalibrationReport {
    calibrate_messages(
        &out.messages,
        &id(vehicle),
        &CalibrationConfig::default(),
        &Prior::default(),
    )
    .expect("calibrates")
}

fn online(messages: &[Message], vehicle: &str) -> Calibration {
    let mut c = OnlineCalibrator::new(id(vehicle), OnlineConfig::default(), Prior::default());
    for m in messages {
        c.push(m);
        c.process();
    }
    c.flush();
    // Each suspect is reported once for a service to log, and the list is in the status.
    let new = c.take_new_suspects();
    assert_eq!(new, c.suspect_targets().cloned().collect::<Vec<_>>());
    assert!(c.take_new_suspects().is_empty());
    c.solve().expect("solves")
}

/// |error|/σ on yaw and pitch.
fn z(yaw_pitch_rad: [f64; 2], sigma_rad: [f64; 2], truth: [f64; 2]) -> [f64; 2] {
    [0, 1].map(|k| (yaw_pitch_rad[k] - truth[k]).abs() / sigma_rad[k])
}

fn check_offline(out: &SimOutput, expect_suspect: bool, what: &str) {
    let truth = truth_yaw_pitch(out, "uav-1").expect("truth");
    let r = offline(out, "uav-1");
    let s = &r.optimal;
    let zs = z(
        [s.euler.yaw_rad, s.euler.pitch_rad],
        [s.sigma_rad[0], s.sigma_rad[1]],
        truth,
    );
    eprintln!(
        "{what} offline: suspects {:?} rejected {:?} error [{:.4}, {:.4}]° σ [{:.4}, {:.4}]° z {zs:?}",
        r.suspect_targets,
        r.rejected,
        (s.euler.yaw_rad - truth[0]).to_degrees(),
        (s.euler.pitch_rad - truth[1]).to_degrees(),
        s.sigma_rad[0].to_degrees(),
        s.sigma_rad[1].to_degrees()
    );
    let names: Vec<&str> = r
        .suspect_targets
        .iter()
        .map(|t| t.target.as_str())
        .collect();
    if expect_suspect {
        assert_eq!(names, ["car-2"], "{what}");
        assert!(!r.targets.contains_key(&id("car-2")), "{what}: car-2 used");
        assert_eq!(
            r.rejected.get(&FrameReject::SuspectTarget).copied(),
            Some(r.suspect_targets[0].observations as u64),
            "{what}: every car-2 frame excluded"
        );
    } else {
        assert!(names.is_empty(), "{what}: honest targets named {names:?}");
        assert!(r.targets.contains_key(&id("car-2")));
    }
    assert!(
        zs[0] <= 3.0 && zs[1] <= 3.0,
        "{what}: beyond 3σ of the truth"
    );
}

#[test]
fn a_target_with_a_displaced_broadcast_is_named_and_left_out_offline() {
    check_offline(&fly(None, 1), false, "honest");
    check_offline(&fly(spoof(0.0), 1), true, "offset from the start");
    let jump = fly(spoof(60.0), 1);
    check_offline(&jump, true, "jump at 60 s");
    let r = offline(&jump, "uav-1");
    // The step is found where it happened: the fix re-announced at 60.3 s is the first
    // displaced one, and the frames after the one at 59.3 s interpolate towards it.
    let from_s = (r.suspect_targets[0].inconsistent_from_ns
        - swarm_sim::scenario::DEFAULT_START_UNIX_NS) as f64
        * 1e-9;
    assert!((59.3..60.5).contains(&from_s), "step found at {from_s} s");
}

#[test]
fn the_spoofed_target_alone_would_pull_the_calibration_far_off() {
    // What the suspect test protects against: car-2's frames alone (car-1's dropped
    // from the log) give a calibration well beyond its σ.
    let out = fly(spoof(0.0), 1);
    let truth = truth_yaw_pitch(&out, "uav-1").expect("truth");
    let only_car2: Vec<Message> = out
        .messages
        .iter()
        .filter(|m| !matches!(m, Message::Track(t) if t.target.as_str() == "car-1"))
        .cloned()
        .collect();
    let r = calibrate_messages(
        &only_car2,
        &id("uav-1"),
        &CalibrationConfig::default(),
        &Prior::default(),
    )
    .expect("calibrates");
    let worst = (r.optimal.euler.yaw_rad - truth[0])
        .abs()
        .max((r.optimal.euler.pitch_rad - truth[1]).abs());
    eprintln!("car-2 alone: {:.3}° off", worst.to_degrees());
    assert!(worst.to_degrees() > 0.3);
}

#[test]
fn a_target_with_a_displaced_broadcast_is_named_and_left_out_online() {
    for (spoof, what) in [
        (None, "honest"),
        (spoof(0.0), "offset"),
        (spoof(60.0), "jump"),
    ] {
        let expect = spoof.is_some();
        let out = fly(spoof, 2);
        let truth = truth_yaw_pitch(&out, "uav-1").expect("truth");
        let c = online(&out.messages, "uav-1");
        let zs = z(
            [c.yaw_rad, c.pitch_rad],
            [c.sigma_rad[0], c.sigma_rad[1]],
            truth,
        );
        eprintln!(
            "{what} online: suspects {:?} error [{:.4}, {:.4}]° σ [{:.4}, {:.4}]° z {zs:?} converged {}",
            c.suspect_targets,
            (c.yaw_rad - truth[0]).to_degrees(),
            (c.pitch_rad - truth[1]).to_degrees(),
            c.sigma_rad[0].to_degrees(),
            c.sigma_rad[1].to_degrees(),
            c.converged
        );
        if expect {
            assert_eq!(c.suspect_targets, [id("car-2")], "{what}");
        } else {
            assert!(c.suspect_targets.is_empty(), "{what}");
        }
        assert!(
            zs[0] <= 3.0 && zs[1] <= 3.0,
            "{what}: beyond 3σ of the truth"
        );
    }
}

/// Honest flights: no target is suspect, and the model fits, so there is
/// no diagnosis either.
#[test]
fn honest_flights_have_no_suspect_and_no_diagnosis() {
    // The demo (six UAVs, target switches, peers as targets), seeds 1-2, offline and
    // online.
    let demo = demo_scenario().expect("demo");
    for seed in 1..=2 {
        let out = simulate(&demo, seed).expect("simulates");
        for uav in out.truth.vehicles.keys() {
            let r = offline(&out, uav);
            assert_eq!(r.diagnosis, None, "demo seed {seed} {uav}");
            assert!(
                r.suspect_targets.is_empty(),
                "demo seed {seed} {uav}: {:?}",
                r.suspect_targets
            );
            let c = online(&out.messages, uav);
            assert!(
                c.suspect_targets.is_empty(),
                "demo seed {seed} {uav} online: {:?}",
                c.suspect_targets
            );
        }
    }
    // Two flights of each coverage geometry (campaign seed 1), offline on the whole flight.
    for index in 0..14 {
        let (kind, scenario) = flight_scenario(1, index).expect("scenario");
        let out = simulate(&scenario, 1 + index).expect("simulates");
        if let Ok(r) = calibrate_messages(
            &out.messages,
            &id("uav-1"),
            &CalibrationConfig::default(),
            &Prior::default(),
        ) {
            assert_eq!(r.diagnosis, None, "flight {index} ({kind:?})");
            assert!(
                r.suspect_targets.is_empty(),
                "flight {index} ({kind:?}): {:?}",
                r.suspect_targets
            );
        }
    }
}
