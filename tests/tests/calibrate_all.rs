//! `boresight calibrate --all` and repeated `--vehicle` as real processes on real logs:
//! one reading gives every vehicle the answer it gets alone; the log reader's limits
//! (long lines, a byte-order mark, floods of bad lines); no progress drawing or colour
//! codes when stderr is not a terminal.

use std::ffi::OsStr;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::Output;

use boresight_e2e::{bin, boresight, run, simulate, workspace};
use serde_json::Value;

fn scenario(rel: &str) -> PathBuf {
    workspace().join(rel)
}

fn calibrate(log: &Path, extra: &[&str]) -> Output {
    let mut args: Vec<&OsStr> = vec![OsStr::new("calibrate"), log.as_os_str()];
    args.extend(extra.iter().map(OsStr::new));
    boresight(&args)
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// Every stdout line as one JSON object.
fn json_lines(out: &Output) -> Vec<Value> {
    assert!(out.status.success(), "calibrate failed: {}", stderr(out));
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("not JSON ({e}): {l}")))
        .collect()
}

fn one_json(out: &Output) -> Value {
    let lines = json_lines(out);
    assert_eq!(lines.len(), 1, "one object expected");
    lines.into_iter().next().unwrap()
}

#[test]
fn all_gives_every_vehicle_the_answer_it_gets_alone() {
    let dir = tempfile::tempdir().unwrap();
    let log = simulate(
        &scenario("swarm-sim/scenarios/swarm-demo.toml"),
        11,
        dir.path(),
    );
    let all = json_lines(&calibrate(&log, &["--all", "--json"]));
    let truth: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("truth.json")).unwrap())
            .unwrap();
    let uavs: Vec<String> = truth["vehicles"]
        .as_object()
        .unwrap()
        .keys()
        .filter(|k| k.starts_with("uav"))
        .cloned()
        .collect();
    let names: Vec<String> = all
        .iter()
        .map(|v| v["vehicle"].as_str().unwrap().to_owned())
        .collect();
    assert_eq!(names, uavs, "one line per UAV, in id order");
    for object in &all {
        let id = object["vehicle"].as_str().unwrap();
        let alone = one_json(&calibrate(&log, &["--vehicle", id, "--json"]));
        assert_eq!(object, &alone, "{id}: --all differs from --vehicle {id}");
        // And the answer is right: within 4σ of the simulator's truth.
        let m = &truth["vehicles"][id]["mount_deg"];
        for (k, key) in ["yaw_deg", "pitch_deg", "roll_deg"].iter().enumerate() {
            let est = object["optimal"][key].as_f64().unwrap();
            let sigma = object["optimal"]["sigma_deg"][k].as_f64().unwrap();
            let t = m[k].as_f64().unwrap();
            assert!(
                (est - t).abs() < 4.0 * sigma.max(0.01),
                "{id} {key}: {est} vs {t} (σ {sigma})"
            );
        }
    }
    // The same exercise as one file per vehicle (`calibrate uav-*.jsonl --all`): merged
    // in stamp order and read once, every vehicle gets the same answer.
    let mut per_vehicle: std::collections::BTreeMap<String, String> = Default::default();
    for line in std::fs::read_to_string(&log).unwrap().lines() {
        let v: Value = serde_json::from_str(line).unwrap();
        let file = per_vehicle
            .entry(v["vehicle"].as_str().unwrap().to_string())
            .or_default();
        file.push_str(line);
        file.push('\n');
    }
    assert!(
        per_vehicle.len() > uavs.len(),
        "ground units have files too"
    );
    let mut files: Vec<PathBuf> = Vec::new();
    for (vehicle, text) in &per_vehicle {
        let path = dir.path().join(format!("{vehicle}.jsonl"));
        std::fs::write(&path, text).unwrap();
        files.push(path);
    }
    let mut args: Vec<&OsStr> = vec![OsStr::new("calibrate")];
    args.extend(files.iter().map(|p| p.as_os_str()));
    args.extend([OsStr::new("--all"), OsStr::new("--json")]);
    let split = boresight(&args);
    assert_eq!(
        json_lines(&split),
        all,
        "one file per vehicle differs from one log"
    );
    assert!(
        !stderr(&split).contains("second reading"),
        "the files were read twice: {}",
        stderr(&split)
    );
    // A reader that closes the pipe at once (`| head -0`): a quiet end with SIGPIPE's
    // status, no panic, no error message.
    for command in [
        vec![
            OsStr::new("calibrate"),
            log.as_os_str(),
            OsStr::new("--all"),
            OsStr::new("--json"),
        ],
        vec![OsStr::new("convert"), log.as_os_str()],
    ] {
        let mut child = std::process::Command::new(bin("boresight"))
            .args(&command)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        drop(child.stdout.take());
        let out = child.wait_with_output().unwrap();
        let text = stderr(&out);
        assert_eq!(out.status.code(), Some(141), "{command:?}: {text}");
        assert!(
            !text.contains("panicked") && !text.contains("error"),
            "{command:?}: {text}"
        );
    }
    // Two named vehicles: those two lines, the same.
    let two = json_lines(&calibrate(
        &log,
        &["--vehicle", &uavs[2], "--vehicle", &uavs[0], "--json"],
    ));
    assert_eq!(two, vec![all[0].clone(), all[2].clone()]);
    // The table: one block per vehicle.
    let table = calibrate(&log, &["--all"]);
    assert!(table.status.success(), "{}", stderr(&table));
    let text = String::from_utf8_lossy(&table.stdout);
    for id in &uavs {
        assert_eq!(
            text.matches(&format!("pod installation error of {id}\n"))
                .count(),
            1,
            "{text}"
        );
    }
}

