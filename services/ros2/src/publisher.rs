//! The zenoh side: a ROS 2 node and its two publishers on the host's session, as
//! rmw_zenoh_cpp declares them (`rmw_zenoh_cpp/src/detail/rmw_publisher_data.cpp`,
//! `PublisherData::make` and `PublisherData::publish`).
//!
//! * The node's liveliness token and one per publisher ([`crate::names`]).
//! * `/tf_static` is TRANSIENT_LOCAL: a zenoh-ext `AdvancedPublisher` with a cache of
//!   the QoS depth (1), publisher detection (so that advanced subscribers find it and
//!   query its cache) and, because it is also RELIABLE, sample-miss detection with a
//!   sporadic heartbeat every 500 ms (`SAMPLE_MISS_DETECTION_HEARTBEAT_PERIOD`).
//!   Miss detection also gives the samples sequence numbers, which is what lets
//!   zenoh-ext accept the cache on a session without timestamping: a cache alone
//!   sequences by timestamp and is refused unless the session's `timestamping` is on.
//! * `/diagnostics` is VOLATILE: rmw_zenoh still declares an advanced publisher, but
//!   with no option set it behaves as a plain one, which this is.
//! * Congestion control DROP (rmw_zenoh's except for KEEP_ALL), reliability RELIABLE.
//! * Every put carries the 33-byte attachment ([`crate::attachment`]) and a CDR
//!   payload ([`crate::cdr`]).
//!
//! Nothing here answers queries itself: the only queryable is the cache's, zenoh-ext's
//! own, which reads its parameters (`_sn`, `_max`, `_time`) leniently — a malformed one
//! counts as absent and the cache is answered as without it (tests/ros2_robust.rs). Such
//! queries are therefore not refused, and not counted here: zenoh-ext does not expose
//! them.

use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use zenoh::Session;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::Publisher;
use zenoh::qos::{CongestionControl, Reliability};
use zenoh_ext::{AdvancedPublisher, AdvancedPublisherBuilderExt, CacheConfig, MissDetectionConfig};

use crate::attachment::Attachment;
use crate::cdr::{self, Header};
use crate::diagnostics::{self, VehicleDiagnostic};
use crate::names::{self, NodeIdentity, Qos, TopicIdentity};
use crate::tf::{self, TfThrottle, VehicleMount};
use crate::type_hash;
use crate::{DIAGNOSTIC_ARRAY, Ros2Config, TF_MESSAGE};

/// rmw_zenoh's heartbeat period for RELIABLE + TRANSIENT_LOCAL publishers.
const HEARTBEAT_PERIOD: Duration = Duration::from_millis(500);

/// Why the ROS 2 side failed.
#[derive(Debug, thiserror::Error)]
pub enum Ros2Error {
    /// A name could not be mapped (a bad node name or namespace in the config).
    #[error(transparent)]
    Name(#[from] names::NameError),
    /// A type has no description.
    #[error(transparent)]
    Type(#[from] type_hash::UnknownType),
    /// A value CDR cannot carry.
    #[error(transparent)]
    Cdr(#[from] cdr::CdrError),
    /// zenoh refused a declaration or a put.
    #[error("zenoh: {0}")]
    Zenoh(String),
}

fn z(e: impl std::fmt::Display) -> Ros2Error {
    Ros2Error::Zenoh(e.to_string())
}

/// What [`Ros2Publisher::publish_tf`] did.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TfOutcome {
    /// A `TFMessage` with this many transforms went out.
    Sent(usize),
    /// Nothing changed by more than the tolerances, or the last one is under a second
    /// old, or there is nothing to send.
    Unchanged,
}

/// What the publisher did, for the host's report.
#[derive(Debug, Default)]
pub struct Ros2Counters {
    /// `/tf_static` messages sent.
    pub tf_sent: AtomicU64,
    /// `/diagnostics` messages sent.
    pub diagnostics_sent: AtomicU64,
    /// Vehicles left out of a message: a stamp outside ROS time, or a frame name CDR
    /// cannot carry.
    pub vehicles_refused: AtomicU64,
    /// Puts zenoh refused.
    pub put_failures: AtomicU64,
}

struct Endpoint {
    key: String,
    token_key: String,
    gid: [u8; 16],
    sequence_number: i64,
    _token: LivelinessToken,
}

impl Endpoint {
    fn next_attachment(&mut self) -> [u8; crate::attachment::ATTACHMENT_LEN] {
        // rmw_zenoh's first sequence number is 1.
        self.sequence_number += 1;
        Attachment {
            sequence_number: self.sequence_number,
            source_timestamp_ns: wall_clock_ns(),
            source_gid: self.gid,
        }
        .to_bytes()
    }
}

fn wall_clock_ns() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| i64::try_from(d.as_nanos()).unwrap_or(i64::MAX))
        .unwrap_or(0)
}

