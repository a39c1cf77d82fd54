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
//! estimated as the value that minimises the probe-init/T registration RMS (on the first
//! calibration's inliers, fitted without rejection so that the objective is smooth): the offsets
//! point along each pose's tilt, which varies from pose to pose, so a wrong `sigma` leaves
//! residuals a rigid registration cannot absorb. The estimate is used only when it lowers that
//! RMS by at least [`MIN_RMS_GAIN`] with an F statistic of at least [`MIN_F_STATISTIC`], and
//! not at all when the first calibration has a stage over its limit; if the corrected
//! calibration fails, the uncorrected one is kept (with a warning). tracks.csv keeps the
//! detector's pixels; the stages' observations (`uv`) are the corrected ones.

use std::collections::HashMap;

use serde::Serialize;
use truscal_geometry::calibration::Calibration;
use truscal_geometry::elevation::echo_offset_mm;
use truscal_geometry::kinematics::base_to_plane;
use truscal_geometry::{Plane, RegistrationOptions};

use crate::calibrate::{calibrate_tracks, run_probe_init, CalibrateError, CalibrateOptions, CalibrationRun};
use crate::error::Warning;
use crate::session::{PoseRow, Session};
use crate::tracks::{TrackPoint, Tracks};

/// How T-plane detections are corrected for the elevation beam.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub enum ElevationBeam {
    /// No correction (e.g. for true or hand-placed labels of the axis crossing).
    Off,
    /// The beam's standard deviation is known, mm.
    SigmaMm(f64),
    /// Estimated from the probe-init/T registration (the default).
    #[default]
    Estimate,
}

/// Largest beam standard deviation searched, mm (a TRUS elevation beam is a few mm wide at
/// most, FWHM = 2.355 sigma).
pub const MAX_SIGMA_MM: f64 = 3.0;

/// Smallest relative decrease of the probe-init/T registration RMS for an estimated sigma to be
/// used (below it the data do not show the effect).
pub const MIN_RMS_GAIN: f64 = 0.05;

/// Smallest F statistic (one added parameter against the rigid registration's residual
/// variance) for an estimated sigma to be used: well beyond chance (the 0.1 % point of F(1, n)
/// for the usual 20-60 frames is about 11-13).
pub const MIN_F_STATISTIC: f64 = 15.0;

/// Shifts smaller than this (pixels) are not counted as corrections.
const COUNTED_SHIFT_PX: f64 = 0.01;

