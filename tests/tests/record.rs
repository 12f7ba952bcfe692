//! MCAP recording as a user runs it: swarm-sim writes a six-UAV flight, one `boresight
//! serve` hosts the six calibrators, `boresight record` records the exercise (zenoh, and
//! the UAVs' own iceoryx2 streams), `boresight replay` flies the log live; all real
//! processes over 127.0.0.1 (multicast off) under a root of this test's own. Then:
//!
//! (a) the independent Python `mcap` reader (`tests/scripts/check_mcap.py`, the venv of
//!     `.ci/run`) checks the file against what the simulator flew: schemas, channels,
//!     the summary's counts, every own-stream message value for value, every ground fix,
//!     the FrameTransform against the true installation error, the target fixes sent;
//! (b) `boresight calibrate` on the recording gives the calibration `calibrate` gives on
//!     the original log (≤ 0.02° per axis).
//!
//! Without a `.venv` holding `mcap`, (a) prints SKIPPED and (b) still runs, unless
//! `BORESIGHT_REQUIRE_PEER` is set (`.ci/run` sets it), when (a) fails instead.

use std::path::PathBuf;
use std::process::Command;
use std::time::{Duration, Instant};

use boresight_e2e::{
    Child, bin, calibrate_json, run, seed_session, serve, simulate, unique_root, wait_for,
    wait_for_tokens, workspace, write_config,
};
use boresight_schemas::wire::encode;
use boresight_schemas::{Geo, Message, VehicleId};
use boresight_transport::names::Names;
use serde_json::Value;
use zenoh::Wait;

const UAVS: [&str; 6] = ["uav-1", "uav-2", "uav-3", "uav-4", "uav-5", "uav-6"];

/// `.venv/bin/python` if it imports the `mcap` reader; `None` lets part (a) skip unless
/// `BORESIGHT_REQUIRE_PEER` is set.
fn python_with_mcap() -> Option<PathBuf> {
    let python = workspace().join(".venv/bin/python");
    let ok = python.exists()
        && Command::new(&python)
            .args(["-c", "import mcap.reader"])
            .status()
            .is_ok_and(|s| s.success());
    assert!(
        ok || std::env::var_os("BORESIGHT_REQUIRE_PEER").is_none(),
        "BORESIGHT_REQUIRE_PEER is set but {} has no .venv with the mcap package \
         (`.venv/bin/pip install mcap`)",
        workspace().display()
    );
    ok.then_some(python)
}

/// Target fixes the test publishes itself, as `boresight mavlink` would: `uav-1` locates
/// `obj-1` three times.
fn target_fixes() -> Vec<Message> {
    (0..3)
        .map(|k| {
            Message::Geo(Geo {
                vehicle: VehicleId::new("obj-1").unwrap(),
                stamp_ns: 1_780_000_000_000_000_000 + k * 1_000_000_000,
                lat_deg: 31.4611 + 1e-5 * k as f64,
                lon_deg: 104.6842,
                alt_m: 470.25,
                vel_ned_mps: None,
                h_acc_m: Some(3.0),
                v_acc_m: Some(5.0),
            })
        })
        .collect()
}

