//! Foxglove live: the swarm as the Foxglove app shows it, from zenoh, over the Foxglove
//! WebSocket protocol.
//!
//! The server is the Foxglove SDK's (`foxglove` crate, feature `websocket`): it speaks
//! the protocol of `foxglove/ws-protocol`'s `docs/spec.md` under the subprotocol
//! `foxglove.sdk.v1` (channel advertisements with inline schemas; `foxglove.sdk.v1.1`
//! with a schema table), queues at most [`FoxgloveOptions::message_backlog`] messages per
//! client (the oldest dropped for a slow one), and answers a malformed client message
//! with an error status instead of closing. Clients may only subscribe: no client
//! publishing, parameters or services are offered.
//!
//! Each vehicle heard on zenoh gets the channels of [`channels::Stream`] (JSON with JSON
//! Schemas): its GNSS and target fixes, calibration and status as the MCAP recording has
//! them (`boresight_record::encode`), its converged mount as the `foxglove.FrameTransform`
//! `<vehicle>/base_link` → `<vehicle>/pod_mount` of ROS 2's `/tf_static`
//! (`boresight_ros2::tf`), and its `/diagnostics` status. Nothing is kept to replay to a
//! client that joins later: calibrations and statuses come at least once a second, so a
//! new client has every vehicle's within a second or two.
//!
//! Nothing a peer sends can stop it: payloads that do not decode, do not validate or
//! name another vehicle than their key are counted and dropped ([`Counters`]), and at
//! most [`FoxgloveOptions::max_vehicles`] vehicles get channels (the others are counted).
//!
//! # Examples
//!
//! ```no_run
//! # async fn run(bus: &boresight_transport::bus::Bus) -> Result<(), boresight_foxglove::StartError> {
//! let options = boresight_foxglove::FoxgloveOptions::new("127.0.0.1:8765".parse().unwrap());
//! let live = boresight_foxglove::start(bus, options).await?;
//! println!("Foxglove: open connection ws://{}", live.local_addr());
//! // ... until shutdown:
//! live.stop().await;
//! # Ok(())
//! # }
//! ```
#![cfg_attr(not(test), warn(clippy::unwrap_used))]

pub mod channels;

use std::collections::{BTreeMap, HashMap};
use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};

use boresight_schemas::wire::decode_message;
use boresight_schemas::{Calibration, Geo, Message, Status, VehicleId};
use boresight_transport::bus::{Bus, BusError, Subscription};
use boresight_transport::names::Topic;
use foxglove::{ChannelBuilder, Context, RawChannel, Schema, WebSocketServer};
use nalgebra::Vector3;

use crate::channels::{ChannelError, Stream};

/// What the server is and what it keeps.
#[derive(Clone, Debug, PartialEq)]
pub struct FoxgloveOptions {
    /// Where to listen (port 0: any free port, see [`FoxgloveLive::local_addr`]).
    pub listen: SocketAddr,
    /// Put before every frame name, as `[ros2] frame_prefix` (empty).
    pub frame_prefix: String,
    /// The lever arm (pod centre from the GNSS antenna, body FRD, metres) of the vehicles
    /// the config file describes (`[vehicles.<id>] lever_arm_m`); the others' transform
    /// has no translation, since a calibration does not carry it.
    pub lever_arms_body_m: BTreeMap<VehicleId, Vector3<f64>>,
    /// At most this many vehicles get channels (6 each).
    pub max_vehicles: usize,
    /// At most this many messages queued per client.
    pub message_backlog: usize,
}

impl FoxgloveOptions {
    /// The defaults on `listen`: no frame prefix, no lever arms, 10 000 vehicles, a backlog
    /// of 4 096 messages (a second of a thousand-UAV swarm's GNSS and calibrations).
    pub fn new(listen: SocketAddr) -> Self {
        Self {
            listen,
            frame_prefix: String::new(),
            lever_arms_body_m: BTreeMap::new(),
            max_vehicles: 10_000,
            message_backlog: 4_096,
        }
    }
}

/// Why the server could not start.
#[derive(Debug, thiserror::Error)]
pub enum StartError {
    /// A zenoh subscription could not be declared.
    #[error("cannot subscribe to the fleet's {what}")]
    Subscribe {
        /// What was subscribed to.
        what: &'static str,
        /// The transport's error.
        #[source]
        source: BusError,
    },
    /// The target-fix subscriber could not be declared.
    #[error("cannot subscribe to the target fixes on {key}")]
    TargetFixes {
        /// The key expression.
        key: String,
        /// zenoh's error.
        #[source]
        source: zenoh::Error,
    },
    /// The WebSocket server could not listen.
    #[error("cannot serve Foxglove on {listen}: is the address this machine's, and the port free?")]
    Listen {
        /// The address asked for.
        listen: SocketAddr,
        /// The SDK's error.
        #[source]
        source: foxglove::FoxgloveError,
    },
}

