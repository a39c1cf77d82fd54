//! Image-plane-to-flange registration `L_T_img(0, 0)` (procedure 2 of the seed paper).
//!
//! Input: pairs of a pixel `(u_i, v_i)` (column, row; pixel centres at integers) of one
//! image plane and the same physical point `p_i` in the left flange `L` (mm; in the paper
//! the calibrated needle tip mapped through `B_T_L^-1 B_T_R`, at `d_p = 0, theta = 0`).
//! The model (session spec) is
//!
//! ```text
//! p_i = R q_i + t,   q_i = (u_i * sx, v_i * sy, 0)     (plane metric frame, mm)
//! ```
//!
//! with `(R, t)` = `L_T_img(0, 0)` and `(sx, sy)` the pixel spacing (mm per pixel). The
//! residual of a pair is the 3D distance `|R q_i + t - p_i|` (mm).
//!
//! **Known spacing** ([`register_known_spacing`]): the closed-form least-squares rigid fit
//! of Arun et al. / Umeyama (without scale). With centroids `q̄`, `p̄` and
//! `H = sum (q_i - q̄)(p_i - p̄)^T = U S V^T`, `R = V D U^T` where
//! `D = diag(1, 1, sign det(V U^T))` flips the axis of the smallest singular value. The
//! source points are planar (`z = 0`), so `H` has rank 2 and the third axis of `R` (the
//! plane normal in `L`) comes entirely from this reflection guard. `t = p̄ - R q̄`.
//!
//! **Unknown spacing** ([`register_unknown_spacing`]): first the linear least-squares affine
//! map `p = a u + b v + t` (a `3 x 3` matrix `[a b t]`, solved on centred pixels by SVD);
//! then `sx = |a|`, `sy = |b|`, `R0` = the rotation nearest to `[a/sx, b/sy, a x b / |a x b|]`
//! and `t0 = p̄ - R0 q̄`; finally a Levenberg-Marquardt refinement of
//! `(omega, t, sx, sy)` with `R = exp([omega]x) R0` on the 3D residuals
//! `R q_i + t - p_i`. Its Jacobian is analytic:
//! `d/d omega = -[R q_i]x J_l(omega)` (left Jacobian of SO(3)), `d/dt = I`,
//! `d/dsx = R e_x u_i`, `d/dsy = R e_y v_i`.
//!
//! Both reject outliers iteratively on the 3D residuals (see [`crate::robust`]). The pixels
//! must not be collinear: the ratio of the second to the first singular value of the
//! centred pixel coordinates must be at least [`MIN_PIXEL_SPREAD_RATIO`].

use levenberg_marquardt::LeastSquaresProblem;
use nalgebra::{
    DMatrix, DVector, Dyn, Isometry3, Matrix2, Matrix3, Owned, Point3, Rotation3, Translation3,
    UnitQuaternion, Vector3,
};
use serde::{Serialize, Serializer};

use crate::frames::{isometry_to_rows, nearest_rotation, ImageToFlange, PixelSpacing};
use crate::robust::{below, fit_with_rejection, masked_rms_max};
use crate::solver::{minimize, SolverReport};
use crate::GeometryError;

const KNOWN: &str = "register_known_spacing";
const UNKNOWN: &str = "register_unknown_spacing";

/// Smallest accepted ratio of the second to the first singular value of the centred pixel
/// coordinates; below it the pixels are (nearly) collinear and the plane's orientation
/// about that line is undetermined.
pub const MIN_PIXEL_SPREAD_RATIO: f64 = 1e-2;

