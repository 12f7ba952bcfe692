//! Cost of the streaming simulator per simulated UAV-second. Target (2-core machine):
//! ≲ 150 µs per UAV-second, i.e. ≲ 0.7 µs per message (≈ 215 messages per UAV-second).
//! Results and the command: docs/SIMULATOR.md, "Speed".
#![allow(missing_docs)]

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use swarm_sim::generate::{GenerateOptions, generate};
use swarm_sim::scenario::{Scenario, demo_scenario};
use swarm_sim::stream::FlightStream;

/// Simulated time per batch: a live flight's transport cadence.
const STEP_NS: u64 = 10_000_000;

/// Flies the whole scenario in 10 ms batches; returns the number of messages.
fn fly(scenario: &Scenario) -> u64 {
    let Ok(mut stream) = FlightStream::new(scenario, 1) else {
        return 0;
    };
    let mut batch = Vec::new();
    let mut until = stream.start_ns();
    let mut n = 0u64;
    while !stream.is_done() {
        until += STEP_NS;
        batch.clear();
        stream.advance_to(until, &mut batch);
        n += batch.len() as u64;
        black_box(&batch);
    }
    n
}

fn bench(c: &mut Criterion, name: &str, scenario: &Scenario) {
    let messages = fly(scenario);
    let pods = scenario.vehicles.iter().filter(|v| v.pod.is_some()).count();
    let uav_s = pods as f64 * scenario.duration_s;
    // Criterion reports time per flight and messages per second; per UAV-second is
    // time / uav_s (printed once here for the reader).
    eprintln!(
        "{name}: {pods} UAVs × {} s = {uav_s} UAV-s, {messages} messages ({:.0} per UAV-s)",
        scenario.duration_s,
        messages as f64 / uav_s
    );
    let mut group = c.benchmark_group("stream");
    group.sample_size(10);
    group.measurement_time(Duration::from_secs(20));
    group.throughput(Throughput::Elements(messages));
    group.bench_function(name, |b| b.iter(|| black_box(fly(scenario))));
    group.finish();
}

fn streams(c: &mut Criterion) {
    if let Ok(demo) = demo_scenario() {
        bench(c, "demo_6uav_75s", &demo);
    }
    let generated = generate(&GenerateOptions {
        uavs: 60,
        ground: 20,
        duration_s: 10.0,
        seed: 1,
    });
    if let Ok(g) = generated {
        bench(c, "generated_60uav_10s", &g);
    }
}

criterion_group!(benches, streams);
criterion_main!(benches);
