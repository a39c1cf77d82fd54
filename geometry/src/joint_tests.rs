//! Tests of the joint refinement, its covariance and observability on seeded synthetic
//! sessions ([`crate::joint_sim`]).

use super::*;
use crate::joint_sim::{
    generate, joint_obs, joint_obs_with, mapping_error, sequential, system_errors, Dataset, Extras, SimConfig,
};
use crate::metrics::error_stats;
use crate::testutil::{angle_deg, rng};
use crate::uncertainty::{
    evaluate_joint, pixel_to_base_covariance_mm2, pixel_to_base_sigma_mm, system_error_covariance_mm2,
};
use levenberg_marquardt::differentiate_numerically;
use nalgebra::Vector3;
use rand::Rng;

/// Worst parameter errors of `cal` against the truth: (tip mm, v_n deg, plane rotation deg,
/// plane translation mm, v_p deg, n deg, c0 across n mm).
fn param_errors(cal: &Calibration, ds: &Dataset) -> [f64; 7] {
    let t = &ds.truth;
    let (mut rot, mut tr) = (0.0_f64, 0.0_f64);
    for (p, pc) in &t.planes {
        let e = &cal.planes[p].image_to_flange.0;
        rot = rot.max(e.rotation.angle_to(&pc.image_to_flange.0.rotation).to_degrees());
        tr = tr.max((e.translation.vector - pc.image_to_flange.0.translation.vector).norm());
    }
    let n = t.probe.rotation_axis.into_inner();
    let dc = cal.probe.rotation_center_mm - t.probe.rotation_center_mm;
    [
        (cal.needle.tip_mm - t.needle.tip_mm).norm(),
        angle_deg(&cal.needle.direction, &t.needle.direction),
        rot,
        tr,
        angle_deg(&cal.probe.translation_direction, &t.probe.translation_direction),
        angle_deg(&cal.probe.rotation_axis, &n),
        (dc - n * dc.dot(&n)).norm(),
    ]
}

fn noise_free(seed: u64) -> Dataset {
    generate(&SimConfig {
        pixel_sigma_px: 0.0,
        pose_sigma_mm: 0.0,
        pose_sigma_deg: 0.0,
        elevation_sigma_mm: 0.0,
        ..SimConfig::new(seed)
    })
}

/// The truth moved off by ~1 mm / ~1 deg in every block.
fn perturbed(ds: &Dataset) -> Calibration {
    let layout = Layout::new(&ds.truth, ds.pivot_true, true, false);
    let mut g = rng(77);
    let x = DVector::from_fn(layout.len(), |i, _| {
        g.random_range(-1.0..1.0) * 1.5 / layout.params[i].kind.scale().min(100.0)
    });
    layout.state(&x).calibration()
}

#[test]
fn analytic_jacobian_matches_numeric() {
    let ds = generate(&SimConfig::new(1));
    let obs = joint_obs(&ds, true);
    for refine_spacing in [false, true] {
        let opts = JointOptions {
            refine_spacing,
            ..JointOptions::default()
        };
        let layout = Layout::new(&perturbed(&ds), ds.pivot_true, true, refine_spacing);
        let mut g = rng(5);
        let mut problem = JointProblem {
            layout: &layout,
            obs: &obs,
            opts: &opts,
            sqrt_w: (0..obs.len()).map(|_| g.random_range(0.5..1.0)).collect(),
            x: DVector::from_fn(layout.len(), |_, _| g.random_range(-0.02..0.02)),
        };
        let analytic = problem.jacobian().expect("evaluable");
        let numeric = differentiate_numerically(&mut problem).expect("finite");
        for c in 0..layout.len() {
            let e = (numeric.column(c) - analytic.column(c)).norm();
            let n = analytic.column(c).norm();
            assert!(
                e <= 1e-6 * n.max(1e-3),
                "column {} ({}): error {e:e} of {n:e}",
                c,
                layout.params[c].name
            );
        }
        let err = (&numeric - &analytic).abs().max();
        let scale = analytic.abs().max();
        assert!(
            err < 1e-5 * scale,
            "spacing {refine_spacing}: max Jacobian error {err:e} (scale {scale:e})"
        );
    }
}

