//! `boresight serve --vehicle ID`: the per-vehicle calibrator daemon.
//!
//! Thin by design: iceoryx2 brings the vehicle's own streams, zenoh brings the tracked
//! peers' GNSS and carries the calibration out; everything in between is the engine's
//! [`OnlineCalibrator`], the same code `calibrate` runs.
//!
//! ```text
//! iceoryx2 thread ──Own(msg)──┐
//! zenoh geo subs ──Peer(..)───┼─▶ event loop ─▶ OnlineCalibrator ─▶ solve tick ─▶ zenoh put calibration/status
//! zenoh liveliness ─Alive(..)─┘                                                └▶ state file (write-then-rename)
//! ```

use std::collections::{BTreeMap, BTreeSet};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context;
use boresight_engine::online::OnlineCalibrator;
use boresight_schemas::wire::{decode_message, encode};
use boresight_schemas::{Calibration, Message, Status, VehicleId};
use boresight_transport::names::Names;
use boresight_transport::shm;
use tokio::sync::{mpsc, watch};
use zenoh::Wait;
use zenoh::sample::SampleKind;

use crate::config::Config;
use crate::persist;

/// Turns zenoh's boxed error into anyhow with context.
pub(crate) trait ZenohContext<T> {
    fn zctx(self, what: &str) -> anyhow::Result<T>;
}

impl<T> ZenohContext<T> for zenoh::Result<T> {
    fn zctx(self, what: &str) -> anyhow::Result<T> {
        self.map_err(|e| anyhow::anyhow!("{what}: {e}"))
    }
}

enum Event {
    /// A message from the vehicle's own iceoryx2 streams.
    Own(Message),
    /// A sample on the vehicle's own streams that did not convert or validate.
    OwnBad(String),
    /// A payload on a target's geo key.
    Peer { key: String, bytes: Vec<u8> },
    /// A liveliness token appeared or went away.
    Alive { vehicle: VehicleId, alive: bool },
}

struct TargetState {
    _subscriber: zenoh::pubsub::Subscriber<()>,
    last_named: Instant,
    last_fix: Option<Instant>,
    alive: Option<bool>,
}

/// Counters reported in the status.
#[derive(Default)]
struct Counters {
    own_messages: u64,
    peer_fixes: u64,
    bad_payloads: u64,
}

