//! Clutter of the randomised look (see [`super::look`]): curved boundaries, cysts with posterior
//! enhancement, calcifications, weak spots, and needle-strength clutter in needle-free frames.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::look;
use super::{Field, Scene};

/// Where clutter is drawn: the frame's fields and geometry.
pub(super) struct Canvas<'a> {
    pub(super) spec: &'a mut Field,
    pub(super) tr: &'a mut [f32],
    pub(super) w: usize,
    pub(super) h: usize,
    /// Amplitude per pixel of a line `db` over tissue.
    pub(super) line_density: &'a dyn Fn(f64) -> f64,
    /// Amplitude of a point 0 dB over tissue.
    pub(super) point_amp: f64,
    /// Unit beam direction through a pixel.
    pub(super) beam: &'a dyn Fn(f64, f64) -> (f64, f64),
    /// Whether a pixel is imaged.
    pub(super) inside: &'a dyn Fn(f64, f64) -> bool,
    pub(super) mm_per_px: f64,
}

impl Canvas<'_> {
    /// A random imaged pixel.
    fn random_point(&self, rng: &mut ChaCha8Rng) -> (f64, f64) {
        let mut p = (0.5 * self.w as f64, 0.5 * self.h as f64);
        for _ in 0..60 {
            p = (
                rng.random_range(0.03..0.97) * self.w as f64,
                rng.random_range(0.05..0.97) * self.h as f64,
            );
            if (self.inside)(p.0, p.1) {
                break;
            }
        }
        p
    }

    /// A shadow of `strength` behind `(u, v)` along the beam, `half` pixels each side.
    fn shadow(&mut self, u: f64, v: f64, half: f64, strength: f64) {
        let (du, dv) = (self.beam)(u, v);
        let (w, h) = (self.w, self.h);
        let mut t = 0.0;
        while t < 800.0 {
            for k in -(half as i64)..=half as i64 {
                let (x, y) = (u + t * du - k as f64 * dv, v + t * dv + k as f64 * du);
                if x >= 0.0 && y >= 0.0 && (x as usize) < w && (y as usize) < h {
                    let ramp = (t / 3.0).min(1.0);
                    let i = y as usize * w + x as usize;
                    self.tr[i] = self.tr[i].min((1.0 - strength * ramp) as f32);
                }
            }
            t += 0.5;
        }
    }

    /// A specular arc of the circle about `c` of radius `rad` px, `half_deg` about the part
    /// facing the array, `db` over tissue head-on (directivity cos^2).
    fn arc(&mut self, c: (f64, f64), rad: f64, half_deg: f64, db: f64) {
        let b = (self.beam)(c.0, c.1);
        let facing = (-b.1).atan2(-b.0);
        let dens = (self.line_density)(db);
        let dphi = 0.25 / rad;
        let mut phi = facing - half_deg.to_radians();
        while phi < facing + half_deg.to_radians() {
            let (u, v) = (c.0 + rad * phi.cos(), c.1 + rad * phi.sin());
            if (self.inside)(u, v) {
                let bb = (self.beam)(u, v);
                let dir = (phi.cos() * bb.0 + phi.sin() * bb.1).powi(2);
                self.spec.splat(u, v, dens * 0.25 * dir);
            }
            phi += dphi;
        }
    }

    /// A straight specular segment centred at `c`, `len` px, at `angle` from the beam's
    /// perpendicular, `db` over tissue.
    fn segment(&mut self, c: (f64, f64), len: f64, angle: f64, db: f64) {
        let b = (self.beam)(c.0, c.1);
        let a = angle - b.0.atan2(b.1);
        let (s, co) = a.sin_cos();
        let dens = (self.line_density)(db);
        let mut t = -0.5 * len;
        while t < 0.5 * len {
            let (u, v) = (c.0 + t * co, c.1 + t * s);
            if (self.inside)(u, v) {
                self.spec.splat(u, v, dens * 0.25);
            }
            t += 0.25;
        }
    }

    /// A compact echo: `n` scatterers within `rad` px of `c`, `db` over tissue in all, and a
    /// shadow of `shadow` behind.
    fn echo(&mut self, rng: &mut ChaCha8Rng, c: (f64, f64), rad: f64, n: u32, db: f64, shadow: f64) {
        let amp = 10f64.powf(db / 20.0) * self.point_amp / f64::from(n.max(1)).sqrt();
        for _ in 0..n.max(1) {
            let (du, dv) = if n <= 1 {
                (0.0, 0.0)
            } else {
                (rng.random_range(-rad..=rad), rng.random_range(-rad..=rad))
            };
            self.spec.splat(c.0 + du, c.1 + dv, amp);
        }
        if shadow > 0.0 {
            let (bu, bv) = (self.beam)(c.0, c.1);
            self.shadow(c.0 + rad * bu, c.1 + rad * bv, rad.max(1.0), shadow);
        }
    }

    /// A cyst's posterior enhancement: beams through the disc gain the attenuation spared over
    /// their chord (`db_per_mm`, round trip).
    fn enhance(&mut self, c: (f64, f64), rad: f64, db_per_mm: f64) {
        let (du, dv) = (self.beam)(c.0, c.1);
        let (w, h) = (self.w, self.h);
        let mut gain = vec![1.0f32; w * h];
        for k in -(rad as i64)..=rad as i64 {
            let kk = k as f64;
            let half = (rad * rad - kk * kk).max(0.0).sqrt();
            let g = 10f64.powf((db_per_mm * 2.0 * half * self.mm_per_px).min(12.0) / 20.0) as f32;
            let (x0, y0) = (c.0 - kk * dv + half * du, c.1 + kk * du + half * dv);
            let mut t = 0.0;
            while t < 800.0 {
                let (x, y) = (x0 + t * du, y0 + t * dv);
                if x >= 0.0 && y >= 0.0 && (x as usize) < w && (y as usize) < h {
                    let i = y as usize * w + x as usize;
                    gain[i] = gain[i].max(1.0 + (g - 1.0) * (t / 3.0).min(1.0) as f32);
                }
                t += 0.5;
            }
        }
        for (t, g) in self.tr.iter_mut().zip(gain) {
            *t *= g;
        }
    }
}

