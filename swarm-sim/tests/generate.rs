//! Generated swarms (`swarm_sim::generate`): every UAV of a small generated swarm
//! calibrates to its simulation truth with the engine, the airspace is sane, the same
//! options give the same bytes, and bad options are errors that name the option.

use std::collections::{BTreeMap, BTreeSet};

use boresight_engine::calibrate::{CalibrationConfig, calibrate_messages};
use boresight_engine::wahba::Prior;
use boresight_schemas::VehicleId;
use nalgebra::{Rotation3, Vector3};
use swarm_sim::generate::{GenerateError, GenerateOptions, generate, generate_toml};
use swarm_sim::rotation::from_euler_321;
use swarm_sim::scenario::Scenario;
use swarm_sim::sim::build_models;
use swarm_sim::simulate;

/// The brief's convergence bar: 1σ of yaw and pitch.
const SIGMA_LIMIT_DEG: f64 = 0.05;
/// The brief's accuracy bar: rotation angle between estimate and truth. A generated pod
/// error is 0.05–4.3° (yaw, pitch within ±3°, roll within ±1°), so a model or sign error
/// would exceed this by far.
const ERROR_LIMIT_DEG: f64 = 0.2;

fn small_swarm() -> GenerateOptions {
    // Two cells: one with two ground units and one with one, six UAVs each.
    GenerateOptions {
        uavs: 12,
        ground: 3,
        duration_s: 75.0,
        seed: 1,
    }
}

fn rotation_deg(euler_rad: [f64; 3]) -> Rotation3<f64> {
    Rotation3::from_matrix_unchecked(from_euler_321(euler_rad[0], euler_rad[1], euler_rad[2]))
}

#[test]
fn every_uav_of_a_generated_swarm_calibrates_to_its_truth() {
    let options = small_swarm();
    let scenario = generate(&options).expect("generates");
    let out = simulate(&scenario, options.seed).expect("simulates");
    let uavs: Vec<&str> = scenario
        .vehicles
        .iter()
        .filter(|v| v.pod.is_some())
        .map(|v| v.id.as_str())
        .collect();
    assert_eq!(uavs.len(), 12);
    let kinds: BTreeSet<String> = scenario
        .vehicles
        .iter()
        .filter(|v| v.pod.is_some())
        .map(|v| format!("{:?}", v.kind))
        .collect();
    assert_eq!(kinds.len(), 2, "mixed fixed-wing and rotary: {kinds:?}");

    let mut worst = (0.0f64, "");
    for v in scenario.vehicles.iter().filter(|v| v.pod.is_some()) {
        let id = v.id.as_str();
        let pod = v.pod.as_ref().expect("pod");
        let report = calibrate_messages(
            &out.messages,
            &VehicleId::new(id).expect("id"),
            &CalibrationConfig::default(),
            &Prior::default(),
        )
        .unwrap_or_else(|e| panic!("{id}: {e}"));
        let o = &report.optimal;
        let sigma = o.sigma_rad.map(f64::to_degrees);
        let truth = out.truth.vehicles[id].mount_deg;
        let estimate = [o.euler.yaw_rad, o.euler.pitch_rad, o.euler.roll_rad];
        let error = rotation_deg(estimate)
            .angle_to(&rotation_deg(truth.map(f64::to_radians)))
            .to_degrees();
        eprintln!(
            "{id} {:?}: truth {truth:?} estimate {:?} error {error:.4}° σ {sigma:.4?} targets {:?}",
            v.kind,
            estimate.map(|a| (a.to_degrees() * 1e4).round() / 1e4),
            report.targets
        );
        assert!(o.observable, "{id}: not observable");
        assert!(
            sigma[0] <= SIGMA_LIMIT_DEG && sigma[1] <= SIGMA_LIMIT_DEG,
            "{id}: σ yaw, pitch {:.4}°, {:.4}° > {SIGMA_LIMIT_DEG}°",
            sigma[0],
            sigma[1]
        );
        assert!(error <= ERROR_LIMIT_DEG, "{id}: {error:.4}° from its truth");
        if error > worst.0 {
            worst = (error, id);
        }
        // It switched: every scheduled target contributed, and there are at least two.
        let scheduled: BTreeSet<String> = pod.tracker.targets().into_iter().collect();
        let used: BTreeSet<String> = report.targets.keys().map(|t| t.to_string()).collect();
        assert!(scheduled.len() >= 2, "{id}: one target only");
        assert_eq!(used, scheduled, "{id}: calibrated on other targets");
    }
    eprintln!("worst: {:.4}° ({})", worst.0, worst.1);
}

