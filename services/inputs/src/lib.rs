//! Readers of the files a real exercise produces, each mapped to log format v1
//! (`boresight_schemas::Message`) with every stamp in GNSS time (docs/INPUTS.md):
//!
//! - [`ulog`]: PX4 ULog (`.ulg`);
//! - [`dataflash`]: ArduPilot DataFlash logs (`.bin`);
//! - [`ros2`]: ROS 2 bags (rosbag2 MCAP, CDR, decoded from the definitions in the file);
//! - [`gnss_track`]: a target's GNSS track as GPX 1.1 or NMEA 0183.
//!
//! Every reader is a streaming iterator of [`source::Record`]s in file order: a message, or
//! a bad record named by its byte offset (counted, never fatal). What the file lacks and
//! what it had in excess is said once, in its [`source::Summary`]. [`clock`] holds the
//! time-scale conversions (UTC ↔ GNSS, GPS week ↔ GNSS), [`vehicle`] what a file does not
//! carry about its vehicle (the gimbal's kind, the lever arm, the camera). No reader
//! allocates by a length the file claims before checking it against what is left.

pub mod clock;
pub mod geoid;
pub mod horizon;
pub mod merge;
pub mod source;
pub mod vehicle;

pub mod dataflash;
pub mod gnss_track;
pub mod ros2;
pub mod ulog;
