//! Comparison of a calibration with the ground truth of a simulated session (`truth.json`).

use std::collections::BTreeMap;
use std::path::Path;

use nalgebra::{Point3, Unit, Vector3};
use serde::Serialize;

use truscal_geometry::calibration::{Calibration, CalibrationJson, PlaneCalibration};
use truscal_geometry::Plane;

use crate::error::PipelineError;

/// Needle translation (mm) at which the needle position error is reported (the end of the
/// paper's 0-55 mm needle sweep).
pub const NEEDLE_CHECK_MM: f64 = 55.0;

/// How far one plane's calibration is from the truth.
#[derive(Debug, Clone, Serialize)]
pub struct PlaneComparison {
    /// Mean distance in `L` (mm) between the estimated and true positions of a 9x9 grid of
    /// pixels spanning the image, each mapped with its own spacing.
    pub fov_mean_mm: f64,
    /// Largest such distance, mm.
    pub fov_max_mm: f64,
    /// Angle between the estimated and true plane orientations, degrees.
    pub rotation_deg: f64,
    /// Relative spacing error `max(|sx - sx*| / sx*, |sy - sy*| / sy*)`.
    pub spacing_rel: f64,
}

/// How far a calibration is from the truth, parameter by parameter.
#[derive(Debug, Clone, Serialize)]
pub struct TruthComparison {
    /// `|P_t(0) - P_t*(0)|` in `R`, mm.
    pub tip_mm: f64,
    /// Angle between `v_n` and the true `v_n`, degrees.
    pub needle_direction_deg: f64,
    /// `|P(55) - P*(55)|` in `R`, mm.
    pub needle_at_55_mm: f64,
    /// Per plane.
    pub planes: BTreeMap<Plane, PlaneComparison>,
    /// Angle between `v_p` and the true `v_p`, degrees.
    pub probe_direction_deg: f64,
    /// The same angle with both directions projected onto the true S plane: the part an
    /// S-plane track can observe (the out-of-plane part needs T frames too), degrees.
    pub probe_direction_in_s_plane_deg: f64,
    /// Angle between `n` and the true `n`, degrees.
    pub rotation_axis_deg: f64,
    /// Angle between the true `n` and the true T-plane normal, degrees: the part of `n` a
    /// circle fit of T-plane points cannot see (their circle lies in the T plane).
    pub true_axis_tilt_from_t_normal_deg: f64,
    /// Distance from the estimated `c0` to the true axis line, mm (`c0` is any point on the axis).
    pub rotation_center_mm: f64,
}

fn angle_deg(a: &Unit<Vector3<f64>>, b: &Unit<Vector3<f64>>) -> f64 {
    a.dot(b).clamp(-1.0, 1.0).acos().to_degrees()
}

/// A rectangle of pixels `[u0, u1] x [v0, v1]` (inclusive, pixel coordinates).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PixelRect {
    /// First column.
    pub u0: f64,
    /// First row.
    pub v0: f64,
    /// Last column.
    pub u1: f64,
    /// Last row.
    pub v1: f64,
}

impl PixelRect {
    /// The whole of an image of `(width, height)` pixels.
    pub fn of_size(size_px: (u32, u32)) -> Self {
        Self {
            u0: 0.0,
            v0: 0.0,
            u1: f64::from(size_px.0.max(1) - 1),
            v1: f64::from(size_px.1.max(1) - 1),
        }
    }
}

fn compare_plane(est: &PlaneCalibration, truth: &PlaneCalibration, rect: PixelRect) -> PlaneComparison {
    let (w, h) = (rect.u1 - rect.u0, rect.v1 - rect.v0);
    let mut sum = 0.0;
    let mut max: f64 = 0.0;
    let n = 9;
    for i in 0..n {
        for j in 0..n {
            let (u, v) = (
                rect.u0 + w * i as f64 / (n - 1) as f64,
                rect.v0 + h * j as f64 / (n - 1) as f64,
            );
            let a = est.image_to_flange.0 * est.spacing.pixel_to_plane_mm(u, v);
            let b = truth.image_to_flange.0 * truth.spacing.pixel_to_plane_mm(u, v);
            let d = (a - b).norm();
            sum += d;
            max = max.max(d);
        }
    }
    let rel = |e: f64, t: f64| (e - t).abs() / t;
    PlaneComparison {
        fov_mean_mm: sum / (n * n) as f64,
        fov_max_mm: max,
        rotation_deg: est
            .image_to_flange
            .0
            .rotation
            .angle_to(&truth.image_to_flange.0.rotation)
            .to_degrees(),
        spacing_rel: rel(est.spacing.sx_mm, truth.spacing.sx_mm)
            .max(rel(est.spacing.sy_mm, truth.spacing.sy_mm)),
    }
}

