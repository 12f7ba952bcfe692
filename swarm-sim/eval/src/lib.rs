//! boresight-eval: the experiments that judge the engine on the simulator's flights, beside
//! the simulator as OpenVINS keeps `ov_eval` beside `ov_core`: the paper's Section 5
//! ([`paper`]), the σ coverage campaign ([`coverage`]), the wrong-lock breakdown
//! ([`breakdown`]), the emergency calibration protocols ([`protocols`]) and geolocation
//! with the compensated line of sight ([`geolocation`]). The binary
//! `boresight-eval` runs each (docs/EXPERIMENTS.md); the simulator itself does not depend
//! on the engine.

pub mod breakdown;
pub mod common;
pub mod coverage;
pub mod geolocation;
pub mod paper;
pub mod plot;
pub mod protocols;
#[cfg(test)]
mod scenario_fixtures;

/// Why an experiment could not be run.
#[derive(Debug, thiserror::Error)]
pub enum ExperimentError {
    /// A built-in scenario did not build or simulate.
    #[error("experiment setup: {0}")]
    Setup(String),
    /// The engine could not calibrate.
    #[error("calibration failed: {0}")]
    Calibration(String),
    /// A plot or report could not be written.
    #[error("plot: {0}")]
    Plot(String),
}
