//! Detector biases estimated with the calibration and taken out of the detections.
//!
//! A detector's pixel is not always where the needle's axis is, in a way no single image shows
//! but the calibration does:
//!
//! - **S tip offset** (along the needle): the echo of a bevelled tip fades out before the tip
//!   (less metal toward the point), and the point spread function blurs its end, so the S
//!   detection lies short of the true tip by a constant of needle and scanner, `b` mm along
//!   the needle's direction in the image. Every S stage images the needle pointing about the
//!   same way, so everywhere but in probe-init the offset looks like a shift of the S plane;
//!   probe-init images the calibrated tip at many needle directions, and there a wrong `b`
//!   leaves residuals a rigid registration cannot absorb.
//! - **T elevation beam** (see [`crate::elevation`]): a tilted needle with its tip in the plane
//!   echoes from the shaft behind the tip.
//! - **T radial offset**: a spot centred off the axis along the beam (the wall echo, the PSF's
//!   axial tail), `r` mm away from the fan's apex (along `+v` where `session.toml` gives no
//!   `apex_px`); the crossings of probe-init lie at many beam angles, so a wrong `r` leaves
//!   residuals there too.
//!
//! A first, plain calibration gives every frame's needle direction in its plane. Each bias is
//! the value that minimises its probe-init registration's RMS on the first calibration's
//! inliers (fitted without rejection, so that the objective is smooth), with a 1-sigma from
//! the objective's curvature; it is used only when it lowers that RMS by at least
//! [`MIN_RMS_GAIN`] with an F statistic of at least [`MIN_OFFSET_F_STATISTIC`] (one added
//! parameter; the beam's sigma: [`MIN_F_STATISTIC`]). For the S tip offset the objective is
//! the residuals' component across the needle (where the echo ends along the needle scatters by
//! pixels from frame to frame; across it a line fit of the shaft is sharp). The detections of every stage are then shifted back by the biases used and the
//! session is calibrated again; if that calibration fails, the uncorrected one is kept (with a
//! warning). `tracks.csv` keeps the detector's pixels; the stages' observations (`uv`) are the
//! corrected ones. Labels are never corrected (they mark the axis itself).

use std::collections::HashMap;

use nalgebra::Vector3;
use serde::Serialize;
use truscal_geometry::calibration::{Calibration, PlaneCalibration};
use truscal_geometry::elevation::echo_offset_mm;
use truscal_geometry::kinematics::base_to_plane;
use truscal_geometry::{Plane, RegistrationOptions};

use crate::calibrate::{
    calibrate_tracks, run_probe_init, CalibrateError, CalibrateOptions, CalibrationRun, StageResult,
};
use crate::elevation::ElevationBeam;
use crate::error::Warning;
use crate::session::{PoseRow, Session};
use crate::tracks::{TrackPoint, Tracks};

/// Smallest relative decrease of a probe-init registration's RMS for an estimated bias to be
/// used (below it the data do not show the effect).
pub const MIN_RMS_GAIN: f64 = 0.05;

/// Smallest F statistic (one added parameter against the rigid registration's residual
/// variance) for an estimated bias to be used: well beyond chance (the 0.1 % point of F(1, n)
/// for the usual 20-60 frames is about 11-13).
pub const MIN_F_STATISTIC: f64 = 15.0;

/// Smallest F statistic for an estimated detector offset to be used: 9, the square of 3
/// standard errors (p about 0.005 for the 20-30 frames of a probe-init stage). Lower than the
/// elevation beam's [`MIN_F_STATISTIC`]: a bevelled tip and a blurred echo end are expected in
/// every needle and scanner, so the offset needs less evidence than a beam model would.
pub const MIN_OFFSET_F_STATISTIC: f64 = 9.0;

/// The range searched for the S tip offset, mm (positive: the echo ends short of the tip).
pub const S_TIP_OFFSET_RANGE_MM: (f64, f64) = (-2.0, 3.0);

