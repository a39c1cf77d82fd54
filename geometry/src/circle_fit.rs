//! 3D circle fit of a tracked point against a rotation command (procedure 5 of the seed
//! paper: the probe's rotation axis `n` and a centre `c0` on it, in `L`).
//!
//! Input: points `p_i` (mm, any one frame) and the commanded rotation `theta_i` (degrees)
//! at each. Steps, on the inliers:
//!
//! 1. **Plane** by SVD of the centred points: the first two right singular vectors `e1, e2`
//!    span it, the normal is `e1 x e2`. Points whose second singular value is below
//!    [`MIN_COLLINEARITY_RATIO`] times the first are collinear (rejected).
//! 2. **Algebraic circle** in the plane coordinates `(x, y)` (centred and scaled to unit RMS
//!    radius for conditioning), by [`CircleMethod`]: *Kasa* minimises
//!    `sum (x^2 + y^2 + D x + E y + F)^2` (linear; biased towards small radii on short arcs);
//!    *Taubin* minimises the same algebraic distance normalised by its mean squared gradient,
//!    `sum (A z + B x + C y + D)^2 / mean |grad|^2` with `z = x^2 + y^2`, solved as the
//!    smallest root of its characteristic cubic by Newton's method from 0 (Chernov's
//!    formulation), which is nearly unbiased.
//! 3. **Geometric refinement** (optional, Levenberg-Marquardt): parameters centre `c` (3D),
//!    axis `n = normalize(n0 + alpha f1 + beta f2)` (`f1, f2` fixed, orthogonal to the start
//!    axis `n0`) and radius `r`. Each point contributes the two residuals `h = (p - c)·n`
//!    (off-plane) and `rho - r` with `rho = |(p - c) - h n|` (in-plane radial), so that
//!    `h^2 + (rho - r)^2` is the squared 3D distance from the point to the circle, the
//!    residual reported per point (mm). The Jacobian is analytic.
//!
//! The axis is oriented so that increasing command angles turn the points right-handed
//! about `+axis`: with the fitted angle `phi_i` of each point about the axis, the steps
//! `dphi` (wrapped into (-180, 180] degrees) of consecutive inliers in input order are
//! correlated with the commanded steps `dtheta`, and the axis flipped if that is negative.
//! `angle_proportion` is then the mean over those pairs (with `dtheta != 0`) of
//! `dphi / dtheta` (1 when the motor turns by what it is told). Consecutive commanded steps
//! must therefore stay below 180 degrees.
//!
//! Outliers are rejected iteratively on the 3D distances (see [`crate::robust`]). At least 4
//! points, a non-zero angle spread and non-collinear points are required.

use levenberg_marquardt::LeastSquaresProblem;
use nalgebra::{DMatrix, DVector, Dyn, Matrix3, Owned, Point3, Unit, Vector3};
use serde::Serialize;

use crate::pointset::{centred_svd, check_inputs, CentredSvd};
use crate::robust::{below, fit_with_rejection, masked_rms_max, not_above};
use crate::solver::{minimize, SolverReport};
use crate::GeometryError;

const SOLVER: &str = "fit_circle";

/// Smallest accepted ratio of the second to the first singular value of the centred points;
/// below it they lie (nearly) on a line and no circle is determined.
pub const MIN_COLLINEARITY_RATIO: f64 = 1e-3;

/// Algebraic circle fit used to initialise (or, without refinement, to give) the circle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub enum CircleMethod {
    /// Kasa's linear fit: fast, but underestimates the radius on short, noisy arcs.
    Kasa,
    /// Taubin's gradient-weighted algebraic fit: nearly unbiased (default).
    #[default]
    Taubin,
}

/// Options of [`fit_circle`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CircleFitOptions {
    /// Algebraic fit in the plane. Default [`CircleMethod::Taubin`].
    pub method: CircleMethod,
    /// Refine the circle geometrically (3D distances) with Levenberg-Marquardt. Default true.
    pub geometric_refine: bool,
    /// Outlier threshold `k` on the 3D distances (`mean + k * sd` of the inliers).
    /// Default 3.0; non-positive disables.
    pub outlier_sigma: f64,
    /// Most rejection rounds (each refits). Default 3; 0 disables rejection.
    pub max_rejection_rounds: usize,
    /// Start the rejection from the least-median-of-squares fit of minimal subsets (4 points)
    /// instead of the least-squares fit of all (see [`crate::robust`]): survives gross
    /// outliers such as decoy detections. Default true; only used while rejection is enabled.
    pub robust_start: bool,
}

