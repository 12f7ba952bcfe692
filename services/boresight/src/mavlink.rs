//! `boresight mavlink --connect URL --vehicle ID`: the live MAVLink bridge of one vehicle.
//!
//! ```text
//! link (udpin/udpout/tcp/serial) ─▶ StreamDecoder ─▶ Bridge ─┬▶ iceoryx2 own streams (vehicle + gimbal reference vehicles)
//!                                                     ├▶ zenoh <root>/<peer>/geo (other systems, FOLLOW_TARGET)
//!                                                     └▶ latest pose ─┬▶ zenoh <root>/<vehicle>/target_fix (tracks located)
//! zenoh <root>/<vehicle>/point (query) ───────────────────────────────┴▶ GIMBAL_MANAGER_SET_PITCHYAW ─▶ link
//! ```
//!
//! Wiring only: the links are `boresight_mavlink::link`, the mapping `boresight_mavlink::Bridge`,
//! the pointing rule `boresight_mavlink::pointing`, the prediction, alignment and
//! geolocation the engine's. The pieces here:
//!
//! - [`VehicleLink`]: the link with our MAVLink identity (sequence numbers, counted sends,
//!   HEARTBEAT and TIMESYNC);
//! - [`Locator`]: tracks waiting until the own streams pass their exposure, then located;
//! - [`Pointer`]: the gimbals, their holds, the predicted pose and the calibrations;
//! - [`Service`]: routes each bridged message (iceoryx2, zenoh) and serves the queries;
//! - [`run`]: opens everything and turns the loop.
//!
//! One thread does everything (iceoryx2 ports are not `Send`); the link is read with a
//! short timeout so that shutdown, queries and the periodic work are never held up.

use std::collections::{BTreeMap, VecDeque};
use std::error::Error as StdError;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::{Context, bail};
use boresight_engine::align::Aligner;
use boresight_engine::compensate::{VehiclePose, geolocate};
use boresight_engine::geodesy::{GeodesyModel, Geodetic};
use boresight_engine::predict::PosePredictor;
use boresight_engine::rotation::from_euler_321;
use boresight_mavlink::link::{self, LinkSendError, MavLink, Received};
use boresight_mavlink::mavlink::dialects::common::{
    HEARTBEAT_DATA, MavAutopilot, MavMessage, MavModeFlag, MavState, MavType,
};
use boresight_mavlink::pointing::{GimbalFrame, pitch_yaw};
use boresight_mavlink::{Bridge, BridgeConfig, Frame, GimbalKind, StreamDecoder, encode_frame_v2};
use boresight_schemas::wire::{decode, encode};
use boresight_schemas::{Calibration, Geo, Message, VehicleId};
use boresight_transport::names::Names;
use boresight_transport::shm::{self, OwnPublisher};
use nalgebra::{Rotation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use zenoh::Wait;
use zenoh::handlers::FifoChannelHandler;

use crate::config::{Config, PointConfig};

/// Where the autopilot is (`udpin:IP:PORT`, `udpout:HOST:PORT`, `tcp:HOST:PORT`,
/// `serial:PATH:BAUD`); see [`boresight_mavlink::link`].
pub use boresight_mavlink::link::LinkUrl;

/// Arguments of the subcommand.
#[derive(clap::Args)]
pub struct Args {
    /// udpin:IP:PORT, udpout:HOST:PORT, tcp:HOST:PORT or serial:PATH:BAUD.
    #[arg(long)]
    pub connect: String,
    /// The vehicle whose calibrator gets the streams.
    #[arg(long)]
    pub vehicle: String,
    /// TOML configuration (namespace, zenoh).
    #[arg(long)]
    pub config: Option<std::path::PathBuf>,
    /// MAVLink bridge configuration (TOML, docs/MAVLINK.md).
    #[arg(long)]
    pub mavlink_config: std::path::PathBuf,
    /// Our MAVLink component id on the vehicle's system (191: onboard computer).
    #[arg(long, default_value_t = 191)]
    pub component_id: u8,
    /// Seconds between counter reports in the log.
    #[arg(long, default_value_t = 10.0)]
    pub stats_period_s: f64,
}

/// Runs the bridge until SIGINT/SIGTERM.
pub fn execute(args: Args) -> anyhow::Result<()> {
    let options = Options {
        link: args.connect.parse()?,
        vehicle: crate::vehicle_arg(&args.vehicle)?,
        component_id: args.component_id,
        stats_period: Duration::try_from_secs_f64(args.stats_period_s.max(0.1))
            .context("--stats-period-s")?,
    };
    let config = Config::load_or_default(args.config.as_deref())?;
    let bridge_config = crate::input::load_bridge_config(&args.mavlink_config)?;
    let stop = std::sync::Arc::new(AtomicBool::new(false));
    let rt = crate::runtime()?;
    {
        let stop = stop.clone();
        rt.spawn(async move {
            crate::terminated().await;
            stop.store(true, Ordering::Relaxed);
        });
    }
    run(&options, &config, bridge_config, &stop)
}

/// Options of the command.
pub struct Options {
    /// The link.
    pub link: LinkUrl,
    /// The vehicle whose streams go to its calibrator.
    pub vehicle: VehicleId,
    /// Our component id on the vehicle's system (default 191, onboard computer).
    pub component_id: u8,
    /// Period of the counters in the log.
    pub stats_period: Duration,
}

/// A point request (`<root>/<vehicle>/point`, JSON payload). Degrees and metres: an edge.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PointRequest {
    /// Target latitude, degrees.
    pub lat_deg: f64,
    /// Target longitude, degrees.
    pub lon_deg: f64,
    /// Target WGS84 ellipsoidal height, metres.
    pub alt_m: f64,
    /// The gimbal device to aim (default: the first configured gimbal of the vehicle).
    #[serde(default)]
    pub gimbal_component: Option<u8>,
    /// Keep the geocoordinate in the image centre for this long, seconds, re-sending the
    /// command at `[point] rate_hz` from the newest pose (default 0: one command). A new
    /// request for the same gimbal replaces the hold; 0 ends it.
    #[serde(default)]
    pub hold_s: f64,
}

