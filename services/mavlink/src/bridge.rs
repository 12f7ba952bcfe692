//! The mapping from MAVLink messages to log format v1 messages. Pure and synchronous:
//! the caller owns the transport (a tlog, UDP, serial) and the clock that stamps receipt.
//!
//! See docs/MAVLINK.md for the mapping table and the physics of each choice.

use std::collections::BTreeMap;

use boresight_engine::geodesy::Geodetic;
use boresight_engine::rotation::Euler321;
use boresight_schemas::{Attitude, Geo, Gimbal, GimbalYaw, Message, Track, VehicleId};
use mavlink::Message as _;
use mavlink::dialects::common::{
    ATTITUDE_DATA, ATTITUDE_QUATERNION_DATA, CAMERA_TRACKING_IMAGE_STATUS_DATA,
    CameraTrackingStatusFlags, FOLLOW_TARGET_DATA, GIMBAL_DEVICE_ATTITUDE_STATUS_DATA,
    GLOBAL_POSITION_INT_DATA, GPS_RAW_INT_DATA, MavMessage, TIMESYNC_DATA,
};
use nalgebra::{Rotation3, Vector3};

use crate::angles::{QuaternionError, euler_of};
use crate::clock::{ClockMap, ClockSource};
use crate::config::{AttitudeSource, BridgeConfig, ConfigError, GimbalKind, SystemConfig};
use crate::datum::{Datum, DatumSource};

/// What the bridge did with its input, for the operator and the tests.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct BridgeStats {
    /// Messages emitted, by log-format type.
    pub emitted: BTreeMap<&'static str, u64>,
    /// Inputs dropped, by reason (`attitude_duplicate`, `unmapped_system`,
    /// `gimbal_unconfigured`, `invalid_geo:lat_deg`, ...).
    pub dropped: BTreeMap<String, u64>,
    /// MAVLink messages the bridge has no use for, by name (heartbeats, ...).
    pub ignored: BTreeMap<&'static str, u64>,
    /// Stamps by clock source (`system_time`, `timesync`, `borrowed`, `receipt_bound`,
    /// `track_receipt`).
    pub stamped: BTreeMap<&'static str, u64>,
    /// Geo altitudes by datum source (`own`, `shared`, `configured`, `assumed_zero`).
    pub datum: BTreeMap<&'static str, u64>,
    /// Noteworthy events that drop nothing (`gimbal_yaw_frame_switched`).
    pub events: BTreeMap<&'static str, u64>,
    /// Of the `unmapped_system` drops, how many each system id sent: the `[[systems]]`
    /// a configuration lacks.
    pub unmapped_systems: BTreeMap<u8, u64>,
    /// Of the `gimbal_unconfigured` and `tracker_unconfigured` drops, how many each
    /// (system id, component id) sent, by what it is (`gimbal`, `tracker`).
    pub unconfigured_components: BTreeMap<(u8, u8, &'static str), u64>,
}

impl BridgeStats {
    fn drop(&mut self, reason: impl Into<String>) {
        *self.dropped.entry(reason.into()).or_default() += 1;
    }

    /// Total inputs dropped.
    pub fn dropped_total(&self) -> u64 {
        self.dropped.values().sum()
    }
}

/// Run-time state of one configured horizon-stabilised gimbal.
#[derive(Clone, Debug)]
struct ReferenceFrame {
    gimbal_index: usize,
    vehicle: VehicleId,
    yaw: Option<GimbalYaw>,
}

/// Run-time state of one configured system.
#[derive(Clone, Debug, Default)]
struct SystemState {
    quaternion_seen: bool,
    /// Latest `R_body_ned`, for the pod-centre position of a reference frame.
    body_from_ned: Option<Rotation3<f64>>,
    /// GNSS accuracy (h, v) from the latest GPS_RAW_INT, metres.
    accuracy_m: (Option<f64>, Option<f64>),
    references: Vec<ReferenceFrame>,
}

/// MAVLink in, log format v1 out.
#[derive(Clone, Debug)]
pub struct Bridge {
    config: BridgeConfig,
    clocks: ClockMap,
    datum: Datum,
    systems: BTreeMap<u8, SystemState>,
    preamble_sent: bool,
    stats: BridgeStats,
}