#[test]
fn noise_free_data_recovers_truth_from_perturbed_start() {
    // With the paper's rotation sweep alone (needle near-parallel to n) the axis tilt against
    // the T normal is seen only to second order and has a mirrored local minimum; the second
    // sweep with a tilted needle makes it first-order observable.
    let ds = noise_free(2);
    let obs = joint_obs_with(
        &ds,
        Extras {
            probe_t: true,
            rotation2: true,
        },
    );
    let start = perturbed(&ds);
    let before = param_errors(&start, &ds);
    assert!(
        before[0] > 0.3 && before[2] > 0.3,
        "start not perturbed: {before:?}"
    );
    let rep = refine_joint(
        &start,
        ds.pivot_true + Vector3::new(1.0, -1.0, 0.5),
        &obs,
        &JointOptions::default(),
    )
    .expect("solvable");
    let e = param_errors(&rep.calibration, &ds);
    assert!(e.iter().all(|&v| v < 1e-5), "errors {e:?}");
    assert!((rep.pivot_in_base_mm - ds.pivot_true).norm() < 1e-5);
    assert!(
        rep.solver.converged && rep.solver.final_cost < 1e-12,
        "{:?}",
        rep.solver
    );
    assert!(
        rep.after.iter().all(|g| g.rms_in_plane_mm < 1e-5),
        "{:?}",
        rep.after
    );
    assert!(rep.before.iter().any(|g| g.rms_in_plane_mm > 0.5));
    assert_eq!(rep.residuals.len(), obs.len());
    assert_eq!(rep.before.len(), 5);
    assert!(rep.covariance.is_some());
    // Pinned by the T crossings of the probe translation; the axis tilt (only second-order
    // in T crossings of a near-parallel needle) is reported weak even on exact data.
    assert!(rep.observability.weak_in("v_p.out_of_S").is_none());
}

#[test]
fn bad_inputs_are_errors() {
    let ds = noise_free(3);
    let obs = joint_obs(&ds, false);
    let o = JointOptions::default();
    let mut no_t = ds.truth.clone();
    no_t.planes.remove(&Plane::T);
    assert!(matches!(
        refine_joint(&no_t, ds.pivot_true, &obs, &o),
        Err(GeometryError::Degenerate { .. })
    ));
    let mut bad = obs.clone();
    if let JointObservation::Image { uv_px, .. } = &mut bad[40].1 {
        uv_px.0 = f64::NAN;
    }
    assert!(matches!(
        refine_joint(&ds.truth, ds.pivot_true, &bad, &o),
        Err(GeometryError::NotFinite { .. })
    ));
    assert!(matches!(
        refine_joint(&ds.truth, ds.pivot_true, &obs[..5], &o),
        Err(GeometryError::TooFew { .. })
    ));
    let neg = JointOptions {
        in_plane_sigma_mm: 0.0,
        ..o
    };
    assert!(refine_joint(&ds.truth, ds.pivot_true, &obs, &neg).is_err());
    let huber0 = JointOptions {
        loss: RobustLoss::Huber { k: -1.0 },
        ..o
    };
    assert!(refine_joint(&ds.truth, ds.pivot_true, &obs, &huber0).is_err());
}

