//! The test helper's randomised appearance (tests/common/look.rs): the drawn factors stay in
//! the simulator's ranges, and they show in the frames as their physics says.

mod common;

use common::look::{Screen, T_MM_PER_PX};
use common::*;
use image::GrayImage;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn within(name: &str, xs: &[f64], lo: f64, hi: f64) {
    let (min, max) = xs.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
        (a.min(*x), b.max(*x))
    });
    assert!(min >= lo && max <= hi, "{name}: {min}..{max} outside {lo}..{hi}");
    let tol = 0.06 * (hi - lo);
    assert!(
        min <= lo + tol && max >= hi - tol,
        "{name}: {min}..{max} does not span {lo}..{hi}"
    );
}

fn about(name: &str, xs: &[bool], p: f64) {
    let f = xs.iter().filter(|x| **x).count() as f64 / xs.len() as f64;
    assert!((f - p).abs() < 0.1, "{name}: {f}, expected about {p}");
}

#[test]
fn random_looks_draw_the_simulators_ranges() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let scenes: Vec<Scene> = (0..400).map(|_| Scene::random_look_s(&mut rng, true)).collect();
    let looks: Vec<Look> = scenes.iter().map(|s| s.look).collect();
    let f = |g: fn(&Look) -> f64| looks.iter().map(g).collect::<Vec<f64>>();
    within(
        "needle echo dB",
        &scenes.iter().map(|s| s.needle_db).collect::<Vec<_>>(),
        6.0,
        25.0,
    );
    within("shadow", &f(|l| l.shadow), 0.0, 0.8);
    within("bevel mm", &f(|l| l.bevel_mm), 0.0, 1.5);
    within("reverberations", &f(|l| f64::from(l.reverbs)), 0.0, 4.0);
    within("dynamic range dB", &f(|l| l.range_db), 45.0, 75.0);
    // PSF: lateral 1.2-3, axial 0.5-1.2 wavelengths of 0.15-0.31 mm, here in S pixels (products
    // of two draws: inside their range, not necessarily near its ends)
    for (name, x, lo, hi) in [
        ("lateral PSF px", f(|l| l.psf_px.map_or(0.0, |p| p.0)), 1.8, 9.3),
        ("axial PSF px", f(|l| l.psf_px.map_or(0.0, |p| p.1)), 0.75, 3.72),
    ] {
        assert!(
            x.iter().all(|v| (lo..=hi).contains(v)),
            "{name} outside {lo}..{hi}"
        );
        let spread = x.iter().cloned().fold(f64::NEG_INFINITY, f64::max)
            - x.iter().cloned().fold(f64::INFINITY, f64::min);
        assert!(spread > 0.7 * (hi - lo), "{name} spans only {spread}");
    }
    about(
        "far wall",
        &looks.iter().map(|l| l.far_wall.is_some()).collect::<Vec<_>>(),
        0.5,
    );
    about(
        "comet tail",
        &looks.iter().map(|l| l.comet.is_some()).collect::<Vec<_>>(),
        0.5,
    );
    about(
        "sparse speckle",
        &looks
            .iter()
            .map(|l| l.scatterer_fraction < 1.0)
            .collect::<Vec<_>>(),
        0.5,
    );
    about(
        "screen frame",
        &looks.iter().map(|l| l.screen.is_some()).collect::<Vec<_>>(),
        0.4,
    );
    let deep: Vec<bool> = looks
        .iter()
        .filter(|l| l.shadow > 0.6)
        .map(|l| l.comet.is_some())
        .collect();
    about("comet tail under a deep shadow", &deep, 0.5);
    within("fan radius mm", &f(|l| l.fan.radius_px * T_MM_PER_PX), 7.0, 14.0);
    within("fan half-angle deg", &f(|l| l.fan.half_angle_deg), 55.0, 75.0);
    within(
        "fan top mm",
        &f(|l| l.fan.apex.1 * T_MM_PER_PX + l.fan.radius_px * T_MM_PER_PX),
        0.3,
        8.0,
    );
    within("boundaries", &f(|l| f64::from(l.clutter.boundaries)), 1.0, 3.0);
    within("weak spots", &f(|l| f64::from(l.clutter.spots)), 1.0, 6.0);
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn gray_box(img: &GrayImage, u: (i64, i64), v: (i64, i64)) -> Vec<f64> {
    let mut out = Vec::new();
    for y in v.0.max(0)..=v.1.min(img.height() as i64 - 1) {
        for x in u.0.max(0)..=u.1.min(img.width() as i64 - 1) {
            out.push(f64::from(img.get_pixel(x as u32, y as u32).0[0]));
        }
    }
    out
}

/// The clean look with one factor changed (no clutter, no reverberations).
fn plain() -> Look {
    Look {
        reverbs: 0,
        ..Look::CLEAN
    }
}

fn needle_scene(look: Look, db: f64) -> Scene {
    Scene {
        needle: Some(((500.0, 200.0), 0.0)),
        needle_db: db,
        decoys: false,
        look,
    }
}

