//! The OpenCV reference detectors (feature `opencv`) find rendered needles within a loose
//! tolerance, and ours are at least as accurate on the same frames (median pixel error against
//! the renderer's true axis pixel).
//!
//! Run: `cargo test --features opencv --test opencv_reference` (needs libopencv-dev, clang,
//! libclang-dev).
#![cfg(feature = "opencv")]

use nalgebra::Vector3;
use truscal_detect::opencv_ref::{cv_s_tip, cv_t_spots, CvSTipOptions, CvScratch, CvTSpotOptions};
use truscal_detect::{detect_s_tip, detect_t_spots, SScratch, STipOptions, TScratch, TSpotOptions};
use truscal_sim::{
    render_s_frame, render_t_frame, ConvexPlane, FrameSpec, LinearPlane, PlaneNeedle, RenderOptions,
    RenderedFrame,
};

const NEEDLE_DIAMETER_MM: f64 = 1.27;

fn median(mut v: Vec<f64>) -> f64 {
    assert!(!v.is_empty());
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// Pixel distance of a detection from the label; a miss counts as `miss_px`.
fn error_px(det: Option<(f64, f64)>, label: [f64; 2], miss_px: f64) -> f64 {
    det.map_or(miss_px, |(u, v)| (u - label[0]).hypot(v - label[1]))
}

/// S frames: needle tips at a few places and tilts (degrees, toward +v).
fn s_frames(plane: &LinearPlane) -> Vec<RenderedFrame> {
    let cases = [
        ([420.0, 300.0], 0.0),
        ([600.5, 180.25], 6.0),
        ([300.0, 450.0], -7.0),
        ([520.0, 380.0], 3.0),
        ([680.0, 250.0], -4.0),
        ([380.0, 200.0], 9.0),
    ];
    cases
        .iter()
        .enumerate()
        .map(|(i, &(tip, tilt_deg))| {
            let a: f64 = f64::to_radians(tilt_deg);
            let n = PlaneNeedle::from_pixel(
                tip,
                0.0,
                Vector3::new(a.cos(), a.sin(), 0.0),
                plane.spacing_mm,
                NEEDLE_DIAMETER_MM,
            );
            render_s_frame(
                plane,
                &RenderOptions::default(),
                &FrameSpec::with_needle(Some(n)),
                1000 + i as u64,
            )
        })
        .collect()
}

/// T frames: the needle crossing the plane at a few places, roughly along the elevation axis.
fn t_frames(plane: &ConvexPlane) -> Vec<RenderedFrame> {
    let cases = [
        ([320.0, 200.0], Vector3::new(0.0, 0.0, 1.0)),
        ([200.0, 150.0], Vector3::new(0.2, -0.1, 1.0)),
        ([450.0, 330.0], Vector3::new(-0.15, 0.2, 1.0)),
        ([300.0, 280.0], Vector3::new(0.1, 0.1, 1.0)),
        ([380.0, 120.0], Vector3::new(-0.1, 0.0, 1.0)),
        ([250.0, 380.0], Vector3::new(0.0, -0.15, 1.0)),
    ];
    cases
        .iter()
        .enumerate()
        .map(|(i, &(tip, d))| {
            let n = PlaneNeedle::from_pixel(tip, 0.0, d, plane.spacing_mm, NEEDLE_DIAMETER_MM);
            render_t_frame(
                plane,
                &RenderOptions::default(),
                &FrameSpec::with_needle(Some(n)),
                2000 + i as u64,
            )
        })
        .collect()
}

#[test]
fn s_reference_finds_the_tip_and_ours_is_at_least_as_accurate() {
    let plane = LinearPlane::default();
    let frames = s_frames(&plane);
    let axis_offset_px = 0.5 * NEEDLE_DIAMETER_MM / plane.spacing_mm[1];
    let cv_opts = CvSTipOptions {
        axis_offset_px,
        ..CvSTipOptions::default()
    };
    let our_opts = STipOptions {
        axis_offset_px,
        ..STipOptions::default()
    };
    let (mut cs, mut os) = (CvScratch::default(), SScratch::default());
    let (mut cv_err, mut our_err) = (Vec::new(), Vec::new());
    for f in &frames {
        let label = f.axis_px.expect("the rendered needle is in plane");
        let cv = cv_s_tip(&f.image, &cv_opts, &mut cs).expect("OpenCV runs");
        let ours = detect_s_tip(&f.image, &our_opts, &mut os);
        cv_err.push(error_px(cv.map(|d| (d.u, d.v)), label, 1e3));
        our_err.push(error_px(ours.map(|d| (d.u, d.v)), label, 1e3));
    }
    let (cv_med, our_med) = (median(cv_err.clone()), median(our_err.clone()));
    eprintln!(
        "S errors px: opencv {cv_err:.2?} (median {cv_med:.2}), ours {our_err:.2?} (median {our_med:.2})"
    );
    // Loose: the reference has integer-pixel segment ends and a threshold-dependent end point.
    assert!(
        cv_med < 10.0,
        "OpenCV reference median S tip error {cv_med:.2} px"
    );
    assert!(
        cv_err.iter().filter(|&&e| e < 20.0).count() >= frames.len() - 1,
        "OpenCV reference misses: {cv_err:.2?}"
    );
    assert!(
        our_med <= cv_med,
        "ours {our_med:.2} px is worse than the OpenCV reference {cv_med:.2} px"
    );
}

#[test]
fn t_reference_finds_the_spot_and_ours_is_at_least_as_accurate() {
    let plane = ConvexPlane::default();
    let frames = t_frames(&plane);
    let axis_offset_px = 0.5 * NEEDLE_DIAMETER_MM / (0.5 * (plane.spacing_mm[0] + plane.spacing_mm[1]));
    let apex = (plane.apex_px[0], plane.apex_px[1]);
    let cv_opts = CvTSpotOptions {
        axis_offset_px,
        apex_px: Some(apex),
        ..CvTSpotOptions::default()
    };
    let our_opts = TSpotOptions {
        axis_offset_px,
        apex_px: Some(apex),
        ..TSpotOptions::default()
    };
    let (mut cs, mut ts) = (CvScratch::default(), TScratch::default());
    let (mut cv_err, mut our_err) = (Vec::new(), Vec::new());
    for f in &frames {
        let label = f.axis_px.expect("the rendered needle crosses the plane");
        let cv = cv_t_spots(&f.image, &cv_opts, &mut cs).expect("OpenCV runs");
        let ours = detect_t_spots(&f.image, &our_opts, &mut ts);
        cv_err.push(error_px(cv.first().map(|d| (d.u, d.v)), label, 1e3));
        our_err.push(error_px(ours.first().map(|d| (d.u, d.v)), label, 1e3));
    }
    let (cv_med, our_med) = (median(cv_err.clone()), median(our_err.clone()));
    eprintln!(
        "T errors px: opencv {cv_err:.2?} (median {cv_med:.2}), ours {our_err:.2?} (median {our_med:.2})"
    );
    assert!(
        cv_med < 6.0,
        "OpenCV reference median T spot error {cv_med:.2} px"
    );
    assert!(
        cv_err.iter().filter(|&&e| e < 12.0).count() >= frames.len() - 1,
        "OpenCV reference misses: {cv_err:.2?}"
    );
    assert!(
        our_med <= cv_med,
        "ours {our_med:.2} px is worse than the OpenCV reference {cv_med:.2} px"
    );
}
