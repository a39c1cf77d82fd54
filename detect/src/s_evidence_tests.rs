//! Tests of [`super`] (the S-plane shadow evidence), kept apart to keep the module short.

use super::*;

use image::GrayImage;

use crate::hough::{hough_lines, HoughOptions, HoughScratch};
use crate::s_tip::{detect_s_tip, s_tip_candidate, s_tip_candidates, SScratch};
use crate::test_rng::Rng;

/// A needle-like frame (400 x 300, tissue at gray 100 with uniform noise of amplitude 40,
/// and speckle-like grains of amplitude `grain`, 4 px cells interpolated): an echo of `echo`
/// gray levels (2.4 px thick) from column `start_u` to `tip` at `angle_deg`, and, if
/// `shadow` > 0, the tissue `shadow` gray levels darker from 12 px (one diameter) below the
/// echo (over a 6 px ramp) down to the bottom, in the columns from `start_u` to the tip's column plus
/// `overshoot`; its first reverberation (`reverb` gray levels) one diameter deeper.
struct Scene {
    tip: (f64, f64),
    angle_deg: f64,
    start_u: f64,
    echo: f64,
    reverb: f64,
    shadow: f64,
    overshoot: f64,
    grain: f64,
}

fn render(sc: &Scene, seed: u64) -> GrayImage {
    let mut rng = Rng(seed | 1);
    let cells: Vec<f64> = (0..102 * 77).map(|_| rng.next() - 0.5).collect();
    let grain = |x: f64, y: f64| {
        let (gx, gy) = (x / 4.0, y / 4.0);
        let (i, j) = (gx.floor() as usize, gy.floor() as usize);
        let (fx, fy) = (gx - i as f64, gy - j as f64);
        let at = |i: usize, j: usize| cells[j * 102 + i];
        let top = at(i, j) * (1.0 - fx) + at(i + 1, j) * fx;
        let bot = at(i, j + 1) * (1.0 - fx) + at(i + 1, j + 1) * fx;
        top * (1.0 - fy) + bot * fy
    };
    let (s, c) = sc.angle_deg.to_radians().sin_cos();
    let step = |x: f64| 0.5 * (1.0 + crate::subpixel::erf(x / (std::f64::consts::SQRT_2 * 1.5)));
    GrayImage::from_fn(400, 300, |x, y| {
        let echo = |dv0: f64| {
            let (du, dv) = (x as f64 - sc.tip.0, y as f64 - dv0 - sc.tip.1);
            let along = du * c + dv * s; // <= 0 on the shaft
            let across = -du * s + dv * c;
            let start = (sc.start_u - sc.tip.0) / c;
            step(-along) * step(along - start) * (-across * across / (2.0 * 1.2 * 1.2)).exp()
        };
        let mut val = 100.0 + sc.echo * echo(0.0) + sc.reverb * echo(12.0);
        let v_line = sc.tip.1 + (x as f64 - sc.tip.0) * s / c;
        let in_columns = x as f64 >= sc.start_u && x as f64 <= sc.tip.0 + sc.overshoot;
        if in_columns {
            // the transmission falls over a few pixels below the far wall
            val -= sc.shadow * ((y as f64 - v_line - 12.0) / 6.0).clamp(0.0, 1.0);
        }
        val += 40.0 * (rng.next() - 0.5) + sc.grain * grain(x as f64, y as f64);
        image::Luma([val.clamp(0.0, 255.0) as u8])
    })
}

fn opts() -> STipOptions {
    STipOptions {
        axis_offset_px: 6.0,
        display_range_db: 0.0,
        ..Default::default()
    }
}

/// The axis point of a tip on the echo (one radius along the normal toward `+v`).
fn axis(sc: &Scene, r: f64) -> (f64, f64) {
    let (s, c) = sc.angle_deg.to_radians().sin_cos();
    (sc.tip.0 - r * s, sc.tip.1 + r * c)
}

#[test]
fn a_faint_needle_is_found_by_its_shadow_and_not_without_it() {
    let mut scr = SScratch::default();
    for (i, &(tip, ang)) in [((250.3, 120.6), 4.0), ((280.0, 90.2), -6.0)].iter().enumerate() {
        // the simulator's shadow overshoots the tip by about 0.8 radii (the default)
        let faint = Scene {
            tip,
            angle_deg: ang,
            start_u: 0.0,
            echo: 16.0,
            reverb: 0.0,
            shadow: 45.0,
            overshoot: 4.8,
            grain: 30.0,
        };
        let want = axis(&faint, 6.0);
        let f = render(&faint, 7 + i as u64);
        let d = detect_s_tip(&f, &opts(), &mut scr).expect("found by its shadow");
        assert!((d.u - want.0).hypot(d.v - want.1) < 3.0, "{d:?} vs {want:?}");
        // the shadow switched off: the same faint echo (without reverberations) is no needle
        let off = STipOptions {
            shadow_noise_levels: 0.0,
            ..opts()
        };
        let d = s_tip_candidate(&f, &off, &mut scr);
        assert!(d.is_none_or(|d| d.score < 0.3), "{d:?}");
        // nor is it without a shadow
        let bare = Scene { shadow: 0.0, ..faint };
        let d = s_tip_candidate(&render(&bare, 7 + i as u64), &opts(), &mut scr);
        assert!(d.is_none_or(|d| d.score < 0.3), "{d:?}");
    }
}

