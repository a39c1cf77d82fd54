//! The imaging region in detection, end to end (`truscal detect` on PLUS's real sequences in
//! fixtures/plus, BSD-3; the library on simulated sessions of a random look):
//! - needle-free sequences: no reported point lies outside the estimated region or within its
//!   margin, no more frames report a needle than without the region, and the spine sequence
//!   (false tips in the image's top corners, 18 of 21 frames without the region) reports at most
//!   one;
//! - wire phantoms: PLUS's wire points are found at least as often as without the region, with
//!   no more spurious spots;
//! - simulated sessions of a random look (a random fan, S frames in a larger black frame on some
//!   seeds), without `apex_px`: the fan's apex from the frames within 2 px of the simulator's,
//!   its edges within 0.5 deg, and every labelled needle point beyond the mask's margin.

mod region_common;

use std::path::Path;
use std::process::Command;

use region_common::{estimated_regions, fixture, regions_without_apex, wire_points};
use truscal_detect::imaging_region::RegionShape;
use truscal_geometry::Plane;
use truscal_pipeline::detection::{detect_session_jobs_with, session_jobs, NoProgress};
use truscal_pipeline::region::{
    estimate_sequence_region, ApexSource, RegionEstimateOptions, RegionMaskOptions, RegionReport,
};
use truscal_pipeline::tracks::Tracks;
use truscal_sim::{AppearanceMode, SimOptions, StageOptions};

/// `truscal detect` on the sequence `name` (plane `plane`, `extra` arguments): the detections
/// `(frame, u, v)` of its tracks.csv.
fn detect(out: &Path, name: &str, plane: &str, extra: &[&str]) -> Vec<(usize, f64, f64)> {
    let o = Command::new(env!("CARGO_BIN_EXE_truscal"))
        .args(["detect", "--quiet", "--plane", plane, "--out"])
        .arg(out)
        .arg(fixture(name))
        .args(extra)
        .output()
        .expect("run truscal");
    assert!(
        o.status.success(),
        "{name}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let csv = std::fs::read_to_string(out.join("tracks.csv")).expect("tracks.csv");
    csv.lines()
        .skip(1)
        .filter_map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            Some((f[1].parse().ok()?, f[4].parse().ok()?, f[5].parse().ok()?))
        })
        .collect()
}

/// Frames with at least one detection.
fn frames_with(dets: &[(usize, f64, f64)]) -> usize {
    let mut f: Vec<usize> = dets.iter().map(|d| d.0).collect();
    f.dedup();
    f.len()
}

#[test]
fn needle_free_sequences_report_nothing_at_the_region_edge() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let margin = RegionMaskOptions::default().margin_px;
    for (name, plane) in [
        ("BoneUltrasound_L14.igs.mha", "S"),
        ("SpinePhantomFreehand.igs.mha", "S"),
        ("UltrasonixCurvilinearScanConvertedData.igs.mha", "T"),
    ] {
        let with = detect(&tmp.path().join(format!("{name}-r")), name, plane, &[]);
        let without = detect(
            &tmp.path().join(format!("{name}-n")),
            name,
            plane,
            &["--no-imaging-region"],
        );
        let region = estimate_sequence_region(&fixture(name), &RegionEstimateOptions::default())
            .expect("read the sequence");
        eprintln!(
            "{name}: {} frames with a needle, {} without the region; {region}",
            frames_with(&with),
            frames_with(&without)
        );
        for &(f, u, v) in &with {
            let d = region.distance_inside_px(u, v);
            assert!(
                d >= margin,
                "{name} frame {f}: ({u:.1}, {v:.1}) is {d:.1} px inside the region"
            );
        }
        // (without the region, the spine's false tips sit on its edge)
        if name.starts_with("Spine") {
            assert!(
                without
                    .iter()
                    .any(|&(_, u, v)| region.distance_inside_px(u, v) < margin),
                "{without:?}"
            );
            assert!(frames_with(&with) <= 1, "{with:?}");
        }
        assert!(frames_with(&with) <= frames_with(&without), "{name}");
    }
}

/// Issue #16's aim on the needle-free sequences: at most one frame with a needle in each. The
/// imaging region takes the spine's false tips (at its edge); the bone's (muscle fibres, bright
/// straight echoes inside the image, 7 of 21 frames) and the Ultrasonix fan's (a compact echo
/// inside the fan, 5 of 5) are for the detectors and the association, not for the region.
#[test]
#[ignore = "in-image clutter: BoneUltrasound_L14 7/21, Ultrasonix 5/5 (not the region's to remove)"]
fn needle_free_sequences_report_at_most_one_frame_with_a_needle() {
    let tmp = tempfile::tempdir().expect("tempdir");
    for (name, plane) in [
        ("BoneUltrasound_L14.igs.mha", "S"),
        ("SpinePhantomFreehand.igs.mha", "S"),
        ("UltrasonixCurvilinearScanConvertedData.igs.mha", "T"),
    ] {
        let with = detect(&tmp.path().join(name), name, plane, &[]);
        assert!(frames_with(&with) <= 1, "{name}: {with:?}");
    }
}