/// Options of [`register_known_spacing`] and [`register_unknown_spacing`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RegistrationOptions {
    /// Outlier threshold `k` on the 3D residuals (`mean + k * sd` of the inliers).
    /// Default 3.0; non-positive disables.
    pub outlier_sigma: f64,
    /// Most rejection rounds (each refits). Default 3; 0 disables rejection.
    pub max_rejection_rounds: usize,
    /// Fewest pairs accepted (and fewest inliers rejection may leave). Default 6; values
    /// below 3 are treated as 3.
    pub min_points: usize,
    /// Start the rejection from the least-median-of-squares fit of minimal subsets (3 pairs with known spacing, 4 with unknown)
    /// instead of the least-squares fit of all (see [`crate::robust`]): survives gross
    /// outliers such as decoy detections. Default true; only used while rejection is enabled.
    pub robust_start: bool,
}

impl Default for RegistrationOptions {
    fn default() -> Self {
        Self {
            outlier_sigma: 3.0,
            max_rejection_rounds: 3,
            min_points: 6,
            robust_start: true,
        }
    }
}

/// Result of a registration.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RegistrationReport {
    /// `L_T_img(0, 0)`: plane metric frame (mm) to left flange `L` (serialised as the rows of
    /// its 4x4 matrix, as in `calibration.json`).
    #[serde(serialize_with = "serialize_rows")]
    pub image_to_flange: ImageToFlange,
    /// The pixel spacing used (known) or estimated (unknown), mm per pixel.
    pub spacing: PixelSpacing,
    /// Per pair (all pairs, input order): `|L_T_img * (u sx, v sy, 0) - p|`, mm.
    pub residuals_mm: Vec<f64>,
    /// Per pair: kept by the outlier rejection.
    pub inliers: Vec<bool>,
    /// RMS residual over the inliers, mm.
    pub rms_mm: f64,
    /// Largest residual over the inliers, mm.
    pub max_mm: f64,
    /// Ratio of the second to the first singular value of the inliers' centred pixels.
    pub pixel_spread_ratio: f64,
    /// The Levenberg-Marquardt refinement of the final fit (unknown spacing only).
    pub solver: Option<SolverReport>,
}

fn serialize_rows<S: Serializer>(x: &ImageToFlange, s: S) -> Result<S::Ok, S::Error> {
    isometry_to_rows(&x.0).serialize(s)
}

/// Checks lengths, finiteness and count; returns the effective minimum count.
fn validate(
    solver: &'static str,
    pixels: &[(f64, f64)],
    points: &[Point3<f64>],
    opts: &RegistrationOptions,
) -> Result<usize, GeometryError> {
    if pixels.len() != points.len() {
        return Err(GeometryError::LengthMismatch {
            solver,
            a: pixels.len(),
            b: points.len(),
        });
    }
    if pixels.iter().any(|(u, v)| !u.is_finite() || !v.is_finite()) {
        return Err(GeometryError::NotFinite { what: "pixel" });
    }
    if points.iter().any(|p| !p.coords.iter().all(|c| c.is_finite())) {
        return Err(GeometryError::NotFinite {
            what: "point in flange",
        });
    }
    let need = opts.min_points.max(3);
    if pixels.len() < need {
        return Err(GeometryError::TooFew {
            solver,
            got: pixels.len(),
            need,
        });
    }
    Ok(need)
}

/// Indices of the set mask entries.
fn selected(mask: &[bool]) -> Vec<usize> {
    mask.iter()
        .enumerate()
        .filter(|(_, &m)| m)
        .map(|(i, _)| i)
        .collect()
}

/// Second over first singular value of the centred selected pixels; `Degenerate` below the limit.
fn pixel_spread(solver: &'static str, pixels: &[(f64, f64)], idx: &[usize]) -> Result<f64, GeometryError> {
    let n = idx.len() as f64;
    let (mu, mv) = idx
        .iter()
        .fold((0.0, 0.0), |(a, b), &i| (a + pixels[i].0, b + pixels[i].1));
    let (mu, mv) = (mu / n, mv / n);
    let mut c = Matrix2::zeros();
    for &i in idx {
        let d = nalgebra::Vector2::new(pixels[i].0 - mu, pixels[i].1 - mv);
        c += d * d.transpose();
    }
    let eig = c.symmetric_eigenvalues();
    let (lo, hi) = (eig.min().max(0.0), eig.max());
    let ratio = if hi > 0.0 { (lo / hi).sqrt() } else { 0.0 };
    if below(ratio, MIN_PIXEL_SPREAD_RATIO) {
        return Err(GeometryError::Degenerate {
            solver,
            why: format!(
                "pixels are collinear: singular value ratio {ratio:.3e} of the centred pixels is below \
                 {MIN_PIXEL_SPREAD_RATIO:.0e}"
            ),
        });
    }
    Ok(ratio)
}

