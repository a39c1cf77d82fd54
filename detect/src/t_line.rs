//! A needle spot at the end of, or on, a line-like reflector in T-plane frames (used by
//! [`crate::t_spot`]).
//!
//! A straight bright reflector (a tissue boundary, a second specular surface) that ends at the
//! needle's cross-section, or runs through it, joins the spot at the low level the spot's shape
//! is judged at: the region runs out of its window or is elongated and the spot is rejected. At
//! a level close to the spot's peak the spot separates from the line when it is brighter than
//! the line. [`split_from_line`] looks at the region there (it must be compact and stay inside
//! its window); [`line_sectors`] finds the directions in which the line leaves the spot (so that
//! the ring contrast and the clutter count leave them out) and the line's brightness beside the
//! spot (the spot must stand clearly above it).

use crate::frame::Plane;
use crate::region::{flood, FloodScratch, Region};

/// Angles of the ring around a spot (the ring of [`crate::t_spot`]): bit `k` of a sector mask
/// is the direction at `k * TAU / RING_ANGLES` rad from `+u` toward `+v`.
pub(crate) const RING_ANGLES: usize = 32;
const _: () = assert!(RING_ANGLES < 64);

/// Cosine of the half-angle of the comet-tail sector (radially away from the apex) that the
/// ring leaves out (35 deg).
pub(crate) const TAIL_SECTOR_COS: f64 = 0.82;

/// What [`split_from_line`] needs besides the frame.
#[derive(Debug, Clone, Copy)]
pub(crate) struct SplitParams {
    /// Fraction of the peak's height over the background at which the spot is looked at.
    pub level: f64,
    /// Half-size of the window the region must stay inside, pixels.
    pub window_px: usize,
    /// Largest major standard deviation of the region, pixels.
    pub max_sd_px: f64,
    /// Largest ratio of the region's principal axes.
    pub max_elongation: f64,
}

/// The region above `params.level` of the peak's height (`peak`, over the background `base`,
/// gray levels of `g`) around the seed `(u0, v0)` when it is compact and inside its window;
/// `None` otherwise (the line is as bright as the spot, or the spot is a blob).
pub(crate) fn split_from_line(
    g: &Plane,
    (u0, v0): (usize, usize),
    (peak, base): (f64, f64),
    params: SplitParams,
    fs: &mut FloodScratch,
) -> Option<Region> {
    if !(params.level > 0.0 && params.level < 1.0 && peak > base) {
        return None;
    }
    let hi = base + params.level * (peak - base);
    let reg = flood(g, u0, v0, hi as f32, params.window_px.max(2), None, fs)?;
    let elong = (reg.eig.0 / reg.eig.1).sqrt();
    (!reg.touches && reg.eig.0.sqrt() <= params.max_sd_px && elong <= params.max_elongation).then_some(reg)
}

/// The line beside a spot (see [`line_sectors`]).
#[derive(Debug, Clone, Copy)]
pub(crate) struct LineSectors {
    /// Ring directions the line occupies, widened by one angle either side (bit `k`: angle `k`
    /// of [`RING_ANGLES`]).
    pub mask: u64,
    /// Brightest sample of the line beside the spot, gray levels of the blurred frame.
    pub level: f64,
}

