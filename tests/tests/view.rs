//! `boresight view` as the ground station uses it, in a real headless Chromium: a 6-UAV
//! swarm flies (swarm-sim's log through `boresight replay` into one `boresight serve`
//! host of six calibrators, all over real zenoh on 127.0.0.1 with multicast off and real
//! iceoryx2 under a root of this test's own), `boresight view` follows it, and
//! Playwright for Python drives Debian's Chromium (`tests/scripts/view_check.py`):
//! the page lists every vehicle, updates live at ≥ 2 Hz, shows each UAV's state change
//! to converged, draws the map and a history plot, filters and sorts; after the flight
//! its numbers match `boresight status --json` within display rounding, and the JSON
//! API's match exactly. Garbage on the keys it follows and bad HTTP input do not stop it.
//! A screenshot is written to `$CARGO_TARGET_TMPDIR/view.png` (docs/view.png is one).
//! Once the binaries are built it takes about 45 s: 5 s of simulation, 27 s of flight
//! at 3x, the checks after it.
//!
//! Needs the git-ignored venv at the workspace root with Playwright
//! (`.venv/bin/pip install playwright`) and `/usr/bin/chromium` (Debian's `chromium`);
//! without them the test prints SKIPPED and passes, unless `BORESIGHT_REQUIRE_PEER` is
//! set (`.ci/run` sets it), when it fails.

use std::ffi::OsStr;
use std::fs::File;
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use boresight_e2e::{
    Child, bin, seed_session, serve, simulate, status_json, unique_root, wait_for, wait_for_tokens,
    workspace, write_config,
};
use boresight_transport::names::Names;
use serde_json::Value;
use zenoh::Wait;

const UAVS: [&str; 6] = ["uav-1", "uav-2", "uav-3", "uav-4", "uav-5", "uav-6"];
const GROUND: [&str; 2] = ["ugv-1", "ugv-2"];

/// The page shows degrees with 4 decimals: half a unit of the last digit, and a hair.
const DISPLAY_TOLERANCE_DEG: f64 = 0.5e-4 + 1e-9;

/// `.venv/bin/python` with Playwright, and the system Chromium; `None` lets the test skip.
fn browser_driver(workspace: &Path) -> Option<PathBuf> {
    let python = workspace.join(".venv/bin/python");
    let chromium = std::env::var_os("BORESIGHT_CHROMIUM")
        .map_or_else(|| "/usr/bin/chromium".into(), PathBuf::from);
    let ok = python.exists()
        && chromium.exists()
        && Command::new(&python)
            .args(["-c", "import playwright.sync_api"])
            .status()
            .is_ok_and(|s| s.success());
    assert!(
        ok || std::env::var_os("BORESIGHT_REQUIRE_PEER").is_none(),
        "BORESIGHT_REQUIRE_PEER is set but there is no {} with Playwright or no {}",
        python.display(),
        chromium.display()
    );
    ok.then_some(python)
}

/// `GET path` over plain HTTP/1.1: the status code and the body.
fn http_get(addr: SocketAddr, path: &str) -> (u16, String) {
    let mut s = TcpStream::connect_timeout(&addr, Duration::from_secs(5)).expect("connect");
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: test\r\nConnection: close\r\n\r\n"
    )
    .unwrap();
    let mut raw = Vec::new();
    s.read_to_end(&mut raw).expect("response");
    let text = String::from_utf8_lossy(&raw).into_owned();
    let (head, body) = text.split_once("\r\n\r\n").unwrap_or((&text, ""));
    let code = head
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    (code, body.to_string())
}

