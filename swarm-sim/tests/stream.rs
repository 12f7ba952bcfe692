//! `FlightStream` yields exactly `simulate()`'s messages, in exactly its order, however
//! the flight is cut into batches; its buffers stay bounded as the flight goes on.

use boresight_schemas::{Message, jsonl};
use swarm_sim::generate::{GenerateOptions, generate};
use swarm_sim::scenario::{Scenario, demo_scenario};
use swarm_sim::simulate;
use swarm_sim::stream::FlightStream;

/// Log lines: the exact bytes a log would hold (every f64 bit shows in its shortest form).
fn lines(messages: &[Message]) -> Vec<String> {
    messages
        .iter()
        .map(|m| jsonl::to_line(m).expect("serialises"))
        .collect()
}

/// Streams `scenario` in steps of `step_ns(k)`, checking order and bounds on the way.
fn streamed(scenario: &Scenario, seed: u64, step_ns: impl Fn(u64) -> u64) -> Vec<Message> {
    let mut stream = FlightStream::new(scenario, seed).expect("builds");
    let mut all = Vec::new();
    let mut batch = Vec::new();
    let mut until = stream.start_ns();
    let mut most_queued = 0;
    for k in 0.. {
        if stream.is_done() {
            break;
        }
        until += step_ns(k);
        batch.clear();
        stream.advance_to(until, &mut batch);
        assert!(
            batch.iter().all(|m| m.stamp_ns() < until),
            "a message at or after `until`"
        );
        if let (Some(prev), Some(first)) = (all.last(), batch.first()) {
            assert!(
                Message::stamp_ns(prev) <= first.stamp_ns(),
                "batches out of order"
            );
        }
        most_queued = most_queued.max(stream.queued_messages());
        all.append(&mut batch);
        assert!(
            until <= stream.end_ns() + step_ns(k),
            "not done after end_ns"
        );
    }
    assert!(all.iter().all(|m| m.stamp_ns() < stream.end_ns()));
    // Queues hold at most a tick's worth of tracks and encoder samples per pod (plus
    // camera and mount before the start): a few per vehicle, whatever the duration.
    let vehicles = scenario.vehicles.len();
    assert!(
        most_queued <= 4 * vehicles,
        "{most_queued} messages queued for {vehicles} vehicles"
    );
    all
}

/// Nanoseconds to advance at step `k`.
type Step = fn(u64) -> u64;

fn assert_same(scenario: &Scenario, seed: u64) {
    let reference = simulate(scenario, seed).expect("simulates");
    let expected = lines(&reference.messages);
    // Steps: one servo tick, and an irregular mix of 0 (an empty advance must be
    // harmless), 1 ns, odd sub-tick steps and long ones.
    let steps: [(&str, Step); 2] = [
        ("1 ms", |_| 1_000_000),
        ("irregular", |k| {
            [0, 1, 333_333, 20_000_000, 5, 150_000_000, 7_919_000][(k % 7) as usize]
        }),
    ];
    for (name, step) in steps {
        let got = lines(&streamed(scenario, seed, step));
        assert_eq!(got.len(), expected.len(), "{name}: message count");
        if let Some(i) = (0..got.len()).find(|&i| got[i] != expected[i]) {
            panic!(
                "{name}: message {i} differs\n stream:   {}\n simulate: {}",
                got[i], expected[i]
            );
        }
    }
    let stream = FlightStream::new(scenario, seed).expect("builds");
    assert_eq!(stream.truth(), &reference.truth);
}

#[test]
fn demo_stream_equals_simulate() {
    assert_same(&demo_scenario().expect("demo"), 1);
}

#[test]
fn generated_stream_equals_simulate() {
    let scenario = generate(&GenerateOptions {
        uavs: 9,
        ground: 2,
        duration_s: 30.0,
        seed: 4,
    })
    .expect("generates");
    assert_same(&scenario, 4);
}

#[test]
fn stream_statistics_match_and_going_back_yields_nothing() {
    let scenario = demo_scenario().expect("demo");
    let reference = simulate(&scenario, 2).expect("simulates");
    let mut stream = FlightStream::new(&scenario, 2).expect("builds");
    let mut out = Vec::new();
    let half = stream.start_ns() + 30_000_000_000;
    stream.advance_to(half, &mut out);
    let n = out.len();
    assert!(n > 0 && !stream.is_done());
    stream.advance_to(half - 1_000_000_000, &mut out);
    stream.advance_to(half, &mut out);
    assert_eq!(
        out.len(),
        n,
        "a repeated or earlier `until` yielded messages"
    );
    stream.advance_to(stream.end_ns(), &mut out);
    assert!(stream.is_done());
    assert_eq!(out.len(), reference.messages.len());
    assert_eq!(stream.tracker_stats(), reference.stats);
    assert_eq!(stream.queued_messages(), 0);
    // Before the start: nothing, not even camera and mount.
    let mut early = FlightStream::new(&scenario, 2).expect("builds");
    let mut none = Vec::new();
    early.advance_to(early.start_ns(), &mut none);
    assert!(none.is_empty());
}
