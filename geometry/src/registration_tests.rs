//! Tests of [`super`], kept apart to keep `registration.rs` short.

use super::*;
use crate::testutil::{gauss, gauss3, random_isometry, rng};
use levenberg_marquardt::differentiate_numerically;
use proptest::prelude::*;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

const SX: f64 = 0.10;
const SY: f64 = 0.12;

fn truth() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(12.0, -25.0, 140.0),
        UnitQuaternion::from_euler_angles(1.2, -0.4, 2.5),
    )
}

fn spacing() -> PixelSpacing {
    PixelSpacing::new(SX, SY).expect("valid")
}

/// `n` pairs uniform over an 80 x 60 mm field (800 x 500 px at 0.10 x 0.12 mm/px), pixel
/// noise `px_sigma` (per coordinate) and point noise `mm_sigma` (per coordinate).
fn pairs(g: &mut ChaCha8Rng, n: usize, px_sigma: f64, mm_sigma: f64) -> (Vec<(f64, f64)>, Vec<Point3<f64>>) {
    let t = truth();
    let mut px = Vec::new();
    let mut pts = Vec::new();
    for _ in 0..n {
        let (u, v) = (g.random_range(0.0..800.0), g.random_range(0.0..500.0));
        let p = t * Point3::new(u * SX, v * SY, 0.0) + gauss3(g, mm_sigma);
        px.push((u + gauss(g, px_sigma), v + gauss(g, px_sigma)));
        pts.push(p);
    }
    (px, pts)
}

fn rot_err_deg(a: &Isometry3<f64>, b: &Isometry3<f64>) -> f64 {
    a.rotation.angle_to(&b.rotation).to_degrees()
}

#[test]
fn known_spacing_exact_and_reflection_guard_sets_third_axis() {
    // Planar sources: H has rank 2, the normal comes from the guard. Over 20 seeds the
    // plain U V^T would be a reflection for some of them; the guarded one never is.
    let mut flips = 0;
    for seed in 0..20 {
        let (px, pts) = pairs(&mut rng(seed), 10, 0.0, 0.0);
        let idx: Vec<usize> = (0..10).collect();
        let sp = spacing();
        let qbar = idx.iter().map(|&i| plane_point(px[i], &sp)).sum::<Vector3<f64>>() / 10.0;
        let pbar = idx.iter().map(|&i| pts[i].coords).sum::<Vector3<f64>>() / 10.0;
        let src: Vec<_> = idx.iter().map(|&i| plane_point(px[i], &sp) - qbar).collect();
        let dst: Vec<_> = idx.iter().map(|&i| pts[i].coords - pbar).collect();
        let (r, flip) = kabsch(&src, &dst);
        flips += usize::from(flip);
        assert!((r.matrix().determinant() - 1.0).abs() < 1e-12);
        let rep = register_known_spacing(&px, &pts, sp, &RegistrationOptions::default()).expect("solvable");
        let est = rep.image_to_flange.0;
        let z_est = est.rotation * Vector3::z();
        let z_true = truth().rotation * Vector3::z();
        assert!(
            (z_est - z_true).norm() < 1e-9,
            "seed {seed}: plane normal {z_est:?}"
        );
        assert!(rot_err_deg(&est, &truth()) < 1e-7);
        assert!((est.translation.vector - truth().translation.vector).norm() < 1e-9);
        assert!(rep.rms_mm < 1e-9 && rep.solver.is_none());
    }
    assert!(flips > 0, "the guard was never exercised");
}

/// 30 pairs, 0.3 px pixel noise and 0.05 mm point noise: rotation within 0.2 deg,
/// translation within 0.2 mm (known spacing), over 20 seeds.
#[test]
fn known_spacing_noisy_within_tolerance() {
    for seed in 0..20 {
        let (px, pts) = pairs(&mut rng(1000 + seed), 30, 0.3, 0.05);
        let rep = register_known_spacing(&px, &pts, spacing(), &RegistrationOptions::default()).expect("ok");
        let est = rep.image_to_flange.0;
        let er = rot_err_deg(&est, &truth());
        let et = (est.translation.vector - truth().translation.vector).norm();
        assert!(er < 0.2, "seed {seed}: rotation error {er:.4} deg");
        assert!(et < 0.2, "seed {seed}: translation error {et:.4} mm");
        assert!(
            rep.rms_mm > 0.02 && rep.rms_mm < 0.2,
            "seed {seed}: rms {}",
            rep.rms_mm
        );
    }
}

