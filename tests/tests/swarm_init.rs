//! `boresight swarm init` / `swarm add` / `config check`, and the start-up warning of an
//! open node, with the real binary (docs/TRANSPORT.md, "Authenticated swarm").
//!
//! The swarm test writes a swarm with `swarm init`, checks its certificates with an
//! independent tool (the `openssl` command line: `verify` against the authority, the
//! subject's common name, the router's address in its subject alternative names), then
//! runs real nodes from the generated files unchanged — a `boresight router`, a
//! `boresight serve` peer calibrating uav-1, a `boresight replay` client playing the flight,
//! the ground station's `status` and a session of this test under the ground's files — and
//! a node whose files come from another authority's `swarm init` (its certificate names
//! uav-1: an impersonation). The swarm calibrates (uav-1's calibration equals offline
//! `calibrate` of the same log) and the impostor receives nothing and reaches nobody.

use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use boresight_e2e::{Child, bin, calibrate_json, run, simulate, unique_root, wait_for, workspace};
use boresight_schemas::wire::{decode, decode_message, encode};
use boresight_schemas::{Calibration, Message, VehicleId};
use boresight_transport::names::Names;
use boresight_transport::zconfig::ZenohSettings;
use serde_json::Value;
use zenoh::Wait;
use zenoh::sample::Locality;

fn boresight(args: &[&str], extra: &[&Path]) -> Output {
    let mut c = Command::new(bin("boresight"));
    c.args(args);
    for p in extra {
        c.arg(p);
    }
    run(c, Duration::from_secs(60))
}

