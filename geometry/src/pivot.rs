//! Pivot calibration of the needle tip (procedure 1 of the seed paper).
//!
//! The needle tip is held on one fixed point while the right arm takes many poses
//! `B_T_R_i = (R_i, t_i)` (rotation, translation in mm). The unknowns are the tip
//! `p_t = P_t(0)` in the right flange `R` and the pivot point `p_B` in the base `B`, both
//! mm. Every pose gives three linear equations
//!
//! ```text
//! R_i p_t + t_i = p_B   <=>   [R_i  -I] [p_t; p_B] = -t_i
//! ```
//!
//! stacked into a `3N x 6` system and solved in the least-squares sense by SVD. The
//! residual of pose `i` is the distance `|R_i p_t + t_i - p_B|` (mm) between where that
//! pose puts the tip and the pivot. Outliers are rejected iteratively (PLUS-style
//! `mean + k * sd` on the residuals, see [`crate::robust`]), refitting on the inliers.
//!
//! The system is only determined when the poses rotate about at least two different axes.
//! The input is rejected when the largest pairwise rotation angle between poses (the
//! "rotation spread") is below [`PivotOptions::min_rotation_spread_deg`], or when the
//! smallest singular value of the stacked system relative to the largest is below
//! [`MIN_SINGULAR_RATIO`] (rotations about one axis only: the tip is free along it).

use nalgebra::{DMatrix, DVector, Point3};
use serde::Serialize;

use crate::frames::RightFlangeToBase;
use crate::robust::{below, fit_with_rejection, masked_mean_sd, masked_rms_max};
use crate::GeometryError;

const SOLVER: &str = "pivot_calibrate";

/// Smallest accepted ratio of the smallest to the largest singular value of the stacked
/// `3N x 6` system; below it the tip is undetermined along one direction.
pub const MIN_SINGULAR_RATIO: f64 = 1e-6;

/// Options of [`pivot_calibrate`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PivotOptions {
    /// Outlier threshold `k`: a pose whose residual exceeds `mean + k * sd` of the inlier
    /// residuals is rejected. Default 3.0 (PLUS's 3-sigma); non-positive disables.
    pub outlier_sigma: f64,
    /// Most rejection rounds (each refits). Default 5; 0 disables rejection.
    pub max_rejection_rounds: usize,
    /// Smallest accepted rotation spread (largest pairwise rotation angle between poses),
    /// degrees. Default 10.0.
    pub min_rotation_spread_deg: f64,
    /// Start the rejection from the least-median-of-squares fit of minimal subsets (4 poses)
    /// instead of the least-squares fit of all (see [`crate::robust`]): survives gross
    /// outliers such as decoy detections. Default true; only used while rejection is enabled.
    pub robust_start: bool,
}

impl Default for PivotOptions {
    fn default() -> Self {
        Self {
            outlier_sigma: 3.0,
            max_rejection_rounds: 5,
            min_rotation_spread_deg: 10.0,
            robust_start: true,
        }
    }
}

/// Result of [`pivot_calibrate`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PivotReport {
    /// `P_t(0)`: the needle tip in the right flange `R`, mm.
    pub tip_in_flange_mm: Point3<f64>,
    /// The fixed pivot point in the base `B`, mm.
    pub pivot_in_base_mm: Point3<f64>,
    /// Per pose (all poses, in input order): `|B_T_R_i * P_t(0) - pivot|`, mm.
    pub residuals_mm: Vec<f64>,
    /// Per pose: kept by the outlier rejection.
    pub inliers: Vec<bool>,
    /// Mean residual over the inliers, mm.
    pub mean_mm: f64,
    /// RMS residual over the inliers, mm.
    pub rms_mm: f64,
    /// Largest residual over the inliers, mm.
    pub max_mm: f64,
    /// Largest pairwise rotation angle between the inlier poses, degrees.
    pub rotation_spread_deg: f64,
    /// Smallest over largest singular value of the inliers' stacked system (1 = ideal,
    /// near 0 = tip poorly determined along one direction).
    pub singular_ratio: f64,
}