/// The geometry the generator's module doc promises: nobody shares airspace, and every
/// tracked target stays far enough for metre-level GNSS error to be small in angle.
#[test]
fn generated_airspace_keeps_vehicles_apart() {
    let options = GenerateOptions {
        uavs: 40,
        ground: 14,
        duration_s: 120.0,
        seed: 5,
    };
    let scenario = generate(&options).expect("generates");
    let models = build_models(&scenario);
    let ecef = |id: &str, t: f64| models[id].geodetic(t).to_ecef();
    let uavs: Vec<&str> = scenario
        .vehicles
        .iter()
        .filter(|v| v.pod.is_some())
        .map(|v| v.id.as_str())
        .collect();
    let mut closest_pair = f64::INFINITY;
    let mut closest_target = f64::INFINITY;
    let mut farthest_target = 0.0f64;
    for step in 0..=120 {
        let t = f64::from(step);
        let at: BTreeMap<&str, Vector3<f64>> = scenario
            .vehicles
            .iter()
            .map(|v| (v.id.as_str(), ecef(&v.id, t)))
            .collect();
        for (k, a) in uavs.iter().enumerate() {
            for b in &uavs[k + 1..] {
                closest_pair = closest_pair.min((at[a] - at[b]).norm());
            }
        }
        for v in scenario.vehicles.iter().filter(|v| v.pod.is_some()) {
            let pod = v.pod.as_ref().expect("pod");
            for e in &pod.tracker.schedule {
                if t >= e.from_s && t <= e.to_s {
                    let range_m = (at[v.id.as_str()] - at[e.target.as_str()]).norm();
                    closest_target = closest_target.min(range_m);
                    farthest_target = farthest_target.max(range_m);
                }
            }
        }
    }
    eprintln!(
        "closest UAV pair {closest_pair:.0} m, tracked targets {closest_target:.0}-{farthest_target:.0} m"
    );
    assert!(closest_pair >= 400.0, "two UAVs {closest_pair:.0} m apart");
    assert!(
        closest_target >= 500.0,
        "a target tracked from {closest_target:.0} m"
    );
    // A UAV only tracks vehicles of its own cell: at most two outer-ring radii away
    // (2 × 2.1 km), never one of the next cell (≥ 6 km − 2.1 km − 0.35 km).
    assert!(
        farthest_target <= 4300.0,
        "a target tracked from {farthest_target:.0} m: not in the tracker's cell"
    );
}

#[test]
fn same_options_give_the_same_bytes_and_read_back() {
    let options = small_swarm();
    let a = generate_toml(&options).expect("generates");
    let b = generate_toml(&options).expect("generates");
    assert_eq!(a, b, "two runs with the same options differ");
    let other = generate_toml(&GenerateOptions {
        seed: 2,
        ..small_swarm()
    })
    .expect("generates");
    assert_ne!(a, other, "another seed gave the same swarm");
    // The text is the scenario: it reads back to the same values.
    let back = Scenario::from_toml(&a).expect("reads back");
    let direct = generate(&options).expect("generates");
    assert_eq!(format!("{back:?}"), format!("{direct:?}"));
    // A fleet-sized swarm generates and validates too.
    let big = generate(&GenerateOptions {
        uavs: 1000,
        ground: 334,
        duration_s: 120.0,
        seed: 1,
    })
    .expect("1000 UAVs generate");
    assert_eq!(big.vehicles.len(), 1334);
}