/// What the server has done so far.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Counters {
    /// Messages handed to the server (each to every subscribed client).
    pub messages: u64,
    /// Payloads dropped: not decoding, not valid, not matching their key.
    pub bad_payloads: u64,
    /// Values a channel could not carry (not finite, a stamp outside ROS time).
    pub unencodable: u64,
    /// Payloads of vehicles beyond [`FoxgloveOptions::max_vehicles`].
    pub vehicles_refused: u64,
    /// Vehicles with channels.
    pub vehicles: u64,
}

#[derive(Default)]
struct AtomicCounters {
    messages: AtomicU64,
    bad_payloads: AtomicU64,
    unencodable: AtomicU64,
    vehicles_refused: AtomicU64,
}

struct VehicleChannels {
    channels: BTreeMap<Stream, Arc<RawChannel>>,
    last_status: Option<Status>,
}

struct Shared {
    context: Arc<Context>,
    options: FoxgloveOptions,
    vehicles: Mutex<HashMap<VehicleId, VehicleChannels>>,
    counters: AtomicCounters,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, HashMap<VehicleId, VehicleChannels>> {
        self.vehicles
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    fn count(counter: &AtomicU64) {
        counter.fetch_add(1, Ordering::Relaxed);
    }

    /// Runs `each` with `vehicle`'s channels, declared on first use; `None` past the
    /// vehicle limit or when the SDK refuses a channel.
    fn with_vehicle<T>(
        &self,
        vehicle: &VehicleId,
        each: impl FnOnce(&mut VehicleChannels) -> T,
    ) -> Option<T> {
        let mut vehicles = self.lock();
        if !vehicles.contains_key(vehicle) {
            if vehicles.len() >= self.options.max_vehicles {
                Self::count(&self.counters.vehicles_refused);
                return None;
            }
            let mut channels = BTreeMap::new();
            for stream in Stream::ALL {
                let schema = stream.schema();
                let built = ChannelBuilder::new(stream.topic(vehicle))
                    .context(&self.context)
                    .message_encoding("json")
                    .schema(Schema::new(
                        schema.name,
                        "jsonschema",
                        schema.text.as_bytes(),
                    ))
                    .build_raw();
                match built {
                    Ok(channel) => {
                        channels.insert(stream, channel);
                    }
                    Err(e) => {
                        tracing::warn!("foxglove: no channel {}: {e}", stream.topic(vehicle));
                        return None;
                    }
                }
            }
            vehicles.insert(
                vehicle.clone(),
                VehicleChannels {
                    channels,
                    last_status: None,
                },
            );
        }
        vehicles.get_mut(vehicle).map(each)
    }

    /// Logs `encoded` on `stream` of `channels`; counts a value that could not be encoded.
    fn log(
        &self,
        channels: &VehicleChannels,
        stream: Stream,
        encoded: Result<Vec<u8>, ChannelError>,
    ) {
        match encoded {
            Ok(bytes) => {
                if let Some(channel) = channels.channels.get(&stream) {
                    channel.log(&bytes);
                    Self::count(&self.counters.messages);
                }
            }
            Err(e) => {
                tracing::debug!("foxglove: {stream:?} not sent: {e}");
                Self::count(&self.counters.unencodable);
            }
        }
    }

    fn on_calibration(&self, c: &Calibration) {
        let lever = self
            .options
            .lever_arms_body_m
            .get(&c.vehicle)
            .copied()
            .unwrap_or_else(Vector3::zeros);
        self.with_vehicle(&c.vehicle, |ch| {
            self.log(ch, Stream::Calibration, channels::calibration(c));
            match channels::frame_transform(&self.options.frame_prefix, c, lever) {
                Ok(Some(bytes)) => self.log(ch, Stream::Transform, Ok(bytes)),
                Ok(None) => {}
                Err(e) => self.log(ch, Stream::Transform, Err(e)),
            }
            self.log(
                ch,
                Stream::Diagnostic,
                channels::diagnostic(c, ch.last_status.as_ref()),
            );
        });
    }

    fn on_status(&self, s: Status) {
        self.with_vehicle(&s.vehicle.clone(), |ch| {
            self.log(ch, Stream::Status, channels::status(&s));
            ch.last_status = Some(s);
        });
    }

    fn on_fix(&self, by: &VehicleId, stream: Stream, fix: &Geo) {
        self.with_vehicle(by, |ch| self.log(ch, stream, channels::location_fix(fix)));
    }
}

/// The running server; [`FoxgloveLive::stop`] ends it (dropping it undeclares the
/// subscriptions and leaves the SDK's tasks to end with the runtime).
pub struct FoxgloveLive {
    local_addr: SocketAddr,
    shared: Arc<Shared>,
    server: foxglove::WebSocketServerHandle,
    _subscriptions: Vec<Subscription>,
    _target_fixes: zenoh::pubsub::Subscriber<()>,
}

impl FoxgloveLive {
    /// The address bound (the port chosen when 0 was asked).
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// What the server has done so far.
    pub fn counters(&self) -> Counters {
        let c = &self.shared.counters;
        Counters {
            messages: c.messages.load(Ordering::Relaxed),
            bad_payloads: c.bad_payloads.load(Ordering::Relaxed),
            unencodable: c.unencodable.load(Ordering::Relaxed),
            vehicles_refused: c.vehicles_refused.load(Ordering::Relaxed),
            vehicles: self.shared.lock().len() as u64,
        }
    }

