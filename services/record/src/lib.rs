//! MCAP recordings of a boresight exercise, for Foxglove and for boresight itself.
//!
//! * [`encode`]: what each channel carries — Foxglove's `LocationFix` (GNSS, target
//!   fixes) and `FrameTransform` (the calibration as the pod frame's pose in the body
//!   frame), and boresight's `Calibration`, `Status` and `Message` (log format v1) as JSON.
//! * [`write`]: the file, channels added as vehicles appear, chunks closed on flush so a
//!   killed recorder leaves a readable file.
//! * [`read`]: the boresight messages of a recording, for `calibrate` and `replay`;
//!   tolerant of a file cut short.
//! * [`live`] (feature `live`, default): recording what flows on zenoh, and the own
//!   iceoryx2 streams of vehicles hosted on this machine, until told to stop.
#![cfg_attr(not(test), warn(clippy::unwrap_used))]

pub mod encode;
#[cfg(feature = "live")]
pub mod live;
pub mod read;
pub mod write;

pub use read::{Recording, is_mcap, read_bytes, read_file};
pub use write::{Recorder, Source};
