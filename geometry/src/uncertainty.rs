//! Parameter covariance of a joint refinement and its propagation to mapped pixels.
//!
//! At the solution of [`crate::joint::refine_joint`] each observation `b` has a whitened
//! residual block `r_b` (divided by the assumed sigmas of [`crate::joint::JointOptions`]) with
//! Jacobian `J_b` (increments of the parameterisation about the solution, see
//! `joint_model`), and the estimate solves `sum_b J_b^T psi(r_b) = 0`, `psi(r) =
//! w(|r|) r` the IRLS-weighted residual of the robust loss. Its covariance is the sandwich of
//! that estimator linearised in the data (delta method),
//!
//! ```text
//! C = A^-1 (D J)^T V (D J) A^-1,   A = J^T D J,   D = blockdiag(d psi / d r_b),
//! V = diag(f_k) per row kind k (in-plane S, in-plane T, elevation, pivot),
//! ```
//!
//! with `D = w I` inside Huber's threshold and `(k / |r|)(I - r^ r^T)` beyond it (the radial
//! part of a down-weighted residual has no influence). The variance components `f_k` (the
//! ratio of each kind's true variance to its assumed one) are estimated without bias for this
//! estimator: the residuals respond to the noise as `r = -M n`, `M = I - J A^-1 (D J)^T`, so
//! `E[sum_{i in k} w_i r_i^2] = sum_{i in k} w_i sum_j M_ij^2 f_k(j)`, a small linear system
//! in `f` (a component it makes negative is set to zero). Kinds: the in-plane noise is pixel
//! noise times the plane's spacing plus pose noise, so S and T get their own component.
//!
//! Why not the classical `(J^T S^-1 J)^-1` with Foerstner's variance components: it is the
//! covariance of the estimator that weights with the *estimated* variances, but the estimate
//! weights with the assumed sigmas and Huber weights; with an elevation sigma assumed 1 mm
//! and estimated 0.44 mm (and pivot, in-plane sigmas off too) it was optimistic (95 % coverage
//! 0.81 on the seeded sessions of the tests, now about 0.92; robot pose noise, by contrast,
//! hardly matters: it enters every row independently and the variance components absorb it).
//! Correlated errors: the tips of one [`crate::joint::ImagePoint::TrackTip`] track share an
//! elevation offset, eliminated in the estimate; it enters here as one nuisance column per
//! track (so the track's redundancy loses one row), and its covariance is not reported.
//! Units: mm^2 for lengths, rad^2 for angles (and the tangent increments of unit vectors),
//! (mm/px)^2 for spacings; names as in [`ParameterCovariance::names`].
//!
//! [`evaluate_joint`] builds the same report (residuals, covariance, observability) at a given
//! calibration without refining it, e.g. at the sequential solution, so that a calibration
//! that skips the joint refinement still has a predicted uncertainty. There the sandwich is
//! the joint estimator's linearised about the given parameters (they do not solve its
//! estimating equation, so the residuals, and with them the variance factors, are larger
//! than at the joint optimum).
//!
//! A mapped point `f(x)` (a pixel mapped to the base `B` through the probe kinematics, or the
//! needle tip through the needle kinematics) gets the covariance `F C F^T` (mm^2, along the axes
//! of `B`), with `F = df/dx` by central differences (step 1e-6 in each parameter's unit).

use nalgebra::{DMatrix, DVector, Matrix3, Point3};
use serde::{Serialize, Serializer};

use crate::calibration::Calibration;
use crate::frames::{LeftFlangeToBase, Plane, RightFlangeToBase};
use crate::joint::{
    evaluate, report_at, reweight, rows_of, start, ImagePoint, JointObservation, JointOptions, JointReport,
    RobustLoss, Start,
};
use crate::joint_model::Layout;
use crate::kinematics::{pixel_to_base, MotorState};
use crate::solver::SolverReport;
use crate::GeometryError;

/// Number of row kinds with their own variance component.
pub const KINDS: usize = 4;
/// The row kinds, in the order of [`ParameterCovariance::variance_factors`] and of
/// `RowBlock::kinds`'s indices.
pub const VARIANCE_KINDS: [&str; KINDS] = ["in-plane S", "in-plane T", "elevation", "pivot"];

