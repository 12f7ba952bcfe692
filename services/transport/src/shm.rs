//! Own streams over iceoryx2: what a vehicle's producers (MAVLink bridge, replay,
//! simulator) hand its calibrator through shared memory, and how the calibrator wakes.
//!
//! Two shapes, the same samples (`boresight_schemas::shm`):
//!
//! - **Per vehicle** (the contract for a real UAV, `docs/TRANSPORT.md`): one
//!   publish-subscribe service per stream, `<root>/<vehicle>/{attitude,…,mount}`, plus an
//!   event service `<root>/<vehicle>/wake` that producers notify after publishing.
//!   Camera and mount keep their last sample as publisher history, so a calibrator that
//!   starts late still gets them.
//! - **Fleet** (a host of many simulated or downlinked vehicles): one slice service per
//!   stream for all of them, `<root>/@fleet/<stream>`, each sample tagged with its
//!   vehicle ([`FleetSample`]), plus `<root>/@fleet/wake`. Seven services in all instead
//!   of seven per vehicle: each iceoryx2 service costs shared-memory segments and file
//!   descriptors, and a thousand vehicles would need seven thousand of each; a producer
//!   also sends one slice per stream per batch instead of a sample per message.
//!
//! [`receive`] runs the receiving side on the caller's thread: a `WaitSet` sleeps until a
//! producer notifies (or a slow fallback interval passes, for producers that publish
//! without notifying), then drains what waits. An idle calibrator costs nothing but that
//! fallback.
//!
//! iceoryx2 `ipc::Service` ports are not `Send`: create them on the thread that uses them.
//!
//! # Examples
//!
//! ```
//! use boresight_schemas::{Attitude, Message, VehicleId};
//! use boresight_transport::names::Names;
//! use boresight_transport::shm::{OwnPublisher, OwnSubscriber, node};
//!
//! let names = Names::new(format!("doc/shm/{}", std::process::id()));
//! let uav = VehicleId::new("uav-1").unwrap();
//! let node = node("doc-example").unwrap();
//! let mut subscriber = OwnSubscriber::new(&node, &names, &uav).unwrap();
//! let publisher = OwnPublisher::new(&node, &names, &uav).unwrap();
//! let attitude = Message::Attitude(Attitude {
//!     vehicle: uav.clone(),
//!     stamp_ns: 1_700_000_000_000_000_000,
//!     yaw_rad: 0.1,
//!     pitch_rad: 0.0,
//!     roll_rad: 0.0,
//! });
//! assert!(publisher.publish(&attitude).unwrap());
//! let mut got = Vec::new();
//! subscriber.drain(|m| got.push(m.unwrap())).unwrap();
//! assert_eq!(got, vec![attitude]);
//! ```

use std::collections::{BTreeSet, HashMap};
use std::error::Error as StdError;
use std::fmt::Debug;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use boresight_schemas::shm::{
    AttitudeSample, CameraSample, FleetSample, GeoSample, GimbalSample, IdSlot, MountSample,
    SampleError, SentBefore, ToMessage, TrackSample,
};
use boresight_schemas::{Message, MessageKind, VehicleId};
use iceoryx2::identifiers::UniquePublisherId;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;

use crate::names::{Names, OwnStream};
use crate::producers::{Alternation, Gaps};

/// Settings every opener of a service must agree on (iceoryx2 refuses to open a service
/// with stricter settings than it was created with).
mod settings {
    /// Producers: a bridge, a replay, a simulator, and one restarting.
    pub const MAX_PUBLISHERS: usize = 4;
    /// The calibrator, a recorder, a few tools.
    pub const MAX_SUBSCRIBERS: usize = 8;
    /// Samples a subscriber may fall behind before the oldest is overwritten: 2.5 s of
    /// 100 Hz gimbal at 2× replay speed.
    pub const BUFFER: usize = 512;
    /// Camera and mount: the newest sample waits for late subscribers.
    pub const STATIC_HISTORY: usize = 1;
    /// Notifiers and listeners of a wake service.
    pub const MAX_NOTIFIERS: usize = 8;
    /// Listeners of a wake service.
    pub const MAX_LISTENERS: usize = 8;
    /// Fleet: slices a subscriber may fall behind (a producer sends one per stream per
    /// batch, ~100 batches a second).
    pub const FLEET_BUFFER: usize = 256;
    /// Fleet: subscribers per stream (a host, a recorder, a tool).
    pub const FLEET_MAX_SUBSCRIBERS: usize = 4;
    /// Fleet: camera and mount slices kept for late hosts (a producer announces all its
    /// vehicles in one slice).
    pub const FLEET_STATIC_HISTORY: usize = 16;
    /// Fleet: the most samples in one slice; a larger batch goes as several slices. A
    /// publisher's shared memory holds room for every slice its subscribers may still
    /// hold (buffer and history) at the largest slice length ever loaned: letting slices
    /// grow with a producer's largest batch made that memory double with each backlog
    /// (a one-hour soak at 20× reached 500 MB of RSS, heap 23 MB).
    pub const FLEET_MAX_SLICE: usize = 1024;
}

