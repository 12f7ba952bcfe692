//! The MAVLink bridge library of boresight: real autopilots, gimbals and trackers into
//! log format v1.
//!
//! * [`tlog`]: QGroundControl / MAVProxy telemetry logs, robust to truncated, garbage and
//!   checksum-failing frames (each counted by reason, skipped, never a panic).
//! * [`frame`]: one MAVLink 1 or 2 frame from bytes.
//! * [`stream`]: frames from a live link (stream or datagrams), bad bytes counted.
//! * [`Bridge`]: pure and synchronous, `(receipt time, sysid, compid, message)` in,
//!   [`boresight_schemas::Message`]s out, every one validated.
//! * [`config`]: what MAVLink cannot say (which system is which vehicle, what a gimbal's
//!   quaternion means, the camera model, the vertical datum, clock policy).
//! * [`signing`]: MAVLink 2 signing of a live link (verify what arrives, sign what we send).
//! * [`link`]: the live links (`udpin`, `udpout`, `tcp`, `serial`) behind one trait,
//!   [`link::MavLink`]; TCP and serial reopen themselves.
//! * [`pointing`]: the pure rule that turns a calibration, a pose and a geocoordinate
//!   into GIMBAL_MANAGER_SET_PITCHYAW for each kind of gimbal.
//!
//! The physics of each mapping is in `docs/MAVLINK.md`. Nothing here runs an async
//! runtime or touches middleware: the links are `std::net` and `serialport`, read by the
//! caller's thread.
#![cfg_attr(not(test), warn(clippy::unwrap_used))]

pub mod angles;
pub mod bridge;
pub mod clock;
pub mod config;
pub mod datum;
pub mod frame;
pub mod link;
pub mod pointing;
pub mod signing;
pub mod stream;
pub mod tlog;

pub use bridge::{Bridge, BridgeStats, bridge_records};
pub use config::{
    AttitudeSource, BridgeConfig, CameraConfig, ConfigError, DatumConfig, GeoidModel, GimbalConfig,
    GimbalKind, SystemConfig, TimeConfig, TrackerConfig, UnknownDatum, YawFrame,
};
pub use frame::{Frame, FrameError, decode_frame, encode_frame_v2};
/// The `mavlink` crate this library is built against (use its `common::MavMessage`).
pub use mavlink;
pub use stream::{StreamDecoder, StreamStats};
pub use tlog::{TlogReader, TlogRecord, TlogStats, read_tlog};
