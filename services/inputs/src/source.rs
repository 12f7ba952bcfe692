//! What every reader hands over: [`Record`]s in file order, and a [`Summary`] at the end.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use boresight_schemas::{Gimbal, GimbalYaw, Message};

/// The formats this crate reads (the caller's `--format` names, and what detection finds).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Format {
    /// PX4 ULog.
    Ulog,
    /// ArduPilot DataFlash (`.bin`).
    DataFlash,
    /// A ROS 2 bag (rosbag2 MCAP with `ros2msg` schemas, CDR).
    Ros2Bag,
    /// GPX 1.1.
    Gpx,
    /// NMEA 0183 sentences.
    Nmea,
}

impl Format {
    /// The name `--format` takes.
    pub fn name(self) -> &'static str {
        match self {
            Self::Ulog => "ulog",
            Self::DataFlash => "dataflash",
            Self::Ros2Bag => "ros2",
            Self::Gpx => "gpx",
            Self::Nmea => "nmea",
        }
    }

    /// Every format, in `--format`'s order.
    pub const ALL: [Format; 5] = [
        Self::Ulog,
        Self::DataFlash,
        Self::Ros2Bag,
        Self::Gpx,
        Self::Nmea,
    ];

    /// A `--format` name.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|f| f.name() == name)
    }

    /// Whether a file of this format holds one vehicle whose id the caller gives
    /// (`ID=PATH` or the file stem); a bag names its vehicles by namespace.
    pub fn is_single_vehicle(self) -> bool {
        !matches!(self, Self::Ros2Bag)
    }
}

/// A record the reader could not use, where it was and why.
#[derive(Clone, Debug, PartialEq)]
pub struct Bad {
    /// Byte offset of the record in the file (a line's first byte for text formats).
    pub offset: u64,
    /// Line number (1-based) for text formats.
    pub line: Option<u64>,
    /// Stable snake_case reason, for the counts (`checksum`, `truncated`, `bad_quaternion`, …).
    pub reason: &'static str,
    /// What was wrong, in words (no file name: the caller adds it).
    pub detail: String,
}

/// One item of a reader's stream.
#[derive(Clone, Debug, PartialEq)]
pub enum Record {
    /// A usable message, its stamp in GNSS time.
    Message(Message),
    /// A horizon-stabilised gimbal's sample, for [`crate::horizon::References`].
    Horizon(HorizonSample),
    /// A record that was skipped.
    Bad(Bad),
}

impl Record {
    /// GNSS time of a message or sample; `None` for a bad record.
    pub fn stamp_ns(&self) -> Option<u64> {
        match self {
            Record::Message(m) => Some(m.stamp_ns()),
            Record::Horizon(h) => Some(h.gimbal.stamp_ns),
            Record::Bad(_) => None,
        }
    }
}

/// One sample of a horizon-stabilised gimbal (docs/MAVLINK.md, "Gimbal kinds"): the
/// 3-2-1 angles of `R_cam_G`, where G is level with the carrying vehicle's heading or
/// with north as `yaw` says. `gimbal.vehicle` is the vehicle that carries the gimbal:
/// the sample becomes its reference vehicle's `gimbal` only together with that vehicle's
/// attitude, position, lever arm, camera and tracks, which may come from other files.
#[derive(Clone, Debug, PartialEq)]
pub struct HorizonSample {
    /// The carrying vehicle, the stamp (GNSS time) and the angles of `R_cam_G`.
    pub gimbal: Gimbal,
    /// The frame the yaw is measured in.
    pub yaw: GimbalYaw,
}

/// What a reader tells once it has finished (or stopped early).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Summary {
    /// Messages handed over, by log format v1 type (`"attitude"`, …).
    pub messages: BTreeMap<&'static str, u64>,
    /// Bad records by reason.
    pub bad: BTreeMap<&'static str, u64>,
    /// Records read but not needed (topics, message types), by name: information only.
    pub ignored: BTreeMap<String, u64>,
    /// One sentence each: what the file lacks and what to do, dropouts, clock notes,
    /// a non-zero distortion ignored. No file name: the caller adds it.
    pub notes: Vec<String>,
    /// Where reading stopped before the end of the file, and why (a truncated file).
    pub stopped_early: Option<String>,
    /// How the file's clock was mapped to GNSS time, in words ("GPS time_utc_usec against
    /// timestamp, 812 pairs"), for the caller's log.
    pub clock: Option<String>,
}

impl Summary {
    /// Counts one handed-over message.
    pub fn count_message(&mut self, message: &Message) {
        *self.messages.entry(message.kind().as_str()).or_default() += 1;
    }

    /// Counts one record: a horizon-stabilised gimbal's sample as a `gimbal`.
    pub fn count(&mut self, record: &Record) {
        match record {
            Record::Message(m) => self.count_message(m),
            Record::Horizon(_) => *self.messages.entry("gimbal").or_default() += 1,
            Record::Bad(b) => self.count_bad(b),
        }
    }

    /// Counts one bad record.
    pub fn count_bad(&mut self, bad: &Bad) {
        *self.bad.entry(bad.reason).or_default() += 1;
    }
}

/// Why a file could not be opened as the format asked for. Reading errors after the start
/// are [`Record::Bad`] or [`Summary::stopped_early`], never this.
#[derive(Debug, thiserror::Error)]
pub enum OpenError {
    /// The file could not be opened or read.
    #[error("cannot read {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// The file is not of this format (wrong magic, no header).
    #[error("{path} is not a {format} file: {why}")]
    NotThisFormat {
        /// The file.
        path: PathBuf,
        /// The format asked for.
        format: &'static str,
        /// What was found instead.
        why: String,
    },
    /// Its clock cannot be mapped to GNSS time.
    #[error(
        "{path}: cannot map its clock to GNSS time ({why}); give the offset with --clock-offset ID=SECONDS (GNSS time minus the file's clock)"
    )]
    NoClock {
        /// The file.
        path: PathBuf,
        /// Why (no GPS topic, no fix with a time, …).
        why: String,
    },
    /// The vehicle's settings do not allow reading the file (a gimbal with no kind, …).
    #[error("{path}: {why}")]
    Settings {
        /// The file.
        path: PathBuf,
        /// What is missing, and the config line that gives it.
        why: String,
    },
}

impl OpenError {
    /// An I/O error on `path`.
    pub fn io(path: &Path, source: std::io::Error) -> Self {
        Self::Io {
            path: path.to_path_buf(),
            source,
        }
    }
}
