//! The five calibration procedures of the seed paper, run in order on a session's
//! poses and pixel tracks, and the system-error validation.
//!
//! 1. pivot: `P_t(0)` in `R` from the right-arm poses of `pivot/`;
//! 2. probe-init: `L_T_S(0,0)` and `L_T_T(0,0)` by registering each imaged tip pixel
//!    with the tip's position in `L`, `inv(B_T_L) * B_T_R * P_t(0)`;
//! 3. needle-translation: the S-plane tip mapped into `R`,
//!    `inv(B_T_R) * B_T_L * L_T_S(0,0) * p`, fitted by a line against `d_n`: `v_n`;
//! 4. probe-translation: the displacement `inv(B_T_L) * B_T_R * P(d_n) - L_T_S(0,0) * p`
//!    equals `d_p * v_p` (eq. 2 at `theta = 0`), fitted by a line against `d_p`: `v_p`;
//! 5. probe-rotation: the T-plane points `L_T_T(0,0) * p` turn by `-theta` about `n`
//!    through `c0` (the tip is still while the probe turns), fitted by a circle: `n`, `c0`.
//!
//! Validation compares, per recorded state, the tip from the needle's kinematics
//! `B_T_R * P(d_n)` with the tip seen in the image mapped through the probe's kinematics
//! `B_T_L * L_T_img(d_p, theta) * p` (the paper's eq. 8-10).

use std::collections::BTreeMap;

use nalgebra::{Point3, Unit, Vector3};
use serde::Serialize;
use serde_json::{json, Value};

use truscal_geometry::calibration::{Calibration, PlaneCalibration};
use truscal_geometry::circle_fit::{fit_circle, CircleFitOptions};
use truscal_geometry::joint::JointOptions;
use truscal_geometry::line_fit::{fit_line, LineFit, LineFitOptions};
use truscal_geometry::metrics::{error_stats, ErrorStats};
use truscal_geometry::pivot::{pivot_calibrate, PivotOptions};
use truscal_geometry::registration::{register_known_spacing, register_unknown_spacing, RegistrationOptions};
use truscal_geometry::{GeometryError, LeftFlangeToBase, NeedleModel, Plane, ProbeModel, RightFlangeToBase};

use crate::checks::CheckFailure;
use crate::corrections::{DetectorOffset, OffsetReport};
use crate::cross_validation::{cross_validate, StageCrossValidation};
use crate::elevation::{ElevationBeam, ElevationReport};
use crate::error::Warning;
use crate::refine::{
    joint_observations, plane_extents, sequential_uncertainty, JointOutcome, SequentialUncertainty,
};
pub use crate::sanity::SanityLimits;
use crate::sanity::{over_limit, refusal};
use crate::session::{PoseRow, Session, Stage, StageKind};
use crate::tracks::Tracks;
use crate::validation::run_validation;
pub use crate::validation::{ValidationPoint, ValidationResult, MAX_TIP_ELEVATION_MM};

/// Motor readings closer to zero than this (mm or degrees) count as "at the initial position"
/// (recorded motor values carry encoder noise of about 0.01 mm / 0.01 deg); a stage that
/// assumes a motor at zero leaves out, with a warning, the states further off.
pub const MOTOR_ZERO_TOLERANCE: f64 = 0.1;

