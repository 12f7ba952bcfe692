//! What happened to a frame or a stream sample that did not reach the estimate: one
//! vocabulary for the engine that decides it and every tool that counts or explains it
//! (`calibrate`'s table and JSON, `status`, the calibrator's [`Status`](crate::Status), the
//! state file, the report, ROS 2's `/diagnostics`, Foxglove).
//!
//! Each fate serialises as its stable snake_case key (`"gimbal_gap"`), in JSON and in
//! postcard alike, and orders by that key, so that maps of counts print in the order
//! they always have.
//!
//! # Examples
//!
//! ```
//! use boresight_schemas::fate::{FrameCounts, FrameReject, Stream};
//!
//! let mut rejected = FrameCounts::new();
//! *rejected.entry(FrameReject::GapTooLong(Stream::Gimbal)).or_default() += 1;
//! assert_eq!(serde_json::to_string(&rejected).unwrap(), r#"{"gimbal_gap":1}"#);
//! assert_eq!(FrameReject::from_key("gimbal_gap"), Some(FrameReject::GapTooLong(Stream::Gimbal)));
//! ```

use std::cmp::Ordering;
use std::collections::BTreeMap;
use std::fmt;

use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// How many frames or samples met one fate.
pub type Count = u64;

/// Frames rejected, by reason, in key order.
pub type FrameCounts = BTreeMap<FrameReject, Count>;

/// Stream samples left out, by reason, in key order.
pub type SampleCounts = BTreeMap<SampleReject, Count>;

/// A stream a frame depends on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Stream {
    /// Camera intrinsics.
    Camera,
    /// Vehicle attitude.
    Attitude,
    /// Gimbal encoders.
    Gimbal,
    /// The vehicle's own GNSS.
    OwnGeo,
    /// The target's GNSS.
    TargetGeo,
}

impl Stream {
    /// Every stream.
    pub const ALL: [Self; 5] = [
        Self::Camera,
        Self::Attitude,
        Self::Gimbal,
        Self::OwnGeo,
        Self::TargetGeo,
    ];

    /// The stream's name in keys: `own_geo`.
    pub fn key(self) -> &'static str {
        match self {
            Self::Camera => "camera",
            Self::Attitude => "attitude",
            Self::Gimbal => "gimbal",
            Self::OwnGeo => "own_geo",
            Self::TargetGeo => "target_geo",
        }
    }
}

/// Why a frame gave no observation.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum FrameReject {
    /// The stream has no sample on one side of the frame.
    NotBracketed(Stream),
    /// The stream's samples around the frame are further apart than the limit.
    GapTooLong(Stream),
    /// No fix names the tracked target.
    UnknownTarget,
    /// The tracked pixel lies outside the image.
    PixelOutsideImage,
    /// The target is closer to the pod than the minimum range.
    TooClose,
    /// The residual is too large for the rest of the data (a wrong-object lock).
    Outlier,
    /// The target's broadcast positions disagree with what the pod sees.
    SuspectTarget,
    /// Two tracks for the target disagree around the frame: neither is believed.
    TargetConflict,
    /// Lost before the calibrator read it: the calibrator fell behind its input.
    DroppedEvents,
}

impl FrameReject {
    /// Every reason.
    pub const ALL: [Self; 17] = [
        Self::NotBracketed(Stream::Camera),
        Self::NotBracketed(Stream::Attitude),
        Self::NotBracketed(Stream::Gimbal),
        Self::NotBracketed(Stream::OwnGeo),
        Self::NotBracketed(Stream::TargetGeo),
        Self::GapTooLong(Stream::Camera),
        Self::GapTooLong(Stream::Attitude),
        Self::GapTooLong(Stream::Gimbal),
        Self::GapTooLong(Stream::OwnGeo),
        Self::GapTooLong(Stream::TargetGeo),
        Self::UnknownTarget,
        Self::PixelOutsideImage,
        Self::TooClose,
        Self::Outlier,
        Self::SuspectTarget,
        Self::TargetConflict,
        Self::DroppedEvents,
    ];

