//! The probe-init stage's gaps filled from the robot's kinematics, end to end on a simulated
//! session (seed not used during development): detections knocked out of found frames come
//! back at the same pixels (the frame's best candidate lies near the predicted tip), and a
//! registration that does not fit, or the option turned off, predicts nothing.

use truscal_geometry::Plane;
use truscal_pipeline::detection::{detect_jobs, session_jobs, DetectOptions, NoProgress};
use truscal_pipeline::kinematic_gaps::{fill_probe_init_gaps, KinematicOptions};
use truscal_pipeline::session::load_session;
use truscal_pipeline::tracks::{TrackPoint, Tracks};
use truscal_sim::SimOptions;

/// `tracks` with the points of `frames` (stage, frame id, plane) turned into "not found".
fn knock_out(tracks: &Tracks, frames: &[(String, i64, Plane)]) -> Tracks {
    let mut out = Tracks::new();
    for p in tracks.points() {
        let gone = frames
            .iter()
            .any(|(s, f, pl)| *s == p.stage && *f == p.frame && *pl == p.plane);
        out.push(TrackPoint {
            uv: if gone { None } else { p.uv },
            score: if gone { Some(0.0) } else { p.score },
            ..p.clone()
        });
    }
    out
}

#[test]
fn knocked_out_probe_init_detections_come_back_from_the_kinematics() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let sim = SimOptions {
        seed: 505,
        ..SimOptions::default()
    };
    truscal_sim::simulate_session(&sim, tmp.path()).expect("simulate");
    let session = load_session(tmp.path()).expect("load");
    let mut opts = DetectOptions::for_session(&session.config);
    opts.kinematic.enabled = false;
    let (tracks, _, _) = detect_jobs(&session_jobs(&session, None), &opts, &NoProgress);
    // every fourth found probe-init frame of each plane
    let mut gone = Vec::new();
    for plane in Plane::ALL {
        let found: Vec<&TrackPoint> = tracks
            .of_stage("probe-init")
            .filter(|p| p.plane == plane && p.uv.is_some())
            .collect();
        assert!(found.len() >= 20, "{plane}: {} found", found.len());
        gone.extend(
            found
                .iter()
                .step_by(4)
                .map(|p| (p.stage.clone(), p.frame, p.plane)),
        );
    }
    let mut holed = knock_out(&tracks, &gone);
    // off: nothing filled
    assert_eq!(fill_probe_init_gaps(&session, &mut holed.clone(), &opts), 0);
    // a registration that cannot fit this well predicts nothing
    opts.kinematic = KinematicOptions {
        max_rms_mm: 1e-9,
        ..KinematicOptions::default()
    };
    assert_eq!(fill_probe_init_gaps(&session, &mut holed.clone(), &opts), 0);
    opts.kinematic = KinematicOptions::default();
    let filled = fill_probe_init_gaps(&session, &mut holed, &opts);
    assert!(
        filled >= gone.len(),
        "{filled} filled, {} knocked out",
        gone.len()
    );
    for (stage, frame, plane) in &gone {
        let before = tracks
            .at_frame(stage, *frame, *plane)
            .find_map(|p| p.uv)
            .expect("found");
        let after = holed.at_frame(stage, *frame, *plane).find_map(|p| p.uv);
        let after = after.unwrap_or_else(|| panic!("{stage} {frame} {plane}: not filled"));
        let d = (after.0 - before.0).hypot(after.1 - before.1);
        assert!(d < 1e-9, "{stage} {frame} {plane}: {d} px from the detection");
    }
}
