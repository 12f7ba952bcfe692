//! `boresight calibrate LOG --vehicle ID [--json]`: LOG is log format v1 (JSON Lines), an
//! MCAP recording (`boresight record`), or a MAVLink `.tlog` (with `--mavlink-config`),
//! read by [`crate::input`].

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::{Context, bail};
use boresight_engine::calibrate::{CalibrationReport, calibrate_messages};
use boresight_engine::rotation::from_euler_321;
use boresight_engine::wahba::Prior;
use boresight_schemas::VehicleId;
use serde::{Deserialize, Serialize};

use crate::config::Config;

/// Arguments of the subcommand.
#[derive(clap::Args)]
pub struct Args {
    /// The log file: log format v1, an MCAP recording (by its magic), or a .tlog (by
    /// extension or content).
    pub log: PathBuf,
    /// The vehicle whose pod to calibrate.
    #[arg(long)]
    pub vehicle: String,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
    /// TOML configuration (services/boresight/boresight.toml lists every key and default).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// A previous `calibrate --json` output: the prior an unobservable axis is held at.
    #[arg(long)]
    pub prior: Option<PathBuf>,
    /// MAVLink bridge configuration (TOML, docs/MAVLINK.md), needed for a .tlog.
    #[arg(long)]
    pub mavlink_config: Option<PathBuf>,
}

/// Runs the subcommand.
pub fn execute(args: Args) -> anyhow::Result<()> {
    run(&args)
}

/// The `--json` output (and the `--prior` input). Degrees: this is an edge.
#[derive(Serialize, Deserialize)]
pub struct Output {
    /// The calibrated vehicle.
    pub vehicle: String,
    /// Observation counts.
    pub observations: Counts,
    /// The optimal (Wahba) solution.
    pub optimal: Optimal,
    /// The paper's statistical method.
    pub statistical: Statistical,
    /// The paper's accuracy figure.
    pub residual_mae_deg: Mae,
    /// Observations used per target vehicle.
    pub targets: BTreeMap<String, usize>,
}

#[derive(Serialize, Deserialize)]
/// Observation counts.
pub struct Counts {
    /// Observations in the estimate.
    pub used: usize,
    /// Bad lines plus rejected frames.
    pub rejected: usize,
    /// Records that did not parse or validate: JSONL lines, or MAVLink frames and
    /// refused fields of a tlog.
    pub bad_lines: usize,
    /// Rejected frames by reason.
    pub rejected_frames: BTreeMap<String, usize>,
}

#[derive(Serialize, Deserialize)]
/// The optimal solution, degrees.
pub struct Optimal {
    /// 3-2-1 yaw of `R_pod_body`.
    pub yaw_deg: f64,
    /// 3-2-1 pitch.
    pub pitch_deg: f64,
    /// 3-2-1 roll.
    pub roll_deg: f64,
    /// 1σ of yaw, pitch, roll.
    pub sigma_deg: [f64; 3],
    /// All three axes determined by the data.
    pub observable: bool,
    /// Body-frame axis held at the prior when not observable.
    pub held_axis_body: Option<[f64; 3]>,
    /// Spread of the lines of sight about their least-constrained axis.
    pub los_spread_deg: f64,
    /// `R_pod_body` as a unit quaternion, scalar first.
    pub quaternion_wxyz: [f64; 4],
    /// Residual-scale factor on the predicted noise (≈1 when the noise model fits).
    pub unit_weight_sigma: f64,
}

#[derive(Serialize, Deserialize)]
/// The statistical method, degrees.
pub struct Statistical {
    /// Mean azimuth difference.
    pub yaw_deg: f64,
    /// Mean elevation difference.
    pub pitch_deg: f64,
}

#[derive(Serialize, Deserialize)]
/// Mean absolute residuals, degrees.
pub struct Mae {
    /// Azimuth.
    pub azimuth: f64,
    /// Elevation.
    pub elevation: f64,
}

/// Runs the command.
pub fn run(args: &Args) -> anyhow::Result<()> {
    let vehicle = VehicleId::new(args.vehicle.clone()).context("--vehicle")?;
    let config = Config::load_or_default(args.config.as_deref())?;
    let prior = match &args.prior {
        Some(path) => prior_from_output(path, config.prior.sigma_deg)?,
        None => config.prior.to_prior(),
    };

    let (_, input) = crate::input::load(&args.log, args.mavlink_config.as_deref())?;
    for line in &input.report {
        eprintln!("{line}");
    }
    let report = match calibrate_messages(&input.messages, &vehicle, &config.calibration, &prior) {
        Ok(report) => report,
        Err(e) => bail!(
            "cannot calibrate {vehicle} from {}: {e}{}",
            args.log.display(),
            if input.bad == 0 {
                String::new()
            } else {
                format!(" ({} bad records skipped)", input.bad)
            }
        ),
    };
    let output = to_output(&report, input.bad);
    if args.json {
        println!("{}", serde_json::to_string(&output)?);
    } else {
        print_table(&output);
    }
    Ok(())
}