/// The range searched for the T radial offset, mm (positive: the spot lies further from the
/// apex than the axis).
pub const T_RADIAL_OFFSET_RANGE_MM: (f64, f64) = (-1.5, 1.5);

/// Shifts smaller than this (pixels) are not counted as corrections.
const COUNTED_SHIFT_PX: f64 = 0.01;

/// Smallest in-plane part of the needle's unit direction for an S offset along it: a needle
/// steeper than 60 degrees to the S plane has no direction in the image to speak of.
const MIN_IN_PLANE: f64 = 0.5;

/// How one detector offset is taken out of the detections.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub enum DetectorOffset {
    /// Not corrected (e.g. for true or hand-placed labels).
    Off,
    /// Known, mm.
    Mm(f64),
    /// Estimated from its probe-init registration (the default).
    #[default]
    Estimate,
}

/// Which detector offset a report is about.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum OffsetKind {
    /// S detections along the needle (positive: short of the tip).
    STipAlongNeedle,
    /// T detections away from the fan's apex (positive: beyond the axis).
    TRadial,
}

impl OffsetKind {
    /// The plane the offset is in.
    pub fn plane(self) -> Plane {
        match self {
            OffsetKind::STipAlongNeedle => Plane::S,
            OffsetKind::TRadial => Plane::T,
        }
    }

    /// Words for summaries: `S tip offset along the needle`.
    pub fn label(self) -> &'static str {
        match self {
            OffsetKind::STipAlongNeedle => "S tip offset along the needle",
            OffsetKind::TRadial => "T radial offset (away from the apex)",
        }
    }

    fn range(self) -> (f64, f64) {
        match self {
            OffsetKind::STipAlongNeedle => S_TIP_OFFSET_RANGE_MM,
            OffsetKind::TRadial => T_RADIAL_OFFSET_RANGE_MM,
        }
    }
}

/// What the estimate of one detector offset found and did (in `calibration.json` under
/// `detector_offsets`).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct OffsetReport {
    /// Which offset.
    pub kind: OffsetKind,
    /// The offset used (or found, when not applied), mm.
    pub offset_mm: f64,
    /// Its 1-sigma from the curvature of the registration's sum of squares, mm (NaN when
    /// given or flat).
    pub sigma_mm: f64,
    /// Estimated from the data (not given).
    pub estimated: bool,
    /// The estimate reached an end of the searched range.
    pub at_bound: bool,
    /// The corrected tracks were used for the calibration.
    pub applied: bool,
    /// Why not, when not applied.
    pub reason: Option<String>,
    /// Detections shifted (or that would be) by more than 0.01 px, over every stage.
    pub points: usize,
    /// Median of those shifts, pixels.
    pub median_shift_px: f64,
    /// RMS of the probe-init registration of the plane on the first calibration's inliers,
    /// fitted without outlier rejection (the estimate's objective), without and with the
    /// offset, mm.
    pub fixed_set_rms_mm: [f64; 2],
    /// Frames in that set.
    pub fixed_set_frames: usize,
    /// F statistic of the offset's gain on that set.
    pub f_statistic: f64,
}

/// The corrections applied to the detections.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub(crate) struct Correction {
    /// S detections moved this far along the needle (toward the tip), mm.
    pub s_along_mm: f64,
    /// The T elevation beam's sigma (0: no elevation correction), mm.
    pub t_sigma_mm: f64,
    /// T detections moved this far toward the apex, mm.
    pub t_radial_mm: f64,
}

/// The context the corrections need: pose rows by (stage, frame) and the fan's apex (mm).
pub(crate) struct Geometry<'a> {
    rows: HashMap<(&'a str, i64), &'a PoseRow>,
    apex_mm: Option<(f64, f64)>,
}

