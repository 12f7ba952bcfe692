//! The same scenario and seed give byte-identical files; another seed does not.

use std::path::PathBuf;

use swarm_sim::{Scenario, output, simulate};

fn shipped(name: &str) -> Scenario {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("scenarios")
        .join(name);
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    Scenario::from_toml(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn files(scenario: &Scenario, seed: u64) -> (String, String) {
    let out = simulate(scenario, seed).expect("simulates");
    (
        output::log_text(&out).expect("log"),
        output::truth_text(&out).expect("truth"),
    )
}

#[test]
fn same_seed_same_bytes_other_seed_other_bytes() {
    let scenario = shipped("level-pass.toml");
    let a = files(&scenario, 7);
    let b = files(&scenario, 7);
    assert_eq!(a.0, b.0, "log differs between two runs with the same seed");
    assert_eq!(a.1, b.1);
    let c = files(&scenario, 8);
    assert_ne!(a.0, c.0, "a different seed gave the same log");
    assert_eq!(a.1, c.1, "truth does not depend on the seed");
}

#[test]
fn written_files_match_and_parse_back() {
    let scenario = shipped("level-pass.toml");
    let dir = std::env::temp_dir().join(format!("swarm-sim-det-{}", std::process::id()));
    let out = simulate(&scenario, 3).expect("simulates");
    output::write_run(&out, &dir).expect("writes");
    let log = std::fs::read(dir.join("log.jsonl")).expect("log exists");
    assert_eq!(log, output::log_text(&out).expect("log").into_bytes());
    let read = boresight_schemas::jsonl::read_log(log.as_slice());
    assert!(
        read.rejected.is_empty(),
        "the schema rejects lines: {:?}",
        read.rejected.first()
    );
    assert_eq!(read.messages.len(), out.messages.len());
    let stamps: Vec<u64> = read.messages.iter().map(|(_, m)| m.stamp_ns()).collect();
    assert!(
        stamps.windows(2).all(|w| w[0] <= w[1]),
        "log is not time-ordered"
    );
    let truth: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("truth.json")).expect("truth exists"))
            .expect("json");
    assert_eq!(
        truth["vehicles"]["uav-1"]["mount_deg"],
        serde_json::json!([4.0, 8.0, 0.5])
    );
    assert_eq!(
        truth["vehicles"]["uav-1"]["lever_arm_m"],
        serde_json::json!([0.8, 0.0, 0.2])
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn every_shipped_scenario_runs() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("scenarios");
    let mut names: Vec<_> = std::fs::read_dir(&dir)
        .expect("scenarios dir")
        .filter_map(|e| e.ok().map(|e| e.file_name().to_string_lossy().into_owned()))
        .filter(|n| n.ends_with(".toml"))
        .collect();
    names.sort();
    assert!(names.len() >= 3, "ship a few scenarios: {names:?}");
    for name in names {
        let out = simulate(&shipped(&name), 1).unwrap_or_else(|e| panic!("{name}: {e}"));
        for (vehicle, s) in &out.stats {
            assert!(
                s.tracked > 100,
                "{name}: {vehicle} tracked only {} frames: {s:?}",
                s.tracked
            );
        }
    }
}
