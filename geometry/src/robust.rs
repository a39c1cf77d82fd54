//! Outlier rejection shared by every solver: a robust start (least median of squares over
//! minimal subsets) followed by iterative k-sigma rejection (the scheme of PLUS's pivot
//! calibration).
//!
//! **Start.** Without a minimal subset size, round 0 fits all observations (PLUS). A
//! least-squares fit of all points is pulled by gross outliers (a decoy detection 3-30 mm
//! off), so the residuals of the good points grow, the outliers' shrink, and k-sigma
//! rejection may not recover (with 12 points one outlier's z-score cannot even exceed
//! `(n - 1) / sqrt(n) = 3.2`). With a minimal subset size `p` (the solver's smallest
//! well-posed fit) and at least `2 p + 2` observations, the start is instead the LMedS fit
//! (Rousseeuw 1984): up to [`LMEDS_SUBSETS`] subsets of `p` distinct observations, drawn by a
//! fixed-seed generator (same input, same output), are fitted with the solver itself, and
//! the subset whose model has the smallest **median** residual over all observations wins
//! (subsets whose fit fails, e.g. degenerate ones, are skipped). Its robust scale is
//! `s = 1.4826 (1 + 5 / (n - p)) median`; the observations with residual `<= 2.5 s` (and
//! every one at or below [`REJECTION_FLOOR`]) are refitted, the inliers re-selected once with
//! the scale of that refit (so good points the noisy minimal fit misjudged come back), and
//! refitted again. The start falls back to all observations when no subset could be fitted,
//! when the robust inliers are fewer than `min_inliers`, or when their refit fails.
//!
//! **k-sigma rounds.** In each following round the residual magnitudes `e_i`
//! (non-negative, e.g. distances in mm) of the current inliers give a mean `m` and a sample
//! standard deviation `s`; every inlier with `e_i > m + k * s` (and above
//! [`REJECTION_FLOOR`], so exact data never loses points to rounding) is marked an outlier,
//! and the model is refitted on the remaining inliers. Rejection is monotone (an outlier
//! never comes back), so the loop ends when a round rejects nothing, after `max_rounds`
//! rounds, when a round would leave fewer than `min_inliers`, or when the refit on the
//! reduced set fails (e.g. it became degenerate); in the last two cases the previous fit
//! and inlier set are kept. `k` not finite or not positive, or `max_rounds == 0`, disables
//! rejection, the robust start included: every observation is then an inlier of the
//! least-squares fit.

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

/// Most minimal subsets the LMedS start draws (fewer when there are fewer distinct subsets).
/// With 10 % outliers a subset of 4 is clean with probability 0.66, so the chance that none
/// of 200 is clean is far below 1e-50; even at 40 % outliers it is below 1e-11.
pub const LMEDS_SUBSETS: usize = 200;

/// Inlier cut of the LMedS start, in robust standard deviations (Rousseeuw's 2.5).
pub const LMEDS_CUTOFF: f64 = 2.5;

/// Seed of the subset generator (any constant: the draw only has to be reproducible).
const LMEDS_SEED: u64 = 0x7275_7363_616c_2d31;

/// SplitMix64 (Steele, Lea and Flood 2014): a tiny, fixed-seed, platform-independent
/// generator for drawing subsets (not for anything statistical beyond that).
struct SplitMix64(u64);

impl SplitMix64 {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in `0..n` (`n > 0`; the modulo bias is below `n / 2^64`).
    fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n as u64) as usize
    }
}

/// `C(n, k)`, saturating at `cap`.
fn binomial_capped(n: usize, k: usize, cap: usize) -> usize {
    if k > n {
        return 0;
    }
    let k = k.min(n.saturating_sub(k));
    let mut c: u128 = 1;
    for i in 0..k {
        c = c * (n - i) as u128 / (i + 1) as u128;
        if c >= cap as u128 {
            return cap;
        }
    }
    c as usize
}

/// Median of `values`, NaN counted as +infinity (`NaN` for an empty slice).
pub(crate) fn median(values: &[f64]) -> f64 {
    let mut v: Vec<f64> = values
        .iter()
        .map(|&x| if x.is_nan() { f64::INFINITY } else { x })
        .collect();
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let m = v.len() / 2;
    if v.len() % 2 == 1 {
        v[m]
    } else {
        0.5 * (v[m - 1] + v[m])
    }
}

/// Inliers under the LMedS scale of `residuals`: `e <= max(2.5 s, floor)`,
/// `s = 1.4826 (1 + 5 / (n - p)) median(e)`.
fn lmeds_inliers(residuals: &[f64], minimal: usize) -> Vec<bool> {
    let n = residuals.len();
    let scale = 1.4826 * (1.0 + 5.0 / n.saturating_sub(minimal).max(1) as f64) * median(residuals);
    let threshold = (LMEDS_CUTOFF * scale).max(REJECTION_FLOOR);
    // `e <= t` is false for a NaN residual (or a NaN threshold: then the start falls back).
    residuals.iter().map(|&e| e <= threshold).collect()
}