impl<'a> Geometry<'a> {
    fn of(session: &'a Session, cal: &Calibration) -> Self {
        let rows = session
            .stages
            .iter()
            .flat_map(|s| s.rows.iter().map(move |r| ((s.name.as_str(), r.frame), r)))
            .collect();
        let apex_mm = match (session.config.plane(Plane::T).apex_px, cal.planes.get(&Plane::T)) {
            (Some([u, v]), Some(pc)) => Some((u * pc.spacing.sx_mm, v * pc.spacing.sy_mm)),
            _ => None,
        };
        Self { rows, apex_mm }
    }
}

/// [`crate::calibrate::calibrate`]: the detector offsets and the elevation-beam correction of
/// `opts` estimated and taken out of `tracks`, then the calibration of the corrected tracks.
pub(crate) fn calibrate_with_corrections(
    session: &Session,
    tracks: &Tracks,
    opts: &CalibrateOptions,
) -> Result<CalibrationRun, CalibrateError> {
    let has = |plane: Plane| tracks.points().iter().any(|p| p.plane == plane && p.uv.is_some());
    let mut notes = Vec::new();
    let mut wanted = |what: &str, o: DetectorOffset| match o {
        DetectorOffset::Mm(x) if !x.is_finite() => {
            notes.push(format!("{what} {x} mm is not a number: not corrected"));
            DetectorOffset::Off
        }
        o => o,
    };
    let s_offset = if has(Plane::S) {
        wanted("S tip offset", opts.s_tip_offset)
    } else {
        DetectorOffset::Off
    };
    let t_radial = if has(Plane::T) {
        wanted("T radial offset", opts.t_radial_offset)
    } else {
        DetectorOffset::Off
    };
    let sigma = match opts.elevation {
        _ if !has(Plane::T) => ElevationBeam::Off,
        ElevationBeam::SigmaMm(s) if !(s.is_finite() && s > 0.0) => {
            notes.push(format!(
                "elevation beam sigma {s} mm is not a positive number: no elevation correction"
            ));
            ElevationBeam::Off
        }
        e => e,
    };
    let nothing = |o: DetectorOffset| matches!(o, DetectorOffset::Off);
    if nothing(s_offset) && nothing(t_radial) && sigma == ElevationBeam::Off {
        let mut run = calibrate_tracks(session, tracks, opts)?;
        push_notes(&mut run, session, notes);
        return Ok(run);
    }
    // a first, plain sequential calibration gives the needle's directions in the planes
    let quick = CalibrateOptions {
        joint: None,
        cross_validate: false,
        ..opts.clone()
    };
    let first = calibrate_tracks(session, tracks, &quick)?;
    let cal = &first.sequential;
    let geo = Geometry::of(session, cal);
    let plain = CalibrateOptions {
        registration: RegistrationOptions {
            max_rejection_rounds: 0,
            ..quick.registration
        },
        ..quick.clone()
    };
    // the objectives: the probe-init registration of the first calibration's inliers
    let rms = |plane: Plane, fixed: &Tracks, c: &Correction| -> f64 {
        let corrected = corrected_tracks(fixed, &geo, cal, c).0;
        run_probe_init(
            session,
            &corrected,
            plane,
            &cal.needle.tip_mm,
            &plain,
            &mut Vec::new(),
        )
        .map_or(f64::INFINITY, |(_, r)| r.rms_mm)
    };
    let mut corr = Correction::default();
    let mut offsets = Vec::new();
    if !nothing(s_offset) {
        let (fixed, n) = fixed_probe_init(&first, tracks, Plane::S);
        // The residuals across the needle: where the echo of a tip ends along the needle
        // scatters by pixels from frame to frame, across it a line fit of the shaft is sharp,
        // and the offset shows there (as b sin of each frame's needle direction against the
        // mean one).
        let f = |b: f64| {
            let c = Correction {
                s_along_mm: b,
                ..Correction::default()
            };
            let corrected = corrected_tracks(&fixed, &geo, cal, &c).0;
            run_probe_init(
                session,
                &corrected,
                Plane::S,
                &cal.needle.tip_mm,
                &plain,
                &mut Vec::new(),
            )
            .map_or(f64::INFINITY, |(pc, r)| across_needle_rms(&r, &pc, &geo, cal))
        };
        // one residual per frame; the rigid fit takes about 3 of them (the shift across the
        // needle, the turn about the plane's normal, the tilt) and the offset one
        let dof = n.saturating_sub(4);
        let report = estimate(OffsetKind::STipAlongNeedle, s_offset, &f, (n, dof), &mut notes);
        if report.applied {
            corr.s_along_mm = report.offset_mm;
        }
        offsets.push(report);
    }
    let (fixed_t, n_t) = fixed_probe_init(&first, tracks, Plane::T);
    let elevation = (sigma != ElevationBeam::Off).then(|| {
        let f = |s: f64| {
            rms(
                Plane::T,
                &fixed_t,
                &Correction {
                    t_sigma_mm: s,
                    ..Correction::default()
                },
            )
        };
        let report = crate::elevation::estimate_sigma(sigma, &f, n_t, &mut notes);
        if report.applied {
            corr.t_sigma_mm = report.sigma_mm;
        }
        report
    });
    if !nothing(t_radial) && geo.apex_mm.is_none() {
        // without the fan's apex the radial direction is taken as +v everywhere: a constant
        // shift, the same as a shift of the T plane, which the data cannot tell apart
        offsets.push(OffsetReport {
            kind: OffsetKind::TRadial,
            offset_mm: 0.0,
            sigma_mm: f64::NAN,
            estimated: false,
            at_bound: false,
            applied: false,
            reason: Some("session.toml gives no apex_px for T: a radial offset cannot be told from a shift of the T plane".into()),
            points: 0,
            median_shift_px: 0.0,
            fixed_set_rms_mm: [f64::NAN; 2],
            fixed_set_frames: n_t,
            f_statistic: f64::NAN,
        });
    } else if !nothing(t_radial) {
        let f = |r: f64| {
            rms(
                Plane::T,
                &fixed_t,
                &Correction {
                    t_radial_mm: r,
                    ..corr
                },
            )
        };
        let dof = registration_dof(n_t);
        let report = estimate(OffsetKind::TRadial, t_radial, &f, (n_t, dof), &mut notes);
        if report.applied {
            corr.t_radial_mm = report.offset_mm;
        }
        offsets.push(report);
    }
    let (corrected, shifts) = corrected_tracks(tracks, &geo, cal, &corr);
    // how many detections each correction moves (or would)
    let counted = |c: &Correction, plane: Plane| -> Vec<f64> {
        let mut v: Vec<f64> = corrected_tracks(tracks, &geo, cal, c)
            .1
            .into_iter()
            .filter(|(p, d)| *p == plane && *d > COUNTED_SHIFT_PX)
            .map(|(_, d)| d)
            .collect();
        v.sort_by(f64::total_cmp);
        v
    };
    for r in &mut offsets {
        let one = match r.kind {
            OffsetKind::STipAlongNeedle => Correction {
                s_along_mm: r.offset_mm,
                ..Correction::default()
            },
            OffsetKind::TRadial => Correction {
                t_radial_mm: r.offset_mm,
                ..Correction::default()
            },
        };
        let v = counted(&one, r.kind.plane());
        r.points = v.len();
        r.median_shift_px = v.get(v.len() / 2).copied().unwrap_or(0.0);
    }
    let elevation = elevation.map(|mut e| {
        let v = counted(
            &Correction {
                t_sigma_mm: e.sigma_mm,
                ..Correction::default()
            },
            Plane::T,
        );
        e.points = v.len();
        e.median_shift_px = v.get(v.len() / 2).copied().unwrap_or(0.0);
        e.max_shift_px = v.last().copied().unwrap_or(0.0);
        e
    });
    let any = shifts.iter().any(|(_, d)| *d > COUNTED_SHIFT_PX);
    let mut run = if any {
        match calibrate_tracks(session, &corrected, opts) {
            Ok(run) => run,
            Err(e) => {
                let why = format!("the calibration of the corrected tracks failed: {e}");
                notes.push(format!("no detector corrections: {why}"));
                let mut elevation = elevation.clone();
                for r in offsets.iter_mut().filter(|r| r.applied) {
                    r.applied = false;
                    r.reason = Some(why.clone());
                }
                if let Some(e) = elevation.as_mut().filter(|e| e.applied) {
                    e.applied = false;
                    e.reason = Some(why.clone());
                }
                let mut run = calibrate_tracks(session, tracks, opts)?;
                run.elevation = elevation;
                run.detector_offsets = offsets;
                push_notes(&mut run, session, notes);
                return Ok(run);
            }
        }
    } else {
        calibrate_tracks(session, tracks, opts)?
    };
    run.elevation = elevation;
    run.detector_offsets = offsets;
    push_notes(&mut run, session, notes);
    Ok(run)
}