/// Step of the central differences, in each parameter's unit (mm, rad, mm/px).
const STEP: f64 = 1e-6;

/// Covariance of the joint refinement's parameters (increments about the solution).
#[derive(Debug, Clone, PartialEq)]
pub struct ParameterCovariance {
    /// Parameter names in matrix order (e.g. `P_t.x`, `v_n.a`, `S.rot_normal`, `c0.b`).
    pub names: Vec<String>,
    /// The covariance, `names.len()` square; mm^2, rad^2, (mm/px)^2.
    pub matrix: DMatrix<f64>,
    /// The a-posteriori variance factors already applied, per row kind ([`VARIANCE_KINDS`]:
    /// in-plane S, in-plane T, elevation, pivot): the estimated variance over the assumed one
    /// (1 when the assumed sigma was right; 1 for a kind without rows).
    pub variance_factors: [f64; KINDS],
    pub(crate) layout: Layout,
}

impl Serialize for ParameterCovariance {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        #[derive(Serialize)]
        struct Out<'a> {
            names: &'a [String],
            variance_kinds: [&'static str; KINDS],
            variance_factors: [f64; KINDS],
            sigma: Vec<f64>,
            matrix: Vec<Vec<f64>>,
        }
        let n = self.names.len();
        Out {
            names: &self.names,
            variance_kinds: VARIANCE_KINDS,
            variance_factors: self.variance_factors,
            sigma: (0..n).map(|i| self.matrix[(i, i)].max(0.0).sqrt()).collect(),
            matrix: (0..n)
                .map(|i| (0..n).map(|j| self.matrix[(i, j)]).collect())
                .collect(),
        }
        .serialize(s)
    }
}

impl ParameterCovariance {
    /// The 1-sigma of the parameter `name` (its unit), if present.
    pub fn sigma(&self, name: &str) -> Option<f64> {
        let i = self.names.iter().position(|n| n == name)?;
        Some(self.matrix[(i, i)].max(0.0).sqrt())
    }

    /// `F C F^T` for the 3D function `f` of the parameter increments.
    fn propagate<F: Fn(&DVector<f64>) -> Option<Point3<f64>>>(&self, f: F) -> Option<Matrix3<f64>> {
        let p = self.names.len();
        let mut jac = DMatrix::zeros(3, p);
        let mut x = DVector::zeros(p);
        for k in 0..p {
            x[k] = STEP;
            let a = f(&x)?;
            x[k] = -STEP;
            let b = f(&x)?;
            x[k] = 0.0;
            let d = (a - b) / (2.0 * STEP);
            for r in 0..3 {
                jac[(r, k)] = d[r];
            }
        }
        let c = &jac * &self.matrix * jac.transpose();
        let m = Matrix3::from_fn(|i, j| 0.5 * (c[(i, j)] + c[(j, i)]));
        m.iter().all(|v| v.is_finite()).then_some(m)
    }
}