/// Runs the page driver to completion (bounded), its stdout parsed as JSON.
fn drive(python: &Path, args: &[&OsStr], dir: &Path, tag: &str, timeout: Duration) -> Value {
    let (out_path, err_path) = (
        dir.join(format!("driver-{tag}.json")),
        dir.join(format!("driver-{tag}.log")),
    );
    let mut child = Command::new(python)
        .arg(workspace().join("tests/scripts/view_check.py"))
        .args(args)
        .stdin(Stdio::null())
        .stdout(File::create(&out_path).unwrap())
        .stderr(File::create(&err_path).unwrap())
        .spawn()
        .expect("the page driver starts");
    let started = Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().expect("wait") {
            break status;
        }
        if started.elapsed() > timeout {
            child.kill().ok();
            child.wait().ok();
            panic!(
                "the page driver ({tag}) timed out after {timeout:?}:\n{}",
                std::fs::read_to_string(&err_path).unwrap_or_default()
            );
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let stderr = std::fs::read_to_string(&err_path).unwrap_or_default();
    assert!(
        status.success(),
        "the page driver ({tag}) failed:\n{stderr}"
    );
    let out = std::fs::read_to_string(&out_path).unwrap();
    serde_json::from_str(&out).unwrap_or_else(|e| panic!("driver output {e}: {out}\n{stderr}"))
}

fn cell_f64(row: &Value, col: &str) -> f64 {
    row["cells"][col]
        .as_str()
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("{col} of {row} is not a number"))
}

