//! Filling the probe-init stage's detection gaps from the robot's kinematics.
//!
//! The probe-init stage images the needle tip from random poses, so its frames predict nothing
//! for each other (see [`crate::sweep`]); the robot does. The pivot's tip `P_t(0)` in `R` and a
//! frame's flange poses put the tip in `L`, and the image-to-flange registration of the frames
//! that were found maps it into the image plane. A frame where the detector found nothing is
//! searched again around that prediction: the best candidate within
//! [`KinematicOptions::window_px`] is taken if it scores at least
//! [`KinematicOptions::min_score`] (the detectors' own threshold, over a whole frame, is 0.3):
//! the kinematics are the extra evidence. Only a registration that fits predicts (at least
//! [`KinematicOptions::min_frames`] frames used, RMS at most [`KinematicOptions::max_rms_mm`]),
//! and only where the predicted tip lies within [`KinematicOptions::max_elevation_mm`] of the
//! plane. Multi-spot T detection (wire phantoms) is left alone.

use rayon::prelude::*;
use truscal_geometry::calibration::PlaneCalibration;
use truscal_geometry::Plane;

use crate::calibrate::{run_pivot, run_probe_init, CalibrateOptions, Motor, MOTOR_ZERO_TOLERANCE};
use crate::detection::{search_frame, DetectOptions};
use crate::session::{Session, StageKind};
use crate::sweep::GapSearch;
use crate::tracks::Tracks;

/// Options of the probe-init gap filling (see the module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct KinematicOptions {
    /// Fill gaps at all (default true).
    pub enabled: bool,
    /// Half-size of the search window around the prediction, pixels (default 8, as a sweep's).
    pub window_px: f64,
    /// Lowest score a candidate near the prediction may have (default 0.1, as a sweep's).
    pub min_score: f64,
    /// Least number of frames the registration must use (default 8).
    pub min_frames: usize,
    /// Largest registration RMS that predicts, mm (default 1.0).
    pub max_rms_mm: f64,
    /// Largest distance of the predicted tip from the plane, mm (default 2.0: about where the
    /// elevation beam's sensitivity falls to a tenth).
    pub max_elevation_mm: f64,
}

impl Default for KinematicOptions {
    fn default() -> Self {
        KinematicOptions {
            enabled: true,
            window_px: 8.0,
            min_score: 0.1,
            min_frames: 8,
            max_rms_mm: 1.0,
            max_elevation_mm: 2.0,
        }
    }
}

/// A probe-init frame to search again: its stage, frame id, plane, image file and the
/// predicted tip pixel.
#[derive(Debug, Clone)]
struct Gap {
    stage: String,
    frame: i64,
    plane: Plane,
    path: std::path::PathBuf,
    search: GapSearch,
}

/// Searches the probe-init frames of `session` where `tracks` has no detection near the pixel
/// the kinematics predict (see the module docs) and writes what is found into `tracks`;
/// returns how many frames were filled.
pub fn fill_probe_init_gaps(session: &Session, tracks: &mut Tracks, opts: &DetectOptions) -> usize {
    let k = &opts.kinematic;
    if !k.enabled {
        return 0;
    }
    let Some(stage) = session.stages_of(StageKind::ProbeInit).next() else {
        return 0;
    };
    let cal = CalibrateOptions::default();
    let Ok((tip_mm, _, _)) = run_pivot(session, &cal) else {
        return 0;
    };
    let mut gaps = Vec::new();
    for plane in Plane::ALL {
        if opts.plane.is_some_and(|p| p != plane) || (plane == Plane::T && opts.t.max_spots > 1) {
            continue;
        }
        let mut ignored = Vec::new();
        let Ok((pc, result)) = run_probe_init(session, tracks, plane, &tip_mm, &cal, &mut ignored) else {
            continue;
        };
        // (a NaN RMS does not fit either)
        let fits = result.rms_mm <= k.max_rms_mm;
        if result.used < k.min_frames || !fits {
            continue;
        }
        for row in &stage.rows {
            let (Some(rel), Some(right), Some(left)) = (row.image(plane), row.right, row.left) else {
                continue;
            };
            let at_zero = [Motor::Needle, Motor::ProbeTranslation, Motor::ProbeRotation]
                .iter()
                .all(|m| m.value(row).abs() <= MOTOR_ZERO_TOLERANCE);
            // only frames that were read and where nothing was found (`score` 0, not `None`)
            let mut points = tracks.at_frame(&stage.name, row.frame, plane).peekable();
            let missed = points.peek().is_some() && points.all(|p| p.uv.is_none() && p.score.is_some());
            if !at_zero || !missed {
                continue;
            }
            let Some(predicted) = predict(&pc, &left.0.inverse_transform_point(&(right.0 * tip_mm)), k)
            else {
                continue;
            };
            gaps.push(Gap {
                stage: stage.name.clone(),
                frame: row.frame,
                plane,
                path: stage.image_path(rel),
                search: GapSearch {
                    index: gaps.len(),
                    predicted,
                    radius_px: k.window_px,
                    min_score: k.min_score,
                },
            });
        }
    }
    let hits: Vec<(usize, (f64, f64, f64))> = gaps
        .par_iter()
        .with_max_len(1)
        .filter_map(|g| search_frame(&g.path, g.plane, opts, &g.search).map(|c| (g.search.index, c)))
        .collect();
    for &(i, (u, v, score)) in &hits {
        let g = &gaps[i];
        tracks.set_found(&g.stage, g.frame, g.plane, (u, v), score);
    }
    hits.len()
}

/// The pixel where the plane calibration `pc` sees the tip at `tip_in_flange` (mm, in `L`), if
/// it lies within `max_elevation_mm` of the plane.
fn predict(
    pc: &PlaneCalibration,
    tip_in_flange: &nalgebra::Point3<f64>,
    k: &KinematicOptions,
) -> Option<(f64, f64)> {
    let p = pc.image_to_flange.0.inverse_transform_point(tip_in_flange);
    (p.z.abs() <= k.max_elevation_mm).then(|| pc.spacing.plane_mm_to_pixel(&p))
}
