//! System-error statistics of validation sweeps (the seed paper's equations 8-10).
//!
//! For errors `e_i` (mm; usually the Euclidean distance between the tip predicted by the
//! calibration and the tip detected in the image, both in the base `B`), `i = 1..n`:
//!
//! - `MAE  = (1/n) * sum |e_i|` (eq. 8),
//! - `RMSE = sqrt((1/n) * sum e_i^2)` (eq. 9),
//! - `SD   = sqrt((1/(n-1)) * sum (|e_i| - MAE)^2)`, the sample standard deviation of the
//!   magnitudes (eq. 10); 0 when `n = 1`,
//!
//! plus the maximum and median of `|e_i|`. An empty input gives `n = 0` and every statistic
//! 0 (not NaN, so a report stays valid JSON); a non-finite error makes the statistics
//! non-finite (it is not silently dropped).

use nalgebra::Point3;
use serde::{Deserialize, Serialize};

/// Summary statistics of error magnitudes, mm.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ErrorStats {
    /// Number of errors.
    pub n: usize,
    /// Mean absolute error, mm (eq. 8).
    pub mae_mm: f64,
    /// Root mean square error, mm (eq. 9).
    pub rmse_mm: f64,
    /// Sample standard deviation (n - 1) of the error magnitudes, mm (eq. 10); 0 for `n < 2`.
    pub sd_mm: f64,
    /// Largest error magnitude, mm.
    pub max_mm: f64,
    /// Median error magnitude, mm (mean of the two middle values for even `n`).
    pub median_mm: f64,
}

/// MAE, RMSE, SD, max and median of the error magnitudes `|e_i|` (mm); all zero when empty.
pub fn error_stats(errors_mm: &[f64]) -> ErrorStats {
    let n = errors_mm.len();
    if n == 0 {
        return ErrorStats {
            n: 0,
            mae_mm: 0.0,
            rmse_mm: 0.0,
            sd_mm: 0.0,
            max_mm: 0.0,
            median_mm: 0.0,
        };
    }
    let mut abs: Vec<f64> = errors_mm.iter().map(|e| e.abs()).collect();
    let nf = n as f64;
    let mae = abs.iter().sum::<f64>() / nf;
    let rmse = (abs.iter().map(|e| e * e).sum::<f64>() / nf).sqrt();
    let sd = if n > 1 {
        (abs.iter().map(|e| (e - mae).powi(2)).sum::<f64>() / (nf - 1.0)).sqrt()
    } else {
        0.0
    };
    // NaN propagates through `max` only if it is not skipped, so fold explicitly.
    let max = abs.iter().copied().fold(0.0_f64, |m, e| {
        if e.is_nan() || m.is_nan() {
            f64::NAN
        } else {
            m.max(e)
        }
    });
    abs.sort_by(f64::total_cmp);
    let median = if n % 2 == 1 {
        abs[n / 2]
    } else {
        0.5 * (abs[n / 2 - 1] + abs[n / 2])
    };
    ErrorStats {
        n,
        mae_mm: mae,
        rmse_mm: rmse,
        sd_mm: sd,
        max_mm: max,
        median_mm: median,
    }
}

/// Euclidean distances `|a_i - b_i|` (mm) of corresponding points, both in the same frame.
///
/// Pairs up to the shorter input: callers pass equally long slices (a length mismatch is a
/// bug of the caller, caught by a debug assertion).
pub fn distances_mm(a: &[Point3<f64>], b: &[Point3<f64>]) -> Vec<f64> {
    debug_assert_eq!(a.len(), b.len(), "distances_mm: inputs differ in length");
    a.iter().zip(b).map(|(p, q)| (p - q).norm()).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn hand_computed_values() {
        // |e| = 1, 2, 3, 4 (a negative sign must not matter).
        let s = error_stats(&[1.0, -2.0, 3.0, 4.0]);
        assert_eq!(s.n, 4);
        assert!((s.mae_mm - 2.5).abs() < 1e-12);
        assert!((s.rmse_mm - (30.0f64 / 4.0).sqrt()).abs() < 1e-12);
        // sum (|e| - 2.5)^2 = 2.25 + 0.25 + 0.25 + 2.25 = 5; / 3.
        assert!((s.sd_mm - (5.0f64 / 3.0).sqrt()).abs() < 1e-12);
        assert_eq!(s.max_mm, 4.0);
        assert!((s.median_mm - 2.5).abs() < 1e-12);
        let s = error_stats(&[5.0, 1.0, 3.0]);
        assert_eq!(s.median_mm, 3.0);
    }

    #[test]
    fn empty_and_single() {
        let s = error_stats(&[]);
        assert_eq!(
            (s.n, s.mae_mm, s.rmse_mm, s.sd_mm, s.max_mm),
            (0, 0.0, 0.0, 0.0, 0.0)
        );
        let s = error_stats(&[0.7]);
        assert_eq!(
            (s.n, s.mae_mm, s.sd_mm, s.max_mm, s.median_mm),
            (1, 0.7, 0.0, 0.7, 0.7)
        );
    }

    #[test]
    fn non_finite_is_not_dropped() {
        let s = error_stats(&[1.0, f64::NAN]);
        assert!(s.mae_mm.is_nan() && s.max_mm.is_nan());
    }

    #[test]
    fn identities_on_random_errors() {
        // RMSE^2 = MAE^2 + SD^2 * (n-1)/n for magnitudes; MAE <= RMSE <= max.
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let e: Vec<f64> = (0..57).map(|_| rng.random_range(0.0..2.0)).collect();
        let s = error_stats(&e);
        let n = e.len() as f64;
        assert!((s.rmse_mm.powi(2) - (s.mae_mm.powi(2) + s.sd_mm.powi(2) * (n - 1.0) / n)).abs() < 1e-12);
        assert!(s.mae_mm <= s.rmse_mm && s.rmse_mm <= s.max_mm);
    }

    #[test]
    fn distances_of_points() {
        let a = [Point3::new(0.0, 0.0, 0.0), Point3::new(1.0, 1.0, 1.0)];
        let b = [Point3::new(3.0, 4.0, 0.0), Point3::new(1.0, 1.0, 1.0)];
        assert_eq!(distances_mm(&a, &b), vec![5.0, 0.0]);
    }
}