#[test]
fn the_web_view_shows_a_flying_swarm_converge_in_chromium() {
    let Some(python) = browser_driver(&workspace()) else {
        eprintln!("SKIPPED: no .venv with Playwright, or no /usr/bin/chromium");
        return;
    };
    let test_start = Instant::now();
    let dir = tempfile::tempdir().unwrap();
    let log = simulate(
        &workspace().join("swarm-sim/scenarios/swarm-demo.toml"),
        1,
        &dir.path().join("sim"),
    );
    eprintln!("simulated in {:.1} s", test_start.elapsed().as_secs_f64());

    let root = unique_root("view");
    let names = Names::new(root.clone());
    let (session, seed) = seed_session();
    let config = dir.path().join("boresight.toml");
    write_config(&config, &root, &dir.path().join("state"), &seed);

    let mut host = serve(&config, &UAVS, &dir.path().join("serve.log"));
    let mut view = {
        let mut c = Command::new(bin("boresight"));
        c.args(["view", "--listen", "127.0.0.1:0", "--config"])
            .arg(&config);
        c.env("RUST_LOG", "info,zenoh=warn");
        Child::spawn(c, dir.path().join("view.log"))
    };
    let url = wait_for(
        "the view's address in its log",
        Duration::from_secs(30),
        || {
            let text = view.log_text();
            let at = text.find("view: http://")?;
            let url = text[at + "view: ".len()..].split_whitespace().next()?;
            Some(url.to_string())
        },
    );
    let addr: SocketAddr = url
        .trim_start_matches("http://")
        .trim_end_matches('/')
        .parse()
        .expect("address");
    wait_for_tokens(&session, &names, UAVS.len(), Duration::from_secs(30));

    // The page is open before the flight starts, so that it sees every state.
    let screenshot = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("view.png");
    std::fs::remove_file(&screenshot).ok();
    let watcher = {
        let (python, url, dir, screenshot) = (
            python.clone(),
            url.clone(),
            dir.path().to_path_buf(),
            screenshot.clone(),
        );
        std::thread::spawn(move || {
            drive(
                &python,
                &[
                    OsStr::new("watch"),
                    OsStr::new(&url),
                    OsStr::new("--uavs"),
                    OsStr::new(&UAVS.join(",")),
                    OsStr::new("--screenshot"),
                    screenshot.as_os_str(),
                    OsStr::new("--timeout-s"),
                    OsStr::new("80"),
                ],
                &dir,
                "watch",
                Duration::from_secs(110),
            )
        })
    };
    let mut replay = {
        let mut c = Command::new(bin("boresight"));
        c.arg("replay")
            .arg(&log)
            .args(["--speed", "3", "--wait-s", "20", "--config"])
            .arg(&config);
        for u in UAVS {
            c.args(["--vehicle", u]);
        }
        Child::spawn(c, dir.path().join("replay.log"))
    };
    let flight_start = Instant::now();
    eprintln!(
        "flight starts at {:.1} s",
        test_start.elapsed().as_secs_f64()
    );

    // Garbage on keys the view follows: counted, dropped, nothing stops.
    std::thread::sleep(Duration::from_secs(4));
    let garbage: [&[u8]; 4] = [b"", b"\x00", b"not postcard", &[1, 5, 0xff, 0xff]];
    for key in [
        format!("{root}/uav-1/calibration"),
        format!("{root}/uav-2/status"),
        format!("{root}/ugv-1/geo"),
        format!("{root}/uav-3/target_fix"),
    ] {
        for g in garbage {
            session.put(&key, g.to_vec()).wait().unwrap();
        }
    }
    for bad in [
        "/api/vehicle/NOT%20AN%20ID/history",
        "/api/vehicle/%FF/history",
        "/api/vehicle/../../etc/passwd",
        "/api/vehicle//history",
        "/nothing",
    ] {
        let (code, body) = http_get(addr, bad);
        assert!((400..500).contains(&code), "{bad}: {code} {body}");
    }

    let watched = watcher.join().expect("the watching driver");
    eprintln!("page driver: {watched}");
    assert_eq!(watched["timeout"], Value::Bool(false), "{watched}");
    assert_eq!(watched["page_errors"], serde_json::json!([]), "{watched}");
    assert_eq!(watched["connection"], "live");
    // Live at ≥ 2 Hz while the swarm flies (the server looks for changes at 4 Hz).
    let rate = watched["events_per_s"].as_f64().unwrap();
    assert!(rate >= 2.0, "{rate} updates per second");
    // Every UAV was listed, and its state changed to converged as it converged.
    for u in UAVS {
        let seen: Vec<&str> = watched["states_seen"][u]
            .as_array()
            .unwrap()
            .iter()
            .filter_map(Value::as_str)
            .collect();
        assert!(seen.contains(&"converged"), "{u}: {seen:?}");
        assert!(
            matches!(seen.first(), Some(&"learning" | &"held_axis")),
            "{u} did not start learning: {seen:?}"
        );
    }
    let listed: Vec<&str> = watched["table"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|r| r["id"].as_str())
        .collect();
    for v in UAVS.iter().chain(&GROUND) {
        assert!(listed.contains(v), "{v} not listed: {listed:?}");
    }
    // The top bar counts the ground units as targets.
    let top = watched["aggregates_text"].as_str().unwrap();
    assert!(
        top.contains("6 calibrating") && top.contains("2 targets"),
        "{top}"
    );
    // The map drew every vehicle and ground unit, with a scale bar.
    assert!(watched["map_drawn"].as_u64().unwrap() >= 8, "{watched}");
    assert!(watched["scale_bar_m"].as_f64().unwrap() > 0.0);
    // The history plot: estimate and σ, three axes each, with many points.
    let series = watched["plot_series"].as_array().unwrap();
    assert_eq!(series.len(), 6, "{series:?}");
    assert!(
        series.iter().all(|s| s[2].as_u64().unwrap() >= 5),
        "{series:?}"
    );
    // Each angle is plotted as its offset from its latest value (sub-0.1° changes show),
    // over a labelled time axis, with the convergence line at the calibrators' σ.
    let labels: Vec<&str> = watched["plot_panel_labels"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(Value::as_str)
        .collect();
    assert!(labels.iter().any(|l| l.contains("latest")), "{labels:?}");
    let ticks: Vec<f64> = watched["plot_time_ticks"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| {
            let t = t.as_str().unwrap();
            t.strip_suffix(" s")
                .and_then(|v| v.parse().ok())
                .unwrap_or_else(|| panic!("tick {t:?}"))
        })
        .collect();
    assert!(
        ticks.len() >= 3 && ticks.windows(2).all(|w| w[1] > w[0]) && ticks[0] == 0.0,
        "{ticks:?}"
    );
    let converge: Vec<f64> = watched["plot_converge_lines"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(Value::as_f64)
        .collect();
    // The calibrators' default `[online] converge_sigma_rad`, as the view was configured.
    let default_converge_deg = boresight_engine::online::OnlineConfig::default()
        .converge_sigma_rad
        .to_degrees();
    assert!(
        converge.len() == 1 && (converge[0] - default_converge_deg).abs() < 1e-9,
        "{converge:?}"
    );
    // Trails: every UAV has moved on the map.
    assert!(watched["map_trails"].as_u64().unwrap() >= 6, "{watched}");
    // The flight's elapsed time, m:ss: the page read it after every UAV converged, past
    // ten seconds of flight.
    let flight = watched["flight_text"].as_str().unwrap();
    let flight_s = flight
        .strip_prefix("flight ")
        .and_then(|t| t.split_once(':'))
        .and_then(|(m, s)| Some(m.parse::<u64>().ok()? * 60 + s.parse::<u64>().ok()?))
        .unwrap_or_else(|| panic!("{flight:?}"));
    assert!(flight_s >= 10, "{flight}");
    // Filter (on "ugv-1": the ground unit and the UAVs that tracked it) and sort.
    let mut expected: Vec<&str> = watched["table"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|r| {
            r["id"] == "ugv-1"
                || r["cells"]["targets"].as_str().unwrap().contains("ugv-1 ")
                || r["cells"]["current_target"]
                    .as_str()
                    .is_some_and(|t| t.starts_with("ugv-1"))
        })
        .filter_map(|r| r["id"].as_str())
        .collect();
    expected.sort();
    // The filter narrows the table and dims the map, neither emptying nor rescaling it
    // (the bar is 1, 2 or 5 × 10ⁿ m: a neighbouring step is within 2.5×, as vehicles move).
    let drawn = watched["map_drawn"].as_u64().unwrap();
    assert_eq!(watched["map_drawn_partial_filter"].as_u64(), Some(drawn));
    assert_eq!(watched["map_drawn_filtered"].as_u64(), Some(drawn));
    let bar_ratio = watched["scale_bar_m_filtered"].as_f64().unwrap()
        / watched["scale_bar_m"].as_f64().unwrap();
    assert!((0.4..=2.5).contains(&bar_ratio), "{watched}");
    let mut filtered: Vec<&str> = watched["filtered_visible"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(Value::as_str)
        .collect();
    filtered.sort();
    assert!(expected.len() >= 2, "{expected:?}");
    assert_eq!(filtered, expected);
    assert_eq!(
        watched["map_matching_filtered"].as_u64(),
        Some(filtered.len() as u64),
        "{watched}"
    );
    let by_sigma: Vec<f64> = watched["sorted_by_sigma_yaw_desc"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|id| {
            watched["table"]
                .as_array()?
                .iter()
                .find(|r| r["id"] == *id)?["cells"]["sigma_yaw_deg"]
                .as_str()?
                .parse()
                .ok()
        })
        .collect();
    assert!(by_sigma.len() >= UAVS.len(), "{watched}");
    assert!(
        by_sigma.windows(2).all(|w| w[0] >= w[1]),
        "not sorted by σ yaw, descending: {by_sigma:?}"
    );
    let png = std::fs::read(&screenshot).expect("a screenshot was written");
    assert!(png.starts_with(b"\x89PNG"), "not a PNG");
    eprintln!("screenshot: {}", screenshot.display());

    // After the flight the numbers stand still: the page against `boresight status`.
    let status = wait_for("the replay to finish", Duration::from_secs(90), || {
        replay.process.try_wait().ok().flatten()
    });
    assert!(status.success(), "replay failed:\n{}", replay.log_text());
    eprintln!("flight took {:.1} s", flight_start.elapsed().as_secs_f64());
    std::thread::sleep(Duration::from_secs(3));
    let status_json = || status_json(&config);
    let listed_by_status = status_json();
    let shown = drive(
        &python,
        &[
            OsStr::new("table"),
            OsStr::new(&url),
            OsStr::new("--expect"),
            OsStr::new("8"),
        ],
        dir.path(),
        "table",
        Duration::from_secs(40),
    );
    let (code, api) = http_get(addr, "/api/fleet");
    assert_eq!(code, 200, "{api}");
    let api: Value = serde_json::from_str(&api).unwrap();
    assert_eq!(
        listed_by_status,
        status_json(),
        "the calibrations still moved"
    );
    assert_eq!(shown["timeout"], Value::Bool(false), "{shown}");
    assert_eq!(listed_by_status.len(), UAVS.len());

    let table = shown["table"].as_array().unwrap();
    let rows = api["rows"].as_array().unwrap();
    for c in &listed_by_status {
        let v = c["vehicle"].as_str().unwrap();
        let want_deg = [
            c["yaw_deg"].as_f64().unwrap(),
            c["pitch_deg"].as_f64().unwrap(),
            c["roll_deg"].as_f64().unwrap(),
        ];
        let want_sigma_deg: Vec<f64> = c["sigma_deg"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        // The page, within display rounding.
        let row = table
            .iter()
            .find(|r| r["id"] == v)
            .unwrap_or_else(|| panic!("{v} not on the page"));
        for (k, col) in ["yaw_deg", "pitch_deg", "roll_deg"].iter().enumerate() {
            let shown = cell_f64(row, col);
            assert!(
                (shown - want_deg[k]).abs() <= DISPLAY_TOLERANCE_DEG,
                "{v} {col}: page {shown} vs status {}",
                want_deg[k]
            );
        }
        for (k, col) in ["sigma_yaw_deg", "sigma_pitch_deg", "sigma_roll_deg"]
            .iter()
            .enumerate()
        {
            let shown = cell_f64(row, col);
            assert!(
                (shown - want_sigma_deg[k]).abs() <= DISPLAY_TOLERANCE_DEG,
                "{v} {col}: page {shown} vs status {}",
                want_sigma_deg[k]
            );
        }
        assert_eq!(
            cell_f64(row, "observations") as u64,
            c["observations"]["used"].as_u64().unwrap(),
            "{v}"
        );
        let targets_shown = row["cells"]["targets"].as_str().unwrap();
        for (t, n) in c["targets"].as_object().unwrap() {
            assert!(
                targets_shown.contains(&format!("{t} {n}")),
                "{v}: {targets_shown} vs {}",
                c["targets"]
            );
        }
        // After the flight the ground units' tokens are gone: a UAV that tracked one
        // has its target lost, and its calibration still reads converged.
        if c["converged"] == Value::Bool(true) {
            let state = row["state"].as_str().unwrap();
            assert_eq!(state, "converged", "{v}");
        }
        // The JSON API: the same numbers, not rounded.
        let api_row = rows.iter().find(|r| r["id"] == v).unwrap();
        for k in 0..3 {
            let got = api_row["estimate_deg"][k].as_f64().unwrap();
            assert!((got - want_deg[k]).abs() < 1e-9, "{v} axis {k}: {got}");
            let got = api_row["sigma_deg"][k].as_f64().unwrap();
            assert!((got - want_sigma_deg[k]).abs() < 1e-9, "{v} σ {k}: {got}");
        }
        assert_eq!(api_row["stamp_ns"], c["stamp_ns"], "{v}");
    }
    assert!(
        api["aggregates"]["bad_payloads"].as_u64().unwrap() >= 16,
        "{}",
        api["aggregates"]
    );
    assert_eq!(api["aggregates"]["vehicles"].as_u64().unwrap(), 8);
    // The ground units are targets, not vehicles without a calibrator.
    assert_eq!(api["aggregates"]["calibrators"].as_u64().unwrap(), 6);
    assert_eq!(api["aggregates"]["targets"].as_u64().unwrap(), 2);
    for g in GROUND {
        let row = rows.iter().find(|r| r["id"] == g).unwrap();
        assert_eq!(row["state"], "target", "{row}");
    }
    // The replay has ended: every target has gone quiet, which the rows say apart from
    // their (converged) state.
    for u in UAVS {
        let row = rows.iter().find(|r| r["id"] == u).unwrap();
        assert_eq!(row["tracking"], "lost", "{row}");
    }

    // The history kept server-side: σ shrank over the flight.
    let (code, history) = http_get(addr, "/api/vehicle/uav-1/history");
    assert_eq!(code, 200);
    let history: Value = serde_json::from_str(&history).unwrap();
    let points = history["points"].as_array().unwrap();
    assert!(points.len() >= 10, "{history}");
    let sigma_yaw = |p: &Value| p["sigma_deg"][0].as_f64().unwrap();
    assert!(
        sigma_yaw(points.last().unwrap()) < sigma_yaw(&points[0]),
        "{history}"
    );
    assert_eq!(
        points.last().unwrap()["state"]
            .as_str()
            .map(|s| s == "converged"),
        Some(true)
    );

    assert!(
        view.terminate(Duration::from_secs(10)),
        "the view did not exit cleanly:\n{}",
        view.log_text()
    );
    assert!(
        host.terminate(Duration::from_secs(15)),
        "{}",
        host.log_text()
    );
    session.close().wait().unwrap();
    eprintln!("test took {:.1} s", test_start.elapsed().as_secs_f64());
}