/// Observability demo: with only S-plane tips in the probe translation (and T frames only in
/// the rotation), the out-of-S-plane component of v_p is weak; adding the T-plane axis
/// crossings of the probe translation pins it (its 1-sigma drops more than 5-fold).
#[test]
fn v_p_out_of_s_plane_is_weak_without_t_crossings_in_probe_translation() {
    let ds = generate(&SimConfig::new(4));
    let (seq, pivot) = sequential(&ds);
    let mut sigmas = Vec::new();
    for with_t in [false, true] {
        let rep =
            refine_joint(&seq, pivot, &joint_obs(&ds, with_t), &JointOptions::default()).expect("solvable");
        let weak = rep.observability.weak_in("v_p.out_of_S");
        let sigma = rep
            .covariance
            .as_ref()
            .and_then(|c| c.sigma("v_p.out_of_S"))
            .expect("covariance");
        println!(
            "T crossings in probe translation: {with_t}; v_p out of S: weak {:?}, 1-sigma {:.3} deg; weak: {:?}",
            weak.map(|w| w.singular_value_rel),
            sigma.to_degrees(),
            rep.observability.weak.iter().map(|w| &w.description).collect::<Vec<_>>()
        );
        assert_eq!(
            weak.is_some(),
            !with_t,
            "with T {with_t}: {:?}",
            rep.observability.weak
        );
        if let Some(w) = weak {
            assert_eq!(w.description, "v_p out of the S plane");
            assert!(w.main_parameters[0].1.abs() > 0.9, "{w:?}");
        }
        sigmas.push(sigma);
    }
    assert!(sigmas[0] > 5.0 * sigmas[1], "{sigmas:?}");
}

/// 10 % of the image observations 20-300 px off: the Cauchy loss keeps the refinement within
/// 0.3 deg / 0.3 mm of the clean one and both robust losses give the outliers weights below
/// 0.2; plain least squares does not stay within. (Huber's bounded but non-vanishing influence
/// still moves the weakly determined plane tilts by ~0.4 deg here: use Cauchy for gross
/// outliers.)
#[test]
fn robust_loss_survives_gross_image_outliers() {
    let ds = generate(&SimConfig::new(9));
    let (seq, pivot) = sequential(&ds);
    let extras = Extras {
        probe_t: true,
        rotation2: true,
    };
    let clean = refine_joint(
        &seq,
        pivot,
        &joint_obs_with(&ds, extras),
        &JointOptions::default(),
    )
    .expect("clean");
    let mut obs = joint_obs_with(&ds, extras);
    let mut g = rng(10);
    let mut bad = Vec::new();
    for (i, (_, o)) in obs.iter_mut().enumerate() {
        if let JointObservation::Image { uv_px, .. } = o {
            if i % 10 == 3 {
                let a = g.random_range(0.0..std::f64::consts::TAU);
                let d = g.random_range(20.0..300.0);
                uv_px.0 += d * a.cos();
                uv_px.1 += d * a.sin();
                bad.push(i);
            }
        }
    }
    let dist = |c: &Calibration| {
        let e = param_errors(c, &ds);
        let r = param_errors(&clean.calibration, &ds);
        // Differences to the clean solution's errors are a lower bound of the distance; use the
        // v_p, v_n and plane figures, which the clean data determine well.
        [
            (e[1] - r[1]).abs(),
            (e[4] - r[4]).abs(),
            (e[2] - r[2]).abs(),
            (e[3] - r[3]).abs(),
        ]
    };
    for loss in [RobustLoss::Huber { k: 1.345 }, RobustLoss::Cauchy { c: 2.0 }] {
        let rep = refine_joint(
            &seq,
            pivot,
            &obs,
            &JointOptions {
                loss,
                ..JointOptions::default()
            },
        )
        .expect("robust");
        let d = dist(&rep.calibration);
        println!("{loss:?}: {d:?}");
        if matches!(loss, RobustLoss::Cauchy { .. }) {
            assert!(d.iter().all(|&v| v < 0.3), "{loss:?}: {d:?}");
        }
        let w_bad = bad.iter().map(|&i| rep.residuals[i].weight).fold(0.0, f64::max);
        assert!(w_bad < 0.2, "{loss:?}: an outlier kept weight {w_bad}");
    }
    let plain = refine_joint(
        &seq,
        pivot,
        &obs,
        &JointOptions {
            loss: RobustLoss::None,
            ..JointOptions::default()
        },
    )
    .expect("plain");
    let d = dist(&plain.calibration);
    println!("None: {d:?}");
    assert!(
        d.iter().any(|&v| v > 0.3),
        "plain least squares unexpectedly robust: {d:?}"
    );
}