impl PointRequest {
    /// The target, if the coordinates and the hold are in range.
    fn target(&self, max_hold_s: f64) -> Result<Geodetic, String> {
        if !(self.lat_deg.is_finite()
            && self.lat_deg.abs() <= 90.0
            && self.lon_deg.is_finite()
            && self.lon_deg.abs() <= 180.0
            && self.alt_m.is_finite()
            && self.alt_m.abs() < 1.0e5)
        {
            return Err("the target coordinates are out of range".into());
        }
        if !(self.hold_s.is_finite() && (0.0..=max_hold_s).contains(&self.hold_s)) {
            return Err(format!(
                "hold_s must be between 0 and {max_hold_s} s (got {})",
                self.hold_s
            ));
        }
        Ok(Geodetic::from_degrees(
            self.lat_deg,
            self.lon_deg,
            self.alt_m,
        ))
    }
}

/// The reply: the angles sent in GIMBAL_MANAGER_SET_PITCHYAW.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PointReply {
    /// The vehicle.
    pub vehicle: String,
    /// The gimbal device aimed.
    pub gimbal_component: u8,
    /// Whose calibration was applied (the vehicle, or a gimbal's reference vehicle).
    pub calibration_vehicle: String,
    /// Whether that calibration had converged.
    pub calibration_converged: bool,
    /// Commanded yaw, degrees, in the frame `flags` say.
    pub yaw_deg: f64,
    /// Commanded pitch, degrees.
    pub pitch_deg: f64,
    /// What the angles would be without the calibration, degrees `[yaw, pitch]`.
    pub uncompensated_deg: [f64; 2],
    /// GIMBAL_MANAGER_FLAGS sent.
    pub flags: u32,
    /// Age of the newest attitude when the angles were computed, seconds: the pose was
    /// predicted over it (plus `[point] lead_s`).
    pub pose_age_s: f64,
    /// How long the bridge keeps re-sending the command, seconds (0: sent once).
    pub hold_s: f64,
}

#[derive(Default)]
struct Counters {
    datagrams: u64,
    frames: u64,
    shm: u64,
    zenoh_geo: u64,
    target_fixes: u64,
    geolocation_failed: u64,
    point_requests: u64,
    point_refused: u64,
    hold_commands: u64,
    hold_skipped: u64,
    timesync_answered: u64,
    sent: u64,
    send_errors: u64,
}

fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// An error and its causes on one line (the link's errors keep theirs as sources).
fn chain(e: &dyn StdError) -> String {
    let mut text = e.to_string();
    let mut source = e.source();
    while let Some(s) = source {
        text.push_str(": ");
        text.push_str(&s.to_string());
        source = s.source();
    }
    text
}

fn rotation_of(c: &Calibration) -> Rotation3<f64> {
    let [w, x, y, z] = c.pod_from_body_wxyz;
    UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z)).to_rotation_matrix()
}

/// The link, seen from our end: we are `component_id` on the vehicle's system.
struct VehicleLink {
    link: Box<dyn MavLink>,
    decoder: StreamDecoder,
    buf: Vec<u8>,
    system_id: u8,
    component_id: u8,
    sequence: u8,
}

impl VehicleLink {
    fn new(link: Box<dyn MavLink>, system_id: u8, component_id: u8) -> Self {
        Self {
            link,
            decoder: StreamDecoder::new(),
            // Any UDP datagram fits.
            buf: vec![0u8; 65536],
            system_id,
            component_id,
            sequence: 0,
        }
    }

    /// The frames that arrived within the link's read timeout. Link errors are logged,
    /// never fatal: the link reopens itself.
    fn receive(&mut self, counters: &mut Counters) -> Vec<Frame> {
        match self.link.receive(&mut self.buf) {
            Ok(received) => {
                if let Received::Datagram(_) = received {
                    counters.datagrams += 1;
                }
                received.decode(&self.buf, &mut self.decoder)
            }
            Err(e) if e.link_down() => {
                tracing::warn!("{}", chain(&e));
                Vec::new()
            }
            // ICMP port unreachable from an earlier send, and the like: not worth a warning.
            Err(e) => {
                tracing::debug!("{}", chain(&e));
                Vec::new()
            }
        }
    }

