//! Middleware glue, kept apart from the pure engine.
//!
//! * [`names`]: every zenoh key expression and iceoryx2 service name, in one place.
//! * [`zconfig`]: the zenoh session configuration (peer mode, endpoints, scouting, TLS,
//!   a JSON5 pass-through file).
//! * [`access`]: zenoh access control for an authenticated swarm (who may publish what,
//!   by TLS certificate common name), generated from a table of identities.
//! * [`shm`]: a vehicle's own streams over iceoryx2 publish-subscribe (zero-copy).
#![cfg_attr(not(test), warn(clippy::unwrap_used))]

pub mod access;
pub mod bus;
pub mod names;
pub mod producers;
pub mod shm;
pub mod zconfig;
