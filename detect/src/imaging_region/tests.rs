//! Tests of the imaging region estimate on synthetic frames of known geometry.

use image::GrayImage;

use super::*;
use crate::test_rng::Rng;

/// A synthetic fan: the true geometry, in the estimate's conventions.
#[derive(Debug, Clone, Copy)]
struct TrueFan {
    w: u32,
    h: u32,
    fan: Fan,
}

/// Whether the pixel centre `(u, v)` lies in `f` (hard edges, as a scan converter draws them).
fn in_fan(f: &Fan, u: f64, v: f64) -> bool {
    f.distance_inside_px(u, v) >= 0.0
}

/// Speckle-like gray level: Rayleigh amplitude (now and then near black), 1..255.
fn speckle(rng: &mut Rng) -> u8 {
    let x = (-(1.0 - rng.next()).ln()).sqrt() * 80.0;
    x.clamp(1.0, 255.0) as u8
}

/// `n` frames of `shape` (pixel centres inside get speckle, the rest `bg`), with a static
/// "screen text" block in the bottom-left corner when `text` is set.
fn render(
    w: u32,
    h: u32,
    n: usize,
    bg: u8,
    text: bool,
    seed: u64,
    inside: impl Fn(f64, f64) -> bool,
) -> Vec<GrayImage> {
    let mut rng = Rng(seed | 1);
    (0..n)
        .map(|_| {
            GrayImage::from_fn(w, h, |u, v| {
                let t = text && (4..70).contains(&u) && v + 14 >= h && v + 4 < h && (u / 3 + v) % 3 != 0;
                if t {
                    image::Luma([230])
                } else if inside(f64::from(u), f64::from(v)) {
                    image::Luma([speckle(&mut rng).max(bg.saturating_add(1))])
                } else {
                    image::Luma([bg])
                }
            })
        })
        .collect()
}

/// Length of the part of the segment from `a` along the unit `d`, radii `r0..r1`, inside the
/// `w x h` frame, pixels (sampled every half pixel).
fn visible_length(a: (f64, f64), d: (f64, f64), r0: f64, r1: f64, w: u32, h: u32) -> f64 {
    let n = ((r1 - r0) / 0.5).max(0.0) as usize;
    (0..n)
        .filter(|&k| {
            let r = r0 + 0.5 * k as f64;
            let (u, v) = (a.0 + r * d.0, a.1 + r * d.1);
            u >= 0.0 && v >= 0.0 && u <= f64::from(w) - 1.0 && v <= f64::from(h) - 1.0
        })
        .count() as f64
        * 0.5
}

/// Angle (degrees) of the part of the arc of radius `r` about `a` between `t0..t1` (degrees)
/// inside the frame, sampled every 0.25 degree.
fn visible_arc_deg(a: (f64, f64), r: f64, t0: f64, t1: f64, w: u32, h: u32) -> f64 {
    let n = ((t1 - t0) / 0.25) as usize;
    (0..n)
        .filter(|&k| {
            let t = (t0 + 0.25 * k as f64).to_radians();
            let (u, v) = (a.0 + r * t.sin(), a.1 + r * t.cos());
            u >= 2.0 && v >= 2.0 && u <= f64::from(w) - 3.0 && v <= f64::from(h) - 3.0
        })
        .count() as f64
        * 0.25
}

/// A random fan in a frame of 480-820 x 400-616 pixels: apex above the frame (half of them) or
/// inside it, half-angles 30-75 degrees drawn apart for each side, radii such that both edges
/// show over at least 80 pixels.
fn random_fan(rng: &mut Rng) -> TrueFan {
    loop {
        let w = 480 + (rng.next() * 340.0) as u32;
        let h = 400 + (rng.next() * 216.0) as u32;
        let (wf, hf) = (f64::from(w), f64::from(h));
        let above = rng.next() < 0.5;
        let apex = (
            wf * (0.35 + 0.3 * rng.next()),
            if above {
                -20.0 - 130.0 * rng.next()
            } else {
                10.0 + 0.3 * hf * rng.next()
            },
        );
        let left = -(30.0 + 45.0 * rng.next());
        let right = 30.0 + 45.0 * rng.next();
        let inner = if above {
            // sometimes the inner arc reaches into the frame
            -apex.1 + (rng.next() * 60.0 - 20.0)
        } else if rng.next() < 0.5 {
            0.0
        } else {
            15.0 + 50.0 * rng.next()
        };
        let inner = inner.max(0.0);
        let outer = (hf - apex.1) * (0.7 + 0.6 * rng.next());
        let fan = Fan {
            apex_px: apex,
            inner_radius_px: inner,
            outer_radius_px: outer,
            angle_range_deg: (left, right),
        };
        let ok = [left, right].iter().all(|t: &f64| {
            let d = (t.to_radians().sin(), t.to_radians().cos());
            visible_length(apex, d, inner, outer, w, h) >= 80.0
        });
        if ok && outer > inner + 100.0 {
            return TrueFan { w, h, fan };
        }
    }
}

