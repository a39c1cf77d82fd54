//! The association of each frame's candidates over its stage, end to end on simulated sessions
//! (a seed not used during development), against the true labels: in a random look with tissue
//! clutter as bright as the needle and needle-free frames, the associated tracks have fewer
//! gross errors (S: off the needle, not its echo's end read along it) and fewer false positives
//! (over both planes; per plane at most one more) than the frames judged alone, find at least
//! as many needles, say per row how the point was chosen, and name the frames they leave out.

use truscal_geometry::Plane;
use truscal_pipeline::associate::{AssociationOptions, Chosen};
use truscal_pipeline::detection::{detect_session_jobs_with, session_jobs, DetectOptions, NoProgress};
use truscal_pipeline::evaluate::{evaluate, labelled_session};
use truscal_pipeline::session::{load_session, Session};
use truscal_pipeline::tracks::Tracks;
use truscal_sim::{AppearanceMode, HardCaseOptions, SimOptions, StageOptions};

/// Whether an S detection more than 10 px from its label is off the needle: not a reading
/// of the needle's own echo end along it (within the angle range of the S detector, 15 deg of
/// `+u`, up to the association's along-needle tolerance: `s_along_factor` times its widest
/// gate, the calibration's prediction's 12 px), which the fading echo of a bevelled tip moves.
fn off_needle(label: (f64, f64), detection: (f64, f64)) -> bool {
    let (du, dv) = (detection.0 - label.0, detection.1 - label.1);
    let along = dv.abs() <= 15f64.to_radians().tan() * du.abs() + 2.0;
    let reach = AssociationOptions::default().s_along_factor * 2.0 * AssociationOptions::default().gate_px;
    !(along && du.hypot(dv) <= reach)
}

/// Per plane: (needles within 3 px of their label, detections more than 10 px off (S: off the
/// needle, see [`off_needle`]), false positives on needle-free frames).
fn figures(
    set: &truscal_pipeline::evaluate::LabelledSet,
    tracks: &Tracks,
) -> Vec<(Plane, usize, usize, usize)> {
    evaluate(set, tracks)
        .iter()
        .map(|e| {
            let hits = e
                .frames
                .iter()
                .filter(|f| f.error_px.is_some_and(|x| x <= 3.0))
                .count();
            let gross = e
                .frames
                .iter()
                .filter(|f| f.error_px.is_some_and(|x| x > 10.0))
                .filter(|f| match (e.plane, f.label, f.detection) {
                    (Plane::S, Some(l), Some(d)) => off_needle(l, d),
                    _ => true,
                })
                .count();
            (e.plane, hits, gross, e.false_positives)
        })
        .collect()
}

/// A simulated session of random appearance (`seed`), a fraction `no_needle` of its frames
/// without a needle, in a temporary folder (kept while the guard lives).
fn random_session(seed: u64, no_needle: f64, stages: StageOptions) -> (tempfile::TempDir, Session) {
    let tmp = tempfile::tempdir().expect("tempdir");
    let sim = SimOptions {
        seed,
        appearance: AppearanceMode::Random,
        stages,
        hard: HardCaseOptions {
            no_needle,
            ..HardCaseOptions::default()
        },
        ..SimOptions::default()
    };
    truscal_sim::simulate_session(&sim, tmp.path()).expect("simulate");
    let session = load_session(tmp.path()).expect("load");
    (tmp, session)
}

#[test]
fn association_beats_frames_judged_alone_against_labels() {
    // a random look: tissue clutter fixed in the body, as bright as the needle
    let (_tmp, session) = random_session(6061, 0.15, StageOptions::default());
    let set = labelled_session(&session);
    let jobs = session_jobs(&session, None);
    let mut opts = DetectOptions::for_session(&session.config);
    let (assoc_tracks, warnings, _, assoc) = detect_session_jobs_with(&session, &jobs, &opts, &NoProgress);
    opts.associate.enabled = false;
    let (alone_tracks, _, _, _) = detect_session_jobs_with(&session, &jobs, &opts, &NoProgress);
    let with = figures(&set, &assoc_tracks);
    let without = figures(&set, &alone_tracks);
    eprintln!("associated (plane, hits, gross, fp): {with:?}\njudged alone: {without:?}");
    for ((plane, hits, gross, fp), (_, hits0, gross0, fp0)) in with.iter().zip(&without) {
        assert!(hits >= hits0, "{plane}: {hits} hits associated, {hits0} alone");
        assert!(
            gross <= gross0,
            "{plane}: {gross} gross errors associated, {gross0} alone"
        );
        // (the S gate reaches three times as far along the needle's line, where a tissue
        // echo may lie by chance: at most one more per plane, and fewer over both)
        assert!(
            *fp <= *fp0 + 1,
            "{plane}: {fp} false positives associated, {fp0} alone"
        );
    }
    let fps = |f: &[(Plane, usize, usize, usize)]| f.iter().map(|x| x.3).sum::<usize>();
    assert!(
        fps(&with) < fps(&without),
        "{} false positives associated, {} alone",
        fps(&with),
        fps(&without)
    );
    // the decoys must have cost the frames judged alone something, or this shows nothing
    let cost: usize = without.iter().map(|f| f.2 + f.3).sum();
    assert!(cost > 0, "decoys fooled no frame judged alone");
    let errors = |f: &[(Plane, usize, usize, usize)]| f.iter().map(|x| x.2 + x.3).sum::<usize>();
    assert!(
        errors(&with) < errors(&without),
        "association removed no gross error or false positive"
    );
    // the stages' figures are consistent with the picks
    for st in &assoc.stages {
        assert!(
            st.explained <= st.frames && st.contradicted <= st.detected,
            "{st:?}"
        );
    }
    // rows say how they were chosen; frames left out are named with their line and distance
    assert!(assoc_tracks.points().iter().all(|p| p.chosen.is_some()));
    let left: Vec<_> = assoc_tracks
        .points()
        .iter()
        .filter(|p| p.chosen == Some(Chosen::Contradicts))
        .collect();
    assert_eq!(
        left.len(),
        warnings
            .iter()
            .filter(|w| w.to_string().contains(": left out"))
            .count()
            - warnings
                .iter()
                .filter(|w| w.to_string().contains("cannot"))
                .count()
    );
    for w in warnings.iter().filter(|w| w.to_string().contains("lies ")) {
        let text = w.to_string();
        assert!(
            text.contains("poses.csv:") && text.contains(" px from where the stage's"),
            "{text}"
        );
    }
    // tracks.csv round-trips the choice column
    let back = Tracks::parse(
        assoc_tracks.to_csv().as_bytes(),
        std::path::Path::new("tracks.csv"),
        Some(&session),
        None,
    )
    .expect("parse");
    assert_eq!(back.points(), assoc_tracks.points());
}

