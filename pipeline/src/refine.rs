//! Joint refinement stage: after the sequential procedures, all parameters are refined at once
//! over every calibration stage's observations (robust loss, in-plane / elevation weighting),
//! with the parameter covariance propagated to the predicted error of mapped pixels. The same
//! joint model, evaluated at the sequential solution without refining it, gives every
//! calibration (also without `--joint`) its predicted uncertainty.

use std::collections::BTreeMap;

use serde::Serialize;
use truscal_geometry::calibration::Calibration;
use truscal_geometry::joint::{refine_joint, ImagePoint, JointObservation, JointOptions, JointReport};
use truscal_geometry::uncertainty::{
    evaluate_joint, pixel_to_base_covariance_mm2, ParameterCovariance, VARIANCE_KINDS,
};
use truscal_geometry::{LeftFlangeToBase, MotorState, Plane};

use crate::calibrate::StageResult;
use crate::checks::{joint_failures, CheckFailure};
use crate::corrections::needle_in_plane;
use crate::error::Warning;
use crate::session::{Session, StageKind};
use crate::tracks::Tracks;
use crate::validation::{run_validation, ValidationResult, MAX_TIP_ELEVATION_MM};

/// Radius of the 95 % sphere of a 3D Gaussian, in units of its (isotropic) 1-sigma:
/// `sqrt(chi2_3(0.95))`.
pub const CHI3_95: f64 = 2.7955;

/// The predicted error of one pixel mapped to the base.
#[derive(Debug, Clone, Serialize)]
pub struct PixelUncertainty {
    /// The plane.
    pub plane: Plane,
    /// Where in the image (`centre`, `top-left`, ...).
    pub place: &'static str,
    /// The pixel, `(u, v)`.
    pub uv_px: (f64, f64),
    /// Whose corners `place` names: `image` (the frames' size), `roi` (`roi_px` of
    /// `session.toml`) or `tracked pixels` (from pixel (0, 0) to the largest tracked `u`, `v`,
    /// when the frames cannot be read).
    pub extent: &'static str,
    /// 1-sigma along the principal axes of the covariance, mm (largest first).
    pub sigma_mm: [f64; 3],
    /// Radius containing 95 % of the predicted error, mm (`CHI3_95` times the RMS sigma).
    pub radius95_mm: f64,
}

/// What the joint stage produced.
#[derive(Debug, Clone)]
pub struct JointOutcome {
    /// The refinement report (refined calibration, residuals before/after, solver,
    /// covariance, observability).
    pub report: JointReport,
    /// Whether the refined calibration replaced the sequential one.
    pub adopted: bool,
    /// Predicted mapping error at the centre and corners of each plane (motors at zero).
    pub uncertainty: Vec<PixelUncertainty>,
    /// Why the refined calibration was not adopted, when it was not.
    pub note: Option<String>,
    /// The system error of the refined calibration per validation state (whether adopted or
    /// not; empty when the refinement did not lower its cost).
    pub validation: Vec<ValidationResult>,
}

fn state_of<'a>(
    session: &'a Session,
    stage_name: &str,
    frame: i64,
) -> Option<(&'a crate::session::PoseRow, StageKind)> {
    let folder = stage_name.split('/').next().unwrap_or(stage_name);
    let stage = session.stage(folder)?;
    Some((stage.row(frame)?, stage.kind))
}

