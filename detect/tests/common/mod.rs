//! Synthetic B-mode frames for the detector tests, with the true needle-axis pixel.
//!
//! Physics-like on purpose (the detector must not be tuned to a toy): complex Gaussian tissue
//! scatterers times an echogenicity map and acoustic shadows, coherent specular echoes (the needle
//! wall nearest the transducer, half a diameter off the axis, with reverberation lines one diameter
//! apart along the beam), a separable Gaussian point-spread function (axial sigma ~1.5 px, lateral
//! ~4 px), envelope, log compression (55 dB over 0..255, tissue at gray 70). Decoys: a straight
//! tissue reflector with both ends inside the image, calcifications (strong scatterer clusters with
//! a shadow), a bright curved boundary, an anechoic region and crisp screen text.
//!
//! A scene's [`Look`] sets its appearance: [`Look::CLEAN`] is the fixed look above;
//! [`Scene::random_look_s`] and [`Scene::random_look_t`] draw one per scene from the same
//! ranges as the simulator's random appearance (see [`look`]), so detector tests can run
//! over many appearances.
#![allow(dead_code)]

mod clutter;
pub mod look;

use image::GrayImage;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use clutter::{add_clutter, rng_for_clutter, Canvas};
pub use look::{Fan, Look};

/// Dynamic range of the log compression, dB.
pub const RANGE_DB: f64 = 55.0;
/// Gray level of the tissue reference amplitude.
pub const TISSUE_GRAY: f64 = 70.0;
/// Needle radius, pixels (1.27 mm needle at 0.1 mm/px).
pub const S_RADIUS_PX: f64 = 6.35;
/// Needle radius in the T plane, pixels (1.27 mm at 0.12 mm/px).
pub const T_RADIUS_PX: f64 = 5.29;
/// T fan apex, pixels.
pub const APEX: (f64, f64) = (320.0, -80.0);

/// What to put in a frame.
#[derive(Debug, Clone, Copy)]
pub struct Scene {
    /// Needle: axis tip (S) or axis crossing (T) `(u, v)` and, for S, the angle in degrees
    /// (pixels of the rendered image; an S label inside a screen frame adds its offset).
    pub needle: Option<((f64, f64), f64)>,
    /// Needle echo over tissue, dB.
    pub needle_db: f64,
    /// Add decoys.
    pub decoys: bool,
    /// How the frame looks.
    pub look: Look,
}

struct Field {
    w: usize,
    h: usize,
    re: Vec<f32>,
    im: Vec<f32>,
}

impl Field {
    fn new(w: usize, h: usize) -> Field {
        Field {
            w,
            h,
            re: vec![0.0; w * h],
            im: vec![0.0; w * h],
        }
    }

    /// Adds a real (phase 0) point echo at a fractional position, bilinearly.
    fn splat(&mut self, u: f64, v: f64, amp: f64) {
        let (u0, v0) = (u.floor(), v.floor());
        let (fu, fv) = (u - u0, v - v0);
        for (du, wu) in [(0.0, 1.0 - fu), (1.0, fu)] {
            for (dv, wv) in [(0.0, 1.0 - fv), (1.0, fv)] {
                let (x, y) = (u0 + du, v0 + dv);
                if x >= 0.0 && y >= 0.0 && (x as usize) < self.w && (y as usize) < self.h {
                    self.re[y as usize * self.w + x as usize] += (amp * wu * wv) as f32;
                }
            }
        }
    }
}

fn kernel(sigma: f64) -> Vec<f32> {
    let r = (3.0 * sigma).ceil() as i64;
    (-r..=r)
        .map(|i| (-(i * i) as f64 / (2.0 * sigma * sigma)).exp() as f32)
        .collect()
}

fn convolve(data: &mut [f32], w: usize, h: usize, kx: &[f32], ky: &[f32]) {
    let (rx, ry) = ((kx.len() / 2) as i64, (ky.len() / 2) as i64);
    let mut tmp = vec![0.0f32; w * h];
    for y in 0..h {
        for x in 0..w {
            let mut s = 0.0;
            for (j, &k) in kx.iter().enumerate() {
                let xx = x as i64 + j as i64 - rx;
                if xx >= 0 && (xx as usize) < w {
                    s += k * data[y * w + xx as usize];
                }
            }
            tmp[y * w + x] = s;
        }
    }
    for y in 0..h {
        for x in 0..w {
            let mut s = 0.0;
            for (j, &k) in ky.iter().enumerate() {
                let yy = y as i64 + j as i64 - ry;
                if yy >= 0 && (yy as usize) < h {
                    s += k * tmp[yy as usize * w + x];
                }
            }
            data[y * w + x] = s;
        }
    }
}

