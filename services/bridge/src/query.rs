//! The client side of a point request (`boresight point`, or a ground station).

use std::time::{Duration, Instant};

use boresight_schemas::{PointReply, PointRequest, VehicleId};
use boresight_transport::names::Names;
use zenoh::Wait;

/// Why a point request got no reply with angles.
#[derive(Debug, thiserror::Error)]
pub enum PointQueryError {
    /// The request could not be serialised.
    #[error("the point request does not serialise")]
    Encode(#[source] serde_json::Error),
    /// A zenoh call failed.
    #[error("zenoh: {what}")]
    Zenoh {
        /// What was being done.
        what: &'static str,
        /// zenoh's error.
        #[source]
        source: zenoh::Error,
    },
    /// No bridge's queryable matched within the timeout.
    #[error("no `boresight mavlink --vehicle {vehicle}` is serving {key} (waited {waited_s:.1} s)")]
    NoBridge {
        /// The vehicle asked.
        vehicle: VehicleId,
        /// The key queried.
        key: String,
        /// How long we waited, seconds.
        waited_s: f64,
    },
    /// A bridge matched but did not answer within the timeout.
    #[error("no `boresight mavlink --vehicle {vehicle}` answered on {key} within {waited_s:.1} s")]
    NoAnswer {
        /// The vehicle asked.
        vehicle: VehicleId,
        /// The key queried.
        key: String,
        /// How long we waited, seconds.
        waited_s: f64,
    },
    /// The bridge refused, with its reason.
    #[error("the bridge of {vehicle} refused: {reason}")]
    Refused {
        /// The vehicle asked.
        vehicle: VehicleId,
        /// The bridge's words.
        reason: String,
    },
    /// The reply is not a [`PointReply`].
    #[error("the bridge's reply is not a point reply")]
    Reply(#[source] serde_json::Error),
}

/// Asks the vehicle's `boresight mavlink` to aim, returns its reply.
pub fn request_point(
    session: &zenoh::Session,
    names: &Names,
    vehicle: &VehicleId,
    request: &PointRequest,
    timeout: Duration,
) -> Result<PointReply, PointQueryError> {
    let zenoh = |what| move |source| PointQueryError::Zenoh { what, source };
    let payload = serde_json::to_vec(request).map_err(PointQueryError::Encode)?;
    let deadline = Instant::now() + timeout;
    let key = names.point_request(vehicle);
    // A query sent before this new session has learnt of the bridge's queryable reaches
    // nobody: wait (bounded) until it matches one, then ask once.
    let querier = session
        .declare_querier(key.clone())
        .timeout(timeout)
        .wait()
        .map_err(zenoh("point querier"))?;
    while !querier
        .matching_status()
        .wait()
        .map_err(zenoh("point querier"))?
        .matching()
    {
        if Instant::now() >= deadline {
            return Err(PointQueryError::NoBridge {
                vehicle: vehicle.clone(),
                key,
                waited_s: timeout.as_secs_f64(),
            });
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let replies = querier
        .get()
        .payload(payload)
        .wait()
        .map_err(zenoh("point request"))?;
    match replies.recv() {
        Ok(reply) => match reply.result() {
            Ok(sample) => {
                serde_json::from_slice(&sample.payload().to_bytes()).map_err(PointQueryError::Reply)
            }
            Err(e) => Err(PointQueryError::Refused {
                vehicle: vehicle.clone(),
                reason: String::from_utf8_lossy(&e.payload().to_bytes()).into_owned(),
            }),
        },
        Err(_) => Err(PointQueryError::NoAnswer {
            vehicle: vehicle.clone(),
            key,
            waited_s: timeout.as_secs_f64(),
        }),
    }
}
