//! Offline calibration of many vehicles in one pass over a log, in memory bounded by the
//! number of vehicles and their frames rather than by the log's length.
//!
//! [`crate::calibrate::calibrate_messages`] holds every message and aligns each frame
//! against whole streams. Here each message is taken in as it is read: a frame is aligned
//! as soon as nothing later in the log can change its alignment, and every stream sample
//! older than what the frames still waiting need is dropped. What is kept per vehicle: a
//! few seconds of its streams, the frames still waiting, and its aligned frames (the
//! robust solve iterates over all of them). Given a [`Spill`] ([`calibrate_log_each`]),
//! the aligned frames go there in blocks of [`StreamConfig::spill_frames`] and are read
//! back, one vehicle at a time, by the final solves, which run as many at once as
//! [`StreamConfig::solve_frames`] allows and hand their reports over in id order: memory
//! then grows with the number of vehicles and the largest vehicle's frames, not with the
//! log's length and the sum of every vehicle's frames.
//!
//! The answer is the batch one, exactly: a frame is aligned only when its result is final
//! under an order the log is checked to have, and a vehicle whose log breaks that order,
//! or whose residuals call for the [`crate::diagnose`] re-alignment at other time offsets,
//! or whose frames show a tracker or gimbal offset to apply ([`crate::time_offset`]; both
//! need the whole streams), is handed back as [`Streamed::NeedsFullPass`] for the
//! caller to calibrate from its messages with `calibrate_messages`. The order checked:
//!
//! * each bracketed stream (a vehicle's attitude, gimbal, every vehicle's geo) is in stamp
//!   order: a frame whose streams each have a sample after it is then aligned for good;
//! * camera and mount messages are not stamped at or before a frame already aligned;
//! * no frame (track) is stamped more than [`StreamConfig::window_ns`] before the newest
//!   stamp read, the horizon before which samples are dropped;
//! * a target whose fixes were all one point when a frame used it as such (a surveyed
//!   point) stays one point.

use std::collections::{BTreeMap, BTreeSet};

use boresight_schemas::fate::{FrameCounts, Stream};
use boresight_schemas::{Message, Track, VehicleId};

use crate::align::{Aligner, OwnInputs};
use crate::calibrate::{CalibrateError, CalibrationConfig, CalibrationReport};
use crate::observation::build_observation;
use crate::spill::{FrameRecord, Spill, SpillError};
use crate::wahba::Prior;

/// Looked up once per message or per geo fix: a fast hash (ids are not adversarial keys
/// worth SipHash here: a log is the user's own file, and its vehicles are few).
type HashMap<K, V> = std::collections::HashMap<K, V, foldhash::fast::RandomState>;

/// Limits of the streaming pass.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StreamConfig {
    /// How far before the newest stamp read a frame may still come, ns (default 10 s): the
    /// horizon before which stream samples are dropped. A log's streams interleave within
    /// milliseconds; a tracker's latency is well under a second.
    pub window_ns: u64,
    /// With a [`Spill`]: aligned frames a vehicle holds before they are written to it as
    /// one block (default 1024, 232 kB; also the read-back block).
    pub spill_frames: usize,
    /// Aligned frames the final solves may hold at once, counted from a solve's start
    /// until its report is handed over (default 200 000). A vehicle with more is solved
    /// alone; when any vehicle has more than half of it, the solves run one at a time.
    pub solve_frames: usize,
}

impl Default for StreamConfig {
    fn default() -> Self {
        Self {
            window_ns: 10_000_000_000,
            spill_frames: 1024,
            solve_frames: 200_000,
        }
    }
}

/// Which vehicles to calibrate.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Selection {
    /// Every vehicle with at least one track in the log.
    All,
    /// These (each one is answered, `NoTracks` when it has none).
    Only(BTreeSet<VehicleId>),
}

impl Selection {
    fn contains(&self, vehicle: &VehicleId) -> bool {
        match self {
            Self::All => true,
            Self::Only(set) => set.contains(vehicle),
        }
    }
}