struct Psf {
    kx: Vec<f32>,
    ky: Vec<f32>,
    /// RMS envelope of unit tissue.
    reference: f64,
    /// Peak response to a unit point.
    point_peak: f64,
    /// Peak response to a horizontal line of unit density per pixel.
    line_peak: f64,
}

fn psf(lat_sigma: f64, ax_sigma: f64) -> Psf {
    let kx = kernel(lat_sigma);
    let ky = kernel(ax_sigma);
    let sx2: f64 = kx.iter().map(|&k| f64::from(k * k)).sum();
    let sy2: f64 = ky.iter().map(|&k| f64::from(k * k)).sum();
    let sx: f64 = kx.iter().map(|&k| f64::from(k)).sum();
    Psf {
        reference: (2.0 * sx2 * sy2).sqrt(),
        point_peak: 1.0,
        line_peak: sx,
        kx,
        ky,
    }
}

fn gray(field: &Field, p: &Psf, look: &Look, rng: &mut ChaCha8Rng) -> GrayImage {
    let mut img = GrayImage::new(field.w as u32, field.h as u32);
    for (i, px) in img.pixels_mut().enumerate() {
        let e =
            f64::from(field.re[i]).hypot(f64::from(field.im[i])) + 1e-3 * p.reference * rng.random::<f64>();
        let g = look.tissue_gray + 255.0 / look.range_db * 20.0 * (e / p.reference).log10();
        px[0] = g.clamp(0.0, 255.0) as u8;
    }
    img
}

/// Complex Gaussian tissue with echogenicity `ech(u, v)` (power) and transmission `tr`; with a
/// scatterer fraction below 1, only that fraction of the pixels (at random) holds a scatterer,
/// `1 / sqrt(fraction)` stronger.
fn tissue(f: &mut Field, rng: &mut ChaCha8Rng, ech: impl Fn(f64, f64) -> f64, tr: &[f32], fraction: f64) {
    let sparse = fraction < 1.0;
    let boost = if sparse {
        1.0 / fraction.max(1e-6).sqrt()
    } else {
        1.0
    };
    for y in 0..f.h {
        for x in 0..f.w {
            let mut a = (ech(x as f64, y as f64).max(0.0)).sqrt() * f64::from(tr[y * f.w + x]);
            if sparse {
                a *= if rng.random::<f64>() < fraction {
                    boost
                } else {
                    0.0
                };
            }
            let (r, i): (f64, f64) = (StandardNormal.sample(rng), StandardNormal.sample(rng));
            f.re[y * f.w + x] += (a * r) as f32;
            f.im[y * f.w + x] += (a * i) as f32;
        }
    }
}

/// Crisp screen text: rows of small glyph-like bright strokes (drawn after compression).
fn text(img: &mut GrayImage, x0: u32, y0: u32, rng: &mut ChaCha8Rng) {
    for row in 0..3u32 {
        for ch in 0..8u32 {
            let (gx, gy) = (x0 + ch * 8, y0 + row * 14);
            for _ in 0..6 {
                let (a, b) = (rng.random_range(0..6u32), rng.random_range(0..9u32));
                let horiz = rng.random::<bool>();
                for k in 0..4 {
                    let (x, y) = if horiz {
                        (gx + (a + k).min(5), gy + b)
                    } else {
                        (gx + a, gy + (b + k).min(9))
                    };
                    if x < img.width() && y < img.height() {
                        img.put_pixel(x, y, image::Luma([250]));
                    }
                }
            }
        }
    }
}

