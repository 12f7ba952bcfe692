//! The report of a simulated flight with a spoofed target and wrong locks, in process:
//! the engine's ledger agrees with the simulator's truth of which frames were wrong locks;
//! the files are written, deterministic.

use std::collections::BTreeMap;

use boresight_engine::calibrate::{CalibrationConfig, calibrate_messages_with_ledger};
use boresight_engine::wahba::Prior;
use boresight_report::{Inputs, ReportDir, files};
use boresight_schemas::VehicleId;
use boresight_schemas::fate::{FrameFate, FrameReject};

fn flight() -> swarm_sim::SimOutput {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../swarm-sim/scenarios/spoofed-target.toml"
    );
    let scenario = swarm_sim::Scenario::from_toml(&std::fs::read_to_string(path).unwrap()).unwrap();
    swarm_sim::simulate(&scenario, 2).unwrap()
}

#[test]
fn the_ledger_marks_wrong_locks_as_outliers_and_the_spoofed_target_as_suspect() {
    let sim = flight();
    let vehicle = VehicleId::new("uav-1".to_string()).unwrap();
    let config = CalibrationConfig::default();
    let prior = Prior::default();
    let (report, frames) =
        calibrate_messages_with_ledger(&sim.messages, &vehicle, &config, &prior).unwrap();

    // Every frame of the vehicle is accounted for exactly once.
    let tracks = sim.frames.iter().filter(|f| f.vehicle == "uav-1").count();
    assert_eq!(frames.len(), tracks);
    let mut per_target: BTreeMap<VehicleId, usize> = BTreeMap::new();
    for f in frames.iter().filter(|f| f.fate.is_used()) {
        *per_target.entry(f.target.clone()).or_default() += 1;
    }
    assert_eq!(per_target, report.targets);

    // The simulator's truth: which frames locked onto the wrong object.
    let wrong: BTreeMap<u64, bool> = sim
        .frames
        .iter()
        .filter(|f| f.vehicle == "uav-1")
        .map(|f| (f.stamp_ns, f.wrong_lock))
        .collect();
    let outliers: Vec<u64> = frames
        .iter()
        .filter(|f| f.fate == FrameFate::Rejected(FrameReject::Outlier))
        .map(|f| f.stamp_ns)
        .collect();
    assert!(!outliers.is_empty(), "this flight has wrong locks");
    let true_outliers = outliers.iter().filter(|s| wrong[s]).count();
    // The gate rejects wrong locks, not good frames (a handful of noise tails at most).
    assert!(
        true_outliers * 10 >= outliers.len() * 9,
        "{true_outliers} of {} outliers were wrong locks",
        outliers.len()
    );
    let used_wrong = frames
        .iter()
        .filter(|f| f.fate.is_used() && wrong[&f.stamp_ns])
        .count();
    assert!(
        used_wrong * 100 <= report.used(),
        "{used_wrong} wrong locks used"
    );
    // car-2 is the spoofed one: all its frames that made an observation are suspect.
    assert!(
        frames
            .iter()
            .filter(|f| f.target.as_str() == "car-2")
            .all(|f| !f.fate.is_used())
    );

    let dir = tempfile::tempdir().unwrap();
    let inputs = Inputs {
        log: std::path::Path::new("spoofed-target/log.jsonl"),
        messages: &sim.messages,
        vehicle: &vehicle,
        config: &config,
        prior: &prior,
        report: &report,
        ledger: &frames,
        bad_records: 0,
    };
    let start = std::time::Instant::now();
    let written = ReportDir::create(dir.path())
        .unwrap()
        .write(&inputs)
        .unwrap();
    eprintln!("report in {:?}", start.elapsed());
    assert_eq!(written, dir.path().join(files::REPORT));
    let again = tempfile::tempdir().unwrap();
    ReportDir::create(again.path())
        .unwrap()
        .write(&inputs)
        .unwrap();
    for name in [
        files::REPORT,
        files::RESIDUAL_AZIMUTH,
        files::RESIDUAL_ELEVATION,
        files::CONVERGENCE,
        files::LOS_BODY,
    ] {
        let a = std::fs::read(dir.path().join(name)).unwrap();
        assert!(!a.is_empty(), "{name} empty");
        assert_eq!(
            a,
            std::fs::read(again.path().join(name)).unwrap(),
            "{name} differs"
        );
    }
    if let Ok(keep) = std::env::var("BORESIGHT_REPORT_KEEP") {
        for entry in std::fs::read_dir(dir.path()).unwrap() {
            let entry = entry.unwrap();
            std::fs::create_dir_all(&keep).unwrap();
            std::fs::copy(
                entry.path(),
                std::path::Path::new(&keep).join(entry.file_name()),
            )
            .unwrap();
        }
    }
}