/// Why a vehicle must be calibrated from its whole streams instead.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum FullPassReason {
    /// The residuals do not fit the model: the diagnosis re-aligns every frame at other
    /// time offsets.
    #[error("its residuals call for the misfit diagnosis")]
    Misfit,
    /// The frames show the tracker's or the gimbal's stamps late: every frame is
    /// re-aligned with the offsets ([`crate::time_offset`]).
    #[error("its frames show a time offset to apply")]
    TimeOffset,
    /// A bracketed stream went back in time.
    #[error("its {} stream is not in stamp order", .0.key())]
    StreamOutOfOrder(Stream),
    /// Some vehicle's geo stream went back in time (every vehicle may track it).
    #[error("the geo stream of {0} is not in stamp order")]
    GeoOutOfOrder(VehicleId),
    /// A camera or mount message stamped at or before a frame already aligned.
    #[error("a {0} message is stamped before frames already aligned")]
    LateIntrinsics(&'static str),
    /// A frame stamped before the samples already dropped.
    #[error("a frame is stamped more than the streaming window before the newest stamp")]
    LateFrame,
    /// A target used as a surveyed point moved.
    #[error("target {0}, used as a surveyed point, moved")]
    StaticTargetMoved(VehicleId),
}

/// One vehicle's outcome.
#[derive(Debug)]
// A handful per log: boxing the report would buy nothing.
#[allow(clippy::large_enum_variant)]
pub enum Streamed {
    /// Calibrated in the streaming pass (the batch answer).
    Done(Result<CalibrationReport, CalibrateError>),
    /// Calibrate it from its messages with `calibrate_messages` (the log's own geo and
    /// this vehicle's messages are all it reads).
    NeedsFullPass(FullPassReason),
}

/// A frame waiting for its alignment to be final.
#[derive(Clone, Debug)]
struct Pending {
    track: Track,
    /// Position in the vehicle's tracks as read (the batch order among equal stamps).
    seq: u32,
}

/// An aligned frame's observation (`target`: index into the vehicle's targets).
type Candidate = FrameRecord;

/// Without a spill, observations are kept in chunks of this many: a growing vector would
/// hold up to twice what it needs, per vehicle.
const CHUNK: usize = 4096;

/// A target that the vehicle's frames named, and its frames waiting for its geo.
struct TargetFrames {
    id: VehicleId,
    /// Frames whose own streams are aligned, waiting for the target's.
    waiting: Vec<(Pending, OwnInputs)>,
    /// Frames used it as a surveyed point (all its fixes one point).
    used_static: bool,
}

/// One vehicle's streaming state.
struct Streamer {
    aligner: Aligner,
    /// Newest stamp of the attitude, gimbal and own geo streams (each in stamp order).
    newest: [Option<u64>; 3],
    /// Frames whose own streams are not final yet.
    own_pending: Vec<Pending>,
    targets: Vec<TargetFrames>,
    target_index: HashMap<VehicleId, u32>,
    candidates: Vec<Vec<Candidate>>,
    /// Frames per chunk of `candidates`.
    chunk: usize,
    /// Blocks written to the spill: offset and frames.
    spilled: Vec<(u64, usize)>,
    /// Frames in `spilled`.
    spilled_frames: usize,
    rejected: FrameCounts,
    /// Latest stamp of a frame whose own streams were aligned.
    own_aligned_max_ns: Option<u64>,
    /// Frames before this are too late (their samples are dropped).
    floor_ns: u64,
    tracks: usize,
    full_pass: Option<FullPassReason>,
    /// Newest stamp at the last pruning.
    pruned_at_ns: u64,
}

/// Every selected vehicle's calibration from one pass over a log.
pub struct StreamingCalibration {
    config: CalibrationConfig,
    stream: StreamConfig,
    selection: Selection,
    /// Every vehicle's geo, pruned to `seed_floor_ns`: the history a vehicle seen late, or
    /// a target named late, starts from.
    seed: Aligner,
    seed_floor_ns: u64,
    newest_ns: u64,
    vehicles: Vec<(VehicleId, Streamer)>,
    index: HashMap<VehicleId, usize>,
    /// Target → the vehicles whose frames named it, with its index among their targets.
    subscribers: HashMap<VehicleId, Vec<(usize, u32)>>,
    geo_disorder: Option<FullPassReason>,
    spill: Option<Box<dyn Spill>>,
    /// The first failure to spill (the pass then fails).
    spill_error: Option<SpillError>,
    /// Encoding buffer of one block.
    block: Vec<u8>,
}

