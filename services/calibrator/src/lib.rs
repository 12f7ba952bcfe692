//! The calibrator service of boresight: [`vehicle::VehicleCalibrator`] is one vehicle's
//! event loop without transports (targets, liveliness, lost targets, change detection,
//! what to persist), [`host::run`] drives any number of them over one zenoh session and
//! one iceoryx2 receiving thread, and [`persist`] keeps their state across crashes.
//! `boresight serve` and `boresight demo` are wiring around [`host::run`].
#![cfg_attr(not(test), warn(clippy::unwrap_used))]

pub mod host;
pub mod persist;
pub mod settings;
pub mod vehicle;

pub use settings::{HostConfig, InputShape, ServeConfig};
