//! Reading a recording back: the boresight messages of its `boresight.Message`
//! channels, each parsed and validated like a log line.
//!
//! The file is streamed ([`Messages`]): memory holds one record (or one decompressed
//! chunk) at a time, never the file. Every length the file claims is checked before
//! anything is allocated for it: a record or chunk over [`RECORD_LIMIT`] is refused, and
//! the strings and maps inside a record must fit in it (the mcap crate allocates a
//! string's claimed length before reading it).
//!
//! A file that ends early (a recorder killed without finishing) is read up to its last
//! whole chunk and reported as such; it is not an error.
//!
//! # Examples
//!
//! ```
//! use boresight_record::read::{MAGIC, read_bytes};
//!
//! // The magic and nothing else: a recording cut off before its header.
//! let got = read_bytes(MAGIC).unwrap();
//! assert!(got.messages.is_empty() && !got.finished);
//! assert!(got.cut_short.is_some());
//! ```

use std::collections::{BTreeMap, HashMap};
use std::io::Read;
use std::path::Path;

use boresight_schemas::Message;
use boresight_schemas::jsonl::parse_line;
use mcap::records::{Record, op};
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};

use crate::encode;

/// The 8 bytes every MCAP file starts (and a finished one ends) with.
pub const MAGIC: &[u8] = mcap::MAGIC;

/// The largest record, and the largest chunk compressed or decompressed, that is read
/// (64 MiB: boresight's own chunks are a few hundred kB, other tools' a few MB). A larger
/// claim ends the reading there, with the reason.
pub const RECORD_LIMIT: usize = 64 << 20;

/// Bytes asked of the file at a time, at most: the reader's need is a record's claimed
/// length, which is not believed until the bytes are there (a 33-byte file claiming a
/// 60 MiB record must not cost a 60 MiB buffer). Reads start at 4 KiB and double.
const READ_SIZE: usize = 64 << 10;

/// Whether `path` starts with the MCAP magic.
pub fn is_mcap(path: &Path) -> std::io::Result<bool> {
    let mut head = [0u8; 8];
    let file = std::fs::File::open(path)?;
    let got = read_full(file, &mut head)?;
    Ok(got == head.len() && head[..] == *MAGIC)
}

