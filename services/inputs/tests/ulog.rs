//! A simulated flight written as a PX4 ULog by an independent writer
//! (tests/scripts/ulog_from_jsonl.py, checked there by pyulog's parser), read back by
//! `boresight_inputs::ulog`: the messages match the log-format-v1 twin, and the flight
//! calibrates like its twin and within 3σ of the truth.
//!
//! Needs `<workspace>/.venv/bin/python` with pyulog; skipped without it, unless
//! `BORESIGHT_REQUIRE_PEER` is set (`.ci/run`), where it fails.

use std::path::{Path, PathBuf};
use std::process::Command;

use boresight_engine::calibrate::{CalibrationConfig, CalibrationReport, calibrate_messages};
use boresight_engine::wahba::Prior;
use boresight_inputs::source::{Record, Summary};
use boresight_inputs::ulog;
use boresight_inputs::vehicle::{self, GimbalKind, ReadOptions, VehicleSettings};
use boresight_schemas::{Message, VehicleId};

/// GNSS − boot of the written log, ns: whole µs, as ULog stamps are.
const BOOT_OFFSET_NS: u64 = 1_780_000_000_000_000_000 - 37_000_000;

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn python() -> Option<PathBuf> {
    let python = workspace().join(".venv/bin/python");
    let ok = python.exists()
        && Command::new(&python)
            .args(["-c", "import pyulog, numpy"])
            .status()
            .is_ok_and(|s| s.success());
    assert!(
        ok || std::env::var_os("BORESIGHT_REQUIRE_PEER").is_none(),
        "BORESIGHT_REQUIRE_PEER is set but {} has no .venv with pyulog",
        workspace().display()
    );
    ok.then_some(python)
}

fn flight() -> swarm_sim::SimOutput {
    let path = workspace().join("swarm-sim/scenarios/level-pass.toml");
    let text = std::fs::read_to_string(path).unwrap();
    // A shorter pass keeps the test fast; the target stays in view throughout.
    let text = text.replace("duration_s = 60.0", "duration_s = 30.0");
    let scenario = swarm_sim::Scenario::from_toml(&text).unwrap();
    swarm_sim::simulate(&scenario, 7).unwrap()
}

/// Runs the writer; returns what pyulog read (the script asserts its values).
fn write_ulog(python: &Path, jsonl: &Path, ulg: &Path, extra: &[String]) -> serde_json::Value {
    let out = Command::new(python)
        .arg(workspace().join("tests/scripts/ulog_from_jsonl.py"))
        .arg(jsonl)
        .arg(ulg)
        .args([
            "--vehicle",
            "uav-1",
            "--boot-offset-ns",
            &BOOT_OFFSET_NS.to_string(),
        ])
        .args(extra)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "writer failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn read(ulg: &Path, settings: VehicleSettings) -> (Vec<Message>, Summary) {
    let options = ReadOptions {
        vehicle: VehicleId::new("uav-1").unwrap(),
        settings,
        clock_offset_ns: None,
    };
    let mut reader = ulog::open(ulg, &options).unwrap();
    let mut messages = Vec::new();
    for record in &mut reader {
        match record {
            Record::Message(m) => messages.push(m),
            Record::Bad(b) => panic!("bad record: {b:?}"),
            Record::Horizon(h) => panic!("joint angles give no horizon samples: {h:?}"),
        }
    }
    (messages, reader.summary().clone())
}

fn joint() -> VehicleSettings {
    VehicleSettings {
        gimbal: Some(GimbalKind::JointAngles),
        ..VehicleSettings::default()
    }
}

fn of_kind<'a>(messages: &'a [Message], vehicle: &str, kind: &str) -> Vec<&'a Message> {
    let mut v: Vec<&Message> = messages
        .iter()
        .filter(|m| m.vehicle().as_str() == vehicle && m.kind().as_str() == kind)
        .collect();
    v.sort_by_key(|m| m.stamp_ns());
    v
}

/// ULog stamps are whole µs of the boot clock: the boot offset is whole µs too, so a
/// stamp comes back as the twin's floored to the µs.
const STAMP_TOL_NS: u64 = 999;
/// A float32 quaternion component carries 2⁻²⁴ relative error; the 3-2-1 angles from it
/// are within a few 1e-7 rad away from gimbal lock (the pass flies near level).
const ANGLE_TOL_RAD: f64 = 2e-6;
/// A float32 height of ~700 m is within 2⁻²⁴·1024 m ≈ 6e-5 m.
const HEIGHT_TOL_M: f64 = 1e-4;

