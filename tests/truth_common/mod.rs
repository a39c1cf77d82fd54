//! The system error against the simulator's truth, for the tests that calibrate simulated
//! sessions (`calibrate_labels`, `end_to_end`, `elevation`, `joint`).
//!
//! The system error a run reports compares, per validation frame, two estimates: the tip from
//! the needle's kinematics and the seen pixel mapped through the probe's kinematics, both with
//! the calibration under test and the recorded (noisy) poses. Here each side is compared with
//! the truth instead: the seen pixel's true position (the true calibration and the noise-free
//! poses of the same state map the same pixel), and the true tip.
#![allow(dead_code)]

use nalgebra::Point3;
use truscal_geometry::kinematics::{base_to_plane, pixel_to_base};
use truscal_geometry::{LeftFlangeToBase, RightFlangeToBase};
use truscal_pipeline::calibrate::CalibrationRun;
use truscal_pipeline::session::Session;
use truscal_sim::plan::plan_session;
use truscal_sim::{Scene, SimOptions};

/// One validation point of a run against the truth, mm in `B`.
#[derive(Debug, Clone, Copy)]
pub struct TruthError {
    /// The seen pixel mapped with the run's calibration and the recorded poses, against the
    /// same pixel mapped with the true calibration and the noise-free poses.
    pub image_mm: f64,
    /// The tip from the needle's kinematics (run's calibration, recorded poses) against the
    /// true tip.
    pub needle_mm: f64,
}

/// Every validation point of `run` on the simulated `session` (written from `sim`) against
/// the truth. Panics when a point's state is not in the simulator's plan or its poses.
pub fn validation_against_truth(
    sim: &SimOptions,
    session: &Session,
    run: &CalibrationRun,
) -> Vec<TruthError> {
    let scene = Scene::new(sim).expect("scene");
    let plan = plan_session(&scene, sim);
    let truth = &scene.truth;
    let cal = &run.calibration;
    let mut out = Vec::new();
    for v in &run.validation {
        let stage = plan
            .iter()
            .find(|s| s.name == v.stage)
            .unwrap_or_else(|| panic!("{} is not a simulated stage", v.stage));
        let recorded = session.stage(&v.stage).expect("stage in the session");
        for p in &v.points {
            let state = stage
                .states
                .iter()
                .find(|s| i64::from(s.frame) == p.frame)
                .unwrap_or_else(|| panic!("{} frame {}: not simulated", v.stage, p.frame));
            let row = recorded
                .rows
                .iter()
                .find(|r| r.frame == p.frame)
                .expect("recorded row");
            let (est, tru) = (&cal.planes[&p.plane], &truth.planes[&p.plane]);
            let seen = Point3::from(p.tip_image_mm);
            // the pixel the run mapped: its mapping inverted with the same poses
            let m = row.motors.state();
            let q = base_to_plane(
                &row.left.expect("left pose"),
                &cal.probe,
                &est.image_to_flange,
                &m,
                &seen,
            );
            let (u, w) = (q.x / est.spacing.sx_mm, q.y / est.spacing.sy_mm);
            let true_left = LeftFlangeToBase(state.left);
            let really = pixel_to_base(
                &true_left,
                &truth.probe,
                &tru.image_to_flange,
                &tru.spacing,
                &state.motors,
                u,
                w,
            );
            let tip = truth
                .needle
                .tip_in_base(&RightFlangeToBase(state.right), state.motors.needle_mm);
            out.push(TruthError {
                image_mm: (seen - really).norm(),
                needle_mm: (Point3::from(p.tip_kinematic_mm) - tip).norm(),
            });
        }
    }
    out
}

/// Mean of the image-side errors, mm (NaN for none).
pub fn image_mae_mm(e: &[TruthError]) -> f64 {
    e.iter().map(|x| x.image_mm).sum::<f64>() / e.len() as f64
}

/// Mean of the needle-side errors, mm (NaN for none).
pub fn needle_mae_mm(e: &[TruthError]) -> f64 {
    e.iter().map(|x| x.needle_mm).sum::<f64>() / e.len() as f64
}
