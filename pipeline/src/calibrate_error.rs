//! Why a calibration could not be produced ([`CalibrateError`], re-exported by
//! [`crate::calibrate`]).

use thiserror::Error;
use truscal_geometry::{GeometryError, Plane};

use crate::calibrate::CalibrationRun;

/// Why a calibration could not be produced.
#[derive(Debug, Error)]
pub enum CalibrateError {
    /// A stage the calibration needs is missing from the session.
    #[error("stage {stage}: missing from the session ({needed_for})")]
    MissingStage {
        /// The stage folder.
        stage: &'static str,
        /// What it is needed for.
        needed_for: &'static str,
    },
    /// A stage's solver failed on its observations.
    #[error("stage {stage}: {source}")]
    Solver {
        /// The stage folder.
        stage: String,
        /// The solver's error.
        source: GeometryError,
    },
    /// A stage's residuals exceed the sanity limit: the calibration is refused.
    #[error("stage {stage}: RMS residual {rms_mm:.3} mm exceeds the limit of {limit_mm:.3} mm (poor or wrong data; accept with --accept-poor)")]
    Poor {
        /// The stage.
        stage: String,
        /// Its RMS residual, mm.
        rms_mm: f64,
        /// The limit, mm.
        limit_mm: f64,
        /// The refused run as far as it went, for a report of why: every stage's result, the
        /// calibration they give and its validation (no cross-validation, uncertainty or
        /// joint refinement).
        refused: Option<Box<CalibrationRun>>,
    },
    /// A stage without a single frame of the plane it images.
    #[error("{}:1: stage {stage}: no {plane}-plane frames recorded{hint}", file.display())]
    NoFrames {
        /// The stage's `poses.csv`.
        file: std::path::PathBuf,
        /// The stage (`probe-init/S`).
        stage: String,
        /// The plane.
        plane: Plane,
        /// Why, as far as the header tells: ` (no column s_image; ...)`, or empty.
        hint: String,
    },
    /// A stage had no usable observations.
    #[error("stage {stage}: {why}")]
    NoData {
        /// The stage folder.
        stage: String,
        /// What is missing.
        why: String,
    },
}