fn text(out: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

fn openssl(args: &[&str], files: &[&Path]) -> String {
    let mut c = Command::new("openssl");
    c.args(args);
    for f in files {
        c.arg(f);
    }
    let out = run(c, Duration::from_secs(30));
    assert!(out.status.success(), "openssl {args:?}: {}", text(&out));
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// The `[zenoh]` table of a generated node's file, as this test's sessions open it.
fn zenoh_of(file: &Path) -> ZenohSettings {
    #[derive(serde::Deserialize)]
    struct File {
        zenoh: ZenohSettings,
    }
    let text = std::fs::read_to_string(file).expect("node config");
    let f: File = toml::from_str::<toml::Table>(&text)
        .ok()
        .and_then(|t| {
            let mut only = toml::Table::new();
            only.insert("zenoh".into(), t.get("zenoh")?.clone());
            toml::Value::Table(only).try_into().ok()
        })
        .expect("a [zenoh] table");
    f.zenoh
}

/// A free loopback port for the router: every node's file names the router's address,
/// so it is fixed before the files are written (the port is free when asked; nothing else
/// in this test binds one).
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("a free port")
        .port()
}

fn keys(dir: &Path, names: &[&str]) -> Vec<Vec<u8>> {
    names
        .iter()
        .map(|n| std::fs::read(dir.join(n).join("key.pem")).expect("key"))
        .collect()
}

#[test]
fn a_swarm_from_swarm_init_calibrates_and_refuses_another_authority() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let log = simulate(
        &workspace().join("tests/scenarios/steady-orbit.toml"),
        12,
        &d.join("sim"),
    );
    let offline = calibrate_json(&log, "uav-1");
    let root = unique_root("swarm-init");
    let names = Names::new(root.clone());
    let state = d.join("state");
    let swarm = d.join("swarm");
    let router_addr = format!("127.0.0.1:{}", free_port());
    let init_args = |dir: &Path| -> Vec<String> {
        [
            "swarm",
            "init",
            &dir.display().to_string(),
            "--vehicles",
            "uav-1,uav-2",
            "--ground",
            "ground",
            "--routers",
            &format!("router={router_addr}"),
            "--producers",
            "replay=marker-1",
            "--root",
            &root,
            "--bind",
            "127.0.0.1",
            "--port",
            "0",
            "--state-dir",
            &state.display().to_string(),
        ]
        .map(String::from)
        .to_vec()
    };
    let init = |dir: &Path| {
        let args = init_args(dir);
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let out = boresight(&args, &[]);
        assert!(out.status.success(), "swarm init: {}", text(&out));
        text(&out)
    };
    init(&swarm);
    let members = ["router", "uav-1", "uav-2", "replay", "ground"];

    // The files, checked by openssl: each certificate verifies against the authority and
    // names its holder; the router's names its address (the others dial it there).
    let ca = swarm.join("authority/ca.pem");
    for m in members {
        let node = swarm.join(m);
        let verified = openssl(&["verify", "-CAfile"], &[&ca, &node.join("cert.pem")]);
        assert!(verified.trim_end().ends_with(": OK"), "{m}: {verified}");
        let subject = openssl(
            &["x509", "-noout", "-subject", "-in"],
            &[&node.join("cert.pem")],
        );
        assert_eq!(
            subject.replace(' ', "").trim(),
            format!("subject=CN={m}"),
            "{m}"
        );
        openssl(&["pkey", "-noout", "-in"], &[&node.join("key.pem")]);
        let mode = std::fs::metadata(node.join("key.pem"))
            .unwrap()
            .permissions()
            .mode();
        assert_eq!(mode & 0o777, 0o600, "{m}'s key is private");
        assert_eq!(
            std::fs::read(node.join("ca.pem")).unwrap(),
            std::fs::read(&ca).unwrap()
        );
        assert!(
            !node.join("ca.key").exists(),
            "the authority's key stays apart"
        );
    }
    let ca_key_mode = std::fs::metadata(swarm.join("authority/ca.key"))
        .unwrap()
        .permissions()
        .mode();
    assert_eq!(ca_key_mode & 0o777, 0o600);
    let sans = openssl(
        &["x509", "-noout", "-ext", "subjectAltName", "-in"],
        &[&swarm.join("router/cert.pem")],
    );
    assert!(sans.contains("IP Address:127.0.0.1"), "{sans}");

    // A re-run keeps every key; `swarm add` issues one more and every table names it.
    let before = keys(&swarm, &members);
    let rerun = init(&swarm);
    assert!(
        rerun.contains("key kept") && !rerun.contains("certificate issued"),
        "{rerun}"
    );
    let out = boresight(&["swarm", "add", "uav-3", "--vehicle", "--dir"], &[&swarm]);
    assert!(out.status.success(), "swarm add: {}", text(&out));
    assert_eq!(keys(&swarm, &members), before, "no key was overwritten");
    let verified = openssl(
        &["verify", "-CAfile"],
        &[&ca, &swarm.join("uav-3/cert.pem")],
    );
    assert!(verified.trim_end().ends_with(": OK"), "{verified}");
    for m in members.iter().chain(&["uav-3"]) {
        let z = zenoh_of(&swarm.join(m).join("boresight.toml"));
        let vehicles = z.access.expect("an access table").vehicles;
        assert_eq!(vehicles, ["uav-1", "uav-2", "uav-3"], "{m}'s table");
    }
    let again = boresight(&["swarm", "add", "uav-3", "--vehicle", "--dir"], &[&swarm]);
    assert!(!again.status.success(), "a second uav-3 is refused");

    // `config check`: what a generated node may do, and an open default.
    let out = boresight(&["config", "check"], &[&swarm.join("uav-1/boresight.toml")]);
    let said = text(&out);
    assert!(out.status.success(), "{said}");
    for words in [
        "identity: \"uav-1\"",
        &format!("may publish: {root}/uav-1/**"),
        &format!("may query: {root}/*/calibration, {root}/*/status"),
        "listens on quic/127.0.0.1:0 (mutual TLS)",
        &format!("connects to quic/{router_addr} (mutual TLS)"),
        "multicast scouting: off",
        "open settings: none",
    ] {
        assert!(said.contains(words), "missing {words:?} in:\n{said}");
    }
    let out = boresight(
        &["config", "check"],
        &[&swarm.join("replay/boresight.toml")],
    );
    let said = text(&out);
    assert!(
        said.contains(&format!(
            "may publish: {root}/marker-1/geo (put, liveliness_token)"
        )),
        "{said}"
    );
    let open = d.join("open.toml");
    std::fs::write(&open, "[serve]\nroot = \"bs/open\"\n").unwrap();
    let out = boresight(&["config", "check"], &[&open]);
    let said = text(&out);
    assert!(out.status.success(), "an open file is valid: {said}");
    for words in [
        "access table: none",
        "OPEN: no mutual TLS",
        "OPEN: no access table",
        "OPEN: multicast scouting on",
    ] {
        assert!(said.contains(words), "missing {words:?} in:\n{said}");
    }
    let bad = d.join("bad.toml");
    std::fs::write(&bad, "[prior]\nsigma_deg = -1.0\n").unwrap();
    let out = boresight(&["config", "check"], &[&bad]);
    assert!(!out.status.success());
    assert!(text(&out).contains("prior.sigma_deg"), "{}", text(&out));

    // Another authority's files for the same names: the impostor.
    let rogue = d.join("rogue");
    init(&rogue);
    let out = boresight(&["config", "check"], &[&rogue.join("uav-1/boresight.toml")]);
    assert!(out.status.success(), "{}", text(&out));

    // The swarm, from the generated files unchanged.
    let mut c = Command::new(bin("boresight"));
    c.args(["router", "--config"])
        .arg(swarm.join("router/boresight.toml"))
        .env("RUST_LOG", "info,zenoh=warn");
    let mut router = Child::spawn(c, d.join("router.log"));
    wait_for("the router", Duration::from_secs(60), || {
        router.log_text().contains("router listening").then_some(())
    });
    // No `--vehicle`: the node's config names what it calibrates, as the packaged
    // `boresight-serve@uav-1` unit runs it (`serve --config /etc/boresight/uav-1.toml`).
    let mut calibrator = boresight_e2e::serve(
        &swarm.join("uav-1/boresight.toml"),
        &[],
        &d.join("uav-1.log"),
    );
    let ground = zenoh::open(
        zenoh_of(&swarm.join("ground/boresight.toml"))
            .to_zenoh()
            .unwrap(),
    )
    .wait()
    .expect("the ground's session");
    let uav1 = VehicleId::new("uav-1").unwrap();
    let marker = VehicleId::new("marker-1").unwrap();
    let seen_calibrations = ground
        .declare_subscriber(names.calibration(&uav1))
        .with(zenoh::handlers::FifoChannel::new(100_000))
        .wait()
        .unwrap();
    let seen_fixes = ground
        .declare_subscriber(names.geo(&marker))
        .with(zenoh::handlers::FifoChannel::new(100_000))
        .wait()
        .unwrap();
    boresight_e2e::wait_for_tokens(&ground, &names, 1, Duration::from_secs(60));

    // The impostor: subscribes to everything, puts target fixes at 0°N 0°E.
    let impostor = zenoh::open(
        zenoh_of(&rogue.join("uav-1/boresight.toml"))
            .to_zenoh()
            .unwrap(),
    )
    .wait()
    .expect("the impostor's session opens (its links do not)");
    let stop = Arc::new(AtomicBool::new(false));
    let received = Arc::new(AtomicU64::new(0));
    let puts = Arc::new(AtomicU64::new(0));
    let attacker = {
        let (stop, received, puts) = (stop.clone(), received.clone(), puts.clone());
        let names = names.clone();
        let marker = marker.clone();
        std::thread::spawn(move || {
            let counter = received.clone();
            let _everything = impostor
                .declare_subscriber(names.subtree())
                .allowed_origin(Locality::Remote)
                .callback(move |_| {
                    counter.fetch_add(1, Ordering::Relaxed);
                })
                .wait()
                .expect("subscriber");
            let geo = encode(&Message::Geo(boresight_schemas::Geo {
                vehicle: marker.clone(),
                stamp_ns: 1,
                lat_deg: 0.0,
                lon_deg: 0.0,
                alt_m: 0.0,
                vel_ned_mps: None,
                h_acc_m: None,
                v_acc_m: None,
            }))
            .expect("encode");
            while !stop.load(Ordering::Relaxed) {
                impostor
                    .put(names.geo(&marker), geo.clone())
                    .wait()
                    .expect("put");
                puts.fetch_add(1, Ordering::Relaxed);
                std::thread::sleep(Duration::from_millis(100));
            }
            impostor.close().wait().ok();
        })
    };

    let mut c = Command::new(bin("boresight"));
    c.arg("replay")
        .arg(&log)
        .args([
            "--speed",
            "2",
            "--wait-s",
            "30",
            "--vehicle",
            "uav-1",
            "--config",
        ])
        .arg(swarm.join("replay/boresight.toml"));
    let mut replay = Child::spawn(c, d.join("replay.log"));
    let start = Instant::now();
    let replay_exit = loop {
        if let Some(exit) = replay.process.try_wait().unwrap() {
            break exit;
        }
        assert!(
            start.elapsed() < Duration::from_secs(240),
            "the replay did not finish:\n{}",
            replay.log_text()
        );
        std::thread::sleep(Duration::from_millis(200));
    };
    assert!(
        replay_exit.success(),
        "replay failed:\n{}",
        replay.log_text()
    );
    std::thread::sleep(Duration::from_secs(4));
    let out = boresight(
        &["status", "--json", "--timeout-s", "2", "--config"],
        &[&swarm.join("ground/boresight.toml")],
    );
    assert!(out.status.success(), "the ground's status: {}", text(&out));
    let rows: Value = serde_json::from_slice(&out.stdout).expect("status JSON");
    assert!(
        rows.as_array()
            .is_some_and(|r| r.iter().any(|row| row["vehicle"] == "uav-1")),
        "{rows}"
    );
    stop.store(true, Ordering::Relaxed);
    attacker.join().expect("the impostor's thread");
    assert!(
        calibrator.terminate(Duration::from_secs(15)),
        "the calibrator did not exit cleanly:\n{}",
        calibrator.log_text()
    );
    router.terminate(Duration::from_secs(10));
    // The impostor's attempts show in the router's log, in plain words too.
    let router_log = router.log_text();
    assert!(
        router_log.contains("a TLS link was refused: a certificate is not signed by the authority"),
        "{router_log}"
    );
    // The generated nodes are not open: none warned.
    for log in [router.log_text(), calibrator.log_text(), replay.log_text()] {
        assert!(!log.contains("this node is open"), "{log}");
    }

    let mut real = 0;
    while let Ok(Some(s)) = seen_calibrations.try_recv() {
        let c: Calibration = decode(&s.payload().to_bytes()).expect("a calibration");
        assert!(c.yaw_rad.is_finite());
        real += 1;
    }
    let mut fixes = 0;
    let mut far_fixes = 0;
    while let Ok(Some(s)) = seen_fixes.try_recv() {
        if let Ok(Message::Geo(g)) = decode_message(&s.payload().to_bytes()) {
            // The marker is surveyed far from 0°N 0°E: any fix within a degree of it is the
            // impostor's.
            if g.lat_deg.abs() < 1.0 && g.lon_deg.abs() < 1.0 {
                far_fixes += 1;
            }
            fixes += 1;
        }
    }
    let counts = format!(
        "the impostor put {} and received {}; the ground saw {real} calibrations and {fixes} \
         fixes ({far_fixes} of the impostor's)",
        puts.load(Ordering::Relaxed),
        received.load(Ordering::Relaxed)
    );
    eprintln!("{counts}");
    assert!(puts.load(Ordering::Relaxed) >= 10, "{counts}");
    assert!(real >= 10 && fixes >= 10, "{counts}");
    assert_eq!(received.load(Ordering::Relaxed), 0, "{counts}");
    assert_eq!(far_fixes, 0, "{counts}");

    // The swarm calibrated: the state uav-1's calibrator persisted equals offline
    // `calibrate` of the same log (the same frames through the same engine; only the order
    // of outlier gating differs, ≤ 0.02° per axis as in tests/tests/security.rs).
    let persisted: Value = serde_json::from_str(
        &std::fs::read_to_string(state.join("uav-1.calibration.json")).expect("uav-1's state"),
    )
    .expect("state JSON");
    let live = &persisted["calibration"];
    for (axis, live_axis) in [
        ("yaw_deg", "yaw_rad"),
        ("pitch_deg", "pitch_rad"),
        ("roll_deg", "roll_rad"),
    ] {
        let l = live[live_axis].as_f64().unwrap_or(f64::NAN).to_degrees();
        let o = offline["optimal"][axis].as_f64().unwrap_or(f64::NAN);
        eprintln!("uav-1 {axis}: live {l:.4} offline {o:.4}");
        assert!(
            (l - o).abs() <= 0.02,
            "uav-1 {axis}: live {l:.4} vs offline {o:.4}"
        );
    }
    drop(replay);
}