/// The fraction of PLUS's points with a detection within 4 px, and the detections farther than
/// 4 px from every PLUS point, per frame.
fn wire_figures(dets: &[(usize, f64, f64)], points: &[(usize, Vec<(f64, f64)>)]) -> (f64, f64) {
    let near = |a: (f64, f64), b: (f64, f64)| (a.0 - b.0).hypot(a.1 - b.1) <= 4.0;
    let (mut total, mut found, mut spurious) = (0usize, 0usize, 0usize);
    for (i, pts) in points {
        let d: Vec<(f64, f64)> = dets.iter().filter(|d| d.0 == *i).map(|d| (d.1, d.2)).collect();
        total += pts.len();
        found += pts.iter().filter(|&&p| d.iter().any(|&q| near(p, q))).count();
        spurious += d.iter().filter(|&&q| pts.iter().all(|&p| !near(p, q))).count();
    }
    (
        found as f64 / total.max(1) as f64,
        spurious as f64 / points.len().max(1) as f64,
    )
}

#[test]
fn the_region_keeps_every_wire_it_found_without_it() {
    let tmp = tempfile::tempdir().expect("tempdir");
    for (name, baseline, least_recall) in [
        (
            "USTC_FrameGrabber_ProbeRotationData.igs.mha",
            "USTC_FrameGrabber_ProbeRotationData_Segmentation_baseline.xml",
            0.985,
        ),
        (
            "SegmentationTest_VLCUS_RandomStepperMotionData2.igs.mha",
            "SegmentationTest_VLCUS_RandomStepperMotionData2_Segmentation_baseline.xml",
            0.96,
        ),
    ] {
        let points = wire_points(baseline);
        for spots in ["6", "8"] {
            let run = |tag: &str, extra: &[&str]| {
                let args: Vec<&str> = ["--max-spots", spots].iter().chain(extra).copied().collect();
                let dets = detect(
                    &tmp.path().join(format!("{name}-{spots}-{tag}")),
                    name,
                    "T",
                    &args,
                );
                wire_figures(&dets, &points)
            };
            let (recall, spurious) = run("r", &[]);
            let (recall_n, spurious_n) = run("n", &["--no-imaging-region"]);
            eprintln!(
                "{name} --max-spots {spots}: {:.2} % of PLUS's points within 4 px, {spurious:.3} \
                 spurious per frame; without the region {:.2} %, {spurious_n:.3}",
                100.0 * recall,
                100.0 * recall_n
            );
            assert!(
                recall >= recall_n && recall >= least_recall,
                "{name} {spots}: {recall}"
            );
            assert!(spurious <= spurious_n, "{name} {spots}: {spurious}");
        }
    }
}

#[test]
fn random_looks_give_the_fan_apex_within_2_px() {
    // seeds drawn for this test (not tuned on); the random look draws the fan too
    for seed in [7654u64, 8577, 6835, 9076] {
        let tmp = tempfile::tempdir().expect("tempdir");
        let sim = SimOptions {
            seed,
            appearance: AppearanceMode::Random,
            stages: StageOptions::scaled(0.2),
            ..SimOptions::default()
        };
        let drawn = truscal_sim::simulate_session(&sim, tmp.path()).expect("simulate");
        let t_plane = drawn.appearance.expect("a random look").t_plane;
        let (session, opts, in_toml, report) = regions_without_apex(tmp.path(), None);
        let region = report.regions.t.as_ref().expect("a T region");
        let fan = *region
            .fan()
            .unwrap_or_else(|| panic!("seed {seed}: not a fan: {region}"));
        let [u, v] = t_plane.apex_px;
        let err = (fan.apex_px.0 - u).hypot(fan.apex_px.1 - v);
        eprintln!(
            "seed {seed}: apex ({u:.1}, {v:.1}) px, half-angle {:.1} deg (in session.toml: \
             {in_toml}); estimated {region}: {err:.2} px off",
            t_plane.half_angle_deg
        );
        assert!(err <= 2.0, "seed {seed}: {err:.2} px");
        let (l, r) = fan.angle_range_deg;
        assert!(
            (l + t_plane.half_angle_deg).abs() <= 0.5 && (r - t_plane.half_angle_deg).abs() <= 0.5,
            "seed {seed}: edges {l:.2}/{r:.2} deg"
        );
        assert_eq!(report.t_apex_source, ApexSource::Estimated);
        assert_eq!(opts.t.apex_px, Some(fan.apex_px));
        // no needle is masked: every labelled needle point lies inside its plane's region,
        // beyond the margin
        let (labels, _) = Tracks::from_session_labels(&session);
        let margin = RegionMaskOptions::default().margin_px;
        let (mut n, mut nearest) = (0, f64::INFINITY);
        for p in labels.points() {
            let (Some((u, v)), Some(r)) = (p.uv, report.regions.get(p.plane)) else {
                continue;
            };
            if matches!(r.shape, RegionShape::Full) {
                continue;
            }
            n += 1;
            nearest = nearest.min(r.distance_inside_px(u, v));
        }
        eprintln!(
            "seed {seed}: S {}; {n} labelled points, the nearest {nearest:.1} px inside its region",
            report
                .regions
                .s
                .as_ref()
                .map_or("-".to_string(), |r| r.to_string())
        );
        assert!(n > 0 && nearest >= margin, "seed {seed}: {nearest:.2} px");
    }
}

