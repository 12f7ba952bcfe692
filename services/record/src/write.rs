//! Writing a recording: one MCAP file, channels added as vehicles appear.
//!
//! | topic | schema | what |
//! |---|---|---|
//! | `/<vehicle>/geo` | `foxglove.LocationFix` | the vehicle's GNSS as it flows on zenoh |
//! | `/<vehicle>/target_fix` | `foxglove.LocationFix` | the object it tracks, located (frame id: the object) |
//! | `/<vehicle>/calibration/transform` | `foxglove.FrameTransform` | `<vehicle>/body` → `<vehicle>/pod` |
//! | `/<vehicle>/calibration` | `boresight.Calibration` | the whole calibration: σ, state, counts |
//! | `/<vehicle>/status` | `boresight.Status` | its calibrator's status |
//! | `/<vehicle>/message/<kind>` | `boresight.Message` | every log format v1 message (own streams and geo): what `calibrate` and `replay` read back |
//!
//! Every message is JSON (`message_encoding` `json`, schemas `jsonschema`). `log_time` is
//! when the recorder received it, `publish_time` the message's own stamp. Chunks are LZ4
//! compressed and closed at every [`Recorder::flush`], so that a recorder killed without
//! finishing loses at most what came since.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::Path;

use boresight_schemas::{Calibration, Geo, Message, MessageKind, Status, VehicleId};
use mcap::records::{MessageHeader, Metadata};

use crate::encode::{self, EncodeError, SchemaDef};

/// The profile written in the header (none of MCAP's well-known profiles applies).
pub const PROFILE: &str = "boresight";
/// The name of the metadata record describing the recording.
pub const METADATA_NAME: &str = "boresight";

/// Which stream of a vehicle a channel carries.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Stream {
    /// `/<v>/geo`: LocationFix.
    GeoFix,
    /// `/<v>/target_fix`: LocationFix.
    TargetFix,
    /// `/<v>/calibration/transform`: FrameTransform.
    Transform,
    /// `/<v>/calibration`: boresight.Calibration.
    Calibration,
    /// `/<v>/status`: boresight.Status.
    Status,
    /// `/<v>/message/<kind>`: boresight.Message.
    Message(MessageKind),
}

impl Stream {
    /// The channel's topic for `vehicle`.
    pub fn topic(self, vehicle: &VehicleId) -> String {
        match self {
            Self::GeoFix => format!("/{vehicle}/geo"),
            Self::TargetFix => format!("/{vehicle}/target_fix"),
            Self::Transform => format!("/{vehicle}/calibration/transform"),
            Self::Calibration => format!("/{vehicle}/calibration"),
            Self::Status => format!("/{vehicle}/status"),
            Self::Message(kind) => format!("/{vehicle}/message/{}", kind.as_str()),
        }
    }

    fn schema(self) -> SchemaDef {
        match self {
            Self::GeoFix | Self::TargetFix => encode::LOCATION_FIX,
            Self::Transform => encode::FRAME_TRANSFORM,
            Self::Calibration => encode::CALIBRATION,
            Self::Status => encode::STATUS,
            Self::Message(_) => encode::MESSAGE,
        }
    }
}

/// Where a message came from (channel metadata `source`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Source {
    /// A vehicle's own iceoryx2 streams on this machine.
    Iceoryx2,
    /// zenoh.
    Zenoh,
    /// A log converted offline.
    Log,
}

impl Source {
    fn as_str(self) -> &'static str {
        match self {
            Self::Iceoryx2 => "iceoryx2",
            Self::Zenoh => "zenoh",
            Self::Log => "log",
        }
    }
}

