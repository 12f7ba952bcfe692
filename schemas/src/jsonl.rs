//! Log format v1: JSON Lines, one [`Message`] per line, `"type"` naming the variant.
//!
//! See `docs/LOG-FORMAT.md`. Reading is line by line and never stops at a bad line: each
//! failure is returned with its 1-based line number so the caller can report it, count it
//! and go on. [`LogReader`] streams a log through one reused buffer, caps a line's length
//! ([`MAX_LINE_BYTES`]: a longer line is skipped without being held) and accepts a UTF-8
//! byte-order mark at the start of the file.

use std::io::{BufRead, Read};

use serde::de::{self, MapAccess, Visitor};
use serde::{Deserialize, Deserializer, Serialize};

use crate::{Attitude, Camera, Geo, Gimbal, Message, Mount, Track, ValidationError};

mod scan;

/// Longest line read, bytes without its newline (1 MiB; a log line is a few hundred bytes).
/// A longer one is rejected as [`LineError::TooLong`] and skipped to its end unread, so a
/// file without newlines costs this much memory, not its size.
pub const MAX_LINE_BYTES: usize = 1 << 20;

/// The UTF-8 byte-order mark some editors put at the start of a text file.
const UTF8_BOM: &[u8] = b"\xEF\xBB\xBF";

/// The JSON shape of a line: internally tagged by `"type"`. Kept private so that the
/// postcard wire (which cannot carry internal tags) and the log share one set of structs.
#[derive(Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "lowercase")]
enum Line {
    Camera(Camera),
    Mount(Mount),
    Attitude(Attitude),
    Gimbal(Gimbal),
    Geo(Geo),
    Track(Track),
}

/// The `"type"` values.
#[derive(Deserialize)]
#[serde(rename_all = "lowercase")]
enum Kind {
    Camera,
    Mount,
    Attitude,
    Gimbal,
    Geo,
    Track,
}

/// A line parsed without serde's buffering of internally tagged enums: when `"type"` is
/// the first key (as [`to_line`] and every writer here put it), the rest of the object is
/// read straight into the variant's struct. Any other key order goes the general way (the
/// object buffered, then [`Line`]), with the same result.
struct FastLine(Line);

impl<'de> Deserialize<'de> for FastLine {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        deserializer.deserialize_map(FastLineVisitor)
    }
}

struct FastLineVisitor;

/// The first key of a line: `"type"` or another (kept for the general way).
enum FirstKey {
    Type,
    Other(String),
}

impl<'de> Deserialize<'de> for FirstKey {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct KeyVisitor;
        impl Visitor<'_> for KeyVisitor {
            type Value = FirstKey;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a field name")
            }
            fn visit_str<E: de::Error>(self, v: &str) -> Result<FirstKey, E> {
                Ok(if v == "type" {
                    FirstKey::Type
                } else {
                    FirstKey::Other(v.to_owned())
                })
            }
        }
        deserializer.deserialize_identifier(KeyVisitor)
    }
}

impl<'de> Visitor<'de> for FastLineVisitor {
    type Value = FastLine;

    fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str("a JSON object with a \"type\"")
    }

    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<FastLine, A::Error> {
        use serde::de::value::MapAccessDeserializer;
        let rest = |map| MapAccessDeserializer::new(map);
        match map.next_key::<FirstKey>()? {
            Some(FirstKey::Type) => {
                let line = match map.next_value::<Kind>()? {
                    Kind::Camera => Line::Camera(Camera::deserialize(rest(map))?),
                    Kind::Mount => Line::Mount(Mount::deserialize(rest(map))?),
                    Kind::Attitude => Line::Attitude(Attitude::deserialize(rest(map))?),
                    Kind::Gimbal => Line::Gimbal(Gimbal::deserialize(rest(map))?),
                    Kind::Geo => Line::Geo(Geo::deserialize(rest(map))?),
                    Kind::Track => Line::Track(Track::deserialize(rest(map))?),
                };
                Ok(FastLine(line))
            }
            first => {
                let mut object = serde_json::Map::new();
                if let Some(FirstKey::Other(key)) = first {
                    object.insert(key, map.next_value()?);
                }
                while let Some((key, value)) = map.next_entry::<String, serde_json::Value>()? {
                    object.insert(key, value);
                }
                Line::deserialize(serde_json::Value::Object(object))
                    .map(FastLine)
                    .map_err(de::Error::custom)
            }
        }
    }
}

