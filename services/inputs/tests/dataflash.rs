//! A simulated flight written as an ArduPilot DataFlash log by an independent Python writer
//! (tests/scripts/dataflash_from_jsonl.py, which also reads it back with pymavlink's
//! DFReader), read by `dataflash::open`: the messages match the JSONL twin and calibrate
//! like it.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use boresight_engine::calibrate::{CalibrationConfig, calibrate_messages};
use boresight_engine::rotation::wrap_pi;
use boresight_engine::wahba::Prior;
use boresight_inputs::dataflash;
use boresight_inputs::source::{OpenError, Record};
use boresight_inputs::vehicle::{GimbalKind, ReadOptions, VehicleSettings, egm96_undulation_m};
use boresight_schemas::{Message, VehicleId};

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// `.venv/bin/python` with pymavlink, as services/mavlink/tests/peer/venv.rs finds it:
/// `None` skips, unless `BORESIGHT_REQUIRE_PEER` is set.
fn python() -> Option<PathBuf> {
    let python = workspace().join(".venv/bin/python");
    let ok = python.exists()
        && Command::new(&python)
            .args(["-c", "import pymavlink"])
            .status()
            .is_ok_and(|s| s.success());
    assert!(
        ok || std::env::var_os("BORESIGHT_REQUIRE_PEER").is_none(),
        "BORESIGHT_REQUIRE_PEER is set but the workspace has no .venv with pymavlink"
    );
    ok.then_some(python)
}

fn flight() -> swarm_sim::SimOutput {
    let path = workspace().join("swarm-sim/scenarios/level-pass.toml");
    // 25 s of the pass keep the test fast in debug.
    let text = std::fs::read_to_string(path)
        .unwrap()
        .replace("duration_s = 60.0", "duration_s = 25.0")
        .replace("windows_s = [[1.0, 60.0]]", "windows_s = [[1.0, 25.0]]");
    let scenario = swarm_sim::Scenario::from_toml(&text).unwrap();
    swarm_sim::simulate(&scenario, 7).unwrap()
}

fn options(vehicle: &VehicleId, gimbal: Option<GimbalKind>) -> ReadOptions {
    ReadOptions {
        vehicle: vehicle.clone(),
        settings: VehicleSettings {
            gimbal,
            ..VehicleSettings::default()
        },
        clock_offset_ns: None,
    }
}

/// Writes the flight's JSONL and the .bin; returns the .bin's path and DFReader's summary.
fn write_bin(
    python: &Path,
    dir: &Path,
    sim: &swarm_sim::SimOutput,
    vehicle: &VehicleId,
    extra: &[&str],
) -> (PathBuf, serde_json::Value) {
    let jsonl = dir.join("flight.jsonl");
    let mut text = String::new();
    let mut undulations = BTreeMap::new();
    for m in &sim.messages {
        text.push_str(&boresight_schemas::jsonl::to_line(m).unwrap());
        text.push('\n');
        if let Message::Geo(g) = m
            && &g.vehicle == vehicle
        {
            // The geoid model itself is checked in vehicle.rs against NGA's value; the
            // writer takes its undulations so that heights round-trip exactly.
            undulations.insert(
                g.stamp_ns.to_string(),
                egm96_undulation_m(g.lat_deg, g.lon_deg),
            );
        }
    }
    std::fs::write(&jsonl, text).unwrap();
    let und = dir.join("undulations.json");
    std::fs::write(&und, serde_json::to_string(&undulations).unwrap()).unwrap();
    let bin = dir.join(format!("flight{}.bin", extra.len()));
    let script = workspace().join("tests/scripts/dataflash_from_jsonl.py");
    let out = Command::new(python)
        .arg(script)
        .args([
            jsonl.as_os_str(),
            vehicle.as_str().as_ref(),
            bin.as_os_str(),
        ])
        .arg("--undulations")
        .arg(&und)
        .args(extra)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "writer failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary = serde_json::from_slice(&out.stdout).unwrap();
    (bin, summary)
}