/// Least-squares rotation taking the centred `src` onto the centred `dst` (Arun/Umeyama)
/// and whether the reflection guard had to flip an axis.
pub(crate) fn kabsch(src: &[Vector3<f64>], dst: &[Vector3<f64>]) -> (Rotation3<f64>, bool) {
    let mut h = Matrix3::zeros();
    for (q, p) in src.iter().zip(dst) {
        h += q * p.transpose();
    }
    let svd = h.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return (Rotation3::identity(), false);
    };
    let v = v_t.transpose();
    let mut d = Matrix3::identity();
    let flip = (v * u.transpose()).determinant() < 0.0;
    if flip {
        // Sorted descending: the last singular value is the smallest.
        d[(2, 2)] = -1.0;
    }
    (Rotation3::from_matrix_unchecked(v * d * u.transpose()), flip)
}

fn plane_point(px: (f64, f64), sp: &PixelSpacing) -> Vector3<f64> {
    Vector3::new(px.0 * sp.sx_mm, px.1 * sp.sy_mm, 0.0)
}

fn residuals_of(
    iso: &Isometry3<f64>,
    sp: &PixelSpacing,
    pixels: &[(f64, f64)],
    pts: &[Point3<f64>],
) -> Vec<f64> {
    pixels
        .iter()
        .zip(pts)
        .map(|(&px, p)| (iso * Point3::from(plane_point(px, sp)) - p).norm())
        .collect()
}

/// Closed-form rigid fit of the selected pairs with known spacing.
fn rigid_fit(pixels: &[(f64, f64)], pts: &[Point3<f64>], sp: &PixelSpacing, idx: &[usize]) -> Isometry3<f64> {
    let n = idx.len() as f64;
    let qbar = idx
        .iter()
        .map(|&i| plane_point(pixels[i], sp))
        .sum::<Vector3<f64>>()
        / n;
    let pbar = idx.iter().map(|&i| pts[i].coords).sum::<Vector3<f64>>() / n;
    let src: Vec<_> = idx.iter().map(|&i| plane_point(pixels[i], sp) - qbar).collect();
    let dst: Vec<_> = idx.iter().map(|&i| pts[i].coords - pbar).collect();
    let (r, _) = kabsch(&src, &dst);
    Isometry3::from_parts(
        Translation3::from(pbar - r * qbar),
        UnitQuaternion::from_rotation_matrix(&r),
    )
}

