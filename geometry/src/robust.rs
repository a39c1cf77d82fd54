//! Iterative k-sigma outlier rejection shared by every solver (the scheme of PLUS's pivot
//! calibration).
//!
//! Round 0 fits all observations. In each following round the residual magnitudes `e_i`
//! (non-negative, e.g. distances in mm) of the current inliers give a mean `m` and a sample
//! standard deviation `s`; every inlier with `e_i > m + k * s` (and above
//! [`REJECTION_FLOOR`], so exact data never loses points to rounding) is marked an outlier,
//! and the model is refitted on the remaining inliers. Rejection is monotone (an outlier
//! never comes back), so the loop ends when a round rejects nothing, after `max_rounds`
//! rounds, when a round would leave fewer than `min_inliers`, or when the refit on the
//! reduced set fails (e.g. it became degenerate); in the last two cases the previous fit
//! and inlier set are kept. `k` not finite or not positive, or `max_rounds == 0`, disables
//! rejection.

use crate::GeometryError;

/// Residuals (in the residuals' unit, mm here) at or below this (1 µm, far below any
/// measurement in this field) are never rejected: near-exact data keeps all its points.
pub const REJECTION_FLOOR: f64 = 1e-3;

/// The outcome of [`fit_with_rejection`].
#[derive(Debug, Clone)]
pub(crate) struct Robust<M> {
    /// The model fitted on the final inliers.
    pub model: M,
    /// Residual magnitude of every observation (inlier or not) under `model`.
    pub residuals: Vec<f64>,
    /// Which observations are inliers.
    pub inliers: Vec<bool>,
}

/// `x < min`, or either is NaN (a NaN measure never passes a check).
pub(crate) fn below(x: f64, min: f64) -> bool {
    x.partial_cmp(&min).is_none_or(std::cmp::Ordering::is_lt)
}

/// `x <= min`, or either is NaN.
pub(crate) fn not_above(x: f64, min: f64) -> bool {
    x.partial_cmp(&min).is_none_or(std::cmp::Ordering::is_le)
}

/// Mean and sample standard deviation (n - 1) of the values selected by `mask`.
pub(crate) fn masked_mean_sd(values: &[f64], mask: &[bool]) -> (f64, f64) {
    let sel: Vec<f64> = values
        .iter()
        .zip(mask)
        .filter(|(_, &m)| m)
        .map(|(&v, _)| v)
        .collect();
    let n = sel.len();
    if n == 0 {
        return (0.0, 0.0);
    }
    let mean = sel.iter().sum::<f64>() / n as f64;
    if n < 2 {
        return (mean, 0.0);
    }
    let var = sel.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
    (mean, var.sqrt())
}

/// RMS and maximum of the values selected by `mask` (zeros when none is selected).
pub(crate) fn masked_rms_max(values: &[f64], mask: &[bool]) -> (f64, f64) {
    let sel: Vec<f64> = values
        .iter()
        .zip(mask)
        .filter(|(_, &m)| m)
        .map(|(&v, _)| v)
        .collect();
    if sel.is_empty() {
        return (0.0, 0.0);
    }
    let rms = (sel.iter().map(|v| v * v).sum::<f64>() / sel.len() as f64).sqrt();
    let max = sel.iter().copied().fold(0.0, f64::max);
    (rms, max)
}

