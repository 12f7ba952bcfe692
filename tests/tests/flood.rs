//! A flood of 50 000 garbage messages per second on a key the calibrator subscribes to
//! the geo key of the target it tracks, during a real flight (uav-1
//! of the demo swarm: `boresight serve` + `boresight replay` at 2×, real zenoh on 127.0.0.1 with multicast off, iceoryx2 under
//! a root of this test's own). The garbage is counted and dropped; the calibrator's CPU
//! stays bounded; the good data (the target's fixes on the same key) are not delayed by
//! more than one solve period; the calibration ends where offline `calibrate` of the same
//! log ends.

use std::process::Command;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use boresight_e2e::{
    Child, bin, calibrate_json, cpu_time_s, seed_session, serve, simulate, unique_root, wait_for,
    wait_for_tokens, workspace, write_config,
};

use boresight_schemas::wire::decode;
use boresight_schemas::{Calibration, Status};
use boresight_transport::names::Names;
use zenoh::Wait;

const SPEED: f64 = 2.0;
/// Garbage per second, and for how long: 5 000 times the good fixes on the key (a target's
/// GNSS at 5 Hz, replayed at 2×), and what the test build carries on CI's two cores with
/// the calibrator below one core (docs/RELIABILITY.md has the rates measured).
const FLOOD_PER_S: u64 = 50_000;
const FLOOD_S: f64 = 8.0;
/// The calibrator solves (and publishes) at 2 Hz.
const SOLVE_PERIOD_S: f64 = 0.5;

/// The calibrator's CPU time so far, s (it runs until the test stops it).
fn cpu(pid: u32) -> f64 {
    cpu_time_s(pid).expect("the calibrator's /proc stat")
}