type Source = Box<dyn StdError + Send + Sync + 'static>;

fn boxed<E: StdError + Send + Sync + 'static>(e: E) -> Source {
    Box::new(e)
}

/// Why an iceoryx2 operation failed; iceoryx2's own error is kept as the source.
#[derive(Debug, thiserror::Error)]
pub enum ShmError {
    /// The node could not be created.
    #[error("iceoryx2 node {name}")]
    Node {
        /// The node name.
        name: String,
        /// iceoryx2's error.
        #[source]
        source: Source,
    },
    /// A service name is invalid or the service could not be opened or created.
    #[error("iceoryx2 service {name}")]
    Service {
        /// The service name.
        name: String,
        /// iceoryx2's error.
        #[source]
        source: Source,
    },
    /// A port (publisher, subscriber, notifier, listener) could not be created.
    #[error("iceoryx2 port on {name}")]
    Port {
        /// The service name.
        name: String,
        /// iceoryx2's error.
        #[source]
        source: Source,
    },
    /// Sending, receiving or notifying failed.
    #[error("iceoryx2 transfer on {name}")]
    Transfer {
        /// The service name.
        name: String,
        /// iceoryx2's error.
        #[source]
        source: Source,
    },
    /// The wait set could not be built or waited on.
    #[error("iceoryx2 wait set")]
    WaitSet {
        /// iceoryx2's error.
        #[source]
        source: Source,
    },
}

/// An iceoryx2 node that leaves signal handling to the application (tokio's handler and
/// ours decide shutdown, not iceoryx2's).
pub fn node(name: &str) -> Result<Node<ipc::Service>, ShmError> {
    quiet();
    let err = |source| ShmError::Node {
        name: name.into(),
        source,
    };
    let node_name = NodeName::new(name).map_err(|e| err(boxed(e)))?;
    NodeBuilder::new()
        .name(&node_name)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| err(boxed(e)))
}

/// iceoryx2 warns on every start that it found no config file; its defaults are ours.
fn quiet() {
    set_log_level_from_env_or(LogLevel::Error);
}

/// Removes what processes that died without cleaning up (SIGKILL, power loss) left
/// behind, so their stale ports do not count against the service limits. Returns how
/// many dead nodes were cleaned.
pub fn cleanup_dead_nodes() -> usize {
    quiet();
    let mut cleaned = 0;
    let listed = Node::<ipc::Service>::list(Config::global_config(), |state| {
        if let NodeState::Dead(view) = state {
            match view.try_remove_stale_resources() {
                Ok(()) => cleaned += 1,
                // Another process of ours (a producer starting with its calibrator) is
                // cleaning the same node: nothing left to do.
                Err(iceoryx2::node::NodeCleanupFailure::AnotherInstanceIsCleaningUpTheNode) => {}
                Err(e) => tracing::warn!("cannot clean a dead iceoryx2 node: {e:?}"),
            }
        }
        CallbackProgression::Continue
    });
    if let Err(e) = listed {
        tracing::warn!("cannot list iceoryx2 nodes: {e:?}");
    }
    cleaned
}

fn service_name(name: &str) -> Result<ServiceName, ShmError> {
    ServiceName::new(name).map_err(|e| ShmError::Service {
        name: name.into(),
        source: boxed(e),
    })
}

fn service_err<E: StdError + Send + Sync + 'static>(name: &str) -> impl FnOnce(E) -> ShmError {
    let name = name.to_owned();
    move |e| ShmError::Service {
        name,
        source: boxed(e),
    }
}

fn port_err<E: StdError + Send + Sync + 'static>(name: &str) -> impl FnOnce(E) -> ShmError {
    let name = name.to_owned();
    move |e| ShmError::Port {
        name,
        source: boxed(e),
    }
}

fn transfer_err<E: StdError + Send + Sync + 'static>(name: &str) -> impl FnOnce(E) -> ShmError {
    let name = name.to_owned();
    move |e| ShmError::Transfer {
        name,
        source: boxed(e),
    }
}

type Factory<T> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, SentBefore>;
type EventFactory = iceoryx2::service::port_factory::event::PortFactory<ipc::Service>;

fn open<T: Debug + ZeroCopySend + 'static>(
    node: &Node<ipc::Service>,
    name: &str,
    history: usize,
) -> Result<Factory<T>, ShmError> {
    node.service_builder(&service_name(name)?)
        .publish_subscribe::<T>()
        .user_header::<SentBefore>()
        .max_publishers(settings::MAX_PUBLISHERS)
        .max_subscribers(settings::MAX_SUBSCRIBERS)
        .subscriber_max_buffer_size(settings::BUFFER)
        .history_size(history)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(service_err(name))
}

fn open_wake(node: &Node<ipc::Service>, name: &str) -> Result<EventFactory, ShmError> {
    node.service_builder(&service_name(name)?)
        .event()
        .max_notifiers(settings::MAX_NOTIFIERS)
        .max_listeners(settings::MAX_LISTENERS)
        .open_or_create()
        .map_err(service_err(name))
}

struct Wake {
    name: String,
    _factory: EventFactory,
    notifier: Notifier<ipc::Service>,
}

