//! MAVLink 2 message signing (<https://mavlink.io/en/guide/message_signing.html>) on a live
//! link: incoming frames verified against the link's secret key, outgoing frames signed.
//!
//! The signature arithmetic and the replay rule (a timestamp per `(link id, system,
//! component)` stream that must grow; a new stream no more than a minute behind the newest
//! time seen) are the `mavlink` crate's [`mavlink::SigningData`]. What is ours: the key file,
//! the policy (whether unsigned frames are refused) and telling a forged signature from a
//! replayed one, so each is counted under its own reason.
//!
//! # Examples
//!
//! ```
//! use boresight_mavlink::mavlink::dialects::common::{HEARTBEAT_DATA, MavMessage};
//! use boresight_mavlink::signing::{SecretKey, Signer, SignatureRefusal};
//! use boresight_mavlink::encode_frame_v2;
//!
//! let key = SecretKey::from_hex(&"ab".repeat(32)).unwrap();
//! let ours = Signer::new(key.clone(), 0, true);
//! let theirs = Signer::new(key, 1, true);
//! let heartbeat = MavMessage::HEARTBEAT(HEARTBEAT_DATA::default());
//!
//! let signed = ours.encode(9, 191, 0, &heartbeat);
//! assert_eq!(theirs.verify(&signed), Ok(()));
//! // The same frame again is a replay.
//! assert_eq!(theirs.verify(&signed), Err(SignatureRefusal::Replayed));
//! // An unsigned frame is refused when signing is required.
//! let unsigned = encode_frame_v2(9, 191, 1, &heartbeat);
//! assert_eq!(theirs.verify(&unsigned), Err(SignatureRefusal::Unsigned));
//! ```

use std::fmt;
use std::path::{Path, PathBuf};

use mavlink::consts::MAX_FRAME_SIZE;
use mavlink::consts::v2::{IFLAG_SIGNED, SIGNATURE_VALUE_SIZE};
use mavlink::{MAVLinkV2MessageRaw, MavHeader, SigningConfig, SigningData};
use serde::{Deserialize, Serialize};

use crate::frame::STX_V2;

/// A link's 32-byte secret key. Its `Debug` never shows the bytes.
#[derive(Clone, PartialEq, Eq)]
pub struct SecretKey([u8; 32]);

impl fmt::Debug for SecretKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("SecretKey(..)")
    }
}

/// Why a key could not be had.
#[derive(Debug, thiserror::Error)]
pub enum KeyError {
    /// The key file could not be read.
    #[error("cannot read the MAVLink signing key {path}")]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// The text is not 64 hexadecimal digits.
    #[error("a MAVLink signing key is 64 hexadecimal digits (32 bytes); {0}")]
    Format(&'static str),
}

impl SecretKey {
    /// From 64 hexadecimal digits (surrounding whitespace ignored), the form
    /// `sha256sum` prints, so a MAVProxy/QGroundControl passphrase converts with
    /// `printf %s "$PASSPHRASE" | sha256sum`.
    pub fn from_hex(text: &str) -> Result<Self, KeyError> {
        let text = text.trim();
        let text = text.split_whitespace().next().unwrap_or_default();
        if text.len() != 64 {
            return Err(KeyError::Format("wrong length"));
        }
        let mut key = [0u8; 32];
        for (byte, pair) in key.iter_mut().zip(text.as_bytes().chunks(2)) {
            let digits = std::str::from_utf8(pair).map_err(|_| KeyError::Format("not ASCII"))?;
            *byte = u8::from_str_radix(digits, 16)
                .map_err(|_| KeyError::Format("not a hexadecimal digit"))?;
        }
        Ok(Self(key))
    }

    /// Reads the key from a file holding its 64 hexadecimal digits.
    pub fn from_file(path: &Path) -> Result<Self, KeyError> {
        let text = std::fs::read_to_string(path).map_err(|source| KeyError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_hex(&text)
    }
}

/// The `[signing]` section of the bridge configuration (docs/MAVLINK.md "Signing").
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SigningSettings {
    /// File holding the link's secret key as 64 hexadecimal digits. Never in the
    /// configuration itself, so the configuration can be shared.
    pub key_file: PathBuf,
    /// Refuse unsigned frames (and MAVLink 1, which cannot be signed). Default true: a
    /// link that accepts unsigned frames anyway is only as safe as one without a key.
    #[serde(default = "yes")]
    pub require_signed: bool,
    /// Sign every frame the bridge sends (default true).
    #[serde(default = "yes")]
    pub sign_outgoing: bool,
    /// The link id our signatures carry (default 0).
    #[serde(default)]
    pub link_id: u8,
}

fn yes() -> bool {
    true
}

/// Why a received frame was refused by the signing policy.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum SignatureRefusal {
    /// No signature (or MAVLink 1) where one is required.
    #[error("unsigned frame on a link that requires signing")]
    Unsigned,
    /// The signature does not match the key: another key, or altered bytes.
    #[error("signature does not match the link key")]
    BadSignature,
    /// A valid signature whose timestamp is not newer than the last from its stream (or a
    /// new stream more than a minute old): a replay.
    #[error("signature timestamp is old: replayed frame")]
    Replayed,
}

impl SignatureRefusal {
    /// A stable snake_case key for counting, beside the decoder's other reasons.
    pub fn key(self) -> &'static str {
        match self {
            Self::Unsigned => "unsigned",
            Self::BadSignature => "bad_signature",
            Self::Replayed => "replayed_signature",
        }
    }
}

/// Verifies and signs the frames of one link.
pub struct Signer {
    key: SecretKey,
    require_signed: bool,
    data: SigningData,
}