#[test]
fn unknown_spacing_exact() {
    let (px, pts) = pairs(&mut rng(7), 12, 0.0, 0.0);
    let rep = register_unknown_spacing(&px, &pts, &RegistrationOptions::default()).expect("ok");
    assert!(rot_err_deg(&rep.image_to_flange.0, &truth()) < 1e-6);
    assert!((rep.image_to_flange.0.translation.vector - truth().translation.vector).norm() < 1e-7);
    assert!((rep.spacing.sx_mm - SX).abs() < 1e-10 && (rep.spacing.sy_mm - SY).abs() < 1e-10);
    assert!(rep.rms_mm < 1e-8);
}

/// 30 pairs, 0.3 px / 0.05 mm noise: rotation within 0.2 deg, translation within 0.2 mm,
/// both spacings within 0.5 %, refinement converged and not worse than its start.
#[test]
fn unknown_spacing_noisy_within_tolerance() {
    for seed in 0..20 {
        let (px, pts) = pairs(&mut rng(2000 + seed), 30, 0.3, 0.05);
        let rep = register_unknown_spacing(&px, &pts, &RegistrationOptions::default()).expect("ok");
        let est = rep.image_to_flange.0;
        let er = rot_err_deg(&est, &truth());
        let et = (est.translation.vector - truth().translation.vector).norm();
        let esx = (rep.spacing.sx_mm / SX - 1.0).abs();
        let esy = (rep.spacing.sy_mm / SY - 1.0).abs();
        assert!(er < 0.2, "seed {seed}: rotation error {er:.4} deg");
        assert!(et < 0.2, "seed {seed}: translation error {et:.4} mm");
        assert!(
            esx < 0.005 && esy < 0.005,
            "seed {seed}: spacing errors {esx:.5}, {esy:.5}"
        );
        let s = rep.solver.as_ref().expect("refined");
        assert!(s.converged, "seed {seed}: {s:?}");
        assert!(s.final_cost <= s.initial_cost);
    }
}

/// 3 of 30 pairs (10 %) with the pixel 20-60 px off are rejected; tolerances still hold.
#[test]
fn gross_outliers_are_rejected() {
    for seed in 0..10 {
        let mut g = rng(3000 + seed);
        let (mut px, pts) = pairs(&mut g, 30, 0.3, 0.05);
        let bad = [1usize, 11, 25];
        for &i in &bad {
            let a = g.random_range(0.0..std::f64::consts::TAU);
            let d = g.random_range(20.0..60.0);
            px[i].0 += d * a.cos();
            px[i].1 += d * a.sin();
        }
        for known in [true, false] {
            let rep = if known {
                register_known_spacing(&px, &pts, spacing(), &RegistrationOptions::default())
            } else {
                register_unknown_spacing(&px, &pts, &RegistrationOptions::default())
            }
            .expect("ok");
            for &i in &bad {
                assert!(!rep.inliers[i], "seed {seed} known {known}: outlier {i} kept");
            }
            let est = rep.image_to_flange.0;
            assert!(rot_err_deg(&est, &truth()) < 0.2, "seed {seed} known {known}");
            assert!((est.translation.vector - truth().translation.vector).norm() < 0.2);
            assert_eq!(rep.residuals_mm.len(), 30);
        }
    }
}

