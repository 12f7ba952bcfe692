//! The live MAVLink bridge of one vehicle (`boresight mavlink` is its wiring).
//!
//! ```text
//! link (udpin/udpout/tcp/serial) ─▶ StreamDecoder ─▶ Bridge ─┬▶ iceoryx2 own streams (vehicle + gimbal reference vehicles)
//!                                                     ├▶ zenoh <root>/<peer>/geo (other systems, FOLLOW_TARGET)
//!                                                     └▶ latest pose ─┬▶ zenoh <root>/<vehicle>/target_fix (tracks located)
//! zenoh <root>/<vehicle>/point (query) ───────────────────────────────┴▶ GIMBAL_MANAGER_SET_PITCHYAW ─▶ link
//! zenoh <root>/<vehicle>/{calibration,status} ─▶ gcs ─▶ PARAM_VALUE, STATUSTEXT, NAMED_VALUE_FLOAT ─▶ link, --gcs link
//! ```
//!
//! The links are `boresight_mavlink::link`, the message mapping `boresight_mavlink::Bridge`,
//! the pointing rule `boresight_mavlink::pointing`; prediction, alignment and geolocation
//! are the engine's. The pieces here:
//!
//! - `vehicle_link`: the link with our MAVLink identity (sequence numbers, counted sends,
//!   HEARTBEAT and TIMESYNC);
//! - `locate`: tracks waiting until the own streams pass their exposure, then located;
//! - [`pointer`]: the gimbals, their holds, the predicted pose, the calibrations, and
//!   what a point request may ask ([`PointConfig`], [`PointRefusal`]);
//! - `service`: routes each bridged message (iceoryx2, zenoh), serves the queries, and
//!   [`run`] turns the loop;
//! - [`request_point`]: the client side of a point request;
//! - [`gcs`]: what a ground station sees of the calibration (read-only parameters,
//!   STATUSTEXT, NAMED_VALUE_FLOAT), served on the vehicle's link and on `--gcs`.
//!
//! Only a converged calibration is applied (to a gimbal command or a located fix) unless
//! `[point] require_converged = false`, and a calibration whose payload names another
//! vehicle than its key is dropped and counted: a peer that can publish on the network
//! cannot steer a gimbal with an estimate that is not the vehicle's own.
//!
//! One thread does everything (iceoryx2 ports are not `Send`); the link is read with a
//! short timeout so that shutdown, queries and the periodic work are never held up.

pub mod gcs;
pub mod pointer;
mod query;
mod service;
mod vehicle_link;

pub use pointer::{PointConfig, PointRefusal};
pub use query::{PointQueryError, request_point};
pub use service::{BridgeError, Options, Settings, run};

use std::error::Error as StdError;
use std::time::{SystemTime, UNIX_EPOCH};

use boresight_schemas::Calibration;
use nalgebra::Rotation3;

/// What the bridge counted, logged every `stats_period`.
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
    /// Calibrations dropped: undecodable, invalid, or naming another vehicle than
    /// their key.
    calibrations_refused: u64,
    /// Status reports dropped: undecodable or naming another vehicle than their key.
    statuses_refused: u64,
    /// Parameter requests addressed to us (list, read, set).
    param_requests: u64,
    /// Parameter requests refused (unknown id, index out of range, malformed id).
    param_refused: u64,
    /// PARAM_SET of a known parameter, answered with its unchanged value (read-only).
    param_set_read_only: u64,
    /// STATUSTEXT announcements (each counted once, whatever its chunks).
    statustexts: u64,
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
    boresight_engine::locate::pod_from_body(c)
}