impl StreamingCalibration {
    /// An empty pass.
    pub fn new(selection: Selection, config: CalibrationConfig, stream: StreamConfig) -> Self {
        let placeholder = VehicleId::new("-").unwrap_or_else(|_| unreachable!("a valid id"));
        Self {
            config,
            stream,
            selection,
            seed: Aligner::new(placeholder, config.sync),
            seed_floor_ns: 0,
            newest_ns: 0,
            vehicles: Vec::new(),
            index: HashMap::default(),
            subscribers: HashMap::default(),
            geo_disorder: None,
            spill: None,
            spill_error: None,
            block: Vec::new(),
        }
    }

    /// Aligned frames go to `spill` in blocks of [`StreamConfig::spill_frames`].
    pub fn with_spill(mut self, spill: Box<dyn Spill>) -> Self {
        self.spill = Some(spill);
        self
    }

    /// Writes vehicle `i`'s full chunks to the spill, if there is one.
    fn spill_full(&mut self, i: usize) {
        if let Some(spill) = self.spill.as_mut() {
            spill_chunks(
                spill.as_mut(),
                &mut self.spill_error,
                &mut self.block,
                &mut self.vehicles[i].1,
            );
        }
    }

    /// Takes in the log's next message.
    pub fn push(&mut self, message: &Message) {
        let stamp_ns = message.stamp_ns();
        self.newest_ns = self.newest_ns.max(stamp_ns);
        if let Message::Geo(g) = message {
            self.push_geo(g, message);
            return;
        }
        let vehicle = message.vehicle();
        let i = match self.index.get(vehicle) {
            Some(&i) => i,
            None => {
                if !self.selection.contains(vehicle) {
                    return;
                }
                self.add_vehicle(vehicle)
            }
        };
        if let Message::Track(t) = message
            && t.target != *vehicle
        {
            let streamer = &mut self.vehicles[i].1;
            if !streamer.target_index.contains_key(&t.target) {
                if t.stamp_ns < self.seed_floor_ns {
                    streamer.give_up(FullPassReason::LateFrame);
                } else if streamer.full_pass.is_none() {
                    streamer.aligner.copy_geo_from(&self.seed, &t.target);
                }
                let k = streamer.targets.len() as u32;
                streamer.targets.push(TargetFrames {
                    id: t.target.clone(),
                    waiting: Vec::new(),
                    used_static: false,
                });
                streamer.target_index.insert(t.target.clone(), k);
                self.subscribers
                    .entry(t.target.clone())
                    .or_default()
                    .push((i, k));
            }
        }
        self.vehicles[i]
            .1
            .push_own(message, &self.config, self.newest_ns, &self.stream);
        self.spill_full(i);
    }

    fn add_vehicle(&mut self, vehicle: &VehicleId) -> usize {
        let mut aligner = Aligner::new(vehicle.clone(), self.config.sync);
        aligner.copy_geo_from(&self.seed, vehicle);
        let own_geo_newest = aligner.own_bracket_newest()[2];
        let streamer = Streamer {
            aligner,
            newest: [None, None, own_geo_newest],
            own_pending: Vec::new(),
            targets: Vec::new(),
            target_index: HashMap::default(),
            candidates: Vec::new(),
            chunk: if self.spill.is_some() {
                self.stream.spill_frames.max(1)
            } else {
                CHUNK
            },
            spilled: Vec::new(),
            spilled_frames: 0,
            rejected: FrameCounts::new(),
            own_aligned_max_ns: None,
            floor_ns: self.seed_floor_ns,
            tracks: 0,
            full_pass: self.geo_disorder.clone(),
            pruned_at_ns: 0,
        };
        self.vehicles.push((vehicle.clone(), streamer));
        self.index.insert(vehicle.clone(), self.vehicles.len() - 1);
        self.vehicles.len() - 1
    }

    fn push_geo(&mut self, g: &boresight_schemas::Geo, message: &Message) {
        if self.geo_disorder.is_some() {
            return;
        }
        if let Some((Some(newest), _)) = self.seed.geo_state(&g.vehicle)
            && g.stamp_ns < newest
        {
            self.geo_disorder = Some(FullPassReason::GeoOutOfOrder(g.vehicle.clone()));
            for (_, s) in &mut self.vehicles {
                s.give_up(FullPassReason::GeoOutOfOrder(g.vehicle.clone()));
            }
            return;
        }
        self.seed.push(message);
        let horizon = self.newest_ns.saturating_sub(self.stream.window_ns);
        // Pruning costs a search per stream: once per simulated second is plenty.
        if horizon > self.seed_floor_ns.saturating_add(1_000_000_000) {
            self.seed.prune_before(horizon);
            self.seed_floor_ns = horizon;
        }
        if let Some(&i) = self.index.get(&g.vehicle) {
            self.vehicles[i]
                .1
                .push_geo(message, None, &self.config, self.newest_ns, &self.stream);
            self.spill_full(i);
        }
        if let Some(list) = self.subscribers.get(&g.vehicle) {
            for &(i, k) in list {
                let streamer = &mut self.vehicles[i].1;
                streamer.push_geo(message, Some(k), &self.config, self.newest_ns, &self.stream);
                if let Some(spill) = self.spill.as_mut() {
                    spill_chunks(
                        spill.as_mut(),
                        &mut self.spill_error,
                        &mut self.block,
                        streamer,
                    );
                }
            }
        }
    }

