//! `calibration.json` of a calibration run: the spec's schema with per-stage (residuals,
//! outliers, solver details, leave-one-out cross-validation) and per-state extras, the
//! sequential solution, the joint refinement, and the predicted uncertainty (`uncertainty`:
//! `at_sequential_solution` always, `after_joint_refinement` when the joint refinement ran;
//! parameter sigmas in mm and rad, `main_parameter_sigma` in mm and deg).

use std::collections::BTreeMap;

use serde_json::{json, Value};
use truscal_geometry::calibration::{CalibrationJson, StageJson, ValidationJson};
use truscal_geometry::metrics::error_stats;

use crate::calibrate::CalibrationRun;
use crate::refine::{main_sigmas, variance_factors, PixelUncertainty, UncertaintyBasis};
use truscal_geometry::joint::JointReport;

/// One entry of the `uncertainty` object: the basis, the predicted mapping errors, the main
/// parameters' and every component's 1-sigma, and the variance factors.
fn uncertainty_json(basis: UncertaintyBasis, report: &JointReport, pixels: &[PixelUncertainty]) -> Value {
    let cov = report.covariance.as_ref();
    json!({
        "basis": basis.label(),
        "solver": report.solver,
        "predicted_mapping_error": pixels,
        "main_parameter_sigma": cov.map(main_sigmas),
        "parameter_sigma": cov.map(|c| c.names.iter().enumerate()
            .map(|(i, n)| (n.clone(), c.matrix[(i, i)].max(0.0).sqrt())).collect::<BTreeMap<_, _>>()),
        "variance_factors": cov.map(|c| variance_factors(c).into_iter().collect::<BTreeMap<_, _>>()),
    })
}

impl CalibrationRun {
    /// `calibration.json` in the spec's schema, with per-stage and per-state extras.
    pub fn to_json(&self) -> CalibrationJson {
        let mut j = self.calibration.to_json();
        for s in &self.stages {
            let mut extra = BTreeMap::new();
            extra.insert("max_mm".into(), json!(s.max_mm));
            extra.insert("outliers".into(), json!(s.outliers()));
            extra.insert(
                "residuals_mm".into(),
                json!(s
                    .observations
                    .iter()
                    .map(|o| json!([o.frame, o.residual_mm]))
                    .collect::<Vec<_>>()),
            );
            extra.insert("detail".into(), s.detail.clone());
            if let Some(cv) = self.cross_validation.iter().find(|c| c.stage == s.name) {
                extra.insert("cross_validation".into(), json!(cv));
            }
            j.stages.insert(
                s.name.clone(),
                StageJson {
                    frames: s.frames,
                    used: s.used,
                    rms_mm: s.rms_mm,
                    extra,
                },
            );
        }
        for v in &self.validation {
            let mut extra = BTreeMap::new();
            extra.insert("max_mm".into(), json!(v.stats.max_mm));
            extra.insert("median_mm".into(), json!(v.stats.median_mm));
            extra.insert("axis_crossing_views".into(), json!(v.axis_crossing_views));
            extra.insert(
                "errors_mm".into(),
                json!(v
                    .points
                    .iter()
                    .map(|p| json!({"frame": p.frame, "plane": p.plane, "error_mm": p.error_mm}))
                    .collect::<Vec<_>>()),
            );
            j.validation.insert(
                v.stage.clone(),
                ValidationJson {
                    n: v.stats.n,
                    mae_mm: v.stats.mae_mm,
                    rmse_mm: v.stats.rmse_mm,
                    sd_mm: v.stats.sd_mm,
                    extra,
                },
            );
        }
        let overall = self.overall_validation();
        j.extra.insert("system_error".into(), json!(overall));
        let seq: Vec<f64> = self
            .sequential_validation
            .iter()
            .flat_map(|v| v.points.iter().map(|p| p.error_mm))
            .collect();
        let mut seq_json = serde_json::to_value(self.sequential.to_json()).unwrap_or(Value::Null);
        if let Value::Object(m) = &mut seq_json {
            m.insert("system_error".into(), json!(error_stats(&seq)));
            m.insert(
                "validation".into(),
                json!(self
                    .sequential_validation
                    .iter()
                    .map(|v| (v.stage.clone(), v.stats))
                    .collect::<BTreeMap<_, _>>()),
            );
        }
        j.extra.insert("sequential".into(), seq_json);
        let mut unc = serde_json::Map::new();
        if let Some(su) = &self.sequential_uncertainty {
            let b = UncertaintyBasis::Sequential;
            unc.insert(b.key().into(), uncertainty_json(b, &su.report, &su.uncertainty));
        }
        if let Some(jo) = &self.joint {
            let b = UncertaintyBasis::Joint;
            unc.insert(b.key().into(), uncertainty_json(b, &jo.report, &jo.uncertainty));
        }
        j.extra.insert("uncertainty".into(), Value::Object(unc));
        if let Some(e) = &self.elevation {
            j.extra.insert("elevation_correction".into(), json!(e));
        }
        if !self.detector_offsets.is_empty() {
            j.extra
                .insert("detector_offsets".into(), json!(self.detector_offsets));
        }
        j.extra.insert("failures".into(), json!(self.failures));
        j.extra
            .insert("consistency".into(), json!(crate::consistency::consistency(self)));
        if let Some(jo) = &self.joint {
            let r = &jo.report;
            j.extra.insert(
                "joint".into(),
                json!({
                    "adopted": jo.adopted,
                    "note": jo.note,
                    "validation": jo.validation.iter().map(|v| (v.stage.clone(), v.stats)).collect::<BTreeMap<_, _>>(),
                    "before": r.before,
                    "after": r.after,
                    "solver": r.solver,
                    "observability": r.observability,
                    "pivot_in_base_mm": [r.pivot_in_base_mm.x, r.pivot_in_base_mm.y, r.pivot_in_base_mm.z],
                    "predicted_mapping_error": jo.uncertainty,
                    "parameter_sigma": r.covariance.as_ref().map(|c| c.names.iter().enumerate()
                        .map(|(i, n)| (n.clone(), c.matrix[(i, i)].max(0.0).sqrt())).collect::<BTreeMap<_, _>>()),
                }),
            );
        }
        j
    }
}
