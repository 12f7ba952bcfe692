//! A ground vehicle's GNSS track written as GPX by gpxpy and as NMEA 0183 by pynmea2 (both
//! independent of this crate, both checked by their own parsers), read back by
//! `gnss_track`: every fix equals its log-format-v1 twin's within what the format's
//! rounding allows, and the UAV tracking the vehicle calibrates alike with either track.
//!
//! The flight crosses UTC midnight (the NMEA reader's day rollover between RMCs), and
//! half its fixes carry the receiver's own geoid height (the other half EGM96's).

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use boresight_engine::calibrate::{CalibrationConfig, CalibrationReport, calibrate_messages};
use boresight_engine::wahba::Prior;
use boresight_inputs::clock::unix_s_of;
use boresight_inputs::gnss_track::{is_gpx, is_nmea, open_gpx, open_nmea};
use boresight_inputs::source::{Record, Summary};
use boresight_inputs::vehicle::{ReadOptions, VehicleSettings, egm96_undulation_m};
use boresight_schemas::{Geo, Message, VehicleId};

const NS: u64 = 1_000_000_000;
const TARGET: &str = "ugv-1";
const UAV: &str = "uav-1";
const ORIGIN: (f64, f64) = (31.46, 104.68);

/// A car driving east then north, and a fixed-wing UAV tracking it, 40 s from
/// 23:59:40 UTC (GNSS = UTC + 18 s): midnight comes 20 s in.
fn scenario() -> String {
    let start_utc = unix_s_of(2026, 5, 28, 23, 59, 40) as u64;
    format!(
        r#"
name = "gnss-track"
duration_s = 40.0
start_unix_ns = {start}

[origin]
lat_deg = {lat}
lon_deg = {lon}
alt_m = 520.0

[[vehicle]]
id = "{TARGET}"
kind = "ground"
trajectory = {{ type = "waypoints", points_m = [[0.0, 0.0, 0.0], [150.0, 0.0, 0.0], [150.0, 200.0, 0.0]], speed_mps = 6.0, turn_radius_m = 15.0 }}
gnss = {{ rate_hz = 5.0, sigma_m = 0.3, tau_s = 30.0, white_sigma_m = 0.1 }}

[[vehicle]]
id = "{UAV}"
kind = "fixed_wing"
angle_of_attack_deg = 2.0
trajectory = {{ type = "waypoints", points_m = [[-900.0, -700.0, 400.0], [-900.0, 700.0, 400.0], [100.0, 1300.0, 400.0]], speed_mps = 25.0, turn_radius_m = 150.0 }}
attitude = {{ rate_hz = 50.0, noise_deg = 0.02 }}
gnss = {{ rate_hz = 5.0, sigma_m = 0.5, tau_s = 60.0, white_sigma_m = 0.15 }}

[vehicle.pod]
mount_deg = [2.5, -1.8, 0.6]
lever_arm_m = [0.8, 0.0, 0.2]
camera = {{ focal_length_m = 0.025 }}
gimbal = {{ noise_deg = 0.01, yaw_limits_deg = [-180.0, 180.0] }}
tracker = {{ target = "{TARGET}", windows_s = [[1.0, 40.0]], pixel_noise_px = 1.0, latency_s = 0.04 }}
"#,
        start = (start_utc + 18) * NS,
        lat = ORIGIN.0,
        lon = ORIGIN.1,
    )
}

struct Flight {
    sim: swarm_sim::SimOutput,
    dir: tempfile::TempDir,
    jsonl: PathBuf,
    /// The JSONL twin's answer.
    twin: CalibrationReport,
}

fn flight() -> &'static Flight {
    static FLIGHT: OnceLock<Flight> = OnceLock::new();
    FLIGHT.get_or_init(|| {
        let scenario = swarm_sim::Scenario::from_toml(&scenario()).unwrap();
        let sim = swarm_sim::simulate(&scenario, 7).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let jsonl = dir.path().join("flight.jsonl");
        let mut text = String::new();
        for m in &sim.messages {
            text.push_str(&boresight_schemas::jsonl::to_line(m).unwrap());
            text.push('\n');
        }
        std::fs::write(&jsonl, &text).unwrap();
        let twin = calibrate(&sim.messages);
        Flight {
            sim,
            dir,
            jsonl,
            twin,
        }
    })
}