    /// Sends one message to the vehicle (counted; failures logged, never fatal); false
    /// if it did not go out.
    fn send(&mut self, message: &MavMessage, counters: &mut Counters) -> bool {
        let bytes = encode_frame_v2(self.system_id, self.component_id, self.sequence, message);
        self.sequence = self.sequence.wrapping_add(1);
        match self.link.send(&bytes) {
            Ok(()) => {
                counters.sent += 1;
                true
            }
            Err(LinkSendError::NoPeer { .. }) => false,
            Err(e) => {
                counters.send_errors += 1;
                tracing::debug!("MAVLink send: {}", chain(&e));
                false
            }
        }
    }

    /// Answers a TIMESYNC request addressed to us with our clock, as an onboard computer
    /// must: autopilots stamp what we send them with it.
    fn answer_timesync(&mut self, frame: &Frame, receipt_ns: u64, counters: &mut Counters) {
        if let MavMessage::TIMESYNC(request) = &frame.message
            && let Some(answer) = Bridge::timesync_answer(
                request,
                (frame.system_id, frame.component_id),
                (self.system_id, self.component_id),
                receipt_ns,
            )
            && self.send(&answer, counters)
        {
            counters.timesync_answered += 1;
        }
    }

    /// The once-a-second messages: HEARTBEAT, and a TIMESYNC request (the answers map
    /// the vehicles' clocks).
    fn every_second(&mut self, bridge: &mut Bridge, counters: &mut Counters) {
        let heartbeat = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: MavModeFlag::empty(),
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        });
        self.send(&heartbeat, counters);
        let timesync = bridge.timesync_request(now_ns());
        self.send(&timesync, counters);
    }
}

/// A track waits at most this long for the streams to pass it, ns.
const LOCATE_WAIT_NS: u64 = 500_000_000;
/// Tracks waiting at most (a stalled attitude stream must not grow the queue), 10 s at 50 Hz.
const LOCATE_MAX_PENDING: usize = 500;

/// Tracks of the geolocated vehicle waiting until its own streams pass their exposure
/// time: the pose and gimbal angles are interpolated there, not taken at arrival (at a
/// 5°/s line-of-sight rate the tracker's 50 ms would be 0.25°, 30 m on the ground).
struct Locator {
    /// The streams of the first gimbal's frame (the vehicle, or its reference vehicle).
    aligner: Aligner,
    /// (exposure ns, pixel), oldest first.
    pending: VecDeque<(u64, [f64; 2])>,
    last_prune: Instant,
    /// The tracked object and its ellipsoidal height, metres.
    target: VehicleId,
    target_alt_m: f64,
}

impl Locator {
    /// Takes one message of the located frame; false if it was a track and the queue is
    /// full (counted as a failed geolocation).
    fn push(&mut self, message: &Message) -> bool {
        match message {
            Message::Track(t) if self.pending.len() < LOCATE_MAX_PENDING => {
                self.pending.push_back((t.stamp_ns, t.pixel));
                true
            }
            Message::Track(_) => false,
            other => {
                self.aligner.push(other);
                true
            }
        }
    }

    /// Locates the tracks whose exposure the streams have passed (or that waited
    /// [`LOCATE_WAIT_NS`]) with `calibration` of the located frame: the fixes to publish
    /// and how many tracks could not be located. Without a calibration, tracks are let go.
    fn locate(&mut self, now_ns: u64, calibration: Option<&Calibration>) -> (Vec<Geo>, u64) {
        let (mut fixes, mut failed) = (Vec::new(), 0);
        let rotation = calibration.map(rotation_of);
        while let Some(&(stamp_ns, pixel)) = self.pending.front() {
            if !self.aligner.own_ready(stamp_ns) && now_ns.saturating_sub(stamp_ns) < LOCATE_WAIT_NS
            {
                break;
            }
            self.pending.pop_front();
            let Some(rotation) = rotation.as_ref() else {
                continue;
            };
            match self.locate_one(rotation, stamp_ns, pixel) {
                Some(geo) if Message::Geo(geo.clone()).validate().is_ok() => fixes.push(geo),
                Some(_) => {}
                None => failed += 1,
            }
        }
        if self.last_prune.elapsed() >= Duration::from_secs(1) {
            self.last_prune = Instant::now();
            // Two seconds behind the oldest waiting track: brackets for all of them.
            let oldest = self.pending.front().map_or(now_ns, |(t, _)| *t);
            self.aligner
                .prune_before(oldest.saturating_sub(2_000_000_000));
        }
        (fixes, failed)
    }