/// Options of the calibration run; each solver's own options inside.
#[derive(Debug, Clone, Serialize)]
pub struct CalibrateOptions {
    /// Pivot calibration (procedure 1).
    pub pivot: PivotOptions,
    /// Image-to-flange registration (procedure 2).
    pub registration: RegistrationOptions,
    /// Line fits of the needle and probe translation tracks (procedures 3 and 4).
    pub line: LineFitOptions,
    /// Circle fit of the probe rotation track (procedure 5).
    pub circle: CircleFitOptions,
    /// Estimate the pixel spacing in probe-init even where `session.toml` gives it.
    pub estimate_spacing: bool,
    /// Largest acceptable residuals; a stage above its limit fails the calibration.
    pub limits: SanityLimits,
    /// Write the calibration even when a stage exceeds its limit (with a warning).
    pub accept_poor: bool,
    /// Refine all parameters at once after the sequential procedures (`None`: the paper's
    /// sequential method only).
    pub joint: Option<JointOptions>,
    /// Leave-one-out cross-validation of every stage (one refit per used observation; see
    /// [`crate::cross_validation`]).
    pub cross_validate: bool,
    /// Elevation-beam correction of the T-plane detections (see [`crate::elevation`]).
    pub elevation: ElevationBeam,
    /// The S detections' offset along the needle (see [`crate::corrections`]).
    pub s_tip_offset: DetectorOffset,
    /// The T detections' radial offset (see [`crate::corrections`]).
    pub t_radial_offset: DetectorOffset,
}

impl Default for CalibrateOptions {
    /// Every solver's defaults, the default sanity limits, the paper's sequential method
    /// (joint refinement off: with biased detections it trades parameter accuracy for
    /// consistency; see the README), leave-one-out cross-validation on, the elevation beam
    /// estimated from probe-init/T, the S tip offset and the T radial offset estimated from
    /// probe-init (set [`ElevationBeam::Off`] and [`DetectorOffset::Off`] for true labels).
    fn default() -> Self {
        Self {
            pivot: PivotOptions::default(),
            registration: RegistrationOptions::default(),
            line: LineFitOptions::default(),
            circle: CircleFitOptions::default(),
            estimate_spacing: false,
            limits: SanityLimits::default(),
            accept_poor: false,
            joint: None,
            cross_validate: true,
            elevation: ElevationBeam::Estimate,
            s_tip_offset: DetectorOffset::Estimate,
            t_radial_offset: DetectorOffset::Estimate,
        }
    }
}

pub use crate::calibrate_error::CalibrateError;

/// One observation: a recorded state with a pose pair and the pixel where the needle was seen.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Observation<'a> {
    pub(crate) row: &'a PoseRow,
    pub(crate) right: RightFlangeToBase,
    pub(crate) left: LeftFlangeToBase,
    pub(crate) uv: (f64, f64),
}

/// One state a stage's solver saw.
#[derive(Debug, Clone, Serialize)]
pub struct StageObservation {
    /// Frame id.
    pub frame: i64,
    /// The plane the needle was seen in (`None` for the pivot, which has no images).
    pub plane: Option<Plane>,
    /// The image, relative to the stage folder (`None` for the pivot).
    pub image: Option<std::path::PathBuf>,
    /// The pixel the needle was seen at (`None` for the pivot).
    pub uv: Option<(f64, f64)>,
    /// The point the solver fitted, mm, in the stage's fitting frame: pivot: the tip in `B`;
    /// probe-init: the tip in `L`; needle-translation: the seen tip in `R`;
    /// probe-translation: the displacement `d_p * v_p` in `L`; probe-rotation: the seen
    /// point in `L` at `d_p = 0, theta = 0`.
    pub point_mm: [f64; 3],
    /// The commanded motor value of the state (mm or degrees; 0 where none applies).
    pub command: f64,
    /// The fit's residual, mm.
    pub residual_mm: f64,
    /// Whether the solver kept it (false: rejected as an outlier).
    pub inlier: bool,
}

/// The result of one stage's solver.
#[derive(Debug, Clone, Serialize)]
pub struct StageResult {
    /// Stage folder (for probe-init, `probe-init/S` or `probe-init/T`).
    pub name: String,
    /// Recorded states in the stage (for probe-init: with an image of this plane).
    pub frames: usize,
    /// States the solver used (found, and not rejected as outliers).
    pub used: usize,
    /// RMS residual of the fit over the inliers, mm.
    pub rms_mm: f64,
    /// Largest inlier residual, mm.
    pub max_mm: f64,
    /// Every state the solver saw, in stage order.
    pub observations: Vec<StageObservation>,
    /// Solver-specific figures (fitted line or circle, spread, proportions, solver reports).
    pub detail: Value,
}

