//! The paper's Section 5 in simulation: Tables 1–3, Fig 9 and Figs 10–13.
//!
//! Each experiment flies the paper's platform (see [`common::paper_scenario`]) and
//! reports the paper's own figure (MAE of corrected vs measured pod azimuth/elevation)
//! next to what only a simulation can know: the true error of the estimate, the σ the
//! engine reports, and the Cramér–Rao bound for the pixel noise alone.

use std::fmt::Write as _;
use std::path::Path;

use boresight_engine::align::{Aligner, SyncConfig};
use boresight_engine::calibrate::{CalibrationConfig, CalibrationReport};
use boresight_engine::compensate::{VehiclePose, geolocate};
use boresight_engine::geodesy::{GeodesyModel, Geodetic};
use boresight_engine::observation::Observation;
use boresight_schemas::{Message, VehicleId};
use nalgebra::Rotation3;

use crate::ExperimentError;
use crate::common::{
    Correction, angle_between_deg, calibrate_window, corrections, crb_deg, mean, paper_scenario,
    true_mount,
};
use crate::plot::{Series, Style, chart};
use swarm_sim::scenario::{DEFAULT_START_UNIX_NS, TrajectorySpec, TurnDirection, YawSource};
use swarm_sim::sim::SimOutput;
use swarm_sim::{Scenario, simulate};

/// The paper's small installation error (Table 3's magnitude), degrees.
pub const SMALL_MOUNT_DEG: [f64; 3] = [-0.73, 0.5, 0.25];
/// The paper's large-angle test (Fig 9), degrees.
pub const LARGE_MOUNT_DEG: [f64; 3] = [4.0, 8.0, 0.0];
/// 1 px of tracker noise at 25 mm / 2.9 µm, radians: the CRB's noise level.
const PIXEL_SIGMA_RAD: f64 = 2.9e-6 / 0.025;

/// Accuracy of one calibration, averaged over Monte Carlo runs.
#[derive(Clone, Debug, Default)]
pub struct Accuracy {
    /// Statistical method: MAE (azimuth, elevation), degrees.
    pub statistical_mae_deg: (f64, f64),
    /// Optimal method: MAE (azimuth, elevation), degrees.
    pub optimal_mae_deg: (f64, f64),
    /// True error of the optimal estimate (rotation angle), degrees.
    pub optimal_true_deg: f64,
    /// True error of the statistical estimate (rotation angle, roll taken as 0), degrees.
    pub statistical_true_deg: f64,
    /// Engine-reported 1σ (yaw, pitch, roll), degrees.
    pub sigma_deg: [f64; 3],
    /// Cramér–Rao bound about body (x, y, z), degrees, pixel noise only.
    pub crb_deg: [f64; 3],
    /// Whether every run was fully observable.
    pub observable: bool,
    /// Observations per run (mean).
    pub observations: f64,
}

/// One Monte Carlo run: the calibration and the true mount.
type Run = (CalibrationReport, Rotation3<f64>);
/// Fig 9: MAE (az, el) of uncalibrated / statistical / optimal, true errors (stat, opt),
/// and the seed-1 report for plotting.
pub type Fig9 = ([(f64, f64); 3], (f64, f64), CalibrationReport);
/// Per frame, per correction: (north error, east error, horizontal distance), m.
pub type LocalizationRow = [(f64, f64, f64); 3];

fn accuracy(runs: &[Run]) -> Accuracy {
    let mut a = Accuracy {
        observable: true,
        ..Accuracy::default()
    };
    let m = |f: &dyn Fn(&Run) -> f64| mean(&runs.iter().map(f).collect::<Vec<_>>());
    a.statistical_mae_deg = (
        m(&|(r, _)| corrections(r).1.mae_deg(&r.observations).0),
        m(&|(r, _)| corrections(r).1.mae_deg(&r.observations).1),
    );
    a.optimal_mae_deg = (
        m(&|(r, _)| corrections(r).0.mae_deg(&r.observations).0),
        m(&|(r, _)| corrections(r).0.mae_deg(&r.observations).1),
    );
    a.optimal_true_deg =
        m(&|(r, t)| angle_between_deg(&r.optimal.pod_from_body.to_rotation_matrix(), t));
    a.statistical_true_deg = m(&|(r, t)| angle_between_deg(&corrections(r).1.rotation(), t));
    for i in 0..3 {
        a.sigma_deg[i] = m(&|(r, _)| r.optimal.sigma_rad[i].to_degrees());
        a.crb_deg[i] = m(&|(r, _)| crb_deg(&r.observations, PIXEL_SIGMA_RAD)[i]);
    }
    a.observable = runs.iter().all(|(r, _)| r.optimal.observable);
    a.observations = m(&|(r, _)| r.used() as f64);
    a
}