/// Errors of `est` against `truth` where the truth is observable: apex (px), left and right
/// angle (deg), inner and outer radius (px, `None` where the arc shows over less than 15 degrees).
fn errors(t: &TrueFan, est: &Fan) -> (f64, f64, f64, Option<f64>, Option<f64>) {
    let f = &t.fan;
    let apex = (est.apex_px.0 - f.apex_px.0).hypot(est.apex_px.1 - f.apex_px.1);
    let (l, r) = f.angle_range_deg;
    let seen = |radius: f64| visible_arc_deg(f.apex_px, radius, l + 1.0, r - 1.0, t.w, t.h) >= 15.0;
    let inner = (f.inner_radius_px > 2.0 && seen(f.inner_radius_px))
        .then(|| (est.inner_radius_px - f.inner_radius_px).abs());
    let outer = seen(f.outer_radius_px).then(|| (est.outer_radius_px - f.outer_radius_px).abs());
    (
        apex,
        (est.angle_range_deg.0 - l).abs(),
        (est.angle_range_deg.1 - r).abs(),
        inner,
        outer,
    )
}

/// On 50 random fans (4 frames each or, one in five, a single frame; some with a screen-text block), the apex is within 2 px,
/// each edge angle within 0.5 degree and every arc that shows within 2 px of the truth; prints
/// the error figures.
#[test]
fn random_fans_are_recovered() {
    let mut rng = Rng(0x5eed_f00d);
    let (mut apex, mut angle, mut radius) = (Vec::new(), Vec::new(), Vec::new());
    for case in 0..50 {
        let t = random_fan(&mut rng);
        // (every fifth a single frame, its dark speckle not filled by other frames)
        let n = if case % 5 == 4 { 1 } else { 4 };
        let frames = render(t.w, t.h, n, 0, case % 3 == 0, 1000 + case, |u, v| {
            in_fan(&t.fan, u, v)
        });
        let refs: Vec<&GrayImage> = frames.iter().collect();
        let est = estimate_imaging_region(&refs, &RegionOptions::default());
        let Some(f) = est.fan() else {
            panic!("case {case}: {t:?}: not a fan: {}", est.fit.note)
        };
        let (a, l, r, i, o) = errors(&t, f);
        assert!(a <= 2.0, "case {case}: apex off by {a:.2} px: {t:?} -> {f:?}");
        assert!(
            l <= 0.5 && r <= 0.5,
            "case {case}: angles off by {l:.2}/{r:.2} deg: {t:?} -> {f:?}"
        );
        for e in [i, o].into_iter().flatten() {
            assert!(e <= 2.0, "case {case}: a radius off by {e:.2} px: {t:?} -> {f:?}");
            radius.push(e);
        }
        apex.push(a);
        angle.extend([l, r]);
    }
    let stats = |x: &mut Vec<f64>| {
        x.sort_by(f64::total_cmp);
        (
            x[x.len() / 2],
            x[(x.len() * 95 / 100).min(x.len() - 1)],
            x[x.len() - 1],
        )
    };
    let (a, g, r) = (stats(&mut apex), stats(&mut angle), stats(&mut radius));
    eprintln!(
        "50 random fans: apex error median {:.3} / p95 {:.3} / max {:.3} px; edge angle error median {:.3} / p95 {:.3} / max {:.3} deg; radius error ({} arcs) median {:.3} / p95 {:.3} / max {:.3} px",
        a.0, a.1, a.2, g.0, g.1, g.2, radius.len(), r.0, r.1, r.2
    );
}

fn estimate(frames: &[GrayImage]) -> ImagingRegion {
    let refs: Vec<&GrayImage> = frames.iter().collect();
    estimate_imaging_region(&refs, &RegionOptions::default())
}

/// The fan of the simulator's T plane (apex above the frame, inner arc just inside the top,
/// outer arc beyond the frame, edges cut by the frame's sides).
fn sim_like_fan() -> Fan {
    Fan {
        apex_px: (320.0, -80.0),
        inner_radius_px: 83.3,
        outer_radius_px: 700.0,
        angle_range_deg: (-65.0, 65.0),
    }
}

