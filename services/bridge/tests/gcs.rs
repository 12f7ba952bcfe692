//! The ground station's view of the calibration, against two independent clients: a
//! pymavlink GCS on the `--gcs` link and MAVSDK (the `mavsdk` package, its bundled C++
//! library) on the vehicle's link, as a GCS behind a MAVLink router would be. The bridge
//! runs in-process on real UDP sockets and a real zenoh session (loopback, multicast
//! off); the calibrations it serves are put on zenoh by the test, learning first, then
//! converged, with known angles. The clients judge nothing: they write what they
//! received, and this test checks it against the calibration it put.

#[path = "../../mavlink/tests/peer/venv.rs"]
mod venv;

use std::io::{BufRead, BufReader};
use std::net::{TcpListener, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use boresight_bridge::{Options, PointConfig, Settings, run};
use boresight_engine::align::SyncConfig;
use boresight_mavlink::BridgeConfig;
use boresight_schemas::Calibration;
use boresight_schemas::wire::encode;
use boresight_transport::names::Names;
use boresight_transport::zconfig::ZenohSettings;
use serde_json::Value;
use zenoh::Wait;

/// The truth the test puts: degrees, as a ground station shows them.
const YAW_DEG: f64 = 2.47;
const PITCH_DEG: f64 = -1.5;
const ROLL_DEG: f64 = 0.8;
const SIGMA_DEG: [f64; 3] = [0.02, 0.03, 0.05];
const LEARNING_SIGMA_DEG: [f64; 3] = [0.4, 0.5, 0.9];
const OBSERVATIONS: u64 = 1234;
const COMPONENT: u8 = 191;
/// Every wait is bounded by this.
const TIMEOUT: Duration = Duration::from_secs(60);

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn free_udp_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .map(|a| a.port())
        .expect("a free UDP port")
}

fn free_tcp_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .map(|a| a.port())
        .expect("a free TCP port")
}

fn calibration(vehicle: &str, converged: bool) -> Calibration {
    let sigma = if converged {
        SIGMA_DEG
    } else {
        LEARNING_SIGMA_DEG
    };
    let (y, p, r) = (
        YAW_DEG.to_radians(),
        PITCH_DEG.to_radians(),
        ROLL_DEG.to_radians(),
    );
    // R_pod_body = Rx(roll) Ry(pitch) Rz(yaw) in frame rotations (MODEL.md): the
    // transpose of nalgebra's active Rz(yaw) Ry(pitch) Rx(roll). A ground station sees
    // only the angles; the quaternion is kept consistent with them.
    let q = nalgebra::UnitQuaternion::from_euler_angles(r, p, y).inverse();
    let json = serde_json::json!({
        "vehicle": vehicle,
        "stamp_ns": 1_780_000_000_000_000_000u64,
        "pod_from_body_wxyz": [q.w, q.i, q.j, q.k],
        "yaw_rad": y, "pitch_rad": p, "roll_rad": r,
        "sigma_rad": sigma.map(f64::to_radians),
        "observations_used": OBSERVATIONS, "observations_rejected": 3,
        "observable": true, "converged": converged, "change_detected": false,
        "statistical_yaw_rad": y, "statistical_pitch_rad": p,
        "targets": [{"target": "ugv-1", "observations": OBSERVATIONS}],
    });
    serde_json::from_value(json).expect("a calibration")
}

/// A child process that is killed when the test ends, however it ends.
struct Peer {
    name: &'static str,
    child: Child,
    lines: mpsc::Receiver<String>,
}

impl Peer {
    fn spawn(name: &'static str, python: &Path, args: &[String]) -> Self {
        let mut child = Command::new(python)
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        let stdout = child.stdout.take().expect("piped stdout");
        let (tx, lines) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        Self { name, child, lines }
    }

