//! One vehicle's calibrator, without transports: what a host does around the
//! engine's [`OnlineCalibrator`] — follow the targets its tracker names, notice lost
//! targets, count what it got, detect a moved pod, decide what to persist — as a type a
//! host drives with messages and clock ticks. It does no I/O; the host turns what it
//! returns into zenoh declarations, puts and state files.

use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use boresight_engine::clock_step::ClockStepWatch;
use boresight_engine::online::{OnlineCalibrator, PersistedState};
use boresight_schemas::fate::{Count, FrameReject};
use boresight_schemas::{Calibration, Message, MessageKind, Status, VehicleId};

use crate::persist;
use crate::settings::HostConfig;

/// A target the tracker named.
#[derive(Clone, Debug)]
struct Target {
    last_named: Instant,
    last_fix: Option<Instant>,
    alive: Option<bool>,
}

/// What the status reports beyond the engine's own counts.
#[derive(Clone, Copy, Debug, Default)]
struct Counters {
    own_messages: u64,
    peer_fixes: u64,
    bad_payloads: u64,
    lost_own_samples: u64,
}

/// A stream reported with several producers stays flagged this long after the last
/// report (reports come at most once a second while the producers alternate).
const SEVERAL_HOLD: Duration = Duration::from_secs(10);
/// Warnings about several producers or lost samples: at most one per this long.
const WARN_EVERY: Duration = Duration::from_secs(30);

/// What one tick produced.
#[derive(Debug)]
pub struct Tick {
    /// The calibration now, once there is one.
    pub calibration: Option<Calibration>,
    /// The status report.
    pub status: Status,
    /// Targets no frame named for `target_idle_s`: their geo subscription can go.
    pub dropped_targets: Vec<VehicleId>,
}

/// One vehicle's calibrator.
pub struct VehicleCalibrator {
    vehicle: VehicleId,
    calibrator: OnlineCalibrator,
    state_path: PathBuf,
    targets: BTreeMap<VehicleId, Target>,
    lost: BTreeSet<VehicleId>,
    counters: Counters,
    last_own: Instant,
    was_converged: bool,
    was_changed: bool,
    idle: Duration,
    silence: Duration,
    frame_wait: Duration,
    change_gate_sigma: f64,
    /// Own streams with several producers: when last reported.
    several: BTreeMap<MessageKind, Instant>,
    warned_several: Option<Instant>,
    warned_lost: Option<Instant>,
    /// The own streams' stamps against the vehicle's GNSS: a step of its clock.
    clock: ClockStepWatch,
    /// The origin of the arrival times the clock watch is given.
    started: Instant,
}

impl VehicleCalibrator {
    /// The calibrator of `vehicle`, resumed from its state file when there is one.
    pub fn start(vehicle: VehicleId, config: &HostConfig, now: Instant) -> Self {
        let state_path = persist::state_path(&config.serve.state_dir, &vehicle);
        let calibrator = match persist::load(&state_path, &vehicle) {
            Ok(Some(state)) => {
                let used = state.segment_used();
                tracing::info!(%vehicle, path = %state_path.display(), used, "resuming from the persisted calibration");
                OnlineCalibrator::resume(state, config.online, config.prior)
            }
            Ok(None) => OnlineCalibrator::new(vehicle.clone(), config.online, config.prior),
            Err(e) => {
                tracing::warn!(%vehicle, "ignoring the persisted state: {e:#}");
                OnlineCalibrator::new(vehicle.clone(), config.online, config.prior)
            }
        };
        let secs = |s: f64| Duration::from_secs_f64(s.max(0.0));
        Self {
            vehicle,
            calibrator,
            state_path,
            targets: BTreeMap::new(),
            lost: BTreeSet::new(),
            counters: Counters::default(),
            last_own: now,
            was_converged: false,
            was_changed: false,
            idle: secs(config.serve.target_idle_s),
            silence: secs(config.serve.target_silence_s),
            frame_wait: secs(config.online.frame_wait_s),
            change_gate_sigma: config.online.change_gate_sigma,
            several: BTreeMap::new(),
            warned_several: None,
            warned_lost: None,
            clock: ClockStepWatch::default(),
            started: now,
        }
    }

    /// The vehicle.
    pub fn vehicle(&self) -> &VehicleId {
        &self.vehicle
    }

    /// Its state file.
    pub fn state_path(&self) -> &std::path::Path {
        &self.state_path
    }

