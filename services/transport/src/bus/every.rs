//! Every vehicle's payloads of one topic, each known vehicle on a subscription of its
//! own.
//!
//! A wildcard subscription (`<root>/*/geo`) finds every vehicle, but zenoh sends a put
//! to it with its key spelt out and computes the route of each such put afresh (a
//! walk of the resource tree: a fifth of a large host's CPU). A peer learns an id for
//! a key only from a declaration on exactly that key, and then routes the key's puts by
//! id from a cached route. So the first payload of a vehicle on the wildcard is the cue
//! to [`Every::pin`] it: from then on its payloads come through its own subscription and
//! the wildcard passes them over.
//!
//! While a pin is being declared a payload may come both ways; whoever takes the
//! payloads drops the repeat (same key, same payload, back to back).

use std::collections::{HashMap, HashSet};
use std::sync::{Arc, RwLock};

use boresight_schemas::VehicleId;
// Every payload of the topic is looked up here (twice: wildcard and pin).
use foldhash::fast::RandomState;

use super::{Bus, BusError, Payload, PayloadError, Subscription};

type Each<P> = Arc<dyn Fn(Result<P, PayloadError>) + Send + Sync>;

/// Every vehicle's `P`; dropping it undeclares everything.
pub struct Every<P> {
    bus: Bus,
    each: Each<P>,
    /// Keys with a subscription of their own (the wildcard passes them over).
    pinned: Arc<RwLock<HashSet<String, RandomState>>>,
    exact: HashMap<VehicleId, Subscription, RandomState>,
    _wildcard: Subscription,
}

impl<P: Payload + 'static> Every<P> {
    pub(super) async fn declare(
        bus: &Bus,
        each: impl Fn(Result<P, PayloadError>) + Send + Sync + 'static,
    ) -> Result<Self, BusError> {
        let each: Each<P> = Arc::new(each);
        let pinned: Arc<RwLock<HashSet<String, RandomState>>> = Arc::default();
        let wildcard = {
            let (each, pinned) = (each.clone(), pinned.clone());
            bus.subscribe_keyed::<P>(None, move |key, payload| {
                let passed_over = pinned.read().is_ok_and(|p| p.contains(key));
                if !passed_over {
                    each(payload);
                }
            })
            .await?
        };
        Ok(Self {
            bus: bus.clone(),
            each,
            pinned,
            exact: HashMap::default(),
            _wildcard: wildcard,
        })
    }

    /// Gives `vehicle` a subscription of its own (nothing if it has one).
    pub async fn pin(&mut self, vehicle: &VehicleId) -> Result<(), BusError> {
        if self.exact.contains_key(vehicle) {
            return Ok(());
        }
        let each = self.each.clone();
        let subscription = self
            .bus
            .subscribe_keyed::<P>(Some(vehicle), move |_, payload| each(payload))
            .await?;
        self.exact.insert(vehicle.clone(), subscription);
        if let Ok(mut pinned) = self.pinned.write() {
            pinned.insert(self.bus.names().key(vehicle, P::TOPIC));
        }
        Ok(())
    }

    /// Vehicles with a subscription of their own.
    pub fn pinned(&self) -> usize {
        self.exact.len()
    }
}