/// An S-plane frame (800 x 600, linear array, beams down the columns; inside a larger black
/// frame when the look has a screen) and its label.
pub fn s_frame(scene: &Scene, seed: u64) -> (GrayImage, Option<(f64, f64)>) {
    let (w, h) = (800usize, 600usize);
    let look = &scene.look;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let p = match look.psf_px {
        Some((lat, ax)) => psf(lat, ax),
        None => psf(4.0, 1.5),
    };
    let mut spec = Field::new(w, h);
    let mut tr = vec![1.0f32; w * h];
    let shadow = |tr: &mut [f32], u: f64, v_start: f64, strength: f32| {
        if u >= 0.0 && (u as usize) < w {
            for y in (v_start.max(0.0) as usize)..h {
                let ramp = ((y as f64 - v_start) / 3.0).clamp(0.0, 1.0) as f32;
                let t = &mut tr[y * w + u as usize];
                *t = t.min(1.0 - strength * ramp);
            }
        }
    };
    let mut label = None;
    // a point of the needle's axis (random looks put clutter on it)
    let mut on_needle = None;
    let line_density =
        |db: f64| 10f64.powf(db / 20.0) * p.reference / (p.line_peak * p.ky[p.ky.len() / 2] as f64);
    if let Some(((tu, tv), ang)) = scene.needle {
        let (s, c) = ang.to_radians().sin_cos();
        let r = S_RADIUS_PX;
        // wall nearest the transducer: one radius from the axis, perpendicular to the needle
        let (eu, ev) = (tu + r * s, tv - r * c);
        let density = line_density(scene.needle_db);
        let reverb = 10f64.powf(-look.reverb_decay_db / 20.0);
        let comet = look.comet.map(|(db, mm)| {
            let decay_px = mm / look::S_MM_PER_PX;
            let ky_sum: f64 = p.ky.iter().map(|&k| f64::from(k)).sum();
            (10f64.powf(db / 20.0) * 0.5 / ky_sum, decay_px)
        });
        let step = 0.25;
        let mut t = 0.0;
        loop {
            let (u, v) = (eu - t * c, ev - t * s);
            if u < -20.0 || v < -20.0 || v > h as f64 + 20.0 {
                break;
            }
            let amp = density * step * look.bevel(t * look::S_MM_PER_PX);
            spec.splat(u, v, amp);
            let mut ra = amp;
            for k in 1..=look.reverbs {
                ra *= reverb;
                spec.splat(u, v + 2.0 * r * look.reverb_spacing * k as f64, ra);
            }
            if let Some((db, off)) = look.far_wall {
                spec.splat(u, v + 2.0 * r * off, amp * 10f64.powf(db / 20.0));
            }
            if let Some((g, decay_px)) = comet {
                let mut j = 1.0;
                while j * 0.5 < 5.0 * decay_px {
                    spec.splat(u, v + j * 0.5, amp * g * (-j * 0.5 / decay_px).exp());
                    j += 1.0;
                }
            }
            if ((t / step).round() as usize).is_multiple_of(4) {
                shadow(&mut tr, u.round(), v + 2.0 * r, look.shadow as f32);
            }
            t += step;
        }
        label = Some((tu, tv));
        let back = rng_for_clutter(seed).random_range(0.0..120.0);
        on_needle = Some((tu - back * c, tv - back * s));
    }
    let mut ech_regions: Vec<(f64, f64, f64, f64, f64)> = Vec::new(); // (cu, cv, au, av, echo)
    if scene.decoys {
        // straight reflector, both ends inside, 20-28 dB, within +-15 deg
        let (cx, cy) = (rng.random_range(200.0..600.0), rng.random_range(150.0..500.0));
        let len = rng.random_range(120.0..320.0);
        let a: f64 = rng.random_range(-15.0f64..15.0).to_radians();
        let dens = 10f64.powf(rng.random_range(20.0..28.0) / 20.0) * p.reference
            / (p.line_peak * p.ky[p.ky.len() / 2] as f64);
        let mut t = -0.5 * len;
        while t < 0.5 * len {
            let (u, v) = (cx + t * a.cos(), cy + t * a.sin());
            spec.splat(u, v, dens * 0.25);
            shadow(&mut tr, u.round(), v + 2.0, 0.3);
            t += 0.25;
        }
        // calcifications
        for _ in 0..2 {
            let (cx, cy) = (rng.random_range(100.0..700.0), rng.random_range(100.0..550.0));
            let rad = rng.random_range(3.0..10.0);
            let amp = 10f64.powf(rng.random_range(22.0..32.0) / 20.0) * p.reference;
            for _ in 0..30 {
                let (du, dv) = (rng.random_range(-rad..rad), rng.random_range(-rad..rad));
                if du * du + dv * dv <= rad * rad {
                    spec.splat(cx + du, cy + dv, amp * 0.3);
                }
            }
            for u in (cx - rad) as i64..=(cx + rad) as i64 {
                shadow(&mut tr, u as f64, cy + rad, 0.7);
            }
        }
        // bright curved boundary (an arc of a large circle)
        let (ac, ar) = (
            (rng.random_range(100.0..700.0), rng.random_range(700.0..900.0)),
            rng.random_range(350.0..500.0),
        );
        let dens = 10f64.powf(22.0 / 20.0) * p.reference / (p.line_peak * p.ky[p.ky.len() / 2] as f64);
        let mut phi: f64 = -0.9;
        while phi < 0.9 {
            let (u, v) = (ac.0 + ar * phi.sin(), ac.1 - ar * phi.cos());
            spec.splat(u, v, dens * 0.25 * phi.cos().powi(4));
            phi += 0.25 / ar;
        }
        // anechoic region
        ech_regions.push((
            rng.random_range(150.0..650.0),
            rng.random_range(150.0..450.0),
            80.0,
            50.0,
            0.03,
        ));
    }
    if look.random {
        let mut canvas = Canvas {
            spec: &mut spec,
            tr: &mut tr,
            w,
            h,
            line_density: &line_density,
            point_amp: p.reference / p.point_peak,
            beam: &|_, _| (0.0, 1.0),
            inside: &|u, v| u >= 0.0 && v >= 0.0 && u < w as f64 && v < h as f64,
            mm_per_px: look::S_MM_PER_PX,
        };
        let cysts = add_clutter(&mut canvas, scene, on_needle, &mut rng_for_clutter(seed ^ 1));
        ech_regions.extend(cysts.iter().map(|&(u, v, r, e)| (u, v, r, r, e)));
    }
    let ech = |u: f64, v: f64| {
        for &(cu, cv, au, av, e) in &ech_regions {
            if ((u - cu) / au).powi(2) + ((v - cv) / av).powi(2) < 1.0 {
                return e;
            }
        }
        1.0
    };
    let mut field = Field::new(w, h);
    tissue(&mut field, &mut rng, ech, &tr, look.scatterer_fraction);
    for i in 0..w * h {
        field.re[i] += spec.re[i];
    }
    convolve(&mut field.re, w, h, &p.kx, &p.ky);
    convolve(&mut field.im, w, h, &p.kx, &p.ky);
    let mut img = gray(&field, &p, look, &mut rng);
    if scene.decoys {
        text(&mut img, 700, 20, &mut rng);
    }
    match look.screen {
        Some(sc) => {
            let mut framed = GrayImage::new(sc.size.0, sc.size.1);
            image::imageops::replace(&mut framed, &img, i64::from(sc.offset.0), i64::from(sc.offset.1));
            let label = label.map(|(u, v)| (u + f64::from(sc.offset.0), v + f64::from(sc.offset.1)));
            (framed, label)
        }
        None => (img, label),
    }
}