/// Reads until `buf` is full or the source ends; how much was read.
fn read_full(mut source: impl Read, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut got = 0;
    while got < buf.len() {
        match source.read(&mut buf[got..]) {
            Ok(0) => break,
            Ok(n) => got += n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(got)
}

/// Why a recording could not be read at all.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    /// The file could not be opened or read.
    #[error("cannot read {path}")]
    Io {
        /// The path (empty for an in-memory or other source).
        path: String,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// It does not start with the MCAP magic.
    #[error("not an MCAP file (no magic)")]
    NotMcap,
}

/// What a recording gave.
#[derive(Debug, Default)]
pub struct Recording {
    /// The usable boresight messages, in file order.
    pub messages: Vec<Message>,
    /// Messages of `boresight.Message` channels that did not parse or validate, by
    /// reason (with the channel's topic).
    pub rejected: BTreeMap<String, usize>,
    /// Messages on other channels (the Foxglove views, calibrations, status).
    pub other_messages: u64,
    /// The file has its footer and end magic (the recorder finished it).
    pub finished: bool,
    /// Why reading stopped before the end of the file, for a file that was cut short
    /// or is corrupt from some point on.
    pub cut_short: Option<String>,
}

impl Recording {
    /// Rejected messages in all.
    pub fn rejected_count(&self) -> usize {
        self.rejected.values().sum()
    }
}

/// Reads the recording at `path` (streamed; the messages are kept).
pub fn read_file(path: &Path) -> Result<Recording, ReadError> {
    let named = |e: ReadError| match e {
        ReadError::Io { source, .. } => ReadError::Io {
            path: path.display().to_string(),
            source,
        },
        other => other,
    };
    let file = std::fs::File::open(path).map_err(|source| {
        named(ReadError::Io {
            path: String::new(),
            source,
        })
    })?;
    Messages::new(std::io::BufReader::new(file))
        .and_then(collect)
        .map_err(named)
}

/// Reads a recording held in memory. Never panics on bad input: lengths are checked
/// before anything is allocated for them, and a panic of the mcap reader on anything
/// else corrupt ends the reading there, said in `cut_short`.
pub fn read_bytes(bytes: &[u8]) -> Result<Recording, ReadError> {
    Messages::new(bytes).and_then(collect)
}

fn collect<R: Read>(mut messages: Messages<R>) -> Result<Recording, ReadError> {
    let mut got = Vec::new();
    for m in messages.by_ref() {
        got.push(m?);
    }
    let mut out = messages.into_summary();
    out.messages = got;
    Ok(out)
}

/// What a channel's messages are, from its channel and schema records.
struct Channel {
    topic: String,
    /// A `boresight.Message` channel in JSON.
    boresight: bool,
    /// The vehicle its metadata names: every message on it must be that vehicle's.
    vehicle: Option<String>,
}

/// The boresight messages of a recording, one at a time, as the file is read. The
/// counts of what was refused or skipped are in [`Messages::into_summary`] at the end.
/// An I/O error ends the iteration with that error; a corrupt or cut file ends it
/// quietly, with the reason in the summary's `cut_short`.
pub struct Messages<R: Read> {
    source: R,
    reader: LinearReader,
    schemas: HashMap<u16, bool>,
    channels: HashMap<u16, Channel>,
    /// Bytes handed to the reader so far (where a cut or corruption is).
    read_bytes: u64,
    /// The size of the next read of the file.
    read_size: usize,
    summary: Recording,
    saw_footer: bool,
    done: bool,
}

impl<R: Read> Messages<R> {
    /// Starts reading `source`, which must begin with the MCAP magic.
    pub fn new(mut source: R) -> Result<Self, ReadError> {
        let mut head = [0u8; 8];
        let got = read_full(&mut source, &mut head).map_err(|source| ReadError::Io {
            path: String::new(),
            source,
        })?;
        if got < head.len() || head[..] != *MAGIC {
            return Err(ReadError::NotMcap);
        }
        let options = LinearReaderOptions::default()
            .with_skip_start_magic(true)
            .with_prevalidate_chunk_crcs(true)
            .with_record_length_limit(RECORD_LIMIT);
        Ok(Self {
            source,
            reader: LinearReader::new_with_options(options),
            schemas: HashMap::new(),
            channels: HashMap::new(),
            read_bytes: head.len() as u64,
            read_size: 4 << 10,
            summary: Recording::default(),
            saw_footer: false,
            done: false,
        })
    }

    /// What was refused, skipped and how the file ended (its `messages` empty: they were
    /// given out one by one).
    pub fn into_summary(self) -> Recording {
        self.summary
    }

    fn stop(&mut self, why: String) {
        self.done = true;
        self.summary.cut_short.get_or_insert(why);
    }

    /// The next event of the file, made into a message, a skip, or the end.
    fn step(&mut self) -> Step {
        let event = match self.reader.next_event() {
            None => {
                self.summary.finished = self.saw_footer;
                return Step::End;
            }
            Some(Err(mcap::McapError::UnexpectedEof)) => {
                return Step::Cut(if self.saw_footer {
                    format!(
                        "the file ends at byte {} after its footer, without the end magic",
                        self.read_bytes
                    )
                } else {
                    format!(
                        "no footer: the file ends at byte {} (the recorder did not finish)",
                        self.read_bytes
                    )
                });
            }
            Some(Err(e)) => {
                return Step::Cut(format!("{e} (at or before byte {})", self.read_bytes));
            }
            Some(Ok(event)) => event,
        };
        match event {
            LinearReadEvent::ReadRequest(_need) => {
                let buf = self.reader.insert(self.read_size);
                self.read_size = (self.read_size * 2).min(READ_SIZE);
                match read_some(&mut self.source, buf) {
                    Ok(n) => {
                        self.reader.notify_read(n);
                        self.read_bytes += n as u64;
                        Step::Skip
                    }
                    Err(e) => {
                        self.reader.notify_read(0);
                        Step::Io(e)
                    }
                }
            }
            LinearReadEvent::Record { opcode, data } => {
                if let Err(field) = fields_fit(opcode, data) {
                    return Step::Cut(format!(
                        "a record (opcode {opcode:#04x}) whose {field} runs past its end \
                         (at or before byte {})",
                        self.read_bytes
                    ));
                }
                let record = match opcode {
                    op::SCHEMA | op::CHANNEL | op::MESSAGE => mcap::parse_record(opcode, data),
                    op::FOOTER => {
                        self.saw_footer = true;
                        return Step::Skip;
                    }
                    // Headers, indexes, statistics, attachments, metadata: nothing a
                    // calibration needs, so never parsed.
                    _ => return Step::Skip,
                };
                match record {
                    Ok(Record::Schema { header, .. }) => {
                        self.schemas
                            .insert(header.id, header.name == encode::MESSAGE.name);
                        Step::Skip
                    }
                    Ok(Record::Channel(c)) => {
                        let boresight = self.schemas.get(&c.schema_id).copied().unwrap_or(false)
                            && c.message_encoding == "json";
                        let channel = Channel {
                            vehicle: c.metadata.get("vehicle").cloned(),
                            topic: c.topic,
                            boresight,
                        };
                        self.channels.insert(c.id, channel);
                        Step::Skip
                    }
                    Ok(Record::Message { header, data }) => {
                        match self.channels.get(&header.channel_id) {
                            None => {
                                *self
                                    .summary
                                    .rejected
                                    .entry(format!("channel {}: never declared", header.channel_id))
                                    .or_default() += 1;
                                Step::Skip
                            }
                            Some(channel) if !channel.boresight => {
                                self.summary.other_messages += 1;
                                Step::Skip
                            }
                            Some(channel) => match parse_message(channel, &data) {
                                Ok(m) => Step::Message(Box::new(m)),
                                Err(reason) => {
                                    *self
                                        .summary
                                        .rejected
                                        .entry(format!("{}: {reason}", channel.topic))
                                        .or_default() += 1;
                                    Step::Skip
                                }
                            },
                        }
                    }
                    Ok(_) => Step::Skip,
                    Err(e) => Step::Cut(format!(
                        "an unreadable record (opcode {opcode:#04x}: {e}) at or before byte {}",
                        self.read_bytes
                    )),
                }
            }
        }
    }
}

/// What one step of the reader gave.
enum Step {
    Message(Box<Message>),
    Skip,
    Cut(String),
    Io(std::io::Error),
    End,
}

impl<R: Read> Iterator for Messages<R> {
    type Item = Result<Message, ReadError>;

    fn next(&mut self) -> Option<Self::Item> {
        while !self.done {
            // A panic of the mcap crate on a corrupt record is that file's end, not ours.
            let step = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| self.step()))
                .unwrap_or(Step::Cut("corrupt MCAP file: the reader gave up".into()));
            match step {
                Step::Message(m) => return Some(Ok(*m)),
                Step::Skip => {}
                Step::Cut(why) => self.stop(why),
                Step::End => self.done = true,
                Step::Io(source) => {
                    self.done = true;
                    return Some(Err(ReadError::Io {
                        path: String::new(),
                        source,
                    }));
                }
            }
        }
        None
    }
}

