//! Leave-one-out cross-validation of the calibration stages.
//!
//! For a stage fit (pivot, image-to-flange registration, line fit, circle fit) each
//! observation the full fit used (an inlier) is left out in turn: the stage is refitted on all
//! the other observations with the same solver and options (the robust start and k-sigma
//! rejection included, so the refit may again reject the outliers of the full fit), and the
//! refit predicts the left-out observation. Its **prediction error** is the stage's residual
//! of that observation under the refit (mm): the pivot's distance between where the pose puts
//! the tip and the pivot point, the registration's 3D distance between the mapped pixel and
//! the tip in `L`, the line's perpendicular distance, the circle's 3D distance. Unlike the
//! fit residual, which the observation pulled down, it is an out-of-sample error: for a
//! linear model with Gaussian noise its mean square is about `sigma^2 (1 + h)` per residual
//! dimension, `h` the observation's leverage (`p / n` on average), and one bad observation
//! the rejection let through shows as the largest error.
//!
//! **Parameter spread**: the left-out refits' parameters against the full fit's, per
//! parameter: the largest deviation (the influence of the most influential observation) and
//! the jackknife standard error `sqrt((n - 1) / n * sum_i d_i^2)` over the `n` refits, `d_i`
//! the deviation of refit `i` from the full fit (a distance in mm or an angle in degrees).
//!
//! Cost: `n` refits of the stage (each with the stage's own robust start), about `n` times
//! the stage's fit; stages have tens of observations.

use nalgebra::{Point3, UnitQuaternion, Vector3};
use serde::Serialize;

use crate::circle_fit::{fit_circle, CircleFit, CircleFitOptions};
use crate::frames::{PixelSpacing, RightFlangeToBase};
use crate::line_fit::{fit_line, LineFit, LineFitOptions};
use crate::pivot::{pivot_calibrate, PivotOptions, PivotReport};
use crate::registration::{
    register_known_spacing, register_unknown_spacing, RegistrationOptions, RegistrationReport,
};
use crate::GeometryError;

/// One left-out observation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LeftOut {
    /// Index of the observation in the stage's input.
    pub index: usize,
    /// Its residual under the fit of all the others (the prediction error), mm.
    pub error_mm: f64,
}

/// The spread of one parameter over the left-out refits.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ParameterSpread {
    /// The parameter, e.g. `tip P_t(0)`, `direction`.
    pub parameter: &'static str,
    /// Unit of the figures: `mm` or `deg`.
    pub unit: &'static str,
    /// Largest deviation of a refit's value from the full fit's.
    pub max: f64,
    /// Jackknife standard error, `sqrt((n - 1) / n * sum d_i^2)`.
    pub jackknife_se: f64,
}

/// Leave-one-out cross-validation of one stage.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CrossValidation {
    /// Per left-out observation whose refit succeeded, in input order.
    pub left_out: Vec<LeftOut>,
    /// Observations whose refit failed (e.g. too few or degenerate without them).
    pub failed: Vec<usize>,
    /// RMS prediction error over `left_out`, mm (NaN when empty).
    pub rms_mm: f64,
    /// Largest prediction error, mm (NaN when empty).
    pub max_mm: f64,
    /// Index of the observation with the largest prediction error.
    pub worst: Option<usize>,
    /// RMS residual of the same observations under the full fit, mm (for comparison).
    pub fit_rms_mm: f64,
    /// Spread of the stage's parameters over the refits.
    pub spreads: Vec<ParameterSpread>,
}