/// The LMedS start (see the module docs): model, residuals and inliers, or `None` to start
/// from all observations.
fn lmeds_start<M, F>(n: usize, minimal: usize, min_inliers: usize, fit: &mut F) -> Option<Robust<M>>
where
    F: FnMut(&[bool]) -> Result<(M, Vec<f64>), GeometryError>,
{
    if minimal == 0 || n < 2 * minimal + 2 {
        return None;
    }
    let subsets = binomial_capped(n, minimal, LMEDS_SUBSETS);
    let mut rng = SplitMix64(LMEDS_SEED ^ (n as u64).wrapping_mul(0x2545_f491_4f6c_dd1d));
    let mut best: Option<(f64, Vec<f64>)> = None;
    let mut mask = vec![false; n];
    let mut chosen = Vec::with_capacity(minimal);
    for _ in 0..subsets {
        mask.iter_mut().for_each(|m| *m = false);
        chosen.clear();
        while chosen.len() < minimal {
            let i = rng.below(n);
            if !mask[i] {
                mask[i] = true;
                chosen.push(i);
            }
        }
        let Ok((_, residuals)) = fit(&mask) else {
            continue;
        };
        if residuals.len() != n {
            continue;
        }
        let med = median(&residuals);
        if med.is_finite() && best.as_ref().is_none_or(|(b, _)| med < *b) {
            best = Some((med, residuals));
        }
    }
    let (_, residuals) = best?;
    let need = min_inliers.max(minimal);
    let mut inliers = lmeds_inliers(&residuals, minimal);
    if inliers.iter().filter(|&&b| b).count() < need {
        return None;
    }
    let (mut model, mut residuals) = fit(&inliers).ok()?;
    // Re-select once with the scale of the refit on all inliers.
    let again = lmeds_inliers(&residuals, minimal);
    if again != inliers && again.iter().filter(|&&b| b).count() >= need {
        if let Ok((m, r)) = fit(&again) {
            model = m;
            residuals = r;
            inliers = again;
        }
    }
    Some(Robust {
        model,
        residuals,
        inliers,
    })
}

