//! The product's shape, as separate processes: swarm-sim writes a six-UAV flight, one
//! `boresight serve` per UAV, one `boresight replay` flying the log live, all over real
//! zenoh (127.0.0.1 only, multicast off) and real iceoryx2 (a namespace of this test's
//! own). One calibrator is SIGKILLed mid-flight and restarted; garbage is published on a
//! tracked key; the live results are judged against truth and against `calibrate`.

use std::collections::BTreeMap;
use std::ffi::OsStr;
use std::path::Path;
use std::process::Command;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use boresight_e2e::{
    Child, bin, boresight, calibrate_json, seed_session, simulate, status_json, unique_root,
    wait_for, wait_for_tokens, workspace, write_config,
};
use boresight_schemas::wire::decode;
use boresight_schemas::{Calibration, Status, VehicleId};
use boresight_transport::names::Names;
use serde_json::Value;
use zenoh::Wait;
use zenoh::query::ConsolidationMode;

const UAVS: [&str; 6] = ["uav-1", "uav-2", "uav-3", "uav-4", "uav-5", "uav-6"];
const KILLED: &str = "uav-3";

fn serve(config: &Path, vehicle: &str, log: &Path) -> Child {
    let mut c = Command::new(bin("boresight"));
    c.args(["serve", "--vehicle", vehicle, "--config"])
        .arg(config);
    c.env("RUST_LOG", "info,zenoh=warn");
    Child::spawn(c, log.to_path_buf())
}

fn truth_angle_deg(c: &Calibration, truth_deg: [f64; 3]) -> f64 {
    let [w, x, y, z] = c.pod_from_body_wxyz;
    let est = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z));
    let [ty, tp, tr] = truth_deg.map(f64::to_radians);
    // MODEL.md: R_pod_body = Rx(roll)·Ry(pitch)·Rz(yaw), nalgebra's active Rz·Ry·Rx inverted.
    let truth = nalgebra::UnitQuaternion::from_euler_angles(tr, tp, ty).inverse();
    est.angle_to(&truth).to_degrees()
}

fn query_calibrations(session: &zenoh::Session, names: &Names) -> BTreeMap<String, Calibration> {
    let replies = session
        .get(names.all_calibrations())
        .consolidation(ConsolidationMode::None)
        .timeout(Duration::from_secs(3))
        .wait()
        .expect("query");
    let mut out = BTreeMap::new();
    while let Ok(reply) = replies.recv() {
        if let Ok(sample) = reply.result()
            && let Ok(c) = decode::<Calibration>(&sample.payload().to_bytes())
        {
            out.insert(c.vehicle.to_string(), c);
        }
    }
    out
}

