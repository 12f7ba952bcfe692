//! Network and process faults, injected into one flight of three sites on zenoh routers
//! (tests/scenarios/three-sites.toml), each site and the ground station in a network
//! namespace of its own, every process real (`boresight router`, `serve`, `replay`,
//! `status`). The faults are spread over sites and vehicles so that each one's effect can
//! be told apart:
//!
//! - site A: the link between its calibrators and its router is impaired (delay 200 ±
//!   100 ms, 10 % loss as TCP delivers it, see `boresight_e2e::impair`) for 30 s, and
//!   uav-a2's state directory (a tmpfs) is filled for 15 s;
//! - site B: its WAN link is cut for 60 s, then healed; uav-b1's own streams (attitude,
//!   gimbal, track) step +2 s at 30 s of flight;
//! - site C: its replay (the producer of ugv-c's GNSS and uav-c2's own streams) is
//!   SIGKILLed mid-flight and restarted 2 s later on the rest of the log; uav-c1's own
//!   streams step −2 s at 30 s; uav-c2's state directory is remounted read-only for 13 s.
//!
//! At the end, every calibrator must be converged, near truth and equal (within its σ)
//! to offline `calibrate` of the log it was fed; no state file may be corrupt; no
//! process may panic, nor spin during the partition.
//!
//! Needs root (network namespaces, mounts). Without it the test skips, saying why,
//! unless `BORESIGHT_REQUIRE_NETNS` is set (CI sets it), in which case it fails.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use boresight_e2e::impair::{self, Impairment};
use boresight_e2e::sites::{
    self, GROUND_ADDR, ROUTER_PORT, SITES, Site, dump_logs, router, skip_or_fail_without_netns,
    truth_angle_deg, used,
};
use boresight_e2e::{
    Child, Netns, bin, calibrate_json, cpu_time_s, ip, simulate, unique_root, wait_for, workspace,
};
use serde_json::Value;

/// Site A's calibrators reach their router through the impairing relay on this port.
const RELAY_PORT: u16 = 7448;
/// The scenario's flight, s. Replayed at 1×: zenoh's leases are wall-clock, and a 60 s
/// partition needs 60 s of wall time inside a 75 s flight.
const FLIGHT_S: f64 = 75.0;

/// Site A's link impairment, flight seconds.
const IMPAIR_S: (f64, f64) = (10.0, 40.0);
const IMPAIRMENT: Impairment = Impairment {
    delay_s: 0.2,
    jitter_s: 0.1,
    loss: 0.10,
    retransmit_s: 0.25,
};
/// Site B's WAN partition, flight seconds.
const PARTITION_S: (f64, f64) = (8.0, 68.0);
/// Site C's replay: SIGKILLed at, restarted after.
const PRODUCER_KILL_S: f64 = 20.0;
const PRODUCER_DOWN_S: f64 = 2.0;
/// The clock steps: at this flight second, of these vehicles, by this much.
const STEP_AT_S: f64 = 30.0;
const STEPS: [(&str, f64); 2] = [("uav-b1", 2.0), ("uav-c1", -2.0)];
/// uav-c2's state directory is read-only, flight seconds.
const READ_ONLY_S: (f64, f64) = (40.0, 53.0);
/// uav-a2's state directory is full, flight seconds.
const FULL_S: (f64, f64) = (44.0, 59.0);
/// State files are written this often by the calibrators whose disk fails (default 5 s):
/// two dozen failed writes per fault, enough to see the warnings rate-limited.
const FAULTY_PERSIST_S: f64 = 0.5;

/// As multisite.rs: a router pruning a dead link may stall its forwarding for ~10 s
/// (zenoh issue 2718); frames may wait 15 s of stream time for their targets' fixes.
const CALIBRATOR_ONLINE: &str = "\n[online]\nframe_wait_s = 15.0\n";

/// A parsed log line and its text.
struct Line {
    vehicle: String,
    kind: String,
    stamp_ns: u64,
    json: Value,
}

fn read_log(path: &Path) -> Vec<Line> {
    std::fs::read_to_string(path)
        .expect("simulated log")
        .lines()
        .map(|l| {
            let json: Value = serde_json::from_str(l).expect("simulated log lines are JSON");
            Line {
                vehicle: json["vehicle"].as_str().unwrap_or_default().to_string(),
                kind: json["type"].as_str().unwrap_or_default().to_string(),
                stamp_ns: json["stamp_ns"].as_u64().expect("stamp_ns"),
                json,
            }
        })
        .collect()
}

/// Writes the lines that `keep` selects, with the stamps `restamp` gives, in file order.
fn write_log(
    lines: &[Line],
    out: &Path,
    keep: impl Fn(&Line) -> bool,
    restamp: impl Fn(&Line) -> u64,
) {
    let mut text = String::new();
    for l in lines.iter().filter(|l| keep(l)) {
        let mut json = l.json.clone();
        json["stamp_ns"] = restamp(l).into();
        text.push_str(&serde_json::to_string(&json).expect("JSON"));
        text.push('\n');
    }
    std::fs::write(out, text).expect("log written");
}

