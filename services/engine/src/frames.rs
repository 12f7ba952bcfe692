//! A vehicle's candidate frames as the final (robust, iterated) solve reads them: in the
//! batch order (tracks by stamp, as read among equal stamps), once per step of the solve.
//!
//! Every step of that solve (the consensus blocks, each gating round, the residuals'
//! median, the jackknife blocks, the GNSS consider term, the suspect-target search) is a
//! pass over the frames in that order that keeps only a mask bit or a number per frame.
//! The frames themselves can then stay where they are: held in memory ([`Frames`] for
//! slices: the batch calibration, the online warm-up) or in a [`Spill`], read back block
//! by block on every pass ([`Spilled`]: the streaming pass of a long log), so that a
//! vehicle's solve holds a few bytes per frame instead of the frames.

use crate::observation::Observation;
use crate::spill::{FrameRecord, RECORD_BYTES, Spill, SpillError};

/// Frames in batch order, each with the index of its target, that can be passed over as
/// many times as needed, the same frames in the same order every time.
pub trait Frames {
    /// Why a pass could not read the frames.
    type Error;
    /// Number of frames.
    fn len(&self) -> usize;
    /// Calls `f` with each frame's position, observation and target index, in order.
    fn for_each(&self, f: impl FnMut(usize, &Observation, u32)) -> Result<(), Self::Error>;
}

/// Observations alone (every frame's target index is 0).
impl Frames for [Observation] {
    type Error = std::convert::Infallible;
    fn len(&self) -> usize {
        <[Observation]>::len(self)
    }
    fn for_each(&self, mut f: impl FnMut(usize, &Observation, u32)) -> Result<(), Self::Error> {
        for (i, o) in self.iter().enumerate() {
            f(i, o, 0);
        }
        Ok(())
    }
}

/// Observations with their target indices.
impl Frames for [(Observation, u32)] {
    type Error = std::convert::Infallible;
    fn len(&self) -> usize {
        <[(Observation, u32)]>::len(self)
    }
    fn for_each(&self, mut f: impl FnMut(usize, &Observation, u32)) -> Result<(), Self::Error> {
        for (i, (o, t)) in self.iter().enumerate() {
            f(i, o, *t);
        }
        Ok(())
    }
}

/// Spilled blocks a pass keeps decoded at once: frames are spilled in the order they were
/// aligned, which is the batch order but for frames that waited for a target's fixes (at
/// most the pass's window, a fraction of a block), so a pass in batch order reads each
/// block about once.
const CACHED_BLOCKS: usize = 8;

/// One vehicle's frames in a [`Spill`] (and those never spilled, in memory), read in batch
/// order on every pass: 4 bytes per frame held (its position), besides the blocks a pass
/// has decoded.
pub struct Spilled<'s> {
    spill: &'s dyn Spill,
    /// Spilled blocks, in the order written: offset and frames.
    blocks: Vec<(u64, usize)>,
    /// Position of each block's first frame (blocks, then `held`).
    starts: Vec<usize>,
    /// Frames not spilled, after the blocks'.
    held: Vec<FrameRecord>,
    /// Positions (blocks, then `held`) in batch order.
    order: Vec<u32>,
}

impl<'s> Spilled<'s> {
    /// The frames of `blocks` in `spill` and `held`, put in batch order (one reading of the
    /// spill: each frame's stamp and read-order index).
    pub(crate) fn new(
        spill: &'s dyn Spill,
        blocks: Vec<(u64, usize)>,
        held: Vec<FrameRecord>,
    ) -> Result<Self, SpillError> {
        let mut starts = Vec::with_capacity(blocks.len());
        let mut total = 0usize;
        for &(_, n) in &blocks {
            starts.push(total);
            total += n;
        }
        total += held.len();
        if u32::try_from(total).is_err() {
            return Err(SpillError::TooManyFrames(total));
        }
        // The batch order: by stamp, as read among equal stamps (`seq` is unique, so the
        // order does not depend on the order the frames were spilled in).
        let mut keys: Vec<(u64, u32, u32)> = Vec::with_capacity(total);
        let mut bytes = Vec::new();
        for &(offset, n) in &blocks {
            bytes.resize(n * RECORD_BYTES, 0);
            spill.read_at(offset, &mut bytes)?;
            for record in bytes.chunks_exact(RECORD_BYTES).map(FrameRecord::decode) {
                keys.push((record.observation.stamp_ns, record.seq, keys.len() as u32));
            }
        }
        for record in &held {
            keys.push((record.observation.stamp_ns, record.seq, keys.len() as u32));
        }
        keys.sort_unstable();
        let order = keys.into_iter().map(|(_, _, at)| at).collect();
        Ok(Self {
            spill,
            blocks,
            starts,
            held,
            order,
        })
    }
}

impl Frames for Spilled<'_> {
    type Error = SpillError;

    fn len(&self) -> usize {
        self.order.len()
    }

    fn for_each(&self, mut f: impl FnMut(usize, &Observation, u32)) -> Result<(), SpillError> {
        let spilled: usize = self.blocks.iter().map(|b| b.1).sum();
        // Decoded blocks: block index, last use, records.
        let mut cache: Vec<(usize, usize, Vec<FrameRecord>)> = Vec::with_capacity(CACHED_BLOCKS);
        let mut bytes = Vec::new();
        for (i, &at) in self.order.iter().enumerate() {
            let at = at as usize;
            if at >= spilled {
                let r = &self.held[at - spilled];
                f(i, &r.observation, r.target);
                continue;
            }
            let block = self.starts.partition_point(|s| *s <= at) - 1;
            let slot = match cache.iter().position(|c| c.0 == block) {
                Some(slot) => slot,
                None => {
                    let (offset, n) = self.blocks[block];
                    bytes.resize(n * RECORD_BYTES, 0);
                    self.spill.read_at(offset, &mut bytes)?;
                    let records = bytes
                        .chunks_exact(RECORD_BYTES)
                        .map(FrameRecord::decode)
                        .collect();
                    if cache.len() < CACHED_BLOCKS {
                        cache.push((block, i, records));
                        cache.len() - 1
                    } else {
                        let lru = (0..cache.len()).min_by_key(|&s| cache[s].1).unwrap_or(0);
                        cache[lru] = (block, i, records);
                        lru
                    }
                }
            };
            cache[slot].1 = i;
            let r = &cache[slot].2[at - self.starts[block]];
            f(i, &r.observation, r.target);
        }
        Ok(())
    }
}
