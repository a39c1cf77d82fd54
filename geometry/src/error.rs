//! Errors of the geometric solvers.

use thiserror::Error;

/// Why a geometric computation could not produce a result.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum GeometryError {
    /// A quaternion whose norm is zero, not finite or too far from 1 to be a rotation.
    #[error("quaternion (qx, qy, qz, qw) = ({0}, {1}, {2}, {3}) is not a rotation (norm {4:.6})")]
    BadQuaternion(f64, f64, f64, f64, f64),
    /// A value that must be finite is NaN or infinite.
    #[error("{what} is not finite")]
    NotFinite {
        /// What the value is.
        what: &'static str,
    },
    /// Too few observations for the solver.
    #[error("{solver}: {got} observations, at least {need} needed")]
    TooFew {
        /// The solver.
        solver: &'static str,
        /// How many were given.
        got: usize,
        /// How many are needed.
        need: usize,
    },
    /// The observations do not determine the solution.
    #[error("{solver}: degenerate input: {why}")]
    Degenerate {
        /// The solver.
        solver: &'static str,
        /// What is degenerate, with the measured spread.
        why: String,
    },
    /// Inputs of mismatched lengths.
    #[error("{solver}: {a} and {b} inputs differ in length")]
    LengthMismatch {
        /// The solver.
        solver: &'static str,
        /// Length of the first input.
        a: usize,
        /// Length of the second input.
        b: usize,
    },
    /// A non-finite or non-positive pixel spacing.
    #[error("pixel spacing ({0}, {1}) mm must be finite and positive")]
    BadSpacing(f64, f64),
}