/// The generic loop: for each `used` observation, `refit` on every other index (in order) and
/// `predict` its residual under the refit (mm). Returns the left-out errors, the failed indices, and the successful refits' models
/// (in the order of the errors).
pub fn leave_one_out<M>(
    used: &[bool],
    mut refit: impl FnMut(&[usize]) -> Result<M, GeometryError>,
    predict: impl Fn(&M, usize) -> f64,
) -> (Vec<LeftOut>, Vec<usize>, Vec<M>) {
    let mut left_out = Vec::new();
    let mut failed = Vec::new();
    let mut models = Vec::new();
    let mut keep: Vec<usize> = Vec::with_capacity(used.len());
    for i in (0..used.len()).filter(|&i| used[i]) {
        keep.clear();
        keep.extend((0..used.len()).filter(|&k| k != i));
        match refit(&keep) {
            Ok(m) => {
                let e = predict(&m, i);
                if e.is_finite() {
                    left_out.push(LeftOut {
                        index: i,
                        error_mm: e,
                    });
                    models.push(m);
                } else {
                    failed.push(i);
                }
            }
            Err(_) => failed.push(i),
        }
    }
    (left_out, failed, models)
}

/// The spread of deviations `d_i` (see the module docs).
fn spread(parameter: &'static str, unit: &'static str, deviations: &[f64]) -> ParameterSpread {
    let n = deviations.len();
    let max = deviations.iter().copied().fold(0.0, f64::max);
    let jackknife_se = if n > 1 {
        ((n - 1) as f64 / n as f64 * deviations.iter().map(|d| d * d).sum::<f64>()).sqrt()
    } else {
        f64::NAN
    };
    ParameterSpread {
        parameter,
        unit,
        max,
        jackknife_se,
    }
}

fn summarise(
    left_out: Vec<LeftOut>,
    failed: Vec<usize>,
    full_residuals_mm: &[f64],
    spreads: Vec<ParameterSpread>,
) -> CrossValidation {
    let n = left_out.len();
    let (rms_mm, max_mm, worst, fit_rms_mm) = if n == 0 {
        (f64::NAN, f64::NAN, None, f64::NAN)
    } else {
        let rms = (left_out.iter().map(|l| l.error_mm.powi(2)).sum::<f64>() / n as f64).sqrt();
        let w = left_out
            .iter()
            .max_by(|a, b| a.error_mm.total_cmp(&b.error_mm))
            .map(|l| (l.index, l.error_mm));
        let fit = left_out
            .iter()
            .map(|l| {
                full_residuals_mm
                    .get(l.index)
                    .copied()
                    .unwrap_or(f64::NAN)
                    .powi(2)
            })
            .sum::<f64>()
            / n as f64;
        (rms, w.map_or(f64::NAN, |w| w.1), w.map(|w| w.0), fit.sqrt())
    };
    CrossValidation {
        left_out,
        failed,
        rms_mm,
        max_mm,
        worst,
        fit_rms_mm,
        spreads,
    }
}

fn pick<T: Clone>(items: &[T], keep: &[usize]) -> Vec<T> {
    keep.iter().map(|&k| items[k].clone()).collect()
}

fn angle_deg(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    a.angle(b).to_degrees()
}

