//! The bridge's loop: routes each bridged message (iceoryx2, zenoh), keeps the
//! calibrations, serves point queries, runs the holds.

use std::collections::BTreeMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use boresight_engine::align::{Aligner, SyncConfig};
use boresight_engine::locate::Locator;
use boresight_engine::predict::PosePredictor;
use boresight_mavlink::link::{self, LinkOpenError, LinkUrl};
use boresight_mavlink::{Bridge, BridgeConfig, ConfigError};
use boresight_schemas::wire::{decode, encode};
use boresight_schemas::{Calibration, Message, PointReply, PointRequest, Status, VehicleId};
use boresight_transport::names::Names;
use boresight_transport::shm::{self, OwnPublisher, ShmError};
use boresight_transport::zconfig::{ZenohConfigError, ZenohSettings};
use zenoh::Wait;
use zenoh::handlers::FifoChannelHandler;

use crate::gcs::{GcsServer, ParamAnswer};
use crate::pointer::{
    GimbalAim, PointConfig, PointRefusal, Pointer, RequestRate, applicable, point_target,
};
use crate::vehicle_link::VehicleLink;
use crate::{Counters, now_ns};
use boresight_mavlink::signing::{KeyError, Signer};

/// Options of the command.
pub struct Options {
    /// The link.
    pub link: LinkUrl,
    /// A second link for a ground station that is not on the vehicle's link: it gets
    /// the parameters, STATUSTEXT and NAMED_VALUE_FLOAT, and our HEARTBEAT; nothing it
    /// sends is bridged.
    pub gcs: Option<LinkUrl>,
    /// The vehicle whose streams go to its calibrator.
    pub vehicle: VehicleId,
    /// Our component id on the vehicle's system (default 191, onboard computer).
    pub component_id: u8,
    /// Period of the counters in the log.
    pub stats_period: Duration,
}

/// What the bridge takes from the configuration file.
#[derive(Clone, Debug)]
pub struct Settings {
    /// How to join the zenoh network.
    pub zenoh: ZenohSettings,
    /// The namespace.
    pub names: Names,
    /// Alignment of the located vehicle's streams (the engine's).
    pub sync: SyncConfig,
    /// Gimbal pointing.
    pub point: PointConfig,
}

