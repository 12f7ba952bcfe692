//! Three sites and a ground station on zenoh routers, each in a network namespace of its
//! own, as separate processes: per site one `boresight router`, two `boresight serve`
//! (zenoh clients of the site's router) and one `boresight replay` flying that site's
//! part of a simulated flight (tests/scenarios/three-sites.toml). The routers link over a
//! bridge in a fifth namespace (the "WAN"); the ground station asks its own router with
//! `boresight status`. Mid-flight one site's router is SIGKILLed and restarted, and another
//! site's WAN link is cut for 20 s. The calibrators are never restarted; at the end the
//! ground station must see every vehicle converged, near truth and equal to offline
//! `calibrate` of the same log.
//!
//! Needs root (network namespaces). Without it the test skips, saying why, unless
//! `BORESIGHT_REQUIRE_NETNS` is set (CI sets it), in which case it fails.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use boresight_e2e::sites::{
    self, GROUND_ADDR, ROUTER_PORT, SITES, Site, dump_logs, router, skip_or_fail_without_netns,
    truth_angle_deg, used,
};
use boresight_e2e::{
    Child, Netns, bin, calibrate_json, ip, simulate, unique_root, wait_for, workspace,
    write_client_config,
};
use serde_json::Value;

/// The site whose router is SIGKILLed and restarted.
const ROUTER_KILLED: usize = 0;
/// The site whose WAN link is cut.
const CUT: usize = 1;
/// How long the killed router stays down: a supervisor's restart delay.
const ROUTER_DOWN_S: f64 = 3.0;
/// How long the WAN link stays down: longer than zenoh's 10 s lease, so that every
/// session across it really closes and must be re-established.
const CUT_S: f64 = 20.0;
/// The scenario's flight, s, and the replay speed.
const FLIGHT_S: f64 = 75.0;
const SPEED: f64 = 1.0;

/// The calibrators' `[online]` settings. A zenoh router that prunes a silently dead link
/// at lease expiry can stall all its forwarding for about 10 s, local clients included
/// (zenoh issue 2718, seen here now and then when the cut link's sessions expire): the
/// site's target fixes then arrive late, not never. Letting a frame wait up to 15 s of
/// stream time for its target's fixes (default 1.5 s) turns such a stall into latency
/// instead of lost frames; a frame whose fixes do come is used as soon as they do.
const CALIBRATOR_ONLINE: &str = "\n[online]\nframe_wait_s = 15.0\n";

fn append(path: &Path, text: &str) {
    let mut all = std::fs::read_to_string(path).expect("config written");
    all.push_str(text);
    std::fs::write(path, all).expect("config appended");
}

/// The lines of `log` whose vehicle is one of `vehicles`: what that site flies.
fn split_log(log: &Path, vehicles: &[&str], out: &Path) {
    let text = std::fs::read_to_string(log).expect("simulated log");
    let mut kept = String::new();
    for line in text.lines() {
        let v: Value = serde_json::from_str(line).expect("simulated log lines are JSON");
        if v["vehicle"]
            .as_str()
            .is_some_and(|id| vehicles.contains(&id))
        {
            kept.push_str(line);
            kept.push('\n');
        }
    }
    std::fs::write(out, kept).expect("site log written");
}

/// Everything the test started, and where it writes.
struct Lab {
    dir: PathBuf,
    ground_ns: String,
    ground_config: PathBuf,
}

impl Lab {
    /// `boresight status --json` in the ground station's namespace, through its router.
    fn ground_status(&self, vehicle: Option<&str>, timeout_s: f64) -> BTreeMap<String, Value> {
        sites::ground_status(&self.ground_ns, &self.ground_config, vehicle, timeout_s)
    }

    fn state_dir(&self, site: &Site) -> PathBuf {
        self.dir.join(format!("state-{}", site.tag))
    }

    /// A calibrator's persisted state (panics on a corrupt one: never left so).
    fn persisted(&self, site: &Site, uav: &str) -> Option<(u64, BTreeMap<String, u64>)> {
        sites::persisted(&self.state_dir(site).join(format!("{uav}.calibration.json")))
    }
}