impl From<Line> for Message {
    fn from(line: Line) -> Self {
        match line {
            Line::Camera(m) => Self::Camera(m),
            Line::Mount(m) => Self::Mount(m),
            Line::Attitude(m) => Self::Attitude(m),
            Line::Gimbal(m) => Self::Gimbal(m),
            Line::Geo(m) => Self::Geo(m),
            Line::Track(m) => Self::Track(m),
        }
    }
}

impl From<Message> for Line {
    fn from(message: Message) -> Self {
        match message {
            Message::Camera(m) => Self::Camera(m),
            Message::Mount(m) => Self::Mount(m),
            Message::Attitude(m) => Self::Attitude(m),
            Message::Gimbal(m) => Self::Gimbal(m),
            Message::Geo(m) => Self::Geo(m),
            Message::Track(m) => Self::Track(m),
        }
    }
}

/// Why one line of a log is not a usable message.
#[derive(Debug, thiserror::Error)]
pub enum LineError {
    /// Not JSON, an unknown `"type"`, a missing or unknown field, a bad vehicle id, ...
    #[error("does not parse: {0}")]
    Parse(#[from] serde_json::Error),
    /// Parses, but is physically unusable.
    #[error("invalid: {0}")]
    Invalid(#[from] ValidationError),
    /// The line could not be read (I/O error or not UTF-8).
    #[error("cannot be read: {0}")]
    Io(#[from] std::io::Error),
    /// Longer than the reader's limit: skipped unread to its newline.
    #[error("too long (> {limit} bytes)")]
    TooLong {
        /// The limit, bytes.
        limit: usize,
    },
}

/// One rejected line of a log.
#[derive(Debug, thiserror::Error)]
#[error("line {line}: {error}")]
pub struct RejectedLine {
    /// 1-based line number in the file.
    pub line: usize,
    /// Why it was rejected.
    pub error: LineError,
}

/// Parses and validates one line.
pub fn parse_line(line: &str) -> Result<Message, LineError> {
    parse_line_with(line, &mut scan::Ids::none())
}

/// [`parse_line`] with the vehicle ids of earlier lines at hand: the canonical shape by
/// the scanner ([`scan`]), anything else (and every error) by `serde_json`.
fn parse_line_with(line: &str, ids: &mut scan::Ids) -> Result<Message, LineError> {
    match scan::scan_line(line.as_bytes(), ids) {
        Some(message) => validated(message),
        None => parse_general(line),
    }
}

/// A line the scanner left: `serde_json` reads it or says what is wrong with it.
fn parse_general(line: &str) -> Result<Message, LineError> {
    validated(serde_json::from_str::<FastLine>(line)?.0.into())
}

fn validated(message: Message) -> Result<Message, LineError> {
    message.validate()?;
    Ok(message)
}

/// Parses one line the general way only (`serde_json`), for tests of the scanner.
#[cfg(test)]
fn parse_line_general(line: &str) -> Result<Message, serde_json::Error> {
    Ok(serde_json::from_str::<FastLine>(line)?.0.into())
}

/// Renders one message as a log line (no trailing newline). Absent optional fields are
/// left out rather than written as `null`.
pub fn to_line(message: &Message) -> Result<String, serde_json::Error> {
    let mut value = serde_json::to_value(Line::from(message.clone()))?;
    if let serde_json::Value::Object(map) = &mut value {
        map.retain(|_, v| !v.is_null());
    }
    serde_json::to_string(&value)
}

/// What reading a whole log gave: the usable messages in file order, and the rejected lines.
#[derive(Debug, Default)]
pub struct ReadLog {
    /// Messages that parsed and validated, with their 1-based line numbers.
    pub messages: Vec<(usize, Message)>,
    /// Lines that did not; blank lines are neither.
    pub rejected: Vec<RejectedLine>,
}

/// Reads a log, keeping every good line and recording every bad one. A read error
/// ends the log there (it is recorded as the last rejected line).
pub fn read_log(reader: impl BufRead) -> ReadLog {
    let mut out = ReadLog::default();
    for item in LogReader::new(reader) {
        match item {
            Ok(numbered) => out.messages.push(numbered),
            Err(rejected) => out.rejected.push(rejected),
        }
    }
    out
}

/// A log read one line at a time through one reused buffer: each item is a message with
/// its 1-based line number, or a rejected line. Blank lines are skipped. A read error is
/// the last item.
pub struct LogReader<R> {
    reader: R,
    buf: Vec<u8>,
    line: usize,
    limit: usize,
    bytes_read: u64,
    done: bool,
    ids: scan::Ids,
}

impl<R: BufRead> LogReader<R> {
    /// A reader with the [`MAX_LINE_BYTES`] limit.
    pub fn new(reader: R) -> Self {
        Self::with_limit(reader, MAX_LINE_BYTES)
    }

    /// A reader whose lines may be at most `limit` bytes (without the newline).
    pub fn with_limit(reader: R, limit: usize) -> Self {
        Self {
            reader,
            buf: Vec::with_capacity(1024),
            line: 0,
            limit,
            bytes_read: 0,
            done: false,
            ids: scan::Ids::kept(),
        }
    }

    /// Bytes consumed so far (for progress).
    pub fn bytes_read(&self) -> u64 {
        self.bytes_read
    }

    /// Lines read so far, blank ones included.
    pub fn lines_read(&self) -> usize {
        self.line
    }

    /// Reads the next line into the buffer: `Ok(false)` at the end, `Err(TooLong)` for a
    /// line over the limit (skipped to its newline without being held).
    fn read_line(&mut self) -> Result<bool, LineError> {
        self.buf.clear();
        let cap = self.limit as u64 + 1;
        let n = match (&mut self.reader)
            .take(cap)
            .read_until(b'\n', &mut self.buf)
        {
            Ok(n) => n,
            Err(e) => {
                // The line that could not be read.
                self.line += 1;
                return Err(e.into());
            }
        };
        self.bytes_read += n as u64;
        if n == 0 {
            return Ok(false);
        }
        self.line += 1;
        if self.buf.last() != Some(&b'\n') && self.buf.len() > self.limit {
            self.buf.clear();
            let skipped = self.reader.skip_until(b'\n')?;
            self.bytes_read += skipped as u64;
            return Err(LineError::TooLong { limit: self.limit });
        }
        Ok(true)
    }
}

/// A line's message: `Ok(None)` for a blank line. The scanner first, on the bytes: a line
/// it reads is ASCII, so the check for UTF-8 is needed only for the others.
fn judge_line(line: &[u8], first: bool, ids: &mut scan::Ids) -> Result<Option<Message>, LineError> {
    let bytes = if first {
        line.strip_prefix(UTF8_BOM).unwrap_or(line)
    } else {
        line
    };
    match scan::scan_line(bytes, ids) {
        Some(message) => validated(message).map(Some),
        None => std::str::from_utf8(bytes)
            .map_err(|e| LineError::Io(std::io::Error::new(std::io::ErrorKind::InvalidData, e)))
            .and_then(|text| {
                if text.trim().is_empty() {
                    Ok(None)
                } else {
                    parse_general(text).map(Some)
                }
            }),
    }
}

impl<R: BufRead> Iterator for LogReader<R> {
    type Item = Result<(usize, Message), RejectedLine>;

    fn next(&mut self) -> Option<Self::Item> {
        while !self.done {
            // A line whole in the reader's buffer is judged where it lies; one cut by the
            // buffer's end (or over the limit) is gathered by `read_line`.
            let whole = match self.reader.fill_buf() {
                Ok(available) => memchr::memchr(b'\n', available)
                    .filter(|&newline| newline <= self.limit)
                    .map(|newline| {
                        let first = self.line == 0;
                        let judged = judge_line(&available[..=newline], first, &mut self.ids);
                        (newline + 1, judged)
                    }),
                Err(_) => None,
            };
            let result = match whole {
                Some((len, judged)) => {
                    self.reader.consume(len);
                    self.bytes_read += len as u64;
                    self.line += 1;
                    judged
                }
                None => match self.read_line() {
                    Ok(false) => {
                        self.done = true;
                        return None;
                    }
                    Err(error) => {
                        // A read error ends the log; a long line was skipped and reading
                        // goes on.
                        if matches!(error, LineError::Io(_)) {
                            self.done = true;
                        }
                        Err(error)
                    }
                    Ok(true) => judge_line(&self.buf, self.line == 1, &mut self.ids),
                },
            };
            match result {
                Ok(None) => continue,
                Ok(Some(message)) => return Some(Ok((self.line, message))),
                Err(error) => {
                    return Some(Err(RejectedLine {
                        line: self.line,
                        error,
                    }));
                }
            }
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use std::io::Read;

    use super::*;

    const GOOD: &str = r#"{"type":"mount","vehicle":"a","stamp_ns":5}"#;

    #[test]
    fn a_line_over_the_limit_is_skipped_without_being_held() {
        // 50 MB without a newline, then a good line: read_until alone would hold 50 MB.
        let long = std::io::repeat(b'x').take(50_000_000);
        let rest = format!("\n{GOOD}\n");
        let reader = std::io::BufReader::new(long.chain(rest.as_bytes()));
        let mut log = LogReader::with_limit(reader, 4096);
        match log.next() {
            Some(Err(RejectedLine {
                line: 1,
                error: LineError::TooLong { limit: 4096 },
            })) => {}
            other => panic!("{other:?}"),
        }
        assert!(log.buf.capacity() < 64 * 1024, "{}", log.buf.capacity());
        let (line, message) = log.next().expect("a line").expect("good");
        assert_eq!((line, message.stamp_ns()), (2, 5));
        assert!(log.next().is_none());
        assert_eq!(log.bytes_read(), 50_000_000 + rest.len() as u64);
    }

    #[test]
    fn a_line_at_the_limit_is_read() {
        let padded = format!("{GOOD}{}", " ".repeat(100));
        let text = format!("{padded}\n{padded}");
        let mut log = LogReader::with_limit(text.as_bytes(), padded.len());
        assert!(log.next().is_some_and(|r| r.is_ok()));
        assert!(
            log.next().is_some_and(|r| r.is_ok()),
            "the last line, no newline"
        );
        let mut log = LogReader::with_limit(text.as_bytes(), padded.len() - 1);
        assert!(matches!(
            log.next(),
            Some(Err(RejectedLine {
                error: LineError::TooLong { .. },
                ..
            }))
        ));
    }

    #[test]
    fn a_byte_order_mark_is_accepted_at_the_start_only() {
        let text = format!("\u{feff}{GOOD}\n\u{feff}{GOOD}\n");
        let log = read_log(text.as_bytes());
        assert_eq!(log.messages.len(), 1);
        assert_eq!(log.messages[0].0, 1);
        assert_eq!(log.rejected.len(), 1);
        assert_eq!(log.rejected[0].line, 2);
    }

    #[test]
    fn bad_lines_keep_their_numbers_whichever_path_reads_the_good_ones() {
        // Scanned lines, a line only serde_json reads (key order), and bad lines of each
        // kind: not UTF-8, unknown key, bad id, invalid value, blank lines in between.
        let mut text = Vec::new();
        text.extend_from_slice(format!("{GOOD}\n").as_bytes()); // 1
        text.extend_from_slice(b"{\"type\":\"mount\",\"vehicle\":\"a\xff\",\"stamp_ns\":5}\n"); // 2
        text.extend_from_slice(b"\n"); // 3
        text.extend_from_slice(b"{\"vehicle\":\"a\",\"stamp_ns\":6,\"type\":\"mount\"}\r\n"); // 4
        text.extend_from_slice(b"{\"type\":\"mount\",\"vehicle\":\"a\",\"stamp_ns\":5,\"x\":1}\n"); // 5
        text.extend_from_slice(b"{\"type\":\"mount\",\"vehicle\":\"A\",\"stamp_ns\":5}\n"); // 6
        text.extend_from_slice(
            b"{\"type\":\"attitude\",\"vehicle\":\"a\",\"stamp_ns\":7,\"yaw_rad\":1e400,\"pitch_rad\":0,\"roll_rad\":0}\n",
        ); // 7: out of range
        text.extend_from_slice(
            b"{\"type\":\"geo\",\"vehicle\":\"a\",\"stamp_ns\":8,\"lat_deg\":91.0,\"lon_deg\":0,\"alt_m\":0}\n",
        ); // 8: parses, invalid
        text.extend_from_slice(format!("  {GOOD}  ").as_bytes()); // 9, no newline
        let log = read_log(&text[..]);
        let good: Vec<(usize, u64)> = log
            .messages
            .iter()
            .map(|(line, m)| (*line, m.stamp_ns()))
            .collect();
        assert_eq!(good, [(1, 5), (4, 6), (9, 5)]);
        let bad: Vec<usize> = log.rejected.iter().map(|r| r.line).collect();
        assert_eq!(bad, [2, 5, 6, 7, 8]);
        assert!(matches!(log.rejected[0].error, LineError::Io(_)));
        assert!(matches!(log.rejected[4].error, LineError::Invalid(_)));
        for r in &log.rejected[1..4] {
            assert!(matches!(r.error, LineError::Parse(_)), "{r}");
        }
    }

    #[test]
    fn lines_read_in_the_buffer_and_gathered_across_it_agree() {
        // Every line either whole in the reader's buffer or cut by its end, as buffer
        // sizes from 1 byte up make them: the same messages, rejections, line numbers and
        // byte count as the whole text read at once.
        let mut text = format!("\u{feff}{GOOD}\n\n{GOOD}\n").into_bytes();
        text.extend_from_slice(b"not json\n");
        text.extend_from_slice(format!("{}\n", "y".repeat(300)).as_bytes());
        for k in 0..20u64 {
            text.extend_from_slice(
                format!(
                    "{{\"type\":\"attitude\",\"vehicle\":\"a\",\"stamp_ns\":{k},\
                     \"yaw_rad\":0.{k}1,\"pitch_rad\":0,\"roll_rad\":-1.5e-3}}\r\n"
                )
                .as_bytes(),
            );
        }
        text.extend_from_slice(GOOD.as_bytes());
        let outcome = |capacity: usize| {
            let mut log =
                LogReader::with_limit(std::io::BufReader::with_capacity(capacity, &text[..]), 200);
            let items: Vec<String> = log
                .by_ref()
                .map(|item| match item {
                    Ok((line, m)) => format!("{line} {m:?}"),
                    Err(r) => format!("{} rejected: {}", r.line, r.error),
                })
                .collect();
            (items, log.bytes_read(), log.lines_read())
        };
        let whole = outcome(1 << 16);
        assert_eq!(whole.0.len(), 25, "{:?}", whole.0);
        assert_eq!(whole.1, text.len() as u64);
        assert_eq!(whole.2, 26, "the blank line counts");
        for capacity in [1, 2, 7, 64, 150, 201, 333] {
            assert_eq!(outcome(capacity), whole, "buffer of {capacity} bytes");
        }
    }

    #[test]
    fn any_key_order_parses_as_the_tag_first_one() {
        let first = parse_line(GOOD).unwrap();
        let last = parse_line(r#"{"vehicle":"a","stamp_ns":5,"type":"mount"}"#).unwrap();
        assert_eq!(first, last);
        assert!(parse_line(r#"{"type":"nope","vehicle":"a"}"#).is_err());
        assert!(parse_line(r#"{"vehicle":"a","stamp_ns":5}"#).is_err());
        assert!(parse_line(r#"{"type":"mount","vehicle":"a","stamp_ns":5,"x":1}"#).is_err());
        assert!(parse_line(r#"{"type":"mount","vehicle":"a","stamp_ns":5} trailing"#).is_err());
    }
}