impl StageResult {
    /// Frame ids of the states rejected as outliers.
    pub fn outliers(&self) -> Vec<i64> {
        self.observations
            .iter()
            .filter(|o| !o.inlier)
            .map(|o| o.frame)
            .collect()
    }
}

/// Everything a calibration run produced.
#[derive(Debug, Clone)]
pub struct CalibrationRun {
    /// The calibrated parameters.
    pub calibration: Calibration,
    /// Per-stage solver results, in procedure order.
    pub stages: Vec<StageResult>,
    /// Per-state system error of `calibration`.
    pub validation: Vec<ValidationResult>,
    /// The paper's sequential solution (equal to `calibration` when the joint refinement
    /// is off or was not adopted).
    pub sequential: Calibration,
    /// Per-state system error of the sequential solution.
    pub sequential_validation: Vec<ValidationResult>,
    /// The joint refinement, when it ran.
    pub joint: Option<JointOutcome>,
    /// The predicted uncertainty at the sequential solution (the joint model evaluated there,
    /// not refined; `None` when it could not be evaluated, with a warning).
    pub sequential_uncertainty: Option<SequentialUncertainty>,
    /// Leave-one-out cross-validation per stage (in stage order; empty when off).
    pub cross_validation: Vec<StageCrossValidation>,
    /// The elevation-beam correction of the T-plane detections, when it ran.
    pub elevation: Option<ElevationReport>,
    /// The detector offsets estimated (or given), in the order S tip, T radial.
    pub detector_offsets: Vec<OffsetReport>,
    /// The checks this run failed (see [`crate::checks`]): a joint refinement not adopted
    /// because of them, a validation state that lost most of its frames. Not empty: the
    /// calibration is not to be trusted as it stands (`truscal calibrate` exits with an error
    /// unless `--accept-poor`).
    pub failures: Vec<CheckFailure>,
    /// Non-fatal problems (states left out, and why).
    pub warnings: Vec<Warning>,
}

impl CalibrationRun {
    /// The planes whose pixel spacing was estimated in probe-init (not given by
    /// `session.toml`, or `estimate_spacing`), with the spacing found, mm/px.
    pub fn estimated_spacing(&self) -> Vec<(Plane, truscal_geometry::PixelSpacing)> {
        self.stages
            .iter()
            .filter(|st| st.detail.get("spacing_estimated").and_then(Value::as_bool) == Some(true))
            .filter_map(|st| {
                let plane = match st.name.rsplit('/').next() {
                    Some("S") => Plane::S,
                    Some("T") => Plane::T,
                    _ => return None,
                };
                Some((plane, self.calibration.planes.get(&plane)?.spacing))
            })
            .collect()
    }

    /// The system error over all validation states together.
    pub fn overall_validation(&self) -> ErrorStats {
        overall(&self.validation)
    }
}

/// The system error over all of `validation`'s states together (mm).
pub fn overall(validation: &[ValidationResult]) -> ErrorStats {
    let all: Vec<f64> = validation
        .iter()
        .flat_map(|v| v.points.iter().map(|p| p.error_mm))
        .collect();
    error_stats(&all)
}

/// The system error of a given calibration `cal` on the session's validation stages with the
/// pixel `tracks` (the paper's eq. 8-10, as a calibration run reports it): e.g. the true
/// parameters with the true pixels give the error the recorded poses alone leave.
pub fn validate(session: &Session, tracks: &Tracks, cal: &Calibration) -> Vec<ValidationResult> {
    run_validation(session, tracks, cal, &mut Vec::new())
}

fn solver(stage: &str) -> impl Fn(GeometryError) -> CalibrateError + '_ {
    move |source| CalibrateError::Solver {
        stage: stage.to_string(),
        source,
    }
}