#[test]
fn a_fan_cut_by_the_frame_keeps_its_apex_and_says_what_it_saw() {
    let truth = sim_like_fan();
    let est = estimate(&render(640, 480, 3, 0, false, 7, |u, v| in_fan(&truth, u, v)));
    let f = est.fan().unwrap_or_else(|| panic!("not a fan: {}", est.fit.note));
    assert!(
        (f.apex_px.0 - 320.0).abs() < 1.0 && (f.apex_px.1 + 80.0).abs() < 1.0,
        "{f:?}"
    );
    assert!((f.inner_radius_px - 83.3).abs() < 1.0, "{f:?}");
    assert!(est.fit.left_edge.is_some() && est.fit.right_edge.is_some() && est.fit.inner_arc.is_some());
    // the outer arc lies beyond the frame: not seen; the radius is the data's farthest
    assert!(est.fit.outer_arc.is_none(), "{:?}", est.fit);
    let corner = 320.0f64.hypot(479.0 + 80.0);
    assert!((f.outer_radius_px - corner).abs() < 2.0, "{f:?}");
    assert_eq!(est.viewport, None);
    assert!(est.fit.outside_fraction < 1e-3);
}

#[test]
fn a_fan_with_its_apex_in_the_frame_and_no_inner_arc_starts_at_the_apex() {
    let truth = Fan {
        apex_px: (300.5, 60.0),
        inner_radius_px: 0.0,
        outer_radius_px: 380.0,
        angle_range_deg: (-50.0, 40.0),
    };
    let est = estimate(&render(640, 480, 2, 0, false, 8, |u, v| in_fan(&truth, u, v)));
    let f = est.fan().unwrap_or_else(|| panic!("not a fan: {}", est.fit.note));
    let apex_err = (f.apex_px.0 - 300.5).hypot(f.apex_px.1 - 60.0);
    assert!(apex_err < 1.0, "{f:?}");
    assert!(f.inner_radius_px < 2.0, "{f:?}");
    assert!((f.outer_radius_px - 380.0).abs() < 1.0, "{f:?}");
    assert!((f.angle_range_deg.0 + 50.0).abs() < 0.5 && (f.angle_range_deg.1 - 40.0).abs() < 0.5);
}

#[test]
fn a_fan_cut_by_a_display_viewport_is_a_fan_shown_in_that_viewport() {
    let truth = Fan {
        apex_px: (300.0, 90.0),
        inner_radius_px: 50.0,
        outer_radius_px: 320.0,
        angle_range_deg: (-78.0, 78.0),
    };
    let view = Rect {
        x0: 60.0,
        y0: 0.0,
        x1: 540.0,
        y1: 479.0,
    };
    let est = estimate(&render(640, 480, 3, 0, true, 9, |u, v| {
        in_fan(&truth, u, v) && view.distance_inside_px(u, v) >= 0.0
    }));
    let f = est.fan().unwrap_or_else(|| panic!("not a fan: {}", est.fit.note));
    assert!((f.apex_px.0 - 300.0).hypot(f.apex_px.1 - 90.0) < 1.0, "{f:?}");
    assert!((f.inner_radius_px - 50.0).abs() < 1.0 && (f.outer_radius_px - 320.0).abs() < 1.0);
    let v = est.viewport.expect("a viewport");
    assert!((v.x0 - 60.0).abs() < 0.6 && (v.x1 - 540.0).abs() < 0.6, "{v:?}");
    // the region ends at the viewport
    assert!(est.contains(61.0, 300.0) && !est.contains(58.0, 300.0));
}

#[test]
fn a_linear_image_within_margins_is_a_rectangle_with_vertical_beams() {
    let inside = |u: f64, v: f64| (186.0..=631.0).contains(&u) && (12.0..=600.0).contains(&v);
    let est = estimate(&render(820, 616, 3, 0, true, 10, inside));
    let RegionShape::Rect(r) = est.shape else {
        panic!("not a rectangle: {:?} {}", est.shape, est.fit.note)
    };
    assert_eq!((r.x0, r.x1, r.y0, r.y1), (186.0, 631.0, 12.0, 600.0));
    assert!(est.fit.note.contains("not a fan"), "{}", est.fit.note);
    assert_eq!(est.beam_direction(300.0, 300.0), (0.0, 1.0));
    assert!(est.contains(186.0, 12.0) && !est.contains(185.0, 300.0) && !est.contains(300.0, 601.0));
    assert_eq!(est.to_string(), "image region x 186-631, y 12-600");
}