impl Default for CircleFitOptions {
    fn default() -> Self {
        Self {
            method: CircleMethod::Taubin,
            geometric_refine: true,
            outlier_sigma: 3.0,
            max_rejection_rounds: 3,
            robust_start: true,
        }
    }
}

/// Result of [`fit_circle`]; positions in the frame of the input points.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CircleFit {
    /// Centre of the circle (a point on the rotation axis), mm.
    pub center_mm: Point3<f64>,
    /// Unit axis; increasing command angles turn the points right-handed about `+axis`.
    pub axis: Unit<Vector3<f64>>,
    /// Radius, mm.
    pub radius_mm: f64,
    /// Per point (all points, input order): 3D distance to the fitted circle, mm.
    pub residuals_mm: Vec<f64>,
    /// Per point: kept by the outlier rejection.
    pub inliers: Vec<bool>,
    /// RMS distance over the inliers, mm.
    pub rms_mm: f64,
    /// Largest distance over the inliers, mm.
    pub max_mm: f64,
    /// Mean over consecutive inlier pairs of fitted angle step / commanded step.
    pub angle_proportion: f64,
    /// The geometric refinement of the final fit (`None` without refinement).
    pub solver: Option<SolverReport>,
}

#[derive(Debug, Clone)]
struct Circle {
    center: Point3<f64>,
    axis: Vector3<f64>,
    radius: f64,
    solver: Option<SolverReport>,
}

/// 3D distance from `p` to the circle.
fn distance(c: &Circle, p: &Point3<f64>) -> f64 {
    let d = p - c.center;
    let h = d.dot(&c.axis);
    let rho = (d - c.axis * h).norm();
    (h * h + (rho - c.radius).powi(2)).sqrt()
}

/// Kasa's fit of centred, scaled coordinates: `(cx, cy, r)`.
fn kasa(xy: &[(f64, f64)]) -> Option<(f64, f64, f64)> {
    let n = xy.len();
    let mut a = DMatrix::zeros(n, 3);
    let mut b = DVector::zeros(n);
    for (i, &(x, y)) in xy.iter().enumerate() {
        a[(i, 0)] = x;
        a[(i, 1)] = y;
        a[(i, 2)] = 1.0;
        b[i] = -(x * x + y * y);
    }
    let s = a.svd(true, true).solve(&b, 1e-14).ok()?;
    let (cx, cy) = (-0.5 * s[0], -0.5 * s[1]);
    let r2 = cx * cx + cy * cy - s[2];
    (r2 > 0.0).then(|| (cx, cy, r2.sqrt()))
}

/// Taubin's fit (Chernov's Newton formulation) of centred coordinates: `(cx, cy, r)`.
fn taubin(xy: &[(f64, f64)]) -> Option<(f64, f64, f64)> {
    let n = xy.len() as f64;
    let (mut mxx, mut myy, mut mxy, mut mxz, mut myz, mut mzz) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    for &(x, y) in xy {
        let z = x * x + y * y;
        mxx += x * x;
        myy += y * y;
        mxy += x * y;
        mxz += x * z;
        myz += y * z;
        mzz += z * z;
    }
    let (mxx, myy, mxy, mxz, myz, mzz) = (mxx / n, myy / n, mxy / n, mxz / n, myz / n, mzz / n);
    let mz = mxx + myy;
    let cov_xy = mxx * myy - mxy * mxy;
    let var_z = mzz - mz * mz;
    let a3 = 4.0 * mz;
    let a2 = -3.0 * mz * mz - mzz;
    let a1 = var_z * mz + 4.0 * cov_xy * mz - mxz * mxz - myz * myz;
    let a0 = mxz * (mxz * myy - myz * mxy) + myz * (myz * mxx - mxz * mxy) - var_z * cov_xy;
    let (a22, a33) = (a2 + a2, a3 + a3 + a3);
    let (mut x, mut y) = (0.0_f64, a0);
    for _ in 0..100 {
        let dy = a1 + x * (a22 + a33 * x);
        let x_new = x - y / dy;
        if x_new == x || !x_new.is_finite() {
            break;
        }
        let y_new = a0 + x_new * (a1 + x_new * (a2 + x_new * a3));
        if y_new.abs() >= y.abs() {
            break;
        }
        x = x_new;
        y = y_new;
    }
    let det = x * x - x * mz + cov_xy;
    let cx = (mxz * (myy - x) - myz * mxy) / det / 2.0;
    let cy = (myz * (mxx - x) - mxz * mxy) / det / 2.0;
    let r = (cx * cx + cy * cy + mz).sqrt();
    (cx.is_finite() && cy.is_finite() && r.is_finite() && r > 0.0).then_some((cx, cy, r))
}

