//! The end-to-end tests, one module per subject, linked into one test binary: each
//! binary links zenoh and iceoryx2 statically, so one link serves them all. Run one
//! subject alone with `cargo test -p boresight-e2e --test e2e <module>::` (docs/DEVELOPING.md).

mod calibrate_all;
mod calibrate_cli;
mod demo;
mod faults;
mod flood;
mod host;
mod inputs;
mod mavlink;
mod multisite;
mod producers;
mod record;
mod report;
mod security;
mod swarm;
mod view;
