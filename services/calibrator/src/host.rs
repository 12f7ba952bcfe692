//! A calibrator host: the calibrators of many vehicles in one process, sharing one zenoh
//! session, one iceoryx2 node (on one receiving thread) and one tokio runtime. Each
//! hosted vehicle keeps everything a lone calibrator has — its own state file, liveliness
//! token, queryable, publishers, target following, lost-target and change detection —
//! and gives the same calibration from the same messages (the engine's result does not
//! depend on when it is solved).
//!
//! Every vehicle's geo is received (one wildcard subscription) and its last few seconds
//! kept: when a tracker names a new target, the fixes from just before its first frame
//! are already here. Subscribing only then would lose the fix that brackets the first
//! frames, and how many frames depended on how fast the subscription came up — the same
//! flight would then calibrate differently in two runs.
//!
//! ```text
//! iceoryx2 thread (WaitSet: wake on data) ──Own(batch)──┐
//! zenoh <root>/*/geo (one subscriber, recent fixes kept) ┼─▶ event loop ─▶ VehicleCalibrator × N
//! zenoh liveliness (one subscriber) ──Presence(..)──────┘        │ solve tick (solve_hz)
//!                                                                ├─▶ zenoh put calibration / status, queryables
//!                                                                └─▶ persistence thread (state files)
//! ```

use std::collections::{BTreeSet, HashMap, VecDeque};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use boresight_schemas::{Calibration, Message, Status, VehicleId};
use boresight_transport::bus::{Answering, Bus, BusError, Every, Latest, Presence, TypedPublisher};
use boresight_transport::shm::{self, Batch, Inputs, ReceiveOptions, ShmError, StreamEvent};
use tokio::sync::{mpsc, watch};

use crate::persist::Persister;
use crate::settings::{HostConfig, InputShape};
use crate::vehicle::VehicleCalibrator;

