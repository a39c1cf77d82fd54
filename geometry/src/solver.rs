//! Shared plumbing of the nonlinear least-squares refinements.
//!
//! Every nonlinear refinement in this crate is a [`LeastSquaresProblem`] minimised by the
//! `levenberg-marquardt` crate (MINPACK's trust-region Levenberg-Marquardt). This module
//! runs it with the crate's tolerances and turns its report into a [`SolverReport`], which
//! the solvers return so that a non-converged refinement is visible rather than silent.
//!
//! Costs are the crate's objective `f(x) = 0.5 * sum_i r_i(x)^2`, in the squared unit of the
//! residuals (mm² for every solver here).

use levenberg_marquardt::{LeastSquaresProblem, LevenbergMarquardt};
use nalgebra::Dyn;
use serde::{Deserialize, Serialize};

/// Relative tolerance on the cost reduction, the parameter step and the gradient
/// orthogonality at which a refinement stops (`ftol`, `xtol`, `gtol` of MINPACK).
pub const SOLVER_TOLERANCE: f64 = 1e-12;

/// Summary of a nonlinear least-squares run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SolverReport {
    /// Why the solver stopped (the `levenberg-marquardt` termination reason, debug-formatted).
    pub termination: String,
    /// Number of residual evaluations.
    pub evaluations: usize,
    /// Cost `0.5 * sum r^2` (mm²) at the initial guess.
    pub initial_cost: f64,
    /// Cost `0.5 * sum r^2` (mm²) at the returned parameters.
    pub final_cost: f64,
    /// Whether the termination reason counts as success (converged in `ftol`/`xtol`,
    /// gradient orthogonal to the residuals, or residuals exactly zero).
    pub converged: bool,
}

/// Half the squared norm of a residual vector, `NaN` when it cannot be computed.
fn cost_of<P: LeastSquaresProblem<f64, Dyn, Dyn>>(problem: &P) -> f64 {
    problem.residuals().map_or(f64::NAN, |r| 0.5 * r.norm_squared())
}

/// Minimises `problem` from its current parameters with Levenberg-Marquardt and reports.
///
/// The returned problem holds the final parameters. When the refinement ends with a cost
/// above the initial one or not finite (which MINPACK's trust region should never do), the
/// initial parameters are restored and `converged` is `false`.
pub(crate) fn minimize<P>(problem: P) -> (P, SolverReport)
where
    P: LeastSquaresProblem<f64, Dyn, Dyn>,
{
    let initial_cost = cost_of(&problem);
    let start = problem.params();
    let (mut problem, report) = LevenbergMarquardt::new()
        .with_ftol(SOLVER_TOLERANCE)
        .with_xtol(SOLVER_TOLERANCE)
        .with_gtol(SOLVER_TOLERANCE)
        .minimize(problem);
    let mut final_cost = cost_of(&problem);
    let mut converged = report.termination.was_successful();
    if !final_cost.is_finite() || final_cost > initial_cost {
        problem.set_params(&start);
        final_cost = initial_cost;
        converged = false;
    }
    (
        problem,
        SolverReport {
            termination: format!("{:?}", report.termination),
            evaluations: report.number_of_evaluations,
            initial_cost,
            final_cost,
            converged,
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{DMatrix, DVector, Dyn, Owned};

    /// Fit of `y = a * exp(b * x)`: a small nonlinear problem with a known optimum.
    struct Exp {
        x: Vec<f64>,
        y: Vec<f64>,
        p: DVector<f64>,
    }

    impl LeastSquaresProblem<f64, Dyn, Dyn> for Exp {
        type ResidualStorage = Owned<f64, Dyn>;
        type JacobianStorage = Owned<f64, Dyn, Dyn>;
        type ParameterStorage = Owned<f64, Dyn>;
        fn set_params(&mut self, x: &DVector<f64>) {
            self.p.copy_from(x);
        }
        fn params(&self) -> DVector<f64> {
            self.p.clone()
        }
        fn residuals(&self) -> Option<DVector<f64>> {
            Some(DVector::from_iterator(
                self.x.len(),
                self.x
                    .iter()
                    .zip(&self.y)
                    .map(|(x, y)| self.p[0] * (self.p[1] * x).exp() - y),
            ))
        }
        fn jacobian(&self) -> Option<DMatrix<f64>> {
            let mut j = DMatrix::zeros(self.x.len(), 2);
            for (i, x) in self.x.iter().enumerate() {
                let e = (self.p[1] * x).exp();
                j[(i, 0)] = e;
                j[(i, 1)] = self.p[0] * x * e;
            }
            Some(j)
        }
    }

    #[test]
    fn recovers_exact_exponential_and_reports_costs() {
        let x: Vec<f64> = (0..10).map(|i| i as f64 * 0.2).collect();
        let y = x.iter().map(|x| 2.0 * (-0.7 * x).exp()).collect();
        let problem = Exp {
            x,
            y,
            p: DVector::from_vec(vec![1.0, 0.0]),
        };
        let (p, report) = minimize(problem);
        assert!(
            (p.p[0] - 2.0).abs() < 1e-8 && (p.p[1] + 0.7).abs() < 1e-8,
            "{:?}",
            p.p
        );
        assert!(report.converged, "{report:?}");
        assert!(
            report.initial_cost > 1.0 && report.final_cost < 1e-16,
            "{report:?}"
        );
        assert!(report.evaluations > 1);
    }
}