    fn locate_one(
        &mut self,
        pod_from_body: &Rotation3<f64>,
        stamp_ns: u64,
        pixel: [f64; 2],
    ) -> Option<Geo> {
        let own = self.aligner.own_at(stamp_ns).ok()?;
        let pose = VehiclePose {
            antenna: own.own,
            body_from_ned: own.body_from_ned,
            lever_arm_body_m: own.lever_arm_body_m,
        };
        let p = geolocate(
            pod_from_body,
            &pose,
            &own.cam_from_pod,
            &own.camera,
            pixel,
            self.target_alt_m,
        )
        .ok()?;
        Some(Geo {
            vehicle: self.target.clone(),
            stamp_ns,
            lat_deg: p.lat_rad.to_degrees(),
            lon_deg: p.lon_rad.to_degrees(),
            alt_m: p.alt_m,
            vel_ned_mps: None,
            h_acc_m: None,
            v_acc_m: None,
        })
    }
}

/// One configured gimbal: its kind, and whose calibration applies to it.
struct GimbalAim {
    component: u8,
    kind: GimbalKind,
    /// The vehicle (joint angles) or the gimbal's reference vehicle (horizon-stabilised).
    calibration_vehicle: VehicleId,
}

/// A geocoordinate kept in the image centre of one gimbal.
struct Hold {
    target: Geodetic,
    until: Instant,
    next: Instant,
}

/// Everything a gimbal command needs: the gimbals, the vehicle's pose (predicted to when
/// the command acts), the latest calibrations, and the holds.
struct Pointer {
    vehicle: VehicleId,
    aims: Vec<GimbalAim>,
    /// The vehicle's own attitude, position and lever arm; the pointing rule derives a
    /// horizon-stabilised gimbal's frame from them.
    pose: PosePredictor,
    calibrations: BTreeMap<VehicleId, Calibration>,
    holds: BTreeMap<u8, Hold>,
    config: PointConfig,
}

impl Pointer {
    /// Keeps what the pose needs of one of the vehicle's own messages.
    fn observe(&mut self, message: &Message) {
        match message {
            Message::Attitude(a) => self.pose.push_attitude(
                a.stamp_ns,
                UnitQuaternion::from_rotation_matrix(&from_euler_321(
                    a.yaw_rad,
                    a.pitch_rad,
                    a.roll_rad,
                )),
            ),
            Message::Geo(g) => self.pose.push_position(
                g.stamp_ns,
                Geodetic::from_degrees(g.lat_deg, g.lon_deg, g.alt_m),
                g.vel_ned_mps.map(Vector3::from),
            ),
            Message::Mount(m) => self.pose.lever_arm_body_m = Vector3::from(m.lever_arm_m),
            Message::Camera(_) | Message::Gimbal(_) | Message::Track(_) => {}
        }
    }

    /// The gimbal a request means (default the first configured).
    fn aim_index(&self, component: Option<u8>) -> Result<usize, String> {
        match component {
            Some(c) => self
                .aims
                .iter()
                .position(|a| a.component == c)
                .ok_or_else(|| {
                    format!(
                        "gimbal component {c} is not configured for {}",
                        self.vehicle
                    )
                }),
            None if self.aims.is_empty() => {
                Err(format!("no gimbal is configured for {}", self.vehicle))
            }
            None => Ok(0),
        }
    }

    fn hold_period(&self) -> Duration {
        Duration::from_secs_f64(1.0 / self.config.rate_hz.clamp(0.1, 100.0))
    }

    /// Aims gimbal `index` at `target` now and starts, replaces or ends its hold.
    fn start(
        &mut self,
        index: usize,
        target: Geodetic,
        hold_s: f64,
        bridge: &Bridge,
        link: &mut VehicleLink,
        counters: &mut Counters,
    ) -> Result<PointReply, String> {
        let component = self.aims[index].component;
        // A new request replaces the gimbal's hold, whether or not this one can be sent.
        self.holds.remove(&component);
        let mut reply = self.aim_once(index, &target, bridge, link, counters)?;
        tracing::info!(
            gimbal = component,
            yaw_deg = reply.yaw_deg,
            pitch_deg = reply.pitch_deg,
            hold_s,
            "GIMBAL_MANAGER_SET_PITCHYAW sent"
        );
        if hold_s > 0.0 {
            let now = Instant::now();
            self.holds.insert(
                component,
                Hold {
                    target,
                    until: now + Duration::from_secs_f64(hold_s),
                    next: now + self.hold_period(),
                },
            );
            reply.hold_s = hold_s;
        }
        Ok(reply)
    }

    /// Re-sends the commands of the holds that are due, from the newest pose.
    fn run_holds(&mut self, bridge: &Bridge, link: &mut VehicleLink, counters: &mut Counters) {
        if self.holds.is_empty() {
            return;
        }
        let now = Instant::now();
        self.holds.retain(|_, h| h.until > now);
        let due: Vec<(u8, Geodetic)> = self
            .holds
            .iter()
            .filter(|(_, h)| h.next <= now)
            .map(|(c, h)| (*c, h.target))
            .collect();
        let period = self.hold_period();
        for (component, target) in due {
            if let Some(h) = self.holds.get_mut(&component) {
                // From now, not from the missed slot: a stall must not cause a burst.
                h.next = now + period;
            }
            let Some(index) = self.aims.iter().position(|a| a.component == component) else {
                continue;
            };
            match self.aim_once(index, &target, bridge, link, counters) {
                Ok(_) => counters.hold_commands += 1,
                Err(e) => {
                    counters.hold_skipped += 1;
                    tracing::debug!(gimbal = component, "hold command skipped: {e}");
                }
            }
        }
    }

