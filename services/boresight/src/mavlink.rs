//! `boresight mavlink --connect URL --vehicle ID`: the live MAVLink bridge of one vehicle.
//!
//! ```text
//! link (udpin/udpout/tcp/serial) ─▶ StreamDecoder ─▶ Bridge ─┬▶ iceoryx2 own streams (vehicle + gimbal reference vehicles)
//!                                                     ├▶ zenoh <root>/<peer>/geo (other systems, FOLLOW_TARGET)
//!                                                     └▶ latest pose ─┬▶ zenoh <root>/<vehicle>/target_fix (tracks located)
//! zenoh <root>/<vehicle>/point (query) ───────────────────────────────┴▶ GIMBAL_MANAGER_SET_PITCHYAW ─▶ link
//! ```
//!
//! One thread does everything (iceoryx2 ports are not `Send`); the link is read with a
//! short timeout so that shutdown, queries and the periodic work are never held up.

use std::collections::{BTreeMap, VecDeque};
use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpStream, ToSocketAddrs, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::{Context, bail};
use boresight_engine::align::Aligner;
use boresight_engine::compensate::{VehiclePose, geolocate, pointing_angles};
use boresight_engine::geodesy::{GeodesyModel, Geodetic};
use boresight_engine::predict::PosePredictor;
use boresight_engine::rotation::from_euler_321;
use boresight_mavlink::mavlink::dialects::common::{
    GIMBAL_MANAGER_SET_PITCHYAW_DATA, GimbalManagerFlags, HEARTBEAT_DATA, MavAutopilot, MavMessage,
    MavModeFlag, MavState, MavType,
};
use boresight_mavlink::{Bridge, BridgeConfig, Frame, GimbalKind, StreamDecoder, encode_frame_v2};
use boresight_schemas::wire::{decode, encode};
use boresight_schemas::{Calibration, Geo, Message, VehicleId};
use boresight_transport::names::Names;
use boresight_transport::shm::{self, OwnPublisher};
use nalgebra::{Rotation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use zenoh::Wait;

use crate::config::{Config, PointConfig};

/// Where the autopilot is.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum LinkUrl {
    /// Listen on a UDP address; replies go to the last sender (`udpin:127.0.0.1:14550`).
    UdpIn(SocketAddr),
    /// Send to a UDP address and listen on an ephemeral port (`udpout:HOST:PORT`).
    UdpOut(String),
    /// Connect to a TCP server (`tcp:HOST:PORT`), reconnecting when it drops.
    Tcp(String),
    /// A serial port (`serial:/dev/ttyUSB0:57600`, 8N1, no flow control), reopened when
    /// it fails (a USB adapter unplugged and plugged back in).
    Serial {
        /// Device path.
        path: String,
        /// Baud rate.
        baud: u32,
    },
}

impl std::str::FromStr for LinkUrl {
    type Err = anyhow::Error;

    fn from_str(s: &str) -> anyhow::Result<Self> {
        let (scheme, rest) = s.split_once(':').with_context(|| {
            format!("{s:?}: expected SCHEME:ADDRESS (udpin, udpout, tcp, serial)")
        })?;
        match scheme {
            "udpin" => Ok(Self::UdpIn(
                rest.parse()
                    .with_context(|| format!("{s:?}: udpin needs IP:PORT"))?,
            )),
            "udpout" | "udp" => Ok(Self::UdpOut(host_port(s, rest)?)),
            "tcp" | "tcpout" => Ok(Self::Tcp(host_port(s, rest)?)),
            "serial" => {
                let (path, baud) = rest
                    .rsplit_once(':')
                    .with_context(|| format!("{s:?}: serial needs PATH:BAUD"))?;
                let baud = baud
                    .parse()
                    .with_context(|| format!("{s:?}: bad baud rate"))?;
                Ok(Self::Serial {
                    path: path.into(),
                    baud,
                })
            }
            other => bail!("{s:?}: unknown link scheme {other:?} (udpin, udpout, tcp, serial)"),
        }
    }
}

