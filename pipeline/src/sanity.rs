//! The sanity limits of a calibration: a stage whose RMS residual exceeds its limit refuses
//! the calibration (unless accepted), and the refusal carries the run as far as it went, for a
//! report of why.

use serde::Serialize;
use truscal_geometry::calibration::Calibration;

use crate::calibrate::{CalibrateError, CalibrateOptions, CalibrationRun, StageResult};
use crate::error::Warning;
use crate::session::Session;
use crate::tracks::Tracks;
use crate::validation::run_validation;

/// Largest acceptable RMS residual per procedure, mm: a calibration whose stage exceeds its
/// limit is refused (unless accepted explicitly), since its data is likely wrong.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SanityLimits {
    /// Pivot RMS residual (default 1 mm).
    pub pivot_rms_mm: f64,
    /// Image-to-flange registration RMS residual per plane (default 2 mm).
    pub registration_rms_mm: f64,
    /// Needle and probe translation line-fit RMS residual (default 1 mm).
    pub line_rms_mm: f64,
    /// Probe rotation circle-fit RMS residual (default 1 mm).
    pub circle_rms_mm: f64,
}

impl Default for SanityLimits {
    fn default() -> Self {
        Self {
            pivot_rms_mm: 1.0,
            registration_rms_mm: 2.0,
            line_rms_mm: 1.0,
            circle_rms_mm: 1.0,
        }
    }
}

impl SanityLimits {
    /// The limit of the stage named `name` (as in [`StageResult::name`]).
    pub fn for_stage(&self, name: &str) -> f64 {
        match name {
            "pivot" => self.pivot_rms_mm,
            n if n.starts_with("probe-init") => self.registration_rms_mm,
            "probe-rotation" => self.circle_rms_mm,
            _ => self.line_rms_mm,
        }
    }
}

/// The first stage over its limit, as (stage, RMS, limit) in mm, unless `opts.accept_poor`:
/// then every stage over its limit gives a warning instead.
pub(crate) fn over_limit(
    session: &Session,
    stages: &[StageResult],
    opts: &CalibrateOptions,
    warnings: &mut Vec<Warning>,
) -> Option<(String, f64, f64)> {
    for st in stages {
        let limit_mm = opts.limits.for_stage(&st.name);
        if st.rms_mm.is_nan() || st.rms_mm > limit_mm {
            if !opts.accept_poor {
                return Some((st.name.clone(), st.rms_mm, limit_mm));
            }
            let err = CalibrateError::Poor {
                stage: st.name.clone(),
                rms_mm: st.rms_mm,
                limit_mm,
                refused: None,
            };
            warnings.push(Warning::new(
                session.root.join(&st.name),
                None,
                format!("{err} (accepted)"),
            ));
        }
    }
    None
}

/// The refusal of `calibration` for the stage `poor` (stage, RMS, limit in mm), with the run as
/// far as it went: every stage's result, the calibration and its validation (no
/// cross-validation, uncertainty or joint refinement).
pub(crate) fn refusal(
    session: &Session,
    tracks: &Tracks,
    calibration: Calibration,
    stages: Vec<StageResult>,
    mut warnings: Vec<Warning>,
    (stage, rms_mm, limit_mm): (String, f64, f64),
) -> CalibrateError {
    let validation = run_validation(session, tracks, &calibration, &mut warnings);
    let refused = CalibrationRun {
        calibration: calibration.clone(),
        stages,
        validation: validation.clone(),
        sequential: calibration,
        sequential_validation: validation,
        joint: None,
        sequential_uncertainty: None,
        cross_validation: Vec::new(),
        elevation: None,
        detector_offsets: Vec::new(),
        failures: Vec::new(),
        warnings,
    };
    CalibrateError::Poor {
        stage,
        rms_mm,
        limit_mm,
        refused: Some(Box::new(refused)),
    }
}
