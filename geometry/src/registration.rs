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
mod tests {
    use super::*;
    use crate::testutil::{gauss, gauss3, random_isometry, rng};
    use levenberg_marquardt::differentiate_numerically;
    use proptest::prelude::*;
    use rand::Rng;
    use rand_chacha::ChaCha8Rng;

    const SX: f64 = 0.10;
    const SY: f64 = 0.12;

    fn truth() -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(12.0, -25.0, 140.0),
            UnitQuaternion::from_euler_angles(1.2, -0.4, 2.5),
        )
    }

    fn spacing() -> PixelSpacing {
        PixelSpacing::new(SX, SY).expect("valid")
    }

    /// `n` pairs uniform over an 80 x 60 mm field (800 x 500 px at 0.10 x 0.12 mm/px), pixel
    /// noise `px_sigma` (per coordinate) and point noise `mm_sigma` (per coordinate).
    fn pairs(
        g: &mut ChaCha8Rng,
        n: usize,
        px_sigma: f64,
        mm_sigma: f64,
    ) -> (Vec<(f64, f64)>, Vec<Point3<f64>>) {
        let t = truth();
        let mut px = Vec::new();
        let mut pts = Vec::new();
        for _ in 0..n {
            let (u, v) = (g.random_range(0.0..800.0), g.random_range(0.0..500.0));
            let p = t * Point3::new(u * SX, v * SY, 0.0) + gauss3(g, mm_sigma);
            px.push((u + gauss(g, px_sigma), v + gauss(g, px_sigma)));
            pts.push(p);
        }
        (px, pts)
    }

    fn rot_err_deg(a: &Isometry3<f64>, b: &Isometry3<f64>) -> f64 {
        a.rotation.angle_to(&b.rotation).to_degrees()
    }

    #[test]
    fn known_spacing_exact_and_reflection_guard_sets_third_axis() {
        // Planar sources: H has rank 2, the normal comes from the guard. Over 20 seeds the
        // plain U V^T would be a reflection for some of them; the guarded one never is.
        let mut flips = 0;
        for seed in 0..20 {
            let (px, pts) = pairs(&mut rng(seed), 10, 0.0, 0.0);
            let idx: Vec<usize> = (0..10).collect();
            let sp = spacing();
            let qbar = idx.iter().map(|&i| plane_point(px[i], &sp)).sum::<Vector3<f64>>() / 10.0;
            let pbar = idx.iter().map(|&i| pts[i].coords).sum::<Vector3<f64>>() / 10.0;
            let src: Vec<_> = idx.iter().map(|&i| plane_point(px[i], &sp) - qbar).collect();
            let dst: Vec<_> = idx.iter().map(|&i| pts[i].coords - pbar).collect();
            let (r, flip) = kabsch(&src, &dst);
            flips += usize::from(flip);
            assert!((r.matrix().determinant() - 1.0).abs() < 1e-12);
            let rep =
                register_known_spacing(&px, &pts, sp, &RegistrationOptions::default()).expect("solvable");
            let est = rep.image_to_flange.0;
            let z_est = est.rotation * Vector3::z();
            let z_true = truth().rotation * Vector3::z();
            assert!(
                (z_est - z_true).norm() < 1e-9,
                "seed {seed}: plane normal {z_est:?}"
            );
            assert!(rot_err_deg(&est, &truth()) < 1e-7);
            assert!((est.translation.vector - truth().translation.vector).norm() < 1e-9);
            assert!(rep.rms_mm < 1e-9 && rep.solver.is_none());
        }
        assert!(flips > 0, "the guard was never exercised");
    }

    /// 30 pairs, 0.3 px pixel noise and 0.05 mm point noise: rotation within 0.2 deg,
    /// translation within 0.2 mm (known spacing), over 20 seeds.
    #[test]
    fn known_spacing_noisy_within_tolerance() {
        for seed in 0..20 {
            let (px, pts) = pairs(&mut rng(1000 + seed), 30, 0.3, 0.05);
            let rep =
                register_known_spacing(&px, &pts, spacing(), &RegistrationOptions::default()).expect("ok");
            let est = rep.image_to_flange.0;
            let er = rot_err_deg(&est, &truth());
            let et = (est.translation.vector - truth().translation.vector).norm();
            assert!(er < 0.2, "seed {seed}: rotation error {er:.4} deg");
            assert!(et < 0.2, "seed {seed}: translation error {et:.4} mm");
            assert!(
                rep.rms_mm > 0.02 && rep.rms_mm < 0.2,
                "seed {seed}: rms {}",
                rep.rms_mm
            );
        }
    }

    #[test]
    fn unknown_spacing_exact() {
        let (px, pts) = pairs(&mut rng(7), 12, 0.0, 0.0);
        let rep = register_unknown_spacing(&px, &pts, &RegistrationOptions::default()).expect("ok");
        assert!(rot_err_deg(&rep.image_to_flange.0, &truth()) < 1e-6);
        assert!((rep.image_to_flange.0.translation.vector - truth().translation.vector).norm() < 1e-7);
        assert!((rep.spacing.sx_mm - SX).abs() < 1e-10 && (rep.spacing.sy_mm - SY).abs() < 1e-10);
        assert!(rep.rms_mm < 1e-8);
    }

    /// 30 pairs, 0.3 px / 0.05 mm noise: rotation within 0.2 deg, translation within 0.2 mm,
    /// both spacings within 0.5 %, refinement converged and not worse than its start.
    #[test]
    fn unknown_spacing_noisy_within_tolerance() {
        for seed in 0..20 {
            let (px, pts) = pairs(&mut rng(2000 + seed), 30, 0.3, 0.05);
            let rep = register_unknown_spacing(&px, &pts, &RegistrationOptions::default()).expect("ok");
            let est = rep.image_to_flange.0;
            let er = rot_err_deg(&est, &truth());
            let et = (est.translation.vector - truth().translation.vector).norm();
            let esx = (rep.spacing.sx_mm / SX - 1.0).abs();
            let esy = (rep.spacing.sy_mm / SY - 1.0).abs();
            assert!(er < 0.2, "seed {seed}: rotation error {er:.4} deg");
            assert!(et < 0.2, "seed {seed}: translation error {et:.4} mm");
            assert!(
                esx < 0.005 && esy < 0.005,
                "seed {seed}: spacing errors {esx:.5}, {esy:.5}"
            );
            let s = rep.solver.as_ref().expect("refined");
            assert!(s.converged, "seed {seed}: {s:?}");
            assert!(s.final_cost <= s.initial_cost);
        }
    }

    /// 3 of 30 pairs (10 %) with the pixel 20-60 px off are rejected; tolerances still hold.
    #[test]
    fn gross_outliers_are_rejected() {
        for seed in 0..10 {
            let mut g = rng(3000 + seed);
            let (mut px, pts) = pairs(&mut g, 30, 0.3, 0.05);
            let bad = [1usize, 11, 25];
            for &i in &bad {
                let a = g.random_range(0.0..std::f64::consts::TAU);
                let d = g.random_range(20.0..60.0);
                px[i].0 += d * a.cos();
                px[i].1 += d * a.sin();
            }
            for known in [true, false] {
                let rep = if known {
                    register_known_spacing(&px, &pts, spacing(), &RegistrationOptions::default())
                } else {
                    register_unknown_spacing(&px, &pts, &RegistrationOptions::default())
                }
                .expect("ok");
                for &i in &bad {
                    assert!(!rep.inliers[i], "seed {seed} known {known}: outlier {i} kept");
                }
                let est = rep.image_to_flange.0;
                assert!(rot_err_deg(&est, &truth()) < 0.2, "seed {seed} known {known}");
                assert!((est.translation.vector - truth().translation.vector).norm() < 0.2);
                assert_eq!(rep.residuals_mm.len(), 30);
            }
        }
    }

    /// 10 % decoys: 3 of 30 pairs (random ones) with the pixel 20-300 px (2-30 mm) off in a
    /// random direction, 10 seeds, known and unknown spacing. With the default (LMedS start,
    /// then 3-sigma) every seed meets the clean tolerances of the `*_noisy_within_tolerance`
    /// tests (rotation 0.2 deg, translation 0.2 mm, spacing 0.5 %) and rejects every decoy;
    /// without rejection (`outlier_sigma = inf`) no seed does.
    #[test]
    fn decoy_outliers_within_clean_tolerance_only_with_rejection() {
        // (rotation deg, translation mm, spacing relative) of a report.
        let errs = |rep: &RegistrationReport| {
            let est = rep.image_to_flange.0;
            (
                rot_err_deg(&est, &truth()),
                (est.translation.vector - truth().translation.vector).norm(),
                (rep.spacing.sx_mm / SX - 1.0)
                    .abs()
                    .max((rep.spacing.sy_mm / SY - 1.0).abs()),
            )
        };
        let within = |e: (f64, f64, f64)| e.0 < 0.2 && e.1 < 0.2 && e.2 < 0.005;
        for known in [true, false] {
            let (mut worst, mut worst_ls, mut best_off) =
                ((0.0_f64, 0.0_f64), (0.0_f64, 0.0_f64), f64::INFINITY);
            for seed in 0..10 {
                let mut g = rng(4000 + seed);
                let (mut px, pts) = pairs(&mut g, 30, 0.3, 0.05);
                let bad = crate::robust::tests::distinct_indices(&mut g, 30, 3);
                for &i in &bad {
                    let a = g.random_range(0.0..std::f64::consts::TAU);
                    let d = g.random_range(20.0..300.0);
                    px[i].0 += d * a.cos();
                    px[i].1 += d * a.sin();
                }
                let run = |o: &RegistrationOptions| {
                    if known {
                        register_known_spacing(&px, &pts, spacing(), o)
                    } else {
                        register_unknown_spacing(&px, &pts, o)
                    }
                    .expect("ok")
                };
                let rep = run(&RegistrationOptions::default());
                let e = errs(&rep);
                assert!(
                    within(e),
                    "seed {seed} known {known}: errors {e:?} with rejection"
                );
                for &i in &bad {
                    assert!(!rep.inliers[i], "seed {seed} known {known}: decoy {i} kept");
                }
                let e_ls = errs(&run(&RegistrationOptions {
                    robust_start: false,
                    ..RegistrationOptions::default()
                }));
                let e_off = errs(&run(&RegistrationOptions {
                    outlier_sigma: f64::INFINITY,
                    ..RegistrationOptions::default()
                }));
                assert!(
                    !within(e_off),
                    "seed {seed} known {known}: {e_off:?} without rejection"
                );
                worst = (worst.0.max(e.0), worst.1.max(e.1));
                worst_ls = (worst_ls.0.max(e_ls.0), worst_ls.1.max(e_ls.1));
                best_off = best_off.min(e_off.1);
            }
            eprintln!(
                "registration (known spacing {known}), 10% decoys 20-300 px: worst {:.4} deg / {:.4} mm \
                 (LMedS + 3-sigma), {:.4} deg / {:.4} mm (3-sigma from least squares), best translation \
                 error {best_off:.4} mm without rejection",
                worst.0, worst.1, worst_ls.0, worst_ls.1
            );
        }
    }

    #[test]
    fn too_few_mismatch_and_non_finite() {
        let (px, pts) = pairs(&mut rng(8), 5, 0.0, 0.0);
        let o = RegistrationOptions::default();
        assert!(matches!(
            register_known_spacing(&px, &pts, spacing(), &o),
            Err(GeometryError::TooFew { got: 5, need: 6, .. })
        ));
        assert!(matches!(
            register_unknown_spacing(&px, &pts, &o),
            Err(GeometryError::TooFew { got: 5, need: 6, .. })
        ));
        let (px, pts) = pairs(&mut rng(8), 8, 0.0, 0.0);
        assert!(matches!(
            register_unknown_spacing(&px[..7], &pts, &o),
            Err(GeometryError::LengthMismatch { a: 7, b: 8, .. })
        ));
        let mut bad = px.clone();
        bad[2].1 = f64::INFINITY;
        assert!(matches!(
            register_unknown_spacing(&bad, &pts, &o),
            Err(GeometryError::NotFinite { .. })
        ));
        assert!(matches!(
            register_known_spacing(
                &px,
                &pts,
                PixelSpacing {
                    sx_mm: -0.1,
                    sy_mm: 0.1
                },
                &o
            ),
            Err(GeometryError::BadSpacing(..))
        ));
    }

    #[test]
    fn collinear_pixels_are_degenerate_naming_the_ratio() {
        let t = truth();
        let px: Vec<(f64, f64)> = (0..10)
            .map(|i| (50.0 + 60.0 * i as f64, 100.0 + 20.0 * i as f64))
            .collect();
        let pts: Vec<_> = px
            .iter()
            .map(|&(u, v)| t * Point3::new(u * SX, v * SY, 0.0))
            .collect();
        for r in [
            register_known_spacing(&px, &pts, spacing(), &RegistrationOptions::default()),
            register_unknown_spacing(&px, &pts, &RegistrationOptions::default()),
        ] {
            match r {
                Err(GeometryError::Degenerate { why, .. }) => {
                    assert!(why.contains("collinear") && why.contains("ratio"), "{why}")
                }
                other => panic!("expected Degenerate, got {other:?}"),
            }
        }
    }

    #[test]
    fn analytic_jacobian_matches_numeric() {
        let (px, pts) = pairs(&mut rng(9), 7, 0.3, 0.05);
        let mut problem = SpacingProblem {
            px,
            pts: pts.iter().map(|p| p.coords).collect(),
            r0: Rotation3::from_euler_angles(0.3, 0.2, -1.0),
            x: DVector::from_vec(vec![0.4, -0.3, 0.25, 1.0, 2.0, 3.0, 0.11, 0.13]),
        };
        let numeric = differentiate_numerically(&mut problem).expect("finite");
        let analytic = problem.jacobian().expect("finite");
        let err = (numeric - &analytic).abs().max();
        assert!(
            err < 1e-5 * analytic.abs().max().max(1.0),
            "max Jacobian error {err:e}"
        );
        // Also near omega = 0 (series branch of the left Jacobian).
        problem.x[0] = 1e-7;
        problem.x[1] = 0.0;
        problem.x[2] = -2e-7;
        let numeric = differentiate_numerically(&mut problem).expect("finite");
        let analytic = problem.jacobian().expect("finite");
        assert!((numeric - &analytic).abs().max() < 1e-5 * analytic.abs().max().max(1.0));
    }

    #[test]
    fn report_serialises_with_matrix_rows() {
        let (px, pts) = pairs(&mut rng(10), 10, 0.3, 0.05);
        let rep = register_unknown_spacing(&px, &pts, &RegistrationOptions::default()).expect("ok");
        let j = serde_json::to_value(&rep).expect("serialise");
        assert_eq!(j["image_to_flange"].as_array().map(|r| r.len()), Some(4));
        assert!(j["solver"]["converged"].is_boolean());
        assert!(j["spacing"]["sx_mm"].is_number());
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(24))]

        /// A rigid change `G` of the flange frame (points p -> G p) changes `L_T_img` to
        /// `G L_T_img` and leaves spacing, residuals and inliers unchanged.
        #[test]
        fn equivariant_under_rigid_change_of_flange_frame(seed in 0u64..10_000) {
            let mut g = rng(seed);
            let (px, pts) = pairs(&mut g, 20, 0.3, 0.05);
            let big = random_isometry(&mut g, 300.0);
            let moved: Vec<_> = pts.iter().map(|p| big * p).collect();
            let o = RegistrationOptions::default();
            let a = register_known_spacing(&px, &pts, spacing(), &o).expect("ok");
            let b = register_known_spacing(&px, &moved, spacing(), &o).expect("ok");
            let want = big * a.image_to_flange.0;
            prop_assert!((b.image_to_flange.0.to_homogeneous() - want.to_homogeneous()).abs().max() < 1e-8);
            prop_assert_eq!(&a.inliers, &b.inliers);
            let a = register_unknown_spacing(&px, &pts, &o).expect("ok");
            let b = register_unknown_spacing(&px, &moved, &o).expect("ok");
            let want = big * a.image_to_flange.0;
            prop_assert!((b.image_to_flange.0.to_homogeneous() - want.to_homogeneous()).abs().max() < 1e-6);
            prop_assert!((a.spacing.sx_mm - b.spacing.sx_mm).abs() < 1e-9);
            prop_assert!((a.spacing.sy_mm - b.spacing.sy_mm).abs() < 1e-9);
            prop_assert!((a.rms_mm - b.rms_mm).abs() < 1e-8);
        }
    }
}
