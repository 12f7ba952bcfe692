//! The MAVLink path end to end, against the independent pymavlink peer
//! (`services/mavlink/tests/peer/fly_pass.py`, its own rotation and WGS84 arithmetic):
//!
//! * the peer's `.tlog` through `boresight calibrate` and `boresight convert`;
//! * the peer flying the same pass live over UDP on 127.0.0.1 into `boresight mavlink` +
//!   `boresight serve` (real iceoryx2 and zenoh), the live calibration against the truth
//!   and against the offline one; then `boresight point` at a geocoordinate, the angles
//!   judged by the peer's own forward model and the GIMBAL_MANAGER_SET_PITCHYAW it got.
//!
//! Needs the git-ignored venv at the workspace root (`python3 -m venv .venv &&
//! .venv/bin/pip install pymavlink`); without it each test prints SKIPPED and passes.

use std::ffi::OsStr;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use boresight_e2e::{boresight, run, workspace};
use serde_json::Value;

/// Offline tolerance per axis, degrees: the peer's own test of the bridge library
/// (`services/mavlink/tests/peer_tlog.rs`) derives 0.03° from the link timing model
/// (track-latency jitter × line-of-sight rate); the process adds nothing to that.
const OFFLINE_TOLERANCE_DEG: f64 = 0.03;

fn python() -> Option<PathBuf> {
    let python = workspace().join(".venv/bin/python");
    if !python.exists() {
        return None;
    }
    let ok = Command::new(&python)
        .args(["-c", "import pymavlink"])
        .status()
        .is_ok_and(|s| s.success());
    ok.then_some(python)
}

fn skip_reason() -> String {
    format!(
        "SKIPPED: no {}/.venv with pymavlink (`.ci/run` must create it: \
         `python3 -m venv .venv && .venv/bin/pip install pymavlink`)",
        workspace().display()
    )
}

fn peer_script() -> PathBuf {
    workspace().join("services/mavlink/tests/peer/fly_pass.py")
}

/// The bridge configuration an integrator writes for the peer's systems (docs/MAVLINK.md).
fn bridge_toml(truth: &Value) -> String {
    let cam = &truth["camera"];
    let g = &truth["gimbals"];
    format!(
        r#"[[systems]]
system_id = {uav}
vehicle = "uav-1"
lever_arm_body_m = {lever}
camera = {{ focal_length_m = {f}, pixel_pitch_m = {pitch}, resolution_px = {res}, principal_point_px = {pp} }}
tracker = {{ component_id = {tracker}, target = "ugv-1", latency_s = {latency} }}

[[systems.gimbals]]
component_id = {joint}
kind = {{ type = "joint_angles" }}

[[systems.gimbals]]
component_id = {earth}
kind = {{ type = "horizon_stabilised", yaw_frame = "from_flags", reference_vehicle = "uav-1-earth" }}

[[systems.gimbals]]
component_id = {vehicle}
kind = {{ type = "horizon_stabilised", yaw_frame = "from_flags", reference_vehicle = "uav-1-heading" }}

[[systems]]
system_id = {target}
vehicle = "ugv-1"
"#,
        uav = truth["uav"]["system_id"],
        target = truth["target"]["system_id"],
        lever = truth["lever_arm_body_m"],
        f = cam["focal_length_m"],
        pitch = cam["pixel_pitch_m"],
        res = cam["resolution_px"],
        pp = cam["principal_point_px"],
        tracker = truth["tracker_component"],
        latency = truth["track_latency_s"],
        joint = g["joint_angles"],
        earth = g["earth_frame"],
        vehicle = g["vehicle_frame"],
    )
}

/// Runs the peer to write `pass.tlog` and `truth.json` in `dir`; writes `bridge.toml`.
fn write_tlog(python: &Path, dir: &Path) -> (PathBuf, PathBuf, Value) {
    let (tlog, truth_path) = (dir.join("pass.tlog"), dir.join("truth.json"));
    let mut c = Command::new(python);
    c.arg(peer_script())
        .arg("--tlog")
        .arg(&tlog)
        .arg("--truth")
        .arg(&truth_path);
    let out = run(c, Duration::from_secs(120));
    assert!(
        out.status.success(),
        "the peer failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let truth: Value =
        serde_json::from_str(&std::fs::read_to_string(&truth_path).unwrap()).unwrap();
    let config = dir.join("bridge.toml");
    std::fs::write(&config, bridge_toml(&truth)).unwrap();
    (tlog, config, truth)
}

fn calibrate_json(log: &Path, vehicle: &str, mavlink_config: Option<&Path>) -> (Value, String) {
    let mut args = vec![
        OsStr::new("calibrate"),
        log.as_os_str(),
        OsStr::new("--vehicle"),
        OsStr::new(vehicle),
        OsStr::new("--json"),
    ];
    if let Some(c) = mavlink_config {
        args.extend([OsStr::new("--mavlink-config"), c.as_os_str()]);
    }
    let out = boresight(&args);
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "calibrate {vehicle} failed: {stderr}");
    (
        serde_json::from_slice(&out.stdout).expect("one JSON object"),
        stderr,
    )
}