/// The joint observations: each calibration stage's inlier observations (pivot poses; tips in
/// S frames and in the T frames of probe-init; the needle's axis crossing in the T frames of
/// probe-rotation, or the tip where the `sequential` calibration puts it within
/// [`MAX_TIP_ELEVATION_MM`] of the plane), and the T-plane axis crossings recorded during
/// probe-translation (which pin `v_p` out of the S plane). Grouped by stage.
pub fn joint_observations(
    session: &Session,
    tracks: &Tracks,
    stages: &[StageResult],
    sequential: &Calibration,
) -> Vec<(String, JointObservation)> {
    let t_in_translation = session.stages_of(StageKind::ProbeTranslation).any(|stage| {
        stage.rows.iter().any(|r| {
            tracks
                .at_frame(&stage.name, r.frame, Plane::T)
                .any(|p| p.uv.is_some())
        })
    });
    let mut obs = Vec::new();
    for st in stages {
        for o in st.observations.iter().filter(|o| o.inlier) {
            let Some((row, kind)) = state_of(session, &st.name, o.frame) else {
                continue;
            };
            let Some(right) = row.right else { continue };
            let item = match (o.plane, o.uv, row.left) {
                (None, _, _) if kind == StageKind::Pivot => JointObservation::Pivot { right },
                (Some(plane), Some(uv_px), Some(left)) => JointObservation::Image {
                    plane,
                    right,
                    left,
                    motors: row.motors.state(),
                    uv_px,
                    // During probe-translation the tip leaves the S plane when v_p is not in
                    // it: only its in-plane projection is seen. Where T frames of the stage pin
                    // v_p out of the S plane, the S tips are taken as projections; without
                    // them their elevation term (sigma = the beam width) is what keeps v_p near
                    // the S plane, which the mechanism's design puts it in (v_p out of the S
                    // plane is otherwise unobservable and drifts). In probe-rotation the T
                    // plane shows where the needle, kept near parallel to the probe, crosses
                    // it (the paper's procedure 5; the spec's labels mark the axis crossing):
                    // the tip may lie well beyond the plane (8-12 mm in the sessions of issue
                    // #17), so the point constrains the needle's line, not its tip (the tip's
                    // unseen elevation held constant over the stage keeps n's tilt against
                    // the T normal, which those crossings barely observe, at the design's; see
                    // `ImagePoint::TrackCrossing`). Where the sequential calibration puts the
                    // tip within MAX_TIP_ELEVATION_MM of the plane (as the validation does),
                    // the tip is what is seen and its elevation is information. In
                    // needle-translation the tip advances along one track at one unknown
                    // elevation within the beam: that common elevation is not an error (only
                    // its change along the track, the needle's tilt out of the plane, is
                    // information), and counting it 20 times over made the covariance
                    // optimistic.
                    point: match kind {
                        StageKind::ProbeTranslation if t_in_translation => ImagePoint::TipProjection,
                        StageKind::NeedleTranslation => ImagePoint::TrackTip,
                        StageKind::ProbeRotation => match needle_in_plane(row, sequential, plane) {
                            Some((_, e)) if e.abs() <= MAX_TIP_ELEVATION_MM => ImagePoint::Tip,
                            _ => ImagePoint::TrackCrossing,
                        },
                        _ => ImagePoint::Tip,
                    },
                },
                _ => continue,
            };
            obs.push((st.name.clone(), item));
        }
    }
    for stage in session.stages_of(StageKind::ProbeTranslation) {
        let group = format!("{}/T", stage.name);
        for row in &stage.rows {
            let (Some(right), Some(left)) = (row.right, row.left) else {
                continue;
            };
            let Some(uv_px) = tracks
                .at_frame(&stage.name, row.frame, Plane::T)
                .find_map(|p| p.uv)
            else {
                continue;
            };
            obs.push((
                group.clone(),
                JointObservation::Image {
                    plane: Plane::T,
                    right,
                    left,
                    motors: row.motors.state(),
                    uv_px,
                    point: ImagePoint::AxisCrossing,
                },
            ));
        }
    }
    obs
}

