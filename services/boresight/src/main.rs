//! `boresight`: calibrate a UAV pod's installation error from tracking a cooperative target.
#![cfg_attr(not(test), warn(clippy::unwrap_used))]

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::Context;
use boresight::config::Config;
#[cfg(feature = "demo")]
use boresight::demo;
use boresight::{calibrate, convert, input, mavlink, replay, serve, status};
use boresight_schemas::VehicleId;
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
    /// Calibrate one vehicle offline from a recorded log (log format v1 JSON Lines, or a
    /// MAVLink .tlog with --mavlink-config).
    Calibrate {
        /// The log file (.tlog detected by extension or content).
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
        /// MAVLink bridge configuration (TOML, docs/MAVLINK.md), needed for a .tlog.
        #[arg(long)]
        mavlink_config: Option<PathBuf>,
    },
    /// Convert a MAVLink telemetry log to log format v1 (JSON Lines), for inspection.
    Convert {
        /// The .tlog file.
        input: PathBuf,
        /// Output format.
        #[arg(long, value_enum, default_value = "jsonl")]
        to: convert::Format,
        /// MAVLink bridge configuration (TOML, docs/MAVLINK.md).
        #[arg(long)]
        mavlink_config: Option<PathBuf>,
        /// Output file (default stdout).
        #[arg(short = 'o', long)]
        output: Option<PathBuf>,
    },
    /// Bridge a live MAVLink link (autopilot, gimbals, tracker) into the vehicle's
    /// iceoryx2 streams and zenoh; aim the gimbal on request; publish target fixes.
    Mavlink {
        /// udpin:IP:PORT, udpout:HOST:PORT, tcp:HOST:PORT or serial:PATH:BAUD.
        #[arg(long)]
        connect: String,
        /// The vehicle whose calibrator gets the streams.
        #[arg(long)]
        vehicle: String,
        /// TOML configuration (namespace, zenoh).
        #[arg(long)]
        config: Option<PathBuf>,
        /// MAVLink bridge configuration (TOML, docs/MAVLINK.md).
        #[arg(long)]
        mavlink_config: PathBuf,
        /// Our MAVLink component id on the vehicle's system (191: onboard computer).
        #[arg(long, default_value_t = 191)]
        component_id: u8,
        /// Seconds between counter reports in the log.
        #[arg(long, default_value_t = 10.0)]
        stats_period_s: f64,
    },
    /// Aim a vehicle's gimbal at a geocoordinate with its calibration applied, through its
    /// running `boresight mavlink`; prints the angles sent.
    Point {
        /// The vehicle.
        #[arg(long)]
        vehicle: String,
        /// Target latitude, degrees.
        #[arg(long, allow_hyphen_values = true)]
        lat: f64,
        /// Target longitude, degrees.
        #[arg(long, allow_hyphen_values = true)]
        lon: f64,
        /// Target WGS84 ellipsoidal height, metres.
        #[arg(long, allow_hyphen_values = true)]
        alt: f64,
        /// The gimbal device (component id) to aim (default: the first configured).
        #[arg(long)]
        gimbal: Option<u8>,
        /// Keep the geocoordinate in the image centre for this long, seconds: the bridge
        /// re-sends the command from the newest pose (`[point] rate_hz`). 0 sends one
        /// command and ends a running hold of that gimbal.
        #[arg(long, default_value_t = 0.0)]
        hold_s: f64,
        /// Print the reply as JSON.
        #[arg(long)]
        json: bool,
        /// Seconds to wait for the bridge.
        #[arg(long, default_value_t = 5.0)]
        timeout_s: f64,
        /// TOML configuration (namespace, zenoh).
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// Calibrate one or many vehicles live: own streams over iceoryx2, targets and
    /// results over zenoh; one process hosts any number of calibrators.
    Serve(serve::Args),
    /// Publish a recorded log live through iceoryx2 and zenoh.
    Replay {
        /// The log file.
        log: PathBuf,
        /// Time scale (2 = twice as fast as recorded).
        #[arg(long, default_value_t = 1.0)]
        speed: f64,
        /// Vehicles whose own streams go over iceoryx2 (default: every vehicle with tracks).
        #[arg(long = "vehicle")]
        vehicles: Vec<String>,
        /// Seconds to wait for those vehicles' calibrators to come up.
        #[arg(long, default_value_t = 10.0)]
        wait_s: f64,
        /// TOML configuration.
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// A simulated swarm calibrating itself over real zenoh and iceoryx2 (the 6-UAV demo,
    /// or a generated swarm of any size with --uavs).
    #[cfg(feature = "demo")]
    Demo(demo::Args),
    /// Run a site's zenoh router: the site's calibrators connect to it as clients, the
    /// routers of other sites link to it (docs/TRANSPORT.md).
    Router(boresight::router::Args),
    /// Print the latest calibration of one or all vehicles, asked over zenoh.
    Status {
        /// Only this vehicle.
        #[arg(long)]
        vehicle: Option<String>,
        /// Print a JSON array instead of a table.
        #[arg(long)]
        json: bool,
        /// Seconds to wait for answers.
        #[arg(long, default_value_t = 2.0)]
        timeout_s: f64,
        /// TOML configuration.
        #[arg(long)]
        config: Option<PathBuf>,
    },
}

fn vehicle_id(s: &str) -> anyhow::Result<VehicleId> {
    VehicleId::new(s).with_context(|| format!("--vehicle {s:?}"))
}

use boresight::{init_logging, runtime, terminated};

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Calibrate {
            log,
            vehicle,
            json,
            config,
            prior,
            mavlink_config,
        } => calibrate::run(&calibrate::Args {
            log,
            vehicle,
            json,
            config,
            prior,
            mavlink_config,
        }),
        Command::Convert {
            input,
            to,
            mavlink_config,
            output,
        } => convert::run(&convert::Args {
            input,
            to,
            mavlink_config,
            output,
        })
        .map(|_| ()),
        Command::Mavlink {
            connect,
            vehicle,
            config,
            mavlink_config,
            component_id,
            stats_period_s,
        } => (|| {
            init_logging();
            let options = mavlink::Options {
                link: connect.parse()?,
                vehicle: vehicle_id(&vehicle)?,
                component_id,
                stats_period: Duration::try_from_secs_f64(stats_period_s.max(0.1))
                    .context("--stats-period-s")?,
            };
            let config = Config::load_or_default(config.as_deref())?;
            let bridge_config = input::load_bridge_config(&mavlink_config)?;
            let stop = Arc::new(AtomicBool::new(false));
            let rt = runtime()?;
            {
                let stop = stop.clone();
                rt.spawn(async move {
                    terminated().await;
                    stop.store(true, Ordering::Relaxed);
                });
            }
            mavlink::run(&options, &config, bridge_config, &stop)
        })(),
        Command::Point {
            vehicle,
            lat,
            lon,
            alt,
            gimbal,
            hold_s,
            json,
            timeout_s,
            config,
        } => (|| {
            let config = Config::load_or_default(config.as_deref())?;
            let vehicle = vehicle_id(&vehicle)?;
            let request = mavlink::PointRequest {
                lat_deg: lat,
                lon_deg: lon,
                alt_m: alt,
                gimbal_component: gimbal,
                hold_s,
            };
            let rt = runtime()?;
            let _guard = rt.enter();
            use zenoh::Wait;
            let session = zenoh::open(config.zenoh.to_zenoh()?)
                .wait()
                .map_err(|e| anyhow::anyhow!("cannot open the zenoh session: {e}"))?;
            let reply = mavlink::request_point(
                &session,
                &config.names(),
                &vehicle,
                &request,
                Duration::from_secs_f64(timeout_s.max(0.1)),
            );
            let _ = session.close().wait();
            let reply = reply?;
            if json {
                println!("{}", serde_json::to_string(&reply)?);
            } else {
                println!(
                    "{} gimbal {}: yaw {:.4}°, pitch {:.4}° (uncompensated {:.4}°, {:.4}°; calibration of {}{})",
                    reply.vehicle,
                    reply.gimbal_component,
                    reply.yaw_deg,
                    reply.pitch_deg,
                    reply.uncompensated_deg[0],
                    reply.uncompensated_deg[1],
                    reply.calibration_vehicle,
                    if reply.calibration_converged {
                        ", converged"
                    } else {
                        ", NOT converged"
                    }
                );
                if reply.hold_s > 0.0 {
                    println!("held for {} s, re-sent from the newest pose", reply.hold_s);
                }
            }
            Ok(())
        })(),
        Command::Serve(args) => {
            init_logging();
            serve::execute(args)
        }
        Command::Replay {
            log,
            speed,
            vehicles,
            wait_s,
            config,
        } => (|| {
            init_logging();
            let config = Config::load_or_default(config.as_deref())?;
            let vehicles = vehicles
                .iter()
                .map(|v| vehicle_id(v))
                .collect::<anyhow::Result<Vec<_>>>()?;
            let (messages, bad) = replay::load_log(&log)?;
            let stop = Arc::new(AtomicBool::new(false));
            let rt = runtime()?;
            {
                let stop = stop.clone();
                rt.spawn(async move {
                    terminated().await;
                    stop.store(true, Ordering::Relaxed);
                });
            }
            let options = replay::ReplayOptions {
                speed,
                vehicles,
                wait_for_calibrators_s: wait_s,
            };
            let stats = replay::run(&messages, &options, &config, &stop)?;
            tracing::info!(
                shm = stats.shm_messages,
                zenoh = stats.zenoh_fixes,
                bad_lines = bad,
                "replay done"
            );
            Ok(())
        })(),
        #[cfg(feature = "demo")]
        Command::Demo(args) => {
            init_logging();
            demo::execute(args)
        }
        Command::Router(args) => (|| {
            init_logging();
            runtime()?.block_on(boresight::router::execute(args))
        })(),
        Command::Status {
            vehicle,
            json,
            timeout_s,
            config,
        } => (|| {
            let config = Config::load_or_default(config.as_deref())?;
            let vehicle = vehicle.as_deref().map(vehicle_id).transpose()?;
            runtime()?.block_on(async {
                let bus =
                    boresight_transport::bus::Bus::open(&config.zenoh, config.names()).await?;
                let (calibrations, bad) = bus
                    .query_calibrations(vehicle.as_ref(), Duration::from_secs_f64(timeout_s))
                    .await?;
                bus.close().await.ok();
                if json {
                    let array: Vec<_> = calibrations.iter().map(status::to_json).collect();
                    println!("{}", serde_json::to_string(&array)?);
                } else {
                    status::print_table(&calibrations);
                }
                for b in &bad {
                    eprintln!("ignored a reply: {b}");
                }
                anyhow::ensure!(
                    !calibrations.is_empty(),
                    "no calibrator answered within {timeout_s} s"
                );
                Ok(())
            })
        })(),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