/// The joint problem of [`crate::joint::refine_joint`] evaluated at `cal` (and the pivot
/// point `pivot_in_base_mm`, mm in `B`) without refining it, e.g. at the sequential solution.
///
/// The IRLS weights are iterated at the fixed parameters (as in the refinement's rounds, at
/// most [`JointOptions::max_irls_rounds`], until they change by less than 1e-3), then the
/// report is built as the refinement builds it at its solution: `calibration` is `cal`,
/// `before` / `after` the residuals at unit / at the final weights, `covariance` the sandwich
/// of this module at `cal` (the joint estimator's, linearised about `cal`: away from the
/// joint optimum the residuals are larger, and so are the variance factors), `observability`
/// of the Jacobian at `cal`. The solver report says `not refined`, with `initial_cost ==
/// final_cost` (`0.5 sum w |r|^2` at the final weights), `evaluations` the model
/// evaluations and `converged` whether the weights settled. At the refinement's solution
/// this gives its covariance (to rounding with plain least squares; with Huber's loss the
/// weights settle at the refinement's, see the tests).
///
/// # Errors
/// As [`crate::joint::refine_joint`].
pub fn evaluate_joint(
    cal: &Calibration,
    pivot_in_base_mm: Point3<f64>,
    obs: &[(String, JointObservation)],
    opts: &JointOptions,
) -> Result<JointReport, GeometryError> {
    let Start { has_pivot, before } = start(cal, pivot_in_base_mm, obs, opts)?;
    let mut weights: Vec<f64> = vec![1.0; obs.len()];
    let (mut evaluations, mut settled) = (1, opts.loss == RobustLoss::None);
    if !settled {
        for _ in 0..opts.max_irls_rounds.max(1) {
            let Some((next, change)) = reweight(cal, pivot_in_base_mm, has_pivot, obs, opts, &weights) else {
                break;
            };
            evaluations += 1;
            weights = next;
            if change < 1e-3 {
                settled = true;
                break;
            }
        }
    }
    let layout = Layout::new(cal, pivot_in_base_mm, has_pivot, opts.refine_spacing);
    let sw: Vec<f64> = weights.iter().map(|w| w.sqrt()).collect();
    let cost = evaluate(&layout, &DVector::zeros(layout.len()), obs, opts, &sw, false)
        .map_or(f64::NAN, |e| 0.5 * e.r.norm_squared());
    let solver = SolverReport {
        termination: "not refined (evaluated at the given calibration)".into(),
        // The start, the reweightings, the cost and the final (Jacobian) evaluation.
        evaluations: evaluations + 2,
        initial_cost: cost,
        final_cost: cost,
        converged: settled,
    };
    report_at(
        cal.clone(),
        pivot_in_base_mm,
        has_pivot,
        obs,
        opts,
        &weights,
        before,
        solver,
    )
}

impl RobustLoss {
    /// `d psi / d r` of a whitened residual block `r` (psi(r) = w(|r|) r, the IRLS weight
    /// times the residual): `w I + w'(|r|) |r| r^ r^T`, with `r^ = r / |r|`. The influence of
    /// the block's noise on the estimate (see [`crate::uncertainty`]).
    pub(crate) fn influence_of(self, r: &DVector<f64>) -> DMatrix<f64> {
        let d = r.len();
        let e = r.norm();
        let w = self.weight(e);
        let mut out = DMatrix::identity(d, d) * w;
        // w'(e) e: Huber beyond k: -k / e; Cauchy: -2 (e/c)^2 w^2.
        let radial = match self {
            RobustLoss::None => 0.0,
            RobustLoss::Huber { k } => {
                if e <= k {
                    0.0
                } else {
                    -k / e
                }
            }
            RobustLoss::Cauchy { c } => -2.0 * (e / c).powi(2) * w * w,
        };
        if radial != 0.0 && e > 0.0 {
            let u = r / e;
            out += &u * u.transpose() * radial;
        }
        out
    }
}

/// The covariance of the estimate at the solution: the observations' residual blocks with
/// their rows' kinds, IRLS weights and influence matrices, and one nuisance column per
/// [`ImagePoint::TrackTip`] track (the eliminated elevation offset), handed to
/// [`covariance_of`] in unweighted whitened units.
pub(crate) fn robust_covariance(
    jw: &DMatrix<f64>,
    rw: &DVector<f64>,
    obs: &[(String, JointObservation)],
    sqrt_w: &[f64],
    opts: &JointOptions,
    layout: &Layout,
) -> Option<ParameterCovariance> {
    let (m, p) = jw.shape();
    let mut track_keys: Vec<(&str, Plane)> = Vec::new();
    let mut track_rows: Vec<(usize, usize, f64)> = Vec::new();
    let mut blocks = Vec::with_capacity(obs.len());
    let mut row = 0;
    for ((g, o), &sw) in obs.iter().zip(sqrt_w) {
        let d = rows_of(o);
        // Kinds as `VARIANCE_KINDS`: in-plane S, in-plane T, elevation, pivot.
        let kinds = match o {
            JointObservation::Pivot { .. } => vec![3; 3],
            JointObservation::Image { plane, point, .. } => {
                let ip = match plane {
                    Plane::S => 0,
                    Plane::T => 1,
                };
                match point {
                    ImagePoint::Tip | ImagePoint::TrackTip | ImagePoint::TrackCrossing => vec![ip, ip, 2],
                    ImagePoint::AxisCrossing | ImagePoint::TipProjection => vec![ip; 2],
                }
            }
        };
        if let JointObservation::Image {
            plane,
            point: point @ (ImagePoint::TrackTip | ImagePoint::TrackCrossing),
            ..
        } = o
        {
            let t = track_keys
                .iter()
                .position(|(tg, tp)| tg == g && tp == plane)
                .unwrap_or_else(|| {
                    track_keys.push((g, *plane));
                    track_keys.len() - 1
                });
            track_rows.push((row + 2, t, opts.track_sigma_mm(*point)));
        }
        let unweighted = DVector::from_fn(d, |k, _| rw[row + k] / sw.max(f64::MIN_POSITIVE));
        blocks.push(RowBlock {
            start: row,
            kinds,
            weight: sw * sw,
            influence: opts.loss.influence_of(&unweighted),
        });
        row += d;
    }
    let nt = track_keys.len();
    let mut j = DMatrix::zeros(m, p + nt);
    let mut r = DVector::zeros(m);
    for b in &blocks {
        let sw = b.weight.sqrt().max(f64::MIN_POSITIVE);
        for k in 0..b.kinds.len() {
            let i = b.start + k;
            r[i] = rw[i] / sw;
            for c in 0..p {
                j[(i, c)] = jw[(i, c)] / sw;
            }
        }
    }
    for (i, t, sigma_mm) in track_rows {
        j[(i, p + t)] = -1.0 / sigma_mm;
    }
    covariance_of(&j, &r, &blocks, nt, layout.clone())
}

