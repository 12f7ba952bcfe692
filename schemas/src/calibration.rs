//! What calibrators publish: the calibration of one vehicle's pod, and its status.

use serde::{Deserialize, Serialize};

use crate::fate::{Count, FrameReject, SampleReject};
use crate::{MessageKind, ValidationError, VehicleId};

/// The latest calibration of one vehicle's pod (zenoh `boresight/v1/<vehicle>/calibration`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    /// The calibrated vehicle.
    pub vehicle: VehicleId,
    /// Exposure time of the newest frame in the estimate, ns since the Unix epoch (GNSS time).
    pub stamp_ns: u64,
    /// `R_pod_body` as a unit quaternion, scalar first `[w, x, y, z]`.
    pub pod_from_body_wxyz: [f64; 4],
    /// Installation error 3-2-1 yaw, radians.
    pub yaw_rad: f64,
    /// Installation error 3-2-1 pitch, radians.
    pub pitch_rad: f64,
    /// Installation error 3-2-1 roll, radians.
    pub roll_rad: f64,
    /// 1σ of yaw, pitch, roll, radians.
    pub sigma_rad: [f64; 3],
    /// Whether all three axes are determined by the data.
    pub observable: bool,
    /// The body-frame axis held at the prior when not observable (unit vector).
    pub held_axis_body: Option<[f64; 3]>,
    /// σ of yaw and pitch are under the configured threshold: the calibration is usable.
    pub converged: bool,
    /// The data disagree with the previously persisted calibration by more than the
    /// configured number of σ (pod re-mounted, damper deformed): recalibrating.
    pub change_detected: bool,
    /// Observations in the estimate.
    pub observations_used: u64,
    /// Frames rejected (alignment, outliers) since start.
    pub observations_rejected: u64,
    /// The paper's statistical yaw, radians (comparison only).
    pub statistical_yaw_rad: f64,
    /// The paper's statistical pitch, radians (comparison only).
    pub statistical_pitch_rad: f64,
    /// Observations contributed per target, in id order.
    pub targets: Vec<TargetCount>,
    /// Targets whose broadcast positions disagree with what the pod sees (a spoofed or
    /// wrongly-datumed fix, a receiver jump), excluded from the estimate, in id order.
    #[serde(default)]
    pub suspect_targets: Vec<VehicleId>,
    /// How late the tracker's and the gimbal's stamps are against the flight controller's
    /// clock, as the frames so far show it (`None` until enough frames); applied to the
    /// calibration when beyond 5σ.
    #[serde(default)]
    pub time_offsets_s: Option<TimeOffsets>,
}

/// Stream time offsets, each `[value, 1σ]` in seconds; positive: that stream's stamps are
/// late against the instant they describe (attitude and GNSS are the reference).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TimeOffsets {
    /// The tracker's (CAMERA_TRACKING_IMAGE_STATUS carries no stamp of its own).
    pub track: [f64; 2],
    /// The gimbal encoders'.
    pub gimbal: [f64; 2],
}

/// How many observations a target contributed.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct TargetCount {
    /// The target vehicle.
    pub target: VehicleId,
    /// Observations from it.
    pub observations: u64,
}

