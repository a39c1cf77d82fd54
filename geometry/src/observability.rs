//! Which parameter directions a joint refinement's data cannot determine.
//!
//! At the solution of [`crate::joint::refine_joint`] the whitened (and IRLS-weighted)
//! Jacobian `J` (residuals per parameter) is made unit-comparable by scaling its columns to
//! length-equivalents: lengths (mm) as they are, angles (rad) times 100 mm (0.01 rad ~ 1 mm
//! of effect at a typical lever), pixel spacings (mm/px) times 1000 px. The SVD
//! `J_s = U S V^T` then gives, per right singular vector `v_i` (a combination of parameters),
//! how strongly the data constrain it: `s_i` is the whitened residual change per mm of
//! effect. A direction is **weak** when `s_i / s_max` is below the threshold
//! ([`crate::joint::JointOptions::weak_singular_value_rel`], default 0.01): along it the
//! estimate's standard deviation is at least 100 times that of the best-determined direction.
//! Its description names the parameter with the largest component (e.g. "v_p out of the S
//! plane", "T plane rotation about its normal"), followed by the others above a third of it.
//!
//! The gauge of the rotation centre (`c0` along `n`) is fixed by the parameterisation and is
//! therefore never reported.

use nalgebra::DMatrix;
use serde::Serialize;

use crate::joint_model::ParamInfo;

/// A parameter combination the data (nearly) cannot determine.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct WeakDirection {
    /// Human-readable description, e.g. "v_p out of the S plane".
    pub description: String,
    /// Its singular value relative to the largest (0 = not determined at all).
    pub singular_value_rel: f64,
    /// Parameter names and components (of the unit direction in scaled units), largest first,
    /// those at or above 0.2 in magnitude.
    pub main_parameters: Vec<(String, f64)>,
}

/// Conditioning of the joint problem at its solution.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Observability {
    /// Largest over smallest singular value of the scaled whitened Jacobian (infinite when
    /// singular).
    pub condition_number: f64,
    /// Every singular value relative to the largest, largest first.
    pub singular_values_rel: Vec<f64>,
    /// The weak directions, weakest first.
    pub weak: Vec<WeakDirection>,
}

impl Observability {
    /// The weak direction whose main parameter is `name`, if any.
    pub fn weak_in(&self, name: &str) -> Option<&WeakDirection> {
        self.weak
            .iter()
            .find(|w| w.main_parameters.first().is_some_and(|(n, _)| n == name))
    }
}

/// The observability of the whitened Jacobian `jw` (rows: residuals, columns: `params`).
pub(crate) fn analyse(jw: &DMatrix<f64>, params: &[ParamInfo], threshold: f64) -> Observability {
    let mut js = jw.clone();
    for (c, p) in params.iter().enumerate() {
        let s = 1.0 / p.kind.scale();
        js.column_mut(c).scale_mut(s);
    }
    let np = params.len();
    let svd = js.svd(false, true);
    let Some(v_t) = svd.v_t else {
        return Observability {
            condition_number: f64::INFINITY,
            singular_values_rel: Vec::new(),
            weak: Vec::new(),
        };
    };
    let sv = &svd.singular_values;
    // More parameters than residuals: the missing singular values are zero.
    let mut pairs: Vec<(f64, Vec<f64>)> = (0..sv.len())
        .map(|i| (sv[i], (0..np).map(|c| v_t[(i, c)]).collect()))
        .collect();
    pairs.sort_by(|a, b| b.0.total_cmp(&a.0));
    let s_max = pairs.first().map_or(0.0, |p| p.0);
    let s_min = if sv.len() < np {
        0.0
    } else {
        pairs.last().map_or(0.0, |p| p.0)
    };
    let rel = |s: f64| if s_max > 0.0 { s / s_max } else { 0.0 };
    let mut weak: Vec<WeakDirection> = pairs
        .iter()
        .filter(|(s, _)| rel(*s) < threshold)
        .map(|(s, v)| describe(rel(*s), v, params))
        .collect();
    weak.sort_by(|a, b| a.singular_value_rel.total_cmp(&b.singular_value_rel));
    Observability {
        condition_number: if s_min > 0.0 { s_max / s_min } else { f64::INFINITY },
        singular_values_rel: pairs.iter().map(|p| rel(p.0)).collect(),
        weak,
    }
}

fn describe(rel: f64, v: &[f64], params: &[ParamInfo]) -> WeakDirection {
    let mut comps: Vec<(usize, f64)> = v.iter().copied().enumerate().collect();
    comps.sort_by(|a, b| b.1.abs().total_cmp(&a.1.abs()));
    let top = comps.first().map_or(0.0, |c| c.1.abs());
    let mut description = comps
        .first()
        .map_or_else(String::new, |c| params[c.0].description.clone());
    let others: Vec<&str> = comps
        .iter()
        .skip(1)
        .filter(|c| c.1.abs() >= top / 3.0)
        .map(|c| params[c.0].description.as_str())
        .collect();
    if !others.is_empty() {
        description = format!("{description} (with {})", others.join(", "));
    }
    WeakDirection {
        description,
        singular_value_rel: rel,
        main_parameters: comps
            .iter()
            .filter(|c| c.1.abs() >= 0.2)
            .map(|c| (params[c.0].name.clone(), c.1))
            .collect(),
    }
}