    /// Hands every selected vehicle's outcome (for [`Selection::All`], every vehicle with
    /// tracks) to `emit`, in the order of their ids, each as soon as it and those before
    /// it are done. The final solves run on every core, within
    /// [`StreamConfig::solve_frames`]. Fails if the spill did (nothing is emitted after
    /// the failure).
    pub fn finish(
        mut self,
        prior: &Prior,
        mut emit: impl FnMut(VehicleId, Streamed),
    ) -> Result<(), SpillError> {
        if let Some(e) = self.spill_error.take() {
            return Err(e);
        }
        let config = self.config;
        let budget = self.stream.solve_frames.max(1);
        let mut jobs: BTreeMap<VehicleId, Option<Streamer>> = BTreeMap::new();
        for (vehicle, streamer) in self.vehicles.drain(..) {
            if streamer.tracks > 0 {
                jobs.insert(vehicle, Some(streamer));
            }
        }
        if let Selection::Only(set) = &self.selection {
            for vehicle in set {
                jobs.entry(vehicle.clone()).or_insert(None);
            }
        }
        let frames: Vec<usize> = jobs
            .values()
            .map(|s| s.as_ref().map_or(0, Streamer::frames))
            .collect();
        let slots: Vec<std::sync::Mutex<Option<Job>>> = jobs
            .into_iter()
            .map(|job| std::sync::Mutex::new(Some(job)))
            .collect();
        // A vehicle with more than half the budget is solved alone anyway; solving every
        // vehicle on one thread then lets each solve reuse the memory the previous one
        // freed (each thread's allocations come from its own arena, which keeps what it
        // once held: two threads taking turns at the largest solves held twice as much).
        let largest = frames.iter().copied().max().unwrap_or(0);
        let threads = if largest > budget / 2 {
            1
        } else {
            std::thread::available_parallelism()
                .map(|n| n.get())
                .unwrap_or(1)
                .min(slots.len())
                .max(1)
        };
        let spill = self.spill.as_deref();
        let next = std::sync::atomic::AtomicUsize::new(0);
        let abort = std::sync::atomic::AtomicBool::new(false);
        let board = std::sync::Mutex::new(Board::default());
        let changed = std::sync::Condvar::new();
        let mut failure = None;
        std::thread::scope(|scope| {
            for _ in 0..threads {
                scope.spawn(|| {
                    loop {
                        let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        let Some(slot) = slots.get(i) else {
                            break;
                        };
                        // Admitted in id order (so the report awaited next is never stuck
                        // behind a later one), when the budget allows or nothing else is
                        // in flight.
                        if let Ok(mut b) = board.lock() {
                            while !(b.admitted == i
                                && (b.in_flight == 0 || b.in_flight + frames[i] <= budget))
                            {
                                b = match changed.wait(b) {
                                    Ok(b) => b,
                                    Err(_) => return,
                                };
                            }
                            b.admitted += 1;
                            b.in_flight += frames[i];
                            changed.notify_all();
                        }
                        let taken = slot.lock().map(|mut s| s.take()).ok().flatten();
                        let Some((vehicle, streamer)) = taken else {
                            continue;
                        };
                        let outcome = if abort.load(std::sync::atomic::Ordering::Relaxed) {
                            Err(None)
                        } else {
                            // A panic here would leave the report awaited forever: it
                            // becomes this vehicle's error instead.
                            std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                                solve(&vehicle, streamer, &config, prior, spill)
                            }))
                            .unwrap_or_else(|_| {
                                Ok(Streamed::Done(Err(CalibrateError::Panicked(
                                    vehicle.clone(),
                                ))))
                            })
                            .map_err(Some)
                        };
                        if let Ok(mut b) = board.lock() {
                            b.done.insert(i, (vehicle, outcome));
                            changed.notify_all();
                        }
                    }
                });
            }
            for (i, n) in frames.iter().enumerate() {
                let Ok(mut b) = board.lock() else {
                    break;
                };
                let (vehicle, outcome) = loop {
                    if let Some(done) = b.done.remove(&i) {
                        break done;
                    }
                    b = match changed.wait(b) {
                        Ok(b) => b,
                        Err(_) => return,
                    };
                };
                drop(b);
                match outcome {
                    Ok(streamed) if failure.is_none() => emit(vehicle, streamed),
                    Ok(_) | Err(None) => {}
                    Err(Some(e)) => {
                        abort.store(true, std::sync::atomic::Ordering::Relaxed);
                        failure.get_or_insert(e);
                    }
                }
                if let Ok(mut b) = board.lock() {
                    b.in_flight -= n;
                    changed.notify_all();
                }
            }
        });
        failure.map_or(Ok(()), Err)
    }
}