/// Why a host could not run.
#[derive(Debug, thiserror::Error)]
pub enum HostError {
    /// zenoh failed.
    #[error(transparent)]
    Bus(#[from] BusError),
    /// iceoryx2 failed.
    #[error("the own-stream services")]
    Shm(#[from] ShmError),
    /// Nothing to calibrate.
    #[error(
        "no vehicle to calibrate: name one with --vehicle or [serve] vehicles (or take the fleet services, inputs = \"fleet\", to calibrate every vehicle that appears)"
    )]
    NoVehicles,
    /// The receiving thread did not come up.
    #[error("the iceoryx2 thread did not start within {0:?}")]
    ShmTimeout(Duration),
    /// A thread could not be started.
    #[error("cannot start a thread")]
    Thread(#[source] Box<dyn std::error::Error + Send + Sync>),
    /// The ROS 2 publisher (`[ros2] enabled`) could not declare its topics.
    #[error(transparent)]
    Ros2(#[from] boresight_ros2::Ros2Error),
}

/// What a host did, when it stops.
#[derive(Clone, Debug, Default)]
pub struct HostReport {
    /// Vehicles calibrated.
    pub vehicles: usize,
    /// Own-stream samples received.
    pub own_messages: u64,
    /// Events lost because the event loop was behind.
    pub dropped_events: u64,
    /// State files that could not be written.
    pub persist_failures: u64,
}

enum Event {
    Own(Batch),
    Geo(Message),
    Presence(VehicleId, bool),
}

struct Slot {
    calibrator: VehicleCalibrator,
    calibration_pub: TypedPublisher<Calibration>,
    status_pub: TypedPublisher<Status>,
    geo_pub: TypedPublisher<Message>,
    latest: Latest,
    persisted_at: Option<Instant>,
    /// The newest calibration and status published, and the lever arm of the vehicle's
    /// own mount stream: what ROS 2 is told.
    last_calibration: Option<Calibration>,
    last_status: Option<Status>,
    lever_arm_body_m: nalgebra::Vector3<f64>,
    _answering: Answering,
    _presence: Presence,
    touched: bool,
}

/// Recent fixes of one vehicle, and who follows it.
#[derive(Default)]
struct Known {
    recent: VecDeque<(Instant, Message)>,
    followers: BTreeSet<usize>,
}

/// Fixes are kept this long for calibrators that start following a target: longer than
/// the largest gap a target fix may bracket (`max_target_geo_gap_s`, 2.5 s).
const RECENT: Duration = Duration::from_secs(4);
/// At most this many fixes per vehicle (10 Hz for 4 s, and then some).
const RECENT_MAX: usize = 64;

/// Touched calibrators are processed at most this often: a fleet's producers wake the
/// host a hundred times a second, and each wake is a frame or two per vehicle; each
/// processing also prunes the histories, so fewer, larger rounds cost less. Solves run
/// at `solve_hz` (2 Hz), so a frame waiting 50 ms more changes nothing a user sees. What waits is processed by the next
/// wake after this, or by the solve tick.
const PROCESS_EVERY: Duration = Duration::from_millis(50);

/// A fix equal to the one before it, this soon after, is the same put twice.
const REPEAT: Duration = Duration::from_millis(100);

/// Longest the receiving thread may take to open its ports.
const SHM_START: Duration = Duration::from_secs(20);
/// Events queued between the transports' callbacks and the event loop.
const QUEUE: usize = 65_536;
/// Vehicle keys whose bad geo is counted between two ticks (garbage on ever new keys
/// is not counted beyond, rather than growing the map).
const BAD_GEO_KEYS: usize = 4_096;

/// Looked up for every message: foldhash is several times cheaper than SipHash on short
/// keys, and still seeded afresh in every process.
type IdMap<V> = HashMap<VehicleId, V, foldhash::fast::RandomState>;

struct Loop {
    config: HostConfig,
    bus: Bus,
    dropped: Arc<AtomicU64>,
    slots: Vec<Slot>,
    index: IdMap<usize>,
    known: IdMap<Known>,
    adopt: bool,
    persister: Persister,
    own_messages: u64,
    /// Slots with new messages since the last `process_touched`, each once.
    touched: Vec<usize>,
    /// Every vehicle's geo (`None` only while starting).
    geo_in: Option<Every<Message>>,
    /// Bad geo payloads per vehicle key since the last tick, counted on zenoh's thread.
    bad_geo: Arc<Mutex<IdMap<u64>>>,
    processed_at: Instant,
    /// `[ros2] enabled`: the converged mounts on `/tf_static`, every vehicle on
    /// `/diagnostics`, over this host's own zenoh session (docs/INTEGRATION.md).
    ros2: Option<boresight_ros2::Ros2Publisher>,
    ros2_diagnostics_at: Option<Instant>,
}

/// Runs the calibrators of `vehicles` (plus `[serve] vehicles`; with fleet inputs and
/// none named, of every vehicle that appears) until `shutdown` turns true.
pub async fn run(
    config: HostConfig,
    vehicles: Vec<VehicleId>,
    mut shutdown: watch::Receiver<bool>,
) -> Result<HostReport, HostError> {
    let mut wanted: Vec<VehicleId> = vehicles;
    wanted.extend(config.serve.vehicles.iter().cloned());
    wanted.sort();
    wanted.dedup();
    let adopt = config.serve.inputs == InputShape::Fleet && wanted.is_empty();
    if wanted.is_empty() && !adopt {
        return Err(HostError::NoVehicles);
    }
    let names = config.serve.names();
    let bus = Bus::open(&config.zenoh, names.clone()).await?;
    let (tx, mut rx) = mpsc::channel::<Event>(QUEUE);
    let dropped = Arc::new(AtomicU64::new(0));
    let persister = Persister::start().map_err(|e| HostError::Thread(e.into()))?;
    let mut host = Loop {
        config: config.clone(),
        bus: bus.clone(),
        dropped: dropped.clone(),
        slots: Vec::new(),
        index: IdMap::default(),
        known: IdMap::default(),
        adopt,
        persister,
        own_messages: 0,
        touched: Vec::new(),
        geo_in: None,
        bad_geo: Arc::default(),
        processed_at: Instant::now(),
        ros2: None,
        ros2_diagnostics_at: None,
    };
    if config.ros2.enabled {
        let publisher = boresight_ros2::Ros2Publisher::new(
            bus.session(),
            boresight_ros2::Ros2Config::from(&config.ros2),
        )
        .await?;
        tracing::info!(
            domain_id = config.ros2.domain_id,
            "publishing to ROS 2 over rmw_zenoh: /tf_static, /diagnostics"
        );
        host.ros2 = Some(publisher);
    }
    host.geo_in = Some({
        let tx = tx.clone();
        let dropped = dropped.clone();
        let bad = host.bad_geo.clone();
        let names = bus.names().clone();
        bus.subscribe_every::<Message>(move |fix| match fix {
            Ok(fix) => {
                if tx.try_send(Event::Geo(fix)).is_err() {
                    dropped.fetch_add(1, Ordering::Relaxed);
                }
            }
            // Counted here, not queued: a flood of garbage on a target's key must not
            // take the queue's room (or the loop's time) from that target's good fixes.
            Err(e) => {
                if let (Some(v), Ok(mut bad)) = (names.vehicle_of(e.key()), bad.lock())
                    && (bad.len() < BAD_GEO_KEYS || bad.contains_key(&v))
                {
                    *bad.entry(v).or_default() += 1;
                }
            }
        })
        .await?
    });
    for v in &wanted {
        host.add(v.clone()).await?;
    }
    let _presence = {
        let tx = tx.clone();
        let dropped = dropped.clone();
        bus.watch_presence(move |v, alive| {
            if tx.try_send(Event::Presence(v, alive)).is_err() {
                dropped.fetch_add(1, Ordering::Relaxed);
            }
        })
        .await?
    };

    let inputs = match config.serve.inputs {
        InputShape::Vehicle => Inputs::Vehicles(wanted.clone()),
        InputShape::Fleet => Inputs::Fleet {
            only: (!adopt).then(|| wanted.iter().cloned().collect()),
        },
    };
    let stop = Arc::new(AtomicBool::new(false));
    let shm_thread = spawn_receiver(&config, inputs, tx.clone(), stop.clone())?;
    drop(tx);

    let mut tick = tokio::time::interval(Duration::from_secs_f64(
        1.0 / config.serve.solve_hz.max(1.0),
    ));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    tracing::info!(
        root = names.root(),
        vehicles = host.slots.len(),
        adopt,
        "calibrator host running"
    );

    let result = 'run: loop {
        tokio::select! {
            changed = shutdown.changed() => {
                if changed.is_err() || *shutdown.borrow() {
                    break Ok(());
                }
            }
            event = rx.recv() => {
                let Some(event) = event else { break Ok(()) };
                if let Err(e) = host.handle(event).await {
                    break Err(e);
                }
                let mut more = 0;
                while let Ok(event) = rx.try_recv() {
                    if let Err(e) = host.handle(event).await {
                        break 'run Err(e);
                    }
                    more += 1;
                    if more >= 4096 {
                        break;
                    }
                }
                if host.processed_at.elapsed() >= PROCESS_EVERY {
                    host.process_touched();
                }
            }
            _ = tick.tick() => {
                if let Err(e) = host.tick().await {
                    break Err(e);
                }
            }
        }
    };

    stop.store(true, Ordering::Relaxed);
    let finished = host.finish().await;
    if shm_thread.join().is_err() {
        tracing::warn!("the iceoryx2 thread panicked");
    }
    let report = HostReport {
        vehicles: host.slots.len(),
        own_messages: host.own_messages,
        dropped_events: dropped.load(Ordering::Relaxed),
        persist_failures: host.persister.finish(),
    };
    host.known.clear();
    drop(host.slots);
    bus.close().await?;
    result.and(finished)?;
    tracing::info!(vehicles = report.vehicles, "calibrator host stopped");
    Ok(report)
}

impl Loop {
    async fn add(&mut self, vehicle: VehicleId) -> Result<usize, HostError> {
        let calibrator = VehicleCalibrator::start(vehicle.clone(), &self.config, Instant::now());
        let latest: Latest = Arc::new(Mutex::new(None));
        let slot = Slot {
            calibration_pub: self.bus.publisher(&vehicle).await?,
            status_pub: self.bus.publisher(&vehicle).await?,
            geo_pub: self.bus.publisher(&vehicle).await?,
            _answering: self
                .bus
                .answer_calibration(&vehicle, latest.clone())
                .await?,
            _presence: self.bus.announce(&vehicle).await?,
            latest,
            persisted_at: None,
            last_calibration: None,
            last_status: None,
            lever_arm_body_m: nalgebra::Vector3::zeros(),
            calibrator,
            touched: false,
        };
        let k = self.slots.len();
        self.slots.push(slot);
        self.pin(&vehicle).await?;
        self.index.insert(vehicle, k);
        Ok(k)
    }