fn push_notes(run: &mut CalibrationRun, session: &Session, notes: Vec<String>) {
    for n in notes {
        run.warnings.push(Warning::new(&session.root, None, n));
    }
}

/// The RMS (mm) over the inliers of a probe-init/S registration `stage` (solved as `pc`) of
/// the residuals' component across the needle in the image (the needle's direction from `cal`).
fn across_needle_rms(
    stage: &StageResult,
    pc: &PlaneCalibration,
    geo: &Geometry<'_>,
    cal: &Calibration,
) -> f64 {
    let folder = stage.name.split('/').next().unwrap_or(&stage.name);
    let mut sum = 0.0;
    let mut n = 0usize;
    for o in stage.observations.iter().filter(|o| o.inlier) {
        let (Some((u, v)), Some(row)) = (o.uv, geo.rows.get(&(folder, o.frame))) else {
            continue;
        };
        let Some((d, _)) = needle_in_plane(row, cal, Plane::S) else {
            continue;
        };
        let len = d.x.hypot(d.y);
        if len < MIN_IN_PLANE {
            continue;
        }
        let tip = pc
            .image_to_flange
            .0
            .inverse_transform_point(&nalgebra::Point3::from(o.point_mm));
        let seen = pc.spacing.pixel_to_plane_mm(u, v);
        let r = tip - seen;
        let across = (-r.x * d.y + r.y * d.x) / len;
        sum += across * across;
        n += 1;
    }
    if n == 0 {
        f64::INFINITY
    } else {
        (sum / n as f64).sqrt()
    }
}

