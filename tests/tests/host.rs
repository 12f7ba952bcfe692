//! A calibrator host is N lone calibrators in one process: the same flight through six
//! `boresight serve --vehicle X` processes and through one `boresight serve --vehicle …`
//! host gives the same calibrations (≤ 1e-9°), and a host SIGKILLed mid-flight resumes
//! every vehicle from its state file. Real processes, real zenoh (127.0.0.1, multicast
//! off) and iceoryx2 under a root of this test's own.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;
use std::time::Duration;

use boresight_e2e::{
    Child, bin, seed_session, serve, simulate, unique_root, wait_for, wait_for_tokens, workspace,
    write_config,
};
use boresight_transport::names::Names;
use serde_json::Value;
use zenoh::Wait;

const UAVS: [&str; 6] = ["uav-1", "uav-2", "uav-3", "uav-4", "uav-5", "uav-6"];

fn replay(config: &Path, log: &Path, out: &Path) -> Child {
    let mut c = Command::new(bin("boresight"));
    c.arg("replay")
        .arg(log)
        .args(["--speed", "2", "--wait-s", "30", "--config"])
        .arg(config);
    for u in UAVS {
        c.args(["--vehicle", u]);
    }
    Child::spawn(c, out.to_path_buf())
}

fn wait_alive(session: &zenoh::Session, names: &Names) {
    wait_for_tokens(session, names, UAVS.len(), Duration::from_secs(60));
}

/// The final calibration each calibrator persisted at shutdown: quaternion w, x, y, z.
fn persisted(state: &Path) -> BTreeMap<String, (Vec<f64>, Value)> {
    UAVS.iter()
        .map(|u| {
            let path = state.join(format!("{u}.calibration.json"));
            let text = std::fs::read_to_string(&path)
                .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            let v: Value = serde_json::from_str(&text).unwrap();
            let cal = v["calibration"].clone();
            let q = cal["pod_from_body_wxyz"]
                .as_array()
                .unwrap_or_else(|| panic!("{u}: no calibration persisted: {text}"))
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect();
            (u.to_string(), (q, cal))
        })
        .collect()
}

/// Angle between two rotations given as unit quaternions, degrees: 4·asin(|a ∓ b|/2),
/// which stays exact for nearly equal rotations (acos of their dot product does not:
/// it turns one rounding error of 1e-16 into 1e-6°).
fn angle_deg(a: &[f64], b: &[f64]) -> f64 {
    let dot: f64 = a.iter().zip(b).map(|(x, y)| x * y).sum();
    let sign = if dot < 0.0 { -1.0 } else { 1.0 };
    let chord = a
        .iter()
        .zip(b)
        .map(|(x, y)| (x - sign * y).powi(2))
        .sum::<f64>()
        .sqrt();
    (4.0 * (chord / 2.0).min(1.0).asin()).to_degrees()
}

fn truth_angle_deg(q: &[f64], truth_deg: [f64; 3]) -> f64 {
    let est = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
        q[0], q[1], q[2], q[3],
    ));
    let [ty, tp, tr] = truth_deg.map(f64::to_radians);
    // MODEL.md: R_pod_body = Rx(roll)·Ry(pitch)·Rz(yaw), nalgebra's active Rz·Ry·Rx inverted.
    let truth = nalgebra::UnitQuaternion::from_euler_angles(tr, tp, ty).inverse();
    est.angle_to(&truth).to_degrees()
}

/// Flies the log once through `calibrators` (already started), then stops them cleanly.
fn fly(
    session: &zenoh::Session,
    names: &Names,
    config: &Path,
    log: &Path,
    dir: &Path,
    tag: &str,
    calibrators: &mut [Child],
) {
    wait_alive(session, names);
    let mut r = replay(config, log, &dir.join(format!("replay-{tag}.log")));
    let status = wait_for("the replay to finish", Duration::from_secs(180), || {
        r.process.try_wait().ok().flatten()
    });
    assert!(status.success(), "replay failed:\n{}", r.log_text());
    // The calibrators align their last frames once the streams go quiet.
    std::thread::sleep(Duration::from_secs(4));
    for c in calibrators.iter_mut() {
        assert!(
            c.terminate(Duration::from_secs(15)),
            "a calibrator did not exit cleanly:\n{}",
            c.log_text()
        );
    }
}

