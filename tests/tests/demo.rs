//! The README's main command, `boresight demo --json`, as a user runs it: a real process
//! that must end with every simulated UAV calibrated close to its truth.

use std::process::Command;
use std::time::Duration;

use boresight_e2e::{bin, run};
use serde_json::Value;

#[test]
fn demo_calibrates_every_uav_of_the_swarm() {
    let mut c = Command::new(bin("boresight"));
    // 4× keeps CI short; the estimate depends on the data, not on the replay speed.
    c.args(["demo", "--json", "--speed", "4"]);
    let out = run(c, Duration::from_secs(240));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "demo failed:\n{stderr}");
    let summary: Value = serde_json::from_slice(&out.stdout).expect("one JSON array on stdout");
    let rows = summary.as_array().expect("array");
    assert!(rows.len() >= 6, "{summary}");
    for row in rows {
        let keys = [
            "vehicle",
            "truth_deg",
            "estimate_deg",
            "error_deg",
            "converged",
        ];
        assert!(keys.iter().all(|k| row.get(k).is_some()), "{row}");
        // Reported σ is 0.01–0.05° per axis in this swarm: 0.12° is > 2.5σ of the angle.
        let err = row["error_deg"].as_f64().unwrap();
        assert!(err < 0.12, "{row}");
        assert_eq!(row["converged"], Value::Bool(true), "{row}");
    }
    // The live table went to stderr, not into the JSON.
    assert!(stderr.contains("boresight demo"), "{stderr}");
}

/// A generated swarm of 100 UAVs (17 cells of mixed fixed-wing and rotary UAVs, ground
/// units and peers as targets, switching mid-flight) flown live through the fleet
/// services into one host: every UAV converges within 0.2° of its truth. Half speed
/// keeps a debug build of simulator, transports and 100 calibrators inside real time on
/// CI's two cores; the estimate depends on the data, not on the speed.
#[test]
fn a_generated_hundred_uav_swarm_converges() {
    let mut c = Command::new(bin("boresight"));
    c.args([
        "demo",
        "--json",
        "--uavs",
        "100",
        "--duration-s",
        "75",
        "--speed",
        "0.5",
    ]);
    let out = run(c, Duration::from_secs(600));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "demo failed:\n{stderr}");
    let summary: Value = serde_json::from_slice(&out.stdout).expect("one JSON array on stdout");
    let rows = summary.as_array().expect("array");
    assert_eq!(rows.len(), 100, "{summary}");
    let bad: Vec<&Value> = rows
        .iter()
        .filter(|r| {
            !(r["converged"] == Value::Bool(true)
                && r["error_deg"].as_f64().is_some_and(|e| e < 0.2))
        })
        .collect();
    assert!(
        bad.is_empty(),
        "{} UAVs not converged within 0.2°: {bad:?}",
        bad.len()
    );
    // The compact live view, not a hundred rows.
    assert!(stderr.contains("100 UAVs:"), "{stderr}");
    eprintln!(
        "{}",
        stderr
            .lines()
            .filter(|l| l.starts_with("run:"))
            .collect::<String>()
    );
}
