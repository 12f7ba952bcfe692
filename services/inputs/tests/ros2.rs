//! A simulated flight written as a ROS 2 bag by an independent writer (Python `rosbags`:
//! its own MCAP writer and CDR serializer, px4_msgs and vision_msgs registered from their
//! `.msg` text), checked by rosbags' reader, then read by this crate: the messages equal
//! the log-format-v1 twin's and the calibration agrees with the twin's and with the truth.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use boresight_engine::calibrate::{CalibrationConfig, calibrate_messages};
use boresight_engine::wahba::Prior;
use boresight_inputs::ros2::{Topics, open_bag};
use boresight_inputs::source::Record;
use boresight_inputs::vehicle::{GimbalKind, VehicleSettings, egm96_undulation_m};
use boresight_schemas::{Message, VehicleId};

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// `.venv/bin/python` of the workspace if it imports rosbags; `None` skips the test, unless
/// `BORESIGHT_REQUIRE_PEER` is set (as `.ci/run` does): then it fails.
fn python() -> Option<PathBuf> {
    let python = workspace().join(".venv/bin/python");
    let ok = python.exists()
        && Command::new(&python)
            .args(["-c", "import rosbags"])
            .status()
            .is_ok_and(|s| s.success());
    assert!(
        ok || std::env::var_os("BORESIGHT_REQUIRE_PEER").is_none(),
        "BORESIGHT_REQUIRE_PEER is set but the workspace has no .venv with rosbags"
    );
    ok.then_some(python)
}

fn flight() -> swarm_sim::SimOutput {
    let path = workspace().join("swarm-sim/scenarios/level-pass.toml");
    let mut scenario =
        swarm_sim::Scenario::from_toml(&std::fs::read_to_string(path).unwrap()).unwrap();
    scenario.duration_s = 30.0;
    swarm_sim::simulate(&scenario, 7).unwrap()
}

fn id(s: &str) -> VehicleId {
    VehicleId::new(s).unwrap()
}

fn by_kind(messages: &[Message]) -> BTreeMap<(&'static str, String), Vec<Message>> {
    let mut out: BTreeMap<_, Vec<Message>> = BTreeMap::new();
    for m in messages {
        out.entry((m.kind().as_str(), m.vehicle().to_string()))
            .or_default()
            .push(m.clone());
    }
    for v in out.values_mut() {
        v.sort_by_key(Message::stamp_ns);
    }
    out
}

fn close(a: f64, b: f64, tol: f64, what: &str) {
    assert!((a - b).abs() <= tol, "{what}: {a} vs {b} (tolerance {tol})");
}