/// One observation's residual block of the joint refinement, for [`covariance_of`].
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct RowBlock {
    /// Its first row.
    pub start: usize,
    /// The kind of each of its rows, an index of [`VARIANCE_KINDS`].
    pub kinds: Vec<usize>,
    /// The estimator's IRLS weight of the observation.
    pub weight: f64,
    /// `d psi / d r` of the block (rows x rows), `psi` the weighted residual of the robust
    /// loss (`w I` for plain least squares).
    pub influence: DMatrix<f64>,
}

/// The covariance of the estimator's increments (see the module docs). `j`, `r` are the
/// unweighted whitened Jacobian and residuals at the solution, the last `nuisance` columns of
/// `j` nuisance parameters (eliminated track offsets) whose covariance is not returned,
/// `blocks` the observations' row blocks covering every row. `None` when the bread matrix
/// is not positive definite (also with fixed weights) or there are no more residuals than
/// parameters.
pub(crate) fn covariance_of(
    j: &DMatrix<f64>,
    r: &DVector<f64>,
    blocks: &[RowBlock],
    nuisance: usize,
    layout: Layout,
) -> Option<ParameterCovariance> {
    let (matrix, variance_factors) = sandwich(j, r, blocks, nuisance)?;
    (matrix.nrows() == layout.len()).then(|| ParameterCovariance {
        names: layout.names(),
        matrix,
        variance_factors,
        layout,
    })
}

/// The covariance matrix and variance factors of [`covariance_of`].
fn sandwich(
    j: &DMatrix<f64>,
    r: &DVector<f64>,
    blocks: &[RowBlock],
    nuisance: usize,
) -> Option<(DMatrix<f64>, [f64; KINDS])> {
    let (m, pa) = j.shape();
    let covered: usize = blocks.iter().map(|b| b.kinds.len()).sum();
    if m <= pa || covered != m || pa < nuisance || blocks.iter().flat_map(|b| &b.kinds).any(|&k| k >= KINDS) {
        return None;
    }
    let (dj, a_inv) = match sandwich_bread(j, blocks, false) {
        Some(v) => v,
        // A redescending loss (Cauchy) can make the bread indefinite: fixed weights instead.
        None => sandwich_bread(j, blocks, true)?,
    };
    let mut kind = vec![0usize; m];
    let mut weight = vec![0.0; m];
    for b in blocks {
        for (k, &kk) in b.kinds.iter().enumerate() {
            kind[b.start + k] = kk;
            weight[b.start + k] = b.weight;
        }
    }
    // G f = q with q_k = sum_{i in k} w_i r_i^2 and its expectation under the linearised
    // estimator, E[q_k] = sum_{i in k} w_i sum_j M_ij^2 f_k(j), M = I - J A^-1 (D J)^T.
    let k_mat = j * &a_inv; // m x pa
    let mut g = [[0.0_f64; KINDS]; KINDS];
    let mut q = [0.0_f64; KINDS];
    let mut count = [0usize; KINDS];
    for i in 0..m {
        let ki = kind[i];
        q[ki] += weight[i] * r[i] * r[i];
        count[ki] += 1;
        let mi = -(k_mat.row(i) * dj.transpose());
        for jj in 0..m {
            let v = mi[jj] + if i == jj { 1.0 } else { 0.0 };
            g[ki][kind[jj]] += weight[i] * v * v;
        }
    }
    let present: Vec<usize> = (0..KINDS).filter(|&k| count[k] > 0).collect();
    let factors = solve_components(&g, &q, &present)?;
    // C = A^-1 (D J)^T V (D J) A^-1, V = diag(f_k(i)).
    let vdj = DMatrix::from_fn(m, pa, |i, c| dj[(i, c)] * factors[kind[i]]);
    let c = &a_inv * (dj.transpose() * vdj) * &a_inv;
    let p = pa - nuisance;
    let matrix = DMatrix::from_fn(p, p, |i, k| 0.5 * (c[(i, k)] + c[(k, i)]));
    matrix.iter().all(|v| v.is_finite()).then_some((matrix, factors))
}