/// Directions in which a line leaves a spot centred at `c` (pixels): the ring angles where the
/// blurred frame `g` exceeds `level` (the low level the spot's region ran out at) at `ring_r`
/// or `1.5 ring_r` pixels from the centre, outside the comet-tail sector (radially away from
/// the apex along the unit `d`). A line shows as at most two runs of adjacent angles, each at
/// most `max_run` angles wide (a line crosses the ring at one point on each side of the spot);
/// `None` when nothing is above `level` (no line), for more runs or wider ones (a blob, a
/// bright neighbourhood, speckle all around), or too few samples in the frame.
pub(crate) fn line_sectors(
    g: &Plane,
    c: (f64, f64),
    d: (f64, f64),
    ring_r: f64,
    level: f64,
    max_run: usize,
) -> Option<LineSectors> {
    let mut bright = 0u64;
    let mut tail = 0u64;
    let mut line_level = f64::NEG_INFINITY;
    let mut n_in = 0usize;
    for k in 0..RING_ANGLES {
        let a = k as f64 * std::f64::consts::TAU / RING_ANGLES as f64;
        let (ru, rv) = (a.cos(), a.sin());
        if ru * d.0 + rv * d.1 > TAIL_SECTOR_COS {
            tail |= 1 << k;
            continue;
        }
        for f in [1.0, 1.5] {
            if let Some(x) = g.sample(c.0 + f * ring_r * ru, c.1 + f * ring_r * rv) {
                n_in += 1;
                let x = f64::from(x);
                if x > level {
                    bright |= 1 << k;
                    line_level = line_level.max(x);
                }
            }
        }
    }
    if bright == 0 || n_in < RING_ANGLES {
        return None;
    }
    // runs of bright angles around the circle (the tail sector breaks them)
    let all = (1u64 << RING_ANGLES) - 1;
    let rot = |m: u64, s: i32| -> u64 {
        let n = RING_ANGLES as u32;
        let s = s.rem_euclid(n as i32) as u32;
        ((m << s) | (m >> (n - s))) & all
    };
    // a run starts where an angle is bright and the one before is not
    let starts = bright & !rot(bright, 1);
    let runs = starts.count_ones();
    if runs == 0 || runs > 2 {
        // (runs == 0 with bright angles: bright all around)
        return None;
    }
    // a run longer than `max_run`: angles whose `max_run` predecessors are all bright
    let mut eroded = bright;
    for _ in 0..max_run.min(RING_ANGLES) {
        eroded = bright & rot(eroded, 1);
    }
    if eroded != 0 {
        return None;
    }
    let mask = (bright | rot(bright, 1) | rot(bright, -1)) & !tail;
    Some(LineSectors {
        mask,
        level: line_level,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A plane of gray 40 with a Gaussian spot (sd 1.6 px, height `spot`) at `c` and a line
    /// (sd 1.2 px across, height `line`) from `c` along `dir` (both ways when `through`).
    fn plane(c: (f64, f64), spot: f64, line: f64, dir: (f64, f64), through: bool) -> Plane {
        let (w, h) = (120usize, 100usize);
        let mut p = Plane::new(w, h);
        for v in 0..h {
            for (u, px) in p.row_mut(v).iter_mut().enumerate() {
                let (du, dv) = (u as f64 - c.0, v as f64 - c.1);
                let along = du * dir.0 + dv * dir.1;
                let across = -du * dir.1 + dv * dir.0;
                let on = if through || along >= 0.0 {
                    line * (-across * across / (2.0 * 1.2 * 1.2)).exp()
                } else {
                    0.0
                };
                let s = spot * (-(du * du + dv * dv) / (2.0 * 1.6 * 1.6)).exp();
                *px = (40.0 + on.max(s)) as f32;
            }
        }
        p
    }

    #[test]
    fn a_spot_brighter_than_its_line_separates_and_the_line_is_found() {
        let c = (60.0, 50.0);
        let dir = (-0.97, 0.243);
        let params = SplitParams {
            level: 0.8,
            window_px: 16,
            max_sd_px: 2.4,
            max_elongation: 3.0,
        };
        let mut fs = FloodScratch::default();
        fs.prepare(120 * 100);
        let p = plane(c, 150.0, 90.0, dir, false);
        let reg = split_from_line(&p, (60, 50), (190.0, 40.0), params, &mut fs).expect("split");
        assert!(reg.mean.0.abs() < 0.3 && reg.mean.1.abs() < 0.3, "{reg:?}");
        // the line leaves toward -u (angle ~ 166 deg: index 15), one run
        let ls = line_sectors(&p, c, (0.0, 1.0), 7.0, 70.0, 5).expect("line");
        assert!(ls.mask & (1 << 15) != 0 && ls.mask & 1 == 0, "{:032b}", ls.mask);
        assert!(ls.level > 110.0 && ls.level < 131.0, "{}", ls.level);
        // through the spot: two runs, opposite
        let p2 = plane(c, 150.0, 90.0, dir, true);
        let ls = line_sectors(&p2, c, (0.0, 1.0), 7.0, 70.0, 5).expect("line through");
        assert!(
            ls.mask & (1 << 15) != 0 && ls.mask & (1 << 31) != 0,
            "{:032b}",
            ls.mask
        );
        // a line as bright as the spot does not separate
        let p3 = plane(c, 150.0, 150.0, dir, false);
        assert!(split_from_line(&p3, (60, 50), (190.0, 40.0), params, &mut fs).is_none());
        // nothing beside the spot: no line; bright all around: no line
        let p4 = plane(c, 150.0, 0.0, dir, false);
        assert!(line_sectors(&p4, c, (0.0, 1.0), 7.0, 70.0, 5).is_none());
        assert!(line_sectors(&p4, c, (0.0, 1.0), 7.0, 20.0, 5).is_none());
        // a degenerate level
        let bad = SplitParams {
            level: f64::NAN,
            ..params
        };
        assert!(split_from_line(&p, (60, 50), (190.0, 40.0), bad, &mut fs).is_none());
    }
}

/// End-to-end: [`crate::t_spot::detect_t_spots`] on needle echoes joined to lines (across the
/// beam, and along it: a bright comet tail).
#[cfg(test)]
mod spot_tests {
    use image::GrayImage;

    use crate::t_spot::{detect_t_spots, TScratch, TSpotOptions};
    use crate::test_rng::{Grain, Rng};

    /// How a straight reflector meets the spot.
    #[derive(Clone, Copy)]
    enum Line {
        /// Ends at the spot, running toward `-u` (tilted 14 deg).
        End,
        /// Runs through the spot both ways.
        Through,
    }

    /// Speckle-like tissue (gray 70, grains of about 5 x 3 pixels, sd about 14; beams along +v)
    /// with an echo (lateral sd 2.5, axial 2 pixels, `amp` gray levels) at `spot`, its comet
    /// tail (`tail` times 0.5 and 0.3 of it, 10 and 20 pixels below) and a line (sd 1.3 across,
    /// `line_amp` gray levels) meeting it as `line`.
    fn render(spot: (f64, f64), amp: f64, tail: f64, line: Line, line_amp: f64, seed: u64) -> GrayImage {
        let (w, h) = (320usize, 240usize);
        let mut rng = Rng(seed | 1);
        let grain = Grain::new(w, h, &mut rng);
        let dir = (-(14.0f64.to_radians().cos()), 14.0f64.to_radians().sin());
        GrayImage::from_fn(w as u32, h as u32, |x, y| {
            let (du, dv) = (x as f64 - spot.0, y as f64 - spot.1);
            let tissue = 70.0 + 12.0 * grain.at(x as usize, y as usize);
            let bead =
                |depth: f64| (-du * du / (2.0 * 2.5 * 2.5) - (dv - depth).powi(2) / (2.0 * 2.0 * 2.0)).exp();
            let echo = amp * (bead(0.0) + tail * (0.5 * bead(10.0) + 0.3 * bead(20.0)));
            let along = du * dir.0 + dv * dir.1;
            let across = -du * dir.1 + dv * dir.0;
            let on = match line {
                Line::End => (0.0..90.0).contains(&along),
                Line::Through => along.abs() < 90.0,
            };
            let l = if on {
                line_amp * (-across * across / (2.0 * 1.3 * 1.3)).exp()
            } else {
                0.0
            };
            image::Luma([(tissue + echo.max(l)).clamp(0.0, 255.0) as u8])
        })
    }

    fn opts(spot: (f64, f64)) -> TSpotOptions {
        TSpotOptions {
            axis_offset_px: 5.0,
            apex_px: Some((spot.0, -300.0)),
            ..Default::default()
        }
    }

    /// A needle echo with its comet tail at the end of (or on) a dimmer straight reflector is
    /// found at the right place; without the look at the higher level it is rejected as joined to
    /// the line.
    #[test]
    fn needle_spot_at_the_end_of_or_on_a_line_is_found() {
        let spot = (170.3, 100.6);
        let mut sc = TScratch::default();
        for (line, seed) in [
            (Line::End, 1),
            (Line::End, 7),
            (Line::Through, 3),
            (Line::Through, 11),
        ] {
            let f = render(spot, 130.0, 1.0, line, 80.0, seed);
            let d = detect_t_spots(&f, &opts(spot), &mut sc);
            assert_eq!(d.len(), 1, "seed {seed}: {d:?}");
            let e = (d[0].u - spot.0).hypot(d[0].v - spot.1 - 5.0);
            assert!(e < 1.5, "seed {seed}: {d:?} {e}");
            let off = TSpotOptions {
                line_split_level: 0.0,
                ..opts(spot)
            };
            assert!(
                detect_t_spots(&f, &off, &mut sc)
                    .iter()
                    .all(|d| (d.u - spot.0).hypot(d.v - spot.1 - 5.0) > 3.0),
                "seed {seed}"
            );
        }
    }

    /// A bright speckle on a line (or where it ends) has no comet tail: not taken; nor is a spot
    /// hardly brighter than its line.
    #[test]
    fn bright_speckle_on_a_line_is_not_taken() {
        let spot = (170.3, 100.6);
        let mut sc = TScratch::default();
        for (line, seed) in [
            (Line::End, 1),
            (Line::Through, 3),
            (Line::Through, 5),
            (Line::End, 9),
        ] {
            let f = render(spot, 130.0, 0.0, line, 80.0, seed);
            let d = detect_t_spots(&f, &opts(spot), &mut sc);
            assert!(d.is_empty(), "seed {seed}: {d:?}");
            let faint = render(spot, 86.0, 1.0, line, 80.0, seed);
            let d = detect_t_spots(&faint, &opts(spot), &mut sc);
            assert!(d.is_empty(), "seed {seed}: {d:?}");
        }
    }

    /// A strong echo with a bright comet tail (a continuous part, `cont` of the echo, decaying
    /// over `decay` pixels, and reverberations every 10 pixels, `beads` of it and 0.8 times the
    /// one before; lateral sd 2.5 pixels, 130 gray levels) over gray 60 with uniform noise
    /// (+- 15), beams along +v.
    fn render_bright_tail(spot: (f64, f64), (cont, decay): (f64, f64), beads: f64, seed: u64) -> GrayImage {
        let mut rng = Rng(seed | 1);
        GrayImage::from_fn(320, 240, |x, y| {
            let (du, dv) = (x as f64 - spot.0, y as f64 - spot.1);
            let lat = (-du * du / (2.0 * 2.5 * 2.5)).exp();
            let mut echo = (-dv * dv / (2.0 * 2.0 * 2.0)).exp();
            if dv > 3.0 && dv < 90.0 {
                echo = echo.max(cont * (-(dv - 3.0) / decay).exp());
            }
            for k in 1..=4 {
                let a = beads * 0.8f64.powi(k - 1);
                echo += a * (-(dv - 10.0 * f64::from(k)).powi(2) / (2.0 * 2.0 * 2.0)).exp();
            }
            let g = 60.0 + 30.0 * (rng.next() - 0.5) + 130.0 * lat * echo;
            image::Luma([g.clamp(0.0, 255.0) as u8])
        })
    }

    /// A bright tail that is the needle's comb (reverberations one diameter apart) does not
    /// count against the spot (with the comb rule off the spot is not taken); a spot at the top
    /// of a continuous radial line is not taken.
    #[test]
    fn bright_comb_tail_is_a_needle_and_a_radial_line_is_not() {
        let spot = (170.3, 100.6);
        let mut sc = TScratch::default();
        for seed in [1, 5, 9] {
            let f = render_bright_tail(spot, (0.5, 60.0), 0.35, seed);
            let d = detect_t_spots(&f, &opts(spot), &mut sc);
            assert_eq!(d.len(), 1, "seed {seed}: {d:?}");
            let e = (d[0].u - spot.0).hypot(d[0].v - spot.1 - 5.0);
            assert!(e < 1.0, "seed {seed}: {d:?} {e}");
            let off = TSpotOptions {
                min_comb_modulation: 0.0,
                ..opts(spot)
            };
            let near =
                |d: &[crate::Detection]| d.iter().any(|d| (d.u - spot.0).hypot(d.v - spot.1 - 5.0) < 3.0);
            assert!(!near(&detect_t_spots(&f, &off, &mut sc)), "seed {seed}");
            let line = render_bright_tail(spot, (0.8, 1e9), 0.0, seed);
            let d = detect_t_spots(&line, &opts(spot), &mut sc);
            assert!(!near(&d), "seed {seed}: {d:?}");
        }
    }
}
