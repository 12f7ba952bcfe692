//! Reading a recording back: the boresight messages of its `boresight.Message`
//! channels, each parsed and validated like a log line.
//!
//! A file that ends early (a recorder killed without finishing) is read up to its last
//! whole chunk and reported as such; it is not an error.

use std::collections::BTreeMap;
use std::io::Read;
use std::path::Path;

use boresight_schemas::Message;
use boresight_schemas::jsonl::parse_line;
use mcap::read::Options;

use crate::encode;

/// The 8 bytes every MCAP file starts (and a finished one ends) with.
pub const MAGIC: &[u8] = mcap::MAGIC;

/// Whether `path` starts with the MCAP magic.
pub fn is_mcap(path: &Path) -> std::io::Result<bool> {
    let mut head = [0u8; 8];
    let mut file = std::fs::File::open(path)?;
    let mut got = 0;
    while got < head.len() {
        match file.read(&mut head[got..])? {
            0 => break,
            n => got += n,
        }
    }
    Ok(got == head.len() && head[..] == *MAGIC)
}

/// Why a recording could not be read at all.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    /// The file could not be read.
    #[error("cannot read {path}")]
    Io {
        /// The path.
        path: String,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// It does not start with the MCAP magic.
    #[error("not an MCAP file (no magic)")]
    NotMcap,
    /// It starts like one but its header cannot be read.
    #[error("unreadable MCAP header")]
    Header(#[source] mcap::McapError),
    /// The mcap reader gave up on a corrupt record by panicking (caught here).
    #[error("corrupt MCAP file: the reader gave up")]
    Corrupt,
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
    /// The file has its summary and footer (the recorder finished it).
    pub finished: bool,
    /// Why reading stopped before the end of the file, for a file that was cut short.
    pub cut_short: Option<String>,
}

impl Recording {
    /// Rejected messages in all.
    pub fn rejected_count(&self) -> usize {
        self.rejected.values().sum()
    }
}

/// Reads the recording at `path`.
pub fn read_file(path: &Path) -> Result<Recording, ReadError> {
    let bytes = std::fs::read(path).map_err(|source| ReadError::Io {
        path: path.display().to_string(),
        source,
    })?;
    read_bytes(&bytes)
}

/// Reads a recording held in memory. Never panics on bad input: lengths that run past
/// the end are cut off before the mcap reader sees them, and a panic of the reader on
/// anything else corrupt is caught and reported as [`ReadError::Corrupt`].
pub fn read_bytes(bytes: &[u8]) -> Result<Recording, ReadError> {
    std::panic::catch_unwind(|| read_unguarded(bytes)).unwrap_or(Err(ReadError::Corrupt))
}

/// The length of the longest prefix of whole top-level records (opcode, u64 length,
/// body) after the magic, and why it stops short of the file if it does. A length that
/// runs past the end is where a cut (or corrupt) file ends: the mcap reader is given only
/// what precedes it (its own length check overflows on lengths near `u64::MAX`).
fn whole_records(bytes: &[u8]) -> (usize, Option<String>) {
    const OPCODE_AND_LENGTH: usize = 9;
    const FOOTER: u8 = 0x02;
    let mut at = MAGIC.len();
    while bytes.len() - at >= OPCODE_AND_LENGTH {
        let opcode = bytes[at];
        let mut length = [0u8; 8];
        length.copy_from_slice(&bytes[at + 1..at + OPCODE_AND_LENGTH]);
        let length = u64::from_le_bytes(length);
        let left = (bytes.len() - at - OPCODE_AND_LENGTH) as u64;
        if length > left {
            return (
                at,
                Some(format!(
                    "the record at byte {at} claims {length} bytes, {left} are left"
                )),
            );
        }
        // Both fit in usize: length <= left < bytes.len().
        at += OPCODE_AND_LENGTH + length as usize;
        if opcode == FOOTER {
            return (at, None);
        }
    }
    (
        at,
        Some(format!("no footer: the file ends at byte {}", bytes.len())),
    )
}

fn read_unguarded(bytes: &[u8]) -> Result<Recording, ReadError> {
    if !bytes.starts_with(MAGIC) {
        return Err(ReadError::NotMcap);
    }
    let (whole, cut) = whole_records(bytes);
    // The end magic and summary are absent from a cut file: read linearly without them.
    // Chunk CRCs are checked, so a corrupt chunk is refused before it is parsed.
    let stream = mcap::MessageStream::new_with_options(
        &bytes[..whole],
        Options::IgnoreEndMagic | Options::ValidateChunkCrcs,
    )
    .map_err(ReadError::Header)?;
    let mut out = Recording {
        finished: cut.is_none()
            && bytes.ends_with(MAGIC)
            && matches!(mcap::Summary::read(bytes), Ok(Some(_))),
        cut_short: cut,
        ..Recording::default()
    };
    for item in stream {
        let message = match item {
            Ok(m) => m,
            Err(e) => {
                out.cut_short.get_or_insert_with(|| e.to_string());
                break;
            }
        };
        let channel = &message.channel;
        let is_boresight = channel
            .schema
            .as_ref()
            .is_some_and(|s| s.name == encode::MESSAGE.name)
            && channel.message_encoding == "json";
        if !is_boresight {
            out.other_messages += 1;
            continue;
        }
        let parsed = std::str::from_utf8(&message.data)
            .map_err(|_| "not UTF-8".to_string())
            .and_then(|text| parse_line(text).map_err(|e| e.to_string()))
            .and_then(|m| match channel.metadata.get("vehicle") {
                Some(v) if v != m.vehicle().as_str() => {
                    Err(format!("a message of {} on this channel", m.vehicle()))
                }
                _ => Ok(m),
            });
        match parsed {
            Ok(m) => out.messages.push(m),
            Err(reason) => {
                *out.rejected
                    .entry(format!("{}: {reason}", channel.topic))
                    .or_default() += 1
            }
        }
    }
    Ok(out)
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
        // CRC or a parse, never by the reader panicking (caught as Corrupt).
        for k in 1..16 {
            let mut bytes = clean.clone();
            let at = clean.len() * k / 16;
            let end = (at + 32).min(bytes.len());
            for b in &mut bytes[at..end] {
                *b ^= 0x5a;
            }
            let got = read_bytes(&bytes);
            assert!(
                !matches!(got, Err(ReadError::Corrupt)),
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