/// The predicted mapping error at the centre and the four corners of each calibrated plane
/// (motors at zero; the norm does not depend on `B_T_L`).
pub fn pixel_uncertainties(report: &JointReport, sizes: &[PlaneExtent]) -> Vec<PixelUncertainty> {
    let mut out = Vec::new();
    let left = LeftFlangeToBase(nalgebra::Isometry3::identity());
    for &PlaneExtent {
        plane,
        size_px: (w, h),
        extent,
    } in sizes
    {
        let (w, h) = (f64::from(w.max(1) - 1), f64::from(h.max(1) - 1));
        let places = [
            ("centre", (0.5 * w, 0.5 * h)),
            ("top-left", (0.0, 0.0)),
            ("top-right", (w, 0.0)),
            ("bottom-left", (0.0, h)),
            ("bottom-right", (w, h)),
        ];
        for (place, uv_px) in places {
            let Some(cov) = pixel_to_base_covariance_mm2(report, plane, uv_px, &MotorState::default(), &left)
            else {
                continue;
            };
            let mut ev: Vec<f64> = cov
                .symmetric_eigenvalues()
                .iter()
                .map(|e| e.max(0.0).sqrt())
                .collect();
            ev.sort_by(|a, b| b.total_cmp(a));
            let rms = (cov.trace().max(0.0) / 3.0).sqrt();
            out.push(PixelUncertainty {
                plane,
                place,
                uv_px,
                extent,
                sigma_mm: [ev[0], ev[1], ev[2]],
                radius95_mm: CHI3_95 * rms,
            });
        }
    }
    out
}

/// Runs the joint refinement over `obs` ([`joint_observations`]) from the sequential solution;
/// `Err` carries why it could not run.
pub fn run_joint(
    obs: &[(String, JointObservation)],
    sequential: &truscal_geometry::calibration::Calibration,
    pivot_in_base_mm: nalgebra::Point3<f64>,
    opts: &JointOptions,
    sizes: &[PlaneExtent],
) -> Result<JointOutcome, String> {
    let report = refine_joint(sequential, pivot_in_base_mm, obs, opts).map_err(|e| e.to_string())?;
    let ok = report.solver.final_cost.is_finite() && report.solver.final_cost <= report.solver.initial_cost;
    let note = (!ok).then(|| {
        format!(
            "joint refinement did not lower the cost ({}): kept the sequential calibration",
            report.solver.termination
        )
    });
    let uncertainty = pixel_uncertainties(&report, sizes);
    Ok(JointOutcome {
        report,
        adopted: ok,
        uncertainty,
        note,
        validation: Vec::new(),
    })
}

/// The joint refinement of `calibrate` (with `opts`; `None`: not asked for) from the
/// `sequential` calibration and its validation, with the checks of [`crate::checks`]: a
/// refinement that fails one is not adopted. Returns the outcome, the calibration to use and
/// the failed checks.
#[allow(clippy::too_many_arguments)]
pub(crate) fn joint_step(
    session: &Session,
    tracks: &Tracks,
    obs: &[(String, JointObservation)],
    (sequential, sequential_validation): (&Calibration, &[ValidationResult]),
    pivot_in_base_mm: nalgebra::Point3<f64>,
    opts: Option<&JointOptions>,
    sizes: &[PlaneExtent],
    warnings: &mut Vec<Warning>,
) -> (Option<JointOutcome>, Calibration, Vec<CheckFailure>) {
    let Some(opts) = opts else {
        return (None, sequential.clone(), Vec::new());
    };
    let mut outcome = match run_joint(obs, sequential, pivot_in_base_mm, opts, sizes) {
        Ok(o) => o,
        Err(why) => {
            warnings.push(Warning::new(
                &session.root,
                None,
                format!("joint refinement could not run ({why}): kept the sequential calibration"),
            ));
            return (None, sequential.clone(), Vec::new());
        }
    };
    let mut failures = Vec::new();
    if outcome.adopted {
        outcome.validation = run_validation(session, tracks, &outcome.report.calibration, &mut Vec::new());
        failures = joint_failures(sequential_validation, &outcome.validation, &outcome.report);
        if !failures.is_empty() {
            outcome.adopted = false;
            let what: Vec<String> = failures
                .iter()
                .map(|f| format!("{}: {}", f.subject, f.message))
                .collect();
            outcome.note = Some(format!(
                "joint refinement not adopted (kept the sequential calibration): {}",
                what.join("; ")
            ));
        }
    }
    if let Some(note) = &outcome.note {
        warnings.push(Warning::new(&session.root, None, note.clone()));
    }
    let calibration = if outcome.adopted {
        outcome.report.calibration.clone()
    } else {
        sequential.clone()
    };
    (Some(outcome), calibration, failures)
}