fn sim(scenario: &Scenario, seed: u64) -> Result<SimOutput, ExperimentError> {
    simulate(scenario, seed).map_err(|e| ExperimentError::Setup(e.to_string()))
}

/// First and last exposure (s after start) of `vehicle`'s frames whose range is within `band_m`.
fn window_for_range(out: &SimOutput, vehicle: &str, band_m: (f64, f64)) -> Option<(f64, f64)> {
    let times: Vec<f64> = out
        .frames
        .iter()
        .filter(|f| f.vehicle == vehicle && f.range_m >= band_m.0 && f.range_m <= band_m.1)
        .map(|f| (f.exposure_ns - DEFAULT_START_UNIX_NS) as f64 * 1e-9)
        .collect();
    Some((*times.first()?, *times.last()?))
}

/// Table 1: one distance band.
#[derive(Clone, Debug)]
pub struct BandResult {
    /// Band, metres of slant range.
    pub band_m: (f64, f64),
    /// The paper's (statistical el, az, optimal el, az), degrees.
    pub paper_deg: [f64; 4],
    /// Simulated.
    pub accuracy: Accuracy,
}

/// Table 2: one cross-verification group.
#[derive(Clone, Debug)]
pub struct GroupResult {
    /// 1–5.
    pub group: usize,
    /// What was calibrated on and applied to.
    pub label: &'static str,
    /// The paper's (statistical el, az, optimal el, az), degrees.
    pub paper_deg: [f64; 4],
    /// Statistical MAE (az, el), degrees.
    pub statistical_mae_deg: (f64, f64),
    /// Optimal MAE (az, el), degrees.
    pub optimal_mae_deg: (f64, f64),
    /// Mean optimal deviation (az, el), degrees: the bias Figs 7–8 show for groups 3–4.
    pub optimal_mean_deg: (f64, f64),
}

/// Table 3: calibrated angles of one group (seed 1).
#[derive(Clone, Debug)]
pub struct AnglesRow {
    /// Group 1, 2 or 5.
    pub group: usize,
    /// Statistical (yaw, pitch), degrees.
    pub statistical_deg: [f64; 2],
    /// Optimal (yaw, pitch, roll), degrees.
    pub optimal_deg: [f64; 3],
    /// The paper's statistical (yaw, pitch) and optimal (yaw, pitch, roll), degrees.
    pub paper_deg: [f64; 5],
}

/// Figs 10–13: localization MAE (north = X, east = Y), metres.
#[derive(Clone, Debug, Default)]
pub struct Localization {
    /// Uncalibrated, statistical, optimal: (X, Y) MAE, m.
    pub mae_m: [(f64, f64); 3],
    /// Frames located.
    pub frames: usize,
}

/// Everything `experiment paper` computes.
#[derive(Clone, Debug)]
pub struct PaperResults {
    /// Table 1 (two bands).
    pub table1: Vec<BandResult>,
    /// Table 2 (five groups).
    pub table2: Vec<GroupResult>,
    /// Table 3 (groups 1, 2, 5).
    pub table3: Vec<AnglesRow>,
    /// The true mount of the Table 2/3 flight, degrees.
    pub table3_truth_deg: [f64; 3],
    /// Fig 9: uncalibrated, statistical, optimal MAE (az, el), degrees, with true errors.
    pub fig9_mae_deg: [(f64, f64); 3],
    /// Fig 9 true errors (statistical, optimal), degrees.
    pub fig9_true_deg: (f64, f64),
    /// Figs 10–13.
    pub localization: Localization,
}

/// A level pass of the paper's platform from `start_m`, due north at 25 m/s.
fn level_pass_north(start_m: [f64; 3]) -> TrajectorySpec {
    TrajectorySpec::LevelPass {
        start_m,
        course_deg: 0.0,
        speed_mps: 25.0,
    }
}