/// Runs the calibrator of `vehicle` until `shutdown` turns true.
pub async fn run(
    vehicle: VehicleId,
    config: Config,
    mut shutdown: watch::Receiver<bool>,
) -> anyhow::Result<()> {
    let names = config.names();
    let state_path = persist::state_path(&config.serve.state_dir, &vehicle);
    let prior = config.prior.to_prior();
    let mut calibrator = match persist::load(&state_path, &vehicle) {
        Ok(Some(state)) => {
            let used = state.segment_used();
            tracing::info!(%vehicle, path = %state_path.display(), used, "resuming from the persisted calibration");
            OnlineCalibrator::resume(state, config.online(), prior)
        }
        Ok(None) => OnlineCalibrator::new(vehicle.clone(), config.online(), prior),
        Err(e) => {
            tracing::warn!(%vehicle, "ignoring the persisted state: {e:#}");
            OnlineCalibrator::new(vehicle.clone(), config.online(), prior)
        }
    };

    let (tx, mut rx) = mpsc::channel::<Event>(65_536);
    let dropped = Arc::new(AtomicU64::new(0));

    let zconfig = config.zenoh.to_zenoh().context("zenoh configuration")?;
    let session = zenoh::open(zconfig)
        .await
        .zctx("cannot open the zenoh session")?;
    let _token = session
        .liveliness()
        .declare_token(names.alive(&vehicle))
        .await
        .zctx("liveliness token")?;
    let calibration_pub = session
        .declare_publisher(names.calibration(&vehicle))
        .await
        .zctx("calibration publisher")?;
    let status_pub = session
        .declare_publisher(names.status(&vehicle))
        .await
        .zctx("status publisher")?;
    let geo_pub = session
        .declare_publisher(names.geo(&vehicle))
        .await
        .zctx("geo publisher")?;
    let latest: Arc<Mutex<Option<Vec<u8>>>> = Arc::new(Mutex::new(None));
    let _queryable = {
        let latest = latest.clone();
        session
            .declare_queryable(names.calibration(&vehicle))
            .callback(move |query| {
                let bytes = latest.lock().ok().and_then(|l| l.clone());
                if let Some(bytes) = bytes {
                    let key = query.key_expr().clone();
                    if let Err(e) = query.reply(key, bytes).wait() {
                        tracing::warn!("cannot answer a calibration query: {e}");
                    }
                }
            })
            .await
            .zctx("calibration queryable")?
    };
    let _alive_sub = {
        let tx = tx.clone();
        let dropped = dropped.clone();
        let names = names.clone();
        session
            .liveliness()
            .declare_subscriber(names.all_alive())
            .history(true)
            .callback(move |sample| {
                if let Some(v) = names.vehicle_of(sample.key_expr().as_str()) {
                    let alive = sample.kind() == SampleKind::Put;
                    if tx.try_send(Event::Alive { vehicle: v, alive }).is_err() {
                        dropped.fetch_add(1, Ordering::Relaxed);
                    }
                }
            })
            .await
            .zctx("liveliness subscriber")?
    };

    let stop_shm = Arc::new(AtomicBool::new(false));
    let shm_thread = spawn_own_streams(
        &names,
        &vehicle,
        config.serve.poll_ms,
        tx.clone(),
        stop_shm.clone(),
    )?;

    let mut targets: BTreeMap<VehicleId, TargetState> = BTreeMap::new();
    let mut lost: BTreeSet<VehicleId> = BTreeSet::new();
    let mut counters = Counters::default();
    let mut last_own = Instant::now();
    let mut was_converged = false;
    let mut was_changed = false;
    let mut tick = tokio::time::interval(Duration::from_secs_f64(
        1.0 / config.serve.solve_hz.max(1.0),
    ));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    tracing::info!(%vehicle, root = names.root(), "calibrator running");

    loop {
        tokio::select! {
            changed = shutdown.changed() => {
                if changed.is_err() || *shutdown.borrow() {
                    break;
                }
            }
            event = rx.recv() => {
                let Some(event) = event else { break };
                let mut batch = vec![event];
                while let Ok(more) = rx.try_recv() {
                    batch.push(more);
                    if batch.len() >= 4096 {
                        break;
                    }
                }
                for event in batch {
                    match event {
                        Event::Own(message) => {
                            counters.own_messages += 1;
                            last_own = Instant::now();
                            if let Message::Geo(_) = &message
                                && config.serve.share_own_geo
                            {
                                match encode(&message) {
                                    Ok(bytes) => geo_pub.put(bytes).await.zctx("publishing own geo")?,
                                    Err(e) => tracing::warn!("cannot encode own geo: {e}"),
                                }
                            }
                            if let Message::Track(t) = &message {
                                follow(&session, &names, &mut targets, &t.target, &tx, &dropped).await?;
                            }
                            calibrator.push(&message);
                        }
                        Event::OwnBad(reason) => {
                            counters.bad_payloads += 1;
                            tracing::debug!(%vehicle, "bad own-stream sample: {reason}");
                        }
                        Event::Peer { key, bytes } => {
                            match peer_geo(&names, &key, &bytes) {
                                Ok(message) => {
                                    counters.peer_fixes += 1;
                                    if let Some(t) = targets.get_mut(message.vehicle()) {
                                        t.last_fix = Some(Instant::now());
                                    }
                                    calibrator.push(&message);
                                }
                                Err(reason) => {
                                    counters.bad_payloads += 1;
                                    tracing::debug!(%vehicle, key, "bad payload: {reason}");
                                }
                            }
                        }
                        Event::Alive { vehicle: v, alive } => {
                            if let Some(t) = targets.get_mut(&v) {
                                t.alive = Some(alive);
                            }
                        }
                    }
                }
                calibrator.process();
            }
            _ = tick.tick() => {
                calibrator.process();
                if last_own.elapsed().as_secs_f64() > config.online.frame_wait_s && calibrator.pending() > 0 {
                    // The streams stopped (end of a flight or a replay): what is queued will
                    // get no later samples; align it now.
                    calibrator.flush();
                }
                let calibration = calibrator.solve();
                if let Some(cal) = &calibration {
                    publish_calibration(cal, &calibration_pub, &latest).await?;
                    if cal.converged && !was_converged {
                        tracing::info!(%vehicle, yaw_deg = cal.yaw_rad.to_degrees(), pitch_deg = cal.pitch_rad.to_degrees(),
                            roll_deg = cal.roll_rad.to_degrees(), used = cal.observations_used, "converged: calibration usable");
                    }
                    if cal.change_detected && !was_changed {
                        tracing::warn!(%vehicle, "fresh data disagree with the persisted calibration by more than {}σ: the pod moved; recalibrating from fresh data", config.online.change_gate_sigma);
                    }
                    was_converged = cal.converged;
                    was_changed = cal.change_detected;
                }
                if let Err(e) = persist::save(&state_path, &calibrator.snapshot(calibration.clone())) {
                    tracing::warn!(%vehicle, "cannot persist the calibration: {e:#}");
                }
                update_targets(&vehicle, &mut targets, &mut lost, &config);
                let status = status_of(&calibrator, &vehicle, &targets, &lost, &counters, dropped.load(Ordering::Relaxed));
                match encode(&status) {
                    Ok(bytes) => status_pub.put(bytes).await.zctx("publishing status")?,
                    Err(e) => tracing::warn!("cannot encode status: {e}"),
                }
            }
        }
    }

    stop_shm.store(true, Ordering::Relaxed);
    calibrator.flush();
    let calibration = calibrator.solve();
    if let Some(cal) = &calibration {
        publish_calibration(cal, &calibration_pub, &latest).await?;
    }
    persist::save(&state_path, &calibrator.snapshot(calibration))
        .context("persisting at shutdown")?;
    drop(targets);
    if shm_thread.join().is_err() {
        tracing::warn!(%vehicle, "the iceoryx2 thread panicked");
    }
    session.close().await.zctx("closing the zenoh session")?;
    tracing::info!(%vehicle, "calibrator stopped");
    Ok(())
}