/// A clock step of `step_s` on `vehicle`'s own streams (its flight computer and pod:
/// attitude, gimbal, track) from `t0 + at_s` on; its GNSS keeps GNSS time.
fn stepped_stamp(l: &Line, t0: u64, vehicle: &str, step_s: f64) -> u64 {
    let at = t0 + secs_ns(STEP_AT_S);
    if l.vehicle == vehicle
        && l.stamp_ns >= at
        && matches!(l.kind.as_str(), "attitude" | "gimbal" | "track")
    {
        l.stamp_ns.saturating_add_signed((step_s * 1e9) as i64)
    } else {
        l.stamp_ns
    }
}

fn secs_ns(s: f64) -> u64 {
    (s * 1e9) as u64
}

/// A tmpfs mounted for one calibrator's state directory, unmounted (lazily: a killed
/// process may still hold it) when dropped, even on panic.
struct Tmpfs {
    path: PathBuf,
}

impl Tmpfs {
    fn mount(path: &Path, size: &str) -> Self {
        std::fs::create_dir_all(path).expect("mount point");
        mount(
            &["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"],
            path,
        );
        Self {
            path: path.to_path_buf(),
        }
    }

    /// Remounts read-only or read-write: the superblock's flag, so every mount
    /// namespace (`ip netns exec` makes one per process) sees it.
    fn remount(&self, read_only: bool) {
        let how = if read_only {
            "remount,ro"
        } else {
            "remount,rw"
        };
        mount(&["-o", how], &self.path);
    }
}

fn mount(args: &[&str], path: &Path) {
    let out = Command::new("mount")
        .args(args)
        .arg(path)
        .output()
        .expect("mount runs");
    assert!(
        out.status.success(),
        "mount {args:?} {}: {}",
        path.display(),
        String::from_utf8_lossy(&out.stderr).trim()
    );
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let ok = Command::new("umount")
            .arg("-l")
            .arg(&self.path)
            .status()
            .is_ok_and(|s| s.success());
        if !ok {
            eprintln!("could not unmount {}", self.path.display());
        }
    }
}

/// Fills the file system of `dir` with one file until it is full; returns its path.
fn fill(dir: &Path) -> PathBuf {
    use std::io::Write;
    let path = dir.join("filler");
    let mut f = std::fs::File::create(&path).expect("filler");
    let block = vec![0u8; 64 * 1024];
    loop {
        match f.write_all(&block) {
            Ok(()) => {}
            Err(e) if e.raw_os_error() == Some(28) => break,
            Err(e) => panic!("filling {}: {e}", dir.display()),
        }
    }
    // What does not fit in a block: byte by byte.
    while f.write_all(&[0]).is_ok() {}
    f.sync_all().ok();
    path
}

/// Everything the test started, and where it writes.
struct Lab {
    dir: PathBuf,
    ground_ns: String,
    ground_config: PathBuf,
    flight_start: Instant,
}

impl Lab {
    /// `boresight status --json` in the ground station's namespace, through its router.
    fn ground_status(&self, vehicle: Option<&str>, timeout_s: f64) -> BTreeMap<String, Value> {
        sites::ground_status(&self.ground_ns, &self.ground_config, vehicle, timeout_s)
    }

    fn state_dir(&self, uav: &str) -> PathBuf {
        self.dir.join(format!("state-{uav}"))
    }

    /// A calibrator's persisted state (panics on a corrupt one: never left so).
    fn persisted(&self, uav: &str) -> Option<(u64, BTreeMap<String, u64>)> {
        sites::persisted(&self.state_dir(uav).join(format!("{uav}.calibration.json")))
    }

    fn flight_s(&self) -> f64 {
        self.flight_start.elapsed().as_secs_f64()
    }
}

/// A client config: namespace `root`, state in `state_dir`, through `connect`.
fn client_config(path: &Path, root: &str, state_dir: &Path, connect: &str, serve_extra: &str) {
    let text = format!(
        "[serve]\nroot = {root:?}\nstate_dir = {:?}\n{serve_extra}\n[zenoh]\nmode = \"client\"\nconnect = [{connect:?}]\nmulticast_scouting = false\n{CALIBRATOR_ONLINE}",
        state_dir.display().to_string(),
    );
    std::fs::write(path, text).expect("config written");
}

fn replay(netns: &str, log: &Path, vehicles: &[&str], config: &Path, out: &Path) -> Child {
    let mut c = Netns::exec(netns, &bin("boresight"));
    c.arg("replay").arg(log).args(["--wait-s", "30"]);
    for v in vehicles {
        c.args(["--vehicle", v]);
    }
    c.arg("--config").arg(config);
    c.env("RUST_LOG", "info,zenoh=warn");
    Child::spawn(c, out.to_path_buf())
}

/// The replays: each site's, and each stepped vehicle's before and after its step (the
/// second starts as the first ends: the step happens at a wall-clock moment, as it would
/// on board).
struct Producers {
    replays: BTreeMap<String, Child>,
    step_logs: BTreeMap<&'static str, (PathBuf, PathBuf)>,
    stepped: BTreeMap<&'static str, f64>,
    site_ns: Vec<String>,
    site_configs: Vec<PathBuf>,
    dir: PathBuf,
}

fn site_of(uav: &str) -> usize {
    SITES
        .iter()
        .position(|s| s.uavs.contains(&uav))
        .expect("a site's vehicle")
}

