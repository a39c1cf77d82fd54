//! Frame-level rendering: the needle is where the label says, hard cases do what they claim.

use image::GrayImage;
use nalgebra::Vector3;
use truscal_sim::{
    render_s_frame, render_t_frame, ConvexPlane, Decoy, FrameSpec, LinearPlane, PlaneNeedle, RenderOptions,
    TissueMap,
};

fn mean_box(img: &GrayImage, u0: i64, u1: i64, v0: i64, v1: i64) -> f64 {
    let (mut s, mut n) = (0.0f64, 0.0f64);
    for v in v0.max(0)..=v1.min(img.height() as i64 - 1) {
        for u in u0.max(0)..=u1.min(img.width() as i64 - 1) {
            s += img.get_pixel(u as u32, v as u32).0[0] as f64;
            n += 1.0;
        }
    }
    s / n.max(1.0)
}

fn max_box(img: &GrayImage, u0: i64, u1: i64, v0: i64, v1: i64) -> (f64, i64, i64) {
    let mut best = (-1.0, 0, 0);
    for v in v0.max(0)..=v1.min(img.height() as i64 - 1) {
        for u in u0.max(0)..=u1.min(img.width() as i64 - 1) {
            let g = img.get_pixel(u as u32, v as u32).0[0] as f64;
            if g > best.0 {
                best = (g, u, v);
            }
        }
    }
    best
}

fn s_needle(tip: [f64; 2], elevation_mm: f64, tilt_deg: f64) -> PlaneNeedle {
    let a = tilt_deg.to_radians();
    PlaneNeedle::from_pixel(
        tip,
        elevation_mm,
        Vector3::new(a.cos(), a.sin(), 0.0),
        [0.1, 0.1],
        1.27,
    )
}

/// The brightest of +-2 rows at the needle wall (half a diameter above the axis), `t` pixels
/// behind the axis point `origin` (pixels) along the needle (negative: ahead of it).
fn wall_gray(img: &GrayImage, n: &PlaneNeedle, origin: [f64; 2], t: f64) -> f64 {
    let d = n.direction;
    let (u, v) = (
        origin[0] - d.x * t,
        origin[1] - 0.5 * n.diameter_mm / 0.1 - d.y * t,
    );
    let (g, _, _) = max_box(
        img,
        u.round() as i64,
        u.round() as i64,
        v.round() as i64 - 2,
        v.round() as i64 + 2,
    );
    g
}

/// Mean brightness along the needle wall (half a diameter above the axis), `from..to`
/// pixels behind the tip (negative: beyond the tip), with the brightest of +-2 rows.
fn along_wall(img: &GrayImage, n: &PlaneNeedle, from_px: f64, to_px: f64) -> f64 {
    let tip = [n.tip_mm.x / 0.1, n.tip_mm.y / 0.1];
    let mut s = 0.0;
    let mut k = 0.0;
    let mut t = from_px;
    while t <= to_px {
        s += wall_gray(img, n, tip, t);
        k += 1.0;
        t += 1.0;
    }
    s / k
}

/// Where the wall echo ends, in pixels along the needle from the label `l` (positive: behind
/// it, toward the shaft), found in the image alone: the wall profile (as [`along_wall`],
/// half a diameter above the axis through `l`), as linear amplitude (the log compression of
/// `opts` undone) and smoothed over 5 px, crosses halfway between its shaft level (10-80 px
/// behind) and its level beyond (15-80 px beyond); the crossing nearest the label.
fn wall_end_px(img: &GrayImage, opts: &RenderOptions, n: &PlaneNeedle, l: [f64; 2]) -> f64 {
    let raw = |t: f64| 10f64.powf(wall_gray(img, n, l, t) / 255.0 * opts.dynamic_range_db / 20.0);
    let at = |t: f64| (-2..=2).map(|k| raw(t + f64::from(k))).sum::<f64>() / 5.0;
    let level =
        |from: i32, to: i32| (from..=to).map(|t| raw(f64::from(t))).sum::<f64>() / f64::from(to - from + 1);
    let half = 0.5 * (level(10, 80) + level(-80, -15));
    (-30..30)
        .filter(|&t| (at(f64::from(t)) - half) * (at(f64::from(t + 1)) - half) <= 0.0)
        .map(|t| {
            let (a, b) = (at(f64::from(t)), at(f64::from(t + 1)));
            f64::from(t) + if a == b { 0.5 } else { (half - a) / (b - a) }
        })
        .min_by(|a, b| a.abs().total_cmp(&b.abs()))
        .unwrap_or(f64::INFINITY)
}