/// Writes `streamer`'s full chunks to `spill` as blocks (`error`: the first failure,
/// after which nothing more is written).
fn spill_chunks(
    spill: &mut dyn Spill,
    error: &mut Option<SpillError>,
    block: &mut Vec<u8>,
    streamer: &mut Streamer,
) {
    let full = streamer.candidates.len()
        - usize::from(
            streamer
                .candidates
                .last()
                .is_some_and(|c| c.len() < streamer.chunk),
        );
    if full == 0 || error.is_some() {
        return;
    }
    for chunk in streamer.candidates.drain(..full) {
        block.clear();
        for c in &chunk {
            c.encode(block);
        }
        match spill.append(block) {
            Ok(offset) => {
                streamer.spilled.push((offset, chunk.len()));
                streamer.spilled_frames += chunk.len();
            }
            Err(e) => {
                *error = Some(e);
                return;
            }
        }
    }
}

/// A vehicle waiting for its final solve (no streamer: selected, without tracks).
type Job = (VehicleId, Option<Streamer>);

/// The final solves' shared state.
#[derive(Default)]
struct Board {
    /// Vehicles admitted to a solve so far (in id order).
    admitted: usize,
    /// Frames of the vehicles admitted and not yet handed over.
    in_flight: usize,
    /// Outcomes not handed over yet, by position in id order.
    done: BTreeMap<usize, (VehicleId, Result<Streamed, Option<SpillError>>)>,
}

/// One vehicle's final solve (`None`: selected, without tracks).
fn solve(
    vehicle: &VehicleId,
    streamer: Option<Streamer>,
    config: &CalibrationConfig,
    prior: &Prior,
    spill: Option<&dyn Spill>,
) -> Result<Streamed, SpillError> {
    let Some(mut streamer) = streamer else {
        return Ok(Streamed::Done(Err(CalibrateError::NoTracks(
            vehicle.clone(),
        ))));
    };
    Ok(match streamer.full_pass.take() {
        Some(reason) => Streamed::NeedsFullPass(reason),
        None => match streamer.finish(vehicle, config, prior, spill)? {
            Ok(report) if crate::diagnose::misfit(&report) => {
                Streamed::NeedsFullPass(FullPassReason::Misfit)
            }
            Ok(report)
                if config.apply_time_offsets
                    && report
                        .time_offsets
                        .is_some_and(|o| o.track.significant() || o.gimbal.significant()) =>
            {
                Streamed::NeedsFullPass(FullPassReason::TimeOffset)
            }
            other => Streamed::Done(other),
        },
    })
}

impl Streamer {
    fn give_up(&mut self, reason: FullPassReason) {
        if self.full_pass.is_none() {
            self.full_pass = Some(reason);
            // Nothing of the streaming state is needed any more.
            self.aligner = Aligner::new(self.aligner.vehicle().clone(), Default::default());
            self.own_pending = Vec::new();
            for t in &mut self.targets {
                t.waiting = Vec::new();
            }
            self.candidates = Vec::new();
            self.spilled = Vec::new();
            self.spilled_frames = 0;
        }
    }

    /// Aligned frames held and spilled.
    fn frames(&self) -> usize {
        self.spilled_frames + self.candidates.iter().map(Vec::len).sum::<usize>()
    }

    /// Records a sample of bracketed stream `k`; false if it goes back in time.
    fn advance(&mut self, k: usize, stamp_ns: u64) -> bool {
        if self.newest[k].is_some_and(|t| stamp_ns < t) {
            return false;
        }
        self.newest[k] = Some(stamp_ns);
        true
    }