/// Whether `(u, v)` lies in the T fan (apex [`APEX`], half-angle 65 deg, from 10 mm = 83 px).
pub fn in_fan(u: f64, v: f64) -> bool {
    let (du, dv) = (u - APEX.0, v - APEX.1);
    let r = du.hypot(dv);
    r >= 83.0 && du.atan2(dv).abs() <= 65f64.to_radians()
}

/// A T-plane frame (640 x 480, convex fan, black outside) and its label (the axis crossing).
pub fn t_frame(scene: &Scene, seed: u64) -> (GrayImage, Option<(f64, f64)>) {
    let (w, h) = (640usize, 480usize);
    let look = &scene.look;
    let fan = look.fan;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let p = match look.psf_px {
        Some((lat, ax)) => psf(lat, ax),
        None => psf(3.0, 1.25),
    };
    let mut spec = Field::new(w, h);
    let mut tr = vec![1.0f32; w * h];
    let radial = |u: f64, v: f64| fan.radial(u, v);
    let shadow = |tr: &mut [f32], u: f64, v: f64, half: f64, strength: f32| {
        let (du, dv) = radial(u, v);
        let mut t = 0.0;
        while t < 600.0 {
            for k in -(half as i64)..=half as i64 {
                let (x, y) = (u + t * du - k as f64 * dv, v + t * dv + k as f64 * du);
                if x >= 0.0 && y >= 0.0 && (x as usize) < w && (y as usize) < h {
                    let ramp = (t / 3.0).min(1.0) as f32;
                    let i = y as usize * w + x as usize;
                    tr[i] = tr[i].min(1.0 - strength * ramp);
                }
            }
            t += 0.5;
        }
    };
    let mut label = None;
    let mut on_needle = None;
    if let Some(((tu, tv), _)) = scene.needle {
        let (du, dv) = radial(tu, tv);
        let r = T_RADIUS_PX;
        let (eu, ev) = (tu - r * du, tv - r * dv);
        // the bevel, seen through about 1 mm of elevation beam behind the cut
        let bevel = look.bevel(look.t_behind_tip_mm + 1.0);
        let amp = 10f64.powf(scene.needle_db / 20.0) * p.reference / p.point_peak * bevel;
        spec.splat(eu, ev, amp);
        let mut ra = amp;
        let reverb = 10f64.powf(-look.reverb_decay_db / 20.0);
        for k in 1..=look.reverbs {
            ra *= reverb;
            let d = 2.0 * r * look.reverb_spacing * k as f64;
            spec.splat(eu + d * du, ev + d * dv, ra);
        }
        if let Some((db, off)) = look.far_wall {
            let d = 2.0 * r * off;
            spec.splat(eu + d * du, ev + d * dv, amp * 10f64.powf(db / 20.0));
        }
        if let Some((db, mm)) = look.comet {
            let decay_px = mm / look::T_MM_PER_PX;
            let ky_sum: f64 = p.ky.iter().map(|&k| f64::from(k)).sum();
            let g = 10f64.powf(db / 20.0) * 0.5 / ky_sum;
            let mut j = 1.0;
            while j * 0.5 < 5.0 * decay_px {
                let d = j * 0.5;
                spec.splat(eu + d * du, ev + d * dv, amp * g * (-d / decay_px).exp());
                j += 1.0;
            }
        }
        shadow(&mut tr, tu + r * du, tv + r * dv, r, (look.shadow * bevel) as f32);
        label = Some((tu, tv));
        on_needle = Some((tu, tv));
    }
    let mut regions: Vec<(f64, f64, f64, f64)> = Vec::new();
    if scene.decoys {
        for _ in 0..2 {
            let (cx, cy) = loop {
                let c = (rng.random_range(80.0..560.0), rng.random_range(60.0..440.0));
                if fan.contains(c.0, c.1) {
                    break c;
                }
            };
            let rad = rng.random_range(2.5..8.0);
            let amp = 10f64.powf(rng.random_range(22.0..32.0) / 20.0) * p.reference;
            for _ in 0..25 {
                let (du, dv) = (rng.random_range(-rad..rad), rng.random_range(-rad..rad));
                if du * du + dv * dv <= rad * rad {
                    spec.splat(cx + du, cy + dv, amp * 0.3);
                }
            }
            shadow(&mut tr, cx, cy + rad, rad, 0.7);
        }
        // bright boundary: an arc around the apex (across the beams)
        let (rr, a0) = (rng.random_range(200.0..450.0), rng.random_range(-0.6f64..0.2));
        let amp = 10f64.powf(24.0 / 20.0) * p.reference / p.line_peak;
        let mut phi = a0;
        while phi < a0 + 0.5 {
            spec.splat(
                fan.apex.0 + rr * phi.sin(),
                fan.apex.1 + rr * phi.cos(),
                amp * 0.25,
            );
            phi += 0.25 / rr;
        }
        regions.push((
            rng.random_range(200.0..440.0),
            rng.random_range(150.0..400.0),
            50.0,
            0.03,
        ));
    }
    if look.random {
        let line_density =
            |db: f64| 10f64.powf(db / 20.0) * p.reference / (p.line_peak * p.ky[p.ky.len() / 2] as f64);
        let mut canvas = Canvas {
            spec: &mut spec,
            tr: &mut tr,
            w,
            h,
            line_density: &line_density,
            point_amp: p.reference / p.point_peak,
            beam: &|u, v| fan.radial(u, v),
            inside: &|u, v| fan.contains(u, v) && u < w as f64 && v < h as f64 && u >= 0.0 && v >= 0.0,
            mm_per_px: look::T_MM_PER_PX,
        };
        regions.extend(add_clutter(
            &mut canvas,
            scene,
            on_needle,
            &mut rng_for_clutter(seed ^ 1),
        ));
    }
    let ech = |u: f64, v: f64| {
        if !fan.contains(u, v) {
            return 0.0;
        }
        for &(cu, cv, rad, e) in &regions {
            if (u - cu).hypot(v - cv) < rad {
                return e;
            }
        }
        1.0
    };
    let mut field = Field::new(w, h);
    tissue(&mut field, &mut rng, ech, &tr, look.scatterer_fraction);
    for i in 0..w * h {
        field.re[i] += spec.re[i];
    }
    convolve(&mut field.re, w, h, &p.kx, &p.ky);
    convolve(&mut field.im, w, h, &p.kx, &p.ky);
    let mut img = gray(&field, &p, look, &mut rng);
    for (i, px) in img.pixels_mut().enumerate() {
        if !fan.contains((i % w) as f64, (i / w) as f64) {
            px[0] = 0;
        }
    }
    if scene.decoys {
        text(&mut img, 560, 400, &mut rng);
        text(&mut img, 10, 10, &mut rng);
    }
    (img, label)
}

