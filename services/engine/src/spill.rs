//! Where the streaming pass ([`crate::streaming`]) puts aligned frames it must keep but
//! need not hold: every frame of a vehicle is needed by its final (robust, iterated)
//! solve, so a long log's frames would otherwise grow with the log's length.
//!
//! The engine stays pure: it encodes each frame as a fixed-size record
//! ([`RECORD_BYTES`], every number as its IEEE 754 bits, little-endian, so a frame read
//! back is the frame written, bit for bit) and hands blocks of records to a [`Spill`],
//! which the caller backs with whatever storage it has (a temporary file in the
//! `boresight` command; memory in tests).

use nalgebra::{Quaternion, UnitQuaternion, Vector3};

use crate::observation::Observation;

/// Storage for blocks of frame records, written during the pass and read back (from
/// several threads at once) by the final solves.
pub trait Spill: Send + Sync {
    /// Appends `bytes`; returns the offset to read them back from.
    fn append(&mut self, bytes: &[u8]) -> Result<u64, SpillError>;
    /// Fills `into` with the bytes stored at `offset` (as [`Spill::append`] returned).
    fn read_at(&self, offset: u64, into: &mut [u8]) -> Result<(), SpillError>;
}

/// A spill's storage failed (a full disk, a removed temporary directory).
#[derive(Debug, thiserror::Error)]
pub enum SpillError {
    /// Writing a block failed.
    #[error("cannot write aligned frames to the spill")]
    Write(#[source] std::io::Error),
    /// Reading a block back failed.
    #[error("cannot read aligned frames back from the spill")]
    Read(#[source] std::io::Error),
    /// One vehicle has more frames than the final solve can index (2³² − 1).
    #[error("{0} aligned frames for one vehicle: more than the final solve can index")]
    TooManyFrames(usize),
}

/// One aligned frame as spilled: its observation, its position among the vehicle's
/// tracks as read, and the index of its target among the vehicle's targets.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct FrameRecord {
    pub observation: Observation,
    pub seq: u32,
    pub target: u32,
}

/// Bytes of one encoded [`FrameRecord`]: a stamp, 27 numbers, two indices.
pub const RECORD_BYTES: usize = 8 + 27 * 8 + 4 + 4;

impl FrameRecord {
    /// Appends the record's [`RECORD_BYTES`] bytes to `out`.
    pub(crate) fn encode(&self, out: &mut Vec<u8>) {
        let o = &self.observation;
        out.extend_from_slice(&o.stamp_ns.to_le_bytes());
        let q = o.body_from_ned.as_ref().coords;
        let numbers = [
            o.p_pod.x,
            o.p_pod.y,
            o.p_pod.z,
            o.l_body.x,
            o.l_body.y,
            o.l_body.z,
            o.range_m,
            o.weight,
            q.x,
            q.y,
            q.z,
            q.w,
            o.relative_position_sigma_m,
            o.p_pod_rate.x,
            o.p_pod_rate.y,
            o.p_pod_rate.z,
            o.l_body_rate.x,
            o.l_body_rate.y,
            o.l_body_rate.z,
            o.p_pod_rate_split.x,
            o.p_pod_rate_split.y,
            o.p_pod_rate_split.z,
            o.l_body_rate_split.x,
            o.l_body_rate_split.y,
            o.l_body_rate_split.z,
            o.aligned_late_s[0],
            o.aligned_late_s[1],
        ];
        for x in numbers {
            out.extend_from_slice(&x.to_le_bytes());
        }
        out.extend_from_slice(&self.seq.to_le_bytes());
        out.extend_from_slice(&self.target.to_le_bytes());
    }