impl Producers {
    /// Starts the second replay of each stepped vehicle whose first one ended.
    fn poll(&mut self, flight_s: f64) {
        for (uav, (_, after)) in &self.step_logs {
            if self.stepped.contains_key(uav) {
                continue;
            }
            let done = self
                .replays
                .get_mut(&format!("{uav}-before"))
                .and_then(|c| c.process.try_wait().ok().flatten());
            if let Some(status) = done {
                assert!(status.success(), "{uav}'s replay before the step failed");
                let i = site_of(uav);
                let child = replay(
                    &self.site_ns[i],
                    after,
                    &[uav],
                    &self.site_configs[i],
                    &self.dir.join(format!("replay-{uav}-after.log")),
                );
                self.replays.insert(format!("{uav}-after"), child);
                self.stepped.insert(uav, flight_s);
            }
        }
    }

    /// Sleeps until `at_s` of flight, polling.
    fn sleep_until(&mut self, lab: &Lab, at_s: f64) {
        loop {
            self.poll(lab.flight_s());
            let left = at_s - lab.flight_s();
            if left <= 0.0 {
                return;
            }
            std::thread::sleep(Duration::from_secs_f64(left.min(0.1)));
        }
    }
}

/// The `state_write_error` of `vehicle` in `boresight status --json`, once its status
/// report says writing fails with `kind`.
fn wait_for_write_error(lab: &Lab, vehicle: &str, kind: &str) -> Value {
    wait_for(
        &format!("{vehicle}'s status to report a {kind} state write failure"),
        Duration::from_secs(20),
        || {
            let seen = lab.ground_status(Some(vehicle), 2.0);
            let c = seen.get(vehicle)?;
            (c["state_write_error"]["kind"].as_str() == Some(kind)
                && c["state_write_failures"].as_u64() > Some(0))
            .then(|| c.clone())
        },
    )
}

/// Waits until `vehicle`'s status reports writing works again; returns its failures.
fn wait_for_write_recovery(lab: &Lab, vehicle: &str) -> u64 {
    wait_for(
        &format!("{vehicle}'s state writes to work again"),
        // A `status` round trip across the WAN takes ~2.5 s, more on a loaded machine.
        Duration::from_secs(45),
        || {
            let seen = lab.ground_status(Some(vehicle), 2.0);
            let c = seen.get(vehicle)?;
            (c["state_write_error"].is_null())
                .then(|| c["state_write_failures"].as_u64())
                .flatten()
        },
    )
}

/// The warnings a calibrator's log holds about its state file.
fn persist_warnings(log: &str, file: &str) -> Vec<String> {
    log.lines()
        .filter(|l| l.contains("WARN") && l.contains("cannot persist") && l.contains(file))
        .map(str::to_string)
        .collect()
}

/// Sleeps until `at_s` of flight.
fn sleep_until_flight(lab: &Lab, at_s: f64) {
    let left = at_s - lab.flight_s();
    if left > 0.0 {
        std::thread::sleep(Duration::from_secs_f64(left));
    }
}

/// e. uav-c2's state directory read-only, uav-a2's full, each for a while: the status
/// names the file and the reason, the log says it (rate-limited), writing resumes after.
/// Runs beside the partition (its `status` queries take seconds and must not delay the
/// heal).
fn state_dir_faults(lab: &Lab, ro_fs: &Tmpfs, full_fs: &Tmpfs, logs: &BTreeMap<&str, PathBuf>) {
    // ---- e. uav-c2's state directory read-only, uav-a2's full.
    sleep_until_flight(lab, READ_ONLY_S.0);
    let ro_used_before = lab.persisted("uav-c2").map_or(0, |p| p.0);
    ro_fs.remount(true);
    sleep_until_flight(lab, FULL_S.0);
    let full_used_before = lab.persisted("uav-a2").map_or(0, |p| p.0);
    let filler = fill(&full_fs.path);
    let ro_error = wait_for_write_error(lab, "uav-c2", "read_only");
    let full_error = wait_for_write_error(lab, "uav-a2", "no_space");
    eprintln!(
        "at {:.1} s of flight, status says\n  uav-c2: {}\n  uav-a2: {}",
        lab.flight_s(),
        ro_error["state_write_error"],
        full_error["state_write_error"]
    );
    for (uav, e) in [("uav-c2", &ro_error), ("uav-a2", &full_error)] {
        let path = e["state_write_error"]["path"].as_str().unwrap_or_default();
        assert!(
            path.ends_with(&format!("state-{uav}/{uav}.calibration.json")),
            "{uav}: the status names {path:?}, not its state file"
        );
    }
    sleep_until_flight(lab, READ_ONLY_S.1);
    ro_fs.remount(false);
    sleep_until_flight(lab, FULL_S.1);
    std::fs::remove_file(&filler).expect("filler removed");
    let ro_failures = wait_for_write_recovery(lab, "uav-c2");
    let full_failures = wait_for_write_recovery(lab, "uav-a2");
    let ro_used_after = lab.persisted("uav-c2").map_or(0, |p| p.0);
    let full_used_after = lab.persisted("uav-a2").map_or(0, |p| p.0);
    eprintln!(
        "state writes work again at {:.1} s: uav-c2 {ro_failures} failed (used {ro_used_before} → {ro_used_after}), uav-a2 {full_failures} failed (used {full_used_before} → {full_used_after})",
        lab.flight_s()
    );
    for (uav, failures, window, before, after) in [
        (
            "uav-c2",
            ro_failures,
            READ_ONLY_S,
            ro_used_before,
            ro_used_after,
        ),
        (
            "uav-a2",
            full_failures,
            FULL_S,
            full_used_before,
            full_used_after,
        ),
    ] {
        // One failed write per persist period of the window, or per second solve tick
        // (the 2 Hz ticks and a 0.5 s period beat), less a fifth for the window's
        // edges; at most one per period, and a few for the edges.
        let period_writes = (window.1 - window.0) / FAULTY_PERSIST_S;
        assert!(
            (failures as f64) > 0.4 * period_writes && (failures as f64) < period_writes + 6.0,
            "{uav}: {failures} failed writes counted in a {:.0} s window at {FAULTY_PERSIST_S} s",
            window.1 - window.0
        );
        assert!(
            after > before,
            "{uav}: its state file did not move on after the fault ({before} → {after})"
        );
        // The reason is logged, with the path, and rate-limited: the first failure, then
        // at most one more per 30 s, or on a change of reason.
        let log = std::fs::read_to_string(&logs[uav]).unwrap_or_default();
        let warnings = persist_warnings(&log, &format!("{uav}.calibration.json"));
        let reason = if uav == "uav-c2" {
            "Read-only file system"
        } else {
            "No space left on device"
        };
        assert!(
            warnings.iter().any(|w| w.contains(reason)),
            "{uav}: no warning saying {reason:?} with the path: {warnings:#?}"
        );
        assert!(
            warnings.len() <= 3,
            "{uav}: {} warnings for {failures} failures: {warnings:#?}",
            warnings.len()
        );
        assert!(
            log.contains("persisting works again"),
            "{uav}: recovery not logged"
        );
        eprintln!(
            "{uav}: {} warning(s) for {failures} failed writes",
            warnings.len()
        );
    }
}