fn calibrate(messages: &[Message]) -> CalibrationReport {
    calibrate_messages(
        messages,
        &VehicleId::new(UAV).unwrap(),
        &CalibrationConfig::default(),
        &Prior::default(),
    )
    .unwrap()
}

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// `.venv/bin/python` of the workspace if it imports gpxpy and pynmea2; `None` skips the
/// test, unless `BORESIGHT_REQUIRE_PEER` is set (`.ci/run`), which makes it fail.
fn python() -> Option<PathBuf> {
    let python = workspace().join(".venv/bin/python");
    let ok = python.exists()
        && Command::new(&python)
            .args(["-c", "import gpxpy, pynmea2"])
            .status()
            .is_ok_and(|s| s.success());
    assert!(
        ok || std::env::var_os("BORESIGHT_REQUIRE_PEER").is_none(),
        "BORESIGHT_REQUIRE_PEER is set but {} has no .venv with gpxpy and pynmea2",
        workspace().display()
    );
    if !ok {
        eprintln!("skipped: no .venv with gpxpy and pynmea2");
    }
    ok.then_some(python)
}

/// EGM96 at the origin: what the writers take for mean sea level where a fix carries no
/// geoid height.
fn geoid_at_origin() -> f64 {
    egm96_undulation_m(ORIGIN.0, ORIGIN.1)
}

fn run_script(python: &Path, script: &str, out: &Path, extra: &[&str]) -> String {
    let f = flight();
    let output = Command::new(python)
        .arg(workspace().join("tests/scripts").join(script))
        .arg(&f.jsonl)
        .arg(out)
        .args([
            "--vehicle",
            TARGET,
            "--geoid-m",
            &geoid_at_origin().to_string(),
        ])
        .args(extra)
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "{script}: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    String::from_utf8(output.stdout).unwrap()
}

fn options() -> ReadOptions {
    ReadOptions {
        vehicle: VehicleId::new(TARGET).unwrap(),
        settings: VehicleSettings::default(),
        clock_offset_ns: None,
    }
}

fn twin_geo() -> Vec<&'static Geo> {
    flight()
        .sim
        .messages
        .iter()
        .filter_map(|m| match m {
            Message::Geo(g) if g.vehicle.as_str() == TARGET => Some(g),
            _ => None,
        })
        .collect()
}

/// Checks each read fix against its twin: stamps within `stamp_tol_ns` (the format's
/// time resolution, halved), lat/lon within `deg_tol`, heights within the geoid
/// conversion's precision.
fn check_against_twin(geo: &[Geo], stamp_tol_ns: u64, deg_tol: f64) {
    let twin = twin_geo();
    assert_eq!(geo.len(), twin.len());
    let n0 = geoid_at_origin();
    let mut worst_egm = 0.0f64;
    for (i, (g, t)) in geo.iter().zip(&twin).enumerate() {
        assert!(Message::Geo(g.clone()).validate().is_ok());
        assert!(
            g.stamp_ns.abs_diff(t.stamp_ns) <= stamp_tol_ns,
            "{i}: {} vs {}",
            g.stamp_ns,
            t.stamp_ns
        );
        assert!(
            (g.lat_deg - t.lat_deg).abs() <= deg_tol && (g.lon_deg - t.lon_deg).abs() <= deg_tol,
            "{i}: {g:?} vs {t:?}"
        );
        // The writers round the height above mean sea level, and the geoid height, to
        // the millimetre: half a millimetre each.
        let rounding = 0.0005 + 1e-9;
        if i % 2 == 0 {
            // With the receiver's geoid height: exact but for the two roundings (a
            // reader that took EGM96 instead would be 0.75 m off).
            assert!(
                (g.alt_m - t.alt_m).abs() <= 2.0 * rounding,
                "{i}: {} vs {}",
                g.alt_m,
                t.alt_m
            );
        } else {
            // EGM96 at the fix against EGM96 at the origin, where the writer took it:
            // the geoid's slope over the track (a reader that ignored the geoid would be
            // N ≈ −31 m off), and the reader's gridded geoid against the series.
            let slope = (egm96_undulation_m(t.lat_deg, t.lon_deg) - n0).abs();
            worst_egm = worst_egm.max(slope);
            assert!(
                (g.alt_m - t.alt_m).abs()
                    <= slope + rounding + boresight_inputs::geoid::MAX_ERROR_M,
                "{i}: {} vs {}",
                g.alt_m,
                t.alt_m
            );
        }
    }
    assert!(
        worst_egm < 0.05,
        "EGM96 varies {worst_egm} m over the track"
    );
    eprintln!("EGM96 varies by at most {worst_egm:.4} m over the track");
}

fn read_all(
    records: impl Iterator<Item = Record>,
) -> (Vec<Geo>, Vec<boresight_inputs::source::Bad>) {
    let (mut geo, mut bad) = (vec![], vec![]);
    for r in records {
        match r {
            Record::Message(Message::Geo(g)) => geo.push(g),
            Record::Message(other) => panic!("not a geo: {other:?}"),
            Record::Bad(b) => bad.push(b),
            Record::Horizon(h) => panic!("a GNSS track has no gimbal: {h:?}"),
        }
    }
    (geo, bad)
}