/// `L_T_img(0, 0)` from pixel / flange-point pairs of one plane with known pixel spacing
/// (closed form; see the module docs).
///
/// # Errors
/// [`GeometryError::LengthMismatch`], [`GeometryError::NotFinite`],
/// [`GeometryError::BadSpacing`], [`GeometryError::TooFew`] (fewer than `opts.min_points`
/// pairs) and [`GeometryError::Degenerate`] (collinear pixels; the message names the ratio).
pub fn register_known_spacing(
    pixels: &[(f64, f64)],
    points_in_flange_mm: &[Point3<f64>],
    spacing: PixelSpacing,
    opts: &RegistrationOptions,
) -> Result<RegistrationReport, GeometryError> {
    let need = validate(KNOWN, pixels, points_in_flange_mm, opts)?;
    let spacing = PixelSpacing::new(spacing.sx_mm, spacing.sy_mm)?;
    let robust = fit_with_rejection(
        pixels.len(),
        need,
        opts.outlier_sigma,
        opts.max_rejection_rounds,
        opts.robust_start.then_some(3),
        |mask: &[bool]| {
            let idx = selected(mask);
            let ratio = pixel_spread(KNOWN, pixels, &idx)?;
            let iso = rigid_fit(pixels, points_in_flange_mm, &spacing, &idx);
            let res = residuals_of(&iso, &spacing, pixels, points_in_flange_mm);
            Ok(((iso, ratio), res))
        },
    )?;
    let (iso, ratio) = robust.model;
    let (rms, max) = masked_rms_max(&robust.residuals, &robust.inliers);
    Ok(RegistrationReport {
        image_to_flange: ImageToFlange(iso),
        spacing,
        residuals_mm: robust.residuals,
        inliers: robust.inliers,
        rms_mm: rms,
        max_mm: max,
        pixel_spread_ratio: ratio,
        solver: None,
    })
}

/// The indices of all the pairs a minimal solver takes: `None` if the lengths differ, fewer
/// than 3 pairs are given or a value is not finite.
fn minimal_set(pixels: &[(f64, f64)], points_in_flange_mm: &[Point3<f64>]) -> Option<Vec<usize>> {
    let finite = pixels.iter().all(|p| p.0.is_finite() && p.1.is_finite())
        && points_in_flange_mm
            .iter()
            .all(|p| p.coords.iter().all(|x| x.is_finite()));
    (pixels.len() == points_in_flange_mm.len() && pixels.len() >= 3 && finite)
        .then(|| (0..pixels.len()).collect())
}

/// Closed-form `L_T_img(0, 0)` of all the given pixel / flange-point pairs with known spacing
/// (least squares, no rejection): the minimal solver of a robust search over candidate pixels
/// (three pairs upward). `None` if the lengths differ, fewer than 3 pairs are given or a value
/// is not finite.
pub fn rigid_image_to_flange(
    pixels: &[(f64, f64)],
    points_in_flange_mm: &[Point3<f64>],
    spacing: &PixelSpacing,
) -> Option<ImageToFlange> {
    let idx = minimal_set(pixels, points_in_flange_mm)?;
    Some(ImageToFlange(rigid_fit(
        pixels,
        points_in_flange_mm,
        spacing,
        &idx,
    )))
}

/// Linear (affine) `L_T_img(0, 0)` and pixel spacing of all the given pairs, no refinement and
/// no rejection: the minimal solver of a robust search where the spacing is unknown (three
/// pairs upward). `None` if the lengths differ, fewer than 3 pairs are given, a value is not
/// finite or the pixels are collinear.
pub fn affine_image_to_flange(
    pixels: &[(f64, f64)],
    points_in_flange_mm: &[Point3<f64>],
) -> Option<(ImageToFlange, PixelSpacing)> {
    let idx = minimal_set(pixels, points_in_flange_mm)?;
    let (r, t, sx, sy) = affine_init(pixels, points_in_flange_mm, &idx).ok()?;
    let iso = Isometry3::from_parts(Translation3::from(t), UnitQuaternion::from_rotation_matrix(&r));
    Some((ImageToFlange(iso), PixelSpacing::new(sx, sy).ok()?))
}

/// `[w]x`, the cross-product matrix.
fn skew(w: &Vector3<f64>) -> Matrix3<f64> {
    w.cross_matrix()
}

/// Left Jacobian of SO(3) at the rotation vector `w`: `exp(w + d) ~ exp(J_l(w) d) exp(w)`.
pub(crate) fn left_jacobian(w: &Vector3<f64>) -> Matrix3<f64> {
    let th = w.norm();
    let k = skew(w);
    let (a, b) = if th < 1e-5 {
        (0.5 - th * th / 24.0, 1.0 / 6.0 - th * th / 120.0)
    } else {
        ((1.0 - th.cos()) / (th * th), (th - th.sin()) / (th * th * th))
    };
    Matrix3::identity() + k * a + k * k * b
}