    /// Computes the compensated angles of one gimbal for `target` from the pose predicted
    /// to when the gimbal acts, and sends GIMBAL_MANAGER_SET_PITCHYAW.
    fn aim_once(
        &self,
        index: usize,
        target: &Geodetic,
        bridge: &Bridge,
        link: &mut VehicleLink,
        counters: &mut Counters,
    ) -> Result<PointReply, String> {
        let aim = &self.aims[index];
        let calibration = self
            .calibrations
            .get(&aim.calibration_vehicle)
            .ok_or_else(|| format!("no calibration of {} is available", aim.calibration_vehicle))?;
        let lead_ns = (self.config.lead_s.clamp(0.0, 10.0) * 1e9) as u64;
        let predicted = self
            .pose
            .predict(now_ns() + lead_ns, &self.config.predict)
            .map_err(|e| e.to_string())?;
        let frame = GimbalFrame::of(
            &aim.kind,
            bridge.reference_yaw_is_earth(&aim.calibration_vehicle),
        )
        .ok_or("the gimbal has not said its yaw frame yet")?;
        let command = pitch_yaw(
            frame,
            &rotation_of(calibration),
            &predicted.pose,
            target,
            GeodesyModel::Wgs84,
        );
        if !link.send(&command.message(link.system_id, aim.component), counters) {
            return Err("the link has no peer to send to yet".into());
        }
        let (angles, raw) = (command.angles, command.uncompensated);
        tracing::debug!(
            gimbal = aim.component,
            yaw_deg = angles.yaw_rad.to_degrees(),
            pitch_deg = angles.pitch_rad.to_degrees(),
            "GIMBAL_MANAGER_SET_PITCHYAW sent"
        );
        Ok(PointReply {
            vehicle: self.vehicle.to_string(),
            gimbal_component: aim.component,
            calibration_vehicle: aim.calibration_vehicle.to_string(),
            calibration_converged: calibration.converged,
            yaw_deg: angles.yaw_rad.to_degrees(),
            pitch_deg: angles.pitch_rad.to_degrees(),
            uncompensated_deg: [raw.yaw_rad.to_degrees(), raw.pitch_rad.to_degrees()],
            flags: command.flags().bits(),
            pose_age_s: predicted.attitude_age_s,
            hold_s: 0.0,
        })
    }
}

type SampleChannel = FifoChannelHandler<zenoh::sample::Sample>;
type QueryChannel = FifoChannelHandler<zenoh::query::Query>;

/// The bridge's zenoh side: the session, what it subscribes and serves.
struct Zenoh {
    session: zenoh::Session,
    /// `<root>/<v>/calibration` of the vehicle and each reference vehicle.
    calibrations: Vec<zenoh::pubsub::Subscriber<SampleChannel>>,
    point: zenoh::query::Queryable<QueryChannel>,
    target_fix: zenoh::pubsub::Publisher<'static>,
}

impl Zenoh {
    fn open(
        config: &Config,
        names: &Names,
        vehicle: &VehicleId,
        own: &[VehicleId],
    ) -> anyhow::Result<Self> {
        let session = zenoh::open(config.zenoh.to_zenoh()?)
            .wait()
            .map_err(|e| anyhow::anyhow!("cannot open the zenoh session: {e}"))?;
        let calibrations = own
            .iter()
            .map(|v| {
                session
                    .declare_subscriber(names.calibration(v))
                    .wait()
                    .map_err(|e| anyhow::anyhow!("calibration subscriber: {e}"))
            })
            .collect::<anyhow::Result<Vec<_>>>()?;
        let point = session
            .declare_queryable(names.point_request(vehicle))
            .wait()
            .map_err(|e| anyhow::anyhow!("point queryable: {e}"))?;
        let target_fix = session
            .declare_publisher(names.target_fix(vehicle))
            .wait()
            .map_err(|e| anyhow::anyhow!("target fix publisher: {e}"))?;
        Ok(Self {
            session,
            calibrations,
            point,
            target_fix,
        })
    }

    fn close(self) {
        drop(self.point);
        let _ = self.session.close().wait();
    }
}

/// The bridge of one vehicle: everything the loop turns.
struct Service {
    names: Names,
    bridge: Bridge,
    link: VehicleLink,
    /// iceoryx2 own streams of the vehicle and of its gimbals' reference vehicles.
    publishers: BTreeMap<VehicleId, OwnPublisher>,
    /// Camera and mount of the own vehicles: iceoryx2 keeps no history, so they are
    /// repeated every second for calibrators that start later.
    statics: Vec<Message>,
    locator: Option<Locator>,
    pointer: Pointer,
    counters: Counters,
}