/// GIMBAL_DEVICE_ERROR_FLAGS that make a reported attitude unusable: ENCODER, POWER,
/// MOTOR, SOFTWARE, COMMS errors and CALIBRATION_RUNNING (8 | 16 | 32 | 64 | 128 | 256).
const GIMBAL_FAULT_BITS: u32 = 0x1F8;

fn key_of(message: &Message) -> &'static str {
    message.kind().as_str()
}

impl Bridge {
    /// A bridge for `config` (validated here).
    pub fn new(config: BridgeConfig) -> Result<Self, ConfigError> {
        config.validate()?;
        let mut systems = BTreeMap::new();
        for system in &config.systems {
            let mut state = SystemState::default();
            for (gimbal_index, gimbal) in system.gimbals.iter().enumerate() {
                if let Some(vehicle) = gimbal.reference_vehicle(&system.vehicle)? {
                    let yaw = match &gimbal.kind {
                        GimbalKind::HorizonStabilised { yaw_frame, .. } => yaw_frame.forced(),
                        GimbalKind::JointAngles => None,
                    };
                    state.references.push(ReferenceFrame {
                        gimbal_index,
                        vehicle,
                        yaw,
                    });
                }
            }
            systems.insert(system.system_id, state);
        }
        Ok(Self {
            clocks: ClockMap::new(config.time),
            datum: Datum::new(config.datum),
            systems,
            preamble_sent: false,
            stats: BridgeStats::default(),
            config,
        })
    }

    /// What the bridge has done so far.
    pub fn stats(&self) -> &BridgeStats {
        &self.stats
    }

    /// The configuration.
    pub fn config(&self) -> &BridgeConfig {
        &self.config
    }

    /// Vehicle ids of the gimbal reference frames: `(vehicle, gimbal component, reference
    /// vehicle)` for every horizon-stabilised gimbal. Calibrate the reference vehicle to
    /// get that gimbal's attitude-reference error.
    pub fn reference_vehicles(&self) -> Vec<(VehicleId, u8, VehicleId)> {
        let mut out = Vec::new();
        for system in &self.config.systems {
            let Some(state) = self.systems.get(&system.system_id) else {
                continue;
            };
            for r in &state.references {
                let component = system.gimbals[r.gimbal_index].component_id;
                out.push((system.vehicle.clone(), component, r.vehicle.clone()));
            }
        }
        out
    }

    /// Whether the attitude of a reference vehicle (a horizon-stabilised gimbal's frame) is
    /// currently level + north (`Some(true)`) or level + vehicle heading (`Some(false)`);
    /// `None` for an unknown vehicle or before the gimbal's flags have said.
    pub fn reference_yaw_is_earth(&self, reference: &VehicleId) -> Option<bool> {
        self.systems
            .values()
            .flat_map(|s| &s.references)
            .find(|r| &r.vehicle == reference)
            .and_then(|r| r.yaw)
            .map(|y| y == GimbalYaw::Earth)
    }

    /// Builds a TIMESYNC request to send to the vehicles now (`now_ns`, receiver UTC). Their
    /// answers, passed to [`Bridge::push`], map their boot clocks to the receiver's UTC.
    pub fn timesync_request(&mut self, now_ns: u64) -> MavMessage {
        let ts1 = self.clocks.timesync_request(now_ns);
        MavMessage::TIMESYNC(TIMESYNC_DATA {
            tc1: 0,
            ts1,
            target_system: 0,
            target_component: 0,
        })
    }

    /// The answer to a TIMESYNC request from `from` (system, component), if it is one
    /// addressed to us (`own`: our system and component ids; 0 in the request's target
    /// means anyone). `now_ns` is our clock (receiver UTC), which the requester maps onto
    /// its own: autopilots use this to stamp what an onboard computer sends them.
    pub fn timesync_answer(
        request: &TIMESYNC_DATA,
        from: (u8, u8),
        own: (u8, u8),
        now_ns: u64,
    ) -> Option<MavMessage> {
        let for_us = |target: u8, id: u8| target == 0 || target == id;
        (request.tc1 == 0
            && for_us(request.target_system, own.0)
            && for_us(request.target_component, own.1))
        .then(|| {
            MavMessage::TIMESYNC(TIMESYNC_DATA {
                tc1: i64::try_from(now_ns).unwrap_or(i64::MAX),
                ts1: request.ts1,
                target_system: from.0,
                target_component: from.1,
            })
        })
    }