/// Why a recording could not be created.
#[derive(Debug, thiserror::Error)]
pub enum CreateError {
    /// The file could not be created.
    #[error("cannot create {path}")]
    File {
        /// The path.
        path: String,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// The MCAP header, schemas or metadata could not be written.
    #[error("cannot start the MCAP file")]
    Mcap(#[source] mcap::McapError),
}

/// Why a message could not be recorded.
#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    /// It does not render as JSON.
    #[error("cannot encode for {topic}")]
    Encode {
        /// The channel.
        topic: String,
        /// Why.
        #[source]
        source: EncodeError,
    },
    /// The MCAP writer failed (I/O).
    #[error("cannot write to {topic}")]
    Mcap {
        /// The channel.
        topic: String,
        /// The writer's error.
        #[source]
        source: mcap::McapError,
    },
}

/// Why a chunk could not be closed and flushed.
#[derive(Debug, thiserror::Error)]
#[error("cannot flush the MCAP file")]
pub struct FlushError(#[source] mcap::McapError);

/// Why the summary and index could not be written.
#[derive(Debug, thiserror::Error)]
pub enum FinishError {
    /// The writer could not write the summary, index or footer.
    #[error("cannot finish the MCAP file (summary, index, footer)")]
    Mcap(#[source] mcap::McapError),
    /// The finished file could not be flushed to disk.
    #[error("cannot flush the finished MCAP file to disk")]
    Io(#[source] std::io::Error),
}

/// What a recording holds, per channel topic.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Counts {
    /// Messages per topic.
    pub per_topic: BTreeMap<String, u64>,
}

impl Counts {
    /// Messages in all.
    pub fn total(&self) -> u64 {
        self.per_topic.values().sum()
    }
}

/// An MCAP recording being written.
pub struct Recorder<W: Write + Seek = BufWriter<File>> {
    writer: mcap::Writer<W>,
    schema_ids: HashMap<&'static str, u16>,
    channels: HashMap<(VehicleId, Stream), (u16, String)>,
    sequence: u32,
    counts: Counts,
}

impl Recorder<BufWriter<File>> {
    /// Creates (truncates) `path` and writes the header and the recording's metadata
    /// (`entries`, e.g. the zenoh root).
    pub fn create(path: &Path, entries: BTreeMap<String, String>) -> Result<Self, CreateError> {
        let file = File::create(path).map_err(|source| CreateError::File {
            path: path.display().to_string(),
            source,
        })?;
        Self::new(BufWriter::new(file), entries)
    }
}

impl Recorder<BufWriter<File>> {
    /// Finishes the recording (see [`Recorder::finish`]) and flushes the file to disk.
    pub fn finish_file(self) -> Result<Counts, FinishError> {
        let (counts, mut sink) = self.finish()?;
        sink.flush().map_err(FinishError::Io)?;
        sink.get_ref().sync_all().map_err(FinishError::Io)?;
        Ok(counts)
    }
}

impl<W: Write + Seek> Recorder<W> {
    /// Starts a recording on `sink`.
    pub fn new(sink: W, entries: BTreeMap<String, String>) -> Result<Self, CreateError> {
        let mut writer = mcap::WriteOptions::new()
            .profile(PROFILE)
            .library(concat!("boresight-record ", env!("CARGO_PKG_VERSION")))
            .compression(Some(mcap::Compression::Lz4))
            .create(sink)
            .map_err(CreateError::Mcap)?;
        let mut schema_ids = HashMap::new();
        for schema in encode::SCHEMAS {
            let id = writer
                .add_schema(schema.name, "jsonschema", schema.text.as_bytes())
                .map_err(CreateError::Mcap)?;
            schema_ids.insert(schema.name, id);
        }
        let mut metadata = entries;
        metadata.insert(
            "log_format".into(),
            "boresight.Message is log format v1 (docs/LOG-FORMAT.md)".into(),
        );
        writer
            .write_metadata(&Metadata {
                name: METADATA_NAME.into(),
                metadata,
            })
            .map_err(CreateError::Mcap)?;
        Ok(Self {
            writer,
            schema_ids,
            channels: HashMap::new(),
            sequence: 0,
            counts: Counts::default(),
        })
    }

    fn channel(
        &mut self,
        vehicle: &VehicleId,
        stream: Stream,
        source: Source,
    ) -> Result<(u16, String), WriteError> {
        if let Some(found) = self.channels.get(&(vehicle.clone(), stream)) {
            return Ok(found.clone());
        }
        let topic = stream.topic(vehicle);
        let schema = stream.schema();
        let schema_id = self.schema_ids.get(schema.name).copied().unwrap_or(0);
        let mut metadata = BTreeMap::new();
        metadata.insert("vehicle".to_string(), vehicle.to_string());
        metadata.insert("source".to_string(), source.as_str().to_string());
        if let Stream::Message(kind) = stream {
            metadata.insert("kind".to_string(), kind.as_str().to_string());
        }
        let id = self
            .writer
            .add_channel(schema_id, &topic, "json", &metadata)
            .map_err(|source| WriteError::Mcap {
                topic: topic.clone(),
                source,
            })?;
        self.channels
            .insert((vehicle.clone(), stream), (id, topic.clone()));
        Ok((id, topic))
    }

    fn put(
        &mut self,
        vehicle: &VehicleId,
        stream: Stream,
        source: Source,
        log_time_ns: u64,
        publish_time_ns: u64,
        data: Result<Vec<u8>, EncodeError>,
    ) -> Result<(), WriteError> {
        let (channel_id, topic) = self.channel(vehicle, stream, source)?;
        let data = data.map_err(|source| WriteError::Encode {
            topic: topic.clone(),
            source,
        })?;
        self.sequence = self.sequence.wrapping_add(1);
        self.writer
            .write_to_known_channel(
                &MessageHeader {
                    channel_id,
                    sequence: self.sequence,
                    log_time: log_time_ns,
                    publish_time: publish_time_ns,
                },
                &data,
            )
            .map_err(|source| WriteError::Mcap {
                topic: topic.clone(),
                source,
            })?;
        *self.counts.per_topic.entry(topic).or_default() += 1;
        Ok(())
    }

    /// Records a boresight message on `/<vehicle>/message/<kind>`.
    pub fn message(
        &mut self,
        message: &Message,
        source: Source,
        log_time_ns: u64,
    ) -> Result<(), WriteError> {
        let data = encode::message(message);
        self.put(
            message.vehicle(),
            Stream::Message(message.kind()),
            source,
            log_time_ns,
            message.stamp_ns(),
            data,
        )
    }

    /// Records a vehicle's GNSS as `foxglove.LocationFix` on `/<vehicle>/geo`.
    pub fn geo_fix(
        &mut self,
        geo: &Geo,
        source: Source,
        log_time_ns: u64,
    ) -> Result<(), WriteError> {
        let data = encode::location_fix(geo, geo.vehicle.as_str())
            .and_then(|v| encode::to_bytes("a fix", &v));
        self.put(
            &geo.vehicle,
            Stream::GeoFix,
            source,
            log_time_ns,
            geo.stamp_ns,
            data,
        )
    }

    /// Records the located object `fix` (its vehicle is the object) that `by` tracks, as
    /// `foxglove.LocationFix` on `/<by>/target_fix`.
    pub fn target_fix(
        &mut self,
        by: &VehicleId,
        fix: &Geo,
        log_time_ns: u64,
    ) -> Result<(), WriteError> {
        let data = encode::location_fix(fix, fix.vehicle.as_str())
            .and_then(|v| encode::to_bytes("a target fix", &v));
        self.put(
            by,
            Stream::TargetFix,
            Source::Zenoh,
            log_time_ns,
            fix.stamp_ns,
            data,
        )
    }

    /// Records a calibration: the `FrameTransform` and the whole `boresight.Calibration`.
    pub fn calibration(
        &mut self,
        calibration: &Calibration,
        log_time_ns: u64,
    ) -> Result<(), WriteError> {
        let v = &calibration.vehicle;
        let transform =
            encode::frame_transform(calibration).and_then(|v| encode::to_bytes("a transform", &v));
        self.put(
            v,
            Stream::Transform,
            Source::Zenoh,
            log_time_ns,
            calibration.stamp_ns,
            transform,
        )?;
        let whole = encode::calibration(calibration);
        self.put(
            v,
            Stream::Calibration,
            Source::Zenoh,
            log_time_ns,
            calibration.stamp_ns,
            whole,
        )
    }

    /// Records a calibrator's status.
    pub fn status(&mut self, status: &Status, log_time_ns: u64) -> Result<(), WriteError> {
        let data = encode::status(status);
        self.put(
            &status.vehicle,
            Stream::Status,
            Source::Zenoh,
            log_time_ns,
            status.stamp_ns,
            data,
        )
    }

    /// Closes the current chunk and flushes it to the file: a reader of a file cut after
    /// this point gets everything written so far.
    pub fn flush(&mut self) -> Result<(), FlushError> {
        self.writer.flush().map_err(FlushError)
    }

    /// What has been recorded so far.
    pub fn counts(&self) -> &Counts {
        &self.counts
    }

    /// Writes the summary (schemas, channels, statistics, chunk index) and the footer;
    /// returns the counts and the sink.
    pub fn finish(mut self) -> Result<(Counts, W), FinishError> {
        self.writer.finish().map_err(FinishError::Mcap)?;
        let counts = std::mem::take(&mut self.counts);
        Ok((counts, self.writer.into_inner()))
    }
}
