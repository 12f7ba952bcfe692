//! The independent pymavlink peer (tests/peer/fly_pass.py) writes a telemetry log of a
//! calibration pass from a known truth; this test reads it through the tlog reader and
//! the Bridge, calibrates with the engine, and compares with the peer's truth.
//!
//! Needs the git-ignored venv at the workspace root (`python3 -m venv .venv &&
//! .venv/bin/pip install pymavlink`); without it the test says so and passes vacuously.
//!
//! Tolerance, per axis: 0.03°. The peer's noise (0.01° attitude and encoders, 0.3 px,
//! 5–8 cm GNSS at 1.3–3.8 km, 5000 frames) gives a statistical σ below 0.002°. What is
//! left is systematic and comes from the link, not the estimator: track stamps carry a
//! 0–4 ms uniform jitter (mean 2 ms) on the configured 50 ms latency, and the body line
//! of sight turns at up to ~5°/s in the weaving figure-eight, i.e. ≤ 0.02° per frame and
//! mostly averaging out; the target's clock has no SYSTEM_TIME, so it is stamped at its
//! fastest delivery (5 ms link minimum: 1.6 cm of its 3.2 m/s motion, < 0.001°); the
//! target sends no GPS_RAW_INT, so its MSL altitude is turned back into ellipsoidal height
//! with the bridge's EGM96, which differs from the peer's local geoid by a few cm
//! (< 0.002°; an 11 m datum error was 0.1°). f32/degE7 quantisation is below
//! 0.0001°. 0.03° is 1.5× the worst per-frame timing term: loose enough for the link
//! model, ten times tighter than any frame or sign error would produce (≥ 0.3°).

#[path = "peer/venv.rs"]
mod venv;

use std::path::{Path, PathBuf};
use std::process::Command;

use boresight_engine::calibrate::{CalibrationConfig, calibrate_messages};
use boresight_engine::wahba::Prior;
use boresight_mavlink::{
    BridgeConfig, CameraConfig, GimbalConfig, GimbalKind, SystemConfig, TrackerConfig, YawFrame,
    bridge_records, read_tlog,
};
use boresight_schemas::{Message, VehicleId};
use serde_json::Value;

const TOLERANCE_DEG: f64 = 0.03;

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn python() -> Option<PathBuf> {
    venv::python(&workspace())
}

fn id(s: &str) -> VehicleId {
    VehicleId::new(s).expect("valid id")
}

fn f(v: &Value) -> f64 {
    v.as_f64().expect("number")
}

fn config(truth: &Value) -> BridgeConfig {
    let cam = &truth["camera"];
    let camera = CameraConfig {
        focal_length_m: f(&cam["focal_length_m"]),
        pixel_pitch_m: [f(&cam["pixel_pitch_m"][0]), f(&cam["pixel_pitch_m"][1])],
        resolution_px: [
            cam["resolution_px"][0].as_u64().expect("w") as u32,
            cam["resolution_px"][1].as_u64().expect("h") as u32,
        ],
        principal_point_px: Some([
            f(&cam["principal_point_px"][0]),
            f(&cam["principal_point_px"][1]),
        ]),
    };
    let comp = |k: &str| truth["gimbals"][k].as_u64().expect("component") as u8;
    let lever = &truth["lever_arm_body_m"];
    let horizon = |name: &str| GimbalKind::HorizonStabilised {
        yaw_frame: YawFrame::FromFlags,
        reference_vehicle: Some(id(name)),
    };
    BridgeConfig {
        systems: vec![
            SystemConfig {
                system_id: truth["uav"]["system_id"].as_u64().expect("sysid") as u8,
                vehicle: id("uav-1"),
                camera: Some(camera),
                lever_arm_body_m: [f(&lever[0]), f(&lever[1]), f(&lever[2])],
                tracker: Some(TrackerConfig {
                    component_id: Some(truth["tracker_component"].as_u64().expect("c") as u8),
                    target: id("ugv-1"),
                    latency_s: f(&truth["track_latency_s"]),
                    accept_coasting: false,
                    target_alt_m: None,
                }),
                gimbals: vec![
                    GimbalConfig {
                        component_id: comp("joint_angles"),
                        gimbal_device_id: None,
                        kind: GimbalKind::JointAngles,
                    },
                    GimbalConfig {
                        component_id: comp("earth_frame"),
                        gimbal_device_id: None,
                        kind: horizon("uav-1-earth"),
                    },
                    GimbalConfig {
                        component_id: comp("vehicle_frame"),
                        gimbal_device_id: None,
                        kind: horizon("uav-1-heading"),
                    },
                ],
            },
            SystemConfig {
                system_id: truth["target"]["system_id"].as_u64().expect("sysid") as u8,
                vehicle: id("ugv-1"),
                camera: None,
                lever_arm_body_m: [0.0; 3],
                tracker: None,
                gimbals: vec![],
            },
        ],
        ..BridgeConfig::default()
    }
}