/// Random S scene: tip within the image, angle within +-15 deg.
pub fn random_s_scene(rng: &mut ChaCha8Rng, needle: bool, decoys: bool) -> Scene {
    let tip = (rng.random_range(250.0..700.0), rng.random_range(120.0..480.0));
    let ang = rng.random_range(-15.0..15.0);
    Scene {
        needle: needle.then_some((tip, ang)),
        needle_db: 30.0,
        decoys,
        look: Look::CLEAN,
    }
}

/// Random T scene: crossing inside the fan.
pub fn random_t_scene(rng: &mut ChaCha8Rng, needle: bool, decoys: bool) -> Scene {
    let c = loop {
        let c = (rng.random_range(100.0..540.0), rng.random_range(60.0..440.0));
        if in_fan(c.0, c.1) && c.1 > 40.0 {
            break c;
        }
    };
    Scene {
        needle: needle.then_some((c, 0.0)),
        needle_db: 30.0,
        decoys,
        look: Look::CLEAN,
    }
}

impl Scene {
    /// An S scene of randomised appearance ([`Look::random`], needle echo 6-25 dB): tip within
    /// the image, angle within +-15 deg, no fixed decoys (the look's clutter instead).
    pub fn random_look_s(rng: &mut ChaCha8Rng, needle: bool) -> Scene {
        let look = Look::random(rng, look::S_MM_PER_PX, (800, 600));
        let tip = (rng.random_range(250.0..700.0), rng.random_range(120.0..480.0));
        let ang = rng.random_range(-15.0..15.0);
        Scene {
            needle: needle.then_some((tip, ang)),
            needle_db: rng.random_range(6.0..=25.0),
            decoys: false,
            look,
        }
    }