#[test]
fn a_simulated_swarm_calibrates_itself_over_zenoh_and_iceoryx2() {
    let dir = tempfile::tempdir().unwrap();
    let log = simulate(
        &workspace().join("swarm-sim/scenarios/swarm-demo.toml"),
        1,
        &dir.path().join("sim"),
    );
    let truth: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("sim/truth.json")).unwrap())
            .unwrap();

    // Offline references: the same engine through `calibrate`.
    let mut offline = BTreeMap::new();
    for uav in UAVS {
        offline.insert(uav, calibrate_json(&log, uav));
    }

    // The test's own zenoh session is the seed every process connects to.
    let root = unique_root("swarm");
    let names = Names::new(root.clone());
    let (session, seed) = seed_session();
    let statuses: Arc<Mutex<BTreeMap<String, Status>>> = Arc::default();
    let _status_sub = {
        let statuses = statuses.clone();
        session
            .declare_subscriber(format!("{root}/*/status"))
            .callback(move |s| {
                if let (Ok(st), Ok(mut map)) =
                    (decode::<Status>(&s.payload().to_bytes()), statuses.lock())
                {
                    map.insert(st.vehicle.to_string(), st);
                }
            })
            .wait()
            .unwrap()
    };

    let config = dir.path().join("boresight.toml");
    write_config(&config, &root, &dir.path().join("state"), &seed);
    let mut calibrators: BTreeMap<&str, Child> = UAVS
        .iter()
        .map(|u| (*u, serve(&config, u, &dir.path().join(format!("{u}.log")))))
        .collect();
    wait_for_tokens(&session, &names, UAVS.len(), Duration::from_secs(30));

    let mut replay_cmd = Command::new(bin("boresight"));
    replay_cmd
        .arg("replay")
        .arg(&log)
        .args(["--speed", "2", "--wait-s", "20", "--config"])
        .arg(&config);
    for u in UAVS {
        replay_cmd.args(["--vehicle", u]);
    }
    let mut replay = Child::spawn(replay_cmd, dir.path().join("replay.log"));
    let started = Instant::now();

    // Garbage on a key a calibrator is subscribed to (uav-5 tracks ugv-2 all flight).
    std::thread::sleep(Duration::from_secs(8));
    let bad_key = format!("{root}/ugv-2/geo");
    for garbage in [
        &b"\x00"[..],
        b"not postcard",
        &[1, 5, 0xff, 0xff],
        &[9; 64],
        b"",
    ] {
        session.put(&bad_key, garbage.to_vec()).wait().unwrap();
    }

    // A crash mid-flight: SIGKILL, then a restart from the persisted state.
    std::thread::sleep(Duration::from_secs(8));
    let killed = calibrators.get_mut(KILLED).unwrap();
    killed.kill_hard();
    let before_kill = query_calibrations(&session, &names);
    std::thread::sleep(Duration::from_secs(2));
    calibrators.insert(
        KILLED,
        serve(
            &config,
            KILLED,
            &dir.path().join(format!("{KILLED}-restarted.log")),
        ),
    );

    let status = wait_for("the replay to finish", Duration::from_secs(120), || {
        replay.process.try_wait().ok().flatten()
    });
    assert!(status.success(), "replay failed:\n{}", replay.log_text());
    eprintln!("replay took {:.1} s", started.elapsed().as_secs_f64());
    // The calibrators align their last frames once the streams go quiet, then publish.
    std::thread::sleep(Duration::from_secs(5));
    let live = query_calibrations(&session, &names);

    for uav in UAVS {
        let c = live
            .get(uav)
            .unwrap_or_else(|| panic!("no calibration from {uav}"));
        let m = &truth["vehicles"][uav]["mount_deg"];
        let truth_deg = [0, 1, 2].map(|i| m[i].as_f64().unwrap());
        let err = truth_angle_deg(c, truth_deg);
        // The demo's σ per axis is 0.01–0.05°: 0.12° is > 2.5σ of the total angle.
        assert!(err < 0.12, "{uav}: {err:.3}° from truth ({c:?})");
        assert!(c.observable && c.converged, "{uav}: {c:?}");
        let off = &offline[uav]["optimal"];
        let off_deg = [
            off["yaw_deg"].as_f64().unwrap(),
            off["pitch_deg"].as_f64().unwrap(),
            off["roll_deg"].as_f64().unwrap(),
        ];
        let live_deg = [c.yaw_rad, c.pitch_rad, c.roll_rad].map(f64::to_degrees);
        if uav != KILLED {
            // Same frames, same engine; only the order of outlier gating differs
            // (warm-up then streaming vs all at once): within 0.02° on every axis.
            for k in 0..3 {
                assert!(
                    (live_deg[k] - off_deg[k]).abs() < 0.02,
                    "{uav} axis {k}: live {} vs offline {}",
                    live_deg[k],
                    off_deg[k]
                );
            }
            let used = offline[uav]["observations"]["used"].as_u64().unwrap();
            let rejected = statuses
                .lock()
                .unwrap()
                .get(uav)
                .map(|st| st.rejected.clone());
            assert!(
                c.observations_used as f64 > 0.97 * used as f64,
                "{uav}: {} of {used}; live rejected {rejected:?}, offline {}",
                c.observations_used,
                offline[uav]["observations"]
            );
        }
    }
    // Target switching: the UAVs that switch were calibrated on two or more targets.
    let switching = UAVS.iter().filter(|u| live[**u].targets.len() >= 2).count();
    assert!(switching >= 4, "only {switching} UAVs used several targets");

    // The restarted calibrator resumed from its persisted state and went on.
    let restarted = calibrators[KILLED].log_text();
    assert!(
        restarted.contains("resuming from the persisted calibration"),
        "{restarted}"
    );
    if let Some(before) = before_kill.get(KILLED) {
        assert!(
            live[KILLED].observations_used > before.observations_used,
            "no progress after restart"
        );
    }
    // Its peer uav-6 tracks uav-3 late in the flight: it got uav-3's geo after the restart.
    let peer = live["uav-6"]
        .targets
        .iter()
        .find(|t| t.target.as_str() == KILLED)
        .map_or(0, |t| t.observations);
    assert!(peer > 300, "uav-6 used {peer} frames of the restarted peer");

    // Garbage was counted and ignored.
    let st = statuses
        .lock()
        .unwrap()
        .get("uav-5")
        .cloned()
        .expect("uav-5 status");
    assert!(st.bad_payloads >= 5, "{st:?}");
    // After the flight the ground units' tokens are gone: reported lost, estimate kept.
    wait_for(
        "uav-5 to report ugv-2 lost",
        Duration::from_secs(15),
        || {
            let map = statuses.lock().ok()?;
            let s = map.get("uav-5")?;
            s.lost_targets
                .contains(&VehicleId::new("ugv-2").ok()?)
                .then_some(())
        },
    );
    assert!(
        query_calibrations(&session, &names)
            .get("uav-5")
            .is_some_and(|c| c.converged)
    );

    // `boresight status` (a process of its own) lists every calibrator.
    let listed = status_json(&config);
    let listed: Vec<&str> = listed
        .iter()
        .map(|c| c["vehicle"].as_str().unwrap())
        .collect();
    assert_eq!(listed, UAVS.to_vec());
    let out = boresight(&[
        OsStr::new("status"),
        OsStr::new("--vehicle"),
        OsStr::new("uav-2"),
        OsStr::new("--config"),
        config.as_os_str(),
    ]);
    let table = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && table.contains("uav-2") && !table.contains("uav-1 "),
        "{table}"
    );

    // Clean shutdown on SIGTERM, state persisted.
    for (uav, child) in calibrators.iter_mut() {
        assert!(
            child.terminate(Duration::from_secs(10)),
            "{uav} did not exit cleanly:\n{}",
            child.log_text()
        );
        assert!(
            dir.path()
                .join(format!("state/{uav}.calibration.json"))
                .exists()
        );
    }
    session.close().wait().unwrap();
}