/// One bag message against its twin. Tolerances: PX4 stamps are whole µs on the
/// autopilot's clock (the writer floors ns to µs, the GPS pairs are exact µs), so 1 µs;
/// header stamps are ns, exact. Quaternions are float32: 3-2-1 angles within 2e-6 rad.
/// Heights from float32 `alt_ellipsoid` at ~700 m: 1e-4 m; eph/epv and velocities float32.
fn same(bag: &Message, twin: &Message) {
    let stamp_tol = match bag {
        Message::Attitude(_) | Message::Gimbal(_) => 1_000,
        Message::Geo(g) if g.vehicle.as_str() == "uav-1" => 1_000,
        _ => 0,
    };
    // The first camera_info applies from the start (stamp 0), the twin's camera from its
    // first stamp: the same camera for every frame.
    let from_start = matches!(bag, Message::Camera(_)) && bag.stamp_ns() == 0;
    assert!(
        from_start || bag.stamp_ns().abs_diff(twin.stamp_ns()) <= stamp_tol,
        "stamp {bag:?} vs {twin:?}"
    );
    match (bag, twin) {
        (Message::Attitude(a), Message::Attitude(b)) => {
            close(a.yaw_rad, b.yaw_rad, 2e-6, "yaw");
            close(a.pitch_rad, b.pitch_rad, 2e-6, "pitch");
            close(a.roll_rad, b.roll_rad, 2e-6, "roll");
        }
        (Message::Gimbal(a), Message::Gimbal(b)) => {
            close(a.yaw_rad, b.yaw_rad, 2e-6, "gimbal yaw");
            close(a.pitch_rad, b.pitch_rad, 2e-6, "gimbal pitch");
            close(a.roll_rad, b.roll_rad, 2e-6, "gimbal roll");
        }
        (Message::Geo(a), Message::Geo(b)) => {
            assert_eq!((a.lat_deg, a.lon_deg), (b.lat_deg, b.lon_deg));
            close(a.alt_m, b.alt_m, 1e-4, "alt");
            let opt = |x: Option<f64>, y: Option<f64>, what| match (x, y) {
                (Some(x), Some(y)) => close(x, y, 1e-5 * y.abs().max(1.0), what),
                (x, y) => assert_eq!(x, y, "{what}"),
            };
            opt(a.h_acc_m, b.h_acc_m, "h_acc");
            opt(a.v_acc_m, b.v_acc_m, "v_acc");
            match (a.vel_ned_mps, b.vel_ned_mps) {
                (Some(x), Some(y)) => (0..3).for_each(|k| close(x[k], y[k], 1e-5, "vel")),
                (x, y) => assert_eq!(x, y, "vel"),
            }
        }
        (Message::Track(a), Message::Track(b)) => {
            assert_eq!((&a.target, a.pixel), (&b.target, b.pixel));
        }
        (Message::Camera(a), Message::Camera(b)) => {
            close(a.focal_length_m, b.focal_length_m, 0.0, "f");
            for k in 0..2 {
                close(a.pixel_pitch_m[k], b.pixel_pitch_m[k], 1e-15, "pitch");
            }
            assert_eq!(a.resolution_px, b.resolution_px);
            assert_eq!(a.principal_point_px, b.principal_point_px);
        }
        other => panic!("kinds differ: {other:?}"),
    }
}