/// One flight of Table 1: the band of slant range it is judged in, m, its scenario, and
/// the paper's figures for the band.
type BandFlight = ((f64, f64), Scenario, [f64; 4]);

/// Table 1's flights.
pub(crate) fn table1_flights() -> Result<Vec<BandFlight>, ExperimentError> {
    let flight = |duration_s: f64, start_m: [f64; 3]| {
        paper_scenario(
            duration_s,
            level_pass_north(start_m),
            SMALL_MOUNT_DEG,
            YawSource::Heading,
            [0.0; 3],
            0.0,
        )
    };
    Ok(vec![
        // Abeam pass 300 m to the side of the target: 200–500 m of slant range.
        (
            (200.0, 500.0),
            flight(50.0, [-700.0, 300.0, 200.0])?,
            [0.054, 0.1014, 0.0539, 0.0889],
        ),
        // Inbound 400 m to the side: 2450–2800 m.
        (
            (2450.0, 2800.0),
            flight(22.0, [-2850.0, 400.0, 200.0])?,
            [0.0087, 0.0126, 0.0087, 0.0124],
        ),
    ])
}

/// Table 1: the two distance bands, `runs` Monte Carlo runs each.
pub fn table1(runs: u64) -> Result<(Vec<BandResult>, Vec<SimOutput>), ExperimentError> {
    let mut results = Vec::new();
    let mut first_outputs = Vec::new();
    for (band, scenario, paper) in table1_flights()? {
        let mut reports = Vec::new();
        for seed in 1..=runs {
            let out = sim(&scenario, seed)?;
            let window = window_for_range(&out, "uav-1", band)
                .ok_or_else(|| ExperimentError::Setup(format!("no frames in band {band:?}")))?;
            let report = calibrate_window(
                &out,
                DEFAULT_START_UNIX_NS,
                "uav-1",
                window,
                &CalibrationConfig::default(),
            )?;
            reports.push((report, true_mount(&out, "uav-1")?));
            if seed == 1 {
                first_outputs.push(out);
            }
        }
        results.push(BandResult {
            band_m: band,
            paper_deg: paper,
            accuracy: accuracy(&reports),
        });
    }
    Ok((results, first_outputs))
}

/// Sideslip per bank of the cross-verification airframe: 0.09 × the 8° bank of the
/// 450 m orbit ≈ 0.7° of heading-minus-course while circling, none in level flight.
pub const CIRCLING_SIDESLIP_PER_BANK: f64 = 0.09;

const LEVEL_WINDOW_S: (f64, f64) = (10.0, 78.0);
const CIRCLE_WINDOW_S: (f64, f64) = (86.0, 200.0);

/// The cross-verification flight of Tables 2 and 3: 2 km inbound, then a 450 m orbit
/// about the target, with a course-as-yaw autopilot.
pub(crate) fn cross_flight() -> Result<Scenario, ExperimentError> {
    paper_scenario(
        200.0,
        TrajectorySpec::ApproachOrbit {
            centre_m: [0.0, 0.0, 200.0],
            radius_m: 450.0,
            speed_mps: 25.0,
            direction: TurnDirection::Cw,
            approach_course_deg: 0.0,
            approach_length_m: 2000.0,
        },
        SMALL_MOUNT_DEG,
        YawSource::Course,
        [0.0; 3],
        CIRCLING_SIDESLIP_PER_BANK,
    )
}

/// Per-run pieces of the cross-verification.
struct CrossRun {
    level: CalibrationReport,
    circle: CalibrationReport,
    both: CalibrationReport,
}