    fn push_own(
        &mut self,
        message: &Message,
        config: &CalibrationConfig,
        newest_ns: u64,
        stream: &StreamConfig,
    ) {
        if let Message::Track(_) = message {
            self.tracks += 1;
        }
        if self.full_pass.is_some() {
            return;
        }
        match message {
            Message::Camera(c) => {
                if self.own_aligned_max_ns.is_some_and(|t| c.stamp_ns <= t) {
                    return self.give_up(FullPassReason::LateIntrinsics("camera"));
                }
                self.aligner.push(message);
            }
            Message::Mount(m) => {
                if self.own_aligned_max_ns.is_some_and(|t| m.stamp_ns <= t) {
                    return self.give_up(FullPassReason::LateIntrinsics("mount"));
                }
                self.aligner.push(message);
            }
            Message::Attitude(a) => {
                if !self.advance(0, a.stamp_ns) {
                    return self.give_up(FullPassReason::StreamOutOfOrder(Stream::Attitude));
                }
                self.aligner.push(message);
                self.resolve_own(config);
            }
            Message::Gimbal(g) => {
                if !self.advance(1, g.stamp_ns) {
                    return self.give_up(FullPassReason::StreamOutOfOrder(Stream::Gimbal));
                }
                self.aligner.push(message);
                self.resolve_own(config);
            }
            Message::Track(t) => {
                if t.stamp_ns < self.floor_ns {
                    return self.give_up(FullPassReason::LateFrame);
                }
                self.own_pending.push(Pending {
                    track: t.clone(),
                    seq: self.tracks as u32,
                });
                self.resolve_own(config);
            }
            Message::Geo(_) => {}
        }
        self.prune(newest_ns, stream);
    }

    /// A geo message: the vehicle's own (`target` None) or its target number `target`'s.
    fn push_geo(
        &mut self,
        message: &Message,
        target: Option<u32>,
        config: &CalibrationConfig,
        newest_ns: u64,
        stream: &StreamConfig,
    ) {
        let Message::Geo(g) = message else {
            return;
        };
        if self.full_pass.is_some() {
            return;
        }
        match target {
            None => {
                // In stamp order: the seed checked it.
                self.newest[2] = Some(g.stamp_ns);
                self.aligner.push(message);
                self.resolve_own(config);
            }
            Some(k) => {
                self.aligner.push(message);
                let k = k as usize;
                if self.targets[k].used_static
                    && self
                        .aligner
                        .geo_state(&g.vehicle)
                        .is_some_and(|(_, is_static)| !is_static)
                {
                    return self.give_up(FullPassReason::StaticTargetMoved(g.vehicle.clone()));
                }
                self.resolve_target(k, config, false);
            }
        }
        self.prune(newest_ns, stream);
    }

    /// Aligns the own streams of every waiting frame they are final for: each bracketed
    /// stream has a sample after the frame (later samples, in stamp order, come after it).
    fn resolve_own(&mut self, config: &CalibrationConfig) {
        if self.own_pending.is_empty() {
            return;
        }
        let [Some(a), Some(b), Some(c)] = self.newest else {
            return;
        };
        // The attitude's and the gimbal's rates are taken over a baseline past the frame.
        let h = crate::align::RATE_HALF_BASELINE_NS;
        let final_before = a.saturating_sub(h).min(b.saturating_sub(h)).min(c);
        let mut i = 0;
        while i < self.own_pending.len() {
            if self.own_pending[i].track.stamp_ns < final_before {
                let pending = self.own_pending.remove(i);
                if let Some(k) = self.align_own(pending) {
                    self.resolve_target(k, config, false);
                }
            } else {
                i += 1;
            }
        }
    }

    /// Aligns the frame's own streams; the target it now waits for, if any.
    fn align_own(&mut self, pending: Pending) -> Option<usize> {
        let t = pending.track.stamp_ns;
        self.own_aligned_max_ns = Some(self.own_aligned_max_ns.map_or(t, |m| m.max(t)));
        match self.aligner.own_at(t) {
            Ok(own) => {
                let k = self.target_of(&pending.track);
                self.targets[k].waiting.push((pending, own));
                Some(k)
            }
            Err(reason) => {
                *self.rejected.entry(reason.fate()).or_default() += 1;
                None
            }
        }
    }