    /// Offline only: learns the first clock offset and geoid undulation of each source
    /// before the messages are mapped, so that a log's first seconds (before the first
    /// SYSTEM_TIME or GPS_RAW_INT) are stamped and referenced like the rest. Call for
    /// every record, then [`Bridge::push`] every record.
    pub fn prime(&mut self, system_id: u8, component_id: u8, message: &MavMessage) {
        match message {
            MavMessage::SYSTEM_TIME(d) if !self.clocks.has_system_time(system_id, component_id) => {
                self.clocks
                    .system_time(system_id, component_id, d.time_unix_usec, d.time_boot_ms);
            }
            MavMessage::GPS_RAW_INT(d) if !self.datum.knows(system_id) => {
                self.datum.observe(system_id, d);
            }
            _ => {}
        }
    }

    /// Maps one MAVLink message received at `receipt_ns` (ns since the Unix epoch, the
    /// receiver's clock) from (`system_id`, `component_id`) and returns what it gives.
    pub fn push(
        &mut self,
        receipt_ns: u64,
        system_id: u8,
        component_id: u8,
        message: &MavMessage,
    ) -> Vec<Message> {
        let mut out = Vec::new();
        self.push_into(receipt_ns, system_id, component_id, message, &mut out);
        out
    }

    /// [`Bridge::push`] appending to `out`. The first call also emits every configured
    /// vehicle's `camera` and `mount` (stamped 0: valid from the start).
    pub fn push_into(
        &mut self,
        receipt_ns: u64,
        system_id: u8,
        component_id: u8,
        message: &MavMessage,
        out: &mut Vec<Message>,
    ) {
        if !self.preamble_sent {
            self.preamble_sent = true;
            self.preamble(out);
        }
        let (sys, comp) = (system_id, component_id);
        match message {
            MavMessage::SYSTEM_TIME(d) => {
                self.observe_boot(sys, comp, d.time_boot_ms, receipt_ns);
                self.clocks
                    .system_time(sys, comp, d.time_unix_usec, d.time_boot_ms);
            }
            MavMessage::TIMESYNC(d) => {
                self.clocks.timesync(sys, comp, d.tc1, d.ts1, receipt_ns);
            }
            MavMessage::GPS_RAW_INT(d) => self.gps_raw_int(sys, d),
            MavMessage::ATTITUDE(d) => self.attitude(receipt_ns, sys, comp, d, out),
            MavMessage::ATTITUDE_QUATERNION(d) => {
                self.attitude_quaternion(receipt_ns, sys, comp, d, out)
            }
            MavMessage::GLOBAL_POSITION_INT(d) => {
                self.global_position(receipt_ns, sys, comp, d, out)
            }
            MavMessage::GIMBAL_DEVICE_ATTITUDE_STATUS(d) => {
                self.gimbal_status(receipt_ns, sys, comp, d, out)
            }
            MavMessage::CAMERA_TRACKING_IMAGE_STATUS(d) => {
                self.tracking_status(receipt_ns, sys, comp, d, out)
            }
            MavMessage::FOLLOW_TARGET(d) => self.follow_target(receipt_ns, sys, comp, d, out),
            other => *self.stats.ignored.entry(other.message_name()).or_default() += 1,
        }
    }

    fn preamble(&mut self, out: &mut Vec<Message>) {
        let mut messages = Vec::new();
        for system in &self.config.systems {
            if let Some(camera) = &system.camera {
                messages.push(Message::Camera(camera.to_message(&system.vehicle)));
            }
            messages.push(Message::Mount(system.mount()));
            let Some(state) = self.systems.get(&system.system_id) else {
                continue;
            };
            for r in &state.references {
                if let Some(camera) = &system.camera {
                    messages.push(Message::Camera(camera.to_message(&r.vehicle)));
                }
                // The reference frame's position is the pod centre itself (see geo).
                messages.push(Message::Mount(boresight_schemas::Mount {
                    vehicle: r.vehicle.clone(),
                    stamp_ns: 0,
                    lever_arm_m: [0.0; 3],
                }));
            }
        }
        for m in messages {
            self.emit(m, out);
        }
    }