    /// A T scene of randomised appearance (its own fan: pass [`Scene::apex`] to the detector):
    /// the crossing inside the fan, at least 3 mm inside its edges.
    pub fn random_look_t(rng: &mut ChaCha8Rng, needle: bool) -> Scene {
        let look = Look::random(rng, look::T_MM_PER_PX, (800, 600));
        let f = look.fan;
        let c = loop {
            let c = (rng.random_range(60.0..580.0), rng.random_range(40.0..440.0));
            let margin = 25.0;
            let inner = Fan {
                radius_px: f.radius_px + margin,
                half_angle_deg: f.half_angle_deg - 5.0,
                ..f
            };
            if inner.contains(c.0, c.1) {
                break c;
            }
        };
        Scene {
            needle: needle.then_some((c, 0.0)),
            needle_db: rng.random_range(6.0..=25.0),
            decoys: false,
            look,
        }
    }

    /// The T fan's apex of this scene, pixels.
    pub fn apex(&self) -> (f64, f64) {
        self.look.fan.apex
    }
}

/// Errors summary: (median, p95) of `errs` (px).
pub fn median_p95(errs: &mut [f64]) -> (f64, f64) {
    errs.sort_by(f64::total_cmp);
    let q = |p: f64| {
        errs.get(((errs.len() as f64 - 1.0) * p).round() as usize)
            .copied()
            .unwrap_or(f64::INFINITY)
    };
    (q(0.5), q(0.95))
}