#[test]
fn a_host_of_six_equals_six_lone_calibrators_and_resumes_all_after_sigkill() {
    let dir = tempfile::tempdir().unwrap();
    let log = simulate(
        &workspace().join("swarm-sim/scenarios/swarm-demo.toml"),
        1,
        &dir.path().join("sim"),
    );
    let truth: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("sim/truth.json")).unwrap())
            .unwrap();
    let (session, seed) = seed_session();

    // Six lone calibrators.
    let root = unique_root("lone");
    let names = Names::new(root.clone());
    let config = dir.path().join("lone.toml");
    let lone_state = dir.path().join("lone-state");
    write_config(&config, &root, &lone_state, &seed);
    let mut lone: Vec<Child> = UAVS
        .iter()
        .map(|u| serve(&config, &[u], &dir.path().join(format!("lone-{u}.log"))))
        .collect();
    fly(
        &session,
        &names,
        &config,
        &log,
        dir.path(),
        "lone",
        &mut lone,
    );
    let lone_cal = persisted(&lone_state);

    // One host of six.
    let root = unique_root("host");
    let names = Names::new(root.clone());
    let config = dir.path().join("host.toml");
    let host_state = dir.path().join("host-state");
    write_config(&config, &root, &host_state, &seed);
    let mut host = vec![serve(&config, &UAVS, &dir.path().join("host.log"))];
    fly(
        &session,
        &names,
        &config,
        &log,
        dir.path(),
        "host",
        &mut host,
    );
    let host_cal = persisted(&host_state);

    for u in UAVS {
        let (a, ca) = &lone_cal[u];
        let (b, cb) = &host_cal[u];
        let d = angle_deg(a, b);
        assert!(
            d <= 1e-9,
            "{u}: host and lone differ by {d:e}°\nlone {ca}\nhost {cb}"
        );
        assert_eq!(ca["observations_used"], cb["observations_used"], "{u}");
        let m = &truth["vehicles"][u]["mount_deg"];
        let truth_deg = [0, 1, 2].map(|i| m[i].as_f64().unwrap());
        let err = truth_angle_deg(b, truth_deg);
        // The demo's σ per axis is 0.01–0.05°: 0.12° is > 2.5σ of the total angle.
        assert!(
            err < 0.12 && cb["converged"] == true,
            "{u}: {err:.3}° from truth: {cb}"
        );
    }

    // SIGKILL of the host mid-flight: a restarted host resumes every vehicle.
    let root = unique_root("kill");
    let names = Names::new(root.clone());
    let config = dir.path().join("kill.toml");
    let kill_state = dir.path().join("kill-state");
    write_config(&config, &root, &kill_state, &seed);
    let mut first = serve(&config, &UAVS, &dir.path().join("kill-first.log"));
    wait_alive(&session, &names);
    let mut r = replay(&config, &log, &dir.path().join("replay-kill.log"));
    // Until every vehicle has persisted a calibration, then kill.
    wait_for(
        "every vehicle's persisted calibration",
        Duration::from_secs(90),
        || {
            UAVS.iter()
                .all(|u| {
                    std::fs::read_to_string(kill_state.join(format!("{u}.calibration.json")))
                        .ok()
                        .and_then(|t| serde_json::from_str::<Value>(&t).ok())
                        .is_some_and(|v| v["segment"]["used"].as_u64().unwrap_or(0) > 500)
                })
                .then_some(())
        },
    );
    first.kill_hard();
    let before = persisted(&kill_state);
    let mut second = serve(&config, &UAVS, &dir.path().join("kill-second.log"));
    let status = wait_for("the replay to finish", Duration::from_secs(180), || {
        r.process.try_wait().ok().flatten()
    });
    assert!(status.success(), "replay failed:\n{}", r.log_text());
    std::thread::sleep(Duration::from_secs(4));
    assert!(
        second.terminate(Duration::from_secs(15)),
        "{}",
        second.log_text()
    );
    let restarted = second.log_text();
    let after = persisted(&kill_state);
    for u in UAVS {
        assert!(
            restarted
                .lines()
                .any(|l| l.contains("resuming from the persisted calibration")
                    && l.contains(&format!("vehicle={u}"))),
            "{u} did not resume:\n{restarted}"
        );
        let used_before = before[u].1["observations_used"].as_u64().unwrap();
        let used_after = after[u].1["observations_used"].as_u64().unwrap();
        assert!(
            used_after > used_before,
            "{u}: no progress after the restart ({used_before} → {used_after})"
        );
        let m = &truth["vehicles"][u]["mount_deg"];
        let truth_deg = [0, 1, 2].map(|i| m[i].as_f64().unwrap());
        let err = truth_angle_deg(&after[u].0, truth_deg);
        assert!(err < 0.12, "{u}: {err:.3}° from truth after the restart");
    }
    session.close().wait().unwrap();
}
