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
use truscal_pipeline::calibrate::{calibrate, validate, CalibrateOptions, CalibrationRun, ValidationResult};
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
fn image_errors_mm(w: &Written, validation: &[ValidationResult]) -> Vec<f64> {
    let mut out = Vec::new();
    for v in validation {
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
    compare_cal(w, &run.calibration)
}

fn compare_cal(w: &Written, cal: &Calibration) -> TruthComparison {
    let sizes = [
        (truscal_geometry::Plane::S, (640, 480)),
        (truscal_geometry::Plane::T, (640, 480)),
    ]
    .into_iter()
    .collect();
    compare(cal, &w.truth, &sizes)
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
        assert!(
            c.needle_direction_deg < 0.01,
            "{name}: v_n {:.4} deg",
            c.needle_direction_deg
        );
        for (plane, p) in &c.planes {
            assert!(p.fov_max_mm < 0.05, "{name}: {plane} FOV {:.4} mm", p.fov_max_mm);
        }
        assert!(
            c.probe_direction_deg < 0.02,
            "{name}: v_p {:.4} deg",
            c.probe_direction_deg
        );
        assert!(
            c.rotation_center_mm < 0.3,
            "{name}: c0 {:.4} mm",
            c.rotation_center_mm
        );
        // the true axis is 0.5 deg off the T normal, which the circle of T points cannot see
        assert!(
            c.rotation_axis_deg < 0.7,
            "{name}: n {:.4} deg",
            c.rotation_axis_deg
        );
        let e = image_errors_mm(&w, &run.validation);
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
        let outcome = joint.joint.as_ref().expect("the joint refinement ran");
        let (cs, cj) = (
            against_truth(&w, &seq),
            compare_cal(&w, &outcome.report.calibration),
        );
        let (es, ej) = (
            mean(&image_errors_mm(&w, &seq.validation)),
            mean(&image_errors_mm(&w, &outcome.validation)),
        );
        eprintln!(
            "seed {seed}: adopted {}, {:?}\n  sequential {cs:?}\n  joint {cj:?}",
            outcome.adopted, joint.failures
        );
        let t = |c: &TruthComparison| c.planes[&truscal_geometry::Plane::T].fov_max_mm;
        eprintln!(
            "seed {seed}: T FOV sequential {:.3} mm, joint {:.3} mm; image-side error {es:.3} / {ej:.3} mm",
            t(&cs),
            t(&cj)
        );
        assert!(t(&cj) < 0.3, "seed {seed}: joint T FOV {:.3} mm", t(&cj));
        assert!(
            ej <= es + 0.01,
            "seed {seed}: joint {ej:.3} mm vs sequential {es:.3} mm"
        );
        let _ = &w.dir;
    }
}

/// Detections as a detector gives them on the sessions of issue #17: N(0, 0.3 px) per axis, a
/// bias of 1 px along `+v` in every T frame, and probe-rotation's T frames found sparsely (1 in
/// 3, and none beyond theta = 20 degrees).
fn sparse_biased_tracks(w: &Written, seed: u64) -> Tracks {
    let csv = w.spec.tracks_csv(
        seed,
        0.3,
        &|stage, s| stage != "probe-rotation" || (s.frame % 3 == 0 && s.motors.theta_deg <= 20.0),
        &|_, s| match s.image {
            Some((Plane::T, _)) => (0.0, 1.0),
            _ => (0.0, 0.0),
        },
    );
    let path = w.dir.path().join("tracks.csv");
    std::fs::write(&path, csv).expect("tracks.csv");
    truscal_pipeline::tracks::read_tracks_file(&path, &w.session).expect("read tracks.csv")
}

/// The session-c failure mode, from detected tracks (sparse, biased T detections in
/// probe-rotation, the tip 10 mm beyond the T plane there): the joint refinement is either
/// refused (not adopted, its failed checks listed) or correct: T plane within 0.5 mm of the
/// truth over its field of view, every validation state keeping its frames, and a system error
/// against the truth not worse than the sequential one's by more than 0.02 mm. Never adopted
/// with a validation state emptied.
#[test]
fn joint_refinement_from_sparse_biased_detections_is_correct_or_refused() {
    for seed in [1731, 1732] {
        let w = write(&Design::new(seed));
        let tracks = sparse_biased_tracks(&w, seed);
        let opts = CalibrateOptions {
            joint: Some(JointOptions::default()),
            cross_validate: false,
            ..CalibrateOptions::default()
        };
        let run = calibrate(&w.session, &tracks, &opts).expect("calibrate");
        let joint = run.joint.as_ref().expect("the joint refinement ran");
        let t = |c: &TruthComparison| c.planes[&truscal_geometry::Plane::T].fov_max_mm;
        let seq_cmp = compare_cal(&w, &run.sequential);
        let joint_cmp = compare_cal(&w, &joint.report.calibration);
        let (es, ej) = (
            mean(&image_errors_mm(&w, &run.sequential_validation)),
            mean(&image_errors_mm(&w, &joint.validation)),
        );
        eprintln!(
            "seed {seed}: adopted {}, failures {:?}; T FOV sequential {:.3} mm, joint {:.3} mm; error against truth {es:.3} / {ej:.3} mm",
            joint.adopted,
            run.failures,
            t(&seq_cmp),
            t(&joint_cmp)
        );
        if joint.adopted {
            assert!(run.failures.is_empty(), "seed {seed}: adopted with failures");
            assert!(
                t(&joint_cmp) < 0.5,
                "seed {seed}: adopted, T FOV {:.3} mm",
                t(&joint_cmp)
            );
            assert!(ej <= es + 0.02, "seed {seed}: adopted, {ej:.3} mm vs {es:.3} mm");
            for (s, j) in run.sequential_validation.iter().zip(&run.validation) {
                assert!(
                    2 * j.points.len() >= s.points.len(),
                    "seed {seed}: {} kept {} of {}",
                    j.stage,
                    j.points.len(),
                    s.points.len()
                );
            }
        } else {
            assert!(
                !run.failures.is_empty(),
                "seed {seed}: refused without a failed check"
            );
            assert!(joint.note.is_some(), "seed {seed}: refused without a note");
        }
    }
}