fn check(messages: &[Message], vehicle: &str, truth_deg: &Value) {
    let report = calibrate_messages(
        messages,
        &id(vehicle),
        &CalibrationConfig::default(),
        &Prior::default(),
    )
    .unwrap_or_else(|e| panic!("{vehicle}: calibration failed: {e}"));
    let got = report.optimal.euler.to_degrees();
    let sigma: Vec<f64> = report
        .optimal
        .sigma_rad
        .iter()
        .map(|s| s.to_degrees())
        .collect();
    eprintln!(
        "{vehicle}: used {} rejected {:?}; yaw/pitch/roll {:.4} {:.4} {:.4} deg (truth {} {} {}), σ {:.4?}",
        report.used(),
        report.rejected,
        got[0],
        got[1],
        got[2],
        truth_deg[0],
        truth_deg[1],
        truth_deg[2],
        sigma
    );
    assert!(
        report.optimal.observable,
        "{vehicle}: a weaving figure-eight must be observable"
    );
    assert!(
        report.used() > 4000,
        "{vehicle}: only {} observations",
        report.used()
    );
    for axis in 0..3 {
        let err = got[axis] - f(&truth_deg[axis]);
        assert!(
            err.abs() < TOLERANCE_DEG,
            "{vehicle}: axis {axis} off by {err:.4}° (tolerance {TOLERANCE_DEG}°)"
        );
    }
}

#[test]
fn pymavlink_pass_calibrates_to_the_peer_truth() {
    let Some(python) = python() else {
        eprintln!(
            "SKIPPED: no {}/.venv with pymavlink; create it with \
             `python3 -m venv .venv && .venv/bin/pip install pymavlink`",
            workspace().display()
        );
        return;
    };
    let dir = std::env::temp_dir().join(format!("boresight-mavlink-peer-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let (tlog, truth_path) = (dir.join("pass.tlog"), dir.join("truth.json"));
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/peer/fly_pass.py");
    let status = Command::new(&python)
        .arg(&script)
        .arg("--tlog")
        .arg(&tlog)
        .arg("--truth")
        .arg(&truth_path)
        .status()
        .expect("run the peer");
    assert!(status.success(), "the peer failed");
    let truth: Value =
        serde_json::from_str(&std::fs::read_to_string(&truth_path).expect("truth")).expect("json");

    let (records, tlog_stats) = read_tlog(&tlog).expect("read tlog");
    let faults = &truth["faults"];
    let n = |k: &str| faults[k].as_u64().expect("count");
    eprintln!(
        "tlog: {} records, refused {:?}",
        records.len(),
        tlog_stats.refused
    );
    // Every injected link fault is refused exactly once, under some reason.
    assert_eq!(
        tlog_stats.refused_total(),
        n("crc_corrupted") + n("unknown_message") + n("garbage_runs")
    );
    assert_eq!(
        tlog_stats.refused.get("unknown_message").copied(),
        Some(n("unknown_message"))
    );
    assert!(tlog_stats.refused.get("crc_mismatch").copied().unwrap_or(0) >= n("crc_corrupted"));

    let (messages, stats) = bridge_records(config(&truth), &records).expect("config");
    eprintln!("bridge: emitted {:?}", stats.emitted);
    eprintln!("bridge: dropped {:?}", stats.dropped);
    eprintln!(
        "bridge: stamped {:?}; datum {:?}",
        stats.stamped, stats.datum
    );
    // NaN and out-of-range fields are counted and never forwarded (a corrupted frame
    // could also have hit one of these messages, hence ≤ for the drop counts' origin).
    let dropped = |k: &str| stats.dropped.get(k).copied().unwrap_or(0);
    assert_eq!(dropped("invalid_attitude:non_finite"), n("nan_attitude"));
    assert_eq!(dropped("invalid_geo:lat_deg"), n("bad_latitude"));
    assert!(messages.iter().all(|m| m.validate().is_ok()));
    // The target has no SYSTEM_TIME: its stamps come from the receipt bound; the UAV's from
    // its own SYSTEM_TIME, and its gimbals borrow the autopilot's clock.
    assert!(stats.stamped.get("receipt_bound").copied().unwrap_or(0) > 0);
    assert!(stats.stamped.get("borrowed").copied().unwrap_or(0) > 0);
    assert_eq!(
        stats.datum.get("assumed_zero"),
        None,
        "GPS_RAW_INT gave the undulation"
    );

    check(&messages, "uav-1", &truth["mount_error_deg"]);
    check(
        &messages,
        "uav-1-earth",
        &truth["earth_reference_error_deg"],
    );
    check(
        &messages,
        "uav-1-heading",
        &truth["vehicle_reference_error_deg"],
    );
    let _ = std::fs::remove_dir_all(&dir);
}