fn read(bin: &Path, options: &ReadOptions) -> (Vec<Message>, boresight_inputs::source::Summary) {
    let mut reader = dataflash::open(bin, options).unwrap();
    let mut messages = Vec::new();
    for record in reader.by_ref() {
        match record {
            Record::Message(m) => {
                m.validate().unwrap();
                messages.push(m);
            }
            Record::Bad(b) => panic!("bad record in a clean file: {b:?}"),
            Record::Horizon(h) => panic!("joint angles give no horizon samples: {h:?}"),
        }
    }
    (messages, reader.summary().clone())
}

fn by_stamp<T: Clone>(
    messages: &[Message],
    vehicle: &VehicleId,
    pick: impl Fn(&Message) -> Option<T>,
) -> BTreeMap<u64, T> {
    messages
        .iter()
        .filter(|m| m.vehicle() == vehicle)
        .filter_map(|m| pick(m).map(|v| (m.stamp_ns(), v)))
        .collect()
}

#[test]
fn a_dataflash_flight_reads_like_its_jsonl_twin_and_calibrates_alike() {
    let Some(python) = python() else {
        eprintln!("skipped: no .venv with pymavlink");
        return;
    };
    let sim = flight();
    let vehicle = VehicleId::new("uav-1").unwrap();
    let dir = tempfile::tempdir().unwrap();
    let (bin, df) = write_bin(&python, dir.path(), &sim, &vehicle, &[]);
    assert!(df["mnt"].as_u64().unwrap() > 1000, "{df}");

    // No gimbal kind configured: the file's MNT is refused with the sentence that says how.
    match dataflash::open(&bin, &options(&vehicle, None)) {
        Err(OpenError::Settings { why, .. }) => assert!(why.contains("[vehicles.uav-1]"), "{why}"),
        other => panic!("expected the gimbal-kind error, got {:?}", other.err()),
    }
    let horizon = GimbalKind::HorizonStabilised {
        yaw_frame: Default::default(),
        reference_vehicle: None,
    };
    assert!(matches!(
        dataflash::open(&bin, &options(&vehicle, Some(horizon))),
        Err(OpenError::Settings { .. })
    ));

    let (read, summary) = read(&bin, &options(&vehicle, Some(GimbalKind::JointAngles)));
    assert!(summary.stopped_early.is_none(), "{summary:?}");
    assert!(
        summary.clock.as_deref().unwrap().contains("GPS"),
        "{summary:?}"
    );

    // Stamps: the writer put TimeUS on whole µs of a boot that began on a whole ms of GNSS
    // time and GMS on the fixes' ms, so a stamp comes back within 1 µs (rounding to µs).
    let stamp_tol_ns = 1_000;
    // Angles: ATT and MNT hold f32 degrees (ulp ≤ 1.5e-5° = 2.7e-7 rad at 180°); the joint
    // angles are recovered through two f32 sets and a slerp of f32 attitude: 5e-6 rad.
    let angle_tol = 5e-6;
    let twin_att = by_stamp(&sim.messages, &vehicle, |m| match m {
        Message::Attitude(a) => Some([a.yaw_rad, a.pitch_rad, a.roll_rad]),
        _ => None,
    });
    let got_att = by_stamp(&read, &vehicle, |m| match m {
        Message::Attitude(a) => Some([a.yaw_rad, a.pitch_rad, a.roll_rad]),
        _ => None,
    });
    assert_eq!(got_att.len(), twin_att.len());
    for ((ts, want), (gs, got)) in twin_att.iter().zip(&got_att) {
        assert!(ts.abs_diff(*gs) <= stamp_tol_ns, "{ts} {gs}");
        for (w, g) in want.iter().zip(got) {
            assert!(wrap_pi(w - g).abs() < angle_tol, "{want:?} {got:?}");
        }
    }
    let twin_gim = by_stamp(&sim.messages, &vehicle, |m| match m {
        Message::Gimbal(g) => Some([g.yaw_rad, g.pitch_rad, g.roll_rad]),
        _ => None,
    });
    let got_gim = by_stamp(&read, &vehicle, |m| match m {
        Message::Gimbal(g) => Some([g.yaw_rad, g.pitch_rad, g.roll_rad]),
        _ => None,
    });
    assert_eq!(got_gim.len() as u64, df["mnt"].as_u64().unwrap());
    let mut worst = 0.0f64;
    for (gs, got) in &got_gim {
        let (ts, want) = twin_gim
            .range(gs.saturating_sub(stamp_tol_ns)..=gs + stamp_tol_ns)
            .next()
            .unwrap();
        assert!(ts.abs_diff(*gs) <= stamp_tol_ns);
        for (w, g) in want.iter().zip(got) {
            worst = worst.max(wrap_pi(w - g).abs());
        }
    }
    assert!(worst < angle_tol, "joint angles off by {worst} rad");
    // Positions: Lat/Lng are 1e-7° integers (≤ 5e-8° rounding); Alt an f32 of AMSL metres
    // (ulp 6e-5 m at 700 m), written with the EGM96 series' undulation and read back
    // through the reader's gridded geoid, which the series holds to MAX_ERROR_M.
    let twin_geo = by_stamp(&sim.messages, &vehicle, |m| match m {
        Message::Geo(g) => Some([g.lat_deg, g.lon_deg, g.alt_m]),
        _ => None,
    });
    let got_geo = by_stamp(&read, &vehicle, |m| match m {
        Message::Geo(g) => Some([g.lat_deg, g.lon_deg, g.alt_m]),
        _ => None,
    });
    assert_eq!(got_geo.len(), twin_geo.len());
    for ((ts, w), (gs, g)) in twin_geo.iter().zip(&got_geo) {
        assert!(ts.abs_diff(*gs) <= stamp_tol_ns);
        assert!(
            (w[0] - g[0]).abs() < 6e-8 && (w[1] - g[1]).abs() < 6e-8,
            "{w:?} {g:?}"
        );
        assert!(
            (w[2] - g[2]).abs() < 2e-4 + boresight_inputs::geoid::MAX_ERROR_M,
            "{w:?} {g:?}"
        );
    }

    // Calibrate both: the .bin's attitude, geo and gimbal, everything else from the twin.
    let mut from_bin: Vec<Message> = sim
        .messages
        .iter()
        .filter(|m| {
            m.vehicle() != &vehicle
                || matches!(
                    m,
                    Message::Camera(_) | Message::Mount(_) | Message::Track(_)
                )
        })
        .cloned()
        .collect();
    from_bin.extend(read.iter().cloned());
    let config = CalibrationConfig::default();
    let prior = Prior::default();
    let twin = calibrate_messages(&sim.messages, &vehicle, &config, &prior).unwrap();
    let bin_report = calibrate_messages(&from_bin, &vehicle, &config, &prior).unwrap();
    let a = twin.optimal.euler.to_degrees();
    let b = bin_report.optimal.euler.to_degrees();
    for axis in 0..3 {
        assert!(
            (a[axis] - b[axis]).abs() < 0.001,
            "axis {axis}: twin {a:?}, bin {b:?}"
        );
    }
    let truth = sim.truth.vehicles["uav-1"].mount_deg;
    let sigma = bin_report.optimal.sigma_rad.map(f64::to_degrees);
    for axis in 0..3 {
        assert!(
            (b[axis] - truth[axis]).abs() <= 3.0 * sigma[axis],
            "axis {axis}: {b:?} vs truth {truth:?}, σ {sigma:?}"
        );
    }
}

