//! The random appearance: every factor is drawn within its range (and spans it), a drawn
//! factor shows in the pixels as its physics says, and a random session's geometry (screen
//! frame, fan, labels, truth) stays exact.

use image::GrayImage;
use nalgebra::Vector3;
use truscal_sim::appearance::ranges;
use truscal_sim::{
    fan_contains, render_s_frame, render_t_frame, simulate_session, Appearance, AppearanceMode, ConvexPlane,
    Decoy, FarWall, FrameSpec, LinearPlane, PlaneNeedle, RenderOptions, SimOptions, StageOptions, TissueMap,
};

fn random(seed: u64) -> SimOptions {
    SimOptions {
        seed,
        appearance: AppearanceMode::Random,
        ..SimOptions::default()
    }
}

/// All of `xs` within `[lo, hi]`, and the draws reach within 6 % of the span of both ends.
fn spans(name: &str, xs: &[f64], lo: f64, hi: f64) {
    let (min, max) = xs.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
        (a.min(*x), b.max(*x))
    });
    assert!(
        min >= lo && max <= hi,
        "{name}: drawn {min}..{max}, range {lo}..{hi}"
    );
    let tol = 0.06 * (hi - lo);
    assert!(
        min <= lo + tol && max >= hi - tol,
        "{name}: drawn {min}..{max} does not span {lo}..{hi}"
    );
}

/// The share of `true` in `xs` lies within 0.1 of `p`.
fn share(name: &str, xs: &[bool], p: f64) {
    let f = xs.iter().filter(|x| **x).count() as f64 / xs.len() as f64;
    assert!(
        (f - p).abs() < 0.1,
        "{name}: {f} of the sessions, expected about {p}"
    );
}

#[test]
fn every_factor_is_drawn_within_its_range_and_spans_it() {
    let draws: Vec<Appearance> = (0..400).map(|s| Appearance::draw(&random(s))).collect();
    for (plane, get) in [
        (
            "S",
            (|a: &Appearance| a.s_render) as fn(&Appearance) -> RenderOptions,
        ),
        ("T", |a: &Appearance| a.t_render),
    ] {
        let r: Vec<RenderOptions> = draws.iter().map(get).collect();
        let f = |g: fn(&RenderOptions) -> f64| r.iter().map(g).collect::<Vec<f64>>();
        // the ranges, literally
        spans(
            &format!("{plane} needle echo dB"),
            &f(|r| r.needle_echo_db),
            6.0,
            25.0,
        );
        spans(&format!("{plane} shadow"), &f(|r| r.shadow_strength), 0.0, 0.8);
        spans(
            &format!("{plane} tip fall-off mm"),
            &f(|r| r.tip_falloff_mm),
            0.0,
            1.5,
        );
        let reverbs: Vec<u32> = r.iter().map(|r| r.reverb_count).collect();
        for k in 0..=4 {
            assert!(
                reverbs.contains(&k),
                "{plane}: no session with {k} reverberations"
            );
        }
        assert!(reverbs.iter().all(|k| *k <= 4));
        share(
            &format!("{plane} far wall"),
            &r.iter().map(|r| r.far_wall.is_some()).collect::<Vec<_>>(),
            0.5,
        );
        share(
            &format!("{plane} comet tail"),
            &r.iter().map(|r| r.comet_tail).collect::<Vec<_>>(),
            0.5,
        );
        // the comet tail does not follow the shadow
        let strong: Vec<&RenderOptions> = r.iter().filter(|r| r.shadow_strength > 0.6).collect();
        share(
            &format!("{plane} comet tail under a deep shadow"),
            &strong.iter().map(|r| r.comet_tail).collect::<Vec<_>>(),
            0.5,
        );
        let far: Vec<FarWall> = r.iter().filter_map(|r| r.far_wall).collect();
        spans(
            &format!("{plane} far wall dB"),
            &far.iter().map(|f| f.level_db).collect::<Vec<_>>(),
            ranges::FAR_WALL_DB.0,
            ranges::FAR_WALL_DB.1,
        );
        // PSF: axial 0.075-0.37 mm, lateral 0.18-0.93 mm (from the wavelength)
        spans(
            &format!("{plane} wavelength mm"),
            &f(|r| r.wavelength_mm),
            0.15,
            0.31,
        );
        let ax = f(|r| r.axial_sigma_mm / r.wavelength_mm);
        spans(&format!("{plane} axial sigma / wavelength"), &ax, 0.5, 1.2);
        let lat = f(|r| r.lateral_sigma_mm / r.wavelength_mm);
        spans(&format!("{plane} lateral sigma / wavelength"), &lat, 1.2, 3.0);
        let grains: Vec<f64> = r
            .iter()
            .map(|r| r.scatterer_fraction)
            .filter(|g| *g < 1.0)
            .collect();
        spans(&format!("{plane} speckle grain"), &grains, 0.05, 0.5);
        share(
            &format!("{plane} fully developed speckle"),
            &r.iter().map(|r| r.scatterer_fraction == 1.0).collect::<Vec<_>>(),
            0.5,
        );
        spans(
            &format!("{plane} dynamic range dB"),
            &f(|r| r.dynamic_range_db),
            45.0,
            75.0,
        );
        spans(
            &format!("{plane} elevation sigma mm"),
            &f(|r| r.elevation_sigma_mm),
            0.7,
            1.5,
        );
    }
    // one needle: the same bevel in both planes
    assert!(draws
        .iter()
        .all(|a| a.s_render.tip_falloff_mm == a.t_render.tip_falloff_mm));
    let fan = |g: fn(&ConvexPlane) -> f64| draws.iter().map(|a| g(&a.t_plane)).collect::<Vec<f64>>();
    spans("fan radius mm", &fan(|p| p.radius_mm), 7.0, 14.0);
    spans("fan half-angle deg", &fan(|p| p.half_angle_deg), 55.0, 75.0);
    spans("fan apex column", &fan(|p| p.apex_px[0]), 280.0, 360.0);
    spans(
        "fan top mm",
        &fan(|p| p.apex_px[1] * p.spacing_mm[1] + p.radius_mm),
        0.3,
        8.0,
    );
    share(
        "apex in session.toml",
        &draws.iter().map(|a| a.apex_in_session_toml).collect::<Vec<_>>(),
        0.5,
    );
    share(
        "S in a screen frame",
        &draws.iter().map(|a| a.s_screen.is_some()).collect::<Vec<_>>(),
        0.4,
    );
    let screens: Vec<_> = draws.iter().filter_map(|a| a.s_screen).collect();
    spans(
        "screen left margin",
        &screens.iter().map(|s| s.offset_px[0] as f64).collect::<Vec<_>>(),
        0.0,
        160.0,
    );
    spans(
        "screen top margin",
        &screens.iter().map(|s| s.offset_px[1] as f64).collect::<Vec<_>>(),
        4.0,
        100.0,
    );
    for s in &screens {
        assert!(s.size_px[0] >= 800 + s.offset_px[0] && s.size_px[1] >= 600 + s.offset_px[1]);
    }
}