/// The node `boresight` and its `/tf_static` and `/diagnostics` publishers.
pub struct Ros2Publisher {
    config: Ros2Config,
    node_token_key: String,
    _node_token: LivelinessToken,
    tf: Endpoint,
    tf_publisher: AdvancedPublisher<'static>,
    diagnostics: Endpoint,
    diagnostics_publisher: Publisher<'static>,
    throttle: TfThrottle,
    started: Instant,
    counters: Ros2Counters,
}

impl Ros2Publisher {
    /// Declares the node, its publishers and their liveliness tokens on `session`.
    pub async fn new(session: &Session, config: Ros2Config) -> Result<Self, Ros2Error> {
        let node = NodeIdentity {
            domain_id: config.domain_id,
            zid: session.zid().to_string(),
            node_id: 0,
            enclave: "/".to_owned(),
            namespace: config.namespace.clone(),
            name: config.node.clone(),
        };
        let node_token_key = names::node_token(&node)?;
        let node_token = session
            .liveliness()
            .declare_token(node_token_key.clone())
            .await
            .map_err(z)?;

        let (tf_key, tf_token_key) = keys(&node, 1, "/tf_static", TF_MESSAGE, Qos::TF_STATIC)?;
        let tf_publisher = session
            .declare_publisher(tf_key.clone())
            .reliability(Reliability::Reliable)
            .congestion_control(CongestionControl::Drop)
            .cache(CacheConfig::default().max_samples(Qos::TF_STATIC.depth as usize))
            .sample_miss_detection(
                MissDetectionConfig::default().sporadic_heartbeat(HEARTBEAT_PERIOD),
            )
            .publisher_detection()
            .await
            .map_err(z)?;
        let tf = Endpoint {
            gid: names::gid(&tf_token_key),
            _token: session
                .liveliness()
                .declare_token(tf_token_key.clone())
                .await
                .map_err(z)?,
            key: tf_key,
            token_key: tf_token_key,
            sequence_number: 0,
        };

        let (d_key, d_token_key) =
            keys(&node, 2, "/diagnostics", DIAGNOSTIC_ARRAY, Qos::DIAGNOSTICS)?;
        let diagnostics_publisher = session
            .declare_publisher(d_key.clone())
            .reliability(Reliability::Reliable)
            .congestion_control(CongestionControl::Drop)
            .await
            .map_err(z)?;
        let diagnostics = Endpoint {
            gid: names::gid(&d_token_key),
            _token: session
                .liveliness()
                .declare_token(d_token_key.clone())
                .await
                .map_err(z)?,
            key: d_key,
            token_key: d_token_key,
            sequence_number: 0,
        };
        Ok(Self {
            config,
            node_token_key,
            _node_token: node_token,
            tf,
            tf_publisher,
            diagnostics,
            diagnostics_publisher,
            throttle: TfThrottle::default(),
            started: Instant::now(),
            counters: Ros2Counters::default(),
        })
    }

    /// The node's liveliness token.
    pub fn node_token(&self) -> &str {
        &self.node_token_key
    }

    /// `/tf_static`'s data key expression and liveliness token.
    pub fn tf_static_keys(&self) -> (&str, &str) {
        (&self.tf.key, &self.tf.token_key)
    }

    /// `/diagnostics`' data key expression and liveliness token.
    pub fn diagnostics_keys(&self) -> (&str, &str) {
        (&self.diagnostics.key, &self.diagnostics.token_key)
    }

    /// What was sent and refused so far.
    pub fn counters(&self) -> &Ros2Counters {
        &self.counters
    }