    /// The index of the frame's target (a vehicle tracking itself gets its own entry).
    fn target_of(&mut self, track: &Track) -> usize {
        if let Some(&k) = self.target_index.get(&track.target) {
            return k as usize;
        }
        let k = self.targets.len();
        self.targets.push(TargetFrames {
            id: track.target.clone(),
            waiting: Vec::new(),
            used_static: false,
        });
        self.target_index.insert(track.target.clone(), k as u32);
        k
    }

    /// Aligns the frames waiting for target `k` whose target stream is final for them (a
    /// surveyed point, or a fix after the frame); with `all`, every one (the log ended).
    fn resolve_target(&mut self, k: usize, config: &CalibrationConfig, all: bool) {
        if self.targets[k].waiting.is_empty() {
            return;
        }
        let state = self.aligner.geo_state(&self.targets[k].id);
        let final_before = match state {
            _ if all => u64::MAX,
            None => return,
            Some((_, true)) => {
                self.targets[k].used_static = true;
                u64::MAX
            }
            Some((Some(newest), false)) => newest,
            Some((None, false)) => return,
        };
        let mut waiting = std::mem::take(&mut self.targets[k].waiting);
        waiting.retain(|(pending, own)| {
            if pending.track.stamp_ns >= final_before && !all {
                return true;
            }
            let result = self
                .aligner
                .align_target(own, &pending.track)
                .and_then(|inputs| {
                    Ok(build_observation(&inputs, config.geodesy, &config.weights)?)
                });
            match result {
                Ok(observation) => {
                    if self.candidates.last().is_none_or(|c| c.len() == self.chunk) {
                        self.candidates.push(Vec::with_capacity(self.chunk));
                    }
                    if let Some(chunk) = self.candidates.last_mut() {
                        chunk.push(Candidate {
                            observation,
                            seq: pending.seq,
                            target: k as u32,
                        });
                    }
                }
                Err(reason) => *self.rejected.entry(reason.fate()).or_default() += 1,
            }
            false
        });
        self.targets[k].waiting = waiting;
    }

    /// Drops the samples no waiting or future frame needs.
    fn prune(&mut self, newest_ns: u64, stream: &StreamConfig) {
        if newest_ns < self.pruned_at_ns.saturating_add(1_000_000_000) {
            return;
        }
        self.pruned_at_ns = newest_ns;
        let horizon = newest_ns.saturating_sub(stream.window_ns);
        let own_floor = self
            .own_pending
            .iter()
            .map(|p| p.track.stamp_ns)
            .fold(horizon, u64::min)
            .max(self.floor_ns);
        self.floor_ns = own_floor;
        // The rates' baseline reaches before the frame too.
        self.aligner
            .prune_own_before(own_floor.saturating_sub(crate::align::RATE_HALF_BASELINE_NS));
        let vehicle = self.aligner.vehicle().clone();
        self.aligner.prune_geo_before(&vehicle, own_floor);
        for target in &self.targets {
            if target.id == vehicle {
                continue;
            }
            let floor = target
                .waiting
                .iter()
                .map(|(p, _)| p.track.stamp_ns)
                .fold(own_floor, u64::min);
            self.aligner.prune_geo_before(&target.id, floor);
        }
    }

    fn finish(
        &mut self,
        vehicle: &VehicleId,
        config: &CalibrationConfig,
        prior: &Prior,
        spill: Option<&dyn Spill>,
    ) -> Result<Result<CalibrationReport, CalibrateError>, SpillError> {
        let mut pending = std::mem::take(&mut self.own_pending);
        pending.sort_by_key(|p| p.seq);
        for p in pending {
            self.align_own(p);
        }
        for k in 0..self.targets.len() {
            self.resolve_target(k, config, true);
        }
        let chunks = std::mem::take(&mut self.candidates);
        let rejected = std::mem::take(&mut self.rejected);
        let targets: Vec<VehicleId> = self.targets.iter().map(|t| t.id.clone()).collect();
        let held: Vec<Candidate> = chunks.into_iter().flatten().collect();
        if let Some(spill) = spill {
            // The solve reads the frames back from the spill on each of its passes.
            let frames =
                crate::frames::Spilled::new(spill, std::mem::take(&mut self.spilled), held)?;
            return crate::calibrate::calibrate_frames(
                vehicle, &frames, &targets, rejected, config, prior, false, None,
            );
        }
        let mut candidates = held;
        // The batch order: tracks by stamp, as read among equal stamps.
        candidates.sort_by_key(|c| (c.observation.stamp_ns, c.seq));
        let frames: Vec<(crate::observation::Observation, u32)> = candidates
            .into_iter()
            .map(|c| (c.observation, c.target))
            .collect();
        Ok(crate::calibrate::calibrate_held(
            vehicle, &frames, &targets, rejected, config, prior, None,
        ))
    }
}

