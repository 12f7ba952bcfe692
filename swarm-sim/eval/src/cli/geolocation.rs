//! `boresight-eval geolocation`.

use std::path::PathBuf;

use anyhow::Context;
use boresight_eval::geolocation;

/// Geolocation at 1 km with the online calibration, against the truth.
#[derive(clap::Args)]
pub struct Args {
    /// Runs (seeds 1..=N).
    #[arg(long, default_value_t = 5)]
    seeds: u64,
    /// Attitude noise of the flight, degrees (1σ per angle, white).
    #[arg(long = "attitude-noise-deg", default_value_t = geolocation::ATTITUDE_NOISE_DEG)]
    attitude_noise_deg: f64,
    /// Directory for geolocation.md.
    #[arg(long)]
    out: Option<PathBuf>,
}

/// Flies the runs: the table on stdout, geolocation.md in `--out`.
pub fn execute(args: Args) -> anyhow::Result<()> {
    let runs = geolocation::campaign(args.seeds, args.attitude_noise_deg)?;
    let report = geolocation::report(&runs, args.attitude_noise_deg);
    println!("{report}");
    if let Some(dir) = args.out {
        std::fs::create_dir_all(&dir)
            .with_context(|| format!("cannot create {}", dir.display()))?;
        std::fs::write(dir.join("geolocation.md"), &report)
            .with_context(|| format!("cannot write {}", dir.display()))?;
    }
    Ok(())
}