fn host_port(url: &str, rest: &str) -> anyhow::Result<String> {
    let ok = rest
        .rsplit_once(':')
        .is_some_and(|(h, p)| !h.is_empty() && p.parse::<u16>().is_ok());
    anyhow::ensure!(ok, "{url:?}: expected HOST:PORT");
    Ok(rest.to_string())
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

/// Tracks of the geolocated vehicle waiting until its own streams pass their exposure
/// time: the pose and gimbal angles are interpolated there, not taken at arrival (at a
/// 5°/s line-of-sight rate the tracker's 50 ms would be 0.25°, 30 m on the ground).
struct Locator {
    aligner: Aligner,
    /// (exposure ns, pixel), oldest first.
    pending: VecDeque<(u64, [f64; 2])>,
    last_prune: Instant,
}

/// A track waits at most this long for the streams to pass it, ns.
const LOCATE_WAIT_NS: u64 = 500_000_000;
/// Tracks waiting at most (a stalled attitude stream must not grow the queue), 10 s at 50 Hz.
const LOCATE_MAX_PENDING: usize = 500;

/// A geocoordinate kept in the image centre of one gimbal.
struct Hold {
    target: Geodetic,
    until: Instant,
    next: Instant,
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

enum Conn {
    Udp {
        socket: UdpSocket,
        peer: Option<SocketAddr>,
    },
    Tcp {
        address: String,
        stream: Option<TcpStream>,
        retry_at: Instant,
    },
    Serial {
        path: String,
        baud: u32,
        port: Option<serialport::TTYPort>,
        retry_at: Instant,
    },
}

/// How long a lost TCP or serial link waits before the next attempt.
const RECONNECT_PERIOD: Duration = Duration::from_secs(1);

fn open_serial(path: &str, baud: u32) -> anyhow::Result<serialport::TTYPort> {
    // 8N1 without flow control: what autopilot telemetry ports and radios use.
    serialport::new(path, baud)
        .data_bits(serialport::DataBits::Eight)
        .parity(serialport::Parity::None)
        .stop_bits(serialport::StopBits::One)
        .flow_control(serialport::FlowControl::None)
        .timeout(READ_TIMEOUT)
        .open_native()
        .with_context(|| format!("cannot open serial port {path} at {baud} Bd"))
}

const READ_TIMEOUT: Duration = Duration::from_millis(10);

impl Conn {
    fn open(link: &LinkUrl) -> anyhow::Result<Self> {
        match link {
            LinkUrl::UdpIn(addr) => {
                let socket =
                    UdpSocket::bind(addr).with_context(|| format!("cannot bind UDP {addr}"))?;
                if let Ok(local) = socket.local_addr() {
                    tracing::info!(%local, "UDP listening");
                }
                socket
                    .set_read_timeout(Some(READ_TIMEOUT))
                    .context("UDP socket")?;
                Ok(Self::Udp { socket, peer: None })
            }
            LinkUrl::UdpOut(address) => {
                let peer = address
                    .to_socket_addrs()
                    .with_context(|| format!("cannot resolve {address}"))?
                    .next()
                    .with_context(|| format!("{address} resolves to nothing"))?;
                let local: SocketAddr = if peer.is_ipv4() {
                    "0.0.0.0:0"
                } else {
                    "[::]:0"
                }
                .parse()
                .context("local address")?;
                let socket = UdpSocket::bind(local).context("cannot bind a UDP socket")?;
                socket
                    .set_read_timeout(Some(READ_TIMEOUT))
                    .context("UDP socket")?;
                Ok(Self::Udp {
                    socket,
                    peer: Some(peer),
                })
            }
            LinkUrl::Tcp(address) => Ok(Self::Tcp {
                address: address.clone(),
                stream: None,
                retry_at: Instant::now(),
            }),
            LinkUrl::Serial { path, baud } => {
                // Opened now so that a wrong path or a missing permission (the dialout
                // group) stops the command at once instead of retrying forever.
                let port = open_serial(path, *baud)?;
                tracing::info!(%path, baud, "serial port open");
                Ok(Self::Serial {
                    path: path.clone(),
                    baud: *baud,
                    port: Some(port),
                    retry_at: Instant::now(),
                })
            }
        }
    }

    /// Reads what is there (waiting at most [`READ_TIMEOUT`]) and decodes it.
    fn receive(
        &mut self,
        decoder: &mut StreamDecoder,
        buf: &mut [u8],
        counters: &mut Counters,
    ) -> Vec<Frame> {
        match self {
            Self::Udp { socket, peer } => match socket.recv_from(buf) {
                Ok((n, from)) => {
                    counters.datagrams += 1;
                    if peer.is_none_or(|p| p != from) {
                        tracing::info!(%from, "MAVLink peer");
                        *peer = Some(from);
                    }
                    decoder.push_datagram(&buf[..n])
                }
                Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {
                    Vec::new()
                }
                Err(e) => {
                    // ICMP port unreachable from an earlier send, and the like: not fatal.
                    tracing::debug!("UDP receive: {e}");
                    std::thread::sleep(READ_TIMEOUT);
                    Vec::new()
                }
            },
            Self::Tcp {
                address,
                stream,
                retry_at,
            } => receive_stream(
                stream,
                retry_at,
                address,
                || connect_tcp(address),
                decoder,
                buf,
            ),
            Self::Serial {
                path,
                baud,
                port,
                retry_at,
            } => receive_stream(
                port,
                retry_at,
                path,
                || open_serial(path, *baud),
                decoder,
                buf,
            ),
        }
    }

    /// Sends one frame; false if there is nobody to send to yet.
    fn send(&mut self, bytes: &[u8]) -> std::io::Result<bool> {
        match self {
            Self::Udp {
                socket,
                peer: Some(peer),
            } => socket.send_to(bytes, *peer).map(|_| true),
            Self::Udp { peer: None, .. } => Ok(false),
            Self::Tcp {
                stream: Some(s), ..
            } => s.write_all(bytes).map(|()| true),
            Self::Tcp { stream: None, .. } => Ok(false),
            Self::Serial { port: Some(p), .. } => p.write_all(bytes).map(|()| true),
            Self::Serial { port: None, .. } => Ok(false),
        }
    }
}

/// Reads a byte-stream link (TCP, serial) and reopens it when it has failed, at most once
/// per [`RECONNECT_PERIOD`]: a missing device or a refused connection costs one attempt a
/// second, and a USB adapter plugged back in or an autopilot rebooted is picked up again.
fn receive_stream<R: Read>(
    link: &mut Option<R>,
    retry_at: &mut Instant,
    name: &str,
    open: impl FnOnce() -> anyhow::Result<R>,
    decoder: &mut StreamDecoder,
    buf: &mut [u8],
) -> Vec<Frame> {
    if link.is_none() {
        if Instant::now() < *retry_at {
            std::thread::sleep(READ_TIMEOUT);
            return Vec::new();
        }
        *retry_at = Instant::now() + RECONNECT_PERIOD;
        match open() {
            Ok(r) => {
                tracing::info!(link = name, "link open");
                *link = Some(r);
            }
            Err(e) => {
                tracing::warn!(link = name, "{e:#}; retrying in 1 s");
                return Vec::new();
            }
        }
    }
    let Some(r) = link.as_mut() else {
        return Vec::new();
    };
    match r.read(buf) {
        // TCP: the other end closed. A tty reads 0 only at a hangup: the device is gone.
        Ok(0) => {
            tracing::warn!(link = name, "link closed, reopening");
            *link = None;
            Vec::new()
        }
        Ok(n) => decoder.push_stream(&buf[..n]),
        Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => Vec::new(),
        Err(e) => {
            tracing::warn!(link = name, "read failed, reopening: {e}");
            *link = None;
            Vec::new()
        }
    }
}

fn connect_tcp(address: &str) -> anyhow::Result<TcpStream> {
    let addr = address
        .to_socket_addrs()
        .with_context(|| format!("cannot resolve {address}"))?
        .next()
        .with_context(|| format!("{address} resolves to nothing"))?;
    let s = TcpStream::connect_timeout(&addr, Duration::from_secs(2))
        .with_context(|| format!("TCP connect to {address}"))?;
    s.set_read_timeout(Some(READ_TIMEOUT))
        .context("TCP socket")?;
    s.set_nodelay(true).context("TCP socket")?;
    Ok(s)
}

fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

fn rotation_of(c: &Calibration) -> Rotation3<f64> {
    let [w, x, y, z] = c.pod_from_body_wxyz;
    UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z)).to_rotation_matrix()
}