/// The region of a plane whose centre and corners [`pixel_uncertainties`] evaluates.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PlaneExtent {
    /// The plane.
    pub plane: Plane,
    /// Width and height, px.
    pub size_px: (u32, u32),
    /// Where the size comes from (see [`PixelUncertainty::extent`]).
    pub extent: &'static str,
}

/// Each plane's extent for the predicted mapping error: the frames' size (`image_sizes`, from
/// [`crate::run::plane_sizes`]), else `roi_px` of `session.toml`, else from pixel (0, 0) to
/// the largest tracked `u`, `v` of the plane (sessions without readable frames).
pub fn plane_extents(
    session: &Session,
    tracks: &Tracks,
    image_sizes: &BTreeMap<Plane, (u32, u32)>,
) -> Vec<PlaneExtent> {
    Plane::ALL
        .into_iter()
        .filter_map(|plane| {
            if let Some(&size_px) = image_sizes.get(&plane) {
                return Some(PlaneExtent {
                    plane,
                    size_px,
                    extent: "image",
                });
            }
            if let Some(roi) = session.config.plane(plane).roi_px {
                return Some(PlaneExtent {
                    plane,
                    size_px: (roi.width, roi.height),
                    extent: "roi",
                });
            }
            let (u, v) = tracks
                .points()
                .iter()
                .filter(|p| p.plane == plane)
                .filter_map(|p| p.uv)
                .filter(|(u, v)| u.is_finite() && v.is_finite())
                .fold((f64::NAN, f64::NAN), |(a, b), (u, v)| (a.max(u), b.max(v)));
            // Sizes as the frames' would be: the largest pixel index plus one (NaN: none).
            let px = |x: f64| (x >= 0.0).then(|| (x.ceil() as u32).saturating_add(1));
            Some(PlaneExtent {
                plane,
                size_px: (px(u)?, px(v)?),
                extent: "tracked pixels",
            })
        })
        .collect()
}

/// Where a predicted uncertainty was evaluated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum UncertaintyBasis {
    /// The joint model's covariance at the sequential solution (not refined).
    Sequential,
    /// The joint model's covariance at the joint refinement's solution.
    Joint,
}

impl UncertaintyBasis {
    /// The label of report captions and the summary.
    pub fn label(self) -> &'static str {
        match self {
            UncertaintyBasis::Sequential => "at the sequential solution",
            UncertaintyBasis::Joint => "after joint refinement",
        }
    }

    /// The key under `uncertainty` in `calibration.json`.
    pub fn key(self) -> &'static str {
        match self {
            UncertaintyBasis::Sequential => "at_sequential_solution",
            UncertaintyBasis::Joint => "after_joint_refinement",
        }
    }
}

/// The predicted uncertainty of the sequential solution: the joint problem evaluated there.
///
/// This is the joint estimator's sandwich covariance linearised about the sequential
/// parameters, with variance factors from the residuals there (larger than at the joint
/// optimum); it does not model how the sequential procedures pass one stage's error into
/// the next. On seeded synthetic sessions its 95 % ellipsoid covered the sequential
/// solution's own mapping error in 87 % of held-out states (geometry's
/// `covariance_at_sequential_solution_covers_its_mapping_error`; 93 % for the joint solution's
/// covariance on the joint error).
#[derive(Debug, Clone)]
pub struct SequentialUncertainty {
    /// [`evaluate_joint`]'s report at the sequential solution (its `calibration` is the
    /// sequential one; `covariance` the sandwich there).
    pub report: JointReport,
    /// Predicted mapping error at the centre and corners of each plane (motors at zero).
    pub uncertainty: Vec<PixelUncertainty>,
}

