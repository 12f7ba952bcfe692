//! The estimate and its σ as the data grow: the engine's offline calibration re-run on
//! every message stamped up to each of a fixed number of instants, evenly spaced over the
//! vehicle's frames. Each point is exactly what `calibrate` would have said of the log cut
//! there (the same pipeline, gating and σ layers included), so the curve shows when the
//! answer settled and that the final σ is no accident of the last minute.
//!
//! A fixed number of cuts, not a fixed period: the cost is that many calibrations of at
//! most the whole log, whatever its length.

use boresight_engine::calibrate::{CalibrationConfig, CalibrationReport, calibrate_messages};
use boresight_engine::wahba::{Prior, Solution};
use boresight_schemas::{Message, VehicleId};

/// Cuts of the log re-solved, the last being the whole log.
pub const CUTS: usize = 40;

/// The calibration of the log cut at one instant.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PrefixSolution {
    /// The cut, s after the vehicle's first frame.
    pub t_s: f64,
    /// 3-2-1 yaw, pitch, roll of `R_pod_body`, radians.
    pub euler_rad: [f64; 3],
    /// Their 1σ, radians.
    pub sigma_rad: [f64; 3],
    /// Observations used.
    pub used: usize,
    /// All three axes determined.
    pub observable: bool,
}

impl PrefixSolution {
    fn of(t_s: f64, solution: &Solution, used: usize) -> Self {
        Self {
            t_s,
            euler_rad: [
                solution.euler.yaw_rad,
                solution.euler.pitch_rad,
                solution.euler.roll_rad,
            ],
            sigma_rad: solution.sigma_rad,
            used,
            observable: solution.observable,
        }
    }
}

/// The prefix calibrations of `messages` between `first_ns` and `last_ns` (the vehicle's
/// first and last frame), in time order; cuts with too few frames to calibrate are left
/// out. The last point is `report` itself (the whole log).
pub fn prefix_solutions(
    messages: &[Message],
    vehicle: &VehicleId,
    config: &CalibrationConfig,
    prior: &Prior,
    report: &CalibrationReport,
    first_ns: u64,
    last_ns: u64,
) -> Vec<PrefixSolution> {
    let span_ns = last_ns.saturating_sub(first_ns);
    let mut points = Vec::with_capacity(CUTS);
    for k in 1..CUTS {
        let cut_ns = first_ns + (span_ns as u128 * k as u128 / CUTS as u128) as u64;
        let prefix = messages.iter().filter(|m| m.stamp_ns() <= cut_ns);
        if let Ok(r) = calibrate_messages(prefix, vehicle, config, prior) {
            points.push(PrefixSolution::of(
                seconds(cut_ns - first_ns),
                &r.optimal,
                r.used(),
            ));
        }
    }
    points.push(PrefixSolution::of(
        seconds(span_ns),
        &report.optimal,
        report.used(),
    ));
    points
}

fn seconds(ns: u64) -> f64 {
    ns as f64 * 1e-9
}
