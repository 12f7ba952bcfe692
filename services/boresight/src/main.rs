//! `boresight`: calibrate a UAV pod's installation error from tracking a cooperative target.
//! Wiring only: each subcommand's module owns its arguments and its `execute`.
#![cfg_attr(not(test), warn(clippy::unwrap_used))]

use std::process::ExitCode;

#[cfg(feature = "demo")]
use boresight::demo;
use boresight::{
    calibrate, config_check, convert, init_logging, mavlink, point, record, replay, router, serve,
    status, swarm, view,
};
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
    /// Calibrate vehicles offline from a recorded log (log format v1 JSON Lines, an MCAP
    /// recording, or a MAVLink .tlog with --mavlink-config): one, several, or --all from
    /// one reading.
    Calibrate(calibrate::Args),
    /// Check a configuration file: valid or not, what the node may publish and query,
    /// where it listens and connects, and every setting that leaves it open.
    Config(config_check::Args),
    /// Convert a MAVLink telemetry log (or a log, or a recording) to log format v1 (JSON
    /// Lines), for inspection, or to an MCAP recording (--to mcap).
    Convert(convert::Args),
    /// Bridge a live MAVLink link (autopilot, gimbals, tracker) into the vehicle's
    /// iceoryx2 streams and zenoh; aim the gimbal on request; publish target fixes.
    Mavlink(mavlink::Args),
    /// Aim a vehicle's gimbal at a geocoordinate with its calibration applied, through its
    /// running `boresight mavlink`; prints the angles sent.
    Point(point::Args),
    /// Calibrate one or many vehicles live: own streams over iceoryx2, targets and
    /// results over zenoh; one process hosts any number of calibrators.
    Serve(serve::Args),
    /// Publish a recorded log live through iceoryx2 and zenoh.
    Replay(replay::Args),
    /// Record what flows on zenoh (and hosted vehicles' own iceoryx2 streams) to an MCAP
    /// file for Foxglove, `calibrate` and `replay`.
    Record(record::Args),
    /// A simulated swarm calibrating itself over real zenoh and iceoryx2 (the 6-UAV demo,
    /// or a generated swarm of any size with --uavs).
    #[cfg(feature = "demo")]
    Demo(demo::Args),
    /// Run a site's zenoh router: the site's calibrators connect to it as clients, the
    /// routers of other sites link to it (docs/TRANSPORT.md).
    Router(router::Args),
    /// Print the latest calibration of one or all vehicles, asked over zenoh.
    Status(status::Args),
    /// Set up an authenticated swarm: an authority, and per node a certificate, its key
    /// and a boresight.toml with mutual TLS and the swarm's access table.
    Swarm(swarm::Args),
    /// Serve the ground station's live web page of the swarm's calibration: map, table,
    /// per-vehicle history, fed from zenoh.
    View(view::Args),
}

/// A reader that closes the pipe early (`calibrate … | head -2`) ends the command quietly
/// with the status a shell shows for SIGPIPE, as Unix tools do, instead of a panic or an
/// error message: `println!` panics on a closed stdout, and written output returns the
/// error.
fn quiet_on_broken_pipe() {
    let default = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let payload = info.payload();
        let text = payload
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| payload.downcast_ref::<&str>().copied())
            .unwrap_or("");
        if text.contains("failed printing to stdout") && text.contains("Broken pipe") {
            std::process::exit(BROKEN_PIPE_STATUS);
        }
        default(info);
    }));
}

/// 128 + SIGPIPE.
const BROKEN_PIPE_STATUS: i32 = 141;

fn is_broken_pipe(e: &anyhow::Error) -> bool {
    e.chain().any(|cause| {
        cause
            .downcast_ref::<std::io::Error>()
            .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
    })
}

fn main() -> ExitCode {
    quiet_on_broken_pipe();
    let cli = Cli::parse();
    // The long-running services log; the one-shot commands print their answer.
    let result = match cli.command {
        Command::Calibrate(args) => calibrate::execute(args),
        Command::Config(args) => config_check::execute(args),
        Command::Convert(args) => convert::execute(args),
        Command::Mavlink(args) => {
            init_logging();
            mavlink::execute(args)
        }
        Command::Point(args) => point::execute(args),
        Command::Serve(args) => {
            init_logging();
            serve::execute(args)
        }
        Command::Replay(args) => {
            init_logging();
            replay::execute(args)
        }
        Command::Record(args) => {
            init_logging();
            record::execute(args)
        }
        #[cfg(feature = "demo")]
        Command::Demo(args) => {
            init_logging();
            demo::execute(args)
        }
        Command::Router(args) => {
            init_logging();
            boresight::runtime().and_then(|rt| rt.block_on(router::execute(args)))
        }
        Command::Status(args) => status::execute(args),
        Command::Swarm(args) => swarm::execute(args),
        Command::View(args) => {
            init_logging();
            view::execute(args)
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) if is_broken_pipe(&e) => ExitCode::from(BROKEN_PIPE_STATUS as u8),
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