    /// Takes one message of the vehicle's own streams; returns a target its tracker
    /// names for the first time (the host subscribes to that target's geo).
    pub fn on_own(&mut self, message: &Message, now: Instant) -> Option<VehicleId> {
        self.counters.own_messages += 1;
        self.last_own = now;
        self.watch_clock(message, now);
        let mut new_target = None;
        if let Message::Track(t) = message {
            match self.targets.get_mut(&t.target) {
                Some(target) => target.last_named = now,
                None => {
                    tracing::info!(vehicle = %self.vehicle, target = %t.target, "following a new target");
                    self.targets.insert(
                        t.target.clone(),
                        Target {
                            last_named: now,
                            last_fix: None,
                            alive: None,
                        },
                    );
                    new_target = Some(t.target.clone());
                }
            }
        }
        self.calibrator.push(message);
        new_target
    }

    /// Names a step of the vehicle's clock (its frames after it are rejected as outliers
    /// or suspect targets, which alone would blame the targets).
    fn watch_clock(&mut self, message: &Message, now: Instant) {
        let arrived_ns =
            u64::try_from(now.duration_since(self.started).as_nanos()).unwrap_or(u64::MAX);
        match message {
            Message::Attitude(a) => self.clock.attitude(a.stamp_ns, arrived_ns),
            Message::Geo(g) if g.vehicle == self.vehicle => {
                if let Some(step) = self.clock.gnss(g.stamp_ns, arrived_ns) {
                    tracing::warn!(vehicle = %self.vehicle, step_s = step.step_s, at_gnss_ns = step.at_gnss_ns,
                        "the vehicle's own streams stepped {:+.2} s against its GNSS (its clock stepped?): \
                         frames from here on do not fit and are rejected until they agree again",
                        step.step_s);
                }
            }
            _ => {}
        }
    }

    /// Counts a sample of the own streams that did not convert or validate.
    pub fn on_own_bad(&mut self, reason: &dyn std::fmt::Display) {
        self.counters.bad_payloads += 1;
        tracing::debug!(vehicle = %self.vehicle, "bad own-stream sample: {reason}");
    }

    /// Counts own-stream samples that were sent and never received (the receiver fell
    /// behind); warns at most every 30 s.
    pub fn on_lost_own(&mut self, samples: u64, now: Instant) {
        self.counters.lost_own_samples += samples;
        if self
            .warned_lost
            .is_none_or(|t| now.duration_since(t) >= WARN_EVERY)
        {
            self.warned_lost = Some(now);
            tracing::warn!(vehicle = %self.vehicle, lost = samples, total = self.counters.lost_own_samples,
                "own-stream samples lost before the calibrator read them (it fell behind: stopped, or starved of CPU)");
        }
    }

    /// More than one producer publishes `stream` (a second bridge or replay, a forger on
    /// the vehicle): flagged in the status while it lasts; warns at most every 30 s.
    pub fn on_several_producers(&mut self, stream: MessageKind, now: Instant) {
        self.several.insert(stream, now);
        if self
            .warned_several
            .is_none_or(|t| now.duration_since(t) >= WARN_EVERY)
        {
            self.warned_several = Some(now);
            tracing::warn!(vehicle = %self.vehicle, stream = stream.as_str(),
                "more than one producer publishes this own stream: samples that disagree are rejected, but check what else runs on the vehicle");
        }
    }

    /// Takes a followed target's fix (already checked against its key).
    pub fn on_target_geo(&mut self, message: &Message, now: Instant) {
        self.counters.peer_fixes += 1;
        if let Some(t) = self.targets.get_mut(message.vehicle()) {
            t.last_fix = Some(now);
        }
        self.calibrator.push(message);
    }

    /// Counts `n` payloads on a followed target's key that were not believed.
    pub fn on_bad_payloads(&mut self, n: u64, target: &VehicleId) {
        self.counters.bad_payloads += n;
        tracing::debug!(vehicle = %self.vehicle, %target, n, "bad payloads on a followed target's key");
    }

    /// A liveliness token appeared or went away.
    pub fn on_presence(&mut self, vehicle: &VehicleId, alive: bool) {
        if let Some(t) = self.targets.get_mut(vehicle) {
            t.alive = Some(alive);
        }
    }

    /// Aligns and accumulates the frames that are ready.
    pub fn process(&mut self) {
        self.calibrator.process();
        for target in self.calibrator.take_new_suspects() {
            tracing::warn!(vehicle = %self.vehicle, %target, "suspect target: its broadcast positions disagree with what the pod sees; its frames are left out");
        }
    }