    /// Sends one `TFMessage` holding every mount given (pass the converged vehicles,
    /// e.g. through [`VehicleMount::from_calibration`]) — at most once a second, and only
    /// when a vehicle appeared or left or one moved by more than 1e-6 rad or 1 mm since
    /// the last message. Call it on every new calibration or on a timer; what it skips
    /// it sends on a later call.
    pub async fn publish_tf(&mut self, mounts: &[VehicleMount]) -> Result<TfOutcome, Ros2Error> {
        let mut mounts = mounts.to_vec();
        mounts.sort_by(|a, b| a.vehicle.as_str().cmp(b.vehicle.as_str()));
        mounts.dedup_by(|a, b| a.vehicle == b.vehicle);
        let now = self.started.elapsed();
        if !self.throttle.should_send(now, &mounts) {
            return Ok(TfOutcome::Unchanged);
        }
        let mut transforms = Vec::with_capacity(mounts.len());
        for m in &mounts {
            match tf::transform(&self.config.frame_prefix, m) {
                Ok(t) => transforms.push(t),
                Err(e) => {
                    self.counters
                        .vehicles_refused
                        .fetch_add(1, Ordering::Relaxed);
                    tracing::warn!("ros2: {e}; left out of /tf_static");
                }
            }
        }
        let payload = cdr::tf_message(&transforms)?;
        let attachment = self.tf.next_attachment();
        if let Err(e) = self
            .tf_publisher
            .put(payload)
            .attachment(attachment.to_vec())
            .await
        {
            self.counters.put_failures.fetch_add(1, Ordering::Relaxed);
            return Err(z(e));
        }
        self.throttle.sent(now, &mounts);
        self.counters.tf_sent.fetch_add(1, Ordering::Relaxed);
        Ok(TfOutcome::Sent(transforms.len()))
    }

    /// Sends one `DiagnosticArray` with a status per vehicle, stamped with the wall clock
    /// (UTC). Call it once a second.
    pub async fn publish_diagnostics(
        &mut self,
        vehicles: &[VehicleDiagnostic<'_>],
    ) -> Result<(), Ros2Error> {
        let now_ns = u64::try_from(wall_clock_ns()).unwrap_or(0);
        let header = Header {
            stamp: crate::frames::ros_time(now_ns).unwrap_or_default(),
            frame_id: String::new(),
        };
        let status: Vec<_> = vehicles.iter().map(diagnostics::vehicle_status).collect();
        let payload = cdr::diagnostic_array(&header, &status)?;
        let attachment = self.diagnostics.next_attachment();
        if let Err(e) = self
            .diagnostics_publisher
            .put(payload)
            .attachment(attachment.to_vec())
            .await
        {
            self.counters.put_failures.fetch_add(1, Ordering::Relaxed);
            return Err(z(e));
        }
        self.counters
            .diagnostics_sent
            .fetch_add(1, Ordering::Relaxed);
        Ok(())
    }
}

/// The data key and the liveliness token of publisher `entity_id`.
fn keys(
    node: &NodeIdentity,
    entity_id: u64,
    topic: &str,
    ros_type: &str,
    qos: Qos,
) -> Result<(String, String), Ros2Error> {
    let dds_type = names::dds_type_name(ros_type)?;
    let type_hash = type_hash::rihs01(ros_type)?;
    let key = names::topic_key_expr(node.domain_id, topic, &dds_type, &type_hash)?;
    let token = names::publisher_token(
        node,
        entity_id,
        &TopicIdentity {
            topic: topic.to_owned(),
            dds_type,
            type_hash,
            qos,
        },
    )?;
    Ok((key, token))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The hand-written 33 bytes equal zenoh-ext's own serialization of the tuple
    /// `(i64, i64, [u8; 16])`, the C++ `Serializer` calls' Rust counterpart.
    #[test]
    fn attachment_equals_zenoh_ext_serialization() {
        let gid: [u8; 16] = core::array::from_fn(|i| (i * 17) as u8);
        let a = Attachment {
            sequence_number: 42,
            source_timestamp_ns: -7,
            source_gid: gid,
        };
        let ext = zenoh_ext::z_serialize(&(42i64, -7i64, gid));
        assert_eq!(ext.to_bytes().as_ref(), a.to_bytes().as_slice());
    }
}