fn peer_geo(names: &Names, key: &str, bytes: &[u8]) -> Result<Message, String> {
    let message = decode_message(bytes).map_err(|e| e.to_string())?;
    let from = names.vehicle_of(key).ok_or("key names no vehicle")?;
    match &message {
        Message::Geo(g) if g.vehicle == from => Ok(message),
        Message::Geo(g) => Err(format!("geo of {} published on {key}", g.vehicle)),
        other => Err(format!("{} message on a geo key", other.kind().as_str())),
    }
}

async fn follow(
    session: &zenoh::Session,
    names: &Names,
    targets: &mut BTreeMap<VehicleId, TargetState>,
    target: &VehicleId,
    tx: &mpsc::Sender<Event>,
    dropped: &Arc<AtomicU64>,
) -> anyhow::Result<()> {
    if let Some(t) = targets.get_mut(target) {
        t.last_named = Instant::now();
        return Ok(());
    }
    let tx = tx.clone();
    let dropped = dropped.clone();
    let subscriber = session
        .declare_subscriber(names.geo(target))
        .callback(move |sample| {
            let event = Event::Peer {
                key: sample.key_expr().as_str().to_owned(),
                bytes: sample.payload().to_bytes().into_owned(),
            };
            if tx.try_send(event).is_err() {
                dropped.fetch_add(1, Ordering::Relaxed);
            }
        })
        .await
        .zctx("target geo subscriber")?;
    tracing::info!(%target, "following a new target");
    targets.insert(
        target.clone(),
        TargetState {
            _subscriber: subscriber,
            last_named: Instant::now(),
            last_fix: None,
            alive: None,
        },
    );
    Ok(())
}

fn update_targets(
    vehicle: &VehicleId,
    targets: &mut BTreeMap<VehicleId, TargetState>,
    lost: &mut BTreeSet<VehicleId>,
    config: &Config,
) {
    let idle = Duration::from_secs_f64(config.serve.target_idle_s);
    let silence = Duration::from_secs_f64(config.serve.target_silence_s);
    targets.retain(|target, t| {
        let keep = t.last_named.elapsed() < idle;
        if !keep {
            tracing::info!(%vehicle, %target, "no longer tracked: geo subscription dropped");
        }
        keep
    });
    for (target, t) in targets.iter() {
        let silent =
            t.last_fix.is_none_or(|f| f.elapsed() > silence) && t.last_named.elapsed() > silence;
        let is_lost = t.alive == Some(false) || silent;
        if is_lost && lost.insert(target.clone()) {
            tracing::warn!(%vehicle, %target, "target lost (liveliness gone or geo silent); keeping the estimate");
        } else if !is_lost && lost.remove(target) {
            tracing::info!(%vehicle, %target, "target back");
        }
    }
    lost.retain(|t| targets.contains_key(t));
}

