//! Needle evidence along the beam below a T-plane spot: the comet tail's reverberations and the
//! acoustic shadow (used by [`crate::t_spot`]).

use crate::frame::Plane;

/// Samples of the blurred frame along a beam (see [`beam_profile`]).
#[derive(Debug, Clone, Copy)]
pub(crate) struct BeamProfile {
    /// Mean gray level (`None`: no sample in the frame).
    pub mean: Option<f64>,
    /// Largest gray level (negative infinity: no sample).
    pub max: f64,
    /// Fraction of the samples above the level asked for (0 without samples).
    pub above_level: f64,
}

/// Samples of `g` every pixel from `c + t0 d` to before `c + t1 d` (pixels, `d` a unit vector):
/// their mean, maximum and fraction above `level`. (Inlined: called out of line, with its
/// bilinear samples, it made `detect_t_spots` cost about a quarter more instructions.)
#[inline]
pub(crate) fn beam_profile(
    g: &Plane,
    c: (f64, f64),
    d: (f64, f64),
    (t0, t1): (f64, f64),
    level: f32,
) -> BeamProfile {
    let (mut sum, mut max, mut n, mut above) = (0.0, f64::NEG_INFINITY, 0usize, 0usize);
    let mut t = t0;
    while t < t1 {
        if let Some(x) = g.sample(c.0 + t * d.0, c.1 + t * d.1) {
            sum += f64::from(x);
            max = max.max(f64::from(x));
            n += 1;
            if x > level {
                above += 1;
            }
        }
        t += 1.0;
    }
    BeamProfile {
        mean: (n > 0).then(|| sum / n as f64),
        max,
        above_level: above as f64 / n.max(1) as f64,
    }
}

/// Comet-tail evidence one and two diameters (`step`, pixels) below the echo centre `c` along the
/// unit beam direction `d`: `(z_rev, z_mod)`, the mean brightness of the two reverberation peaks
/// over the ring's mean, and their mean modulation (peak over the trough half a step before
/// it, at most the peak over the background `base`), both in noise levels. The modulation keeps
/// weak echoes' reverberations visible inside the needle's own shadow; a peak brighter than the
/// spot itself belongs to another structure and counts as nothing.
pub(crate) fn reverberations(
    g: &Plane,
    c: (f64, f64),
    d: (f64, f64),
    step: f64,
    (peak, base, ring_mean): (f64, f64, f64),
    noise: f64,
) -> (f64, f64) {
    let at = |t: f64| g.sample(c.0 + t * d.0, c.1 + t * d.1).map(f64::from);
    let (mut z_rev, mut z_mod) = (0.0, 0.0);
    for k in 1..=2 {
        let kf = f64::from(k);
        let m = (-3..=3)
            .filter_map(|j| at(kf * step + 0.5 * f64::from(j)))
            .fold(f64::NEG_INFINITY, f64::max);
        if !m.is_finite() || m > peak {
            continue;
        }
        z_rev += 0.5 * (m - ring_mean) / noise;
        let trough = (-2..=2)
            .filter_map(|j| at((kf - 0.5) * step + 0.5 * f64::from(j)))
            .fold(f64::INFINITY, f64::min);
        if trough.is_finite() {
            // (and not more than the peak's height over the background: a dark trough next to a
            // speck on black is no reverberation)
            z_mod += 0.5 * (m - trough).min(m - base) / noise;
        }
    }
    (z_rev, z_mod)
}

