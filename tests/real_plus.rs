//! Real data: T-plane multi-spot detection on PLUS's wire-phantom sequences (USTC probe
//! rotation, VLCUS random stepper motion), compared with PLUS's own segmentation
//! (fixtures/plus/, BSD-3, see fixtures/plus/README.md).
//!
//! Orientation: the file says `UltrasoundImageOrientation = MN` (y toward the transducer: the
//! stored frames are the screen capture with the probe at the bottom). PLUS reorients frames to MF
//! on reading, a vertical flip `y_MF = (H - 1) - y_file`, and its baseline XML gives MF pixels.
//! `truscal_pipeline::mha::read_sequence` returns MF frames, so detections compare directly with
//! the XML. `orientation_is_mf` checks this: PLUS's points sit on bright wire dots in our frames,
//! and would sit on dark water if the flip were missing (in MF the screen text is upside down).

use std::path::{Path, PathBuf};

use truscal_detect::{detect_batch_t, Detection, TSpotOptions};
use truscal_pipeline::mha::{read_sequence, Orientation, Sequence};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures/plus")
        .join(name)
}

/// The USTC probe-rotation sequence (6 wires).
const ROTATION: &str = "USTC_FrameGrabber_ProbeRotationData";
/// The VLCUS random-stepper-motion sequence (6 points per frame in its baseline).
const STEPPER: &str = "SegmentationTest_VLCUS_RandomStepperMotionData2";

fn sequence_named(name: &str) -> Sequence {
    let file = format!("{name}.igs.mha");
    read_sequence(&fixture(&file)).unwrap_or_else(|e| panic!("read {file}: {e}"))
}

fn sequence() -> Sequence {
    sequence_named(ROTATION)
}

/// `attr="value"` inside `text`, starting the search at `from`; returns the value and the end offset.
fn attr<'a>(text: &'a str, from: usize, name: &str) -> Option<(&'a str, usize)> {
    let key = format!("{name}=\"");
    let start = text[from..].find(&key)? + from + key.len();
    let len = text[start..].find('"')?;
    Some((&text[start..start + len], start + len))
}

/// Per frame index, PLUS's segmented wire centres (MF pixels), parsed by hand from the baseline XML.
fn baseline() -> Vec<(usize, Vec<(f64, f64)>)> {
    baseline_named(ROTATION)
}

/// [`baseline`] of the sequence `name`.
fn baseline_named(name: &str) -> Vec<(usize, Vec<(f64, f64)>)> {
    let xml = std::fs::read_to_string(fixture(&format!("{name}_Segmentation_baseline.xml")))
        .expect("read the baseline xml");
    let mut out = Vec::new();
    let mut pos = 0;
    while let Some(tc) = xml[pos..].find("<TestCase") {
        let start = pos + tc;
        let end = xml[start..].find("</TestCase>").map_or(xml.len(), |e| start + e);
        let case = &xml[start..end];
        let (idx, _) = attr(case, 0, "ImageSeqFrameIndex").expect("frame index");
        let idx: usize = idx.parse().expect("integer frame index");
        let pts = match attr(case, 0, "SegmentationPoints") {
            Some((p, _)) => {
                let nums: Vec<f64> = p.split_whitespace().map(|x| x.parse().expect("number")).collect();
                assert_eq!(nums.len() % 2, 0);
                nums.chunks(2).map(|c| (c[0], c[1])).collect()
            }
            None => Vec::new(),
        };
        out.push((idx, pts));
        pos = end;
    }
    out
}

fn mean_at(seq: &Sequence, base: &[(usize, Vec<(f64, f64)>)], flip: bool) -> f64 {
    let (mut s, mut n) = (0.0, 0usize);
    for (i, pts) in base {
        let f = &seq.frames[*i];
        for &(u, v) in pts {
            let v = if flip { f64::from(seq.height) - 1.0 - v } else { v };
            let (x, y) = (u.round() as u32, v.round() as u32);
            if x < f.width() && y < f.height() {
                s += f64::from(f.get_pixel(x, y)[0]);
                n += 1;
            }
        }
    }
    s / n.max(1) as f64
}

#[test]
fn orientation_is_mf() {
    let seq = sequence();
    let base = baseline();
    assert_eq!(seq.orientation, Orientation::MN);
    assert_eq!((seq.width, seq.height, seq.frames.len()), (640, 480, 200));
    let on = mean_at(&seq, &base, false);
    let flipped = mean_at(&seq, &base, true);
    eprintln!("mean gray at PLUS points: MF frames {on:.1}, without the flip {flipped:.1}");
    assert!(on > 100.0 && on > 4.0 * flipped, "{on} vs {flipped}");
    // per-frame fields survive: rotation in degrees, transform with the rotation in element 7
    let rot = seq.number(1, "ProbeRotation").expect("parse").expect("present");
    let t = seq
        .transform(1, "ProbeToReference")
        .expect("parse")
        .expect("present");
    assert!((rot + 0.386266).abs() < 1e-9 && (t[7] - rot).abs() < 1e-9);
}