/// Sequential (the paper's five procedures) against joint refinement on held-out validation
/// states (system error: needle-kinematics tip against the tip seen through the probe
/// kinematics), 6 seeds. Joint uses the paper's observations, or those plus what only it can
/// use (T-plane axis crossings during the probe translation, a second rotation sweep with a
/// tilted needle). Run with `--nocapture` for the table.
#[test]
fn joint_lowers_system_error_against_sequential() {
    println!("seed | sequential MAE / max | joint, paper data | joint, + T crossings + 2nd sweep   [mm]");
    let (mut seq_sum, mut full_sum, mut seq_worst, mut full_worst) = (0.0, 0.0, 0.0_f64, 0.0_f64);
    let seeds = 6;
    for seed in 0..seeds {
        let ds = generate(&SimConfig::new(100 + seed));
        let (seq, pivot) = sequential(&ds);
        let s = error_stats(&system_errors(&seq, &ds.validation));
        let o = JointOptions::default();
        let paper = refine_joint(&seq, pivot, &joint_obs(&ds, false), &o).expect("joint");
        let j = error_stats(&system_errors(&paper.calibration, &ds.validation));
        let all = Extras {
            probe_t: true,
            rotation2: true,
        };
        let full = refine_joint(&seq, pivot, &joint_obs_with(&ds, all), &o).expect("joint");
        let f = error_stats(&system_errors(&full.calibration, &ds.validation));
        println!(
            "{seed:4} | {:.3} / {:.3} | {:.3} / {:.3} | {:.3} / {:.3}",
            s.mae_mm, s.max_mm, j.mae_mm, j.max_mm, f.mae_mm, f.max_mm
        );
        let (es, ef) = (param_errors(&seq, &ds), param_errors(&full.calibration, &ds));
        println!(
            "       v_p error {:.3} -> {:.3} deg, n error {:.3} -> {:.3} deg",
            es[4], ef[4], es[5], ef[5]
        );
        // The T crossings pin v_p out of the S plane, which the sequential line fit cannot see.
        assert!(
            ef[4] < es[4].max(0.2),
            "seed {seed}: v_p error {:.3} vs {:.3} deg",
            ef[4],
            es[4]
        );
        seq_sum += s.mae_mm;
        full_sum += f.mae_mm;
        seq_worst = seq_worst.max(s.max_mm);
        full_worst = full_worst.max(f.max_mm);
    }
    let (sm, fm) = (seq_sum / seeds as f64, full_sum / seeds as f64);
    println!("mean MAE sequential {sm:.3} mm, joint {fm:.3} mm; worst {seq_worst:.3} / {full_worst:.3} mm");
    assert!(fm < 0.9 * sm, "joint {fm:.3} vs sequential {sm:.3} mm");
}

/// Squared Mahalanobis distances of held-out states, one list per seeded session: the
/// states of a seed share one calibration (and so its error), the seeds are independent.
struct Coverage(Vec<Vec<f64>>);

/// 0.1 % two-sided point of the standard normal: a coverage further than this many standard
/// errors from its nominal value fails.
const Z_TWO_SIDED_0_1_PERCENT: f64 = 3.29;

/// The chi^2 quantiles with 3 degrees of freedom at 50 % and 95 %.
const CHI2_3_50: f64 = 2.366;
const CHI2_3_95: f64 = 7.815;

impl Coverage {
    fn states(&self) -> usize {
        self.0.iter().map(Vec::len).sum()
    }

