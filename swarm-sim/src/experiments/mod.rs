//! Experiments: the paper's Section 5 ([`paper`]) and the emergency calibration
//! protocols ([`protocols`]), run on the simulator and judged with the engine.

pub mod breakdown;
pub mod common;
pub mod coverage;
pub mod paper;
pub mod plot;
pub mod protocols;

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
