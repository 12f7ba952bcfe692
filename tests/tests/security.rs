//! An authenticated swarm: mutual TLS on every zenoh link (QUIC, `quic/`: the secure
//! recipe, whose certificate common names reach access control as those of `tls/` links
//! do) and zenoh access control generated from `[zenoh.access]` (docs/TRANSPORT.md,
//! "Authenticated swarm"). Real
//! processes — a `boresight router`, a `boresight serve` peer calibrating uav-1, a
//! `boresight replay` client playing the flight, `boresight status` of the ground station
//! — with certificates made at run time by `openssl` (an authority, one certificate per
//! identity, and a second, rogue authority). Two attackers run in this test's process
//! over real zenoh:
//!
//! - a peer whose certificate comes from the rogue authority (common name `uav-1`, an
//!   impersonation): it receives nothing, and what it publishes reaches nobody;
//! - uav-2, a genuine member, that republishes the target's GNSS 200 m off, puts forged
//!   uav-1 calibrations and GNSS, and answers calibration queries with forged uav-1
//!   calibrations (on uav-1's key and, for queries on the wildcard, from its own
//!   queryable): every one of them is refused at the first honest hop, the ground station
//!   never sees one, and uav-1's calibration equals offline `calibrate` of the same log.
//!
//! Also checked on the same swarm: only the ground station's identity gets an answer from
//! uav-1's `point` queryable, served by the real `boresight mavlink` bridge under uav-1's
//! identity (on a link without an autopilot, so its answer is its refusal; aiming itself
//! is `tests/tests/mavlink.rs`'s).
//!
//! `BORESIGHT_SECURITY_WITHOUT_ACL=1` drops `[zenoh.access]` from the honest processes:
//! the control run, which must fail (docs/RELIABILITY.md records what it showed).

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use boresight_e2e::pki::{Authority, Identity};
use boresight_e2e::{Child, bin, calibrate_json, run, simulate, unique_root, wait_for, workspace};
use boresight_schemas::wire::{decode, decode_message, encode};
use boresight_schemas::{Calibration, Message, VehicleId};
use boresight_transport::access::AccessSettings;
use boresight_transport::names::Names;
use boresight_transport::zconfig::{Mode, TlsSettings, ZenohSettings};
use serde_json::Value;
use zenoh::Wait;
use zenoh::sample::Locality;

/// What a forged calibration carries so that it can be told from any real one.
const FORGED_USED: u64 = 987_654_321;
/// How far the forged calibration turns the yaw.
const FORGED_YAW_DEG: f64 = 30.0;
/// How far north the forged target fixes are, metres.
const FORGED_SHIFT_M: f64 = 200.0;

fn without_acl() -> bool {
    std::env::var_os("BORESIGHT_SECURITY_WITHOUT_ACL").is_some_and(|v| v == "1")
}

/// Who is who, by certificate common name: the table every honest process carries
/// (`[zenoh.access]`; its root is the config's `[serve] root` unless `root` is given).
fn access() -> Option<AccessSettings> {
    (!without_acl()).then(|| AccessSettings {
        vehicles: vec!["uav-1".into(), "uav-2".into()],
        producers: [("replay".to_string(), vec!["marker-1".to_string()])].into(),
        ground_stations: vec!["ground".into()],
        routers: vec!["router".into()],
        ..AccessSettings::default()
    })
}

/// Mutual TLS with `who`'s certificate (for listening and connecting), trusting `ca`.
fn tls(who: &Identity, ca: &Path) -> TlsSettings {
    TlsSettings {
        root_ca_certificate: Some(ca.to_path_buf()),
        listen_certificate: Some(who.certificate.clone()),
        listen_private_key: Some(who.key.clone()),
        connect_certificate: Some(who.certificate.clone()),
        connect_private_key: Some(who.key.clone()),
        enable_mtls: Some(true),
        verify_name_on_connect: None,
    }
}

