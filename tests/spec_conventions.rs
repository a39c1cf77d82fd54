//! The pipeline's conventions against the session spec, on sessions whose truth is built from
//! the spec's equations alone (`spec_common`: own quaternions in ROS order, own
//! `Trans(d_p v_p) Rot(n, c0, theta) L_T_img(0,0)`), not with the geometry crate's functions:
//! a convention the code gets wrong (quaternion order, the sense of theta, the order of
//! translation and rotation, the matrix layout of `truth.json`) shows here as an error
//! truscal's own simulator cannot show.
//!
//! In these sessions the probe-rotation stage tracks where a needle, kept near parallel to the
//! probe, crosses the T plane with its tip 10 mm beyond it (the paper's procedure 5), as in the
//! sessions of issue #17, where the joint refinement, entering those points as tips, put the
//! T plane 6-9 mm off.

mod spec_common;

use spec_common::{build, Design, Plane, SpecSession, State};
use truscal_geometry::calibration::Calibration;
use truscal_geometry::joint::JointOptions;
use truscal_pipeline::calibrate::{calibrate, validate, CalibrateOptions, CalibrationRun};
use truscal_pipeline::corrections::DetectorOffset;
use truscal_pipeline::elevation::ElevationBeam;
use truscal_pipeline::session::{load_session, Session};
use truscal_pipeline::tracks::Tracks;
use truscal_pipeline::truth::{compare, load_truth, TruthComparison};

/// A written spec session, loaded.
struct Written {
    spec: SpecSession,
    session: Session,
    labels: Tracks,
    truth: Calibration,
    dir: tempfile::TempDir,
}

fn write(design: &Design) -> Written {
    let spec = build(design);
    let dir = tempfile::tempdir().expect("tempdir");
    spec.write(dir.path());
    let session = load_session(dir.path()).expect("load");
    let (labels, _) = Tracks::from_session_labels(&session);
    let truth = load_truth(&dir.path().join("truth.json")).expect("truth.json");
    Written {
        spec,
        session,
        labels,
        truth,
        dir,
    }
}

fn state<'a>(spec: &'a SpecSession, stage: &str, frame: i64) -> &'a State {
    spec.stages
        .iter()
        .find(|s| s.name == stage)
        .and_then(|s| s.states.iter().find(|st| st.frame as i64 == frame))
        .unwrap_or_else(|| panic!("{stage} frame {frame}: not built"))
}

/// The pixel as `labels.csv` holds it (4 decimals).
fn written_pixel(s: &State) -> (f64, f64) {
    let (_, (u, v)) = s.image.expect("an image");
    let r = |x: f64| format!("{x:.4}").parse::<f64>().expect("number");
    (r(u), r(v))
}

fn options(joint: bool) -> CalibrateOptions {
    CalibrateOptions {
        joint: joint.then(JointOptions::default),
        // true labels mark the axis: no detector corrections
        elevation: ElevationBeam::Off,
        s_tip_offset: DetectorOffset::Off,
        t_radial_offset: DetectorOffset::Off,
        cross_validate: false,
        ..CalibrateOptions::default()
    }
}