impl Wake {
    fn new(node: &Node<ipc::Service>, name: String) -> Result<Self, ShmError> {
        let factory = open_wake(node, &name)?;
        let notifier = factory
            .notifier_builder()
            .create()
            .map_err(port_err(&name))?;
        Ok(Self {
            name,
            _factory: factory,
            notifier,
        })
    }

    fn notify(&self) -> Result<(), ShmError> {
        self.notifier
            .notify()
            .map(|_| ())
            .map_err(transfer_err(&self.name))
    }
}

/// The listening end of a wake service.
struct WakeListener {
    _factory: EventFactory,
    listener: Listener<ipc::Service>,
}

impl WakeListener {
    fn new(node: &Node<ipc::Service>, name: &str) -> Result<Self, ShmError> {
        let factory = open_wake(node, name)?;
        let listener = factory
            .listener_builder()
            .create()
            .map_err(port_err(name))?;
        Ok(Self {
            _factory: factory,
            listener,
        })
    }

    /// Consumes pending wake-ups without blocking.
    fn clear(&self) {
        // A failed read only means we drain once more than needed.
        self.listener.try_wait(|_| {}).ok();
    }
}

struct Out<T: Debug + ZeroCopySend + 'static> {
    name: String,
    _factory: Factory<T>,
    port: Publisher<ipc::Service, T, SentBefore>,
    sent: std::cell::Cell<u64>,
}

impl<T: Debug + ZeroCopySend + Copy + 'static> Out<T> {
    fn new(node: &Node<ipc::Service>, name: String, history: usize) -> Result<Self, ShmError> {
        let factory = open::<T>(node, &name, history)?;
        let port = factory
            .publisher_builder()
            .create()
            .map_err(port_err(&name))?;
        Ok(Self {
            name,
            _factory: factory,
            port,
            sent: std::cell::Cell::new(0),
        })
    }

    fn send(&self, value: T) -> Result<(), ShmError> {
        let mut sample = self.port.loan_uninit().map_err(transfer_err(&self.name))?;
        sample.user_header_mut().samples = self.sent.get();
        sample
            .write_payload(value)
            .send()
            .map_err(transfer_err(&self.name))?;
        self.sent.set(self.sent.get() + 1);
        Ok(())
    }

    /// Hands history to subscribers that connected since the last send.
    fn update_connections(&self) {
        // Failing here only delays a late subscriber's history to the next send.
        self.port.update_connections().ok();
    }
}

struct In<T: Debug + ZeroCopySend + 'static> {
    name: String,
    _factory: Factory<T>,
    port: Subscriber<ipc::Service, T, SentBefore>,
    watch: Watch,
}

impl<T: Debug + ZeroCopySend + Copy + 'static> In<T> {
    fn new(node: &Node<ipc::Service>, name: String, history: usize) -> Result<Self, ShmError> {
        let factory = open::<T>(node, &name, history)?;
        let port = factory
            .subscriber_builder()
            .create()
            .map_err(port_err(&name))?;
        Ok(Self {
            name,
            _factory: factory,
            port,
            watch: Watch::default(),
        })
    }

    fn drain(&mut self, mut each: impl FnMut(T)) -> Result<usize, ShmError> {
        let mut n = 0;
        let now = Instant::now();
        loop {
            let received = self.port.receive().map_err(transfer_err(&self.name))?;
            let Some(sample) = received else { return Ok(n) };
            let publisher = sample.header().publisher_id();
            self.watch
                .saw(publisher, sample.user_header().samples, 1, now);
            each(*sample.payload());
            n += 1;
        }
    }
}

/// One stream's producers as a subscriber sees them ([`crate::producers`]).
#[derive(Debug, Default)]
struct Watch {
    gaps: Gaps<UniquePublisherId>,
    who: Alternation<UniquePublisherId>,
    /// When several producers were last reported: at most once per [`NOTE_EVERY`].
    noted: Option<Instant>,
    several: bool,
}

/// Several producers on one stream are reported at most this often.
const NOTE_EVERY: Duration = Duration::from_secs(1);

impl Watch {
    fn saw(&mut self, publisher: UniquePublisherId, before: u64, len: u64, now: Instant) {
        self.gaps.saw(publisher, before, len);
        if self.who.saw(publisher, now) {
            self.several = true;
        }
    }

    /// Moves what this stream has to report into `notes`.
    fn take(
        &mut self,
        vehicle: Option<&VehicleId>,
        stream: MessageKind,
        now: Instant,
        notes: &mut Vec<StreamNote>,
    ) {
        let lost = self.gaps.take_lost();
        if lost > 0 {
            notes.push(StreamNote {
                vehicle: vehicle.cloned(),
                stream,
                event: StreamEvent::Lost(lost),
            });
        }
        self.take_several(vehicle, stream, now, notes);
    }

