//! Breakdown under structured wrong locks: the tracker follows a decoy
//! 47 m from the cooperative target for contiguous stretches of seconds, for a share of
//! the frames from 0 to 90 %, and the true error of the offline and the online calibration
//! is measured against that share.
//!
//! The flight: a fixed-wing at 25 m/s and 400 m flies a four-leg route 1.2–2.2 km from a
//! surveyed marker (turns spread the lines of sight, so the clean calibration converges).
//! The decoy is a real object 47 m from the marker in a direction drawn per run; it is
//! projected through the pod like the target, so its offset in the image changes with
//! range and viewing direction. In every 10 s period the tracker is on the decoy for the
//! first `share × 10 s` (so the decoy also dominates the start of the flight, where an
//! online gate that learns from the first frames would lock onto it).

use std::fmt::Write as _;
use std::path::Path;

use boresight_engine::calibrate::{CalibrationConfig, calibrate_messages};
use boresight_engine::online::OnlineConfig;
use boresight_engine::wahba::Prior;
use boresight_schemas::VehicleId;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha20Rng;

use crate::ExperimentError;
use crate::common::{rounded, site_origin, surveyed_marker, validated};
use crate::coverage::{SolvePoint, judge_messages, truth_yaw_pitch};
use crate::plot::{Series, Style, chart};
use swarm_sim::scenario::{
    AttitudeSpec, CameraSpec, GimbalSpec, GnssSpec, PodSpec, Scenario, TrackerSpec, TrajectorySpec,
    VehicleKind, VehicleSpec,
};
use swarm_sim::simulate;

/// Distance of the decoy from the target, m.
pub const DECOY_DISTANCE_M: f64 = 47.0;
/// Period of the decoy pattern, s.
pub const PERIOD_S: f64 = 10.0;
/// Flight duration, s.
pub const DURATION_S: f64 = 90.0;
/// The decoy shares measured by default.
pub const SHARES: [f64; 11] = [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.75, 0.8, 0.9];

/// The scenario for one run: decoy `share` of each period, direction from `seed`.
pub fn scenario(share: f64, seed: u64) -> Result<Scenario, ExperimentError> {
    let mut windows = Vec::new();
    let mut k = 0.0;
    while share > 0.0 && k * PERIOD_S < DURATION_S {
        windows.push([k * PERIOD_S, k * PERIOD_S + share * PERIOD_S]);
        k += 1.0;
    }
    scenario_with_windows(&windows, seed)
}

/// The same flight with the decoy followed during `windows` (`[start, end]`, s).
pub fn scenario_with_windows(windows: &[[f64; 2]], seed: u64) -> Result<Scenario, ExperimentError> {
    let mut rng = ChaCha20Rng::seed_from_u64(seed.wrapping_mul(7919));
    let bearing = rng.random::<f64>() * std::f64::consts::TAU;
    let mount: [f64; 3] = [
        rng.random_range(-3.0..3.0),
        rng.random_range(-3.0..3.0),
        rng.random_range(-1.5..1.5),
    ];
    let route_m = vec![
        [-1500.0, -1200.0, 400.0],
        [-1500.0, 1200.0, 400.0],
        [0.0, 1800.0, 400.0],
        [1500.0, 1200.0, 400.0],
    ];
    let uav = VehicleSpec {
        angle_of_attack_deg: 2.0,
        attitude: Some(AttitudeSpec {
            noise_deg: 0.02,
            ..AttitudeSpec::new(50.0)
        }),
        gnss: Some(GnssSpec {
            sigma_m: 0.3,
            tau_s: 60.0,
            white_sigma_m: 0.1,
            ..GnssSpec::moving(5.0)
        }),
        pod: Some(PodSpec {
            lever_arm_m: [0.8, 0.0, 0.2],
            ..PodSpec::new(
                mount.map(|m| rounded(m, 3)),
                CameraSpec::new(0.025),
                GimbalSpec {
                    noise_deg: 0.01,
                    yaw_limits_deg: [-180.0, 180.0],
                    ..GimbalSpec::default()
                },
                TrackerSpec {
                    windows_s: vec![[1.0, 1000.0]],
                    pixel_noise_px: 1.0,
                    latency_s: 0.04,
                    dropout_rate_hz: 0.02,
                    decoy_offset_m: Some([
                        rounded(DECOY_DISTANCE_M * bearing.cos(), 2),
                        rounded(DECOY_DISTANCE_M * bearing.sin(), 2),
                        0.0,
                    ]),
                    wrong_lock_windows_s: windows
                        .iter()
                        .map(|w| w.map(|t| rounded(t, 2)))
                        .collect(),
                    ..TrackerSpec::tracking("car-1")
                },
            )
        }),
        ..VehicleSpec::new(
            "uav-1",
            VehicleKind::FixedWing,
            TrajectorySpec::Waypoints {
                points_m: route_m,
                speed_mps: 25.0,
                turn_radius_m: 150.0,
            },
        )
    };
    validated(Scenario {
        wind_ned_mps: [1.0, -1.5, 0.0],
        vehicles: vec![surveyed_marker("car-1", [0.0; 3], 0.05), uav],
        ..Scenario::new("decoy", DURATION_S, site_origin())
    })
}