/// Largest pairwise rotation angle (degrees) between the selected poses.
fn rotation_spread_deg(poses: &[RightFlangeToBase], mask: &[bool]) -> f64 {
    let sel: Vec<_> = poses
        .iter()
        .zip(mask)
        .filter(|(_, &m)| m)
        .map(|(p, _)| p.0.rotation)
        .collect();
    let mut max = 0.0_f64;
    for (i, a) in sel.iter().enumerate() {
        for b in &sel[i + 1..] {
            max = max.max(a.angle_to(b));
        }
    }
    max.to_degrees()
}

/// The least-squares `(p_t, p_B, singular ratio)` of the masked poses.
fn solve(
    poses: &[RightFlangeToBase],
    mask: &[bool],
    opts: &PivotOptions,
) -> Result<(Point3<f64>, Point3<f64>, f64, f64), GeometryError> {
    let n = mask.iter().filter(|&&m| m).count();
    if n < 4 {
        return Err(GeometryError::TooFew {
            solver: SOLVER,
            got: n,
            need: 4,
        });
    }
    let spread = rotation_spread_deg(poses, mask);
    if below(spread, opts.min_rotation_spread_deg) {
        return Err(GeometryError::Degenerate {
            solver: SOLVER,
            why: format!(
                "rotation spread {spread:.3} deg is below the minimum {:.3} deg",
                opts.min_rotation_spread_deg
            ),
        });
    }
    let mut a = DMatrix::zeros(3 * n, 6);
    let mut b = DVector::zeros(3 * n);
    for (k, pose) in poses
        .iter()
        .zip(mask)
        .filter(|(_, &m)| m)
        .map(|(p, _)| p)
        .enumerate()
    {
        let r = pose.0.rotation.to_rotation_matrix();
        let t = pose.0.translation.vector;
        for i in 0..3 {
            for j in 0..3 {
                a[(3 * k + i, j)] = r[(i, j)];
            }
            a[(3 * k + i, 3 + i)] = -1.0;
            b[3 * k + i] = -t[i];
        }
    }
    let svd = a.svd(true, true);
    let s_max = svd.singular_values.max();
    let s_min = svd.singular_values.min();
    let ratio = if s_max > 0.0 { s_min / s_max } else { 0.0 };
    if below(ratio, MIN_SINGULAR_RATIO) {
        return Err(GeometryError::Degenerate {
            solver: SOLVER,
            why: format!(
                "singular value ratio {ratio:.3e} of the pivot system is below {MIN_SINGULAR_RATIO:.0e} \
                 (poses rotate about a single axis; rotation spread {spread:.3} deg)"
            ),
        });
    }
    let x = svd.solve(&b, 0.0).map_err(|why| GeometryError::Degenerate {
        solver: SOLVER,
        why: why.to_string(),
    })?;
    Ok((
        Point3::new(x[0], x[1], x[2]),
        Point3::new(x[3], x[4], x[5]),
        ratio,
        spread,
    ))
}