    fn take_several(
        &mut self,
        vehicle: Option<&VehicleId>,
        stream: MessageKind,
        now: Instant,
        notes: &mut Vec<StreamNote>,
    ) {
        let due = self
            .noted
            .is_none_or(|t| now.saturating_duration_since(t) >= NOTE_EVERY);
        if self.several && due {
            self.several = false;
            self.noted = Some(now);
            notes.push(StreamNote {
                vehicle: vehicle.cloned(),
                stream,
                event: StreamEvent::SeveralProducers,
            });
        }
    }
}

/// Something a receiver noticed about one own stream.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct StreamNote {
    /// Whose stream; `None` for a fleet service's losses, which may be any vehicle's.
    pub vehicle: Option<VehicleId>,
    /// Which stream.
    pub stream: MessageKind,
    /// What happened.
    pub event: StreamEvent,
}

/// What a receiver noticed about one own stream.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StreamEvent {
    /// This many samples were sent and never received (the subscriber fell behind).
    Lost(u64),
    /// More than one producer publishes it (reported at most once a second).
    SeveralProducers,
}

/// Publishes one vehicle's own streams and wakes its calibrator.
pub struct OwnPublisher {
    vehicle: VehicleId,
    attitude: Out<AttitudeSample>,
    gimbal: Out<GimbalSample>,
    geo: Out<GeoSample>,
    track: Out<TrackSample>,
    camera: Out<CameraSample>,
    mount: Out<MountSample>,
    wake: Wake,
}

impl OwnPublisher {
    /// Opens (or creates) the services of `vehicle` and a publisher (and notifier) on each.
    pub fn new(
        node: &Node<ipc::Service>,
        names: &Names,
        vehicle: &VehicleId,
    ) -> Result<Self, ShmError> {
        let n = |s| names.own_stream(vehicle, s);
        let h = settings::STATIC_HISTORY;
        Ok(Self {
            vehicle: vehicle.clone(),
            attitude: Out::new(node, n(OwnStream::Attitude), 0)?,
            gimbal: Out::new(node, n(OwnStream::Gimbal), 0)?,
            geo: Out::new(node, n(OwnStream::Geo), 0)?,
            track: Out::new(node, n(OwnStream::Track), 0)?,
            camera: Out::new(node, n(OwnStream::Camera), h)?,
            mount: Out::new(node, n(OwnStream::Mount), h)?,
            wake: Wake::new(node, names.own_wake(vehicle))?,
        })
    }

    /// Publishes a message of this vehicle on its stream and wakes the subscribers.
    /// Returns false (and sends nothing) for another vehicle's message.
    pub fn publish(&self, message: &Message) -> Result<bool, ShmError> {
        let sent = self.publish_quiet(message)?;
        if sent {
            self.wake.notify()?;
        }
        Ok(sent)
    }

    /// Publishes without waking anyone: for producers that send a batch and then call
    /// [`OwnPublisher::notify`] once.
    pub fn publish_quiet(&self, message: &Message) -> Result<bool, ShmError> {
        if message.vehicle() != &self.vehicle {
            return Ok(false);
        }
        match message {
            Message::Attitude(m) => self.attitude.send(m.into())?,
            Message::Gimbal(m) => self.gimbal.send(m.into())?,
            Message::Geo(m) => self.geo.send(m.into())?,
            Message::Track(m) => self.track.send(m.into())?,
            Message::Camera(m) => self.camera.send(m.into())?,
            Message::Mount(m) => self.mount.send(m.into())?,
        }
        Ok(true)
    }

    /// Wakes the subscribers, and hands camera and mount history to any that connected
    /// since the last call.
    pub fn notify(&self) -> Result<(), ShmError> {
        self.camera.update_connections();
        self.mount.update_connections();
        self.wake.notify()
    }
}

/// Receives one vehicle's own streams.
pub struct OwnSubscriber {
    vehicle: VehicleId,
    attitude: In<AttitudeSample>,
    gimbal: In<GimbalSample>,
    geo: In<GeoSample>,
    track: In<TrackSample>,
    camera: In<CameraSample>,
    mount: In<MountSample>,
}

impl OwnSubscriber {
    /// Opens (or creates) the six services of `vehicle` and a subscriber on each.
    pub fn new(
        node: &Node<ipc::Service>,
        names: &Names,
        vehicle: &VehicleId,
    ) -> Result<Self, ShmError> {
        let n = |s| names.own_stream(vehicle, s);
        let h = settings::STATIC_HISTORY;
        Ok(Self {
            vehicle: vehicle.clone(),
            attitude: In::new(node, n(OwnStream::Attitude), 0)?,
            gimbal: In::new(node, n(OwnStream::Gimbal), 0)?,
            geo: In::new(node, n(OwnStream::Geo), 0)?,
            track: In::new(node, n(OwnStream::Track), 0)?,
            camera: In::new(node, n(OwnStream::Camera), h)?,
            mount: In::new(node, n(OwnStream::Mount), h)?,
        })
    }

    /// The vehicle.
    pub fn vehicle(&self) -> &VehicleId {
        &self.vehicle
    }

