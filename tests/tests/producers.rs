//! A vehicle's own streams as its calibrator sees them, through real processes: a
//! calibrator stopped (SIGSTOP) while its producer goes on loses samples to
//! iceoryx2's safe overflow — `Status.lost_own_samples` counts them exactly as the
//! producers' counts say; a second producer of the same vehicle's streams (a second
//! `replay`) sets `Status.multiple_producers` and is warned about once, while a producer
//! that restarts does not. Real zenoh (127.0.0.1, multicast off) and iceoryx2 under a root
//! of this test's own.

use std::collections::BTreeMap;
use std::process::Command;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use boresight_e2e::{
    Child, bin, seed_session, serve, simulate, unique_root, wait_for, wait_for_tokens, workspace,
    write_config,
};
use boresight_schemas::wire::decode;
use boresight_schemas::{MessageKind, Status};
use boresight_transport::names::Names;
use zenoh::Wait;

fn replay(config: &std::path::Path, log: &std::path::Path, out: std::path::PathBuf) -> Child {
    let mut c = Command::new(bin("boresight"));
    c.arg("replay")
        .arg(log)
        .args([
            "--speed",
            "2",
            "--wait-s",
            "30",
            "--vehicle",
            "uav-1",
            "--config",
        ])
        .arg(config);
    Child::spawn(c, out)
}

fn signal(child: &Child, sig: &str) {
    let ok = Command::new("kill")
        .args([sig, &child.process.id().to_string()])
        .status()
        .expect("kill runs")
        .success();
    assert!(ok, "kill {sig} failed");
}

#[test]
fn lost_samples_and_a_second_producer_show_in_the_status() {
    let dir = tempfile::tempdir().unwrap();
    let log = simulate(
        &workspace().join("tests/scenarios/steady-orbit.toml"),
        3,
        &dir.path().join("sim"),
    );
    let root = unique_root("producers");
    let names = Names::new(root.clone());
    let (session, seed) = seed_session();
    let latest: Arc<Mutex<Option<Status>>> = Arc::default();
    let _status_sub = {
        let latest = latest.clone();
        session
            .declare_subscriber(format!("{root}/uav-1/status"))
            .callback(move |s| {
                if let (Ok(st), Ok(mut l)) =
                    (decode::<Status>(&s.payload().to_bytes()), latest.lock())
                {
                    *l = Some(st);
                }
            })
            .wait()
            .unwrap()
    };
    let status = || latest.lock().ok().and_then(|l| l.clone());
    let config = dir.path().join("boresight.toml");
    write_config(&config, &root, &dir.path().join("state"), &seed);
    let mut calibrator = serve(&config, &["uav-1"], &dir.path().join("serve.log"));
    wait_for_tokens(&session, &names, 1, Duration::from_secs(30));

    // 1. One producer; the calibrator stopped for 8 s of a 2x replay. Of the scenario's
    //    streams, gimbal (100 Hz, so 1 600 samples in 8 s at 2x) and attitude (50 Hz,
    //    800) overflow the 512-sample buffers; track (30 Hz) and geo (5 Hz) do not.
    let mut first = replay(&config, &log, dir.path().join("replay-1.log"));
    wait_for("own samples to arrive", Duration::from_secs(60), || {
        status().filter(|s| s.own_messages > 1_000)
    });
    let stop_s = 8.0;
    signal(&calibrator, "-STOP");
    std::thread::sleep(Duration::from_secs_f64(stop_s));
    signal(&calibrator, "-CONT");
    let after_stop = wait_for("the loss to be counted", Duration::from_secs(20), || {
        status().filter(|s| s.lost_own_samples > 0)
    });
    let buffer = 512.0;
    let expected: f64 = [100.0, 50.0]
        .iter()
        .map(|hz| (stop_s * 2.0 * hz - buffer).max(0.0))
        .sum();
    // Tolerance: the stop lasts 8 s of wall time ± scheduling (the signals, the replay's
    // pacing): 0.3 s of both streams' 300 samples/s.
    let lost = after_stop.lost_own_samples as f64;
    eprintln!("lost {lost} while stopped {stop_s} s (expected {expected})");
    assert!(
        (lost - expected).abs() <= 0.3 * 2.0 * 150.0,
        "lost {lost}, expected ≈ {expected} ({stop_s} s stopped at 2x, {buffer} samples kept per stream)"
    );
    assert!(
        after_stop.multiple_producers.is_empty(),
        "one producer: {:?}",
        after_stop.multiple_producers
    );

    // 2. A second producer of uav-1's streams beside the first.
    let mut second = replay(&config, &log, dir.path().join("replay-2.log"));
    let flagged = wait_for("multiple_producers", Duration::from_secs(60), || {
        status().filter(|s| !s.multiple_producers.is_empty())
    });
    eprintln!("flagged: {:?}", flagged.multiple_producers);
    for kind in [MessageKind::Attitude, MessageKind::Gimbal] {
        assert!(
            flagged.multiple_producers.contains(&kind),
            "{kind:?} has two producers: {:?}",
            flagged.multiple_producers
        );
    }
    // 3. Both crash (SIGKILL) and a third replay takes over alone, as a restarted
    //    producer would: one producer again; the flag clears within its 10 s hold and
    //    stays clear.
    second.kill_hard();
    first.kill_hard();
    let mut third = replay(&config, &log, dir.path().join("replay-3.log"));
    let started = Instant::now();
    let cleared = wait_for("the flag to clear", Duration::from_secs(40), || {
        status().filter(|s| s.multiple_producers.is_empty() && s.own_messages > 0)
    });
    let lost_before = cleared.lost_own_samples;
    std::thread::sleep(Duration::from_secs(8));
    let later = status().expect("status");
    assert!(
        later.multiple_producers.is_empty(),
        "a lone producer after a restart is flagged: {:?} ({:?} after it started)",
        later.multiple_producers,
        started.elapsed()
    );
    assert_eq!(
        later.lost_own_samples, lost_before,
        "a calibrator that keeps up loses nothing"
    );
    third.kill_hard();
    assert!(calibrator.terminate(Duration::from_secs(15)));
    let text = calibrator.log_text();
    let warnings: BTreeMap<&str, usize> = [
        "more than one producer publishes this own stream",
        "own-stream samples lost before the calibrator read them",
    ]
    .into_iter()
    .map(|w| (w, text.matches(w).count()))
    .collect();
    eprintln!("warnings: {warnings:?}");
    assert!(
        warnings.values().all(|n| (1..=3).contains(n)),
        "each warned about, rate-limited: {warnings:?}"
    );
    assert!(!text.contains("panicked"), "{text}");
}