/// Calibrates the UAV with the read track replacing the twin's, and checks it against the
/// twin's answer (0.001° per axis) and the truth (3σ).
fn calibrates_alike(geo: Vec<Geo>) -> [f64; 3] {
    let f = flight();
    let mut messages: Vec<Message> = f
        .sim
        .messages
        .iter()
        .filter(|m| !matches!(m, Message::Geo(g) if g.vehicle.as_str() == TARGET))
        .cloned()
        .collect();
    messages.extend(geo.into_iter().map(Message::Geo));
    let report = calibrate(&messages);
    let angles = |r: &CalibrationReport| {
        let e = &r.optimal.euler;
        [e.yaw_rad, e.pitch_rad, e.roll_rad].map(f64::to_degrees)
    };
    let (ours, twin) = (angles(&report), angles(&f.twin));
    let truth = f.sim.truth.vehicles[UAV].mount_deg;
    let sigma = report.optimal.sigma_rad.map(f64::to_degrees);
    let mut diff = [0.0; 3];
    for axis in 0..3 {
        diff[axis] = (ours[axis] - twin[axis]).abs();
        assert!(
            diff[axis] <= 0.001,
            "axis {axis}: {} vs twin {} ({} used vs {})",
            ours[axis],
            twin[axis],
            report.used(),
            f.twin.used()
        );
        assert!(
            (ours[axis] - truth[axis]).abs() <= 3.0 * sigma[axis],
            "axis {axis}: {} vs truth {} (σ {})",
            ours[axis],
            truth[axis],
            sigma[axis]
        );
    }
    assert!(report.optimal.observable);
    eprintln!(
        "calibration {ours:?} (σ {sigma:?}), twin {twin:?}, truth {truth:?}, |Δ twin| {diff:?}"
    );
    diff
}

fn summary_counts(summary: &Summary) -> String {
    format!(
        "{:?} bad {:?} ignored {:?}",
        summary.messages, summary.bad, summary.ignored
    )
}

#[test]
fn a_gpx_track_written_by_gpxpy_reads_like_its_jsonl_twin_and_calibrates_alike() {
    let Some(python) = python() else { return };
    let path = flight().dir.path().join("car.gpx");
    let out = run_script(&python, "gpx_from_jsonl.py", &path, &[]);
    eprintln!("gpx_from_jsonl.py: {out}");
    assert!(is_gpx(&std::fs::read(&path).unwrap()[..1024]));
    let mut reader = open_gpx(&path, &options()).unwrap();
    let (geo, bad) = read_all(reader.by_ref());
    let summary = reader.summary().clone();
    eprintln!("{}", summary_counts(&summary));
    assert!(bad.is_empty(), "{bad:?}");
    assert!(summary.stopped_early.is_none());
    assert_eq!(
        summary.ignored.get("wpt"),
        Some(&1),
        "the waypoint is not a fix"
    );
    assert!(summary.notes.iter().any(|n| n.contains("hdop")));
    // Times are written to the µs (the sim's stamps are whole ms: exact); lat/lon to
    // 1e-9°, so within half of that (plus the decimal round trip).
    check_against_twin(&geo, 500, 0.5e-9 + 1e-12);
    calibrates_alike(geo);
    assert!(open_nmea(&path, &options()).is_err(), "GPX is not NMEA");
}

#[test]
fn nmea_sentences_composed_by_pynmea2_read_like_their_jsonl_twin_and_calibrate_alike() {
    let Some(python) = python() else { return };
    let path = flight().dir.path().join("car.nmea");
    let out = run_script(&python, "nmea_from_jsonl.py", &path, &[]);
    eprintln!("nmea_from_jsonl.py: {out}");
    assert!(is_nmea(&std::fs::read(&path).unwrap()[..1024]));
    let mut reader = open_nmea(&path, &options()).unwrap();
    let (geo, bad) = read_all(reader.by_ref());
    let summary = reader.summary().clone();
    eprintln!("{}", summary_counts(&summary));
    // The one GGA written before the first fix (quality 0), nothing else.
    assert_eq!(bad.len(), 1, "{bad:?}");
    assert_eq!(bad[0].reason, "no_fix");
    assert_eq!((bad[0].offset, bad[0].line), (0, Some(1)));
    assert!(summary.stopped_early.is_none());
    assert!(summary.ignored.get("GSV").is_some_and(|&n| n > 0));
    // Times to the ms (the sim's stamps are whole ms: exact). ddmm.mmmmmm: a minute's
    // 1e-6 is 1.67e-8°, so within half of that (0.9 mm), plus the decimal round trip.
    check_against_twin(&geo, 0, 0.5e-6 / 60.0 + 1e-12);
    // Midnight passes with no RMC between 23:59:59.x and 00:00:00.x (one every 2 s).
    let midnight = (unix_s_of(2026, 5, 29, 0, 0, 0) as u64 + 18) * NS;
    assert!(geo.windows(2).all(|w| w[0].stamp_ns < w[1].stamp_ns));
    assert!(geo.iter().any(|g| g.stamp_ns > midnight));
    calibrates_alike(geo);
    assert!(open_gpx(&path, &options()).is_err(), "NMEA is not GPX");
}