/// The geometric refinement: parameters `[c(3), alpha, beta, r]`.
pub(crate) struct CircleProblem {
    /// Points in the problem, mm.
    pub pts: Vec<Vector3<f64>>,
    /// Start axis `n0` and two unit vectors orthogonal to it and each other.
    pub n0: Vector3<f64>,
    pub f1: Vector3<f64>,
    pub f2: Vector3<f64>,
    /// Current parameters.
    pub x: DVector<f64>,
}

impl CircleProblem {
    fn new(center: Vector3<f64>, axis: Vector3<f64>, radius: f64, pts: Vec<Vector3<f64>>) -> Self {
        let (f1, f2) = perpendicular_basis(&axis);
        Self {
            pts,
            n0: axis,
            f1,
            f2,
            x: DVector::from_vec(vec![center.x, center.y, center.z, 0.0, 0.0, radius]),
        }
    }

    fn w(&self) -> Vector3<f64> {
        self.n0 + self.f1 * self.x[3] + self.f2 * self.x[4]
    }

    fn axis(&self) -> Vector3<f64> {
        self.w().normalize()
    }

    fn center(&self) -> Vector3<f64> {
        Vector3::new(self.x[0], self.x[1], self.x[2])
    }
}

/// Two unit vectors completing `n` (unit) to a right-handed orthonormal basis `(f1, f2, n)`.
fn perpendicular_basis(n: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let helper = if n.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let f1 = n.cross(&helper).normalize();
    let f2 = n.cross(&f1);
    (f1, f2)
}

impl LeastSquaresProblem<f64, Dyn, Dyn> for CircleProblem {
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
        let (n, c, r) = (self.axis(), self.center(), self.x[5]);
        let mut out = DVector::zeros(2 * self.pts.len());
        for (i, p) in self.pts.iter().enumerate() {
            let d = p - c;
            let h = d.dot(&n);
            out[2 * i] = h;
            out[2 * i + 1] = (d - n * h).norm() - r;
        }
        Some(out)
    }

    fn jacobian(&self) -> Option<DMatrix<f64>> {
        let w = self.w();
        let s = w.norm();
        let n = w / s;
        let proj = Matrix3::identity() - n * n.transpose();
        let dn_da = proj * self.f1 / s;
        let dn_db = proj * self.f2 / s;
        let c = self.center();
        let mut j = DMatrix::zeros(2 * self.pts.len(), 6);
        for (i, p) in self.pts.iter().enumerate() {
            let d = p - c;
            let h = d.dot(&n);
            let q = d - n * h;
            let rho = q.norm();
            let q_hat = if rho > 1e-12 { q / rho } else { Vector3::zeros() };
            let (ra, rb) = (2 * i, 2 * i + 1);
            for k in 0..3 {
                j[(ra, k)] = -n[k];
                j[(rb, k)] = -q_hat[k];
            }
            j[(ra, 3)] = d.dot(&dn_da);
            j[(ra, 4)] = d.dot(&dn_db);
            j[(rb, 3)] = -h * q_hat.dot(&dn_da);
            j[(rb, 4)] = -h * q_hat.dot(&dn_db);
            j[(rb, 5)] = -1.0;
        }
        Some(j)
    }
}