fn angles(m: &Message) -> [f64; 3] {
    match m {
        Message::Attitude(a) => [a.yaw_rad, a.pitch_rad, a.roll_rad],
        Message::Gimbal(g) => [g.yaw_rad, g.pitch_rad, g.roll_rad],
        other => panic!("{other:?}"),
    }
}

fn wrap(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
}

fn calibrate(messages: &[Message]) -> CalibrationReport {
    let vehicle = VehicleId::new("uav-1").unwrap();
    calibrate_messages(
        messages,
        &vehicle,
        &CalibrationConfig::default(),
        &Prior::default(),
    )
    .unwrap()
}

fn write_jsonl(path: &Path, messages: &[&Message]) {
    let lines: Vec<String> = messages
        .iter()
        .map(|m| boresight_schemas::jsonl::to_line(m).unwrap())
        .collect();
    std::fs::write(path, lines.join("\n") + "\n").unwrap();
}

#[test]
fn a_simulated_flight_in_a_ulog_reads_and_calibrates_like_its_jsonl_twin() {
    let Some(python) = python() else {
        eprintln!("skipped: no .venv with pyulog");
        return;
    };
    let sim = flight();
    let dir = tempfile::tempdir().unwrap();
    let jsonl = dir.path().join("twin.jsonl");
    write_jsonl(&jsonl, &sim.messages.iter().collect::<Vec<_>>());
    let ulg = dir.path().join("uav-1.ulg");
    let pyulog = write_ulog(&python, &jsonl, &ulg, &[]);

    let (read_back, summary) = read(&ulg, joint());
    for m in &read_back {
        m.validate().unwrap();
    }
    // pyulog and this reader count the same messages, which are the twin's.
    for kind in ["attitude", "geo", "gimbal"] {
        let twin = of_kind(&sim.messages, "uav-1", kind);
        let ours = of_kind(&read_back, "uav-1", kind);
        assert_eq!(pyulog[kind].as_u64(), Some(twin.len() as u64), "{kind}");
        assert_eq!(ours.len(), twin.len(), "{kind}");
        assert!(!ours.is_empty(), "{kind}");
        for (o, t) in ours.iter().zip(&twin) {
            let lag = t.stamp_ns().checked_sub(o.stamp_ns());
            assert!(
                lag.is_some_and(|l| l <= STAMP_TOL_NS),
                "{kind}: {o:?} vs {t:?}"
            );
            match (o, t) {
                (Message::Geo(o), Message::Geo(t)) => {
                    assert_eq!((o.lat_deg, o.lon_deg), (t.lat_deg, t.lon_deg));
                    assert!((o.alt_m - t.alt_m).abs() <= HEIGHT_TOL_M, "{o:?} vs {t:?}");
                    // float32 accuracies and velocities: 2⁻²⁴ relative.
                    let close = |a: Option<f64>, b: Option<f64>| match (a, b) {
                        (Some(a), Some(b)) => (a - b).abs() <= 1e-6 * (1.0 + b.abs()),
                        (a, b) => a.is_none() && b.is_none(),
                    };
                    assert!(close(o.h_acc_m, t.h_acc_m) && close(o.v_acc_m, t.v_acc_m));
                    let (ov, tv) = (o.vel_ned_mps.unwrap(), t.vel_ned_mps.unwrap());
                    assert!(ov.iter().zip(tv).all(|(a, b)| (a - b).abs() <= 1e-5));
                }
                _ => {
                    let (a, b) = (angles(o), angles(t));
                    for axis in 0..3 {
                        assert!(
                            wrap(a[axis] - b[axis]).abs() <= ANGLE_TOL_RAD,
                            "{kind} axis {axis}: {a:?} vs {b:?}"
                        );
                    }
                }
            }
        }
    }
    assert_eq!(pyulog["dropouts_ms"], serde_json::json!([120]));
    assert!(
        summary
            .notes
            .iter()
            .any(|n| n.contains("1 logging dropouts, 120 ms")),
        "{:?}",
        summary.notes
    );
    assert!(
        summary
            .clock
            .as_deref()
            .is_some_and(|c| c.contains("sensor_gps instance 0")),
        "{:?}",
        summary.clock
    );
    assert_eq!(
        summary.ignored.get("sensor_gps (instance 1)").copied(),
        pyulog["gps"][1].as_u64()
    );

    // The same flight with the ULog's streams in place of the twin's.
    let mut from_ulog: Vec<Message> = sim
        .messages
        .iter()
        .filter(|m| {
            m.vehicle().as_str() != "uav-1"
                || !matches!(
                    m,
                    Message::Attitude(_) | Message::Geo(_) | Message::Gimbal(_)
                )
        })
        .cloned()
        .collect();
    from_ulog.extend(read_back.iter().cloned());
    let twin = calibrate(&sim.messages);
    let ours = calibrate(&from_ulog);
    let e = |r: &CalibrationReport| {
        let e = r.optimal.euler;
        [e.yaw_rad, e.pitch_rad, e.roll_rad].map(f64::to_degrees)
    };
    let truth = sim.truth.vehicles["uav-1"].mount_deg;
    for (axis, (a, b)) in e(&ours).into_iter().zip(e(&twin)).enumerate() {
        assert!((a - b).abs() < 0.001, "axis {axis}: ulog {a}° vs twin {b}°");
        let sigma = ours.optimal.sigma_rad[axis].to_degrees();
        assert!(
            (a - truth[axis]).abs() <= 3.0 * sigma,
            "axis {axis}: {a}° vs truth {}° (σ {sigma}°)",
            truth[axis]
        );
    }

    // The configured GPS instance gives the clock: instance 1's receiver is 2 s off.
    let (shifted, _) = read(
        &ulg,
        VehicleSettings {
            gps_instance: 1,
            ..joint()
        },
    );
    assert_eq!(shifted.len(), read_back.len());
    assert!(
        shifted
            .iter()
            .zip(&read_back)
            .all(|(s, r)| s.stamp_ns() == r.stamp_ns() + 2_000_000_000)
    );
}