/// The clutter placed in a few random sessions (no images): within its ranges.
#[test]
fn world_clutter_is_drawn_within_its_ranges() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (mut fractions, mut spots, mut radii) = (Vec::new(), Vec::new(), Vec::new());
    let (mut shadowed, mut plain) = (0, 0);
    for seed in 0..4 {
        let opts = SimOptions {
            write_images: false,
            ..random(seed)
        };
        let out = dir.path().join(seed.to_string());
        let report = simulate_session(&opts, &out).expect("simulate");
        let a = report.appearance.expect("random appearance");
        let w = &a.world;
        let anchored = w.boundaries.iter().filter(|b| b.anchored).count();
        assert_eq!(anchored, a.clutter.anchored_boundaries as usize);
        assert_eq!(
            w.cysts.iter().filter(|c| c.anchored).count(),
            a.clutter.anchored_cysts as usize
        );
        fractions.extend(w.boundaries.iter().map(|b| b.echo_fraction));
        spots.extend(w.spots.iter().map(|s| s.p99_multiple));
        radii.extend(w.cysts.iter().map(|c| c.radius_mm));
        for c in &w.calcifications {
            if c.shadow == 0.0 {
                plain += 1;
            } else {
                assert!(
                    (0.4..=0.95).contains(&c.shadow),
                    "calcification shadow {}",
                    c.shadow
                );
                shadowed += 1;
            }
        }
        // what was drawn is what appearance.json says
        let text = std::fs::read_to_string(out.join("appearance.json")).expect("appearance.json");
        let back: Appearance = serde_json::from_str(&text).expect("parses");
        assert_eq!(back.world.boundaries.len(), w.boundaries.len());
        assert!((back.s_render.needle_echo_db - a.s_render.needle_echo_db).abs() < 1e-9);
        assert_eq!(back.t_render.far_wall.is_some(), a.t_render.far_wall.is_some());
        assert_eq!(back.s_screen, a.s_screen);
    }
    spans("boundary echo fraction", &fractions, 0.2, 0.6);
    spans("spot p99 multiple", &spots, 1.5, 3.0);
    spans("cyst radius mm", &radii, 1.5, 6.0);
    assert!(
        shadowed > 5 && plain > 5,
        "calcifications: {shadowed} shadowed, {plain} without"
    );
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Gray levels of a box (inclusive bounds, clipped to the image).
fn gray_box(img: &GrayImage, u: (i64, i64), v: (i64, i64)) -> Vec<f64> {
    let mut out = Vec::new();
    for y in v.0.max(0)..=v.1.min(img.height() as i64 - 1) {
        for x in u.0.max(0)..=u.1.min(img.width() as i64 - 1) {
            out.push(f64::from(img.get_pixel(x as u32, y as u32).0[0]));
        }
    }
    out
}