#[test]
fn without_pos_the_configured_gps_instance_gives_geo_with_its_gpa_accuracies() {
    let Some(python) = python() else {
        eprintln!("skipped: no .venv with pymavlink");
        return;
    };
    let sim = flight();
    let vehicle = VehicleId::new("uav-1").unwrap();
    let dir = tempfile::tempdir().unwrap();
    let (bin, _) = write_bin(&python, dir.path(), &sim, &vehicle, &["--no-pos"]);
    let twin: BTreeMap<u64, _> = by_stamp(&sim.messages, &vehicle, |m| match m {
        Message::Geo(g) => Some(g.clone()),
        _ => None,
    });
    for instance in [0u8, 1] {
        let mut opts = options(&vehicle, Some(GimbalKind::JointAngles));
        opts.settings.gps_instance = instance;
        let (read, _) = read(&bin, &opts);
        let got = by_stamp(&read, &vehicle, |m| match m {
            Message::Geo(g) => Some(g.clone()),
            _ => None,
        });
        assert_eq!(got.len(), twin.len());
        for ((ts, w), (gs, g)) in twin.iter().zip(&got) {
            assert!(ts.abs_diff(*gs) <= 1_000);
            // The writer's second instance sits 0.01° north of the first.
            let dlat = if instance == 1 { 0.01 } else { 0.0 };
            assert!((w.lat_deg + dlat - g.lat_deg).abs() < 6e-8, "{w:?} {g:?}");
            // GPS Alt is integer cm (5 mm rounding) of the AMSL height the writer made with
            // the undulation at the twin's point; the reader adds the one at its own.
            let amsl = w.alt_m - egm96_undulation_m(w.lat_deg, w.lon_deg);
            let want = amsl + egm96_undulation_m(g.lat_deg, g.lon_deg);
            assert!((want - g.alt_m).abs() < 0.006, "{w:?} {g:?}");
            // GPA HAcc/VAcc are integer cm.
            for (want, got) in [(w.h_acc_m, g.h_acc_m), (w.v_acc_m, g.v_acc_m)] {
                if let Some(want) = want {
                    assert!((want - got.unwrap()).abs() < 0.006, "{w:?} {g:?}");
                }
            }
            assert!(g.h_acc_m.is_some(), "GPA gives the accuracy: {g:?}");
        }
    }
    // A hand-given offset replaces the GPS clock.
    let mut opts = options(&vehicle, Some(GimbalKind::JointAngles));
    opts.clock_offset_ns = Some(1_000_000_000_000_000_000);
    let (read, summary) = read(&bin, &opts);
    assert!(summary.clock.unwrap().contains("by hand"));
    let first = read
        .iter()
        .find(|m| matches!(m, Message::Attitude(_)))
        .unwrap();
    assert!(first.stamp_ns() < 1_000_000_100_000_000_000);
}