/// Fits with `fit(inlier_mask)` and rejects outliers: a robust LMedS start over subsets of
/// `minimal` observations (`None`: the least-squares fit of all, PLUS), then k-sigma rounds
/// (see the module docs).
///
/// `fit` receives the current inlier mask over all `n` observations and returns the model
/// fitted on the masked observations together with the residual magnitude of **every**
/// observation. The fit of all observations always runs first; its error is returned as is.
pub(crate) fn fit_with_rejection<M, F>(
    n: usize,
    min_inliers: usize,
    sigma: f64,
    max_rounds: usize,
    minimal: Option<usize>,
    mut fit: F,
) -> Result<Robust<M>, GeometryError>
where
    F: FnMut(&[bool]) -> Result<(M, Vec<f64>), GeometryError>,
{
    let all = vec![true; n];
    let (model, residuals) = fit(&all)?;
    let enabled = sigma.is_finite() && sigma > 0.0 && max_rounds > 0;
    let start = if enabled {
        minimal.and_then(|p| lmeds_start(n, p, min_inliers, &mut fit))
    } else {
        None
    };
    let Robust {
        mut model,
        mut residuals,
        mut inliers,
    } = start.unwrap_or(Robust {
        model,
        residuals,
        inliers: all,
    });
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
pub(crate) mod tests {
    use super::*;

    /// `k` distinct indices in `0..n`, drawn from `g` (for placing outliers in the tests).
    pub(crate) fn distinct_indices(g: &mut rand_chacha::ChaCha8Rng, n: usize, k: usize) -> Vec<usize> {
        use rand::Rng;
        let mut out: Vec<usize> = Vec::with_capacity(k);
        while out.len() < k.min(n) {
            let i = g.random_range(0..n);
            if !out.contains(&i) {
                out.push(i);
            }
        }
        out
    }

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
        let r = fit_with_rejection(values.len(), 3, 3.0, 5, None, mean_fit(&values)).expect("fit");
        assert!(!r.inliers[3] && !r.inliers[17]);
        assert_eq!(r.inliers.iter().filter(|&&b| b).count(), 38);
        assert!((r.model - 10.0).abs() < 0.01, "{}", r.model);
        assert_eq!(r.residuals.len(), 40);
    }

    #[test]
    fn exact_data_keeps_every_point_and_disabled_rejection_keeps_outliers() {
        let values = vec![2.0; 10];
        let r = fit_with_rejection(10, 3, 3.0, 5, Some(1), mean_fit(&values)).expect("fit");
        assert!(r.inliers.iter().all(|&b| b));
        let mut values: Vec<f64> = (0..20).map(|i| i as f64 * 0.001).collect();
        values[0] = 100.0;
        let r = fit_with_rejection(20, 3, 3.0, 0, Some(1), mean_fit(&values)).expect("fit");
        assert!(r.inliers.iter().all(|&b| b));
        let r = fit_with_rejection(20, 3, f64::NAN, 5, Some(1), mean_fit(&values)).expect("fit");
        assert!(r.inliers.iter().all(|&b| b));
    }

    #[test]
    fn never_drops_below_min_inliers_and_keeps_fit_when_refit_fails() {
        let values = vec![0.0, 0.0, 0.0, 100.0];
        let r = fit_with_rejection(4, 4, 1.0, 5, None, mean_fit(&values)).expect("fit");
        assert!(r.inliers.iter().all(|&b| b));
        let mut calls = 0;
        let r = fit_with_rejection(4, 1, 1.0, 5, None, |mask: &[bool]| {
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
        let r: Result<Robust<f64>, _> = fit_with_rejection(3, 1, 3.0, 3, Some(1), |_: &[bool]| {
            Err(GeometryError::TooFew {
                solver: "test",
                got: 3,
                need: 4,
            })
        });
        assert!(matches!(r, Err(GeometryError::TooFew { .. })));
    }

    /// Two equal outliers in 20 (10 %) mask each other from k-sigma rejection started at the
    /// mean of all (their residual 81 stays below mean + 3 sd = 83); the LMedS start drops
    /// them and the model is the inlier mean.
    #[test]
    fn lmeds_start_recovers_where_least_squares_start_does_not() {
        let mut values: Vec<f64> = (0..20)
            .map(|i| 10.0 + 0.01 * ((i * 7 % 11) as f64 - 5.0))
            .collect();
        values[5] = 100.0;
        values[12] = 100.0;
        let plain = fit_with_rejection(20, 3, 3.0, 5, None, mean_fit(&values)).expect("fit");
        assert!(plain.inliers.iter().all(|&b| b), "k-sigma alone keeps both");
        assert!((plain.model - 10.0).abs() > 5.0, "{}", plain.model);
        let robust = fit_with_rejection(20, 3, 3.0, 5, Some(1), mean_fit(&values)).expect("fit");
        assert!(!robust.inliers[5] && !robust.inliers[12]);
        assert_eq!(robust.inliers.iter().filter(|&&b| b).count(), 18);
        let clean_mean = values.iter().filter(|&&v| v < 50.0).sum::<f64>() / 18.0;
        assert!((robust.model - clean_mean).abs() < 1e-12, "{}", robust.model);
        // Deterministic: the same input gives the same result.
        let again = fit_with_rejection(20, 3, 3.0, 5, Some(1), mean_fit(&values)).expect("fit");
        assert_eq!(again.inliers, robust.inliers);
        assert_eq!(again.model.to_bits(), robust.model.to_bits());
        // Disabled rejection also disables the robust start.
        let off = fit_with_rejection(20, 3, f64::INFINITY, 5, Some(1), mean_fit(&values)).expect("fit");
        assert!(off.inliers.iter().all(|&b| b));
    }

    /// Too few observations for subsets to matter (n < 2 p + 2): the plain start is used.
    #[test]
    fn lmeds_start_skipped_for_few_observations() {
        let values = vec![1.0, 1.0, 1.0, 50.0, 50.0];
        let mut calls = 0;
        let r = fit_with_rejection(5, 1, 3.0, 5, Some(2), |mask: &[bool]| {
            calls += 1;
            mean_fit(&values)(mask)
        })
        .expect("fit");
        assert_eq!(calls, 1, "no subset fits, no k-sigma refit (nothing rejected)");
        assert!(r.inliers.iter().all(|&b| b));
    }

    /// Subsets whose fit fails are skipped; if every one fails the plain start is used.
    #[test]
    fn failing_subset_fits_fall_back_to_all_points() {
        let values: Vec<f64> = (0..12).map(|i| i as f64).collect();
        let r = fit_with_rejection(12, 3, 3.0, 5, Some(2), |mask: &[bool]| {
            if mask.iter().filter(|&&b| b).count() < 3 {
                return Err(GeometryError::TooFew {
                    solver: "test",
                    got: 2,
                    need: 3,
                });
            }
            mean_fit(&values)(mask)
        })
        .expect("fit");
        assert!(r.inliers.iter().all(|&b| b));
        assert!((r.model - 5.5).abs() < 1e-12);
    }

    #[test]
    fn median_and_binomial_helpers() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 2.0, 3.0]), 2.5);
        assert_eq!(median(&[f64::NAN, 1.0, 2.0]), 2.0);
        assert!(median(&[]).is_nan());
        assert_eq!(binomial_capped(10, 4, 1000), 210);
        assert_eq!(binomial_capped(100, 4, LMEDS_SUBSETS), LMEDS_SUBSETS);
        assert_eq!(binomial_capped(3, 4, 10), 0);
        let mut g = SplitMix64(1);
        let a: Vec<usize> = (0..5).map(|_| g.below(7)).collect();
        let mut g = SplitMix64(1);
        let b: Vec<usize> = (0..5).map(|_| g.below(7)).collect();
        assert_eq!(a, b);
        assert!(a.iter().all(|&i| i < 7));
    }
}