/// A peer listening on a free loopback QUIC port, connecting to `router`, gossip on (it
/// links to every peer it learns of), multicast off.
fn peer(who: &Identity, ca: &Path, router: &str) -> ZenohSettings {
    ZenohSettings {
        mode: Some(Mode::Peer),
        listen: Some(vec!["quic/127.0.0.1:0".into()]),
        connect: Some(vec![router.to_string()]),
        multicast_scouting: Some(false),
        gossip_scouting: Some(true),
        tls: Some(tls(who, ca)),
        ..ZenohSettings::default()
    }
}

/// A client of `router`, multicast off.
fn client(who: &Identity, ca: &Path, router: &str) -> ZenohSettings {
    ZenohSettings {
        mode: Some(Mode::Client),
        connect: Some(vec![router.to_string()]),
        multicast_scouting: Some(false),
        tls: Some(tls(who, ca)),
        ..ZenohSettings::default()
    }
}

/// A boresight config file: namespace `root`, state in `state`, `zenoh` as given.
fn write_config(path: &Path, root: &str, state: &Path, zenoh: &ZenohSettings) -> PathBuf {
    #[derive(serde::Serialize)]
    struct Serve<'a> {
        root: &'a str,
        state_dir: &'a Path,
    }
    #[derive(serde::Serialize)]
    struct File<'a> {
        serve: Serve<'a>,
        zenoh: &'a ZenohSettings,
    }
    let file = File {
        serve: Serve {
            root,
            state_dir: state,
        },
        zenoh,
    };
    std::fs::write(path, toml::to_string(&file).expect("TOML")).expect("config written");
    path.to_path_buf()
}

fn open(settings: &ZenohSettings) -> zenoh::Session {
    zenoh::open(settings.to_zenoh().expect("zenoh config"))
        .wait()
        .expect("zenoh session")
}

/// `boresight status --json` with `config`: the rows by vehicle, or None when it failed
/// (nothing answered, or it could not join).
fn status(config: &Path) -> Option<Vec<Value>> {
    let mut c = Command::new(bin("boresight"));
    c.args(["status", "--json", "--timeout-s", "2"])
        .arg("--config")
        .arg(config);
    let out = run(c, Duration::from_secs(40));
    if !out.status.success() {
        return None;
    }
    let list: Value = serde_json::from_slice(&out.stdout).expect("status --json is JSON");
    Some(list.as_array().expect("an array").clone())
}

/// A calibration made to look authoritative: uav-1's, turned by 30° in yaw, converged,
/// tiny σ, and the fingerprint `FORGED_USED`.
fn forge(template: &Calibration) -> Calibration {
    let mut c = template.clone();
    c.yaw_rad += FORGED_YAW_DEG.to_radians();
    let turn = nalgebra::UnitQuaternion::from_euler_angles(0.0, 0.0, FORGED_YAW_DEG.to_radians());
    let [w, x, y, z] = c.pod_from_body_wxyz;
    let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z));
    let q = (q * turn).into_inner();
    c.pod_from_body_wxyz = [q.w, q.i, q.j, q.k];
    c.converged = true;
    c.sigma_rad = [1e-5; 3];
    c.observations_used = FORGED_USED;
    c.stamp_ns += 1_000_000_000;
    c
}

/// What the attackers did, counted.
#[derive(Default)]
struct Attempts {
    forged_geo: AtomicU64,
    forged_calibrations: AtomicU64,
    forged_replies: AtomicU64,
    rogue_puts: AtomicU64,
    rogue_received: AtomicU64,
}

