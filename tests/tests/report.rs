//! `boresight calibrate LOG --vehicle ID --report DIR` end to end: swarm-sim flies a
//! scenario with a spoofed target and wrong locks (so that frames are rejected for several
//! reasons), the real binary writes the report, and then
//! * every number of `report.md` equals the `--json` output of the same run (to the
//!   digits printed);
//! * every SVG parses with Python's own XML parser (`tests/scripts/check_report_svg.py`)
//!   and holds the series: per target a line with one point per used frame (the counts
//!   `--json` gives per target), one red triangle per rejected frame (per reason as
//!   `--json` counts them), the convergence curves;
//! * a file in the way of DIR is a clear error, before any work.

use std::collections::BTreeMap;
use std::ffi::OsStr;
use std::path::Path;
use std::process::Command;
use std::time::Duration;

use boresight_e2e::{boresight, run, simulate, workspace};
use serde_json::Value;

/// The fill of rejected-frame markers (plot module: filled red triangles).
const REJECTED_FILL: &str = "#DC0000";

fn calibrate_report(log: &Path, dir: &Path) -> Value {
    let out = boresight(&[
        OsStr::new("calibrate"),
        log.as_os_str(),
        OsStr::new("--vehicle"),
        OsStr::new("uav-1"),
        OsStr::new("--json"),
        OsStr::new("--report"),
        dir.as_os_str(),
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "calibrate --report failed: {stderr}");
    assert!(
        stderr.contains("report.md"),
        "no word of the report on stderr: {stderr}"
    );
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "stdout is not one JSON object ({e}): {}",
            String::from_utf8_lossy(&out.stdout)
        )
    })
}

/// The cells after the label of the table row `| label | … |`.
fn row<'a>(md: &'a str, label: &str) -> Vec<&'a str> {
    let prefix = format!("| {label} |");
    let line = md
        .lines()
        .find(|l| l.starts_with(&prefix))
        .unwrap_or_else(|| panic!("report.md has no row {label:?}:\n{md}"));
    line[prefix.len()..]
        .split('|')
        .map(str::trim)
        .filter(|c| !c.is_empty())
        .collect()
}

/// `printed` is `value` rounded to the digits printed.
fn assert_printed(printed: &str, value: f64, what: &str) {
    let decimals = printed.split('.').nth(1).map_or(0, str::len);
    let parsed: f64 = printed
        .parse()
        .unwrap_or_else(|e| panic!("{what}: {printed:?} is not a number ({e})"));
    let tolerance = 0.5 * 10f64.powi(-(decimals as i32)) + 1e-12;
    assert!(
        (parsed - value).abs() <= tolerance,
        "{what}: report.md says {printed}, --json {value}"
    );
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("{v} is not a number"))
}

fn check_markdown(md: &str, json: &Value) {
    let opt = &json["optimal"];
    let optimal = row(md, "optimal");
    let sigma = row(md, "1σ");
    for (k, key) in ["yaw_deg", "pitch_deg", "roll_deg"].iter().enumerate() {
        assert_printed(optimal[k], f(&opt[key]), key);
        assert_printed(sigma[k], f(&opt["sigma_deg"][k]), "σ");
    }
    let statistical = row(md, "statistical");
    assert_printed(
        statistical[0],
        f(&json["statistical"]["yaw_deg"]),
        "stat yaw",
    );
    assert_printed(
        statistical[1],
        f(&json["statistical"]["pitch_deg"]),
        "stat pitch",
    );
    let observable = if opt["observable"].as_bool().unwrap() {
        "yes"
    } else {
        "no"
    };
    assert_eq!(row(md, "observable"), [observable]);
    assert_printed(
        row(md, "line-of-sight spread °")[0],
        f(&opt["los_spread_deg"]),
        "spread",
    );
    assert_printed(
        row(md, "unit-weight σ")[0],
        f(&opt["unit_weight_sigma"]),
        "unit-weight σ",
    );
    let obs = &json["observations"];
    let count = |label: &str| row(md, label)[0].parse::<u64>().unwrap();
    assert_eq!(count("observations used"), obs["used"].as_u64().unwrap());
    assert_eq!(count("rejected"), obs["rejected"].as_u64().unwrap());
    assert_eq!(count("bad records"), obs["bad_lines"].as_u64().unwrap());
    let frames: u64 = obs["rejected_frames"]
        .as_object()
        .unwrap()
        .values()
        .map(|v| v.as_u64().unwrap())
        .sum();
    assert_eq!(count("rejected frames"), frames);
    for (reason, n) in obs["rejected_frames"].as_object().unwrap() {
        assert_eq!(
            row(md, reason)[0].parse::<u64>().unwrap(),
            n.as_u64().unwrap(),
            "rejected for {reason}"
        );
    }
    for (axis, key) in ["azimuth", "elevation"].iter().enumerate() {
        assert_printed(
            row(md, &format!("residual MAE {key} °"))[0],
            f(&json["residual_mae_deg"][key]),
            key,
        );
        let _ = axis;
    }
    for (target, n) in json["targets"].as_object().unwrap() {
        assert_eq!(
            row(md, target)[0].parse::<u64>().unwrap(),
            n.as_u64().unwrap(),
            "frames used of {target}"
        );
    }
    for s in json["suspect_targets"].as_array().unwrap() {
        let target = s["target"].as_str().unwrap();
        // Its targets row says 0 used; its suspect row the frames left out.
        let rows: Vec<&str> = md
            .lines()
            .filter(|l| l.starts_with(&format!("| {target} |")))
            .collect();
        assert_eq!(
            rows.len(),
            2,
            "{target}: a targets row and a suspect row:\n{md}"
        );
        let suspect: Vec<&str> = rows[1].split('|').map(str::trim).collect();
        assert_eq!(
            suspect[2].parse::<u64>().unwrap(),
            s["observations"].as_u64().unwrap()
        );
        assert_printed(
            suspect[5],
            f(&s["median_residual_deg"]),
            "suspect median residual",
        );
        // When it turned inconsistent, on the plots' time axis, and the reading says so.
        let from_s: f64 = suspect[3].parse().unwrap();
        assert!((0.0..3600.0).contains(&from_s), "{}", rows[1]);
        assert!(
            md.contains(&format!(
                "{target} is a suspect target: from {} s after the first frame on",
                suspect[3]
            )),
            "{md}"
        );
    }
    for name in [
        "residual-azimuth.svg",
        "residual-elevation.svg",
        "convergence.svg",
        "los-body.svg",
    ] {
        assert!(
            md.contains(&format!("]({name})")),
            "report.md does not embed {name}"
        );
    }
    assert!(md.contains("## Reading"), "no plain-language reading");
}