/// One plane's figures over several sessions (associated detection against the labels).
#[derive(Debug, Default)]
struct Pooled {
    /// Frames with a needle in view.
    visible: usize,
    /// Of those, detections within 3 px of the label.
    within_3px: usize,
    /// Detections within 10 px (the along-needle bias of a bevelled tip is up to 15 px).
    within_10px: usize,
    /// Detections more than 10 px off.
    gross: usize,
    /// Needle-free frames, and those with a detection.
    free: usize,
    false_positives: usize,
}

/// Per plane over `seeds` (random looks, half-size stages, a tenth of the frames without a
/// needle), associated.
fn pooled(seeds: &[u64]) -> Vec<(Plane, Pooled)> {
    let mut out: Vec<(Plane, Pooled)> = vec![(Plane::S, Pooled::default()), (Plane::T, Pooled::default())];
    for &seed in seeds {
        let (_tmp, session) = random_session(seed, 0.1, StageOptions::scaled(0.5));
        let set = labelled_session(&session);
        let jobs = session_jobs(&session, None);
        let opts = DetectOptions::for_session(&session.config);
        let (tracks, _, _, _) = detect_session_jobs_with(&session, &jobs, &opts, &NoProgress);
        for e in evaluate(&set, &tracks) {
            let o = &mut out.iter_mut().find(|o| o.0 == e.plane).expect("plane").1;
            let labelled: Vec<_> = e.frames.iter().filter(|f| f.label.is_some()).collect();
            let errs: Vec<f64> = labelled.iter().filter_map(|f| f.error_px).collect();
            o.visible += labelled.len();
            o.within_3px += errs.iter().filter(|&&x| x <= 3.0).count();
            o.within_10px += errs.iter().filter(|&&x| x <= 10.0).count();
            o.gross += errs.iter().filter(|&&x| x > 10.0).count();
            o.free += e.frames.len() - labelled.len();
            o.false_positives += e.false_positives;
        }
    }
    out
}

/// Random looks with seeds fixed when this test was written (after the association's last
/// change, not used in its development), against floors that hold with margin (measured at
/// da2c898+1: S 16 / 75 within 3 / 10 px of 116, 10 gross, 1 false positive of 19; T 94 / 141 of 150,
/// 0 gross, 1 of 9). S accuracy is bounded by the tip's bevel (its echo fades over up to
/// 1.5 mm before the tip: an along-needle bias of up to 15 px, issue #17's offset), so S is held
/// within 10 px; what is held tight is what must not happen: gross errors and false positives.
#[test]
fn random_looks_with_fixed_seeds_meet_stated_floors() {
    for (plane, p) in pooled(&[7301, 7302, 7303]) {
        let rate = |k: usize, n: usize| k as f64 / n.max(1) as f64;
        eprintln!("{plane}: {p:?}");
        assert!(p.visible > 50 && p.free > 0, "{plane}: {p:?}");
        let found = p.within_10px + p.gross;
        assert!(
            rate(p.gross, found) <= 0.2,
            "{plane}: {} of {found} detections gross",
            p.gross
        );
        assert!(rate(p.false_positives, p.free) <= 0.25, "{plane}: {p:?}");
        match plane {
            Plane::S => assert!(rate(p.within_10px, p.visible) >= 0.5, "{plane}: {p:?}"),
            Plane::T => assert!(rate(p.within_3px, p.visible) >= 0.45, "{plane}: {p:?}"),
        }
    }
}