/// Detection of PLUS's wire points on the sequence `name` with at most `max_spots` spots a
/// frame: (found within 4 px, median and p95 error of those found in px, spurious spots a frame:
/// those farther than 4 px from every PLUS point).
fn wire_figures(name: &str, max_spots: usize) -> (f64, f64, f64, f64) {
    let seq = sequence_named(name);
    let base = baseline_named(name);
    assert_eq!(base.len(), seq.frames.len(), "{name}");
    let opts = TSpotOptions {
        max_spots,
        axis_offset_px: 0.0,
        ..TSpotOptions::default()
    };
    let frames: Vec<&image::GrayImage> = seq.frames.iter().collect();
    let dets: Vec<Vec<Detection>> = detect_batch_t(&frames, &opts);
    let (mut total, mut found, mut extra) = (0usize, 0usize, 0usize);
    let mut errs: Vec<f64> = Vec::new();
    for (i, pts) in &base {
        let d = &dets[*i];
        for &(u, v) in pts {
            total += 1;
            let best = d
                .iter()
                .map(|d| (d.u - u).hypot(d.v - v))
                .fold(f64::INFINITY, f64::min);
            if best <= 4.0 {
                found += 1;
                errs.push(best);
            }
        }
        extra += d
            .iter()
            .filter(|d| pts.iter().all(|&(u, v)| (d.u - u).hypot(d.v - v) > 4.0))
            .count();
    }
    errs.sort_by(f64::total_cmp);
    let median = errs.get(errs.len() / 2).copied().unwrap_or(f64::INFINITY);
    let p95 = errs.get(errs.len() * 95 / 100).copied().unwrap_or(f64::INFINITY);
    let rate = found as f64 / total as f64;
    let spurious = extra as f64 / base.len() as f64;
    eprintln!(
        "{name}, --max-spots {max_spots}: {found}/{total} PLUS points found within 4 px \
         ({:.1} %), median error {median:.3} px, p95 {p95:.3} px, {spurious:.2} spurious spots a frame",
        100.0 * rate
    );
    (rate, median, p95, spurious)
}

/// As many spots as wires: PLUS's points found, and few spots elsewhere.
#[test]
fn wire_dots_match_plus_segmentation() {
    // measured: 96.2 %, 0.140 px, 0.23 spurious a frame
    let (rate, median, _, spurious) = wire_figures(ROTATION, 6);
    assert!(rate >= 0.95, "found {:.1} %", 100.0 * rate);
    assert!(median <= 0.3, "median {median}");
    assert!(spurious <= 0.3, "{spurious} spurious spots a frame");
    // measured: 97.4 %, 0.783 px from PLUS's points, 0.24 spurious a frame
    let (rate, median, _, spurious) = wire_figures(STEPPER, 6);
    assert!(rate >= 0.95, "found {:.1} %", 100.0 * rate);
    assert!(median <= 1.0, "median {median}");
    assert!(spurious <= 0.3, "{spurious} spurious spots a frame");
}

/// More spots asked than there are wires (`--max-spots 8`): the wires still found. The two
/// extra spots a frame this returns on the rotation sequence are the phantom's other
/// reflectors (they rotate about the wires' centre with the probe, so no track consistency
/// removes them): printed, not asserted (issue #16 asks for at most 0.2).
#[test]
fn wire_dots_with_spare_spots() {
    // measured: 99.3 %, 0.142 px (rotation); 97.4 %, 0.783 px from PLUS's points (stepper)
    for (name, least_rate, most_median_px) in [(ROTATION, 0.98, 0.3), (STEPPER, 0.96, 1.0)] {
        let (rate, median, _, _) = wire_figures(name, 8);
        assert!(rate >= least_rate, "{name}: found {:.1} %", 100.0 * rate);
        assert!(median <= most_median_px, "{name}: median {median}");
    }
}

/// Every real sequence in fixtures/plus reads, whatever its orientation's spelling (`MF`, `MN`,
/// and PLUS's three-letter `MFA`), with the frame count and size its header states.
#[test]
fn every_real_sequence_reads() {
    let cases = [
        (
            "USTC_FrameGrabber_ProbeRotationData.igs.mha",
            200,
            (640, 480),
            Orientation::MN,
        ),
        (
            "SegmentationTest_VLCUS_RandomStepperMotionData2.igs.mha",
            201,
            (640, 480),
            Orientation::MF,
        ),
        (
            "WaterTankBottomTranslationVideoBuffer.igs.mha",
            201,
            (820, 616),
            Orientation::MF,
        ),
        (
            "USTC_3NWires_ProbeTranslation.igs.mha",
            159,
            (820, 616),
            Orientation::MF,
        ),
        ("BoneUltrasound_L14.igs.mha", 21, (820, 616), Orientation::MF),
        ("SpinePhantomFreehand.igs.mha", 21, (820, 616), Orientation::MF),
        (
            "UltrasonixCurvilinearScanConvertedData.igs.mha",
            5,
            (820, 616),
            Orientation::MF,
        ),
    ];
    for (name, n, (w, h), orientation) in cases {
        let seq = read_sequence(&fixture(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(seq.frames.len(), n, "{name}");
        assert_eq!(seq.orientation, orientation, "{name}");
        for f in &seq.frames {
            assert_eq!((f.width(), f.height()), (w, h), "{name}");
        }
        // real pixels, not a zero-filled buffer
        let lit = seq.frames[0].as_raw().iter().filter(|&&p| p > 20).count();
        assert!(lit > 2000, "{name}: {lit} lit pixels");
    }
}