/// The unknown-spacing refinement: parameters `[omega(3), t(3), sx, sy]`.
pub(crate) struct SpacingProblem {
    /// Pixels of the pairs in the problem.
    pub px: Vec<(f64, f64)>,
    /// Points in `L` (mm) of the pairs in the problem.
    pub pts: Vec<Vector3<f64>>,
    /// Base rotation `R0`.
    pub r0: Rotation3<f64>,
    /// Current parameters.
    pub x: DVector<f64>,
}

impl SpacingProblem {
    fn rotation(&self) -> Rotation3<f64> {
        Rotation3::new(Vector3::new(self.x[0], self.x[1], self.x[2])) * self.r0
    }

    fn isometry(&self) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(self.x[3], self.x[4], self.x[5]),
            UnitQuaternion::from_rotation_matrix(&self.rotation()),
        )
    }
}

impl LeastSquaresProblem<f64, Dyn, Dyn> for SpacingProblem {
    type ResidualStorage = Owned<f64, Dyn>;
    type JacobianStorage = Owned<f64, Dyn, Dyn>;
    type ParameterStorage = Owned<f64, Dyn>;

    fn set_params(&mut self, x: &DVector<f64>) {
        self.x.copy_from(x);
    }

    fn params(&self) -> DVector<f64> {
        self.x.clone()
    }

    fn residuals(&self) -> Option<DVector<f64>> {
        let r = self.rotation();
        let t = Vector3::new(self.x[3], self.x[4], self.x[5]);
        let mut out = DVector::zeros(3 * self.px.len());
        for (i, (&(u, v), p)) in self.px.iter().zip(&self.pts).enumerate() {
            let e = r * Vector3::new(u * self.x[6], v * self.x[7], 0.0) + t - p;
            out.fixed_rows_mut::<3>(3 * i).copy_from(&e);
        }
        Some(out)
    }

    fn jacobian(&self) -> Option<DMatrix<f64>> {
        let w = Vector3::new(self.x[0], self.x[1], self.x[2]);
        let r = self.rotation();
        let jl = left_jacobian(&w);
        let (cx, cy) = (
            r.matrix().column(0).into_owned(),
            r.matrix().column(1).into_owned(),
        );
        let mut j = DMatrix::zeros(3 * self.px.len(), 8);
        for (i, &(u, v)) in self.px.iter().enumerate() {
            let rq = r * Vector3::new(u * self.x[6], v * self.x[7], 0.0);
            let dw = -skew(&rq) * jl;
            let row = 3 * i;
            j.fixed_view_mut::<3, 3>(row, 0).copy_from(&dw);
            j.fixed_view_mut::<3, 3>(row, 3).copy_from(&Matrix3::identity());
            j.fixed_view_mut::<3, 1>(row, 6).copy_from(&(cx * u));
            j.fixed_view_mut::<3, 1>(row, 7).copy_from(&(cy * v));
        }
        Some(j)
    }
}

