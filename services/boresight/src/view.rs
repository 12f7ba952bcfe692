//! `boresight view [--listen 127.0.0.1:8080] [--foxglove ADDR] [--config FILE]`: the
//! ground station's live web page of the swarm's calibration (`boresight_view`), and
//! with `--foxglove` or `[view] foxglove_listen` the same swarm for the Foxglove app
//! over the Foxglove WebSocket protocol (`boresight_foxglove`), from one zenoh session,
//! until SIGINT/SIGTERM.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::PathBuf;

use anyhow::Context;
use boresight_foxglove::FoxgloveOptions;
use boresight_transport::bus::Bus;
use boresight_view::{Limits, ServerOptions, ViewOptions};
use nalgebra::Vector3;

use crate::config::Config;

/// Arguments of the subcommand.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Address and port to serve the page on (port 0: any free port, logged).
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub listen: SocketAddr,
    /// Also serve Foxglove live on this address (Foxglove's usual one is
    /// 127.0.0.1:8765; port 0: any free port, logged); overrides `[view]
    /// foxglove_listen`.
    #[arg(long, value_name = "ADDR")]
    pub foxglove: Option<SocketAddr>,
    /// TOML configuration: the `[serve] root` and `[zenoh]` of the swarm to watch,
    /// `[view] foxglove_listen`, and for Foxglove's transforms `[ros2] frame_prefix` and
    /// `[vehicles.<id>] lever_arm_m`.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Run open without the start-up warning (listening or connecting beyond loopback
    /// without mutual TLS or an access table is deliberate); also `[zenoh] allow_insecure`.
    #[arg(long)]
    pub insecure: bool,
}

/// What Foxglove live is told by the config file.
fn foxglove_options(config: &Config, listen: SocketAddr) -> FoxgloveOptions {
    let lever_arms_body_m: BTreeMap<_, _> = config
        .vehicles
        .iter()
        .filter_map(|(v, s)| s.lever_arm_m.map(|a| (v.clone(), Vector3::from(a))))
        .collect();
    FoxgloveOptions {
        frame_prefix: config.ros2.frame_prefix.clone(),
        lever_arms_body_m,
        ..FoxgloveOptions::new(listen)
    }
}

/// Serves the view (and Foxglove live when asked) until SIGINT/SIGTERM.
pub fn execute(args: Args) -> anyhow::Result<()> {
    let config = Config::load_or_default(args.config.as_deref())?;
    config
        .zenoh
        .warn_if_open(&config.serve.root, args.insecure, None);
    let options = ViewOptions {
        listen: args.listen,
        limits: Limits::default(),
        server: ServerOptions {
            converge_sigma_rad: config.online().converge_sigma_rad,
            ..ServerOptions::default()
        },
    };
    let foxglove = args.foxglove.or(config.view.foxglove_listen);
    crate::runtime()?.block_on(async {
        let (tx, rx) = tokio::sync::watch::channel(false);
        tokio::spawn(async move {
            crate::terminated().await;
            tx.send(true).ok();
        });
        let bus = Bus::open(&config.zenoh, config.names())
            .await
            .context("cannot open the zenoh session")?;
        let live = match foxglove {
            Some(listen) => {
                let live = boresight_foxglove::start(&bus, foxglove_options(&config, listen))
                    .await
                    .context("cannot start Foxglove live")?;
                tracing::info!("foxglove: ws://{}", live.local_addr());
                Some(live)
            }
            None => None,
        };
        let served = boresight_view::run_on(
            &bus,
            options,
            |addr| tracing::info!("view: http://{addr}/"),
            rx,
        )
        .await;
        if let Some(live) = live {
            let c = live.counters();
            tracing::info!(
                "foxglove: {} messages for {} vehicles; {} bad payloads, {} not encodable, {} refused past the vehicle limit",
                c.messages,
                c.vehicles,
                c.bad_payloads,
                c.unencodable,
                c.vehicles_refused
            );
            live.stop().await;
        }
        if let Err(e) = bus.close().await {
            tracing::warn!("closing the zenoh session: {e}");
        }
        served?;
        Ok(())
    })
}