    /// The stable key (the serde name): `gimbal_gap`.
    pub fn key(self) -> &'static str {
        use Stream::*;
        match self {
            Self::NotBracketed(Camera) => "camera_not_bracketed",
            Self::NotBracketed(Attitude) => "attitude_not_bracketed",
            Self::NotBracketed(Gimbal) => "gimbal_not_bracketed",
            Self::NotBracketed(OwnGeo) => "own_geo_not_bracketed",
            Self::NotBracketed(TargetGeo) => "target_geo_not_bracketed",
            Self::GapTooLong(Camera) => "camera_gap",
            Self::GapTooLong(Attitude) => "attitude_gap",
            Self::GapTooLong(Gimbal) => "gimbal_gap",
            Self::GapTooLong(OwnGeo) => "own_geo_gap",
            Self::GapTooLong(TargetGeo) => "target_geo_gap",
            Self::UnknownTarget => "unknown_target",
            Self::PixelOutsideImage => "pixel_outside_image",
            Self::TooClose => "too_close",
            Self::Outlier => "outlier",
            Self::SuspectTarget => "suspect_target",
            Self::TargetConflict => "target_conflict",
            Self::DroppedEvents => "dropped_events",
        }
    }

    /// The reason of a key, if it is one.
    pub fn from_key(key: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|r| r.key() == key)
    }

    /// What the reason means, in words for a reader of the report.
    pub fn sentence(self) -> &'static str {
        match self {
            Self::NotBracketed(_) => {
                "a stream has no sample on one side of the frame (start or end of a stream)"
            }
            Self::GapTooLong(_) => "samples around the frame too far apart",
            Self::UnknownTarget => "the tracked target never sent a position",
            Self::PixelOutsideImage => "tracked pixel outside the image",
            Self::TooClose => "target closer than the minimum range",
            Self::Outlier => {
                "residual far beyond the rest of the data (the tracker held something other \
                 than the target)"
            }
            Self::SuspectTarget => {
                "the target's broadcast positions disagree with what the pod sees"
            }
            Self::TargetConflict => {
                "two tracks for the target disagree around the frame (two sources, or a \
                 receiver jumping between fixes): neither is believed"
            }
            Self::DroppedEvents => {
                "lost before the calibrator read it (the calibrator fell behind its input)"
            }
        }
    }
}

/// What became of a frame: in the estimate, or left out and why.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum FrameFate {
    /// In the estimate.
    Used,
    /// Left out, for this reason.
    Rejected(FrameReject),
}

impl FrameFate {
    /// The stable key: `used`, or the reason's key.
    pub fn key(self) -> &'static str {
        match self {
            Self::Used => "used",
            Self::Rejected(reason) => reason.key(),
        }
    }

    /// The fate of a key, if it is one.
    pub fn from_key(key: &str) -> Option<Self> {
        match key {
            "used" => Some(Self::Used),
            other => FrameReject::from_key(other).map(Self::Rejected),
        }
    }

    /// Whether the frame is in the estimate.
    pub fn is_used(self) -> bool {
        self == Self::Used
    }
}

/// Why a stream sample was left out before it could reach a frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum SampleReject {
    /// Two or more samples of one stream share a stamp with different values: none of them
    /// is believed (a second producer, a replay).
    ConflictingStamp(Stream),
    /// A fix stamped far from the frames.
    GeoStampImplausible,
    /// A fix too far from the stream's previous one for the time between them.
    GeoJumpImplausible,
}

impl SampleReject {
    /// Every reason.
    pub const ALL: [Self; 7] = [
        Self::ConflictingStamp(Stream::Camera),
        Self::ConflictingStamp(Stream::Attitude),
        Self::ConflictingStamp(Stream::Gimbal),
        Self::ConflictingStamp(Stream::OwnGeo),
        Self::ConflictingStamp(Stream::TargetGeo),
        Self::GeoStampImplausible,
        Self::GeoJumpImplausible,
    ];

    /// The stable key (the serde name): `attitude_conflicting_stamp`.
    pub fn key(self) -> &'static str {
        use Stream::*;
        match self {
            Self::ConflictingStamp(Camera) => "camera_conflicting_stamp",
            Self::ConflictingStamp(Attitude) => "attitude_conflicting_stamp",
            Self::ConflictingStamp(Gimbal) => "gimbal_conflicting_stamp",
            Self::ConflictingStamp(OwnGeo) => "own_geo_conflicting_stamp",
            Self::ConflictingStamp(TargetGeo) => "target_geo_conflicting_stamp",
            Self::GeoStampImplausible => "geo_stamp_implausible",
            Self::GeoJumpImplausible => "geo_jump_implausible",
        }
    }

    /// The reason of a key, if it is one.
    pub fn from_key(key: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|r| r.key() == key)
    }

    /// What the reason means, in words.
    pub fn sentence(self) -> &'static str {
        match self {
            Self::ConflictingStamp(_) => {
                "samples of one stream with one stamp and different values (a second producer)"
            }
            Self::GeoStampImplausible => "a fix stamped far from the frames",
            Self::GeoJumpImplausible => "a fix implausibly far from the previous one",
        }
    }
}

