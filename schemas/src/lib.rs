//! Every boresight message type, owned in one place.
//!
//! * [`Message`] and its variants are the observations a vehicle publishes and the
//!   geocoordinates a cooperative target broadcasts. Every field carries its unit and
//!   frame in its name and its doc; frames and Euler conventions are those of
//!   `MODEL.md` (aerospace 3-2-1, `R_child_parent`).
//! * [`wire`] is the one binary codec: postcard inside a versioned [`wire::Envelope`],
//!   trailing bytes rejected.
//! * [`jsonl`] is the log format v1 (JSON Lines) rendering of the same types.
//! * [`validate`] checks physical sanity (finite numbers, latitude range, positive
//!   focal length, ...) and returns a typed [`ValidationError`].
#![cfg_attr(not(test), warn(clippy::unwrap_used))]

pub mod ascii;
mod calibration;
pub mod fate;
mod gimbal;
mod id;
pub mod jsonl;
mod messages;
mod point;
pub mod settings;
#[cfg(feature = "shm")]
pub mod shm;
mod state;
pub mod validate;
pub mod wire;

pub use calibration::{
    Calibration, StateWriteError, StateWriteErrorKind, Status, TargetCount, TimeOffsets,
};
pub use gimbal::{GimbalKind, GimbalYaw, YawFrame, device_flags};
pub use id::{VehicleId, VehicleIdError};
pub use messages::{Attitude, Camera, Geo, Gimbal, Message, MessageKind, Mount, Track};
pub use point::{PointReply, PointRequest};
pub use state::{CalibrationState, target_lost};
pub use validate::ValidationError;
