//! The fleet as the view sees it: the newest calibration, status, GNSS fix, target fix
//! and liveliness of every vehicle, a bounded history of each calibrator's estimate, and
//! the changes since any earlier moment (so that a page updates only what changed).
//!
//! SI inside (radians, metres, nanoseconds); [`Row`] and [`HistoryPoint`] are the edge
//! and speak degrees. Memory is bounded: at most [`Limits::max_vehicles`] vehicles, each
//! with at most [`Limits::history_len`] history points; vehicles that are gone (no
//! liveliness token) and silent for [`Limits::forget_after`] are forgotten.

use std::collections::{BTreeMap, HashMap, VecDeque};
use std::time::Duration;

use boresight_engine::geodesy::{GeodesyModel, Geodetic};
use boresight_schemas::{Calibration, CalibrationState, Geo, Status, VehicleId};
use boresight_transport::bus::CalibrationAnswers;
use serde::Serialize;

/// How much the model keeps.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Limits {
    /// Vehicles kept at most; newcomers beyond are counted and ignored.
    pub max_vehicles: usize,
    /// History points kept per vehicle (the oldest go first).
    pub history_len: usize,
    /// A history point at most this often per vehicle (by the calibration's stamp),
    /// unless the state changes.
    pub history_period: Duration,
    /// A vehicle without a liveliness token and silent this long is forgotten.
    pub forget_after: Duration,
    /// Removals remembered for the deltas of slow pages (older ones get a full table).
    pub removal_log_len: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_vehicles: 5_000,
            // 10 min at one point per second: 5 000 vehicles × 600 points × 72 B ≈ 216 MB
            // at the very most; 1 000 vehicles ≈ 43 MB.
            history_len: 600,
            history_period: Duration::from_secs(1),
            forget_after: Duration::from_secs(600),
            removal_log_len: 1_024,
        }
    }
}

/// What a vehicle's calibration is doing, as the page colours it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum State {
    /// Different calibrations answered for it (two calibrators, or a forger that got
    /// through): none is shown as its calibration.
    Conflict,
    /// A calibrator runs but σ is not yet under the threshold (or nothing published yet).
    Learning,
    /// Not every axis is determined by the flight so far: one is held at the prior.
    HeldAxis,
    /// σ of yaw and pitch are under the threshold: the calibration is usable.
    Converged,
    /// The data disagree with the persisted calibration: recalibrating.
    ChangeDetected,
    /// No calibrator publishes for it: a ground unit or another cooperative target.
    Target,
}

/// Whether a calibrating vehicle's tracker has its target in view now: apart from the
/// calibration's [`State`], which a target gone out of view (the end of a flight) does
/// not change.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Tracking {
    /// The target the tracker follows is there.
    InView,
    /// The target the tracker follows has vanished (liveliness lost or geo silent).
    Lost,
    /// No target followed (or no status heard).
    Idle,
}

impl Tracking {
    /// From a calibrator's status.
    pub fn of(status: Option<&Status>) -> Self {
        let Some(s) = status else {
            return Self::Idle;
        };
        match &s.current_target {
            Some(t) if s.lost_targets.contains(t) => Self::Lost,
            Some(_) => Self::InView,
            None if !s.lost_targets.is_empty() => Self::Lost,
            None => Self::Idle,
        }
    }
}

impl State {
    /// Every state, in the order the page lists them.
    pub const ALL: [State; 6] = [
        Self::Conflict,
        Self::Learning,
        Self::HeldAxis,
        Self::Converged,
        Self::ChangeDetected,
        Self::Target,
    ];

    /// The name on the wire (JSON): the calibration state's key, or "target".
    pub fn as_str(self) -> &'static str {
        self.calibration_state()
            .map_or("target", CalibrationState::key)
    }

    /// The words the page shows: those of the calibration state it stands for
    /// ([`CalibrationState::words`]), or "target".
    pub fn label(self) -> &'static str {
        match self.calibration_state() {
            Some(s) => s.words(),
            None => "target",
        }
    }

    /// The calibration state this is, or `None` for a target (no calibrator).
    pub fn calibration_state(self) -> Option<CalibrationState> {
        Some(match self {
            Self::Conflict => CalibrationState::Conflict,
            Self::Learning => CalibrationState::Learning,
            Self::HeldAxis => CalibrationState::HeldAxis,
            Self::Converged => CalibrationState::Converged,
            Self::ChangeDetected => CalibrationState::ChangeDetected,
            Self::Target => return None,
        })
    }

    /// The state of a vehicle's calibration from what it published: the calibration's own
    /// verdict ([`CalibrationState::of_calibration`]: a change first); learning while
    /// only a status was heard. Whether its target is in view now is [`Tracking`], apart.
    pub fn of(calibration: Option<&Calibration>, status: Option<&Status>) -> Self {
        let Some(c) = calibration else {
            return if status.is_none() {
                Self::Target
            } else {
                Self::Learning
            };
        };
        match CalibrationState::of_calibration(c) {
            CalibrationState::ChangeDetected => Self::ChangeDetected,
            CalibrationState::Converged => Self::Converged,
            CalibrationState::HeldAxis => Self::HeldAxis,
            _ => Self::Learning,
        }
    }
}

impl Tracking {
    /// Every tracking state.
    pub const ALL: [Tracking; 3] = [Self::InView, Self::Lost, Self::Idle];

