//! Elevation-beam correction of T-plane detections.
//!
//! A needle crossing the transverse plane at a tilt echoes from the part of its shaft inside the
//! elevation beam; with the tip in the plane (probe-init) that part lies behind the tip, and the
//! echo's centre sits toward the shaft by about `sqrt(2/pi) sigma tan(tilt)` (see
//! [`truscal_geometry::elevation`]): on simulated sessions about 1.5 px at 0.12 mm/px, the main
//! part of the probe-init/T registration residual. No single image shows the tilt, but a first
//! calibration does: it gives, for every T frame, the needle's direction and the tip's elevation
//! in the plane frame. So the run calibrates once, shifts each T detection back by its predicted
//! offset (pixels), and calibrates again from the corrected tracks.
//!
//! The beam's standard deviation `sigma` is the probe's (given with `--elevation-sigma-mm`), or
//! estimated as the value that minimises the probe-init/T registration RMS: the offsets point
//! along each pose's tilt, which varies from pose to pose, so a wrong `sigma` leaves residuals a
//! rigid registration cannot absorb. The estimate is used only when it lowers that RMS by at
//! least [`MIN_RMS_GAIN`]; tracks.csv keeps the detector's pixels.

use std::collections::HashMap;

use serde::Serialize;
use truscal_geometry::calibration::Calibration;
use truscal_geometry::elevation::echo_offset_mm;
use truscal_geometry::kinematics::base_to_plane;
use truscal_geometry::Plane;

use crate::calibrate::{calibrate_tracks, run_probe_init, CalibrateError, CalibrateOptions, CalibrationRun};
use crate::session::{PoseRow, Session};
use crate::tracks::{TrackPoint, Tracks};

/// How T-plane detections are corrected for the elevation beam.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum ElevationBeam {
    /// No correction (e.g. for true or hand-placed labels of the axis crossing).
    Off,
    /// The beam's standard deviation is known, mm.
    SigmaMm(f64),
    /// Estimated from the probe-init/T registration (the default).
    #[default]
    Estimate,
}

/// Largest beam standard deviation searched, mm (TRUS elevation beams are 1-3 mm wide, FWHM).
pub const MAX_SIGMA_MM: f64 = 3.0;

/// Smallest relative decrease of the probe-init/T registration RMS for an estimated sigma to be
/// used (below it the data do not show the effect).
pub const MIN_RMS_GAIN: f64 = 0.05;

/// What the correction did (in `calibration.json` as `elevation_correction`).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ElevationReport {
    /// The beam's standard deviation used (or found, when not applied), mm.
    pub sigma_mm: f64,
    /// `sigma_mm` was estimated from the data (not given).
    pub estimated: bool,
    /// The corrected tracks were used for the calibration.
    pub applied: bool,
    /// T-plane detections shifted.
    pub points: usize,
    /// Median and largest shift, pixels.
    pub median_shift_px: f64,
    pub max_shift_px: f64,
    /// probe-init/T registration RMS before and after the correction, mm.
    pub probe_init_t_rms_mm: [f64; 2],
}

/// [`crate::calibrate::calibrate`] with the elevation-beam correction of `opts.elevation`.
pub(crate) fn calibrate_with_elevation(
    session: &Session,
    tracks: &Tracks,
    opts: &CalibrateOptions,
) -> Result<CalibrationRun, CalibrateError> {
    let has_t = tracks
        .points()
        .iter()
        .any(|p| p.plane == Plane::T && p.uv.is_some());
    if opts.elevation == ElevationBeam::Off || !has_t {
        return calibrate_tracks(session, tracks, opts);
    }
    // a first, plain sequential calibration gives the tilts and elevations
    let quick = CalibrateOptions {
        joint: None,
        cross_validate: false,
        ..opts.clone()
    };
    let first = calibrate_tracks(session, tracks, &quick)?;
    let cal = &first.sequential;
    let rows = pose_rows(session);
    let rms = |sigma: f64| -> f64 {
        let corrected = corrected_tracks(tracks, &rows, cal, sigma).0;
        run_probe_init(
            session,
            &corrected,
            Plane::T,
            &cal.needle.tip_mm,
            &quick,
            &mut Vec::new(),
        )
        .map_or(f64::INFINITY, |(_, r)| r.rms_mm)
    };
    let before = rms(0.0);
    let (sigma, estimated) = match opts.elevation {
        ElevationBeam::SigmaMm(s) => (s.clamp(0.0, 10.0 * MAX_SIGMA_MM), false),
        _ => (minimise(&rms, 0.0, MAX_SIGMA_MM), true),
    };
    let after = rms(sigma);
    let (corrected, shifts) = corrected_tracks(tracks, &rows, cal, sigma);
    let applied = sigma > 0.0 && (!estimated || after <= (1.0 - MIN_RMS_GAIN) * before);
    let mut sorted = shifts.clone();
    sorted.sort_by(f64::total_cmp);
    let report = ElevationReport {
        sigma_mm: sigma,
        estimated,
        applied,
        points: shifts.len(),
        median_shift_px: sorted.get(sorted.len() / 2).copied().unwrap_or(0.0),
        max_shift_px: sorted.last().copied().unwrap_or(0.0),
        probe_init_t_rms_mm: [before, after],
    };
    let mut run = calibrate_tracks(session, if applied { &corrected } else { tracks }, opts)?;
    run.elevation = Some(report);
    Ok(run)
}