    /// Hands every waiting sample of one stream, converted and validated, to `each`.
    pub fn drain_stream(
        &mut self,
        stream: OwnStream,
        mut each: impl FnMut(Result<Message, SampleError>),
    ) -> Result<usize, ShmError> {
        let v = &self.vehicle;
        match stream {
            OwnStream::Camera => self.camera.drain(|s| each(s.to_message(v))),
            OwnStream::Mount => self.mount.drain(|s| each(s.to_message(v))),
            OwnStream::Attitude => self.attitude.drain(|s| each(s.to_message(v))),
            OwnStream::Gimbal => self.gimbal.drain(|s| each(s.to_message(v))),
            OwnStream::Geo => self.geo.drain(|s| each(s.to_message(v))),
            OwnStream::Track => self.track.drain(|s| each(s.to_message(v))),
        }
    }

    /// Hands every waiting sample, converted and validated, to `each`; returns how many.
    /// Camera and mount come first so that frames find their intrinsics.
    pub fn drain(
        &mut self,
        mut each: impl FnMut(Result<Message, SampleError>),
    ) -> Result<usize, ShmError> {
        let mut n = 0;
        for stream in DRAIN_ORDER {
            n += self.drain_stream(stream, &mut each)?;
        }
        Ok(n)
    }

    /// Moves what the streams have to report since the last call (lost samples, several
    /// producers) into `notes`.
    pub fn take_notes(&mut self, notes: &mut Vec<StreamNote>) {
        let now = Instant::now();
        let v = Some(&self.vehicle);
        self.camera.watch.take(v, MessageKind::Camera, now, notes);
        self.mount.watch.take(v, MessageKind::Mount, now, notes);
        self.attitude
            .watch
            .take(v, MessageKind::Attitude, now, notes);
        self.gimbal.watch.take(v, MessageKind::Gimbal, now, notes);
        self.geo.watch.take(v, MessageKind::Geo, now, notes);
        self.track.watch.take(v, MessageKind::Track, now, notes);
    }
}

/// Camera and mount first, so that frames find their intrinsics and lever arm.
const DRAIN_ORDER: [OwnStream; 6] = [
    OwnStream::Camera,
    OwnStream::Mount,
    OwnStream::Attitude,
    OwnStream::Gimbal,
    OwnStream::Geo,
    OwnStream::Track,
];

fn open_fleet<T: Debug + ZeroCopySend + 'static>(
    node: &Node<ipc::Service>,
    name: &str,
    history: usize,
) -> Result<Factory<[FleetSample<T>]>, ShmError> {
    node.service_builder(&service_name(name)?)
        .publish_subscribe::<[FleetSample<T>]>()
        .user_header::<SentBefore>()
        .max_publishers(settings::MAX_PUBLISHERS)
        .max_subscribers(settings::FLEET_MAX_SUBSCRIBERS)
        .subscriber_max_buffer_size(settings::FLEET_BUFFER)
        .history_size(history)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(service_err(name))
}

struct SliceOut<T: Debug + ZeroCopySend + 'static> {
    name: String,
    _factory: Factory<[FleetSample<T>]>,
    port: Publisher<ipc::Service, [FleetSample<T>], SentBefore>,
    pending: Vec<FleetSample<T>>,
    sent: u64,
}

impl<T: Debug + ZeroCopySend + Copy + Default + 'static> SliceOut<T> {
    fn new(node: &Node<ipc::Service>, name: String, history: usize) -> Result<Self, ShmError> {
        let factory = open_fleet::<T>(node, &name, history)?;
        let port = factory
            .publisher_builder()
            .initial_max_slice_len(settings::FLEET_MAX_SLICE)
            .allocation_strategy(AllocationStrategy::Static)
            .create()
            .map_err(port_err(&name))?;
        Ok(Self {
            name,
            _factory: factory,
            port,
            pending: Vec::new(),
            sent: 0,
        })
    }

    fn push(&mut self, vehicle: IdSlot, sample: T) {
        self.pending.push(FleetSample { vehicle, sample });
    }

    /// Sends what is pending, in slices of at most [`settings::FLEET_MAX_SLICE`]
    /// samples; returns how many samples.
    fn flush(&mut self) -> Result<usize, ShmError> {
        self.port.update_connections().ok();
        let n = self.pending.len();
        let mut done = 0;
        while done < n {
            let chunk = &self.pending[done..n.min(done + settings::FLEET_MAX_SLICE)];
            let sent = match self.port.loan_slice_uninit(chunk.len()) {
                Ok(mut loan) => {
                    loan.user_header_mut().samples = self.sent;
                    loan.write_from_slice(chunk)
                        .send()
                        .map(|_| ())
                        .map_err(transfer_err(&self.name))
                }
                Err(e) => Err(transfer_err(&self.name)(e)),
            };
            if let Err(e) = sent {
                // What went out is not sent again.
                self.pending.drain(..done);
                return Err(e);
            }
            self.sent += chunk.len() as u64;
            done += chunk.len();
        }
        self.pending.clear();
        Ok(n)
    }
}

struct SliceIn<T: Debug + ZeroCopySend + 'static> {
    name: String,
    _factory: Factory<[FleetSample<T>]>,
    port: Subscriber<ipc::Service, [FleetSample<T>], SentBefore>,
    /// Losses are the service's (slices carry many vehicles); producers are per vehicle.
    gaps: Gaps<UniquePublisherId>,
    owners: HashMap<IdSlot, Watch, foldhash::fast::FixedState>,
}