    /// The name on the wire (JSON).
    pub fn as_str(self) -> &'static str {
        match self {
            Self::InView => "in_view",
            Self::Lost => "lost",
            Self::Idle => "idle",
        }
    }

    /// The words the page shows beside a row's state (none unless the target is lost).
    pub fn label(self) -> &'static str {
        match self {
            Self::Lost => CalibrationState::TargetLost.words(),
            Self::InView | Self::Idle => "",
        }
    }
}

/// The page's vocabulary, served as `/vocabulary.js` so that the script names states
/// with the server's words: the states in the page's order with their labels, and the
/// tracking labels.
pub fn vocabulary() -> serde_json::Value {
    serde_json::json!({
        "states": State::ALL
            .iter()
            .map(|s| serde_json::json!({ "key": s.as_str(), "label": s.label() }))
            .collect::<Vec<_>>(),
        "tracking": Tracking::ALL
            .iter()
            .map(|t| (t.as_str().to_string(), serde_json::Value::from(t.label())))
            .collect::<serde_json::Map<_, _>>(),
    })
}

/// A position in the view's local plane: metres east, north and up of the anchor (the
/// first fix the view received), on the WGS84 tangent plane there.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct LocalPosition {
    /// East of the anchor, metres.
    pub east_m: f64,
    /// North of the anchor, metres.
    pub north_m: f64,
    /// Up from the anchor, metres.
    pub up_m: f64,
}

/// One point of a vehicle's history (degrees: the edge).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct HistoryPoint {
    /// Exposure time of the newest frame in the estimate, ns since the Unix epoch.
    pub stamp_ns: u64,
    /// Estimate [yaw, pitch, roll], degrees.
    pub estimate_deg: [f64; 3],
    /// 1σ [yaw, pitch, roll], degrees.
    pub sigma_deg: [f64; 3],
    /// Observations in the estimate.
    pub observations: u64,
    /// The state then.
    pub state: State,
}

#[derive(Clone, Copy, Debug)]
struct Sample {
    stamp_ns: u64,
    estimate_rad: [f64; 3],
    sigma_rad: [f64; 3],
    observations: u64,
    state: State,
}

impl Sample {
    fn to_point(self) -> HistoryPoint {
        HistoryPoint {
            stamp_ns: self.stamp_ns,
            estimate_deg: self.estimate_rad.map(f64::to_degrees),
            sigma_deg: self.sigma_rad.map(f64::to_degrees),
            observations: self.observations,
            state: self.state,
        }
    }
}

#[derive(Debug, Default)]
struct Entry {
    calibration: Option<Calibration>,
    status: Option<Status>,
    position: Option<LocalPosition>,
    target_fix: Option<LocalPosition>,
    alive: Option<bool>,
    /// Model clock of the last thing heard, ns.
    heard_ns: u64,
    /// Wall clock of the last thing heard, ms since the Unix epoch (for the page's age).
    heard_unix_ms: u64,
    /// The model's change counter when the row last changed.
    changed: u64,
    history: VecDeque<Sample>,
    /// Different answers to the last query that asked for it.
    conflict: Option<Conflict>,
    /// GNSS stamp of its newest own fix, ns (0: none yet).
    geo_stamp_ns: u64,
}

/// Different calibrations answered for one vehicle.
#[derive(Debug, Clone)]
struct Conflict {
    /// Each answer's [yaw, pitch, roll], radians.
    answers_rad: Vec<[f64; 3]>,
    /// Model time of the query that found it, ns.
    found_ns: u64,
}

/// A conflict no query confirmed for this long is forgotten (a calibrator that stopped
/// answering cannot be told apart from one that stopped conflicting).
const CONFLICT_HOLD: Duration = Duration::from_secs(30);

impl Entry {
    fn state(&self) -> State {
        if self.conflict.is_some() {
            State::Conflict
        } else {
            State::of(self.calibration.as_ref(), self.status.as_ref())
        }
    }
}

/// One vehicle as the page shows it (degrees: the edge).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Row {
    /// The vehicle.
    pub id: String,
    /// Its calibration's state.
    pub state: State,
    /// Whether its tracker has its target in view now.
    pub tracking: Tracking,
    /// In conflict: every answer's [yaw, pitch, roll], degrees (else empty).
    pub conflict_answers_deg: Vec<[f64; 3]>,
    /// Whether its liveliness token is up (`None`: never heard of one).
    pub alive: Option<bool>,
    /// When the view last heard of it, ms since the Unix epoch.
    pub heard_unix_ms: u64,
    /// Installation error [yaw, pitch, roll], degrees (3-2-1), if calibrated.
    pub estimate_deg: Option<[f64; 3]>,
    /// 1σ [yaw, pitch, roll], degrees.
    pub sigma_deg: Option<[f64; 3]>,
    /// Observations in the estimate.
    pub observations: Option<u64>,
    /// Frames rejected since the calibrator started.
    pub rejected: Option<u64>,
    /// Observations per target, in id order.
    pub targets: Vec<(String, u64)>,
    /// Whether all three axes are determined.
    pub observable: Option<bool>,
    /// Whether the calibration is usable.
    pub converged: Option<bool>,
    /// Whether a change from the persisted calibration was detected.
    pub change_detected: Option<bool>,
    /// The calibration's stamp, ns since the Unix epoch.
    pub stamp_ns: Option<u64>,
    /// The target its tracker follows now.
    pub current_target: Option<String>,
    /// Targets it reports lost.
    pub lost_targets: Vec<String>,
    /// Where it is in the local plane.
    pub position: Option<LocalPosition>,
    /// Where its tracker's object was located (its `target_fix`), in the local plane.
    pub target_fix: Option<LocalPosition>,
}