/// 10 % decoys: 3 of 30 pairs (random ones) with the pixel 20-300 px (2-30 mm) off in a
/// random direction, 10 seeds, known and unknown spacing. With the default (LMedS start,
/// then 3-sigma) every seed meets the clean tolerances of the `*_noisy_within_tolerance`
/// tests (rotation 0.2 deg, translation 0.2 mm, spacing 0.5 %) and rejects every decoy. The
/// alternatives are compared with it rather than required to fail: on every seed the fit
/// without rejection (`outlier_sigma = inf`) has a larger translation error, and 3-sigma
/// rejection started from the least-squares fit (`robust_start = false`) is not better over
/// the seeds: neither in the worst errors nor (by more than 0.01 mm) in the summed
/// translation error.
#[test]
fn decoy_outliers_within_clean_tolerance_best_with_rejection() {
    // (rotation deg, translation mm, spacing relative) of a report.
    let errs = |rep: &RegistrationReport| {
        let est = rep.image_to_flange.0;
        (
            rot_err_deg(&est, &truth()),
            (est.translation.vector - truth().translation.vector).norm(),
            (rep.spacing.sx_mm / SX - 1.0)
                .abs()
                .max((rep.spacing.sy_mm / SY - 1.0).abs()),
        )
    };
    let within = |e: (f64, f64, f64)| e.0 < 0.2 && e.1 < 0.2 && e.2 < 0.005;
    for known in [true, false] {
        let (mut worst, mut worst_ls, mut best_off) = ((0.0_f64, 0.0_f64), (0.0_f64, 0.0_f64), f64::INFINITY);
        let mut sums = (0.0, 0.0);
        for seed in 0..10 {
            let mut g = rng(4000 + seed);
            let (mut px, pts) = pairs(&mut g, 30, 0.3, 0.05);
            let bad = crate::robust::tests::distinct_indices(&mut g, 30, 3);
            for &i in &bad {
                let a = g.random_range(0.0..std::f64::consts::TAU);
                let d = g.random_range(20.0..300.0);
                px[i].0 += d * a.cos();
                px[i].1 += d * a.sin();
            }
            let run = |o: &RegistrationOptions| {
                if known {
                    register_known_spacing(&px, &pts, spacing(), o)
                } else {
                    register_unknown_spacing(&px, &pts, o)
                }
                .expect("ok")
            };
            let rep = run(&RegistrationOptions::default());
            let e = errs(&rep);
            assert!(
                within(e),
                "seed {seed} known {known}: errors {e:?} with rejection"
            );
            for &i in &bad {
                assert!(!rep.inliers[i], "seed {seed} known {known}: decoy {i} kept");
            }
            let e_ls = errs(&run(&RegistrationOptions {
                robust_start: false,
                ..RegistrationOptions::default()
            }));
            let e_off = errs(&run(&RegistrationOptions {
                outlier_sigma: f64::INFINITY,
                ..RegistrationOptions::default()
            }));
            assert!(
                e_off.1 > e.1,
                "seed {seed} known {known}: {e_off:?} without rejection, {e:?} with"
            );
            sums = (sums.0 + e.1, sums.1 + e_ls.1);
            worst = (worst.0.max(e.0), worst.1.max(e.1));
            worst_ls = (worst_ls.0.max(e_ls.0), worst_ls.1.max(e_ls.1));
            best_off = best_off.min(e_off.1);
        }
        // over the seeds (single seeds that both fit within tolerance differ by noise)
        assert!(
            worst.0 <= worst_ls.0 && worst.1 <= worst_ls.1 && sums.0 <= sums.1 + 0.01,
            "known {known}: worst {worst:?} / {worst_ls:?}, translation errors summed {:.4} / {:.4} mm \
             (LMedS / least-squares start)",
            sums.0,
            sums.1
        );
        eprintln!(
            "registration (known spacing {known}), 10% decoys 20-300 px: worst {:.4} deg / {:.4} mm \
                 (LMedS + 3-sigma), {:.4} deg / {:.4} mm (3-sigma from least squares), best translation \
                 error {best_off:.4} mm without rejection",
            worst.0, worst.1, worst_ls.0, worst_ls.1
        );
    }
}

#[test]
fn too_few_mismatch_and_non_finite() {
    let (px, pts) = pairs(&mut rng(8), 5, 0.0, 0.0);
    let o = RegistrationOptions::default();
    assert!(matches!(
        register_known_spacing(&px, &pts, spacing(), &o),
        Err(GeometryError::TooFew { got: 5, need: 6, .. })
    ));
    assert!(matches!(
        register_unknown_spacing(&px, &pts, &o),
        Err(GeometryError::TooFew { got: 5, need: 6, .. })
    ));
    let (px, pts) = pairs(&mut rng(8), 8, 0.0, 0.0);
    assert!(matches!(
        register_unknown_spacing(&px[..7], &pts, &o),
        Err(GeometryError::LengthMismatch { a: 7, b: 8, .. })
    ));
    let mut bad = px.clone();
    bad[2].1 = f64::INFINITY;
    assert!(matches!(
        register_unknown_spacing(&bad, &pts, &o),
        Err(GeometryError::NotFinite { .. })
    ));
    assert!(matches!(
        register_known_spacing(
            &px,
            &pts,
            PixelSpacing {
                sx_mm: -0.1,
                sy_mm: 0.1
            },
            &o
        ),
        Err(GeometryError::BadSpacing(..))
    ));
}