fn euler_deg(json: &Value) -> [f64; 3] {
    let o = &json["optimal"];
    ["yaw_deg", "pitch_deg", "roll_deg"].map(|k| o[k].as_f64().expect("angle"))
}

fn truth_deg(v: &Value) -> [f64; 3] {
    [0, 1, 2].map(|i| v[i].as_f64().expect("truth angle"))
}

fn assert_close(what: &str, got: [f64; 3], want: [f64; 3], tolerance_deg: f64) {
    for axis in 0..3 {
        let err = got[axis] - want[axis];
        assert!(
            err.abs() < tolerance_deg,
            "{what}: axis {axis} is {:.4}°, expected {:.4}° (off by {err:.4}°, tolerance {tolerance_deg}°)",
            got[axis],
            want[axis]
        );
    }
}

#[test]
fn tlog_calibrates_like_jsonl_and_converts() {
    let Some(python) = python() else {
        eprintln!("{}", skip_reason());
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let (tlog, config, truth) = write_tlog(&python, dir.path());
    let faults = &truth["faults"];
    let n = |k: &str| faults[k].as_u64().unwrap();

    // The three calibrations the peer's pass contains, each against its truth.
    for (vehicle, key) in [
        ("uav-1", "mount_error_deg"),
        ("uav-1-earth", "earth_reference_error_deg"),
        ("uav-1-heading", "vehicle_reference_error_deg"),
    ] {
        let (json, stderr) = calibrate_json(&tlog, vehicle, Some(&config));
        eprintln!("{vehicle}: {}", json["optimal"]);
        assert_eq!(json["optimal"]["observable"], Value::Bool(true), "{json}");
        assert!(
            json["observations"]["used"].as_u64().unwrap() > 4000,
            "{json}"
        );
        assert_close(
            vehicle,
            euler_deg(&json),
            truth_deg(&truth[key]),
            OFFLINE_TOLERANCE_DEG,
        );
        // Bad frames and refused fields are counted like bad lines, and reported.
        let bad = n("crc_corrupted")
            + n("unknown_message")
            + n("garbage_runs")
            + n("nan_attitude")
            + n("bad_latitude");
        // A corrupted frame may be refused under a reason of its own; never fewer.
        assert!(
            json["observations"]["bad_lines"].as_u64().unwrap() >= bad,
            "{json}"
        );
        assert!(
            stderr.contains("crc_mismatch") && stderr.contains("invalid_attitude:non_finite"),
            "{stderr}"
        );
    }

    // Detection by content: the same bytes without the extension.
    let renamed = dir.path().join("flight.bin");
    std::fs::copy(&tlog, &renamed).unwrap();
    let (by_content, _) = calibrate_json(&renamed, "uav-1", Some(&config));
    let (by_name, _) = calibrate_json(&tlog, "uav-1", Some(&config));
    assert_eq!(by_content["optimal"], by_name["optimal"]);

    // convert → JSONL → calibrate gives the same numbers (same bridge, same engine).
    let jsonl = dir.path().join("pass.jsonl");
    let out = boresight(&[
        OsStr::new("convert"),
        tlog.as_os_str(),
        OsStr::new("--to"),
        OsStr::new("jsonl"),
        OsStr::new("--mavlink-config"),
        config.as_os_str(),
        OsStr::new("-o"),
        jsonl.as_os_str(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let (from_jsonl, _) = calibrate_json(&jsonl, "uav-1", None);
    let [a, b] = [euler_deg(&from_jsonl), euler_deg(&by_name)];
    // JSON round trip of f64 is exact; allow for nothing but the last bit.
    assert_close("convert round trip", a, b, 1e-9);
    assert_eq!(from_jsonl["observations"]["bad_lines"], 0);

    // A tlog without the bridge config is a clear error, not a silent empty result.
    let out = boresight(&[
        OsStr::new("calibrate"),
        tlog.as_os_str(),
        OsStr::new("--vehicle"),
        OsStr::new("uav-1"),
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--mavlink-config"));
}