/// A vehicle's calibration from [`calibrate_log`].
#[derive(Debug)]
pub struct LogCalibration {
    /// The calibrated vehicle.
    pub vehicle: VehicleId,
    /// The batch answer ([`crate::calibrate::calibrate_messages`] on the whole log).
    pub result: Result<CalibrationReport, CalibrateError>,
    /// Why it was calibrated from its whole streams in a second reading, if it was.
    pub full_pass: Option<FullPassReason>,
}

/// Why [`calibrate_log`] or [`calibrate_log_each`] failed.
#[derive(Debug, thiserror::Error)]
pub enum LogError<E> {
    /// Reading the log failed.
    #[error("{0}")]
    Read(E),
    /// The spill failed.
    #[error(transparent)]
    Spill(#[from] SpillError),
}

/// Calibrates the selected vehicles of a log that `read` hands over message by message
/// (each call reads the whole log once, in the same order), holding every aligned frame
/// in memory; the results in id order. [`calibrate_log_each`] with no spill.
pub fn calibrate_log<E>(
    selection: Selection,
    config: &CalibrationConfig,
    stream: StreamConfig,
    prior: &Prior,
    read: impl FnMut(&mut dyn FnMut(&Message)) -> Result<(), E>,
) -> Result<Vec<LogCalibration>, LogError<E>> {
    let mut out = Vec::new();
    calibrate_log_each(selection, config, stream, prior, None, read, |r| {
        out.push(r)
    })?;
    Ok(out)
}

/// Calibrates the selected vehicles of a log that `read` hands over message by message
/// (each call reads the whole log once, in the same order), and hands each result to
/// `emit`, in id order, as soon as it is ready. With a `spill`, the aligned frames are
/// kept there rather than in memory. One reading, unless a vehicle needs its whole
/// streams ([`Streamed::NeedsFullPass`]): then a second one keeps every geo message and
/// those vehicles' messages (in memory), calibrates each of them from those, and the
/// results after the first such vehicle wait for it.
pub fn calibrate_log_each<E>(
    selection: Selection,
    config: &CalibrationConfig,
    stream: StreamConfig,
    prior: &Prior,
    spill: Option<Box<dyn Spill>>,
    mut read: impl FnMut(&mut dyn FnMut(&Message)) -> Result<(), E>,
    mut emit: impl FnMut(LogCalibration),
) -> Result<(), LogError<E>> {
    let mut pass = StreamingCalibration::new(selection, *config, stream);
    if let Some(spill) = spill {
        pass = pass.with_spill(spill);
    }
    read(&mut |m| pass.push(m)).map_err(LogError::Read)?;
    // Once one vehicle waits for the second reading, the ones after it wait too (id order).
    let mut waiting: Vec<(VehicleId, Streamed)> = Vec::new();
    pass.finish(prior, |vehicle, outcome| match outcome {
        Streamed::Done(result) if waiting.is_empty() => emit(LogCalibration {
            vehicle,
            result,
            full_pass: None,
        }),
        other => waiting.push((vehicle, other)),
    })?;
    if waiting.is_empty() {
        return Ok(());
    }
    let again: BTreeSet<VehicleId> = waiting
        .iter()
        .filter(|(_, o)| matches!(o, Streamed::NeedsFullPass(_)))
        .map(|(v, _)| v.clone())
        .collect();
    let mut kept: Vec<Message> = Vec::new();
    read(&mut |m| {
        if matches!(m, Message::Geo(_)) || again.contains(m.vehicle()) {
            kept.push(m.clone());
        }
    })
    .map_err(LogError::Read)?;
    for (vehicle, outcome) in waiting {
        emit(match outcome {
            Streamed::Done(result) => LogCalibration {
                vehicle,
                result,
                full_pass: None,
            },
            Streamed::NeedsFullPass(reason) => LogCalibration {
                result: crate::calibrate::calibrate_messages(&kept, &vehicle, config, prior),
                vehicle,
                full_pass: Some(reason),
            },
        });
    }
    Ok(())
}