/// A plain look for one factor at a time: no reverberations, no comet tail, no shadow, low noise.
fn plain() -> RenderOptions {
    RenderOptions {
        reverb_count: 0,
        comet_tail: false,
        shadow_strength: 0.0,
        noise_floor_db: -90.0,
        ..RenderOptions::default()
    }
}

/// Gray levels per dB of a look.
fn slope(r: &RenderOptions) -> f64 {
    255.0 / r.dynamic_range_db
}

fn s_needle(tip: [f64; 2]) -> PlaneNeedle {
    PlaneNeedle::from_pixel(tip, 0.0, Vector3::x(), [0.1, 0.1], 1.27)
}

/// A shadow of strength s takes the tissue under the S needle down by 20 log10(1 - s) dB (the
/// median of log-compressed speckle moves with its amplitude), within 0.8 dB (measured: 0.1).
#[test]
fn s_shadow_darkens_the_tissue_under_the_needle_by_its_strength() {
    let plane = LinearPlane::default();
    for s in [0.2, 0.5, 0.8] {
        let r = RenderOptions {
            shadow_strength: s,
            ..plain()
        };
        let (mut under, mut beside) = (Vec::new(), Vec::new());
        for seed in 0..3 {
            let spec = FrameSpec::with_needle(Some(s_needle([500.0, 200.0])));
            let f = render_s_frame(&plane, &r, &spec, seed);
            under.extend(gray_box(&f.image, (100, 420), (300, 560)));
            beside.extend(gray_box(&f.image, (560, 780), (300, 560)));
        }
        let got_db = (median(under) - median(beside)) / slope(&r);
        let want_db = 20.0 * (1.0 - s).log10();
        assert!(
            (got_db - want_db).abs() < 0.8,
            "shadow {s}: {got_db:.2} dB, expected {want_db:.2}"
        );
    }
}

/// The same behind a T cross-section: a strip along the beam behind the spot, against strips
/// beside it (within 1 dB; measured 0.35 dB at 0.7).
#[test]
fn t_shadow_darkens_the_tissue_behind_the_spot_by_its_strength() {
    let plane = ConvexPlane::default();
    let apex = plane.apex_px;
    for s in [0.3, 0.7] {
        let r = RenderOptions {
            shadow_strength: s,
            ..plain()
        };
        let (mut behind, mut beside) = (Vec::new(), Vec::new());
        for seed in 0..4 {
            let n = PlaneNeedle::from_pixel([320.0, 150.0], 0.0, Vector3::z(), plane.spacing_mm, 1.27);
            let f = render_t_frame(&plane, &r, &FrameSpec::with_needle(Some(n)), seed);
            // the beam through the spot is the column u = 320 (apex straight above)
            assert_eq!(apex[0], 320.0);
            behind.extend(gray_box(&f.image, (319, 321), (190, 420)));
            beside.extend(gray_box(&f.image, (280, 290), (190, 420)));
            beside.extend(gray_box(&f.image, (350, 360), (190, 420)));
        }
        let got_db = (median(behind) - median(beside)) / slope(&r);
        let want_db = 20.0 * (1.0 - s).log10();
        assert!(
            (got_db - want_db).abs() < 1.0,
            "T shadow {s}: {got_db:.2} dB, expected {want_db:.2}"
        );
    }
}