/// The brightest pixel (of 3x3 means, against the speckle) within `r` px of `c`.
fn brightest_mean3(img: &GrayImage, c: [f64; 2], r: i64) -> [f64; 2] {
    let (u0, v0) = (c[0].round() as i64, c[1].round() as i64);
    let mut best = (f64::NEG_INFINITY, [0.0, 0.0]);
    for v in v0 - r..=v0 + r {
        for u in u0 - r..=u0 + r {
            let g = mean_box(img, u - 1, u + 1, v - 1, v + 1);
            if g > best.0 {
                best = (g, [u as f64, v as f64]);
            }
        }
    }
    best.1
}

#[test]
fn s_needle_is_bright_behind_the_label_and_drops_beyond_the_tip() {
    let plane = LinearPlane::default();
    let opts = RenderOptions::default();
    for (i, (tip, tilt)) in [
        ([420.0, 300.0], 0.0),
        ([600.5, 180.25], 8.0),
        ([300.0, 450.0], -9.0),
    ]
    .into_iter()
    .enumerate()
    {
        let n = s_needle(tip, 0.0, tilt);
        let f = render_s_frame(&plane, &opts, &FrameSpec::with_needle(Some(n)), 40 + i as u64);
        let l = f.axis_px.expect("visible");
        // the image shows the tip at the label: the wall echo ends there (the lateral PSF,
        // sigma 4 px, blurs the end symmetrically)
        let end = wall_end_px(&f.image, &opts, &n, l);
        eprintln!("S tilt {tilt} deg: the wall echo ends {end:+.2} px from the label");
        assert!(end.abs() < 2.0, "wall echo ends {end:.2} px from the label");
        let shaft = along_wall(&f.image, &n, 10.0, 80.0);
        let beyond = along_wall(&f.image, &n, -80.0, -15.0);
        let background = mean_box(&f.image, 0, 799, 20, 60);
        assert!(shaft > background + 80.0, "shaft {shaft} background {background}");
        assert!(shaft - beyond > 60.0, "shaft {shaft} beyond {beyond}");
        // The echo is the wall nearest the transducer, above the axis label.
        let (_, _, vmax) = max_box(
            &f.image,
            tip[0] as i64 - 40,
            tip[0] as i64 - 20,
            tip[1] as i64 - 15,
            tip[1] as i64 + 3,
        );
        let expect_v = tip[1] - 6.35 - 30.0 * tilt.to_radians().tan();
        assert!(
            (vmax as f64 - expect_v).abs() < 4.0,
            "wall echo at v {vmax}, expected {expect_v}"
        );
        // Acoustic shadow: below the reverberations, darker than beside the needle.
        let below = mean_box(
            &f.image,
            tip[0] as i64 - 60,
            tip[0] as i64 - 20,
            tip[1] as i64 + 80,
            tip[1] as i64 + 120,
        );
        let beside = mean_box(
            &f.image,
            tip[0] as i64 + 40,
            tip[0] as i64 + 80,
            tip[1] as i64 + 80,
            tip[1] as i64 + 120,
        );
        assert!(below + 15.0 < beside, "shadow {below} vs beside {beside}");
    }
}

#[test]
fn out_of_plane_needle_is_dimmer_and_unlabelled_when_far() {
    let plane = LinearPlane::default();
    let opts = RenderOptions::default();
    let bright = |z: f64| {
        let n = s_needle([450.0, 300.0], z, 0.0);
        let f = render_s_frame(&plane, &opts, &FrameSpec::with_needle(Some(n)), 7);
        (along_wall(&f.image, &n, 10.0, 100.0), f.axis_px)
    };
    let (b0, l0) = bright(0.0);
    let (b1, l1) = bright(1.2);
    let (b3, l3) = bright(3.0);
    assert!(l0.is_some() && l1.is_some() && l3.is_none());
    assert!(b0 > b1 + 10.0, "in plane {b0}, 1.2 mm off {b1}");
    assert!(b1 > b3 + 10.0, "1.2 mm off {b1}, 3 mm off {b3}");
}

