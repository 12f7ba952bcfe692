//! Frames from a live link: a byte stream (TCP, serial) cut anywhere, or datagrams (UDP)
//! that each hold whole frames. Bad bytes are counted once per run under the first
//! failure's reason and scanned past; nothing here can panic or stall.

use std::collections::BTreeMap;
use std::sync::Arc;

use crate::frame::{Frame, FrameError, decode_frame};
use crate::signing::Signer;

/// Longest MAVLink 2 frame (header 10 + payload 255 + checksum 2 + signature 13).
pub const MAX_FRAME_LEN: usize = 280;

/// What a decoder refused, by reason (the keys of [`FrameError::key`], plus `truncated`
/// for a datagram that ends inside a frame, and those of
/// [`crate::signing::SignatureRefusal::key`] on a signed link, one per frame).
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct StreamStats {
    /// Frames decoded.
    pub frames: u64,
    /// Refusals by reason.
    pub refused: BTreeMap<&'static str, u64>,
    /// Bytes scanned past.
    pub skipped_bytes: u64,
}

impl StreamStats {
    /// Total refusals.
    pub fn refused_total(&self) -> u64 {
        self.refused.values().sum()
    }
}

/// Decodes frames from bytes as they arrive.
#[derive(Debug, Default)]
pub struct StreamDecoder {
    buffer: Vec<u8>,
    /// A run of unusable bytes is open (already counted).
    in_run: bool,
    stats: StreamStats,
    /// The link's signing policy, when it has a key.
    signer: Option<Arc<Signer>>,
}

impl StreamDecoder {
    /// An empty decoder.
    pub fn new() -> Self {
        Self::default()
    }

    /// A decoder that passes only the frames `signer` accepts; the others are counted
    /// under their [`crate::signing::SignatureRefusal`].
    pub fn with_signer(signer: Arc<Signer>) -> Self {
        Self {
            signer: Some(signer),
            ..Self::default()
        }
    }

    /// Whether frames are checked against a signing key.
    pub fn is_signed(&self) -> bool {
        self.signer.is_some()
    }

    /// Counts so far.
    pub fn stats(&self) -> &StreamStats {
        &self.stats
    }

    /// Appends stream bytes and returns every frame they complete. A frame cut at the end
    /// waits for the next call.
    pub fn push_stream(&mut self, bytes: &[u8]) -> Vec<Frame> {
        self.buffer.extend_from_slice(bytes);
        let mut out = Vec::new();
        let consumed = self.decode(false, &mut out);
        self.buffer.drain(..consumed);
        out
    }

    /// Decodes one datagram: whole frames only; a frame cut by its end is refused.
    pub fn push_datagram(&mut self, datagram: &[u8]) -> Vec<Frame> {
        self.buffer.clear();
        self.buffer.extend_from_slice(datagram);
        let mut out = Vec::new();
        self.decode(true, &mut out);
        self.buffer.clear();
        self.in_run = false;
        out
    }

    fn refuse(&mut self, reason: &'static str) {
        if !self.in_run {
            self.in_run = true;
            *self.stats.refused.entry(reason).or_default() += 1;
        }
    }

    /// Whether a frame (or a datagram's end) starts at `at`; `None`: a stream has not
    /// brought enough bytes to say.
    fn sound_at(&self, at: usize, whole: bool) -> Option<bool> {
        match self.buffer.get(at..) {
            None | Some([]) if whole => Some(at == self.buffer.len()),
            None | Some([]) => None,
            Some(rest) => match decode_frame(rest) {
                Ok(_) | Err(FrameError::UnknownMessage { .. }) => Some(true),
                Err(FrameError::Truncated { .. }) if !whole => None,
                Err(_) => Some(false),
            },
        }
    }

    /// Decodes from the buffer's start; returns how many bytes are done with.
    fn decode(&mut self, whole: bool, out: &mut Vec<Frame>) -> usize {
        let mut at = 0;
        while at < self.buffer.len() {
            match decode_frame(&self.buffer[at..]) {
                Ok((frame, len)) => {
                    self.in_run = false;
                    let verdict = match &self.signer {
                        Some(signer) => signer.verify(&self.buffer[at..at + len]),
                        None => Ok(()),
                    };
                    match verdict {
                        Ok(()) => {
                            self.stats.frames += 1;
                            out.push(frame);
                        }
                        Err(refusal) => *self.stats.refused.entry(refusal.key()).or_default() += 1,
                    }
                    at += len.max(1);
                }
                Err(FrameError::Truncated { .. }) if !whole => break,
                Err(e @ FrameError::UnknownMessage { .. }) => {
                    let len = e.frame_len().unwrap_or(1).max(1);
                    match self.sound_at(at + len, whole) {
                        None => break,
                        Some(true) => {
                            // A well-formed frame of another dialect: skip it whole.
                            self.in_run = false;
                            self.refuse(e.key());
                            self.in_run = false;
                            at += len;
                        }
                        Some(false) => {
                            // Noise with a start marker: scan on.
                            self.refuse(e.key());
                            self.stats.skipped_bytes += 1;
                            at += 1;
                        }
                    }
                }
                Err(e) => {
                    // Checksum failures may be a false start inside noise: scan on by one
                    // byte (a real frame behind it is still found).
                    self.refuse(e.key());
                    self.stats.skipped_bytes += 1;
                    at += 1;
                }
            }
        }
        if !whole && self.buffer.len() - at > MAX_FRAME_LEN {
            // Cannot happen with a sound decoder (a truncated frame is at most one frame
            // long), but never let the buffer grow without bound.
            at = self.buffer.len() - MAX_FRAME_LEN;
        }
        at
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::encode_frame_v2;
    use mavlink::dialects::common::{ATTITUDE_DATA, MavMessage};

    fn frame(t: u32) -> Vec<u8> {
        encode_frame_v2(
            1,
            1,
            t as u8,
            &MavMessage::ATTITUDE(ATTITUDE_DATA {
                time_boot_ms: t,
                ..Default::default()
            }),
        )
    }

    #[test]
    fn stream_cut_anywhere_gives_every_frame_and_counts_noise_once() {
        let mut bytes = Vec::new();
        for t in 0..20 {
            bytes.extend(frame(t));
            if t == 7 {
                bytes.extend([0xFD, 3, 0, 0, 9, 9, 9, 1, 2, 3]); // noise with a start marker
            }
        }
        for chunk in [1, 3, 17, 64, 1000] {
            let mut d = StreamDecoder::new();
            let frames: Vec<Frame> = bytes.chunks(chunk).flat_map(|c| d.push_stream(c)).collect();
            assert_eq!(frames.len(), 20, "chunk {chunk}");
            assert_eq!(
                d.stats().refused_total(),
                1,
                "chunk {chunk}: {:?}",
                d.stats()
            );
        }
    }

    #[test]
    fn datagram_with_a_cut_frame_keeps_the_whole_ones() {
        let mut bytes = frame(1);
        bytes.extend(frame(2));
        let cut = frame(3);
        bytes.extend(&cut[..cut.len() - 4]);
        let mut d = StreamDecoder::new();
        assert_eq!(d.push_datagram(&bytes).len(), 2);
        assert_eq!(d.stats().refused.get("truncated"), Some(&1));
        assert_eq!(d.push_datagram(&frame(4)).len(), 1);
    }
}
