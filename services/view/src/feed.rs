//! The fleet model fed from zenoh: every vehicle's calibration, status and GNSS (each
//! vehicle pinned to subscriptions of its own once heard, `Bus::subscribe_every`), the
//! target fixes of MAVLink bridges, and liveliness tokens.
//!
//! Subscriptions show the newest calibration of a vehicle, whoever put it; so every few
//! seconds the feed also asks every calibrator (`Bus::query_calibrations`, as `status`
//! does): a vehicle for which different calibrations answer is shown in conflict, with
//! none of them as its calibration.
//!
//! Nothing a peer sends can stop the feed: payloads that do not decode, do not validate
//! or name another vehicle than their key are counted and dropped.

use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use boresight_schemas::wire::decode_message;
use boresight_schemas::{Calibration, Message, Status, VehicleId};
use boresight_transport::bus::{Bus, BusError, Every, Payload, Subscription};
use boresight_transport::names::Topic;
use tokio::sync::mpsc;

use crate::model::Fleet;

/// The model, shared by the feed and the HTTP server.
pub type SharedFleet = Arc<Mutex<Fleet>>;

/// Locks the model; a panic elsewhere while it was held does not make it unusable.
pub fn lock(fleet: &SharedFleet) -> MutexGuard<'_, Fleet> {
    fleet
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// Why the feed could not be started.
#[derive(Debug, thiserror::Error)]
pub enum FeedError {
    /// A subscription could not be declared.
    #[error("cannot subscribe to the fleet's {what}")]
    Subscribe {
        /// What was subscribed to.
        what: &'static str,
        /// The transport's error.
        #[source]
        source: BusError,
    },
    /// The target-fix subscriber could not be declared.
    #[error("cannot subscribe to the target fixes on {key}")]
    TargetFixes {
        /// The key expression.
        key: String,
        /// zenoh's error.
        #[source]
        source: zenoh::Error,
    },
}

/// New vehicles waiting to be pinned, at most this many at once (beyond, a vehicle
/// stays on the wildcard subscriptions: its payloads still arrive, routed by string).
const PIN_QUEUE: usize = 4_096;

/// The running feed; dropping it undeclares every subscription.
pub struct Feed {
    _presence: Subscription,
    _target_fixes: zenoh::pubsub::Subscriber<()>,
    pinner: tokio::task::JoinHandle<()>,
    pruner: tokio::task::JoinHandle<()>,
    asker: tokio::task::JoinHandle<()>,
}

impl Drop for Feed {
    fn drop(&mut self) {
        self.pinner.abort();
        self.pruner.abort();
        self.asker.abort();
    }
}

/// How often every calibrator is asked for its calibration (conflicts), and how long
/// answers are awaited.
const ASK_EVERY: Duration = Duration::from_secs(3);
const ASK_TIMEOUT: Duration = Duration::from_secs(2);

/// Nanoseconds since `start` (the model's clock).
fn since(start: Instant) -> u64 {
    u64::try_from(start.elapsed().as_nanos()).unwrap_or(u64::MAX)
}

/// Every vehicle's `P` into the model: `vehicle` names whose a payload is (`None`: not
/// one the view shows, counted as bad), `apply` files it; a vehicle heard for the first
/// time goes to the pinner.
async fn subscribe_fleet<P: Payload + 'static>(
    bus: &Bus,
    fleet: &SharedFleet,
    pin_tx: &mpsc::Sender<VehicleId>,
    start: Instant,
    what: &'static str,
    vehicle: fn(&P) -> Option<VehicleId>,
    apply: fn(&mut Fleet, P, u64),
) -> Result<Every<P>, FeedError> {
    let (fleet, pin_tx) = (fleet.clone(), pin_tx.clone());
    bus.subscribe_every::<P>(move |payload| match payload {
        Ok(p) => {
            let Some(v) = vehicle(&p) else {
                lock(&fleet).on_bad_payload();
                return;
            };
            let mut f = lock(&fleet);
            let new = !f.contains(&v);
            apply(&mut f, p, since(start));
            drop(f);
            if new {
                pin_tx.try_send(v).ok();
            }
        }
        Err(e) => {
            tracing::debug!("dropped: {e}");
            lock(&fleet).on_bad_payload();
        }
    })
    .await
    .map_err(|source| FeedError::Subscribe { what, source })
}