#[test]
fn collinear_pixels_are_degenerate_naming_the_ratio() {
    let t = truth();
    let px: Vec<(f64, f64)> = (0..10)
        .map(|i| (50.0 + 60.0 * i as f64, 100.0 + 20.0 * i as f64))
        .collect();
    let pts: Vec<_> = px
        .iter()
        .map(|&(u, v)| t * Point3::new(u * SX, v * SY, 0.0))
        .collect();
    for r in [
        register_known_spacing(&px, &pts, spacing(), &RegistrationOptions::default()),
        register_unknown_spacing(&px, &pts, &RegistrationOptions::default()),
    ] {
        match r {
            Err(GeometryError::Degenerate { why, .. }) => {
                assert!(why.contains("collinear") && why.contains("ratio"), "{why}")
            }
            other => panic!("expected Degenerate, got {other:?}"),
        }
    }
}

#[test]
fn analytic_jacobian_matches_numeric() {
    let (px, pts) = pairs(&mut rng(9), 7, 0.3, 0.05);
    let mut problem = SpacingProblem {
        px,
        pts: pts.iter().map(|p| p.coords).collect(),
        r0: Rotation3::from_euler_angles(0.3, 0.2, -1.0),
        x: DVector::from_vec(vec![0.4, -0.3, 0.25, 1.0, 2.0, 3.0, 0.11, 0.13]),
    };
    let numeric = differentiate_numerically(&mut problem).expect("finite");
    let analytic = problem.jacobian().expect("finite");
    let err = (numeric - &analytic).abs().max();
    assert!(
        err < 1e-5 * analytic.abs().max().max(1.0),
        "max Jacobian error {err:e}"
    );
    // Also near omega = 0 (series branch of the left Jacobian).
    problem.x[0] = 1e-7;
    problem.x[1] = 0.0;
    problem.x[2] = -2e-7;
    let numeric = differentiate_numerically(&mut problem).expect("finite");
    let analytic = problem.jacobian().expect("finite");
    assert!((numeric - &analytic).abs().max() < 1e-5 * analytic.abs().max().max(1.0));
}

#[test]
fn report_serialises_with_matrix_rows() {
    let (px, pts) = pairs(&mut rng(10), 10, 0.3, 0.05);
    let rep = register_unknown_spacing(&px, &pts, &RegistrationOptions::default()).expect("ok");
    let j = serde_json::to_value(&rep).expect("serialise");
    assert_eq!(j["image_to_flange"].as_array().map(|r| r.len()), Some(4));
    assert!(j["solver"]["converged"].is_boolean());
    assert!(j["spacing"]["sx_mm"].is_number());
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]

    /// A rigid change `G` of the flange frame (points p -> G p) changes `L_T_img` to
    /// `G L_T_img` and leaves spacing, residuals and inliers unchanged.
    #[test]
    fn equivariant_under_rigid_change_of_flange_frame(seed in 0u64..10_000) {
        let mut g = rng(seed);
        let (px, pts) = pairs(&mut g, 20, 0.3, 0.05);
        let big = random_isometry(&mut g, 300.0);
        let moved: Vec<_> = pts.iter().map(|p| big * p).collect();
        let o = RegistrationOptions::default();
        let a = register_known_spacing(&px, &pts, spacing(), &o).expect("ok");
        let b = register_known_spacing(&px, &moved, spacing(), &o).expect("ok");
        let want = big * a.image_to_flange.0;
        prop_assert!((b.image_to_flange.0.to_homogeneous() - want.to_homogeneous()).abs().max() < 1e-8);
        prop_assert_eq!(&a.inliers, &b.inliers);
        let a = register_unknown_spacing(&px, &pts, &o).expect("ok");
        let b = register_unknown_spacing(&px, &moved, &o).expect("ok");
        let want = big * a.image_to_flange.0;
        prop_assert!((b.image_to_flange.0.to_homogeneous() - want.to_homogeneous()).abs().max() < 1e-6);
        prop_assert!((a.spacing.sx_mm - b.spacing.sx_mm).abs() < 1e-9);
        prop_assert!((a.spacing.sy_mm - b.spacing.sy_mm).abs() < 1e-9);
        prop_assert!((a.rms_mm - b.rms_mm).abs() < 1e-8);
    }
}