/// Tip `P_t(0)` in `R` and pivot in `B` (mm) from right-arm poses `B_T_R` that all hold the
/// tip on one fixed point; see the module docs.
///
/// # Errors
/// - [`GeometryError::NotFinite`] if a pose is not finite;
/// - [`GeometryError::TooFew`] with fewer than 4 poses;
/// - [`GeometryError::Degenerate`] if the rotation spread (degrees, in the message) is below
///   `opts.min_rotation_spread_deg`, or the poses rotate about one axis only.
pub fn pivot_calibrate(
    poses: &[RightFlangeToBase],
    opts: &PivotOptions,
) -> Result<PivotReport, GeometryError> {
    if poses.iter().any(|p| {
        let h = p.0.to_homogeneous();
        !h.iter().all(|v| v.is_finite())
    }) {
        return Err(GeometryError::NotFinite {
            what: "right-arm pose",
        });
    }
    let robust = fit_with_rejection(
        poses.len(),
        4,
        opts.outlier_sigma,
        opts.max_rejection_rounds,
        opts.robust_start.then_some(4),
        |mask: &[bool]| {
            let (tip, pivot, ratio, spread) = solve(poses, mask, opts)?;
            let res = poses.iter().map(|p| (p.0 * tip - pivot).norm()).collect();
            Ok(((tip, pivot, ratio, spread), res))
        },
    )?;
    let (tip, pivot, ratio, spread) = robust.model;
    let (mean, _) = masked_mean_sd(&robust.residuals, &robust.inliers);
    let (rms, max) = masked_rms_max(&robust.residuals, &robust.inliers);
    Ok(PivotReport {
        tip_in_flange_mm: tip,
        pivot_in_base_mm: pivot,
        residuals_mm: robust.residuals,
        inliers: robust.inliers,
        mean_mm: mean,
        rms_mm: rms,
        max_mm: max,
        rotation_spread_deg: spread,
        singular_ratio: ratio,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::{gauss3, p3, random_isometry, rng, rotation_within, unit_vector};
    use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
    use proptest::prelude::*;
    use rand::Rng;
    use rand_chacha::ChaCha8Rng;

    const TIP: Point3<f64> = Point3::new(4.0, -3.0, 182.0);
    const PIVOT: Point3<f64> = Point3::new(420.0, 95.0, 210.0);

    /// `n` poses holding `TIP` (in R) on `PIVOT` (in B), each rotated within `spread_deg`
    /// (per scaled-axis component) of a common attitude, with Gaussian pose noise.
    fn poses(
        rng: &mut ChaCha8Rng,
        n: usize,
        spread_deg: f64,
        noise_mm: f64,
        noise_deg: f64,
    ) -> Vec<RightFlangeToBase> {
        let base = UnitQuaternion::from_euler_angles(0.3, -0.2, 1.1);
        (0..n)
            .map(|_| {
                let r = rotation_within(rng, spread_deg) * base;
                let t = PIVOT.coords - r * TIP.coords;
                let r_noisy = UnitQuaternion::from_scaled_axis(gauss3(rng, noise_deg.to_radians())) * r;
                let t_noisy = t + gauss3(rng, noise_mm);
                RightFlangeToBase(Isometry3::from_parts(Translation3::from(t_noisy), r_noisy))
            })
            .collect()
    }

    #[test]
    fn exact_poses_give_exact_tip() {
        let ps = poses(&mut rng(1), 8, 30.0, 0.0, 0.0);
        let r = pivot_calibrate(&ps, &PivotOptions::default()).expect("solvable");
        assert!(
            (r.tip_in_flange_mm - TIP).norm() < 1e-9,
            "{:?}",
            r.tip_in_flange_mm
        );
        assert!((r.pivot_in_base_mm - PIVOT).norm() < 1e-9);
        assert!(r.rms_mm < 1e-9 && r.inliers.iter().all(|&b| b));
        assert_eq!(r.residuals_mm.len(), 8);
    }

    /// 30 poses within +-30 deg (per scaled-axis component), 0.05 mm / 0.01 deg (1 sigma per
    /// axis) pose noise, 20 seeds: tip and pivot within 0.15 mm on every seed and RMS tip
    /// error over the seeds within 0.07 mm. (The tip's standard error is about
    /// sigma / (angular spread * sqrt(N)) ~ 0.03 mm per axis, so single seeds reach 0.1 mm.)
    #[test]
    fn noisy_30_poses_tip_within_0_15_mm_rms_0_07_mm() {
        let mut sq = 0.0;
        for seed in 0..20 {
            let ps = poses(&mut rng(100 + seed), 30, 30.0, 0.05, 0.01);
            let r = pivot_calibrate(&ps, &PivotOptions::default()).expect("solvable");
            let e_tip = (r.tip_in_flange_mm - TIP).norm();
            let e_piv = (r.pivot_in_base_mm - PIVOT).norm();
            assert!(e_tip < 0.15, "seed {seed}: tip error {e_tip:.4} mm");
            assert!(e_piv < 0.15, "seed {seed}: pivot error {e_piv:.4} mm");
            let kept = r.inliers.iter().filter(|&&b| b).count();
            assert!(kept >= 26, "seed {seed}: too many rejected");
            // The reported figures are those of the inliers' distances |R_i tip + t_i - pivot|,
            // recomputed here from the poses and the estimate.
            let d: Vec<f64> = ps
                .iter()
                .zip(&r.inliers)
                .filter(|(_, k)| **k)
                .map(|(p, _)| (p.0 * r.tip_in_flange_mm - r.pivot_in_base_mm).norm())
                .collect();
            let mean = d.iter().sum::<f64>() / d.len() as f64;
            let rms = (d.iter().map(|x| x * x).sum::<f64>() / d.len() as f64).sqrt();
            let max = d.iter().copied().fold(0.0, f64::max);
            assert!(
                (r.mean_mm - mean).abs() < 1e-9 && (r.rms_mm - rms).abs() < 1e-9 && (r.max_mm - max).abs() < 1e-9,
                "seed {seed}: reported mean/rms/max {:.6}/{:.6}/{:.6}, recomputed {mean:.6}/{rms:.6}/{max:.6}",
                r.mean_mm,
                r.rms_mm,
                r.max_mm
            );
            // ... and the RMS is what the pose noise predicts: 0.05 mm on each of 3 axes plus
            // 0.01 deg on the 2 axes across the 182 mm lever, less the 6 fitted parameters'
            // share of the 3 N components (about 0.094 mm); a 30-pose RMS has a relative
            // standard error of about 8 %, and the rejection trims the largest.
            let lever_mm = TIP.coords.norm() * 0.01_f64.to_radians();
            let per_pose = 3.0 * 0.05_f64.powi(2) + 2.0 * lever_mm * lever_mm;
            let predicted = (per_pose * (3.0 * 30.0 - 6.0) / (3.0 * 30.0)).sqrt();
            assert!(
                (0.7 * predicted..1.25 * predicted).contains(&r.rms_mm),
                "seed {seed}: rms {:.4} mm, the noise predicts {predicted:.4} mm",
                r.rms_mm
            );
            assert!(r.rotation_spread_deg > 30.0 && r.rotation_spread_deg < 110.0);
            sq += e_tip * e_tip;
        }
        let rms = (sq / 20.0).sqrt();
        assert!(rms < 0.07, "RMS tip error {rms:.4} mm");
    }

    /// 10% gross outliers (3 of 30 poses with the tip slipped 3-10 mm) are rejected and the
    /// tip is still within 0.1 mm.
    #[test]
    fn gross_outliers_are_rejected() {
        for seed in 0..10 {
            let mut g = rng(200 + seed);
            let mut ps = poses(&mut g, 30, 30.0, 0.05, 0.01);
            let bad = [2usize, 13, 27];
            for &i in &bad {
                let slip = unit_vector(&mut g).into_inner() * g.random_range(3.0..10.0);
                ps[i].0.translation.vector += slip;
            }
            let r = pivot_calibrate(&ps, &PivotOptions::default()).expect("solvable");
            for &i in &bad {
                assert!(
                    !r.inliers[i],
                    "seed {seed}: outlier {i} kept (residual {})",
                    r.residuals_mm[i]
                );
            }
            let e_tip = (r.tip_in_flange_mm - TIP).norm();
            assert!(e_tip < 0.1, "seed {seed}: tip error {e_tip:.4} mm");
            assert!(r.residuals_mm[bad[0]] > 1.0);
            // Without rejection the slipped poses pull the tip off by far more.
            let no_rej = PivotOptions {
                max_rejection_rounds: 0,
                ..PivotOptions::default()
            };
            let r0 = pivot_calibrate(&ps, &no_rej).expect("solvable");
            assert!(r0.inliers.iter().all(|&b| b));
            assert!((r0.tip_in_flange_mm - TIP).norm() > e_tip);
        }
    }

    /// 10 % decoys: 3 of 30 poses (random ones) with the tip slipped 2-30 mm, 10 seeds. With
    /// the default (LMedS start, then 3-sigma) every seed meets the clean tolerances of
    /// `noisy_30_poses_tip_within_0_15_mm_rms_0_07_mm` (tip and pivot within 0.15 mm) and
    /// rejects every slipped pose. The alternatives are compared with it rather than required
    /// to fail: on every seed the fit without rejection (`outlier_sigma = inf`) has a larger
    /// error, and 3-sigma rejection started from the least-squares fit (`robust_start =
    /// false`) is not better over the seeds: neither in the worst error nor (by more than
    /// 0.01 mm) in their sum.
    #[test]
    fn decoy_outliers_within_clean_tolerance_best_with_rejection() {
        let (mut worst, mut worst_ls, mut best_off) = (0.0_f64, 0.0_f64, f64::INFINITY);
        let mut sums = (0.0, 0.0);
        for seed in 0..10 {
            let mut g = rng(300 + seed);
            let mut ps = poses(&mut g, 30, 30.0, 0.05, 0.01);
            let bad = crate::robust::tests::distinct_indices(&mut g, 30, 3);
            for &i in &bad {
                let slip = unit_vector(&mut g).into_inner() * g.random_range(2.0..30.0);
                ps[i].0.translation.vector += slip;
            }
            let err = |o: &PivotOptions| {
                let r = pivot_calibrate(&ps, o).expect("solvable");
                let e = (r.tip_in_flange_mm - TIP)
                    .norm()
                    .max((r.pivot_in_base_mm - PIVOT).norm());
                (e, r)
            };
            let (e, r) = err(&PivotOptions::default());
            assert!(e < 0.15, "seed {seed}: tip/pivot error {e:.4} mm with rejection");
            for &i in &bad {
                assert!(!r.inliers[i], "seed {seed}: slipped pose {i} kept");
            }
            let (e_ls, _) = err(&PivotOptions {
                robust_start: false,
                ..PivotOptions::default()
            });
            let (e_off, _) = err(&PivotOptions {
                outlier_sigma: f64::INFINITY,
                ..PivotOptions::default()
            });
            assert!(
                e_off > e,
                "seed {seed}: {e_off:.4} mm without rejection, {e:.4} mm with"
            );
            sums = (sums.0 + e, sums.1 + e_ls);
            worst = worst.max(e);
            worst_ls = worst_ls.max(e_ls);
            best_off = best_off.min(e_off);
        }
        // over the seeds (single seeds that both fit within tolerance differ by noise)
        assert!(
            worst <= worst_ls && sums.0 <= sums.1 + 0.01,
            "error worst {worst:.4} / {worst_ls:.4} mm, summed {:.4} / {:.4} mm (LMedS / least-squares start)",
            sums.0,
            sums.1
        );
        eprintln!(
            "pivot, 10% slipped 2-30 mm: worst error {worst:.4} mm (LMedS + 3-sigma), {worst_ls:.4} mm \
             (3-sigma from least squares), best {best_off:.4} mm without rejection"
        );
    }

    #[test]
    fn fewer_than_four_poses_is_too_few() {
        let ps = poses(&mut rng(3), 3, 30.0, 0.0, 0.0);
        assert_eq!(
            pivot_calibrate(&ps, &PivotOptions::default()),
            Err(GeometryError::TooFew {
                solver: SOLVER,
                got: 3,
                need: 4
            })
        );
        assert!(matches!(
            pivot_calibrate(&[], &PivotOptions::default()),
            Err(GeometryError::TooFew { got: 0, .. })
        ));
    }

    #[test]
    fn small_rotation_spread_is_degenerate_with_spread_in_message() {
        // +-2 deg per component: pairwise angles at most ~7 deg < 10 deg.
        let ps = poses(&mut rng(4), 20, 2.0, 0.0, 0.0);
        let spread = rotation_spread_deg(&ps, &[true; 20]);
        assert!(spread < 10.0);
        match pivot_calibrate(&ps, &PivotOptions::default()) {
            Err(GeometryError::Degenerate { solver, why }) => {
                assert_eq!(solver, SOLVER);
                assert!(why.contains(&format!("{spread:.3} deg")), "{why}");
            }
            other => panic!("expected Degenerate, got {other:?}"),
        }
        // The same poses pass with a lower minimum.
        let opts = PivotOptions {
            min_rotation_spread_deg: 1.0,
            ..PivotOptions::default()
        };
        let r = pivot_calibrate(&ps, &opts).expect("solvable");
        assert!((r.tip_in_flange_mm - TIP).norm() < 1e-6);
    }

    #[test]
    fn rotation_about_one_axis_is_degenerate() {
        let axis = Vector3::new(0.2, 0.9, -0.3).normalize();
        let ps: Vec<_> = (0..12)
            .map(|i| {
                let r = UnitQuaternion::from_scaled_axis(axis * (i as f64 * 5.0 - 30.0).to_radians());
                RightFlangeToBase(Isometry3::from_parts(
                    Translation3::from(PIVOT.coords - r * TIP.coords),
                    r,
                ))
            })
            .collect();
        match pivot_calibrate(&ps, &PivotOptions::default()) {
            Err(GeometryError::Degenerate { why, .. }) => assert!(why.contains("single axis"), "{why}"),
            other => panic!("expected Degenerate, got {other:?}"),
        }
    }

    #[test]
    fn non_finite_pose_is_rejected() {
        let mut ps = poses(&mut rng(5), 10, 30.0, 0.0, 0.0);
        ps[4].0.translation.vector.y = f64::NAN;
        assert!(matches!(
            pivot_calibrate(&ps, &PivotOptions::default()),
            Err(GeometryError::NotFinite { .. })
        ));
    }

    #[test]
    fn report_serialises() {
        let ps = poses(&mut rng(6), 10, 30.0, 0.05, 0.01);
        let r = pivot_calibrate(&ps, &PivotOptions::default()).expect("solvable");
        let j = serde_json::to_value(&r).expect("serialise");
        assert!(
            j["tip_in_flange_mm"].is_array() && j["residuals_mm"].as_array().map(|a| a.len()) == Some(10)
        );
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(32))]

        /// Moving the base by a rigid `G` (B' = G B) leaves the tip unchanged and moves the
        /// pivot by `G`; moving the flange (R' with B_T_R' = B_T_R H) moves the tip by H^-1.
        #[test]
        fn equivariant_under_base_and_flange_changes(seed in 0u64..10_000) {
            let mut g = rng(seed);
            let ps = poses(&mut g, 15, 30.0, 0.05, 0.01);
            let big = random_isometry(&mut g, 500.0);
            let h = random_isometry(&mut g, 50.0);
            let r = pivot_calibrate(&ps, &PivotOptions::default()).expect("solvable");
            let moved: Vec<_> = ps.iter().map(|p| RightFlangeToBase(big * p.0)).collect();
            let rb = pivot_calibrate(&moved, &PivotOptions::default()).expect("solvable");
            prop_assert!((rb.tip_in_flange_mm - r.tip_in_flange_mm).norm() < 1e-6);
            prop_assert!((rb.pivot_in_base_mm - big * r.pivot_in_base_mm).norm() < 1e-6);
            prop_assert_eq!(&rb.inliers, &r.inliers);
            let re: Vec<_> = ps.iter().map(|p| RightFlangeToBase(p.0 * h)).collect();
            let rf = pivot_calibrate(&re, &PivotOptions::default()).expect("solvable");
            prop_assert!((rf.tip_in_flange_mm - h.inverse() * r.tip_in_flange_mm).norm() < 1e-6);
            prop_assert!((rf.pivot_in_base_mm - r.pivot_in_base_mm).norm() < 1e-6);
            let _ = p3(0.0, 0.0, 0.0);
        }
    }
}