    async fn handle(&mut self, event: Event) -> Result<(), HostError> {
        let now = Instant::now();
        match event {
            Event::Own(batch) => {
                self.notes(&batch.notes, now);
                for (vehicle, message) in batch.samples {
                    let Some(vehicle) = vehicle else {
                        // A fleet sample whose own id slot is unreadable belongs to nobody.
                        continue;
                    };
                    let k = match self.index.get(&vehicle) {
                        Some(k) => *k,
                        None if self.adopt => {
                            tracing::info!(%vehicle, "a new vehicle on the fleet services: calibrating it");
                            self.add(vehicle.clone()).await?
                        }
                        None => continue,
                    };
                    match message {
                        Ok(message) => {
                            if let Message::Mount(m) = &message {
                                self.slots[k].lever_arm_body_m =
                                    nalgebra::Vector3::from(m.lever_arm_m);
                            }
                            self.own(k, &message, now).await?
                        }
                        Err(e) => self.slots[k].calibrator.on_own_bad(&e),
                    }
                }
            }
            Event::Geo(fix) => self.geo(fix, now).await?,
            Event::Presence(vehicle, alive) => {
                if let Some(f) = self.known.get(&vehicle) {
                    for k in &f.followers {
                        self.slots[*k].calibrator.on_presence(&vehicle, alive);
                    }
                }
            }
        }
        Ok(())
    }

