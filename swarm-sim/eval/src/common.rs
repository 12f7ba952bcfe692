//! Shared pieces of the experiments: the scenarios' common parts, calibration of a time
//! window, and the metrics the paper reports (residual MAE) next to the ones it could not
//! (true error, reported σ, Cramér–Rao bound).

use boresight_engine::calibrate::{CalibrationConfig, CalibrationReport, calibrate_messages};
use boresight_engine::observation::Observation;
use boresight_engine::rotation::{azimuth_elevation, from_euler_321, wrap_pi};
use boresight_engine::wahba::Prior;
use boresight_schemas::{Message, VehicleId};
use nalgebra::{Matrix3, Rotation3};

use crate::ExperimentError;
use swarm_sim::scenario::{
    AttitudeSpec, CameraSpec, GimbalSpec, GnssSpec, Origin, PodSpec, Scenario, TrackerSpec,
    TrajectorySpec, VehicleKind, VehicleSpec, YawSource,
};
use swarm_sim::sim::SimOutput;

/// `x` with `decimals` decimals, the value a scenario file that writes it so reads back:
/// the experiments' flights (and the results documented for them) have their drawn
/// parameters at a fixed precision, a GNSS σ to the millimetre, a course to a hundredth
/// of a degree.
///
/// The parameters are finite (bounded draws and the arithmetic on them). Any `f64`'s
/// fixed-point text parses back (`inf` and `NaN` included), so the fallback to `x` is
/// never taken.
pub fn rounded(x: f64, decimals: usize) -> f64 {
    format!("{x:.decimals$}").parse().unwrap_or(x)
}

/// The experiments' site: the origin of every built-in scenario.
pub fn site_origin() -> Origin {
    Origin::new(31.46, 104.68, 520.0)
}

/// A surveyed marker at `position_m` (local north/east/up, m), announced at 1 Hz with a
/// survey error of `sigma_m` per axis.
pub fn surveyed_marker(id: &str, position_m: [f64; 3], sigma_m: f64) -> VehicleSpec {
    VehicleSpec {
        gnss: Some(GnssSpec::surveyed(1.0, sigma_m)),
        ..VehicleSpec::new(
            id,
            VehicleKind::Marker,
            TrajectorySpec::Static { position_m },
        )
    }
}

/// `scenario` once [`Scenario::validate`] passes it (the check a scenario file gets from
/// [`Scenario::from_toml`]).
pub fn validated(scenario: Scenario) -> Result<Scenario, ExperimentError> {
    scenario
        .validate()
        .map_err(|e| ExperimentError::Setup(format!("scenario {:?}: {e}", scenario.name)))?;
    Ok(scenario)
}

/// The paper's platform (Section 5.1): fixed-wing at 25 m/s and 200 m, PLD80A 25 mm
/// camera at 60 Hz, 5 Hz single GNSS, 50 Hz attitude whose yaw is `yaw_source`, tracking a
/// surveyed marker `car-1` at the origin.
pub fn paper_scenario(
    duration_s: f64,
    trajectory: TrajectorySpec,
    mount_deg: [f64; 3],
    yaw_source: YawSource,
    wind_ned_mps: [f64; 3],
    sideslip_per_bank: f64,
) -> Result<Scenario, ExperimentError> {
    let uav = VehicleSpec {
        angle_of_attack_deg: 2.0,
        sideslip_per_bank,
        attitude: Some(AttitudeSpec {
            noise_deg: 0.02,
            yaw_source,
            ..AttitudeSpec::new(50.0)
        }),
        gnss: Some(GnssSpec {
            sigma_m: 1.0,
            tau_s: 60.0,
            white_sigma_m: 0.3,
            ..GnssSpec::moving(5.0)
        }),
        pod: Some(PodSpec {
            lever_arm_m: [0.8, 0.0, 0.2],
            ..PodSpec::new(
                mount_deg,
                CameraSpec {
                    frame_rate_hz: 60.0,
                    ..CameraSpec::new(0.025)
                },
                GimbalSpec {
                    rate_hz: 100.0,
                    noise_deg: 0.01,
                    yaw_limits_deg: [-180.0, 180.0],
                    ..GimbalSpec::default()
                },
                TrackerSpec {
                    pixel_noise_px: 1.0,
                    latency_s: 0.04,
                    dropout_rate_hz: 0.02,
                    wrong_lock_rate_hz: 0.01,
                    ..TrackerSpec::tracking("car-1")
                },
            )
        }),
        ..VehicleSpec::new("uav-1", VehicleKind::FixedWing, trajectory)
    };
    validated(Scenario {
        wind_ned_mps,
        vehicles: vec![surveyed_marker("car-1", [0.0; 3], 0.05), uav],
        ..Scenario::new("paper", duration_s, site_origin())
    })
}