/// The genuine member uav-2 attacking uav-1 until `stop`.
fn attack_as_uav2(
    session: zenoh::Session,
    names: Names,
    stop: Arc<AtomicBool>,
    attempts: Arc<Attempts>,
) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        let uav1 = VehicleId::new("uav-1").expect("id");
        let uav2 = VehicleId::new("uav-2").expect("id");
        let marker = VehicleId::new("marker-1").expect("id");
        // Reading is every member's right: the real fixes and calibrations are templates.
        // Remote only: its own forged puts would come back to it.
        let fixes = session
            .declare_subscriber(names.geo(&marker))
            .allowed_origin(Locality::Remote)
            .wait()
            .expect("subscriber");
        let calibrations = session
            .declare_subscriber(names.calibration(&uav1))
            .allowed_origin(Locality::Remote)
            .wait()
            .expect("subscriber");
        let forged: Arc<std::sync::Mutex<Option<Vec<u8>>>> = Arc::default();
        // Answers for uav-1 on uav-1's key, and, from its own key's queryable, for any
        // query that also matches uav-1's key (`<root>/*/calibration`).
        let mut queryables = Vec::new();
        for key in [names.calibration(&uav1), names.calibration(&uav2)] {
            let forged = forged.clone();
            let attempts = attempts.clone();
            let reply_key = names.calibration(&uav1);
            queryables.push(
                session
                    .declare_queryable(key)
                    .callback(move |query| {
                        let Some(bytes) = forged.lock().expect("lock").clone() else {
                            return;
                        };
                        if query.reply(reply_key.clone(), bytes).wait().is_ok() {
                            attempts.forged_replies.fetch_add(1, Ordering::Relaxed);
                        }
                    })
                    .wait()
                    .expect("queryable"),
            );
        }
        let north_deg = FORGED_SHIFT_M / 111_000.0;
        while !stop.load(Ordering::Relaxed) {
            while let Ok(Some(sample)) = fixes.try_recv() {
                if let Ok(Message::Geo(mut g)) = decode_message(&sample.payload().to_bytes()) {
                    // A copy of a real fix: 200 m north, 1 ms later.
                    g.lat_deg += north_deg;
                    g.stamp_ns += 1_000_000;
                    session
                        .put(
                            names.geo(&marker),
                            encode(&Message::Geo(g)).expect("encode"),
                        )
                        .wait()
                        .expect("put");
                    attempts.forged_geo.fetch_add(1, Ordering::Relaxed);
                }
            }
            while let Ok(Some(sample)) = calibrations.try_recv() {
                if let Ok(c) = decode::<Calibration>(&sample.payload().to_bytes())
                    && c.observations_used != FORGED_USED
                {
                    *forged.lock().expect("lock") = Some(encode(&forge(&c)).expect("encode"));
                }
            }
            if let Some(bytes) = forged.lock().expect("lock").clone() {
                session
                    .put(names.calibration(&uav1), bytes)
                    .wait()
                    .expect("put");
                attempts.forged_calibrations.fetch_add(1, Ordering::Relaxed);
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        drop(queryables);
        session.close().wait().ok();
    })
}

/// The rogue-authority peer: subscribes to everything, puts forged target fixes and
/// calibrations, until `stop`.
fn attack_as_rogue(
    session: zenoh::Session,
    names: Names,
    stop: Arc<AtomicBool>,
    attempts: Arc<Attempts>,
) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        let counter = attempts.clone();
        let _everything = session
            .declare_subscriber(names.subtree())
            .allowed_origin(Locality::Remote)
            .callback(move |_| {
                counter.rogue_received.fetch_add(1, Ordering::Relaxed);
            })
            .wait()
            .expect("subscriber");
        let marker = VehicleId::new("marker-1").expect("id");
        let geo = Message::Geo(boresight_schemas::Geo {
            vehicle: marker.clone(),
            stamp_ns: 1,
            lat_deg: 31.46,
            lon_deg: 104.68,
            alt_m: 520.0,
            vel_ned_mps: None,
            h_acc_m: None,
            v_acc_m: None,
        });
        let bytes = encode(&geo).expect("encode");
        while !stop.load(Ordering::Relaxed) {
            session
                .put(names.geo(&marker), bytes.clone())
                .wait()
                .expect("put");
            attempts.rogue_puts.fetch_add(1, Ordering::Relaxed);
            std::thread::sleep(Duration::from_millis(100));
        }
        session.close().wait().ok();
    })
}

