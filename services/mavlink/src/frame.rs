//! One MAVLink frame from bytes: framing, checksum, message decoding.
//!
//! Written here rather than taken from the `mavlink` crate's readers because those stop
//! at the first I/O error and do not say *why* a frame was refused; a log reader and a
//! live link both need to skip a bad frame, count the reason and go on. The payload is
//! still decoded by the crate (`MavMessage::parse`), so field layouts, MAVLink 2
//! zero-truncation and message extensions are the crate's.

use mavlink::dialects::common::MavMessage;
use mavlink::{MavlinkVersion, Message as _};

/// First byte of a MAVLink 1 frame.
pub const STX_V1: u8 = 0xFE;
/// First byte of a MAVLink 2 frame.
pub const STX_V2: u8 = 0xFD;
/// MAVLink 2 incompatibility flag: the frame carries a 13-byte signature.
const IFLAG_SIGNED: u8 = 0x01;
/// Signature length, bytes (link id, 6-byte timestamp, 6-byte signature).
const SIGNATURE_LEN: usize = 13;
/// Header after the start byte, MAVLink 1: len, seq, sysid, compid, msgid.
const V1_HEADER_LEN: usize = 5;
/// Header after the start byte, MAVLink 2: len, incompat, compat, seq, sysid, compid, msgid×3.
const V2_HEADER_LEN: usize = 9;
/// Checksum length, bytes.
const CRC_LEN: usize = 2;

/// A decoded MAVLink frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// Protocol version the frame was sent with.
    pub version: MavlinkVersion,
    /// Sender system id.
    pub system_id: u8,
    /// Sender component id.
    pub component_id: u8,
    /// Packet sequence number.
    pub sequence: u8,
    /// The message (common dialect, extension fields included).
    pub message: MavMessage,
}

/// Why bytes are not a usable frame. Every variant but [`FrameError::Truncated`] and
/// [`FrameError::BadStart`] knows the frame's length, so a reader can skip exactly it.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    /// Fewer bytes than the header announces.
    #[error("truncated frame: need {needed} bytes, have {available}")]
    Truncated {
        /// Bytes the frame needs.
        needed: usize,
        /// Bytes there are.
        available: usize,
    },
    /// The first byte is neither 0xFE (MAVLink 1) nor 0xFD (MAVLink 2).
    #[error("byte {0:#04x} is not a MAVLink start marker")]
    BadStart(u8),
    /// MAVLink 2 incompatibility flags this reader does not know: the protocol says to drop
    /// such a frame (its layout may differ).
    #[error("unsupported MAVLink 2 incompatibility flags {0:#04x}")]
    UnsupportedFlags(u8),
    /// The checksum does not match a message this dialect knows: corruption.
    #[error("checksum mismatch for message id {id}")]
    CrcMismatch {
        /// Message id in the header.
        id: u32,
        /// Frame length, bytes.
        len: usize,
    },
    /// A message id the common dialect does not define (its checksum cannot be checked).
    #[error("unknown message id {id}")]
    UnknownMessage {
        /// Message id in the header.
        id: u32,
        /// Frame length, bytes.
        len: usize,
    },
    /// The checksum matches but the payload does not decode (bad enum value, oversize).
    #[error("message id {id} does not decode: {reason}")]
    Payload {
        /// Message id in the header.
        id: u32,
        /// Frame length, bytes.
        len: usize,
        /// The decoder's reason.
        reason: String,
    },
}

impl FrameError {
    /// A stable snake_case key for counting.
    pub fn key(&self) -> &'static str {
        match self {
            Self::Truncated { .. } => "truncated",
            Self::BadStart(_) => "bad_start",
            Self::UnsupportedFlags(_) => "unsupported_flags",
            Self::CrcMismatch { .. } => "crc_mismatch",
            Self::UnknownMessage { .. } => "unknown_message",
            Self::Payload { .. } => "payload_error",
        }
    }

    /// Length of the refused frame when the header was sound enough to know it.
    pub fn frame_len(&self) -> Option<usize> {
        match self {
            Self::CrcMismatch { len, .. }
            | Self::UnknownMessage { len, .. }
            | Self::Payload { len, .. } => Some(*len),
            _ => None,
        }
    }
}

