//! The kinematic models of the two end-effectors (the seed paper's equations 1 and 2).
//!
//! Needle (eq. 1): the tip in the right flange `R` is `P(d_n) = P_t(0) + d_n * v_n`.
//!
//! Probe (eq. 2): an image plane's pose in the left flange `L` is
//! `L_T_img(d_p, theta) = Trans(d_p * v_p) * Rot(n, c0, theta) * L_T_img(0, 0)`,
//! where `Rot(n, c0, theta)` turns by `theta` (right-handed) about the axis of
//! direction `n` through `c0`, both given in `L` at `d_p = 0`.

use nalgebra::{Isometry3, Point3, Translation3, Unit, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::frames::{ImageToFlange, LeftFlangeToBase, PixelSpacing, RightFlangeToBase};

/// Motor states of the end-effectors, zero at their initial positions.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct MotorState {
    /// Needle translation `d_n` in mm.
    pub needle_mm: f64,
    /// Probe translation `d_p` in mm.
    pub probe_mm: f64,
    /// Probe rotation `theta` in degrees, right-handed about the rotation axis `n`.
    pub probe_deg: f64,
}

/// The needle end-effector: tip offset and translation direction, both in `R`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NeedleModel {
    /// `P_t(0)`: the needle tip at `d_n = 0`, in `R`, mm.
    pub tip_mm: Point3<f64>,
    /// `v_n`: unit direction in `R` the tip moves for a positive needle command.
    pub direction: Unit<Vector3<f64>>,
}

impl NeedleModel {
    /// `P(d_n)`: the tip in `R` (mm) after a needle translation of `needle_mm`.
    pub fn tip_in_flange(&self, needle_mm: f64) -> Point3<f64> {
        self.tip_mm + self.direction.into_inner() * needle_mm
    }

    /// The tip in the base `B` (mm) for the right-arm pose `b_t_r` and needle translation `needle_mm`.
    pub fn tip_in_base(&self, right: &RightFlangeToBase, needle_mm: f64) -> Point3<f64> {
        right.0 * self.tip_in_flange(needle_mm)
    }
}

/// The probe end-effector's motion: translation direction and rotation axis, all in `L`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProbeModel {
    /// `v_p`: unit direction in `L` the probe moves for a positive translation command.
    pub translation_direction: Unit<Vector3<f64>>,
    /// `n`: unit rotation axis in `L`; positive commands turn right-handed about it.
    pub rotation_axis: Unit<Vector3<f64>>,
    /// `c0`: a point on the rotation axis, in `L` at `d_p = 0`, mm.
    pub rotation_center_mm: Point3<f64>,
}

impl ProbeModel {
    /// `Trans(d_p * v_p) * Rot(n, c0, theta)`: the motion of the probe in `L` for the
    /// translation `probe_mm` (mm) and rotation `probe_deg` (degrees).
    pub fn motion(&self, probe_mm: f64, probe_deg: f64) -> Isometry3<f64> {
        let c0 = self.rotation_center_mm.coords;
        let rot = UnitQuaternion::from_axis_angle(&self.rotation_axis, probe_deg.to_radians());
        let about_c0 = Translation3::from(c0) * rot * Translation3::from(-c0);
        Translation3::from(self.translation_direction.into_inner() * probe_mm) * about_c0
    }

    /// `L_T_img(d_p, theta)` from `L_T_img(0, 0)`.
    pub fn image_to_flange(&self, at_zero: &ImageToFlange, probe_mm: f64, probe_deg: f64) -> ImageToFlange {
        ImageToFlange(self.motion(probe_mm, probe_deg) * at_zero.0)
    }
}

/// A pixel `(u, v)` of an image plane mapped to the base `B` (mm):
/// `B_T_L * L_T_img(d_p, theta) * [u*sx, v*sy, 0]`.
pub fn pixel_to_base(
    left: &LeftFlangeToBase,
    probe: &ProbeModel,
    image_to_flange_at_zero: &ImageToFlange,
    spacing: &PixelSpacing,
    motors: &MotorState,
    u: f64,
    v: f64,
) -> Point3<f64> {
    let img = probe.image_to_flange(image_to_flange_at_zero, motors.probe_mm, motors.probe_deg);
    left.0 * (img.0 * spacing.pixel_to_plane_mm(u, v))
}

/// A point in the base `B` (mm) expressed in an image plane's metric frame (mm; `z` is
/// the elevation, the signed distance off the plane) at the given probe motor state.
pub fn base_to_plane(
    left: &LeftFlangeToBase,
    probe: &ProbeModel,
    image_to_flange_at_zero: &ImageToFlange,
    motors: &MotorState,
    p_base: &Point3<f64>,
) -> Point3<f64> {
    let img = probe.image_to_flange(image_to_flange_at_zero, motors.probe_mm, motors.probe_deg);
    img.0
        .inverse_transform_point(&left.0.inverse_transform_point(p_base))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn probe() -> ProbeModel {
        ProbeModel {
            translation_direction: Vector3::z_axis(),
            rotation_axis: Vector3::z_axis(),
            rotation_center_mm: Point3::new(1.0, 2.0, 0.0),
        }
    }

    #[test]
    fn needle_moves_along_direction() {
        let n = NeedleModel {
            tip_mm: Point3::new(0.0, 0.0, 100.0),
            direction: Unit::new_normalize(Vector3::new(0.0, 1.0, 1.0)),
        };
        let d = n.tip_in_flange(10.0) - n.tip_in_flange(0.0);
        assert!((d.norm() - 10.0).abs() < 1e-12);
        assert!((d.normalize() - n.direction.into_inner()).norm() < 1e-12);
    }

    #[test]
    fn rotation_keeps_centre_fixed_and_is_right_handed() {
        let p = probe();
        let m = p.motion(0.0, 90.0);
        assert!((m * p.rotation_center_mm - p.rotation_center_mm).norm() < 1e-12);
        // A point +x of the centre goes +y under +90 degrees about +z.
        let q = m * Point3::new(2.0, 2.0, 0.0);
        assert!((q - Point3::new(1.0, 3.0, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn translation_applies_after_rotation() {
        let p = probe();
        let m = p.motion(5.0, 90.0);
        let q = m * p.rotation_center_mm;
        assert!((q - (p.rotation_center_mm + Vector3::new(0.0, 0.0, 5.0))).norm() < 1e-12);
    }

    #[test]
    fn pixel_to_base_inverts_base_to_plane() {
        let p = probe();
        let img = ImageToFlange(Isometry3::new(
            Vector3::new(3.0, 1.0, 50.0),
            Vector3::new(0.1, 0.2, 0.3),
        ));
        let left = LeftFlangeToBase(Isometry3::new(
            Vector3::new(400.0, 0.0, 300.0),
            Vector3::new(0.0, 1.0, 0.0),
        ));
        let sp = PixelSpacing::new(0.1, 0.12).expect("valid");
        let m = MotorState {
            needle_mm: 0.0,
            probe_mm: 12.0,
            probe_deg: -20.0,
        };
        let b = pixel_to_base(&left, &p, &img, &sp, &m, 123.0, 45.0);
        let back = base_to_plane(&left, &p, &img, &m, &b);
        assert!((back - sp.pixel_to_plane_mm(123.0, 45.0)).norm() < 1e-9);
    }
}
