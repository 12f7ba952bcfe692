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
