//! Three sites and a ground station, each in a network namespace of its own, linked
//! through a bridge in a fifth (the "WAN"), with a `boresight router` in each: the
//! harness of `tests/tests/multisite.rs` and `tests/tests/faults.rs`. Namespaces isolate
//! addresses and ports, so both tests use the same ones, even at the same time.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Duration;

use serde_json::Value;

use crate::{Child, Netns, bin, ip, netns_support, run, wait_for};

/// One site: its namespace tag, vehicles and WAN address.
pub struct Site {
    /// The namespace tag (and file-name tag).
    pub tag: &'static str,
    /// Its two UAVs.
    pub uavs: [&'static str; 2],
    /// Its ground unit (the UAVs' target).
    pub ugv: &'static str,
    /// Its address on the WAN.
    pub wan_addr: &'static str,
}

/// The sites of `tests/scenarios/three-sites.toml`.
pub const SITES: [Site; 3] = [
    Site {
        tag: "a",
        uavs: ["uav-a1", "uav-a2"],
        ugv: "ugv-a",
        wan_addr: "10.77.0.1",
    },
    Site {
        tag: "b",
        uavs: ["uav-b1", "uav-b2"],
        ugv: "ugv-b",
        wan_addr: "10.77.0.2",
    },
    Site {
        tag: "c",
        uavs: ["uav-c1", "uav-c2"],
        ugv: "ugv-c",
        wan_addr: "10.77.0.3",
    },
];

/// The ground station's address on the WAN.
pub const GROUND_ADDR: &str = "10.77.0.4";

/// Every router listens on this port in its own namespace (namespaces do not share
/// ports, so a fixed one is safe, and a restarted router comes back where its clients
/// redial).
pub const ROUTER_PORT: u16 = 7447;

/// Whether the test must skip: true (after saying why) without network namespaces,
/// unless `BORESIGHT_REQUIRE_NETNS` is set (CI sets it), which makes it a failure.
pub fn skip_or_fail_without_netns(test: &str) -> bool {
    match netns_support() {
        Ok(()) => false,
        Err(why) => {
            assert!(
                std::env::var_os("BORESIGHT_REQUIRE_NETNS").is_none(),
                "BORESIGHT_REQUIRE_NETNS is set but network namespaces are unavailable: {why}"
            );
            eprintln!(
                "SKIPPED {test}: {why} (run as root with iproute2; set BORESIGHT_REQUIRE_NETNS=1 to make this a failure)"
            );
            true
        }
    }
}

/// The namespaces of the sites (in [`SITES`] order) and of the ground station.
pub struct Wan {
    /// The namespace of each site.
    pub sites: Vec<String>,
    /// The ground station's namespace.
    pub ground: String,
}

/// Builds the network in `netns`: a bridge in a "wan" namespace, and a veth from it into
/// each site and the ground station, addressed as [`SITES`] and [`GROUND_ADDR`] say.
pub fn wan(netns: &mut Netns) -> Wan {
    let wan = netns.add("wan");
    ip(&["-n", &wan, "link", "add", "br0", "type", "bridge"]);
    ip(&["-n", &wan, "link", "set", "dev", "br0", "up"]);
    let mut sites = Vec::new();
    for (tag, addr) in SITES
        .iter()
        .map(|s| (s.tag, s.wan_addr))
        .chain([("g", GROUND_ADDR)])
    {
        let ns = netns.add(tag);
        // The WAN end of the veth is named after its site; `dev` keeps `ip` from reading
        // a short name as a keyword.
        let port = format!("site-{tag}");
        ip(&[
            "-n", &ns, "link", "add", "wan0", "type", "veth", "peer", "name", &port, "netns", &wan,
        ]);
        let cidr = format!("{addr}/24");
        ip(&["-n", &ns, "addr", "add", &cidr, "dev", "wan0"]);
        ip(&["-n", &ns, "link", "set", "dev", "wan0", "up"]);
        ip(&[
            "-n", &wan, "link", "set", "dev", &port, "master", "br0", "up",
        ]);
        sites.push(ns);
    }
    let ground = sites.pop().expect("ground namespace");
    Wan { sites, ground }
}

/// Writes `dir/router.toml`, the routers' configuration: they link only where told to
/// (no multicast, no gossip).
pub fn write_router_config(dir: &Path) {
    std::fs::write(
        dir.join("router.toml"),
        "[zenoh]\nmulticast_scouting = false\ngossip_scouting = false\n",
    )
    .expect("router config written");
}

/// Starts a `boresight router` in `netns` (configured by `dir/router.toml`) dialling the
/// routers at `connect`, logging to `dir/log`; returns once it listens.
pub fn router(netns: &str, dir: &Path, connect: &[&str], log: &str) -> Child {
    let mut c = Netns::exec(netns, &bin("boresight"));
    c.args(["router", "--config"])
        .arg(dir.join("router.toml"))
        .args(["--listen", &format!("tcp/0.0.0.0:{ROUTER_PORT}")]);
    for addr in connect {
        c.args(["--connect", &format!("tcp/{addr}:{ROUTER_PORT}")]);
    }
    c.env("RUST_LOG", "info,zenoh=warn");
    let child = Child::spawn(c, dir.join(log));
    wait_for(
        &format!("router in {netns} to listen"),
        Duration::from_secs(30),
        || child.log_text().contains("router listening").then_some(()),
    );
    child
}

/// `boresight status --json` in namespace `netns` with `config`: the calibrations that
/// answered within `timeout_s`, by vehicle (empty if none did).
pub fn ground_status(
    netns: &str,
    config: &Path,
    vehicle: Option<&str>,
    timeout_s: f64,
) -> BTreeMap<String, Value> {
    let mut c = Netns::exec(netns, &bin("boresight"));
    c.args(["status", "--json", "--timeout-s", &timeout_s.to_string()])
        .arg("--config")
        .arg(config);
    if let Some(v) = vehicle {
        c.args(["--vehicle", v]);
    }
    // Start-up and query are bounded by --timeout-s; the rest is process start.
    let out = run(c, Duration::from_secs_f64(timeout_s + 30.0));
    if !out.status.success() {
        return BTreeMap::new();
    }
    let list: Value = serde_json::from_slice(&out.stdout).expect("status --json is JSON");
    list.as_array()
        .expect("status --json is an array")
        .iter()
        .map(|c| (c["vehicle"].as_str().unwrap_or("?").to_string(), c.clone()))
        .collect()
}

/// A calibrator's persisted state file (written at each solve): frames used, and
/// rejected by reason, read without zenoh. None while it does not exist; a file that
/// does not parse panics: a state file is never left corrupt.
pub fn persisted(path: &Path) -> Option<(u64, BTreeMap<String, u64>)> {
    let text = std::fs::read_to_string(path).ok()?;
    let v: Value = serde_json::from_str(&text)
        .unwrap_or_else(|e| panic!("{} is corrupt: {e}", path.display()));
    let used = v["segment"]["used"].as_u64()?;
    let rejected = v["rejected"]
        .as_object()
        .map(|m| {
            m.iter()
                .map(|(k, n)| (k.clone(), n.as_u64().unwrap_or(0)))
                .collect()
        })
        .unwrap_or_default();
    Some((used, rejected))
}

/// The angle between a calibration (`quaternion_wxyz` of `status --json`) and the truth's
/// yaw/pitch/roll, degrees.
pub fn truth_angle_deg(c: &Value, truth_deg: [f64; 3]) -> f64 {
    let q: Vec<f64> = c["quaternion_wxyz"]
        .as_array()
        .expect("quaternion_wxyz")
        .iter()
        .map(|x| x.as_f64().expect("number"))
        .collect();
    let est = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
        q[0], q[1], q[2], q[3],
    ));
    let [ty, tp, tr] = truth_deg.map(f64::to_radians);
    // MODEL.md: R_pod_body = Rx(roll)·Ry(pitch)·Rz(yaw), nalgebra's active Rz·Ry·Rx inverted.
    let truth = nalgebra::UnitQuaternion::from_euler_angles(tr, tp, ty).inverse();
    est.angle_to(&truth).to_degrees()
}

/// The observations a calibration (of `status --json` or `calibrate --json`) used.
pub fn used(c: &Value) -> u64 {
    c["observations"]["used"].as_u64().unwrap_or(0)
}

/// The last 15 lines of every `*.log` in `dir`: what a failing test prints.
pub fn dump_logs(dir: &Path) -> String {
    let mut out = String::new();
    let Ok(entries) = std::fs::read_dir(dir) else {
        return out;
    };
    let mut paths: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "log"))
        .collect();
    paths.sort();
    for p in paths {
        let text = std::fs::read_to_string(&p).unwrap_or_default();
        let tail: Vec<&str> = text.lines().rev().take(15).collect();
        out.push_str(&format!("--- {} (last lines)\n", p.display()));
        for l in tail.into_iter().rev() {
            out.push_str(l);
            out.push('\n');
        }
    }
    out
}