    /// Validates and emits, or counts the drop. The only way out of the bridge.
    fn emit(&mut self, message: Message, out: &mut Vec<Message>) {
        match message.validate() {
            Ok(()) => {
                *self.stats.emitted.entry(key_of(&message)).or_default() += 1;
                out.push(message);
            }
            Err(e) => {
                let field = match &e {
                    boresight_schemas::ValidationError::NonFinite { field }
                    | boresight_schemas::ValidationError::AngleOutOfRange { field, .. }
                    | boresight_schemas::ValidationError::NegativeAccuracy { field, .. } => field,
                    boresight_schemas::ValidationError::LatitudeOutOfRange(_) => &"lat_deg",
                    boresight_schemas::ValidationError::LongitudeOutOfRange(_) => &"lon_deg",
                    boresight_schemas::ValidationError::AltitudeOutOfRange(_) => &"alt_m",
                    _ => &"other",
                };
                tracing::debug!(kind = key_of(&message), error = %e, "dropped an invalid message");
                self.stats
                    .drop(format!("invalid_{}:{field}", key_of(&message)));
            }
        }
    }

    fn system_config(&self, system_id: u8) -> Option<&SystemConfig> {
        self.config.system(system_id)
    }

    fn vehicle_of(&mut self, system_id: u8, allow_auto: bool) -> Option<VehicleId> {
        if let Some(system) = self.system_config(system_id) {
            return Some(system.vehicle.clone());
        }
        if allow_auto && self.config.auto_name_peers {
            // `mav-` + at most three digits is always a valid id.
            return VehicleId::new(format!("mav-{system_id}")).ok();
        }
        self.stats.drop("unmapped_system");
        *self.stats.unmapped_systems.entry(system_id).or_default() += 1;
        None
    }

    fn observe_boot(&mut self, sys: u8, comp: u8, boot_ms: u32, receipt_ns: u64) {
        if self.clocks.observe(sys, comp, boot_ms, receipt_ns) {
            tracing::info!(
                system = sys,
                component = comp,
                "component rebooted: clock reset"
            );
        }
    }

    /// Stamps a boot time of (sys, comp), ns since the Unix epoch; None (counted) if the
    /// clock is not known.
    fn stamp(&mut self, sys: u8, comp: u8, boot_ms: u32, receipt_ns: u64) -> Option<u64> {
        self.observe_boot(sys, comp, boot_ms, receipt_ns);
        match self
            .clocks
            .to_utc_ns(sys, comp, i128::from(boot_ms) * 1_000_000)
        {
            Ok((t, source)) => {
                let key = match source {
                    ClockSource::SystemTime => "system_time",
                    ClockSource::Timesync => "timesync",
                    ClockSource::Borrowed(_) => "borrowed",
                    ClockSource::ReceiptBound => "receipt_bound",
                };
                *self.stats.stamped.entry(key).or_default() += 1;
                Some(t)
            }
            Err(e) => {
                tracing::debug!(system = sys, component = comp, error = %e, "unstamped message");
                self.stats.drop("no_clock");
                None
            }
        }
    }

    fn gps_raw_int(&mut self, sys: u8, d: &GPS_RAW_INT_DATA) {
        self.datum.observe(sys, d);
        if let Some(state) = self.systems.get_mut(&sys) {
            // Zero means "not reported" (MAVLink 1, or an older receiver).
            let acc = |mm: u32| (mm > 0).then(|| f64::from(mm) / 1000.0);
            state.accuracy_m = (acc(d.h_acc), acc(d.v_acc));
        }
    }

