//! The attachment of every rmw_zenoh sample: sequence number, source timestamp and the
//! publisher's GID.
//!
//! rmw_zenoh (`rmw_zenoh_cpp/src/detail/attachment_helpers.cpp`,
//! `AttachmentData::serialize_to_zbytes`) writes it with zenoh-ext's serializer as the
//! three values `int64_t`, `int64_t`, `std::array<uint8_t, 16>` in a row — a tuple, no
//! keys. zenoh-ext writes an integer as its little-endian bytes and an array as a
//! LEB128 length followed by its elements, so the 33 bytes are (`docs/design.md`,
//! "Publishers", commit 2feea92b):
//!
//! | bytes | content |
//! |---|---|
//! | 0..8 | sequence number, i64 little endian (rmw_zenoh's first is 1) |
//! | 8..16 | source timestamp, ns since the Unix epoch (wall clock at publication), i64 LE |
//! | 16 | 16, the GID's length |
//! | 17..33 | the GID |
//!
//! Older rmw_zenoh releases (before Jazzy's 0.2.4) wrote string keys before each value;
//! that format is not produced.

/// Bytes of an attachment.
pub const ATTACHMENT_LEN: usize = 33;

/// One sample's metadata.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Attachment {
    /// The publisher's sequence number, from 1.
    pub sequence_number: i64,
    /// Wall-clock time of publication, ns since the Unix epoch (UTC).
    pub source_timestamp_ns: i64,
    /// The publisher's GID ([`crate::names::gid`] of its liveliness token).
    pub source_gid: [u8; 16],
}

/// An attachment that is not rmw_zenoh's 33 bytes.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum AttachmentError {
    /// Not 33 bytes.
    #[error("an attachment is {ATTACHMENT_LEN} bytes, this one {0}")]
    Length(usize),
    /// The GID length byte is not 16.
    #[error("GID length {0}, expected 16")]
    GidLength(u8),
}

impl Attachment {
    /// The 33 bytes rmw_zenoh writes.
    pub fn to_bytes(&self) -> [u8; ATTACHMENT_LEN] {
        let mut out = [0u8; ATTACHMENT_LEN];
        out[..8].copy_from_slice(&self.sequence_number.to_le_bytes());
        out[8..16].copy_from_slice(&self.source_timestamp_ns.to_le_bytes());
        out[16] = 16;
        out[17..].copy_from_slice(&self.source_gid);
        out
    }

    /// Reads the 33 bytes back; anything else is refused.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, AttachmentError> {
        let bytes: &[u8; ATTACHMENT_LEN] = bytes
            .try_into()
            .map_err(|_| AttachmentError::Length(bytes.len()))?;
        if bytes[16] != 16 {
            return Err(AttachmentError::GidLength(bytes[16]));
        }
        let mut seq = [0u8; 8];
        seq.copy_from_slice(&bytes[..8]);
        let mut ts = [0u8; 8];
        ts.copy_from_slice(&bytes[8..16]);
        let mut gid = [0u8; 16];
        gid.copy_from_slice(&bytes[17..]);
        Ok(Self {
            sequence_number: i64::from_le_bytes(seq),
            source_timestamp_ns: i64::from_le_bytes(ts),
            source_gid: gid,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The layout of the design document, written out by hand for sequence number 1 at
    /// 2024-01-01T00:00:00Z (1 704 067 200 000 000 000 ns).
    #[test]
    fn bytes_follow_the_design_document() {
        let gid: [u8; 16] = core::array::from_fn(|i| 0xA0 + i as u8);
        let a = Attachment {
            sequence_number: 1,
            source_timestamp_ns: 1_704_067_200_000_000_000,
            source_gid: gid,
        };
        let b = a.to_bytes();
        assert_eq!(&b[..8], &[1, 0, 0, 0, 0, 0, 0, 0]);
        // 1 704 067 200 s × 10⁹ = 0x17A6_1017_0165_0000, least significant byte first.
        assert_eq!(&b[8..16], &[0x00, 0x00, 0x65, 0x01, 0x17, 0x10, 0xA6, 0x17]);
        assert_eq!(b[16], 16);
        assert_eq!(&b[17..], &gid);
        assert_eq!(Attachment::from_bytes(&b), Ok(a));
    }

    #[test]
    fn malformed_attachments_are_refused() {
        assert_eq!(
            Attachment::from_bytes(&[0; 32]),
            Err(AttachmentError::Length(32))
        );
        let mut b = Attachment {
            sequence_number: 7,
            source_timestamp_ns: 1,
            source_gid: [0; 16],
        }
        .to_bytes();
        b[16] = 15;
        assert_eq!(
            Attachment::from_bytes(&b),
            Err(AttachmentError::GidLength(15))
        );
    }
}