#[test]
fn a_rosbags_bag_reads_as_its_jsonl_twin_and_calibrates_alike() {
    let Some(python) = python() else {
        eprintln!("skipped: no .venv with rosbags in the workspace");
        return;
    };
    let sim = flight();
    let twin = sim.messages.clone();
    let dir = tempfile::tempdir().unwrap();
    let jsonl = dir.path().join("flight.jsonl");
    let text: String = twin
        .iter()
        .map(|m| boresight_schemas::jsonl::to_line(m).unwrap() + "\n")
        .collect();
    std::fs::write(&jsonl, text).unwrap();
    let bag_dir = dir.path().join("flight_bag");
    let undulation = egm96_undulation_m(31.46, 104.68);
    let out = Command::new(&python)
        .arg(workspace().join("tests/scripts/ros2bag_from_jsonl.py"))
        .arg(&jsonl)
        .arg(&bag_dir)
        .args([
            "--vehicle",
            "uav-1",
            "--undulation",
            &undulation.to_string(),
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "writer failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    println!(
        "rosbags read back: {}",
        String::from_utf8_lossy(&out.stdout)
    );
    if let Some(keep) = std::env::var_os("BORESIGHT_KEEP_BAG") {
        // For the throughput measurement (docs/inputs/ros2.md): the bag of this flight.
        let keep = PathBuf::from(keep);
        std::fs::create_dir_all(&keep).unwrap();
        for f in std::fs::read_dir(&bag_dir).unwrap() {
            let f = f.unwrap().path();
            std::fs::copy(&f, keep.join(f.file_name().unwrap())).unwrap();
        }
    }

    let twin_camera = twin
        .iter()
        .find_map(|m| match m {
            Message::Camera(c) if c.vehicle.as_str() == "uav-1" => Some(c.clone()),
            _ => None,
        })
        .unwrap();
    let settings = |v: &VehicleId| VehicleSettings {
        gimbal: (v.as_str() == "uav-1").then_some(GimbalKind::JointAngles),
        focal_length_m: Some(twin_camera.focal_length_m),
        ..Default::default()
    };
    let mut reader = open_bag(&bag_dir, &settings, &Topics::default(), None).unwrap();
    let mut bag = Vec::new();
    for r in reader.by_ref() {
        match r {
            Record::Message(m) => bag.push(m),
            Record::Bad(b) => panic!("bad record: {b:?}"),
            Record::Horizon(h) => panic!("joint angles give no horizon samples: {h:?}"),
        }
    }
    let summary = reader.summary();
    println!("{summary:#?}");
    assert!(summary.stopped_early.is_none());
    assert!(summary.bad.is_empty());
    assert!(
        summary.clock.as_deref().unwrap().contains("SensorGps"),
        "{:?}",
        summary.clock
    );
    for m in &bag {
        m.validate().unwrap();
    }

    // Every stream the bag carries equals the twin's (mount is not a bag topic).
    let got = by_kind(&bag);
    let want: BTreeMap<_, _> = by_kind(&twin)
        .into_iter()
        .filter(|((kind, _), _)| *kind != "mount")
        .collect();
    assert_eq!(
        got.keys().collect::<Vec<_>>(),
        want.keys().collect::<Vec<_>>()
    );
    for (key, twin_list) in &want {
        let bag_list = &got[key];
        assert_eq!(bag_list.len(), twin_list.len(), "{key:?}");
        for (b, t) in bag_list.iter().zip(twin_list) {
            same(b, t);
        }
    }

    // The calibration of the bag (with the twin's mount, which a bag does not carry)
    // against the twin's, and against the truth.
    let uav = id("uav-1");
    let mount = twin
        .iter()
        .filter(|m| matches!(m, Message::Mount(_)))
        .cloned();
    let from_bag: Vec<Message> = bag.iter().cloned().chain(mount).collect();
    let config = CalibrationConfig::default();
    let prior = Prior::default();
    let a = calibrate_messages(&from_bag, &uav, &config, &prior).unwrap();
    let b = calibrate_messages(&twin, &uav, &config, &prior).unwrap();
    let ea = a.optimal.euler;
    let eb = b.optimal.euler;
    let truth = sim.truth.vehicles["uav-1"].mount_deg;
    for (k, (x, y)) in [
        (ea.yaw_rad, eb.yaw_rad),
        (ea.pitch_rad, eb.pitch_rad),
        (ea.roll_rad, eb.roll_rad),
    ]
    .into_iter()
    .enumerate()
    {
        let diff_deg = (x - y).to_degrees().abs();
        assert!(
            diff_deg < 0.001,
            "axis {k}: bag and twin differ by {diff_deg}°"
        );
        let sigma = a.optimal.sigma_rad[k];
        let err = (x - truth[k].to_radians()).abs();
        assert!(
            err <= 3.0 * sigma,
            "axis {k}: {}° off the truth, σ {}°",
            err.to_degrees(),
            sigma.to_degrees()
        );
    }
    assert_eq!(a.used, b.used);
}

/// Throughput and memory of reading + mapping a large bag: `BORESIGHT_PERF_BAG=<bag>
/// cargo test --release -p boresight-inputs --test ros2 -- --ignored --nocapture`.
#[test]
#[ignore = "a measurement on a bag given by BORESIGHT_PERF_BAG"]
fn throughput_of_a_large_bag() {
    let Some(path) = std::env::var_os("BORESIGHT_PERF_BAG") else {
        return;
    };
    let settings = |_: &VehicleId| VehicleSettings {
        gimbal: Some(GimbalKind::JointAngles),
        ..Default::default()
    };
    let start = std::time::Instant::now();
    let mut reader = open_bag(Path::new(&path), &settings, &Topics::default(), None).unwrap();
    let mut n = 0u64;
    for r in reader.by_ref() {
        if matches!(r, Record::Message(_)) {
            n += 1;
        }
    }
    let s = start.elapsed().as_secs_f64();
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let rss = status
        .lines()
        .find(|l| l.starts_with("VmHWM"))
        .unwrap_or("");
    println!(
        "{n} messages in {s:.2} s: {:.2} M messages/s (both passes); {rss}; {:?}",
        n as f64 / s / 1e6,
        reader.summary().bad
    );
}