    fn attitude(
        &mut self,
        receipt_ns: u64,
        sys: u8,
        comp: u8,
        d: &ATTITUDE_DATA,
        out: &mut Vec<Message>,
    ) {
        let quaternion_seen = self.systems.get(&sys).is_some_and(|s| s.quaternion_seen);
        let skip = match self.config.attitude_source {
            AttitudeSource::Quaternion => true,
            AttitudeSource::Auto => quaternion_seen,
            AttitudeSource::Euler => false,
        };
        if skip {
            self.stats.drop("attitude_duplicate");
            return;
        }
        let euler = Euler321::new(f64::from(d.yaw), f64::from(d.pitch), f64::from(d.roll));
        if ![euler.yaw_rad, euler.pitch_rad, euler.roll_rad]
            .iter()
            .all(|a| a.is_finite())
        {
            self.stats.drop("invalid_attitude:non_finite");
            return;
        }
        self.vehicle_attitude(receipt_ns, sys, comp, d.time_boot_ms, euler, out);
    }

    fn attitude_quaternion(
        &mut self,
        receipt_ns: u64,
        sys: u8,
        comp: u8,
        d: &ATTITUDE_QUATERNION_DATA,
        out: &mut Vec<Message>,
    ) {
        if self.config.attitude_source == AttitudeSource::Euler {
            self.stats.drop("attitude_duplicate");
            return;
        }
        // repr_offset_q is a display convenience (tailsitters); the pod is bolted to the
        // frame q describes, so q itself is the body attitude.
        match euler_of([d.q1, d.q2, d.q3, d.q4]) {
            Ok(euler) => {
                if let Some(state) = self.systems.get_mut(&sys) {
                    state.quaternion_seen = true;
                }
                self.vehicle_attitude(receipt_ns, sys, comp, d.time_boot_ms, euler, out);
            }
            Err(e) => self.stats.drop(quaternion_reason("attitude", e)),
        }
    }

    fn vehicle_attitude(
        &mut self,
        receipt_ns: u64,
        sys: u8,
        comp: u8,
        boot_ms: u32,
        euler: Euler321,
        out: &mut Vec<Message>,
    ) {
        let Some(vehicle) = self.vehicle_of(sys, false) else {
            return;
        };
        let Some(stamp_ns) = self.stamp(sys, comp, boot_ms, receipt_ns) else {
            return;
        };
        let attitude = Attitude {
            vehicle,
            stamp_ns,
            yaw_rad: euler.yaw_rad,
            pitch_rad: euler.pitch_rad,
            roll_rad: euler.roll_rad,
        };
        let valid = attitude.validate().is_ok();
        self.emit(Message::Attitude(attitude), out);
        if !valid {
            return;
        }
        let Some(state) = self.systems.get_mut(&sys) else {
            return;
        };
        state.body_from_ned = Some(euler.to_rotation());
        // A horizon-stabilised gimbal's reference frame, sampled at the vehicle's attitude
        // times so the engine interpolates it like any attitude: level, with the vehicle's
        // heading (vehicle-frame yaw) or north (earth-frame yaw).
        let references: Vec<(VehicleId, Option<GimbalYaw>)> = state
            .references
            .iter()
            .map(|r| (r.vehicle.clone(), r.yaw))
            .collect();
        for (vehicle, yaw) in references {
            let yaw_rad = match yaw {
                Some(GimbalYaw::Vehicle) => euler.yaw_rad,
                Some(GimbalYaw::Earth) => 0.0,
                None => {
                    self.stats.drop("reference_yaw_frame_unknown");
                    continue;
                }
            };
            let reference = Attitude {
                vehicle,
                stamp_ns,
                yaw_rad,
                pitch_rad: 0.0,
                roll_rad: 0.0,
            };
            self.emit(Message::Attitude(reference), out);
        }
    }

