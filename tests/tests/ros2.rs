//! The calibration where a ROS 2 graph and the Foxglove app look, end to end: a 6-UAV
//! swarm flies (swarm-sim's log through a real `boresight replay` into one real
//! `boresight serve` host with `[ros2] enabled = true`, over real zenoh on 127.0.0.1
//! with multicast off and iceoryx2 under a root of this test's own), and `boresight view
//! --foxglove 127.0.0.1:0` follows it. Once the flight is over and the estimates settle:
//!
//! * the independent ROS 2 side (`services/ros2/tests/peer/ros2_listener.py`:
//!   eclipse-zenoh's late-joining AdvancedSubscriber, rosbags' CDR and RIHS01) receives
//!   `/tf_static` with every converged vehicle's transform equal to `boresight status`
//!   (rotation within 1e-6 rad) and its lever arm as the scenario mounts it;
//! * the independent Foxglove client (`services/foxglove/tests/peer/foxglove_client.py`,
//!   `websockets`) on the port the view logged gets uav-1's calibration, status,
//!   diagnostic and `base_link → pod_mount` transform, equal to `status` (1e-6 rad).
//!
//! Needs the git-ignored venv at the workspace root with eclipse-zenoh, rosbags, xxhash
//! and websockets; without it the test prints SKIPPED and passes, unless
//! `BORESIGHT_REQUIRE_PEER` is set (`.ci/run` sets it), when it fails.

use std::ffi::OsStr;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use boresight_e2e::{
    Child, bin, boresight, seed_session, serve, simulate, unique_root, wait_for, wait_for_tokens,
    workspace, write_config,
};
use boresight_transport::names::Names;
use serde_json::Value;

const UAVS: [&str; 6] = ["uav-1", "uav-2", "uav-3", "uav-4", "uav-5", "uav-6"];

/// The scenario's lever arms (swarm-sim/scenarios/swarm-demo.toml, body FRD, metres).
const LEVER_ARMS_M: [(&str, [f64; 3]); 6] = [
    ("uav-1", [0.8, 0.0, 0.2]),
    ("uav-2", [1.1, 0.05, 0.3]),
    ("uav-3", [0.15, 0.0, 0.2]),
    ("uav-4", [0.1, -0.05, 0.25]),
    ("uav-5", [0.6, 0.0, 0.15]),
    ("uav-6", [0.2, 0.1, 0.18]),
];

/// The target for a settled tf: the calibration within 1e-6 rad.
const ROTATION_TOLERANCE_RAD: f64 = 1e-6;

fn python(workspace: &Path) -> Option<PathBuf> {
    let python = workspace.join(".venv/bin/python");
    let ok = python.exists()
        && Command::new(&python)
            .args(["-c", "import zenoh, zenoh.ext, rosbags, xxhash, websockets"])
            .status()
            .is_ok_and(|s| s.success());
    assert!(
        ok || std::env::var_os("BORESIGHT_REQUIRE_PEER").is_none(),
        "BORESIGHT_REQUIRE_PEER is set but {} has no .venv with eclipse-zenoh, rosbags, xxhash and websockets",
        python.display()
    );
    ok.then_some(python)
}