/// Evaluates the joint problem over `obs` ([`joint_observations`]) at the sequential solution (no
/// refinement) for its covariance and predicted mapping errors; `None` (with a warning) when it cannot be evaluated.
pub fn sequential_uncertainty(
    session: &Session,
    obs: &[(String, JointObservation)],
    sequential: &truscal_geometry::calibration::Calibration,
    pivot_in_base_mm: nalgebra::Point3<f64>,
    opts: &JointOptions,
    sizes: &[PlaneExtent],
    warnings: &mut Vec<Warning>,
) -> Option<SequentialUncertainty> {
    match evaluate_joint(sequential, pivot_in_base_mm, obs, opts) {
        Ok(report) => {
            if report.covariance.is_none() {
                warnings.push(Warning::new(
                    &session.root,
                    None,
                    "no parameter covariance at the sequential solution (singular normal matrix)",
                ));
            }
            let uncertainty = pixel_uncertainties(&report, sizes);
            Some(SequentialUncertainty { report, uncertainty })
        }
        Err(e) => {
            warnings.push(Warning::new(
                &session.root,
                None,
                format!("no predicted uncertainty at the sequential solution: {e}"),
            ));
            None
        }
    }
}

/// The 1-sigma of one of the main parameters (a block of the covariance).
#[derive(Debug, Clone, Serialize)]
pub struct MainSigma {
    /// What it is, e.g. `needle tip P_t(0)`, `S image-to-flange rotation`.
    pub parameter: String,
    /// `mm`, `deg` or `mm/px`.
    pub unit: &'static str,
    /// The square root of the summed variances of the block's components (for a point: the
    /// RMS length of its error; for a direction or rotation: of its angle), in `unit`.
    pub sigma: f64,
    /// The components' 1-sigma in `unit`, by covariance name (`P_t.x`, `v_p.out_of_S`, ...).
    pub components: Vec<(String, f64)>,
}

/// The main parameters' 1-sigma from the covariance: needle tip (mm), `v_n` (deg), pivot
/// point (mm), per plane the image-to-flange rotation (deg), translation (mm) and spacing
/// (mm/px, when refined), `v_p` (deg), `n` (deg), `c0` across `n` (mm). Angles from rad.
pub fn main_sigmas(cov: &ParameterCovariance) -> Vec<MainSigma> {
    let blocks: Vec<(String, String, &'static str)> = {
        let mut b: Vec<(String, String, &'static str)> = vec![
            ("P_t.".into(), "needle tip P_t(0)".into(), "mm"),
            ("v_n.".into(), "needle direction v_n".into(), "deg"),
            ("pivot.".into(), "pivot point".into(), "mm"),
        ];
        for p in Plane::ALL {
            b.push((
                format!("{p}.rot_"),
                format!("{p} image-to-flange rotation"),
                "deg",
            ));
            b.push((
                format!("{p}.t_"),
                format!("{p} image-to-flange translation"),
                "mm",
            ));
            b.push((format!("{p}.s"), format!("{p} pixel spacing"), "mm/px"));
        }
        b.push(("v_p.".into(), "probe direction v_p".into(), "deg"));
        b.push(("n.".into(), "rotation axis n".into(), "deg"));
        b.push(("c0.".into(), "rotation centre c0 (across n)".into(), "mm"));
        b
    };
    blocks
        .into_iter()
        .filter_map(|(prefix, parameter, unit)| {
            let factor = if unit == "deg" { 1f64.to_degrees() } else { 1.0 };
            let components: Vec<(String, f64)> = cov
                .names
                .iter()
                .enumerate()
                .filter(|(_, n)| n.starts_with(&prefix))
                .map(|(i, n)| (n.clone(), cov.matrix[(i, i)].max(0.0).sqrt() * factor))
                .collect();
            (!components.is_empty()).then(|| MainSigma {
                parameter,
                unit,
                sigma: components.iter().map(|(_, s)| s * s).sum::<f64>().sqrt(),
                components,
            })
        })
        .collect()
}

/// The variance factors by kind name ([`VARIANCE_KINDS`]).
pub fn variance_factors(cov: &ParameterCovariance) -> Vec<(&'static str, f64)> {
    VARIANCE_KINDS.iter().copied().zip(cov.variance_factors).collect()
}