    /// The record encoded in `bytes` (exactly [`RECORD_BYTES`] long).
    pub(crate) fn decode(bytes: &[u8]) -> Self {
        let word = |i: usize| {
            let mut b = [0u8; 8];
            b.copy_from_slice(&bytes[i * 8..i * 8 + 8]);
            b
        };
        let x = |i: usize| f64::from_le_bytes(word(i));
        let index = |at: usize| {
            let mut b = [0u8; 4];
            b.copy_from_slice(&bytes[at..at + 4]);
            u32::from_le_bytes(b)
        };
        Self {
            observation: Observation {
                stamp_ns: u64::from_le_bytes(word(0)),
                p_pod: Vector3::new(x(1), x(2), x(3)),
                l_body: Vector3::new(x(4), x(5), x(6)),
                range_m: x(7),
                weight: x(8),
                // The stored coordinates are already a unit quaternion's: renormalising
                // could change their last bits.
                body_from_ned: UnitQuaternion::new_unchecked(Quaternion::new(
                    x(12),
                    x(9),
                    x(10),
                    x(11),
                )),
                relative_position_sigma_m: x(13),
                p_pod_rate: Vector3::new(x(14), x(15), x(16)),
                l_body_rate: Vector3::new(x(17), x(18), x(19)),
                p_pod_rate_split: Vector3::new(x(20), x(21), x(22)),
                l_body_rate_split: Vector3::new(x(23), x(24), x(25)),
                aligned_late_s: [x(26), x(27)],
            },
            seq: index(224),
            target: index(228),
        }
    }
}

/// A [`Spill`] in memory: the pass's bookkeeping without a file (tests, and a check that
/// spilling changes nothing).
#[derive(Debug, Default)]
pub struct MemorySpill {
    bytes: Vec<u8>,
}

impl Spill for MemorySpill {
    fn append(&mut self, bytes: &[u8]) -> Result<u64, SpillError> {
        let offset = self.bytes.len() as u64;
        self.bytes.extend_from_slice(bytes);
        Ok(offset)
    }

    fn read_at(&self, offset: u64, into: &mut [u8]) -> Result<(), SpillError> {
        let start = usize::try_from(offset).unwrap_or(usize::MAX);
        let stored = start
            .checked_add(into.len())
            .and_then(|end| self.bytes.get(start..end))
            .ok_or_else(|| {
                SpillError::Read(std::io::Error::new(
                    std::io::ErrorKind::UnexpectedEof,
                    "past the end of the spilled bytes",
                ))
            })?;
        into.copy_from_slice(stored);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_record_reads_back_bit_for_bit() {
        let q = UnitQuaternion::from_euler_angles(0.3, -1.1, 2.9);
        let record = FrameRecord {
            observation: Observation {
                stamp_ns: 1_700_000_000_123_456_789,
                p_pod: Vector3::new(0.1, -0.2, 0.97).normalize(),
                l_body: Vector3::new(-0.5, 0.6, 0.62).normalize(),
                range_m: 1_234.567_891,
                weight: 1.0 / 3.3e-7,
                body_from_ned: q,
                relative_position_sigma_m: f64::MIN_POSITIVE,
                p_pod_rate: Vector3::new(1e-3, -2.5e-2, 7.0e-4),
                l_body_rate: Vector3::new(-3.1e-3, 0.0, 1.9e-2),
                p_pod_rate_split: Vector3::new(4e-4, 5e-5, -6e-3),
                l_body_rate_split: Vector3::new(0.0, -8.8e-4, 2e-5),
                aligned_late_s: [0.081, -0.0035],
            },
            seq: 4_000_000_001,
            target: 17,
        };
        let mut bytes = Vec::new();
        record.encode(&mut bytes);
        assert_eq!(bytes.len(), RECORD_BYTES);
        let back = FrameRecord::decode(&bytes);
        assert_eq!(back, record);
        assert_eq!(
            back.observation
                .body_from_ned
                .as_ref()
                .coords
                .map(f64::to_bits),
            q.as_ref().coords.map(f64::to_bits)
        );
        assert_eq!(
            back.observation.weight.to_bits(),
            record.observation.weight.to_bits()
        );
    }

    #[test]
    fn memory_spill_refuses_reads_past_its_end() {
        let mut spill = MemorySpill::default();
        let at = spill.append(&[1, 2, 3]).expect("appends");
        let mut two = [0u8; 2];
        spill.read_at(at + 1, &mut two).expect("inside");
        assert_eq!(two, [2, 3]);
        assert!(matches!(
            spill.read_at(at + 2, &mut two),
            Err(SpillError::Read(_))
        ));
    }
}
