//! boresight's ROS 2 publisher against an independent ROS 2 side in Python
//! (`peer/ros2_listener.py`: eclipse-zenoh's AdvancedSubscriber joining late, rosbags'
//! CDR and RIHS01, xxhash for the GID), over a loopback zenoh session.

#[path = "peer/venv.rs"]
mod venv;

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use boresight_ros2::diagnostics::VehicleDiagnostic;
use boresight_ros2::tf::VehicleMount;
use boresight_ros2::{Ros2Config, Ros2Publisher, TfOutcome};
use boresight_schemas::{Calibration, TargetCount, VehicleId};
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

/// MODEL.md's `R_pod_body = Rx(φ) · Ry(θ) · Rz(ψ)` (frame rotations).
fn pod_from_body(yaw: f64, pitch: f64, roll: f64) -> UnitQuaternion<f64> {
    let (sy, cy) = yaw.sin_cos();
    let (sp, cp) = pitch.sin_cos();
    let (sr, cr) = roll.sin_cos();
    let rz = Matrix3::new(cy, sy, 0.0, -sy, cy, 0.0, 0.0, 0.0, 1.0);
    let ry = Matrix3::new(cp, 0.0, -sp, 0.0, 1.0, 0.0, sp, 0.0, cp);
    let rx = Matrix3::new(1.0, 0.0, 0.0, 0.0, cr, sr, 0.0, -sr, cr);
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(rx * ry * rz))
}

