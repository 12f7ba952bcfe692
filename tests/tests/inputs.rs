//! "Calibrate your own flight" as a user runs it: one simulated flight (level-pass) is
//! split the way a real exercise records it — the autopilot's streams in its own log, the
//! tracker's and the camera's in a JSONL file, the target's GNSS in its logger's track —
//! each container written by an independent Python writer (tests/scripts/*_from_jsonl.py,
//! checked there by pyulog, gpxpy, pynmea2), and
//! `boresight calibrate uav-1=flight.ulg tracker.jsonl car-1=car.gpx --vehicle uav-1` (and
//! the same with a DataFlash log, pymavlink-checked, and the target's NMEA) must give the answer of the flight's own log-format-v1 twin (within 0.001° per axis:
//! the containers round attitude to float32, ~1e-7 rad, and positions to the format's
//! decimals, far below that) and lie within 3σ of the simulator's truth.
//!
//! The same flight as one ROS 2 bag (rosbags-written) calibrates alike from the command
//! line, and a concatenation of per-vehicle logs is read once, as the interleaved log.
//!
//! Without a `.venv` holding the writers' packages the tests that need them print SKIPPED, unless
//! `BORESIGHT_REQUIRE_PEER` is set (`.ci/run` sets it), when it fails instead.

use std::ffi::OsStr;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use boresight_e2e::{boresight, calibrate_json, run, simulate, workspace};
use serde_json::Value;

/// `.venv/bin/python` if it imports every writer's package.
fn python() -> Option<PathBuf> {
    let python = workspace().join(".venv/bin/python");
    let ok = python.exists()
        && Command::new(&python)
            .args(["-c", "import pyulog, gpxpy, pynmea2, pymavlink, rosbags"])
            .status()
            .is_ok_and(|s| s.success());
    assert!(
        ok || std::env::var_os("BORESIGHT_REQUIRE_PEER").is_none(),
        "BORESIGHT_REQUIRE_PEER is set but {} has no .venv with pyulog, gpxpy, pynmea2, pymavlink and rosbags",
        workspace().display()
    );
    ok.then_some(python)
}