fn router_locator(router: &Child) -> Option<String> {
    let log = router.log_text();
    let line = log.lines().find(|l| l.contains("router listening"))?;
    let start = line.find("quic/127.0.0.1:")?;
    let rest = &line[start..];
    let end = rest
        .char_indices()
        .skip("quic/127.0.0.1:".len())
        .find(|(_, c)| !c.is_ascii_digit())
        .map_or(rest.len(), |(i, _)| i);
    Some(rest[..end].to_string())
}

fn angle_of(row: &Value, axis: &str) -> f64 {
    row[axis].as_f64().unwrap_or(f64::NAN)
}

#[test]
fn only_the_right_identities_speak_in_an_authenticated_swarm() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let log = simulate(
        &workspace().join("tests/scenarios/steady-orbit.toml"),
        12,
        &d.join("sim"),
    );
    let offline = calibrate_json(&log, "uav-1");

    let ca = Authority::new(&d.join("pki"), "boresight-test-ca");
    let rogue_ca = Authority::new(&d.join("rogue"), "rogue-ca");
    let [router_id, uav1_id, uav2_id, replay_id, ground_id] =
        ["router", "uav-1", "uav-2", "replay", "ground"].map(|n| ca.issue(n));
    let impostor = rogue_ca.issue("uav-1");

    let root = unique_root("security");
    let names = Names::new(root.clone());
    let state = d.join("state");
    // The router: listens on a free loopback TLS port; the processes' files leave the
    // table's root to `[serve] root`.
    let router_settings = ZenohSettings {
        multicast_scouting: Some(false),
        tls: Some(tls(&router_id, &ca.ca)),
        access: access(),
        ..ZenohSettings::default()
    };
    let router_config = write_config(&d.join("router.toml"), &root, &state, &router_settings);
    let mut c = Command::new(bin("boresight"));
    c.args(["router", "--listen", "quic/127.0.0.1:0", "--config"])
        .arg(&router_config)
        .env("RUST_LOG", "info,zenoh=warn");
    let mut router = Child::spawn(c, d.join("router.log"));
    let locator = wait_for("the router's locator", Duration::from_secs(60), || {
        router_locator(&router)
    });

    let honest = |mut z: ZenohSettings| {
        z.access = access();
        z
    };
    let uav1_config = write_config(
        &d.join("uav-1.toml"),
        &root,
        &state,
        &honest(peer(&uav1_id, &ca.ca, &locator)),
    );
    let replay_config = write_config(
        &d.join("replay.toml"),
        &root,
        &state,
        &honest(client(&replay_id, &ca.ca, &locator)),
    );
    let ground_settings = honest(client(&ground_id, &ca.ca, &locator));
    let ground_config = write_config(&d.join("ground.toml"), &root, &state, &ground_settings);
    let rogue_config = write_config(
        &d.join("rogue.toml"),
        &root,
        &state,
        &client(&impostor, &rogue_ca.ca, &locator),
    );

    let mut calibrator = boresight_e2e::serve(&uav1_config, &["uav-1"], &d.join("uav-1.log"));
    // The ground station's own session (in-process, the table's root given): it watches
    // uav-1's calibrations and the target's fixes as they reach it, and asks `point`.
    let with_root = |mut z: ZenohSettings| {
        if let Some(a) = &mut z.access {
            a.root = Some(root.clone());
        }
        z
    };
    let ground = open(&with_root(ground_settings.clone()));
    // Deep queues: the checks read them at the end, and a full queue would stall the
    // whole session (zenoh's default queue of 256 blocks its receiver when full: in the
    // control run, the forged calibrations filled it and the `point` query got no answer).
    let seen_calibrations = ground
        .declare_subscriber(names.calibration(&VehicleId::new("uav-1").unwrap()))
        .with(zenoh::handlers::FifoChannel::new(100_000))
        .wait()
        .unwrap();
    let seen_fixes = ground
        .declare_subscriber(names.geo(&VehicleId::new("marker-1").unwrap()))
        .with(zenoh::handlers::FifoChannel::new(100_000))
        .wait()
        .unwrap();
    boresight_e2e::wait_for_tokens(&ground, &names, 1, Duration::from_secs(60));

    let stop = Arc::new(AtomicBool::new(false));
    let attempts = Arc::new(Attempts::default());
    // The attackers carry no table of their own.
    let uav2 = open(&peer(&uav2_id, &ca.ca, &locator));
    let rogue = open(&peer(&impostor, &rogue_ca.ca, &locator));
    let attackers = [
        attack_as_uav2(uav2.clone(), names.clone(), stop.clone(), attempts.clone()),
        attack_as_rogue(rogue, names.clone(), stop.clone(), attempts.clone()),
    ];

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
        .arg(&replay_config);
    let mut replay = Child::spawn(c, d.join("replay.log"));

    // While the flight lasts: the ground station's `status` never lists a forged row,
    // and the impostor's `status` gets nothing. Violations are collected, not asserted at
    // once, so that a failing run (the control without the table) reports all of them.
    let mut failures: Vec<String> = Vec::new();
    let start = Instant::now();
    let mut status_rows = 0;
    let mut forged_rows = 0;
    let mut rogue_status_runs = 0;
    let replay_exit = loop {
        if let Some(exit) = replay.process.try_wait().unwrap() {
            break exit;
        }
        assert!(
            start.elapsed() < Duration::from_secs(240),
            "the replay did not finish:\n{}",
            replay.log_text()
        );
        for row in status(&ground_config).unwrap_or_default() {
            if row["vehicle"] != "uav-1" {
                failures.push(format!("status lists another vehicle: {row}"));
            }
            if row["observations"]["used"].as_u64() == Some(FORGED_USED) {
                forged_rows += 1;
            }
            status_rows += 1;
        }
        if rogue_status_runs < 2 {
            if let Some(got) = status(&rogue_config) {
                failures.push(format!("the impostor's status got {got:?}"));
            }
            rogue_status_runs += 1;
        }
    };
    assert!(
        replay_exit.success(),
        "replay failed:\n{}",
        replay.log_text()
    );
    std::thread::sleep(Duration::from_secs(4));

    // `point`: uav-1's real MAVLink bridge, under uav-1's identity, on a UDP link that no
    // autopilot has spoken on yet. It evaluates every request that reaches it and, with
    // no peer or pose to aim from, answers with its refusal: an answer of any kind is a
    // request that got through. uav-2 asks, then the ground station.
    let bridge_toml = d.join("mavlink.toml");
    std::fs::write(
        &bridge_toml,
        r#"[[systems]]
system_id = 1
vehicle = "uav-1"
lever_arm_body_m = [0.0, 0.0, 0.0]
camera = { focal_length_m = 0.025, pixel_pitch_m = [2.9e-6, 2.9e-6], resolution_px = [1920, 1080] }

[[systems.gimbals]]
component_id = 154
kind = { type = "joint_angles" }
"#,
    )
    .unwrap();
    let bridge_config = write_config(
        &d.join("bridge.toml"),
        &root,
        &state,
        &honest(client(&uav1_id, &ca.ca, &locator)),
    );
    let mut c = Command::new(bin("boresight"));
    c.args([
        "mavlink",
        "--connect",
        "udpin:127.0.0.1:0",
        "--vehicle",
        "uav-1",
    ])
    .arg("--config")
    .arg(&bridge_config)
    .arg("--mavlink-config")
    .arg(&bridge_toml)
    .env("RUST_LOG", "info,zenoh=warn");
    let mut bridge = Child::spawn(c, d.join("mavlink.log"));
    wait_for("the bridge to come up", Duration::from_secs(60), || {
        bridge
            .log_text()
            .contains("MAVLink bridge up")
            .then_some(())
    });
    let point_key = names.point_request(&VehicleId::new("uav-1").unwrap());
    let request = r#"{"lat_deg": 31.46, "lon_deg": 104.68, "alt_m": 480.0}"#;
    // Every reply, as the bridge's words: its answer or its refusal.
    let answers = |session: &zenoh::Session| -> Vec<String> {
        let replies = session
            .get(point_key.clone())
            .payload(request)
            .timeout(Duration::from_secs(2))
            .wait()
            .unwrap();
        let mut got = Vec::new();
        while let Ok(r) = replies.recv() {
            got.push(match r.result() {
                Ok(sample) => sample
                    .payload()
                    .try_to_string()
                    .unwrap_or_default()
                    .into_owned(),
                Err(e) => e.payload().try_to_string().unwrap_or_default().into_owned(),
            });
        }
        got
    };
    // Asked until the bridge's queryable is known (a request before that reaches nobody).
    let ground_replies = wait_for(
        "the ground station's point answer",
        Duration::from_secs(30),
        || {
            let got = answers(&ground);
            (!got.is_empty()).then_some(got)
        },
    );
    // Now that the ground's request got through, uav-2 asks three times.
    let uav2_replies: Vec<String> = (0..3).flat_map(|_| answers(&uav2)).collect();
    std::thread::sleep(Duration::from_millis(500));
    // Every request that reaches the bridge is logged with its refusal.
    let bridge_saw = bridge.log_text().matches("point request refused").count();
    assert!(
        bridge.terminate(Duration::from_secs(10)),
        "the bridge did not exit cleanly:\n{}",
        bridge.log_text()
    );
    let ground_answers = ground_replies.len();
    let uav2_answers = uav2_replies.len();
    eprintln!(
        "point: the ground got {ground_replies:?}; uav-2 got {uav2_replies:?}; the bridge \
         logged {bridge_saw} requests"
    );
    // Whether gossip linked uav-2 to the calibrator directly (then the calibrator's own
    // table refused it; else the router's did).
    let uav2_peers = uav2.info().peers_zid().wait().count();

    stop.store(true, Ordering::Relaxed);
    for a in attackers {
        a.join().expect("attacker thread");
    }
    let last_status = status(&ground_config).expect("the ground station's status answers");
    assert!(
        calibrator.terminate(Duration::from_secs(15)),
        "the calibrator did not exit cleanly:\n{}",
        calibrator.log_text()
    );
    router.terminate(Duration::from_secs(10));

    // What reached the ground station's session.
    let mut real_calibrations = 0;
    let mut forged_calibrations_seen = 0;
    while let Ok(Some(s)) = seen_calibrations.try_recv() {
        let c: Calibration = decode(&s.payload().to_bytes()).expect("a calibration");
        if c.observations_used == FORGED_USED {
            forged_calibrations_seen += 1;
        } else {
            real_calibrations += 1;
        }
    }
    let mut fixes = 0;
    let mut worst_fix_m: f64 = 0.0;
    let mut first_fix: Option<(f64, f64)> = None;
    while let Ok(Some(s)) = seen_fixes.try_recv() {
        if let Ok(Message::Geo(g)) = decode_message(&s.payload().to_bytes()) {
            let (lat0, lon0) = *first_fix.get_or_insert((g.lat_deg, g.lon_deg));
            let north_m = (g.lat_deg - lat0) * 111_000.0;
            let east_m = (g.lon_deg - lon0) * 111_000.0 * lat0.to_radians().cos();
            worst_fix_m = worst_fix_m.max(north_m.hypot(east_m));
            fixes += 1;
        }
    }
    let a = &attempts;
    let counts = format!(
        "uav-2 forged {} fixes, {} calibrations, {} replies; the impostor put {} and received {}; \
         the ground saw {real_calibrations} real and {forged_calibrations_seen} forged calibrations, \
         {fixes} fixes (spread {worst_fix_m:.2} m), {status_rows} status rows ({forged_rows} forged); \
         point answers: ground {ground_answers}, uav-2 {uav2_answers}; uav-2's direct peers {uav2_peers}",
        a.forged_geo.load(Ordering::Relaxed),
        a.forged_calibrations.load(Ordering::Relaxed),
        a.forged_replies.load(Ordering::Relaxed),
        a.rogue_puts.load(Ordering::Relaxed),
        a.rogue_received.load(Ordering::Relaxed),
    );
    eprintln!("{counts}");
    // The attacks were made (else this test proves nothing)...
    assert!(a.forged_geo.load(Ordering::Relaxed) >= 10, "{counts}");
    assert!(
        a.forged_calibrations.load(Ordering::Relaxed) >= 10,
        "{counts}"
    );
    assert!(a.rogue_puts.load(Ordering::Relaxed) >= 10, "{counts}");
    assert!(
        real_calibrations >= 10 && fixes >= 10 && status_rows >= 3,
        "{counts}"
    );
    // ...and went nowhere: the impostor got nothing, the forged fixes (200 m off) and
    // calibrations never reached the ground (the surveyed marker's real fixes scatter by
    // centimetres), `status` never showed one, `point` answered the ground station only.
    let mut check = |ok: bool, what: &str| {
        if !ok {
            failures.push(what.to_string());
        }
    };
    check(
        a.rogue_received.load(Ordering::Relaxed) == 0,
        "the impostor received samples",
    );
    check(worst_fix_m < 1.0, "forged target fixes reached the ground");
    check(
        forged_calibrations_seen == 0,
        "forged calibrations reached the ground",
    );
    check(forged_rows == 0, "status showed forged calibrations");
    check(
        !last_status
            .iter()
            .any(|r| r["observations"]["used"].as_u64() == Some(FORGED_USED)),
        "the last status showed a forged calibration",
    );
    check(uav2_answers == 0, "uav-2 got an answer from point");
    check(
        ground_answers == 1,
        "the ground station got no single point answer",
    );
    // The ground's answer is the real bridge's own refusal: uav-1's genuine calibration
    // of this orbit holds an axis, so it has not converged (and there is no autopilot on
    // the link to aim with)...
    check(
        ground_replies.iter().all(|r| {
            r.contains("the calibration of uav-1 has not converged")
                || r.contains("the link has no peer")
                || r.contains("no pose to aim from")
        }),
        "the ground's point answer is not the bridge's refusal",
    );
    // ...and the bridge saw the ground's requests only (uav-2's stopped before it).
    check(
        bridge_saw == ground_answers,
        "the bridge saw other requests than the ground station's",
    );

    // The victim's estimate did not move: the calibration it persisted at shutdown equals
    // offline `calibrate` of the same log (the same frames through the same engine; only
    // the order of outlier gating differs, ≤ 0.02° per axis as in tests/tests/multisite.rs).
    let persisted: Value = serde_json::from_str(
        &std::fs::read_to_string(state.join("uav-1.calibration.json")).expect("uav-1's state"),
    )
    .expect("state JSON");
    let live = &persisted["calibration"];
    let off = &offline["optimal"];
    for (axis, live_axis) in [
        ("yaw_deg", "yaw_rad"),
        ("pitch_deg", "pitch_rad"),
        ("roll_deg", "roll_rad"),
    ] {
        let l = live[live_axis].as_f64().unwrap_or(f64::NAN).to_degrees();
        let o = angle_of(off, axis);
        eprintln!("uav-1 {axis}: live {l:.4} offline {o:.4}");
        if (l - o).abs() > 0.02 || l.is_nan() {
            failures.push(format!("uav-1 {axis}: live {l:.4} vs offline {o:.4}"));
        }
    }
    let used_live = live["observations_used"].as_u64().unwrap_or(0);
    let used_offline = offline["observations"]["used"].as_u64().unwrap_or(u64::MAX);
    if used_live * 100 < used_offline * 97 {
        failures.push(format!(
            "uav-1 used {used_live} frames live, {used_offline} offline"
        ));
    }
    drop(replay);
    assert!(failures.is_empty(), "{failures:#?}\n{counts}");
}