/// The residual degrees of freedom of a rigid registration (6 parameters) and one more of
/// `n` frames' 3-D residuals.
pub(crate) fn registration_dof(n: usize) -> usize {
    (3 * n).saturating_sub(7).max(1)
}

/// The F statistic of a one-parameter gain from RMS `before` to `after` over `n` residuals
/// with `dof` residual degrees of freedom after the gain.
pub(crate) fn f_statistic(before: f64, after: f64, n: usize, dof: usize) -> f64 {
    let dof = dof.max(1) as f64;
    let (sse0, sse1) = (n as f64 * before * before, n as f64 * after * after);
    if sse1 > 0.0 {
        (sse0 - sse1) / (sse1 / dof)
    } else {
        0.0
    }
}

/// The estimate of one offset from its objective `rms` (the fixed set's RMS, mm, as a function
/// of the offset, mm) over `n` frames; `given` says whether it is estimated or known.
fn estimate(
    kind: OffsetKind,
    given: DetectorOffset,
    rms: &dyn Fn(f64) -> f64,
    (n, dof): (usize, usize),
    notes: &mut Vec<String>,
) -> OffsetReport {
    let (lo, hi) = kind.range();
    let before = rms(0.0);
    let (offset, estimated) = match given {
        DetectorOffset::Mm(x) => (x, false),
        _ => (minimise(rms, lo, hi), true),
    };
    let after = rms(offset);
    let f_stat = f_statistic(before, after, n, dof);
    // Var(b) = 2 s^2 / SSE''(b), s^2 = SSE / dof (Gauss-Newton on one parameter)
    let h = 0.05;
    let sse = |x: f64| n as f64 * rms(x).powi(2);
    let curvature = (sse(offset + h) - 2.0 * sse(offset) + sse(offset - h)) / (h * h);
    let sigma_mm = if estimated && curvature > 0.0 {
        (2.0 * sse(offset) / dof.max(1) as f64 / curvature).sqrt()
    } else {
        f64::NAN
    };
    let reason = if !(after.is_finite() && before.is_finite()) {
        Some(format!(
            "the probe-init/{} registration could not be evaluated",
            kind.plane()
        ))
    } else if estimated && after > (1.0 - MIN_RMS_GAIN) * before {
        Some(format!(
            "the probe-init/{} RMS drops by less than {:.0} %",
            kind.plane(),
            100.0 * MIN_RMS_GAIN
        ))
    } else if estimated && f_stat < MIN_OFFSET_F_STATISTIC {
        Some(format!(
            "the gain is not significant (F = {f_stat:.1} < {MIN_OFFSET_F_STATISTIC})"
        ))
    } else {
        None
    };
    let at_bound = estimated && (offset <= lo + 1e-3 || offset >= hi - 1e-3);
    if at_bound && reason.is_none() {
        notes.push(format!(
            "{} estimated at the end of the searched range ({offset:.2} mm): the probe-init/{} residuals are larger than such an offset explains",
            kind.label(),
            kind.plane()
        ));
    }
    if !estimated && after > before {
        notes.push(format!(
            "{} {offset} mm raises the probe-init/{} RMS ({before:.3} -> {after:.3} mm): check the value",
            kind.label(),
            kind.plane()
        ));
    }
    if let (Some(why), false) = (&reason, estimated) {
        notes.push(format!("{} not corrected: {why}", kind.label()));
    }
    OffsetReport {
        kind,
        offset_mm: offset,
        sigma_mm,
        estimated,
        at_bound,
        applied: reason.is_none(),
        reason,
        points: 0,
        median_shift_px: 0.0,
        fixed_set_rms_mm: [before, after],
        fixed_set_frames: n,
        f_statistic: f_stat,
    }
}

