//! A consistency check a user can read (issue #17 item 5): per image stage, the RMS residual in
//! pixels of its plane against what the detector's pixel noise predicts, taken as the median of
//! the other image stages' RMS in pixels (the same detector, the same scanner: a stage far
//! worse than its peers has bad frames, a loose probe, or a wrong spacing in `session.toml`).
//!
//! A stage is flagged when its RMS exceeds [`CONSISTENCY_FACTOR`] times its peers' median. The
//! residuals are each procedure's own (registration: 3-D distance in `L`; line and circle fits:
//! distance to the fitted curve), converted to pixels with the mean spacing of the stage's
//! plane; the pivot has no pixels and is left out. A flag is a warning, not a failure: the
//! stages differ in what they fit (a registration absorbs less than a line fit), so a factor
//! below [`CONSISTENCY_FACTOR`] is normal.

use serde::Serialize;
use truscal_geometry::Plane;

use crate::calibrate::{CalibrationRun, StageResult};

/// A stage whose RMS residual (pixels) exceeds this factor times the median of the other image
/// stages' is flagged.
pub const CONSISTENCY_FACTOR: f64 = 2.0;

/// One image stage's consistency figures.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StageConsistency {
    /// The stage (as in [`StageResult::name`]).
    pub stage: String,
    /// The plane its residuals are in.
    pub plane: Plane,
    /// Its RMS residual, mm.
    pub rms_mm: f64,
    /// The same in pixels of its plane (mean spacing).
    pub rms_px: f64,
    /// The median RMS (pixels) of the other image stages: what the detector's noise predicts.
    pub peers_px: f64,
    /// `rms_px / peers_px`.
    pub ratio: f64,
    /// `ratio > CONSISTENCY_FACTOR`.
    pub flagged: bool,
}

fn plane_of(st: &StageResult) -> Option<Plane> {
    st.observations.iter().find_map(|o| o.plane)
}

/// The consistency of every image stage of `run` (stages without inliers or a plane left out).
pub fn consistency(run: &CalibrationRun) -> Vec<StageConsistency> {
    let rows: Vec<(String, Plane, f64, f64)> = run
        .stages
        .iter()
        .filter(|st| st.used > 0 && st.rms_mm.is_finite())
        .filter_map(|st| {
            let plane = plane_of(st)?;
            let sp = run.calibration.planes.get(&plane)?.spacing;
            let mean = 0.5 * (sp.sx_mm + sp.sy_mm);
            (mean > 0.0).then(|| (st.name.clone(), plane, st.rms_mm, st.rms_mm / mean))
        })
        .collect();
    rows.iter()
        .enumerate()
        .filter_map(|(i, (stage, plane, rms_mm, rms_px))| {
            let mut peers: Vec<f64> = rows
                .iter()
                .enumerate()
                .filter(|(k, _)| *k != i)
                .map(|(_, r)| r.3)
                .collect();
            if peers.is_empty() {
                return None;
            }
            peers.sort_by(f64::total_cmp);
            let m = peers.len();
            let peers_px = if m % 2 == 1 {
                peers[m / 2]
            } else {
                0.5 * (peers[m / 2 - 1] + peers[m / 2])
            };
            let ratio = rms_px / peers_px;
            Some(StageConsistency {
                stage: stage.clone(),
                plane: *plane,
                rms_mm: *rms_mm,
                rms_px: *rms_px,
                peers_px,
                ratio,
                flagged: ratio > CONSISTENCY_FACTOR,
            })
        })
        .collect()
}
