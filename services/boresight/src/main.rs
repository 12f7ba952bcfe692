//! `boresight`: calibrate a UAV pod's installation error from tracking a cooperative target.
#![cfg_attr(not(test), warn(clippy::unwrap_used))]

mod calibrate;
mod config;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// Calibrate the mounting error of a UAV's gimbal pod while it tracks a cooperative target.
#[derive(Parser)]
#[command(version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Calibrate one vehicle offline from a recorded log (log format v1, JSON Lines).
    Calibrate {
        /// The log file.
        log: PathBuf,
        /// The vehicle whose pod to calibrate.
        #[arg(long)]
        vehicle: String,
        /// Print one JSON object instead of a table.
        #[arg(long)]
        json: bool,
        /// TOML configuration (services/boresight/boresight.toml lists every key and default).
        #[arg(long)]
        config: Option<PathBuf>,
        /// A previous `calibrate --json` output: the prior an unobservable axis is held at.
        #[arg(long)]
        prior: Option<PathBuf>,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Calibrate {
            log,
            vehicle,
            json,
            config,
            prior,
        } => calibrate::run(&calibrate::Args {
            log,
            vehicle,
            json,
            config,
            prior,
        }),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