/// Mean over seeds of the wall's brightness per column (the brightest of +-2 rows around the
/// wall, one radius above the axis), for columns `u0..=u1`.
fn wall_profile(r: &RenderOptions, tip_u: f64, u0: i64, u1: i64) -> Vec<f64> {
    let plane = LinearPlane::default();
    let seeds = 6;
    let mut prof = vec![0.0; (u1 - u0 + 1) as usize];
    for seed in 0..seeds {
        let f = render_s_frame(
            &plane,
            r,
            &FrameSpec::with_needle(Some(s_needle([tip_u, 300.0]))),
            seed,
        );
        for (i, u) in (u0..=u1).enumerate() {
            let best = gray_box(&f.image, (u, u), (292, 296))
                .into_iter()
                .fold(0.0, f64::max);
            prof[i] += best / seeds as f64;
        }
    }
    prof
}

/// A bevel of 1.5 mm fades the echo before the labelled tip: 0.2-0.6 mm behind the tip the
/// wall is 6 dB or more weaker than without it, 2.5 mm behind it equals the blunt needle's,
/// and the label stays at the true tip.
#[test]
fn bevel_fades_the_echo_before_the_labelled_tip() {
    let blunt = RenderOptions {
        needle_echo_db: 20.0,
        ..plain()
    };
    let bevelled = RenderOptions {
        tip_falloff_mm: 1.5,
        ..blunt
    };
    let tip = 500.0;
    let f = render_s_frame(
        &LinearPlane::default(),
        &bevelled,
        &FrameSpec::with_needle(Some(s_needle([tip, 300.0]))),
        1,
    );
    assert_eq!(f.axis_px, Some([tip, 300.0]));
    let (a, b) = (
        wall_profile(&blunt, tip, 440, 500),
        wall_profile(&bevelled, tip, 440, 500),
    );
    let mean = |p: &[f64], from: usize, to: usize| p[from..=to].iter().sum::<f64>() / (to - from + 1) as f64;
    // index i is column 440 + i: 2-6 px behind the tip is i = 54..=58
    let near = (mean(&a, 54, 58) - mean(&b, 54, 58)) / slope(&blunt);
    assert!(near >= 6.0, "bevel: only {near:.1} dB weaker just behind the tip");
    let far = (mean(&a, 0, 25) - mean(&b, 0, 25)) / slope(&blunt);
    assert!(
        far.abs() < 1.5,
        "bevel: {far:.1} dB weaker 3.5-6 mm behind the tip"
    );
    // where the echo falls 6 dB under the shaft's level: at the tip blunt, well before it bevelled
    let shaft = mean(&a, 0, 25);
    let end = |p: &[f64]| {
        p.iter()
            .rposition(|g| *g >= shaft - 6.0 * slope(&blunt))
            .unwrap_or(0) as f64
            + 440.0
    };
    assert!(end(&a) >= tip - 3.0, "blunt echo ends at {}", end(&a));
    assert!(
        end(&b) <= tip - 5.0,
        "bevelled echo ends at {}, tip {tip}",
        end(&b)
    );
}

/// Median brightness (dB over the plain look's) of rows `v0..=v1` under a needle at v = 300.
fn rows_db(r: &RenderOptions, v: (i64, i64)) -> f64 {
    let plane = LinearPlane::default();
    let mut g = Vec::new();
    for seed in 0..3 {
        let f = render_s_frame(
            &plane,
            r,
            &FrameSpec::with_needle(Some(s_needle([600.0, 300.0]))),
            seed,
        );
        g.extend(gray_box(&f.image, (150, 500), v));
    }
    median(g) / slope(r)
}