/// The checks refuse what the joint refinement returned on session c: the T plane 9 mm off
/// along its normal. Under that calibration validation/probe-rotation keeps none of its frames
/// (every kinematic tip lies more than 3 mm off the plane), and `joint_failures` names it; the
/// sequential calibration itself passes.
#[test]
fn a_calibration_that_empties_a_validation_state_is_refused() {
    use truscal_pipeline::checks::{coverage_failures, joint_failures, CheckKind};
    let w = write(&Design::new(1741));
    let seq = calibrate(&w.session, &w.labels, &options(false)).expect("sequential");
    let mut bad = seq.calibration.clone();
    let t = bad.planes.get_mut(&truscal_geometry::Plane::T).expect("T");
    let normal = t.image_to_flange.0.rotation * nalgebra::Vector3::z();
    t.image_to_flange.0.translation.vector += 9.0 * normal;
    let (sv, bv) = (
        validate(&w.session, &w.labels, &seq.calibration),
        validate(&w.session, &w.labels, &bad),
    );
    assert!(
        coverage_failures(&sv, "sequential").is_empty(),
        "{:?}",
        coverage_failures(&sv, "sequential")
    );
    let rot = |v: &[truscal_pipeline::calibrate::ValidationResult]| {
        v.iter()
            .find(|v| v.stage == "validation/probe-rotation")
            .map(|v| v.points.len())
            .expect("validation/probe-rotation")
    };
    assert!(rot(&sv) >= 30, "sequential keeps {}", rot(&sv));
    assert_eq!(rot(&bv), 0, "the T plane 9 mm off keeps {}", rot(&bv));
    let obs =
        truscal_pipeline::refine::joint_observations(&w.session, &w.labels, &seq.stages, &seq.sequential);
    let pivot = seq
        .sequential_uncertainty
        .as_ref()
        .expect("uncertainty")
        .report
        .pivot_in_base_mm;
    let o = JointOptions::default();
    let before = truscal_geometry::uncertainty::evaluate_joint(&seq.calibration, pivot, &obs, &o)
        .expect("at sequential");
    let after = truscal_geometry::uncertainty::evaluate_joint(&bad, pivot, &obs, &o).expect("at the bad one");
    let report = truscal_geometry::joint::JointReport {
        after: after.after.clone(),
        calibration: bad,
        ..before
    };
    let f = joint_failures(&sv, &bv, &report);
    eprintln!("{f:#?}");
    assert!(
        f.iter()
            .any(|f| f.kind == CheckKind::ValidationCoverage && f.subject == "validation/probe-rotation"),
        "{f:?}"
    );
}

/// The consistency check (issue #17 item 5) flags the stage whose detections are worse than its
/// peers': with N(0, 0.3 px) detections everywhere and, in needle-translation only, a further
/// +-3 px across the needle alternating frame by frame, needle-translation is flagged (its RMS
/// in pixels more than 2x the other image stages' median) and no other stage is.
#[test]
fn consistency_flags_the_stage_with_bad_frames() {
    let w = write(&Design::new(1751));
    let csv = w
        .spec
        .tracks_csv(1751, 0.3, &|_, _| true, &|stage, s| match stage {
            "needle-translation" => (0.0, if s.frame % 2 == 0 { 3.0 } else { -3.0 }),
            _ => (0.0, 0.0),
        });
    let path = w.dir.path().join("tracks.csv");
    std::fs::write(&path, csv).expect("tracks.csv");
    let tracks = truscal_pipeline::tracks::read_tracks_file(&path, &w.session).expect("read tracks.csv");
    let opts = CalibrateOptions {
        cross_validate: false,
        limits: truscal_pipeline::calibrate::SanityLimits {
            line_rms_mm: 10.0,
            ..Default::default()
        },
        ..options(false)
    };
    let run = calibrate(&w.session, &tracks, &opts).expect("calibrate");
    let rows = truscal_pipeline::consistency::consistency(&run);
    for r in &rows {
        eprintln!(
            "{:<20} {} {:.2} px, peers {:.2} px, ratio {:.2}",
            r.stage, r.plane, r.rms_px, r.peers_px, r.ratio
        );
    }
    let flagged: Vec<&str> = rows
        .iter()
        .filter(|r| r.flagged)
        .map(|r| r.stage.as_str())
        .collect();
    assert_eq!(flagged, vec!["needle-translation"], "{rows:?}");
}