/// What a real logger's precision costs: u-blox receivers write 5 decimals of the
/// minute (±0.9 cm), many loggers 4 (±9 cm). Against GNSS noise of 0.3 m both are small;
/// the calibration's agreement with the twin is measured and printed.
#[test]
fn four_decimals_of_the_minute_as_many_loggers_write_cost_little() {
    let Some(python) = python() else { return };
    let path = flight().dir.path().join("car-4.nmea");
    run_script(
        &python,
        "nmea_from_jsonl.py",
        &path,
        &["--minute-decimals", "4"],
    );
    let (geo, bad) = read_all(open_nmea(&path, &options()).unwrap());
    assert_eq!(bad.len(), 1);
    check_against_twin(&geo, 0, 0.5e-4 / 60.0 + 1e-12);
    let diff = calibrates_alike(geo);
    eprintln!("4 decimals: |Δ twin| per axis {diff:?} °");
}

/// Reading + mapping speed, release build: `cargo test --release -p boresight-inputs
/// --test gnss_track -- --ignored --nocapture throughput`.
#[test]
#[ignore = "a measurement: run in release"]
fn throughput() {
    let dir = tempfile::tempdir().unwrap();
    let n = 1_000_000usize;
    let mut nmea = String::with_capacity(n * 90);
    let mut gpx = String::from(
        "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n<gpx version=\"1.1\" creator=\"t\" \
         xmlns=\"http://www.topografix.com/GPX/1/1\"><trk><trkseg>\n",
    );
    let sentence = |data: String| {
        let sum = data.bytes().fold(0u8, |x, b| x ^ b);
        format!("${data}*{sum:02X}\r\n")
    };
    nmea.push_str(&sentence(
        "GNRMC,000000.00,A,3127.600000,N,10440.800000,E,0.0,0.0,280526,,,A".into(),
    ));
    for i in 0..n {
        let (s, cs) = ((i / 10) % 86_400, i % 10);
        let hms = format!("{:02}{:02}{:02}.{}00", s / 3600, s / 60 % 60, s % 60, cs);
        let minutes = 27.6 + (i % 1000) as f64 * 1e-5;
        nmea.push_str(&sentence(format!(
            "GNGGA,{hms},31{minutes:09.6},N,10440.800000,E,1,12,0.8,551.500,M,-31.500,M,,"
        )));
        gpx.push_str(&format!(
            "<trkpt lat=\"31.{:09}\" lon=\"104.68\"><ele>551.5</ele>\
             <time>2026-05-28T{:02}:{:02}:{:02}.{}00Z</time><geoidheight>-31.5</geoidheight></trkpt>\n",
            i % 1000,
            s / 3600,
            s / 60 % 60,
            s % 60,
            cs
        ));
    }
    gpx.push_str("</trkseg></trk></gpx>\n");
    let (np, gp) = (dir.path().join("t.nmea"), dir.path().join("t.gpx"));
    std::fs::write(&np, &nmea).unwrap();
    std::fs::write(&gp, &gpx).unwrap();
    // On a shared machine wall time depends on the other jobs: the thread's own CPU time
    // (Linux's schedstat) is reported beside it.
    let cpu_ns = || -> Option<f64> {
        let text = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
        text.split_whitespace().next()?.parse().ok()
    };
    for (name, path) in [("nmea", &np), ("gpx", &gp)] {
        let cpu_start = cpu_ns();
        let start = std::time::Instant::now();
        let count = if name == "nmea" {
            open_nmea(path, &options())
                .unwrap()
                .filter(|r| matches!(r, Record::Message(_)))
                .count()
        } else {
            open_gpx(path, &options())
                .unwrap()
                .filter(|r| matches!(r, Record::Message(_)))
                .count()
        };
        let s = start.elapsed().as_secs_f64();
        let cpu_s = cpu_ns()
            .zip(cpu_start)
            .map_or(f64::NAN, |(b, a)| (b - a) / 1e9);
        assert_eq!(count, n);
        let bytes = std::fs::metadata(path).unwrap().len() as f64;
        eprintln!(
            "{name}: {count} geo in {s:.3} s wall ({:.2} M messages/s, {:.0} MB/s), \
             {cpu_s:.3} s CPU ({:.2} M messages/s)",
            count as f64 / s / 1e6,
            bytes / s / 1e6,
            count as f64 / cpu_s / 1e6
        );
    }
}
