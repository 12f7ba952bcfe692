//! `boresight-eval coverage`.

use std::path::PathBuf;

use anyhow::Context;
use boresight_eval::coverage;

/// The σ coverage campaign.
#[derive(clap::Args)]
pub struct Args {
    /// Number of simulated flights (cycling through the seven geometries).
    #[arg(long, default_value_t = 210)]
    flights: u64,
    /// Campaign seed (every flight's draws and noise follow from it).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Worker threads.
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// Offline calibrations on growing prefixes, every this many seconds of tracking
    /// (0: online only).
    #[arg(long = "offline-step-s", default_value_t = 10.0)]
    offline_step_s: f64,
    /// Directory for coverage.md and coverage.svg.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Ablation: the online jackknife's initial block, s (engine default 0.25).
    #[arg(long = "block-s")]
    block_s: Option<f64>,
    /// Ablation: GNSS consider term assuming a constant bias only.
    #[arg(long = "constant-gnss-bias")]
    constant_gnss_bias: bool,
    /// RTK-grade positioning for every vehicle (GNSS errors scaled to centimetres).
    #[arg(long)]
    rtk: bool,
    /// Also judge the demo's live table (every UAV, solved once a second) for seeds 1..=N.
    #[arg(long = "demo-seeds", default_value_t = 0)]
    demo_seeds: u64,
}

/// Flies the campaign: the table on stdout, coverage.md and coverage.svg in `--out`.
pub fn execute(args: Args) -> anyhow::Result<()> {
    let started = std::time::Instant::now();
    let mut config = boresight_engine::online::OnlineConfig::default();
    if let Some(b) = args.block_s {
        config.block_s = b;
    }
    if args.constant_gnss_bias {
        config.calibration.gnss_error_persistence =
            boresight_engine::calibrate::GnssErrorPersistence::Constant;
    }
    let results = coverage::campaign(
        args.seed,
        args.flights,
        args.threads,
        args.offline_step_s,
        if args.rtk {
            coverage::Positioning::Rtk
        } else {
            coverage::Positioning::Standard
        },
        &config,
    )?;
    let mut report = coverage::report(&results, args.out.as_deref())?;
    if args.demo_seeds > 0 {
        let demo = coverage::demo_campaign(1..=args.demo_seeds, &config)?;
        report.push_str(&coverage::demo_report(&demo));
    }
    println!("{report}");
    if let Some(dir) = args.out {
        std::fs::write(dir.join("coverage.md"), &report)
            .with_context(|| format!("cannot write {}", dir.display()))?;
        tracing::info!(out = %dir.display(), "wrote coverage.md and coverage.svg");
    }
    tracing::info!(
        seconds = format!("{:.1}", started.elapsed().as_secs_f64()),
        "campaign done"
    );
    Ok(())
}