fn read_some(source: &mut impl Read, buf: &mut [u8]) -> std::io::Result<usize> {
    loop {
        match source.read(buf) {
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            other => return other,
        }
    }
}

fn parse_message(channel: &Channel, data: &[u8]) -> Result<Message, String> {
    let text = std::str::from_utf8(data).map_err(|_| "not UTF-8".to_string())?;
    let m = parse_line(text).map_err(|e| e.to_string())?;
    match &channel.vehicle {
        Some(v) if v != m.vehicle().as_str() => {
            Err(format!("a message of {} on this channel", m.vehicle()))
        }
        _ => Ok(m),
    }
}

/// Checks that every length-prefixed field of a record that is parsed (schema,
/// channel) fits inside the record; the name of the first that does not.
fn fields_fit(opcode: u8, body: &[u8]) -> Result<(), &'static str> {
    let mut f = Fields(body);
    match opcode {
        op::SCHEMA => {
            f.skip(2).ok_or("id")?;
            f.string().ok_or("name")?;
            f.string().ok_or("encoding")?;
            f.bytes_u32().ok_or("data")?;
        }
        op::CHANNEL => {
            f.skip(4).ok_or("ids")?;
            f.string().ok_or("topic")?;
            f.string().ok_or("message encoding")?;
            f.string_map().ok_or("metadata")?;
        }
        _ => {}
    }
    Ok(())
}

/// The unread rest of a record's body.
struct Fields<'a>(&'a [u8]);

impl Fields<'_> {
    fn skip(&mut self, n: usize) -> Option<()> {
        self.0 = self.0.get(n..)?;
        Some(())
    }

    fn u32(&mut self) -> Option<usize> {
        let (len, rest) = self.0.split_first_chunk::<4>()?;
        self.0 = rest;
        usize::try_from(u32::from_le_bytes(*len)).ok()
    }

    fn bytes_u32(&mut self) -> Option<()> {
        let len = self.u32()?;
        self.skip(len)
    }

    fn string(&mut self) -> Option<()> {
        self.bytes_u32()
    }

    /// A map of strings: its byte length, then key and value strings inside it.
    fn string_map(&mut self) -> Option<()> {
        let len = self.u32()?;
        let mut inside = Fields(self.0.get(..len)?);
        self.skip(len)?;
        while !inside.0.is_empty() {
            inside.string()?;
            inside.string()?;
        }
        Some(())
    }
}