#[test]
fn without_alt_ellipsoid_heights_go_through_egm96() {
    let Some(python) = python() else {
        eprintln!("skipped: no .venv with pyulog");
        return;
    };
    let sim = flight();
    let dir = tempfile::tempdir().unwrap();
    let jsonl = dir.path().join("twin.jsonl");
    write_jsonl(&jsonl, &sim.messages.iter().collect::<Vec<_>>());
    let twin = of_kind(&sim.messages, "uav-1", "geo");
    let ulg = dir.path().join("uav-1.ulg");
    // The writer's AMSL heights take one undulation, the origin's: the reader's EGM96 at
    // each fix differs from it by the geoid's slope over the pass, which bounds the error.
    let n0 = vehicle::egm96_undulation_m(31.46, 104.68);
    write_ulog(
        &python,
        &jsonl,
        &ulg,
        &[
            "--no-alt-ellipsoid".into(),
            "--undulation-m".into(),
            n0.to_string(),
        ],
    );
    let (read_back, summary) = read(&ulg, joint());
    assert!(summary.notes.iter().any(|n| n.contains("no alt_ellipsoid")));
    let read_back = of_kind(&read_back, "uav-1", "geo");
    assert_eq!(read_back.len(), twin.len());
    for (o, t) in read_back.iter().zip(twin) {
        let (Message::Geo(o), Message::Geo(t)) = (o, t) else {
            panic!("{o:?}")
        };
        let slope = (vehicle::egm96_undulation_m(t.lat_deg, t.lon_deg) - n0).abs();
        assert!(slope < 0.5, "the pass is short: {slope} m");
        assert!(
            (o.alt_m - t.alt_m).abs() <= slope + HEIGHT_TOL_M,
            "{} vs {} (slope {slope})",
            o.alt_m,
            t.alt_m
        );
    }
}

