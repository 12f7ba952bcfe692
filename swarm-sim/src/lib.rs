//! swarm-sim: a deterministic simulator of UAVs, pods, trackers and cooperative targets.
//!
//! A [`scenario::Scenario`] (TOML, see `docs/SIMULATOR.md`, or built in code from the
//! spec types' constructors, such as [`scenario::Scenario::new`]) and a seed give a
//! time-ordered list of log-format-v1 [`boresight_schemas::Message`]s and the truth they
//! were made from ([`sim::simulate`]); [`output`] writes them as `log.jsonl` and
//! `truth.json`. The same scenario and seed always give the same bytes: all randomness
//! comes from ChaCha streams keyed by (seed, vehicle, purpose), and nothing is iterated in
//! hash order.
//!
//! [`stream::FlightStream`] is the same flight yielded incrementally in stamp order, with
//! memory bounded by the number of vehicles (live flights; `simulate` collects it), and
//! [`generate`] makes swarm scenarios of any size.
//!
//! The experiments that judge the engine with these flights are a crate of their own,
//! `boresight-eval` (`swarm-sim/eval`): the simulator does not depend on the engine.
//!
//! The forward model (target → pixel through `R_cam_pod · R_pod_body · R_body_ned`, lever
//! arm, pinhole camera) is written here from MODEL.md, independently of the engine it is
//! used to judge.
#![cfg_attr(not(test), warn(clippy::unwrap_used))]

pub mod camera;
pub mod generate;
pub mod geodesy;
pub mod gimbal;
pub mod kinematics;
pub mod output;
mod pod;
pub mod rotation;
pub mod scenario;
mod scenario_build;
mod scenario_toml;
mod sensors;
pub mod sim;
pub mod stream;
pub mod trajectory;

pub use scenario::Scenario;
pub use sim::{SimOutput, simulate};

/// Why a scenario cannot be simulated.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The TOML does not parse or does not match the scenario format.
    #[error("scenario does not parse: {0}")]
    Parse(String),
    /// A value is out of range.
    #[error("scenario field `{field}`: {reason}")]
    Invalid {
        /// Dotted path of the field, e.g. `vehicle[1].pod.tracker.latency_s`.
        field: String,
        /// What is wrong with it.
        reason: String,
    },
    /// Writing output failed.
    #[error("cannot write {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The error.
        source: std::io::Error,
    },
    /// A message could not be serialised.
    #[error("cannot serialise: {0}")]
    Serialise(#[from] serde_json::Error),
    /// A scenario could not be written as TOML.
    #[error("cannot write the scenario as TOML: {0}")]
    Toml(String),
}