#[cfg(test)]
mod tests {
    use std::io::Cursor;

    use boresight_schemas::{Attitude, Calibration, Geo, Track, VehicleId};

    use super::*;
    use crate::write::{Recorder, Source};

    fn id(s: &str) -> VehicleId {
        VehicleId::new(s).unwrap()
    }

    fn flight(n: u64) -> Vec<Message> {
        let mut out = Vec::new();
        for k in 0..n {
            let t = 1_780_000_000_000_000_000 + k * 10_000_000;
            out.push(Message::Attitude(Attitude {
                vehicle: id("uav-1"),
                stamp_ns: t,
                yaw_rad: 0.001 * k as f64,
                pitch_rad: 0.02,
                roll_rad: -0.01,
            }));
            out.push(Message::Geo(Geo {
                vehicle: id("ugv-1"),
                stamp_ns: t,
                lat_deg: 31.46 + 1e-6 * k as f64,
                lon_deg: 104.68,
                alt_m: 480.0,
                vel_ned_mps: None,
                h_acc_m: Some(0.3),
                v_acc_m: None,
            }));
            out.push(Message::Track(Track {
                vehicle: id("uav-1"),
                stamp_ns: t,
                target: id("ugv-1"),
                pixel: [960.0, 540.0 + k as f64],
            }));
        }
        out
    }

    fn calibration() -> Calibration {
        Calibration {
            vehicle: id("uav-1"),
            stamp_ns: 1_780_000_001_000_000_000,
            pod_from_body_wxyz: [1.0, 0.0, 0.0, 0.0],
            yaw_rad: 0.0,
            pitch_rad: 0.0,
            roll_rad: 0.0,
            sigma_rad: [1e-3; 3],
            observable: true,
            held_axis_body: None,
            converged: false,
            change_detected: false,
            observations_used: 3,
            observations_rejected: 0,
            statistical_yaw_rad: 0.0,
            statistical_pitch_rad: 0.0,
            suspect_targets: Vec::new(),
            time_offsets_s: None,
            targets: vec![],
        }
    }

    /// The messages as a log line gives them back (serde_json's float parsing may differ
    /// from the written value in the last bit, as it does for a JSONL log).
    fn round_trip(messages: &[Message]) -> Vec<Message> {
        messages
            .iter()
            .map(|m| parse_line(&boresight_schemas::jsonl::to_line(m).unwrap()).unwrap())
            .collect()
    }

    fn record(messages: &[Message]) -> Recorder<Cursor<Vec<u8>>> {
        let mut r = Recorder::new(Cursor::new(Vec::new()), BTreeMap::new()).unwrap();
        for m in messages {
            r.message(m, Source::Log, m.stamp_ns()).unwrap();
            if let Message::Geo(g) = m {
                r.geo_fix(g, Source::Zenoh, g.stamp_ns).unwrap();
            }
        }
        r.calibration(&calibration(), 1).unwrap();
        r
    }

    #[test]
    fn a_finished_recording_gives_back_every_message() {
        let messages = flight(50);
        let (counts, sink) = record(&messages).finish().unwrap();
        let bytes = sink.into_inner();
        assert_eq!(&bytes[..8], MAGIC);
        assert_eq!(&bytes[bytes.len() - 8..], MAGIC);
        let got = read_bytes(&bytes).unwrap();
        assert!(got.finished && got.cut_short.is_none(), "{got:?}");
        assert_eq!(got.messages, round_trip(&messages));
        assert_eq!(got.rejected_count(), 0);
        // 50 LocationFix views, one transform and one calibration.
        assert_eq!(got.other_messages, 52);
        assert_eq!(counts.per_topic["/uav-1/message/track"], 50);
        assert_eq!(counts.per_topic["/ugv-1/geo"], 50);
        assert_eq!(counts.per_topic["/uav-1/calibration/transform"], 1);
        assert_eq!(counts.total(), 50 * 4 + 2);
        // The summary's statistics agree.
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        assert_eq!(summary.stats.unwrap().message_count, counts.total());
        assert_eq!(summary.channels.len(), counts.per_topic.len());
    }