#[test]
fn an_unknown_vehicle_among_several_is_an_error_line_and_a_failure() {
    let dir = tempfile::tempdir().unwrap();
    let log = simulate(
        &scenario("swarm-sim/scenarios/level-pass.toml"),
        7,
        dir.path(),
    );
    let out = calibrate(
        &log,
        &["--vehicle", "uav-1", "--vehicle", "nobody", "--json"],
    );
    assert!(!out.status.success());
    let lines: Vec<Value> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 2, "{lines:?}");
    assert_eq!(lines[0]["vehicle"], "nobody");
    assert!(
        lines[0]["error"]
            .as_str()
            .unwrap()
            .contains("no track messages")
    );
    assert_eq!(lines[1]["vehicle"], "uav-1");
    assert!(lines[1]["optimal"]["yaw_deg"].is_f64());
    assert!(
        stderr(&out).contains("1 of 2 vehicles could not be calibrated"),
        "{}",
        stderr(&out)
    );
}

/// The log with `edit` applied to its bytes, written next to it.
fn edited(log: &Path, name: &str, edit: impl FnOnce(Vec<u8>) -> Vec<u8>) -> PathBuf {
    let bytes = std::fs::read(log).unwrap();
    let path = log.with_file_name(name);
    std::fs::write(&path, edit(bytes)).unwrap();
    path
}

/// The calibration without the counts of bad records (which the edits change).
fn estimate(mut v: Value) -> Value {
    v["observations"]["bad_lines"] = Value::Null;
    v["observations"]["rejected"] = Value::Null;
    v
}

#[test]
fn a_byte_order_mark_long_lines_and_floods_of_garbage_are_bounded() {
    let dir = tempfile::tempdir().unwrap();
    let log = simulate(
        &scenario("swarm-sim/scenarios/level-pass.toml"),
        7,
        dir.path(),
    );
    let clean = one_json(&calibrate(&log, &["--vehicle", "uav-1", "--json"]));
    assert_eq!(clean["observations"]["bad_lines"], 0);

    // A UTF-8 BOM before the first (camera) line: read as if absent.
    let bom = edited(&log, "bom.jsonl", |b| {
        [b"\xEF\xBB\xBF".as_slice(), &b].concat()
    });
    let out = calibrate(&bom, &["--vehicle", "uav-1", "--json"]);
    assert_eq!(one_json(&out), clean, "{}", stderr(&out));

    // A line just over the 1 MiB cap after line 3: reported by number, counted, skipped;
    // the lines after it are read.
    let long = edited(&log, "long.jsonl", |b| {
        let cut = b
            .iter()
            .enumerate()
            .filter(|(_, c)| **c == b'\n')
            .nth(2)
            .unwrap()
            .0
            + 1;
        let mut out = b[..cut].to_vec();
        out.extend(std::iter::repeat_n(b'x', (1 << 20) + 100));
        out.push(b'\n');
        out.extend_from_slice(&b[cut..]);
        out
    });
    let out = calibrate(&long, &["--vehicle", "uav-1", "--json"]);
    let json = one_json(&out);
    assert!(
        stderr(&out).contains("line 4: too long (> 1048576 bytes)"),
        "{}",
        stderr(&out)
    );
    assert_eq!(json["observations"]["bad_lines"], 1);
    assert_eq!(estimate(json), estimate(clean.clone()));

    // 200 000 garbage lines: counted, 20 described, the rest in one summary line.
    let n = 200_000;
    let flood = edited(&log, "flood.jsonl", |mut b| {
        for i in 0..n {
            writeln!(b, "garbage {i} {{not json").unwrap();
        }
        b
    });
    let out = calibrate(&flood, &["--vehicle", "uav-1", "--json"]);
    let json = one_json(&out);
    assert_eq!(json["observations"]["bad_lines"], n);
    assert_eq!(estimate(json), estimate(clean));
    let err = stderr(&out);
    assert_eq!(
        err.lines().filter(|l| l.contains("does not parse")).count(),
        20,
        "{err}"
    );
    assert!(
        err.contains(&format!("… and {} more bad lines", n - 20)),
        "{err}"
    );
    assert!(err.len() < 8_000, "stderr is {} bytes", err.len());
}

#[test]
fn piped_stderr_gets_no_progress_drawing_and_no_colour() {
    let dir = tempfile::tempdir().unwrap();
    let log = simulate(
        &scenario("swarm-sim/scenarios/swarm-demo.toml"),
        2,
        dir.path(),
    );
    let out = calibrate(&log, &["--all", "--json"]);
    assert!(out.status.success(), "{}", stderr(&out));
    for (what, bytes) in [("stderr", &out.stderr), ("stdout", &out.stdout)] {
        assert!(!bytes.contains(&0x1b), "escape code on calibrate's {what}");
        assert!(
            !bytes.contains(&b'\r'),
            "carriage return on calibrate's {what}"
        );
    }
    // swarm-sim's log lines (it logs per vehicle at info): plain text in a pipe.
    let mut c = std::process::Command::new(bin("swarm-sim"));
    c.arg("run")
        .arg(scenario("swarm-sim/scenarios/level-pass.toml"))
        .arg("--out")
        .arg(dir.path().join("again"));
    let sim = run(c, std::time::Duration::from_secs(120));
    assert!(sim.status.success());
    assert!(!sim.stderr.is_empty(), "swarm-sim logged nothing to judge");
    assert!(
        !sim.stderr.contains(&0x1b),
        "colour codes in swarm-sim's piped log: {}",
        String::from_utf8_lossy(&sim.stderr)
    );
}