/// The fleet in numbers, for the top of the page.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Aggregates {
    /// Vehicles known: those with a calibrator and the targets.
    pub vehicles: usize,
    /// Vehicles with a calibrator.
    pub calibrators: usize,
    /// Vehicles without one: ground units and other cooperative targets.
    pub targets: usize,
    /// Calibrating vehicles whose tracker has lost its target.
    pub target_lost: usize,
    /// Vehicles whose liveliness token is up.
    pub alive: usize,
    /// Vehicles per state (every state listed, zeros included).
    pub by_state: BTreeMap<&'static str, usize>,
    /// The largest σ per axis [yaw, pitch, roll] among calibrated vehicles, degrees,
    /// with the vehicle it belongs to.
    pub worst_sigma_deg: [Option<(String, f64)>; 3],
    /// The fleet's centroid in the local plane.
    pub centroid: Option<LocalPosition>,
    /// The anchor of the local plane: latitude and longitude, degrees; height, metres.
    pub anchor_lat_lon_deg_alt_m: Option<[f64; 3]>,
    /// Payloads that did not decode or validate, dropped.
    pub bad_payloads: u64,
    /// Vehicles ignored because the model was full.
    pub refused_vehicles: u64,
    /// GNSS time from the oldest stamp seen to the newest, s: the flight's elapsed time
    /// (`None` before the first).
    pub flight_s: Option<f64>,
}

/// What changed since an earlier moment.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Delta {
    /// The model's change counter now: pass it back for the next delta.
    pub seq: u64,
    /// True when `rows` is the whole fleet (the page drops rows it does not see).
    pub full: bool,
    /// Wall clock now, ms since the Unix epoch.
    pub now_unix_ms: u64,
    /// The rows that changed (or all of them).
    pub rows: Vec<Row>,
    /// Vehicles forgotten since (empty when `full`).
    pub removed: Vec<String>,
    /// The fleet in numbers.
    pub aggregates: Aggregates,
}

/// The whole fleet.
#[derive(Debug)]
pub struct Fleet {
    limits: Limits,
    vehicles: HashMap<VehicleId, Entry>,
    anchor: Option<Geodetic>,
    seq: u64,
    removals: VecDeque<(u64, VehicleId)>,
    bad_payloads: u64,
    refused_vehicles: u64,
    /// The oldest and newest GNSS stamps seen (own fixes and calibrations), ns: the
    /// flight's elapsed time.
    stamps_ns: Option<(u64, u64)>,
}

/// How far back a vehicle's own fix must go to mean its flight started again, ns: far
/// more than fixes reorder on their way (milliseconds), far less than a flight.
const RESTART_NS: u64 = 5_000_000_000;

/// Wall clock, ms since the Unix epoch (0 if the clock is before it).
pub fn unix_ms() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_millis()).unwrap_or(u64::MAX))
}

impl Fleet {
    /// An empty fleet.
    pub fn new(limits: Limits) -> Self {
        Self {
            limits: Limits {
                max_vehicles: limits.max_vehicles.max(1),
                history_len: limits.history_len.max(1),
                ..limits
            },
            vehicles: HashMap::new(),
            anchor: None,
            seq: 0,
            removals: VecDeque::new(),
            bad_payloads: 0,
            refused_vehicles: 0,
            stamps_ns: None,
        }
    }

    /// Widens the span of stamps seen by `stamp_ns` (0: none).
    fn saw_stamp(&mut self, stamp_ns: u64) {
        if stamp_ns == 0 {
            return;
        }
        self.stamps_ns = Some(match self.stamps_ns {
            None => (stamp_ns, stamp_ns),
            Some((first, newest)) => (first.min(stamp_ns), newest.max(stamp_ns)),
        });
    }

    /// Vehicles known.
    pub fn len(&self) -> usize {
        self.vehicles.len()
    }

    /// Whether `vehicle` is known.
    pub fn contains(&self, vehicle: &VehicleId) -> bool {
        self.vehicles.contains_key(vehicle)
    }

    /// True when no vehicle is known.
    pub fn is_empty(&self) -> bool {
        self.vehicles.is_empty()
    }

    /// The entry of `vehicle`, created if there is room; marks it changed at `now_ns`.
    fn touch(&mut self, vehicle: &VehicleId, now_ns: u64) -> Option<&mut Entry> {
        if !self.vehicles.contains_key(vehicle) {
            if self.vehicles.len() >= self.limits.max_vehicles {
                self.refused_vehicles += 1;
                return None;
            }
            self.vehicles.insert(vehicle.clone(), Entry::default());
        }
        self.seq += 1;
        let seq = self.seq;
        let entry = self.vehicles.get_mut(vehicle)?;
        entry.changed = seq;
        entry.heard_ns = now_ns;
        entry.heard_unix_ms = unix_ms();
        Some(entry)
    }