/// `tracks` keeping, of probe-init's points of `plane`, only the frames the first
/// calibration's probe-init registration of that plane used, and how many those are.
pub(crate) fn fixed_probe_init(first: &CalibrationRun, tracks: &Tracks, plane: Plane) -> (Tracks, usize) {
    let suffix = format!("/{plane}");
    let used: Vec<i64> = first
        .stages
        .iter()
        .filter(|s| s.name.starts_with("probe-init") && s.name.ends_with(&suffix))
        .flat_map(|s| s.observations.iter().filter(|o| o.inlier).map(|o| o.frame))
        .collect();
    let mut out = Tracks::new();
    let mut kept = 0;
    for p in tracks.points() {
        let in_set = p.plane == plane && p.stage.starts_with("probe-init");
        if in_set && used.contains(&p.frame) && p.uv.is_some() {
            kept += 1;
        }
        if !in_set || used.contains(&p.frame) {
            out.push(p.clone());
        }
    }
    (out, kept)
}

/// `tracks` with every detection moved back by the corrections `c` under `cal`, and each
/// moved point's plane and shift (pixels). Points without poses are kept as they are.
pub(crate) fn corrected_tracks(
    tracks: &Tracks,
    geo: &Geometry<'_>,
    cal: &Calibration,
    c: &Correction,
) -> (Tracks, Vec<(Plane, f64)>) {
    let mut out = Tracks::new();
    let mut shifts = Vec::new();
    for p in tracks.points() {
        let mut q: TrackPoint = p.clone();
        if let Some((u, v)) = p.uv {
            let shift = geo
                .rows
                .get(&(p.stage.as_str(), p.frame))
                .and_then(|row| shift_px(row, cal, p.plane, (u, v), geo.apex_mm, c));
            if let Some((du, dv)) = shift {
                q.uv = Some((u + du, v + dv));
                shifts.push((p.plane, du.hypot(dv)));
            }
        }
        out.push(q);
    }
    (out, shifts)
}