impl Service {
    /// Reads the link once and pushes every frame through the bridge (answering
    /// TIMESYNC requests on the way), routing what comes out.
    fn receive(&mut self, zenoh: &Zenoh) {
        let frames = self.link.receive(&mut self.counters);
        let receipt_ns = now_ns();
        for frame in &frames {
            self.counters.frames += 1;
            self.link
                .answer_timesync(frame, receipt_ns, &mut self.counters);
            let out = self.bridge.push(
                receipt_ns,
                frame.system_id,
                frame.component_id,
                &frame.message,
            );
            for message in out {
                self.route(&message, &zenoh.session);
            }
        }
    }

    /// Publishes one bridged message where it belongs, and keeps what pointing and
    /// geolocation need of it.
    fn route(&mut self, message: &Message, session: &zenoh::Session) {
        let vehicle = message.vehicle();
        let Some(publisher) = self.publishers.get(vehicle) else {
            // Another system: only its position is of use (a peer, a cooperative target).
            if let Message::Geo(_) = message {
                match encode(message) {
                    Ok(bytes) => match session.put(self.names.geo(vehicle), bytes).wait() {
                        Ok(()) => self.counters.zenoh_geo += 1,
                        Err(e) => tracing::warn!("geo put: {e}"),
                    },
                    Err(e) => tracing::warn!("geo encoding: {e}"),
                }
            }
            return;
        };
        match publisher.publish(message) {
            Ok(_) => self.counters.shm += 1,
            Err(e) => tracing::warn!("iceoryx2 publish: {e}"),
        }
        if let Some(locator) = self.locator.as_mut()
            && locator.aligner.vehicle() == vehicle
            && !locator.push(message)
        {
            self.counters.geolocation_failed += 1;
        }
        if vehicle == &self.pointer.vehicle {
            self.pointer.observe(message);
        }
        if let Message::Mount(_) | Message::Camera(_) = message {
            self.statics.push(message.clone());
        }
    }

    /// Locates the tracks that are ready and puts their fixes on zenoh.
    fn publish_fixes(&mut self, zenoh: &Zenoh) {
        let Some(locator) = self.locator.as_mut() else {
            return;
        };
        let calibration = self.pointer.calibrations.get(locator.aligner.vehicle());
        let (fixes, failed) = locator.locate(now_ns(), calibration);
        self.counters.geolocation_failed += failed;
        for fix in fixes {
            match encode(&Message::Geo(fix)) {
                Ok(bytes) => match zenoh.target_fix.put(bytes).wait() {
                    Ok(()) => self.counters.target_fixes += 1,
                    Err(e) => tracing::warn!("target fix put: {e}"),
                },
                Err(e) => tracing::warn!("target fix encoding: {e}"),
            }
        }
    }

    /// Keeps the calibrations published since the last call.
    fn take_calibrations(&mut self, zenoh: &Zenoh) {
        for sub in &zenoh.calibrations {
            while let Ok(Some(sample)) = sub.try_recv() {
                match decode::<Calibration>(&sample.payload().to_bytes()) {
                    Ok(c) if c.validate().is_ok() => {
                        self.pointer.calibrations.insert(c.vehicle.clone(), c);
                    }
                    _ => tracing::debug!("undecodable calibration on {}", sample.key_expr()),
                }
            }
        }
    }

    /// Answers the point queries that are waiting.
    fn answer_point_queries(&mut self, zenoh: &Zenoh) {
        while let Ok(Some(query)) = zenoh.point.try_recv() {
            self.counters.point_requests += 1;
            let reply = self.point(
                query.payload().map(|p| p.to_bytes().into_owned()),
                &zenoh.session,
            );
            let key = query.key_expr().clone();
            let result = match reply {
                Ok(r) => serde_json::to_vec(&r)
                    .map_err(|e| e.to_string())
                    .and_then(|bytes| query.reply(key, bytes).wait().map_err(|e| e.to_string())),
                Err(message) => {
                    self.counters.point_refused += 1;
                    tracing::warn!("point request refused: {message}");
                    query.reply_err(message).wait().map_err(|e| e.to_string())
                }
            };
            if let Err(e) = result {
                tracing::warn!("point reply: {e}");
            }
        }
    }

    /// Serves one point request: computes the compensated angles, sends them, replies;
    /// starts, replaces or ends the gimbal's hold.
    fn point(
        &mut self,
        payload: Option<Vec<u8>>,
        session: &zenoh::Session,
    ) -> Result<PointReply, String> {
        let payload = payload.ok_or("a point request needs a JSON payload")?;
        let request: PointRequest =
            serde_json::from_slice(&payload).map_err(|e| format!("bad point request: {e}"))?;
        let target = request.target(self.pointer.config.max_hold_s)?;
        let index = self.pointer.aim_index(request.gimbal_component)?;
        let calibration_vehicle = self.pointer.aims[index].calibration_vehicle.clone();
        if !self.pointer.calibrations.contains_key(&calibration_vehicle)
            && let Some(c) = fetch_calibration(session, &self.names, &calibration_vehicle)
        {
            self.pointer.calibrations.insert(calibration_vehicle, c);
        }
        self.pointer.start(
            index,
            target,
            request.hold_s,
            &self.bridge,
            &mut self.link,
            &mut self.counters,
        )
    }