/// A shadow of strength s takes the median tissue under the S needle down by 20 log10(1 - s) dB.
#[test]
fn shadow_strength_shows_under_the_needle() {
    for s in [0.2, 0.5, 0.8] {
        let look = Look { shadow: s, ..plain() };
        let (mut under, mut beside) = (Vec::new(), Vec::new());
        for seed in 0..3 {
            let (img, _) = s_frame(&needle_scene(look, 25.0), seed);
            under.extend(gray_box(&img, (100, 420), (300, 560)));
            beside.extend(gray_box(&img, (560, 780), (300, 560)));
        }
        let got = (median(under) - median(beside)) / look.gray_per_db();
        let want = 20.0 * (1.0 - s).log10();
        assert!(
            (got - want).abs() < 1.0,
            "shadow {s}: {got:.2} dB, expected {want:.2}"
        );
    }
}

/// A 1.5 mm bevel weakens the wall echo in the last half millimetre before the labelled tip by
/// 6 dB or more, and leaves the shaft 3 mm back as it was; the label stays at the tip.
#[test]
fn bevel_fades_the_echo_before_the_tip() {
    let blunt = plain();
    let bevelled = Look {
        bevel_mm: 1.5,
        ..plain()
    };
    let wall_v = 200.0 - S_RADIUS_PX;
    let level = |look: Look, u0: i64, u1: i64| {
        let mut s = 0.0;
        let mut n = 0.0;
        for seed in 0..4 {
            let (img, label) = s_frame(&needle_scene(look, 20.0), seed);
            assert_eq!(label, Some((500.0, 200.0)));
            for u in u0..=u1 {
                s += gray_box(&img, (u, u), (wall_v as i64 - 2, wall_v as i64 + 2))
                    .into_iter()
                    .fold(0.0, f64::max);
                n += 1.0;
            }
        }
        s / n / look.gray_per_db()
    };
    let near = level(blunt, 494, 498) - level(bevelled, 494, 498);
    assert!(near >= 6.0, "bevel: {near:.1} dB weaker just before the tip");
    let far = level(blunt, 420, 460) - level(bevelled, 420, 460);
    assert!(far.abs() < 1.0, "bevel: {far:.1} dB weaker 4-8 mm back");
}

/// In a screen frame the image sits at the offset, the margins are black, and the label moves
/// with the image: the needle's wall echo lies one radius above it.
#[test]
fn screen_frame_moves_the_image_and_its_label() {
    let sc = Screen {
        offset: (60, 40),
        size: (960, 700),
    };
    let look = Look {
        screen: Some(sc),
        ..plain()
    };
    let (img, label) = s_frame(&needle_scene(look, 25.0), 2);
    assert_eq!(img.dimensions(), sc.size);
    assert_eq!(label, Some((560.0, 240.0)));
    assert!(gray_box(&img, (0, 59), (0, 699)).iter().all(|g| *g == 0.0));
    assert!(gray_box(&img, (0, 959), (0, 39)).iter().all(|g| *g == 0.0));
    assert!(gray_box(&img, (860, 959), (0, 699)).iter().all(|g| *g == 0.0));
    // the brightest row over the shaft, 20-50 px behind the tip, is the wall above the label
    let (lu, lv) = (560, 240.0);
    let (best_v, _) = (200..280)
        .map(|v| (v, median(gray_box(&img, (lu - 50, lu - 20), (v, v)))))
        .fold((0, -1.0), |a, b| if b.1 > a.1 { b } else { a });
    assert!(
        (best_v as f64 - (lv - S_RADIUS_PX)).abs() <= 2.0,
        "wall at row {best_v}, label {lv}"
    );
}

/// A random T look's frame is black outside its own fan and lit inside; the crossing lies in it.
#[test]
fn random_t_frames_follow_their_fan() {
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    for i in 0..6 {
        let scene = Scene::random_look_t(&mut rng, true);
        let fan = scene.look.fan;
        let ((u, v), _) = scene.needle.expect("needle");
        assert!(fan.contains(u, v));
        let (img, label) = t_frame(&scene, 40 + i);
        assert_eq!(label, Some((u, v)));
        let (mut lit_outside, mut dark_inside, mut inside) = (0, 0, 0);
        for (x, y, px) in img.enumerate_pixels() {
            let (x, y) = (f64::from(x), f64::from(y));
            if !fan.contains(x, y) {
                lit_outside += usize::from(px.0[0] > 0);
            } else {
                inside += 1;
                dark_inside += usize::from(px.0[0] == 0);
            }
        }
        assert_eq!(lit_outside, 0);
        assert!(
            dark_inside < inside / 4,
            "{dark_inside} of {inside} fan pixels black"
        );
    }
}

/// Needle-free random frames carry clutter as strong as the needle: their brightest pixels
/// reach within 6 dB of the needle's level over the tissue median (or saturate).
#[test]
fn needle_free_random_frames_carry_needle_strength_clutter() {
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    for i in 0..8 {
        let scene = Scene::random_look_s(&mut rng, false);
        let (img, label) = s_frame(&scene, 70 + i);
        assert_eq!(label, None);
        let mut g: Vec<f64> = img
            .pixels()
            .map(|p| f64::from(p.0[0]))
            .filter(|g| *g > 0.0)
            .collect();
        g.sort_by(f64::total_cmp);
        let med = g[g.len() / 2];
        let top = g[g.len() - 1];
        let want = (med + (scene.needle_db - 6.0) * scene.look.gray_per_db()).min(254.0);
        assert!(
            top >= want,
            "scene {i}: brightest {top}, needle level {want} ({} dB)",
            scene.needle_db
        );
    }
}