/// What the correction did (in `calibration.json` as `elevation_correction`).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ElevationReport {
    /// The beam's standard deviation used (or found, when not applied), mm.
    pub sigma_mm: f64,
    /// `sigma_mm` was estimated from the data (not given).
    pub estimated: bool,
    /// The estimate reached the end of the searched range ([`MAX_SIGMA_MM`]).
    pub at_bound: bool,
    /// The corrected tracks were used for the calibration.
    pub applied: bool,
    /// Why not, when not applied.
    pub reason: Option<String>,
    /// T-plane detections shifted (or that would be) by more than 0.01 px.
    pub points: usize,
    /// Median and largest of those shifts, pixels.
    pub median_shift_px: f64,
    pub max_shift_px: f64,
    /// RMS of the probe-init/T registration on the first calibration's inliers, fitted without
    /// outlier rejection (the estimate's objective), before and after the correction, mm.
    pub fixed_set_rms_mm: [f64; 2],
    /// Frames in that set.
    pub fixed_set_frames: usize,
    /// F statistic of the correction's gain on that set.
    pub f_statistic: f64,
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
    let sigma_given = match opts.elevation {
        ElevationBeam::Off => return calibrate_tracks(session, tracks, opts),
        _ if !has_t => return calibrate_tracks(session, tracks, opts),
        ElevationBeam::SigmaMm(s) if !(s.is_finite() && s > 0.0) => {
            let mut run = calibrate_tracks(session, tracks, opts)?;
            run.warnings.push(Warning::new(
                &session.root,
                None,
                format!("elevation beam sigma {s} mm is not a positive number: no elevation correction"),
            ));
            return Ok(run);
        }
        ElevationBeam::SigmaMm(s) => Some(s),
        ElevationBeam::Estimate => None,
    };
    // a first, plain sequential calibration gives the tilts and elevations
    let quick = CalibrateOptions {
        joint: None,
        cross_validate: false,
        ..opts.clone()
    };
    let first = calibrate_tracks(session, tracks, &quick)?;
    let cal = &first.sequential;
    let rows = pose_rows(session);
    // The objective: the probe-init/T registration of the first calibration's inliers, without
    // outlier rejection (a rejection that flips with sigma would make it jump).
    let (fixed, n_fixed) = fixed_probe_init_t(&first, tracks);
    let plain = CalibrateOptions {
        registration: RegistrationOptions {
            max_rejection_rounds: 0,
            ..quick.registration
        },
        ..quick.clone()
    };
    let rms = |sigma: f64| -> f64 {
        let corrected = corrected_tracks(&fixed, &rows, cal, sigma).0;
        run_probe_init(
            session,
            &corrected,
            Plane::T,
            &cal.needle.tip_mm,
            &plain,
            &mut Vec::new(),
        )
        .map_or(f64::INFINITY, |(_, r)| r.rms_mm)
    };
    let before = rms(0.0);
    let sigma = sigma_given.unwrap_or_else(|| minimise(&rms, 0.0, MAX_SIGMA_MM));
    let after = rms(sigma);
    // residuals are 3-D: 3 n components, 6 rigid parameters, 1 more for sigma
    let dof = (3 * n_fixed).saturating_sub(7).max(1) as f64;
    let (sse0, sse1) = (n_fixed as f64 * before * before, n_fixed as f64 * after * after);
    let f_statistic = if sse1 > 0.0 {
        (sse0 - sse1) / (sse1 / dof)
    } else {
        0.0
    };
    let (corrected, shifts) = corrected_tracks(tracks, &rows, cal, sigma);
    let poor = first
        .stages
        .iter()
        .find(|st| st.rms_mm.is_nan() || st.rms_mm > opts.limits.for_stage(&st.name));
    let reason = if let Some(st) = poor {
        Some(format!(
            "the first calibration's {} RMS {:.3} mm is over its limit: its tilts are not trusted",
            st.name, st.rms_mm
        ))
    } else if !(after.is_finite() && before.is_finite()) {
        Some("the probe-init/T registration could not be evaluated".to_string())
    } else if sigma_given.is_none() && after > (1.0 - MIN_RMS_GAIN) * before {
        Some(format!(
            "the probe-init/T RMS drops by less than {:.0} %",
            100.0 * MIN_RMS_GAIN
        ))
    } else if sigma_given.is_none() && f_statistic < MIN_F_STATISTIC {
        Some(format!(
            "the gain is not significant (F = {f_statistic:.1} < {MIN_F_STATISTIC})"
        ))
    } else {
        None
    };
    let mut counted: Vec<f64> = shifts.into_iter().filter(|&d| d > COUNTED_SHIFT_PX).collect();
    counted.sort_by(f64::total_cmp);
    let mut report = ElevationReport {
        sigma_mm: sigma,
        estimated: sigma_given.is_none(),
        at_bound: sigma_given.is_none() && sigma >= MAX_SIGMA_MM - 1e-3,
        applied: reason.is_none(),
        reason,
        points: counted.len(),
        median_shift_px: counted.get(counted.len() / 2).copied().unwrap_or(0.0),
        max_shift_px: counted.last().copied().unwrap_or(0.0),
        fixed_set_rms_mm: [before, after],
        fixed_set_frames: n_fixed,
        f_statistic,
    };
    let mut notes = Vec::new();
    if report.at_bound {
        notes.push(format!(
            "elevation beam sigma estimated at the search bound {MAX_SIGMA_MM} mm: the T-plane residuals are larger than a beam explains"
        ));
    }
    if sigma_given.is_some() && after > before {
        notes.push(format!(
            "elevation beam sigma {sigma} mm raises the probe-init/T RMS ({before:.3} -> {after:.3} mm): check the value"
        ));
    }
    let mut run = if report.applied {
        match calibrate_tracks(session, &corrected, opts) {
            Ok(run) => run,
            Err(e) => {
                let why = format!("the calibration of the corrected tracks failed: {e}");
                notes.push(format!("no elevation correction: {why}"));
                report.applied = false;
                report.reason = Some(why);
                calibrate_tracks(session, tracks, opts)?
            }
        }
    } else {
        // an estimate the data do not support is normal; a given sigma left unused is not
        if let (Some(why), Some(_)) = (&report.reason, sigma_given) {
            notes.push(format!("no elevation correction: {why}"));
        }
        calibrate_tracks(session, tracks, opts)?
    };
    for n in notes {
        run.warnings.push(Warning::new(&session.root, None, n));
    }
    run.elevation = Some(report);
    Ok(run)
}

/// `tracks` keeping, of probe-init's T-plane points, only the frames the first calibration's
/// probe-init/T registration used, and how many those are.
fn fixed_probe_init_t(first: &CalibrationRun, tracks: &Tracks) -> (Tracks, usize) {
    let used: Vec<i64> = first
        .stages
        .iter()
        .filter(|s| s.name.starts_with("probe-init") && s.name.ends_with("/T"))
        .flat_map(|s| s.observations.iter().filter(|o| o.inlier).map(|o| o.frame))
        .collect();
    let mut out = Tracks::new();
    let mut kept = 0;
    for p in tracks.points() {
        let probe_init_t = p.plane == Plane::T && p.stage.starts_with("probe-init");
        if probe_init_t && used.contains(&p.frame) && p.uv.is_some() {
            kept += 1;
        }
        if !probe_init_t || used.contains(&p.frame) {
            out.push(p.clone());
        }
    }
    (out, kept)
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
    let (best, f_best) = (0..=n)
        .map(|i| lo + i as f64 * step)
        .map(|x| (x, f(x)))
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .unwrap_or((lo, f64::INFINITY));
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
    if f_best < f(x) {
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