/// How one gimbal is aimed: whose calibration and pose apply, and the command's flags.
struct GimbalAim {
    component: u8,
    calibration_vehicle: VehicleId,
    /// A horizon-stabilised gimbal: the flags depend on its reference frame's yaw.
    horizon: bool,
}

struct Service {
    vehicle: VehicleId,
    system_id: u8,
    component_id: u8,
    names: Names,
    bridge: Bridge,
    conn: Conn,
    publishers: BTreeMap<VehicleId, OwnPublisher>,
    poses: BTreeMap<VehicleId, PosePredictor>,
    locator: Option<Locator>,
    calibrations: BTreeMap<VehicleId, Calibration>,
    /// Camera and mount of the own vehicles: iceoryx2 keeps no history, so they are
    /// repeated every second for calibrators that start later.
    statics: Vec<Message>,
    aims: Vec<GimbalAim>,
    holds: BTreeMap<u8, Hold>,
    point_config: PointConfig,
    target: Option<(VehicleId, f64)>,
    counters: Counters,
    sequence: u8,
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

    let mut own = vec![options.vehicle.clone()];
    let mut aims = Vec::new();
    for gimbal in &system.gimbals {
        let reference = gimbal
            .reference_vehicle(&system.vehicle)
            .context("gimbal reference vehicle")?;
        let horizon = matches!(gimbal.kind, GimbalKind::HorizonStabilised { .. });
        let calibration_vehicle = reference.clone().unwrap_or_else(|| system.vehicle.clone());
        if let Some(r) = reference {
            own.push(r);
        }
        aims.push(GimbalAim {
            component: gimbal.component_id,
            calibration_vehicle,
            horizon,
        });
    }