/// Regular comet-tail modulation below a spot centred at `c` (pixels) along the unit beam
/// direction `d`, noise levels: the least, over the first two reverberations (one and two
/// diameters, `step` pixels, below the centre), of a reverberation's peak (the largest sample
/// within 1.5 pixels of `k step`) over the mean of the troughs half a step before and after it
/// (the smallest samples within a pixel of `(k -+ 0.5) step`; their mean is the straight line
/// between them, so a tail whose reverberations fade with depth is measured against its own
/// slope, and a smooth line, straight or fading, has no modulation). A bright tail above half the
/// spot's height all along is a radial line unless it is such a comb of the needle's period; 0
/// when a sample leaves the frame, a peak is brighter than the spot (`peak`) itself, or a peak
/// lies at the end of its window (a comb of another period, or a slope).
pub(crate) fn comb_modulation(
    g: &Plane,
    c: (f64, f64),
    d: (f64, f64),
    step: f64,
    peak: f64,
    noise: f64,
) -> f64 {
    if !(step >= 1.0 && noise > 0.0) {
        return 0.0;
    }
    let at = |t: f64| g.sample(c.0 + t * d.0, c.1 + t * d.1).map(f64::from);
    let extreme = |t: f64, half: i32, max: bool| {
        let mut out = if max { f64::NEG_INFINITY } else { f64::INFINITY };
        for j in -half..=half {
            let x = at(t + 0.5 * f64::from(j))?;
            out = if max { out.max(x) } else { out.min(x) };
        }
        Some(out)
    };
    let mut least = f64::INFINITY;
    for k in 1..=2 {
        let kf = f64::from(k);
        let (Some(m), Some(before), Some(after)) = (
            extreme(kf * step, 3, true),
            extreme((kf - 0.5) * step, 2, false),
            extreme((kf + 0.5) * step, 2, false),
        ) else {
            return 0.0;
        };
        let (Some(first), Some(last)) = (at(kf * step - 1.5), at(kf * step + 1.5)) else {
            return 0.0;
        };
        if m > peak || first >= m || last >= m {
            return 0.0;
        }
        least = least.min((m - 0.5 * (before + after)) / noise);
    }
    least.max(0.0)
}

/// Depth sections of [`needle_shadow`]'s window.
const SHADOW_SECTIONS: usize = 3;

/// Where [`needle_shadow`] looks, in needle radii along the beam (positive: away from the apex).
#[derive(Debug, Clone, Copy)]
pub(crate) struct ShadowWindow {
    /// Needle radius, pixels: the half-width of the shadow and the unit of the depths.
    pub radius_px: f64,
    /// Start of the shadow segment below the spot centre, radii.
    pub start_radii: f64,
    /// Length of the shadow segment, radii (split into [`SHADOW_SECTIONS`] depth sections).
    pub length_radii: f64,
}

/// Darkening of the beam through `c` (pixels) over beam positions `t0..t1` (pixels along the
/// unit `d`), noise levels: the darker of two side bands (two to three `r` either side of the
/// beam: clear of a shadow's edges blurred by the lateral point-spread function) minus a
/// centre band (within `r / 2` of the beam). `None` when either band has fewer than half its
/// samples in the frame. Samples every 2 pixels along the beam.
fn band_contrast(
    g: &Plane,
    c: (f64, f64),
    d: (f64, f64),
    r: f64,
    (t0, t1): (f64, f64),
    noise: f64,
) -> Option<f64> {
    const CENTRE: [f64; 3] = [-0.5, 0.0, 0.5];
    const SIDE: [f64; 3] = [2.0, 2.6, 3.2];
    let p = (-d.1 * r, d.0 * r);
    let (mut sc, mut sl, mut sr) = (0.0f64, 0.0f64, 0.0f64);
    let (mut nc, mut nl, mut nr, mut n) = (0usize, 0usize, 0usize, 0usize);
    let mut t = t0;
    while t < t1 {
        let (bu, bv) = (c.0 + t * d.0, c.1 + t * d.1);
        n += CENTRE.len();
        for k in CENTRE {
            if let Some(x) = g.sample(bu + k * p.0, bv + k * p.1) {
                sc += f64::from(x);
                nc += 1;
            }
        }
        for k in SIDE {
            if let Some(x) = g.sample(bu + k * p.0, bv + k * p.1) {
                sl += f64::from(x);
                nl += 1;
            }
            if let Some(x) = g.sample(bu - k * p.0, bv - k * p.1) {
                sr += f64::from(x);
                nr += 1;
            }
        }
        t += 2.0;
    }
    if n == 0 || 2 * nc < n || 2 * nl < n || 2 * nr < n {
        return None;
    }
    let (mc, ml, mr) = (sc / nc as f64, sl / nl as f64, sr / nr as f64);
    Some((ml.min(mr) - mc) / noise)
}