fn fit_inliers(
    points: &[Point3<f64>],
    angles: &[f64],
    mask: &[bool],
    opts: &CircleFitOptions,
) -> Result<Circle, GeometryError> {
    let CentredSvd {
        idx,
        centroid,
        v_t,
        singular_values,
    } = centred_svd(SOLVER, points, angles, mask, 4, ("angle", " deg"))?;
    let nf = idx.len() as f64;
    let (s1, s2) = (singular_values[0], singular_values[1]);
    let ratio = if s1 > 0.0 { s2 / s1 } else { 0.0 };
    if below(ratio, MIN_COLLINEARITY_RATIO) || not_above(s1, 1e-9 * nf.sqrt()) {
        return Err(GeometryError::Degenerate {
            solver: SOLVER,
            why: format!(
                "points are collinear: singular value ratio {ratio:.3e} is below {MIN_COLLINEARITY_RATIO:.0e}"
            ),
        });
    }
    let e1 = Vector3::new(v_t[(0, 0)], v_t[(0, 1)], v_t[(0, 2)]).normalize();
    let e2 = Vector3::new(v_t[(1, 0)], v_t[(1, 1)], v_t[(1, 2)]).normalize();
    let normal = e1.cross(&e2).normalize();
    // Plane coordinates, centred (the centroid is the origin) and scaled to unit RMS radius.
    let scale = (s1 * s1 + s2 * s2).sqrt() / nf.sqrt();
    let xy: Vec<(f64, f64)> = idx
        .iter()
        .map(|&i| {
            let d = points[i].coords - centroid;
            (d.dot(&e1) / scale, d.dot(&e2) / scale)
        })
        .collect();
    let algebraic = match opts.method {
        CircleMethod::Kasa => kasa(&xy),
        CircleMethod::Taubin => taubin(&xy),
    };
    let Some((cx, cy, r)) = algebraic else {
        return Err(GeometryError::Degenerate {
            solver: SOLVER,
            why: format!("{:?} circle fit has no finite solution", opts.method),
        });
    };
    let mut circle = Circle {
        center: Point3::from(centroid + (e1 * cx + e2 * cy) * scale),
        axis: normal,
        radius: r * scale,
        solver: None,
    };
    if opts.geometric_refine {
        let pts = idx.iter().map(|&i| points[i].coords).collect();
        let problem = CircleProblem::new(circle.center.coords, circle.axis, circle.radius, pts);
        let (problem, report) = minimize(problem);
        let radius = problem.x[5];
        if !(radius > 0.0 && radius.is_finite()) {
            return Err(GeometryError::Degenerate {
                solver: SOLVER,
                why: format!("geometric refinement ended at radius {radius:.3e} mm"),
            });
        }
        circle = Circle {
            center: Point3::from(problem.center()),
            axis: problem.axis(),
            radius,
            solver: Some(report),
        };
    }
    let (steps, _) = angle_steps(&circle, points, angles, &idx);
    if steps.iter().map(|(dphi, dth)| dphi * dth).sum::<f64>() < 0.0 {
        circle.axis = -circle.axis;
    }
    Ok(circle)
}

/// Fitted angle steps (degrees) and commanded steps of consecutive selected points with
/// differing commands; also the fitted angles (degrees) of all points.
fn angle_steps(
    c: &Circle,
    points: &[Point3<f64>],
    angles: &[f64],
    idx: &[usize],
) -> (Vec<(f64, f64)>, Vec<f64>) {
    let (f1, f2) = perpendicular_basis(&c.axis);
    let phi: Vec<f64> = points
        .iter()
        .map(|p| {
            let d = p - c.center;
            d.dot(&f2).atan2(d.dot(&f1)).to_degrees()
        })
        .collect();
    let steps = idx
        .windows(2)
        .filter_map(|w| {
            let dth = angles[w[1]] - angles[w[0]];
            if dth == 0.0 {
                return None;
            }
            let mut dphi = (phi[w[1]] - phi[w[0]]).rem_euclid(360.0);
            if dphi > 180.0 {
                dphi -= 360.0;
            }
            Some((dphi, dth))
        })
        .collect();
    (steps, phi)
}

