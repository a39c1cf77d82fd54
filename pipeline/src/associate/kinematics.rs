//! Where the robot's kinematics put the needle point in an image, from what is known so far
//! of the calibration (the pivot's tip, then the image-to-flange transforms, the needle
//! direction, the probe's motions), pixels.
//!
//! The point is the labels' needle-axis point: in S the tip; in T where the needle's axis
//! crosses the plane (behind the tip, on the shaft), or the tip itself when the tip ends in the
//! plane. A point the kinematics put more than `max_elevation_mm` off the plane (S: the tip;
//! T: the tip, with no crossing on the shaft) is not predicted: the frame should not show it.

use std::collections::BTreeMap;

use nalgebra::{Isometry3, Point3, Unit, Vector3};
use truscal_geometry::calibration::PlaneCalibration;
use truscal_geometry::{Plane, ProbeModel};

use crate::calibrate::Motor;
use crate::session::PoseRow;

/// What is known of the calibration at some point of the association.
#[derive(Debug, Clone, Default)]
pub(crate) struct Known {
    /// `P_t(0)` in `R`, mm.
    pub tip_mm: Option<Point3<f64>>,
    /// `v_n` in `R`.
    pub needle_direction: Option<Unit<Vector3<f64>>>,
    /// `L_T_img(0, 0)` and spacing per plane.
    pub planes: BTreeMap<Plane, PlaneCalibration>,
    /// `v_p`, `n`, `c0` in `L`.
    pub probe: Option<ProbeModel>,
}

/// The motor values to predict at: the row's, or the row's with some set to zero.
#[derive(Debug, Clone, Copy)]
pub(crate) struct At {
    pub needle_mm: f64,
    pub probe_mm: f64,
    pub probe_deg: f64,
}

impl At {
    /// The row's motor values with `zero` set to 0.
    pub fn row_with_zero(row: &PoseRow, zero: Option<Motor>) -> At {
        let v = |m: Motor| if zero == Some(m) { 0.0 } else { m.value(row) };
        At {
            needle_mm: v(Motor::Needle),
            probe_mm: v(Motor::ProbeTranslation),
            probe_deg: v(Motor::ProbeRotation),
        }
    }
}

/// Motor values within this of zero need no model of their motor (recorded values carry the
/// motors' noise), mm or degrees.
const AT_ZERO: f64 = crate::calibrate::MOTOR_ZERO_TOLERANCE;

impl Known {
    /// `L_T_img(d_p, theta)` of `plane`, if what is known suffices for the motors `at`.
    fn image_to_flange(&self, plane: Plane, at: &At) -> Option<(Isometry3<f64>, PlaneCalibration)> {
        let pc = *self.planes.get(&plane)?;
        let still = at.probe_mm.abs() <= AT_ZERO && at.probe_deg.abs() <= AT_ZERO;
        let iso = if still {
            pc.image_to_flange.0
        } else {
            self.probe.as_ref()?.motion(at.probe_mm, at.probe_deg) * pc.image_to_flange.0
        };
        Some((iso, pc))
    }

    /// The needle-axis pixel of `plane` the kinematics give for the row's poses at the motors
    /// `at` (see the module docs); `None` where what is known does not suffice, or the point is
    /// off the plane.
    pub fn predict(&self, plane: Plane, row: &PoseRow, at: &At, max_elevation_mm: f64) -> Option<(f64, f64)> {
        let tip = self.tip_mm?;
        let (right, left) = (row.right?, row.left?);
        let (img_to_l, pc) = self.image_to_flange(plane, at)?;
        // R to the image plane's metric frame
        let r_to_img = img_to_l.inverse() * left.0.inverse() * right.0;
        let dir = self.needle_direction;
        let tip_r = if at.needle_mm.abs() <= AT_ZERO {
            tip
        } else {
            tip + dir?.into_inner() * at.needle_mm
        };
        let tip_img = r_to_img * tip_r;
        let px = |p: &Point3<f64>| pc.spacing.plane_mm_to_pixel(p);
        if plane == Plane::T {
            // the axis crossing on the shaft (behind the tip), where there is one
            if let Some(d) = dir {
                let d_img = r_to_img * d.into_inner();
                if d_img.z.abs() > 1e-6 {
                    let s = -tip_img.z / d_img.z;
                    if s < 0.0 {
                        return Some(px(&(tip_img + d_img * s)));
                    }
                }
            }
        }
        (tip_img.z.abs() <= max_elevation_mm).then(|| px(&tip_img))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::session::Motors;
    use truscal_geometry::{ImageToFlange, LeftFlangeToBase, PixelSpacing, RightFlangeToBase};

    fn row(right: Isometry3<f64>, left: Isometry3<f64>, needle_mm: f64) -> PoseRow {
        PoseRow {
            line: 2,
            frame: 0,
            time_s: None,
            motors: Motors {
                needle_mm: Some(needle_mm),
                probe_mm: Some(0.0),
                probe_deg: Some(0.0),
            },
            right: Some(RightFlangeToBase(right)),
            left: Some(LeftFlangeToBase(left)),
            s_image: None,
            t_image: None,
        }
    }

    /// The T crossing lies on the shaft where the axis meets the plane, the S point is the tip;
    /// a tip beyond the elevation limit is not predicted.
    #[test]
    fn crossing_and_tip() {
        let sp = PixelSpacing::new(0.1, 0.1).expect("spacing");
        let pc = PlaneCalibration {
            image_to_flange: ImageToFlange(Isometry3::identity()),
            spacing: sp,
        };
        let known = Known {
            tip_mm: Some(Point3::new(10.0, 20.0, 5.0)),
            needle_direction: Some(Unit::new_normalize(Vector3::new(0.0, 0.0, 1.0))),
            planes: [(Plane::S, pc), (Plane::T, pc)].into_iter().collect(),
            probe: None,
        };
        let r = row(Isometry3::identity(), Isometry3::identity(), 0.0);
        let at = At::row_with_zero(&r, None);
        // the needle points along +z with its tip 5 mm past the plane: crosses at (10, 20)
        let t = known.predict(Plane::T, &r, &at, 2.0).expect("crossing");
        assert!((t.0 - 100.0).abs() < 1e-9 && (t.1 - 200.0).abs() < 1e-9, "{t:?}");
        assert!(known.predict(Plane::S, &r, &at, 2.0).is_none());
        // advanced 4.5 mm back (needle_mm = -4.5): the tip 0.5 mm off the plane
        let back = row(Isometry3::identity(), Isometry3::identity(), -4.5);
        let at = At::row_with_zero(&back, None);
        let s = known.predict(Plane::S, &back, &at, 2.0).expect("tip");
        assert!((s.0 - 100.0).abs() < 1e-9, "{s:?}");
        // probe motion without a probe model: not predicted
        let mut moved = back.clone();
        moved.motors.probe_mm = Some(5.0);
        assert!(known
            .predict(Plane::S, &moved, &At::row_with_zero(&moved, None), 2.0)
            .is_none());
        assert!(known
            .predict(
                Plane::S,
                &moved,
                &At::row_with_zero(&moved, Some(Motor::ProbeTranslation)),
                2.0
            )
            .is_some());
    }
}
