//! 3D line fit of a tracked point against a motor command (procedures 3 and 4 of the seed
//! paper: needle direction `v_n` in `R`, probe translation direction `v_p` in `L`).
//!
//! Input: points `p_i` (mm, any one frame) and the motor command `c_i` at each (e.g.
//! `needle_mm`, `probe_mm`; any unit). The line is the total-least-squares fit: it passes
//! through the inlier centroid `p̄` with direction `d` = the first right singular vector of
//! the centred inlier points (the direction of largest spread), which minimises the sum of
//! squared perpendicular distances `|(p_i - p̄) - ((p_i - p̄)·d) d|` (the residuals, mm).
//!
//! `d` is oriented so that an increasing command moves along `+d`: with the projections
//! `s_i = (p_i - p̄)·d`, the slope `mm_per_unit = cov(s, c) / var(c)` (least squares of `s`
//! on `c`, mm per command unit) is made positive. `spacing_proportion` is the seed paper's
//! ratio: the mean, over consecutive inliers in input order whose commands differ, of
//! `|s_{k+1} - s_k| / |c_{k+1} - c_k|` (1 when a command unit is one millimetre of travel).
//!
//! Outliers are rejected iteratively on the perpendicular distances (see [`crate::robust`]).
//! At least 3 points with a non-zero command spread and not all coincident are required.

use nalgebra::{Point3, Unit, Vector3};
use serde::Serialize;

use crate::pointset::{centred_svd, check_inputs, CentredSvd};
use crate::robust::{fit_with_rejection, masked_rms_max, not_above};
use crate::GeometryError;

const SOLVER: &str = "fit_line";

/// Options of [`fit_line`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LineFitOptions {
    /// Outlier threshold `k` on the perpendicular distances (`mean + k * sd` of the
    /// inliers). Default 3.0; non-positive disables.
    pub outlier_sigma: f64,
    /// Most rejection rounds (each refits). Default 3; 0 disables rejection.
    pub max_rejection_rounds: usize,
    /// Start the rejection from the least-median-of-squares fit of minimal subsets (3 points)
    /// instead of the least-squares fit of all (see [`crate::robust`]): survives gross
    /// outliers such as decoy detections. Default true; only used while rejection is enabled.
    pub robust_start: bool,
}

impl Default for LineFitOptions {
    fn default() -> Self {
        Self {
            outlier_sigma: 3.0,
            max_rejection_rounds: 3,
            robust_start: true,
        }
    }
}

/// Result of [`fit_line`]; positions in the frame of the input points.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LineFit {
    /// A point on the line: the centroid of the inliers, mm.
    pub point_mm: Point3<f64>,
    /// Unit direction; an increasing command moves along `+direction`.
    pub direction: Unit<Vector3<f64>>,
    /// Per point (all points, input order): perpendicular distance to the line, mm.
    pub residuals_mm: Vec<f64>,
    /// Per point: kept by the outlier rejection.
    pub inliers: Vec<bool>,
    /// RMS perpendicular distance over the inliers, mm.
    pub rms_mm: f64,
    /// Largest perpendicular distance over the inliers, mm.
    pub max_mm: f64,
    /// Least-squares slope of the projection along `direction` on the command, mm per
    /// command unit (positive).
    pub mm_per_unit: f64,
    /// Mean over consecutive inlier pairs of |projected step| / |commanded step|.
    pub spacing_proportion: f64,
    /// Mean command over the inliers: the command at which the fitted motion is at `point_mm`.
    pub command_at_point: f64,
}

impl LineFit {
    /// The fitted position (mm) at `command`: `point_mm + direction * (command -
    /// command_at_point) * mm_per_unit`.
    pub fn point_at(&self, command: f64) -> Point3<f64> {
        self.point_mm + self.direction.into_inner() * ((command - self.command_at_point) * self.mm_per_unit)
    }
}

struct Line {
    point: Point3<f64>,
    dir: Vector3<f64>,
    slope: f64,
    cbar: f64,
}