fn rotation_deg(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> f64 {
    a.angle_to(b).to_degrees()
}

/// Cross-validation of the pivot calibration of `poses` whose full fit is `full`: the
/// prediction error is `|B_T_R_i P_t - p_B|` under the refit; spreads of the tip `P_t(0)` (mm,
/// in `R`) and of the pivot point (mm, in `B`).
pub fn cross_validate_pivot(
    poses: &[RightFlangeToBase],
    full: &PivotReport,
    opts: &PivotOptions,
) -> CrossValidation {
    let (left_out, failed, models) = leave_one_out(
        &full.inliers,
        |keep| pivot_calibrate(&pick(poses, keep), opts),
        |m, i| (poses[i].0 * m.tip_in_flange_mm - m.pivot_in_base_mm).norm(),
    );
    let tips: Vec<f64> = models
        .iter()
        .map(|m| (m.tip_in_flange_mm - full.tip_in_flange_mm).norm())
        .collect();
    let pivots: Vec<f64> = models
        .iter()
        .map(|m| (m.pivot_in_base_mm - full.pivot_in_base_mm).norm())
        .collect();
    summarise(
        left_out,
        failed,
        &full.residuals_mm,
        vec![
            spread("tip P_t(0)", "mm", &tips),
            spread("pivot point", "mm", &pivots),
        ],
    )
}

/// Cross-validation of an image-to-flange registration of `pixels` to `points_in_flange_mm`
/// (with the `spacing` when known, else estimated, as the full fit `full` did): the prediction
/// error is `|L_T_img q_i - p_i|` under the refit; spreads of the rotation (deg) and of where
/// the inliers' mean pixel maps to (mm, in `L`).
pub fn cross_validate_registration(
    pixels: &[(f64, f64)],
    points_in_flange_mm: &[Point3<f64>],
    spacing: Option<PixelSpacing>,
    full: &RegistrationReport,
    opts: &RegistrationOptions,
) -> CrossValidation {
    let map = |r: &RegistrationReport, uv: (f64, f64)| {
        r.image_to_flange.0 * r.spacing.pixel_to_plane_mm(uv.0, uv.1)
    };
    let (left_out, failed, models) = leave_one_out(
        &full.inliers,
        |keep| {
            let (px, pts) = (pick(pixels, keep), pick(points_in_flange_mm, keep));
            match spacing {
                Some(s) => register_known_spacing(&px, &pts, s, opts),
                None => register_unknown_spacing(&px, &pts, opts),
            }
        },
        |m, i| (map(m, pixels[i]) - points_in_flange_mm[i]).norm(),
    );
    let used: Vec<&(f64, f64)> = pixels
        .iter()
        .zip(&full.inliers)
        .filter(|(_, &k)| k)
        .map(|(p, _)| p)
        .collect();
    let n = used.len().max(1) as f64;
    let centre = (
        used.iter().map(|p| p.0).sum::<f64>() / n,
        used.iter().map(|p| p.1).sum::<f64>() / n,
    );
    let rot: Vec<f64> = models
        .iter()
        .map(|m| rotation_deg(&m.image_to_flange.0.rotation, &full.image_to_flange.0.rotation))
        .collect();
    let centres: Vec<f64> = models
        .iter()
        .map(|m| (map(m, centre) - map(full, centre)).norm())
        .collect();
    summarise(
        left_out,
        failed,
        &full.residuals_mm,
        vec![
            spread("plane rotation", "deg", &rot),
            spread("mean pixel mapped", "mm", &centres),
        ],
    )
}

/// Cross-validation of a line fit of `points_mm` against `commands` (full fit `full`): the
/// prediction error is the perpendicular distance to the refitted line; spread of the
/// direction (deg).
pub fn cross_validate_line(
    points_mm: &[Point3<f64>],
    commands: &[f64],
    full: &LineFit,
    opts: &LineFitOptions,
) -> CrossValidation {
    let (left_out, failed, models) = leave_one_out(
        &full.inliers,
        |keep| fit_line(&pick(points_mm, keep), &pick(commands, keep), opts),
        |m, i| {
            let d = points_mm[i] - m.point_mm;
            (d - m.direction.into_inner() * d.dot(&m.direction)).norm()
        },
    );
    let dirs: Vec<f64> = models
        .iter()
        .map(|m| angle_deg(&m.direction, &full.direction))
        .collect();
    summarise(
        left_out,
        failed,
        &full.residuals_mm,
        vec![spread("direction", "deg", &dirs)],
    )
}

/// Cross-validation of a circle fit of `points_mm` against `angles_deg` (full fit `full`):
/// the prediction error is the 3D distance to the refitted circle; spreads of the axis (deg)
/// and of the centre across the full fit's axis (mm).
pub fn cross_validate_circle(
    points_mm: &[Point3<f64>],
    angles_deg: &[f64],
    full: &CircleFit,
    opts: &CircleFitOptions,
) -> CrossValidation {
    let (left_out, failed, models) = leave_one_out(
        &full.inliers,
        |keep| fit_circle(&pick(points_mm, keep), &pick(angles_deg, keep), opts),
        |m, i| circle_distance(m, &points_mm[i]),
    );
    let n = full.axis.into_inner();
    let axes: Vec<f64> = models.iter().map(|m| angle_deg(&m.axis, &n)).collect();
    let centres: Vec<f64> = models
        .iter()
        .map(|m| {
            let d = m.center_mm - full.center_mm;
            (d - n * d.dot(&n)).norm()
        })
        .collect();
    summarise(
        left_out,
        failed,
        &full.residuals_mm,
        vec![
            spread("rotation axis", "deg", &axes),
            spread("centre across the axis", "mm", &centres),
        ],
    )
}

/// 3D distance from `p` to the circle `c` (as [`fit_circle`]'s residuals).
fn circle_distance(c: &CircleFit, p: &Point3<f64>) -> f64 {
    let n = c.axis.into_inner();
    let d = p - c.center_mm;
    let h = d.dot(&n);
    let rho = (d - n * h).norm();
    (h * h + (rho - c.radius_mm).powi(2)).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::{gauss3, rng};
    use nalgebra::{Isometry3, Translation3, Unit};
    use rand::Rng;

    fn no_rejection() -> LineFitOptions {
        LineFitOptions {
            outlier_sigma: 0.0,
            max_rejection_rounds: 0,
            robust_start: false,
        }
    }

    /// Points on a line at commands 0..n (1 mm per unit), with N(0, sigma^2) noise per axis.
    fn line_points(seed: u64, n: usize, sigma: f64) -> (Vec<Point3<f64>>, Vec<f64>) {
        let mut g = rng(seed);
        let dir = Vector3::new(0.2, -0.3, 1.0).normalize();
        let p0 = Point3::new(3.0, 5.0, -7.0);
        let cmds: Vec<f64> = (0..n).map(|i| i as f64 * 2.0).collect();
        let pts = cmds
            .iter()
            .map(|&c| p0 + dir * c + gauss3(&mut g, sigma))
            .collect();
        (pts, cmds)
    }

    /// Exact line, one observation 5 mm off: without rejection the left-out error flags it
    /// (largest, near 5 mm; every exact point's error is below its own, much smaller);
    /// with the default robust procedure it is rejected from the full fit, not left out,
    /// and every exact point is predicted exactly.
    #[test]
    fn gross_outlier_is_flagged_or_rejected() {
        let (mut pts, cmds) = line_points(1, 20, 0.0);
        let perp = Vector3::new(0.2, -0.3, 1.0).cross(&Vector3::x()).normalize();
        pts[7] += perp * 5.0;
        let plain = fit_line(&pts, &cmds, &no_rejection()).expect("fit");
        let cv = cross_validate_line(&pts, &cmds, &plain, &no_rejection());
        assert_eq!(cv.left_out.len(), 20);
        assert_eq!(cv.worst, Some(7));
        // Left out, the others fit exactly: its prediction error is its full 5 mm offset,
        // while its fit residual was pulled down by its own weight.
        let e7 = cv.left_out[7].error_mm;
        assert!((e7 - 5.0).abs() < 1e-9, "{e7}");
        assert!(plain.residuals_mm[7] < 0.99 * e7, "{}", plain.residuals_mm[7]);
        let second = cv
            .left_out
            .iter()
            .filter(|l| l.index != 7)
            .map(|l| l.error_mm)
            .fold(0.0, f64::max);
        assert!(second < 0.5 * e7, "{second} vs {e7}");
        assert!(cv.rms_mm > cv.fit_rms_mm);

        let robust = fit_line(&pts, &cmds, &LineFitOptions::default()).expect("fit");
        assert!(!robust.inliers[7]);
        let cv = cross_validate_line(&pts, &cmds, &robust, &LineFitOptions::default());
        assert_eq!(cv.left_out.len(), 19);
        assert!(cv.left_out.iter().all(|l| l.index != 7));
        assert!(cv.max_mm < 1e-9, "{}", cv.max_mm);
        assert!(cv.spreads[0].max < 1e-9);
    }

    /// Noisy line (sigma = 0.1 mm per axis, n = 25, no rejection), 200 seeds: the mean square
    /// left-out error agrees within 5 % with its linear-model expectation
    /// `2 sigma^2 (1 + 1 / (n - 1) + mean_i (s_i - s_bar)^2 / sum_{j != i} (s_j - s_bar_{-i})^2)`
    /// (perpendicular distance: 2 dimensions; offset and direction of a fit of n - 1 points),
    /// which exceeds the fit residuals' `2 sigma^2 (1 - 2 / n)`: the jackknife direction spread
    /// agrees within 20 % with the direction's standard error `sigma / sqrt(sum (s - s_bar)^2)`
    /// (per tangent axis, so the angle's RMS is sqrt(2) times it).
    #[test]
    fn noisy_line_loo_error_matches_expectation() {
        let (n, sigma) = (25usize, 0.1);
        let s: Vec<f64> = (0..n).map(|i| i as f64 * 2.0).collect();
        let expect = {
            let mut lev = 0.0;
            for i in 0..n {
                let others: Vec<f64> = (0..n).filter(|&j| j != i).map(|j| s[j]).collect();
                let mean = others.iter().sum::<f64>() / (n - 1) as f64;
                let sxx: f64 = others.iter().map(|v| (v - mean).powi(2)).sum();
                lev += (s[i] - mean).powi(2) / sxx;
            }
            2.0 * sigma * sigma * (1.0 + 1.0 / (n - 1) as f64 + lev / n as f64)
        };
        let (mut mse, mut fit_ms, mut se2) = (0.0, 0.0, 0.0);
        let seeds = 200;
        for seed in 0..seeds {
            let (pts, cmds) = line_points(100 + seed, n, sigma);
            let full = fit_line(&pts, &cmds, &no_rejection()).expect("fit");
            let cv = cross_validate_line(&pts, &cmds, &full, &no_rejection());
            assert_eq!(cv.left_out.len(), n);
            mse += cv.rms_mm.powi(2) / seeds as f64;
            fit_ms += cv.fit_rms_mm.powi(2) / seeds as f64;
            se2 += cv.spreads[0].jackknife_se.to_radians().powi(2) / seeds as f64;
        }
        println!(
            "LOO RMS {:.4} mm (expected {:.4}), fit RMS {:.4} mm",
            mse.sqrt(),
            expect.sqrt(),
            fit_ms.sqrt()
        );
        assert!((mse / expect - 1.0).abs() < 0.05, "{mse} vs {expect}");
        assert!(fit_ms < mse);
        let mean = s.iter().sum::<f64>() / n as f64;
        let sxx: f64 = s.iter().map(|v| (v - mean).powi(2)).sum();
        let angle_var = 2.0 * sigma * sigma / sxx;
        println!(
            "jackknife direction SE {:.5} rad, expected {:.5}",
            se2.sqrt(),
            angle_var.sqrt()
        );
        assert!(
            (se2.sqrt() / angle_var.sqrt() - 1.0).abs() < 0.2,
            "{se2} vs {angle_var}"
        );
    }

    /// Pivot with 20 noisy poses (0.05 mm) and one pose whose tip slipped 4 mm: the default
    /// robust fit rejects it, the left-out errors of the others stay near the noise, the tip
    /// spread is small; a registration with exact data predicts every pair exactly.
    #[test]
    fn pivot_and_registration_stages() {
        let mut g = rng(3);
        let tip = Point3::new(2.0, -1.0, 150.0);
        let pivot = Point3::new(400.0, 100.0, 200.0);
        let mut poses: Vec<RightFlangeToBase> = (0..20)
            .map(|_| {
                let r = crate::testutil::rotation_within(&mut g, 30.0);
                let t = pivot.coords - r * tip.coords + gauss3(&mut g, 0.05);
                RightFlangeToBase(Isometry3::from_parts(Translation3::from(t), r))
            })
            .collect();
        poses[4].0.translation.vector += Vector3::new(4.0, 0.0, 0.0);
        let full = pivot_calibrate(&poses, &PivotOptions::default()).expect("pivot");
        assert!(!full.inliers[4]);
        let cv = cross_validate_pivot(&poses, &full, &PivotOptions::default());
        assert_eq!(cv.left_out.len(), full.inliers.iter().filter(|&&k| k).count());
        assert!(cv.failed.is_empty());
        assert!(cv.rms_mm > cv.fit_rms_mm && cv.rms_mm < 0.2, "{cv:?}");
        assert!(cv.spreads[0].max < 0.1, "{:?}", cv.spreads);

        let iso = Isometry3::from_parts(
            Translation3::new(1.0, 2.0, 3.0),
            UnitQuaternion::from_axis_angle(&Unit::new_normalize(Vector3::new(1.0, 2.0, 0.5)), 0.7),
        );
        let sp = PixelSpacing::new(0.1, 0.12).expect("spacing");
        let px: Vec<(f64, f64)> = (0..15)
            .map(|_| (g.random_range(0.0..600.0), g.random_range(0.0..400.0)))
            .collect();
        let pts: Vec<Point3<f64>> = px
            .iter()
            .map(|&(u, v)| iso * sp.pixel_to_plane_mm(u, v))
            .collect();
        let opts = RegistrationOptions::default();
        for spacing in [Some(sp), None] {
            let full = match spacing {
                Some(s) => register_known_spacing(&px, &pts, s, &opts),
                None => register_unknown_spacing(&px, &pts, &opts),
            }
            .expect("registration");
            let cv = cross_validate_registration(&px, &pts, spacing, &full, &opts);
            assert_eq!(cv.left_out.len(), 15);
            assert!(cv.max_mm < 1e-6, "{spacing:?}: {cv:?}");
            assert!(cv.spreads.iter().all(|s| s.max < 1e-6), "{:?}", cv.spreads);
        }
    }

    /// Noisy circle (0.05 mm): left-out errors a little above the fit residuals, small axis
    /// and centre spreads; a refit that cannot run (too few points) is counted as failed.
    #[test]
    fn circle_stage_and_failed_refits() {
        let mut g = rng(4);
        let n = Unit::new_normalize(Vector3::new(0.1, 0.05, 1.0));
        let c = Point3::new(1.0, 2.0, 3.0);
        let angles: Vec<f64> = (-10..=10).map(|i| 4.0 * i as f64).collect();
        let start = n.cross(&Vector3::x()).normalize() * 25.0;
        let pts: Vec<Point3<f64>> = angles
            .iter()
            .map(|&a| c + UnitQuaternion::from_axis_angle(&n, a.to_radians()) * start + gauss3(&mut g, 0.05))
            .collect();
        let opts = CircleFitOptions::default();
        let full = fit_circle(&pts, &angles, &opts).expect("circle");
        let cv = cross_validate_circle(&pts, &angles, &full, &opts);
        assert_eq!(
            cv.left_out.len() + cv.failed.len(),
            full.inliers.iter().filter(|&&k| k).count()
        );
        assert!(cv.rms_mm > cv.fit_rms_mm && cv.rms_mm < 0.15, "{cv:?}");
        assert!(
            cv.spreads[0].max < 1.0 && cv.spreads[1].max < 1.0,
            "{:?}",
            cv.spreads
        );

        let few = fit_circle(&pts[..4], &angles[..4], &opts).expect("4 points");
        let cv = cross_validate_circle(&pts[..4], &angles[..4], &few, &opts);
        assert_eq!(cv.failed.len(), 4);
        assert!(cv.left_out.is_empty() && cv.rms_mm.is_nan() && cv.worst.is_none());
    }
}