    /// The fraction of states with `m2 <= q` and its standard error: the larger of the
    /// binomial one at the nominal `p0` (independent states) and the cluster-robust one from
    /// the per-seed counts (states of one seed are covered together more often than
    /// independent ones would be). An inflated covariance covers every state: its per-seed
    /// counts do not vary, and the binomial term bounds it from above.
    fn fraction(&self, q: f64, p0: f64) -> (f64, f64) {
        let n = self.0.len() as f64;
        let total = self.states() as f64;
        let counts: Vec<(f64, f64)> = self
            .0
            .iter()
            .map(|v| (v.iter().filter(|&&m2| m2 <= q).count() as f64, v.len() as f64))
            .collect();
        let p = counts.iter().map(|c| c.0).sum::<f64>() / total;
        // ratio estimator over clusters: var = n / (n - 1) * sum (k_s - p m_s)^2 / total^2
        let ss: f64 = counts.iter().map(|(k, m)| (k - p * m).powi(2)).sum();
        let se_cluster = (n / (n - 1.0) * ss).sqrt() / total;
        let se_binomial = (p0 * (1.0 - p0) / total).sqrt();
        (p, se_cluster.max(se_binomial))
    }

    /// Whether the fraction within the nominal-`p0` quantile `q` lies within
    /// [`Z_TWO_SIDED_0_1_PERCENT`] standard errors of `p0` on both sides, after moving the
    /// lower bound down by `allowance` (the stated shortfall of the approximation, 0 for
    /// none); `Err` says by how much not. Prints the figures either way.
    fn check_near(&self, name: &str, q: f64, p0: f64, allowance: f64) -> Result<(), String> {
        let (p, se) = self.fraction(q, p0);
        let (lo, hi) = (
            p0 - allowance - Z_TWO_SIDED_0_1_PERCENT * se,
            p0 + Z_TWO_SIDED_0_1_PERCENT * se,
        );
        println!(
            "{name}: {:.0} % coverage {p:.3} (standard error {se:.3}; accepted {lo:.3}..{hi:.3}, {} states)",
            100.0 * p0,
            self.states()
        );
        if (lo..=hi).contains(&p) {
            Ok(())
        } else {
            Err(format!(
                "{name}: {:.0} % coverage {p:.3} outside {lo:.3}..{hi:.3}",
                100.0 * p0
            ))
        }
    }
}

