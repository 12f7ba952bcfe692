//! The calibration report of `boresight calibrate LOG --vehicle ID --report DIR`.
//!
//! `DIR/report.md` holds the result (the numbers of `--json`, rounded as printed), the
//! rejected frames by reason, the suspect targets and the diagnosis, a short reading in
//! plain words, and links to four SVG plots beside it:
//!
//! * `residual-azimuth.svg`, `residual-elevation.svg`: each frame's measured minus
//!   calibrated line of sight over time, a line per target, rejected frames marked;
//! * `convergence.svg`: yaw, pitch, roll with ±1σ and the three σ, re-solved on the log cut
//!   at [`convergence::CUTS`] instants ([`convergence`]);
//! * `los-body.svg`: the lines of sight in the body frame, whose spread decides which axes
//!   the data determine, with the axis held at the prior if any.
//!
//! Which frame was used or rejected, and why, comes from the engine's ledger of the
//! calibration ([`calibrate_messages_with_ledger`]). Output is deterministic: the same log
//! gives the same bytes.
//!
//! [`calibrate_messages_with_ledger`]: boresight_engine::calibrate::calibrate_messages_with_ledger

pub mod convergence;
mod markdown;
pub mod plot;

use std::path::{Path, PathBuf};

use boresight_engine::calibrate::{CalibrationConfig, CalibrationReport, LedgerEntry};
use boresight_engine::wahba::Prior;
use boresight_schemas::{Message, VehicleId};

/// The report's file names, in `DIR`.
pub mod files {
    /// The report.
    pub const REPORT: &str = "report.md";
    /// Azimuth residuals over time.
    pub const RESIDUAL_AZIMUTH: &str = "residual-azimuth.svg";
    /// Elevation residuals over time.
    pub const RESIDUAL_ELEVATION: &str = "residual-elevation.svg";
    /// Estimate and σ over the growing log.
    pub const CONVERGENCE: &str = "convergence.svg";
    /// Body-frame lines of sight.
    pub const LOS_BODY: &str = "los-body.svg";
}

/// Why a report could not be written.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// Something other than a directory is in the way.
    #[error("report directory {} exists and is not a directory", .path.display())]
    NotADirectory {
        /// The path given.
        path: PathBuf,
    },
    /// The directory could not be made.
    #[error("cannot create report directory {}", .path.display())]
    CreateDir {
        /// The path given.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// A file could not be written.
    #[error("cannot write {}", .path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// A plot could not be drawn.
    #[error("cannot draw {file}")]
    Plot {
        /// The plot's file name.
        file: &'static str,
        /// Why.
        #[source]
        source: plot::DrawError,
    },
}

/// What a report is made from: the calibration and the messages it was made of.
pub struct Inputs<'a> {
    /// The log, as named on the command line.
    pub log: &'a Path,
    /// Its messages (all of them; the report picks the vehicle's and its targets').
    pub messages: &'a [Message],
    /// The calibrated vehicle.
    pub vehicle: &'a VehicleId,
    /// The configuration the calibration used.
    pub config: &'a CalibrationConfig,
    /// The prior it used.
    pub prior: &'a Prior,
    /// The calibration.
    pub report: &'a CalibrationReport,
    /// Its frames and their fates, from the same calibration
    /// ([`boresight_engine::calibrate::calibrate_messages_with_ledger`]).
    pub ledger: &'a [LedgerEntry],
    /// Records of the log that did not parse or validate.
    pub bad_records: usize,
}

/// A directory that exists (made if needed) to write a report into.
#[derive(Clone, Debug)]
pub struct ReportDir {
    path: PathBuf,
}

impl ReportDir {
    /// Makes `path` (and its parents) if missing; an existing file there is an error.
    /// Called before the calibration, so that a bad `--report` fails at once.
    pub fn create(path: &Path) -> Result<Self, ReportError> {
        if path.exists() && !path.is_dir() {
            return Err(ReportError::NotADirectory {
                path: path.to_owned(),
            });
        }
        std::fs::create_dir_all(path).map_err(|source| ReportError::CreateDir {
            path: path.to_owned(),
            source,
        })?;
        Ok(Self {
            path: path.to_owned(),
        })
    }

    /// The directory.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Writes `report.md` and its plots; returns the path of `report.md`.
    pub fn write(&self, inputs: &Inputs<'_>) -> Result<PathBuf, ReportError> {
        let report = inputs.report;
        let frames = inputs.ledger;
        let first_ns = frames.iter().map(|f| f.stamp_ns).min().unwrap_or(0);
        let last_ns = frames.iter().map(|f| f.stamp_ns).max().unwrap_or(first_ns);
        let mut targets: Vec<VehicleId> = frames.iter().map(|f| f.target.clone()).collect();
        targets.sort();
        targets.dedup();
        let rotation = report.optimal.pod_from_body.to_rotation_matrix();
        let points = convergence::prefix_solutions(
            inputs.messages,
            inputs.vehicle,
            inputs.config,
            inputs.prior,
            report,
            first_ns,
            last_ns,
        );

        for (file, component) in [
            (files::RESIDUAL_AZIMUTH, plot::Component::Azimuth),
            (files::RESIDUAL_ELEVATION, plot::Component::Elevation),
        ] {
            let svg = plot::residuals(
                inputs.vehicle,
                frames,
                &targets,
                &rotation,
                first_ns,
                component,
            )
            .map_err(plot_err(file))?;
            self.put(file, &svg)?;
        }
        let svg =
            plot::convergence(inputs.vehicle, &points).map_err(plot_err(files::CONVERGENCE))?;
        self.put(files::CONVERGENCE, &svg)?;
        let svg = plot::lines_of_sight(
            inputs.vehicle,
            frames,
            &targets,
            report.optimal.held_axis_body.as_ref(),
            report.optimal.los_spread_rad.to_degrees(),
            inputs.config.solve.min_los_spread_rad.to_degrees(),
            first_ns,
        )
        .map_err(plot_err(files::LOS_BODY))?;
        self.put(files::LOS_BODY, &svg)?;

        let text = markdown::render(inputs, frames, &targets, &points);
        self.put(files::REPORT, &text)
    }

    fn put(&self, name: &str, text: &str) -> Result<PathBuf, ReportError> {
        let path = self.path.join(name);
        std::fs::write(&path, text).map_err(|source| ReportError::Write {
            path: path.clone(),
            source,
        })?;
        Ok(path)
    }
}

/// The error of drawing `file`.
fn plot_err(file: &'static str) -> impl FnOnce(plot::DrawError) -> ReportError {
    move |source| ReportError::Plot { file, source }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_file_in_the_way_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("taken");
        std::fs::write(&file, "x").unwrap();
        let e = ReportDir::create(&file).unwrap_err();
        assert!(matches!(e, ReportError::NotADirectory { .. }), "{e:?}");
        assert!(e.to_string().contains("taken"), "{e}");
        // Below a file: the directory cannot be made, and the error says which.
        let e = ReportDir::create(&file.join("sub")).unwrap_err();
        assert!(matches!(e, ReportError::CreateDir { .. }), "{e:?}");
        assert!(std::error::Error::source(&e).is_some());
        // A missing directory (and its parents) is made.
        let fresh = dir.path().join("a/b");
        ReportDir::create(&fresh).unwrap();
        assert!(fresh.is_dir());
    }
}