fn prior_from_output(path: &PathBuf, sigma_deg: f64) -> anyhow::Result<Prior> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read prior {}", path.display()))?;
    let previous: Output = serde_json::from_str(&text)
        .with_context(|| format!("{} is not a `calibrate --json` output", path.display()))?;
    let o = &previous.optimal;
    Ok(Prior {
        pod_from_body: nalgebra::UnitQuaternion::from_rotation_matrix(&from_euler_321(
            o.yaw_deg.to_radians(),
            o.pitch_deg.to_radians(),
            o.roll_deg.to_radians(),
        )),
        // The previous calibration's own σ, or the configured prior σ if it held an axis.
        sigma_rad: o
            .sigma_deg
            .iter()
            .copied()
            .fold(0.0f64, f64::max)
            .max(1e-6)
            .min(sigma_deg)
            .to_radians(),
    })
}

fn to_output(report: &CalibrationReport, bad_lines: usize) -> Output {
    let s = &report.optimal;
    let deg = |r: f64| r.to_degrees();
    Output {
        vehicle: report.vehicle.to_string(),
        observations: Counts {
            used: report.used(),
            rejected: bad_lines + report.rejected_total(),
            bad_lines,
            rejected_frames: report.rejected.clone(),
        },
        optimal: Optimal {
            yaw_deg: deg(s.euler.yaw_rad),
            pitch_deg: deg(s.euler.pitch_rad),
            roll_deg: deg(s.euler.roll_rad),
            sigma_deg: s.sigma_rad.map(deg),
            observable: s.observable,
            held_axis_body: s.held_axis_body.map(|a| [a.x, a.y, a.z]),
            los_spread_deg: deg(s.los_spread_rad),
            quaternion_wxyz: [
                s.pod_from_body.w,
                s.pod_from_body.i,
                s.pod_from_body.j,
                s.pod_from_body.k,
            ],
            unit_weight_sigma: s.unit_weight_sigma,
        },
        statistical: Statistical {
            yaw_deg: deg(report.statistical.yaw_rad),
            pitch_deg: deg(report.statistical.pitch_rad),
        },
        residual_mae_deg: Mae {
            azimuth: deg(report.residual_mae.azimuth_rad),
            elevation: deg(report.residual_mae.elevation_rad),
        },
        targets: report
            .targets
            .iter()
            .map(|(k, v)| (k.to_string(), *v))
            .collect(),
    }
}

fn print_table(o: &Output) {
    let opt = &o.optimal;
    println!("pod installation error of {}", o.vehicle);
    println!(
        "  observations: {} used, {} rejected ({} bad records{})",
        o.observations.used,
        o.observations.rejected,
        o.observations.bad_lines,
        o.observations
            .rejected_frames
            .iter()
            .map(|(k, v)| format!(", {v} {k}"))
            .collect::<String>()
    );
    let targets: Vec<String> = o
        .targets
        .iter()
        .map(|(k, v)| format!("{k} ({v})"))
        .collect();
    println!("  targets: {}", targets.join(", "));
    println!();
    println!(
        "  {:<12} {:>10} {:>10} {:>10}",
        "method", "yaw °", "pitch °", "roll °"
    );
    println!(
        "  {:<12} {:>10.4} {:>10.4} {:>10.4}",
        "optimal", opt.yaw_deg, opt.pitch_deg, opt.roll_deg
    );
    println!(
        "  {:<12} {:>10.4} {:>10.4} {:>10.4}",
        "  1σ", opt.sigma_deg[0], opt.sigma_deg[1], opt.sigma_deg[2]
    );
    println!(
        "  {:<12} {:>10.4} {:>10.4} {:>10}",
        "statistical", o.statistical.yaw_deg, o.statistical.pitch_deg, "-"
    );
    println!();
    println!(
        "  residual MAE: azimuth {:.4}°, elevation {:.4}°",
        o.residual_mae_deg.azimuth, o.residual_mae_deg.elevation
    );
    if opt.observable {
        println!(
            "  observable: yes (line-of-sight spread {:.1}°)",
            opt.los_spread_deg
        );
    } else {
        let a = opt.held_axis_body.unwrap_or([0.0; 3]);
        println!(
            "  observable: NO — the lines of sight spread only {:.2}°; rotation about body axis \
             [{:.3}, {:.3}, {:.3}] is held at the prior. Fly a varied path (turns, a pass) to \
             determine it.",
            opt.los_spread_deg, a[0], a[1], a[2]
        );
    }
}
