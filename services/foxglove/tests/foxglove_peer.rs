//! The Foxglove live server against an independent Foxglove WebSocket client in Python
//! (`peer/foxglove_client.py`, the `websockets` package), fed over real zenoh on
//! loopback (multicast off) by a second session that publishes as a calibrator host and
//! a MAVLink bridge do; garbage on the keys and malformed WebSocket frames are refused.

#[path = "peer/venv.rs"]
mod venv;

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use boresight_foxglove::FoxgloveOptions;
use boresight_schemas::wire::encode;
use boresight_schemas::{Calibration, Geo, Message, Status, TargetCount, VehicleId};
use boresight_transport::bus::Bus;
use boresight_transport::names::{Names, Topic};
use boresight_transport::zconfig::{Mode, ZenohSettings};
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

const ANGLES_DEG: [f64; 3] = [2.47, -1.5, 0.5];

fn calibration(vehicle: &VehicleId, stamp_ns: u64) -> Calibration {
    let [yaw, pitch, roll] = ANGLES_DEG.map(f64::to_radians);
    let q = pod_from_body(yaw, pitch, roll);
    Calibration {
        vehicle: vehicle.clone(),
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

fn geo(vehicle: &VehicleId, stamp_ns: u64) -> Geo {
    Geo {
        vehicle: vehicle.clone(),
        stamp_ns,
        lat_deg: 31.46,
        lon_deg: 104.68,
        alt_m: 480.5,
        vel_ned_mps: None,
        h_acc_m: Some(0.5),
        v_acc_m: Some(1.0),
    }
}

fn settings(listen: bool, connect: Option<String>) -> ZenohSettings {
    ZenohSettings {
        mode: Some(Mode::Peer),
        listen: Some(if listen {
            vec!["tcp/127.0.0.1:0".into()]
        } else {
            vec![]
        }),
        connect: connect.map(|c| vec![c]),
        multicast_scouting: Some(false),
        gossip_scouting: Some(false),
        ..ZenohSettings::default()
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_foxglove_client_sees_the_calibration_live() {
    let workspace = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let Some(python) = venv::python(&workspace) else {
        eprintln!("skipped: no .venv with websockets");
        return;
    };
    let root = format!(
        "bs-fox-{}-{}",
        std::process::id(),
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .as_nanos()
    );
    let names = Names::new(root);
    let open = |s: ZenohSettings, names: Names| async move {
        tokio::time::timeout(Duration::from_secs(10), Bus::open(&s, names))
            .await
            .expect("zenoh opens in time")
            .expect("zenoh opens")
    };
    let ground = open(settings(true, None), names.clone()).await;
    let locator = ground
        .locators()
        .await
        .into_iter()
        .find(|l| l.starts_with("tcp/127.0.0.1:"))
        .expect("a loopback locator");
    let host = open(settings(false, Some(locator)), names.clone()).await;

    let uav = VehicleId::new("uav-1").unwrap();
    let lever_arm_frd_m = Vector3::new(0.30, 0.05, 0.20);
    let mut options = FoxgloveOptions::new("127.0.0.1:0".parse().unwrap());
    options
        .lever_arms_body_m
        .insert(uav.clone(), lever_arm_frd_m);
    let live = boresight_foxglove::start(&ground, options).await.unwrap();
    let addr = live.local_addr();
    assert_ne!(addr.port(), 0);

    // The host's side: what a calibrator and a bridge put, 5 times a second, with
    // garbage on the same keys.
    let calibrations = host.publisher::<Calibration>(&uav).await.unwrap();
    let statuses = host.publisher::<Status>(&uav).await.unwrap();
    let geos = host.publisher::<Message>(&uav).await.unwrap();
    let target_fix_key = names.key(&uav, Topic::TargetFix);
    let calibration_key = names.key(&uav, Topic::Calibration);
    let session = host.session().clone();
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let feeder = {
        let (uav, stop) = (uav.clone(), stop.clone());
        tokio::spawn(async move {
            let mut stamp_ns = 1_704_067_218_250_000_000u64;
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                stamp_ns += 200_000_000;
                calibrations
                    .put(&calibration(&uav, stamp_ns))
                    .await
                    .unwrap();
                let status: Status = serde_json::from_value(serde_json::json!({
                    "vehicle": "uav-1", "stamp_ns": stamp_ns, "current_target": "uav-2",
                    "subscribed_targets": ["uav-2"], "lost_targets": [], "own_messages": 10,
                    "peer_fixes": 5, "bad_payloads": 0, "rejected": []
                }))
                .unwrap();
                statuses.put(&status).await.unwrap();
                geos.put(&Message::Geo(geo(&uav, stamp_ns))).await.unwrap();
                let located = VehicleId::new("uav-2").unwrap();
                let fix = encode(&Message::Geo(geo(&located, stamp_ns))).unwrap();
                session.put(&target_fix_key, fix).await.unwrap();
                session
                    .put(&calibration_key, b"not a calibration".to_vec())
                    .await
                    .unwrap();
                tokio::time::sleep(Duration::from_millis(200)).await;
            }
        })
    };

    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/peer/foxglove_client.py");
    let mut args: Vec<String> = vec![
        script.display().to_string(),
        "--url".into(),
        format!("ws://{addr}"),
        "--vehicle".into(),
        "uav-1".into(),
        "--timeout-s".into(),
        "20".into(),
        "--angles-deg".into(),
    ];
    args.extend(ANGLES_DEG.iter().map(|a| a.to_string()));
    args.push("--lever-arm-frd-m".into());
    args.extend(lever_arm_frd_m.iter().map(|a| a.to_string()));
    let mut child = Command::new(&python)
        .args(&args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(40);
    while child.try_wait().unwrap().is_none() {
        if Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            panic!("the Python client did not finish in 40 s");
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let output = child.wait_with_output().unwrap();
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    feeder.await.unwrap();
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    let report: serde_json::Value = serde_json::from_str(stdout.trim())
        .unwrap_or_else(|e| panic!("client output is not JSON ({e}): {stdout}\n{stderr}"));
    assert!(
        output.status.success(),
        "the client's checks failed: {report:#}\n{stderr}"
    );

    // The client converted the angles itself (MODEL.md, REP-103); the quaternion went
    // through nalgebra here and JSON's shortest round-trip decimal, so 1e-6 rad (the
    // issue's target) leaves 8 orders of magnitude for rounding.
    let err = report["tf_error_rad"].as_f64().unwrap();
    eprintln!("tf error {err:e} rad; counters {:?}", live.counters());
    assert!(err < 1e-6, "tf off by {err} rad");
    let latest = &report["latest"];
    // UTC = GNSS − 18 s (the newest calibration's stamp).
    assert!(latest["tf"]["timestamp"]["sec"].as_u64().unwrap() >= 1_704_067_200);
    assert_eq!(latest["calibration"]["observations_used"], 321);
    assert_eq!(latest["diagnostic"]["level_name"], "OK");
    assert_eq!(latest["diagnostic"]["values"]["yaw_deg"], "2.4700");
    assert_eq!(latest["diagnostic"]["values"]["state"], "converged");
    assert_eq!(latest["status"]["current_target"], "uav-2");
    assert_eq!(latest["geo"]["latitude"], 31.46);
    assert_eq!(latest["geo"]["position_covariance"][8], 1.0);
    assert_eq!(latest["target_fix"]["frame_id"], "uav-2");

    let counters = live.counters();
    assert!(counters.bad_payloads > 0, "{counters:?}");
    assert_eq!(counters.vehicles, 1, "{counters:?}");
    assert_eq!(counters.unencodable, 0, "{counters:?}");
    live.stop().await;
    host.close().await.unwrap();
    ground.close().await.unwrap();
}