/// The comet tail brightens the band just behind the wall; the far wall adds an echo its
/// offset behind; reverberations add lines at their spacing, as many as drawn.
#[test]
fn comet_tail_far_wall_and_reverberations_show_where_they_should() {
    // the wall echo is at v = 300 - 6.35; behind it at 0.4-1.2 mm the ring-down
    let base = RenderOptions {
        needle_echo_db: 20.0,
        ..plain()
    };
    let comet = RenderOptions {
        comet_tail: true,
        ring_down_db: -12.0,
        ring_down_mm: 2.0,
        ..base
    };
    let gain = rows_db(&comet, (298, 306)) - rows_db(&base, (298, 306));
    assert!(gain > 4.0, "comet tail: only {gain:.1} dB behind the wall");
    // far wall 0.8 diameters (10.2 px) behind the wall, at -3 dB
    let far = RenderOptions {
        far_wall: Some(FarWall {
            level_db: -3.0,
            offset_diameters: 0.8,
        }),
        ..base
    };
    let at = (303, 305);
    let gain = rows_db(&far, at) - rows_db(&base, at);
    assert!(gain > 10.0, "far wall: only {gain:.1} dB at its offset");
    // two reverberation lines 0.7 diameters (8.9 px) apart: lines 1 and 2 bright, 3 not
    let rev = RenderOptions {
        reverb_count: 2,
        reverb_decay_db: 4.0,
        reverb_spacing_diameters: 0.7,
        ..base
    };
    let wall = 300.0 - 6.35;
    for k in 1..=3 {
        let v = (wall + k as f64 * 8.89).round() as i64;
        let gain = rows_db(&rev, (v - 1, v + 1)) - rows_db(&base, (v - 1, v + 1));
        if k <= 2 {
            assert!(gain > 8.0, "reverberation {k}: only {gain:.1} dB");
        } else {
            assert!(gain < 3.0, "reverberation {k} of 2: {gain:.1} dB");
        }
    }
}

/// A cyst is dark inside and brightens the tissue behind it by the attenuation the fluid spared.
#[test]
fn cyst_is_anechoic_with_posterior_enhancement() {
    let plane = LinearPlane::default();
    let r = plain();
    let (c, rad) = ([40.0, 20.0], 4.0);
    let mut spec = FrameSpec::with_needle(None);
    spec.tissue = TissueMap::uniform(1.0);
    spec.tissue.regions.push(truscal_sim::Ellipse {
        center_mm: c,
        semi_axes_mm: [rad, rad],
        angle_deg: 0.0,
        echogenicity: 0.01,
        capsule_echogenicity: 0.0,
        capsule_mm: 0.0,
    });
    let db_per_mm = 0.5;
    spec.decoys.push(Decoy::Cyst {
        center_mm: c,
        radius_mm: rad,
        enhancement_db_per_mm: db_per_mm,
    });
    let (mut inside, mut behind, mut beside, mut above) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for seed in 0..3 {
        let f = render_s_frame(&plane, &r, &spec, seed);
        inside.extend(gray_box(&f.image, (385, 415), (185, 215)));
        // behind the centre: chord 8 mm, +4 dB
        behind.extend(gray_box(&f.image, (395, 405), (260, 500)));
        beside.extend(gray_box(&f.image, (520, 600), (260, 500)));
        above.extend(gray_box(&f.image, (385, 415), (60, 120)));
    }
    let dark = (median(above.clone()) - median(inside)) / slope(&r);
    // (the inside clamps to black: 20 dB under tissue is below the display range)
    assert!(dark > 12.0, "cyst inside only {dark:.1} dB darker");
    let gain = (median(behind) - median(beside)) / slope(&r);
    let want = db_per_mm * 2.0 * rad;
    assert!(
        (gain - want).abs() < 1.5,
        "enhancement {gain:.1} dB, expected {want:.1}"
    );
}

fn small_random(seed: u64) -> SimOptions {
    SimOptions {
        stages: StageOptions::scaled(0.2),
        ..random(seed)
    }
}

/// The first seed from `from` whose draw satisfies `want`.
fn seed_with(from: u64, want: impl Fn(&Appearance) -> bool) -> u64 {
    (from..from + 200)
        .find(|s| want(&Appearance::draw(&random(*s))))
        .expect("a seed with the wanted draw")
}

fn read_labels(path: &std::path::Path) -> Vec<(String, Option<[f64; 2]>)> {
    let mut r = csv::Reader::from_path(path).expect("labels.csv");
    r.records()
        .map(|rec| {
            let rec = rec.expect("record");
            let uv = match (rec[2].parse::<f64>(), rec[3].parse::<f64>()) {
                (Ok(u), Ok(v)) => Some([u, v]),
                _ => None,
            };
            (rec[0].to_string(), uv)
        })
        .collect()
}