/// Fits with `fit(inlier_mask)` and iteratively rejects outliers (see the module docs).
///
/// `fit` receives the current inlier mask over all `n` observations and returns the model
/// fitted on the masked observations together with the residual magnitude of **every**
/// observation. An error of the initial fit (all observations) is returned as is.
pub(crate) fn fit_with_rejection<M, F>(
    n: usize,
    min_inliers: usize,
    sigma: f64,
    max_rounds: usize,
    mut fit: F,
) -> Result<Robust<M>, GeometryError>
where
    F: FnMut(&[bool]) -> Result<(M, Vec<f64>), GeometryError>,
{
    let mut inliers = vec![true; n];
    let (mut model, mut residuals) = fit(&inliers)?;
    let enabled = sigma.is_finite() && sigma > 0.0;
    let rounds = if enabled { max_rounds } else { 0 };
    for _ in 0..rounds {
        let (mean, sd) = masked_mean_sd(&residuals, &inliers);
        let threshold = (mean + sigma * sd).max(REJECTION_FLOOR);
        let next: Vec<bool> = inliers
            .iter()
            .zip(&residuals)
            // `e <= t` is false for a NaN residual, which is therefore rejected.
            .map(|(&inl, &e)| inl && e <= threshold)
            .collect();
        let count = next.iter().filter(|&&b| b).count();
        if next == inliers || count < min_inliers {
            break;
        }
        match fit(&next) {
            Ok((m, r)) => {
                model = m;
                residuals = r;
                inliers = next;
            }
            Err(_) => break,
        }
    }
    Ok(Robust {
        model,
        residuals,
        inliers,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// "Model" = mean of the inlier values; residual = |value - mean|.
    fn mean_fit(values: &[f64]) -> impl FnMut(&[bool]) -> Result<(f64, Vec<f64>), GeometryError> + '_ {
        move |mask: &[bool]| {
            let (m, _) = masked_mean_sd(values, mask);
            Ok((m, values.iter().map(|v| (v - m).abs()).collect()))
        }
    }

    #[test]
    fn gross_outliers_are_rejected_and_model_refitted() {
        let mut values: Vec<f64> = (0..40)
            .map(|i| 10.0 + 0.01 * ((i * 7 % 11) as f64 - 5.0))
            .collect();
        values[3] = 25.0;
        values[17] = -4.0;
        let r = fit_with_rejection(values.len(), 3, 3.0, 5, mean_fit(&values)).expect("fit");
        assert!(!r.inliers[3] && !r.inliers[17]);
        assert_eq!(r.inliers.iter().filter(|&&b| b).count(), 38);
        assert!((r.model - 10.0).abs() < 0.01, "{}", r.model);
        assert_eq!(r.residuals.len(), 40);
    }

    #[test]
    fn exact_data_keeps_every_point_and_disabled_rejection_keeps_outliers() {
        let values = vec![2.0; 10];
        let r = fit_with_rejection(10, 3, 3.0, 5, mean_fit(&values)).expect("fit");
        assert!(r.inliers.iter().all(|&b| b));
        let mut values: Vec<f64> = (0..20).map(|i| i as f64 * 0.001).collect();
        values[0] = 100.0;
        let r = fit_with_rejection(20, 3, 3.0, 0, mean_fit(&values)).expect("fit");
        assert!(r.inliers.iter().all(|&b| b));
        let r = fit_with_rejection(20, 3, f64::NAN, 5, mean_fit(&values)).expect("fit");
        assert!(r.inliers.iter().all(|&b| b));
    }

    #[test]
    fn never_drops_below_min_inliers_and_keeps_fit_when_refit_fails() {
        let values = vec![0.0, 0.0, 0.0, 100.0];
        let r = fit_with_rejection(4, 4, 1.0, 5, mean_fit(&values)).expect("fit");
        assert!(r.inliers.iter().all(|&b| b));
        let mut calls = 0;
        let r = fit_with_rejection(4, 1, 1.0, 5, |mask: &[bool]| {
            calls += 1;
            if mask.iter().all(|&b| b) {
                let (m, _) = masked_mean_sd(&values, mask);
                Ok((m, values.iter().map(|v| (v - m).abs()).collect()))
            } else {
                Err(GeometryError::Degenerate {
                    solver: "test",
                    why: "refit".into(),
                })
            }
        })
        .expect("initial fit succeeds");
        assert_eq!(calls, 2);
        assert!(r.inliers.iter().all(|&b| b));
        assert!((r.model - 25.0).abs() < 1e-12);
    }

    #[test]
    fn initial_fit_error_is_returned() {
        let r: Result<Robust<f64>, _> = fit_with_rejection(3, 1, 3.0, 3, |_: &[bool]| {
            Err(GeometryError::TooFew {
                solver: "test",
                got: 3,
                need: 4,
            })
        });
        assert!(matches!(r, Err(GeometryError::TooFew { .. })));
    }
}