/// Throughput and memory on a large log (`cargo test --release -p boresight-inputs --test
/// ulog -- --ignored --nocapture throughput`): data messages read and mapped per second,
/// both passes counted, and the peak RSS.
#[test]
#[ignore = "a measurement: run in release mode"]
fn throughput() {
    use std::io::Write;
    fn message(out: &mut impl Write, kind: u8, body: &[u8]) {
        out.write_all(&u16::try_from(body.len()).unwrap().to_le_bytes())
            .unwrap();
        out.write_all(&[kind]).unwrap();
        out.write_all(body).unwrap();
    }
    let n: u64 = std::env::var("ULOG_MESSAGES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(4_000_000);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("big.ulg");
    {
        let mut out = std::io::BufWriter::new(std::fs::File::create(&path).unwrap());
        let mut head = ulog::MAGIC.to_vec();
        head.push(1);
        head.extend_from_slice(&0u64.to_le_bytes());
        out.write_all(&head).unwrap();
        for def in [
            "vehicle_attitude:uint64_t timestamp;uint64_t timestamp_sample;float[4] q;float[4] delta_q_reset;uint8_t quat_reset_counter;uint8_t[7] _padding0;",
            "vehicle_global_position:uint64_t timestamp;uint64_t timestamp_sample;double lat;double lon;float alt;float alt_ellipsoid;float eph;float epv;",
            "gimbal_device_attitude_status:uint64_t timestamp;uint16_t device_flags;uint8_t[2] _padding0;float[4] q;uint32_t failure_flags;",
            "sensor_gps:uint64_t timestamp;uint64_t time_utc_usec;",
        ] {
            message(&mut out, b'F', def.as_bytes());
        }
        for (id, name) in [
            "vehicle_attitude",
            "vehicle_global_position",
            "gimbal_device_attitude_status",
            "sensor_gps",
        ]
        .into_iter()
        .enumerate()
        {
            let mut body = vec![0, u8::try_from(id).unwrap(), 0];
            body.extend_from_slice(name.as_bytes());
            message(&mut out, b'A', &body);
        }
        let q = [0.99f32, 0.01, 0.1, 0.05];
        for k in 0..n {
            let t = 1_000_000 + k * 1_000; // 1 kHz of messages
            let mut d = Vec::with_capacity(64);
            let id: u16 = match k % 20 {
                0 => 3,
                1 => 1,
                k if k % 2 == 0 => 0,
                _ => 2,
            };
            d.extend_from_slice(&id.to_le_bytes());
            d.extend_from_slice(&t.to_le_bytes());
            match id {
                0 => {
                    d.extend_from_slice(&t.to_le_bytes());
                    for c in q.into_iter().chain([1.0, 0.0, 0.0, 0.0]) {
                        d.extend_from_slice(&c.to_le_bytes());
                    }
                    d.push(0);
                }
                1 => {
                    d.extend_from_slice(&t.to_le_bytes());
                    for v in [31.46f64, 104.68] {
                        d.extend_from_slice(&v.to_le_bytes());
                    }
                    for v in [700.0f32, 730.0, 1.0, 2.0] {
                        d.extend_from_slice(&v.to_le_bytes());
                    }
                }
                2 => {
                    d.extend_from_slice(&[0; 4]);
                    for c in q {
                        d.extend_from_slice(&c.to_le_bytes());
                    }
                    d.extend_from_slice(&0u32.to_le_bytes());
                }
                _ => d.extend_from_slice(&(1_780_000_000_000_000 + t).to_le_bytes()),
            }
            message(&mut out, b'D', &d);
        }
    }
    let bytes = std::fs::metadata(&path).unwrap().len();
    let start = std::time::Instant::now();
    let options = ReadOptions {
        vehicle: VehicleId::new("uav-1").unwrap(),
        settings: joint(),
        clock_offset_ns: None,
    };
    let mut reader = ulog::open(&path, &options).unwrap();
    let opened = start.elapsed();
    let mut handed = 0u64;
    for record in &mut reader {
        if let Record::Message(m) = record {
            handed += u64::from(m.stamp_ns() > 0);
        }
    }
    let total = start.elapsed();
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let hwm = status
        .lines()
        .find(|l| l.starts_with("VmHWM"))
        .unwrap_or("VmHWM: ?");
    println!(
        "ulog throughput: {n} data messages ({:.0} MB), {handed} mapped; first pass {:.2} s, \
         both {:.2} s: {:.2} M messages/s, {:.0} MB/s; {hwm}",
        bytes as f64 / 1e6,
        opened.as_secs_f64(),
        total.as_secs_f64(),
        n as f64 / total.as_secs_f64() / 1e6,
        bytes as f64 / total.as_secs_f64() / 1e6,
    );
    assert_eq!(handed, n - n / 20);
}
