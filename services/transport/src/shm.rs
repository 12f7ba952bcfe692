//! A vehicle's own streams over iceoryx2 publish-subscribe: one service per stream,
//! fixed-size `#[repr(C)]` payloads from `boresight_schemas::shm`, copied into shared
//! memory once and read in place by every subscriber on the vehicle.
//!
//! iceoryx2 `ipc::Service` ports are not `Send`: create them on the thread that uses them.

use std::fmt::Debug;

use boresight_schemas::shm::{
    AttitudeSample, CameraSample, GeoSample, GimbalSample, MountSample, SampleError, TrackSample,
};
use boresight_schemas::{Message, VehicleId};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

use crate::names::{Names, OwnStream};

/// Settings every opener of a stream service must agree on (iceoryx2 refuses to open a
/// service with stricter settings than it was created with).
mod settings {
    /// Producers: a bridge, a replay, a simulator, and one restarting.
    pub const MAX_PUBLISHERS: usize = 4;
    /// The calibrator, a recorder, a few tools.
    pub const MAX_SUBSCRIBERS: usize = 8;
    /// Samples a subscriber may fall behind before the oldest is overwritten: 2.5 s of
    /// 100 Hz gimbal at 2× replay speed.
    pub const BUFFER: usize = 512;
}

/// Why an iceoryx2 operation failed.
#[derive(Debug, thiserror::Error)]
pub enum ShmError {
    /// The node could not be created.
    #[error("iceoryx2 node: {0}")]
    Node(String),
    /// A service name is invalid or the service could not be opened or created.
    #[error("iceoryx2 service {name}: {message}")]
    Service {
        /// The service name.
        name: String,
        /// iceoryx2's message.
        message: String,
    },
    /// A publisher or subscriber port could not be created.
    #[error("iceoryx2 port on {name}: {message}")]
    Port {
        /// The service name.
        name: String,
        /// iceoryx2's message.
        message: String,
    },
    /// Sending or receiving failed.
    #[error("iceoryx2 transfer on {name}: {message}")]
    Transfer {
        /// The service name.
        name: String,
        /// iceoryx2's message.
        message: String,
    },
}

/// An iceoryx2 node that leaves signal handling to the application (tokio's handler and
/// ours decide shutdown, not iceoryx2's).
pub fn node(name: &str) -> Result<Node<ipc::Service>, ShmError> {
    quiet();
    let node_name = NodeName::new(name).map_err(|e| ShmError::Node(format!("{e:?}")))?;
    NodeBuilder::new()
        .name(&node_name)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| ShmError::Node(format!("{e:?}")))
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

type Factory<T> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>;

fn open<T: Debug + ZeroCopySend + 'static>(
    node: &Node<ipc::Service>,
    name: &str,
) -> Result<Factory<T>, ShmError> {
    let err = |e: String| ShmError::Service {
        name: name.into(),
        message: e,
    };
    let service_name = ServiceName::new(name).map_err(|e| err(format!("{e:?}")))?;
    node.service_builder(&service_name)
        .publish_subscribe::<T>()
        .max_publishers(settings::MAX_PUBLISHERS)
        .max_subscribers(settings::MAX_SUBSCRIBERS)
        .subscriber_max_buffer_size(settings::BUFFER)
        .history_size(0)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| err(format!("{e:?}")))
}

struct Out<T: Debug + ZeroCopySend + 'static> {
    name: String,
    _factory: Factory<T>,
    port: Publisher<ipc::Service, T, ()>,
}

impl<T: Debug + ZeroCopySend + Copy + 'static> Out<T> {
    fn new(node: &Node<ipc::Service>, name: String) -> Result<Self, ShmError> {
        let factory = open::<T>(node, &name)?;
        let port = factory
            .publisher_builder()
            .create()
            .map_err(|e| ShmError::Port {
                name: name.clone(),
                message: format!("{e:?}"),
            })?;
        Ok(Self {
            name,
            _factory: factory,
            port,
        })
    }

    fn send(&self, value: T) -> Result<(), ShmError> {
        self.port
            .send_copy(value)
            .map(|_| ())
            .map_err(|e| ShmError::Transfer {
                name: self.name.clone(),
                message: format!("{e:?}"),
            })
    }
}