fn warn(stage: &Stage, row: &PoseRow, message: String) -> Warning {
    Warning::new(stage.poses_file(), Some(row.line), message)
}

fn required<'a>(
    session: &'a Session,
    kind: StageKind,
    needed_for: &'static str,
) -> Result<&'a Stage, CalibrateError> {
    session
        .stages_of(kind)
        .next()
        .ok_or(CalibrateError::MissingStage {
            stage: kind.folder(),
            needed_for,
        })
}

/// The rows of `stage` with both poses and a found needle in `plane` (the first, best point
/// of the frame), leaving out with a warning the rows whose motors `must_be_zero` are not at zero.
pub(crate) fn observations<'a>(
    stage: &'a Stage,
    tracks: &Tracks,
    plane: Plane,
    must_be_zero: &[Motor],
    warnings: &mut Vec<Warning>,
) -> (usize, Vec<Observation<'a>>) {
    let mut frames = 0;
    let mut out = Vec::new();
    for row in &stage.rows {
        if row.image(plane).is_none() {
            continue;
        }
        frames += 1;
        let (Some(right), Some(left)) = (row.right, row.left) else {
            warnings.push(warn(
                stage,
                row,
                format!("frame {}: no right or left pose: left out", row.frame),
            ));
            continue;
        };
        if let Some(m) = must_be_zero
            .iter()
            .find(|m| m.value(row).abs() > MOTOR_ZERO_TOLERANCE)
        {
            warnings.push(warn(
                stage,
                row,
                format!(
                    "frame {}: {} = {} is not at its initial position, which this stage assumes: left out",
                    row.frame,
                    m.name(),
                    m.value(row)
                ),
            ));
            continue;
        }
        let found = tracks.at_frame(&stage.name, row.frame, plane).find_map(|p| p.uv);
        match found {
            Some(uv) => out.push(Observation { row, right, left, uv }),
            None => warnings.push(warn(
                stage,
                row,
                format!("frame {} ({plane}): needle not found: left out", row.frame),
            )),
        }
    }
    (frames, out)
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Motor {
    Needle,
    ProbeTranslation,
    ProbeRotation,
}

impl Motor {
    pub(crate) fn value(self, row: &PoseRow) -> f64 {
        let m = row.motors.state();
        match self {
            Motor::Needle => m.needle_mm,
            Motor::ProbeTranslation => m.probe_mm,
            Motor::ProbeRotation => m.probe_deg,
        }
    }
    fn name(self) -> &'static str {
        match self {
            Motor::Needle => "needle_mm",
            Motor::ProbeTranslation => "probe_mm",
            Motor::ProbeRotation => "probe_deg",
        }
    }
}

/// A solver's per-point outcome: residuals (mm) and inlier flags, one per observation.
struct FitOutcome<'a> {
    residuals_mm: &'a [f64],
    inliers: &'a [bool],
    rms_mm: f64,
    max_mm: f64,
}