fn fit_inliers(points: &[Point3<f64>], commands: &[f64], mask: &[bool]) -> Result<Line, GeometryError> {
    let CentredSvd {
        idx,
        centroid,
        v_t,
        singular_values,
    } = centred_svd(SOLVER, points, commands, mask, 3, ("command", ""))?;
    let nf = idx.len() as f64;
    let s1 = singular_values[0];
    // Points all within 1e-9 mm (RMS) of their centroid: no direction.
    if not_above(s1, 1e-9 * nf.sqrt()) {
        return Err(GeometryError::Degenerate {
            solver: SOLVER,
            why: format!("points coincide (spread {:.3e} mm)", s1 / nf.sqrt()),
        });
    }
    let mut dir = Vector3::new(v_t[(0, 0)], v_t[(0, 1)], v_t[(0, 2)]).normalize();
    let cbar = idx.iter().map(|&i| commands[i]).sum::<f64>() / nf;
    let (mut cov, mut var) = (0.0, 0.0);
    for &i in &idx {
        let s = (points[i].coords - centroid).dot(&dir);
        cov += s * (commands[i] - cbar);
        var += (commands[i] - cbar).powi(2);
    }
    if cov < 0.0 {
        dir = -dir;
        cov = -cov;
    }
    Ok(Line {
        point: Point3::from(centroid),
        dir,
        slope: cov / var,
        cbar,
    })
}

fn perpendicular(line: &Line, p: &Point3<f64>) -> f64 {
    let d = p - line.point;
    (d - line.dir * d.dot(&line.dir)).norm()
}

