//! `boresight-eval protocols`.

use std::path::PathBuf;

use anyhow::Context;
use boresight_eval::protocols;

/// The take-off protocols.
#[derive(clap::Args)]
pub struct Args {
    /// Seeds per protocol and positioning (1..=N).
    #[arg(long, default_value_t = 5)]
    seeds: u64,
    /// Also the RTK ablations: tracker, attitude, gimbal noise halved, then all three.
    #[arg(long)]
    ablation: bool,
    /// Worker threads.
    #[arg(long, default_value_t = 1)]
    threads: usize,
    /// Instead: the offline table (growing prefixes, standard positioning), N runs.
    #[arg(long)]
    offline_runs: Option<u64>,
    /// Directory for protocols.md.
    #[arg(long)]
    out: Option<PathBuf>,
}

/// Flies the protocols: the table on stdout and in `--out`/protocols.md.
pub fn execute(args: Args) -> anyhow::Result<()> {
    let report = if let Some(runs) = args.offline_runs {
        protocols::run(runs.max(1))?.1
    } else {
        let mut variants = vec![protocols::Variant::STANDARD, protocols::Variant::RTK];
        if args.ablation {
            variants.extend(protocols::Variant::rtk_ablations());
        }
        let results = protocols::run_online(args.seeds.max(1), &variants, args.threads)?;
        protocols::render_online(&results)
    };
    println!("{report}");
    if let Some(dir) = args.out {
        std::fs::create_dir_all(&dir)
            .with_context(|| format!("cannot create {}", dir.display()))?;
        std::fs::write(dir.join("protocols.md"), &report)
            .with_context(|| format!("cannot write {}", dir.display()))?;
    }
    Ok(())
}
