//! `boresight record --out exercise.mcap [--vehicle ID …] [--inputs fleet] [--duration-s T]`:
//! what flows on zenoh, and the own iceoryx2 streams of vehicles hosted on this machine,
//! into one MCAP file for Foxglove and for `calibrate`/`replay` (`boresight_record::live`).

use std::collections::BTreeSet;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use boresight_record::live::{Options, record};
use boresight_transport::shm::Inputs;

use crate::config::Config;
use crate::serve::Inputs as InputsArg;
use crate::vehicle_args;

/// Arguments of the subcommand.
#[derive(clap::Args)]
pub struct Args {
    /// The MCAP file to write (created or truncated).
    #[arg(long)]
    pub out: PathBuf,
    /// TOML configuration (the zenoh session and `[serve] root`).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Stop after this many seconds (default: at SIGINT/SIGTERM).
    #[arg(long)]
    pub duration_s: Option<f64>,
    /// A vehicle hosted on this machine whose own iceoryx2 streams (attitude, gimbal,
    /// geo, track, camera, mount) are recorded too (repeatable): what `calibrate` needs.
    #[arg(long = "vehicle")]
    pub vehicles: Vec<String>,
    /// Where those own streams come from: each vehicle's services (the default when a
    /// vehicle is named) or the fleet services (then, with no vehicle named, every
    /// vehicle that appears).
    #[arg(long, value_enum)]
    pub inputs: Option<InputsArg>,
    /// Close an MCAP chunk at least this often, seconds: what a recorder killed without
    /// finishing may lose.
    #[arg(long, default_value_t = 1.0)]
    pub flush_s: f64,
}

/// Runs the subcommand until SIGINT/SIGTERM or `--duration-s`.
pub fn execute(args: Args) -> anyhow::Result<()> {
    let config = Config::load_or_default(args.config.as_deref())?;
    let vehicles = vehicle_args(&args.vehicles)?;
    let own = match (args.inputs, vehicles.is_empty()) {
        (Some(InputsArg::Fleet), true) => Some(Inputs::Fleet { only: None }),
        (Some(InputsArg::Fleet), false) => Some(Inputs::Fleet {
            only: Some(vehicles.into_iter().collect::<BTreeSet<_>>()),
        }),
        (_, false) => Some(Inputs::Vehicles(vehicles)),
        (Some(InputsArg::Vehicle), true) => anyhow::bail!("--inputs vehicle needs --vehicle"),
        (None, true) => None,
    };
    let seconds = |what: &str, s: f64| {
        anyhow::ensure!(s.is_finite() && s > 0.0, "{what} must be positive");
        Ok(Duration::from_secs_f64(s))
    };
    let duration = args
        .duration_s
        .map(|s| seconds("--duration-s", s))
        .transpose()?;
    let options = Options {
        out: args.out.clone(),
        zenoh: config.zenoh.clone(),
        names: config.names(),
        own,
        duration,
        flush_period: seconds("--flush-s", args.flush_s)?,
    };
    let out = args.out.display().to_string();
    // Elapsed time (of --duration-s) on a terminal; the recorder's own counts at the end.
    let bar = match duration {
        Some(d) => {
            let bar = crate::progress::bar(d.as_secs(), &format!("recording {out} (s)"), false);
            let ticker = bar.clone();
            std::thread::spawn(move || {
                let start = std::time::Instant::now();
                while !ticker.is_finished() {
                    ticker.set_position(start.elapsed().as_secs());
                    std::thread::sleep(Duration::from_millis(250));
                }
            });
            bar
        }
        None => crate::progress::spinner(&format!("recording {out}")),
    };
    let report = crate::runtime()?
        .block_on(record(options, crate::terminated(), |locators| {
            bar.suspend(|| tracing::info!(out, ?locators, "recording"));
        }))
        .with_context(|| format!("recording {out}"));
    bar.finish_and_clear();
    let report = report?;
    tracing::info!(
        out,
        messages = report.counts.total(),
        channels = report.counts.per_topic.len(),
        bad_payloads = report.bad_payloads,
        unencodable = report.unencodable,
        "recording finished"
    );
    Ok(())
}