#[test]
fn t_cross_section_is_a_bright_spot_at_the_label_with_a_comet_tail() {
    let plane = ConvexPlane::default();
    let opts = RenderOptions::default();
    for (i, (tip, d)) in [
        ([320.0, 200.0], Vector3::new(0.0, 0.0, 1.0)),
        ([200.0, 150.0], Vector3::new(0.2, -0.1, 1.0)),
        ([450.0, 330.0], Vector3::new(-0.15, 0.2, 1.0)),
    ]
    .into_iter()
    .enumerate()
    {
        let n = PlaneNeedle::from_pixel(tip, 0.0, d, plane.spacing_mm, 1.27);
        let f = render_t_frame(&plane, &opts, &FrameSpec::with_needle(Some(n)), 90 + i as u64);
        let l = f.axis_px.expect("visible");
        // The spot's peak is the near wall's echo: the label (the axis crossing) moved toward
        // the apex by the needle's radius, and toward the shaft by the elevation beam's mean
        // offset, sqrt(2/pi) sigma (d_x, d_y) / d_z, as only the shaft behind the tip echoes.
        let c = brightest_mean3(&f.image, l, 12);
        let [sx, sy] = plane.spacing_mm;
        let radial = [(l[0] - plane.apex_px[0]) * sx, (l[1] - plane.apex_px[1]) * sy];
        let rn = radial[0].hypot(radial[1]);
        let k_mm = (2.0 / std::f64::consts::PI).sqrt() * opts.elevation_sigma_mm;
        let wall_mm = 0.5 * 1.27;
        let want = [
            l[0] - (wall_mm * radial[0] / rn + k_mm * d.x / d.z) / sx,
            l[1] - (wall_mm * radial[1] / rn + k_mm * d.y / d.z) / sy,
        ];
        let off = (c[0] - want[0]).hypot(c[1] - want[1]);
        eprintln!("T direction {d:?}: the spot's peak {off:.2} px from the predicted echo");
        assert!(
            off < 1.0,
            "spot peak {c:.2?}, {off:.2} px from the predicted echo {want:.2?} (label {l:?})"
        );
        let (g, _, _) = max_box(
            &f.image,
            l[0] as i64 - 12,
            l[0] as i64 + 12,
            l[1] as i64 - 12,
            l[1] as i64 + 12,
        );
        let background = mean_box(&f.image, 280, 360, 400, 440);
        assert!(g > background + 100.0, "spot {g} background {background}");
        let near = mean_box(
            &f.image,
            tip[0] as i64 - 3,
            tip[0] as i64 + 3,
            tip[1] as i64 - 8,
            tip[1] as i64 + 2,
        );
        assert!(
            near > background + 50.0,
            "near the label {near} vs background {background}"
        );
        // Comet tail: radially below the spot brighter than beside it at the same range.
        let (ax, ay) = (plane.apex_px[0], plane.apex_px[1]);
        let (rx, ry) = ((tip[0] - ax), (tip[1] - ay));
        let rn = rx.hypot(ry);
        let (ux, uy) = (rx / rn, ry / rn);
        let sample = |along: f64, across: f64| {
            let (u, v) = (
                tip[0] + ux * along - uy * across,
                tip[1] + uy * along + ux * across,
            );
            mean_box(&f.image, u as i64 - 1, u as i64 + 1, v as i64 - 1, v as i64 + 1)
        };
        let tail = (8..40).map(|k| sample(k as f64, 0.0)).fold(0.0, f64::max);
        let side = (8..40).map(|k| sample(k as f64, 25.0)).fold(0.0, f64::max);
        assert!(tail > side + 30.0, "tail {tail} vs side {side}");
    }
}

#[test]
fn t_outside_the_fan_is_black() {
    let plane = ConvexPlane::default();
    let f = render_t_frame(
        &plane,
        &RenderOptions::default(),
        &FrameSpec::with_needle(None),
        1,
    );
    assert!(f.axis_px.is_none());
    // The top corners lie outside the 65 degree fan.
    assert_eq!(f.image.get_pixel(0, 0).0[0], 0);
    assert_eq!(f.image.get_pixel(639, 0).0[0], 0);
    assert!(mean_box(&f.image, 300, 340, 200, 240) > 30.0);
}