/// One run's outcome.
#[derive(Clone, Debug)]
pub struct Run {
    /// Decoy share asked for.
    pub share: f64,
    /// Seed.
    pub seed: u64,
    /// Measured share of decoy frames among the track messages.
    pub measured_share: f64,
    /// Offline calibration of the whole flight (None: it failed).
    pub offline: Option<SolvePoint>,
    /// Offline: frames rejected as outliers.
    pub offline_rejected: u64,
    /// Online solves, once a second.
    pub online: Vec<SolvePoint>,
}

impl Run {
    /// Whether a solve says converged while yaw or pitch is beyond 3σ.
    fn confident_wrong(p: &SolvePoint) -> bool {
        p.converged && (p.z()[0] > 3.0 || p.z()[1] > 3.0)
    }
}

fn max_abs_deg(p: &SolvePoint) -> f64 {
    p.error_rad[0].abs().max(p.error_rad[1].abs()).to_degrees()
}

/// Runs every share × seed.
pub fn run(shares: &[f64], seeds: u64) -> Result<Vec<Run>, ExperimentError> {
    let mut runs = Vec::new();
    for &share in shares {
        for seed in 1..=seeds {
            runs.push(evaluate(&scenario(share, seed)?, share, seed, false)?);
        }
    }
    Ok(runs)
}

/// Flies `scenario` with `seed` and calibrates it offline and online (`share`: the decoy
/// share it was built for, recorded). With `true_frames_only`, the track messages of the
/// frames on the decoy are left out: what the target's frames alone determine.
pub fn evaluate(
    scenario: &Scenario,
    share: f64,
    seed: u64,
    true_frames_only: bool,
) -> Result<Run, ExperimentError> {
    let id = VehicleId::new("uav-1").map_err(|e| ExperimentError::Setup(e.to_string()))?;
    let mut out = simulate(scenario, seed).map_err(|e| ExperimentError::Setup(e.to_string()))?;
    if true_frames_only {
        let wrong: std::collections::BTreeSet<u64> = out
            .frames
            .iter()
            .filter(|f| f.wrong_lock)
            .map(|f| f.stamp_ns)
            .collect();
        out.messages.retain(
            |m| !matches!(m, boresight_schemas::Message::Track(t) if wrong.contains(&t.stamp_ns)),
        );
    }
    let truth = truth_yaw_pitch(&out, "uav-1")?;
    let stats = out.stats.get("uav-1").cloned().unwrap_or_default();
    let measured_share = stats.wrong_lock as f64 / stats.tracked.max(1) as f64;
    let config = OnlineConfig::default();
    let (online, _) = judge_messages(
        &out.messages,
        "uav-1",
        truth,
        &config,
        &config.calibration,
        0.0,
    )?;
    let report = calibrate_messages(
        &out.messages,
        &id,
        &CalibrationConfig::default(),
        &Prior::default(),
    );
    let (offline, offline_rejected) = match report {
        Ok(r) => {
            let s = &r.optimal;
            let limit = crate::coverage::CONVERGE_SIGMA_DEG.to_radians();
            (
                Some(SolvePoint {
                    t_s: DURATION_S,
                    converged: s.sigma_rad[0] <= limit && s.sigma_rad[1] <= limit,
                    observable: s.observable,
                    error_rad: [
                        boresight_engine::rotation::wrap_pi(s.euler.yaw_rad - truth[0]),
                        s.euler.pitch_rad - truth[1],
                    ],
                    sigma_rad: [s.sigma_rad[0], s.sigma_rad[1]],
                }),
                r.rejected
                    .get(&boresight_schemas::fate::FrameReject::Outlier)
                    .copied()
                    .unwrap_or(0),
            )
        }
        Err(_) => (None, 0),
    };
    Ok(Run {
        share,
        seed,
        measured_share,
        offline,
        offline_rejected,
        online,
    })
}

