//! The paper's emergency calibration protocols (Section 4.2), flown in simulation:
//! (a) rotary take-off and egress beside a cooperative marker, (b) fixed-wing take-off
//! roll toward a target, (c) swarm opportunistic calibration on peers and ground units.
//!
//! For each, the engine calibrates on the first T seconds of tracking, T = 1, 2, 3, ...;
//! reported is the first T at which the engine's σ on yaw and pitch are both ≤ 0.05°, and
//! the true error at that moment (which says whether that σ can be believed): per axis for
//! yaw and pitch, the axes the criterion is about, and as the total rotation angle, which
//! also carries roll, the weak axis of these short, nearly straight flights.

use std::fmt::Write as _;

use boresight_engine::calibrate::CalibrationConfig;
use boresight_engine::rotation::{Euler321, wrap_pi};

use crate::experiments::ExperimentError;
use crate::experiments::common::{angle_between_deg, calibrate_window, true_mount};
use crate::scenario::Scenario;
use crate::simulate;

/// σ threshold on yaw and pitch, degrees.
pub const SIGMA_THRESHOLD_DEG: f64 = 0.05;
/// Resolution of the time-to-threshold search, s (each step is a full offline calibration).
const STEP_S: f64 = 2.0;

/// The shipped protocol scenarios, built into the binary.
pub const PROTOCOLS: [(&str, &str, &str); 4] = [
    (
        "(a) rotary take-off/egress",
        "uav-1",
        include_str!("../../scenarios/rotary-takeoff.toml"),
    ),
    (
        "(b) fixed-wing take-off roll",
        "uav-1",
        include_str!("../../scenarios/taxi-takeoff.toml"),
    ),
    (
        "(c) swarm: follower on peer UAV",
        "uav-2",
        include_str!("../../scenarios/swarm-peers.toml"),
    ),
    (
        "(c) swarm: rotary on moving ground unit",
        "uav-3",
        include_str!("../../scenarios/swarm-peers.toml"),
    ),
];

/// One protocol's outcome (averaged over runs where it converged).
#[derive(Clone, Debug)]
pub struct ProtocolResult {
    /// Protocol name.
    pub name: String,
    /// Calibrated vehicle.
    pub vehicle: String,
    /// Per run: seconds of tracking until σ ≤ threshold (None = never within the flight).
    pub seconds_to_threshold: Vec<Option<f64>>,
    /// Per converged run: true error then (angle of `R̂·R_trueᵀ`), degrees.
    pub true_error_deg: Vec<f64>,
    /// Per converged run: true error then per axis, estimate minus truth of the 3-2-1
    /// angles `[yaw, pitch, roll]`, degrees.
    pub true_axis_error_deg: Vec<[f64; 3]>,
    /// Per converged run: (σ yaw, σ pitch) then, degrees.
    pub sigma_deg: Vec<[f64; 2]>,
    /// Per converged run: observable then.
    pub observable: Vec<bool>,
}