/// Tables 2 and 3 (course-as-yaw autopilot in a light crosswind).
pub fn table2_3(
    runs: u64,
) -> Result<(Vec<GroupResult>, Vec<AnglesRow>, SimOutput, CrossRun2), ExperimentError> {
    let mut per_run = Vec::new();
    let mut first = None;
    let scenario = cross_flight()?;
    for seed in 1..=runs {
        let out = sim(&scenario, seed)?;
        let config = CalibrationConfig::default();
        let level = calibrate_window(
            &out,
            DEFAULT_START_UNIX_NS,
            "uav-1",
            LEVEL_WINDOW_S,
            &config,
        )?;
        let circle = calibrate_window(
            &out,
            DEFAULT_START_UNIX_NS,
            "uav-1",
            CIRCLE_WINDOW_S,
            &config,
        )?;
        let both = calibrate_window(
            &out,
            DEFAULT_START_UNIX_NS,
            "uav-1",
            (LEVEL_WINDOW_S.0, CIRCLE_WINDOW_S.1),
            &config,
        )?;
        per_run.push(CrossRun {
            level,
            circle,
            both,
        });
        if first.is_none() {
            first = Some(out);
        }
    }
    let paper = [
        [0.0126, 0.0087, 0.0124, 0.0087],
        [0.0834, 0.0288, 0.0204, 0.0284],
        [0.5792, 0.1431, 0.3973, 0.1395],
        [0.5792, 0.1431, 0.1230, 0.1357],
        [0.2896, 0.0717, 0.0223, 0.0677],
    ];
    let labels = [
        "level → level",
        "circle → circle",
        "level → circle",
        "circle → level",
        "both → both",
    ];
    let pick = |r: &CrossRun, g: usize| -> (CalibrationReport, Vec<Observation>) {
        match g {
            1 => (r.level.clone(), r.level.observations.clone()),
            2 => (r.circle.clone(), r.circle.observations.clone()),
            3 => (r.level.clone(), r.circle.observations.clone()),
            4 => (r.circle.clone(), r.level.observations.clone()),
            _ => (r.both.clone(), r.both.observations.clone()),
        }
    };
    let mut groups = Vec::new();
    for g in 1..=5 {
        let (mut s_az, mut s_el, mut o_az, mut o_el, mut m_az, mut m_el) =
            (vec![], vec![], vec![], vec![], vec![], vec![]);
        for r in &per_run {
            let (calib, apply) = pick(r, g);
            let (opt, stat) = corrections(&calib);
            let (a, e) = stat.mae_deg(&apply);
            s_az.push(a);
            s_el.push(e);
            let (a, e) = opt.mae_deg(&apply);
            o_az.push(a);
            o_el.push(e);
            let devs: Vec<(f64, f64)> = apply.iter().map(|o| opt.deviation_rad(o)).collect();
            m_az.push(mean(
                &devs.iter().map(|d| d.0.to_degrees()).collect::<Vec<_>>(),
            ));
            m_el.push(mean(
                &devs.iter().map(|d| d.1.to_degrees()).collect::<Vec<_>>(),
            ));
        }
        groups.push(GroupResult {
            group: g,
            label: labels[g - 1],
            paper_deg: paper[g - 1],
            statistical_mae_deg: (mean(&s_az), mean(&s_el)),
            optimal_mae_deg: (mean(&o_az), mean(&o_el)),
            optimal_mean_deg: (mean(&m_az), mean(&m_el)),
        });
    }
    let r0 = &per_run[0];
    let paper3 = [
        [-0.8384, 0.4994, -0.7296, 0.4979, 0.2487],
        [-1.4175, 0.3564, -0.6889, 0.3595, 0.6299],
        [-1.1280, 0.4279, -0.4829, 0.4291, 0.8077],
    ];
    let table3 = [(1, &r0.level), (2, &r0.circle), (5, &r0.both)]
        .iter()
        .zip(paper3)
        .map(|((g, r), p)| AnglesRow {
            group: *g,
            statistical_deg: [
                r.statistical.yaw_rad.to_degrees(),
                r.statistical.pitch_rad.to_degrees(),
            ],
            optimal_deg: r.optimal.euler.to_degrees(),
            paper_deg: p,
        })
        .collect();
    let first = first.ok_or_else(|| ExperimentError::Setup("no runs".into()))?;
    let plots = CrossRun2 {
        level: r0.level.clone(),
        circle: r0.circle.clone(),
        both: r0.both.clone(),
    };
    Ok((groups, table3, first, plots))
}

/// The seed-1 calibrations of the cross-verification flight, for plots and localization.
pub struct CrossRun2 {
    /// Level-flight calibration.
    pub level: CalibrationReport,
    /// Circling calibration.
    pub circle: CalibrationReport,
    /// Both.
    pub both: CalibrationReport,
}

/// Fig 9's flight: the large installation error on a level pass 150 m abeam.
pub(crate) fn fig9_flight() -> Result<Scenario, ExperimentError> {
    paper_scenario(
        70.0,
        level_pass_north([-2200.0, 150.0, 200.0]),
        LARGE_MOUNT_DEG,
        YawSource::Heading,
        [0.0; 3],
        0.0,
    )
}

