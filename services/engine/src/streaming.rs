//! Offline calibration of many vehicles in one pass over a log, in memory bounded by the
//! number of vehicles and their frames rather than by the log's length.
//!
//! [`crate::calibrate::calibrate_messages`] holds every message and aligns each frame
//! against whole streams. Here each message is taken in as it is read: a frame is aligned
//! as soon as nothing later in the log can change its alignment, and every stream sample
//! older than what the frames still waiting need is dropped. What is kept per vehicle: a
//! few seconds of its streams, the frames still waiting, and one [`Observation`] per
//! aligned frame (the robust solve iterates over all of them).
//!
//! The answer is the batch one, exactly: a frame is aligned only when its result is final
//! under an order the log is checked to have, and a vehicle whose log breaks that order,
//! or whose residuals call for the [`crate::diagnose`] re-alignment at other time offsets
//! (which needs the whole streams), is handed back as [`Streamed::NeedsFullPass`] for the
//! caller to calibrate from its messages with `calibrate_messages`. The order checked:
//!
//! * each bracketed stream (a vehicle's attitude, gimbal, every vehicle's geo) is in stamp
//!   order: a frame whose streams each have a sample after it is then aligned for good;
//! * camera and mount messages are not stamped at or before a frame already aligned;
//! * no frame (track) is stamped more than [`StreamConfig::window_ns`] before the newest
//!   stamp read, the horizon before which samples are dropped;
//! * a target whose fixes were all one point when a frame used it as such (a surveyed
//!   point) stays one point.

use std::collections::{BTreeMap, BTreeSet, HashMap};

use boresight_schemas::{Message, Track, VehicleId};

use crate::align::{Aligner, OwnInputs};
use crate::calibrate::{CalibrateError, CalibrationConfig, CalibrationReport, calibrate_candidates};
use crate::observation::{Observation, build_observation};
use crate::wahba::Prior;

/// Limits of the streaming pass.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StreamConfig {
    /// How far before the newest stamp read a frame may still come, ns (default 10 s): the
    /// horizon before which stream samples are dropped. A log's streams interleave within
    /// milliseconds; a tracker's latency is well under a second.
    pub window_ns: u64,
}

impl Default for StreamConfig {
    fn default() -> Self {
        Self {
            window_ns: 10_000_000_000,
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
    /// A bracketed stream went back in time.
    #[error("its {0} stream is not in stamp order")]
    StreamOutOfOrder(&'static str),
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
    seq: u64,
}

/// An aligned frame's observation.
#[derive(Clone, Debug)]
struct Candidate {
    observation: Observation,
    seq: u64,
    target: VehicleId,
}

/// One vehicle's streaming state.
struct Streamer {
    aligner: Aligner,
    /// Frames whose own streams are not final yet.
    own_pending: Vec<Pending>,
    /// Frames whose own streams are aligned, waiting for their target's.
    target_pending: Vec<(Pending, OwnInputs)>,
    candidates: Vec<Candidate>,
    rejected: BTreeMap<String, usize>,
    /// Latest stamp of a frame whose own streams were aligned.
    own_aligned_max_ns: Option<u64>,
    /// Frames before this are too late (their samples are dropped).
    floor_ns: u64,
    /// Targets that frames used as surveyed points.
    static_used: BTreeSet<VehicleId>,
    /// Targets the vehicle's frames named (their geo is delivered here).
    targets: BTreeSet<VehicleId>,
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
    /// Target → the vehicles whose frames named it.
    subscribers: HashMap<VehicleId, Vec<usize>>,
    geo_disorder: Option<FullPassReason>,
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
            index: HashMap::new(),
            subscribers: HashMap::new(),
            geo_disorder: None,
        }
    }

    /// Takes in the log's next message.
    pub fn push(&mut self, message: &Message) {
        let stamp_ns = message.stamp_ns();
        self.newest_ns = self.newest_ns.max(stamp_ns);
        if let Message::Geo(g) = message {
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
                self.vehicles[i].1.push_geo(message, &self.config, self.newest_ns, &self.stream);
            }
            if let Some(list) = self.subscribers.get(&g.vehicle) {
                for &i in list {
                    if self.vehicles[i].0 != g.vehicle {
                        self.vehicles[i].1.push_geo(
                            message,
                            &self.config,
                            self.newest_ns,
                            &self.stream,
                        );
                    }
                }
            }
            return;
        }
        let vehicle = message.vehicle();
        let i = match self.index.get(vehicle) {
            Some(&i) => i,
            None => {
                if !self.selection.contains(vehicle) {
                    return;
                }
                let mut aligner = Aligner::new(vehicle.clone(), self.config.sync);
                aligner.copy_geo_from(&self.seed, vehicle);
                let streamer = Streamer {
                    aligner,
                    own_pending: Vec::new(),
                    target_pending: Vec::new(),
                    candidates: Vec::new(),
                    rejected: BTreeMap::new(),
                    own_aligned_max_ns: None,
                    floor_ns: self.seed_floor_ns,
                    static_used: BTreeSet::new(),
                    targets: BTreeSet::new(),
                    tracks: 0,
                    full_pass: self.geo_disorder.clone(),
                    pruned_at_ns: 0,
                };
                self.vehicles.push((vehicle.clone(), streamer));
                self.index.insert(vehicle.clone(), self.vehicles.len() - 1);
                self.vehicles.len() - 1
            }
        };
        if let Message::Track(t) = message
            && t.target != *vehicle
            && !self.vehicles[i].1.targets.contains(&t.target)
        {
            let streamer = &mut self.vehicles[i].1;
            streamer.targets.insert(t.target.clone());
            if t.stamp_ns < self.seed_floor_ns {
                streamer.give_up(FullPassReason::LateFrame);
            } else if streamer.full_pass.is_none() {
                streamer.aligner.copy_geo_from(&self.seed, &t.target);
            }
            self.subscribers
                .entry(t.target.clone())
                .or_default()
                .push(i);
        }
        self.vehicles[i]
            .1
            .push_own(message, &self.config, self.newest_ns, &self.stream);
    }