/// Runs every protocol `runs` times.
pub fn run(runs: u64) -> Result<(Vec<ProtocolResult>, String), ExperimentError> {
    let mut results = Vec::new();
    for (name, vehicle, text) in PROTOCOLS {
        let scenario = Scenario::from_toml(text)
            .map_err(|e| ExperimentError::Setup(format!("{name}: {e}")))?;
        let mut r = ProtocolResult {
            name: name.into(),
            vehicle: vehicle.into(),
            seconds_to_threshold: vec![],
            true_error_deg: vec![],
            true_axis_error_deg: vec![],
            sigma_deg: vec![],
            observable: vec![],
        };
        for seed in 1..=runs {
            let out =
                simulate(&scenario, seed).map_err(|e| ExperimentError::Setup(e.to_string()))?;
            let truth = true_mount(&out, vehicle)?;
            let truth_deg = out
                .truth
                .vehicles
                .get(vehicle)
                .map(|t| t.mount_deg)
                .ok_or_else(|| ExperimentError::Setup(format!("{vehicle} has no pod")))?;
            let first = out
                .frames
                .iter()
                .find(|f| f.vehicle == vehicle)
                .map(|f| (f.exposure_ns - scenario.start_unix_ns) as f64 * 1e-9)
                .ok_or_else(|| ExperimentError::Setup(format!("{name}: {vehicle} never tracks")))?;
            let mut found = None;
            let mut t = 1.0;
            while first + t <= scenario.duration_s {
                if let Ok(report) = calibrate_window(
                    &out,
                    scenario.start_unix_ns,
                    vehicle,
                    (first, first + t),
                    &CalibrationConfig::default(),
                ) {
                    let sy = report.optimal.sigma_rad[0].to_degrees();
                    let sp = report.optimal.sigma_rad[1].to_degrees();
                    if sy <= SIGMA_THRESHOLD_DEG && sp <= SIGMA_THRESHOLD_DEG {
                        found = Some((t, report));
                        break;
                    }
                }
                t += STEP_S;
            }
            match found {
                Some((t, report)) => {
                    r.seconds_to_threshold.push(Some(t));
                    r.true_error_deg.push(angle_between_deg(
                        &report.optimal.pod_from_body.to_rotation_matrix(),
                        &truth,
                    ));
                    r.true_axis_error_deg
                        .push(axis_errors_deg(&report.optimal.euler, truth_deg));
                    r.sigma_deg.push([
                        report.optimal.sigma_rad[0].to_degrees(),
                        report.optimal.sigma_rad[1].to_degrees(),
                    ]);
                    r.observable.push(report.optimal.observable);
                }
                None => {
                    r.seconds_to_threshold.push(None);
                    // Say how far it got: the whole flight's calibration.
                    if let Ok(report) = calibrate_window(
                        &out,
                        scenario.start_unix_ns,
                        vehicle,
                        (first, scenario.duration_s),
                        &CalibrationConfig::default(),
                    ) {
                        r.true_error_deg.push(angle_between_deg(
                            &report.optimal.pod_from_body.to_rotation_matrix(),
                            &truth,
                        ));
                        r.true_axis_error_deg
                            .push(axis_errors_deg(&report.optimal.euler, truth_deg));
                        r.sigma_deg.push([
                            report.optimal.sigma_rad[0].to_degrees(),
                            report.optimal.sigma_rad[1].to_degrees(),
                        ]);
                        r.observable.push(report.optimal.observable);
                    }
                }
            }
        }
        results.push(r);
    }
    let text = render(&results, runs);
    Ok((results, text))
}

/// Estimate minus truth of the 3-2-1 angles, degrees, wrapped to (−180, 180].
fn axis_errors_deg(estimate: &Euler321, truth_deg: [f64; 3]) -> [f64; 3] {
    let e = [estimate.yaw_rad, estimate.pitch_rad, estimate.roll_rad];
    [0, 1, 2].map(|i| wrap_pi(e[i] - truth_deg[i].to_radians()).to_degrees())
}

fn render(results: &[ProtocolResult], runs: u64) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "# Emergency calibration protocols ({runs} run(s) each)\n"
    );
    let _ = writeln!(
        s,
        "Seconds of tracking until the engine's σ(yaw) and σ(pitch) ≤ {SIGMA_THRESHOLD_DEG}°, and the true error at that moment: \
         yaw and pitch (estimate − truth), the axes the criterion is about, and the total rotation angle, which also \
         carries roll, the weak axis of these protocols (short, nearly straight flights spread the lines of sight little). \
         A run that never reaches the threshold shows the whole flight's values.\n"
    );
    let _ = writeln!(
        s,
        "| protocol | vehicle | seconds (per run) | true yaw, pitch error then | total angle then | σ yaw, pitch then | all axes observable |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|");
    for r in results {
        let secs: Vec<String> = r
            .seconds_to_threshold
            .iter()
            .map(|t| t.map_or("never".into(), |t| format!("{t:.0}")))
            .collect();
        let errs: Vec<String> = r
            .true_error_deg
            .iter()
            .map(|e| format!("{e:.4}°"))
            .collect();
        let axes: Vec<String> = r
            .true_axis_error_deg
            .iter()
            .map(|[y, p, _]| format!("{y:+.4}°/{p:+.4}°"))
            .collect();
        let sig: Vec<String> = r
            .sigma_deg
            .iter()
            .map(|[a, b]| format!("{a:.4}°/{b:.4}°"))
            .collect();
        let obs: Vec<String> = r.observable.iter().map(|o| o.to_string()).collect();
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} |",
            r.name,
            r.vehicle,
            secs.join(", "),
            axes.join(", "),
            errs.join(", "),
            sig.join(", "),
            obs.join(", ")
        );
    }
    s
}
