//! `boresight view [--listen 127.0.0.1:8080] [--config FILE]`: the ground station's live
//! web page of the swarm's calibration (`boresight_view`), until SIGINT/SIGTERM.

use std::net::SocketAddr;
use std::path::PathBuf;

use boresight_view::{Limits, ServerOptions, ViewOptions};

use crate::config::Config;

/// Arguments of the subcommand.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Address and port to serve the page on (port 0: any free port, logged).
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub listen: SocketAddr,
    /// TOML configuration: the `[serve] root` and `[zenoh]` of the swarm to watch.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Run open without the start-up warning (listening or connecting beyond loopback
    /// without mutual TLS or an access table is deliberate); also `[zenoh] allow_insecure`.
    #[arg(long)]
    pub insecure: bool,
}

/// Serves the view until SIGINT/SIGTERM.
pub fn execute(args: Args) -> anyhow::Result<()> {
    let config = Config::load_or_default(args.config.as_deref())?;
    config
        .zenoh
        .warn_if_open(&config.serve.root, args.insecure, None);
    let options = ViewOptions {
        listen: args.listen,
        limits: Limits::default(),
        server: ServerOptions::default(),
    };
    crate::runtime()?.block_on(async {
        let (tx, rx) = tokio::sync::watch::channel(false);
        tokio::spawn(async move {
            crate::terminated().await;
            tx.send(true).ok();
        });
        boresight_view::run(
            &config.zenoh,
            config.names(),
            options,
            |addr| tracing::info!("view: http://{addr}/"),
            rx,
        )
        .await?;
        Ok(())
    })
}