/// Subscribes `fleet` to everything the view shows; runs until the returned [`Feed`]
/// is dropped. Needs a tokio runtime.
pub async fn start(bus: &Bus, fleet: SharedFleet) -> Result<Feed, FeedError> {
    let start = Instant::now();
    let (pin_tx, mut pin_rx) = mpsc::channel::<VehicleId>(PIN_QUEUE);

    let calibrations = subscribe_fleet::<Calibration>(
        bus,
        &fleet,
        &pin_tx,
        start,
        "calibrations",
        |c| Some(c.vehicle.clone()),
        |f, c, now_ns| f.on_calibration(c, now_ns),
    )
    .await?;
    let statuses = subscribe_fleet::<Status>(
        bus,
        &fleet,
        &pin_tx,
        start,
        "statuses",
        |s| Some(s.vehicle.clone()),
        |f, s, now_ns| f.on_status(s, now_ns),
    )
    .await?;
    // `Message`'s payload check lets only geo through; anything else is bad.
    let geos = subscribe_fleet::<Message>(
        bus,
        &fleet,
        &pin_tx,
        start,
        "GNSS fixes",
        |m| match m {
            Message::Geo(g) => Some(g.vehicle.clone()),
            _ => None,
        },
        |f, m, now_ns| {
            if let Message::Geo(g) = m {
                f.on_geo(&g, now_ns);
            }
        },
    )
    .await?;
    let presence = {
        let fleet = fleet.clone();
        bus.watch_presence(move |v, alive| lock(&fleet).on_presence(&v, alive, since(start)))
            .await
            .map_err(|source| FeedError::Subscribe {
                what: "liveliness tokens",
                source,
            })?
    };
    let target_fixes = subscribe_target_fixes(bus, fleet.clone(), start).await?;

    // Pins are declared here, off zenoh's callback threads (declaring is async).
    let pinner = tokio::spawn(async move {
        let (mut calibrations, mut statuses, mut geos): (
            Every<Calibration>,
            Every<Status>,
            Every<Message>,
        ) = (calibrations, statuses, geos);
        while let Some(v) = pin_rx.recv().await {
            for result in [
                calibrations.pin(&v).await,
                statuses.pin(&v).await,
                geos.pin(&v).await,
            ] {
                if let Err(e) = result {
                    tracing::warn!("cannot pin {v}: {e}");
                }
            }
        }
    });
    let pruner = {
        let fleet = fleet.clone();
        tokio::spawn(async move {
            let mut every = tokio::time::interval(Duration::from_secs(5));
            loop {
                every.tick().await;
                lock(&fleet).prune(since(start));
            }
        })
    };
    let asker = {
        let (fleet, bus) = (fleet.clone(), bus.clone());
        tokio::spawn(async move {
            let mut every = tokio::time::interval(ASK_EVERY);
            loop {
                every.tick().await;
                match bus.query_calibrations(None, ASK_TIMEOUT).await {
                    Ok(answers) => {
                        let mut f = lock(&fleet);
                        for _ in &answers.bad {
                            f.on_bad_payload();
                        }
                        f.on_answers(&answers, since(start));
                    }
                    Err(e) => tracing::warn!("cannot ask the calibrators: {e}"),
                }
            }
        })
    };
    Ok(Feed {
        _presence: presence,
        _target_fixes: target_fixes,
        pinner,
        pruner,
        asker,
    })
}

/// `<root>/*/target_fix`: the geocoordinates a vehicle's tracker follows (the payload's
/// id names the tracked object, not the vehicle; the key names the vehicle).
async fn subscribe_target_fixes(
    bus: &Bus,
    fleet: SharedFleet,
    start: Instant,
) -> Result<zenoh::pubsub::Subscriber<()>, FeedError> {
    let key = bus.names().all(Topic::TargetFix);
    let names = bus.names().clone();
    bus.session()
        .declare_subscriber(key.clone())
        .callback(move |sample| {
            let parsed = match names.parse(sample.key_expr().as_str()) {
                Some((vehicle, Topic::TargetFix)) => {
                    match decode_message(&sample.payload().to_bytes()) {
                        Ok(Message::Geo(fix)) => Some((vehicle, fix)),
                        _ => None,
                    }
                }
                _ => None,
            };
            let mut fleet = lock(&fleet);
            match parsed {
                Some((vehicle, fix)) => fleet.on_target_fix(&vehicle, &fix, since(start)),
                None => fleet.on_bad_payload(),
            }
        })
        .await
        .map_err(|source| FeedError::TargetFixes { key, source })
}