    /// A calibration arrived (already checked against its key) at model time `now_ns`.
    pub fn on_calibration(&mut self, calibration: Calibration, now_ns: u64) {
        let limits = self.limits;
        let stamp_ns = calibration.stamp_ns;
        let Some(entry) = self.touch(&calibration.vehicle.clone(), now_ns) else {
            return;
        };
        let state = if entry.conflict.is_some() {
            State::Conflict
        } else {
            State::of(Some(&calibration), entry.status.as_ref())
        };
        let sample = Sample {
            stamp_ns: calibration.stamp_ns,
            estimate_rad: [
                calibration.yaw_rad,
                calibration.pitch_rad,
                calibration.roll_rad,
            ],
            sigma_rad: calibration.sigma_rad,
            observations: calibration.observations_used,
            state,
        };
        // A calibrator publishes before its first frame (no estimate, stamp 0): that is
        // not a point of the estimate's history.
        let estimate = calibration.observations_used > 0 && calibration.stamp_ns > 0;
        let due = estimate
            && match entry.history.back() {
                None => true,
                Some(last) => {
                    let period_ns = u64::try_from(limits.history_period.as_nanos()).unwrap_or(0);
                    // A stamp that went back replaces the points after it (below).
                    sample.stamp_ns < last.stamp_ns
                        || sample.stamp_ns - last.stamp_ns >= period_ns
                        || sample.state != last.state
                }
            };
        if due {
            // The history stays in stamp order: a stamp that went back drops the points
            // newer than it. A restarted replay drops them all; an estimator that moves
            // from its warm-up set to its gated set (whose newest frame can be a little
            // older) drops only the last few.
            while entry
                .history
                .back()
                .is_some_and(|last| sample.stamp_ns < last.stamp_ns)
            {
                entry.history.pop_back();
            }
            if entry.history.len() >= limits.history_len {
                entry.history.pop_front();
            }
            entry.history.push_back(sample);
        }
        entry.calibration = Some(calibration);
        self.saw_stamp(stamp_ns);
    }

    /// A calibrator's status arrived.
    pub fn on_status(&mut self, status: Status, now_ns: u64) {
        if let Some(entry) = self.touch(&status.vehicle.clone(), now_ns) {
            entry.status = Some(status);
        }
    }

    fn local(&mut self, geo: &Geo) -> LocalPosition {
        let here = Geodetic::from_degrees(geo.lat_deg, geo.lon_deg, geo.alt_m);
        let anchor = *self.anchor.get_or_insert(here);
        let ned_m = anchor.ned_to(&here, GeodesyModel::Wgs84);
        LocalPosition {
            east_m: ned_m.y,
            north_m: ned_m.x,
            up_m: -ned_m.z,
        }
    }

    /// A vehicle's own GNSS fix arrived (already checked against its key).
    pub fn on_geo(&mut self, geo: &Geo, now_ns: u64) {
        if !self.vehicles.contains_key(&geo.vehicle)
            && self.vehicles.len() >= self.limits.max_vehicles
        {
            self.refused_vehicles += 1;
            return;
        }
        let position = self.local(geo);
        let Some(entry) = self.touch(&geo.vehicle, now_ns) else {
            return;
        };
        entry.position = Some(position);
        // A vehicle's own fixes go back only when its flight starts again (a replay run
        // anew): the flight time starts again with it. Fixes of several vehicles arrive
        // a little out of order, which only widens the span.
        let restarted = geo.stamp_ns.saturating_add(RESTART_NS) < entry.geo_stamp_ns;
        entry.geo_stamp_ns = geo.stamp_ns;
        if restarted {
            self.stamps_ns = None;
        }
        self.saw_stamp(geo.stamp_ns);
    }

    /// `vehicle`'s tracker located its object at `fix`.
    pub fn on_target_fix(&mut self, vehicle: &VehicleId, fix: &Geo, now_ns: u64) {
        if !self.vehicles.contains_key(vehicle) && self.vehicles.len() >= self.limits.max_vehicles {
            self.refused_vehicles += 1;
            return;
        }
        let position = self.local(fix);
        if let Some(entry) = self.touch(vehicle, now_ns) {
            entry.target_fix = Some(position);
        }
    }

    /// `vehicle`'s liveliness token appeared (`true`) or went away.
    pub fn on_presence(&mut self, vehicle: &VehicleId, alive: bool, now_ns: u64) {
        if let Some(entry) = self.touch(vehicle, now_ns) {
            entry.alive = Some(alive);
        }
    }

    /// The answers to a query of every calibration at model time `now_ns`: vehicles
    /// with different answers are in conflict until a query finds one answer for them
    /// (or none confirms the conflict for 30 s).
    pub fn on_answers(&mut self, answers: &CalibrationAnswers, now_ns: u64) {
        for c in &answers.conflicts {
            let answers_rad = c
                .answers
                .iter()
                .map(|a| [a.yaw_rad, a.pitch_rad, a.roll_rad])
                .collect();
            if let Some(entry) = self.touch(&c.vehicle, now_ns) {
                if entry.conflict.is_none() {
                    tracing::warn!(vehicle = %c.vehicle, answers = c.answers.len(), "different calibrations answer for one vehicle: showing none of them");
                }
                entry.conflict = Some(Conflict {
                    answers_rad,
                    found_ns: now_ns,
                });
            }
        }
        let hold_ns = u64::try_from(CONFLICT_HOLD.as_nanos()).unwrap_or(u64::MAX);
        let settled: Vec<VehicleId> = self
            .vehicles
            .iter()
            .filter(|(v, e)| {
                e.conflict.as_ref().is_some_and(|c| {
                    answers.calibrations.iter().any(|a| &a.vehicle == *v)
                        || now_ns.saturating_sub(c.found_ns) >= hold_ns
                })
            })
            .map(|(v, _)| v.clone())
            .collect();
        for v in settled {
            if let Some(entry) = self.touch(&v, now_ns) {
                entry.conflict = None;
            }
        }
    }

