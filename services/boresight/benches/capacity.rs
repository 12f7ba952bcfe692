//! How many vehicles one core calibrates in real time: one online calibrator fed a
//! simulated minute of one vehicle's streams (60 Hz tracks, 100 Hz gimbal, 50 Hz
//! attitude, 5 Hz own GNSS, 1 Hz target GNSS), solving at 2 Hz as `serve` does.
//! Vehicles per core = 60 s / (time per vehicle-minute). Transport costs per message
//! come from `services/transport/benches/hop.rs`; docs/PERFORMANCE.md adds them up.
#![allow(missing_docs)]

use std::hint::black_box;
use std::time::Duration;

use boresight_engine::online::{OnlineCalibrator, OnlineConfig};
use boresight_engine::wahba::Prior;
use boresight_schemas::{Message, VehicleId};
use criterion::{Criterion, criterion_group, criterion_main};

const SCENARIO: &str = r#"
name = "capacity"
duration_s = 60.0
[origin]
lat_deg = 31.46
lon_deg = 104.68
alt_m = 520.0
[[vehicle]]
id = "ugv-1"
kind = "ground"
trajectory = { type = "level_pass", start_m = [0.0, 0.0, 0.0], course_deg = 90.0, speed_mps = 5.0 }
gnss = { rate_hz = 1.0, sigma_m = 0.5, tau_s = 30.0, white_sigma_m = 0.1 }
[[vehicle]]
id = "uav-1"
kind = "fixed_wing"
angle_of_attack_deg = 2.0
trajectory = { type = "figure_eight", centre_m = [0.0, 0.0, 300.0], radius_m = 500.0, speed_mps = 25.0, course_deg = 0.0 }
attitude = { rate_hz = 50.0, noise_deg = 0.02 }
gnss = { rate_hz = 5.0, sigma_m = 1.0, tau_s = 60.0, white_sigma_m = 0.2 }
[vehicle.pod]
mount_deg = [1.0, -2.0, 0.5]
lever_arm_m = [0.8, 0.0, 0.2]
camera = { focal_length_m = 0.025, frame_rate_hz = 60.0 }
gimbal = { rate_hz = 100.0, noise_deg = 0.01, yaw_limits_deg = [-180.0, 180.0] }
tracker = { target = "ugv-1", pixel_noise_px = 1.0, latency_s = 0.04 }
"#;

fn messages() -> Vec<Message> {
    let scenario = swarm_sim::Scenario::from_toml(SCENARIO).expect("scenario");
    swarm_sim::simulate(&scenario, 1)
        .expect("simulation")
        .messages
}

/// One vehicle-minute through the online calibrator; returns the solve count.
fn one_vehicle_minute(messages: &[Message]) -> usize {
    let mut calibrator = OnlineCalibrator::new(
        VehicleId::new("uav-1").expect("id"),
        OnlineConfig::default(),
        Prior::default(),
    );
    let first = messages
        .iter()
        .map(Message::stamp_ns)
        .find(|s| *s > 0)
        .unwrap_or(0);
    let mut next_solve = first;
    let mut solves = 0;
    for m in messages {
        calibrator.push(m);
        if let Message::Track(_) = m {
            calibrator.process();
        }
        if m.stamp_ns() >= next_solve {
            next_solve += 500_000_000;
            if calibrator.solve().is_some() {
                solves += 1;
            }
        }
    }
    solves
}

fn bench(c: &mut Criterion) {
    let messages = messages();
    let tracks = messages
        .iter()
        .filter(|m| matches!(m, Message::Track(_)))
        .count();
    eprintln!(
        "one vehicle-minute: {} messages, {tracks} frames",
        messages.len()
    );
    c.bench_function(
        "online calibrator: one vehicle-minute (60 Hz frames, 2 Hz solves)",
        |b| b.iter(|| black_box(one_vehicle_minute(black_box(&messages)))),
    );
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20).measurement_time(Duration::from_secs(8));
    targets = bench
}
criterion_main!(benches);
