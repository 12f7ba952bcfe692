//! `boresight view`: the ground station's live web page of the swarm's calibration.
//!
//! * [`model`]: the fleet as the view keeps it (newest calibration, status, position,
//!   target fix and liveliness per vehicle, a bounded history of each estimate, deltas).
//! * [`feed`]: the model fed from zenoh.
//! * [`server`]: the embedded page, the JSON API and the server-sent event stream.
//!
//! [`run`] puts them together: open a zenoh session, subscribe, listen, serve until told
//! to stop.
#![cfg_attr(not(test), warn(clippy::unwrap_used))]

pub mod feed;
pub mod model;
pub mod server;

use std::net::SocketAddr;
use std::sync::{Arc, Mutex};

use boresight_transport::bus::{Bus, BusError};
use boresight_transport::names::Names;
use boresight_transport::zconfig::ZenohSettings;
use tokio::sync::watch;

pub use feed::{FeedError, SharedFleet};
pub use model::{Fleet, Limits};
pub use server::{BindError, ServeError, ServerOptions};

/// Everything [`run`] needs besides zenoh.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ViewOptions {
    /// Where to listen (port 0: any free port, logged).
    pub listen: SocketAddr,
    /// What the model keeps.
    pub limits: Limits,
    /// How the server behaves.
    pub server: ServerOptions,
}

/// Why the view stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The zenoh session could not be opened.
    #[error("cannot open the zenoh session")]
    Open(#[source] BusError),
    /// The subscriptions could not be declared.
    #[error("cannot follow the fleet")]
    Feed(#[source] FeedError),
    /// The address could not be bound.
    #[error("cannot listen")]
    Bind(#[source] BindError),
    /// The server failed.
    #[error("serving failed")]
    Serve(#[source] ServeError),
}

/// Opens a zenoh session for `names`, follows the fleet, serves the page on
/// `options.listen` until `shutdown` turns true (or its sender is dropped). `on_listen`
/// is told the address bound (for the log, and for callers that asked for port 0).
pub async fn run(
    zenoh: &ZenohSettings,
    names: Names,
    options: ViewOptions,
    on_listen: impl FnOnce(SocketAddr),
    shutdown: watch::Receiver<bool>,
) -> Result<(), RunError> {
    let bus = Bus::open(zenoh, names).await.map_err(RunError::Open)?;
    let served = run_on(&bus, options, on_listen, shutdown).await;
    if let Err(e) = bus.close().await {
        tracing::warn!("closing the zenoh session: {e}");
    }
    served
}

/// Like [`run`] on a session the caller opened (and closes), for a process that serves
/// more than the page from it.
pub async fn run_on(
    bus: &Bus,
    options: ViewOptions,
    on_listen: impl FnOnce(SocketAddr),
    shutdown: watch::Receiver<bool>,
) -> Result<(), RunError> {
    let fleet: SharedFleet = Arc::new(Mutex::new(Fleet::new(options.limits)));
    let feed = feed::start(bus, fleet.clone())
        .await
        .map_err(RunError::Feed)?;
    let bound = server::bind(options.listen).await.map_err(RunError::Bind)?;
    on_listen(bound.local_addr());
    let served = bound
        .serve(fleet, options.server, shutdown)
        .await
        .map_err(RunError::Serve);
    drop(feed);
    served
}