    fn global_position(
        &mut self,
        receipt_ns: u64,
        sys: u8,
        comp: u8,
        d: &GLOBAL_POSITION_INT_DATA,
        out: &mut Vec<Message>,
    ) {
        if d.lat == 0 && d.lon == 0 {
            // What autopilots send before their first fix.
            self.stats.drop("geo_no_fix");
            return;
        }
        let Some(vehicle) = self.vehicle_of(sys, true) else {
            return;
        };
        let Some(stamp_ns) = self.stamp(sys, comp, d.time_boot_ms, receipt_ns) else {
            return;
        };
        let (lat_deg, lon_deg) = (f64::from(d.lat) * 1e-7, f64::from(d.lon) * 1e-7);
        let Some(alt_m) = self.ellipsoidal(sys, lat_deg, lon_deg, f64::from(d.alt) / 1000.0) else {
            return;
        };
        let (h_acc_m, v_acc_m) = self
            .systems
            .get(&sys)
            .map_or((None, None), |s| s.accuracy_m);
        let vel_ned_mps = Some([d.vx, d.vy, d.vz].map(|v| f64::from(v) / 100.0));
        let geo = Geo {
            vehicle,
            stamp_ns,
            lat_deg: f64::from(d.lat) * 1e-7,
            lon_deg: f64::from(d.lon) * 1e-7,
            alt_m,
            vel_ned_mps,
            h_acc_m,
            v_acc_m,
        };
        let valid = geo.validate().is_ok();
        let pod_geo = valid.then(|| self.pod_centre(sys, &geo)).flatten();
        self.emit(Message::Geo(geo), out);
        for reference in pod_geo.unwrap_or_default() {
            self.emit(Message::Geo(reference), out);
        }
    }

    /// The reference frames' positions: the pod centre, antenna + R_ned_body · lever arm,
    /// with the latest attitude (the reference frame's own attitude is not the body's, so
    /// the engine must not apply the lever arm itself).
    fn pod_centre(&mut self, sys: u8, geo: &Geo) -> Option<Vec<Geo>> {
        let system = self.config.system(sys)?;
        let state = self.systems.get(&sys)?;
        if state.references.is_empty() {
            return None;
        }
        let lever = Vector3::from(system.lever_arm_body_m);
        let offset_ned = if lever.norm() == 0.0 {
            Vector3::zeros()
        } else if let Some(body_from_ned) = state.body_from_ned {
            body_from_ned.inverse() * lever
        } else {
            self.stats.drop("reference_geo_no_attitude");
            return None;
        };
        let antenna = Geodetic::from_degrees(geo.lat_deg, geo.lon_deg, geo.alt_m);
        let pod = antenna.offset_ned(&offset_ned);
        Some(
            state
                .references
                .iter()
                .map(|r| Geo {
                    vehicle: r.vehicle.clone(),
                    lat_deg: pod.lat_rad.to_degrees(),
                    lon_deg: pod.lon_rad.to_degrees(),
                    alt_m: pod.alt_m,
                    ..geo.clone()
                })
                .collect(),
        )
    }

    fn ellipsoidal(&mut self, sys: u8, lat_deg: f64, lon_deg: f64, alt_msl_m: f64) -> Option<f64> {
        match self.datum.ellipsoidal_m(sys, lat_deg, lon_deg, alt_msl_m) {
            Ok((h, source)) => {
                let key = match source {
                    DatumSource::Own => "own",
                    DatumSource::Model => "egm96",
                    DatumSource::Shared => "shared",
                    DatumSource::Configured => "configured",
                    DatumSource::AssumedZero => "assumed_zero",
                };
                *self.stats.datum.entry(key).or_default() += 1;
                Some(h)
            }
            Err(_) => {
                self.stats.drop("datum_unknown");
                None
            }
        }
    }