fn calibration(vehicle: &str, q: &UnitQuaternion<f64>, stamp_ns: u64) -> Calibration {
    let (roll, pitch, yaw) = (0.5f64.to_radians(), -1.5f64.to_radians(), 2f64.to_radians());
    Calibration {
        vehicle: VehicleId::new(vehicle).unwrap(),
        stamp_ns,
        pod_from_body_wxyz: [q.w, q.i, q.j, q.k],
        yaw_rad: yaw,
        pitch_rad: pitch,
        roll_rad: roll,
        sigma_rad: [1e-4, 2e-4, 1e-3],
        observable: true,
        held_axis_body: None,
        converged: true,
        change_detected: false,
        observations_used: 321,
        observations_rejected: 0,
        statistical_yaw_rad: yaw,
        statistical_pitch_rad: pitch,
        targets: vec![TargetCount {
            target: VehicleId::new("uav-2").unwrap(),
            observations: 321,
        }],
        suspect_targets: vec![],
        time_offsets_s: None,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_late_ros2_listener_gets_the_calibration() {
    let workspace = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let Some(python) = venv::python(&workspace) else {
        eprintln!("skipped: no .venv with eclipse-zenoh, rosbags and xxhash");
        return;
    };

    let mut config = zenoh::Config::default();
    config.insert_json5("mode", "\"peer\"").unwrap();
    config
        .insert_json5("listen/endpoints", "[\"tcp/127.0.0.1:0\"]")
        .unwrap();
    config
        .insert_json5("scouting/multicast/enabled", "false")
        .unwrap();
    let session = tokio::time::timeout(Duration::from_secs(10), zenoh::open(config))
        .await
        .expect("zenoh opens in time")
        .unwrap();
    let locator = session
        .info()
        .locators()
        .await
        .iter()
        .map(ToString::to_string)
        .find(|l| l.starts_with("tcp/127.0.0.1:"))
        .expect("a loopback locator");

    let mut ros2 = Ros2Publisher::new(
        &session,
        Ros2Config {
            domain_id: 0,
            frame_prefix: String::new(),
            node: "boresight".into(),
            namespace: "/".into(),
        },
    )
    .await
    .unwrap();

    // The analytic calibration: e_yaw +2°, e_pitch −1.5°, e_roll +0.5°, lever arm 0.30 m
    // forward, 0.05 m right, 0.20 m down; newest frame at GNSS 2024-01-01T00:00:18.25.
    let q = pod_from_body(2f64.to_radians(), -1.5f64.to_radians(), 0.5f64.to_radians());
    let stamp_gnss_ns = 1_704_067_218_250_000_000u64;
    let cal = calibration("uav-1", &q, stamp_gnss_ns);
    let mount = VehicleMount::from_calibration(&cal, Vector3::new(0.30, 0.05, 0.20)).unwrap();
    let before_ns = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos() as i64;
    assert_eq!(
        ros2.publish_tf(std::slice::from_ref(&mount)).await.unwrap(),
        TfOutcome::Sent(1)
    );
    assert_eq!(
        ros2.publish_tf(std::slice::from_ref(&mount)).await.unwrap(),
        TfOutcome::Unchanged
    );
    tokio::time::sleep(Duration::from_millis(300)).await;

    // The listener starts after the publication.
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/peer/ros2_listener.py");
    let mut child = Command::new(&python)
        .arg(&script)
        .args(["--connect", &locator, "--domain", "0", "--timeout-s", "15"])
        .arg(format!(
            "--pod-from-body-wxyz={},{},{},{}",
            q.w, q.i, q.j, q.k
        ))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // /diagnostics is volatile: it keeps coming while the listener runs, as at 1 Hz.
    let deadline = Instant::now() + Duration::from_secs(40);
    loop {
        if child.try_wait().unwrap().is_some() {
            break;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            panic!("the Python listener did not finish in 40 s");
        }
        ros2.publish_diagnostics(&[VehicleDiagnostic {
            calibration: &cal,
            status: None,
            conflict: false,
        }])
        .await
        .unwrap();
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    let output = child.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        output.status.success(),
        "listener failed: {stdout}\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    eprintln!("listener: {stdout}");
    let out: serde_json::Value = serde_json::from_str(stdout.trim()).expect("one JSON object");

    // The key the listener built from rosbags' own hash received the sample.
    let (tf_key, tf_token) = ros2.tf_static_keys();
    assert_eq!(out["key"], tf_key);
    assert_eq!(
        out["tf_hash"],
        "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"
    );
    // The graph: the node and both publishers are in the liveliness tokens.
    let tokens: Vec<&str> = out["tokens"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t.as_str().unwrap())
        .collect();
    let zid = session.zid().to_string();
    assert!(
        tokens.contains(&format!("@ros2_lv/0/{zid}/0/0/NN/%/%/boresight").as_str()),
        "{tokens:?}"
    );
    assert!(tokens.contains(&tf_token), "{tokens:?}");
    assert!(tokens.contains(&ros2.diagnostics_keys().1), "{tokens:?}");
    assert!(tf_token.ends_with("/:1:,1:,:,:,,"));
    // The attachment: 33 bytes, first sequence number 1, a wall-clock source timestamp
    // taken at publication, and the GID the listener recomputes from the token.
    assert_eq!(out["attachment_len"], 33);
    assert_eq!(out["seq"], 1);
    let ts = out["source_timestamp_ns"].as_i64().unwrap();
    assert!(
        ts >= before_ns && ts <= out["received_wall_ns"].as_i64().unwrap(),
        "{ts}"
    );
    assert_eq!(out["gid_matches_token"], true);
    assert_eq!(out["gid_hex"].as_str().unwrap().len(), 32);

    // The transform, converted back in Python.
    let t = &out["transforms"][0];
    assert_eq!(out["transforms"].as_array().unwrap().len(), 1);
    assert_eq!(t["frame_id"], "uav-1/base_link");
    assert_eq!(t["child_frame_id"], "uav-1/pod_mount");
    let err = t["error_rad"].as_f64().unwrap();
    assert!(err < 1e-6, "rotation differs by {err} rad");
    let ypr: Vec<f64> = t["yaw_pitch_roll_deg"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    for (got, want) in ypr.iter().zip([2.0, -1.5, 0.5]) {
        assert!((got - want).abs() < 1e-6, "{ypr:?}");
    }
    let tr: Vec<f64> = t["translation_flu_m"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert_eq!(tr, vec![0.30, -0.05, -0.20]);
    // GNSS …218.25 s is UTC …200.25 s.
    assert_eq!(t["stamp"], serde_json::json!([1_704_067_200, 250_000_000]));

    // /diagnostics, deserialised by rosbags.
    assert_eq!(out["diag_key"], ros2.diagnostics_keys().0);
    let d = &out["diagnostics"][0];
    assert_eq!(d["name"], "boresight: uav-1");
    assert_eq!(d["level"], 0);
    assert_eq!(d["values"]["yaw_deg"], "2.0000");
    assert_eq!(d["values"]["state"], "converged");
    assert_eq!(d["values"]["observations"], "321");
    drop(ros2);
    session.close().await.unwrap();
}