/// Whether the common dialect defines `id`.
fn is_known(id: u32) -> bool {
    MavMessage::default_message_from_id(id).is_some()
}

/// Decodes the frame at the start of `bytes`; on success also returns its length.
pub fn decode_frame(bytes: &[u8]) -> Result<(Frame, usize), FrameError> {
    let Some(&start) = bytes.first() else {
        return Err(FrameError::Truncated {
            needed: 1,
            available: 0,
        });
    };
    let (version, header_len) = match start {
        STX_V1 => (MavlinkVersion::V1, V1_HEADER_LEN),
        STX_V2 => (MavlinkVersion::V2, V2_HEADER_LEN),
        other => return Err(FrameError::BadStart(other)),
    };
    let need = |needed: usize| {
        if bytes.len() < needed {
            Err(FrameError::Truncated {
                needed,
                available: bytes.len(),
            })
        } else {
            Ok(())
        }
    };
    need(1 + header_len)?;
    let payload_len = usize::from(bytes[1]);
    let (sequence, system_id, component_id, id, signed) = match version {
        MavlinkVersion::V1 => (bytes[2], bytes[3], bytes[4], u32::from(bytes[5]), false),
        MavlinkVersion::V2 => {
            let incompat = bytes[2];
            if incompat & !IFLAG_SIGNED != 0 {
                return Err(FrameError::UnsupportedFlags(incompat));
            }
            let id = u32::from_le_bytes([bytes[7], bytes[8], bytes[9], 0]);
            (
                bytes[4],
                bytes[5],
                bytes[6],
                id,
                incompat & IFLAG_SIGNED != 0,
            )
        }
    };
    let crc_start = 1 + header_len + payload_len;
    let len = crc_start + CRC_LEN + if signed { SIGNATURE_LEN } else { 0 };
    need(len)?;
    let received = u16::from_le_bytes([bytes[crc_start], bytes[crc_start + 1]]);
    let computed = mavlink::calculate_crc(&bytes[1..crc_start], MavMessage::extra_crc(id));
    if received != computed {
        return Err(if is_known(id) {
            FrameError::CrcMismatch { id, len }
        } else {
            FrameError::UnknownMessage { id, len }
        });
    }
    // The signature is not verified: boresight has no link key, and a tlog records what was
    // received. Its bytes are skipped.
    let payload = &bytes[1 + header_len..crc_start];
    match MavMessage::parse(version, id, payload) {
        Ok(message) => Ok((
            Frame {
                version,
                system_id,
                component_id,
                sequence,
                message,
            },
            len,
        )),
        Err(mavlink::error::ParserError::UnknownMessage { id }) => {
            Err(FrameError::UnknownMessage { id, len })
        }
        Err(e) => Err(FrameError::Payload {
            id,
            len,
            reason: e.to_string(),
        }),
    }
}