    /// What the receiver noticed about the streams. Losses on the fleet services are
    /// the host's: they may be any hosted vehicle's samples, so every one counts them.
    fn notes(&mut self, notes: &[shm::StreamNote], now: Instant) {
        for note in notes {
            let slots: Vec<usize> = match &note.vehicle {
                Some(v) => self.index.get(v).copied().into_iter().collect(),
                None => (0..self.slots.len()).collect(),
            };
            for k in slots {
                let c = &mut self.slots[k].calibrator;
                match note.event {
                    StreamEvent::Lost(n) => c.on_lost_own(n, now),
                    StreamEvent::SeveralProducers => c.on_several_producers(note.stream, now),
                }
            }
        }
    }

    async fn own(&mut self, k: usize, message: &Message, now: Instant) -> Result<(), HostError> {
        self.own_messages += 1;
        if self.config.serve.share_own_geo
            && let Message::Geo(_) = message
        {
            self.slots[k].geo_pub.put(message).await?;
        }
        touch(&mut self.slots, &mut self.touched, k);
        if let Some(target) = self.slots[k].calibrator.on_own(message, now) {
            self.follow(k, target).await?;
        }
        Ok(())
    }

    async fn geo(&mut self, message: Message, now: Instant) -> Result<(), HostError> {
        let vehicle = message.vehicle().clone();
        // A vehicle first heard on the wildcard goes on its own key from now on.
        self.pin(&vehicle).await?;
        let known = self.known.entry(vehicle).or_default();
        if known
            .recent
            .back()
            .is_some_and(|(at, last)| now.duration_since(*at) < REPEAT && *last == message)
        {
            // The same put through the wildcard and a pin being declared.
            return Ok(());
        }
        for k in &known.followers {
            self.slots[*k].calibrator.on_target_geo(&message, now);
            touch(&mut self.slots, &mut self.touched, *k);
        }
        while known
            .recent
            .front()
            .is_some_and(|(at, _)| now.duration_since(*at) > RECENT)
            || known.recent.len() >= RECENT_MAX
        {
            known.recent.pop_front();
        }
        known.recent.push_back((now, message));
        Ok(())
    }