    let conn = Conn::open(&options.link)?;
    let cleaned = shm::cleanup_dead_nodes();
    if cleaned > 0 {
        tracing::info!(cleaned, "removed iceoryx2 resources of dead processes");
    }
    let node =
        shm::node(&format!("boresight-mavlink-{}", options.vehicle)).context("iceoryx2 node")?;
    let mut publishers = BTreeMap::new();
    let mut poses = BTreeMap::new();
    for v in &own {
        publishers.insert(
            v.clone(),
            OwnPublisher::new(&node, &names, v).context("iceoryx2 publisher")?,
        );
        poses.insert(v.clone(), PosePredictor::default());
    }

    let session = zenoh::open(config.zenoh.to_zenoh()?)
        .wait()
        .map_err(|e| anyhow::anyhow!("cannot open the zenoh session: {e}"))?;
    let calibration_subs = own
        .iter()
        .map(|v| {
            session
                .declare_subscriber(names.calibration(v))
                .wait()
                .map_err(|e| anyhow::anyhow!("calibration subscriber: {e}"))
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    let point_queryable = session
        .declare_queryable(names.point_request(&options.vehicle))
        .wait()
        .map_err(|e| anyhow::anyhow!("point queryable: {e}"))?;
    let fix_publisher = session
        .declare_publisher(names.target_fix(&options.vehicle))
        .wait()
        .map_err(|e| anyhow::anyhow!("target fix publisher: {e}"))?;

    let target = system
        .tracker
        .as_ref()
        .and_then(|t| t.target_alt_m.map(|h| (t.target.clone(), h)));
    let mut service = Service {
        vehicle: options.vehicle.clone(),
        system_id: system.system_id,
        component_id: options.component_id,
        names,
        bridge,
        conn,
        publishers,
        poses,
        locator: target.as_ref().and_then(|_| {
            aims.first().map(|aim| Locator {
                aligner: Aligner::new(aim.calibration_vehicle.clone(), config.calibration.sync),
                pending: VecDeque::new(),
                last_prune: Instant::now(),
            })
        }),
        calibrations: BTreeMap::new(),
        statics: Vec::new(),
        aims,
        holds: BTreeMap::new(),
        point_config: config.point.clone(),
        target,
        counters: Counters::default(),
        sequence: 0,
    };
    tracing::info!(
        vehicle = %options.vehicle,
        link = ?options.link,
        streams = ?own.iter().map(ToString::to_string).collect::<Vec<_>>(),
        "MAVLink bridge up"
    );

    let mut decoder = StreamDecoder::new();
    let mut buf = vec![0u8; 65536];
    let mut last_second = Instant::now() - Duration::from_secs(2);
    let mut last_stats = Instant::now();
    while !stop.load(Ordering::Relaxed) {
        let frames = service
            .conn
            .receive(&mut decoder, &mut buf, &mut service.counters);
        let receipt_ns = now_ns();
        for frame in &frames {
            service.counters.frames += 1;
            if let MavMessage::TIMESYNC(request) = &frame.message
                && let Some(answer) = Bridge::timesync_answer(
                    request,
                    (frame.system_id, frame.component_id),
                    (service.system_id, service.component_id),
                    receipt_ns,
                )
                && service.send(&answer)
            {
                service.counters.timesync_answered += 1;
            }
            let out = service.bridge.push(
                receipt_ns,
                frame.system_id,
                frame.component_id,
                &frame.message,
            );
            for message in out {
                service.route(&message, &session);
            }
        }
        for fix in service.locate_pending() {
            match encode(&Message::Geo(fix)) {
                Ok(bytes) => match fix_publisher.put(bytes).wait() {
                    Ok(()) => service.counters.target_fixes += 1,
                    Err(e) => tracing::warn!("target fix put: {e}"),
                },
                Err(e) => tracing::warn!("target fix encoding: {e}"),
            }
        }
        for sub in &calibration_subs {
            while let Ok(Some(sample)) = sub.try_recv() {
                match decode::<Calibration>(&sample.payload().to_bytes()) {
                    Ok(c) if c.validate().is_ok() => {
                        service.calibrations.insert(c.vehicle.clone(), c);
                    }
                    _ => tracing::debug!("undecodable calibration on {}", sample.key_expr()),
                }
            }
        }
        while let Ok(Some(query)) = point_queryable.try_recv() {
            service.counters.point_requests += 1;
            let reply = service.point(query.payload().map(|p| p.to_bytes().into_owned()), &session);
            let key = query.key_expr().clone();
            let result = match reply {
                Ok(r) => serde_json::to_vec(&r)
                    .map_err(|e| e.to_string())
                    .and_then(|bytes| query.reply(key, bytes).wait().map_err(|e| e.to_string())),
                Err(message) => {
                    service.counters.point_refused += 1;
                    tracing::warn!("point request refused: {message}");
                    query.reply_err(message).wait().map_err(|e| e.to_string())
                }
            };
            if let Err(e) = result {
                tracing::warn!("point reply: {e}");
            }
        }
        service.run_holds();
        if last_second.elapsed() >= Duration::from_secs(1) {
            last_second = Instant::now();
            service.every_second();
        }
        if last_stats.elapsed() >= options.stats_period {
            last_stats = Instant::now();
            service.log_counters(&decoder);
        }
    }
    service.log_counters(&decoder);
    drop(point_queryable);
    let _ = session.close().wait();
    tracing::info!("MAVLink bridge stopped");
    Ok(())
}

impl Service {
    /// Sends one message to the vehicle (counted; failures logged, never fatal).
    fn send(&mut self, message: &MavMessage) -> bool {
        let bytes = encode_frame_v2(self.system_id, self.component_id, self.sequence, message);
        self.sequence = self.sequence.wrapping_add(1);
        match self.conn.send(&bytes) {
            Ok(true) => {
                self.counters.sent += 1;
                true
            }
            Ok(false) => false,
            Err(e) => {
                self.counters.send_errors += 1;
                tracing::debug!("MAVLink send: {e}");
                false
            }
        }
    }

    fn every_second(&mut self) {
        let heartbeat = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: MavModeFlag::empty(),
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        });
        self.send(&heartbeat);
        let timesync = self.bridge.timesync_request(now_ns());
        self.send(&timesync);
        for message in &self.statics {
            if let Some(p) = self.publishers.get(message.vehicle())
                && let Err(e) = p.publish(message)
            {
                tracing::warn!("iceoryx2 publish: {e}");
            }
        }
    }

