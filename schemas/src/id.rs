use std::fmt;
use std::sync::Arc;

use serde::{Deserialize, Serialize};

/// A vehicle (or cooperative target) identifier: `[a-z0-9_-]{1,32}`.
///
/// The same string names the vehicle in logs, in zenoh key expressions and in
/// iceoryx2 service names, which is why the alphabet is this narrow.
///
/// Shared, not owned: every message, key and map entry carries one, and a host of a
/// thousand vehicles clones them millions of times a second (a count, not a copy).
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct VehicleId(Arc<str>);

/// Why a string is not a [`VehicleId`].
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum VehicleIdError {
    /// The identifier is empty.
    #[error("vehicle id is empty")]
    Empty,
    /// The identifier is longer than 32 bytes.
    #[error("vehicle id {0:?} is longer than 32 characters")]
    TooLong(String),
    /// The identifier contains a character outside `[a-z0-9_-]`.
    #[error("vehicle id {id:?} contains {bad:?}; allowed are a-z, 0-9, '_' and '-'")]
    BadCharacter {
        /// The rejected identifier.
        id: String,
        /// The first offending character.
        bad: char,
    },
}

impl VehicleId {
    /// Longest accepted identifier, in bytes.
    pub const MAX_LEN: usize = 32;

    /// Checks `id` and wraps it.
    pub fn new(id: impl Into<String>) -> Result<Self, VehicleIdError> {
        let id = id.into();
        if id.is_empty() {
            return Err(VehicleIdError::Empty);
        }
        if let Some(bad) = id
            .chars()
            .find(|c| !(c.is_ascii_lowercase() || c.is_ascii_digit() || *c == '_' || *c == '-'))
        {
            return Err(VehicleIdError::BadCharacter { id, bad });
        }
        if id.len() > Self::MAX_LEN {
            return Err(VehicleIdError::TooLong(id));
        }
        Ok(Self(Arc::from(id)))
    }

    /// The identifier as a string slice.
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl TryFrom<String> for VehicleId {
    type Error = VehicleIdError;
    fn try_from(value: String) -> Result<Self, Self::Error> {
        Self::new(value)
    }
}

impl TryFrom<&str> for VehicleId {
    type Error = VehicleIdError;
    fn try_from(value: &str) -> Result<Self, Self::Error> {
        Self::new(value)
    }
}

impl From<VehicleId> for String {
    fn from(value: VehicleId) -> Self {
        value.0.as_ref().to_owned()
    }
}

impl std::str::FromStr for VehicleId {
    type Err = VehicleIdError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::new(s)
    }
}

impl fmt::Display for VehicleId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl AsRef<str> for VehicleId {
    fn as_ref(&self) -> &str {
        &self.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn accepts_the_documented_alphabet() {
        for ok in ["uav-1", "ugv_2", "a", "0", &"x".repeat(32)] {
            assert_eq!(
                VehicleId::new(ok).map(|v| v.to_string()),
                Ok(ok.to_string())
            );
        }
    }

    #[test]
    fn rejects_each_failure_with_its_own_variant() {
        assert_eq!(VehicleId::new(""), Err(VehicleIdError::Empty));
        assert!(matches!(
            VehicleId::new("x".repeat(33)),
            Err(VehicleIdError::TooLong(_))
        ));
        assert!(matches!(
            VehicleId::new("UAV-1"),
            Err(VehicleIdError::BadCharacter { bad: 'U', .. })
        ));
        assert!(matches!(
            VehicleId::new("uav/1"),
            Err(VehicleIdError::BadCharacter { bad: '/', .. })
        ));
        assert!(matches!(
            VehicleId::new("uav 1"),
            Err(VehicleIdError::BadCharacter { bad: ' ', .. })
        ));
    }
}
