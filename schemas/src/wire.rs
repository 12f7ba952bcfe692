//! The one binary codec: a postcard-encoded value behind a version number.
//!
//! Layout: `varint(u16) WIRE_VERSION` then the postcard encoding of the payload. The
//! version comes first so that a reader can refuse a newer format before it tries to
//! make sense of the rest. Trailing bytes are an error: a frame carries exactly one value.

use serde::{Serialize, de::DeserializeOwned};

use crate::{Message, ValidationError};

/// Version of the wire layout this build reads and writes.
pub const WIRE_VERSION: u16 = 1;

/// Why bytes are not a valid wire frame.
#[derive(Debug, thiserror::Error)]
pub enum DecodeError {
    /// The frame is empty or ends inside the version number.
    #[error("frame too short to hold a version number")]
    MissingVersion,
    /// The frame was written by a different wire version.
    #[error("wire version {found} is not supported (this build reads {WIRE_VERSION})")]
    UnsupportedVersion {
        /// The version found in the frame.
        found: u16,
    },
    /// The payload does not decode as the expected type.
    #[error("malformed payload: {0}")]
    Malformed(#[source] postcard::Error),
    /// Bytes remain after the payload.
    #[error("{0} trailing bytes after the payload")]
    TrailingBytes(usize),
    /// The payload decoded but is physically unusable.
    #[error("invalid message: {0}")]
    Invalid(#[from] ValidationError),
}

/// Why a value could not be encoded (only a serializer bug or an unrepresentable value).
#[derive(Debug, thiserror::Error)]
#[error("cannot encode: {0}")]
pub struct EncodeError(#[from] postcard::Error);

/// Encodes `value` into a versioned frame.
pub fn encode<T: Serialize>(value: &T) -> Result<Vec<u8>, EncodeError> {
    let mut out = postcard::to_stdvec(&WIRE_VERSION)?;
    out.extend(postcard::to_stdvec(value)?);
    Ok(out)
}

/// Decodes a versioned frame holding exactly one `T`.
pub fn decode<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, DecodeError> {
    let (version, rest): (u16, _) =
        postcard::take_from_bytes(bytes).map_err(|_| DecodeError::MissingVersion)?;
    if version != WIRE_VERSION {
        return Err(DecodeError::UnsupportedVersion { found: version });
    }
    let (value, rest): (T, _) = postcard::take_from_bytes(rest).map_err(DecodeError::Malformed)?;
    if !rest.is_empty() {
        return Err(DecodeError::TrailingBytes(rest.len()));
    }
    Ok(value)
}

/// Decodes a frame holding one [`Message`] and validates it.
pub fn decode_message(bytes: &[u8]) -> Result<Message, DecodeError> {
    let message: Message = decode(bytes)?;
    message.validate()?;
    Ok(message)
}