/// A config whose zenoh dials beyond loopback (TEST-NET-1, RFC 5737: no host answers) with
/// neither TLS nor a table, listening on loopback, multicast off; its zenoh part is a
/// JSON5 `config_file`, so the warning reads what zenoh runs with, not only `[zenoh]`.
fn open_config(d: &Path, root: &str, allow: bool) -> PathBuf {
    let json5 = d.join("open.json5");
    std::fs::write(
        &json5,
        "{ mode: 'peer', listen: { endpoints: ['tcp/127.0.0.1:0'] },\n  \
         connect: { endpoints: ['tcp/192.0.2.1:7447'], timeout_ms: 0, exit_on_failure: false },\n  \
         scouting: { multicast: { enabled: false } } }\n",
    )
    .unwrap();
    let path = d.join(format!("open-{allow}.toml"));
    std::fs::write(
        &path,
        format!(
            "[serve]\nroot = {root:?}\nstate_dir = {:?}\n[zenoh]\nconfig_file = {:?}\nallow_insecure = {allow}\n",
            d.join("state").display().to_string(),
            json5.display().to_string(),
        ),
    )
    .unwrap();
    path
}

#[test]
fn an_open_node_says_so_once_at_start_up() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let root = unique_root("open-warning");
    let running = |child: &Child| {
        wait_for("the calibrator host", Duration::from_secs(60), || {
            child
                .log_text()
                .contains("calibrator host running")
                .then_some(())
        })
    };
    // Open and not allowed: one warning naming the endpoint and what anyone could do.
    let mut open =
        boresight_e2e::serve(&open_config(d, &root, false), &["uav-1"], &d.join("a.log"));
    running(&open);
    open.terminate(Duration::from_secs(15));
    let log = open.log_text();
    assert_eq!(log.matches("this node is open").count(), 1, "{log}");
    for words in [
        "connects to tcp/192.0.2.1:7447",
        "no mutual TLS",
        "no access table",
        "query",
    ] {
        assert!(log.contains(words), "missing {words:?}:\n{log}");
    }
    // Allowed by the file, or by --insecure: silent.
    let mut allowed =
        boresight_e2e::serve(&open_config(d, &root, true), &["uav-1"], &d.join("b.log"));
    running(&allowed);
    allowed.terminate(Duration::from_secs(15));
    assert!(!allowed.log_text().contains("this node is open"));
    let mut c = Command::new(bin("boresight"));
    c.args(["serve", "--vehicle", "uav-1", "--insecure", "--config"])
        .arg(open_config(d, &root, false))
        .env("RUST_LOG", "info,zenoh=warn");
    let mut flagged = Child::spawn(c, d.join("c.log"));
    running(&flagged);
    flagged.terminate(Duration::from_secs(15));
    assert!(!flagged.log_text().contains("this node is open"));
    // The router says it too, as a router (zenoh's router default listens everywhere;
    // here loopback, dialling TEST-NET).
    let mut c = Command::new(bin("boresight"));
    c.args([
        "router",
        "--listen",
        "tcp/127.0.0.1:0",
        "--connect",
        "tcp/192.0.2.1:7447",
        "--config",
    ])
    .arg(open_config(d, &root, false))
    .env("RUST_LOG", "info,zenoh=warn");
    let mut router = Child::spawn(c, d.join("router.log"));
    wait_for("the router", Duration::from_secs(60), || {
        router.log_text().contains("router listening").then_some(())
    });
    router.terminate(Duration::from_secs(10));
    let log = router.log_text();
    assert_eq!(log.matches("this node is open").count(), 1, "{log}");
}

