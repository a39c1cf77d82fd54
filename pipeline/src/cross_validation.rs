//! Leave-one-out cross-validation of every calibration stage (see
//! [`truscal_geometry::cross_validation`]): each observation a stage used is left out, the
//! stage refitted with the same solver and options on the others, and the left-out
//! observation predicted; per stage the RMS and largest prediction error (mm) and the spread
//! of the stage's parameters over the refits.
//!
//! The stages' inputs are taken back from their [`StageResult`]s (the fitted points and
//! commands are stored there exactly; the pivot's poses come from the session by frame id),
//! with the earlier stages' results held fixed, as the sequential procedure does.

use nalgebra::Point3;
use serde::Serialize;
use serde_json::Value;

use truscal_geometry::circle_fit::fit_circle;
use truscal_geometry::cross_validation::{
    cross_validate_circle, cross_validate_line, cross_validate_pivot, cross_validate_registration,
    CrossValidation, ParameterSpread,
};
use truscal_geometry::line_fit::fit_line;
use truscal_geometry::pivot::pivot_calibrate;
use truscal_geometry::registration::{register_known_spacing, register_unknown_spacing};
use truscal_geometry::{PixelSpacing, RightFlangeToBase};

use crate::calibrate::{CalibrateOptions, StageResult};
use crate::error::Warning;
use crate::session::{Session, StageKind};

/// The leave-one-out cross-validation of one stage.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StageCrossValidation {
    /// The stage, as [`StageResult::name`].
    pub stage: String,
    /// Observations left out (those with a successful refit).
    pub left_out: usize,
    /// Frames whose refit failed (too few or degenerate observations without them).
    pub failed_frames: Vec<i64>,
    /// RMS prediction error of the left-out observations, mm.
    pub rms_mm: f64,
    /// Largest prediction error, mm.
    pub max_mm: f64,
    /// The frame with the largest prediction error.
    pub worst_frame: Option<i64>,
    /// RMS residual of the same observations in the full fit, mm (for comparison).
    pub fit_rms_mm: f64,
    /// Spread of the stage's parameters over the refits (largest deviation and jackknife
    /// standard error, mm or degrees).
    pub spreads: Vec<ParameterSpread>,
    /// Per left-out frame: its prediction error, mm.
    pub errors_mm: Vec<(i64, f64)>,
}

fn points(st: &StageResult) -> Vec<Point3<f64>> {
    st.observations
        .iter()
        .map(|o| Point3::new(o.point_mm[0], o.point_mm[1], o.point_mm[2]))
        .collect()
}

fn commands(st: &StageResult) -> Vec<f64> {
    st.observations.iter().map(|o| o.command).collect()
}

/// The full fit's inliers agree with the stage's (the refit from the stored inputs is the
/// stage's own fit).
fn same_inliers(st: &StageResult, inliers: &[bool]) -> Result<(), String> {
    let stored: Vec<bool> = st.observations.iter().map(|o| o.inlier).collect();
    if stored == inliers {
        Ok(())
    } else {
        Err("the refit of the stored inputs does not reproduce the stage's inliers".into())
    }
}

fn cross_validate_stage(
    session: &Session,
    st: &StageResult,
    opts: &CalibrateOptions,
) -> Result<CrossValidation, String> {
    let folder = st.name.split('/').next().unwrap_or(&st.name);
    let stage = session.stage(folder).ok_or("stage not in the session")?;
    let err = |e: truscal_geometry::GeometryError| e.to_string();
    match stage.kind {
        StageKind::Pivot => {
            let poses: Vec<RightFlangeToBase> = st
                .observations
                .iter()
                .map(|o| stage.row(o.frame).and_then(|r| r.right).ok_or("pose not found"))
                .collect::<Result<_, _>>()?;
            let full = pivot_calibrate(&poses, &opts.pivot).map_err(err)?;
            same_inliers(st, &full.inliers)?;
            Ok(cross_validate_pivot(&poses, &full, &opts.pivot))
        }
        StageKind::ProbeInit => {
            let pixels: Vec<(f64, f64)> = st
                .observations
                .iter()
                .map(|o| o.uv.ok_or("no pixel"))
                .collect::<Result<_, _>>()?;
            let pts = points(st);
            let estimated = st
                .detail
                .get("spacing_estimated")
                .and_then(Value::as_bool)
                .unwrap_or(true);
            let spacing = if estimated {
                None
            } else {
                let s = st
                    .detail
                    .get("spacing_mm")
                    .and_then(Value::as_array)
                    .and_then(|a| Some((a.first()?.as_f64()?, a.get(1)?.as_f64()?)))
                    .ok_or("no spacing")?;
                Some(PixelSpacing::new(s.0, s.1).map_err(err)?)
            };
            let full = match spacing {
                Some(s) => register_known_spacing(&pixels, &pts, s, &opts.registration),
                None => register_unknown_spacing(&pixels, &pts, &opts.registration),
            }
            .map_err(err)?;
            same_inliers(st, &full.inliers)?;
            Ok(cross_validate_registration(
                &pixels,
                &pts,
                spacing,
                &full,
                &opts.registration,
            ))
        }
        StageKind::NeedleTranslation | StageKind::ProbeTranslation => {
            let (pts, cmds) = (points(st), commands(st));
            let full = fit_line(&pts, &cmds, &opts.line).map_err(err)?;
            same_inliers(st, &full.inliers)?;
            Ok(cross_validate_line(&pts, &cmds, &full, &opts.line))
        }
        StageKind::ProbeRotation => {
            // The circle is fitted against -theta (see the calibration's procedure 5).
            let pts = points(st);
            let angles: Vec<f64> = commands(st).iter().map(|c| -c).collect();
            let full = fit_circle(&pts, &angles, &opts.circle).map_err(err)?;
            same_inliers(st, &full.inliers)?;
            let mut cv = cross_validate_circle(&pts, &angles, &full, &opts.circle);
            // The points all lie in the T plane, so every refit's axis is that plane's normal:
            // its spread is 0 by construction and says nothing about the data.
            cv.spreads.retain(|p| p.parameter != "rotation axis");
            Ok(cv)
        }
        StageKind::Validation => Err("validation states are not a calibration stage".into()),
    }
}

/// The cross-validation of every stage in `stages`, in their order; a stage that cannot be
/// cross-validated is left out with a warning giving the reason.
pub fn cross_validate(
    session: &Session,
    stages: &[StageResult],
    opts: &CalibrateOptions,
    warnings: &mut Vec<Warning>,
) -> Vec<StageCrossValidation> {
    let mut out = Vec::new();
    for st in stages {
        let frame = |i: usize| st.observations.get(i).map_or(-1, |o| o.frame);
        match cross_validate_stage(session, st, opts) {
            Ok(cv) => out.push(StageCrossValidation {
                stage: st.name.clone(),
                left_out: cv.left_out.len(),
                failed_frames: cv.failed.iter().map(|&i| frame(i)).collect(),
                rms_mm: cv.rms_mm,
                max_mm: cv.max_mm,
                worst_frame: cv.worst.map(frame),
                fit_rms_mm: cv.fit_rms_mm,
                spreads: cv.spreads,
                errors_mm: cv.left_out.iter().map(|l| (frame(l.index), l.error_mm)).collect(),
            }),
            Err(why) => warnings.push(Warning::new(
                session.root.join(&st.name),
                None,
                format!("leave-one-out cross-validation not run: {why}"),
            )),
        }
    }
    out
}
