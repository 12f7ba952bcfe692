//! `boresight-eval`: the experiments that judge the engine on simulated flights: the
//! paper's Section 5, the σ coverage campaign, the wrong-lock breakdown and the take-off
//! protocols, geolocation at 1 km (docs/EXPERIMENTS.md).

use clap::{Parser, Subcommand};

mod cli;

#[derive(Parser)]
#[command(
    name = "boresight-eval",
    version,
    about = "The experiments that judge boresight's engine on swarm-sim's flights"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// The paper's Section 5: Tables 1-3, Fig 9, Figs 10-13 (tables on stdout, SVGs in OUT).
    Paper(cli::paper::Args),
    /// Monte Carlo coverage of σ at every solve: varied flights, online and offline, judged
    /// against the truth whenever they say converged.
    Coverage(cli::coverage::Args),
    /// True error against the share of frames locked on a decoy 47 m from the target
    /// (0-70 %), offline and online.
    Breakdown(cli::breakdown::Args),
    /// Rotary take-off, fixed-wing take-off roll and swarm protocols: time to σ <= 0.05°
    /// online, with standard and with RTK positioning.
    Protocols(cli::protocols::Args),
    /// A target located at 1 km from the compensated line of sight (the bridge's fixes),
    /// with the online calibration, the true mount and none, against the truth.
    Geolocation(cli::geolocation::Args),
}

fn main() -> anyhow::Result<()> {
    use std::io::IsTerminal;
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        // Colour codes only for a terminal: a pipe or a CI log gets plain text.
        .with_ansi(std::io::stderr().is_terminal())
        .init();
    match Cli::parse().command {
        Command::Paper(args) => cli::paper::execute(args),
        Command::Coverage(args) => cli::coverage::execute(args),
        Command::Breakdown(args) => cli::breakdown::execute(args),
        Command::Protocols(args) => cli::protocols::execute(args),
        Command::Geolocation(args) => cli::geolocation::execute(args),
    }
}