    fn log_counters(&self, decoder: &StreamDecoder) {
        let c = &self.counters;
        let stats = self.bridge.stats();
        tracing::info!(
            datagrams = c.datagrams,
            frames = c.frames,
            refused = ?decoder.stats().refused,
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

    /// Publishes one bridged message where it belongs, and keeps what pointing and
    /// geolocation need of it.
    fn route(&mut self, message: &Message, session: &zenoh::Session) {
        let vehicle = message.vehicle().clone();
        let Some(publisher) = self.publishers.get(&vehicle) else {
            // Another system: only its position is of use (a peer, a cooperative target).
            if let Message::Geo(_) = message {
                match encode(message) {
                    Ok(bytes) => match session.put(self.names.geo(&vehicle), bytes).wait() {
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
            && locator.aligner.vehicle() == &vehicle
        {
            match message {
                Message::Track(t) if locator.pending.len() < LOCATE_MAX_PENDING => {
                    locator.pending.push_back((t.stamp_ns, t.pixel));
                }
                Message::Track(_) => self.counters.geolocation_failed += 1,
                other => {
                    locator.aligner.push(other);
                }
            }
        }
        let pose = self.poses.entry(vehicle.clone()).or_default();
        match message {
            Message::Attitude(a) => pose.push_attitude(
                a.stamp_ns,
                UnitQuaternion::from_rotation_matrix(&from_euler_321(
                    a.yaw_rad,
                    a.pitch_rad,
                    a.roll_rad,
                )),
            ),
            Message::Geo(g) => pose.push_position(
                g.stamp_ns,
                Geodetic::from_degrees(g.lat_deg, g.lon_deg, g.alt_m),
                g.vel_ned_mps.map(Vector3::from),
            ),
            Message::Mount(m) => {
                pose.lever_arm_body_m = Vector3::from(m.lever_arm_m);
                self.statics.push(message.clone());
            }
            Message::Camera(_) => self.statics.push(message.clone()),
            Message::Gimbal(_) | Message::Track(_) => {}
        }
    }

    /// Locates the tracks whose exposure the own streams have passed (or that waited
    /// [`LOCATE_WAIT_NS`]), with the calibration of the first gimbal's frame (the one
    /// `point` aims by default): the target fixes to publish.
    fn locate_pending(&mut self) -> Vec<Geo> {
        let Self {
            locator: Some(locator),
            target: Some((target, alt_m)),
            calibrations,
            counters,
            ..
        } = self
        else {
            return Vec::new();
        };
        let now = now_ns();
        let mut fixes = Vec::new();
        while let Some(&(stamp_ns, pixel)) = locator.pending.front() {
            if !locator.aligner.own_ready(stamp_ns) && now.saturating_sub(stamp_ns) < LOCATE_WAIT_NS
            {
                break;
            }
            locator.pending.pop_front();
            let Some(calibration) = calibrations.get(locator.aligner.vehicle()) else {
                continue;
            };
            let located = locator.aligner.own_at(stamp_ns).ok().and_then(|own| {
                let pose = VehiclePose {
                    antenna: own.own,
                    body_from_ned: own.body_from_ned,
                    lever_arm_body_m: own.lever_arm_body_m,
                };
                geolocate(
                    &rotation_of(calibration),
                    &pose,
                    &own.cam_from_pod,
                    &own.camera,
                    pixel,
                    *alt_m,
                )
                .ok()
            });
            let Some(p) = located else {
                counters.geolocation_failed += 1;
                continue;
            };
            let geo = Geo {
                vehicle: target.clone(),
                stamp_ns,
                lat_deg: p.lat_rad.to_degrees(),
                lon_deg: p.lon_rad.to_degrees(),
                alt_m: p.alt_m,
                vel_ned_mps: None,
                h_acc_m: None,
                v_acc_m: None,
            };
            if Message::Geo(geo.clone()).validate().is_ok() {
                fixes.push(geo);
            }
        }
        if locator.last_prune.elapsed() >= Duration::from_secs(1) {
            locator.last_prune = Instant::now();
            // Two seconds behind the oldest waiting track: brackets for all of them.
            let oldest = locator.pending.front().map_or(now, |(t, _)| *t);
            locator
                .aligner
                .prune_before(oldest.saturating_sub(2_000_000_000));
        }
        fixes
    }

    /// Answers a point request: computes the compensated angles, sends them, replies;
    /// starts, replaces or ends the gimbal's hold.
    fn point(
        &mut self,
        payload: Option<Vec<u8>>,
        session: &zenoh::Session,
    ) -> Result<PointReply, String> {
        let payload = payload.ok_or("a point request needs a JSON payload")?;
        let request: PointRequest =
            serde_json::from_slice(&payload).map_err(|e| format!("bad point request: {e}"))?;
        if !(request.lat_deg.is_finite()
            && request.lat_deg.abs() <= 90.0
            && request.lon_deg.is_finite()
            && request.lon_deg.abs() <= 180.0
            && request.alt_m.is_finite()
            && request.alt_m.abs() < 1.0e5)
        {
            return Err("the target coordinates are out of range".into());
        }
        let max_hold_s = self.point_config.max_hold_s;
        if !(request.hold_s.is_finite() && (0.0..=max_hold_s).contains(&request.hold_s)) {
            return Err(format!(
                "hold_s must be between 0 and {max_hold_s} s (got {})",
                request.hold_s
            ));
        }
        let index = match request.gimbal_component {
            Some(c) => self
                .aims
                .iter()
                .position(|a| a.component == c)
                .ok_or_else(|| {
                    format!(
                        "gimbal component {c} is not configured for {}",
                        self.vehicle
                    )
                })?,
            None if self.aims.is_empty() => {
                return Err(format!("no gimbal is configured for {}", self.vehicle));
            }
            None => 0,
        };
        let calibration_vehicle = self.aims[index].calibration_vehicle.clone();
        if !self.calibrations.contains_key(&calibration_vehicle) {
            self.fetch_calibration(&calibration_vehicle, session);
        }
        let target = Geodetic::from_degrees(request.lat_deg, request.lon_deg, request.alt_m);
        let component = self.aims[index].component;
        // A new request replaces the gimbal's hold, whether or not this one can be sent.
        self.holds.remove(&component);
        let mut reply = self.aim_once(index, &target)?;
        tracing::info!(
            gimbal = component,
            yaw_deg = reply.yaw_deg,
            pitch_deg = reply.pitch_deg,
            hold_s = request.hold_s,
            "GIMBAL_MANAGER_SET_PITCHYAW sent"
        );
        if request.hold_s > 0.0 {
            let now = Instant::now();
            self.holds.insert(
                component,
                Hold {
                    target,
                    until: now + Duration::from_secs_f64(request.hold_s),
                    next: now + self.hold_period(),
                },
            );
            reply.hold_s = request.hold_s;
        }
        Ok(reply)
    }

    fn hold_period(&self) -> Duration {
        Duration::from_secs_f64(1.0 / self.point_config.rate_hz.clamp(0.1, 100.0))
    }

    /// Not published since we started: asks the calibrator (bounded).
    fn fetch_calibration(&mut self, vehicle: &VehicleId, session: &zenoh::Session) {
        let Ok(replies) = session
            .get(self.names.calibration(vehicle))
            .timeout(Duration::from_secs(2))
            .wait()
        else {
            return;
        };
        while let Ok(reply) = replies.recv() {
            if let Ok(sample) = reply.result()
                && let Ok(c) = decode::<Calibration>(&sample.payload().to_bytes())
                && c.validate().is_ok()
                && &c.vehicle == vehicle
            {
                self.calibrations.insert(c.vehicle.clone(), c);
            }
        }
    }

    /// Re-sends the commands of the holds that are due, from the newest pose.
    fn run_holds(&mut self) {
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
            match self.aim_once(index, &target) {
                Ok(_) => self.counters.hold_commands += 1,
                Err(e) => {
                    self.counters.hold_skipped += 1;
                    tracing::debug!(gimbal = component, "hold command skipped: {e}");
                }
            }
        }
    }

    /// Computes the compensated angles of one gimbal for `target` from the pose predicted
    /// to when the gimbal acts, and sends GIMBAL_MANAGER_SET_PITCHYAW.
    fn aim_once(&mut self, index: usize, target: &Geodetic) -> Result<PointReply, String> {
        let aim = &self.aims[index];
        let (component, calibration_vehicle, horizon) =
            (aim.component, aim.calibration_vehicle.clone(), aim.horizon);
        let calibration = self
            .calibrations
            .get(&calibration_vehicle)
            .ok_or_else(|| format!("no calibration of {calibration_vehicle} is available"))?
            .clone();
        let pose = self.poses.get(&calibration_vehicle).ok_or("no pose")?;
        let lead_ns = (self.point_config.lead_s.clamp(0.0, 10.0) * 1e9) as u64;
        let predicted = pose
            .predict(now_ns() + lead_ns, &self.point_config.predict)
            .map_err(|e| e.to_string())?;
        let angles = pointing_angles(
            &rotation_of(&calibration),
            &predicted.pose,
            target,
            GeodesyModel::Wgs84,
        );
        let raw = pointing_angles(
            &Rotation3::identity(),
            &predicted.pose,
            target,
            GeodesyModel::Wgs84,
        );
        let flags = if horizon {
            let earth = self
                .bridge
                .reference_yaw_is_earth(&calibration_vehicle)
                .ok_or("the gimbal has not said its yaw frame yet")?;
            GimbalManagerFlags::GIMBAL_MANAGER_FLAGS_ROLL_LOCK
                | GimbalManagerFlags::GIMBAL_MANAGER_FLAGS_PITCH_LOCK
                | if earth {
                    GimbalManagerFlags::GIMBAL_MANAGER_FLAGS_YAW_LOCK
                        | GimbalManagerFlags::GIMBAL_MANAGER_FLAGS_YAW_IN_EARTH_FRAME
                } else {
                    GimbalManagerFlags::GIMBAL_MANAGER_FLAGS_YAW_IN_VEHICLE_FRAME
                }
        } else {
            // Joint angles of a pod: relative to its base, i.e. to the vehicle.
            GimbalManagerFlags::GIMBAL_MANAGER_FLAGS_YAW_IN_VEHICLE_FRAME
        };
        let command = MavMessage::GIMBAL_MANAGER_SET_PITCHYAW(GIMBAL_MANAGER_SET_PITCHYAW_DATA {
            flags,
            pitch: angles.pitch_rad as f32,
            yaw: angles.yaw_rad as f32,
            pitch_rate: f32::NAN,
            yaw_rate: f32::NAN,
            target_system: self.system_id,
            target_component: 1, // MAV_COMP_ID_AUTOPILOT1: the usual gimbal manager
            gimbal_device_id: component,
        });
        if !self.send(&command) {
            return Err("the link has no peer to send to yet".into());
        }
        tracing::debug!(
            gimbal = component,
            yaw_deg = angles.yaw_rad.to_degrees(),
            pitch_deg = angles.pitch_rad.to_degrees(),
            "GIMBAL_MANAGER_SET_PITCHYAW sent"
        );
        Ok(PointReply {
            vehicle: self.vehicle.to_string(),
            gimbal_component: component,
            calibration_vehicle: calibration_vehicle.to_string(),
            calibration_converged: calibration.converged,
            yaw_deg: angles.yaw_rad.to_degrees(),
            pitch_deg: angles.pitch_rad.to_degrees(),
            uncompensated_deg: [raw.yaw_rad.to_degrees(), raw.pitch_rad.to_degrees()],
            flags: flags.bits(),
            pose_age_s: predicted.attitude_age_s,
            hold_s: 0.0,
        })
    }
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

    #[test]
    fn urls_parse_or_say_why_not() {
        assert_eq!(
            "udpin:127.0.0.1:14550".parse::<LinkUrl>().unwrap(),
            LinkUrl::UdpIn("127.0.0.1:14550".parse().unwrap())
        );
        assert_eq!(
            "udpout:localhost:14550".parse::<LinkUrl>().unwrap(),
            LinkUrl::UdpOut("localhost:14550".into())
        );
        assert_eq!(
            "tcp:127.0.0.1:5760".parse::<LinkUrl>().unwrap(),
            LinkUrl::Tcp("127.0.0.1:5760".into())
        );
        assert_eq!(
            "serial:/dev/ttyUSB0:57600".parse::<LinkUrl>().unwrap(),
            LinkUrl::Serial {
                path: "/dev/ttyUSB0".into(),
                baud: 57600
            }
        );
        for bad in [
            "",
            "udpin:nope",
            "tcp:5760",
            "serial:/dev/ttyS0",
            "http://x",
            "udpin:1.2.3.4:99999",
        ] {
            assert!(bad.parse::<LinkUrl>().is_err(), "{bad:?} parsed");
        }
        // A port that is not there stops the command with its name.
        let e = Conn::open(&"serial:/nonexistent/ttyUSB9:57600".parse().unwrap())
            .err()
            .unwrap();
        let text = format!("{e:#}");
        assert!(
            text.contains("/nonexistent/ttyUSB9") && text.contains("57600"),
            "{text}"
        );
    }

    /// Receives until `done` says so, for at most `limit`.
    fn receive_until(conn: &mut Conn, limit: Duration, mut done: impl FnMut(&Conn, usize) -> bool) {
        let (mut decoder, mut buf, mut counters) =
            (StreamDecoder::new(), vec![0u8; 4096], Counters::default());
        let deadline = Instant::now() + limit;
        while Instant::now() < deadline {
            let frames = conn.receive(&mut decoder, &mut buf, &mut counters).len();
            if done(conn, frames) {
                return;
            }
        }
        panic!("not within {limit:?}");
    }

    #[test]
    fn a_tcp_link_that_drops_is_reconnected() {
        let server = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let url = format!("tcp:{}", server.local_addr().unwrap());
        let mut conn = Conn::open(&url.parse().unwrap()).unwrap();
        let heartbeat = encode_frame_v2(1, 1, 0, &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()));
        let connected = |conn: &Conn| {
            matches!(
                conn,
                Conn::Tcp {
                    stream: Some(_),
                    ..
                }
            )
        };

        // Connected at the first receive; the frame the autopilot sends arrives.
        receive_until(&mut conn, Duration::from_secs(5), |c, _| connected(c));
        let (mut first, _) = server.accept().unwrap();
        first.write_all(&heartbeat).unwrap();
        receive_until(&mut conn, Duration::from_secs(5), |_, n| n == 1);

        // The autopilot end closes (a reboot): the link notices and lets go.
        drop(first);
        receive_until(&mut conn, Duration::from_secs(5), |c, _| !connected(c));

        // Reconnected within one RECONNECT_PERIOD, and frames flow again.
        let dropped = Instant::now();
        receive_until(&mut conn, Duration::from_secs(5), |c, _| connected(c));
        assert!(dropped.elapsed() <= RECONNECT_PERIOD + Duration::from_millis(500));
        let (mut second, _) = server.accept().unwrap();
        second.write_all(&heartbeat).unwrap();
        receive_until(&mut conn, Duration::from_secs(5), |_, n| n == 1);
    }
}