/// Fig 9: large installation error, level flight.
pub fn fig9(runs: u64) -> Result<Fig9, ExperimentError> {
    let mut maes = [[vec![], vec![]], [vec![], vec![]], [vec![], vec![]]];
    let (mut t_stat, mut t_opt) = (vec![], vec![]);
    let mut first = None;
    let scenario = fig9_flight()?;
    for seed in 1..=runs {
        let out = sim(&scenario, seed)?;
        let report = calibrate_window(
            &out,
            DEFAULT_START_UNIX_NS,
            "uav-1",
            (1.0, 70.0),
            &CalibrationConfig::default(),
        )?;
        let truth = true_mount(&out, "uav-1")?;
        let (opt, stat) = corrections(&report);
        for (i, c) in [Correction::Rotation(Rotation3::identity()), stat, opt]
            .iter()
            .enumerate()
        {
            let (a, e) = c.mae_deg(&report.observations);
            maes[i][0].push(a);
            maes[i][1].push(e);
        }
        t_stat.push(angle_between_deg(&stat.rotation(), &truth));
        t_opt.push(angle_between_deg(&opt.rotation(), &truth));
        if first.is_none() {
            first = Some(report);
        }
    }
    let m = maes.map(|[a, e]| (mean(&a), mean(&e)));
    let first = first.ok_or_else(|| ExperimentError::Setup("no runs".into()))?;
    Ok((m, (mean(&t_stat), mean(&t_opt)), first))
}

/// Per-frame localization errors (north, east) and horizontal distance, for three corrections.
pub fn localize(
    out: &SimOutput,
    window_s: (f64, f64),
    rotations: &[Rotation3<f64>; 3],
) -> Result<Vec<LocalizationRow>, ExperimentError> {
    let id = VehicleId::new("uav-1").map_err(|e| ExperimentError::Setup(e.to_string()))?;
    let mut aligner = Aligner::new(id.clone(), SyncConfig::default());
    let mut tracks = Vec::new();
    for m in &out.messages {
        match m {
            Message::Track(t) if t.vehicle == id => tracks.push(t.clone()),
            other => {
                aligner.push(other);
            }
        }
    }
    let target_model = out
        .models
        .get("car-1")
        .ok_or_else(|| ExperimentError::Setup("no car-1".into()))?;
    let g = target_model.geodetic(0.0);
    let target = Geodetic {
        lat_rad: g.lat_rad,
        lon_rad: g.lon_rad,
        alt_m: g.height_m,
    };
    let from = DEFAULT_START_UNIX_NS + (window_s.0 * 1e9) as u64;
    let to = DEFAULT_START_UNIX_NS + (window_s.1 * 1e9) as u64;
    let mut rows = Vec::new();
    for t in tracks
        .iter()
        .filter(|t| t.stamp_ns >= from && t.stamp_ns <= to)
    {
        let Ok(inputs) = aligner.align(t) else {
            continue;
        };
        let pose = VehiclePose {
            antenna: inputs.own,
            body_from_ned: inputs.body_from_ned,
            lever_arm_body_m: inputs.lever_arm_body_m,
        };
        let distance = inputs.own.ned_to(&target, GeodesyModel::Wgs84).xy().norm();
        let mut row = [(0.0, 0.0, 0.0); 3];
        let mut ok = true;
        for (i, r) in rotations.iter().enumerate() {
            match geolocate(
                r,
                &pose,
                &inputs.cam_from_pod,
                &inputs.camera,
                t.pixel,
                target.alt_m,
            ) {
                Ok(p) => {
                    let e = target.ned_to(&p, GeodesyModel::Wgs84);
                    row[i] = (e.x, e.y, distance);
                }
                Err(_) => ok = false,
            }
        }
        if ok {
            rows.push(row);
        }
    }
    Ok(rows)
}

fn deviation_series(
    obs: &[Observation],
    c: &Correction,
    axis: usize,
    name: &str,
    colour: usize,
) -> Series {
    let t0 = obs.first().map_or(0, |o| o.stamp_ns);
    Series {
        name: name.into(),
        colour,
        style: Style::Points,
        points: obs
            .iter()
            .map(|o| {
                let d = c.deviation_rad(o);
                (
                    (o.stamp_ns - t0) as f64 * 1e-9,
                    if axis == 0 { d.0 } else { d.1 }.to_degrees(),
                )
            })
            .collect(),
    }
}

