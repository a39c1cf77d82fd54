//! Parameter covariance of a joint refinement and its propagation to mapped pixels.
//!
//! At the solution of [`crate::joint::refine_joint`], with the whitened, IRLS-weighted
//! residuals `r` (m rows) and Jacobian `J` (m x p, increments of the parameterisation about
//! the solution, see [`crate::joint_model`]), the covariance of the increments is
//!
//! ```text
//! C = (J^T S^-1 J)^-1,   S = diag(s_k^2) per row kind k,
//! s_k^2 = sum_{i in k} r_i^2 / sum_{i in k} (1 - h_ii)     (a-posteriori variance factors)
//! ```
//!
//! with `h_ii` the diagonal of the hat matrix `J (J^T S^-1 J)^-1 J^T S^-1` (the redundancy of
//! each row), iterated three times (Foerstner's variance component estimation). The three row
//! kinds are in-plane, elevation and pivot residuals: their assumed sigmas
//! ([`crate::joint::JointOptions`]) are each corrected by the data, so that a too large
//! elevation sigma does not inflate the in-plane-determined parameters' variances or the
//! reverse. With a single kind this is the classical `s0^2 (J^T J)^-1`,
//! `s0^2 = |r|^2 / (m - p)`. Units: mm^2 for lengths, rad^2 for angles (and the tangent
//! increments of unit vectors), (mm/px)^2 for spacings; names as in
//! [`ParameterCovariance::names`].
//!
//! A mapped point `f(x)` (a pixel mapped to the base `B` through the probe kinematics, or the
//! needle tip through the needle kinematics) gets the covariance `F C F^T` (mm^2, along the axes
//! of `B`), with `F = df/dx` by central differences (step 1e-6 in each parameter's unit).

use nalgebra::{DMatrix, DVector, Matrix3, Point3};
use serde::{Serialize, Serializer};

use crate::frames::{LeftFlangeToBase, Plane, RightFlangeToBase};
use crate::joint::JointReport;
use crate::joint_model::Layout;
use crate::kinematics::{pixel_to_base, MotorState};

/// Step of the central differences, in each parameter's unit (mm, rad, mm/px).
const STEP: f64 = 1e-6;

/// Covariance of the joint refinement's parameters (increments about the solution).
#[derive(Debug, Clone, PartialEq)]
pub struct ParameterCovariance {
    /// Parameter names in matrix order (e.g. `P_t.x`, `v_n.a`, `S.rot_normal`, `c0.b`).
    pub names: Vec<String>,
    /// The covariance, `names.len()` square; mm^2, rad^2, (mm/px)^2.
    pub matrix: DMatrix<f64>,
    /// The a-posteriori variance factors already applied, per row kind: in-plane, elevation,
    /// pivot (1 when the assumed sigma was right; 1 for a kind without rows).
    pub variance_factors: [f64; 3],
    pub(crate) layout: Layout,
}

impl Serialize for ParameterCovariance {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        #[derive(Serialize)]
        struct Out<'a> {
            names: &'a [String],
            variance_factors: [f64; 3],
            sigma: Vec<f64>,
            matrix: Vec<Vec<f64>>,
        }
        let n = self.names.len();
        Out {
            names: &self.names,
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

/// `(J^T S^-1 J)^-1` with per-kind variance factors (see the module docs); `kinds[i]` (0, 1, 2)
/// is the kind of row `i`. `None` when the normal matrix is not positive definite or there are
/// no more residuals than parameters.
pub(crate) fn covariance_of(
    jw: &DMatrix<f64>,
    r: &DVector<f64>,
    kinds: &[usize],
    layout: Layout,
) -> Option<ParameterCovariance> {
    let (m, p) = jw.shape();
    if m <= p || kinds.len() != m {
        return None;
    }
    let mut factors = [1.0_f64; 3];
    let mut inv = None;
    for _ in 0..3 {
        let scale: Vec<f64> = kinds.iter().map(|&k| 1.0 / factors[k].sqrt()).collect();
        let js = DMatrix::from_fn(m, p, |i, j| jw[(i, j)] * scale[i]);
        let n_inv = inverse_spd(&(js.transpose() * &js))?;
        let (mut rr, mut red) = ([0.0; 3], [0.0; 3]);
        for i in 0..m {
            let row = js.row(i);
            let h = (row * &n_inv * row.transpose())[(0, 0)];
            rr[kinds[i]] += (r[i] * scale[i]).powi(2);
            red[kinds[i]] += 1.0 - h;
        }
        for k in 0..3 {
            if red[k] > 0.5 {
                factors[k] *= rr[k] / red[k];
            }
        }
        inv = Some(n_inv);
    }
    // The final factors (one more scaling after the last estimate).
    let scale: Vec<f64> = kinds.iter().map(|&k| 1.0 / factors[k].sqrt()).collect();
    let js = DMatrix::from_fn(m, p, |i, j| jw[(i, j)] * scale[i]);
    let matrix = inverse_spd(&(js.transpose() * &js)).or(inv)?;
    matrix.iter().all(|v| v.is_finite()).then(|| ParameterCovariance {
        names: layout.names(),
        matrix,
        variance_factors: factors,
        layout,
    })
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
