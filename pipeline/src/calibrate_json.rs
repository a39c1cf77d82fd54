//! `calibration.json` of a calibration run: the spec's schema with per-stage (residuals,
//! outliers, solver details, leave-one-out cross-validation) and per-state extras, the
//! sequential solution and the joint refinement.

use std::collections::BTreeMap;

use serde_json::{json, Value};
use truscal_geometry::calibration::{CalibrationJson, StageJson, ValidationJson};
use truscal_geometry::metrics::error_stats;

use crate::calibrate::CalibrationRun;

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
        if let Some(jo) = &self.joint {
            let r = &jo.report;
            j.extra.insert(
                "joint".into(),
                json!({
                    "adopted": jo.adopted,
                    "note": jo.note,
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