/// Reading + mapping throughput and peak memory on a large generated log (run with
/// `cargo test --release -p boresight-inputs --test dataflash -- --ignored --nocapture`).
#[test]
#[ignore = "a measurement: release build, a few hundred MB of disk"]
fn throughput_on_a_large_log() {
    use std::io::Write;
    fn fmt(out: &mut Vec<u8>, ty: u8, name: &str, format: &str, columns: &str, len: u8) {
        let mut payload = [0u8; 86];
        payload[0] = ty;
        payload[1] = len;
        payload[2..2 + name.len()].copy_from_slice(name.as_bytes());
        payload[6..6 + format.len()].copy_from_slice(format.as_bytes());
        payload[22..22 + columns.len()].copy_from_slice(columns.as_bytes());
        out.extend_from_slice(&[0xA3, 0x95, 128]);
        out.extend_from_slice(&payload);
    }
    let n_cycles: u64 = std::env::var("DF_CYCLES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1_000_000);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("big.bin");
    let mut file = std::io::BufWriter::new(std::fs::File::create(&path).unwrap());
    let mut head = Vec::new();
    fmt(
        &mut head,
        128,
        "FMT",
        "BBnNZ",
        "Type,Length,Name,Format,Columns",
        89,
    );
    fmt(
        &mut head,
        1,
        "ATT",
        "QffffffB",
        "TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw,AEKF",
        36,
    );
    fmt(
        &mut head,
        2,
        "POS",
        "QLLfff",
        "TimeUS,Lat,Lng,Alt,RelHomeAlt,RelOriginAlt",
        31,
    );
    fmt(
        &mut head,
        3,
        "GPS",
        "QBBIHBcLLeffffB",
        "TimeUS,I,Status,GMS,GWk,NSats,HDop,Lat,Lng,Alt,Spd,GCrs,VZ,Yaw,U",
        51,
    );
    fmt(
        &mut head,
        4,
        "MNT",
        "QBfffffffff",
        "TimeUS,I,DRoll,Roll,DPitch,Pitch,DYawB,YawB,DYawE,YawE,Dist",
        48,
    );
    fmt(
        &mut head,
        5,
        "IMU",
        "QBffffff",
        "TimeUS,I,GyrX,GyrY,GyrZ,AccX,AccY,AccZ",
        36,
    );
    file.write_all(&head).unwrap();
    // One cycle of 10 ms: ATT, MNT, IMU ×2, and every 20th cycle POS and GPS.
    let mut messages = 0u64;
    let mut buf = Vec::with_capacity(256);
    for k in 0..n_cycles {
        let t = 10_000_000 + k * 10_000;
        buf.clear();
        buf.extend_from_slice(&[0xA3, 0x95, 1]);
        buf.extend_from_slice(&t.to_le_bytes());
        for v in [0f32, 1.0, 0.0, 2.0, 0.0, 90.0] {
            buf.extend_from_slice(&v.to_le_bytes());
        }
        buf.push(3);
        buf.extend_from_slice(&[0xA3, 0x95, 4]);
        buf.extend_from_slice(&(t + 5000).to_le_bytes());
        buf.push(0);
        for v in [0f32, 0.5, 0.0, -20.0, 0.0, 30.0, 0.0, 120.0, 0.0] {
            buf.extend_from_slice(&v.to_le_bytes());
        }
        for _ in 0..2 {
            buf.extend_from_slice(&[0xA3, 0x95, 5]);
            buf.extend_from_slice(&t.to_le_bytes());
            buf.push(0);
            buf.extend_from_slice(&[0u8; 24]);
        }
        messages += 4;
        if k % 20 == 0 {
            buf.extend_from_slice(&[0xA3, 0x95, 2]);
            buf.extend_from_slice(&t.to_le_bytes());
            buf.extend_from_slice(&314_600_000i32.to_le_bytes());
            buf.extend_from_slice(&1_046_800_000i32.to_le_bytes());
            buf.extend_from_slice(&[0u8; 12]);
            buf.extend_from_slice(&[0xA3, 0x95, 3]);
            buf.extend_from_slice(&t.to_le_bytes());
            buf.extend_from_slice(&[0, 3]);
            buf.extend_from_slice(&((k * 10) as u32).to_le_bytes());
            buf.extend_from_slice(&2400u16.to_le_bytes());
            buf.extend_from_slice(&[12, 0, 0]);
            buf.extend_from_slice(&314_600_000i32.to_le_bytes());
            buf.extend_from_slice(&1_046_800_000i32.to_le_bytes());
            buf.extend_from_slice(&50_000i32.to_le_bytes());
            buf.extend_from_slice(&[0u8; 17]);
            messages += 2;
        }
        file.write_all(&buf).unwrap();
    }
    file.flush().unwrap();
    drop(file);
    let bytes = std::fs::metadata(&path).unwrap().len();
    let vehicle = VehicleId::new("uav-1").unwrap();
    let hwm_before = peak_rss_kb();
    let start = std::time::Instant::now();
    let mut reader =
        dataflash::open(&path, &options(&vehicle, Some(GimbalKind::JointAngles))).unwrap();
    let mut out = 0u64;
    for record in reader.by_ref() {
        if let Record::Message(_) = record {
            out += 1;
        }
    }
    let s = start.elapsed().as_secs_f64();
    // Only the last MNT, after the last ATT, is left without its bracket.
    let bad: u64 = reader.summary().bad.values().sum();
    assert!(bad <= 1, "{:?}", reader.summary());
    println!(
        "{messages} messages ({:.0} MB) in {s:.2} s (both passes): {:.2} M messages/s, {out} \
         records out; peak RSS {} kB before, {} kB after",
        bytes as f64 / 1e6,
        messages as f64 / s / 1e6,
        hwm_before,
        peak_rss_kb()
    );
}

fn peak_rss_kb() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse().ok())
        })
        .unwrap_or(0)
}