/// The needle's unit direction in the plane frame of `plane` at the state of `row` under
/// `cal`, and the tip's elevation there (mm).
pub(crate) fn needle_in_plane(row: &PoseRow, cal: &Calibration, plane: Plane) -> Option<(Vector3<f64>, f64)> {
    let (right, left) = (row.right?, row.left?);
    let pc = cal.planes.get(&plane)?;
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
    Some((dir_plane, elevation_mm))
}

/// The shift (pixels) that takes the detection `uv` of `plane` at the state of `row` back
/// to the needle's axis under the corrections `c`; `None` when there is nothing to shift.
fn shift_px(
    row: &PoseRow,
    cal: &Calibration,
    plane: Plane,
    (u, v): (f64, f64),
    apex_mm: Option<(f64, f64)>,
    c: &Correction,
) -> Option<(f64, f64)> {
    let pc = cal.planes.get(&plane)?;
    let (sx, sy) = (pc.spacing.sx_mm, pc.spacing.sy_mm);
    let mut shift = (0.0, 0.0);
    let mut any = false;
    match plane {
        Plane::S if c.s_along_mm != 0.0 => {
            let (d, _) = needle_in_plane(row, cal, plane)?;
            let n = d.x.hypot(d.y);
            if n >= MIN_IN_PLANE {
                shift = (c.s_along_mm * d.x / n, c.s_along_mm * d.y / n);
                any = true;
            }
        }
        Plane::T => {
            if c.t_sigma_mm > 0.0 {
                if let Some((d, e)) = needle_in_plane(row, cal, plane) {
                    if let Some(o) = echo_offset_mm(&d, e, c.t_sigma_mm) {
                        shift = (-o.x, -o.y);
                        any = true;
                    }
                }
            }
            if c.t_radial_mm != 0.0 {
                let (x, y) = (u * sx, v * sy);
                let (ex, ey) = match apex_mm {
                    Some((ax, ay)) => {
                        let (dx, dy) = (x - ax, y - ay);
                        let n = dx.hypot(dy);
                        if n > 0.0 {
                            (dx / n, dy / n)
                        } else {
                            (0.0, 1.0)
                        }
                    }
                    None => (0.0, 1.0),
                };
                shift = (shift.0 - c.t_radial_mm * ex, shift.1 - c.t_radial_mm * ey);
                any = true;
            }
        }
        Plane::S => {}
    }
    any.then_some((shift.0 / sx, shift.1 / sy))
}

/// The minimiser of `f` on `[lo, hi]`: the best of a 0.25-step grid, then a golden-section
/// search within one step of it.
pub(crate) fn minimise(f: &dyn Fn(f64) -> f64, lo: f64, hi: f64) -> f64 {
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
        let f = |x: f64| (x + 0.61).powi(2) + 0.2;
        assert!((minimise(&f, -2.0, 3.0) + 0.61).abs() < 1e-3);
        // at the bound
        let g = |x: f64| x;
        assert!(minimise(&g, 0.0, 3.0) < 1e-3);
    }

    /// The F statistic of no gain is 0, of a large gain large.
    #[test]
    fn f_statistic_grows_with_the_gain() {
        assert_eq!(f_statistic(0.2, 0.2, 30, registration_dof(30)), 0.0);
        let f = f_statistic(0.2, 0.1, 30, registration_dof(30));
        // (0.04 - 0.01) / (0.01 / 83)
        assert!((f - 0.03 / (0.01 / 83.0)).abs() < 1e-9, "{f}");
    }
}
