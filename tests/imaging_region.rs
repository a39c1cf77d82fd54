//! The imaging region estimate end to end: on real PLUS recordings (fixtures/plus, BSD-3) the
//! convex sequences come out as fans and the linear ones as rectangles within their margins,
//! their boundaries where the image's data end; on a simulated session without `apex_px` the
//! T fan's apex comes from the frames, within 2 px of the simulator's, and the T detections are
//! those with the apex given (and a simulated fan of other geometry gives its apex too).

mod region_common;

use image::GrayImage;
use region_common::{fixture, regions_without_apex, wire_points};
use truscal_detect::imaging_region::{estimate_imaging_region, ImagingRegion, RegionOptions, RegionShape};
use truscal_geometry::Plane;
use truscal_pipeline::detection::{detect_session_jobs, session_jobs, DetectOptions, NoProgress};
use truscal_pipeline::mha::read_sequence;
use truscal_pipeline::region::{prepare_regions, ApexSource, RegionEstimateOptions};
use truscal_pipeline::session::load_session;
use truscal_pipeline::tracks::Tracks;
use truscal_sim::{ConvexPlane, SimOptions};

/// A sequence's frames and their estimated region.
fn region_of(name: &str) -> (Vec<GrayImage>, ImagingRegion) {
    let seq = read_sequence(&fixture(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
    let refs: Vec<&GrayImage> = seq.frames.iter().collect();
    let region = estimate_imaging_region(&refs, &RegionOptions::default());
    (seq.frames, region)
}

/// Checks that at least `min_dark` of the pixels 1.5-3 px outside the region's boundary (inside
/// the frame, off its border) are dark (at most 4 levels above the background) on every frame,
/// and at least `min_bright` of the pixels 1.5-3 px inside are not dark on some frame.
fn check_boundary(what: &str, frames: &[GrayImage], r: &ImagingRegion, min_dark: f64, min_bright: f64) {
    let bg = f64::from(r.fit.background_level.expect("a margin"));
    let (w, h) = frames[0].dimensions();
    let (mut out_n, mut out_dark, mut in_n, mut in_bright) = (0usize, 0usize, 0usize, 0usize);
    for v in 3..h - 3 {
        for u in 3..w - 3 {
            let d = r.distance_inside_px(f64::from(u), f64::from(v));
            let outside = (-3.0..=-1.5).contains(&d);
            let inside = (1.5..=3.0).contains(&d);
            if !(outside || inside) {
                continue;
            }
            let max = frames.iter().map(|f| f.get_pixel(u, v).0[0]).max().unwrap_or(0);
            let dark = f64::from(max) <= bg + 4.0;
            if outside {
                out_n += 1;
                out_dark += usize::from(dark);
            } else {
                in_n += 1;
                in_bright += usize::from(!dark);
            }
        }
    }
    assert!(
        out_n > 100 && in_n > 100,
        "{what}: bands of {out_n} and {in_n} pixels"
    );
    let (dark, bright) = (out_dark as f64 / out_n as f64, in_bright as f64 / in_n as f64);
    assert!(
        dark >= min_dark,
        "{what}: {dark:.4} of the pixels just outside are dark on every frame"
    );
    assert!(
        bright >= min_bright,
        "{what}: {bright:.4} of the pixels just inside carry data"
    );
}

#[test]
fn the_ultrasonix_curvilinear_sequence_is_a_fan_whose_edges_are_where_the_data_end() {
    let (frames, r) = region_of("UltrasonixCurvilinearScanConvertedData.igs.mha");
    let fan = *r.fan().unwrap_or_else(|| panic!("not a fan: {}", r.fit.note));
    // every part of the fan is seen, and the arcs' own centres agree with the edges' apex
    let (inner, outer) = (
        r.fit.inner_arc.expect("inner arc"),
        r.fit.outer_arc.expect("outer arc"),
    );
    assert!(
        r.fit.left_edge.is_some() && r.fit.right_edge.is_some(),
        "{:?}",
        r.fit
    );
    for arc in [inner, outer] {
        let off = arc.centre_offset_px.expect("long arcs");
        assert!(off < 2.0, "an arc's centre is {off:.2} px from the apex");
        assert!(arc.rms_px < 1.0, "{arc:?}");
    }
    check_boundary("Ultrasonix", &frames, &r, 0.999, 0.99);
    // a symmetric fan below its apex
    let (l, rr) = fan.angle_range_deg;
    assert!((l + rr).abs() < 1.0 && rr > 30.0, "{fan:?}");
}

#[test]
fn the_ustc_rotation_sequence_is_a_fan_shown_in_a_viewport() {
    let (frames, r) = region_of("USTC_FrameGrabber_ProbeRotationData.igs.mha");
    let fan = *r.fan().unwrap_or_else(|| panic!("not a fan: {}", r.fit.note));
    // the array's surface (the inner arc) is seen all round; the data in the water are sparse
    let inner = r.fit.inner_arc.expect("inner arc");
    assert!(inner.span_deg > 120.0 && inner.rms_px < 1.5, "{inner:?}");
    let view = r.viewport.expect("the screen's viewport cuts the fan");
    assert!(view.x0 > 20.0 && view.x1 < 620.0, "{view:?}");
    // the apex is the centre of the circles the wires trace as the probe turns about its axis:
    // each wire keeps its distance from it (PLUS's wire points, nearest first), and an apex
    // 10 px to either side would not
    let spread = |c: (f64, f64)| -> f64 {
        let radii: Vec<Vec<f64>> =
            wire_points("USTC_FrameGrabber_ProbeRotationData_Segmentation_baseline.xml")
                .iter()
                .map(|(_, f)| f)
                .filter(|f| f.len() == 6)
                .map(|f| {
                    let mut r: Vec<f64> = f.iter().map(|p| (p.0 - c.0).hypot(p.1 - c.1)).collect();
                    r.sort_by(f64::total_cmp);
                    r
                })
                .collect();
        (0..6)
            .map(|k| {
                let n = radii.len() as f64;
                let mean = radii.iter().map(|r| r[k]).sum::<f64>() / n;
                (radii.iter().map(|r| (r[k] - mean).powi(2)).sum::<f64>() / n).sqrt()
            })
            .fold(0.0, f64::max)
    };
    let (a, b) = fan.apex_px;
    assert!(
        spread((a, b)) < 2.0,
        "the wires' radii about {:?} spread by {:.2} px",
        fan.apex_px,
        spread((a, b))
    );
    for side in [-10.0, 10.0] {
        assert!(
            spread((a + side, b)) > 2.0,
            "{side}: {:.2}",
            spread((a + side, b))
        );
    }
    // (water inside the fan is dark: only part of the boundary has echoes beside it)
    check_boundary("USTC", &frames, &r, 0.995, 0.3);
}

#[test]
fn the_linear_sequences_are_rectangles_within_black_margins() {
    for name in ["BoneUltrasound_L14.igs.mha", "SpinePhantomFreehand.igs.mha"] {
        let (frames, r) = region_of(name);
        let RegionShape::Rect(rect) = r.shape else {
            panic!("{name}: not a rectangle: {:?} ({})", r.shape, r.fit.note)
        };
        assert!(
            r.fit.left_edge.is_some() && r.fit.right_edge.is_some(),
            "{name}: {:?}",
            r.fit
        );
        assert!(rect.x0 > 100.0 && rect.x1 < 720.0, "{name}: {rect:?}");
        assert_eq!(r.beam_direction(400.0, 300.0), (0.0, 1.0));
        check_boundary(name, &frames, &r, 0.999, 0.95);
    }
}

/// A T frame (stage, frame id) and its first detection `(u, v)`, if any.
type TPoint = ((String, i64), Option<(f64, f64)>);

/// The T points of `tracks` per (stage, frame).
fn t_points(tracks: &Tracks) -> Vec<TPoint> {
    let mut out: Vec<TPoint> = Vec::new();
    for p in tracks.points().iter().filter(|p| p.plane == Plane::T) {
        let key = (p.stage.clone(), p.frame);
        match out.iter_mut().find(|(k, _)| *k == key) {
            Some((_, uv)) => *uv = uv.or(p.uv),
            None => out.push((key, p.uv)),
        }
    }
    out
}

/// The largest distance between the T detections of two runs, pixels, or why they differ.
fn largest_shift(a: &Tracks, b: &Tracks) -> Result<f64, String> {
    let (a, b) = (t_points(a), t_points(b));
    if a.len() != b.len() {
        return Err(format!("{} against {} frames", a.len(), b.len()));
    }
    let mut worst = 0.0f64;
    for ((ka, pa), (kb, pb)) in a.iter().zip(&b) {
        if ka != kb {
            return Err(format!("{ka:?} against {kb:?}"));
        }
        match (pa, pb) {
            (Some(p), Some(q)) => worst = worst.max((p.0 - q.0).hypot(p.1 - q.1)),
            (None, None) => {}
            _ => return Err(format!("{ka:?}: found in one run only")),
        }
    }
    Ok(worst)
}

#[test]
fn a_session_without_apex_px_gets_the_fan_apex_from_its_frames() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let sim = SimOptions {
        seed: 909,
        ..SimOptions::default()
    };
    truscal_sim::simulate_session(&sim, tmp.path()).expect("simulate");
    let truth = sim.t_plane.apex_px;
    let est_opts = RegionEstimateOptions::default();
    let detect = |opts: &DetectOptions| {
        let session = load_session(tmp.path()).expect("load");
        let jobs = session_jobs(&session, Some(Plane::T));
        detect_session_jobs(&session, &jobs, opts, &NoProgress).0
    };
    // with the apex given
    let session = load_session(tmp.path()).expect("load");
    let jobs = session_jobs(&session, Some(Plane::T));
    let mut given = DetectOptions::for_session(&session.config);
    assert_eq!(given.t.apex_px, Some((truth[0], truth[1])));
    let mut warnings = Vec::new();
    let report = prepare_regions(&jobs, &mut given, tmp.path(), &est_opts, &mut warnings).expect("estimated");
    assert!(warnings.is_empty(), "{warnings:?}");
    assert_eq!(report.t_apex_source, ApexSource::Given);
    let with_apex = detect(&given);
    // without: session.toml loses apex_px
    let toml = tmp.path().join("session.toml");
    let text = std::fs::read_to_string(&toml).expect("read session.toml");
    let stripped: String = text
        .lines()
        .filter(|l| !l.contains("apex_px"))
        .map(|l| format!("{l}\n"))
        .collect();
    assert_ne!(stripped, text);
    std::fs::write(&toml, stripped).expect("write session.toml");
    let session = load_session(tmp.path()).expect("load");
    let mut estimated = DetectOptions::for_session(&session.config);
    assert_eq!(estimated.t.apex_px, None);
    let vertical = estimated.clone();
    let report = prepare_regions(&jobs, &mut estimated, &toml, &est_opts, &mut warnings).expect("estimated");
    assert_eq!(report.t_apex_source, ApexSource::Estimated);
    let apex = estimated.t.apex_px.expect("the fan's apex is used");
    let err = (apex.0 - truth[0]).hypot(apex.1 - truth[1]);
    assert!(
        err <= 2.0,
        "estimated apex {apex:?}, simulated {truth:?}: {err:.2} px"
    );
    assert_eq!(
        estimated
            .regions
            .t
            .as_ref()
            .and_then(|r| r.fan())
            .map(|f| f.apex_px),
        Some(apex)
    );
    let shift = largest_shift(&with_apex, &detect(&estimated)).expect("the same frames found");
    assert!(shift <= 0.1, "T detections moved by up to {shift:.3} px");
    // (the estimate matters: with the beams taken as vertical they move by more)
    let off = largest_shift(&with_apex, &detect(&vertical)).map_or(f64::INFINITY, |s| s);
    assert!(
        off > 0.1,
        "vertical beams moved the detections by only {off:.3} px"
    );
    // a given apex that disagrees with the frames gives a warning naming session.toml
    let mut wrong = DetectOptions::for_session(&session.config);
    wrong.t.apex_px = Some((truth[0] + 10.0, truth[1]));
    let mut warnings = Vec::new();
    prepare_regions(&jobs, &mut wrong, &toml, &est_opts, &mut warnings).expect("estimated");
    assert_eq!(
        wrong.t.apex_px,
        Some((truth[0] + 10.0, truth[1])),
        "the given apex is kept"
    );
    assert_eq!(warnings.len(), 1, "{warnings:?}");
    assert!(
        warnings[0].to_string().contains("session.toml"),
        "{}",
        warnings[0]
    );
}

#[test]
fn simulated_fans_of_other_geometry_give_their_apex() {
    // (the simulator's default is apex (320, -80) px, 65 deg, a 10 mm array)
    let t_plane = ConvexPlane {
        apex_px: [290.0, -40.0],
        half_angle_deg: 50.0,
        radius_mm: 8.0,
        ..ConvexPlane::default()
    };
    let tmp = tempfile::tempdir().expect("tempdir");
    let sim = SimOptions {
        seed: 31,
        t_plane,
        ..SimOptions::default()
    };
    truscal_sim::simulate_session(&sim, tmp.path()).expect("simulate");
    let (_, _, _, report) = regions_without_apex(tmp.path(), Some(Plane::T));
    let fan = *report.regions.t.as_ref().and_then(|r| r.fan()).expect("a fan");
    let err = (fan.apex_px.0 - 290.0).hypot(fan.apex_px.1 + 40.0);
    assert!(err <= 2.0, "{fan:?}: apex {err:.2} px off");
    let (l, r) = fan.angle_range_deg;
    assert!((l + 50.0).abs() < 0.5 && (r - 50.0).abs() < 0.5, "{fan:?}");
    // the array's surface, 8 mm at 0.12 mm per pixel
    assert!((fan.inner_radius_px - 8.0 / 0.12).abs() < 2.0, "{fan:?}");
    assert_eq!(report.t_apex_source, ApexSource::Estimated);
}