/// `D J` (block-diagonal influence times the Jacobian) and `A^-1 = (J^T D J)^-1`; with
/// `fixed_weights` the influence is taken as `w I` (the weights held fixed).
fn sandwich_bread(
    j: &DMatrix<f64>,
    blocks: &[RowBlock],
    fixed_weights: bool,
) -> Option<(DMatrix<f64>, DMatrix<f64>)> {
    let (m, pa) = j.shape();
    let mut dj = DMatrix::zeros(m, pa);
    for b in blocks {
        let d = b.kinds.len();
        let rows = j.rows(b.start, d);
        let block = if fixed_weights || b.influence.shape() != (d, d) {
            rows * b.weight
        } else {
            &b.influence * rows
        };
        dj.rows_mut(b.start, d).copy_from(&block);
    }
    let a = j.transpose() * &dj;
    let a = DMatrix::from_fn(pa, pa, |i, k| 0.5 * (a[(i, k)] + a[(k, i)]));
    Some((dj, inverse_spd(&a)?))
}

/// The variance components `f` of the kinds in `present` from `G f = q`; a component the
/// system makes negative (possible when a kind's true noise is near zero) is set to zero and
/// the others re-solved. `None` when the system is singular.
fn solve_components(g: &[[f64; KINDS]; KINDS], q: &[f64; KINDS], present: &[usize]) -> Option<[f64; KINDS]> {
    let mut active: Vec<usize> = present.to_vec();
    let mut f = [1.0_f64; KINDS];
    while !active.is_empty() {
        let n = active.len();
        let a = DMatrix::from_fn(n, n, |i, j| g[active[i]][active[j]]);
        let y = DVector::from_fn(n, |i, _| q[active[i]]);
        let sol = a.lu().solve(&y)?;
        if let Some(neg) = (0..n).find(|&i| sol[i] < 0.0) {
            f[active[neg]] = 0.0;
            active.remove(neg);
            continue;
        }
        for i in 0..n {
            f[active[i]] = sol[i];
        }
        break;
    }
    f.iter().all(|v| v.is_finite()).then_some(f)
}

/// The inverse of a symmetric positive definite matrix (Jacobi-scaled Cholesky), `None` when
/// it is not positive definite.
fn inverse_spd(normal: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let p = normal.nrows();
    let d: Vec<f64> = (0..p).map(|i| normal[(i, i)].sqrt()).collect();
    if d.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
        return None;
    }
    let scaled = DMatrix::from_fn(p, p, |i, j| normal[(i, j)] / (d[i] * d[j]));
    let inv = scaled.cholesky()?.inverse();
    Some(DMatrix::from_fn(p, p, |i, j| inv[(i, j)] / (d[i] * d[j])))
}

