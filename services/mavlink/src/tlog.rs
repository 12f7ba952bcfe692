//! Telemetry logs as QGroundControl and MAVProxy write them: each packet prefixed by an
//! 8-byte big-endian timestamp, microseconds since the Unix epoch, taken by the ground
//! station when it received the packet.
//!
//! Reading never stops at a bad byte. A refused frame whose length is known and whose
//! successor is a sound record is skipped whole; anything else is scanned byte by byte
//! until a sound record starts again. Each refusal is counted once, under the reason of
//! the first failure (see [`TlogStats`]).

use std::collections::BTreeMap;
use std::path::Path;

use crate::frame::{Frame, FrameError, decode_frame};

/// Length of the timestamp that prefixes every packet, bytes.
pub const TIMESTAMP_LEN: usize = 8;

/// One packet of a log.
#[derive(Clone, Debug, PartialEq)]
pub struct TlogRecord {
    /// When the ground station received the packet, ns since the Unix epoch (its clock).
    pub receipt_ns: u64,
    /// The packet.
    pub frame: Frame,
}

/// What a read found, beside the records.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct TlogStats {
    /// Records decoded.
    pub records: u64,
    /// Refusals by reason: `crc_mismatch`, `unknown_message`, `payload_error`,
    /// `unsupported_flags`, `truncated` (the file ends inside a record), `garbage`
    /// (bytes that never formed a frame).
    pub refused: BTreeMap<&'static str, u64>,
    /// Bytes skipped while resynchronising (not counting whole frames skipped by length).
    pub skipped_bytes: u64,
}

impl TlogStats {
    /// Total refusals.
    pub fn refused_total(&self) -> u64 {
        self.refused.values().sum()
    }

    fn refuse(&mut self, reason: &'static str) {
        *self.refused.entry(reason).or_default() += 1;
    }
}

/// Iterates over the records of a log held in memory.
#[derive(Debug)]
pub struct TlogReader<'a> {
    bytes: &'a [u8],
    cursor: usize,
    /// Start and first failure reason of a run of unusable bytes being scanned past.
    run: Option<(usize, &'static str)>,
    stats: TlogStats,
}

impl<'a> TlogReader<'a> {
    /// Reads from `bytes` (a whole log).
    pub fn new(bytes: &'a [u8]) -> Self {
        Self {
            bytes,
            cursor: 0,
            run: None,
            stats: TlogStats::default(),
        }
    }

    /// Counts so far (complete once the iterator has returned `None`).
    pub fn stats(&self) -> &TlogStats {
        &self.stats
    }

    /// Whether a sound record (or the end of the log) starts at `at`.
    fn sound_at(&self, at: usize) -> bool {
        if at == self.bytes.len() {
            return true;
        }
        match self.bytes.get(at + TIMESTAMP_LEN..) {
            Some(rest) => match decode_frame(rest) {
                Ok(_) => true,
                Err(e @ (FrameError::UnknownMessage { .. } | FrameError::Payload { .. })) => {
                    e.frame_len().is_some()
                }
                Err(_) => false,
            },
            None => false,
        }
    }

    fn close_run(&mut self) {
        if let Some((start, reason)) = self.run.take() {
            self.stats.skipped_bytes += (self.cursor - start) as u64;
            self.stats.refuse(reason);
        }
    }

    fn open_run(&mut self, reason: &'static str) {
        if self.run.is_none() {
            self.run = Some((self.cursor, reason));
        }
        self.cursor += 1;
    }
}

impl Iterator for TlogReader<'_> {
    type Item = TlogRecord;

    fn next(&mut self) -> Option<TlogRecord> {
        loop {
            let rest = &self.bytes[self.cursor.min(self.bytes.len())..];
            if rest.is_empty() {
                self.close_run();
                return None;
            }
            if rest.len() <= TIMESTAMP_LEN {
                // A timestamp with no frame after it: the log was cut.
                let reason = self.run.map_or("truncated", |(_, r)| r);
                self.run = Some((self.run.map_or(self.cursor, |(s, _)| s), reason));
                self.cursor = self.bytes.len();
                self.close_run();
                return None;
            }
            let mut stamp = [0u8; TIMESTAMP_LEN];
            stamp.copy_from_slice(&rest[..TIMESTAMP_LEN]);
            let receipt_ns = u64::from_be_bytes(stamp).saturating_mul(1000);
            match decode_frame(&rest[TIMESTAMP_LEN..]) {
                Ok((frame, len)) => {
                    self.close_run();
                    self.cursor += TIMESTAMP_LEN + len;
                    self.stats.records += 1;
                    return Some(TlogRecord { receipt_ns, frame });
                }
                Err(error) => {
                    let skip = error
                        .frame_len()
                        .map(|len| self.cursor + TIMESTAMP_LEN + len);
                    match skip {
                        // A frame of known length followed by a sound record: skip it whole.
                        Some(next) if self.sound_at(next) => {
                            self.close_run();
                            tracing::debug!(at = self.cursor, %error, "tlog frame skipped");
                            self.stats.refuse(error.key());
                            self.cursor = next;
                        }
                        _ => {
                            let reason = match error {
                                FrameError::BadStart(_) => "garbage",
                                other => other.key(),
                            };
                            self.open_run(reason);
                        }
                    }
                }
            }
        }
    }
}