/// Calibrates `vehicle` from the tracks exposed in `[from_s, to_s]` after the start
/// (every other stream kept whole).
pub fn calibrate_window(
    out: &SimOutput,
    start_ns: u64,
    vehicle: &str,
    window_s: (f64, f64),
    config: &CalibrationConfig,
) -> Result<CalibrationReport, ExperimentError> {
    let id = VehicleId::new(vehicle).map_err(|e| ExperimentError::Setup(e.to_string()))?;
    let from = start_ns + (window_s.0 * 1e9) as u64;
    let to = start_ns + (window_s.1 * 1e9) as u64;
    let selected = out.messages.iter().filter(|m| match m {
        Message::Track(t) => t.stamp_ns >= from && t.stamp_ns <= to,
        _ => true,
    });
    calibrate_messages(selected, &id, config, &Prior::default())
        .map_err(|e| ExperimentError::Calibration(format!("{vehicle} {window_s:?}: {e}")))
}

/// The true `R_pod_body` of a vehicle.
pub fn true_mount(out: &SimOutput, vehicle: &str) -> Result<Rotation3<f64>, ExperimentError> {
    let t = out
        .truth
        .vehicles
        .get(vehicle)
        .ok_or_else(|| ExperimentError::Setup(format!("{vehicle} has no pod")))?;
    let [y, p, r] = t.mount_deg.map(f64::to_radians);
    Ok(from_euler_321(y, p, r))
}

/// Angle between two rotations, degrees (clamped: no NaN at zero).
pub fn angle_between_deg(a: &Rotation3<f64>, b: &Rotation3<f64>) -> f64 {
    let d = a * b.inverse();
    ((d.matrix().trace() - 1.0) / 2.0)
        .clamp(-1.0, 1.0)
        .acos()
        .to_degrees()
}

/// A method's correction, as the paper applies it.
#[derive(Clone, Copy, Debug)]
pub enum Correction {
    /// Predict `p_pod` as `R̂·l_body` (the optimal method, or identity = uncalibrated).
    Rotation(Rotation3<f64>),
    /// Predict the pod azimuth/elevation as the body ones minus (e_yaw, e_pitch)
    /// (the statistical method, Eq. 13).
    Offsets {
        /// e_yaw, rad.
        yaw_rad: f64,
        /// e_pitch, rad.
        pitch_rad: f64,
    },
}

impl Correction {
    /// Predicted minus measured (azimuth, elevation), radians, for one observation.
    pub fn deviation_rad(&self, obs: &Observation) -> (f64, f64) {
        let (az_m, el_m) = azimuth_elevation(&obs.p_pod);
        let (az_p, el_p) = match self {
            Self::Rotation(r) => azimuth_elevation(&(r * obs.l_body)),
            Self::Offsets { yaw_rad, pitch_rad } => {
                let (az_b, el_b) = azimuth_elevation(&obs.l_body);
                (az_b - yaw_rad, el_b - pitch_rad)
            }
        };
        (wrap_pi(az_p - az_m), el_p - el_m)
    }

    /// The paper's accuracy figure: MAE of (azimuth, elevation) deviations, degrees.
    pub fn mae_deg(&self, observations: &[Observation]) -> (f64, f64) {
        if observations.is_empty() {
            return (f64::NAN, f64::NAN);
        }
        let (mut az, mut el) = (0.0, 0.0);
        for o in observations {
            let (a, e) = self.deviation_rad(o);
            az += a.abs();
            el += e.abs();
        }
        let n = observations.len() as f64;
        ((az / n).to_degrees(), (el / n).to_degrees())
    }

    /// The rotation this correction amounts to (statistical: roll 0).
    pub fn rotation(&self) -> Rotation3<f64> {
        match self {
            Self::Rotation(r) => *r,
            Self::Offsets { yaw_rad, pitch_rad } => from_euler_321(*yaw_rad, *pitch_rad, 0.0),
        }
    }
}

/// The optimal and statistical corrections of a report.
pub fn corrections(report: &CalibrationReport) -> (Correction, Correction) {
    (
        Correction::Rotation(report.optimal.pod_from_body.to_rotation_matrix()),
        Correction::Offsets {
            yaw_rad: report.statistical.yaw_rad,
            pitch_rad: report.statistical.pitch_rad,
        },
    )
}

/// Cramér–Rao bound (MODEL.md) on the rotation error about the body x, y, z axes, degrees,
/// for white angular noise `sigma_rad` per observation (pixel noise alone: the bound the
/// estimator could reach if GNSS, attitude and latency were perfect). Infinite when the
/// information matrix is singular.
pub fn crb_deg(observations: &[Observation], sigma_rad: f64) -> [f64; 3] {
    let mut info = Matrix3::zeros();
    for o in observations {
        info += (Matrix3::identity() - o.l_body * o.l_body.transpose()) / (sigma_rad * sigma_rad);
    }
    match info.try_inverse() {
        Some(cov) if cov.iter().all(|v| v.is_finite()) => {
            [0, 1, 2].map(|i| cov[(i, i)].max(0.0).sqrt().to_degrees())
        }
        _ => [f64::INFINITY; 3],
    }
}

/// Mean over runs of each field.
pub fn mean(values: &[f64]) -> f64 {
    if values.is_empty() {
        f64::NAN
    } else {
        values.iter().sum::<f64>() / values.len() as f64
    }
}