/// Covariance (mm^2, axes of `B`) of the pixel `uv_px` of `plane` mapped to the base,
/// `B_T_L L_T_img(d_p, theta) (u sx, v sy, 0)`, due to the calibration's uncertainty (the
/// pixel and `B_T_L` taken as exact). `None` without a covariance or when the plane is not
/// calibrated.
pub fn pixel_to_base_covariance_mm2(
    report: &JointReport,
    plane: Plane,
    uv_px: (f64, f64),
    motors: &MotorState,
    left: &LeftFlangeToBase,
) -> Option<Matrix3<f64>> {
    let cov = report.covariance.as_ref()?;
    cov.propagate(|x| {
        let cal = cov.layout.state(x).calibration();
        let pc = cal.planes.get(&plane)?;
        Some(pixel_to_base(
            left,
            &cal.probe,
            &pc.image_to_flange,
            &pc.spacing,
            motors,
            uv_px.0,
            uv_px.1,
        ))
    })
}

/// 1-sigma (mm) along the axes of `B` of the pixel `uv_px` of `plane` mapped to the base
/// (the square roots of the diagonal of [`pixel_to_base_covariance_mm2`]).
pub fn pixel_to_base_sigma_mm(
    report: &JointReport,
    plane: Plane,
    uv_px: (f64, f64),
    motors: &MotorState,
    left: &LeftFlangeToBase,
) -> Option<[f64; 3]> {
    let c = pixel_to_base_covariance_mm2(report, plane, uv_px, motors, left)?;
    Some([c[(0, 0)].sqrt(), c[(1, 1)].sqrt(), c[(2, 2)].sqrt()])
}

/// Covariance (mm^2, axes of `B`) of the needle tip from its kinematics, `B_T_R P(d_n)`,
/// due to the calibration's uncertainty (`B_T_R` taken as exact).
pub fn tip_in_base_covariance_mm2(
    report: &JointReport,
    right: &RightFlangeToBase,
    needle_mm: f64,
) -> Option<Matrix3<f64>> {
    let cov = report.covariance.as_ref()?;
    cov.propagate(|x| {
        Some(
            cov.layout
                .state(x)
                .calibration()
                .needle
                .tip_in_base(right, needle_mm),
        )
    })
}