    fn run_holds(&mut self) {
        self.pointer
            .run_holds(&self.bridge, &mut self.link, &mut self.counters);
    }

    fn every_second(&mut self) {
        self.link.every_second(&mut self.bridge, &mut self.counters);
        for message in &self.statics {
            if let Some(p) = self.publishers.get(message.vehicle())
                && let Err(e) = p.publish(message)
            {
                tracing::warn!("iceoryx2 publish: {e}");
            }
        }
    }

    fn log_counters(&self) {
        let c = &self.counters;
        let stats = self.bridge.stats();
        tracing::info!(
            datagrams = c.datagrams,
            frames = c.frames,
            refused = ?self.link.decoder.stats().refused,
            emitted = ?stats.emitted,
            dropped = ?stats.dropped,
            stamped = ?stats.stamped,
            timesync_answered = c.timesync_answered,
            shm = c.shm,
            zenoh_geo = c.zenoh_geo,
            target_fixes = c.target_fixes,
            geolocation_failed = c.geolocation_failed,
            point_requests = c.point_requests,
            point_refused = c.point_refused,
            hold_commands = c.hold_commands,
            hold_skipped = c.hold_skipped,
            sent = c.sent,
            send_errors = c.send_errors,
            "MAVLink counters"
        );
    }
}

/// A calibration not published since we started: asks the calibrator (bounded).
fn fetch_calibration(
    session: &zenoh::Session,
    names: &Names,
    vehicle: &VehicleId,
) -> Option<Calibration> {
    let replies = session
        .get(names.calibration(vehicle))
        .timeout(Duration::from_secs(2))
        .wait()
        .ok()?;
    let mut found = None;
    while let Ok(reply) = replies.recv() {
        if let Ok(sample) = reply.result()
            && let Ok(c) = decode::<Calibration>(&sample.payload().to_bytes())
            && c.validate().is_ok()
            && &c.vehicle == vehicle
        {
            found = Some(c);
        }
    }
    found
}

/// The gimbals of the vehicle (with whose calibration each is aimed) and every vehicle
/// whose streams this bridge publishes: the vehicle, then its gimbals' reference vehicles.
fn gimbals(
    system: &boresight_mavlink::SystemConfig,
) -> anyhow::Result<(Vec<GimbalAim>, Vec<VehicleId>)> {
    let mut own = vec![system.vehicle.clone()];
    let mut aims = Vec::new();
    for gimbal in &system.gimbals {
        let reference = gimbal
            .reference_vehicle(&system.vehicle)
            .context("gimbal reference vehicle")?;
        let calibration_vehicle = reference.clone().unwrap_or_else(|| system.vehicle.clone());
        own.extend(reference);
        aims.push(GimbalAim {
            component: gimbal.component_id,
            kind: gimbal.kind.clone(),
            calibration_vehicle,
        });
    }
    Ok((aims, own))
}

/// Runs the bridge until `stop` is set.
pub fn run(
    options: &Options,
    config: &Config,
    bridge_config: BridgeConfig,
    stop: &AtomicBool,
) -> anyhow::Result<()> {
    let system = bridge_config
        .systems
        .iter()
        .find(|s| s.vehicle == options.vehicle)
        .with_context(|| {
            format!(
                "the MAVLink config maps no system id to vehicle {}",
                options.vehicle
            )
        })?
        .clone();
    let bridge = Bridge::new(bridge_config).context("invalid MAVLink config")?;
    let names = config.names();
    let (aims, own) = gimbals(&system)?;

    let link = link::open(&options.link)?;
    let cleaned = shm::cleanup_dead_nodes();
    if cleaned > 0 {
        tracing::info!(cleaned, "removed iceoryx2 resources of dead processes");
    }
    let node =
        shm::node(&format!("boresight-mavlink-{}", options.vehicle)).context("iceoryx2 node")?;
    let mut publishers = BTreeMap::new();
    for v in &own {
        publishers.insert(
            v.clone(),
            OwnPublisher::new(&node, &names, v).context("iceoryx2 publisher")?,
        );
    }
    let zenoh = Zenoh::open(config, &names, &options.vehicle, &own)?;

    // Tracks are located in the first gimbal's frame (the one `point` aims by default),
    // when the config gives the target's height.
    let locator = system
        .tracker
        .as_ref()
        .and_then(|t| Some((t.target.clone(), t.target_alt_m?)))
        .and_then(|(target, target_alt_m)| {
            aims.first().map(|aim| Locator {
                aligner: Aligner::new(aim.calibration_vehicle.clone(), config.calibration.sync),
                pending: VecDeque::new(),
                last_prune: Instant::now(),
                target,
                target_alt_m,
            })
        });
    let mut service = Service {
        names,
        bridge,
        link: VehicleLink::new(link, system.system_id, options.component_id),
        publishers,
        statics: Vec::new(),
        locator,
        pointer: Pointer {
            vehicle: options.vehicle.clone(),
            aims,
            pose: PosePredictor::default(),
            calibrations: BTreeMap::new(),
            holds: BTreeMap::new(),
            config: config.point.clone(),
        },
        counters: Counters::default(),
    };
    tracing::info!(
        vehicle = %options.vehicle,
        link = ?options.link,
        streams = ?own.iter().map(ToString::to_string).collect::<Vec<_>>(),
        "MAVLink bridge up"
    );

    let mut last_second = Instant::now() - Duration::from_secs(2);
    let mut last_stats = Instant::now();
    while !stop.load(Ordering::Relaxed) {
        service.receive(&zenoh);
        service.publish_fixes(&zenoh);
        service.take_calibrations(&zenoh);
        service.answer_point_queries(&zenoh);
        service.run_holds();
        if last_second.elapsed() >= Duration::from_secs(1) {
            last_second = Instant::now();
            service.every_second();
        }
        if last_stats.elapsed() >= options.stats_period {
            last_stats = Instant::now();
            service.log_counters();
        }
    }
    service.log_counters();
    zenoh.close();
    tracing::info!("MAVLink bridge stopped");
    Ok(())
}