/// Order, display and serde by the key, for both kinds of fate.
macro_rules! keyed {
    ($ty:ident, $what:literal) => {
        impl Ord for $ty {
            fn cmp(&self, other: &Self) -> Ordering {
                self.key().cmp(other.key())
            }
        }

        impl PartialOrd for $ty {
            fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
                Some(self.cmp(other))
            }
        }

        impl fmt::Display for $ty {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str(self.key())
            }
        }

        impl Serialize for $ty {
            fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
                serializer.serialize_str(self.key())
            }
        }

        impl<'de> Deserialize<'de> for $ty {
            fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
                struct Key;
                impl serde::de::Visitor<'_> for Key {
                    type Value = $ty;
                    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                        f.write_str($what)
                    }
                    fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<$ty, E> {
                        $ty::from_key(v).ok_or_else(|| {
                            E::unknown_variant(
                                v,
                                &[concat!("one of ", stringify!($ty), "::ALL's keys")],
                            )
                        })
                    }
                }
                deserializer.deserialize_str(Key)
            }
        }
    };
}

keyed!(FrameReject, "a frame's reject reason, e.g. \"gimbal_gap\"");
keyed!(
    SampleReject,
    "a sample's reject reason, e.g. \"geo_jump_implausible\""
);
keyed!(FrameFate, "a frame's fate, \"used\" or a reject reason");

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_keys_are_unique_round_trip_and_order_the_reasons() {
        let keys: Vec<&str> = FrameReject::ALL.iter().map(|r| r.key()).collect();
        let mut sorted = keys.clone();
        sorted.sort_unstable();
        sorted.dedup();
        assert_eq!(sorted.len(), keys.len(), "duplicate keys: {keys:?}");
        for r in FrameReject::ALL {
            assert_eq!(FrameReject::from_key(r.key()), Some(r));
            let json = serde_json::to_string(&r).unwrap();
            assert_eq!(json, format!("\"{}\"", r.key()));
            assert_eq!(serde_json::from_str::<FrameReject>(&json).unwrap(), r);
            let bytes = postcard::to_stdvec(&r).unwrap();
            assert_eq!(
                bytes,
                postcard::to_stdvec(r.key()).unwrap(),
                "postcard as the key"
            );
            assert_eq!(postcard::from_bytes::<FrameReject>(&bytes).unwrap(), r);
            assert!(!r.sentence().is_empty(), "{r} has no sentence");
            assert!(r.key().bytes().all(|b| b.is_ascii_lowercase() || b == b'_'));
        }
        let mut by_ord = FrameReject::ALL.to_vec();
        by_ord.sort();
        let ordered: Vec<&str> = by_ord.iter().map(|r| r.key()).collect();
        assert_eq!(ordered, sorted, "the order is the keys' order");
        assert_eq!(FrameReject::from_key("gimbal"), None);
        assert!(serde_json::from_str::<FrameReject>("\"gimbal\"").is_err());
    }

    #[test]
    fn a_fate_is_used_or_a_reason_under_its_key() {
        assert_eq!(FrameFate::from_key("used"), Some(FrameFate::Used));
        assert!(FrameFate::Used.is_used());
        for r in FrameReject::ALL {
            let fate = FrameFate::Rejected(r);
            assert_eq!(fate.key(), r.key());
            assert_eq!(FrameFate::from_key(r.key()), Some(fate));
            assert!(!fate.is_used());
            let json = serde_json::to_string(&fate).unwrap();
            assert_eq!(serde_json::from_str::<FrameFate>(&json).unwrap(), fate);
        }
        assert!(FrameReject::ALL.iter().all(|r| r.key() != "used"));
        assert_eq!(FrameFate::from_key("rejected"), None);
    }

    #[test]
    fn sample_keys_are_unique_and_round_trip() {
        let mut keys: Vec<&str> = SampleReject::ALL.iter().map(|r| r.key()).collect();
        keys.sort_unstable();
        keys.dedup();
        assert_eq!(keys.len(), SampleReject::ALL.len());
        for r in SampleReject::ALL {
            assert_eq!(SampleReject::from_key(r.key()), Some(r));
            let json = serde_json::to_string(&r).unwrap();
            assert_eq!(serde_json::from_str::<SampleReject>(&json).unwrap(), r);
            assert!(!r.sentence().is_empty());
        }
    }

    /// The counts' JSON is the map of keys it was when the keys were strings.
    #[test]
    fn counts_serialise_as_a_map_of_keys_in_key_order() {
        let mut c = FrameCounts::new();
        c.insert(FrameReject::Outlier, 3);
        c.insert(FrameReject::GapTooLong(Stream::TargetGeo), 2);
        c.insert(FrameReject::NotBracketed(Stream::Attitude), 1);
        let json = serde_json::to_string(&c).unwrap();
        assert_eq!(
            json,
            r#"{"attitude_not_bracketed":1,"outlier":3,"target_geo_gap":2}"#
        );
        assert_eq!(serde_json::from_str::<FrameCounts>(&json).unwrap(), c);
    }
}