impl<T: Debug + ZeroCopySend + Copy + ToMessage + 'static> SliceIn<T> {
    fn new(node: &Node<ipc::Service>, name: String, history: usize) -> Result<Self, ShmError> {
        let factory = open_fleet::<T>(node, &name, history)?;
        let port = factory
            .subscriber_builder()
            .create()
            .map_err(port_err(&name))?;
        Ok(Self {
            name,
            _factory: factory,
            port,
            gaps: Gaps::default(),
            owners: HashMap::default(),
        })
    }

    fn drain(
        &mut self,
        ids: &mut FleetIds,
        each: &mut impl FnMut(Option<VehicleId>, Result<Message, SampleError>),
    ) -> Result<usize, ShmError> {
        let mut n = 0;
        let now = Instant::now();
        loop {
            let received = self.port.receive().map_err(transfer_err(&self.name))?;
            let Some(slice) = received else { return Ok(n) };
            let publisher = slice.header().publisher_id();
            let len = slice.payload().len() as u64;
            self.gaps.saw(publisher, slice.user_header().samples, len);
            let mut last_slot = None;
            for s in slice.payload() {
                n += 1;
                match ids.resolve(&s.vehicle) {
                    Ok(Some(vehicle)) => {
                        // Consecutive samples of one vehicle in one slice: one check.
                        if last_slot != Some(s.vehicle) {
                            last_slot = Some(s.vehicle);
                            if self.owners.len() >= FLEET_IDS_MAX {
                                self.owners.clear();
                            }
                            self.owners
                                .entry(s.vehicle)
                                .or_default()
                                .saw(publisher, 0, 0, now);
                        }
                        let message = s.sample.to_message(&vehicle);
                        each(Some(vehicle), message);
                    }
                    Ok(None) => {}
                    Err(e) if ids.only.is_none() => each(None, Err(e)),
                    Err(_) => {}
                }
            }
        }
    }

    fn take_notes(
        &mut self,
        stream: MessageKind,
        ids: &FleetIds,
        now: Instant,
        notes: &mut Vec<StreamNote>,
    ) {
        let lost = self.gaps.take_lost();
        if lost > 0 {
            notes.push(StreamNote {
                vehicle: None,
                stream,
                event: StreamEvent::Lost(lost),
            });
        }
        for (slot, watch) in &mut self.owners {
            if watch.several {
                let vehicle = ids.known.get(slot).cloned().flatten();
                watch.take_several(vehicle.as_ref(), stream, now, notes);
            }
        }
    }
}

/// The vehicles of fleet samples, resolved once per id slot: turning the slot into a
/// `VehicleId` for every sample allocated and validated a string about 200 times per
/// vehicle-second, and the `only` filter compared strings as often.
struct FleetIds {
    only: Option<BTreeSet<VehicleId>>,
    /// Per slot seen: its vehicle, or `None` when `only` leaves it out.
    known: HashMap<IdSlot, Option<VehicleId>, foldhash::fast::FixedState>,
}

/// Bound on [`FleetIds::known`]: a flood of distinct (garbage) slots clears the cache
/// instead of growing it.
const FLEET_IDS_MAX: usize = 65_536;

impl FleetIds {
    fn new(only: Option<BTreeSet<VehicleId>>) -> Self {
        Self {
            only,
            known: HashMap::default(),
        }
    }

    /// The slot's vehicle if it is wanted, `None` if it is not; an unreadable slot is
    /// an error (and not kept: it is checked afresh every time).
    fn resolve(&mut self, slot: &IdSlot) -> Result<Option<VehicleId>, SampleError> {
        if let Some(known) = self.known.get(slot) {
            return Ok(known.clone());
        }
        let vehicle = slot.to_id()?;
        let wanted = self
            .only
            .as_ref()
            .is_none_or(|only| only.contains(&vehicle));
        let known = wanted.then_some(vehicle);
        if self.known.len() >= FLEET_IDS_MAX {
            self.known.clear();
        }
        self.known.insert(*slot, known.clone());
        Ok(known)
    }
}

/// Publishes the own streams of many vehicles on the fleet services: messages are
/// buffered per stream and sent as one slice each by [`FleetPublisher::flush`].
pub struct FleetPublisher {
    attitude: SliceOut<AttitudeSample>,
    gimbal: SliceOut<GimbalSample>,
    geo: SliceOut<GeoSample>,
    track: SliceOut<TrackSample>,
    camera: SliceOut<CameraSample>,
    mount: SliceOut<MountSample>,
    wake: Wake,
}