/// `boresight point`: asks the vehicle's `boresight mavlink` to aim, returns its reply.
pub fn request_point(
    session: &zenoh::Session,
    names: &Names,
    vehicle: &VehicleId,
    request: &PointRequest,
    timeout: Duration,
) -> anyhow::Result<PointReply> {
    let payload = serde_json::to_vec(request).context("point request")?;
    let deadline = Instant::now() + timeout;
    // A query sent before this new session has learnt of the bridge's queryable reaches
    // nobody: wait (bounded) until it matches one, then ask once.
    let querier = session
        .declare_querier(names.point_request(vehicle))
        .timeout(timeout)
        .wait()
        .map_err(|e| anyhow::anyhow!("point querier: {e}"))?;
    while !querier
        .matching_status()
        .wait()
        .map_err(|e| anyhow::anyhow!("point querier: {e}"))?
        .matching()
    {
        if Instant::now() >= deadline {
            bail!(
                "no `boresight mavlink --vehicle {vehicle}` is serving {} (waited {:.1} s)",
                names.point_request(vehicle),
                timeout.as_secs_f64()
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let replies = querier
        .get()
        .payload(payload)
        .wait()
        .map_err(|e| anyhow::anyhow!("point request: {e}"))?;
    match replies.recv() {
        Ok(reply) => match reply.result() {
            Ok(sample) => serde_json::from_slice(&sample.payload().to_bytes())
                .context("the bridge's reply is not a point reply"),
            Err(e) => bail!(
                "the bridge of {vehicle} refused: {}",
                String::from_utf8_lossy(&e.payload().to_bytes())
            ),
        },
        Err(_) => bail!(
            "no `boresight mavlink --vehicle {vehicle}` answered on {} within {:.1} s",
            names.point_request(vehicle),
            timeout.as_secs_f64()
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn request(lat_deg: f64, lon_deg: f64, alt_m: f64, hold_s: f64) -> PointRequest {
        PointRequest {
            lat_deg,
            lon_deg,
            alt_m,
            gimbal_component: None,
            hold_s,
        }
    }

    #[test]
    fn point_requests_out_of_range_are_refused_with_the_reason() {
        let ok = request(47.5, -8.25, 612.0, 4.0).target(3600.0).unwrap();
        assert_eq!(ok, Geodetic::from_degrees(47.5, -8.25, 612.0));
        for bad in [
            request(f64::NAN, 0.0, 0.0, 0.0),
            request(90.5, 0.0, 0.0, 0.0),
            request(0.0, -180.5, 0.0, 0.0),
            request(0.0, 0.0, f64::INFINITY, 0.0),
            request(0.0, 0.0, 2.0e5, 0.0),
        ] {
            assert_eq!(
                bad.target(3600.0).unwrap_err(),
                "the target coordinates are out of range"
            );
        }
        for hold_s in [-1.0, 3600.5, f64::NAN] {
            let e = request(0.0, 0.0, 0.0, hold_s).target(3600.0).unwrap_err();
            assert!(e.starts_with("hold_s must be between 0 and 3600 s"), "{e}");
        }
    }

    #[test]
    fn a_point_request_is_the_json_point_sends() {
        // The wire form `boresight point` and other clients send (docs/MAVLINK.md).
        let r: PointRequest = serde_json::from_str(
            r#"{"lat_deg":31.5,"lon_deg":104.7,"alt_m":480.0,"gimbal_component":155,"hold_s":4}"#,
        )
        .unwrap();
        assert_eq!(r.gimbal_component, Some(155));
        assert_eq!(r.hold_s, 4.0);
        let r: PointRequest =
            serde_json::from_str(r#"{"lat_deg":31.5,"lon_deg":104.7,"alt_m":480.0}"#).unwrap();
        assert_eq!((r.gimbal_component, r.hold_s), (None, 0.0));
        assert!(
            serde_json::from_str::<PointRequest>(
                r#"{"lat_deg":1,"lon_deg":2,"alt_m":3,"speed":9}"#
            )
            .is_err(),
            "unknown keys are refused"
        );
    }
}