    /// A payload did not decode or validate.
    pub fn on_bad_payload(&mut self) {
        self.bad_payloads += 1;
        // The aggregates changed: pages see it with the next delta.
        self.seq += 1;
    }

    /// Forgets the vehicles without a liveliness token that were silent for
    /// [`Limits::forget_after`] at model time `now_ns`.
    pub fn prune(&mut self, now_ns: u64) {
        let forget_ns = u64::try_from(self.limits.forget_after.as_nanos()).unwrap_or(u64::MAX);
        let stale: Vec<VehicleId> = self
            .vehicles
            .iter()
            .filter(|(_, e)| {
                e.alive != Some(true) && now_ns.saturating_sub(e.heard_ns) >= forget_ns
            })
            .map(|(v, _)| v.clone())
            .collect();
        for v in stale {
            self.vehicles.remove(&v);
            self.seq += 1;
            if self.removals.len() >= self.limits.removal_log_len {
                self.removals.pop_front();
            }
            self.removals.push_back((self.seq, v));
        }
    }

    fn row(id: &VehicleId, e: &Entry) -> Row {
        // In conflict, no answer is shown as the vehicle's calibration.
        let c = e.calibration.as_ref().filter(|_| e.conflict.is_none());
        let s = e.status.as_ref();
        Row {
            id: id.to_string(),
            state: e.state(),
            tracking: Tracking::of(s),
            conflict_answers_deg: e.conflict.as_ref().map_or_else(Vec::new, |c| {
                c.answers_rad
                    .iter()
                    .map(|a| a.map(f64::to_degrees))
                    .collect()
            }),
            alive: e.alive,
            heard_unix_ms: e.heard_unix_ms,
            estimate_deg: c.map(|c| [c.yaw_rad, c.pitch_rad, c.roll_rad].map(f64::to_degrees)),
            sigma_deg: c.map(|c| c.sigma_rad.map(f64::to_degrees)),
            observations: c.map(|c| c.observations_used),
            rejected: c.map(|c| c.observations_rejected),
            targets: c.map_or_else(Vec::new, |c| {
                c.targets
                    .iter()
                    .map(|t| (t.target.to_string(), t.observations))
                    .collect()
            }),
            observable: c.map(|c| c.observable),
            converged: c.map(|c| c.converged),
            change_detected: c.map(|c| c.change_detected),
            stamp_ns: c.map(|c| c.stamp_ns),
            current_target: s.and_then(|s| s.current_target.as_ref().map(ToString::to_string)),
            lost_targets: s.map_or_else(Vec::new, |s| {
                s.lost_targets.iter().map(ToString::to_string).collect()
            }),
            position: e.position,
            target_fix: e.target_fix,
        }
    }

    /// The fleet in numbers.
    pub fn aggregates(&self) -> Aggregates {
        let mut by_state: BTreeMap<&'static str, usize> =
            State::ALL.iter().map(|s| (s.as_str(), 0)).collect();
        let mut worst: [Option<(String, f64)>; 3] = [None, None, None];
        let (mut calibrators, mut alive, mut target_lost) = (0, 0, 0);
        let (mut sum_e, mut sum_n, mut sum_u, mut placed) = (0.0, 0.0, 0.0, 0usize);
        for (id, e) in &self.vehicles {
            let state = e.state();
            *by_state.entry(state.as_str()).or_default() += 1;
            if state != State::Target {
                calibrators += 1;
                if Tracking::of(e.status.as_ref()) == Tracking::Lost {
                    target_lost += 1;
                }
            }
            if e.alive == Some(true) {
                alive += 1;
            }
            if let Some(c) = e.calibration.as_ref().filter(|_| e.conflict.is_none()) {
                for (k, slot) in worst.iter_mut().enumerate() {
                    let sigma_deg = c.sigma_rad[k].to_degrees();
                    if slot.as_ref().is_none_or(|(_, w)| sigma_deg > *w) {
                        *slot = Some((id.to_string(), sigma_deg));
                    }
                }
            }
            if let Some(p) = e.position {
                sum_e += p.east_m;
                sum_n += p.north_m;
                sum_u += p.up_m;
                placed += 1;
            }
        }
        let centroid = (placed > 0).then(|| {
            let n = placed as f64;
            LocalPosition {
                east_m: sum_e / n,
                north_m: sum_n / n,
                up_m: sum_u / n,
            }
        });
        Aggregates {
            vehicles: self.vehicles.len(),
            calibrators,
            targets: self.vehicles.len() - calibrators,
            target_lost,
            alive,
            by_state,
            worst_sigma_deg: worst,
            centroid,
            anchor_lat_lon_deg_alt_m: self
                .anchor
                .map(|a| [a.lat_rad.to_degrees(), a.lon_rad.to_degrees(), a.alt_m]),
            bad_payloads: self.bad_payloads,
            refused_vehicles: self.refused_vehicles,
            flight_s: self
                .stamps_ns
                .map(|(first, newest)| (newest - first) as f64 * 1e-9),
        }
    }

