//! The `boresight` command line, as a library so that the demo, the tests and the
//! binary share one implementation of each command.
#![cfg_attr(not(test), warn(clippy::unwrap_used))]

pub mod calibrate;
pub mod config;
pub mod convert;
pub mod demo;
pub mod input;
pub mod mavlink;
pub mod persist;
pub mod replay;
pub mod router;
pub mod serve;
pub mod status;