/// Evidence of a needle's acoustic shadow starting at a spot centred at `c` (pixels), beams
/// along the unit `d` (away from the apex), noise levels of the blurred frame `g`; `None` below
/// `min` (or where the window leaves the frame), see [`ShadowEvidence`].
///
/// The needle blocks the beam across its diameter: below it a dark streak one diameter wide
/// runs radially to the bottom of the fan. Its darkening (see [`band_contrast`]) is averaged
/// over the window's [`SHADOW_SECTIONS`] depth sections, each of which must reach `min / 2`:
/// the streak must be long (a round cyst ends; a dark lesion is wider than the side bands'
/// reach and darkens them too). The streak must also start at the spot, so the same darkening
/// over one to four radii above the spot (toward the apex: a spot inside a streak that began
/// higher up is not its top) or over 1.5 to 4 radii below it (a needle's comet tail fills the
/// first diameters of its shadow; a calcification's shadow starts at its far edge), when
/// positive, is subtracted.
pub(crate) fn needle_shadow(
    g: &Plane,
    c: (f64, f64),
    d: (f64, f64),
    win: ShadowWindow,
    noise: f64,
    min: f64,
) -> ShadowEvidence {
    let Some(streak) = shadow_streak(g, c, d, win, noise, min) else {
        return ShadowEvidence::default();
    };
    let r = win.radius_px;
    let above = band_contrast(g, c, d, r, (-4.0 * r, -r), noise).unwrap_or(0.0);
    let top = band_contrast(g, c, d, r, (1.5 * r, 4.0 * r), noise).unwrap_or(0.0);
    let at_least = |z: f64| (z >= min).then_some(z);
    ShadowEvidence {
        beyond_tail: at_least(streak - above.max(top).max(0.0)),
        from_spot: at_least(streak - above.max(0.0)),
    }
}

/// What [`needle_shadow`] measures below a spot, noise levels (`None` below its `min`).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub(crate) struct ShadowEvidence {
    /// The streak starting beyond the spot's first radii (where a comet tail fills the first
    /// diameters of a needle's shadow; a calcification's shadow starts at its far edge).
    pub beyond_tail: Option<f64>,
    /// The streak without that test: a needle without a comet tail shadows the beam from right
    /// under its wall, as a calcification does, which a frame alone cannot tell apart but the
    /// robot's motion over a stage can (the association's evidence).
    pub from_spot: Option<f64>,
}

