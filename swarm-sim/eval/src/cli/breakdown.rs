//! `boresight-eval breakdown`.

use std::path::PathBuf;

use anyhow::Context;
use boresight_eval::breakdown;

/// The wrong-lock breakdown curve.
#[derive(clap::Args)]
pub struct Args {
    /// Runs per share (seeds 1..=N).
    #[arg(long, default_value_t = 5)]
    seeds: u64,
    /// Decoy shares to fly, comma-separated (default: 0 to 90 %, and 75 %).
    #[arg(long, value_delimiter = ',', default_values_t = breakdown::SHARES)]
    shares: Vec<f64>,
    /// Directory for breakdown.md and breakdown.svg.
    #[arg(long)]
    out: Option<PathBuf>,
}

/// Runs every share: the table on stdout, breakdown.md and breakdown.svg in `--out`.
pub fn execute(args: Args) -> anyhow::Result<()> {
    let runs = breakdown::run(&args.shares, args.seeds.max(1))?;
    let report = breakdown::report(&runs, args.out.as_deref())?;
    println!("{report}");
    if let Some(dir) = args.out {
        std::fs::write(dir.join("breakdown.md"), &report)
            .with_context(|| format!("cannot write {}", dir.display()))?;
    }
    Ok(())
}
