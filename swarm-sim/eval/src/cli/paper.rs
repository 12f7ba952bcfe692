//! `boresight-eval paper`.

use std::path::PathBuf;

/// The paper's Section 5.
#[derive(clap::Args)]
pub struct Args {
    /// Directory for paper.md and the SVG plots.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Monte Carlo runs per experiment (CI uses the default; 20+ for stable numbers).
    #[arg(long, default_value_t = 3)]
    runs: u64,
}

/// Runs the experiments: the tables on stdout, paper.md and the plots in `--out`.
pub fn execute(args: Args) -> anyhow::Result<()> {
    let (_, report) = boresight_eval::paper::run(args.runs.max(1), args.out.as_deref())?;
    println!("{report}");
    if let Some(dir) = args.out {
        tracing::info!(out = %dir.display(), "wrote paper.md and SVG plots");
    }
    Ok(())
}