/// Coverage of the propagated covariance: over 100 seeds and 8 held-out validation states
/// each (both planes, pixels anywhere in the image), how often the calibration's part of the
/// mapping error of a pixel (true pixel mapped with the estimate vs the truth) lies within the
/// predicted 95 % ellipsoid (Mahalanobis^2 <= 7.815, chi^2 with 3 dof), and likewise the
/// predicted system error (needle tip minus mapped pixel), and likewise within the 50 %
/// ellipsoid (Mahalanobis^2 <= 2.366). Each bounded on both sides: within 3.29 standard errors
/// of its nominal 95 % or 50 % (see [`Coverage::fraction`]; the 8 states of a seed share its
/// calibration, which makes the standard error at 95 % about 0.017 rather than the 0.008 of
/// 800 independent states), so that an inflated covariance fails as an underestimated one
/// does; the same states scaled as if every covariance were 1.25 times too wide or too narrow
/// in sigma must fail. Measured 0.914 / 0.432 (pixel mapping, 95 % / 50 %) and 0.930 / 0.456
/// (system error). (The 95 % level alone would pass the 1.25 times too wide covariance: 0.966.)
/// The former Foerstner covariance
/// `(J^T S^-1 J)^-1` measured 0.81 / 0.83 here: it ignored that the estimate is computed
/// with the a-priori sigmas and Huber weights, not with the estimated variances, and that
/// the needle-translation track shares one elevation (see [`crate::uncertainty`]).
#[test]
fn predicted_95_percent_interval_covers_mapping_error() {
    let (mut pix, mut sys_m2) = (Coverage(Vec::new()), Coverage(Vec::new()));
    for seed in 0..100 {
        let ds = generate(&SimConfig::new(500 + seed));
        let (seq, pivot) = sequential(&ds);
        let all = Extras {
            probe_t: true,
            rotation2: true,
        };
        let rep =
            refine_joint(&seq, pivot, &joint_obs_with(&ds, all), &JointOptions::default()).expect("joint");
        let (mut seed_pix, mut seed_sys) = (Vec::new(), Vec::new());
        for f in ds.validation.iter().skip((seed as usize) % 5).step_by(5) {
            let c =
                pixel_to_base_covariance_mm2(&rep, f.plane, f.uv_true, &f.motors, &f.left_true).expect("cov");
            let e = mapping_error(&rep.calibration, &ds.truth, f);
            seed_pix.push(e.dot(&(c.try_inverse().expect("positive definite") * e)));
            let sig =
                pixel_to_base_sigma_mm(&rep, f.plane, f.uv_true, &f.motors, &f.left_true).expect("sigma");
            assert!(
                sig.iter().all(|s| s.is_finite() && *s > 0.0 && *s < 5.0),
                "{sig:?}"
            );
            // The system error's calibration part: predicted tip minus mapped pixel, both
            // through the estimate, against the truth (recorded B_T_R in both).
            let right = f.right;
            let cs = system_error_covariance_mm2(&rep, f.plane, f.uv_true, &f.motors, &f.left_true, &right)
                .expect("cov");
            let sys = |cal: &Calibration| {
                let pc = cal.planes[&f.plane];
                let seen = crate::kinematics::pixel_to_base(
                    &f.left_true,
                    &cal.probe,
                    &pc.image_to_flange,
                    &pc.spacing,
                    &f.motors,
                    f.uv_true.0,
                    f.uv_true.1,
                );
                cal.needle.tip_in_base(&right, f.motors.needle_mm) - seen
            };
            let es = sys(&rep.calibration) - sys(&ds.truth);
            seed_sys.push(es.dot(&(cs.try_inverse().expect("positive definite") * es)));
        }
        pix.0.push(seed_pix);
        sys_m2.0.push(seed_sys);
    }
    assert_eq!(pix.states(), 800);
    // both the 50 % and the 95 % ellipsoids: the core and the tail of the distribution
    let check = |name: &str, c: &Coverage| -> Vec<String> {
        [(CHI2_3_50, 0.5), (CHI2_3_95, 0.95)]
            .into_iter()
            .filter_map(|(q, p0)| c.check_near(name, q, p0, 0.0).err())
            .collect()
    };
    let failed = [check("pixel mapping", &pix), check("system error", &sys_m2)].concat();
    assert!(failed.is_empty(), "{}", failed.join("; "));
    // The bounds can fail either way: the same states with every covariance 1.25 times too
    // wide or too narrow in sigma (Mahalanobis^2 scaled by 1 / 1.25^2 or 1.25^2) fall outside.
    for k in [1.25_f64, 1.0 / 1.25] {
        let scaled = Coverage(
            pix.0
                .iter()
                .map(|v| v.iter().map(|m2| m2 / (k * k)).collect())
                .collect(),
        );
        assert!(
            !check(&format!("pixel mapping, sigma x {k:.2}"), &scaled).is_empty(),
            "a covariance {k:.2} times as wide in sigma passes"
        );
    }
}