    /// Bad geo payloads counted since the last tick, to the calibrators that follow the
    /// vehicle whose key they came on.
    fn take_bad_geo(&mut self) {
        let bad = match self.bad_geo.lock() {
            Ok(mut bad) => std::mem::take(&mut *bad),
            Err(_) => return,
        };
        for (vehicle, n) in bad {
            if let Some(known) = self.known.get(&vehicle) {
                for k in &known.followers {
                    self.slots[*k].calibrator.on_bad_payloads(n, &vehicle);
                }
            }
        }
    }

    async fn pin(&mut self, vehicle: &VehicleId) -> Result<(), HostError> {
        if let Some(geo_in) = &mut self.geo_in {
            geo_in.pin(vehicle).await?;
        }
        Ok(())
    }

    async fn follow(&mut self, k: usize, target: VehicleId) -> Result<(), HostError> {
        let known = self.known.entry(target).or_default();
        if known.followers.insert(k) {
            // The fixes from just before the first frame that named this target.
            let slot = &mut self.slots[k];
            for (at, fix) in &known.recent {
                slot.calibrator.on_target_geo(fix, *at);
            }
        }
        Ok(())
    }

    fn unfollow(&mut self, k: usize, target: &VehicleId) {
        if let Some(f) = self.known.get_mut(target) {
            f.followers.remove(&k);
        }
    }

    fn process_touched(&mut self) {
        self.processed_at = Instant::now();
        for k in self.touched.drain(..) {
            let slot = &mut self.slots[k];
            slot.touched = false;
            slot.calibrator.process();
        }
    }

    async fn tick(&mut self) -> Result<(), HostError> {
        self.take_bad_geo();
        let now = Instant::now();
        let dropped = self.dropped.load(Ordering::Relaxed);
        let persist_period = Duration::from_secs_f64(self.config.serve.persist_period_s.max(0.0));
        for k in 0..self.slots.len() {
            let mut tick = self.slots[k].calibrator.tick(now, dropped);
            let slot = &self.slots[k];
            let health = self.persister.health(slot.calibrator.state_path());
            tick.status.state_write_failures = health.failures;
            tick.status.state_write_error = health.error;
            if let Some(cal) = &tick.calibration {
                publish_calibration(slot, cal).await?;
            }
            slot.status_pub.put(&tick.status).await?;
            if self.ros2.is_some() {
                let slot = &mut self.slots[k];
                if let Some(cal) = &tick.calibration {
                    slot.last_calibration = Some(cal.clone());
                }
                slot.last_status = Some(tick.status.clone());
            }
            let slot = &self.slots[k];
            if slot
                .persisted_at
                .is_none_or(|at| now.duration_since(at) >= persist_period)
            {
                let snapshot = slot.calibrator.snapshot(tick.calibration);
                self.persister
                    .save(slot.calibrator.state_path().to_path_buf(), snapshot);
                self.slots[k].persisted_at = Some(now);
            }
            for target in &tick.dropped_targets {
                self.unfollow(k, target);
            }
        }
        self.publish_ros2(now).await;
        Ok(())
    }

