//! `boresight status [--vehicle ID] [--json]`: the latest calibrations, asked over zenoh.
//! Different answers for one vehicle are shown as a conflict, never one of them.

use std::path::PathBuf;
use std::time::Duration;

use boresight_schemas::Calibration;
use boresight_transport::bus::{Bus, CalibrationConflict};

use crate::config::Config;
use crate::{runtime, vehicle_arg};

/// Arguments of the subcommand.
#[derive(clap::Args)]
pub struct Args {
    /// Only this vehicle.
    #[arg(long)]
    pub vehicle: Option<String>,
    /// Print a JSON array instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Seconds to wait for answers.
    #[arg(long, default_value_t = 2.0)]
    pub timeout_s: f64,
    /// TOML configuration.
    #[arg(long)]
    pub config: Option<PathBuf>,
}

/// Runs the subcommand: fails when no calibrator answers.
pub fn execute(args: Args) -> anyhow::Result<()> {
    let config = Config::load_or_default(args.config.as_deref())?;
    let vehicle = args.vehicle.as_deref().map(vehicle_arg).transpose()?;
    runtime()?.block_on(async {
        let bus = Bus::open(&config.zenoh, config.names()).await?;
        let answers = bus
            .query_calibrations(vehicle.as_ref(), Duration::from_secs_f64(args.timeout_s))
            .await?;
        bus.close().await.ok();
        if args.json {
            let mut array: Vec<_> = answers.calibrations.iter().map(to_json).collect();
            array.extend(answers.conflicts.iter().map(conflict_json));
            println!("{}", serde_json::to_string(&array)?);
        } else {
            print_table(&answers.calibrations);
            for c in &answers.conflicts {
                println!(
                    "{:<12} CONFLICT: {} different calibrations answered, none believed",
                    c.vehicle.as_str(),
                    c.answers.len()
                );
            }
        }
        for b in &answers.bad {
            eprintln!("ignored a reply: {b}");
        }
        for c in &answers.conflicts {
            eprintln!(
                "{}: {} different calibrations answered (a second calibrator or a forger)",
                c.vehicle,
                c.answers.len()
            );
        }
        anyhow::ensure!(
            !answers.calibrations.is_empty() || !answers.conflicts.is_empty(),
            "no calibrator answered within {} s",
            args.timeout_s
        );
        Ok(())
    })
}

/// One calibration as JSON (degrees: an edge).
pub fn to_json(c: &Calibration) -> serde_json::Value {
    let deg = |r: f64| r.to_degrees();
    serde_json::json!({
        "vehicle": c.vehicle.to_string(),
        "yaw_deg": deg(c.yaw_rad),
        "pitch_deg": deg(c.pitch_rad),
        "roll_deg": deg(c.roll_rad),
        "sigma_deg": c.sigma_rad.map(deg),
        "observable": c.observable,
        "held_axis_body": c.held_axis_body,
        "converged": c.converged,
        "change_detected": c.change_detected,
        "observations": {"used": c.observations_used, "rejected": c.observations_rejected},
        "targets": c.targets.iter().map(|t| (t.target.to_string(), t.observations)).collect::<std::collections::BTreeMap<_, _>>(),
        "suspect_targets": c.suspect_targets.iter().map(ToString::to_string).collect::<Vec<_>>(),
        "quaternion_wxyz": c.pod_from_body_wxyz,
        "stamp_ns": c.stamp_ns,
    })
}

/// A vehicle whose answers conflict, as JSON: `conflict` true and every answer, so a
/// script sees that it has no single calibration rather than one picked at random.
pub fn conflict_json(c: &CalibrationConflict) -> serde_json::Value {
    serde_json::json!({
        "vehicle": c.vehicle.to_string(),
        "conflict": true,
        "answers": c.answers.iter().map(to_json).collect::<Vec<_>>(),
    })
}

/// Prints calibrations as a table.
pub fn print_table(calibrations: &[Calibration]) {
    println!(
        "{:<12} {:>9} {:>9} {:>9}  {:>21}  {:<9} {:>7}  targets",
        "vehicle", "yaw °", "pitch °", "roll °", "1σ (y, p, r) °", "state", "used"
    );
    for c in calibrations {
        let state = if c.change_detected {
            "CHANGED"
        } else if c.converged {
            "converged"
        } else if !c.observable {
            "held"
        } else {
            "learning"
        };
        let mut targets: Vec<String> = c.targets.iter().map(|t| t.target.to_string()).collect();
        // Suspects (broadcast disagrees with the pod, left out) are marked, not hidden.
        targets.extend(c.suspect_targets.iter().map(|t| format!("{t}(SUSPECT)")));
        println!(
            "{:<12} {:>9.4} {:>9.4} {:>9.4}  {:>6.3} {:>6.3} {:>6.3}  {:<9} {:>7}  {}",
            c.vehicle.as_str(),
            c.yaw_rad.to_degrees(),
            c.pitch_rad.to_degrees(),
            c.roll_rad.to_degrees(),
            c.sigma_rad[0].to_degrees(),
            c.sigma_rad[1].to_degrees(),
            c.sigma_rad[2].to_degrees(),
            state,
            c.observations_used,
            targets.join(",")
        );
    }
}