    fn gimbal_status(
        &mut self,
        receipt_ns: u64,
        sys: u8,
        comp: u8,
        d: &GIMBAL_DEVICE_ATTITUDE_STATUS_DATA,
        out: &mut Vec<Message>,
    ) {
        let Some(system) = self.config.system(sys) else {
            self.stats.drop("unmapped_system");
            *self.stats.unmapped_systems.entry(sys).or_default() += 1;
            return;
        };
        let vehicle = system.vehicle.clone();
        let found = system.gimbals.iter().position(|g| {
            g.component_id == comp && g.gimbal_device_id.is_none_or(|id| id == d.gimbal_device_id)
        });
        let Some(index) = found else {
            self.stats.drop("gimbal_unconfigured");
            *self
                .stats
                .unconfigured_components
                .entry((sys, comp, "gimbal"))
                .or_default() += 1;
            return;
        };
        let kind = system.gimbals[index].kind.clone();
        // At a limit or without a manager the reported attitude is still true; an encoder,
        // motor, power, software or link fault or a running calibration makes it suspect.
        if d.failure_flags.bits() & GIMBAL_FAULT_BITS != 0 {
            self.stats.drop("gimbal_failure");
            return;
        }
        let euler = match euler_of(d.q) {
            Ok(e) => e,
            Err(e) => {
                self.stats.drop(quaternion_reason("gimbal", e));
                return;
            }
        };
        let Some(stamp_ns) = self.stamp(sys, comp, d.time_boot_ms, receipt_ns) else {
            return;
        };
        let gimbal = |vehicle: VehicleId| Gimbal {
            vehicle,
            stamp_ns,
            yaw_rad: euler.yaw_rad,
            pitch_rad: euler.pitch_rad,
            roll_rad: euler.roll_rad,
        };
        match kind {
            GimbalKind::JointAngles => self.emit(Message::Gimbal(gimbal(vehicle)), out),
            GimbalKind::HorizonStabilised { yaw_frame, .. } => {
                let resolved = yaw_frame.resolve(d.flags.bits());
                let Some(state) = self.systems.get_mut(&sys) else {
                    return;
                };
                let Some(reference) = state
                    .references
                    .iter_mut()
                    .find(|r| r.gimbal_index == index)
                else {
                    return;
                };
                if reference.yaw.is_some_and(|y| y != resolved) {
                    // The engine interpolates the reference attitude across this switch,
                    // so frames near it are off until the next attitude sample.
                    tracing::warn!(system = sys, component = comp, "gimbal yaw frame switched");
                    *self
                        .stats
                        .events
                        .entry("gimbal_yaw_frame_switched")
                        .or_default() += 1;
                }
                reference.yaw = Some(resolved);
                let vehicle = reference.vehicle.clone();
                self.emit(Message::Gimbal(gimbal(vehicle)), out);
            }
        }
    }

    fn tracking_status(
        &mut self,
        receipt_ns: u64,
        sys: u8,
        comp: u8,
        d: &CAMERA_TRACKING_IMAGE_STATUS_DATA,
        out: &mut Vec<Message>,
    ) {
        let Some(system) = self.config.system(sys) else {
            self.stats.drop("unmapped_system");
            *self.stats.unmapped_systems.entry(sys).or_default() += 1;
            return;
        };
        let (Some(tracker), Some(camera)) = (&system.tracker, &system.camera) else {
            self.stats.drop("tracker_unconfigured");
            *self
                .stats
                .unconfigured_components
                .entry((sys, comp, "tracker"))
                .or_default() += 1;
            return;
        };
        if tracker.component_id.is_some_and(|c| c != comp) {
            self.stats.drop("tracker_unconfigured");
            *self
                .stats
                .unconfigured_components
                .entry((sys, comp, "tracker"))
                .or_default() += 1;
            return;
        }
        let flags = d.tracking_status;
        if !flags.contains(CameraTrackingStatusFlags::CAMERA_TRACKING_STATUS_FLAGS_ACTIVE)
            || flags.contains(CameraTrackingStatusFlags::CAMERA_TRACKING_STATUS_FLAGS_ERROR)
        {
            self.stats.drop("track_not_active");
            return;
        }
        if flags.contains(CameraTrackingStatusFlags::CAMERA_TRACKING_STATUS_FLAGS_COASTING)
            && !tracker.accept_coasting
        {
            self.stats.drop("track_coasting");
            return;
        }
        // A point if there is one, else the rectangle's centre.
        let point = if d.point_x.is_finite() && d.point_y.is_finite() {
            Some((f64::from(d.point_x), f64::from(d.point_y)))
        } else if [d.rec_top_x, d.rec_top_y, d.rec_bottom_x, d.rec_bottom_y]
            .iter()
            .all(|v| v.is_finite())
        {
            Some((
                (f64::from(d.rec_top_x) + f64::from(d.rec_bottom_x)) / 2.0,
                (f64::from(d.rec_top_y) + f64::from(d.rec_bottom_y)) / 2.0,
            ))
        } else {
            None
        };
        let Some((x, y)) = point else {
            self.stats.drop("track_no_point");
            return;
        };
        if !((0.0..=1.0).contains(&x) && (0.0..=1.0).contains(&y)) {
            self.stats.drop("track_outside_image");
            return;
        }
        // Normalised 0 is the left (top) edge of the image, 1 the right (bottom) edge; the
        // log's pixel (0,0) is the centre of the top-left pixel, half a pixel in.
        let [w, h] = camera.resolution_px.map(f64::from);
        let pixel = [x * w - 0.5, y * h - 0.5];
        let latency_ns = (tracker.latency_s * 1e9).round() as u64;
        let stamp_ns = receipt_ns.saturating_sub(latency_ns);
        let target = tracker.target.clone();
        let vehicle = system.vehicle.clone();
        *self.stats.stamped.entry("track_receipt").or_default() += 1;
        let mut vehicles = vec![vehicle];
        if let Some(state) = self.systems.get(&sys) {
            vehicles.extend(state.references.iter().map(|r| r.vehicle.clone()));
        }
        for vehicle in vehicles {
            let track = Track {
                vehicle,
                stamp_ns,
                target: target.clone(),
                pixel,
            };
            self.emit(Message::Track(track), out);
        }
    }