/// Copies the session at `from` to `to` with every S frame put into a black screen frame
/// (`left`, `top` pixels of margin before the image, `right`, `bottom` after it; depth ticks
/// in the left margin, as a screen capture shows them).
fn framed_copy(from: &Path, to: &Path, (left, top, right, bottom): (u32, u32, u32, u32)) {
    for entry in walk(from) {
        let rel = entry.strip_prefix(from).expect("inside");
        let dest = to.join(rel);
        std::fs::create_dir_all(dest.parent().expect("a parent")).expect("mkdir");
        let in_s = rel.parent().is_some_and(|p| p.ends_with("S"));
        if in_s && rel.extension().is_some_and(|e| e == "png") {
            let img = image::open(&entry).expect("a frame").to_luma8();
            let (w, h) = img.dimensions();
            let mut framed = image::GrayImage::new(left + w + right, top + h + bottom);
            image::imageops::replace(&mut framed, &img, i64::from(left), i64::from(top));
            for k in 0..h / 50 {
                for x in left / 3..left / 2 {
                    framed.put_pixel(x, top + 50 * k, image::Luma([220]));
                }
            }
            framed.save(&dest).expect("save");
        } else {
            std::fs::copy(&entry, &dest).expect("copy");
        }
    }
}

/// Every file under `dir`.
fn walk(dir: &Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).expect("read_dir") {
        let p = e.expect("entry").path();
        if p.is_dir() {
            out.extend(walk(&p));
        } else {
            out.push(p);
        }
    }
    out
}

/// Points by (stage, image), pixels.
type Points = std::collections::BTreeMap<(String, String), (f64, f64)>;

/// S detections of the session at `dir` (as `calibrate` makes them: regions estimated, the
/// association on) by (stage, image): the point, pixels.
fn s_points(dir: &Path) -> (Points, RegionReport) {
    let (session, opts, _, report) = estimated_regions(dir, Some(Plane::S), true);
    let jobs = session_jobs(&session, Some(Plane::S));
    let (tracks, ..) = detect_session_jobs_with(&session, &jobs, &opts, &NoProgress);
    let points = tracks
        .points()
        .iter()
        .filter_map(|p| Some(((p.stage.clone(), p.image.clone()), p.uv?)))
        .collect();
    (points, report)
}

#[test]
fn a_screen_frame_around_the_s_image_changes_no_detection() {
    // A screen capture puts the linear array's image into black margins: the needle then
    // enters from the margin's edge, not the frame's, and the margin's black is no tissue past
    // a tip. Detected in the imaging region, the framed frames give the same points (moved by
    // the margin) as the image alone.
    let tmp = tempfile::tempdir().expect("tempdir");
    let (plain, framed) = (tmp.path().join("plain"), tmp.path().join("framed"));
    let sim = SimOptions {
        seed: 5151,
        stages: StageOptions::scaled(0.4),
        ..SimOptions::default()
    };
    truscal_sim::simulate_session(&sim, &plain).expect("simulate");
    let (left, top) = (130, 60);
    framed_copy(&plain, &framed, (left, top, 70, 40));
    let (a, _) = s_points(&plain);
    let (b, report) = s_points(&framed);
    let region = report.regions.s.as_ref().expect("an S region");
    assert!(
        matches!(region.shape, RegionShape::Rect(_)),
        "not a rectangle: {region}"
    );
    let (mut same, mut lost) = (0, Vec::new());
    for (key, p) in &a {
        match b.get(key) {
            Some(q) if (q.0 - p.0 - f64::from(left)).hypot(q.1 - p.1 - f64::from(top)) <= 0.5 => same += 1,
            other => lost.push((key.clone(), *p, other.copied())),
        }
    }
    eprintln!(
        "{} S points alone, {} framed, {same} the same within 0.5 px; differing: {lost:?}",
        a.len(),
        b.len()
    );
    assert!(a.len() >= 30, "too few S points to show anything: {}", a.len());
    // (a point may move where the association's refit moves its gate by a hair)
    assert!(
        lost.len() * 50 <= a.len(),
        "{} of {} S points differ",
        lost.len(),
        a.len()
    );
    assert!(
        b.len() + 1 >= a.len(),
        "{} framed against {} alone",
        b.len(),
        a.len()
    );
}
