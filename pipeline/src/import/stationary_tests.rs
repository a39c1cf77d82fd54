//! Tests of [`super`], kept apart to keep `stationary.rs` short.

#![allow(clippy::unwrap_used)]

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use super::*;
use crate::import::recording::StageSpan;

fn pose(x: f64, yaw_deg: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(x, 10.0, 20.0),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_deg.to_radians()),
    )
}

/// Three holds of 1 s at x = 0, 30, 60 mm (jitter +/- 0.02 mm in pairs), 0.5 s moves between
/// them, samples at 50 Hz; S frames at 5 Hz throughout.
fn recording(stage: &str) -> Recording {
    let mut rec = Recording::default();
    let mut t = 0.0;
    let holds = [0.0, 30.0, 60.0];
    for (i, x) in holds.iter().enumerate() {
        for k in 0..50 {
            let j = if k % 2 == 0 { 0.02 } else { -0.02 };
            rec.left.push(PoseSample {
                t_s: t,
                pose: pose(x + j, 5.0),
            });
            rec.right.push(PoseSample {
                t_s: t,
                pose: pose(-x, 0.0),
            });
            t += 0.02;
        }
        if let Some(next) = holds.get(i + 1) {
            for k in 1..25 {
                let f = f64::from(k) / 25.0;
                rec.left.push(PoseSample {
                    t_s: t,
                    pose: pose(x + f * (next - x), 5.0),
                });
                rec.right.push(PoseSample {
                    t_s: t,
                    pose: pose(-x - f * (next - x), 0.0),
                });
                t += 0.02;
            }
        }
    }
    let end = t;
    let mut k = 0;
    let mut tf = 0.1;
    while tf < end {
        rec.frames.push(FrameStamp {
            plane: Plane::S,
            t_s: tf,
            id: FrameId(k),
        });
        k += 1;
        tf += 0.2;
    }
    rec.stages = vec![StageSpan {
        start_s: -1.0,
        end_s: f64::INFINITY,
        stage: stage.into(),
    }];
    rec
}

#[test]
fn holds_become_states_with_mean_poses_and_middle_frames() {
    let rec = recording("probe-init");
    let sel = select_windows(&rec, &StationaryOptions::default()).unwrap();
    assert_eq!(sel.states.len(), 3);
    for (s, x) in sel.states.iter().zip([0.0, 30.0, 60.0]) {
        let l = s.left.unwrap();
        assert!((l.translation.x - x).abs() < 1e-12, "{}", l.translation.x);
        assert!((s.right.unwrap().translation.x + x).abs() < 1e-12);
        assert_eq!(s.samples[0], 50);
        assert!((s.spread[0].mm - 0.02).abs() < 1e-9);
        assert!(s.end_s - s.start_s > 0.97);
        let f = s.rows[0].s.unwrap();
        let mid = 0.5 * (s.start_s + s.end_s);
        assert!((f.time_s - mid).abs() <= 0.1 + 1e-9, "{} vs {mid}", f.time_s);
    }
    // the frames of the moves are left out as such
    let moving = sel
        .left_out
        .iter()
        .filter(|l| l.reason.starts_with("between states"))
        .count();
    assert!(moving >= 4, "{:?}", sel.left_out);
    assert!(sel
        .left_out
        .iter()
        .all(|l| l.reason.starts_with("between states") || l.reason.starts_with("not the middle frame")));
}

#[test]
fn all_frames_give_one_row_each() {
    let rec = recording("probe-init");
    let opts = StationaryOptions {
        frames: FramesPerState::All,
        ..StationaryOptions::default()
    };
    let sel = select_windows(&rec, &opts).unwrap();
    for s in &sel.states {
        assert!(s.rows.len() >= 4, "{}", s.rows.len());
        assert!(s.rows.iter().all(|r| r
            .s
            .is_some_and(|f| f.time_s >= s.start_s - 0.05 && f.time_s <= s.end_s + 0.05)));
    }
}

#[test]
fn pivot_states_take_no_frames() {
    let sel = select_windows(&recording("pivot"), &StationaryOptions::default()).unwrap();
    assert_eq!(sel.states.len(), 3);
    assert!(sel
        .states
        .iter()
        .all(|s| s.rows.iter().all(|r| r.s.is_none() && r.t.is_none())));
    assert!(sel.left_out.iter().any(|l| l.reason.starts_with("pivot")));
}

#[test]
fn jitter_beyond_the_spread_never_settles() {
    let rec = recording("needle-translation");
    let opts = StationaryOptions {
        max_spread_mm: 0.01,
        ..StationaryOptions::default()
    };
    let e = select_windows(&rec, &opts).unwrap_err();
    assert!(
        e.contains("stage needle-translation") && e.contains("never settle"),
        "{e}"
    );
    assert!(
        e.contains("the left flange stays still for at most 0.00 s"),
        "{e}"
    );
}

#[test]
fn a_moving_motor_splits_a_still_robot() {
    // the flanges stand still throughout; the needle motor steps 0 -> 5 mm halfway
    let mut rec = Recording::default();
    for k in 0..200 {
        let t = f64::from(k) * 0.02;
        rec.left.push(PoseSample {
            t_s: t,
            pose: pose(0.0, 0.0),
        });
        rec.right.push(PoseSample {
            t_s: t,
            pose: pose(1.0, 0.0),
        });
        let dn = if k < 90 {
            0.0
        } else if k < 110 {
            f64::from(k - 90) * 0.25
        } else {
            5.0
        };
        rec.motors.push(MotorSample {
            t_s: t,
            needle_mm: Some(dn),
            probe_mm: Some(0.0),
            probe_deg: Some(0.0),
        });
    }
    rec.stages = vec![StageSpan {
        start_s: 0.0,
        end_s: f64::INFINITY,
        stage: "needle-translation".into(),
    }];
    let sel = select_windows(&rec, &StationaryOptions::default()).unwrap();
    assert_eq!(sel.states.len(), 2);
    assert_eq!(sel.states[0].motors[0], Some(0.0));
    assert_eq!(sel.states[1].motors[0], Some(5.0));
    // no frames at all: written without images, and said so
    assert_eq!(sel.notes.len(), 2, "{:?}", sel.notes);
}
