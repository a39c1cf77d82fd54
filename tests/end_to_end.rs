//! End to end with the detector (not labels): simulated sessions rendered as B-mode frames,
//! detection in every frame, the five procedures, validation; on two seeds not used during
//! development. Tolerances are those of the pipeline issue: tip <= 0.2 mm, S and T
//! image-to-flange reconstruction over the field of view <= 0.25 mm, needle position at 55 mm
//! <= 0.4 mm, system error MAE <= 0.3 mm, as reported and against the truth (the seen pixels'
//! mapped positions against their true ones, and the kinematic tips against the true tips).

mod truth_common;

use truscal_geometry::Plane;
use truscal_pipeline::detection::NoProgress;
use truscal_pipeline::run::{run_calibration, RunOptions};
use truscal_sim::SimOptions;

#[test]
fn detector_calibration_meets_tolerances_on_unseen_seeds() {
    for seed in [101, 202] {
        let tmp = tempfile::tempdir().expect("tempdir");
        let session = tmp.path().join("session");
        let sim = SimOptions {
            seed,
            ..SimOptions::default()
        };
        truscal_sim::simulate_session(&sim, &session).expect("simulate");
        let opts = RunOptions::default();
        let out = run_calibration(&session, &tmp.path().join("out"), &opts, &NoProgress).expect("calibrate");
        let stats = out.detect_stats.as_ref().expect("detection ran");
        assert!(
            stats.found as f64 >= 0.98 * stats.frames as f64,
            "seed {seed}: found {}/{}",
            stats.found,
            stats.frames
        );
        let t = out.truth.as_ref().expect("truth");
        assert!(t.tip_mm <= 0.2, "seed {seed}: tip {:.3} mm", t.tip_mm);
        for plane in Plane::ALL {
            let p = t
                .planes
                .get(&plane)
                .unwrap_or_else(|| panic!("seed {seed}: no {plane} plane"));
            assert!(
                p.fov_max_mm <= 0.25,
                "seed {seed}: {plane} FOV error {:.3} mm",
                p.fov_max_mm
            );
        }
        assert!(
            t.needle_at_55_mm <= 0.4,
            "seed {seed}: needle at 55 mm {:.3} mm",
            t.needle_at_55_mm
        );
        let sys = out.run.overall_validation();
        assert!(sys.n >= 60, "seed {seed}: {} validation tips", sys.n);
        assert!(
            sys.mae_mm <= 0.3,
            "seed {seed}: system error MAE {:.3} mm",
            sys.mae_mm
        );
        let vs = truth_common::validation_against_truth(&sim, &out.session, &out.run);
        assert_eq!(vs.len(), sys.n);
        let (image, needle) = (truth_common::image_mae_mm(&vs), truth_common::needle_mae_mm(&vs));
        assert!(
            image <= 0.3 && needle <= 0.3,
            "seed {seed}: system error against the truth: image side {image:.3} mm, needle side {needle:.3} mm"
        );
        eprintln!(
            "seed {seed}: tip {:.3} mm, FOV S/T {:.3}/{:.3} mm, needle@55 {:.3} mm, system MAE {:.3} RMSE {:.3} mm; \
             against the truth: image side {image:.3} mm, needle side {needle:.3} mm",
            t.tip_mm,
            t.planes[&Plane::S].fov_max_mm,
            t.planes[&Plane::T].fov_max_mm,
            t.needle_at_55_mm,
            sys.mae_mm,
            sys.rmse_mm
        );
    }
}