/// A screen-framed S image and a drawn fan without `apex_px`: the frames have the framed size,
/// black margins and the rendered image at the offset, the labels lie in it; the truth's framed
/// pixel at the offset is the rendered image's corner; the T frames are black outside the drawn
/// fan, whose apex lies on the probe's shaft. (That labels follow the framed truth exactly:
/// `labels_are_reproduced_by_projecting_the_truth` in tests/session.rs.)
#[test]
fn random_session_geometry_follows_the_screen_frame_and_the_fan() {
    let seed = seed_with(1, |a| {
        a.s_screen.is_some_and(|s| s.offset_px[0] >= 20) && !a.apex_in_session_toml
    });
    let dir = tempfile::tempdir().expect("tempdir");
    let report = simulate_session(&small_random(seed), dir.path()).expect("simulate");
    let a = report.appearance.expect("random");
    let sc = a.s_screen.expect("screen");
    let toml = std::fs::read_to_string(dir.path().join("session.toml")).expect("toml");
    assert!(!toml.contains("apex_px"), "apex given:\n{toml}");
    let s = report.truth.planes[&truscal_geometry::Plane::S];
    let corner = s.image_to_flange.0
        * s.spacing
            .pixel_to_plane_mm(sc.offset_px[0] as f64, sc.offset_px[1] as f64);
    let t = report.truth.planes[&truscal_geometry::Plane::T];
    // the T apex lies on the probe shaft (z_L axis) at z_L = 150 +- the 1.5 mm perturbation
    let apex = t.image_to_flange.0
        * t.spacing
            .pixel_to_plane_mm(a.t_plane.apex_px[0], a.t_plane.apex_px[1]);
    assert!(
        apex.x.abs() < 3.0 && apex.y.abs() < 3.0,
        "fan apex at {apex} in L"
    );
    // the rendered image's corner sits at about (0, 10, 60) in L (the nominal design)
    assert!(
        (corner - nalgebra::Point3::new(0.0, 10.0, 60.0)).norm() < 4.0,
        "S corner at {corner}"
    );
    let stage = dir.path().join("needle-translation");
    let mut checked = 0;
    for (image, uv) in read_labels(&stage.join("labels.csv")) {
        let img = image::open(stage.join(&image)).expect("png").to_luma8();
        assert_eq!([img.width(), img.height()], sc.size_px);
        // black margins
        let left = gray_box(
            &img,
            (0, sc.offset_px[0] as i64 - 8),
            (0, img.height() as i64 - 1),
        );
        assert!(left.iter().all(|g| *g == 0.0), "{image}: left margin not black");
        let top = gray_box(&img, (0, img.width() as i64 - 1), (0, sc.offset_px[1] as i64 - 1));
        assert!(top.iter().all(|g| *g == 0.0), "{image}: top margin not black");
        let inside = gray_box(
            &img,
            (sc.offset_px[0] as i64, sc.offset_px[0] as i64 + 799),
            (sc.offset_px[1] as i64, sc.offset_px[1] as i64 + 599),
        );
        let mean = inside.iter().sum::<f64>() / inside.len() as f64;
        assert!(mean > 15.0, "{image}: the rendered image is dark ({mean})");
        let Some([u, v]) = uv else { continue };
        assert!(u >= sc.offset_px[0] as f64 && v >= sc.offset_px[1] as f64);
        // the label is inside the rendered image, its own frame's pixels
        assert!(u <= (sc.offset_px[0] + 799) as f64 && v <= (sc.offset_px[1] + 599) as f64);
        checked += 1;
    }
    assert!(checked >= 3, "{checked} labelled needle-translation frames");
    let tdir = dir.path().join("probe-rotation");
    for (image, _) in read_labels(&tdir.join("labels.csv")).into_iter().take(3) {
        let img = image::open(tdir.join(&image)).expect("png").to_luma8();
        let (mut outside_lit, mut inside_dark, mut inside) = (0, 0, 0);
        for (u, v, px) in img.enumerate_pixels() {
            let (uf, vf) = (u as f64, v as f64);
            let margin = [(1.5, 0.0), (-1.5, 0.0), (0.0, 1.5), (0.0, -1.5)];
            let all_in = margin
                .iter()
                .all(|(du, dv)| fan_contains(&a.t_plane, uf + du, vf + dv));
            let all_out = margin
                .iter()
                .all(|(du, dv)| !fan_contains(&a.t_plane, uf + du, vf + dv));
            if all_out && px.0[0] > 0 {
                outside_lit += 1;
            }
            if all_in {
                inside += 1;
                inside_dark += (px.0[0] == 0) as usize;
            }
        }
        assert_eq!(outside_lit, 0, "{image}: lit pixels outside the drawn fan");
        // (speckle nulls clamp to black: a few in ten inside, every pixel outside)
        assert!(
            inside_dark < inside / 4,
            "{image}: {inside_dark} of {inside} fan pixels black"
        );
    }
}