/// Runs everything; writes SVGs into `out_dir` if given; returns the results and the
/// printed report.
pub fn run(runs: u64, out_dir: Option<&Path>) -> Result<(PaperResults, String), ExperimentError> {
    let (table1, band_outputs) = table1(runs)?;
    let (table2, table3, cross_out, cross) = table2_3(runs)?;
    let (fig9_mae_deg, fig9_true_deg, fig9_report) = fig9(runs)?;
    let (opt, stat) = corrections(&cross.level);
    let rotations = [Rotation3::identity(), stat.rotation(), opt.rotation()];
    let rows = localize(&cross_out, LEVEL_WINDOW_S, &rotations)?;
    let mut localization = Localization {
        frames: rows.len(),
        ..Localization::default()
    };
    for i in 0..3 {
        localization.mae_m[i] = (
            mean(&rows.iter().map(|r| r[i].0.abs()).collect::<Vec<_>>()),
            mean(&rows.iter().map(|r| r[i].1.abs()).collect::<Vec<_>>()),
        );
    }
    let results = PaperResults {
        table1,
        table2,
        table3,
        table3_truth_deg: SMALL_MOUNT_DEG,
        fig9_mae_deg,
        fig9_true_deg,
        localization,
    };
    let report = render(&results, runs);
    if let Some(dir) = out_dir {
        std::fs::create_dir_all(dir)
            .map_err(|e| ExperimentError::Plot(format!("{}: {e}", dir.display())))?;
        std::fs::write(dir.join("paper.md"), &report)
            .map_err(|e| ExperimentError::Plot(e.to_string()))?;
        plots(dir, &band_outputs, &cross, &fig9_report, &rows)?;
    }
    Ok((results, report))
}

fn plots(
    dir: &Path,
    band_outputs: &[SimOutput],
    cross: &CrossRun2,
    fig9_report: &CalibrationReport,
    rows: &[LocalizationRow],
) -> Result<(), ExperimentError> {
    let _ = band_outputs;
    // Fig 5: deviations vs time, short band analogue: the level calibration of the cross flight.
    for (axis, name) in [(0, "azimuth"), (1, "elevation")] {
        let (opt, stat) = corrections(&cross.level);
        chart(
            &dir.join(format!("fig5_{name}.svg")),
            &format!("Fig 5 analogue: {name} deviation after calibration (level flight)"),
            "time (s)",
            "deviation (deg)",
            &[
                deviation_series(&cross.level.observations, &stat, axis, "statistical", 1),
                deviation_series(&cross.level.observations, &opt, axis, "optimal", 0),
            ],
        )?;
    }
    // Figs 7–8: deviation distributions of the five groups (optimal method), as strips.
    let groups: [(&CalibrationReport, &[Observation]); 5] = [
        (&cross.level, &cross.level.observations),
        (&cross.circle, &cross.circle.observations),
        (&cross.level, &cross.circle.observations),
        (&cross.circle, &cross.level.observations),
        (&cross.both, &cross.both.observations),
    ];
    for (axis, fig, name) in [(0, 7, "azimuth"), (1, 8, "elevation")] {
        let series: Vec<Series> = groups
            .iter()
            .enumerate()
            .map(|(g, (calib, obs))| {
                let (opt, _) = corrections(calib);
                Series {
                    name: format!("group {}", g + 1),
                    colour: g,
                    style: Style::Points,
                    points: obs
                        .iter()
                        .enumerate()
                        .map(|(k, o)| {
                            let d = opt.deviation_rad(o);
                            let jitter = ((k * 7919) % 1000) as f64 / 1000.0 * 0.6 - 0.3;
                            (
                                (g + 1) as f64 + jitter,
                                if axis == 0 { d.0 } else { d.1 }.to_degrees(),
                            )
                        })
                        .collect(),
                }
            })
            .collect();
        chart(
            &dir.join(format!("fig{fig}_{name}.svg")),
            &format!("Fig {fig} analogue: {name} deviations by group (optimal)"),
            "group",
            "deviation (deg)",
            &series,
        )?;
    }
    // Fig 9.
    for (axis, name) in [(0, "azimuth"), (1, "elevation")] {
        let (opt, stat) = corrections(fig9_report);
        chart(
            &dir.join(format!("fig9_{name}.svg")),
            &format!("Fig 9 analogue: large installation error, {name} deviation"),
            "time (s)",
            "deviation (deg)",
            &[
                deviation_series(
                    &fig9_report.observations,
                    &Correction::Rotation(Rotation3::identity()),
                    axis,
                    "uncalibrated",
                    2,
                ),
                deviation_series(&fig9_report.observations, &stat, axis, "statistical", 1),
                deviation_series(&fig9_report.observations, &opt, axis, "optimal", 0),
            ],
        )?;
    }
    // Figs 10–12: 2-D localization errors; Fig 13: vs distance.
    let names = ["uncalibrated", "statistical", "optimal"];
    let colours = [2, 1, 0];
    let scatter: Vec<Series> = (0..3)
        .map(|i| Series {
            name: names[i].into(),
            colour: colours[i],
            style: Style::Points,
            points: rows.iter().map(|r| (r[i].1, r[i].0)).collect(),
        })
        .collect();
    chart(
        &dir.join("fig10_12_localization.svg"),
        "Figs 10-12 analogue: localization error (level flight)",
        "east error Y (m)",
        "north error X (m)",
        &scatter,
    )?;
    for (axis, name) in [(0, "x_north"), (1, "y_east")] {
        let series: Vec<Series> = (0..3)
            .map(|i| Series {
                name: names[i].into(),
                colour: colours[i],
                style: Style::Points,
                points: rows
                    .iter()
                    .map(|r| (r[i].2, if axis == 0 { r[i].0 } else { r[i].1 }))
                    .collect(),
            })
            .collect();
        chart(
            &dir.join(format!("fig13_{name}.svg")),
            &format!("Fig 13 analogue: {name} localization error vs distance"),
            "horizontal distance (m)",
            "error (m)",
            &series,
        )?;
    }
    Ok(())
}