impl FleetPublisher {
    /// Opens (or creates) the fleet services and a publisher (and notifier) on each.
    pub fn new(node: &Node<ipc::Service>, names: &Names) -> Result<Self, ShmError> {
        let n = |s| names.fleet_stream(s);
        let h = settings::FLEET_STATIC_HISTORY;
        Ok(Self {
            attitude: SliceOut::new(node, n(OwnStream::Attitude), 0)?,
            gimbal: SliceOut::new(node, n(OwnStream::Gimbal), 0)?,
            geo: SliceOut::new(node, n(OwnStream::Geo), 0)?,
            track: SliceOut::new(node, n(OwnStream::Track), 0)?,
            camera: SliceOut::new(node, n(OwnStream::Camera), h)?,
            mount: SliceOut::new(node, n(OwnStream::Mount), h)?,
            wake: Wake::new(node, names.fleet_wake())?,
        })
    }

    /// Queues one message (of any vehicle) for the next flush.
    pub fn push(&mut self, message: &Message) {
        let id = IdSlot::new(message.vehicle());
        match message {
            Message::Attitude(m) => self.attitude.push(id, m.into()),
            Message::Gimbal(m) => self.gimbal.push(id, m.into()),
            Message::Geo(m) => self.geo.push(id, m.into()),
            Message::Track(m) => self.track.push(id, m.into()),
            Message::Camera(m) => self.camera.push(id, m.into()),
            Message::Mount(m) => self.mount.push(id, m.into()),
        }
    }

    /// Sends every queued message (one slice per stream, camera and mount first) and
    /// wakes the subscribers once; returns how many messages went out.
    pub fn flush(&mut self) -> Result<usize, ShmError> {
        let mut n = self.camera.flush()?;
        n += self.mount.flush()?;
        n += self.attitude.flush()?;
        n += self.gimbal.flush()?;
        n += self.geo.flush()?;
        n += self.track.flush()?;
        if n > 0 {
            self.wake.notify()?;
        }
        Ok(n)
    }
}

/// Receives the fleet services.
pub struct FleetSubscriber {
    attitude: SliceIn<AttitudeSample>,
    gimbal: SliceIn<GimbalSample>,
    geo: SliceIn<GeoSample>,
    track: SliceIn<TrackSample>,
    camera: SliceIn<CameraSample>,
    mount: SliceIn<MountSample>,
    ids: FleetIds,
}

impl FleetSubscriber {
    /// Opens (or creates) the fleet services and a subscriber on each; `only`: the
    /// vehicles whose samples are wanted (`None`: every vehicle's).
    pub fn new(
        node: &Node<ipc::Service>,
        names: &Names,
        only: Option<BTreeSet<VehicleId>>,
    ) -> Result<Self, ShmError> {
        let n = |s| names.fleet_stream(s);
        let h = settings::FLEET_STATIC_HISTORY;
        Ok(Self {
            attitude: SliceIn::new(node, n(OwnStream::Attitude), 0)?,
            gimbal: SliceIn::new(node, n(OwnStream::Gimbal), 0)?,
            geo: SliceIn::new(node, n(OwnStream::Geo), 0)?,
            track: SliceIn::new(node, n(OwnStream::Track), 0)?,
            camera: SliceIn::new(node, n(OwnStream::Camera), h)?,
            mount: SliceIn::new(node, n(OwnStream::Mount), h)?,
            ids: FleetIds::new(only),
        })
    }

    /// Hands every waiting sample of a wanted vehicle — the vehicle and the converted,
    /// validated message — to `each`, camera and mount first; returns how many samples
    /// were received (wanted or not). A sample whose id slot is unreadable comes with
    /// no vehicle, and only when every vehicle is wanted.
    pub fn drain(
        &mut self,
        mut each: impl FnMut(Option<VehicleId>, Result<Message, SampleError>),
    ) -> Result<usize, ShmError> {
        let ids = &mut self.ids;
        let mut n = self.camera.drain(ids, &mut each)?;
        n += self.mount.drain(ids, &mut each)?;
        n += self.attitude.drain(ids, &mut each)?;
        n += self.gimbal.drain(ids, &mut each)?;
        n += self.geo.drain(ids, &mut each)?;
        n += self.track.drain(ids, &mut each)?;
        Ok(n)
    }

    /// Moves what the streams have to report since the last call into `notes`: lost
    /// samples (of the service, so with no vehicle) and vehicles with several producers.
    pub fn take_notes(&mut self, notes: &mut Vec<StreamNote>) {
        let now = Instant::now();
        let ids = &self.ids;
        self.camera.take_notes(MessageKind::Camera, ids, now, notes);
        self.mount.take_notes(MessageKind::Mount, ids, now, notes);
        self.attitude
            .take_notes(MessageKind::Attitude, ids, now, notes);
        self.gimbal.take_notes(MessageKind::Gimbal, ids, now, notes);
        self.geo.take_notes(MessageKind::Geo, ids, now, notes);
        self.track.take_notes(MessageKind::Track, ids, now, notes);
    }
}

/// Where a receiver takes its vehicles' own streams from.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Inputs {
    /// The per-vehicle services of these vehicles (the real-UAV contract).
    Vehicles(Vec<VehicleId>),
    /// The fleet services; only these vehicles' samples, or every vehicle's.
    Fleet {
        /// `None`: every vehicle that appears.
        only: Option<BTreeSet<VehicleId>>,
    },
}

