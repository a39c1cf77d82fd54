//! Poses and frames as types.
//!
//! A transform named `AToB` maps points given in frame `A` to frame `B`
//! (the spec's `B_T_A`). Translations are in millimetres.

use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::GeometryError;

/// Largest accepted deviation of a recorded quaternion's norm from 1 before it is
/// rejected as "not a rotation" (recorders round to a few digits; anything further
/// off is a corrupt value, not rounding).
pub const QUATERNION_NORM_TOLERANCE: f64 = 1e-2;

/// `B_T_R`: right-arm flange (needle end-effector) to robot base.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RightFlangeToBase(pub Isometry3<f64>);

/// `B_T_L`: left-arm flange (probe end-effector) to robot base.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LeftFlangeToBase(pub Isometry3<f64>);

/// `L_T_img`: an image plane's metric frame (mm, `z = 0` in plane) to the left flange `L`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImageToFlange(pub Isometry3<f64>);

/// One of the two planes of the biplane probe.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum Plane {
    /// Sagittal plane (linear array, contains the probe's long axis).
    S,
    /// Transverse plane (convex array, across the probe's long axis).
    T,
}

impl Plane {
    /// Both planes, S first.
    pub const ALL: [Plane; 2] = [Plane::S, Plane::T];

    /// The plane's one-letter name as in the spec (`"S"`, `"T"`).
    pub fn as_str(self) -> &'static str {
        match self {
            Plane::S => "S",
            Plane::T => "T",
        }
    }
}

impl std::fmt::Display for Plane {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for Plane {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim() {
            "S" | "s" => Ok(Plane::S),
            "T" | "t" => Ok(Plane::T),
            other => Err(format!("plane must be S or T, got {other:?}")),
        }
    }
}

/// Pixel spacing of an image plane in mm per pixel: `x = u * sx_mm`, `y = v * sy_mm`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PixelSpacing {
    /// Millimetres per pixel along the columns' index `u` (image x).
    pub sx_mm: f64,
    /// Millimetres per pixel along the rows' index `v` (image y).
    pub sy_mm: f64,
}

impl PixelSpacing {
    /// A validated spacing: both values finite and positive.
    pub fn new(sx_mm: f64, sy_mm: f64) -> Result<Self, GeometryError> {
        if sx_mm.is_finite() && sy_mm.is_finite() && sx_mm > 0.0 && sy_mm > 0.0 {
            Ok(Self { sx_mm, sy_mm })
        } else {
            Err(GeometryError::BadSpacing(sx_mm, sy_mm))
        }
    }

    /// The plane-frame point (mm, `z = 0`) of pixel `(u, v)` (column, row; pixel centres at integers).
    pub fn pixel_to_plane_mm(&self, u: f64, v: f64) -> Point3<f64> {
        Point3::new(u * self.sx_mm, v * self.sy_mm, 0.0)
    }

    /// The pixel `(u, v)` of a plane-frame point (mm); its `z` (elevation) is dropped.
    pub fn plane_mm_to_pixel(&self, p: &Point3<f64>) -> (f64, f64) {
        (p.x / self.sx_mm, p.y / self.sy_mm)
    }
}

/// An isometry from a translation (mm) and a quaternion in ROS order `[qx, qy, qz, qw]`.
///
/// The quaternion is normalised; it is rejected when any component is not finite or
/// when its norm differs from 1 by more than [`QUATERNION_NORM_TOLERANCE`].
pub fn isometry_from_ros(t_mm: [f64; 3], q_xyzw: [f64; 4]) -> Result<Isometry3<f64>, GeometryError> {
    if t_mm.iter().any(|v| !v.is_finite()) {
        return Err(GeometryError::NotFinite { what: "translation" });
    }
    let [qx, qy, qz, qw] = q_xyzw;
    let norm = (qx * qx + qy * qy + qz * qz + qw * qw).sqrt();
    if !norm.is_finite() || (norm - 1.0).abs() > QUATERNION_NORM_TOLERANCE {
        return Err(GeometryError::BadQuaternion(qx, qy, qz, qw, norm));
    }
    let q = UnitQuaternion::from_quaternion(Quaternion::new(qw, qx, qy, qz));
    Ok(Isometry3::from_parts(
        Translation3::new(t_mm[0], t_mm[1], t_mm[2]),
        q,
    ))
}

/// The translation (mm) and ROS-order quaternion `[qx, qy, qz, qw]` of an isometry (`qw >= 0`).
pub fn isometry_to_ros(iso: &Isometry3<f64>) -> ([f64; 3], [f64; 4]) {
    let t = iso.translation.vector;
    let q = iso.rotation.quaternion();
    let s = if q.w < 0.0 { -1.0 } else { 1.0 };
    ([t.x, t.y, t.z], [s * q.i, s * q.j, s * q.k, s * q.w])
}