/// Total-least-squares 3D line through `points_mm` oriented by `commands` (see the module
/// docs).
///
/// # Errors
/// [`GeometryError::LengthMismatch`], [`GeometryError::NotFinite`], [`GeometryError::TooFew`]
/// (fewer than 3 points) and [`GeometryError::Degenerate`] (no command spread, or all points
/// coincident).
pub fn fit_line(
    points_mm: &[Point3<f64>],
    commands: &[f64],
    opts: &LineFitOptions,
) -> Result<LineFit, GeometryError> {
    check_inputs(SOLVER, points_mm, commands, "command")?;
    let robust = fit_with_rejection(
        points_mm.len(),
        3,
        opts.outlier_sigma,
        opts.max_rejection_rounds,
        opts.robust_start.then_some(3),
        |mask: &[bool]| {
            let line = fit_inliers(points_mm, commands, mask)?;
            let res = points_mm.iter().map(|p| perpendicular(&line, p)).collect();
            Ok((line, res))
        },
    )?;
    let line = robust.model;
    let (rms, max) = masked_rms_max(&robust.residuals, &robust.inliers);
    let idx: Vec<usize> = robust
        .inliers
        .iter()
        .enumerate()
        .filter(|(_, &m)| m)
        .map(|(i, _)| i)
        .collect();
    let (mut sum, mut count) = (0.0, 0usize);
    for w in idx.windows(2) {
        let dc = commands[w[1]] - commands[w[0]];
        if dc != 0.0 {
            let ds = (points_mm[w[1]] - points_mm[w[0]]).dot(&line.dir);
            sum += ds.abs() / dc.abs();
            count += 1;
        }
    }
    Ok(LineFit {
        point_mm: line.point,
        direction: Unit::new_unchecked(line.dir),
        residuals_mm: robust.residuals,
        inliers: robust.inliers,
        rms_mm: rms,
        max_mm: max,
        mm_per_unit: line.slope,
        spacing_proportion: if count > 0 { sum / count as f64 } else { f64::NAN },
        command_at_point: line.cbar,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::{angle_deg, gauss3, p3, random_isometry, rng, unit_vector};
    use proptest::prelude::*;
    use rand::Rng;
    use rand_chacha::ChaCha8Rng;

    /// `n` points at commands `0, step, 2 step, ...` along `dir` from `start`, moving
    /// `mm_per_unit` mm per command unit, with Gaussian noise `sigma` mm per coordinate.
    fn track(
        g: &mut ChaCha8Rng,
        n: usize,
        step: f64,
        mm_per_unit: f64,
        dir: &Vector3<f64>,
        sigma: f64,
    ) -> (Vec<Point3<f64>>, Vec<f64>) {
        let start = p3(10.0, -40.0, 150.0);
        let cmds: Vec<f64> = (0..n).map(|i| i as f64 * step).collect();
        let pts = cmds
            .iter()
            .map(|c| start + dir * (c * mm_per_unit) + gauss3(g, sigma))
            .collect();
        (pts, cmds)
    }

    fn dir() -> Vector3<f64> {
        Vector3::new(0.3, -0.5, 0.8).normalize()
    }

    #[test]
    fn exact_line() {
        let (pts, cmds) = track(&mut rng(1), 12, 5.0, 1.0, &dir(), 0.0);
        let f = fit_line(&pts, &cmds, &LineFitOptions::default()).expect("ok");
        assert!((f.direction.into_inner() - dir()).norm() < 1e-12);
        assert!((f.mm_per_unit - 1.0).abs() < 1e-12 && (f.spacing_proportion - 1.0).abs() < 1e-12);
        assert!(f.rms_mm < 1e-12 && f.inliers.iter().all(|&b| b));
        // The centroid lies on the line: at command 27.5 mm.
        assert!((f.point_mm - (p3(10.0, -40.0, 150.0) + dir() * 27.5)).norm() < 1e-12);
        assert!((f.command_at_point - 27.5).abs() < 1e-12);
        assert!((f.point_at(0.0) - p3(10.0, -40.0, 150.0)).norm() < 1e-12);
    }

    /// 12 points over 55 mm of travel (5 mm steps), 0.05 mm noise per coordinate: direction
    /// within 0.2 deg, mm_per_unit and spacing_proportion within 1 % (20 seeds).
    #[test]
    fn noisy_12_points_direction_within_0_2_deg() {
        for seed in 0..20 {
            let mut g = rng(100 + seed);
            let d = unit_vector(&mut g).into_inner();
            let (pts, cmds) = track(&mut g, 12, 5.0, 1.0, &d, 0.05);
            let f = fit_line(&pts, &cmds, &LineFitOptions::default()).expect("ok");
            let e = angle_deg(&f.direction, &d);
            assert!(e < 0.2, "seed {seed}: direction error {e:.4} deg");
            assert!(
                (f.mm_per_unit - 1.0).abs() < 0.01,
                "seed {seed}: {}",
                f.mm_per_unit
            );
            assert!(
                (f.spacing_proportion - 1.0).abs() < 0.01,
                "seed {seed}: {}",
                f.spacing_proportion
            );
            assert!(f.rms_mm > 0.01 && f.rms_mm < 0.15);
        }
    }

    #[test]
    fn orientation_follows_commands_and_scale_is_recovered() {
        // 0.5 mm per command unit, commands decreasing along +dir: direction must flip.
        let (pts, cmds) = track(&mut rng(2), 10, 4.0, 0.5, &dir(), 0.0);
        let f = fit_line(&pts, &cmds, &LineFitOptions::default()).expect("ok");
        assert!((f.direction.into_inner() - dir()).norm() < 1e-12);
        assert!((f.mm_per_unit - 0.5).abs() < 1e-12 && (f.spacing_proportion - 0.5).abs() < 1e-12);
        let neg: Vec<f64> = cmds.iter().map(|c| -c).collect();
        let f = fit_line(&pts, &neg, &LineFitOptions::default()).expect("ok");
        assert!((f.direction.into_inner() + dir()).norm() < 1e-12);
        assert!(f.mm_per_unit > 0.0);
    }

    /// 2 of 20 points (10 %) knocked 1-4 mm off the line are rejected; direction still within 0.2 deg.
    #[test]
    fn gross_outliers_are_rejected() {
        for seed in 0..10 {
            let mut g = rng(200 + seed);
            let (mut pts, cmds) = track(&mut g, 20, 3.0, 1.0, &dir(), 0.05);
            let bad = [4usize, 15];
            for &i in &bad {
                let off = unit_vector(&mut g).into_inner();
                let perp = (off - dir() * off.dot(&dir())).normalize();
                pts[i] += perp * g.random_range(1.0..4.0);
            }
            let f = fit_line(&pts, &cmds, &LineFitOptions::default()).expect("ok");
            for &i in &bad {
                assert!(!f.inliers[i], "seed {seed}: outlier {i} kept");
            }
            assert!(angle_deg(&f.direction, &dir()) < 0.2);
            assert!(f.residuals_mm[bad[0]] > 0.5 && f.max_mm < 0.5);
        }
    }

    /// 10 % decoys: 1 of 12 points (the needle sweep's 0-55 mm in 5 mm steps) or 2 of 20,
    /// random ones, knocked 1-30 mm off the line, 10 seeds each. With the default (LMedS
    /// start, then 3-sigma) every seed meets the clean tolerances of
    /// `noisy_12_points_direction_within_0_2_deg` (direction 0.2 deg, mm_per_unit 1 %) and
    /// rejects every decoy. The alternatives are compared with it rather than required to
    /// fail: on every seed the fit without rejection (`outlier_sigma = inf`) has a larger
    /// direction error, and 3-sigma rejection started from the least-squares fit
    /// (`robust_start = false`) is not better over the seeds: neither in the worst direction
    /// error nor (by more than 0.01 deg) in their sum.
    #[test]
    fn decoy_outliers_within_clean_tolerance_best_with_rejection() {
        for (n, step, n_bad) in [(12usize, 5.0, 1usize), (20, 3.0, 2)] {
            let (mut worst, mut worst_ls, mut best_off) = (0.0_f64, 0.0_f64, f64::INFINITY);
            let mut sums = (0.0, 0.0);
            for seed in 0..10 {
                let mut g = rng(300 + seed);
                let d = unit_vector(&mut g).into_inner();
                let (mut pts, cmds) = track(&mut g, n, step, 1.0, &d, 0.05);
                let bad = crate::robust::tests::distinct_indices(&mut g, n, n_bad);
                for &i in &bad {
                    let off = unit_vector(&mut g).into_inner();
                    let perp = (off - d * off.dot(&d)).normalize();
                    pts[i] += perp * g.random_range(1.0..30.0);
                }
                let run = |o: &LineFitOptions| fit_line(&pts, &cmds, o).expect("ok");
                let within =
                    |f: &LineFit| angle_deg(&f.direction, &d) < 0.2 && (f.mm_per_unit - 1.0).abs() < 0.01;
                let f = run(&LineFitOptions::default());
                let e = angle_deg(&f.direction, &d);
                assert!(
                    within(&f),
                    "n {n} seed {seed}: {e:.4} deg, {} mm/unit",
                    f.mm_per_unit
                );
                for &i in &bad {
                    assert!(!f.inliers[i], "n {n} seed {seed}: decoy {i} kept");
                }
                let f_ls = run(&LineFitOptions {
                    robust_start: false,
                    ..LineFitOptions::default()
                });
                let f_off = run(&LineFitOptions {
                    outlier_sigma: f64::INFINITY,
                    ..LineFitOptions::default()
                });
                let (e_off, e_ls) = (angle_deg(&f_off.direction, &d), angle_deg(&f_ls.direction, &d));
                assert!(
                    e_off > e,
                    "n {n} seed {seed}: {e_off:.4} deg without rejection, {e:.4} deg with"
                );
                sums = (sums.0 + e, sums.1 + e_ls);
                worst = worst.max(e);
                worst_ls = worst_ls.max(e_ls);
                best_off = best_off.min(e_off);
            }
            // over the seeds (single seeds that both fit within tolerance differ by noise)
            assert!(
                worst <= worst_ls && sums.0 <= sums.1 + 0.01,
                "n {n}: direction error worst {worst:.4} / {worst_ls:.4} deg, summed {:.4} / {:.4} deg \
                 (LMedS / least-squares start)",
                sums.0,
                sums.1
            );
            eprintln!(
                "line, {n_bad} of {n} points 1-30 mm off: worst direction error {worst:.4} deg (LMedS + \
                 3-sigma), {worst_ls:.4} deg (3-sigma from least squares), best {best_off:.4} deg without rejection"
            );
        }
    }

    #[test]
    fn degenerate_inputs() {
        let o = LineFitOptions::default();
        let (pts, cmds) = track(&mut rng(3), 5, 1.0, 1.0, &dir(), 0.0);
        assert!(matches!(
            fit_line(&pts[..2], &cmds[..2], &o),
            Err(GeometryError::TooFew { got: 2, need: 3, .. })
        ));
        assert!(matches!(
            fit_line(&pts, &cmds[..4], &o),
            Err(GeometryError::LengthMismatch { .. })
        ));
        match fit_line(&pts, &[2.0; 5], &o) {
            Err(GeometryError::Degenerate { why, .. }) => assert!(why.contains("command spread"), "{why}"),
            other => panic!("expected Degenerate, got {other:?}"),
        }
        match fit_line(&[p3(1.0, 2.0, 3.0); 5], &cmds, &o) {
            Err(GeometryError::Degenerate { why, .. }) => assert!(why.contains("coincide"), "{why}"),
            other => panic!("expected Degenerate, got {other:?}"),
        }
        let mut bad = pts.clone();
        bad[1].z = f64::NAN;
        assert!(matches!(
            fit_line(&bad, &cmds, &o),
            Err(GeometryError::NotFinite { .. })
        ));
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(32))]

        /// Under a rigid transform G of the points the line moves by G, the fit quality does not change.
        #[test]
        fn equivariant_under_rigid_transform(seed in 0u64..10_000) {
            let mut g = rng(seed);
            let (pts, cmds) = track(&mut g, 12, 5.0, 1.0, &dir(), 0.05);
            let big = random_isometry(&mut g, 300.0);
            let moved: Vec<_> = pts.iter().map(|p| big * p).collect();
            let a = fit_line(&pts, &cmds, &LineFitOptions::default()).expect("ok");
            let b = fit_line(&moved, &cmds, &LineFitOptions::default()).expect("ok");
            prop_assert!((b.direction.into_inner() - big.rotation * a.direction.into_inner()).norm() < 1e-9);
            prop_assert!((b.point_mm - big * a.point_mm).norm() < 1e-8);
            prop_assert!((a.rms_mm - b.rms_mm).abs() < 1e-9);
            prop_assert_eq!(&a.inliers, &b.inliers);
        }
    }
}