#[test]
fn calibrations_survive_link_impairment_a_60_s_partition_a_producer_crash_clock_steps_and_failing_state_directories()
 {
    if skip_or_fail_without_netns("faults") {
        return;
    }
    let test_start = Instant::now();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().to_path_buf();
    if std::env::var_os("BORESIGHT_KEEP_TEST_DIR").is_some() {
        eprintln!("keeping {}", tmp.keep().display());
    }

    // ---- The flight and what each site replays.
    let sim_log = simulate(
        &workspace().join("tests/scenarios/three-sites.toml"),
        1,
        &dir.join("sim"),
    );
    let truth: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("sim/truth.json")).unwrap())
            .unwrap();
    let lines = read_log(&sim_log);
    let t0 = lines.iter().map(|l| l.stamp_ns).min().expect("a flight");
    let step_of = |v: &str| STEPS.iter().find(|(s, _)| *s == v).map(|(_, d)| *d);
    let restamp = |l: &Line| match step_of(&l.vehicle) {
        Some(step_s) => stepped_stamp(l, t0, &l.vehicle, step_s),
        None => l.stamp_ns,
    };
    let at_step = t0 + secs_ns(STEP_AT_S);
    // Per site: the whole (stepped) log, for offline `calibrate`; the site's replay log
    // (everything but a stepped vehicle, which flies its own replays before and after
    // its step, so that the step happens at a wall-clock moment as it would on board).
    let mut offline_logs = Vec::new();
    let mut site_logs = Vec::new();
    let mut step_logs: BTreeMap<&'static str, (PathBuf, PathBuf)> = BTreeMap::new();
    for s in &SITES {
        let site_vehicles = [s.uavs[0], s.uavs[1], s.ugv];
        let whole = dir.join(format!("offline-{}.jsonl", s.tag));
        write_log(
            &lines,
            &whole,
            |l| site_vehicles.contains(&l.vehicle.as_str()),
            restamp,
        );
        offline_logs.push(whole);
        let site = dir.join(format!("site-{}.jsonl", s.tag));
        write_log(
            &lines,
            &site,
            |l| site_vehicles.contains(&l.vehicle.as_str()) && step_of(&l.vehicle).is_none(),
            |l| l.stamp_ns,
        );
        site_logs.push(site);
        for uav in s.uavs.into_iter().filter(|u| step_of(u).is_some()) {
            let before = dir.join(format!("{uav}-before-step.jsonl"));
            let after = dir.join(format!("{uav}-after-step.jsonl"));
            write_log(
                &lines,
                &before,
                |l| l.vehicle == uav && l.stamp_ns < at_step,
                |l| l.stamp_ns,
            );
            write_log(
                &lines,
                &after,
                |l| l.vehicle == uav && l.stamp_ns >= at_step,
                restamp,
            );
            step_logs.insert(uav, (before, after));
        }
    }

    // Offline references: each site's whole log (with its steps) through `calibrate`.
    let mut offline: BTreeMap<&str, Value> = BTreeMap::new();
    for (site, log) in SITES.iter().zip(&offline_logs) {
        for uav in site.uavs {
            let report = calibrate_json(log, uav);
            eprintln!(
                "offline {uav}: {} used, rejected {}",
                used(&report),
                report["observations"]["rejected_frames"]
            );
            offline.insert(uav, report);
        }
    }
    eprintln!(
        "simulated and calibrated offline in {:.1} s",
        test_start.elapsed().as_secs_f64()
    );

    // ---- State directories: uav-a2's and uav-c2's on a tmpfs each (mounted before
    // any process, so unmounted after them all).
    let full_fs = Tmpfs::mount(&dir.join("state-uav-a2"), "16m");
    let ro_fs = Tmpfs::mount(&dir.join("state-uav-c2"), "16m");

    // ---- The network, as multisite.rs: a bridge in a "wan" namespace, a veth from it
    // into each site and the ground station.
    let mut netns = Netns::new("bsft");
    let sites::Wan {
        sites: site_ns,
        ground: ground_ns,
    } = sites::wan(&mut netns);

    let root = unique_root("faults");
    sites::write_router_config(&dir);
    let local_router = format!("tcp/127.0.0.1:{ROUTER_PORT}");
    let ground_config = dir.join("ground.toml");
    client_config(
        &ground_config,
        &root,
        &dir.join("state-g"),
        &local_router,
        "",
    );

    let mut routers: Vec<Child> = Vec::new();
    routers.push(router(&ground_ns, &dir, &[], "router-g.log"));
    let mut dialled = vec![GROUND_ADDR];
    for (i, site) in SITES.iter().enumerate() {
        routers.push(router(
            &site_ns[i],
            &dir,
            &dialled,
            &format!("router-{}.log", site.tag),
        ));
        dialled.push(site.wan_addr);
    }

    // Site A's calibrators reach their router through the relay (off until IMPAIR_S).
    let relay = impair::start(
        &site_ns[0],
        SocketAddr::from(([127, 0, 0, 1], RELAY_PORT)),
        SocketAddr::from(([127, 0, 0, 1], ROUTER_PORT)),
        IMPAIRMENT,
    );

    // ---- Calibrators, one process and one state directory each.
    let mut calibrators: BTreeMap<&str, Child> = BTreeMap::new();
    let mut site_configs = Vec::new();
    for (i, site) in SITES.iter().enumerate() {
        let site_config = dir.join(format!("site-{}.toml", site.tag));
        client_config(
            &site_config,
            &root,
            &dir.join("state-replay"),
            &local_router,
            "",
        );
        site_configs.push(site_config);
        for uav in site.uavs {
            let config = dir.join(format!("serve-{uav}.toml"));
            let connect = if i == 0 {
                format!("tcp/127.0.0.1:{RELAY_PORT}")
            } else {
                local_router.clone()
            };
            let extra = if uav == "uav-a2" || uav == "uav-c2" {
                format!("persist_period_s = {FAULTY_PERSIST_S}\n")
            } else {
                String::new()
            };
            client_config(
                &config,
                &root,
                &dir.join(format!("state-{uav}")),
                &connect,
                &extra,
            );
            let mut c = Netns::exec(&site_ns[i], &bin("boresight"));
            c.args(["serve", "--vehicle", uav, "--config"]).arg(&config);
            c.env("RUST_LOG", "info,zenoh=warn");
            calibrators.insert(uav, Child::spawn(c, dir.join(format!("serve-{uav}.log"))));
        }
    }

    // ---- Producers, once every calibrator runs (a replay waits for its own vehicles'
    // calibrators only, and the sites' replays must start together).
    for (uav, c) in &calibrators {
        wait_for(
            &format!("{uav}'s calibrator to run"),
            Duration::from_secs(30),
            || {
                c.log_text()
                    .contains("calibrator host running")
                    .then_some(())
            },
        );
    }
    let mut producers = Producers {
        replays: BTreeMap::new(),
        step_logs,
        stepped: BTreeMap::new(),
        site_ns: site_ns.clone(),
        site_configs: site_configs.clone(),
        dir: dir.clone(),
    };
    let served = |site: &Site| -> Vec<&'static str> {
        site.uavs
            .iter()
            .copied()
            .filter(|u| step_of(u).is_none())
            .collect()
    };
    for (i, site) in SITES.iter().enumerate() {
        producers.replays.insert(
            format!("site-{}", site.tag),
            replay(
                &site_ns[i],
                &site_logs[i],
                &served(site),
                &site_configs[i],
                &dir.join(format!("replay-{}.log", site.tag)),
            ),
        );
    }
    let firsts: Vec<(&str, PathBuf)> = producers
        .step_logs
        .iter()
        .map(|(u, (before, _))| (*u, before.clone()))
        .collect();
    for (uav, before) in firsts {
        let i = site_of(uav);
        producers.replays.insert(
            format!("{uav}-before"),
            replay(
                &site_ns[i],
                &before,
                &[uav],
                &site_configs[i],
                &dir.join(format!("replay-{uav}-before.log")),
            ),
        );
    }
    let lab = Lab {
        dir: dir.clone(),
        ground_ns: ground_ns.clone(),
        ground_config,
        flight_start: Instant::now(),
    };
    let fail = |what: &str| -> ! { panic!("{what}\n{}", dump_logs(&dir)) };
    let all_uavs: Vec<&str> = SITES.iter().flat_map(|s| s.uavs).collect();

    let baseline = wait_for(
        "the ground station to see all six calibrators",
        Duration::from_secs(45),
        || {
            let seen = lab.ground_status(None, 2.0);
            all_uavs
                .iter()
                .all(|u| seen.contains_key(*u))
                .then_some(seen)
        },
    );
    eprintln!(
        "ground sees all {} at {:.1} s of flight",
        baseline.len(),
        lab.flight_s()
    );
    let cpu = |uav: &str, calibrators: &BTreeMap<&str, Child>| {
        cpu_time_s(calibrators[uav].process.id()).unwrap_or(f64::NAN)
    };

    // ---- b. Partition site B.
    producers.sleep_until(&lab, PARTITION_S.0);
    let partitioned = &SITES[1];
    ip(&["-n", &site_ns[1], "link", "set", "dev", "wan0", "down"]);
    let cut_at = Instant::now();
    let cut_used: Vec<u64> = partitioned
        .uavs
        .iter()
        .map(|u| lab.persisted(u).map_or(0, |p| p.0))
        .collect();
    let cpu_at_cut: BTreeMap<&str, f64> = all_uavs
        .iter()
        .map(|u| (*u, cpu(u, &calibrators)))
        .collect();
    let router_b_cpu_at_cut = cpu_time_s(routers[2].process.id()).unwrap_or(f64::NAN);
    eprintln!("site b cut off at {:.1} s of flight", lab.flight_s());

    // ---- a. Impair site A's calibrator links.
    producers.sleep_until(&lab, IMPAIR_S.0);
    relay.on.store(true, std::sync::atomic::Ordering::Relaxed);
    let impaired_used: Vec<u64> = SITES[0]
        .uavs
        .iter()
        .map(|u| lab.persisted(u).map_or(0, |p| p.0))
        .collect();
    eprintln!("site a impaired at {:.1} s of flight", lab.flight_s());

    // ---- c. SIGKILL site C's producer, restart it on the rest of the log.
    producers.sleep_until(&lab, PRODUCER_KILL_S);
    let killed_at_s = lab.flight_s();
    producers
        .replays
        .get_mut("site-c")
        .expect("site C's replay")
        .kill_hard();
    producers.sleep_until(&lab, PRODUCER_KILL_S + PRODUCER_DOWN_S);
    // The flight went on while it was down: the restarted producer publishes from now.
    let resume_ns = t0 + secs_ns(lab.flight_s());
    let rest = dir.join("site-c-rest.jsonl");
    write_log(
        &read_log(&site_logs[2]),
        &rest,
        |l| l.stamp_ns >= resume_ns,
        |l| l.stamp_ns,
    );
    producers.replays.insert(
        "site-c".into(),
        replay(
            &site_ns[2],
            &rest,
            &served(&SITES[2]),
            &site_configs[2],
            &dir.join("replay-c-restarted.log"),
        ),
    );
    let restarted_at_s = lab.flight_s();
    // Past zenoh's 10 s lease the partition is real: the ground station no longer sees
    // site B (its answers would come from a stale route otherwise).
    let during = lab.ground_status(None, 2.0);
    assert!(
        SITES[1].uavs.iter().all(|u| !during.contains_key(*u)),
        "the ground station still sees site b through the partition: {:?}",
        during.keys().collect::<Vec<_>>()
    );
    eprintln!(
        "site c's replay SIGKILLed at {killed_at_s:.1} s of flight, restarted at {restarted_at_s:.1} s from log time {:.1} s",
        (resume_ns - t0) as f64 * 1e-9
    );

    // ---- d. The clock steps happen as the first replays end (Producers::poll).
    producers.sleep_until(&lab, IMPAIR_S.1);
    relay.on.store(false, std::sync::atomic::Ordering::Relaxed);
    let relay_stats = &relay.stats;
    let impaired_gain: Vec<u64> = SITES[0]
        .uavs
        .iter()
        .zip(&impaired_used)
        .map(|(u, n0)| lab.persisted(u).map_or(0, |p| p.0).saturating_sub(*n0))
        .collect();
    eprintln!(
        "site a's impairment ended at {:.1} s: {} chunks held, {} of them for a retransmission, longest hold {:.0} ms, {} connections; frames calibrated meanwhile {impaired_gain:?}",
        lab.flight_s(),
        relay_stats
            .impaired_chunks
            .load(std::sync::atomic::Ordering::Relaxed),
        relay_stats
            .retransmitted_chunks
            .load(std::sync::atomic::Ordering::Relaxed),
        relay_stats
            .max_hold_us
            .load(std::sync::atomic::Ordering::Relaxed) as f64
            * 1e-3,
        relay_stats
            .connections
            .load(std::sync::atomic::Ordering::Relaxed),
    );
    for (u, gain) in SITES[0].uavs.iter().zip(&impaired_gain) {
        // 30 s of a ~57 frames/s tracker: calibrating goes on through the impairment.
        if *gain < 300 {
            fail(&format!(
                "{u} calibrated only {gain} frames while its link was impaired"
            ));
        }
    }
    for uav in STEPS.map(|(u, _)| u) {
        if !producers.stepped.contains_key(uav) {
            fail(&format!(
                "{uav}'s clock step did not happen by {:.1} s",
                lab.flight_s()
            ));
        }
    }

    // ---- e. Failing state directories, on a thread of their own; meanwhile b's heal.
    let serve_logs: BTreeMap<&str, PathBuf> = calibrators
        .iter()
        .map(|(u, c)| (*u, c.log.clone()))
        .collect();
    std::thread::scope(|scope| {
        let state_faults = scope.spawn(|| state_dir_faults(&lab, &ro_fs, &full_fs, &serve_logs));
        // ---- b. Heal the partition.
        producers.sleep_until(&lab, PARTITION_S.1);
        let partition_s = cut_at.elapsed().as_secs_f64();
        let cpu_partition: BTreeMap<&str, f64> = all_uavs
            .iter()
            .map(|u| (*u, (cpu(u, &calibrators) - cpu_at_cut[u]) / partition_s))
            .collect();
        let router_b_cpu = (cpu_time_s(routers[2].process.id()).unwrap_or(f64::NAN)
            - router_b_cpu_at_cut)
            / partition_s;
        // Cut off, site B kept calibrating from its own streams and its own router (its
        // state files say so, without any network): b2 had the whole 60 s (~3 400 frames at
        // its tracker's 57/s), b1 the 22 s before its clock step (~1 250); half the smaller
        // leaves room for a slow machine.
        let partition_gain: Vec<u64> = partitioned
            .uavs
            .iter()
            .zip(&cut_used)
            .map(|(u, n0)| lab.persisted(u).map_or(0, |p| p.0).saturating_sub(*n0))
            .collect();
        eprintln!("frames calibrated by site b during the partition: {partition_gain:?}");
        for (u, gain) in partitioned.uavs.iter().zip(&partition_gain) {
            if *gain < 600 {
                fail(&format!(
                    "{u} calibrated only {gain} frames while partitioned"
                ));
            }
        }
        ip(&["-n", &site_ns[1], "link", "set", "dev", "wan0", "up"]);
        let healed_at = Instant::now();
        eprintln!(
            "site b healed after {partition_s:.1} s; CPU share during it: calibrators {cpu_partition:.3?}, site b's router {router_b_cpu:.3}"
        );
        for (u, share) in &cpu_partition {
            // A spinning process takes a whole core (1.0); these calibrators took < 0.1 of one
            // on an idle machine and the debug build, so 0.5 leaves room for a loaded CI.
            if share.is_nan() || *share >= 0.5 {
                fail(&format!(
                    "{u} used {share:.2} of a core during the partition"
                ));
            }
        }
        if router_b_cpu.is_nan() || router_b_cpu >= 0.5 {
            fail(&format!(
                "site b's router used {router_b_cpu:.2} of a core during the partition"
            ));
        }
        let after_heal = wait_for(
            "site B at the ground station after the partition heals",
            Duration::from_secs(45),
            || {
                let seen = lab.ground_status(None, 2.0);
                partitioned
                    .uavs
                    .iter()
                    .zip(&cut_used)
                    .all(|(u, n)| seen.get(*u).is_some_and(|c| used(c) > *n))
                    .then_some(seen)
            },
        );
        eprintln!(
            "the ground station saw site b again {:.1} s after healing (used {:?}, {:?} at the cut)",
            healed_at.elapsed().as_secs_f64(),
            partitioned.uavs.map(|u| used(&after_heal[u])),
            cut_used
        );

        if let Err(panic) = state_faults.join() {
            std::panic::resume_unwind(panic);
        }
    });

    // ---- The end of the flight.
    let deadline = Instant::now() + Duration::from_secs_f64(FLIGHT_S + 90.0);
    loop {
        producers.poll(lab.flight_s());
        let mut running = 0;
        for (name, r) in producers.replays.iter_mut() {
            match r.process.try_wait() {
                Ok(Some(status)) => {
                    if !status.success() {
                        fail(&format!("replay {name} failed: {status}"));
                    }
                }
                _ => running += 1,
            }
        }
        if running == 0 && producers.stepped.len() == STEPS.len() {
            break;
        }
        if Instant::now() > deadline {
            fail("the replays did not finish");
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    eprintln!("replays done at {:.1} s", lab.flight_s());
    std::thread::sleep(Duration::from_secs(5));
    let live = lab.ground_status(None, 5.0);

    for (uav, child) in calibrators.iter_mut() {
        if let Ok(Some(status)) = child.process.try_wait() {
            fail(&format!("calibrator {uav} exited mid-test: {status}"));
        }
    }
    let mut summary = Vec::new();
    for uav in &all_uavs {
        let c = live.get(*uav).unwrap_or_else(|| {
            fail(&format!(
                "the ground station has no final calibration of {uav}"
            ))
        });
        assert!(
            c["converged"].as_bool() == Some(true) && c["observable"].as_bool() == Some(true),
            "{uav} not converged/observable at the end: {c}"
        );
        let sigma_deg: Vec<f64> = c["sigma_deg"]
            .as_array()
            .expect("sigma_deg")
            .iter()
            .map(|s| s.as_f64().unwrap_or(f64::NAN))
            .collect();
        // Truth: within 3σ of the total angle, with the calibration's own σ.
        let m = &truth["vehicles"][*uav]["mount_deg"];
        let truth_deg = [0, 1, 2].map(|k| m[k].as_f64().expect("truth mount_deg"));
        let sigma_total_deg = sigma_deg.iter().map(|s| s * s).sum::<f64>().sqrt();
        let err = truth_angle_deg(c, truth_deg);
        assert!(
            err < 3.0 * sigma_total_deg,
            "{uav}: {err:.3}° from truth, more than 3σ ({sigma_total_deg:.3}°): {c}"
        );
        // Offline `calibrate` of the same log. The live run loses what the faults
        // withheld (frames of a dead producer's gap, frames whose fixes came too late):
        // estimates from two overlapping sets of n and n − k frames differ by about
        // σ·√(k/(n−k)), well under 1σ for any k < n/2. So: within 1σ per axis (and at
        // least 0.02°, the multisite test's bound for the same frames in another order).
        let off = &offline[*uav]["optimal"];
        for (k, axis) in ["yaw_deg", "pitch_deg", "roll_deg"].into_iter().enumerate() {
            let (l, o) = (
                c[axis].as_f64().expect("live angle"),
                off[axis].as_f64().expect("offline angle"),
            );
            let bound = sigma_deg[k].max(0.02);
            assert!(
                (l - o).abs() <= bound,
                "{uav} {axis}: live {l:.4} vs offline {o:.4} (bound {bound:.4}): {c}\noffline {}",
                offline[*uav]
            );
        }
        let (_, rejected) = lab
            .persisted(uav)
            .unwrap_or_else(|| fail(&format!("{uav} has no state file")));
        // Frames lost live: none beyond 3 % where only the network was disturbed (the
        // impaired link's fixes come late, not never; frame_wait_s covers the
        // partition's router stall); for site C, what its producer did not publish while
        // down (and the gap that left in ugv-c's fixes for uav-c1): the downtime plus
        // 2 s (the restarted replay's start-up, the fixes' spacing) of frames.
        let off_used = used(&offline[*uav]);
        let lost = off_used.saturating_sub(used(c));
        let allowed = if site_of(uav) == 2 {
            off_used as f64 / FLIGHT_S * (restarted_at_s - killed_at_s + 2.0)
        } else {
            0.03 * off_used as f64
        };
        assert!(
            (lost as f64) <= allowed,
            "{uav}: {lost} frames fewer than offline's {off_used}, more than {allowed:.0}; rejected {rejected:?}"
        );
        summary.push(format!(
            "{uav}: used {} (offline {}), {err:.3}° from truth, σ {sigma_deg:.3?}; rejected {rejected:?}",
            used(c),
            used(&offline[*uav])
        ));
    }
    for line in &summary {
        eprintln!("{line}");
    }
    // The stepped vehicles: their frames after the step are left out for a stated
    // reason (offline and live alike), not silently mixed into the estimate.
    // Paired with fixes 2 s off, they disagree with the targets' broadcast positions:
    // the target is judged suspect (logged) and its frames counted `suspect_target`.
    for (uav, _) in STEPS {
        let (_, rejected) = lab.persisted(uav).expect("state file");
        let suspect = rejected.get("suspect_target").copied().unwrap_or(0);
        let offline_suspect = offline[uav]["observations"]["rejected_frames"]["suspect_target"]
            .as_u64()
            .unwrap_or(0);
        assert!(
            offline_suspect > 1000 && suspect as f64 > 0.5 * offline_suspect as f64,
            "{uav}: {suspect} frames rejected as suspect_target live, {offline_suspect} offline: {rejected:?}"
        );
        assert!(
            calibrators[uav].log_text().contains("suspect target"),
            "{uav}: the step's rejections are not logged"
        );
    }

    // Clean shutdown on SIGTERM, then: every state file parses, no temporary is left,
    // no process panicked.
    for (uav, child) in calibrators.iter_mut() {
        if !child.terminate(Duration::from_secs(10)) {
            fail(&format!("calibrator {uav} did not exit cleanly"));
        }
    }
    for (i, r) in routers.iter_mut().enumerate() {
        if !r.terminate(Duration::from_secs(10)) {
            fail(&format!("router {i} did not exit cleanly"));
        }
    }
    for uav in &all_uavs {
        let state_dir = lab.state_dir(uav);
        for entry in std::fs::read_dir(&state_dir).expect("state dir") {
            let path = entry.expect("entry").path();
            let name = path.file_name().unwrap().to_string_lossy().into_owned();
            assert!(!name.ends_with(".tmp"), "{} left behind", path.display());
            if name.ends_with(".calibration.json") {
                let v: Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap())
                    .unwrap_or_else(|e| panic!("{} is corrupt: {e}", path.display()));
                assert_eq!(v["vehicle"].as_str(), Some(*uav), "{}", path.display());
            }
        }
    }
    // No calibrator takes a fault here for a step of its own clock
    // (`boresight_engine::clock_step`): not the producer crash and restart, the partition
    // or the impairment. Nor the two clock steps: `replay` sends each sample when its
    // stamp is due, so the restamped samples arrive 2 s late with stamps that agree with
    // the GNSS again, which no comparison of arrival can see (their frames do not fit
    // and are rejected, as the table in docs/RELIABILITY.md says).
    for uav in &all_uavs {
        let log = std::fs::read_to_string(dir.join(format!("serve-{uav}.log"))).unwrap_or_default();
        let named: Vec<&str> = log
            .lines()
            .filter(|l| l.contains("stepped") && l.contains("against its GNSS"))
            .collect();
        assert!(named.is_empty(), "{uav} named a clock step: {named:?}");
    }
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "log") {
            let text = std::fs::read_to_string(&path).unwrap_or_default();
            assert!(
                !text.contains("panicked"),
                "{} has a panic:\n{text}",
                path.display()
            );
        }
    }
    drop(relay);
    eprintln!(
        "faults test took {:.1} s",
        test_start.elapsed().as_secs_f64()
    );
}