#[test]
fn bad_options_name_the_option() {
    let cases: [(GenerateOptions, &str); 6] = [
        (
            GenerateOptions {
                uavs: 0,
                ..small_swarm()
            },
            "uavs",
        ),
        (
            GenerateOptions {
                duration_s: 0.0,
                ..small_swarm()
            },
            "duration-s",
        ),
        (
            GenerateOptions {
                duration_s: -5.0,
                ..small_swarm()
            },
            "duration-s",
        ),
        (
            GenerateOptions {
                duration_s: f64::NAN,
                ..small_swarm()
            },
            "duration-s",
        ),
        (
            GenerateOptions {
                ground: 9,
                ..small_swarm()
            },
            "ground",
        ),
        (
            GenerateOptions {
                uavs: 1,
                ground: 0,
                ..small_swarm()
            },
            "ground",
        ),
    ];
    for (options, expected) in cases {
        match generate(&options) {
            Err(GenerateError::Invalid { option, reason }) => {
                assert_eq!(option, expected, "{options:?}: {reason}");
            }
            other => panic!("{options:?}: expected an error on --{expected}, got {other:?}"),
        }
    }
    // The smallest valid swarm works.
    let one = generate(&GenerateOptions {
        uavs: 1,
        ground: 1,
        duration_s: 0.5,
        seed: 3,
    })
    .expect("one UAV, one ground unit");
    assert_eq!(one.vehicles.len(), 2);
}

/// A fleet-sized check, too slow for a debug build: `cargo test --release -p swarm-sim
/// --test generate -- --ignored` (SWARM_UAVS, SWARM_SEEDS, SWARM_DURATION_S override
/// 100 UAVs, seeds 1-3, 120 s: the bar is convergence within a 120 s flight).
#[test]
#[ignore = "minutes in a debug build; run with --release -- --ignored"]
fn fleets_over_several_seeds_converge() {
    let env = |name: &str, default: f64| {
        std::env::var(name)
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(default)
    };
    let uavs = env("SWARM_UAVS", 100.0) as usize;
    let seeds = env("SWARM_SEEDS", 3.0) as u64;
    let duration_s = env("SWARM_DURATION_S", 120.0);
    let mut failures = Vec::new();
    let mut worst = (0.0f64, String::new());
    for seed in 1..=seeds {
        let options = GenerateOptions {
            uavs,
            ground: uavs.div_ceil(3),
            duration_s,
            seed,
        };
        let scenario = generate(&options).expect("generates");
        let out = simulate(&scenario, seed).expect("simulates");
        // Each UAV needs its own streams and its targets' geo: group once.
        let mut by_vehicle: BTreeMap<&str, Vec<&boresight_schemas::Message>> = BTreeMap::new();
        for m in &out.messages {
            by_vehicle.entry(m.vehicle().as_str()).or_default().push(m);
        }
        for v in scenario.vehicles.iter().filter(|v| v.pod.is_some()) {
            let pod = v.pod.as_ref().expect("pod");
            let mut mine: Vec<&boresight_schemas::Message> = by_vehicle[v.id.as_str()].clone();
            for t in pod.tracker.targets() {
                mine.extend(by_vehicle[t.as_str()].iter().copied());
            }
            let report = calibrate_messages(
                mine,
                &VehicleId::new(v.id.as_str()).expect("id"),
                &CalibrationConfig::default(),
                &Prior::default(),
            );
            let Ok(report) = report else {
                failures.push(format!("seed {seed} {}: {:?}", v.id, report.err()));
                continue;
            };
            let o = &report.optimal;
            let sigma = o.sigma_rad.map(f64::to_degrees);
            let truth = out.truth.vehicles[v.id.as_str()].mount_deg;
            let estimate = [o.euler.yaw_rad, o.euler.pitch_rad, o.euler.roll_rad];
            let error = rotation_deg(estimate)
                .angle_to(&rotation_deg(truth.map(f64::to_radians)))
                .to_degrees();
            if error > worst.0 {
                worst = (error, format!("seed {seed} {}", v.id));
            }
            if !o.observable
                || sigma[0] > SIGMA_LIMIT_DEG
                || sigma[1] > SIGMA_LIMIT_DEG
                || error > ERROR_LIMIT_DEG
            {
                failures.push(format!(
                    "seed {seed} {}: observable {} σ {sigma:.4?} error {error:.4}°",
                    v.id, o.observable
                ));
            }
        }
    }
    eprintln!(
        "{uavs} UAVs × {seeds} seeds, {duration_s} s: worst {:.4}° ({})",
        worst.0, worst.1
    );
    assert!(failures.is_empty(), "{failures:#?}");
}
