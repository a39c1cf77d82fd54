//! The common prelude of the point-set fits (line, circle): the masked points, their count
//! and command spread checked, and the SVD of the points centred on their centroid (mm).

use nalgebra::{DMatrix, Matrix3, Point3, Vector3};

use crate::robust::not_above;
use crate::GeometryError;

/// The selected points' centroid (mm), right singular vectors (rows of `V^T`, strongest
/// first) and singular values of the centred points (mm * sqrt(n)).
pub(crate) struct CentredSvd {
    /// Indices of the selected points.
    pub idx: Vec<usize>,
    /// Their centroid, mm.
    pub centroid: Vector3<f64>,
    /// Rows of `V^T`: the principal directions, strongest first.
    pub v_t: Matrix3<f64>,
    /// Singular values, descending.
    pub singular_values: Vector3<f64>,
}

/// Selects the points of `mask`; at least `need` of them and a positive spread of
/// `commands` (named and with the unit of `what`, e.g. `("angle", " deg")`) over them, else the documented errors of
/// `solver`; then the SVD of the centred selection.
pub(crate) fn centred_svd(
    solver: &'static str,
    points: &[Point3<f64>],
    commands: &[f64],
    mask: &[bool],
    need: usize,
    what: (&str, &str),
) -> Result<CentredSvd, GeometryError> {
    let idx: Vec<usize> = mask
        .iter()
        .enumerate()
        .filter(|(_, &m)| m)
        .map(|(i, _)| i)
        .collect();
    let n = idx.len();
    if n < need {
        return Err(GeometryError::TooFew { solver, got: n, need });
    }
    let (lo, hi) = idx
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &i| {
            (lo.min(commands[i]), hi.max(commands[i]))
        });
    if not_above(hi - lo, 0.0) {
        return Err(GeometryError::Degenerate {
            solver,
            why: format!("{} spread {:.3e}{} is not positive", what.0, hi - lo, what.1),
        });
    }
    let centroid = idx.iter().map(|&i| points[i].coords).sum::<Vector3<f64>>() / n as f64;
    let mut a = DMatrix::zeros(n, 3);
    for (k, &i) in idx.iter().enumerate() {
        let d = points[i].coords - centroid;
        for c in 0..3 {
            a[(k, c)] = d[c];
        }
    }
    let svd = a.svd(false, true);
    let Some(v_t) = svd.v_t else {
        return Err(GeometryError::Degenerate {
            solver,
            why: "SVD of the points failed".into(),
        });
    };
    let mut rows = Matrix3::zeros();
    let mut sv = Vector3::zeros();
    for r in 0..v_t.nrows().min(3) {
        for c in 0..3 {
            rows[(r, c)] = v_t[(r, c)];
        }
        sv[r] = svd.singular_values[r];
    }
    Ok(CentredSvd {
        idx,
        centroid,
        v_t: rows,
        singular_values: sv,
    })
}

/// Equal lengths and finite values of a point set and its motor commands (named `what`, e.g.
/// `"angle"`), else the documented errors of `solver`.
pub(crate) fn check_inputs(
    solver: &'static str,
    points: &[Point3<f64>],
    commands: &[f64],
    what: &'static str,
) -> Result<(), GeometryError> {
    if points.len() != commands.len() {
        return Err(GeometryError::LengthMismatch {
            solver,
            a: points.len(),
            b: commands.len(),
        });
    }
    if points.iter().any(|p| !p.coords.iter().all(|c| c.is_finite())) {
        return Err(GeometryError::NotFinite { what: "point" });
    }
    if commands.iter().any(|c| !c.is_finite()) {
        return Err(GeometryError::NotFinite { what });
    }
    Ok(())
}