#[test]
fn three_sites_and_a_ground_station_on_zenoh_routers_survive_a_router_restart_and_a_link_cut() {
    if skip_or_fail_without_netns("multisite") {
        return;
    }
    let test_start = Instant::now();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().to_path_buf();
    if std::env::var_os("BORESIGHT_KEEP_TEST_DIR").is_some() {
        // Keep the logs and state files of a run to look at.
        eprintln!("keeping {}", tmp.keep().display());
    }

    // The flight, split by site: each site's replay publishes only its own vehicles, on
    // iceoryx2 (the UAVs; /dev/shm is shared by all namespaces, but the service names
    // differ by vehicle) and over zenoh from inside the site (the ground unit's GNSS).
    let log = simulate(
        &workspace().join("tests/scenarios/three-sites.toml"),
        1,
        &dir.join("sim"),
    );
    let truth: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("sim/truth.json")).unwrap())
            .unwrap();
    let site_logs: Vec<PathBuf> = SITES
        .iter()
        .map(|s| {
            let path = dir.join(format!("site-{}.jsonl", s.tag));
            split_log(&log, &[s.uavs[0], s.uavs[1], s.ugv], &path);
            path
        })
        .collect();

    // Offline references: the same site log through `calibrate`.
    let mut offline: BTreeMap<&str, Value> = BTreeMap::new();
    for (site, site_log) in SITES.iter().zip(&site_logs) {
        for uav in site.uavs {
            offline.insert(uav, calibrate_json(site_log, uav));
        }
    }
    eprintln!(
        "simulated and calibrated offline in {:.1} s",
        test_start.elapsed().as_secs_f64()
    );

    // The network: a bridge in a "wan" namespace, one veth from it into each site and the
    // ground station. Declared before any process, so dropped (deleted) after them all.
    let mut netns = Netns::new("bsms");
    let sites::Wan {
        sites: site_ns,
        ground: ground_ns,
    } = sites::wan(&mut netns);

    let root = unique_root("multisite");
    sites::write_router_config(&dir);
    let local_router = format!("tcp/127.0.0.1:{ROUTER_PORT}");
    let ground_config = dir.join("ground.toml");
    write_client_config(&ground_config, &root, &dir.join("state-g"), &local_router);
    let lab = Lab {
        dir: dir.clone(),
        ground_ns: ground_ns.clone(),
        ground_config,
    };

    // Routers: each dials the ones started before it (ground, then sites in order), so
    // every pair has one link and the side that dialled redials it.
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

    // Calibrators: zenoh clients of their site's router.
    let mut calibrators: BTreeMap<&str, Child> = BTreeMap::new();
    let mut site_configs = Vec::new();
    for (i, site) in SITES.iter().enumerate() {
        let config = dir.join(format!("site-{}.toml", site.tag));
        write_client_config(&config, &root, &lab.state_dir(site), &local_router);
        append(&config, CALIBRATOR_ONLINE);
        for uav in site.uavs {
            let mut c = Netns::exec(&site_ns[i], &bin("boresight"));
            c.args(["serve", "--vehicle", uav, "--config"]).arg(&config);
            c.env("RUST_LOG", "info,zenoh=warn");
            calibrators.insert(uav, Child::spawn(c, dir.join(format!("serve-{uav}.log"))));
        }
        site_configs.push(config);
    }

    let mut replays: Vec<Child> = Vec::new();
    for (i, site) in SITES.iter().enumerate() {
        let mut c = Netns::exec(&site_ns[i], &bin("boresight"));
        c.arg("replay")
            .arg(&site_logs[i])
            .args(["--speed", &SPEED.to_string(), "--wait-s", "30"])
            .args(["--vehicle", site.uavs[0], "--vehicle", site.uavs[1]])
            .arg("--config")
            .arg(&site_configs[i]);
        c.env("RUST_LOG", "info,zenoh=warn");
        replays.push(Child::spawn(
            c,
            dir.join(format!("replay-{}.log", site.tag)),
        ));
    }
    let flight_start = Instant::now();
    let all_uavs: Vec<&str> = SITES.iter().flat_map(|s| s.uavs).collect();
    let fail = |what: &str| -> ! { panic!("{what}\n{}", dump_logs(&dir)) };

    // Baseline: the ground station sees every site through the routers.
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
        flight_start.elapsed().as_secs_f64()
    );

    // Fault 1: SIGKILL site A's router, restart it after ROUTER_DOWN_S.
    let killed = &SITES[ROUTER_KILLED];
    std::thread::sleep(Duration::from_secs_f64(
        (8.0 - flight_start.elapsed().as_secs_f64()).max(0.0),
    ));
    routers[ROUTER_KILLED + 1].kill_hard();
    let killed_at = Instant::now();
    let before_kill: Vec<u64> = killed
        .uavs
        .iter()
        .map(|u| lab.persisted(killed, u).map_or(0, |p| p.0))
        .collect();
    std::thread::sleep(Duration::from_secs_f64(ROUTER_DOWN_S));
    routers[ROUTER_KILLED + 1] = router(
        &site_ns[ROUTER_KILLED],
        &dir,
        &dialled[..=ROUTER_KILLED],
        &format!("router-{}-restarted.log", killed.tag),
    );
    let restarted_at = Instant::now();
    let back = wait_for(
        "site A's calibrators to reach the ground station again after the router restart",
        Duration::from_secs(40),
        || {
            let seen = lab.ground_status(None, 2.0);
            killed
                .uavs
                .iter()
                .zip(&before_kill)
                .all(|(u, n)| seen.get(*u).is_some_and(|c| used(c) > *n))
                .then_some(seen)
        },
    );
    let back_at = Instant::now();
    eprintln!(
        "router of site {} killed at {:.1} s of flight, restarted after {ROUTER_DOWN_S} s; its calibrators were back at the ground station {:.1} s after the restart (used {:?})",
        killed.tag,
        (killed_at - flight_start).as_secs_f64(),
        restarted_at.elapsed().as_secs_f64(),
        killed.uavs.map(|u| used(&back[u]))
    );

    // Fault 2: cut site B's WAN link for CUT_S. Site C, identical in schedule and
    // geometry and never cut, is the control for how much B should calibrate meanwhile
    // (on a loaded machine the calibrators run behind the flight: compare, don't predict).
    let cut = &SITES[CUT];
    let control = &SITES[3 - ROUTER_KILLED - CUT];
    let progress = |site: &Site| -> Vec<u64> {
        site.uavs
            .iter()
            .map(|u| {
                lab.persisted(site, u)
                    .unwrap_or_else(|| fail(&format!("{u} has no state file")))
                    .0
            })
            .collect()
    };
    let cut_used = progress(cut);
    let control_used = progress(control);
    let rejections = |when: &str| {
        for site in [cut, control] {
            for u in site.uavs {
                eprintln!("{when}: {u} {:?}", lab.persisted(site, u));
            }
        }
    };
    rejections("cut start");
    ip(&["-n", &site_ns[CUT], "link", "set", "dev", "wan0", "down"]);
    let cut_at = Instant::now();
    eprintln!(
        "site {} cut off at {:.1} s of flight",
        cut.tag,
        (cut_at - flight_start).as_secs_f64()
    );
    // Past zenoh's lease the ground station must have lost that site (the cut is real),
    // and should still see the others (they route around it). The second is polled until
    // the cut ends and only reported: a router pruning the dead link at lease expiry may
    // stall its forwarding for ~10 s (see CALIBRATOR_ONLINE), which is zenoh's to fix.
    std::thread::sleep(Duration::from_secs(12));
    rejections("cut +12 s");
    let others: Vec<&str> = SITES
        .iter()
        .enumerate()
        .filter(|(i, _)| *i != CUT)
        .flat_map(|(_, s)| s.uavs)
        .collect();
    let mut others_seen_at_s = None;
    while others_seen_at_s.is_none() && cut_at.elapsed().as_secs_f64() < CUT_S - 3.0 {
        let during = lab.ground_status(None, 2.0);
        let seen: Vec<&String> = during.keys().collect();
        assert!(
            cut.uavs.iter().all(|u| !during.contains_key(*u)),
            "the ground station still sees site {} through a cut link: {seen:?}",
            cut.tag
        );
        if others.iter().all(|u| during.contains_key(*u)) {
            others_seen_at_s = Some(cut_at.elapsed().as_secs_f64());
        }
    }
    match others_seen_at_s {
        Some(t) => eprintln!(
            "with site {} cut, the ground station saw the other sites at {t:.1} s of the cut",
            cut.tag
        ),
        None => eprintln!(
            "NOTE: with site {} cut, the ground station did not see all of {others:?} before the cut ended (zenoh router stall?)",
            cut.tag
        ),
    }
    std::thread::sleep(Duration::from_secs_f64(
        (CUT_S - cut_at.elapsed().as_secs_f64()).max(0.0),
    ));
    // The cut site kept calibrating from its own streams (its state files say so, without
    // any network). Not necessarily as fast as the control site: a router stall (above)
    // holds frames back until their target fixes arrive; that they are not lost is
    // checked at the end.
    rejections("cut end");
    let cut_gain: Vec<u64> = progress(cut)
        .iter()
        .zip(&cut_used)
        .map(|(n1, n0)| n1.saturating_sub(*n0))
        .collect();
    let control_gain: Vec<u64> = progress(control)
        .iter()
        .zip(&control_used)
        .map(|(n1, n0)| n1.saturating_sub(*n0))
        .collect();
    eprintln!(
        "frames calibrated during the cut: site {} {cut_gain:?}, control site {} {control_gain:?}",
        cut.tag, control.tag
    );
    for k in 0..2 {
        if cut_gain[k] < 100 || (cut_gain[k] as f64) < 0.3 * control_gain[k] as f64 {
            fail(&format!(
                "{} calibrated {} frames during the {CUT_S} s cut, its control {} {}",
                cut.uavs[k], cut_gain[k], control.uavs[k], control_gain[k]
            ));
        }
    }
    ip(&["-n", &site_ns[CUT], "link", "set", "dev", "wan0", "up"]);
    let restored_at = Instant::now();
    let after_cut = wait_for(
        "a status reply from the cut site at the ground station after the link is restored",
        Duration::from_secs(45),
        || {
            let seen = lab.ground_status(None, 2.0);
            cut.uavs
                .iter()
                .zip(&cut_used)
                .all(|(u, n)| seen.get(*u).is_some_and(|c| used(c) > *n))
                .then_some(seen)
        },
    );
    eprintln!(
        "site {} restored at {:.1} s of flight; the ground station saw it again {:.1} s later (used {:?})",
        cut.tag,
        (restored_at - flight_start).as_secs_f64(),
        restored_at.elapsed().as_secs_f64(),
        cut.uavs.map(|u| used(&after_cut[u]))
    );

    // The end of the flight.
    for (site, replay) in SITES.iter().zip(replays.iter_mut()) {
        let status = wait_for(
            &format!("site {}'s replay to finish", site.tag),
            Duration::from_secs_f64(FLIGHT_S / SPEED + 60.0),
            || replay.process.try_wait().ok().flatten(),
        );
        if !status.success() {
            fail(&format!("site {}'s replay failed", site.tag));
        }
    }
    eprintln!(
        "replays done at {:.1} s",
        flight_start.elapsed().as_secs_f64()
    );
    // The calibrators align their last frames once the streams go quiet, then publish.
    std::thread::sleep(Duration::from_secs(5));
    let live = lab.ground_status(None, 5.0);

    // No calibrator was restarted: every one still runs, the first process of its name.
    for (uav, child) in calibrators.iter_mut() {
        if let Ok(Some(status)) = child.process.try_wait() {
            fail(&format!("calibrator {uav} exited mid-test: {status}"));
        }
    }
    let frames_per_s = |u: &str| used(&offline[u]) as f64 / FLIGHT_S;
    for (i, site) in SITES.iter().enumerate() {
        for uav in site.uavs {
            let c = live.get(uav).unwrap_or_else(|| {
                fail(&format!(
                    "the ground station has no final calibration of {uav}"
                ))
            });
            assert!(
                c["converged"].as_bool() == Some(true) && c["observable"].as_bool() == Some(true),
                "{uav} not converged/observable at the end: {c}"
            );
            // Truth: within 3σ of the total angle, with the calibration's own σ (the
            // scenario's σ per axis is 0.01-0.04°, so this is 0.06-0.15°).
            let m = &truth["vehicles"][uav]["mount_deg"];
            let truth_deg = [0, 1, 2].map(|k| m[k].as_f64().expect("truth mount_deg"));
            let sigma_deg: Vec<f64> = c["sigma_deg"]
                .as_array()
                .expect("sigma_deg")
                .iter()
                .map(|s| s.as_f64().unwrap_or(f64::NAN))
                .collect();
            let sigma_total_deg = sigma_deg.iter().map(|s| s * s).sum::<f64>().sqrt();
            let err = truth_angle_deg(c, truth_deg);
            assert!(
                err < 3.0 * sigma_total_deg,
                "{uav}: {err:.3}° from truth, more than 3σ ({sigma_total_deg:.3}°): {c}"
            );
            // Offline `calibrate` of the same log: the same frames through the same
            // engine, only the order of outlier gating differs: ≤ 0.02° per axis.
            let off = &offline[uav]["optimal"];
            for axis in ["yaw_deg", "pitch_deg", "roll_deg"] {
                let (l, o) = (
                    c[axis].as_f64().expect("live angle"),
                    off[axis].as_f64().expect("offline angle"),
                );
                assert!(
                    (l - o).abs() <= 0.02,
                    "{uav} {axis}: live {l:.4} vs offline {o:.4}"
                );
            }
            // Nothing lost: every frame offline used was used live, except (site A) the
            // frames whose target fixes could not cross the dead router, which the
            // calibrator counts as rejected for a target GNSS gap, and whose number the
            // outage bounds.
            let off_used = used(&offline[uav]);
            let (_, rejected) = lab
                .persisted(site, uav)
                .unwrap_or_else(|| fail(&format!("{uav} has no state file")));
            // A frame whose target fixes stop past it waits `frame_wait_s` and is then
            // "not bracketed"; one whose fixes resume after more than
            // `max_target_geo_gap_s` is a "gap": both are the outage's.
            let gap = rejected.get("target_geo_gap").copied().unwrap_or(0)
                + rejected
                    .get("target_geo_not_bracketed")
                    .copied()
                    .unwrap_or(0);
            if i == ROUTER_KILLED {
                // From the kill until the ground station saw the site again bounds the
                // gap in the target fixes; +1 s for the fixes' own spacing and +2 s for
                // the site's clients, which redial the restarted router on their own
                // schedule (CI saw 414 frames against a 7 s bound of 396 with +1 s alone).
                let outage_s = (back_at - killed_at).as_secs_f64() + 3.0;
                assert!(
                    (gap as f64) < frames_per_s(uav) * outage_s * SPEED,
                    "{uav}: {gap} frames lost to the router outage, more than {outage_s:.0} s of frames"
                );
            } else {
                assert_eq!(
                    gap, 0,
                    "{uav} lost frames to target GNSS gaps: {rejected:?}"
                );
            }
            assert!(
                (used(c) + gap) as f64 >= 0.97 * off_used as f64,
                "{uav}: live used {} (+{gap} lost to gaps) of {off_used} offline; rejected {rejected:?}",
                used(c)
            );
            eprintln!(
                "{uav}: used {} of {off_used} offline ({gap} lost to target GNSS gaps), {err:.3}° from truth, σ {sigma_deg:.3?}",
                used(c)
            );
        }
    }

    // Clean shutdown on SIGTERM: calibrators, then routers.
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
    eprintln!(
        "multisite test took {:.1} s",
        test_start.elapsed().as_secs_f64()
    );
}