    #[test]
    fn a_recording_cut_short_gives_what_was_flushed() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("cut.mcap");
        let messages = flight(40);
        let mut r = Recorder::create(&path, BTreeMap::new()).unwrap();
        for m in &messages[..60] {
            r.message(m, Source::Log, m.stamp_ns()).unwrap();
        }
        r.flush().unwrap();
        // What a recorder killed now leaves on disk.
        let after_flush = std::fs::read(&path).unwrap();
        for m in &messages[60..] {
            r.message(m, Source::Log, m.stamp_ns()).unwrap();
        }
        let mid_chunk = std::fs::read(&path).unwrap();
        let got = read_bytes(&after_flush).unwrap();
        assert!(!got.finished);
        assert_eq!(got.messages, round_trip(&messages[..60]));
        // A chunk still being written is lost, not what came before it; and a file cut
        // anywhere reads as a prefix of what was written.
        let got = read_bytes(&mid_chunk).unwrap();
        assert!(got.messages.len() >= 60, "{}", got.messages.len());
        for cut in [after_flush.len() - 3, after_flush.len() / 2, 9] {
            let got = read_bytes(&after_flush[..cut]).unwrap();
            assert!(!got.finished && got.cut_short.is_some());
            let n = got.messages.len();
            assert_eq!(got.messages, round_trip(&messages[..n]), "cut at {cut}");
        }
        r.finish_file().unwrap();
        let got = read_file(&path).unwrap();
        assert!(got.finished && got.cut_short.is_none());
        assert_eq!(got.messages, round_trip(&messages));
    }

    #[test]
    fn garbage_is_an_error_or_an_early_end_never_a_panic() {
        assert!(matches!(
            read_bytes(b"not an mcap"),
            Err(ReadError::NotMcap)
        ));
        assert!(read_bytes(b"").is_err());
        let mut bytes = MAGIC.to_vec();
        bytes.extend_from_slice(&[0xff; 64]);
        let got = read_bytes(&bytes).unwrap();
        assert!(got.messages.is_empty() && !got.finished && got.cut_short.is_some());
        let (_, sink) = record(&flight(20)).finish().unwrap();
        let clean = sink.into_inner();
        // Flip 32 bytes at each sixteenth of the file in turn: refused by a length, a chunk
        // CRC or a parse, never by the reader panicking (caught, and said so).
        for k in 1..16 {
            let mut bytes = clean.clone();
            let at = clean.len() * k / 16;
            let end = (at + 32).min(bytes.len());
            for b in &mut bytes[at..end] {
                *b ^= 0x5a;
            }
            let got = read_bytes(&bytes);
            let got = got.unwrap();
            assert!(
                !got.cut_short.as_deref().unwrap_or("").contains("gave up"),
                "flip at {at}: {got:?}"
            );
        }
    }

    #[test]
    fn a_bad_message_is_counted_not_believed() {
        // Written by hand, as another tool might: a foreign vehicle on uav-1's channel,
        // text that is not a log line, an invalid fix, then one good message.
        let mut w = mcap::WriteOptions::new()
            .compression(None)
            .create(Cursor::new(Vec::new()))
            .unwrap();
        let schema = w
            .add_schema(
                encode::MESSAGE.name,
                "jsonschema",
                encode::MESSAGE.text.as_bytes(),
            )
            .unwrap();
        let metadata = BTreeMap::from([("vehicle".to_string(), "uav-1".to_string())]);
        let channel = w
            .add_channel(schema, "/uav-1/message/attitude", "json", &metadata)
            .unwrap();
        let good = &flight(1)[0];
        let good_line = boresight_schemas::jsonl::to_line(good).unwrap();
        let payloads = [
            good_line.replace("uav-1", "uav-2"),
            "not json".to_string(),
            r#"{"type":"geo","vehicle":"uav-1","stamp_ns":1,"lat_deg":91.0,"lon_deg":0.0,"alt_m":0.0}"#
                .to_string(),
            good_line,
        ];
        for (k, p) in payloads.iter().enumerate() {
            let header = mcap::records::MessageHeader {
                channel_id: channel,
                sequence: k as u32,
                log_time: k as u64,
                publish_time: k as u64,
            };
            w.write_to_known_channel(&header, p.as_bytes()).unwrap();
        }
        w.finish().unwrap();
        let bytes = w.into_inner().into_inner();
        let got = read_bytes(&bytes).unwrap();
        assert_eq!(got.messages, round_trip(std::slice::from_ref(good)));
        assert_eq!(got.rejected_count(), 3, "{:?}", got.rejected);
        assert!(got.rejected.keys().any(|k| k.contains("uav-2")));
    }

    #[test]
    fn magic_is_detected_from_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("x.log");
        std::fs::write(&path, b"{\"type\":\"geo\"}\n").unwrap();
        assert!(!is_mcap(&path).unwrap());
        let (_, sink) = record(&flight(2)).finish().unwrap();
        std::fs::write(&path, sink.into_inner()).unwrap();
        assert!(is_mcap(&path).unwrap());
        std::fs::write(&path, &MAGIC[..4]).unwrap();
        assert!(!is_mcap(&path).unwrap());
    }
}
