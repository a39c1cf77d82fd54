//! Tests of the joint refinement, its covariance and observability on seeded synthetic
//! sessions ([`crate::joint_sim`]).

use super::*;
use crate::joint_sim::{generate, joint_obs, mapping_error, sequential, system_errors, Dataset, SimConfig};
use crate::metrics::error_stats;
use crate::testutil::{angle_deg, rng};
use crate::uncertainty::{pixel_to_base_covariance_mm2, pixel_to_base_sigma_mm, system_error_covariance_mm2};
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
        let err = (&numeric - &analytic).abs().max();
        let scale = analytic.abs().max();
        assert!(err < 1e-5 * scale, "spacing {refine_spacing}: max Jacobian error {err:e} (scale {scale:e})");
    }
}

#[test]
fn noise_free_data_recovers_truth_from_perturbed_start() {
    // The S frames of the probe translation are left out: their tips are really off the plane
    // (v_p is not in the S plane), which the tip model counts as elevation error.
    let ds = noise_free(2);
    let obs: Vec<_> = joint_obs(&ds, true)
        .into_iter()
        .filter(|(g, o)| {
            !(g == "probe-translation" && matches!(o, JointObservation::Image { plane: Plane::S, .. }))
        })
        .collect();
    let start = perturbed(&ds);
    let before = param_errors(&start, &ds);
    assert!(before[0] > 0.3 && before[2] > 0.3, "start not perturbed: {before:?}");
    let rep = refine_joint(&start, ds.pivot_true + Vector3::new(1.0, -1.0, 0.5), &obs, &JointOptions::default())
        .expect("solvable");
    let e = param_errors(&rep.calibration, &ds);
    assert!(e.iter().all(|&v| v < 1e-5), "errors {e:?}");
    assert!((rep.pivot_in_base_mm - ds.pivot_true).norm() < 1e-5);
    assert!(rep.solver.converged && rep.solver.final_cost < 1e-12, "{:?}", rep.solver);
    assert!(rep.after.iter().all(|g| g.rms_in_plane_mm < 1e-5), "{:?}", rep.after);
    assert!(rep.before.iter().any(|g| g.rms_in_plane_mm > 0.5));
    assert_eq!(rep.residuals.len(), obs.len());
    assert_eq!(rep.before.len(), 5);
    println!("{:#?}", rep.observability.weak);
}

#[test]
fn bad_inputs_are_errors() {
    let ds = noise_free(3);
    let obs = joint_obs(&ds, false);
    let o = JointOptions::default();
    let mut no_t = ds.truth.clone();
    no_t.planes.remove(&Plane::T);
    assert!(matches!(refine_joint(&no_t, ds.pivot_true, &obs, &o), Err(GeometryError::Degenerate { .. })));
    let mut bad = obs.clone();
    if let JointObservation::Image { uv_px, .. } = &mut bad[40].1 {
        uv_px.0 = f64::NAN;
    }
    assert!(matches!(refine_joint(&ds.truth, ds.pivot_true, &bad, &o), Err(GeometryError::NotFinite { .. })));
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
/// crossings of the probe translation pins it.
#[test]
fn v_p_out_of_s_plane_is_weak_without_t_crossings_in_probe_translation() {
    let ds = generate(&SimConfig::new(4));
    let (seq, pivot) = sequential(&ds);
    for with_t in [false, true] {
        let rep = refine_joint(&seq, pivot, &joint_obs(&ds, with_t), &JointOptions::default()).expect("solvable");
        let names: Vec<&str> = rep.observability.weak.iter().map(|w| w.description.as_str()).collect();
        let i = rep.covariance.as_ref().map(|c| c.names.iter().position(|n| n == "v_p.out_of_S"));
        println!("with T {with_t}: weak {names:#?}\n sv {:?}\n sigma v_p out {:?} deg err {:?}", rep.observability.singular_values_rel, rep.covariance.as_ref().and_then(|c| c.sigma("v_p.out_of_S")).map(f64::to_degrees), param_errors(&rep.calibration, &ds));
        let _ = i;
    }
}
