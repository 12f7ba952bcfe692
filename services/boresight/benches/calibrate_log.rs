//! Log lines per second of the offline reading and calibration (`calibrate --all`):
//! a generated 12-UAV swarm of 60 s, written as log format v1, then (1) read and parsed
//! only ([`boresight_schemas::jsonl::LogReader`] from the file), (2) read, parsed and
//! calibrated, every vehicle in one streaming pass, aligned frames in memory, (3) the same
//! with the frames spilled to a temporary file as `calibrate` does. The large-log numbers (a many-UAV log
//! of over 1 GB, lines/s and peak RSS) are in docs/PERFORMANCE.md with their commands.
#![allow(missing_docs)]

use std::fs::File;
use std::io::{BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::Duration;

use boresight_engine::calibrate::CalibrationConfig;
use boresight_engine::streaming::{Selection, StreamConfig, calibrate_log, calibrate_log_each};
use boresight_engine::wahba::Prior;
use boresight_schemas::jsonl::{LogReader, to_line};
use criterion::{Criterion, Throughput, criterion_group, criterion_main};

/// Writes the generated swarm's log; returns its path and line count.
fn write_log() -> (PathBuf, u64) {
    let options = swarm_sim::generate::GenerateOptions {
        uavs: 12,
        ground: 2,
        duration_s: 60.0,
        seed: 3,
    };
    let scenario = swarm_sim::generate::generate(&options).expect("generates");
    let messages = swarm_sim::simulate(&scenario, 1)
        .expect("simulates")
        .messages;
    let path = std::env::temp_dir().join(format!("boresight-bench-{}.jsonl", std::process::id()));
    let mut out = BufWriter::new(File::create(&path).expect("temp file"));
    for m in &messages {
        writeln!(out, "{}", to_line(m).expect("serialises")).expect("writes");
    }
    out.flush().expect("writes");
    (path, messages.len() as u64)
}

fn read(path: &Path, mut sink: impl FnMut(&boresight_schemas::Message)) -> usize {
    let file = File::open(path).expect("opens");
    let mut bad = 0;
    for item in LogReader::new(BufReader::with_capacity(1 << 18, file)) {
        match item {
            Ok((_, m)) => sink(&m),
            Err(_) => bad += 1,
        }
    }
    bad
}

fn bench(c: &mut Criterion) {
    let (path, lines) = write_log();
    let mut group = c.benchmark_group("log");
    group
        .throughput(Throughput::Elements(lines))
        .sample_size(10)
        .measurement_time(Duration::from_secs(20));
    group.bench_function("read_parse", |b| {
        b.iter(|| {
            let mut n = 0u64;
            assert_eq!(read(&path, |_| n += 1), 0);
            assert_eq!(n, lines);
        })
    });
    group.bench_function("read_parse_calibrate_all", |b| {
        b.iter(|| {
            let results = calibrate_log(
                Selection::All,
                &CalibrationConfig::default(),
                StreamConfig::default(),
                &Prior::default(),
                |sink| {
                    read(&path, sink);
                    Ok::<(), ()>(())
                },
            )
            .expect("reads");
            assert_eq!(results.len(), 12);
        })
    });
    group.bench_function("read_parse_calibrate_all_spilled", |b| {
        b.iter(|| {
            let spill = boresight::spill::FileSpill::new().expect("temp file");
            let mut results = 0;
            calibrate_log_each(
                Selection::All,
                &CalibrationConfig::default(),
                StreamConfig::default(),
                &Prior::default(),
                Some(Box::new(spill)),
                |sink| {
                    read(&path, sink);
                    Ok::<(), ()>(())
                },
                |_| results += 1,
            )
            .expect("reads");
            assert_eq!(results, 12);
        })
    });
    group.finish();
    let _ = std::fs::remove_file(&path);
}

criterion_group!(benches, bench);
criterion_main!(benches);