    /// The converged mounts on `/tf_static` (the publisher sends only what changed, at
    /// most once a second) and every vehicle on `/diagnostics` once a second. A failed
    /// put is counted by the publisher and logged; it never stops the calibrators.
    async fn publish_ros2(&mut self, now: Instant) {
        let Some(ros2) = self.ros2.as_mut() else {
            return;
        };
        let mounts: Vec<boresight_ros2::tf::VehicleMount> = self
            .slots
            .iter()
            .filter_map(|s| {
                s.last_calibration.as_ref().and_then(|c| {
                    boresight_ros2::tf::VehicleMount::from_calibration(c, s.lever_arm_body_m)
                })
            })
            .collect();
        if let Err(e) = ros2.publish_tf(&mounts).await {
            tracing::warn!("ROS 2 /tf_static: {e}");
        }
        if self
            .ros2_diagnostics_at
            .is_some_and(|at| now.duration_since(at) < Duration::from_secs(1))
        {
            return;
        }
        self.ros2_diagnostics_at = Some(now);
        let vehicles: Vec<boresight_ros2::diagnostics::VehicleDiagnostic<'_>> = self
            .slots
            .iter()
            .filter_map(|s| {
                s.last_calibration.as_ref().map(|calibration| {
                    boresight_ros2::diagnostics::VehicleDiagnostic {
                        calibration,
                        status: s.last_status.as_ref(),
                        conflict: false,
                    }
                })
            })
            .collect();
        if let Err(e) = ros2.publish_diagnostics(&vehicles).await {
            tracing::warn!("ROS 2 /diagnostics: {e}");
        }
    }

    async fn finish(&mut self) -> Result<(), HostError> {
        for slot in &mut self.slots {
            let (calibration, snapshot) = slot.calibrator.finish();
            if let Some(cal) = &calibration {
                publish_calibration(slot, cal).await?;
            }
            self.persister
                .save(slot.calibrator.state_path().to_path_buf(), snapshot);
        }
        Ok(())
    }
}

/// Marks slot `k` for the next `process_touched`, once.
fn touch(slots: &mut [Slot], touched: &mut Vec<usize>, k: usize) {
    let slot = &mut slots[k];
    if !slot.touched {
        slot.touched = true;
        touched.push(k);
    }
}

async fn publish_calibration(slot: &Slot, cal: &Calibration) -> Result<(), HostError> {
    let bytes = slot.calibration_pub.put(cal).await?;
    if let Ok(mut l) = slot.latest.lock() {
        *l = Some(bytes);
    }
    Ok(())
}

/// The iceoryx2 side lives on its own thread: its ports are not `Send`.
fn spawn_receiver(
    config: &HostConfig,
    inputs: Inputs,
    tx: mpsc::Sender<Event>,
    stop: Arc<AtomicBool>,
) -> Result<std::thread::JoinHandle<()>, HostError> {
    let (ready_tx, ready_rx) = std::sync::mpsc::channel::<Result<(), ShmError>>();
    let names = config.serve.names();
    let options = ReceiveOptions {
        node_name: format!("boresight-serve-{}", std::process::id()),
        fallback: Duration::from_millis(config.serve.fallback_poll_ms.max(1)),
    };
    let handle = std::thread::Builder::new()
        .name("shm".into())
        .spawn(move || {
            let cleaned = shm::cleanup_dead_nodes();
            if cleaned > 0 {
                tracing::info!(cleaned, "removed resources of dead iceoryx2 nodes");
            }
            let ready = ready_tx.clone();
            let received = shm::receive(
                &names,
                &inputs,
                &options,
                &stop,
                move || {
                    ready.send(Ok(())).ok();
                },
                // Blocking here is back-pressure on our own reader, never on a producer:
                // iceoryx2's safe overflow keeps publishers wait-free.
                |batch| tx.blocking_send(Event::Own(batch)).is_ok(),
            );
            if let Err(e) = received {
                tracing::warn!("iceoryx2 receiving stopped: {e}");
                ready_tx.send(Err(e)).ok();
            }
        })
        .map_err(|e| HostError::Thread(Box::new(e)))?;
    match ready_rx.recv_timeout(SHM_START) {
        Ok(Ok(())) => Ok(handle),
        Ok(Err(e)) => Err(HostError::Shm(e)),
        Err(_) => Err(HostError::ShmTimeout(SHM_START)),
    }
}