/// The 4x4 homogeneous matrix of an isometry as rows (mm).
pub fn isometry_to_rows(iso: &Isometry3<f64>) -> [[f64; 4]; 4] {
    let m = iso.to_homogeneous();
    let mut rows = [[0.0; 4]; 4];
    for (r, row) in rows.iter_mut().enumerate() {
        for (c, v) in row.iter_mut().enumerate() {
            *v = m[(r, c)];
        }
    }
    rows
}

/// The isometry of a 4x4 homogeneous matrix given as rows (mm).
///
/// The rotation block is projected onto the nearest rotation; a matrix whose last
/// row is not `[0, 0, 0, 1]`, or whose rotation block is far from orthonormal
/// (any entry of `R^T R - I` above 1e-3) or a reflection, is rejected.
pub fn isometry_from_rows(rows: &[[f64; 4]; 4]) -> Result<Isometry3<f64>, GeometryError> {
    if rows.iter().flatten().any(|v| !v.is_finite()) {
        return Err(GeometryError::NotFinite { what: "matrix" });
    }
    let last = rows[3];
    if last[0].abs() > 1e-9 || last[1].abs() > 1e-9 || last[2].abs() > 1e-9 || (last[3] - 1.0).abs() > 1e-9 {
        return Err(GeometryError::Degenerate {
            solver: "isometry_from_rows",
            why: format!("last row {last:?} is not [0, 0, 0, 1]"),
        });
    }
    let r = nalgebra::Matrix3::from_fn(|i, j| rows[i][j]);
    let err = (r.transpose() * r - nalgebra::Matrix3::identity()).abs().max();
    if err > 1e-3 || r.determinant() < 0.0 {
        return Err(GeometryError::Degenerate {
            solver: "isometry_from_rows",
            why: format!("rotation block is not a rotation (orthonormality error {err:.2e})"),
        });
    }
    let rot = nearest_rotation(&r);
    Ok(Isometry3::from_parts(
        Translation3::from(Vector3::new(rows[0][3], rows[1][3], rows[2][3])),
        UnitQuaternion::from_rotation_matrix(&rot),
    ))
}

/// The rotation nearest to `m` in the Frobenius norm (`U V^T` of its SVD, reflection guarded).
pub fn nearest_rotation(m: &nalgebra::Matrix3<f64>) -> nalgebra::Rotation3<f64> {
    let svd = m.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return nalgebra::Rotation3::identity();
    };
    let mut d = nalgebra::Matrix3::identity();
    if (u * v_t).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    nalgebra::Rotation3::from_matrix_unchecked(u * d * v_t)
}

/// Angle in degrees of the rotation between two orientations.
pub fn rotation_angle_deg(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> f64 {
    a.angle_to(b).to_degrees()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ros_round_trip_and_rows_round_trip() {
        let iso = isometry_from_ros([1.0, -2.0, 3.5], [0.1, 0.2, 0.3, 0.9273618495495703]).expect("valid");
        let (t, q) = isometry_to_ros(&iso);
        let back = isometry_from_ros(t, q).expect("valid");
        assert!((back.to_homogeneous() - iso.to_homogeneous()).abs().max() < 1e-12);
        let rows = isometry_to_rows(&iso);
        let back = isometry_from_rows(&rows).expect("valid");
        assert!((back.to_homogeneous() - iso.to_homogeneous()).abs().max() < 1e-12);
        assert_eq!(rows[3], [0.0, 0.0, 0.0, 1.0]);
    }

    #[test]
    fn zero_or_nan_quaternion_is_rejected() {
        assert!(matches!(
            isometry_from_ros([0.0; 3], [0.0; 4]),
            Err(GeometryError::BadQuaternion(..))
        ));
        assert!(isometry_from_ros([0.0; 3], [f64::NAN, 0.0, 0.0, 1.0]).is_err());
        assert!(isometry_from_ros([0.0; 3], [0.0, 0.0, 0.0, 2.0]).is_err());
        assert!(isometry_from_ros([f64::INFINITY, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]).is_err());
    }

    #[test]
    fn ros_order_means_w_last() {
        // 90 degrees about z: (qx, qy, qz, qw) = (0, 0, sin 45, cos 45).
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let iso = isometry_from_ros([0.0; 3], [0.0, 0.0, h, h]).expect("valid");
        let p = iso * Point3::new(1.0, 0.0, 0.0);
        assert!((p - Point3::new(0.0, 1.0, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn spacing_validation_and_pixel_mapping() {
        assert!(PixelSpacing::new(0.0, 0.1).is_err());
        assert!(PixelSpacing::new(0.1, f64::NAN).is_err());
        let s = PixelSpacing::new(0.1, 0.2).expect("valid");
        let p = s.pixel_to_plane_mm(10.0, 5.0);
        assert!((p - Point3::new(1.0, 1.0, 0.0)).norm() < 1e-12);
        let (u, v) = s.plane_mm_to_pixel(&p);
        assert!((u - 10.0).abs() < 1e-12 && (v - 5.0).abs() < 1e-12);
    }
}