/// Per share: (median share measured, offline worst |error| °, offline converged runs,
/// offline confident-wrong runs, online final worst |error| °, online converged-at-end runs,
/// online converged solves beyond 3σ, runs).
#[derive(Clone, Copy, Debug, Default)]
pub struct Row {
    /// Decoy share asked for.
    pub share: f64,
    /// Mean measured decoy share of the track messages.
    pub measured_share: f64,
    /// Worst |yaw| or |pitch| error of the offline calibration over the runs, degrees.
    pub offline_worst_deg: f64,
    /// Median of the same.
    pub offline_median_deg: f64,
    /// Runs whose offline calibration says converged.
    pub offline_converged: usize,
    /// Runs whose offline calibration says converged while beyond 3σ.
    pub offline_confident_wrong: usize,
    /// Worst |yaw| or |pitch| error of the online calibration at the end, degrees.
    pub online_worst_deg: f64,
    /// Median of the same.
    pub online_median_deg: f64,
    /// Runs whose online calibration is converged at the end.
    pub online_converged: usize,
    /// Online solves (any time) that say converged while beyond 3σ.
    pub online_confident_wrong_solves: usize,
    /// Online converged solves.
    pub online_converged_solves: usize,
    /// Runs.
    pub runs: usize,
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Summarises runs by share.
pub fn rows(runs: &[Run]) -> Vec<Row> {
    let mut shares: Vec<f64> = runs.iter().map(|r| r.share).collect();
    shares.dedup();
    shares
        .into_iter()
        .map(|share| {
            let of: Vec<&Run> = runs.iter().filter(|r| r.share == share).collect();
            let off: Vec<f64> = of
                .iter()
                .map(|r| r.offline.as_ref().map_or(f64::INFINITY, max_abs_deg))
                .collect();
            let on: Vec<f64> = of
                .iter()
                .map(|r| r.online.last().map_or(f64::INFINITY, max_abs_deg))
                .collect();
            Row {
                share,
                measured_share: of.iter().map(|r| r.measured_share).sum::<f64>()
                    / of.len().max(1) as f64,
                offline_worst_deg: off.iter().copied().fold(0.0, f64::max),
                offline_median_deg: median(off),
                offline_converged: of
                    .iter()
                    .filter(|r| r.offline.is_some_and(|p| p.converged))
                    .count(),
                offline_confident_wrong: of
                    .iter()
                    .filter(|r| r.offline.as_ref().is_some_and(Run::confident_wrong))
                    .count(),
                online_worst_deg: on.iter().copied().fold(0.0, f64::max),
                online_median_deg: median(on),
                online_converged: of
                    .iter()
                    .filter(|r| r.online.last().is_some_and(|p| p.converged))
                    .count(),
                online_confident_wrong_solves: of
                    .iter()
                    .map(|r| r.online.iter().filter(|p| Run::confident_wrong(p)).count())
                    .sum(),
                online_converged_solves: of
                    .iter()
                    .map(|r| r.online.iter().filter(|p| p.converged).count())
                    .sum(),
                runs: of.len(),
            }
        })
        .collect()
}

/// The report (markdown) and, with `out`, `breakdown.svg`.
pub fn report(runs: &[Run], out: Option<&Path>) -> Result<String, ExperimentError> {
    let rows = rows(runs);
    let mut s = String::new();
    let _ = writeln!(
        s,
        "# Decoy breakdown ({} runs per share, decoy {DECOY_DISTANCE_M} m from the target, first share × {PERIOD_S} s of every {PERIOD_S} s)\n",
        rows.first().map_or(0, |r| r.runs)
    );
    let _ = writeln!(
        s,
        "| decoy share (measured) | offline median / worst error | offline converged | offline converged beyond 3σ | online median / worst error at end | online converged at end | online converged solves beyond 3σ |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|");
    for r in &rows {
        let _ = writeln!(
            s,
            "| {:.0} % ({:.0} %) | {:.3}° / {:.3}° | {}/{} | {} | {:.3}° / {:.3}° | {}/{} | {} of {} |",
            100.0 * r.share,
            100.0 * r.measured_share,
            r.offline_median_deg,
            r.offline_worst_deg,
            r.offline_converged,
            r.runs,
            r.offline_confident_wrong,
            r.online_median_deg,
            r.online_worst_deg,
            r.online_converged,
            r.runs,
            r.online_confident_wrong_solves,
            r.online_converged_solves,
        );
    }
    if let Some(dir) = out {
        std::fs::create_dir_all(dir)
            .map_err(|e| ExperimentError::Plot(format!("{}: {e}", dir.display())))?;
        let pick = |f: fn(&Row) -> f64| -> Vec<(f64, f64)> {
            rows.iter().map(|r| (100.0 * r.share, f(r))).collect()
        };
        chart(
            &dir.join("breakdown.svg"),
            "True error against decoy share (worst of yaw/pitch)",
            "decoy share of frames, %",
            "true error, degrees",
            &[
                Series {
                    name: "offline median".into(),
                    colour: 2,
                    points: pick(|r| r.offline_median_deg),
                    style: Style::Line,
                },
                Series {
                    name: "offline worst".into(),
                    colour: 2,
                    points: pick(|r| r.offline_worst_deg),
                    style: Style::Points,
                },
                Series {
                    name: "online median (end)".into(),
                    colour: 0,
                    points: pick(|r| r.online_median_deg),
                    style: Style::Line,
                },
                Series {
                    name: "online worst (end)".into(),
                    colour: 0,
                    points: pick(|r| r.online_worst_deg),
                    style: Style::Points,
                },
            ],
        )?;
    }
    Ok(s)
}