fn f4(x: f64) -> String {
    format!("{x:.4}°")
}

/// The tables as Markdown, simulated next to the paper's numbers.
pub fn render(r: &PaperResults, runs: u64) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "# The paper's Section 5 in simulation ({runs} Monte Carlo run(s) per experiment)\n"
    );
    let _ = writeln!(
        s,
        "MAE = the paper's figure (corrected vs measured pod angles). `true` = angle between the estimate and the truth; σ = engine-reported (yaw, pitch, roll); CRB = Cramér–Rao bound for 1 px noise alone (body x, y, z).\n"
    );
    let _ = writeln!(s, "## Table 1: calibration accuracy vs distance\n");
    let _ = writeln!(
        s,
        "| band | source | stat el | stat az | opt el | opt az | opt true | stat true | σ (y,p,r) | CRB (x,y,z) | observable |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|---|---|");
    for b in &r.table1 {
        let a = &b.accuracy;
        let band = format!("[{:.0} m, {:.0} m]", b.band_m.0, b.band_m.1);
        let _ = writeln!(
            s,
            "| {band} | paper | {} | {} | {} | {} | – | – | – | – | – |",
            f4(b.paper_deg[0]),
            f4(b.paper_deg[1]),
            f4(b.paper_deg[2]),
            f4(b.paper_deg[3])
        );
        let _ = writeln!(
            s,
            "| {band} | sim | {} | {} | {} | {} | {} | {} | {:.4}, {:.4}, {:.4} | {:.4}, {:.4}, {:.4} | {} |",
            f4(a.statistical_mae_deg.1),
            f4(a.statistical_mae_deg.0),
            f4(a.optimal_mae_deg.1),
            f4(a.optimal_mae_deg.0),
            f4(a.optimal_true_deg),
            f4(a.statistical_true_deg),
            a.sigma_deg[0],
            a.sigma_deg[1],
            a.sigma_deg[2],
            a.crb_deg[0],
            a.crb_deg[1],
            a.crb_deg[2],
            a.observable
        );
    }
    let _ = writeln!(
        s,
        "\n## Table 2: cross-verification (autopilot reports course as yaw; 0.7° sideslip while circling)\n"
    );
    let _ = writeln!(
        s,
        "| group | calibrate → apply | source | stat el | stat az | opt el | opt az | opt mean dev (az, el) |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|");
    for g in &r.table2 {
        let _ = writeln!(
            s,
            "| {} | {} | paper | {} | {} | {} | {} | – |",
            g.group,
            g.label,
            f4(g.paper_deg[0]),
            f4(g.paper_deg[1]),
            f4(g.paper_deg[2]),
            f4(g.paper_deg[3])
        );
        let _ = writeln!(
            s,
            "| {} | {} | sim | {} | {} | {} | {} | {:+.4}°, {:+.4}° |",
            g.group,
            g.label,
            f4(g.statistical_mae_deg.1),
            f4(g.statistical_mae_deg.0),
            f4(g.optimal_mae_deg.1),
            f4(g.optimal_mae_deg.0),
            g.optimal_mean_deg.0,
            g.optimal_mean_deg.1
        );
    }
    let t = r.table3_truth_deg;
    let _ = writeln!(
        s,
        "\n## Table 3: calibrated installation errors (seed 1; truth yaw {:.2}°, pitch {:.2}°, roll {:.2}°)\n",
        t[0], t[1], t[2]
    );
    let _ = writeln!(s, "| group | method | source | yaw | pitch | roll |");
    let _ = writeln!(s, "|---|---|---|---|---|---|");
    for row in &r.table3 {
        let p = row.paper_deg;
        let _ = writeln!(
            s,
            "| {} | statistical | paper | {} | {} | – |",
            row.group,
            f4(p[0]),
            f4(p[1])
        );
        let _ = writeln!(
            s,
            "| {} | statistical | sim | {} | {} | – |",
            row.group,
            f4(row.statistical_deg[0]),
            f4(row.statistical_deg[1])
        );
        let _ = writeln!(
            s,
            "| {} | optimal | paper | {} | {} | {} |",
            row.group,
            f4(p[2]),
            f4(p[3]),
            f4(p[4])
        );
        let _ = writeln!(
            s,
            "| {} | optimal | sim | {} | {} | {} |",
            row.group,
            f4(row.optimal_deg[0]),
            f4(row.optimal_deg[1]),
            f4(row.optimal_deg[2])
        );
    }
    let _ = writeln!(
        s,
        "\n## Fig 9: large installation error ({:.0}° yaw, {:.0}° pitch), level flight\n",
        LARGE_MOUNT_DEG[0], LARGE_MOUNT_DEG[1]
    );
    let _ = writeln!(
        s,
        "| correction | paper az | paper el | sim az | sim el | sim true error |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|");
    let m = r.fig9_mae_deg;
    let [y, p, r0] = LARGE_MOUNT_DEG.map(f64::to_radians);
    let uncalibrated_true = angle_between_deg(
        &Rotation3::identity(),
        &boresight_engine::rotation::from_euler_321(y, p, r0),
    );
    let _ = writeln!(
        s,
        "| uncalibrated | ~4° | ~8° | {} | {} | {} |",
        f4(m[0].0),
        f4(m[0].1),
        f4(uncalibrated_true)
    );
    let _ = writeln!(
        s,
        "| statistical | 0.1249° | 0.0956° | {} | {} | {} |",
        f4(m[1].0),
        f4(m[1].1),
        f4(r.fig9_true_deg.0)
    );
    let _ = writeln!(
        s,
        "| optimal | 0.0679° | 0.0804° | {} | {} | {} |",
        f4(m[2].0),
        f4(m[2].1),
        f4(r.fig9_true_deg.1)
    );
    let l = &r.localization;
    let _ = writeln!(
        s,
        "\n## Figs 10–13: cooperative-target localization, level flight ({} frames, seed 1)\n",
        l.frames
    );
    let _ = writeln!(
        s,
        "| correction | paper X | paper Y | sim X (north) | sim Y (east) |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|");
    let paper = [(2.67, 27.83), (2.11, 1.45), (1.24, 1.67)];
    for (i, name) in ["uncalibrated", "statistical", "optimal"]
        .iter()
        .enumerate()
    {
        let _ = writeln!(
            s,
            "| {name} | {:.2} m | {:.2} m | {:.2} m | {:.2} m |",
            paper[i].0, paper[i].1, l.mae_m[i].0, l.mae_m[i].1
        );
    }
    s
}