/// Why a log file could not be read at all (bad content is counted, not an error).
#[derive(Debug, thiserror::Error)]
pub enum TlogError {
    /// The file could not be opened or read.
    #[error("cannot read {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
}

/// Reads a whole log file: its records in file order and what was refused.
pub fn read_tlog(path: &Path) -> Result<(Vec<TlogRecord>, TlogStats), TlogError> {
    let bytes = std::fs::read(path).map_err(|source| TlogError::Io {
        path: path.display().to_string(),
        source,
    })?;
    let mut reader = TlogReader::new(&bytes);
    let records: Vec<TlogRecord> = reader.by_ref().collect();
    Ok((records, reader.stats().clone()))
}

/// Appends one record (timestamp in µs, big-endian, then the frame bytes) to `out`.
pub fn write_record(out: &mut Vec<u8>, receipt_us: u64, frame_bytes: &[u8]) {
    out.extend_from_slice(&receipt_us.to_be_bytes());
    out.extend_from_slice(frame_bytes);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::encode_frame_v2;
    use mavlink::dialects::common::{ATTITUDE_DATA, MavMessage};

    fn attitude(t: u32) -> MavMessage {
        MavMessage::ATTITUDE(ATTITUDE_DATA {
            time_boot_ms: t,
            yaw: 0.5,
            ..Default::default()
        })
    }

    fn log(n: u32) -> Vec<u8> {
        let mut out = Vec::new();
        for i in 0..n {
            let frame = encode_frame_v2(1, 1, i as u8, &attitude(i * 20));
            write_record(
                &mut out,
                1_780_000_000_000_000 + u64::from(i) * 20_000,
                &frame,
            );
        }
        out
    }

    fn read(bytes: &[u8]) -> (Vec<TlogRecord>, TlogStats) {
        let mut reader = TlogReader::new(bytes);
        let records = reader.by_ref().collect();
        (records, reader.stats().clone())
    }

    #[test]
    fn reads_every_record_with_its_receipt_time() {
        let (records, stats) = read(&log(5));
        assert_eq!(records.len(), 5);
        assert_eq!(stats.refused_total(), 0);
        assert_eq!(
            records[3].receipt_ns,
            (1_780_000_000_000_000 + 60_000) * 1000
        );
        assert_eq!(records[3].frame.message, attitude(60));
    }

    #[test]
    fn counts_a_cut_end_as_truncated() {
        let bytes = log(3);
        let (records, stats) = read(&bytes[..bytes.len() - 5]);
        assert_eq!(records.len(), 2);
        assert_eq!(stats.refused.get("truncated"), Some(&1));
    }

    #[test]
    fn skips_a_corrupted_frame_whole_and_keeps_the_rest() {
        let mut bytes = log(5);
        let record_len = bytes.len() / 5;
        bytes[2 * record_len + TIMESTAMP_LEN + 14] ^= 0x01; // a payload byte of record 2
        let (records, stats) = read(&bytes);
        assert_eq!(records.len(), 4);
        assert_eq!(stats.refused.get("crc_mismatch"), Some(&1));
        assert_eq!(stats.skipped_bytes, 0);
    }

    #[test]
    fn resynchronises_after_garbage() {
        let good = log(4);
        let record_len = good.len() / 4;
        let mut bytes = good[..2 * record_len].to_vec();
        bytes.extend_from_slice(&[0xFD, 0x10, 0x00, 0x33, 0x44, 0xFE, 0x99, 0x01, 0x02]);
        bytes.extend_from_slice(&good[2 * record_len..]);
        let (records, stats) = read(&bytes);
        assert_eq!(records.len(), 4);
        assert_eq!(stats.refused_total(), 1);
        assert_eq!(stats.skipped_bytes, 9);
    }
}