#[test]
fn same_seed_same_bytes_other_seed_other_speckle() {
    let plane = LinearPlane::default();
    let opts = RenderOptions::default();
    let spec = FrameSpec::with_needle(Some(s_needle([400.0, 300.0], 0.0, 3.0)));
    let a = render_s_frame(&plane, &opts, &spec, 5);
    let b = render_s_frame(&plane, &opts, &spec, 5);
    let c = render_s_frame(&plane, &opts, &spec, 6);
    assert_eq!(a.image.as_raw(), b.image.as_raw());
    assert_ne!(a.image.as_raw(), c.image.as_raw());
    let tp = ConvexPlane::default();
    let ts = FrameSpec::with_needle(None);
    assert_eq!(
        render_t_frame(&tp, &opts, &ts, 9).image.as_raw(),
        render_t_frame(&tp, &opts, &ts, 9).image.as_raw()
    );
}

#[test]
fn hard_cases_change_the_picture_as_documented() {
    let plane = LinearPlane::default();
    let opts = RenderOptions::default();
    let n = s_needle([450.0, 250.0], 0.0, 0.0);
    let clean = render_s_frame(&plane, &opts, &FrameSpec::with_needle(Some(n)), 3);
    // No needle: no label and no bright wall.
    let none = render_s_frame(&plane, &opts, &FrameSpec::with_needle(None), 3);
    assert!(none.axis_px.is_none());
    assert!(along_wall(&clean.image, &n, 10.0, 80.0) > along_wall(&none.image, &n, 10.0, 80.0) + 60.0);
    // Low contrast: dimmer needle, same label.
    let low = render_s_frame(
        &plane,
        &opts,
        &FrameSpec {
            needle_gain_db: -16.0,
            ..FrameSpec::with_needle(Some(n))
        },
        3,
    );
    // the dimmer needle's echo still ends at its label
    let l = low.axis_px.expect("a dim needle is labelled");
    let end = wall_end_px(&low.image, &opts, &n, l);
    eprintln!("S low contrast: the wall echo ends {end:+.2} px from the label");
    assert!(
        end.abs() < 3.0,
        "low contrast: wall echo ends {end:.2} px from the label"
    );
    let (bc, bl) = (
        along_wall(&clean.image, &n, 10.0, 80.0),
        along_wall(&low.image, &n, 10.0, 80.0),
    );
    assert!(bc > bl + 40.0, "clean {bc} low {bl}");
    // Heavy speckle: brighter tissue.
    let heavy = render_s_frame(
        &plane,
        &opts,
        &FrameSpec {
            tissue_gain_db: 9.0,
            ..FrameSpec::with_needle(Some(n))
        },
        3,
    );
    let bg = |f: &GrayImage| mean_box(f, 0, 799, 50, 150);
    assert!(bg(&heavy.image) > bg(&clean.image) + 20.0);
    // Decoys: a calcification is a bright spot with a shadow.
    let calc = render_s_frame(
        &plane,
        &opts,
        &FrameSpec {
            decoys: vec![Decoy::Calcification {
                center_mm: [20.0, 40.0],
                radius_mm: 0.8,
                echo_db: 28.0,
            }],
            ..FrameSpec::with_needle(None)
        },
        3,
    );
    let (g, _, _) = max_box(&calc.image, 190, 210, 390, 410);
    assert!(g > 180.0, "calcification peak {g}");
    let shadow = mean_box(&calc.image, 196, 204, 440, 500);
    let beside = mean_box(&calc.image, 236, 244, 440, 500);
    assert!(
        shadow + 15.0 < beside,
        "calcification shadow {shadow} vs {beside}"
    );
    // A prostate-like map: the gland is darker than the background.
    let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(4);
    let mut tissue = TissueMap::random_prostate([80.0, 60.0], [40.0, 30.0], &mut rng);
    tissue.regions.truncate(1);
    let g0 = tissue.regions[0];
    let f = render_s_frame(
        &plane,
        &opts,
        &FrameSpec {
            tissue,
            ..FrameSpec::with_needle(None)
        },
        3,
    );
    let (cu, cv) = ((g0.center_mm[0] / 0.1) as i64, (g0.center_mm[1] / 0.1) as i64);
    let inside = mean_box(&f.image, cu - 30, cu + 30, cv - 30, cv + 30);
    let outside = mean_box(&f.image, 0, 40, cv - 30, cv + 30);
    assert!(inside + 10.0 < outside, "gland {inside} vs beside {outside}");
}
