//! `boresight mavlink --connect URL [--gcs URL] --vehicle ID`: the live MAVLink bridge of one vehicle
//! (the bridge itself is `boresight_bridge`: see its docs for what flows where).

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::Context;
use boresight_bridge::{Options, Settings, run};

use crate::config::Config;

/// Arguments of the subcommand.
#[derive(clap::Args)]
pub struct Args {
    /// udpin:IP:PORT, udpout:HOST:PORT, tcp:HOST:PORT or serial:PATH:BAUD.
    #[arg(long)]
    pub connect: String,
    /// A ground station's own link (the same forms as --connect), for a GCS that is not
    /// on the autopilot's link: it gets the calibration as read-only parameters,
    /// STATUSTEXT and NAMED_VALUE_FLOAT (docs/MAVLINK.md, "Ground station").
    #[arg(long)]
    pub gcs: Option<String>,
    /// The vehicle whose calibrator gets the streams.
    #[arg(long)]
    pub vehicle: String,
    /// TOML configuration: the `[serve] root` and `[zenoh]` session of the swarm
    /// (services/boresight/boresight.toml lists every key).
    #[arg(long)]
    pub config: Option<std::path::PathBuf>,
    /// MAVLink bridge configuration (TOML, docs/MAVLINK.md).
    #[arg(long)]
    pub mavlink_config: std::path::PathBuf,
    /// Our MAVLink component id on the vehicle's system (191: onboard computer).
    #[arg(long, default_value_t = 191)]
    pub component_id: u8,
    /// Seconds between counter reports in the log.
    #[arg(long, default_value_t = 10.0)]
    pub stats_period_s: f64,
    /// Run open without the start-up warning (listening or connecting beyond loopback
    /// without mutual TLS or an access table is deliberate); also `[zenoh] allow_insecure`.
    #[arg(long)]
    pub insecure: bool,
}

/// Runs the bridge until SIGINT/SIGTERM.
pub fn execute(args: Args) -> anyhow::Result<()> {
    let options = Options {
        link: args.connect.parse()?,
        gcs: args.gcs.as_deref().map(str::parse).transpose()?,
        vehicle: crate::vehicle_arg(&args.vehicle)?,
        component_id: args.component_id,
        stats_period: Duration::try_from_secs_f64(args.stats_period_s.max(0.1))
            .context("--stats-period-s")?,
    };
    let config = Config::load_or_default(args.config.as_deref())?;
    config
        .zenoh
        .warn_if_open(&config.serve.root, args.insecure, None);
    let bridge_config = crate::input::load_bridge_config(&args.mavlink_config)?;
    let stop = std::sync::Arc::new(AtomicBool::new(false));
    let rt = crate::runtime()?;
    {
        let stop = stop.clone();
        rt.spawn(async move {
            crate::terminated().await;
            stop.store(true, Ordering::Relaxed);
        });
    }
    let settings = Settings {
        zenoh: config.zenoh.clone(),
        names: config.names(),
        sync: config.calibration.sync,
        point: config.point.clone(),
    };
    run(&options, &settings, bridge_config, &stop)?;
    Ok(())
}