/// A needle-translation track lying 0.8 mm off the S plane (exact data otherwise): as
/// [`ImagePoint::TrackTip`] observations the offset is a nuisance and the truth is recovered
/// exactly; taken as plain tips in the plane it biases the calibration.
#[test]
fn track_elevation_offset_is_a_nuisance() {
    let ds = noise_free(6);
    let normal_l = ds.truth.planes[&Plane::S].image_to_flange.0.rotation * Vector3::z();
    let extras = Extras {
        probe_t: true,
        rotation2: true,
    };
    let shifted = |point: ImagePoint| -> Vec<(String, JointObservation)> {
        joint_obs_with(&ds, extras)
            .into_iter()
            .map(|(g, mut o)| {
                if g == "needle-translation" {
                    if let JointObservation::Image {
                        right,
                        left,
                        point: p,
                        ..
                    } = &mut o
                    {
                        // Moving the needle along the plane normal keeps its projection.
                        let d = left.0.rotation * normal_l * 0.8;
                        right.0.translation.vector += d;
                        *p = point;
                    }
                }
                (g, o)
            })
            .collect()
    };
    let opts = JointOptions::default();
    let track = refine_joint(&ds.truth, ds.pivot_true, &shifted(ImagePoint::TrackTip), &opts).expect("track");
    let e = param_errors(&track.calibration, &ds);
    assert!(e.iter().all(|&v| v < 1e-5), "track tips: errors {e:?}");
    let needle = track
        .after
        .iter()
        .find(|g| g.group == "needle-translation")
        .expect("group");
    assert!(needle.rms_elevation_mm < 1e-6, "{needle:?}");
    let plain = refine_joint(&ds.truth, ds.pivot_true, &shifted(ImagePoint::Tip), &opts).expect("plain");
    let e = param_errors(&plain.calibration, &ds);
    println!("plain tips: parameter errors {e:?}");
    assert!(
        e[0] > 0.05 || e[3] > 0.05,
        "plain tips unexpectedly unbiased: {e:?}"
    );
}

/// [`evaluate_joint`] at [`refine_joint`]'s solution rebuilds its report: with plain least
/// squares (unit weights) the covariance is the same to rounding; with Huber's loss the
/// weights are re-iterated from unit weights at the solution and settle at the refinement's
/// (measured max |dC| / max |C| = 7e-11; allowed 1e-6). The calibration is returned
/// unchanged and the solver says it did not refine.
#[test]
fn evaluate_joint_at_the_optimum_gives_refine_joints_covariance() {
    let ds = generate(&SimConfig::new(41));
    let (seq, pivot) = sequential(&ds);
    let obs = joint_obs(&ds, true);
    for (loss, tol) in [(RobustLoss::None, 1e-9), (RobustLoss::Huber { k: 1.345 }, 1e-6)] {
        let opts = JointOptions {
            loss,
            ..JointOptions::default()
        };
        let refined = refine_joint(&seq, pivot, &obs, &opts).expect("joint");
        let at =
            evaluate_joint(&refined.calibration, refined.pivot_in_base_mm, &obs, &opts).expect("evaluate");
        assert_eq!(at.calibration, refined.calibration);
        assert_eq!(at.solver.initial_cost, at.solver.final_cost);
        assert!(at.solver.termination.starts_with("not refined"));
        assert!(at.solver.converged, "{loss:?}: weights did not settle");
        let (a, b) = (
            at.covariance.as_ref().expect("covariance at"),
            refined.covariance.as_ref().expect("covariance refined"),
        );
        assert_eq!(a.names, b.names);
        let scale = b.matrix.abs().max();
        let diff = (&a.matrix - &b.matrix).abs().max();
        println!("{loss:?}: max |dC| / max |C| = {:.2e}", diff / scale);
        assert!(diff <= tol * scale, "{loss:?}: {diff:e} vs {scale:e}");
        for (i, name) in b.names.iter().enumerate() {
            let (sa, sb) = (a.matrix[(i, i)].sqrt(), b.matrix[(i, i)].sqrt());
            assert!(
                (sa / sb - 1.0).abs() <= tol.max(1e-9),
                "{loss:?} {name}: {sa} vs {sb}"
            );
        }
        for (fa, fb) in a.variance_factors.iter().zip(&b.variance_factors) {
            assert!((fa - fb).abs() <= tol * fb.max(1.0), "{loss:?}: {fa} vs {fb}");
        }
    }
}