    /// Every selected vehicle's outcome (for [`Selection::All`], every vehicle with
    /// tracks), in the order of their ids.
    pub fn finish(self, prior: &Prior) -> Vec<(VehicleId, Streamed)> {
        let config = self.config;
        let mut out: BTreeMap<VehicleId, Streamed> = BTreeMap::new();
        for (vehicle, mut streamer) in self.vehicles {
            if streamer.tracks == 0 {
                continue;
            }
            if let Some(reason) = streamer.full_pass.take() {
                out.insert(vehicle, Streamed::NeedsFullPass(reason));
                continue;
            }
            let result = streamer.finish(&vehicle, &config, prior);
            let streamed = match result {
                Ok(report) if crate::diagnose::misfit(&report) => {
                    Streamed::NeedsFullPass(FullPassReason::Misfit)
                }
                other => Streamed::Done(other),
            };
            out.insert(vehicle, streamed);
        }
        if let Selection::Only(set) = &self.selection {
            for vehicle in set {
                out.entry(vehicle.clone()).or_insert_with(|| {
                    Streamed::Done(Err(CalibrateError::NoTracks(vehicle.clone())))
                });
            }
        }
        out.into_iter().collect()
    }
}

impl Streamer {
    fn give_up(&mut self, reason: FullPassReason) {
        if self.full_pass.is_none() {
            self.full_pass = Some(reason);
            // Nothing of the streaming state is needed any more.
            self.aligner = Aligner::new(self.aligner.vehicle().clone(), Default::default());
            self.own_pending = Vec::new();
            self.target_pending = Vec::new();
            self.candidates = Vec::new();
        }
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
        let [attitude_newest, gimbal_newest, _] = self.aligner.own_bracket_newest();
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
                if attitude_newest.is_some_and(|t| a.stamp_ns < t) {
                    return self.give_up(FullPassReason::StreamOutOfOrder("attitude"));
                }
                self.aligner.push(message);
                self.resolve_own(config);
            }
            Message::Gimbal(g) => {
                if gimbal_newest.is_some_and(|t| g.stamp_ns < t) {
                    return self.give_up(FullPassReason::StreamOutOfOrder("gimbal"));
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
                    seq: self.tracks as u64,
                });
                self.resolve_own(config);
            }
            Message::Geo(_) => {}
        }
        self.prune(newest_ns, stream);
    }

    fn push_geo(
        &mut self,
        message: &Message,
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
        self.aligner.push(message);
        if self.static_used.contains(&g.vehicle)
            && self
                .aligner
                .geo_state(&g.vehicle)
                .is_some_and(|(_, is_static)| !is_static)
        {
            return self.give_up(FullPassReason::StaticTargetMoved(g.vehicle.clone()));
        }
        if &g.vehicle == self.aligner.vehicle() {
            self.resolve_own(config);
        }
        if !self.target_pending.is_empty() {
            self.resolve_targets(config, false);
        }
        self.prune(newest_ns, stream);
    }

    /// Aligns the own streams of every waiting frame they are final for: each bracketed
    /// stream has a sample after the frame (later samples, in stamp order, come after it).
    fn resolve_own(&mut self, config: &CalibrationConfig) {
        if self.own_pending.is_empty() {
            return;
        }
        let newest = self.aligner.own_bracket_newest();
        let mut resolved = false;
        let mut i = 0;
        while i < self.own_pending.len() {
            let t = self.own_pending[i].track.stamp_ns;
            if newest.iter().all(|n| n.is_some_and(|n| n > t)) {
                let pending = self.own_pending.remove(i);
                self.align_own(pending);
                resolved = true;
            } else {
                i += 1;
            }
        }
        if resolved {
            self.resolve_targets(config, false);
        }
    }

    fn align_own(&mut self, pending: Pending) {
        let t = pending.track.stamp_ns;
        self.own_aligned_max_ns = Some(self.own_aligned_max_ns.map_or(t, |m| m.max(t)));
        match self.aligner.own_at(t) {
            Ok(own) => self.target_pending.push((pending, own)),
            Err(reason) => *self.rejected.entry(reason.key()).or_default() += 1,
        }
    }

    /// Aligns the target of every frame whose target stream is final for it (a surveyed
    /// point, or a fix after the frame); with `all`, every frame (the log has ended).
    fn resolve_targets(&mut self, config: &CalibrationConfig, all: bool) {
        let mut i = 0;
        while i < self.target_pending.len() {
            let track = &self.target_pending[i].0.track;
            let ready = all
                || match self.aligner.geo_state(&track.target) {
                    None => false,
                    Some((_, true)) => {
                        if !self.static_used.contains(&track.target) {
                            self.static_used.insert(track.target.clone());
                        }
                        true
                    }
                    Some((newest, false)) => newest.is_some_and(|n| n > track.stamp_ns),
                };
            if !ready {
                i += 1;
                continue;
            }
            let (pending, own) = self.target_pending.swap_remove(i);
            let result = self
                .aligner
                .align_target(&own, &pending.track)
                .and_then(|inputs| Ok(build_observation(&inputs, config.geodesy, &config.weights)?));
            match result {
                Ok(observation) => self.candidates.push(Candidate {
                    observation,
                    seq: pending.seq,
                    target: pending.track.target,
                }),
                Err(reason) => *self.rejected.entry(reason.key()).or_default() += 1,
            }
        }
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
            .fold(horizon, u64::min);
        let own_floor = own_floor.max(self.floor_ns);
        self.floor_ns = own_floor;
        self.aligner.prune_own_before(own_floor);
        let vehicle = self.aligner.vehicle().clone();
        self.aligner.prune_geo_before(&vehicle, own_floor);
        let targets: Vec<VehicleId> = self
            .aligner
            .geo_vehicles()
            .filter(|v| **v != vehicle)
            .cloned()
            .collect();
        for target in targets {
            let floor = self
                .target_pending
                .iter()
                .filter(|(p, _)| p.track.target == target)
                .map(|(p, _)| p.track.stamp_ns)
                .fold(own_floor, u64::min);
            self.aligner.prune_geo_before(&target, floor);
        }
    }

    fn finish(
        &mut self,
        vehicle: &VehicleId,
        config: &CalibrationConfig,
        prior: &Prior,
    ) -> Result<CalibrationReport, CalibrateError> {
        let mut pending = std::mem::take(&mut self.own_pending);
        pending.sort_by_key(|p| p.seq);
        for p in pending {
            self.align_own(p);
        }
        self.resolve_targets(config, true);
        let mut candidates = std::mem::take(&mut self.candidates);
        // The batch order: tracks by stamp, as read among equal stamps.
        candidates.sort_by_key(|c| (c.observation.stamp_ns, c.seq));
        let tagged = candidates
            .iter()
            .map(|c| (c.observation, &c.target))
            .collect();
        calibrate_candidates(
            vehicle,
            tagged,
            std::mem::take(&mut self.rejected),
            config,
            prior,
        )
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

/// Calibrates the selected vehicles of a log that `read` hands over message by message
/// (each call reads the whole log once, in the same order). One reading, unless a vehicle
/// needs its whole streams ([`Streamed::NeedsFullPass`]): then a second one keeps every
/// geo message and those vehicles' messages, and calibrates each of them from those.
pub fn calibrate_log<E>(
    selection: Selection,
    config: &CalibrationConfig,
    stream: StreamConfig,
    prior: &Prior,
    mut read: impl FnMut(&mut dyn FnMut(&Message)) -> Result<(), E>,
) -> Result<Vec<LogCalibration>, E> {
    let mut pass = StreamingCalibration::new(selection, *config, stream);
    read(&mut |m| pass.push(m))?;
    let outcomes = pass.finish(prior);
    let again: BTreeSet<VehicleId> = outcomes
        .iter()
        .filter(|(_, o)| matches!(o, Streamed::NeedsFullPass(_)))
        .map(|(v, _)| v.clone())
        .collect();
    let mut kept: Vec<Message> = Vec::new();
    if !again.is_empty() {
        read(&mut |m| {
            if matches!(m, Message::Geo(_)) || again.contains(m.vehicle()) {
                kept.push(m.clone());
            }
        })?;
    }
    Ok(outcomes
        .into_iter()
        .map(|(vehicle, outcome)| match outcome {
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
        })
        .collect())
}