async fn publish_calibration(
    cal: &Calibration,
    publisher: &zenoh::pubsub::Publisher<'_>,
    latest: &Mutex<Option<Vec<u8>>>,
) -> anyhow::Result<()> {
    let bytes = encode(cal).context("encoding the calibration")?;
    if let Ok(mut l) = latest.lock() {
        *l = Some(bytes.clone());
    }
    publisher
        .put(bytes)
        .await
        .zctx("publishing the calibration")
}

fn status_of(
    calibrator: &OnlineCalibrator,
    vehicle: &VehicleId,
    targets: &BTreeMap<VehicleId, TargetState>,
    lost: &BTreeSet<VehicleId>,
    counters: &Counters,
    dropped: u64,
) -> Status {
    let mut rejected: Vec<(String, u64)> = calibrator
        .rejected()
        .iter()
        .map(|(k, v)| (k.clone(), *v))
        .collect();
    if dropped > 0 {
        rejected.push(("dropped_events".into(), dropped));
    }
    Status {
        vehicle: vehicle.clone(),
        stamp_ns: wall_ns(),
        current_target: calibrator.current_target().cloned(),
        subscribed_targets: targets.keys().cloned().collect(),
        lost_targets: lost.iter().cloned().collect(),
        own_messages: counters.own_messages,
        peer_fixes: counters.peer_fixes,
        bad_payloads: counters.bad_payloads,
        rejected,
    }
}

/// Wall-clock time, ns since the Unix epoch.
pub(crate) fn wall_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

/// The iceoryx2 side lives on its own thread: its ports are not `Send`.
fn spawn_own_streams(
    names: &Names,
    vehicle: &VehicleId,
    poll_ms: u64,
    tx: mpsc::Sender<Event>,
    stop: Arc<AtomicBool>,
) -> anyhow::Result<std::thread::JoinHandle<()>> {
    let (ready_tx, ready_rx) = std::sync::mpsc::channel::<Result<(), String>>();
    let names = names.clone();
    let vehicle = vehicle.clone();
    let handle = std::thread::Builder::new()
        .name(format!("shm-{vehicle}"))
        .spawn(move || {
            let cleaned = shm::cleanup_dead_nodes();
            if cleaned > 0 {
                tracing::info!(cleaned, "removed resources of dead iceoryx2 nodes");
            }
            let opened = shm::node(&format!("boresight-serve-{vehicle}")).and_then(|node| {
                shm::OwnSubscriber::new(&node, &names, &vehicle).map(|s| (node, s))
            });
            let (_node, subscriber) = match opened {
                Ok(pair) => {
                    let _ = ready_tx.send(Ok(()));
                    pair
                }
                Err(e) => {
                    let _ = ready_tx.send(Err(e.to_string()));
                    return;
                }
            };
            let period = Duration::from_millis(poll_ms.max(1));
            while !stop.load(Ordering::Relaxed) {
                let drained = subscriber.drain(|m| {
                    let event = match m {
                        Ok(message) => Event::Own(message),
                        Err(e) => Event::OwnBad(e.to_string()),
                    };
                    // Blocking here is back-pressure on our own reader, never on a producer:
                    // iceoryx2's safe overflow keeps publishers wait-free.
                    let _ = tx.blocking_send(event);
                });
                if let Err(e) = drained {
                    tracing::warn!("iceoryx2 receive failed: {e}");
                }
                std::thread::sleep(period);
            }
        })?;
    match ready_rx.recv_timeout(Duration::from_secs(10)) {
        Ok(Ok(())) => Ok(handle),
        Ok(Err(e)) => anyhow::bail!("cannot open the own-stream services: {e}"),
        Err(_) => anyhow::bail!("the iceoryx2 thread did not start within 10 s"),
    }
}