/// Covariance (mm^2, axes of `B`) of the predicted system error of a validation state, the
/// difference of the needle-kinematics tip and the pixel mapped through the probe
/// kinematics (the two share parameters, so this is not the sum of the two covariances).
pub fn system_error_covariance_mm2(
    report: &JointReport,
    plane: Plane,
    uv_px: (f64, f64),
    motors: &MotorState,
    left: &LeftFlangeToBase,
    right: &RightFlangeToBase,
) -> Option<Matrix3<f64>> {
    let cov = report.covariance.as_ref()?;
    cov.propagate(|x| {
        let cal = cov.layout.state(x).calibration();
        let pc = cal.planes.get(&plane)?;
        let seen = pixel_to_base(
            left,
            &cal.probe,
            &pc.image_to_flange,
            &pc.spacing,
            motors,
            uv_px.0,
            uv_px.1,
        );
        let tip = cal.needle.tip_in_base(right, motors.needle_mm);
        Some(Point3::from(tip - seen))
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::{gauss, rng};
    use rand::Rng;

    fn block(start: usize, kind: usize) -> RowBlock {
        RowBlock {
            start,
            kinds: vec![kind],
            weight: 1.0,
            influence: DMatrix::identity(1, 1),
        }
    }

    /// One kind, plain least squares: the classical `s0^2 (J^T J)^-1`, `s0^2 = |r|^2 / (m - p)`.
    #[test]
    fn plain_least_squares_is_classical() {
        let mut g = rng(1);
        let (m, p) = (40, 4);
        let j = DMatrix::from_fn(m, p, |_, _| g.random_range(-1.0..1.0));
        let y = DVector::from_fn(m, |_, _| gauss(&mut g, 0.3));
        let n_inv = (j.transpose() * &j).try_inverse().expect("invertible");
        let r = &y - &j * (&n_inv * j.transpose() * &y);
        let blocks: Vec<RowBlock> = (0..m).map(|i| block(i, 0)).collect();
        let (c, f) = sandwich(&j, &r, &blocks, 0).expect("covariance");
        let s0 = r.norm_squared() / (m - p) as f64;
        assert!((f[0] - s0).abs() < 1e-9 * s0, "{} vs {s0}", f[0]);
        assert_eq!(&f[1..], &[1.0, 1.0, 1.0]);
        let e = (&c - &n_inv * s0).abs().max();
        assert!(e < 1e-9 * (n_inv * s0).abs().max(), "{e:e}");
    }

    /// Two kinds whose true sigmas (1 and 0.05) differ from the equal weights the estimator
    /// uses, one nuisance column: over 2000 repetitions the mean predicted variance of each
    /// parameter is within 10 % of the observed variance of the estimates and the large
    /// variance component within 5 %, while the variance-weighted `(J^T V^-1 J)^-1`
    /// (what the former Foerstner formula returned) is more than 2-fold optimistic.
    #[test]
    fn sandwich_matches_monte_carlo_with_mismatched_weights() {
        let mut g = rng(2);
        let (m, p) = (60, 4);
        let sigma = |i: usize| if i.is_multiple_of(3) { 0.05 } else { 1.0 };
        let kind = |i: usize| if i.is_multiple_of(3) { 2 } else { 0 };
        let mut j = DMatrix::from_fn(m, p + 1, |_, _| g.random_range(-1.0..1.0));
        for i in 0..m {
            j[(i, p)] = if kind(i) == 2 { -1.0 } else { 0.0 };
        }
        let blocks: Vec<RowBlock> = (0..m).map(|i| block(i, kind(i))).collect();
        let n_inv = (j.transpose() * &j).try_inverse().expect("invertible");
        let reps = 2000;
        let (mut sum, mut sum2, mut pred) = (vec![0.0_f64; p], vec![0.0_f64; p], vec![0.0_f64; p]);
        let mut fsum = [0.0; KINDS];
        for _ in 0..reps {
            let y = DVector::from_fn(m, |i, _| gauss(&mut g, sigma(i)));
            let x = &n_inv * j.transpose() * &y;
            let r = &y - &j * &x;
            let (c, f) = sandwich(&j, &r, &blocks, 1).expect("covariance");
            for k in 0..p {
                sum[k] += x[k];
                sum2[k] += x[k] * x[k];
                pred[k] += c[(k, k)] / reps as f64;
            }
            for k in 0..KINDS {
                fsum[k] += f[k] / reps as f64;
            }
        }
        let gls = {
            let vj = DMatrix::from_fn(m, p + 1, |i, c| j[(i, c)] / sigma(i).powi(2));
            (j.transpose() * vj).try_inverse().expect("invertible")
        };
        for k in 0..p {
            let mean = sum[k] / reps as f64;
            let var = sum2[k] / reps as f64 - mean * mean;
            assert!(
                (pred[k] / var - 1.0).abs() < 0.1,
                "parameter {k}: predicted {} observed {var}",
                pred[k]
            );
            assert!(
                gls[(k, k)] < 0.5 * var,
                "parameter {k}: GLS {} observed {var}",
                gls[(k, k)]
            );
        }
        assert!((fsum[0] - 1.0).abs() < 0.05, "{fsum:?}");
        // The small component is swamped by the other kind's noise leaking into its residuals
        // (and clamped at zero): only its order of magnitude is determined here.
        assert!(fsum[2] < 0.05, "{fsum:?}");
    }

    /// Huber's influence: a block beyond the threshold has no radial influence, so an
    /// observation whose residual is purely radial beyond `k` drops out of the bread.
    #[test]
    fn huber_influence_removes_radial_part_beyond_threshold() {
        let loss = crate::joint::RobustLoss::Huber { k: 1.0 };
        let r = DVector::from_vec(vec![3.0, 4.0]);
        let d = loss.influence_of(&r);
        let radial = (r.transpose() * &d * &r)[(0, 0)];
        assert!(radial.abs() < 1e-12, "{d}");
        let t = DVector::from_vec(vec![-4.0, 3.0]);
        let tangential = (t.transpose() * &d * &t)[(0, 0)] / t.norm_squared();
        assert!((tangential - 0.2).abs() < 1e-12, "{tangential}");
        let inside = loss.influence_of(&DVector::from_vec(vec![0.3, 0.4]));
        assert!((inside - DMatrix::identity(2, 2)).abs().max() < 1e-15);
    }
}
