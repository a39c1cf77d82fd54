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
//! RMS by at least [`MIN_RMS_GAIN`] with an F statistic of at least [`MIN_F_STATISTIC`]. The
//! run itself (the first calibration, the shifts, the second calibration) is
//! [`crate::corrections`]'s, with the detector offsets estimated the same way.

use serde::Serialize;

use crate::corrections::{f_statistic, minimise, registration_dof};
pub use crate::corrections::{MIN_F_STATISTIC, MIN_RMS_GAIN};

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

/// The estimate of the beam's sigma from its objective `rms` (the probe-init/T fixed set's
/// RMS, mm, as a function of sigma, mm) over `n` frames, as `beam` asks (not
/// [`ElevationBeam::Off`]); notes for the warnings go to `notes`. The shift counts are left
/// at 0 for the caller to fill in.
pub(crate) fn estimate_sigma(
    beam: ElevationBeam,
    rms: &dyn Fn(f64) -> f64,
    n: usize,
    notes: &mut Vec<String>,
) -> ElevationReport {
    let sigma_given = match beam {
        ElevationBeam::SigmaMm(s) => Some(s),
        _ => None,
    };
    let before = rms(0.0);
    let sigma = sigma_given.unwrap_or_else(|| minimise(rms, 0.0, MAX_SIGMA_MM));
    let after = rms(sigma);
    let f_statistic = f_statistic(before, after, n, registration_dof(n));
    let reason = if !(after.is_finite() && before.is_finite()) {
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
    let report = ElevationReport {
        sigma_mm: sigma,
        estimated: sigma_given.is_none(),
        at_bound: sigma_given.is_none() && sigma >= MAX_SIGMA_MM - 1e-3,
        applied: reason.is_none(),
        reason,
        points: 0,
        median_shift_px: 0.0,
        max_shift_px: 0.0,
        fixed_set_rms_mm: [before, after],
        fixed_set_frames: n,
        f_statistic,
    };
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
    // an estimate the data do not support is normal; a given sigma left unused is not
    if let (Some(why), Some(_)) = (&report.reason, sigma_given) {
        notes.push(format!("no elevation correction: {why}"));
    }
    report
}