/// Serialises `message` as a MAVLink 2 frame (unsigned). For tests, tools and replies.
pub fn encode_frame_v2(
    system_id: u8,
    component_id: u8,
    sequence: u8,
    message: &MavMessage,
) -> Vec<u8> {
    let mut out = Vec::with_capacity(280);
    let header = mavlink::MavHeader {
        system_id: u32::from(system_id),
        component_id,
        sequence,
    };
    // Writing into a Vec cannot fail; a failure would only mean an empty frame.
    if mavlink::write_v2_msg(&mut out, header, message).is_err() {
        out.clear();
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::{ATTITUDE_DATA, GPS_RAW_INT_DATA, HEARTBEAT_DATA};

    fn attitude() -> MavMessage {
        MavMessage::ATTITUDE(ATTITUDE_DATA {
            time_boot_ms: 1234,
            roll: 0.1,
            pitch: -0.2,
            yaw: 0.3,
            rollspeed: 0.0,
            pitchspeed: 0.0,
            yawspeed: 0.0,
        })
    }

    #[test]
    fn round_trips_v2_and_reports_the_length() {
        let bytes = encode_frame_v2(7, 1, 42, &attitude());
        let (frame, len) = decode_frame(&bytes).expect("valid frame");
        assert_eq!(len, bytes.len());
        assert_eq!(
            (frame.system_id, frame.component_id, frame.sequence),
            (7, 1, 42)
        );
        assert_eq!(frame.version, MavlinkVersion::V2);
        assert_eq!(frame.message, attitude());
    }

    #[test]
    fn decodes_mavlink_1() {
        let mut bytes = Vec::new();
        let header = mavlink::MavHeader {
            system_id: 3,
            component_id: 1,
            sequence: 9,
        };
        mavlink::write_v1_msg(&mut bytes, header, &attitude()).expect("write");
        let (frame, len) = decode_frame(&bytes).expect("valid v1 frame");
        assert_eq!(len, bytes.len());
        assert_eq!(frame.version, MavlinkVersion::V1);
        assert_eq!(frame.message, attitude());
    }

    #[test]
    fn keeps_extension_fields() {
        let gps = MavMessage::GPS_RAW_INT(GPS_RAW_INT_DATA {
            alt: 100_000,
            alt_ellipsoid: 145_500,
            h_acc: 700,
            ..Default::default()
        });
        let (frame, _) = decode_frame(&encode_frame_v2(1, 1, 0, &gps)).expect("valid");
        let MavMessage::GPS_RAW_INT(d) = frame.message else {
            panic!("wrong message")
        };
        assert_eq!((d.alt_ellipsoid, d.h_acc), (145_500, 700));
    }

    #[test]
    fn each_failure_has_its_own_variant() {
        let good = encode_frame_v2(1, 1, 0, &attitude());
        assert!(matches!(
            decode_frame(&[]),
            Err(FrameError::Truncated { .. })
        ));
        assert!(matches!(
            decode_frame(&good[..good.len() - 1]),
            Err(FrameError::Truncated { .. })
        ));
        assert_eq!(decode_frame(&[0x55, 1, 2]), Err(FrameError::BadStart(0x55)));
        let mut flags = good.clone();
        flags[2] = 0x04;
        assert_eq!(
            decode_frame(&flags),
            Err(FrameError::UnsupportedFlags(0x04))
        );
        let mut corrupt = good.clone();
        corrupt[12] ^= 0x40;
        assert_eq!(
            decode_frame(&corrupt),
            Err(FrameError::CrcMismatch {
                id: 30,
                len: good.len()
            })
        );
        let mut unknown =
            encode_frame_v2(1, 1, 0, &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()));
        // Message id 60000 is not in the common dialect.
        unknown[7..10].copy_from_slice(&[0x60, 0xEA, 0x00]);
        let len = unknown.len();
        assert_eq!(
            decode_frame(&unknown),
            Err(FrameError::UnknownMessage { id: 60000, len })
        );
    }

    #[test]
    fn skips_a_signature() {
        let mut bytes = encode_frame_v2(1, 1, 0, &attitude());
        bytes[2] |= IFLAG_SIGNED;
        // The incompat flags are covered by the checksum, so re-sign the checksum.
        let crc_start = bytes.len() - CRC_LEN;
        let crc = mavlink::calculate_crc(&bytes[1..crc_start], MavMessage::extra_crc(30));
        bytes[crc_start..].copy_from_slice(&crc.to_le_bytes());
        bytes.extend_from_slice(&[0u8; SIGNATURE_LEN]);
        let (frame, len) = decode_frame(&bytes).expect("signed frame");
        assert_eq!(len, bytes.len());
        assert_eq!(frame.message, attitude());
    }
}