/// Compares `est` with `truth`; `size_px` gives each plane's image size (width, height) in
/// pixels, over which the field-of-view error is measured.
pub fn compare(
    est: &Calibration,
    truth: &Calibration,
    size_px: &BTreeMap<Plane, (u32, u32)>,
) -> TruthComparison {
    let rects = size_px
        .iter()
        .map(|(p, s)| (*p, PixelRect::of_size(*s)))
        .collect();
    compare_in(est, truth, &rects)
}

/// [`compare`] with the field-of-view error measured over each plane's pixel rectangle (the
/// imaged region of a frame that holds more than the image, e.g. a screen capture's); a plane
/// without one uses 800 x 600 pixels. The error of a rigid map with a spacing is affine in the
/// pixel, so its largest value over the rectangle is at a corner: `fov_max_mm` is the largest
/// over the corners and the centre.
pub fn compare_in(
    est: &Calibration,
    truth: &Calibration,
    rects: &BTreeMap<Plane, PixelRect>,
) -> TruthComparison {
    let planes = est
        .planes
        .iter()
        .filter_map(|(plane, pc)| {
            let t = truth.planes.get(plane)?;
            let rect = rects
                .get(plane)
                .copied()
                .unwrap_or_else(|| PixelRect::of_size((800, 600)));
            Some((*plane, compare_plane(pc, t, rect)))
        })
        .collect();
    let c0 = est.probe.rotation_center_mm - truth.probe.rotation_center_mm;
    let axis = truth.probe.rotation_axis.into_inner();
    let s_normal = truth
        .planes
        .get(&Plane::S)
        .map(|p| p.image_to_flange.0.rotation * Vector3::z_axis());
    let in_s = |v: &Unit<Vector3<f64>>| match s_normal {
        Some(n) => Unit::new_normalize(v.into_inner() - n.into_inner() * v.dot(&n)),
        None => *v,
    };
    let t_normal = truth
        .planes
        .get(&Plane::T)
        .map(|p| p.image_to_flange.0.rotation * Vector3::z_axis());
    let tilt = t_normal.map_or(0.0, |tn| {
        let c = truth.probe.rotation_axis.dot(&tn).abs().clamp(0.0, 1.0);
        c.acos().to_degrees()
    });
    TruthComparison {
        tip_mm: (est.needle.tip_mm - truth.needle.tip_mm).norm(),
        needle_direction_deg: angle_deg(&est.needle.direction, &truth.needle.direction),
        needle_at_55_mm: (est.needle.tip_in_flange(NEEDLE_CHECK_MM)
            - truth.needle.tip_in_flange(NEEDLE_CHECK_MM))
        .norm(),
        planes,
        probe_direction_deg: angle_deg(
            &est.probe.translation_direction,
            &truth.probe.translation_direction,
        ),
        probe_direction_in_s_plane_deg: angle_deg(
            &in_s(&est.probe.translation_direction),
            &in_s(&truth.probe.translation_direction),
        ),
        rotation_axis_deg: angle_deg(&est.probe.rotation_axis, &truth.probe.rotation_axis),
        true_axis_tilt_from_t_normal_deg: tilt,
        rotation_center_mm: (c0 - axis * c0.dot(&axis)).norm(),
    }
}

/// Reads a `truth.json` (calibration/1 schema).
pub fn load_truth(path: &Path) -> Result<Calibration, PipelineError> {
    let text = std::fs::read_to_string(path).map_err(|e| PipelineError::io(path, "read", e))?;
    let json: CalibrationJson = serde_json::from_str(&text).map_err(|e| PipelineError::Csv {
        path: path.to_path_buf(),
        line: Some(e.line()),
        message: format!("not a calibration/1 document: {e}"),
    })?;
    Calibration::from_json(&json).map_err(|e| PipelineError::Csv {
        path: path.to_path_buf(),
        line: None,
        message: e.to_string(),
    })
}

/// The origin of a plane frame in `L` (mm), for summaries.
pub fn plane_origin_mm(pc: &PlaneCalibration) -> Point3<f64> {
    pc.image_to_flange.0 * Point3::origin()
}