    /// What changed after the change counter `since` (0: everything), rows in id order.
    pub fn delta(&self, since: u64) -> Delta {
        let oldest_removal_known = self.removals.front().map_or(0, |(seq, _)| *seq);
        // A page further behind than the removal log remembers gets the whole table.
        let full = since == 0 || since > self.seq || since + 1 < oldest_removal_known;
        let mut rows: Vec<Row> = self
            .vehicles
            .iter()
            .filter(|(_, e)| full || e.changed > since)
            .map(|(id, e)| Self::row(id, e))
            .collect();
        rows.sort_by(|a, b| a.id.cmp(&b.id));
        let removed = if full {
            Vec::new()
        } else {
            self.removals
                .iter()
                .filter(|(seq, _)| *seq > since)
                .map(|(_, v)| v.to_string())
                .collect()
        };
        Delta {
            seq: self.seq,
            full,
            now_unix_ms: unix_ms(),
            rows,
            removed,
            aggregates: self.aggregates(),
        }
    }

    /// The change counter now.
    pub fn seq(&self) -> u64 {
        self.seq
    }

    /// The history of `vehicle`'s estimate, oldest first; `None` for an unknown vehicle.
    pub fn history(&self, vehicle: &VehicleId) -> Option<Vec<HistoryPoint>> {
        self.vehicles
            .get(vehicle)
            .map(|e| e.history.iter().map(|s| s.to_point()).collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use boresight_schemas::TargetCount;

    fn id(s: &str) -> VehicleId {
        VehicleId::new(s).unwrap()
    }

    fn cal(v: &str, stamp_s: u64, sigma_deg: f64, converged: bool) -> Calibration {
        Calibration {
            vehicle: id(v),
            stamp_ns: stamp_s * 1_000_000_000,
            pod_from_body_wxyz: [1.0, 0.0, 0.0, 0.0],
            yaw_rad: 0.01,
            pitch_rad: -0.02,
            roll_rad: 0.005,
            sigma_rad: [sigma_deg.to_radians(); 3],
            observable: true,
            held_axis_body: None,
            converged,
            change_detected: false,
            observations_used: stamp_s * 10,
            observations_rejected: 1,
            statistical_yaw_rad: 0.0,
            statistical_pitch_rad: 0.0,
            suspect_targets: Vec::new(),
            time_offsets_s: None,
            targets: vec![TargetCount {
                target: id("ugv-1"),
                observations: stamp_s * 10,
            }],
        }
    }

    fn status(v: &str, current: Option<&str>, lost: &[&str]) -> Status {
        Status {
            vehicle: id(v),
            stamp_ns: 0,
            current_target: current.map(id),
            subscribed_targets: vec![],
            lost_targets: lost.iter().map(|l| id(l)).collect(),
            own_messages: 0,
            peer_fixes: 0,
            bad_payloads: 0,
            rejected: vec![],
            suspect_targets: vec![],
            rejected_samples: vec![],
            lost_own_samples: 0,
            multiple_producers: vec![],
            state_write_failures: 0,
            state_write_error: None,
        }
    }

    #[test]
    fn different_answers_show_a_conflict_and_no_calibration_until_one_answer_is_left() {
        use boresight_transport::bus::CalibrationConflict;
        let mut f = Fleet::new(Limits::default());
        let real = cal("uav-1", 10, 0.05, true);
        let mut forged = real.clone();
        forged.yaw_rad = 30f64.to_radians();
        f.on_calibration(forged.clone(), 1);
        let conflict = CalibrationAnswers {
            calibrations: vec![cal("uav-2", 10, 0.05, true)],
            conflicts: vec![CalibrationConflict {
                vehicle: id("uav-1"),
                answers: vec![real.clone(), forged.clone()],
            }],
            bad: vec![],
        };
        f.on_answers(&conflict, 2);
        let row = f
            .delta(0)
            .rows
            .into_iter()
            .find(|r| r.id == "uav-1")
            .unwrap();
        assert_eq!(row.state, State::Conflict);
        assert_eq!(
            row.estimate_deg, None,
            "neither answer is shown as the calibration"
        );
        assert_eq!(row.sigma_deg, None);
        let yaws: Vec<f64> = row.conflict_answers_deg.iter().map(|a| a[0]).collect();
        assert!(
            (yaws[0] - real.yaw_rad.to_degrees()).abs() < 1e-12 && (yaws[1] - 30.0).abs() < 1e-12
        );
        let agg = f.aggregates();
        assert_eq!(agg.by_state["conflict"], 1);
        assert!(
            agg.worst_sigma_deg
                .iter()
                .all(|w| w.as_ref().is_none_or(|(v, _)| v != "uav-1")),
            "a conflicted vehicle's σ is not the fleet's: {:?}",
            agg.worst_sigma_deg
        );
        // A new put keeps the conflict (puts cannot tell who sent them).
        f.on_calibration(real.clone(), 3);
        assert_eq!(f.delta(0).rows[0].state, State::Conflict);
        // One answer left: the conflict is over.
        let settled = CalibrationAnswers {
            calibrations: vec![real.clone()],
            conflicts: vec![],
            bad: vec![],
        };
        let seq = f.delta(0).seq;
        f.on_answers(&settled, 4);
        let delta = f.delta(seq);
        assert_eq!(delta.rows.len(), 1, "the row changed");
        assert_eq!(delta.rows[0].state, State::Converged);
        assert!(delta.rows[0].conflict_answers_deg.is_empty());
        // A conflict nobody confirms for 30 s is forgotten.
        f.on_answers(&conflict, 5);
        let empty = CalibrationAnswers {
            calibrations: vec![],
            conflicts: vec![],
            bad: vec![],
        };
        f.on_answers(&empty, 5 + 29_000_000_000);
        assert_eq!(f.delta(0).rows[0].state, State::Conflict);
        f.on_answers(&empty, 5 + 30_000_000_000);
        assert_eq!(f.delta(0).rows[0].state, State::Converged);
    }

    fn geo(v: &str, lat: f64, lon: f64) -> Geo {
        Geo {
            vehicle: id(v),
            stamp_ns: 1,
            lat_deg: lat,
            lon_deg: lon,
            alt_m: 500.0,
            vel_ned_mps: None,
            h_acc_m: None,
            v_acc_m: None,
        }
    }

    #[test]
    fn states_follow_precedence() {
        let mut c = cal("uav-1", 1, 0.5, false);
        assert_eq!(State::of(None, None), State::Target);
        assert_eq!(State::of(Some(&c), None), State::Learning);
        c.observable = false;
        assert_eq!(State::of(Some(&c), None), State::HeldAxis);
        c.converged = true;
        assert_eq!(State::of(Some(&c), None), State::Converged);
        // A lost target leaves the calibration's state alone and shows in `Tracking`.
        let lost = status("uav-1", Some("ugv-1"), &["ugv-1"]);
        assert_eq!(State::of(Some(&c), Some(&lost)), State::Converged);
        assert_eq!(Tracking::of(Some(&lost)), Tracking::Lost);
        let other_lost = status("uav-1", Some("ugv-2"), &["ugv-1"]);
        assert_eq!(State::of(Some(&c), Some(&other_lost)), State::Converged);
        assert_eq!(Tracking::of(Some(&other_lost)), Tracking::InView);
        assert_eq!(
            Tracking::of(Some(&status("uav-1", None, &["ugv-1"]))),
            Tracking::Lost
        );
        assert_eq!(
            Tracking::of(Some(&status("uav-1", None, &[]))),
            Tracking::Idle
        );
        assert_eq!(Tracking::of(None), Tracking::Idle);
        c.change_detected = true;
        assert_eq!(State::of(Some(&c), Some(&lost)), State::ChangeDetected);
        assert_eq!(
            State::of(None, Some(&status("uav-1", None, &[]))),
            State::Learning
        );
    }

    #[test]
    fn deltas_carry_only_what_changed_and_removals() {
        let limits = Limits {
            forget_after: Duration::from_secs(10),
            ..Limits::default()
        };
        let mut f = Fleet::new(limits);
        f.on_calibration(cal("uav-1", 1, 0.5, false), 0);
        f.on_geo(&geo("ugv-1", 31.0, 104.0), 0);
        let all = f.delta(0);
        assert!(all.full);
        assert_eq!(all.rows.len(), 2);
        assert_eq!(all.aggregates.by_state["learning"], 1);
        assert_eq!(all.aggregates.by_state["target"], 1);
        assert_eq!(all.aggregates.targets, 1);
        let p = all.rows[1].position.unwrap();
        assert!(p.east_m.abs() < 1e-6 && p.north_m.abs() < 1e-6);

        f.on_calibration(cal("uav-1", 2, 0.01, true), 1);
        let d = f.delta(all.seq);
        assert!(!d.full);
        assert_eq!(d.rows.len(), 1);
        assert_eq!(d.rows[0].state, State::Converged);
        assert!((d.rows[0].estimate_deg.unwrap()[0] - 0.01f64.to_degrees()).abs() < 1e-12);
        assert!(f.delta(d.seq).rows.is_empty());

        // ~1.1 km north of the anchor.
        f.on_geo(&geo("uav-1", 31.01, 104.0), 2);
        let row = f.delta(d.seq).rows.remove(0);
        let p = row.position.unwrap();
        assert!(
            (p.north_m - 1109.0).abs() < 5.0 && p.east_m.abs() < 1.0,
            "{p:?}"
        );

        // ugv-1 has no token and was silent for 10 s: forgotten, and a delta says so.
        let before = f.seq();
        f.prune(10_000_000_000);
        let d = f.delta(before);
        assert_eq!(d.removed, vec!["ugv-1".to_string()]);
        assert_eq!(f.len(), 1);
        // uav-1 was heard at 2 ns: gone too at 12 s, unless its token is up.
        f.on_presence(&id("uav-1"), true, 3);
        f.prune(30_000_000_000);
        assert_eq!(f.len(), 1);
    }

    #[test]
    fn memory_is_bounded() {
        let mut f = Fleet::new(Limits {
            max_vehicles: 3,
            history_len: 5,
            ..Limits::default()
        });
        for s in 1..100 {
            f.on_calibration(cal("uav-1", s, 1.0 / s as f64, false), s);
        }
        let h = f.history(&id("uav-1")).unwrap();
        assert_eq!(h.len(), 5);
        assert_eq!(h.last().unwrap().stamp_ns, 99_000_000_000);
        for v in ["a", "b", "c", "d"] {
            f.on_geo(&geo(v, 31.0, 104.0), 1);
        }
        assert_eq!(f.len(), 3);
        assert_eq!(f.aggregates().refused_vehicles, 2);
        assert!(f.history(&id("zz")).is_none());
    }

    #[test]
    fn history_thins_to_its_period_but_keeps_state_changes() {
        let mut f = Fleet::new(Limits::default());
        let mut c = cal("uav-1", 10, 0.5, false);
        f.on_calibration(c.clone(), 0);
        c.stamp_ns += 200_000_000;
        f.on_calibration(c.clone(), 0);
        assert_eq!(f.history(&id("uav-1")).unwrap().len(), 1);
        c.converged = true;
        f.on_calibration(c.clone(), 0);
        assert_eq!(f.history(&id("uav-1")).unwrap().len(), 2);
        // A replay started again: a new series.
        c.stamp_ns = 1;
        f.on_calibration(c.clone(), 0);
        assert_eq!(f.history(&id("uav-1")).unwrap().len(), 1);
        // Published before the first frame: no estimate, no point.
        let mut empty = cal("uav-2", 0, 5.0, false);
        empty.observations_used = 0;
        f.on_calibration(empty, 0);
        assert_eq!(f.history(&id("uav-2")).unwrap().len(), 0);
    }

    #[test]
    fn the_vocabulary_names_every_state_as_the_wire_does() {
        for s in State::ALL {
            assert_eq!(
                serde_json::to_value(s).unwrap(),
                serde_json::Value::from(s.as_str())
            );
        }
        for t in Tracking::ALL {
            assert_eq!(
                serde_json::to_value(t).unwrap(),
                serde_json::Value::from(t.as_str())
            );
        }
        let v = vocabulary();
        let states = v["states"].as_array().unwrap();
        assert_eq!(states.len(), State::ALL.len());
        assert_eq!(states[2]["key"], "held_axis");
        assert_eq!(states[2]["label"], "held axis");
        assert_eq!(states[5]["label"], "target");
        assert_eq!(v["tracking"]["lost"], "target lost");
        assert_eq!(v["tracking"]["in_view"], "");
    }

    #[test]
    fn the_flight_time_spans_the_stamps_seen() {
        let mut f = Fleet::new(Limits::default());
        assert_eq!(f.aggregates().flight_s, None);
        let mut c = cal("uav-1", 100, 0.5, false);
        f.on_calibration(c.clone(), 0);
        assert_eq!(f.aggregates().flight_s, Some(0.0));
        c.stamp_ns += 2_500_000_000;
        f.on_calibration(c.clone(), 0);
        // An older stamp (another vehicle's late estimate) widens the span backwards.
        let mut g = cal("uav-2", 99, 0.5, false);
        g.stamp_ns -= 500_000_000;
        f.on_calibration(g, 0);
        let flight_s = f.aggregates().flight_s.unwrap();
        assert!((flight_s - 4.0).abs() < 1e-9, "{flight_s}");
        // A calibration published before its first frame carries no stamp.
        let mut empty = cal("uav-3", 0, 5.0, false);
        empty.observations_used = 0;
        f.on_calibration(empty, 0);
        assert!((f.aggregates().flight_s.unwrap() - 4.0).abs() < 1e-9);
    }

    #[test]
    fn the_flight_time_starts_again_with_a_restarted_flight() {
        let mut f = Fleet::new(Limits::default());
        let fix = |vehicle: &str, stamp_s: f64| Geo {
            vehicle: id(vehicle),
            stamp_ns: (stamp_s * 1e9) as u64,
            ..geo(vehicle, 31.46, 104.68)
        };
        let t0 = 1_800_000_000.0;
        f.on_geo(&fix("uav-1", t0), 0);
        f.on_geo(&fix("uav-2", t0 + 0.1), 0);
        f.on_geo(&fix("uav-1", t0 + 60.0), 0);
        // Another vehicle's fix a little behind: no restart.
        f.on_geo(&fix("uav-2", t0 + 59.0), 0);
        let flight_s = f.aggregates().flight_s.unwrap();
        assert!((flight_s - 60.0).abs() < 1e-6, "{flight_s}");
        // The replay starts again: uav-1 first, uav-2 a moment later.
        f.on_geo(&fix("uav-1", t0 + 0.5), 0);
        f.on_geo(&fix("uav-2", t0 + 0.6), 0);
        f.on_geo(&fix("uav-1", t0 + 3.5), 0);
        // From the last vehicle to start again (the others were a moment ahead).
        let flight_s = f.aggregates().flight_s.unwrap();
        assert!((flight_s - 2.9).abs() < 1e-6, "{flight_s}");
    }

    #[test]
    fn a_stamp_a_little_back_drops_only_the_newer_points() {
        let mut f = Fleet::new(Limits::default());
        let mut c = cal("uav-1", 10, 0.5, false);
        for k in 0..5u64 {
            c.stamp_ns = 10_000_000_000 + k * 1_000_000_000;
            f.on_calibration(c.clone(), 0);
        }
        assert_eq!(f.history(&id("uav-1")).unwrap().len(), 5);
        // The gated set's newest frame is 1.5 s older than the warm-up set's: the two
        // points after it go, the three before stay.
        c.stamp_ns = 12_500_000_000;
        c.converged = true;
        f.on_calibration(c.clone(), 0);
        let h = f.history(&id("uav-1")).unwrap();
        let stamps: Vec<u64> = h.iter().map(|p| p.stamp_ns).collect();
        assert_eq!(
            stamps,
            [
                10_000_000_000,
                11_000_000_000,
                12_000_000_000,
                12_500_000_000
            ]
        );
    }
}