/// Runs a peer script to completion (bounded): its exit status and stdout as JSON.
fn run_peer(python: &Path, args: &[String], timeout: Duration) -> (bool, Value, String) {
    let mut child = Command::new(python)
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the peer starts");
    let start = Instant::now();
    while child.try_wait().expect("wait").is_none() {
        if start.elapsed() > timeout {
            child.kill().ok();
            child.wait().ok();
            panic!("{args:?} did not finish in {timeout:?}");
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let out = child.wait_with_output().expect("output");
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    let json = serde_json::from_str(stdout.trim())
        .unwrap_or_else(|e| panic!("{args:?} printed no JSON ({e}): {stdout}\n{stderr}"));
    (out.status.success(), json, stderr)
}

/// MODEL.md's `R_pod_body` of a status row's quaternion.
fn quaternion(row: &Value) -> nalgebra::UnitQuaternion<f64> {
    let q: Vec<f64> = row["quaternion_wxyz"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[0], q[1], q[2], q[3]))
}

#[test]
fn ros2_and_foxglove_see_what_status_says_after_a_flight() {
    let Some(python) = python(&workspace()) else {
        eprintln!("SKIPPED: no .venv with eclipse-zenoh, rosbags, xxhash and websockets");
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let log = simulate(
        &workspace().join("swarm-sim/scenarios/swarm-demo.toml"),
        1,
        &dir.path().join("sim"),
    );
    let root = unique_root("ros2");
    let names = Names::new(root.clone());
    let (session, seed) = seed_session();
    let config = dir.path().join("boresight.toml");
    write_config(&config, &root, &dir.path().join("state"), &seed);
    let mut text = std::fs::read_to_string(&config).unwrap();
    text.push_str("\n[ros2]\nenabled = true\n");
    std::fs::write(&config, text).unwrap();

    let mut host = serve(&config, &UAVS, &dir.path().join("serve.log"));
    let mut view = {
        let mut c = Command::new(bin("boresight"));
        c.args([
            "view",
            "--listen",
            "127.0.0.1:0",
            "--foxglove",
            "127.0.0.1:0",
            "--config",
        ])
        .arg(&config);
        c.env("RUST_LOG", "info,zenoh=warn");
        Child::spawn(c, dir.path().join("view.log"))
    };
    let foxglove_url = wait_for(
        "Foxglove's address in the view's log",
        Duration::from_secs(30),
        || {
            let text = view.log_text();
            let at = text.find("foxglove: ws://")?;
            let url = text[at + "foxglove: ".len()..].split_whitespace().next()?;
            Some(url.to_string())
        },
    );
    wait_for_tokens(&session, &names, UAVS.len(), Duration::from_secs(60));

    let mut replay = {
        let mut c = Command::new(bin("boresight"));
        c.arg("replay")
            .arg(&log)
            .args(["--speed", "3", "--wait-s", "30", "--config"])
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
    // The calibrators align their last frames once the streams go quiet, and /tf_static
    // goes out at most once a second after a change.
    std::thread::sleep(Duration::from_secs(5));
    let out = boresight(&[
        OsStr::new("status"),
        OsStr::new("--json"),
        OsStr::new("--timeout-s"),
        OsStr::new("10"),
        OsStr::new("--config"),
        config.as_os_str(),
    ]);
    assert!(
        out.status.success(),
        "status: {}\nserve's log:\n{}",
        String::from_utf8_lossy(&out.stderr),
        host.log_text()
    );
    let rows: Vec<Value> = serde_json::from_slice(&out.stdout).expect("status --json prints JSON");
    let converged: Vec<&Value> = rows.iter().filter(|r| r["converged"] == true).collect();
    assert!(
        converged.len() >= 4,
        "fewer than 4 of 6 UAVs converged: {rows:#?}\n{}",
        host.log_text()
    );

    // ROS 2: a listener joining now gets the cached /tf_static.
    let seed_locator = seed
        .iter()
        .find(|l| l.starts_with("tcp/127.0.0.1:"))
        .expect("a loopback seed")
        .clone();
    let q1 = quaternion(converged[0]);
    let (ok, out, stderr) = run_peer(
        &python,
        &[
            workspace()
                .join("services/ros2/tests/peer/ros2_listener.py")
                .display()
                .to_string(),
            "--connect".into(),
            seed_locator,
            "--domain".into(),
            "0".into(),
            "--timeout-s".into(),
            "20".into(),
            format!("--pod-from-body-wxyz={},{},{},{}", q1.w, q1.i, q1.j, q1.k),
        ],
        Duration::from_secs(60),
    );
    assert!(ok, "the ROS 2 listener failed: {out}\n{stderr}");
    let transforms = out["transforms"].as_array().expect("transforms");
    assert_eq!(
        transforms.len(),
        converged.len(),
        "one transform per converged vehicle: {out:#}"
    );
    for row in &converged {
        let v = row["vehicle"].as_str().unwrap();
        let t = transforms
            .iter()
            .find(|t| t["frame_id"] == format!("{v}/base_link"))
            .unwrap_or_else(|| panic!("no /tf_static transform of {v}: {out:#}"));
        assert_eq!(t["child_frame_id"], format!("{v}/pod_mount"));
        // The listener converted the quaternion back to R_pod_body itself (FLU → FRD);
        // compared here with status's quaternion.
        let r: Vec<f64> = t["rotation_xyzw"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        let flu = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            r[3], r[0], r[1], r[2],
        ));
        let c = nalgebra::Matrix3::from_diagonal(&nalgebra::Vector3::new(1.0, -1.0, -1.0));
        let body_from_pod = c * flu.to_rotation_matrix().matrix() * c;
        let pod_from_body = nalgebra::UnitQuaternion::from_rotation_matrix(
            &nalgebra::Rotation3::from_matrix_unchecked(body_from_pod.transpose()),
        );
        let err = pod_from_body.angle_to(&quaternion(row));
        assert!(
            err < ROTATION_TOLERANCE_RAD,
            "{v}: /tf_static differs from status by {err} rad"
        );
        // The lever arm as the scenario mounts it, in FLU; the simulator writes it
        // exactly, so only decimal round trips remain.
        let (_, arm) = LEVER_ARMS_M.iter().find(|(u, _)| *u == v).unwrap();
        let tr: Vec<f64> = t["translation_flu_m"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        for (got, want) in tr.iter().zip([arm[0], -arm[1], -arm[2]]) {
            assert!(
                (got - want).abs() < 1e-9,
                "{v}: translation {tr:?}, lever arm {arm:?}"
            );
        }
    }
    let first = transforms
        .iter()
        .find(|t| {
            t["frame_id"] == format!("{}/base_link", converged[0]["vehicle"].as_str().unwrap())
        })
        .unwrap();
    assert!(first["error_rad"].as_f64().unwrap() < ROTATION_TOLERANCE_RAD);

    // Foxglove: the client checks the transform against status's angles, converted in
    // Python from MODEL.md and REP-103.
    let row = converged[0];
    let v = row["vehicle"].as_str().unwrap();
    let mut args = vec![
        workspace()
            .join("services/foxglove/tests/peer/foxglove_client.py")
            .display()
            .to_string(),
        "--url".into(),
        foxglove_url,
        "--vehicle".into(),
        v.into(),
        "--timeout-s".into(),
        "20".into(),
        // GNSS fixes stop with the flight; the calibrators go on reporting.
        "--streams".into(),
        "calibration,status,tf,diagnostic".into(),
        "--angles-deg".into(),
    ];
    for key in ["yaw_deg", "pitch_deg", "roll_deg"] {
        args.push(row[key].as_f64().unwrap().to_string());
    }
    // The config has no `[vehicles]` table, so the view's transform has no lever arm:
    // a calibration does not carry it.
    args.extend([
        "--lever-arm-frd-m".into(),
        "0".into(),
        "0".into(),
        "0".into(),
    ]);
    let (ok, out, stderr) = run_peer(&python, &args, Duration::from_secs(60));
    assert!(ok, "the Foxglove client failed: {out:#}\n{stderr}");
    let err = out["tf_error_rad"].as_f64().unwrap();
    assert!(err < ROTATION_TOLERANCE_RAD, "Foxglove tf off by {err} rad");
    assert_eq!(out["latest"]["diagnostic"]["values"]["state"], "converged");
    assert_eq!(
        out["latest"]["calibration"]["observations_used"],
        row["observations"]["used"]
    );
    eprintln!(
        "ROS 2: {} transforms; Foxglove: tf error {err:e} rad",
        transforms.len()
    );

    assert!(
        view.terminate(Duration::from_secs(15)),
        "view did not exit cleanly:\n{}",
        view.log_text()
    );
    assert!(
        host.terminate(Duration::from_secs(15)),
        "serve did not exit cleanly:\n{}",
        host.log_text()
    );
    drop(session);
}
