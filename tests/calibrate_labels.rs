//! End to end without images: a simulated session's true labels in, calibration.json out,
//! every parameter within tolerance of the simulator's truth, and the system error within
//! tolerance as reported and against the truth.

mod truth_common;

use std::process::Command;

use nalgebra::Vector3;
use truscal_geometry::calibration::{Calibration, CalibrationJson};
use truscal_geometry::Plane;
use truscal_pipeline::calibrate::CalibrateOptions;
use truscal_pipeline::detection::NoProgress;
use truscal_pipeline::run::{run_calibration, RunOptions, TrackSource};
use truscal_pipeline::truth::load_truth;
use truscal_sim::SimOptions;

fn simulate(seed: u64, dir: &std::path::Path) -> SimOptions {
    let opts = SimOptions {
        seed,
        write_images: false,
        ..SimOptions::default()
    };
    truscal_sim::simulate_session(&opts, dir).expect("simulate");
    opts
}

fn label_opts() -> RunOptions {
    RunOptions {
        tracks: TrackSource::Labels,
        ..RunOptions::default()
    }
}

/// Perfect labels, recorded poses with ~0.05 mm / 0.01 deg noise: the sequential method.
#[test]
fn labels_calibration_recovers_truth() {
    for seed in [11, 12] {
        let tmp = tempfile::tempdir().expect("tempdir");
        let session = tmp.path().join("session");
        let sim = simulate(seed, &session);
        let out = run_calibration(&session, &tmp.path().join("out"), &label_opts(), &NoProgress)
            .expect("calibrate");
        let t = out.truth.as_ref().expect("truth.json is compared");
        assert!(
            t.tip_mm < 0.1,
            "seed {seed}: tip error {:.3} mm (tolerance 0.1 mm)",
            t.tip_mm
        );
        assert!(
            t.needle_direction_deg < 0.2,
            "seed {seed}: v_n {:.3} deg",
            t.needle_direction_deg
        );
        assert!(
            t.needle_at_55_mm < 0.4,
            "seed {seed}: needle at 55 mm {:.3} mm",
            t.needle_at_55_mm
        );
        for plane in Plane::ALL {
            let p = t
                .planes
                .get(&plane)
                .unwrap_or_else(|| panic!("seed {seed}: no {plane} plane"));
            assert!(
                p.fov_max_mm < 0.25,
                "seed {seed}: {plane} FOV error {:.3} mm (tolerance 0.25)",
                p.fov_max_mm
            );
        }
        // S-plane tracks see v_p only within the S plane, and a circle of T-plane points lies
        // in the T plane: the out-of-plane parts are unobservable by the paper's procedures.
        assert!(
            t.probe_direction_in_s_plane_deg < 0.2,
            "seed {seed}: v_p {:.3} deg",
            t.probe_direction_in_s_plane_deg
        );
        // Of n, the circle fit sees only the plane of its points: the estimated T plane. So
        // n is that plane's normal (to 0.01 deg), as far from the true T normal as the T
        // plane's orientation error allows (itself under 0.3 deg), and its error against the
        // true n is the true axis' tilt from the T normal, to within that distance.
        let truth = load_truth(&session.join("truth.json")).expect("truth.json");
        let cal = &out.run.calibration;
        let normal = |c: &Calibration| c.planes[&Plane::T].image_to_flange.0.rotation * Vector3::z();
        let n = cal.probe.rotation_axis.into_inner();
        let off_normal = |v: Vector3<f64>| n.angle(&v).min(n.angle(&-v)).to_degrees();
        let (own, true_normal) = (off_normal(normal(cal)), off_normal(normal(&truth)));
        assert!(own < 0.01, "seed {seed}: n {own:.4} deg off its T plane's normal");
        let t_rotation = t.planes[&Plane::T].rotation_deg;
        assert!(
            true_normal <= t_rotation + 1e-6 && t_rotation < 0.3,
            "seed {seed}: n {true_normal:.3} deg off the true T normal, the T plane {t_rotation:.3} deg off"
        );
        assert!(
            (t.rotation_axis_deg - t.true_axis_tilt_from_t_normal_deg).abs() <= true_normal + 1e-6,
            "seed {seed}: n {:.3} deg off, the true axis {:.3} deg off the T normal",
            t.rotation_axis_deg,
            t.true_axis_tilt_from_t_normal_deg
        );
        assert!(
            t.rotation_center_mm < 0.5,
            "seed {seed}: c0 {:.3} mm off the axis",
            t.rotation_center_mm
        );
        let sys = out.run.overall_validation();
        assert!(sys.n >= 40, "seed {seed}: only {} validation tips", sys.n);
        assert!(
            sys.mae_mm < 0.3,
            "seed {seed}: system error MAE {:.3} mm (tolerance 0.3)",
            sys.mae_mm
        );
        let vs = truth_common::validation_against_truth(&sim, &out.session, &out.run);
        assert_eq!(vs.len(), sys.n);
        let (image, needle) = (truth_common::image_mae_mm(&vs), truth_common::needle_mae_mm(&vs));
        assert!(
            image < 0.3 && needle < 0.3,
            "seed {seed}: system error against the truth: image side {image:.3} mm, needle side {needle:.3} mm"
        );
        eprintln!(
            "seed {seed}: system MAE {:.3} mm; against the truth: image side {image:.3} mm, needle side {needle:.3} mm",
            sys.mae_mm
        );

        // The written calibration.json follows the schema and carries the same parameters.
        let text =
            std::fs::read_to_string(tmp.path().join("out/calibration.json")).expect("calibration.json");
        let json: CalibrationJson = serde_json::from_str(&text).expect("calibration/1");
        assert_eq!(json.format, "calibration/1");
        assert!(json.planes.contains_key("S") && json.planes.contains_key("T"));
        for stage in [
            "pivot",
            "probe-init/S",
            "probe-init/T",
            "needle-translation",
            "probe-translation",
            "probe-rotation",
        ] {
            assert!(
                json.stages.contains_key(stage),
                "stage {stage} missing from calibration.json"
            );
        }
        assert!(json.validation.keys().all(|k| k.starts_with("validation/")));
        let back = Calibration::from_json(&json).expect("valid parameters");
        assert!((back.needle.tip_mm - out.run.calibration.needle.tip_mm).norm() < 1e-9);
        for v in [
            back.needle.direction,
            back.probe.translation_direction,
            back.probe.rotation_axis,
        ] {
            assert!((v.norm() - 1.0).abs() < 1e-9, "directions are unit vectors");
        }
    }
}

