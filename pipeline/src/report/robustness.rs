//! The report's robustness tables: leave-one-out cross-validation per stage
//! (`table-cross-validation`) and every stage's rejected observations (`table-outliers`).

use std::fmt::Write as _;

use super::html::{esc, head, mm, num, row};
use crate::calibrate::{CalibrationRun, StageObservation, StageResult};

/// `table-cross-validation`: per stage, the left-out observations' RMS / largest prediction
/// error (mm, with the worst frame), the same observations' fit RMS, and the parameter spread.
pub fn cross_validation(out: &mut String, run: &CalibrationRun) {
    let _ = write!(
        out,
        "<table id=\"table-cross-validation\">\n<caption>{}</caption>\n",
        esc(
            "Leave-one-out cross-validation (each used observation left out, the stage refitted \
             with the same robust procedure, the observation predicted)"
        )
    );
    head(
        out,
        &[
            "Stage",
            "Left out",
            "LOO RMS (mm)",
            "LOO max (mm)",
            "Worst frame",
            "Fit RMS (mm)",
            "Parameter spread: jackknife SE, largest shift",
        ],
    );
    if run.cross_validation.is_empty() {
        out.push_str("<tr><td colspan=\"7\">Cross-validation was not run.</td></tr>\n");
    }
    for cv in &run.cross_validation {
        let spreads: Vec<String> = cv
            .spreads
            .iter()
            .map(|p| {
                format!(
                    "{}: {}, {} {}",
                    esc(p.parameter),
                    num(p.jackknife_se, 3),
                    num(p.max, 3),
                    esc(p.unit)
                )
            })
            .collect();
        let mut left = cv.left_out.to_string();
        if !cv.failed_frames.is_empty() {
            let _ = write!(left, " ({} refits failed)", cv.failed_frames.len());
        }
        row(
            out,
            &[
                esc(&cv.stage),
                left,
                mm(cv.rms_mm),
                mm(cv.max_mm),
                cv.worst_frame.map_or_else(|| "–".into(), |f| f.to_string()),
                mm(cv.fit_rms_mm),
                spreads.join("<br>"),
            ],
        );
    }
    out.push_str("</table>\n");
}

/// RMS and largest residual of a stage's inliers, mm.
fn inlier_rms_max(s: &StageResult) -> (f64, f64) {
    let r: Vec<f64> = s
        .observations
        .iter()
        .filter(|o| o.inlier && o.residual_mm.is_finite())
        .map(|o| o.residual_mm)
        .collect();
    if r.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let rms = (r.iter().map(|v| v * v).sum::<f64>() / r.len() as f64).sqrt();
    (rms, r.iter().copied().fold(0.0, f64::max))
}

/// The residual in pixels of the stage's plane (mm over the mean pixel spacing), for image
/// stages.
fn residual_px(run: &CalibrationRun, o: &StageObservation) -> Option<f64> {
    let sp = run.calibration.planes.get(&o.plane?)?.spacing;
    Some(o.residual_mm / (0.5 * (sp.sx_mm + sp.sy_mm)))
}

/// `table-outliers`: every observation a stage's robust fit rejected, with its residual
/// under the stage's final fit and how far that lies beyond the inliers'.
pub fn outliers(out: &mut String, run: &CalibrationRun) {
    let _ = write!(
        out,
        "<table id=\"table-outliers\">\n<caption>{}</caption>\n",
        esc(
            "Rejected observations (outliers of each stage's robust fit: least-median-of-squares start, \
             then k-sigma rejection; residuals under the final fit)"
        )
    );
    head(
        out,
        &[
            "Stage",
            "Frame",
            "Pixel (u, v)",
            "Residual (mm)",
            "Residual (px)",
            "Why",
        ],
    );
    let mut n = 0;
    for s in &run.stages {
        let (rms, max) = inlier_rms_max(s);
        for o in s.observations.iter().filter(|o| !o.inlier) {
            n += 1;
            let why = if rms > 0.0 && o.residual_mm.is_finite() {
                format!(
                    "residual {}× the inliers' RMS ({} mm), beyond their largest ({} mm)",
                    num(o.residual_mm / rms, 1),
                    mm(rms),
                    mm(max)
                )
            } else {
                "rejected by the robust fit".into()
            };
            let why = if o.residual_mm.is_finite() && o.residual_mm <= max {
                format!(
                    "rejected by the robust fit; residual within the inliers' range ({} mm)",
                    mm(max)
                )
            } else {
                why
            };
            row(
                out,
                &[
                    esc(&s.name),
                    o.frame.to_string(),
                    o.uv.map_or_else(
                        || "–".into(),
                        |uv| format!("({}, {})", num(uv.0, 1), num(uv.1, 1)),
                    ),
                    mm(o.residual_mm),
                    residual_px(run, o).map_or_else(|| "–".into(), |p| num(p, 1)),
                    esc(&why),
                ],
            );
        }
    }
    if n == 0 {
        out.push_str("<tr><td colspan=\"6\">No stage rejected an observation.</td></tr>\n");
    }
    out.push_str("</table>\n");
}
