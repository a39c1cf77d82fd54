//! The system error of a calibration on the validation sweeps (the paper's eq. 8-10): per
//! recorded state, the tip from the needle's kinematics `B_T_R * P(d_n)` against the tip seen
//! in the image mapped through the probe's kinematics `B_T_L * L_T_img(d_p, theta) * p`, in `B`,
//! millimetres.

use serde::Serialize;

use truscal_geometry::calibration::Calibration;
use truscal_geometry::kinematics::{base_to_plane, pixel_to_base};
use truscal_geometry::metrics::{error_stats, ErrorStats};
use truscal_geometry::Plane;

use crate::calibrate::observations;
use crate::error::Warning;
use crate::session::{Session, StageKind};
use crate::tracks::Tracks;

/// Validation frames whose kinematic tip lies further than this off the imaged plane (mm) show
/// the needle's axis crossing, not its tip (the elevation beam is about 1 mm wide), and are
/// left out of the tip error.
pub const MAX_TIP_ELEVATION_MM: f64 = 3.0;

/// The tip error of one validation state's frame.
#[derive(Debug, Clone, Serialize)]
pub struct ValidationPoint {
    /// Frame id.
    pub frame: i64,
    /// The plane the tip was seen in.
    pub plane: Plane,
    /// `|B_T_R P(d_n) - B_T_L L_T_img(d_p, theta) p|`, mm.
    pub error_mm: f64,
    /// The tip from the needle's kinematics, in `B`, mm.
    pub tip_kinematic_mm: [f64; 3],
    /// The tip seen in the image through the probe's kinematics, in `B`, mm.
    pub tip_image_mm: [f64; 3],
}

/// The system error of one validation state.
#[derive(Debug, Clone, Serialize)]
pub struct ValidationResult {
    /// The state's stage folder, e.g. `validation/combined`.
    pub stage: String,
    /// MAE / RMSE / SD over its frames.
    pub stats: ErrorStats,
    /// Per-frame errors.
    pub points: Vec<ValidationPoint>,
    /// Frames left out because the kinematic tip lies more than [`MAX_TIP_ELEVATION_MM`] off
    /// the imaged plane (the needle's axis crossing is seen there, not its tip).
    pub axis_crossing_views: usize,
    /// The state's frames with an image, per calibrated plane (found or not).
    pub images: Vec<(Plane, usize)>,
}

/// The system error of every validation state.
pub(crate) fn run_validation(
    session: &Session,
    tracks: &Tracks,
    cal: &Calibration,
    warnings: &mut Vec<Warning>,
) -> Vec<ValidationResult> {
    let mut out = Vec::new();
    for stage in session.stages_of(StageKind::Validation) {
        let mut points = Vec::new();
        let mut skipped = 0;
        let mut images = Vec::new();
        for plane in Plane::ALL {
            let Some(pc) = cal.planes.get(&plane) else {
                continue;
            };
            images.push((
                plane,
                stage.rows.iter().filter(|r| r.image(plane).is_some()).count(),
            ));
            let (_, obs) = observations(stage, tracks, plane, &[], warnings);
            for o in obs {
                let motors = o.row.motors.state();
                let kin = cal.needle.tip_in_base(&o.right, motors.needle_mm);
                // A needle passing through the plane with its tip well beyond it shows its
                // axis crossing, not its tip: no tip to compare.
                let elevation = base_to_plane(&o.left, &cal.probe, &pc.image_to_flange, &motors, &kin).z;
                if elevation.abs() > MAX_TIP_ELEVATION_MM {
                    skipped += 1;
                    continue;
                }
                let seen = pixel_to_base(
                    &o.left,
                    &cal.probe,
                    &pc.image_to_flange,
                    &pc.spacing,
                    &motors,
                    o.uv.0,
                    o.uv.1,
                );
                points.push(ValidationPoint {
                    frame: o.row.frame,
                    plane,
                    error_mm: (kin - seen).norm(),
                    tip_kinematic_mm: [kin.x, kin.y, kin.z],
                    tip_image_mm: [seen.x, seen.y, seen.z],
                });
            }
        }
        points.sort_by_key(|p| (p.frame, p.plane));
        let errors: Vec<f64> = points.iter().map(|p| p.error_mm).collect();
        out.push(ValidationResult {
            stage: stage.name.clone(),
            stats: error_stats(&errors),
            points,
            axis_crossing_views: skipped,
            images,
        });
    }
    out
}