    fn follow_target(
        &mut self,
        receipt_ns: u64,
        sys: u8,
        comp: u8,
        d: &FOLLOW_TARGET_DATA,
        out: &mut Vec<Message>,
    ) {
        if d.est_capabilities & 1 == 0 || (d.lat == 0 && d.lon == 0) {
            self.stats.drop("follow_target_no_position");
            return;
        }
        let Some(vehicle) = self.vehicle_of(sys, true) else {
            return;
        };
        let stamp = match u32::try_from(d.timestamp) {
            Ok(boot_ms) if boot_ms > 0 => self.stamp(sys, comp, boot_ms, receipt_ns),
            // No usable boot time: the receipt time is the best there is.
            _ => Some(receipt_ns),
        };
        let Some(stamp_ns) = stamp else { return };
        let (lat_deg, lon_deg) = (f64::from(d.lat) * 1e-7, f64::from(d.lon) * 1e-7);
        let Some(alt_m) = self.ellipsoidal(sys, lat_deg, lon_deg, f64::from(d.alt)) else {
            return;
        };
        let has_velocity = d.est_capabilities & 2 != 0;
        let acc = |v: f32| (v.is_finite() && v > 0.0).then_some(f64::from(v));
        let geo = Geo {
            vehicle,
            stamp_ns,
            lat_deg: f64::from(d.lat) * 1e-7,
            lon_deg: f64::from(d.lon) * 1e-7,
            alt_m,
            vel_ned_mps: has_velocity.then(|| d.vel.map(f64::from)),
            h_acc_m: acc(d.position_cov[0]),
            v_acc_m: acc(d.position_cov[1]),
        };
        self.emit(Message::Geo(geo), out);
    }
}

fn quaternion_reason(kind: &str, e: QuaternionError) -> String {
    match e {
        QuaternionError::NonFinite => format!("invalid_{kind}:non_finite"),
        QuaternionError::NotUnit(_) => format!("invalid_{kind}:quaternion_not_unit"),
    }
}

/// Maps a whole log offline: a priming pass (first clock offsets and undulations), then
/// every record in order. Returns the messages and what was dropped.
pub fn bridge_records<'a>(
    config: BridgeConfig,
    records: impl IntoIterator<Item = &'a crate::tlog::TlogRecord> + Clone,
) -> Result<(Vec<Message>, BridgeStats), ConfigError> {
    let mut bridge = Bridge::new(config)?;
    for r in records.clone() {
        bridge.prime(r.frame.system_id, r.frame.component_id, &r.frame.message);
    }
    let mut out = Vec::new();
    for r in records {
        bridge.push_into(
            r.receipt_ns,
            r.frame.system_id,
            r.frame.component_id,
            &r.frame.message,
            &mut out,
        );
    }
    Ok((out, bridge.stats.clone()))
}
