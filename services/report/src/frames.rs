//! What became of each camera frame of an offline calibration: used, or rejected and why.
//!
//! The engine's [`CalibrationReport`] keeps the observations it used and counts the
//! rejected frames by reason; a plot that marks rejected frames needs each of them. This
//! module replays the engine's own steps with its public pieces ([`Aligner`],
//! [`build_observation`]) in the engine's order (tracks by stamp, the time offsets the
//! diagnosis applied), then reads the report: the frames whose observations it kept are
//! used, those of a suspect target were left out as such, the rest the outlier gate took.
//! The tally must reproduce the report's counts exactly; if it does not (the engine's
//! pipeline changed under this replay) it is an error, never a plot that lies.

use boresight_engine::align::{Aligner, RejectReason};
use boresight_engine::calibrate::{CalibrationConfig, CalibrationReport};
use boresight_engine::diagnose::OffsetStream;
use boresight_engine::observation::{Observation, build_observation};
use boresight_schemas::fate::FrameCounts;
use boresight_schemas::{Message, Track, VehicleId};

/// One camera frame of the calibrated vehicle.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// The track's stamp as logged, ns since the epoch.
    pub stamp_ns: u64,
    /// The target it tracked.
    pub target: VehicleId,
    /// Its observation, when it made one (alignment rejections make none).
    pub observation: Option<Observation>,
    /// Used in the estimate or not.
    pub outcome: Outcome,
}

/// Whether a frame is in the estimate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Outcome {
    /// In the estimate.
    Used,
    /// Left out, for this reason.
    Rejected(RejectReason),
}

/// The frame accounting disagrees with the calibration it explains.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error(
    "the per-frame replay does not reproduce the calibration: {replayed_used} used and \
     rejected {replayed_rejected:?}, the calibration {report_used} used and rejected \
     {report_rejected:?}"
)]
pub struct AccountingError {
    /// Frames the replay found used.
    pub replayed_used: usize,
    /// Rejections by reason in the replay.
    pub replayed_rejected: FrameCounts,
    /// Frames the calibration used.
    pub report_used: usize,
    /// Rejections by reason in the calibration.
    pub report_rejected: FrameCounts,
}

/// Every frame of `vehicle` in `messages`, in the engine's order, with its outcome in
/// `report` (made from the same messages and `config`).
pub fn account(
    messages: &[Message],
    vehicle: &VehicleId,
    config: &CalibrationConfig,
    report: &CalibrationReport,
) -> Result<Vec<Frame>, AccountingError> {
    let mut aligner = Aligner::new(vehicle.clone(), config.sync);
    let mut tracks: Vec<&Track> = Vec::new();
    for message in messages {
        match message {
            Message::Track(t) if &t.vehicle == vehicle => tracks.push(t),
            other => {
                aligner.push(other);
            }
        }
    }
    // Stable, as the engine's: equal stamps keep their message order.
    tracks.sort_by_key(|t| t.stamp_ns);

    // The time offsets the diagnosis applied, in the engine's own rounding.
    let (mut tracker_late_ns, mut attitude_late_ns) = (0i64, 0i64);
    if let Some(d) = &report.diagnosis {
        for t in d.time_offsets.iter().filter(|t| t.applied) {
            let late_ns = (t.late_s * 1e9).round() as i64;
            match t.stream {
                OffsetStream::Tracker => tracker_late_ns = late_ns,
                OffsetStream::Attitude => attitude_late_ns = late_ns,
            }
        }
    }
    aligner.set_attitude_late_ns(attitude_late_ns);

    let suspect = |target: &VehicleId| report.suspect_targets.iter().any(|s| &s.target == target);
    let mut kept = report.observations.iter().peekable();
    let mut frames = Vec::with_capacity(tracks.len());
    for track in tracks {
        let shifted = Track {
            stamp_ns: track.stamp_ns.saturating_add_signed(-tracker_late_ns),
            ..track.clone()
        };
        let observed = aligner
            .align(&shifted)
            .and_then(|inputs| Ok(build_observation(&inputs, config.geodesy, &config.weights)?));
        let (observation, outcome) = match observed {
            Err(reason) => (None, Outcome::Rejected(reason)),
            Ok(obs) => {
                // The report keeps its observations in this same order; the same
                // arithmetic on the same inputs gives the same bits.
                let outcome = if kept.peek().is_some_and(|k| **k == obs) {
                    kept.next();
                    Outcome::Used
                } else if suspect(&track.target) {
                    Outcome::Rejected(RejectReason::SuspectTarget)
                } else {
                    Outcome::Rejected(RejectReason::Outlier)
                };
                (Some(obs), outcome)
            }
        };
        frames.push(Frame {
            stamp_ns: track.stamp_ns,
            target: track.target.clone(),
            observation,
            outcome,
        });
    }

    let replayed_used = frames.iter().filter(|f| f.outcome == Outcome::Used).count();
    let mut replayed_rejected = FrameCounts::new();
    for f in &frames {
        if let Outcome::Rejected(reason) = f.outcome {
            *replayed_rejected.entry(reason.fate()).or_default() += 1;
        }
    }
    if replayed_used != report.used() || replayed_rejected != report.rejected {
        return Err(AccountingError {
            replayed_used,
            replayed_rejected,
            report_used: report.used(),
            report_rejected: report.rejected.clone(),
        });
    }
    Ok(frames)
}