#[test]
fn a_recorded_exercise_opens_in_an_independent_reader_and_calibrates_as_its_log() {
    let started = Instant::now();
    let python = python_with_mcap();
    let dir = tempfile::tempdir().unwrap();
    let log = simulate(
        &workspace().join("swarm-sim/scenarios/swarm-demo.toml"),
        1,
        &dir.path().join("sim"),
    );
    let truth = dir.path().join("sim/truth.json");

    let root = unique_root("record");
    let names = Names::new(root.clone());
    let (session, seed) = seed_session();
    let config = dir.path().join("boresight.toml");
    write_config(&config, &root, &dir.path().join("state"), &seed);

    let mut host = serve(&config, &UAVS, &dir.path().join("serve.log"));
    let recording = dir.path().join("exercise.mcap");
    let mut recorder = {
        let mut c = Command::new(bin("boresight"));
        c.arg("record")
            .arg("--out")
            .arg(&recording)
            .arg("--config")
            .arg(&config);
        for u in UAVS {
            c.args(["--vehicle", u]);
        }
        c.env("RUST_LOG", "info,zenoh=warn");
        Child::spawn(c, dir.path().join("record.log"))
    };
    wait_for("the recorder to subscribe", Duration::from_secs(30), || {
        let text = recorder.log_text();
        assert!(
            recorder.process.try_wait().ok().flatten().is_none(),
            "the recorder exited:\n{text}"
        );
        text.contains("recording").then_some(())
    });
    wait_for_tokens(&session, &names, UAVS.len(), Duration::from_secs(60));

    // Target fixes on uav-1's key, and one payload that is not one.
    let fix_key = names.target_fix(&VehicleId::new("uav-1").unwrap());
    for fix in target_fixes() {
        session.put(&fix_key, encode(&fix).unwrap()).wait().unwrap();
    }
    session.put(&fix_key, b"garbage".to_vec()).wait().unwrap();

    let mut replay = {
        let mut c = Command::new(bin("boresight"));
        c.arg("replay")
            .arg(&log)
            .args(["--speed", "2", "--wait-s", "30", "--config"])
            .arg(&config);
        for u in UAVS {
            c.args(["--vehicle", u]);
        }
        Child::spawn(c, dir.path().join("replay.log"))
    };
    let status = wait_for("the replay to finish", Duration::from_secs(180), || {
        replay.process.try_wait().ok().flatten()
    });
    assert!(status.success(), "replay failed:\n{}", replay.log_text());
    // The calibrators align their last frames once the streams go quiet, then publish.
    std::thread::sleep(Duration::from_secs(5));
    assert!(
        recorder.terminate(Duration::from_secs(20)),
        "the recorder did not stop cleanly on SIGTERM:\n{}",
        recorder.log_text()
    );
    let record_log = recorder.log_text();
    assert!(record_log.contains("recording finished"), "{record_log}");
    assert!(
        host.terminate(Duration::from_secs(15)),
        "{}",
        host.log_text()
    );
    let size = std::fs::metadata(&recording).unwrap().len();
    eprintln!(
        "recorded {size} bytes ({} for the log) in {:.1} s",
        std::fs::metadata(&log).unwrap().len(),
        started.elapsed().as_secs_f64()
    );

    // (a) The independent reader, against the simulator's log and truth.
    match &python {
        Some(python) => {
            let mut c = Command::new(python);
            c.arg(workspace().join("tests/scripts/check_mcap.py"))
                .arg(&recording)
                .arg(&log)
                .arg(&truth)
                .args(["--own", &UAVS.join(","), "--target-fix", "uav-1:obj-1:3"]);
            let out = run(c, Duration::from_secs(120));
            let stdout = String::from_utf8_lossy(&out.stdout);
            assert!(
                out.status.success(),
                "the Python mcap reader refused the recording: {stdout}\n{}",
                String::from_utf8_lossy(&out.stderr)
            );
            let report: Value = serde_json::from_str(stdout.trim()).unwrap();
            eprintln!("python mcap reader: {report}");
            assert_eq!(report["ok"], true);
            assert_eq!(report["own"].as_object().unwrap().len(), UAVS.len());
            assert_eq!(report["ground"].as_object().unwrap().len(), 2, "{report}");
            let fixes = report["target_fixes"].as_array().unwrap();
            assert_eq!(fixes.len(), 3);
            for (got, sent) in fixes.iter().zip(target_fixes()) {
                let Message::Geo(g) = sent else {
                    unreachable!()
                };
                // serde_json's float parsing may land one ulp off the printed value.
                let near =
                    |v: &Value, want: f64| v.as_f64().is_some_and(|x| (x - want).abs() < 1e-9);
                assert!(
                    near(&got[0], g.lat_deg) && near(&got[1], g.lon_deg),
                    "{got}"
                );
                assert!(near(&got[2], g.alt_m), "{got}");
            }
        }
        None => eprintln!(
            "SKIPPED (a): no {}/.venv with the mcap package (`.ci/run` makes it)",
            workspace().display()
        ),
    }

    // (b) calibrate reads the recording back and agrees with calibrate on the log.
    let mut worst_deg: f64 = 0.0;
    for uav in UAVS {
        let from_log = calibrate_json(&log, uav);
        let from_mcap = calibrate_json(&recording, uav);
        for axis in ["yaw_deg", "pitch_deg", "roll_deg"] {
            let a = from_log["optimal"][axis].as_f64().unwrap();
            let b = from_mcap["optimal"][axis].as_f64().unwrap();
            worst_deg = worst_deg.max((a - b).abs());
            assert!(
                (a - b).abs() <= 0.02,
                "{uav} {axis}: {b} from the recording vs {a} from the log"
            );
        }
        assert_eq!(
            from_mcap["observations"]["used"], from_log["observations"]["used"],
            "{uav}: {} vs {}",
            from_mcap["observations"], from_log["observations"]
        );
        assert_eq!(from_mcap["observations"]["bad_lines"], 0);
    }
    eprintln!("calibrate: recording vs log, largest axis difference {worst_deg:.2e} deg");
    session.close().wait().unwrap();
    eprintln!("test took {:.1} s", started.elapsed().as_secs_f64());
}
