//! `boresight serve --vehicle ID [--vehicle ID …]`: the calibrators of one or many
//! vehicles in one process (`boresight_calibrator::host`), until SIGINT/SIGTERM.

use std::path::PathBuf;

use anyhow::Context;
use boresight_calibrator::InputShape;
use boresight_schemas::VehicleId;

use crate::config::Config;

/// Turns zenoh's boxed error into anyhow with context.
pub(crate) trait ZenohContext<T> {
    fn zctx(self, what: &str) -> anyhow::Result<T>;
}

impl<T> ZenohContext<T> for zenoh::Result<T> {
    fn zctx(self, what: &str) -> anyhow::Result<T> {
        self.map_err(|e| anyhow::anyhow!("{what}: {e}"))
    }
}

/// `boresight serve`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// A vehicle to calibrate (repeatable; `[serve] vehicles` adds more).
    #[arg(long = "vehicle")]
    pub vehicles: Vec<String>,
    /// Where the own streams come from (overrides `[serve] inputs`): each vehicle's own
    /// iceoryx2 services, or the fleet services (then, with no vehicle named, every
    /// vehicle that appears).
    #[arg(long, value_enum)]
    pub inputs: Option<Inputs>,
    /// TOML configuration (services/boresight/boresight.toml lists every key and default).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Run open without the start-up warning (listening or connecting beyond loopback
    /// without mutual TLS or an access table is deliberate); also `[zenoh] allow_insecure`.
    #[arg(long)]
    pub insecure: bool,
}

/// `--inputs`.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum Inputs {
    /// Each vehicle's own services.
    Vehicle,
    /// The fleet services.
    Fleet,
}

/// Runs the host until SIGINT/SIGTERM.
pub fn execute(args: Args) -> anyhow::Result<()> {
    let mut config = Config::load_or_default(args.config.as_deref())?;
    config
        .zenoh
        .warn_if_open(&config.serve.root, args.insecure, None);
    if let Some(inputs) = args.inputs {
        config.serve.inputs = match inputs {
            Inputs::Vehicle => InputShape::Vehicle,
            Inputs::Fleet => InputShape::Fleet,
        };
    }
    let vehicles = args
        .vehicles
        .iter()
        .map(|v| VehicleId::new(v.as_str()).with_context(|| format!("--vehicle {v:?}")))
        .collect::<anyhow::Result<Vec<_>>>()?;
    crate::runtime()?.block_on(async {
        let (tx, rx) = tokio::sync::watch::channel(false);
        tokio::spawn(async move {
            crate::terminated().await;
            tx.send(true).ok();
        });
        let report = boresight_calibrator::host::run(config.host(), vehicles, rx).await?;
        if report.persist_failures > 0 {
            tracing::warn!(
                failures = report.persist_failures,
                "some state files could not be written"
            );
        }
        Ok(())
    })
}