impl fmt::Debug for Signer {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Signer")
            .field("require_signed", &self.require_signed)
            .finish_non_exhaustive()
    }
}

impl Signer {
    /// A signer for a link; every frame it encodes is signed with `link_id`.
    pub fn new(key: SecretKey, link_id: u8, require_signed: bool) -> Self {
        let config = SigningConfig::new(key.0, link_id, true, !require_signed);
        Self {
            key,
            require_signed,
            data: SigningData::from_config(config),
        }
    }

    /// From the configuration section (reads the key file).
    pub fn from_settings(settings: &SigningSettings) -> Result<Self, KeyError> {
        let key = SecretKey::from_file(&settings.key_file)?;
        Ok(Self::new(key, settings.link_id, settings.require_signed))
    }

    /// Checks one whole, checksum-valid frame (as [`crate::decode_frame`] delimited it).
    pub fn verify(&self, frame: &[u8]) -> Result<(), SignatureRefusal> {
        let signed = frame.first() == Some(&STX_V2)
            && frame.get(2).is_some_and(|flags| flags & IFLAG_SIGNED != 0);
        if !signed {
            return if self.require_signed {
                Err(SignatureRefusal::Unsigned)
            } else {
                Ok(())
            };
        }
        let mut bytes = [0u8; MAX_FRAME_SIZE];
        let Some(dest) = bytes.get_mut(..frame.len()) else {
            return Err(SignatureRefusal::BadSignature);
        };
        dest.copy_from_slice(frame);
        let raw = MAVLinkV2MessageRaw::from_bytes_unparsed(bytes);
        let mut expected = [0u8; SIGNATURE_VALUE_SIZE];
        raw.calculate_signature(&self.key.0, &mut expected);
        if expected != raw.signature_value() {
            return Err(SignatureRefusal::BadSignature);
        }
        // The signature is genuine, so a refusal here can only be its timestamp.
        if self.data.verify_signature(&raw) {
            Ok(())
        } else {
            Err(SignatureRefusal::Replayed)
        }
    }

    /// Serialises `message` as a signed MAVLink 2 frame.
    pub fn encode(
        &self,
        system_id: u8,
        component_id: u8,
        sequence: u8,
        message: &mavlink::dialects::common::MavMessage,
    ) -> Vec<u8> {
        let header = MavHeader {
            system_id: u32::from(system_id),
            component_id,
            sequence,
        };
        let mut out = Vec::with_capacity(MAX_FRAME_SIZE);
        // Writing into a Vec cannot fail; a failure would only mean an empty frame.
        if mavlink::write_v2_msg_signed(&mut out, header, message, Some(&self.data)).is_err() {
            out.clear();
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::{decode_frame, encode_frame_v2};
    use mavlink::dialects::common::{ATTITUDE_DATA, MavMessage};

    fn key(byte: u8) -> SecretKey {
        SecretKey::from_hex(&format!("{byte:02x}").repeat(32)).expect("valid hex")
    }

    fn attitude() -> MavMessage {
        MavMessage::ATTITUDE(ATTITUDE_DATA {
            time_boot_ms: 1234,
            roll: 0.1,
            pitch: -0.2,
            yaw: 0.3,
            ..Default::default()
        })
    }

    #[test]
    fn a_signed_frame_still_decodes_and_verifies_once() {
        let sender = Signer::new(key(7), 3, true);
        let receiver = Signer::new(key(7), 0, true);
        let bytes = sender.encode(5, 1, 9, &attitude());
        let (frame, len) = decode_frame(&bytes).expect("a valid frame");
        assert_eq!(len, bytes.len());
        assert_eq!(frame.message, attitude());
        assert_eq!(receiver.verify(&bytes), Ok(()));
        assert_eq!(receiver.verify(&bytes), Err(SignatureRefusal::Replayed));
        // The next frame from the same stream carries a newer timestamp.
        let next = sender.encode(5, 1, 10, &attitude());
        assert_eq!(receiver.verify(&next), Ok(()));
    }

    #[test]
    fn another_key_or_an_altered_byte_is_a_bad_signature() {
        let receiver = Signer::new(key(7), 0, true);
        let forged = Signer::new(key(8), 0, true).encode(5, 1, 0, &attitude());
        assert_eq!(
            receiver.verify(&forged),
            Err(SignatureRefusal::BadSignature)
        );
        let mut altered = Signer::new(key(7), 0, true).encode(5, 1, 0, &attitude());
        let last = altered.len() - 1;
        altered[last] ^= 0x01;
        assert_eq!(
            receiver.verify(&altered),
            Err(SignatureRefusal::BadSignature)
        );
    }

    #[test]
    fn unsigned_frames_pass_only_when_signing_is_not_required() {
        let unsigned = encode_frame_v2(5, 1, 0, &attitude());
        assert_eq!(
            Signer::new(key(7), 0, true).verify(&unsigned),
            Err(SignatureRefusal::Unsigned)
        );
        assert_eq!(Signer::new(key(7), 0, false).verify(&unsigned), Ok(()));
        // A forged signature is refused even when unsigned frames are allowed.
        let forged = Signer::new(key(8), 0, true).encode(5, 1, 0, &attitude());
        assert_eq!(
            Signer::new(key(7), 0, false).verify(&forged),
            Err(SignatureRefusal::BadSignature)
        );
    }

    #[test]
    fn keys_are_64_hex_digits() {
        assert!(SecretKey::from_hex("00").is_err());
        assert!(SecretKey::from_hex(&"zz".repeat(32)).is_err());
        assert!(SecretKey::from_hex(&format!("{}  -\n", "0f".repeat(32))).is_ok());
        assert_eq!(format!("{:?}", key(1)), "SecretKey(..)");
    }
}