#[test]
fn degenerate_inputs_give_the_whole_frame_and_say_why() {
    // no frames
    let none = estimate_imaging_region(&[], &RegionOptions::default());
    assert_eq!(none.shape, RegionShape::Full);
    assert_eq!(none.fit.note, "no frames");
    // all black
    let black = estimate(&[GrayImage::new(64, 48), GrayImage::new(64, 48)]);
    assert_eq!(black.shape, RegionShape::Full);
    assert!(black.fit.note.contains("no echo data"), "{}", black.fit.note);
    // noise over the whole frame: no margin
    let mut rng = Rng(99);
    let noise: Vec<GrayImage> = (0..3)
        .map(|_| GrayImage::from_fn(200, 150, |_, _| image::Luma([(rng.next() * 256.0) as u8])))
        .collect();
    let n = estimate(&noise);
    assert_eq!(n.shape, RegionShape::Full, "{}", n.fit.note);
    // speckle everywhere (the simulator's S frames): the whole frame
    let full = estimate(&render(300, 200, 2, 0, false, 11, |_, _| true));
    assert_eq!(full.shape, RegionShape::Full, "{}", full.fit.note);
    assert!(full.contains(0.0, 0.0) && full.contains(299.0, 199.0) && !full.contains(300.0, 0.0));
    // noise within black margins: a rectangle
    let boxed = estimate(&render(300, 200, 2, 0, false, 12, |u, v| {
        u > 40.0 && u < 250.0 && v > 30.0
    }));
    assert!(matches!(boxed.shape, RegionShape::Rect(_)), "{:?}", boxed.shape);
    // tiny frames and frames of another size (left out)
    for (w, h) in [(1, 1), (2, 3), (5, 1)] {
        let _ = estimate(&render(w, h, 2, 0, false, 13, |u, _| u > 0.0));
    }
    let mixed = estimate(&[
        GrayImage::new(20, 10),
        GrayImage::from_pixel(30, 10, image::Luma([90])),
    ]);
    assert_eq!(mixed.frames, 1);
    assert_eq!((mixed.width_px, mixed.height_px), (20, 10));
}

#[test]
fn the_fan_region_answers_containment_distance_and_beam_direction() {
    let fan = Fan {
        apex_px: (100.0, -50.0),
        inner_radius_px: 60.0,
        outer_radius_px: 200.0,
        angle_range_deg: (-45.0, 45.0),
    };
    let r = ImagingRegion {
        width_px: 200,
        height_px: 120,
        frames: 1,
        shape: RegionShape::Fan(fan),
        viewport: None,
        fit: RegionFit::default(),
    };
    // on the centre line: between the arcs, 40 px from the inner arc (at v = 10)
    assert!((r.distance_inside_px(100.0, 50.0) - 40.0).abs() < 1e-9);
    // above the inner arc: outside by the radial distance
    assert!((fan.distance_inside_px(100.0, 0.0) + 10.0).abs() < 1e-9);
    // beside the right edge: the perpendicular distance to it
    let t = 45f64.to_radians();
    let on_edge = (100.0 + 120.0 * t.sin(), -50.0 + 120.0 * t.cos());
    let out = (on_edge.0 + 3.0 * t.cos(), on_edge.1 - 3.0 * t.sin());
    assert!((fan.distance_inside_px(out.0, out.1) + 3.0).abs() < 1e-9);
    assert!(!r.contains(out.0, out.1) && r.contains(100.0, 50.0));
    // the frame cuts it: below the frame nothing is inside
    assert!(!r.contains(100.0, 130.0) && fan.distance_inside_px(100.0, 130.0) > 0.0);
    let (du, dv) = r.beam_direction(160.0, 10.0);
    assert!(
        ((du * du + dv * dv) - 1.0).abs() < 1e-12 && (du - dv).abs() < 1e-12,
        "45 deg: {du} {dv}"
    );
    assert_eq!(fan.beam_direction(100.0, -50.0), (0.0, 1.0));
    assert!(r.distance_inside_px(f64::NAN, 0.0).is_nan() && !r.contains(f64::NAN, 0.0));
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(64))]

    /// Any small frames, noise or blocks of it on black: no panic, finite fractions, and the
    /// answers of the region agree with each other.
    #[test]
    fn any_frames_give_a_region_without_panicking(
        w in 1u32..48,
        h in 1u32..40,
        n in 1usize..4,
        seed in 1u64..u64::MAX,
        block in proptest::prelude::any::<bool>(),
    ) {
        let frames = render(w, h, n, 0, false, seed, |u, v| {
            !block || (u > f64::from(w) / 4.0 && v > f64::from(h) / 3.0)
        });
        let r = estimate(&frames);
        proptest::prop_assert!(r.fit.data_fraction.is_finite() && r.fit.outside_fraction.is_finite());
        for (u, v) in [(0.0, 0.0), (f64::from(w) / 2.0, f64::from(h) / 2.0), (-3.0, 5.0)] {
            let d = r.distance_inside_px(u, v);
            proptest::prop_assert_eq!(r.contains(u, v), d >= 0.0);
            let (du, dv) = r.beam_direction(u, v);
            proptest::prop_assert!(((du * du + dv * dv) - 1.0).abs() < 1e-9);
        }
    }
}