#[allow(clippy::too_many_arguments)] // one call per stage, each naming its parts
fn stage_result(
    name: &str,
    frames: usize,
    obs: &[Observation<'_>],
    plane: Plane,
    points: &[Point3<f64>],
    commands: &[f64],
    fit: FitOutcome<'_>,
    detail: Value,
) -> StageResult {
    let observations = obs
        .iter()
        .enumerate()
        .map(|(i, o)| StageObservation {
            frame: o.row.frame,
            plane: Some(plane),
            image: o.row.image(plane).map(|p| p.to_path_buf()),
            uv: Some(o.uv),
            point_mm: points.get(i).map_or([f64::NAN; 3], |p| [p.x, p.y, p.z]),
            command: commands.get(i).copied().unwrap_or(0.0),
            residual_mm: fit.residuals_mm.get(i).copied().unwrap_or(f64::NAN),
            inlier: fit.inliers.get(i).copied().unwrap_or(false),
        })
        .collect::<Vec<_>>();
    StageResult {
        name: name.to_string(),
        frames,
        used: observations.iter().filter(|o| o.inlier).count(),
        rms_mm: fit.rms_mm,
        max_mm: fit.max_mm,
        observations,
        detail,
    }
}

fn p3(p: &Point3<f64>) -> [f64; 3] {
    [p.x, p.y, p.z]
}

fn v3(v: &Vector3<f64>) -> [f64; 3] {
    [v.x, v.y, v.z]
}

/// Procedure 1: the needle tip `P_t(0)` in `R` and the pivot point in `B`.
pub(crate) fn run_pivot(
    session: &Session,
    opts: &CalibrateOptions,
) -> Result<(Point3<f64>, Point3<f64>, StageResult), CalibrateError> {
    let stage = required(session, StageKind::Pivot, "needle tip P_t(0)")?;
    let poses: Vec<RightFlangeToBase> = stage.rows.iter().filter_map(|r| r.right).collect();
    let rep = pivot_calibrate(&poses, &opts.pivot).map_err(solver(&stage.name))?;
    let rows: Vec<&PoseRow> = stage.rows.iter().filter(|r| r.right.is_some()).collect();
    let observations: Vec<StageObservation> = rows
        .iter()
        .zip(rep.residuals_mm.iter().zip(&rep.inliers))
        .map(|(r, (&e, &k))| {
            let tip = r.right.map_or(Point3::origin(), |rt| rt.0 * rep.tip_in_flange_mm);
            StageObservation {
                frame: r.frame,
                plane: None,
                image: None,
                uv: None,
                point_mm: p3(&tip),
                command: 0.0,
                residual_mm: e,
                inlier: k,
            }
        })
        .collect();
    let result = StageResult {
        name: stage.name.clone(),
        frames: stage.rows.len(),
        used: rep.inliers.iter().filter(|&&k| k).count(),
        rms_mm: rep.rms_mm,
        max_mm: rep.max_mm,
        observations,
        detail: json!({
            "mean_mm": rep.mean_mm,
            "rotation_spread_deg": rep.rotation_spread_deg,
            "pivot_in_base_mm": p3(&rep.pivot_in_base_mm),
        }),
    };
    Ok((rep.tip_in_flange_mm, rep.pivot_in_base_mm, result))
}

/// Procedure 2 for one plane: `L_T_img(0, 0)` and the spacing.
pub(crate) fn run_probe_init(
    session: &Session,
    tracks: &Tracks,
    plane: Plane,
    tip_mm: &Point3<f64>,
    opts: &CalibrateOptions,
    warnings: &mut Vec<Warning>,
) -> Result<(PlaneCalibration, StageResult), CalibrateError> {
    let stage = required(session, StageKind::ProbeInit, "image-to-flange transforms")?;
    let name = format!("{}/{plane}", stage.name);
    let zero = [Motor::Needle, Motor::ProbeTranslation, Motor::ProbeRotation];
    let (frames, obs) = observations(stage, tracks, plane, &zero, warnings);
    if frames == 0 {
        return Err(CalibrateError::NoFrames {
            file: stage.poses_file(),
            hint: image_column_hint(stage, plane),
            stage: name,
            plane,
        });
    }
    let pixels: Vec<(f64, f64)> = obs.iter().map(|o| o.uv).collect();
    let points: Vec<Point3<f64>> = obs
        .iter()
        .map(|o| o.left.0.inverse_transform_point(&(o.right.0 * tip_mm)))
        .collect();
    let known = session.config.spacing(plane).filter(|_| !opts.estimate_spacing);
    let rep = match known {
        Some(spacing) => register_known_spacing(&pixels, &points, spacing, &opts.registration),
        None => register_unknown_spacing(&pixels, &points, &opts.registration),
    }
    .map_err(solver(&name))?;
    let detail = json!({
        "spacing_estimated": known.is_none(),
        "spacing_mm": [rep.spacing.sx_mm, rep.spacing.sy_mm],
        "pixel_spread_ratio": rep.pixel_spread_ratio,
        "solver": rep.solver,
    });
    let fit = FitOutcome {
        residuals_mm: &rep.residuals_mm,
        inliers: &rep.inliers,
        rms_mm: rep.rms_mm,
        max_mm: rep.max_mm,
    };
    let result = stage_result(&name, frames, &obs, plane, &points, &[], fit, detail);
    Ok((
        PlaneCalibration {
            image_to_flange: rep.image_to_flange,
            spacing: rep.spacing,
        },
        result,
    ))
}

/// Why a stage has no frame of `plane`, from its `poses.csv` header: the image column is
/// missing (and which unknown column may be it) or empty in every row.
fn image_column_hint(stage: &Stage, plane: Plane) -> String {
    let column = match plane {
        Plane::S => "s_image",
        Plane::T => "t_image",
    };
    let text = std::fs::read_to_string(stage.poses_file()).unwrap_or_default();
    let header: Vec<&str> = text
        .lines()
        .next()
        .unwrap_or_default()
        .split(',')
        .map(str::trim)
        .collect();
    if header.contains(&column) {
        return format!(" (column {column} is empty in every row)");
    }
    let near = header
        .iter()
        .find(|h| !crate::session::is_known_column(h) && crate::suggest::closest(h, &[column]).is_some())
        .map(|h| format!("; the header has {h}: rename it to {column}?"))
        .unwrap_or_default();
    format!(" (no column {column}{near})")
}

/// Procedure 3: the needle direction `v_n` in `R`.
pub(crate) fn run_needle_translation(
    session: &Session,
    tracks: &Tracks,
    s: &PlaneCalibration,
    tip_mm: &Point3<f64>,
    opts: &CalibrateOptions,
    warnings: &mut Vec<Warning>,
) -> Result<(Unit<Vector3<f64>>, StageResult), CalibrateError> {
    let stage = required(session, StageKind::NeedleTranslation, "needle direction v_n")?;
    let zero = [Motor::ProbeTranslation, Motor::ProbeRotation];
    let (frames, obs) = observations(stage, tracks, Plane::S, &zero, warnings);
    let points: Vec<Point3<f64>> = obs
        .iter()
        .map(|o| {
            let in_l = s.image_to_flange.0 * s.spacing.pixel_to_plane_mm(o.uv.0, o.uv.1);
            o.right.0.inverse_transform_point(&(o.left.0 * in_l))
        })
        .collect();
    let commands: Vec<f64> = obs.iter().map(|o| Motor::Needle.value(o.row)).collect();
    let fit = fit_line(&points, &commands, &opts.line).map_err(solver(&stage.name))?;
    // Where the imaged track puts the tip at d_n = 0, against the pivot's P_t(0): a consistency check.
    let (outcome, mut detail) = line_outcome(&fit);
    detail["tip_at_zero_vs_pivot_mm"] = json!((fit.point_at(0.0) - tip_mm).norm());
    let result = stage_result(
        &stage.name,
        frames,
        &obs,
        Plane::S,
        &points,
        &commands,
        outcome,
        detail,
    );
    Ok((fit.direction, result))
}

/// A line fit's per-point outcome and its report figures (proportion, slope, the line).
fn line_outcome(fit: &LineFit) -> (FitOutcome<'_>, Value) {
    let outcome = FitOutcome {
        residuals_mm: &fit.residuals_mm,
        inliers: &fit.inliers,
        rms_mm: fit.rms_mm,
        max_mm: fit.max_mm,
    };
    let detail = json!({
        "spacing_proportion": fit.spacing_proportion,
        "mm_per_mm": fit.mm_per_unit,
        "line": { "point_mm": p3(&fit.point_mm), "direction": v3(&fit.direction) },
    });
    (outcome, detail)
}

/// Procedure 4: the probe translation direction `v_p` in `L`.
fn run_probe_translation(
    session: &Session,
    tracks: &Tracks,
    s: &PlaneCalibration,
    needle: &NeedleModel,
    opts: &CalibrateOptions,
    warnings: &mut Vec<Warning>,
) -> Result<(Unit<Vector3<f64>>, StageResult), CalibrateError> {
    let stage = required(session, StageKind::ProbeTranslation, "probe direction v_p")?;
    let (frames, obs) = observations(stage, tracks, Plane::S, &[Motor::ProbeRotation], warnings);
    let displacements: Vec<Point3<f64>> = obs
        .iter()
        .map(|o| {
            let tip_l = o
                .left
                .0
                .inverse_transform_point(&needle.tip_in_base(&o.right, Motor::Needle.value(o.row)));
            let seen_l = s.image_to_flange.0 * s.spacing.pixel_to_plane_mm(o.uv.0, o.uv.1);
            Point3::from(tip_l - seen_l)
        })
        .collect();
    let commands: Vec<f64> = obs.iter().map(|o| Motor::ProbeTranslation.value(o.row)).collect();
    let fit = fit_line(&displacements, &commands, &opts.line).map_err(solver(&stage.name))?;
    let (outcome, detail) = line_outcome(&fit);
    let result = stage_result(
        &stage.name,
        frames,
        &obs,
        Plane::S,
        &displacements,
        &commands,
        outcome,
        detail,
    );
    Ok((fit.direction, result))
}

/// The rotation axis `n` and a point `c0` on it, in `L` (mm).
type RotationAxis = (Unit<Vector3<f64>>, Point3<f64>);

/// Procedure 5: the rotation axis `n` and centre `c0` in `L`.
fn run_probe_rotation(
    session: &Session,
    tracks: &Tracks,
    t: &PlaneCalibration,
    opts: &CalibrateOptions,
    warnings: &mut Vec<Warning>,
) -> Result<(RotationAxis, StageResult), CalibrateError> {
    let stage = required(session, StageKind::ProbeRotation, "rotation axis n and centre c0")?;
    let (frames, obs) = observations(stage, tracks, Plane::T, &[], warnings);
    // The still tip q = d_p v_p + Rot(n, c0, theta) w with w = L_T_T(0,0) p, so
    // w = Rot(n, c0, -theta) (q - d_p v_p): at a constant d_p the points w turn by -theta
    // about the axis through c0.
    let points: Vec<Point3<f64>> = obs
        .iter()
        .map(|o| t.image_to_flange.0 * t.spacing.pixel_to_plane_mm(o.uv.0, o.uv.1))
        .collect();
    let angles: Vec<f64> = obs.iter().map(|o| -Motor::ProbeRotation.value(o.row)).collect();
    let fit = fit_circle(&points, &angles, &opts.circle).map_err(solver(&stage.name))?;
    let detail = json!({
        "radius_mm": fit.radius_mm,
        "angle_proportion": fit.angle_proportion,
        "solver": fit.solver,
        "circle": { "center_mm": p3(&fit.center_mm), "axis": v3(&fit.axis), "radius_mm": fit.radius_mm },
    });
    let outcome = FitOutcome {
        residuals_mm: &fit.residuals_mm,
        inliers: &fit.inliers,
        rms_mm: fit.rms_mm,
        max_mm: fit.max_mm,
    };
    let commands: Vec<f64> = obs.iter().map(|o| Motor::ProbeRotation.value(o.row)).collect();
    let result = stage_result(
        &stage.name,
        frames,
        &obs,
        Plane::T,
        &points,
        &commands,
        outcome,
        detail,
    );
    Ok(((fit.axis, fit.center_mm), result))
}

/// Runs the five procedures in order and the validation on `session` with the pixel `tracks`,
/// with the elevation-beam correction of the T-plane detections that `opts.elevation` asks for
/// (a first calibration gives each T frame's needle tilt and tip elevation; the detections are
/// shifted back by their predicted echo offsets and the calibration runs again).
///
/// Fails when a procedure cannot run (its stage is missing or its solver fails), naming the
/// stage: a calibration missing a parameter is never produced. States left out (no pose,
/// needle not found, motors not where the stage needs them) are reported as warnings.
pub fn calibrate(
    session: &Session,
    tracks: &Tracks,
    opts: &CalibrateOptions,
) -> Result<CalibrationRun, CalibrateError> {
    crate::corrections::calibrate_with_corrections(session, tracks, opts)
}

/// [`calibrate`] of `tracks` as they are (no elevation-beam correction).
pub(crate) fn calibrate_tracks(
    session: &Session,
    tracks: &Tracks,
    opts: &CalibrateOptions,
) -> Result<CalibrationRun, CalibrateError> {
    let mut warnings = Vec::new();
    let mut stages = Vec::new();

    let (tip_mm, pivot_in_base_mm, pivot) = run_pivot(session, opts)?;
    stages.push(pivot);

    let mut planes = BTreeMap::new();
    for plane in Plane::ALL {
        let (pc, result) = run_probe_init(session, tracks, plane, &tip_mm, opts, &mut warnings)?;
        planes.insert(plane, pc);
        stages.push(result);
    }
    let (s, t) = (planes[&Plane::S], planes[&Plane::T]);

    let (v_n, result) = run_needle_translation(session, tracks, &s, &tip_mm, opts, &mut warnings)?;
    stages.push(result);
    let needle = NeedleModel {
        tip_mm,
        direction: v_n,
    };

    let (v_p, result) = run_probe_translation(session, tracks, &s, &needle, opts, &mut warnings)?;
    stages.push(result);

    let ((n, c0), result) = run_probe_rotation(session, tracks, &t, opts, &mut warnings)?;
    stages.push(result);

    let calibration = Calibration {
        needle,
        planes,
        probe: ProbeModel {
            translation_direction: v_p,
            rotation_axis: n,
            rotation_center_mm: c0,
        },
    };
    if let Some(poor) = over_limit(session, &stages, opts, &mut warnings) {
        return Err(refusal(session, tracks, calibration, stages, warnings, poor));
    }
    let cross_validation = if opts.cross_validate {
        cross_validate(session, &stages, opts, &mut warnings)
    } else {
        Vec::new()
    };
    let sequential_validation = run_validation(session, tracks, &calibration, &mut Vec::new());
    let sizes = plane_extents(session, tracks, &crate::run::plane_sizes(session));
    // The joint model's options (its defaults without `--joint`).
    let model_opts = opts.joint.unwrap_or_default();
    // the joint model's observations, for the uncertainty and (with `--joint`) the refinement
    let joint_obs = joint_observations(session, tracks, &stages, &calibration);
    let sequential_uncertainty = sequential_uncertainty(
        session,
        &joint_obs,
        &calibration,
        pivot_in_base_mm,
        &model_opts,
        &sizes,
        &mut warnings,
    );
    let (joint, final_calibration, mut failures) = crate::refine::joint_step(
        session,
        tracks,
        &joint_obs,
        (&calibration, &sequential_validation),
        pivot_in_base_mm,
        opts.joint.as_ref(),
        &sizes,
        &mut warnings,
    );
    let validation = run_validation(session, tracks, &final_calibration, &mut warnings);
    let adopted = if joint.as_ref().is_some_and(|j| j.adopted) {
        "joint"
    } else {
        failures.extend(crate::checks::coverage_failures(&validation, "sequential"));
        "sequential"
    };
    failures.extend(crate::checks::error_failures(&validation, adopted));
    failures.extend(crate::checks::plane_failures(&validation, adopted));
    Ok(CalibrationRun {
        calibration: final_calibration,
        stages,
        validation,
        sequential: calibration,
        sequential_validation,
        joint,
        sequential_uncertainty,
        cross_validation,
        elevation: None,
        detector_offsets: Vec::new(),
        failures,
        warnings,
    })
}