/// The clutter generator of a frame (its own stream: the clean look's draws stay as they were).
pub(super) fn rng_for_clutter(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed ^ 0xc1a7_7e75_eed0_0001)
}

/// Draws the look's clutter into `c` (see [`look`]): boundaries, cysts (returned as anechoic
/// discs `(u, v, radius, echogenicity)`), calcifications, weak spots and, without a needle,
/// clutter as strong as one.
pub(super) fn add_clutter(
    c: &mut Canvas,
    scene: &Scene,
    on_needle: Option<(f64, f64)>,
    rng: &mut ChaCha8Rng,
) -> Vec<(f64, f64, f64, f64)> {
    let look = &scene.look;
    let cl = look.clutter;
    let mm_per_px = c.mm_per_px;
    let px = |mm: f64| mm / mm_per_px;
    for i in 0..cl.boundaries {
        let rad = px(rng.random_range(15.0..50.0));
        let half: f64 = rng.random_range(20.0..60.0);
        let db = scene.needle_db + 20.0 * rng.random_range(0.2f64..=0.6).log10();
        let centre = match on_needle {
            // through the needle point: a part of the arc near the side facing the array
            Some(n) if i == 0 && cl.boundary_on_needle => {
                let b = (c.beam)(n.0, n.1);
                let phi = (-b.1).atan2(-b.0) + rng.random_range(-0.8..0.8) * half.to_radians();
                (n.0 - rad * phi.cos(), n.1 - rad * phi.sin())
            }
            _ => {
                let p = c.random_point(rng);
                let b = (c.beam)(p.0, p.1);
                (p.0 + rad * b.0, p.1 + rad * b.1)
            }
        };
        c.arc(centre, rad, half, db);
    }
    let mut cysts = Vec::new();
    for i in 0..cl.cysts {
        let rad = px(rng.random_range(1.5..6.0));
        let centre = match on_needle {
            Some(n) if i == 0 && cl.cyst_on_needle => {
                let d = rng.random_range(0.0..rad + px(2.0));
                let a = rng.random_range(0.0..std::f64::consts::TAU);
                (n.0 + d * a.cos(), n.1 + d * a.sin())
            }
            _ => c.random_point(rng),
        };
        c.enhance(
            centre,
            rad,
            rng.random_range(0.4..1.0) * rng.random_range(0.6..1.0),
        );
        cysts.push((centre.0, centre.1, rad, rng.random_range(0.0..0.05)));
    }
    for _ in 0..cl.calcifications {
        let p = c.random_point(rng);
        let shadow = if rng.random_bool(0.5) {
            rng.random_range(0.4..=0.95)
        } else {
            0.0
        };
        let rad = px(rng.random_range(0.3..1.5));
        let n = rng.random_range(6..=16);
        let db = rng.random_range(12.0..30.0);
        c.echo(rng, p, rad, n, db, shadow);
    }
    for _ in 0..cl.spots {
        let p = c.random_point(rng);
        let k = rng.random_range(1.5..=3.0);
        c.echo(
            rng,
            p,
            0.0,
            1,
            look::SPECKLE_MEDIAN_DB + k * look::SPECKLE_P99_OVER_MEDIAN_DB,
            0.0,
        );
    }
    if scene.needle.is_none() {
        for _ in 0..rng.random_range(1..=3) {
            let p = c.random_point(rng);
            let len = px(rng.random_range(5.0..25.0));
            let ang = rng.random_range(-20.0f64..20.0).to_radians();
            c.segment(p, len, ang, scene.needle_db + rng.random_range(-3.0..=3.0));
        }
        for _ in 0..rng.random_range(1..=3) {
            let p = c.random_point(rng);
            let rad = px(rng.random_range(0.2..0.6));
            let n = rng.random_range(1..=3);
            let shadow = rng.random_range(0.0..0.8);
            let db = scene.needle_db + rng.random_range(-3.0..=3.0);
            c.echo(rng, p, rad, n, db, shadow);
        }
    }
    cysts
}