    /// Waits (bounded) for the line `what` on the peer's stdout.
    fn wait_for(&self, what: &str, deadline: Instant) {
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(line) if line.trim() == what => return,
                Ok(_) => {}
                Err(_) => panic!("{} never said {what:?}", self.name),
            }
        }
    }

    /// Waits (bounded) for the peer to exit 0.
    fn finish(&mut self, deadline: Instant) {
        while Instant::now() < deadline {
            if let Some(status) = self.child.try_wait().expect("try_wait") {
                assert!(status.success(), "{} exited with {status}", self.name);
                return;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        panic!("{} did not finish in time", self.name);
    }
}

impl Drop for Peer {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The bridge in a thread, stopped (and joined) when dropped.
struct RunningBridge {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Drop for RunningBridge {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn f32_close(got: f64, want: f64) -> bool {
    // Float32 precision: within one unit in the last place of the f32 nearest the truth.
    let want32 = want as f32;
    (got - f64::from(want32)).abs() <= f64::from(want32.abs()) * f64::from(f32::EPSILON)
}

fn records(v: &Value, key: &str) -> Vec<Value> {
    v[key].as_array().cloned().unwrap_or_default()
}

#[test]
fn a_ground_station_reads_the_calibration_as_parameters_and_statustext() {
    let Some(python) = venv::python(&workspace()) else {
        eprintln!("SKIPPED: no .venv with pymavlink");
        return;
    };
    let has_mavsdk = Command::new(&python)
        .args(["-c", "import mavsdk"])
        .status()
        .is_ok_and(|s| s.success());
    assert!(
        has_mavsdk || std::env::var_os("BORESIGHT_REQUIRE_PEER").is_none(),
        "BORESIGHT_REQUIRE_PEER is set but .venv has no mavsdk"
    );

    let pid = std::process::id();
    // A fixed length, so the STATUSTEXT chunk boundaries are the same in every run.
    let vehicle = format!("uav-gcs{:05}", pid % 100_000);
    let root = format!("bs-gcs-test-{pid}");
    let names = Names::new(root.clone());
    let vehicle_port = free_udp_port();
    let gcs_port = free_udp_port();
    let zenoh_port = free_tcp_port();
    let dir = std::env::temp_dir().join(format!("boresight-gcs-{pid}"));
    std::fs::create_dir_all(&dir).expect("temp dir");

    // Our zenoh side: the seed the bridge connects to.
    let mut ours = ZenohSettings::loopback(vec![]);
    ours.listen = Some(vec![format!("tcp/127.0.0.1:{zenoh_port}")]);
    let session = zenoh::open(ours.to_zenoh().expect("zenoh config"))
        .wait()
        .expect("zenoh session");

    let stop = Arc::new(AtomicBool::new(false));
    let options = Options {
        link: format!("udpin:127.0.0.1:{vehicle_port}")
            .parse()
            .expect("link url"),
        gcs: Some(
            format!("udpin:127.0.0.1:{gcs_port}")
                .parse()
                .expect("gcs url"),
        ),
        vehicle: vehicle.parse().expect("vehicle id"),
        component_id: COMPONENT,
        stats_period: Duration::from_secs(5),
    };
    let settings = Settings {
        zenoh: ZenohSettings::loopback(vec![format!("tcp/127.0.0.1:{zenoh_port}")]),
        names: names.clone(),
        sync: SyncConfig::default(),
        point: PointConfig::default(),
    };
    let config: BridgeConfig = serde_json::from_value(
        serde_json::json!({"systems": [{"system_id": 1, "vehicle": vehicle}]}),
    )
    .expect("bridge config");
    let _bridge = RunningBridge {
        stop: stop.clone(),
        thread: Some(std::thread::spawn(move || {
            run(&options, &settings, config, &stop).expect("the bridge runs");
        })),
    };

    let peer_dir = workspace().join("services/bridge/tests/peer");
    let py_out = dir.join("pymavlink.json");
    let mavsdk_out = dir.join("mavsdk.json");
    let deadline = Instant::now() + TIMEOUT;
    let mut pymavlink = Peer::spawn(
        "pymavlink GCS",
        &python,
        &[
            peer_dir.join("gcs_pymavlink.py").display().to_string(),
            "--connect".into(),
            format!("udpout:127.0.0.1:{gcs_port}"),
            "--component".into(),
            COMPONENT.to_string(),
            "--sentences".into(),
            "2".into(),
            "--out".into(),
            py_out.display().to_string(),
        ],
    );
    let mut mavsdk = has_mavsdk.then(|| {
        Peer::spawn(
            "MAVSDK GCS",
            &python,
            &[
                peer_dir.join("gcs_mavsdk.py").display().to_string(),
                "--connect".into(),
                format!("udpout://127.0.0.1:{vehicle_port}"),
                "--component".into(),
                COMPONENT.to_string(),
                "--out".into(),
                mavsdk_out.display().to_string(),
            ],
        )
    });
    // Both ground stations hear the component before the state changes, so both get
    // every STATUSTEXT.
    pymavlink.wait_for("ready", deadline);
    if let Some(m) = &mavsdk {
        m.wait_for("ready", deadline);
    }

    // Learning for 1.5 s, then converged; put repeatedly, as a calibrator does.
    let key = names.calibration(&vehicle.parse().expect("vehicle id"));
    let learning = encode(&calibration(&vehicle, false)).expect("encode");
    let converged = encode(&calibration(&vehicle, true)).expect("encode");
    let started = Instant::now();
    let done = |p: &mut Peer| p.child.try_wait().ok().flatten().is_some();
    while Instant::now() < deadline && !(done(&mut pymavlink) && mavsdk.as_mut().is_none_or(done)) {
        let bytes = if started.elapsed() < Duration::from_millis(1500) {
            learning.clone()
        } else {
            converged.clone()
        };
        session.put(key.clone(), bytes).wait().expect("put");
        std::thread::sleep(Duration::from_millis(300));
    }
    pymavlink.finish(deadline);
    if let Some(m) = mavsdk.as_mut() {
        m.finish(deadline);
    }

    let converged_sentence = format!(
        "boresight {vehicle}: converged, yaw {YAW_DEG:.2} ±{:.2}°, pitch {PITCH_DEG:.2} ±{:.2}°, roll {ROLL_DEG:.2} ±{:.2}°, {OBSERVATIONS} obs",
        SIGMA_DEG[0], SIGMA_DEG[1], SIGMA_DEG[2]
    );
    let learning_sentence = format!(
        "boresight {vehicle}: learning, yaw {YAW_DEG:.2} ±{:.2}°, pitch {PITCH_DEG:.2} ±{:.2}°, roll {ROLL_DEG:.2} ±{:.2}°, {OBSERVATIONS} obs",
        LEARNING_SIGMA_DEG[0], LEARNING_SIGMA_DEG[1], LEARNING_SIGMA_DEG[2]
    );

    // With this name the converged sentence's chunk boundaries fall between ASCII
    // characters, so even a receiver that decodes each chunk alone (MAVSDK's
    // MAVLink-direct JSON) gets it whole; the learning one is cut inside "°" at byte 50,
    // which only a receiver joining the bytes first (the pymavlink GCS) gets right.
    assert!(converged_sentence.is_char_boundary(50) && converged_sentence.is_char_boundary(100));
    assert!(!learning_sentence.is_char_boundary(50));

    // ---- pymavlink
    let py: Value =
        serde_json::from_slice(&std::fs::read(&py_out).expect("pymavlink output")).expect("json");
    let sentences = records(&py, "sentences");
    assert_eq!(sentences.len(), 2, "{sentences:?}");
    assert_eq!(sentences[0]["text"], learning_sentence.as_str());
    assert_eq!(sentences[0]["severity"], 5, "NOTICE while learning");
    assert_eq!(sentences[1]["text"], converged_sentence.as_str());
    assert_eq!(sentences[1]["severity"], 6, "INFO when converged");
    for s in &sentences {
        // Longer than one 50-byte field: MAVLink 2 chunks with a non-zero id.
        assert!(s["id"].as_u64().unwrap_or(0) > 0, "{s}");
        assert_eq!(
            s["chunks"].as_u64(),
            Some(s["text"].as_str().unwrap_or("").len() as u64 / 50 + 1)
        );
    }

    let list = records(&py, "list");
    let ids = [
        "BS_YAW",
        "BS_PITCH",
        "BS_ROLL",
        "BS_SIG_YAW",
        "BS_SIG_PITCH",
        "BS_SIG_ROLL",
        "BS_NOBS",
        "BS_STATE",
    ];
    assert_eq!(list.len(), 8, "{list:?}");
    let reals = [
        YAW_DEG,
        PITCH_DEG,
        ROLL_DEG,
        SIGMA_DEG[0],
        SIGMA_DEG[1],
        SIGMA_DEG[2],
    ];
    for (i, p) in list.iter().enumerate() {
        assert_eq!(p["id"], ids[i]);
        assert_eq!(p["index"], i);
        assert_eq!(p["count"], 8);
        if i < 6 {
            assert_eq!(p["type"], 9, "REAL32: {p}");
            let got = p["as_float"].as_f64().unwrap_or(f64::NAN);
            assert!(
                f32_close(got, reals[i]),
                "{}: {got} vs {}",
                ids[i],
                reals[i]
            );
        } else {
            assert_eq!(p["type"], 6, "INT32: {p}");
        }
    }
    // Bytewise: the float field's bytes are the integer's little-endian bytes.
    assert_eq!(list[6]["as_int32"], OBSERVATIONS);
    assert_eq!(list[7]["as_int32"], 3);
    assert_eq!(list[7]["value_le_hex"], "03000000");

    let one = |key: &str| {
        let r = records(&py, key);
        assert_eq!(r.len(), 1, "{key}: {r:?}");
        r[0].clone()
    };
    assert_eq!(one("read_by_id")["id"], "BS_PITCH");
    assert_eq!(one("read_by_index")["id"], "BS_STATE");
    let set = one("set");
    assert_eq!(set["id"], "BS_YAW");
    assert!(
        f32_close(set["as_float"].as_f64().unwrap_or(f64::NAN), YAW_DEG),
        "PARAM_SET answered with the unchanged value: {set}"
    );
    for refused in ["out_of_range", "unknown_id", "other_component"] {
        assert!(
            records(&py, refused).is_empty(),
            "{refused}: {:?}",
            py[refused]
        );
    }
    assert_eq!(one("after_noise")["id"], "BS_ROLL");
    assert_eq!(one("broadcast")["id"], "BS_STATE");
    // PARAM_ERROR: READ_ONLY (5) for the set, DOES_NOT_EXIST (1) for the index and the id.
    let errors: Vec<(String, i64)> = records(&py, "param_errors")
        .iter()
        .map(|e| {
            (
                e["id"].as_str().unwrap_or("").to_string(),
                e["error"].as_i64().unwrap_or(-1),
            )
        })
        .collect();
    assert!(errors.contains(&("BS_YAW".into(), 5)), "{errors:?}");
    assert!(errors.contains(&("BS_NOPE".into(), 1)), "{errors:?}");
    assert!(
        errors.iter().filter(|e| e.1 == 1).count() >= 2,
        "{errors:?}"
    );

    let yaws: Vec<(f64, f64)> = records(&py, "named")
        .iter()
        .filter(|n| n["name"] == "BS_YAW")
        .map(|n| {
            (
                n["t"].as_f64().unwrap_or(0.0),
                n["value"].as_f64().unwrap_or(f64::NAN),
            )
        })
        .collect();
    assert!(yaws.len() >= 3, "NAMED_VALUE_FLOAT at 1 Hz: {yaws:?}");
    assert!(yaws.iter().all(|&(_, v)| f32_close(v, YAW_DEG)), "{yaws:?}");
    for pair in yaws.windows(2) {
        let dt = pair[1].0 - pair[0].0;
        assert!((0.7..1.3).contains(&dt), "1 Hz: {dt} s between two");
    }

    // ---- MAVSDK
    if mavsdk.is_some() {
        let m: Value = serde_json::from_slice(&std::fs::read(&mavsdk_out).expect("mavsdk output"))
            .expect("json");
        assert!(
            m["errors"].as_object().is_none_or(|e| e.is_empty()),
            "MAVSDK: {}",
            m["errors"]
        );
        // Without select_component MAVSDK asks the autopilot, which is not there.
        assert!(m["before_select"].is_string(), "{}", m["before_select"]);
        assert!(
            ["SUCCESS", "UNKNOWN"].contains(&m["select_component"].as_str().unwrap_or("")),
            "{}",
            m["select_component"]
        );
        for (name, want) in [
            ("BS_YAW", YAW_DEG),
            ("BS_PITCH", PITCH_DEG),
            ("BS_ROLL", ROLL_DEG),
        ] {
            let got = m["params"][name].as_f64().unwrap_or(f64::NAN);
            assert!(f32_close(got, want), "MAVSDK {name}: {got} vs {want}");
        }
        assert_eq!(m["params"]["BS_STATE"], 3);
        assert_eq!(m["params"]["BS_NOBS"], OBSERVATIONS);
        let chunks = records(&m, "chunks");
        assert!(!chunks.is_empty(), "MAVLink direct saw no STATUSTEXT");
        assert!(
            chunks
                .iter()
                .all(|c| c["component_id"] == COMPONENT && c["system_id"] == 1),
            "{chunks:?}"
        );
        let sentences: Vec<&str> = m["sentences"]
            .as_array()
            .map(|a| a.iter().filter_map(Value::as_str).collect())
            .unwrap_or_default();
        assert!(
            sentences.contains(&converged_sentence.as_str()),
            "MAVSDK reassembled {sentences:?}"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}