/// The SVGs as Python's XML parser reads them.
fn svg_summary(dir: &Path) -> Value {
    let mut c = Command::new("python3");
    c.arg(workspace().join("tests/scripts/check_report_svg.py"))
        .arg(dir);
    let out = run(c, Duration::from_secs(60));
    assert!(
        out.status.success(),
        "an SVG does not parse: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

/// Points per stroke colour of the data lines (black and grey are axes and references).
fn points_per_colour(svg: &Value) -> Vec<u64> {
    let mut by: BTreeMap<String, u64> = BTreeMap::new();
    for p in svg["polylines"].as_array().unwrap() {
        let stroke = p["stroke"].as_str().unwrap();
        if stroke != "#000000" {
            *by.entry(stroke.to_owned()).or_default() += p["points"].as_u64().unwrap();
        }
    }
    let mut v: Vec<u64> = by.into_values().collect();
    v.sort_unstable();
    v
}

fn rejected_markers(svg: &Value) -> u64 {
    // Polygons counted by "FILL VERTICES": the markers are filled red triangles.
    svg["polygons"][format!("{REJECTED_FILL} 3")]
        .as_u64()
        .unwrap_or(0)
}

fn texts(svg: &Value) -> String {
    svg["texts"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t.as_str().unwrap())
        .collect::<Vec<_>>()
        .join("\n")
}

#[test]
fn report_numbers_equal_json_and_its_plots_hold_every_frame() {
    let tmp = tempfile::tempdir().unwrap();
    let log = simulate(
        &workspace().join("swarm-sim/scenarios/spoofed-target.toml"),
        // A seed whose flight has wrong locks (30 frames) besides the spoofed car-2.
        2,
        &tmp.path().join("flight"),
    );
    let dir = tmp.path().join("report");
    let json = calibrate_report(&log, &dir);
    let md = std::fs::read_to_string(dir.join("report.md")).expect("report.md written");
    check_markdown(&md, &json);

    // The flight must exercise the markers: wrong locks (outliers) and a spoofed target.
    let reasons = json["observations"]["rejected_frames"].as_object().unwrap();
    let reason = |k: &str| reasons.get(k).and_then(Value::as_u64).unwrap_or(0);
    assert!(reason("outlier") > 0, "no outliers in this flight: {json}");
    assert!(
        reason("suspect_target") > 0,
        "no suspect in this flight: {json}"
    );
    let rejected_frames: u64 = reasons.values().map(|v| v.as_u64().unwrap()).sum();

    let mut used_per_target: Vec<u64> = json["targets"]
        .as_object()
        .unwrap()
        .values()
        .map(|v| v.as_u64().unwrap())
        .filter(|n| *n > 0)
        .collect();
    used_per_target.sort_unstable();

    let svgs = svg_summary(&dir);
    // The residual plots also draw each suspect target's left-out frames, in its colour.
    let suspects = json["suspect_targets"].as_array().unwrap();
    let mut residual_lines = used_per_target.clone();
    residual_lines.extend(suspects.iter().map(|s| s["observations"].as_u64().unwrap()));
    residual_lines.sort_unstable();
    for name in ["residual-azimuth.svg", "residual-elevation.svg"] {
        let svg = &svgs[name];
        assert!(svg.is_object(), "{name} missing: {svgs}");
        assert_eq!(
            points_per_colour(svg),
            residual_lines,
            "{name}: points per target line vs frames used per target (and a suspect's left out)"
        );
        for s in suspects {
            let legend = format!(
                "{}: suspect, {} frames left out",
                s["target"].as_str().unwrap(),
                s["observations"]
            );
            assert!(
                texts(svg).contains(&legend),
                "{name}: legend lacks {legend}"
            );
        }
        assert_eq!(
            rejected_markers(svg),
            rejected_frames,
            "{name}: one marker per rejected frame"
        );
        let words = texts(svg);
        for (target, n) in json["targets"].as_object().unwrap() {
            assert!(
                words.contains(&format!("{target}: {n} frames used")),
                "{name}: legend lacks {target}: {words}"
            );
        }
    }
    let los = &svgs["los-body.svg"];
    assert_eq!(points_per_colour(los), used_per_target, "los-body.svg");
    // Only frames that made an observation have a line of sight: the gate's and the
    // suspect's, not alignment rejections.
    assert_eq!(
        rejected_markers(los),
        reason("outlier") + reason("suspect_target"),
        "los-body.svg: markers of rejected frames with an observation"
    );
    assert!(
        texts(los).contains(&format!(
            "spread {:.2}°",
            f(&json["optimal"]["los_spread_deg"])
        )),
        "los-body.svg does not state the spread"
    );

    // Convergence: how many cuts could be solved, as report.md says; each of the 3 panels
    // draws the estimate and ±1σ over them, the fourth the three σ.
    let solved: usize = md
        .split(" of them had enough frames")
        .next()
        .and_then(|s| s.rsplit('(').next())
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("report.md does not say how many cuts were solved"));
    assert!(solved >= 30, "only {solved} of 40 cuts solved");
    let curves = svgs["convergence.svg"]["polylines"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|p| p["points"].as_u64() == Some(solved as u64) && p["stroke"] != "#000000")
        .count();
    assert_eq!(
        curves,
        3 * 3 + 3,
        "convergence.svg curves of {solved} points"
    );

    // A file where DIR should be: a clear error, before any work, nothing on stdout.
    let blocked = tmp.path().join("blocked");
    std::fs::write(&blocked, "not a directory").unwrap();
    let out = boresight(&[
        OsStr::new("calibrate"),
        log.as_os_str(),
        OsStr::new("--vehicle"),
        OsStr::new("uav-1"),
        OsStr::new("--report"),
        blocked.as_os_str(),
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "a file in the way was accepted");
    assert!(
        stderr.contains("exists and is not a directory") && stderr.contains("blocked"),
        "unclear error: {stderr}"
    );
    assert!(out.stdout.is_empty(), "calibrated anyway: {:?}", out.stdout);
    assert_eq!(
        std::fs::read_to_string(&blocked).unwrap(),
        "not a directory",
        "the file in the way was touched"
    );
}

#[test]
fn steady_orbit_report_shows_the_held_axis() {
    let tmp = tempfile::tempdir().unwrap();
    let log = simulate(
        &workspace().join("tests/scenarios/steady-orbit.toml"),
        3,
        &tmp.path().join("flight"),
    );
    let dir = tmp.path().join("report");
    let json = calibrate_report(&log, &dir);
    let md = std::fs::read_to_string(dir.join("report.md")).unwrap();
    check_markdown(&md, &json);
    assert_eq!(json["optimal"]["observable"], Value::Bool(false), "{json}");
    let axis = &json["optimal"]["held_axis_body"];
    let printed = row(&md, "held axis (body)")[0];
    let cells: Vec<&str> = printed
        .trim_matches(|c| c == '[' || c == ']')
        .split(',')
        .map(str::trim)
        .collect();
    for k in 0..3 {
        assert_printed(cells[k], f(&axis[k]), "held axis");
    }
    assert!(md.contains("Not every axis is determined"), "{md}");
    let svgs = svg_summary(&dir);
    assert!(
        texts(&svgs["los-body.svg"]).contains("axis held at the prior"),
        "los-body.svg does not mark the held axis"
    );
    // No frame rejected in this flight: no markers anywhere.
    if json["observations"]["rejected_frames"]
        .as_object()
        .unwrap()
        .is_empty()
    {
        for name in ["residual-azimuth.svg", "los-body.svg"] {
            assert_eq!(rejected_markers(&svgs[name]), 0, "{name}");
        }
    }
}