/// A 3D circle through `points_mm` with its axis oriented by the commanded `angles_deg`
/// (see the module docs).
///
/// # Errors
/// [`GeometryError::LengthMismatch`], [`GeometryError::NotFinite`], [`GeometryError::TooFew`]
/// (fewer than 4 points) and [`GeometryError::Degenerate`] (no angle spread, collinear or
/// coincident points, with the singular value ratio in the message).
pub fn fit_circle(
    points_mm: &[Point3<f64>],
    angles_deg: &[f64],
    opts: &CircleFitOptions,
) -> Result<CircleFit, GeometryError> {
    check_inputs(SOLVER, points_mm, angles_deg, "angle")?;
    let robust = fit_with_rejection(
        points_mm.len(),
        4,
        opts.outlier_sigma,
        opts.max_rejection_rounds,
        opts.robust_start.then_some(4),
        |mask: &[bool]| {
            let c = fit_inliers(points_mm, angles_deg, mask, opts)?;
            let res = points_mm.iter().map(|p| distance(&c, p)).collect();
            Ok((c, res))
        },
    )?;
    let circle = robust.model;
    let (rms, max) = masked_rms_max(&robust.residuals, &robust.inliers);
    let idx: Vec<usize> = robust
        .inliers
        .iter()
        .enumerate()
        .filter(|(_, &m)| m)
        .map(|(i, _)| i)
        .collect();
    let (steps, _) = angle_steps(&circle, points_mm, angles_deg, &idx);
    let angle_proportion = if steps.is_empty() {
        f64::NAN
    } else {
        steps.iter().map(|(dphi, dth)| dphi / dth).sum::<f64>() / steps.len() as f64
    };
    Ok(CircleFit {
        center_mm: circle.center,
        axis: Unit::new_normalize(circle.axis),
        radius_mm: circle.radius,
        residuals_mm: robust.residuals,
        inliers: robust.inliers,
        rms_mm: rms,
        max_mm: max,
        angle_proportion,
        solver: circle.solver,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::{angle_deg, gauss3, p3, random_isometry, rng, unit_vector};
    use levenberg_marquardt::differentiate_numerically;
    use nalgebra::UnitQuaternion;
    use proptest::prelude::*;
    use rand::Rng;
    use rand_chacha::ChaCha8Rng;

    fn center() -> Point3<f64> {
        p3(5.0, -12.0, 60.0)
    }

    fn axis() -> Vector3<f64> {
        Vector3::new(0.2, 0.3, 0.93).normalize()
    }

    /// `n` points rotated right-handed about `axis` through `center` from a start point at
    /// `radius`, at commands evenly spanning `arc_deg` starting at `start_deg`, with
    /// Gaussian noise `sigma` mm per coordinate.
    fn arc(
        g: &mut ChaCha8Rng,
        axis: &Vector3<f64>,
        n: usize,
        radius: f64,
        start_deg: f64,
        arc_deg: f64,
        sigma: f64,
    ) -> (Vec<Point3<f64>>, Vec<f64>) {
        let (f1, _) = perpendicular_basis(axis);
        let ax = Unit::new_normalize(*axis);
        let cmds: Vec<f64> = (0..n)
            .map(|i| start_deg + arc_deg * i as f64 / (n - 1) as f64)
            .collect();
        let pts = cmds
            .iter()
            .map(|a| {
                let q = UnitQuaternion::from_axis_angle(&ax, a.to_radians());
                center() + q * (f1 * radius) + gauss3(g, sigma)
            })
            .collect();
        (pts, cmds)
    }

    #[test]
    fn exact_circle_all_methods() {
        let (pts, cmds) = arc(&mut rng(1), &axis(), 9, 30.0, -20.0, 96.0, 0.0);
        for method in [CircleMethod::Kasa, CircleMethod::Taubin] {
            for refine in [false, true] {
                let o = CircleFitOptions {
                    method,
                    geometric_refine: refine,
                    ..CircleFitOptions::default()
                };
                let f = fit_circle(&pts, &cmds, &o).expect("ok");
                assert!(
                    (f.center_mm - center()).norm() < 1e-8,
                    "{method:?} {refine}: {:?}",
                    f.center_mm
                );
                assert!(
                    (f.axis.into_inner() - axis()).norm() < 1e-9,
                    "{method:?} {refine}"
                );
                assert!((f.radius_mm - 30.0).abs() < 1e-8);
                assert!((f.angle_proportion - 1.0).abs() < 1e-8);
                assert!(f.rms_mm < 1e-8);
                assert_eq!(f.solver.is_some(), refine);
            }
        }
    }

    /// 96-degree arc of radius 30 mm sampled every degree (97 points), 0.05 mm noise per
    /// coordinate: centre within 0.2 mm, axis within 0.5 deg, radius within 0.15 mm,
    /// angle_proportion within 1 % (20 seeds, random axes).
    ///
    /// On a partial arc the centre along the bisector trades off against the radius: its
    /// standard error is sigma / sqrt(N var(cos phi)) (0.1 mm for 25 points on 96 deg, where
    /// var(cos phi) = 0.010), and the axis tilt about the chord moves the centre along the
    /// axis by the centroid's distance (~27 mm) times the tilt, hence one point per degree.
    #[test]
    fn noisy_96_degree_arc_within_tolerance() {
        for seed in 0..20 {
            let mut g = rng(100 + seed);
            let ax = unit_vector(&mut g).into_inner();
            let (pts, cmds) = arc(&mut g, &ax, 97, 30.0, -48.0, 96.0, 0.05);
            let f = fit_circle(&pts, &cmds, &CircleFitOptions::default()).expect("ok");
            let ec = (f.center_mm - center()).norm();
            let ea = angle_deg(&f.axis, &ax);
            assert!(ec < 0.2, "seed {seed}: centre error {ec:.4} mm");
            assert!(ea < 0.5, "seed {seed}: axis error {ea:.4} deg");
            assert!(
                (f.radius_mm - 30.0).abs() < 0.15,
                "seed {seed}: radius {}",
                f.radius_mm
            );
            assert!(
                (f.angle_proportion - 1.0).abs() < 0.01,
                "seed {seed}: {}",
                f.angle_proportion
            );
            let s = f.solver.as_ref().expect("refined");
            assert!(
                s.converged && s.final_cost <= s.initial_cost,
                "seed {seed}: {s:?}"
            );
        }
    }

    /// On a 40-degree arc (radius 30 mm, 20 points, 0.3 mm noise) Kasa's radius is biased
    /// low by more than 2 mm; Taubin's mean radius error is under a fifth of Kasa's (200
    /// trials, no refinement).
    #[test]
    fn taubin_less_biased_than_kasa_on_short_arc() {
        let (mut kasa_sum, mut taubin_sum) = (0.0, 0.0);
        let trials = 200;
        let mut g = rng(40);
        for _ in 0..trials {
            let (pts, cmds) = arc(&mut g, &axis(), 20, 30.0, 0.0, 40.0, 0.3);
            for (method, sum) in [
                (CircleMethod::Kasa, &mut kasa_sum),
                (CircleMethod::Taubin, &mut taubin_sum),
            ] {
                let o = CircleFitOptions {
                    method,
                    geometric_refine: false,
                    max_rejection_rounds: 0,
                    ..CircleFitOptions::default()
                };
                *sum += fit_circle(&pts, &cmds, &o).expect("ok").radius_mm - 30.0;
            }
        }
        let (kasa_bias, taubin_bias) = (kasa_sum / trials as f64, taubin_sum / trials as f64);
        // Seeded run: Kasa about -5.4 mm, Taubin about -0.4 mm.
        assert!(kasa_bias < -2.0, "Kasa bias {kasa_bias:.3} mm");
        assert!(
            taubin_bias.abs() < 0.2 * kasa_bias.abs(),
            "Taubin {taubin_bias:.3} vs Kasa {kasa_bias:.3} mm"
        );
    }

    #[test]
    fn reversed_commands_flip_the_axis() {
        let (pts, cmds) = arc(&mut rng(2), &axis(), 12, 30.0, 0.0, 96.0, 0.02);
        let neg: Vec<f64> = cmds.iter().map(|a| -a).collect();
        let f = fit_circle(&pts, &neg, &CircleFitOptions::default()).expect("ok");
        assert!(angle_deg(&f.axis, &(-axis())) < 0.5);
        assert!((f.angle_proportion - 1.0).abs() < 0.02);
        // Half-speed motor: the points turn 0.5 deg per commanded degree.
        let doubled: Vec<f64> = cmds.iter().map(|a| 2.0 * a).collect();
        let f = fit_circle(&pts, &doubled, &CircleFitOptions::default()).expect("ok");
        assert!(angle_deg(&f.axis, &axis()) < 0.5);
        assert!((f.angle_proportion - 0.5).abs() < 0.01);
    }

    /// 10 of 97 points (10 %) pushed 2-6 mm off the circle are rejected; centre within
    /// 0.2 mm and axis within 0.5 deg still hold.
    #[test]
    fn gross_outliers_are_rejected() {
        for seed in 0..10 {
            let mut g = rng(200 + seed);
            let (mut pts, cmds) = arc(&mut g, &axis(), 97, 30.0, -48.0, 96.0, 0.05);
            let bad: Vec<usize> = (0..10).map(|k| 4 + 9 * k).collect();
            for &i in &bad {
                // Off the circle: no component along its tangent at the point.
                let tangent = axis().cross(&(pts[i] - center())).normalize();
                let v = unit_vector(&mut g).into_inner();
                let off = (v - tangent * v.dot(&tangent)).normalize();
                pts[i] += off * g.random_range(2.0..6.0);
            }
            let f = fit_circle(&pts, &cmds, &CircleFitOptions::default()).expect("ok");
            for &i in &bad {
                assert!(
                    !f.inliers[i],
                    "seed {seed}: outlier {i} kept ({})",
                    f.residuals_mm[i]
                );
            }
            assert!((f.center_mm - center()).norm() < 0.2, "seed {seed}");
            assert!(angle_deg(&f.axis, &axis()) < 0.5, "seed {seed}");
        }
    }

    /// 10 % decoys: 10 of 97 points (random ones) pushed 1-30 mm off the circle (no tangential
    /// component), 10 seeds. With the default (LMedS start, then 3-sigma) every seed meets
    /// the clean tolerances of `noisy_96_degree_arc_within_tolerance` (centre 0.2 mm, axis
    /// 0.5 deg, radius 0.15 mm) and rejects every decoy. The alternatives are compared with
    /// it rather than required to fail: on every seed the fit without rejection
    /// (`outlier_sigma = inf`) is worse than the default in its worst figure relative to its
    /// tolerance, and 3-sigma rejection started from the least-squares fit
    /// (`robust_start = false`) is not better over the seeds: neither in the worst centre
    /// error nor (by more than 0.01 mm) in their sum.
    #[test]
    fn decoy_outliers_within_clean_tolerance_best_with_rejection() {
        let (mut worst, mut worst_ls, mut best_off) = (0.0_f64, 0.0_f64, f64::INFINITY);
        let mut sums = (0.0, 0.0);
        for seed in 0..10 {
            let mut g = rng(300 + seed);
            let ax = unit_vector(&mut g).into_inner();
            let (mut pts, cmds) = arc(&mut g, &ax, 97, 30.0, -48.0, 96.0, 0.05);
            let bad = crate::robust::tests::distinct_indices(&mut g, 97, 10);
            for &i in &bad {
                let tangent = ax.cross(&(pts[i] - center())).normalize();
                let v = unit_vector(&mut g).into_inner();
                let off = (v - tangent * v.dot(&tangent)).normalize();
                pts[i] += off * g.random_range(1.0..30.0);
            }
            let run = |o: &CircleFitOptions| fit_circle(&pts, &cmds, o).expect("ok");
            // Centre error in mm, the worst figure relative to its tolerance.
            let score = |f: &CircleFit| {
                let ec = (f.center_mm - center()).norm();
                let ea = angle_deg(&f.axis, &ax);
                let er = (f.radius_mm - 30.0).abs();
                (ec, (ec / 0.2).max(ea / 0.5).max(er / 0.15))
            };
            let f = run(&CircleFitOptions::default());
            let (ec, rel) = score(&f);
            assert!(
                rel < 1.0,
                "seed {seed}: centre {ec:.4} mm, worst/tolerance {rel:.3} with rejection"
            );
            for &i in &bad {
                assert!(
                    !f.inliers[i],
                    "seed {seed}: decoy {i} kept ({})",
                    f.residuals_mm[i]
                );
            }
            let (ec_ls, _) = score(&run(&CircleFitOptions {
                robust_start: false,
                ..CircleFitOptions::default()
            }));
            let (ec_off, rel_off) = score(&run(&CircleFitOptions {
                outlier_sigma: f64::INFINITY,
                ..CircleFitOptions::default()
            }));
            assert!(
                rel_off > rel,
                "seed {seed}: without rejection worst/tolerance {rel_off:.3}, with {rel:.3}"
            );
            sums = (sums.0 + ec, sums.1 + ec_ls);
            worst = worst.max(ec);
            worst_ls = worst_ls.max(ec_ls);
            best_off = best_off.min(ec_off);
        }
        // over the seeds (single seeds that both fit within tolerance differ by noise)
        assert!(
            worst <= worst_ls && sums.0 <= sums.1 + 0.01,
            "centre error worst {worst:.4} / {worst_ls:.4} mm, summed {:.4} / {:.4} mm (LMedS / least-squares start)",
            sums.0,
            sums.1
        );
        eprintln!(
            "circle, 10 of 97 points 1-30 mm off: worst centre error {worst:.4} mm (LMedS + 3-sigma), \
             {worst_ls:.4} mm (3-sigma from least squares), best {best_off:.4} mm without rejection"
        );
    }

    #[test]
    fn degenerate_inputs() {
        let o = CircleFitOptions::default();
        let (pts, cmds) = arc(&mut rng(3), &axis(), 6, 30.0, 0.0, 90.0, 0.0);
        assert!(matches!(
            fit_circle(&pts[..3], &cmds[..3], &o),
            Err(GeometryError::TooFew { got: 3, need: 4, .. })
        ));
        assert!(matches!(
            fit_circle(&pts, &cmds[..5], &o),
            Err(GeometryError::LengthMismatch { .. })
        ));
        match fit_circle(&pts, &[10.0; 6], &o) {
            Err(GeometryError::Degenerate { why, .. }) => assert!(why.contains("angle spread"), "{why}"),
            other => panic!("expected Degenerate, got {other:?}"),
        }
        let line: Vec<_> = (0..6).map(|i| p3(1.0, 2.0, 3.0) + axis() * i as f64).collect();
        match fit_circle(&line, &cmds, &o) {
            Err(GeometryError::Degenerate { why, .. }) => {
                assert!(why.contains("collinear") && why.contains("ratio"), "{why}")
            }
            other => panic!("expected Degenerate, got {other:?}"),
        }
        assert!(matches!(
            fit_circle(&[p3(1.0, 1.0, 1.0); 6], &cmds, &o),
            Err(GeometryError::Degenerate { .. })
        ));
        let mut bad = cmds.clone();
        bad[0] = f64::NAN;
        assert!(matches!(
            fit_circle(&pts, &bad, &o),
            Err(GeometryError::NotFinite { .. })
        ));
    }

    #[test]
    fn analytic_jacobian_matches_numeric() {
        let (pts, _) = arc(&mut rng(4), &axis(), 8, 30.0, 0.0, 96.0, 0.5);
        let mut problem = CircleProblem::new(
            center().coords + Vector3::new(0.5, -0.3, 0.2),
            (axis() + Vector3::new(0.05, 0.0, -0.03)).normalize(),
            28.0,
            pts.iter().map(|p| p.coords).collect(),
        );
        problem.x[3] = 0.04;
        problem.x[4] = -0.07;
        let numeric = differentiate_numerically(&mut problem).expect("finite");
        let analytic = problem.jacobian().expect("finite");
        let err = (numeric - &analytic).abs().max();
        assert!(
            err < 1e-6 * analytic.abs().max().max(1.0),
            "max Jacobian error {err:e}"
        );
    }

    #[test]
    fn report_serialises() {
        let (pts, cmds) = arc(&mut rng(5), &axis(), 10, 30.0, 0.0, 96.0, 0.05);
        let f = fit_circle(&pts, &cmds, &CircleFitOptions::default()).expect("ok");
        let j = serde_json::to_value(&f).expect("serialise");
        assert!(j["center_mm"].is_array() && j["axis"].is_array() && j["solver"]["evaluations"].is_number());
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(24))]

        /// Under a rigid transform G of the points the circle moves by G, the radius and
        /// residuals do not change.
        #[test]
        fn equivariant_under_rigid_transform(seed in 0u64..10_000) {
            let mut g = rng(seed);
            let (pts, cmds) = arc(&mut g, &axis(), 15, 30.0, -48.0, 96.0, 0.05);
            let big = random_isometry(&mut g, 300.0);
            let moved: Vec<_> = pts.iter().map(|p| big * p).collect();
            let a = fit_circle(&pts, &cmds, &CircleFitOptions::default()).expect("ok");
            let b = fit_circle(&moved, &cmds, &CircleFitOptions::default()).expect("ok");
            prop_assert!((b.center_mm - big * a.center_mm).norm() < 1e-6);
            prop_assert!((b.axis.into_inner() - big.rotation * a.axis.into_inner()).norm() < 1e-7);
            prop_assert!((a.radius_mm - b.radius_mm).abs() < 1e-7);
            prop_assert_eq!(&a.inliers, &b.inliers);
        }
    }
}