/// Runs one writer script (it checks its own file with the independent reader).
fn write(python: &Path, script: &str, args: &[&OsStr]) {
    let mut c = Command::new(python);
    c.arg(workspace().join("tests/scripts").join(script))
        .args(args);
    let out = run(c, Duration::from_secs(120));
    assert!(
        out.status.success(),
        "{script}: {}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The lines of `log` that `keep` accepts, as a file.
fn filtered(log: &Path, out: &Path, keep: impl Fn(&Value) -> bool) {
    let text: String = std::fs::read_to_string(log)
        .unwrap()
        .lines()
        .filter(|l| keep(&serde_json::from_str(l).unwrap()))
        .map(|l| format!("{l}\n"))
        .collect();
    std::fs::write(out, text).unwrap();
}

/// The EGM96 undulation at each of `vehicle`'s fixes in `log`, as the DataFlash writer
/// takes them (`{"<stamp_ns>": N}`: ArduPilot logs AMSL heights), written into `dir`.
fn undulations(log: &Path, vehicle: &str, dir: &Path) -> PathBuf {
    let mut undulations = serde_json::Map::new();
    for line in std::fs::read_to_string(log).unwrap().lines() {
        let v: Value = serde_json::from_str(line).unwrap();
        if v["type"] == "geo" && v["vehicle"] == vehicle {
            let n = boresight_inputs::vehicle::egm96_undulation_m(
                v["lat_deg"].as_f64().unwrap(),
                v["lon_deg"].as_f64().unwrap(),
            );
            undulations.insert(v["stamp_ns"].to_string(), Value::from(n));
        }
    }
    let path = dir.join("undulations.json");
    std::fs::write(&path, Value::Object(undulations).to_string()).unwrap();
    path
}

fn angles(v: &Value) -> [f64; 3] {
    ["yaw_deg", "pitch_deg", "roll_deg"].map(|k| v["optimal"][k].as_f64().unwrap())
}

#[test]
fn a_flight_split_into_ulog_jsonl_and_a_gnss_track_calibrates_as_its_twin() {
    let Some(python) = python() else {
        eprintln!("SKIPPED: no .venv with pyulog, gpxpy and pynmea2 (`.ci/run` makes it)");
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let log = simulate(
        &workspace().join("swarm-sim/scenarios/level-pass.toml"),
        1,
        &dir.path().join("sim"),
    );
    let truth: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("sim/truth.json")).unwrap())
            .unwrap();
    let twin = calibrate_json(&log, "uav-1");

    // The autopilot's log: uav-1's attitude, position and gimbal.
    let ulog = dir.path().join("flight.ulg");
    write(
        &python,
        "ulog_from_jsonl.py",
        &[
            log.as_os_str(),
            ulog.as_os_str(),
            OsStr::new("--vehicle"),
            OsStr::new("uav-1"),
        ],
    );
    // The target's logger, with heights above mean sea level: EGM96 at the track's
    // origin tells the writer what to subtract where it writes no geoid height.
    let first_fix = std::fs::read_to_string(&log)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str::<Value>(l).unwrap())
        .find(|v| v["type"] == "geo" && v["vehicle"] == "car-1")
        .expect("car-1 has fixes");
    let geoid_m = boresight_inputs::vehicle::egm96_undulation_m(
        first_fix["lat_deg"].as_f64().unwrap(),
        first_fix["lon_deg"].as_f64().unwrap(),
    )
    .to_string();
    let gpx = dir.path().join("car.gpx");
    let nmea = dir.path().join("car.nmea");
    for (script, out) in [("gpx_from_jsonl.py", &gpx), ("nmea_from_jsonl.py", &nmea)] {
        write(
            &python,
            script,
            &[
                log.as_os_str(),
                out.as_os_str(),
                OsStr::new("--vehicle"),
                OsStr::new("car-1"),
                OsStr::new("--geoid-m"),
                OsStr::new(&geoid_m),
            ],
        );
    }
    // The tracker's and camera's JSONL: everything else.
    let tracker = dir.path().join("tracker.jsonl");
    filtered(&log, &tracker, |v| {
        let own = v["vehicle"] == "uav-1"
            && matches!(v["type"].as_str(), Some("attitude" | "geo" | "gimbal"));
        let target = v["vehicle"] == "car-1" && v["type"] == "geo";
        !own && !target
    });
    // Nothing in a ULog says what its gimbal quaternion means: the config does.
    let config = dir.path().join("boresight.toml");
    std::fs::write(
        &config,
        "[vehicles.uav-1]\ngimbal = { type = \"joint_angles\" }\n",
    )
    .unwrap();

    for track in [&gpx, &nmea] {
        let ulog_arg = format!("uav-1={}", ulog.display());
        let track_arg = format!("car-1={}", track.display());
        let out = boresight(&[
            OsStr::new("calibrate"),
            OsStr::new(&ulog_arg),
            tracker.as_os_str(),
            OsStr::new(&track_arg),
            OsStr::new("--vehicle"),
            OsStr::new("uav-1"),
            OsStr::new("--json"),
            OsStr::new("--config"),
            config.as_os_str(),
        ]);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{}: {stderr}", track.display());
        let got: Value = serde_json::from_slice(&out.stdout).unwrap();
        eprintln!("{}: {}\n{stderr}", track.display(), got["optimal"]);
        for (k, (a, b)) in angles(&got).iter().zip(angles(&twin)).enumerate() {
            assert!(
                (a - b).abs() <= 0.001,
                "{} axis {k}: {a} from the files vs {b} from the twin",
                track.display()
            );
            let t = truth["vehicles"]["uav-1"]["mount_deg"][k].as_f64().unwrap();
            let sigma = got["optimal"]["sigma_deg"][k].as_f64().unwrap();
            assert!(
                (a - t).abs() <= 3.0 * sigma,
                "{} axis {k}: {a} vs truth {t} (σ {sigma})",
                track.display()
            );
        }
        assert_eq!(got["observations"]["used"], twin["observations"]["used"]);
    }

    // An ArduPilot flight: the DataFlash log instead of the ULog, the target's NMEA.
    let und = undulations(&log, "uav-1", dir.path());
    let bin = dir.path().join("00000042.BIN");
    write(
        &python,
        "dataflash_from_jsonl.py",
        &[
            log.as_os_str(),
            OsStr::new("uav-1"),
            bin.as_os_str(),
            OsStr::new("--undulations"),
            und.as_os_str(),
        ],
    );
    let bin_arg = format!("uav-1={}", bin.display());
    let nmea_arg = format!("car-1={}", nmea.display());
    let out = boresight(&[
        OsStr::new("calibrate"),
        OsStr::new(&bin_arg),
        tracker.as_os_str(),
        OsStr::new(&nmea_arg),
        OsStr::new("--vehicle"),
        OsStr::new("uav-1"),
        OsStr::new("--json"),
        OsStr::new("--config"),
        config.as_os_str(),
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "DataFlash: {stderr}");
    let got: Value = serde_json::from_slice(&out.stdout).unwrap();
    eprintln!("DataFlash + NMEA: {}\n{stderr}", got["optimal"]);
    for (k, (a, b)) in angles(&got).iter().zip(angles(&twin)).enumerate() {
        assert!(
            (a - b).abs() <= 0.001,
            "DataFlash axis {k}: {a} from the files vs {b} from the twin"
        );
    }

    // Without the gimbal's kind the ULog's gimbal is refused with the sentence that says
    // how to give it.
    let ulog_arg = format!("uav-1={}", ulog.display());
    let out = boresight(&[
        OsStr::new("calibrate"),
        OsStr::new(&ulog_arg),
        tracker.as_os_str(),
        OsStr::new("--vehicle"),
        OsStr::new("uav-1"),
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{stderr}");
    assert!(
        stderr.contains("[vehicles.uav-1]") && stderr.contains("joint_angles"),
        "{stderr}"
    );
}

/// A horizon-stabilised gimbal (gimbal protocol v2) on the same pass flown north-east: its attitude
/// against its own level frame G, off nominal by a known reference error E
/// (tests/scripts/horizon_from_jsonl.py, numpy, from the simulator's pod truth), logged
/// in a ULog with GIMBAL_DEVICE_FLAGS (vehicle frame, then earth frame, read "from_flags")
/// in a DataFlash MNT (YawB, the frame configured) and in a ROS 2 bag (rosbags, with the
/// flags). Calibrating the gimbal's reference vehicle (`uav-1-gimbal`) gives E within 3σ
/// from the ULogs and the DataFlash log, and the three containers agree within 0.002°
/// (float32 quaternions against float degrees).
#[test]
fn a_horizon_stabilised_gimbal_from_ulog_and_dataflash_calibrates_its_reference_error() {
    let Some(python) = python() else {
        eprintln!("SKIPPED: no .venv with pyulog and pymavlink (`.ci/run` makes it)");
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    // The pass flown on a course of 60°, so that the vehicle's heading and north differ:
    // a yaw frame read wrongly shows as a 60° error.
    let level_pass =
        std::fs::read_to_string(workspace().join("swarm-sim/scenarios/level-pass.toml")).unwrap();
    let old = "start_m = [-1800.0, 150.0, 200.0], course_deg = 0.0";
    assert!(
        level_pass.contains(old),
        "level-pass.toml changed: update this test"
    );
    let scenario = dir.path().join("level-pass-60.toml");
    std::fs::write(
        &scenario,
        level_pass.replace(
            old,
            "start_m = [-1029.9, -1483.8, 200.0], course_deg = 60.0",
        ),
    )
    .unwrap();
    let log = simulate(&scenario, 1, &dir.path().join("sim"));
    let truth: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("sim/truth.json")).unwrap())
            .unwrap();
    let pod_deg: Vec<String> = (0..3)
        .map(|k| truth["vehicles"]["uav-1"]["mount_deg"][k].to_string())
        .collect();
    let error_deg = [1.2, 0.4, -0.3];
    let error_args: Vec<String> = error_deg.iter().map(f64::to_string).collect();
    let tracker = dir.path().join("tracker.jsonl");
    filtered(&log, &tracker, |v| {
        !(v["vehicle"] == "uav-1"
            && matches!(v["type"].as_str(), Some("attitude" | "geo" | "gimbal")))
    });
    let horizon = |frame: &str| {
        let out = dir.path().join(format!("horizon-{frame}.jsonl"));
        let mut args: Vec<&OsStr> = vec![
            log.as_os_str(),
            out.as_os_str(),
            OsStr::new("--vehicle"),
            OsStr::new("uav-1"),
            OsStr::new("--yaw-frame"),
            OsStr::new(frame),
            OsStr::new("--pod-deg"),
        ];
        args.extend(pod_deg.iter().map(OsStr::new));
        args.push(OsStr::new("--error-deg"));
        args.extend(error_args.iter().map(OsStr::new));
        write(&python, "horizon_from_jsonl.py", &args);
        out
    };
    let calibrate = |file: &Path, yaw_frame: &str| -> Value {
        let config = dir.path().join(format!("boresight-{yaw_frame}.toml"));
        std::fs::write(
            &config,
            format!(
                "[vehicles.uav-1]\ngimbal = {{ type = \"horizon_stabilised\", yaw_frame = \"{yaw_frame}\" }}\n"
            ),
        )
        .unwrap();
        let arg = format!("uav-1={}", file.display());
        let out = boresight(&[
            OsStr::new("calibrate"),
            OsStr::new(&arg),
            tracker.as_os_str(),
            OsStr::new("--vehicle"),
            OsStr::new("uav-1-gimbal"),
            OsStr::new("--json"),
            OsStr::new("--config"),
            config.as_os_str(),
        ]);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{}: {stderr}", file.display());
        let got: Value = serde_json::from_slice(&out.stdout).unwrap();
        eprintln!(
            "{} ({yaw_frame}): {}\n{stderr}",
            file.display(),
            got["optimal"]
        );
        for (k, a) in angles(&got).iter().enumerate() {
            let sigma = got["optimal"]["sigma_deg"][k].as_f64().unwrap();
            assert!(
                (a - error_deg[k]).abs() <= 3.0 * sigma,
                "{} ({yaw_frame}) axis {k}: {a} vs the gimbal's error {} (σ {sigma})",
                file.display(),
                error_deg[k]
            );
        }
        got
    };

    let mut results = Vec::new();
    for (frame, flags) in [("vehicle", "32"), ("earth", "64")] {
        let ulog = dir.path().join(format!("flight-{frame}.ulg"));
        write(
            &python,
            "ulog_from_jsonl.py",
            &[
                horizon(frame).as_os_str(),
                ulog.as_os_str(),
                OsStr::new("--vehicle"),
                OsStr::new("uav-1"),
                OsStr::new("--device-flags"),
                OsStr::new(flags),
            ],
        );
        let got = calibrate(&ulog, "from_flags");
        if frame == "vehicle" {
            results.push(got);
        }
    }

    // ArduPilot logs the same gimbal in MNT; its yaw frame is configured.
    let und = undulations(&log, "uav-1", dir.path());
    let bin = dir.path().join("00000043.BIN");
    write(
        &python,
        "dataflash_from_jsonl.py",
        &[
            dir.path().join("horizon-vehicle.jsonl").as_os_str(),
            OsStr::new("uav-1"),
            bin.as_os_str(),
            OsStr::new("--undulations"),
            und.as_os_str(),
            OsStr::new("--mnt-horizon"),
        ],
    );
    results.push(calibrate(&bin, "vehicle"));

    // A companion computer's bag of the same flight (PX4's topics with the flags, the
    // camera, the tracker, the target's NavSatFix): the lever arm from the config.
    let mount = std::fs::read_to_string(&log)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str::<Value>(l).unwrap())
        .find(|v| v["type"] == "mount" && v["vehicle"] == "uav-1")
        .expect("uav-1 has a mount line");
    let bag = dir.path().join("horizon_bag");
    write(
        &python,
        "ros2bag_from_jsonl.py",
        &[
            dir.path().join("horizon-vehicle.jsonl").as_os_str(),
            bag.as_os_str(),
            OsStr::new("--vehicle"),
            OsStr::new("uav-1"),
            OsStr::new("--device-flags"),
            OsStr::new("32"),
        ],
    );
    let config = dir.path().join("boresight-bag.toml");
    std::fs::write(
        &config,
        format!(
            "[vehicles.uav-1]\ngimbal = {{ type = \"horizon_stabilised\" }}\nlever_arm_m = {}\n",
            mount["lever_arm_m"]
        ),
    )
    .unwrap();
    let out = boresight(&[
        OsStr::new("calibrate"),
        bag.as_os_str(),
        OsStr::new("--vehicle"),
        OsStr::new("uav-1-gimbal"),
        OsStr::new("--json"),
        OsStr::new("--config"),
        config.as_os_str(),
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "bag: {stderr}");
    let got: Value = serde_json::from_slice(&out.stdout).unwrap();
    eprintln!("bag (from_flags): {}\n{stderr}", got["optimal"]);
    results.push(got);

    for (name, other) in [("DataFlash log", &results[1]), ("bag", &results[2])] {
        for (k, (a, b)) in angles(&results[0]).iter().zip(angles(other)).enumerate() {
            assert!(
                (a - b).abs() <= 0.002,
                "axis {k}: {a} from the ULog vs {b} from the {name}"
            );
        }
    }
}

/// A whole flight in one ROS 2 bag as a companion computer records it (PX4's topics
/// through the uXRCE-DDS bridge, the camera's CameraInfo, the tracker's detections, the
/// target's NavSatFix), written by `rosbags` (tests/scripts/ros2bag_from_jsonl.py, its
/// own CDR serializer) with the tracker on a topic of its own name: `boresight calibrate
/// BAG --vehicle uav-1 --config boresight.toml` gives the JSONL twin's answer (within
/// 0.001° per axis: the bag rounds attitude and the gimbal to float32, ~1e-7 rad) once the
/// config names that topic in `[ros2.topics]`, and says which topic it lacks before.
#[test]
fn a_ros2_bag_from_the_command_line_calibrates_as_its_twin() {
    let Some(python) = python() else {
        eprintln!("SKIPPED: no .venv with the writers' packages (`.ci/run` makes it)");
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let log = simulate(
        &workspace().join("swarm-sim/scenarios/level-pass.toml"),
        1,
        &dir.path().join("sim"),
    );
    let twin = calibrate_json(&log, "uav-1");
    let messages: Vec<Value> = std::fs::read_to_string(&log)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let first_fix = messages
        .iter()
        .find(|v| v["type"] == "geo" && v["vehicle"] == "uav-1")
        .expect("uav-1 has fixes");
    // The bag's alt (AMSL) is the writer's ellipsoidal height less this; the reader takes
    // alt_ellipsoid, which the bag carries, so the value only has to be plausible.
    let undulation = boresight_inputs::vehicle::egm96_undulation_m(
        first_fix["lat_deg"].as_f64().unwrap(),
        first_fix["lon_deg"].as_f64().unwrap(),
    )
    .to_string();
    let bag = dir.path().join("exercise_bag");
    write(
        &python,
        "ros2bag_from_jsonl.py",
        &[
            log.as_os_str(),
            bag.as_os_str(),
            OsStr::new("--vehicle"),
            OsStr::new("uav-1"),
            OsStr::new("--undulation"),
            OsStr::new(&undulation),
            OsStr::new("--detections-topic"),
            OsStr::new("yolo/detections"),
        ],
    );
    // What no topic carries: the gimbal's kind and the lever arm (the simulator's mount
    // line), as a user writes them.
    let mount = messages
        .iter()
        .find(|v| v["type"] == "mount" && v["vehicle"] == "uav-1")
        .expect("uav-1 has a mount line");
    let vehicles = format!(
        "[vehicles.uav-1]\ngimbal = {{ type = \"joint_angles\" }}\nlever_arm_m = {}\n",
        mount["lever_arm_m"]
    );
    let calibrate = |bag: &Path, config: &Path| {
        boresight(&[
            OsStr::new("calibrate"),
            bag.as_os_str(),
            OsStr::new("--vehicle"),
            OsStr::new("uav-1"),
            OsStr::new("--json"),
            OsStr::new("--config"),
            config.as_os_str(),
        ])
    };

    // The default topics: the tracker's is not there, and the message says which.
    let plain = dir.path().join("plain.toml");
    std::fs::write(&plain, &vehicles).unwrap();
    let out = calibrate(&bag, &plain);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "calibrated with no tracks: {stderr}");
    assert!(
        stderr.contains("/uav-1/tracker/detections is not in the bag")
            && stderr.contains("[ros2.topics]"),
        "{stderr}"
    );

    // `[ros2.topics]` names it: the bag (its directory, then its .mcap file) gives the
    // twin's answer.
    let config = dir.path().join("boresight.toml");
    std::fs::write(
        &config,
        format!("{vehicles}\n[ros2.topics]\ndetections = \"yolo/detections\"\n"),
    )
    .unwrap();
    let mcap = std::fs::read_dir(&bag)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.extension().is_some_and(|e| e == "mcap"))
        .expect("the bag has its .mcap");
    for path in [&bag, &mcap] {
        let out = calibrate(path, &config);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{}: {stderr}", path.display());
        let got: Value = serde_json::from_slice(&out.stdout).unwrap();
        eprintln!("{}: {}\n{stderr}", path.display(), got["optimal"]);
        for (k, (a, b)) in angles(&got).iter().zip(angles(&twin)).enumerate() {
            assert!(
                (a - b).abs() <= 0.001,
                "{} axis {k}: {a} from the bag vs {b} from the twin",
                path.display()
            );
        }
        assert_eq!(got["observations"]["used"], twin["observations"]["used"]);
    }
}

/// Per-vehicle logs joined into one exercise file (`cat uav-*.jsonl > exercise.jsonl`):
/// `calibrate exercise.jsonl --all` reads it once, its stretches side by side and merged
/// by stamp, and gives every vehicle the answer of the interleaved log. Read in file order
/// instead, each vehicle after the first breaks the order the streaming pass needs and is
/// calibrated from a second reading (which stderr says).
#[test]
fn a_concatenated_exercise_file_is_read_once_and_answers_as_the_interleaved_log() {
    let dir = tempfile::tempdir().unwrap();
    let log = simulate(
        &workspace().join("swarm-sim/scenarios/swarm-demo.toml"),
        11,
        &dir.path().join("sim"),
    );
    let mut per_vehicle: std::collections::BTreeMap<String, String> = Default::default();
    for line in std::fs::read_to_string(&log).unwrap().lines() {
        let v: Value = serde_json::from_str(line).unwrap();
        let text = per_vehicle
            .entry(v["vehicle"].as_str().unwrap().to_string())
            .or_default();
        text.push_str(line);
        text.push('\n');
    }
    let uavs = per_vehicle.keys().filter(|k| k.starts_with("uav")).count();
    assert!(uavs >= 3, "the scenario has {uavs} UAVs");
    let joined = dir.path().join("exercise.jsonl");
    std::fs::write(&joined, per_vehicle.values().cloned().collect::<String>()).unwrap();

    let all = |path: &Path| {
        let out = boresight(&[
            OsStr::new("calibrate"),
            path.as_os_str(),
            OsStr::new("--all"),
            OsStr::new("--json"),
        ]);
        let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
        assert!(out.status.success(), "{}: {stderr}", path.display());
        let lines: Vec<Value> = String::from_utf8_lossy(&out.stdout)
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        (lines, stderr)
    };
    let (interleaved, _) = all(&log);
    let (concatenated, stderr) = all(&joined);
    assert_eq!(interleaved.len(), uavs, "one line per UAV");
    assert_eq!(
        concatenated, interleaved,
        "the joined file differs from the interleaved log"
    );
    assert!(
        !stderr.contains("second reading"),
        "the joined file was read twice: {stderr}"
    );
}