/// Spacing left out of session.toml: estimated in probe-init.
#[test]
fn unknown_spacing_is_estimated() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let session = tmp.path().join("session");
    simulate(13, &session);
    let opts = RunOptions {
        calibrate: CalibrateOptions {
            estimate_spacing: true,
            ..CalibrateOptions::default()
        },
        ..label_opts()
    };
    let out = run_calibration(&session, &tmp.path().join("out"), &opts, &NoProgress).expect("calibrate");
    let t = out.truth.as_ref().expect("truth");
    for plane in Plane::ALL {
        let p = t.planes.get(&plane).unwrap_or_else(|| panic!("no {plane} plane"));
        assert!(
            p.spacing_rel < 0.005,
            "{plane}: spacing error {:.3}% (tolerance 0.5%)",
            100.0 * p.spacing_rel
        );
        assert!(
            p.fov_max_mm < 0.3,
            "{plane}: FOV error {:.3} mm (tolerance 0.3)",
            p.fov_max_mm
        );
    }
}

/// The CLI on the same data: exit 0 and the files; a second run into the same folder refuses.
#[test]
fn cli_calibrate_writes_outputs_and_refuses_to_overwrite() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let session = tmp.path().join("session");
    simulate(14, &session);
    let out = tmp.path().join("out");
    let bin = env!("CARGO_BIN_EXE_truscal");
    let run = || {
        Command::new(bin)
            .arg("calibrate")
            .arg(&session)
            .arg("--labels")
            .arg("--out")
            .arg(&out)
            .output()
    };
    let first = run().expect("run truscal");
    assert!(
        first.status.success(),
        "stderr: {}",
        String::from_utf8_lossy(&first.stderr)
    );
    assert!(out.join("calibration.json").is_file() && out.join("tracks.csv").is_file());
    let second = run().expect("run truscal");
    assert!(!second.status.success());
    assert!(String::from_utf8_lossy(&second.stderr).contains("not empty"));
}