/// How far the calibration's newest frame lags the flight, s of wall time: for each
/// calibration received at `wall_s` (since the replay started) with newest frame
/// `stamp_ns`, `wall_s − (stamp_ns − first_ns)/speed`, up to a constant.
fn lags(received: &[(f64, u64)], from_s: f64, to_s: f64) -> Vec<f64> {
    let first_ns = received.iter().map(|r| r.1).find(|s| *s > 0).unwrap_or(0);
    let mut v: Vec<f64> = received
        .iter()
        .filter(|(t, s)| *s > 0 && *t >= from_s && *t < to_s)
        .map(|(t, s)| t - (s.saturating_sub(first_ns)) as f64 * 1e-9 / SPEED)
        .collect();
    v.sort_by(f64::total_cmp);
    v
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    assert!(!sorted.is_empty(), "no calibration in the window");
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

#[test]
fn a_garbage_flood_on_a_subscribed_key_costs_bounded_cpu_and_delays_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let log = simulate(
        &workspace().join("swarm-sim/scenarios/swarm-demo.toml"),
        5,
        &dir.path().join("sim"),
    );
    let offline = calibrate_json(&log, "uav-1");

    let root = unique_root("flood");
    let names = Names::new(root.clone());
    let (session, seed) = seed_session();
    let start = Instant::now();
    let received: Arc<Mutex<Vec<(f64, u64)>>> = Arc::default();
    let last_cal: Arc<Mutex<Option<Calibration>>> = Arc::default();
    let _cal_sub = {
        let (received, last_cal) = (received.clone(), last_cal.clone());
        session
            .declare_subscriber(format!("{root}/uav-1/calibration"))
            .callback(move |s| {
                if let Ok(c) = decode::<Calibration>(&s.payload().to_bytes()) {
                    if let Ok(mut r) = received.lock() {
                        r.push((start.elapsed().as_secs_f64(), c.stamp_ns));
                    }
                    if let Ok(mut l) = last_cal.lock() {
                        *l = Some(c);
                    }
                }
            })
            .wait()
            .unwrap()
    };
    let status: Arc<Mutex<Option<Status>>> = Arc::default();
    let _status_sub = {
        let status = status.clone();
        session
            .declare_subscriber(format!("{root}/uav-1/status"))
            .callback(move |s| {
                if let (Ok(st), Ok(mut l)) =
                    (decode::<Status>(&s.payload().to_bytes()), status.lock())
                {
                    *l = Some(st);
                }
            })
            .wait()
            .unwrap()
    };
    let config = dir.path().join("boresight.toml");
    write_config(&config, &root, &dir.path().join("state"), &seed);
    let mut calibrator = serve(&config, &["uav-1"], &dir.path().join("serve.log"));
    wait_for_tokens(&session, &names, 1, Duration::from_secs(30));
    let pid = calibrator.process.id();

    let mut c = Command::new(bin("boresight"));
    c.arg("replay")
        .arg(&log)
        .args([
            "--speed",
            &SPEED.to_string(),
            "--vehicle",
            "uav-1",
            "--config",
        ])
        .arg(&config);
    let mut replay = Child::spawn(c, dir.path().join("replay.log"));
    let replay_at = start.elapsed().as_secs_f64();

    // The flood starts once the calibrator has an estimate and 4 s of undisturbed solves.
    wait_for("a first estimate", Duration::from_secs(60), || {
        last_cal
            .lock()
            .ok()?
            .as_ref()
            .filter(|c| c.observations_used > 0)
            .map(|_| ())
    });
    std::thread::sleep(Duration::from_secs(4));
    let (bad_before, target) = {
        let st = status.lock().unwrap();
        let st = st.as_ref().expect("a status");
        let target = st.current_target.clone().expect("uav-1 tracks a target");
        (st.bad_payloads, target)
    };
    let quiet_from = start.elapsed().as_secs_f64() - 4.0;
    let cpu_quiet_0 = cpu(pid);
    std::thread::sleep(Duration::from_secs(2));
    let cpu_quiet_s = (cpu(pid) - cpu_quiet_0) / 2.0;

    let flood_from = start.elapsed().as_secs_f64();
    let cpu_flood_0 = cpu(pid);
    let sent = Arc::new(AtomicU64::new(0));
    let stop = Arc::new(AtomicBool::new(false));
    let flooder = {
        let (session, sent, stop) = (session.clone(), sent.clone(), stop.clone());
        // The geo key of the target uav-1 follows: the good fixes share it.
        let key = format!("{root}/{target}/geo");
        std::thread::spawn(move || {
            let publisher = session.declare_publisher(key).wait().unwrap();
            let t0 = Instant::now();
            let mut k: u64 = 0;
            while !stop.load(Ordering::Relaxed) {
                // Paced in 1 ms steps of FLOOD_PER_S / 1000 puts.
                let due = (t0.elapsed().as_secs_f64() * FLOOD_PER_S as f64) as u64;
                while k < due {
                    // Garbage of every shape: not postcard, wrong version, truncated.
                    let garbage = [0xff, (k % 251) as u8, (k >> 8) as u8, 0x01, 0x02];
                    publisher.put(&garbage[..(k % 5) as usize + 1]).wait().ok();
                    k += 1;
                }
                sent.store(k, Ordering::Relaxed);
                std::thread::sleep(Duration::from_millis(1));
            }
        })
    };
    std::thread::sleep(Duration::from_secs_f64(FLOOD_S));
    stop.store(true, Ordering::Relaxed);
    flooder.join().unwrap();
    let flood_to = start.elapsed().as_secs_f64();
    let cpu_flood_s = (cpu(pid) - cpu_flood_0) / (flood_to - flood_from);
    let sent = sent.load(Ordering::Relaxed);

    let done = wait_for("the replay to finish", Duration::from_secs(120), || {
        replay.process.try_wait().ok().flatten()
    });
    assert!(done.success(), "{}", replay.log_text());
    std::thread::sleep(Duration::from_secs(4));
    let bad_after = status
        .lock()
        .unwrap()
        .as_ref()
        .map_or(0, |s| s.bad_payloads);
    let delivered = bad_after - bad_before;

    eprintln!("status after: {:?}", status.lock().unwrap());
    let r = received.lock().unwrap().clone();
    let quiet = lags(&r, quiet_from, flood_from);
    let flooded = lags(&r, flood_from + 1.0, flood_to);
    let (q50, q90) = (percentile(&quiet, 0.5), percentile(&quiet, 0.9));
    let (f50, f90) = (percentile(&flooded, 0.5), percentile(&flooded, 0.9));
    eprintln!(
        "flood: {sent} sent in {:.1} s ({:.0}/s), {delivered} counted bad by the calibrator; \
         calibrator CPU {cpu_quiet_s:.2} cores before, {cpu_flood_s:.2} during; \
         lag of the newest frame (s, up to a constant) p50/p90 {q50:.3}/{q90:.3} before, {f50:.3}/{f90:.3} during \
         ({} and {} calibrations); replay started at {replay_at:.1} s",
        flood_to - flood_from,
        sent as f64 / (flood_to - flood_from),
        quiet.len(),
        flooded.len()
    );
    // The flood was one: ≥ 90 % of the rate left the test, ≥ 50 % reached the calibrator
    // (zenoh drops what a congested link cannot carry; what arrives is what costs).
    assert!(
        sent as f64 >= 0.9 * FLOOD_PER_S as f64 * FLOOD_S,
        "sent only {sent}"
    );
    assert!(
        delivered as f64 >= 0.5 * sent as f64,
        "only {delivered} of {sent} arrived"
    );
    // Bounded CPU: less than one of the machine's two cores, whatever arrives.
    assert!(cpu_flood_s < 1.0, "{cpu_flood_s:.2} cores during the flood");
    // Good data not delayed by more than one solve period: the flight's newest frame in
    // the published estimate lags by at most 0.5 s more than before, at the median and
    // the 90th percentile.
    assert!(
        f50 - q50 <= SOLVE_PERIOD_S && f90 - q90 <= SOLVE_PERIOD_S,
        "lag p50 {q50:.3} → {f50:.3}, p90 {q90:.3} → {f90:.3}"
    );
    // Nothing poisoned: the last estimate is offline `calibrate`'s, within 0.02° per axis
    // (the same frames; only the gating order differs live, as in the swarm test).
    let live = last_cal.lock().unwrap().clone().expect("a calibration");
    let off = &offline["optimal"];
    for (k, (name, live_rad)) in [
        ("yaw_deg", live.yaw_rad),
        ("pitch_deg", live.pitch_rad),
        ("roll_deg", live.roll_rad),
    ]
    .into_iter()
    .enumerate()
    {
        let off_deg = off[name].as_f64().unwrap();
        assert!(
            (live_rad.to_degrees() - off_deg).abs() < 0.02,
            "axis {k}: live {} vs offline {off_deg}",
            live_rad.to_degrees()
        );
    }
    assert!(calibrator.terminate(Duration::from_secs(15)));
    assert!(!calibrator.log_text().contains("panicked"));
}