/// The darkening of the window's streak averaged over its [`SHADOW_SECTIONS`], noise levels;
/// `None` where a section stays below `min / 2`, leaves the frame, or the window is degenerate.
fn shadow_streak(
    g: &Plane,
    c: (f64, f64),
    d: (f64, f64),
    win: ShadowWindow,
    noise: f64,
    min: f64,
) -> Option<f64> {
    let r = win.radius_px;
    // (a window longer than the frame's perimeter only adds samples outside it)
    let reach = (g.width() + g.height()) as f64;
    let (start, len) = (win.start_radii * r, win.length_radii * r);
    if !(r >= 1.0 && noise > 0.0 && start.abs() <= reach && len > 0.0 && len <= reach) {
        return None;
    }
    let step = len / SHADOW_SECTIONS as f64;
    let mut streak = 0.0;
    for j in 0..SHADOW_SECTIONS {
        let t0 = start + j as f64 * step;
        let z = band_contrast(g, c, d, r, (t0, t0 + step), noise)?;
        if !(z >= 0.5 * min) {
            return None;
        }
        streak += z / SHADOW_SECTIONS as f64;
    }
    Some(streak)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Reverberation evidence: peaks one and two steps below the echo count, over the ring
    /// mean and over the trough before them; a "reverberation" brighter than the spot belongs to
    /// another structure and counts as nothing; a speck next to black is capped at its height
    /// over the background.
    #[test]
    fn reverberation_evidence() {
        let (w, h) = (64usize, 96usize);
        let mut p = Plane::new(w, h);
        let paint = |p: &mut Plane, f: &dyn Fn(usize) -> f32| {
            for v in 0..h {
                let x = f(v);
                p.row_mut(v).iter_mut().for_each(|px| *px = x);
            }
        };
        // echo at v = 20, reverberations 10 px apart (step 10) at 30 and 40, dark troughs between
        let comb = |v: usize| match v {
            29..=31 | 39..=41 => 80.0,
            _ => 40.0,
        };
        paint(&mut p, &comb);
        let (z_rev, z_mod) = reverberations(&p, (32.0, 20.0), (0.0, 1.0), 10.0, (200.0, 50.0, 50.0), 10.0);
        assert!((z_rev - 3.0).abs() < 1e-6, "{z_rev}");
        assert!((z_mod - 3.0).abs() < 1e-6, "{z_mod}");
        // the same comb brighter than the spot: nothing
        let (z_rev, z_mod) = reverberations(&p, (32.0, 20.0), (0.0, 1.0), 10.0, (70.0, 50.0, 50.0), 10.0);
        assert_eq!((z_rev, z_mod), (0.0, 0.0));
        // a faint speck over black (background 55): the modulation is capped at 80 - 55
        let (_, z_mod) = reverberations(&p, (32.0, 20.0), (0.0, 1.0), 10.0, (200.0, 75.0, 50.0), 10.0);
        assert!((z_mod - 0.5).abs() < 1e-6, "{z_mod}");
        // flat: no evidence of modulation
        paint(&mut p, &|_| 40.0);
        let (_, z_mod) = reverberations(&p, (32.0, 20.0), (0.0, 1.0), 10.0, (200.0, 40.0, 40.0), 10.0);
        assert_eq!(z_mod, 0.0);
    }

    /// A comb of the needle's period below the spot is modulation; a continuous line, a comb of
    /// another period, a single bead or a comb brighter than the spot is not.
    #[test]
    fn comb_modulation_of_a_bright_tail() {
        let (w, h) = (64usize, 120usize);
        let paint = |f: &dyn Fn(f64) -> f32| {
            let mut p = Plane::new(w, h);
            for v in 0..h {
                let x = f(v as f64 - 20.0);
                p.row_mut(v).iter_mut().for_each(|px| *px = x);
            }
            p
        };
        let z = |p: &Plane, peak: f64| comb_modulation(p, (32.0, 20.0), (0.0, 1.0), 10.0, peak, 10.0);
        // beads every 10 px (cosine, 150 +- 40) below the spot at depth 0
        let comb = paint(&|t| 150.0 + 40.0 * (t * std::f64::consts::TAU / 10.0).cos() as f32);
        let zc = z(&comb, 200.0);
        assert!((zc - 8.0).abs() < 0.3, "{zc}");
        assert_eq!(z(&comb, 180.0), 0.0);
        let line = paint(&|_| 150.0);
        assert_eq!(z(&line, 200.0), 0.0);
        let other = paint(&|t| 150.0 + 40.0 * (t * std::f64::consts::TAU / 7.0).cos() as f32);
        assert!(z(&other, 200.0) < 2.0, "{}", z(&other, 200.0));
        let bead = paint(&|t| if (8.0..=12.0).contains(&t) { 190.0 } else { 150.0 });
        assert_eq!(z(&bead, 200.0), 0.0);
        // a comb that fades with depth over a tail that falls with depth: each bead is
        // measured against the straight line between its troughs, so the modulation is the
        // beads' own amplitude, A (fade(k s) + mean of fade((k -+ 1/2) s)), the least over
        // k = 1, 2: here 30 (2/3 + (3/4 + 7/12) / 2) / 10 = 4.0 at k = 2 (5.0 at k = 1)
        let sloped = paint(&|t| {
            let fade = 1.0 - t / 60.0;
            (180.0 - 1.5 * t + 30.0 * fade * (t * std::f64::consts::TAU / 10.0).cos()) as f32
        });
        let zs = z(&sloped, 200.0);
        assert!((zs - 4.0).abs() < 1e-3, "{zs}");
        let fade = |t: f64| 0.7f64.powf(t / 10.0);
        // a smooth line fading the same way has no modulation
        assert_eq!(z(&paint(&|t| (160.0 * fade(t)) as f32), 200.0), 0.0);
        // the comb leaving the frame; a degenerate step
        assert_eq!(
            comb_modulation(&comb, (32.0, 100.0), (0.0, 1.0), 10.0, 200.0, 10.0),
            0.0
        );
        assert_eq!(
            comb_modulation(&comb, (32.0, 20.0), (0.0, 1.0), f64::NAN, 200.0, 10.0),
            0.0
        );
    }

    /// A noise-free plane of gray 100, darkened to 40 where `dark(u, v)`.
    fn plane(dark: &dyn Fn(f64, f64) -> bool) -> Plane {
        let (w, h) = (200usize, 300usize);
        let mut p = Plane::new(w, h);
        for v in 0..h {
            for (u, px) in p.row_mut(v).iter_mut().enumerate() {
                *px = if dark(u as f64, v as f64) { 40.0 } else { 100.0 };
            }
        }
        p
    }

    /// Shadow evidence below a spot at (100, 50), beams along +v, needle radius 5, noise 10: a
    /// streak one diameter wide from below the comet tail (21 px) down is (100 - 40) / 10 = 6
    /// noise levels; streaks that start at the spot's far edge or above it, end early, or are
    /// wider than the side bands' reach, round dark regions, windows leaving the frame and
    /// degenerate windows give none.
    #[test]
    fn shadow_evidence() {
        let (c, d) = ((100.0, 50.0), (0.0, 1.0));
        let win = ShadowWindow {
            radius_px: 5.0,
            start_radii: 6.0,
            length_radii: 12.0,
        };
        let z = |p: &Plane, win: ShadowWindow| needle_shadow(p, c, d, win, 10.0, 1.2).beyond_tail;
        let needle = plane(&|u, v| (u - 100.0).abs() <= 5.0 && v >= 71.0);
        let zs = z(&needle, win).expect("needle shadow");
        assert!((zs - 6.0).abs() < 1e-9, "{zs}");
        // the same darkening right below the spot (no comet tail: a calcification) or already
        // above it (the spot lies inside a streak)
        let calc = plane(&|u, v| (u - 100.0).abs() <= 5.0 && v >= 55.0);
        assert_eq!(z(&calc, win), None);
        // which the association's evidence takes (a needle without a comet tail), as it
        // takes the needle's, but not a spot inside a streak
        let below = |p: &Plane| needle_shadow(p, c, d, win, 10.0, 1.2).from_spot;
        assert!((below(&calc).expect("shadow from the spot") - 6.0).abs() < 1e-9);
        assert!((below(&needle).expect("needle shadow") - 6.0).abs() < 1e-9);
        assert_eq!(below(&plane(&|u, _| (u - 100.0).abs() <= 5.0)), None);
        let inside = plane(&|u, _| (u - 100.0).abs() <= 5.0);
        assert_eq!(z(&inside, win), None);
        // (also when the spot's own tail brightens the streak just below it)
        let inside = plane(&|u, v| (u - 100.0).abs() <= 5.0 && !(45.0..71.0).contains(&v));
        assert_eq!(z(&inside, win), None);
        // a short streak, a wide dark band, a round cyst
        let short = plane(&|u, v| (u - 100.0).abs() <= 5.0 && (71.0..100.0).contains(&v));
        assert_eq!(z(&short, win), None);
        let wide = plane(&|u, v| (u - 100.0).abs() <= 20.0 && v >= 71.0);
        assert_eq!(z(&wide, win), None);
        let cyst = plane(&|u, v| (u - 100.0).hypot(v - 110.0) <= 25.0);
        assert_eq!(z(&cyst, win), None);
        // a weaker streak (gray 85: 1.5 noise levels) still counts, above `min`
        let mut faint = needle.clone();
        faint
            .data_mut()
            .iter_mut()
            .filter(|x| **x < 50.0)
            .for_each(|x| *x = 85.0);
        assert!((z(&faint, win).expect("faint") - 1.5).abs() < 1e-6);
        // the window running out of the frame (spot near the bottom) and degenerate windows
        assert_eq!(
            needle_shadow(&needle, (100.0, 250.0), d, win, 10.0, 1.2),
            ShadowEvidence::default()
        );
        for (r, start, len) in [
            (0.5, 6.0, 12.0),
            (5.0, 6.0, f64::NAN),
            (5.0, 6.0, f64::INFINITY),
            (5.0, 6.0, -1.0),
        ] {
            let w = ShadowWindow {
                radius_px: r,
                start_radii: start,
                length_radii: len,
            };
            assert_eq!(z(&needle, w), None, "{r} {start} {len}");
        }
    }
}