/// Health of one calibrator (zenoh `boresight/v1/<vehicle>/status`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Status {
    /// The calibrator's vehicle.
    pub vehicle: VehicleId,
    /// Wall-clock time of the report, ns since the Unix epoch.
    pub stamp_ns: u64,
    /// The target the tracker follows now, if any.
    pub current_target: Option<VehicleId>,
    /// Targets whose geo is subscribed.
    pub subscribed_targets: Vec<VehicleId>,
    /// Targets that vanished (liveliness lost or geo silent), in id order.
    pub lost_targets: Vec<VehicleId>,
    /// Messages received on the vehicle's own streams.
    pub own_messages: u64,
    /// Geo fixes received from peers.
    pub peer_fixes: u64,
    /// Payloads that failed to decode or validate, dropped.
    pub bad_payloads: u64,
    /// Frames rejected, by reason, in key order (frames the calibrator lost before reading
    /// them, [`FrameReject::DroppedEvents`], last).
    pub rejected: Vec<(FrameReject, Count)>,
    /// Targets whose broadcast positions disagree with what the pod sees, excluded from
    /// the estimate, in id order (as the calibration's `suspect_targets`).
    #[serde(default)]
    pub suspect_targets: Vec<VehicleId>,
    /// Stream samples left out before they could reach a frame (a fix stamped far from the
    /// frames or implausibly far from the previous one, same-stamp samples that disagree),
    /// by reason, in key order. Frames are in `rejected`.
    #[serde(default)]
    pub rejected_samples: Vec<(SampleReject, Count)>,
    /// Own-stream samples lost before the calibrator read them: gaps in a producer's
    /// sample count (a calibrator that falls behind, e.g. stopped, loses the oldest
    /// samples). On the fleet services the count is the host's, of any hosted vehicle.
    #[serde(default)]
    pub lost_own_samples: u64,
    /// Own streams on which more than one producer published in the last few seconds
    /// (two processes claiming the vehicle's attitude, say), in kind order; empty when
    /// each stream has one producer.
    #[serde(default)]
    pub multiple_producers: Vec<MessageKind>,
    /// State-file writes that failed since start (read-only or full state directory,
    /// missing permissions): the calibration goes on, but a restart would lose it.
    #[serde(default)]
    pub state_write_failures: u64,
    /// The latest failed write, while writing still fails (`None` once a write works
    /// again).
    #[serde(default)]
    pub state_write_error: Option<StateWriteError>,
}

/// Why the calibrator's state file could not be written.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct StateWriteError {
    /// The state file.
    pub path: String,
    /// What kind of failure.
    pub kind: StateWriteErrorKind,
    /// The operating system's message, with the step that failed.
    pub message: String,
}

/// Kinds of state-write failure a user can act on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StateWriteErrorKind {
    /// The file system is mounted read-only.
    ReadOnly,
    /// No space (or no inodes, or over quota) left.
    NoSpace,
    /// The directory or file may not be written by this user.
    PermissionDenied,
    /// Anything else (see the message).
    Other,
}

impl StateWriteErrorKind {
    /// The kind of an I/O error.
    pub fn of(e: &std::io::Error) -> Self {
        use std::io::ErrorKind as K;
        match e.kind() {
            K::ReadOnlyFilesystem => Self::ReadOnly,
            K::StorageFull | K::QuotaExceeded => Self::NoSpace,
            K::PermissionDenied => Self::PermissionDenied,
            _ => Self::Other,
        }
    }

    /// Short name, as serialized.
    pub fn key(self) -> &'static str {
        match self {
            Self::ReadOnly => "read_only",
            Self::NoSpace => "no_space",
            Self::PermissionDenied => "permission_denied",
            Self::Other => "other",
        }
    }
}

impl std::fmt::Display for StateWriteError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} ({}): {}", self.path, self.kind.key(), self.message)
    }
}

fn finite(field: &'static str, v: f64) -> Result<(), ValidationError> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(ValidationError::NonFinite { field })
    }
}

impl Calibration {
    /// Checks every number is finite and the quaternion is unit.
    pub fn validate(&self) -> Result<(), ValidationError> {
        for v in self.pod_from_body_wxyz {
            finite("pod_from_body_wxyz", v)?;
        }
        let norm = self
            .pod_from_body_wxyz
            .iter()
            .map(|v| v * v)
            .sum::<f64>()
            .sqrt();
        if (norm - 1.0).abs() > 1e-6 {
            return Err(ValidationError::NotUnitQuaternion(norm));
        }
        finite("yaw_rad", self.yaw_rad)?;
        finite("pitch_rad", self.pitch_rad)?;
        finite("roll_rad", self.roll_rad)?;
        for v in self.sigma_rad {
            finite("sigma_rad", v)?;
        }
        if let Some(t) = &self.time_offsets_s {
            for v in t.track {
                finite("time_offsets_s.track", v)?;
            }
            for v in t.gimbal {
                finite("time_offsets_s.gimbal", v)?;
            }
        }
        Ok(())
    }
}