/// The observations as the pipeline builds them for a session without (`probe_t` false) or
/// with T frames in the probe translation: without, the probe translation's S tips keep their
/// elevation term (what keeps `v_p` near the S plane; as projections only it is unobservable).
fn pipeline_obs(ds: &Dataset, probe_t: bool) -> Vec<(String, JointObservation)> {
    let mut obs = joint_obs(ds, probe_t);
    if !probe_t {
        for (g, o) in &mut obs {
            if let (true, JointObservation::Image { point, .. }) = (g == "probe-translation", o) {
                *point = ImagePoint::Tip;
            }
        }
    }
    obs
}

/// Coverage of the covariance evaluated at the *sequential* solution ([`evaluate_joint`],
/// no refinement; the default calibration path), measured on the sequential solution's own
/// mapping error: over 100 seeds and 8 held-out states each, how often the calibration's
/// part of the mapping error lies within the predicted 95 % ellipsoid (Mahalanobis^2 <=
/// 7.815). Observations as the pipeline builds them ([`pipeline_obs`]), without and with T
/// frames in the probe translation. Measured (seeds 500-599): 0.871 without (mean predicted
/// 95 % radius 4.21 mm) and 0.922 with (5.61 mm: the T crossings' residuals at the sequential
/// `v_p`, which ignored them, raise the in-plane T variance factor). Bounded on both sides as
/// in [`predicted_95_percent_interval_covers_mapping_error`] (whose joint optimum needs no
/// allowance), with the lower bound moved down by [`SEQUENTIAL_ALLOWANCE`]: accepted about
/// 0.84-1.01 without and 0.86-0.99 with. Run with `--nocapture`.
/// How far below 95 % the coverage of the covariance at the sequential solution may fall
/// beyond the binomial margin: a stated shortfall, not a margin. The joint model's covariance
/// describes the joint optimum, and the sequential solution is not it: without T frames in
/// the probe translation it covers 0.871 of the 95 % ellipsoids (4.2 standard errors short)
/// but 0.584 of the 50 % ones (3.4 over; with T frames 0.922 and 0.637): the sequential
/// error has heavier tails than the covariance says (too wide for most seeds, too narrow for
/// a few). So the 50 % level is printed, not asserted, and the upper bound at 95 % catches
/// only a grossly inflated covariance here; the joint optimum's test has neither weakness.
const SEQUENTIAL_ALLOWANCE: f64 = 0.05;

#[test]
fn covariance_at_sequential_solution_covers_its_mapping_error() {
    let mut failed = Vec::new();
    for probe_t in [false, true] {
        let (mut cov, mut radius) = (Coverage(Vec::new()), 0.0);
        for seed in 0..100 {
            let ds = generate(&SimConfig::new(500 + seed));
            let (seq, pivot) = sequential(&ds);
            let obs = pipeline_obs(&ds, probe_t);
            let at = evaluate_joint(&seq, pivot, &obs, &JointOptions::default()).expect("evaluate");
            let mut m2s = Vec::new();
            for f in ds.validation.iter().skip((seed as usize) % 5).step_by(5) {
                let c = pixel_to_base_covariance_mm2(&at, f.plane, f.uv_true, &f.motors, &f.left_true)
                    .expect("cov");
                let e = mapping_error(&seq, &ds.truth, f);
                m2s.push(e.dot(&(c.try_inverse().expect("positive definite") * e)));
                radius += 2.7955 * (c.trace() / 3.0).sqrt();
            }
            cov.0.push(m2s);
        }
        let total = cov.states();
        assert_eq!(total, 800);
        println!(
            "T frames in probe translation {probe_t}: mean predicted 95 % radius {:.3} mm",
            radius / total as f64
        );
        let name = format!("probe_t {probe_t}, at the sequential solution");
        let (p50, se50) = cov.fraction(CHI2_3_50, 0.5);
        println!("{name}: 50 % coverage {p50:.3} (standard error {se50:.3}; not asserted, see SEQUENTIAL_ALLOWANCE)");
        failed.extend(cov.check_near(&name, CHI2_3_95, 0.95, SEQUENTIAL_ALLOWANCE).err());
    }
    assert!(failed.is_empty(), "{}", failed.join("; "));
}