/// The member flood (docs/RELIABILITY.md): two genuine members, uav-2 and uav-3, each put
/// valid fixes on their own geo keys at ≥ 2 000 messages/s for the whole 60 s flight,
/// subscribed to everything under the root (the load that aborted a `tls/` router 4 times
/// out of 4, zenoh issue 2557), on the `swarm init` swarm's `quic/` links: a router, the
/// calibrator of uav-1 and the replay of its flight. Nothing dies, and uav-1's calibration
/// equals offline `calibrate` of the same log (0.02° per axis, as above). The ground
/// station, a client of the router, counts the members' fixes the router carried.
#[test]
fn two_members_flooding_their_own_keys_over_quic_leave_the_swarm_calibrating() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let log = simulate(
        &workspace().join("tests/scenarios/steady-orbit.toml"),
        12,
        &d.join("sim"),
    );
    let offline = calibrate_json(&log, "uav-1");
    let root = unique_root("member-flood");
    let names = Names::new(root.clone());
    let state = d.join("state");
    let swarm = d.join("swarm");
    let router_addr = format!("127.0.0.1:{}", free_port());
    let init = [
        "swarm",
        "init",
        &swarm.display().to_string(),
        "--vehicles",
        "uav-1,uav-2,uav-3",
        "--ground",
        "ground",
        "--routers",
        &format!("router={router_addr}"),
        "--producers",
        "replay=marker-1",
        "--root",
        &root,
        "--bind",
        "127.0.0.1",
        "--port",
        "0",
        "--state-dir",
        &state.display().to_string(),
    ]
    .map(String::from)
    .to_vec();
    // The control run: `BORESIGHT_FLOOD_LINK=tls` floods the same swarm on `tls/` links.
    let link = std::env::var("BORESIGHT_FLOOD_LINK").unwrap_or_else(|_| "quic".into());
    // swarm init's per-member rate limit; `BORESIGHT_FLOOD_MAX_RATE_HZ=0` floods the swarm
    // without one (the stress on the router's links).
    let max_rate_hz: f64 = std::env::var("BORESIGHT_FLOOD_MAX_RATE_HZ")
        .ok()
        .and_then(|r| r.parse().ok())
        .unwrap_or(200.0);
    let mut init = init;
    init.extend([
        "--link".to_string(),
        link,
        "--max-rate-hz".to_string(),
        max_rate_hz.to_string(),
    ]);
    let init: Vec<&str> = init.iter().map(String::as_str).collect();
    let out = boresight(&init, &[]);
    assert!(out.status.success(), "swarm init: {}", text(&out));

    let mut c = Command::new(bin("boresight"));
    c.args(["router", "--config"])
        .arg(swarm.join("router/boresight.toml"))
        .env("RUST_LOG", "info,zenoh=warn");
    let mut router = Child::spawn(c, d.join("router.log"));
    wait_for("the router", Duration::from_secs(60), || {
        router.log_text().contains("router listening").then_some(())
    });
    let mut calibrator = boresight_e2e::serve(
        &swarm.join("uav-1/boresight.toml"),
        &[],
        &d.join("uav-1.log"),
    );
    let ground = zenoh::open(
        zenoh_of(&swarm.join("ground/boresight.toml"))
            .to_zenoh()
            .unwrap(),
    )
    .wait()
    .expect("the ground's session");
    boresight_e2e::wait_for_tokens(&ground, &names, 1, Duration::from_secs(60));
    // What the router carries of each flooding member, to the ground (its client).
    let at_ground = Arc::new([AtomicU64::new(0), AtomicU64::new(0)]);
    let _ground_counts = {
        let at_ground = at_ground.clone();
        ground
            .declare_subscriber(format!("{}/*/geo", names.root()))
            .callback(move |s| {
                let key = s.key_expr().as_str();
                if key.contains("/uav-2/") {
                    at_ground[0].fetch_add(1, Ordering::Relaxed);
                } else if key.contains("/uav-3/") {
                    at_ground[1].fetch_add(1, Ordering::Relaxed);
                }
            })
            .wait()
            .unwrap()
    };

    // The calibrator's CPU seconds (utime + stime, clock ticks of 1/100 s): what the
    // flood costs it, reported beside the counts.
    let cpu_s = |pid: u32| -> f64 {
        let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
        let fields: Vec<&str> = stat
            .rsplit_once(')')
            .map_or(vec![], |(_, rest)| rest.split_whitespace().collect());
        let tick = |i: usize| {
            fields
                .get(i)
                .and_then(|f| f.parse::<f64>().ok())
                .unwrap_or(0.0)
        };
        (tick(11) + tick(12)) / 100.0
    };
    let calibrator_cpu_before = cpu_s(calibrator.process.id());
    // The flooders: each in its own session under its own certificate.
    const RATE_HZ: u64 = 2_500;
    let stop = Arc::new(AtomicBool::new(false));
    let flooders: Vec<_> = ["uav-2", "uav-3"]
        .into_iter()
        .map(|member| {
            let session = zenoh::open(
                zenoh_of(&swarm.join(member).join("boresight.toml"))
                    .to_zenoh()
                    .unwrap(),
            )
            .wait()
            .unwrap_or_else(|e| panic!("{member}'s session: {e}"));
            let stop = stop.clone();
            let names = names.clone();
            std::thread::spawn(move || {
                // The other member's fixes, which reach this one over their direct peer
                // link (the router's gossip linked them).
                let other = if member == "uav-2" { "uav-3" } else { "uav-2" };
                let other_geo = names.geo(&VehicleId::new(other).unwrap());
                let received = Arc::new(AtomicU64::new(0));
                let counted = received.clone();
                let _everything = session
                    .declare_subscriber(format!("{}/**", names.root()))
                    .allowed_origin(Locality::Remote)
                    .callback(move |s| {
                        if s.key_expr().as_str() == other_geo.as_str() {
                            counted.fetch_add(1, Ordering::Relaxed);
                        }
                    })
                    .wait()
                    .unwrap();
                let vehicle = VehicleId::new(member).unwrap();
                let key = names.geo(&vehicle);
                let publisher = session.declare_publisher(key).wait().unwrap();
                let start = Instant::now();
                let mut sent = 0u64;
                while !stop.load(Ordering::Relaxed) {
                    // Paced: sent catches up with RATE_HZ × elapsed every millisecond.
                    let due = RATE_HZ * start.elapsed().as_millis() as u64 / 1000;
                    while sent < due {
                        let fix = Message::Geo(boresight_schemas::Geo {
                            vehicle: vehicle.clone(),
                            stamp_ns: 1_780_000_000_000_000_000 + sent * 400_000,
                            lat_deg: 31.46,
                            lon_deg: 104.68,
                            alt_m: 700.0,
                            vel_ned_mps: None,
                            h_acc_m: Some(1.0),
                            v_acc_m: None,
                        });
                        publisher.put(encode(&fix).unwrap()).wait().unwrap();
                        sent += 1;
                    }
                    std::thread::sleep(Duration::from_millis(1));
                }
                let flood_s = start.elapsed().as_secs_f64();
                session.close().wait().ok();
                (
                    member,
                    sent as f64 / flood_s,
                    received.load(Ordering::Relaxed),
                    flood_s,
                )
            })
        })
        .collect();

    let mut c = Command::new(bin("boresight"));
    c.arg("replay")
        .arg(&log)
        .args([
            "--speed",
            "1",
            "--wait-s",
            "30",
            "--vehicle",
            "uav-1",
            "--config",
        ])
        .arg(swarm.join("replay/boresight.toml"));
    let mut replay = Child::spawn(c, d.join("replay.log"));
    let start = Instant::now();
    let replay_exit = loop {
        if let Some(exit) = replay.process.try_wait().unwrap() {
            break exit;
        }
        assert!(
            start.elapsed() < Duration::from_secs(240),
            "the replay did not end: {}",
            replay.log_text()
        );
        std::thread::sleep(Duration::from_millis(200));
    };
    // The state is rewritten at most every persist_period_s (5 s).
    std::thread::sleep(Duration::from_secs(7));
    stop.store(true, Ordering::Relaxed);
    let rates: Vec<(&str, f64, u64, f64)> =
        flooders.into_iter().map(|f| f.join().unwrap()).collect();
    let carried = [0, 1].map(|i| at_ground[i].load(Ordering::Relaxed));
    eprintln!(
        "limit {max_rate_hz} Hz; flooders (member, put/s, the other's fixes received, \
         seconds): {rates:?}; the ground received {carried:?} of their fixes; the calibrator \
         used {:.1} s of CPU meanwhile",
        cpu_s(calibrator.process.id()) - calibrator_cpu_before
    );
    assert!(replay_exit.success(), "replay: {}", replay.log_text());
    assert!(
        router.process.try_wait().unwrap().is_none(),
        "the router died under the flood: {}",
        router.log_text()
    );
    assert!(
        calibrator.process.try_wait().unwrap().is_none(),
        "the calibrator died under the flood: {}",
        calibrator.log_text()
    );
    for (k, (member, rate, from_other, flood_s)) in rates.iter().enumerate() {
        assert!(*rate >= 2_000.0, "{member} put only {rate:.0}/s");
        let carried = carried[k] as f64;
        if max_rate_hz > 0.0 {
            // Limited: what the first honest node passes on of a member's flood is at
            // most the limit (one put per 1/limit on a key and link), and at least half
            // of it — the flood does not starve the member's own allowance. Members hear
            // each other (another UAV is a cooperative target) within the same bounds.
            let most = max_rate_hz * flood_s * 1.02 + 20.0;
            let least = max_rate_hz * flood_s * 0.5;
            for (what, n) in [
                ("the ground", carried),
                ("the other member", *from_other as f64),
            ] {
                assert!(
                    (least..=most).contains(&n),
                    "{what} received {n} of {member}'s fixes over {flood_s:.1} s under a \
                     {max_rate_hz} Hz limit"
                );
            }
        } else {
            // Unlimited: members hear each other, and the router carried both floods to a
            // client of it (the ground): ≥ 80 % of 2 000/s each over the 60 s flight.
            assert!(
                *from_other >= 96_000,
                "{member} received {from_other} of the other member's fixes"
            );
            assert!(
                carried >= 96_000.0,
                "the ground received {carried} of {member}'s fixes"
            );
        }
    }
    let persisted: Value = serde_json::from_str(
        &std::fs::read_to_string(state.join("uav-1.calibration.json")).expect("uav-1's state"),
    )
    .expect("state JSON");
    let live = &persisted["calibration"];
    for (axis, live_axis) in [
        ("yaw_deg", "yaw_rad"),
        ("pitch_deg", "pitch_rad"),
        ("roll_deg", "roll_rad"),
    ] {
        let l = live[live_axis].as_f64().unwrap_or(f64::NAN).to_degrees();
        let o = offline["optimal"][axis].as_f64().unwrap_or(f64::NAN);
        eprintln!("uav-1 {axis}: live {l:.4} offline {o:.4}");
        assert!(
            (l - o).abs() <= 0.02,
            "uav-1 {axis}: live {l:.4} vs offline {o:.4} under the flood"
        );
    }
    ground.close().wait().ok();
}