/// Pose rows by (stage, frame).
fn pose_rows(session: &Session) -> HashMap<(&str, i64), &PoseRow> {
    session
        .stages
        .iter()
        .flat_map(|s| s.rows.iter().map(move |r| ((s.name.as_str(), r.frame), r)))
        .collect()
}

/// `tracks` with every T-plane detection moved back by its predicted echo offset under `cal`
/// with a beam of `sigma_mm`, and the shifts made (pixels). Points without poses, or whose
/// needle lies nearly in the plane, are kept as they are.
fn corrected_tracks(
    tracks: &Tracks,
    rows: &HashMap<(&str, i64), &PoseRow>,
    cal: &Calibration,
    sigma_mm: f64,
) -> (Tracks, Vec<f64>) {
    let mut out = Tracks::new();
    let mut shifts = Vec::new();
    for p in tracks.points() {
        let mut q: TrackPoint = p.clone();
        if let (Plane::T, Some((u, v))) = (p.plane, p.uv) {
            if let Some((du, dv)) = rows
                .get(&(p.stage.as_str(), p.frame))
                .and_then(|row| offset_px(row, cal, sigma_mm))
            {
                q.uv = Some((u - du, v - dv));
                shifts.push(du.hypot(dv));
            }
        }
        out.push(q);
    }
    (out, shifts)
}

/// The predicted echo offset (pixels) of the T-plane frame of `row` under `cal`.
fn offset_px(row: &PoseRow, cal: &Calibration, sigma_mm: f64) -> Option<(f64, f64)> {
    let (right, left) = (row.right?, row.left?);
    let pc = cal.planes.get(&Plane::T)?;
    let m = row.motors.state();
    let img = cal
        .probe
        .image_to_flange(&pc.image_to_flange, m.probe_mm, m.probe_deg);
    let tip = cal.needle.tip_in_base(&right, m.needle_mm);
    let elevation_mm = base_to_plane(&left, &cal.probe, &pc.image_to_flange, &m, &tip).z;
    let dir_base = right.0.transform_vector(&cal.needle.direction);
    let dir_plane = img
        .0
        .inverse_transform_vector(&left.0.inverse_transform_vector(&dir_base));
    let o = echo_offset_mm(&dir_plane, elevation_mm, sigma_mm)?;
    Some((o.x / pc.spacing.sx_mm, o.y / pc.spacing.sy_mm))
}

/// The minimiser of `f` on `[lo, hi]`: the best of a 0.25-step grid, then a golden-section
/// search within one step of it.
fn minimise(f: &dyn Fn(f64) -> f64, lo: f64, hi: f64) -> f64 {
    let step = 0.25;
    let n = ((hi - lo) / step).round() as usize;
    let best = (0..=n)
        .map(|i| lo + i as f64 * step)
        .map(|x| (x, f(x)))
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map_or(lo, |(x, _)| x);
    let (mut a, mut b) = ((best - step).max(lo), (best + step).min(hi));
    let g = 0.5 * (5f64.sqrt() - 1.0);
    let (mut c, mut d) = (b - g * (b - a), a + g * (b - a));
    let (mut fc, mut fd) = (f(c), f(d));
    for _ in 0..20 {
        if fc < fd {
            (b, d, fd) = (d, c, fc);
            c = b - g * (b - a);
            fc = f(c);
        } else {
            (a, c, fc) = (c, d, fd);
            d = a + g * (b - a);
            fd = f(d);
        }
    }
    let x = 0.5 * (a + b);
    if f(best) < f(x) {
        best
    } else {
        x
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn minimise_finds_the_bottom_of_a_valley() {
        let f = |x: f64| (x - 1.37).powi(2) + 0.2;
        assert!((minimise(&f, 0.0, 3.0) - 1.37).abs() < 1e-3);
        // at the bound
        let g = |x: f64| x;
        assert!(minimise(&g, 0.0, 3.0) < 1e-3);
    }
}