/// Linear affine initialisation of the selected pairs: `(R0, t0, sx, sy)`.
fn affine_init(
    pixels: &[(f64, f64)],
    pts: &[Point3<f64>],
    idx: &[usize],
) -> Result<(Rotation3<f64>, Vector3<f64>, f64, f64), GeometryError> {
    let n = idx.len();
    let nf = n as f64;
    let (mu, mv) = idx
        .iter()
        .fold((0.0, 0.0), |(a, b), &i| (a + pixels[i].0, b + pixels[i].1));
    let (mu, mv) = (mu / nf, mv / nf);
    let pbar = idx.iter().map(|&i| pts[i].coords).sum::<Vector3<f64>>() / nf;
    let mut a = DMatrix::zeros(n, 2);
    let mut b = DMatrix::zeros(n, 3);
    for (k, &i) in idx.iter().enumerate() {
        a[(k, 0)] = pixels[i].0 - mu;
        a[(k, 1)] = pixels[i].1 - mv;
        for c in 0..3 {
            b[(k, c)] = pts[i].coords[c] - pbar[c];
        }
    }
    let x = a
        .svd(true, true)
        .solve(&b, 0.0)
        .map_err(|why| GeometryError::Degenerate {
            solver: UNKNOWN,
            why: why.to_string(),
        })?;
    let col_a = Vector3::new(x[(0, 0)], x[(0, 1)], x[(0, 2)]);
    let col_b = Vector3::new(x[(1, 0)], x[(1, 1)], x[(1, 2)]);
    let (sx, sy) = (col_a.norm(), col_b.norm());
    let normal = col_a.cross(&col_b);
    if !(sx > 0.0 && sy > 0.0 && normal.norm() > 1e-12 * sx * sy) {
        return Err(GeometryError::Degenerate {
            solver: UNKNOWN,
            why: format!("affine map has degenerate columns (|a| = {sx:.3e}, |b| = {sy:.3e} mm/px)"),
        });
    }
    let m = Matrix3::from_columns(&[col_a / sx, col_b / sy, normal.normalize()]);
    let r0 = nearest_rotation(&m);
    let qbar = Vector3::new(mu * sx, mv * sy, 0.0);
    Ok((r0, pbar - r0 * qbar, sx, sy))
}

/// `L_T_img(0, 0)` and the pixel spacing from pixel / flange-point pairs of one plane
/// (linear affine initialisation, then Levenberg-Marquardt; see the module docs).
///
/// # Errors
/// [`GeometryError::LengthMismatch`], [`GeometryError::NotFinite`], [`GeometryError::TooFew`]
/// (fewer than `opts.min_points` pairs), [`GeometryError::Degenerate`] (collinear pixels, the
/// message names the ratio) and [`GeometryError::BadSpacing`] (the refinement ended at a
/// non-positive spacing).
pub fn register_unknown_spacing(
    pixels: &[(f64, f64)],
    points_in_flange_mm: &[Point3<f64>],
    opts: &RegistrationOptions,
) -> Result<RegistrationReport, GeometryError> {
    let need = validate(UNKNOWN, pixels, points_in_flange_mm, opts)?;
    let robust = fit_with_rejection(
        pixels.len(),
        need,
        opts.outlier_sigma,
        opts.max_rejection_rounds,
        opts.robust_start.then_some(4),
        |mask: &[bool]| {
            let idx = selected(mask);
            let ratio = pixel_spread(UNKNOWN, pixels, &idx)?;
            let (r0, t0, sx, sy) = affine_init(pixels, points_in_flange_mm, &idx)?;
            let problem = SpacingProblem {
                px: idx.iter().map(|&i| pixels[i]).collect(),
                pts: idx.iter().map(|&i| points_in_flange_mm[i].coords).collect(),
                r0,
                x: DVector::from_vec(vec![0.0, 0.0, 0.0, t0.x, t0.y, t0.z, sx, sy]),
            };
            let (problem, report) = minimize(problem);
            let spacing = PixelSpacing::new(problem.x[6], problem.x[7])?;
            let iso = problem.isometry();
            let res = residuals_of(&iso, &spacing, pixels, points_in_flange_mm);
            Ok(((iso, spacing, ratio, report), res))
        },
    )?;
    let (iso, spacing, ratio, report) = robust.model;
    let (rms, max) = masked_rms_max(&robust.residuals, &robust.inliers);
    Ok(RegistrationReport {
        image_to_flange: ImageToFlange(iso),
        spacing,
        residuals_mm: robust.residuals,
        inliers: robust.inliers,
        rms_mm: rms,
        max_mm: max,
        pixel_spread_ratio: ratio,
        solver: Some(report),
    })
}

#[cfg(test)]
#[path = "registration_tests.rs"]
mod tests;