#[test]
fn an_echo_lost_in_speckle_is_proposed_and_placed_by_its_shadow() {
    // speckle-like grains hide the echo from the ridge filter: the shadow's edge proposes the
    // line, its lateral end places the tip
    let mut scr = SScratch::default();
    let lost = Scene {
        tip: (260.4, 110.3),
        angle_deg: 3.0,
        start_u: 0.0,
        echo: 10.0,
        reverb: 0.0,
        shadow: 45.0,
        overshoot: 0.0,
        grain: 60.0,
    };
    let want = axis(&lost, 6.0);
    let o = STipOptions {
        shadow_overshoot_radii: 0.0,
        ..opts()
    };
    let none = STipOptions {
        shadow_candidates: 0,
        ..o.clone()
    };
    let (mut with, mut without) = (0, 0);
    for seed in (1..20).step_by(2) {
        let f = render(&lost, seed);
        let mut near = |o: &STipOptions| {
            s_tip_candidates(&f, o, &mut scr)
                .iter()
                .any(|d| (d.u - want.0).hypot(d.v - want.1) < 3.0)
        };
        with += usize::from(near(&o));
        without += usize::from(near(&none));
    }
    // the echo is lost indeed: the readings of some frames fail on the speckle
    assert!(
        with >= 6 && without <= 2,
        "with the shadow's proposals {with} of 10, without {without}"
    );
}

#[test]
fn a_bright_line_without_a_needles_signs_stays_rejected() {
    let mut scr = SScratch::default();
    // a tissue reflector: bright, inside the image (no entry), no reverberation, no shadow
    let reflector = Scene {
        tip: (300.2, 120.4),
        angle_deg: 5.0,
        start_u: 110.0,
        echo: 120.0,
        reverb: 0.0,
        shadow: 0.0,
        overshoot: 0.0,
        grain: 0.0,
    };
    let d = s_tip_candidate(&render(&reflector, 11), &opts(), &mut scr);
    assert!(d.is_none_or(|d| d.score < 0.3), "{d:?}");
    // over a dark region that does not end with it (an anechoic cyst below): still rejected
    let over_cyst = Scene {
        shadow: 45.0,
        overshoot: 80.0,
        start_u: 60.0,
        ..reflector
    };
    let d = s_tip_candidate(&render(&over_cyst, 12), &opts(), &mut scr);
    assert!(d.is_none_or(|d| d.score < 0.3), "{d:?}");
    // a strong echo without reverberations is no needle even over a dark region ending with
    // it (a reflector's own weak shadow over a hypoechoic region)
    let shadowed = Scene {
        shadow: 45.0,
        ..reflector
    };
    let d = s_tip_candidate(&render(&shadowed, 14), &opts(), &mut scr);
    assert!(d.is_none_or(|d| d.score < 0.3), "{d:?}");
    // entering from the border, but a strong echo without reverberations or shadow
    let entering = Scene {
        start_u: 0.0,
        ..reflector
    };
    let d = s_tip_candidate(&render(&entering, 13), &opts(), &mut scr);
    assert!(d.is_none_or(|d| d.score < 0.3), "{d:?}");
}

/// Band means of a synthetic plane: `value(u, v)`.
fn plane(f: impl Fn(usize, usize) -> f32) -> Plane {
    let mut p = Plane::new(300, 260);
    for v in 0..260 {
        for (u, x) in p.row_mut(v).iter_mut().enumerate() {
            *x = f(u, v);
        }
    }
    p
}

