//! Log format v1: JSON Lines, one [`Message`] per line, `"type"` naming the variant.
//!
//! See `docs/LOG-FORMAT.md`. Reading is line by line and never stops at a bad line: each
//! failure is returned with its 1-based line number so the caller can report it, count it
//! and go on.

use std::io::BufRead;

use serde::{Deserialize, Serialize};

use crate::{Attitude, Camera, Geo, Gimbal, Message, Mount, Track, ValidationError};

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
    let message: Message = serde_json::from_str::<Line>(line)?.into();
    message.validate()?;
    Ok(message)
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
pub fn read_log(mut reader: impl BufRead) -> ReadLog {
    let mut out = ReadLog::default();
    let mut buf = Vec::new();
    for number in 1.. {
        buf.clear();
        match reader.read_until(b'\n', &mut buf) {
            Ok(0) => break,
            Ok(_) => {}
            Err(e) => {
                out.rejected.push(RejectedLine {
                    line: number,
                    error: e.into(),
                });
                break;
            }
        }
        let result = std::str::from_utf8(&buf)
            .map_err(|e| LineError::Io(std::io::Error::new(std::io::ErrorKind::InvalidData, e)))
            .and_then(|text| {
                if text.trim().is_empty() {
                    Ok(None)
                } else {
                    parse_line(text).map(Some)
                }
            });
        match result {
            Ok(Some(message)) => out.messages.push((number, message)),
            Ok(None) => {}
            Err(error) => out.rejected.push(RejectedLine {
                line: number,
                error,
            }),
        }
    }
    out
}