/// Why the bridge could not start.
#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    /// `--vehicle` is not among the MAVLink config's systems.
    #[error("the MAVLink config maps no system id to vehicle {0}")]
    NoSystem(VehicleId),
    /// The MAVLink config is inconsistent.
    #[error("invalid MAVLink config")]
    Config(#[source] ConfigError),
    /// The link could not be opened.
    #[error("cannot open the link")]
    Link(#[source] LinkOpenError),
    /// The `--gcs` link could not be opened.
    #[error("cannot open the ground station's link")]
    GcsLink(#[source] LinkOpenError),
    /// The MAVLink config names a signing key that cannot be had.
    #[error("MAVLink signing")]
    SigningKey(#[source] KeyError),
    /// An iceoryx2 node or publisher could not be created.
    #[error("iceoryx2")]
    Shm(#[source] ShmError),
    /// The zenoh settings do not make a zenoh configuration.
    #[error("zenoh configuration")]
    ZenohConfig(#[source] ZenohConfigError),
    /// A zenoh session, subscriber, queryable or publisher could not be declared.
    #[error("zenoh: {what}")]
    Zenoh {
        /// What was being declared.
        what: &'static str,
        /// zenoh's error.
        #[source]
        source: zenoh::Error,
    },
}

fn zenoh_err(what: &'static str) -> impl FnOnce(zenoh::Error) -> BridgeError {
    move |source| BridgeError::Zenoh { what, source }
}

type SampleChannel = FifoChannelHandler<zenoh::sample::Sample>;
type QueryChannel = FifoChannelHandler<zenoh::query::Query>;
type ReplyChannel = FifoChannelHandler<zenoh::query::Reply>;

/// How often the vehicle's calibrators are asked, to see a conflict (two different
/// answers), as `boresight view` does.
const CONFLICT_QUERY_PERIOD: Duration = Duration::from_secs(3);
/// How long such a query collects answers.
const CONFLICT_QUERY_TIMEOUT: Duration = Duration::from_secs(2);

/// The most reads of one link in one turn of the loop: with the turn's other waits (the
/// `--gcs` link's millisecond) far more datagrams a second than an autopilot sends, and
/// few enough that a held gimbal command (10 Hz) and queries get their turn under a flood.
const READS_PER_TURN: usize = 16;

/// How long a read of the `--gcs` link waits (the least a socket takes).
const GCS_READ_TIMEOUT: Duration = Duration::from_millis(1);

/// The bridge's zenoh side: the session, what it subscribes and serves.
struct Zenoh {
    session: zenoh::Session,
    /// `<root>/<v>/calibration` of the vehicle and each reference vehicle.
    calibrations: Vec<(VehicleId, zenoh::pubsub::Subscriber<SampleChannel>)>,
    /// `<root>/<vehicle>/status`: the calibrator's health (a lost target).
    status: zenoh::pubsub::Subscriber<SampleChannel>,
    point: zenoh::query::Queryable<QueryChannel>,
    target_fix: zenoh::pubsub::Publisher<'static>,
}

impl Zenoh {
    fn open(
        settings: &Settings,
        vehicle: &VehicleId,
        own: &[VehicleId],
    ) -> Result<Self, BridgeError> {
        let names = &settings.names;
        let config = settings
            .zenoh
            .to_zenoh()
            .map_err(BridgeError::ZenohConfig)?;
        let session = boresight_transport::zconfig::open_wait(config)
            .map_err(zenoh_err("cannot open the session"))?;
        let calibrations = own
            .iter()
            .map(|v| {
                session
                    .declare_subscriber(names.calibration(v))
                    .wait()
                    .map(|s| (v.clone(), s))
                    .map_err(zenoh_err("calibration subscriber"))
            })
            .collect::<Result<Vec<_>, _>>()?;
        let status = session
            .declare_subscriber(names.status(vehicle))
            .wait()
            .map_err(zenoh_err("status subscriber"))?;
        let point = session
            .declare_queryable(names.point_request(vehicle))
            .wait()
            .map_err(zenoh_err("point queryable"))?;
        let target_fix = session
            .declare_publisher(names.target_fix(vehicle))
            .wait()
            .map_err(zenoh_err("target fix publisher"))?;
        Ok(Self {
            session,
            calibrations,
            status,
            point,
            target_fix,
        })
    }

    fn close(self) {
        drop(self.point);
        if let Err(e) = self.session.close().wait() {
            tracing::debug!("zenoh close: {e}");
        }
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
    requests: RequestRate,
    counters: Counters,
    /// What the ground station sees of the vehicle's calibration.
    gcs: GcsServer,
    /// The `--gcs` link, with our identity (its own sequence numbers).
    gcs_link: Option<VehicleLink>,
    /// The running conflict query.
    conflict_query: Option<ConflictQuery>,
    /// When the last one was sent.
    last_conflict_query: Instant,
    /// Our boot, for NAMED_VALUE_FLOAT's `time_boot_ms` and the announcement clock.
    started: Instant,
}

/// A query of the vehicle's calibrations under way: its replies, the distinct answers.
struct ConflictQuery {
    replies: ReplyChannel,
    answers: Vec<Calibration>,
}

/// Answers a parameter request on the link it came from (counted; a refusal is logged
/// and answered with PARAM_ERROR).
fn serve_param(
    gcs: &GcsServer,
    link: &mut VehicleLink,
    frame: &boresight_mavlink::Frame,
    counters: &mut Counters,
) {
    let answer = gcs.answer((frame.system_id, frame.component_id), &frame.message);
    let replies = match answer {
        ParamAnswer::NotOurs => return,
        ParamAnswer::Reply(replies) => replies,
        ParamAnswer::ReadOnly(replies) => {
            counters.param_set_read_only += 1;
            replies
        }
        ParamAnswer::Refused(refusal) => {
            counters.param_refused += 1;
            tracing::debug!(
                from = ?(frame.system_id, frame.component_id),
                "parameter request refused: {}",
                refusal.error
            );
            vec![refusal.reply]
        }
    };
    counters.param_requests += 1;
    for reply in &replies {
        link.send(reply, counters);
    }
}

impl Service {
    /// Reads what the link has queued (up to [`READS_PER_TURN`] datagrams or stream
    /// reads, waiting at most one read timeout when it has nothing) and pushes every frame
    /// through the bridge (answering TIMESYNC requests on the way), routing what comes
    /// out. Draining keeps the link ahead of an autopilot's hundreds of datagrams a
    /// second however long the rest of the loop's turn takes.
    fn receive(&mut self, zenoh: &Zenoh) {
        for _ in 0..READS_PER_TURN {
            let Some(frames) = self.link.receive(&mut self.counters) else {
                return;
            };
            self.bridge_frames(&frames, zenoh);
        }
    }

    /// Pushes the frames of one read through the bridge, stamped with its receipt time.
    fn bridge_frames(&mut self, frames: &[boresight_mavlink::Frame], zenoh: &Zenoh) {
        let receipt_ns = now_ns();
        for frame in frames {
            self.counters.frames += 1;
            self.link
                .answer_timesync(frame, receipt_ns, &mut self.counters);
            serve_param(&self.gcs, &mut self.link, frame, &mut self.counters);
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

    /// Reads what the `--gcs` link has queued and answers its parameter requests (nothing from it
    /// is bridged: a ground station is no source of the vehicle's streams).
    fn receive_gcs(&mut self) {
        let Some(link) = self.gcs_link.as_mut() else {
            return;
        };
        for _ in 0..READS_PER_TURN {
            let Some(frames) = link.receive(&mut self.counters) else {
                return;
            };
            for frame in &frames {
                self.counters.frames += 1;
                serve_param(&self.gcs, link, frame, &mut self.counters);
            }
        }
    }

    /// Sends one message to the ground station: on the vehicle's link (a GCS behind a
    /// router) and on the `--gcs` link.
    fn send_to_ground_station(
        &mut self,
        message: &boresight_mavlink::mavlink::dialects::common::MavMessage,
    ) {
        self.link.send(message, &mut self.counters);
        if let Some(link) = self.gcs_link.as_mut() {
            link.send(message, &mut self.counters);
        }
    }

    /// STATUSTEXT when the calibration's state changed.
    fn announce(&mut self) {
        let now_ms = self.started.elapsed().as_millis() as u64;
        let chunks = self.gcs.announcement(now_ms);
        if chunks.is_empty() {
            return;
        }
        self.counters.statustexts += 1;
        tracing::info!(state = ?self.gcs.state(), "{}", self.gcs.sentence());
        for chunk in &chunks {
            self.send_to_ground_station(chunk);
        }
    }

    /// Keeps the newest status report of the vehicle's calibrator (for a lost target).
    fn take_status(&mut self, zenoh: &Zenoh) {
        while let Ok(Some(sample)) = zenoh.status.try_recv() {
            match decode::<Status>(&sample.payload().to_bytes()) {
                Ok(s) if s.vehicle == self.pointer.vehicle => self.gcs.set_status(s),
                _ => {
                    self.counters.statuses_refused += 1;
                    tracing::debug!("undecodable or misnamed status on {}", sample.key_expr());
                }
            }
        }
    }

    /// Asks the vehicle's calibrators every `CONFLICT_QUERY_PERIOD` and, once the
    /// answers are in, marks a conflict when they differ (identical answers from two
    /// routes are one). Never blocks: the replies are polled.
    fn check_conflict(&mut self, zenoh: &Zenoh) {
        let vehicle = &self.pointer.vehicle;
        let Some(query) = self.conflict_query.as_mut() else {
            if self.last_conflict_query.elapsed() < CONFLICT_QUERY_PERIOD {
                return;
            }
            self.last_conflict_query = Instant::now();
            match zenoh
                .session
                .get(self.names.calibration(vehicle))
                .consolidation(zenoh::query::ConsolidationMode::None)
                .timeout(CONFLICT_QUERY_TIMEOUT)
                .with(zenoh::handlers::FifoChannel::new(64))
                .wait()
            {
                Ok(replies) => {
                    self.conflict_query = Some(ConflictQuery {
                        replies,
                        answers: Vec::new(),
                    });
                }
                Err(e) => tracing::debug!("calibration query: {e}"),
            }
            return;
        };
        loop {
            match query.replies.try_recv() {
                Ok(Some(reply)) => {
                    if let Ok(sample) = reply.result()
                        && let Ok(c) = decode::<Calibration>(&sample.payload().to_bytes())
                        && c.validate().is_ok()
                        && &c.vehicle == vehicle
                        && !query.answers.contains(&c)
                    {
                        query.answers.push(c);
                    }
                }
                Ok(None) => return,
                // The query is over: judge its answers.
                Err(_) => break,
            }
        }
        let answers = query.answers.len();
        if answers > 1 {
            tracing::warn!(answers, "different calibrations answer for {vehicle}");
        }
        self.gcs.set_conflict(answers > 1);
        self.conflict_query = None;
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
            && locator.vehicle() == vehicle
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
        let calibration = applicable(
            &self.pointer.calibrations,
            locator.vehicle(),
            self.pointer.config.require_converged,
        )
        .ok();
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

    /// Keeps the calibrations published since the last call. One that does not decode,
    /// is invalid, or names another vehicle than its key is dropped and counted.
    fn take_calibrations(&mut self, zenoh: &Zenoh) {
        for (vehicle, sub) in &zenoh.calibrations {
            while let Ok(Some(sample)) = sub.try_recv() {
                match decode::<Calibration>(&sample.payload().to_bytes()) {
                    Ok(c) if c.validate().is_ok() && &c.vehicle == vehicle => {
                        if c.vehicle == self.pointer.vehicle {
                            self.gcs.set_calibration(c.clone());
                        }
                        self.pointer.calibrations.insert(c.vehicle.clone(), c);
                    }
                    Ok(c) if &c.vehicle != vehicle => {
                        self.counters.calibrations_refused += 1;
                        tracing::warn!(key = %sample.key_expr(), named = %c.vehicle, "a calibration naming another vehicle than its key: dropped");
                    }
                    _ => {
                        self.counters.calibrations_refused += 1;
                        tracing::debug!(
                            "undecodable or invalid calibration on {}",
                            sample.key_expr()
                        );
                    }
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
                Err(refusal) => {
                    self.counters.point_refused += 1;
                    tracing::warn!("point request refused: {refusal}");
                    query
                        .reply_err(refusal.to_string())
                        .wait()
                        .map_err(|e| e.to_string())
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
    ) -> Result<PointReply, PointRefusal> {
        let max_per_s = self.pointer.config.max_requests_per_s;
        if !self.requests.admit(Instant::now(), max_per_s) {
            return Err(PointRefusal::TooFrequent { max_per_s });
        }
        let payload = payload.ok_or(PointRefusal::NoPayload)?;
        let request: PointRequest = serde_json::from_slice(&payload)
            .map_err(|e| PointRefusal::BadRequest(e.to_string()))?;
        let target = point_target(&request, self.pointer.config.max_hold_s)?;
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
        if let Some(link) = self.gcs_link.as_mut() {
            link.heartbeat(&mut self.counters);
        }
        let time_boot_ms = u32::try_from(self.started.elapsed().as_millis()).unwrap_or(u32::MAX);
        for named in self.gcs.named_values(time_boot_ms) {
            self.send_to_ground_station(&named);
        }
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
            calibrations_refused = c.calibrations_refused,
            statuses_refused = c.statuses_refused,
            param_requests = c.param_requests,
            param_refused = c.param_refused,
            param_set_read_only = c.param_set_read_only,
            statustexts = c.statustexts,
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
) -> Result<(Vec<GimbalAim>, Vec<VehicleId>), BridgeError> {
    let mut own = vec![system.vehicle.clone()];
    let mut aims = Vec::new();
    for gimbal in &system.gimbals {
        let reference = gimbal
            .reference_vehicle(&system.vehicle)
            .map_err(BridgeError::Config)?;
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
    settings: &Settings,
    bridge_config: BridgeConfig,
    stop: &AtomicBool,
) -> Result<(), BridgeError> {
    let system = bridge_config
        .systems
        .iter()
        .find(|s| s.vehicle == options.vehicle)
        .ok_or_else(|| BridgeError::NoSystem(options.vehicle.clone()))?
        .clone();
    let signing = bridge_config
        .signing
        .as_ref()
        .map(|settings| {
            Signer::from_settings(settings).map(|signer| (Arc::new(signer), settings.sign_outgoing))
        })
        .transpose()
        .map_err(BridgeError::SigningKey)?;
    let bridge = Bridge::new(bridge_config).map_err(BridgeError::Config)?;
    let names = settings.names.clone();
    let (aims, own) = gimbals(&system)?;

    let link = link::open(&options.link).map_err(BridgeError::Link)?;
    // Polled: waiting on a silent ground station would hold up the vehicle's link.
    let gcs_options = link::LinkOptions {
        read_timeout: GCS_READ_TIMEOUT,
        ..link::LinkOptions::default()
    };
    let gcs_link = options
        .gcs
        .as_ref()
        .map(|url| link::open_with(url, &gcs_options))
        .transpose()
        .map_err(BridgeError::GcsLink)?;
    let cleaned = shm::cleanup_dead_nodes();
    if cleaned > 0 {
        tracing::info!(cleaned, "removed iceoryx2 resources of dead processes");
    }
    let node =
        shm::node(&format!("boresight-mavlink-{}", options.vehicle)).map_err(BridgeError::Shm)?;
    let mut publishers = BTreeMap::new();
    for v in &own {
        publishers.insert(
            v.clone(),
            OwnPublisher::new(&node, &names, v).map_err(BridgeError::Shm)?,
        );
    }
    let zenoh = Zenoh::open(settings, &options.vehicle, &own)?;

    // Tracks are located in the first gimbal's frame (the one `point` aims by default),
    // when the config gives the target's height.
    let locator = system
        .tracker
        .as_ref()
        .and_then(|t| Some((t.target.clone(), t.target_alt_m?)))
        .and_then(|(target, target_alt_m)| {
            aims.first().map(|aim| {
                Locator::new(
                    Aligner::new(aim.calibration_vehicle.clone(), settings.sync),
                    target,
                    target_alt_m,
                )
            })
        });
    let mut service = Service {
        names,
        bridge,
        link: VehicleLink::new(
            link,
            system.system_id,
            options.component_id,
            signing.clone(),
        ),
        publishers,
        statics: Vec::new(),
        locator,
        pointer: Pointer {
            vehicle: options.vehicle.clone(),
            aims,
            pose: PosePredictor::default(),
            calibrations: BTreeMap::new(),
            holds: BTreeMap::new(),
            config: settings.point.clone(),
        },
        requests: RequestRate::default(),
        counters: Counters::default(),
        gcs: GcsServer::new(
            options.vehicle.clone(),
            system.system_id,
            options.component_id,
        ),
        // The link's signing applies to the ground station's link too: one key per swarm.
        gcs_link: gcs_link
            .map(|l| VehicleLink::new(l, system.system_id, options.component_id, signing)),
        conflict_query: None,
        last_conflict_query: Instant::now() - CONFLICT_QUERY_PERIOD,
        started: Instant::now(),
    };
    tracing::info!(
        vehicle = %options.vehicle,
        link = ?options.link,
        gcs = ?options.gcs,
        system_id = system.system_id,
        component_id = service.link.component_id(),
        signed = service.link.signing_policy(),
        streams = ?own.iter().map(ToString::to_string).collect::<Vec<_>>(),
        "MAVLink bridge up"
    );

    let mut last_second = Instant::now() - Duration::from_secs(2);
    let mut last_stats = Instant::now();
    while !stop.load(Ordering::Relaxed) {
        service.receive(&zenoh);
        service.receive_gcs();
        service.publish_fixes(&zenoh);
        service.take_calibrations(&zenoh);
        service.take_status(&zenoh);
        service.check_conflict(&zenoh);
        service.announce();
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