    /// The periodic work: align what waits, solve, judge targets, report. `dropped`
    /// counts events the host could not deliver.
    pub fn tick(&mut self, now: Instant, dropped: u64) -> Tick {
        self.several
            .retain(|_, at| now.duration_since(*at) <= SEVERAL_HOLD);
        self.process();
        if now.duration_since(self.last_own) > self.frame_wait && self.calibrator.pending() > 0 {
            // The streams stopped (end of a flight or a replay): what is queued will get
            // no later samples; align it now.
            self.calibrator.flush();
            self.process();
        }
        let calibration = self.calibrator.solve();
        if let Some(cal) = &calibration {
            if cal.converged && !self.was_converged {
                tracing::info!(vehicle = %self.vehicle, yaw_deg = cal.yaw_rad.to_degrees(), pitch_deg = cal.pitch_rad.to_degrees(),
                    roll_deg = cal.roll_rad.to_degrees(), used = cal.observations_used, "converged: calibration usable");
            }
            if cal.change_detected && !self.was_changed {
                tracing::warn!(vehicle = %self.vehicle, "fresh data disagree with the persisted calibration by more than {}σ: the pod moved; recalibrating from fresh data", self.change_gate_sigma);
            }
            self.was_converged = cal.converged;
            self.was_changed = cal.change_detected;
        }
        let dropped_targets = self.update_targets(now);
        Tick {
            status: self.status(dropped),
            calibration,
            dropped_targets,
        }
    }

    /// What to persist, with `calibration` (the last tick's) as the estimate to show
    /// on resume. Taken only when a state file is due: it copies the whole state.
    pub fn snapshot(&self, calibration: Option<Calibration>) -> PersistedState {
        self.calibrator.snapshot(calibration)
    }

    /// Forces every queued frame through (shutdown) and returns the final calibration
    /// and state.
    pub fn finish(&mut self) -> (Option<Calibration>, PersistedState) {
        self.calibrator.flush();
        let calibration = self.calibrator.solve();
        let snapshot = self.calibrator.snapshot(calibration.clone());
        (calibration, snapshot)
    }

    fn update_targets(&mut self, now: Instant) -> Vec<VehicleId> {
        let mut dropped = Vec::new();
        let vehicle = &self.vehicle;
        let idle = self.idle;
        self.targets.retain(|target, t| {
            let keep = now.duration_since(t.last_named) < idle;
            if !keep {
                tracing::info!(%vehicle, %target, "no longer tracked: geo subscription dropped");
                dropped.push(target.clone());
            }
            keep
        });
        for (target, t) in &self.targets {
            let silent = t
                .last_fix
                .is_none_or(|f| now.duration_since(f) > self.silence)
                && now.duration_since(t.last_named) > self.silence;
            let is_lost = t.alive == Some(false) || silent;
            if is_lost && self.lost.insert(target.clone()) {
                tracing::warn!(%vehicle, %target, "target lost (liveliness gone or geo silent); keeping the estimate");
            } else if !is_lost && self.lost.remove(target) {
                tracing::info!(%vehicle, %target, "target back");
            }
        }
        let targets = &self.targets;
        self.lost.retain(|t| targets.contains_key(t));
        dropped
    }

    fn status(&self, dropped: u64) -> Status {
        let mut rejected: Vec<(FrameReject, Count)> = self
            .calibrator
            .rejected()
            .iter()
            .map(|(k, v)| (*k, *v))
            .collect();
        if dropped > 0 {
            rejected.push((FrameReject::DroppedEvents, dropped));
        }
        Status {
            vehicle: self.vehicle.clone(),
            stamp_ns: wall_ns(),
            current_target: self.calibrator.current_target().cloned(),
            subscribed_targets: self.targets.keys().cloned().collect(),
            lost_targets: self.lost.iter().cloned().collect(),
            own_messages: self.counters.own_messages,
            peer_fixes: self.counters.peer_fixes,
            bad_payloads: self.counters.bad_payloads,
            rejected,
            suspect_targets: self.calibrator.suspect_targets().cloned().collect(),
            rejected_samples: self.calibrator.rejected_samples().into_iter().collect(),
            lost_own_samples: self.counters.lost_own_samples,
            multiple_producers: self.several.keys().copied().collect(),
            // The host fills these from its persistence thread (see `host::Loop::tick`).
            state_write_failures: 0,
            state_write_error: None,
        }
    }
}

/// Wall-clock time, ns since the Unix epoch.
pub fn wall_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}