/// One received sample: whose it is, and the message or why it is unusable. The vehicle
/// is `None` when a fleet sample's own id slot is unreadable.
pub type Received = (Option<VehicleId>, Result<Message, SampleError>);

/// What one wake of [`receive`] drained: the samples, and what the streams reported.
#[derive(Debug, Default)]
pub struct Batch {
    /// The samples, in the order drained.
    pub samples: Vec<Received>,
    /// Lost samples and several producers, since the last batch.
    pub notes: Vec<StreamNote>,
}

impl Batch {
    /// True when there is nothing to hand over.
    pub fn is_empty(&self) -> bool {
        self.samples.is_empty() && self.notes.is_empty()
    }
}

/// How [`receive`] behaves.
#[derive(Clone, Debug)]
pub struct ReceiveOptions {
    /// Node name (unique per process: it names the process in iceoryx2's listings).
    pub node_name: String,
    /// Drain even without a wake-up this often: for producers that publish without
    /// notifying, and to notice `stop`.
    pub fallback: Duration,
}

/// The size of the next batch: about the last one's (a fleet's batch is thousands of
/// samples; grown one push at a time it is copied a dozen times).
#[derive(Default)]
struct BatchSize {
    last: usize,
}

impl BatchSize {
    fn batch(&self) -> Batch {
        Batch {
            samples: Vec::with_capacity(self.last + self.last / 8),
            notes: Vec::new(),
        }
    }

    fn saw(&mut self, batch: &Batch) {
        self.last = batch.samples.len();
    }
}

/// Receives own streams until `stop` turns true or `on_batch` returns false: sleeps on
/// a `WaitSet` until a producer notifies (or `fallback` passes), drains what waits and
/// hands it over as one batch. Runs on the caller's thread (iceoryx2 ports are not
/// `Send`). `on_ready` is called once every port exists, before the first wait.
pub fn receive(
    names: &Names,
    inputs: &Inputs,
    options: &ReceiveOptions,
    stop: &AtomicBool,
    on_ready: impl FnOnce(),
    mut on_batch: impl FnMut(Batch) -> bool,
) -> Result<(), ShmError> {
    let node = node(&options.node_name)?;
    let waitset = WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| ShmError::WaitSet { source: boxed(e) })?;
    let tick = waitset
        .attach_interval(options.fallback)
        .map_err(|e| ShmError::WaitSet { source: boxed(e) })?;
    match inputs {
        Inputs::Vehicles(vehicles) => {
            let mut subscribers = Vec::with_capacity(vehicles.len());
            let mut wakes = Vec::with_capacity(vehicles.len());
            for v in vehicles {
                wakes.push(WakeListener::new(&node, &names.own_wake(v))?);
                subscribers.push(OwnSubscriber::new(&node, names, v)?);
            }
            let mut guards = Vec::with_capacity(wakes.len());
            for wake in &wakes {
                guards.push(
                    waitset
                        .attach_notification(&wake.listener)
                        .map_err(|e| ShmError::WaitSet { source: boxed(e) })?,
                );
            }
            on_ready();
            let mut woken = vec![false; subscribers.len()];
            let mut sized = BatchSize::default();
            while !stop.load(Ordering::Relaxed) {
                let mut all = false;
                waitset
                    .wait_and_process_once(|id| {
                        if id.has_event_from(&tick) {
                            all = true;
                        }
                        for (k, g) in guards.iter().enumerate() {
                            if id.has_event_from(g) {
                                woken[k] = true;
                            }
                        }
                        CallbackProgression::Continue
                    })
                    .map_err(|e| ShmError::WaitSet { source: boxed(e) })?;
                let mut batch = sized.batch();
                for (k, (subscriber, wake)) in subscribers.iter_mut().zip(&wakes).enumerate() {
                    if !(all || woken[k]) {
                        continue;
                    }
                    woken[k] = false;
                    wake.clear();
                    let v = subscriber.vehicle().clone();
                    subscriber.drain(|m| batch.samples.push((Some(v.clone()), m)))?;
                    subscriber.take_notes(&mut batch.notes);
                }
                sized.saw(&batch);
                if !batch.is_empty() && !on_batch(batch) {
                    break;
                }
            }
        }
        Inputs::Fleet { only } => {
            let mut subscriber = FleetSubscriber::new(&node, names, only.clone())?;
            let wake = WakeListener::new(&node, &names.fleet_wake())?;
            let _guard = waitset
                .attach_notification(&wake.listener)
                .map_err(|e| ShmError::WaitSet { source: boxed(e) })?;
            on_ready();
            let mut sized = BatchSize::default();
            while !stop.load(Ordering::Relaxed) {
                waitset
                    .wait_and_process_once(|_| CallbackProgression::Continue)
                    .map_err(|e| ShmError::WaitSet { source: boxed(e) })?;
                wake.clear();
                let mut batch = sized.batch();
                subscriber.drain(|vehicle, m| batch.samples.push((vehicle, m)))?;
                subscriber.take_notes(&mut batch.notes);
                sized.saw(&batch);
                if !batch.is_empty() && !on_batch(batch) {
                    break;
                }
            }
        }
    }
    Ok(())
}