    /// Connected clients.
    pub fn clients(&self) -> usize {
        self.server.client_count()
    }

    /// Closes every client connection and stops listening; the subscriptions go with
    /// `self`.
    pub async fn stop(self) {
        self.server.stop().wait().await;
    }
}

/// The host part of `addr` as the SDK's `bind` takes it (an IPv6 address in brackets).
fn host_of(addr: &SocketAddr) -> String {
    match addr {
        SocketAddr::V4(a) => a.ip().to_string(),
        SocketAddr::V6(a) => format!("[{}]", a.ip()),
    }
}

/// Follows the fleet on `bus` and serves it on `options.listen` until
/// [`FoxgloveLive::stop`]. Needs a tokio runtime.
pub async fn start(bus: &Bus, options: FoxgloveOptions) -> Result<FoxgloveLive, StartError> {
    let context = Context::new();
    let listen = options.listen;
    let backlog = options.message_backlog;
    let shared = Arc::new(Shared {
        context: context.clone(),
        options,
        vehicles: Mutex::new(HashMap::new()),
        counters: AtomicCounters::default(),
    });

    let bad = |shared: &Shared, e: &dyn std::fmt::Display| {
        tracing::debug!("foxglove: dropped: {e}");
        Shared::count(&shared.counters.bad_payloads);
    };
    let mut subscriptions = Vec::new();
    {
        let s = shared.clone();
        subscriptions.push(
            bus.subscribe::<Calibration>(None, move |r| match r {
                Ok(c) => s.on_calibration(&c),
                Err(e) => bad(&s, &e),
            })
            .await
            .map_err(|source| StartError::Subscribe {
                what: "calibrations",
                source,
            })?,
        );
    }
    {
        let s = shared.clone();
        subscriptions.push(
            bus.subscribe::<Status>(None, move |r| match r {
                Ok(st) => s.on_status(st),
                Err(e) => bad(&s, &e),
            })
            .await
            .map_err(|source| StartError::Subscribe {
                what: "statuses",
                source,
            })?,
        );
    }
    {
        // `Message`'s payload check lets only geo through on the geo key.
        let s = shared.clone();
        subscriptions.push(
            bus.subscribe::<Message>(None, move |r| match r {
                Ok(Message::Geo(g)) => s.on_fix(&g.vehicle, Stream::Geo, &g),
                Ok(_) => Shared::count(&s.counters.bad_payloads),
                Err(e) => bad(&s, &e),
            })
            .await
            .map_err(|source| StartError::Subscribe {
                what: "GNSS fixes",
                source,
            })?,
        );
    }
    let target_fixes = {
        // A target fix names the located vehicle; the key names the bridge that located
        // it, whose channel it goes on (as in the recording).
        let s = shared.clone();
        let names = bus.names().clone();
        let key = names.all(Topic::TargetFix);
        bus.session()
            .declare_subscriber(key.clone())
            .callback(move |sample| {
                let by = match names.parse(sample.key_expr().as_str()) {
                    Some((v, Topic::TargetFix)) => v,
                    _ => return Shared::count(&s.counters.bad_payloads),
                };
                // decode_message validates what it decodes.
                match decode_message(&sample.payload().to_bytes()) {
                    Ok(Message::Geo(g)) => s.on_fix(&by, Stream::TargetFix, &g),
                    _ => Shared::count(&s.counters.bad_payloads),
                }
            })
            .await
            .map_err(|source| StartError::TargetFixes { key, source })?
    };

    let server = WebSocketServer::new()
        .name("boresight")
        .context(&context)
        .bind(host_of(&listen), listen.port())
        .message_backlog_size(backlog)
        .start()
        .await
        .map_err(|source| StartError::Listen { listen, source })?;
    let local_addr = SocketAddr::new(listen.ip(), server.port());
    Ok(FoxgloveLive {
        local_addr,
        shared,
        server,
        _subscriptions: subscriptions,
        _target_fixes: target_fixes,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ipv6_hosts_are_bracketed() {
        assert_eq!(host_of(&"127.0.0.1:8765".parse().unwrap()), "127.0.0.1");
        assert_eq!(host_of(&"[::1]:0".parse().unwrap()), "[::1]");
    }
}