struct In<T: Debug + ZeroCopySend + 'static> {
    name: String,
    _factory: Factory<T>,
    port: Subscriber<ipc::Service, T, ()>,
}

impl<T: Debug + ZeroCopySend + Copy + 'static> In<T> {
    fn new(node: &Node<ipc::Service>, name: String) -> Result<Self, ShmError> {
        let factory = open::<T>(node, &name)?;
        let port = factory
            .subscriber_builder()
            .create()
            .map_err(|e| ShmError::Port {
                name: name.clone(),
                message: format!("{e:?}"),
            })?;
        Ok(Self {
            name,
            _factory: factory,
            port,
        })
    }

    fn drain(&self, mut each: impl FnMut(T)) -> Result<usize, ShmError> {
        let mut n = 0;
        loop {
            let received = self.port.receive().map_err(|e| ShmError::Transfer {
                name: self.name.clone(),
                message: format!("{e:?}"),
            })?;
            let Some(sample) = received else { return Ok(n) };
            each(*sample.payload());
            n += 1;
        }
    }
}

/// Publishes one vehicle's own streams.
pub struct OwnPublisher {
    vehicle: VehicleId,
    attitude: Out<AttitudeSample>,
    gimbal: Out<GimbalSample>,
    geo: Out<GeoSample>,
    track: Out<TrackSample>,
    camera: Out<CameraSample>,
    mount: Out<MountSample>,
}

impl OwnPublisher {
    /// Opens (or creates) the six services of `vehicle` and a publisher on each.
    pub fn new(
        node: &Node<ipc::Service>,
        names: &Names,
        vehicle: &VehicleId,
    ) -> Result<Self, ShmError> {
        let n = |s| names.own_stream(vehicle, s);
        Ok(Self {
            vehicle: vehicle.clone(),
            attitude: Out::new(node, n(OwnStream::Attitude))?,
            gimbal: Out::new(node, n(OwnStream::Gimbal))?,
            geo: Out::new(node, n(OwnStream::Geo))?,
            track: Out::new(node, n(OwnStream::Track))?,
            camera: Out::new(node, n(OwnStream::Camera))?,
            mount: Out::new(node, n(OwnStream::Mount))?,
        })
    }

    /// Publishes a message of this vehicle on its stream. Returns false (and sends
    /// nothing) for another vehicle's message.
    pub fn publish(&self, message: &Message) -> Result<bool, ShmError> {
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
        Ok(Self {
            vehicle: vehicle.clone(),
            attitude: In::new(node, n(OwnStream::Attitude))?,
            gimbal: In::new(node, n(OwnStream::Gimbal))?,
            geo: In::new(node, n(OwnStream::Geo))?,
            track: In::new(node, n(OwnStream::Track))?,
            camera: In::new(node, n(OwnStream::Camera))?,
            mount: In::new(node, n(OwnStream::Mount))?,
        })
    }

    /// Hands every waiting sample of one stream, converted and validated, to `each`.
    pub fn drain_stream(
        &self,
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
        &self,
        mut each: impl FnMut(Result<Message, SampleError>),
    ) -> Result<usize, ShmError> {
        let v = &self.vehicle;
        let mut n = self.camera.drain(|s| each(s.to_message(v)))?;
        n += self.mount.drain(|s| each(s.to_message(v)))?;
        n += self.attitude.drain(|s| each(s.to_message(v)))?;
        n += self.gimbal.drain(|s| each(s.to_message(v)))?;
        n += self.geo.drain(|s| each(s.to_message(v)))?;
        n += self.track.drain(|s| each(s.to_message(v)))?;
        Ok(n)
    }
}