/// Every validation point of `run` against the truth (the image side: the seen pixel mapped
/// with the run's calibration and the recorded poses against the same pixel mapped with the
/// true calibration and the true poses), mm.
fn image_errors_mm(w: &Written, run: &CalibrationRun) -> Vec<f64> {
    let mut out = Vec::new();
    for v in &run.validation {
        for p in &v.points {
            let s = state(&w.spec, &v.stage, p.frame);
            let plane = match p.plane {
                truscal_geometry::Plane::S => Plane::S,
                truscal_geometry::Plane::T => Plane::T,
            };
            let really = w
                .spec
                .truth
                .pixel_to_b(plane, &s.left, &s.motors, written_pixel(s));
            let seen = p.tip_image_mm;
            out.push(spec_common::norm(spec_common::sub(seen, really)));
        }
    }
    out
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

fn against_truth(w: &Written, run: &CalibrationRun) -> TruthComparison {
    let sizes = [
        (truscal_geometry::Plane::S, (640, 480)),
        (truscal_geometry::Plane::T, (640, 480)),
    ]
    .into_iter()
    .collect();
    compare(&run.calibration, &w.truth, &sizes)
}

/// With exact poses and pixels, the pipeline maps every validation pixel (through
/// `truth.json`'s calibration and the recorded motors) and every kinematic tip to where the
/// spec's equations put them, to 1e-4 mm (the rounding of the written files): `theta`
/// right-handed about `n`, rotation about `c0` before the translation along `v_p`, ROS
/// quaternion order, row-major matrices.
#[test]
fn pipeline_kinematics_follow_the_spec() {
    let w = write(&Design::exact(1701));
    let validation = validate(&w.session, &w.labels, &w.truth);
    let mut checked = 0;
    let mut rotated = 0;
    for v in &validation {
        assert_eq!(v.axis_crossing_views, 0, "{}: tips in the plane", v.stage);
        for p in &v.points {
            let s = state(&w.spec, &v.stage, p.frame);
            let tip = w.spec.truth.tip_b(&s.right, s.motors.d_n);
            let plane = if p.plane == truscal_geometry::Plane::S {
                Plane::S
            } else {
                Plane::T
            };
            let seen = w
                .spec
                .truth
                .pixel_to_b(plane, &s.left, &s.motors, written_pixel(s));
            let e_tip = spec_common::norm(spec_common::sub(p.tip_kinematic_mm, tip));
            let e_img = spec_common::norm(spec_common::sub(p.tip_image_mm, seen));
            assert!(
                e_tip < 1e-4 && e_img < 1e-4,
                "{} frame {}: kinematic tip {e_tip:.2e} mm, mapped pixel {e_img:.2e} mm off the spec",
                v.stage,
                p.frame
            );
            checked += 1;
            rotated += usize::from(s.motors.theta_deg.abs() > 10.0 && s.motors.d_p.abs() > 1.0);
        }
    }
    assert!(checked > 60, "{checked} points checked");
    assert!(rotated >= 4, "{rotated} points with both theta and d_p");
}

/// With exact poses and pixels, both methods recover the truth where the procedures observe it:
/// tip, v_n, both planes over the field of view, v_p, and c0; the joint refinement leaves the
/// tilt of n against the T normal (which no procedure observes) where the sequential circle
/// fit put it.
#[test]
fn exact_data_give_the_truth() {
    let w = write(&Design::exact(1702));
    for joint in [false, true] {
        let run = calibrate(&w.session, &w.labels, &options(joint)).expect("calibrate");
        let c = against_truth(&w, &run);
        let name = if joint { "joint" } else { "sequential" };
        eprintln!("{name}: {c:?}");
        assert!(c.tip_mm < 0.01, "{name}: tip {:.4} mm", c.tip_mm);
        assert!(c.needle_direction_deg < 0.01, "{name}: v_n {:.4} deg", c.needle_direction_deg);
        for (plane, p) in &c.planes {
            assert!(p.fov_max_mm < 0.05, "{name}: {plane} FOV {:.4} mm", p.fov_max_mm);
        }
        assert!(c.probe_direction_deg < 0.02, "{name}: v_p {:.4} deg", c.probe_direction_deg);
        assert!(c.rotation_center_mm < 0.3, "{name}: c0 {:.4} mm", c.rotation_center_mm);
        // the true axis is 0.5 deg off the T normal, which the circle of T points cannot see
        assert!(c.rotation_axis_deg < 0.7, "{name}: n {:.4} deg", c.rotation_axis_deg);
        let e = image_errors_mm(&w, &run);
        assert!(mean(&e) < 0.05, "{name}: image-side error {:.4} mm", mean(&e));
    }
}

/// Probe-rotation's T points are axis crossings: with noisy poses and exact pixels, the joint
/// refinement keeps the T plane within 0.3 mm of the truth over its field of view, and its
/// system error against the truth (image side) is not worse than the sequential one by more
/// than 0.01 mm, on every seed. (Entered as tips, as before #17, the T plane went about the
/// tip's 10 mm off.)
#[test]
fn joint_refinement_treats_probe_rotation_points_as_crossings() {
    for seed in [1711, 1712, 1713] {
        let w = write(&Design::new(seed));
        let seq = calibrate(&w.session, &w.labels, &options(false)).expect("sequential");
        let joint = calibrate(&w.session, &w.labels, &options(true)).expect("joint");
        let (cs, cj) = (against_truth(&w, &seq), against_truth(&w, &joint));
        let (es, ej) = (mean(&image_errors_mm(&w, &seq)), mean(&image_errors_mm(&w, &joint)));
        let t = |c: &TruthComparison| c.planes[&truscal_geometry::Plane::T].fov_max_mm;
        eprintln!(
            "seed {seed}: T FOV sequential {:.3} mm, joint {:.3} mm; image-side error {es:.3} / {ej:.3} mm",
            t(&cs),
            t(&cj)
        );
        assert!(t(&cj) < 0.3, "seed {seed}: joint T FOV {:.3} mm", t(&cj));
        assert!(ej <= es + 0.01, "seed {seed}: joint {ej:.3} mm vs sequential {es:.3} mm");
        let _ = &w.dir;
    }
}