#[test]
fn shadow_end_depth_and_verticality() {
    let line = Line2 {
        point: (0.0, 60.0),
        dir: (1.0, 0.0),
    };
    let mut buf = ShadowBuf::default();
    // the shadow 40-120 px below the line, noise level 20 gray levels
    let mut shadow = |p: &Plane, span, range, (step_px, nearest)| {
        let search = ShadowSearch {
            span,
            range,
            step_px,
            nearest,
        };
        measure_shadow(p, &line, &search, 20.0, (40.0, 120.0), &mut buf)
    };
    // dark below the line up to column 150.5, tissue elsewhere: 60 gray levels deep
    let p = plane(|u, v| if v > 70 && u <= 150 { 40.0 } else { 100.0 });
    let sh = shadow(&p, (0.0, 140.0), (5.0, 25.0), (1.0, false));
    assert!((sh.t_end - 150.5).abs() < 1.0, "{sh:?}");
    assert!((sh.z - 3.0).abs() < 0.2, "{sh:?}");
    // dark below but also beyond the end (a cyst wider than the line): no shadow
    let p = plane(|_, v| if v > 70 { 40.0 } else { 100.0 });
    let sh = shadow(&p, (0.0, 140.0), (5.0, 25.0), (1.0, false));
    assert!(sh.z < 0.5, "{sh:?}");
    // much darker below than above, but barely brighter beyond the end (a cyst reaching on
    // past it): only as deep as the lateral step
    let p = plane(|u, v| match (v, u) {
        (0..50, _) => 100.0,
        (71.., 0..=150) => 40.0,
        (71.., _) => 50.0,
        _ => 100.0,
    });
    let sh = shadow(&p, (0.0, 140.0), (5.0, 25.0), (1.0, false));
    assert!((sh.z - 0.5).abs() < 0.1, "{sh:?}");
    // dark beyond the end, bright above: no shadow either (the line's own side is darker)
    let p = plane(|u, v| {
        if v < 50 {
            40.0
        } else if u <= 150 {
            100.0
        } else {
            110.0
        }
    });
    let sh = shadow(&p, (0.0, 140.0), (5.0, 25.0), (1.0, false));
    assert!(sh.z <= 0.0, "{sh:?}");
    // a dark region ending laterally along an inclined boundary (a cyst's flank)
    let p = plane(|u, v| {
        if v > 70 && (u as f64) <= 120.0 + 0.5 * v as f64 {
            40.0
        } else {
            100.0
        }
    });
    let sh = shadow(&p, (0.0, 140.0), (5.0, 60.0), (1.0, false));
    assert!(sh.z <= 0.0, "{sh:?}");
    // a weak echo's end is no guide: searched along the whole line, nearest the echo's end
    let p = plane(|u, v| {
        if v > 70 && (u <= 100 || (130..=230).contains(&u)) {
            40.0
        } else {
            100.0
        }
    });
    let sh = shadow(&p, (0.0, 180.0), (180.0, 400.0), (4.0, true));
    assert!((sh.t_end - 230.5).abs() < 4.0, "{sh:?}");
}

#[test]
fn shadow_edge_marks_the_top_of_a_dark_region_once_per_column() {
    let img = plane(|u, v| if v >= 100 && u < 200 { 30.0 } else { 90.0 });
    let mut e = Plane::default();
    shadow_edge(&img, &mut e);
    for u in [10, 100, 190] {
        let rows: Vec<usize> = (0..img.height()).filter(|&v| e.row(v)[u] > 0.0).collect();
        assert_eq!(rows.len(), 1, "column {u}: {rows:?}");
        assert!((98..=101).contains(&rows[0]), "column {u}: {rows:?}");
    }
    assert!((0..img.height()).all(|v| e.row(v)[250] == 0.0));
}

#[test]
fn hough_peaks_on_one_segment_count_once() {
    // a short bright segment and a fainter long line: the segment's extra peaks (other
    // angles through it) give way to the line
    let mut p = Plane::new(400, 300);
    for u in 150..230 {
        for dv in 0..2 {
            p.row_mut(100 + dv)[u] = 10.0;
        }
    }
    for u in 0..400 {
        let v = (200.0 + 0.05 * u as f64).round() as usize;
        p.row_mut(v)[u] = 1.5;
    }
    let opts = HoughOptions {
        max_peaks: 12,
        ..HoughOptions::default()
    };
    let peaks = hough_lines(&p, &opts, &mut HoughScratch::default());
    let kept = distinct_lines(&p, 0.0, &peaks, 2);
    assert_eq!(kept.len(), 2, "{kept:?}");
    assert!((kept[0].v_at(190.0) - 100.5).abs() < 2.0, "{kept:?}");
    assert!((kept[1].v_at(200.0) - 210.0).abs() < 2.0, "{kept:?}");
    assert!(same_line(&kept[0], &kept[0], 400.0) && !same_line(&kept[0], &kept[1], 400.0));
}

/// The library-call-free floor, ceil and round equal the standard ones bit for bit, signs of
/// zero, halves, the 2^52 boundary and non-finite values included.
#[test]
fn positive_rounding_equals_the_standard_functions() {
    let mut xs = vec![
        0.0,
        -0.0,
        0.5,
        -0.5,
        1.5,
        2.5,
        0.49999999999999994,
        1.0 - f64::EPSILON / 2.0,
        4_503_599_627_370_495.5,
        4_503_599_627_370_496.0,
        4_503_599_627_370_497.0,
        9.0e15,
        1e300,
        f64::MIN_POSITIVE,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NAN,
        -3.7,
        123.0,
    ];
    let mut x = 0x9E37_79B9_7F4A_7C15u64;
    for _ in 0..20_000 {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        let f = (x >> 11) as f64 / (1u64 << 53) as f64;
        xs.push(f * 1000.0 - 100.0);
        xs.push((x % 2000) as f64 * 0.5 - 50.0);
    }
    for &x in &xs {
        assert_eq!(floor_pos(x).to_bits(), x.floor().to_bits(), "floor {x}");
        assert_eq!(ceil_pos(x).to_bits(), x.ceil().to_bits(), "ceil {x}");
        assert_eq!(round_pos(x).to_bits(), x.round().to_bits(), "round {x}");
    }
}
