//! Joint refinement stage: after the sequential procedures, all parameters are refined at once
//! over every calibration stage's observations (robust loss, in-plane / elevation weighting),
//! with the parameter covariance propagated to the predicted error of mapped pixels.

use serde::Serialize;
use truscal_geometry::joint::{refine_joint, ImagePoint, JointObservation, JointOptions, JointReport};
use truscal_geometry::uncertainty::pixel_to_base_covariance_mm2;
use truscal_geometry::{LeftFlangeToBase, MotorState, Plane};

use crate::calibrate::StageResult;
use crate::session::{Session, StageKind};
use crate::tracks::Tracks;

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
/// S frames and in T frames of probe-init and probe-rotation), and the T-plane axis crossings
/// recorded during probe-translation (which pin `v_p` out of the S plane). Grouped by stage.
pub fn joint_observations(
    session: &Session,
    tracks: &Tracks,
    stages: &[StageResult],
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
                    // plane is otherwise unobservable and drifts). In probe-rotation the tip
                    // also drifts off the T plane by less than the beam sigma; keeping its
                    // elevation term avoids the mirror minimum of the n tilt that the axis
                    // crossings alone allow. In needle-translation the tip advances along one
                    // track at one unknown elevation within the beam: that common elevation is
                    // not an error (only its change along the track, the needle's tilt out of
                    // the plane, is information), and counting it 20 times over made the
                    // covariance optimistic.
                    point: match kind {
                        StageKind::ProbeTranslation if t_in_translation => ImagePoint::TipProjection,
                        StageKind::NeedleTranslation => ImagePoint::TrackTip,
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
pub fn pixel_uncertainties(report: &JointReport, sizes: &[(Plane, (u32, u32))]) -> Vec<PixelUncertainty> {
    let mut out = Vec::new();
    let left = LeftFlangeToBase(nalgebra::Isometry3::identity());
    for &(plane, (w, h)) in sizes {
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
                sigma_mm: [ev[0], ev[1], ev[2]],
                radius95_mm: CHI3_95 * rms,
            });
        }
    }
    out
}

/// Runs the joint refinement from the sequential solution; `Err` carries why it could not run.
pub fn run_joint(
    session: &Session,
    tracks: &Tracks,
    stages: &[StageResult],
    sequential: &truscal_geometry::calibration::Calibration,
    pivot_in_base_mm: nalgebra::Point3<f64>,
    opts: &JointOptions,
    sizes: &[(Plane, (u32, u32))],
) -> Result<JointOutcome, String> {
    let obs = joint_observations(session, tracks, stages);
    let report = refine_joint(sequential, pivot_in_base_mm, &obs, opts).map_err(|e| e.to_string())?;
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
    })
}
