//! Needle cross-section (or wire) spots in T-plane (convex array) frames.
//!
//! Beams run radially from the fan apex. The needle crossing the plane shows as a compact bright
//! spot (the echo of the wall nearest the transducer) with a comet tail radially away from the
//! apex. Steps:
//! 1. Gaussian denoise at the spot scale minus a box-mean background of the frame (difference of
//!    filters; the box means come from an integral image, at the points that need them);
//! 2. local maxima of that response above a few robust noise levels are candidates;
//! 3. per candidate: the connected region above half the peak's height over the local background
//!    (regions running out of a window, i.e. long boundaries, are rejected), its elongation, its
//!    intensity-weighted centroid (the subpixel centre), the contrast against a ring around it (the
//!    ring leaves out the tail sector; neighbouring structures such as screen text raise the ring),
//!    and the comet tail's brightness as extra evidence (reverberations one and two diameters
//!    below: their brightness and their modulation over the troughs between them, which stays
//!    visible for weak echoes inside the needle's own shadow); the contrast blends the peak over
//!    the ring with the peak over the box-mean background, and clutter only counts above a few
//!    noise levels (around weak echoes half the spot's height is reached by speckle);
//!    compact, clean, unshadowed spots keep a floor on the tail factor (weak echoes in speckle
//!    show no reverberations; calcifications cast a shadow and do not get it); weak, compact,
//!    thin spots at the top of a long, narrow radial shadow may score with the shadow's contrast
//!    added to theirs instead (the needle's acoustic shadow, plainer than a weak echo; see
//!    [`TSpotOptions::shadow_weight`] and `t_evidence`);
//! 4. scores, non-maximum suppression by `min_separation_px`, best first;
//! 5. the centre is shifted by `axis_offset_px` radially away from the apex (to the needle axis),
//!    less the depth of the near wall's arc under the centroid (`arc_correction`).

use image::GrayImage;

use crate::filters::gaussian_blur_gray;
use crate::frame::Plane;
use crate::integral::{integral_image, IntegralImage};
use crate::peaks::{for_each_set_bit, local_max_bits};
use crate::region::{flood, FloodScratch};
use crate::t_evidence::{beam_profile, needle_shadow, reverberations, ShadowWindow};
use crate::Detection;

/// Largest gain of the contrast over the box-mean background over the contrast over the ring,
/// noise levels (see [`TSpotOptions::background_contrast_weight`]).
pub const BACKGROUND_CONTRAST_CAP: f64 = 1.5;

/// Options of [`detect_t_spots`].
#[derive(Debug, Clone, PartialEq)]
pub struct TSpotOptions {
    /// Shift from the echo centre to the needle axis, radially away from the apex, pixels (the
    /// needle radius in pixels). Default 0 (report the echo centre; right for thin wires).
    pub axis_offset_px: f64,
    /// Fan apex `(u, v)` in pixels (often above the image, `v < 0`). `None` (default): beams are
    /// taken as running along `+v` (the shift and the tail direction are then vertical).
    pub apex_px: Option<(f64, f64)>,
    /// Spots returned at most, best first (default 1; e.g. 6 for a wire phantom).
    pub max_spots: usize,
    /// Spots closer than this to a better one are suppressed, pixels (default 10).
    pub min_separation_px: f64,
    /// Spots scoring below this are not returned (default 0.3).
    pub min_score: f64,
    /// Gaussian matched to the spot size, pixels (default 1.5).
    pub spot_sigma_px: f32,
    /// Half-size of the box giving the local background, pixels (default 12; near the frame's
    /// borders the box is cut to the frame).
    pub background_radius_px: usize,
    /// Half-size of the window a spot's region must fit in, pixels (default 16).
    pub max_spot_radius_px: usize,
    /// Regions more elongated than this (ratio of principal axes at 20 % height) are rejected
    /// (default 6).
    pub max_elongation: f64,
    /// Local maxima examined per frame, strongest first (default 64).
    pub max_candidates: usize,
    /// Echoes are blurred by the point-spread function, screen graphics are crisp: spots whose
    /// peak over background after the spot-scale blur is below this fraction of the raw peak's are
    /// penalised (linearly down to 0 at 0.15 below; default 0.65). Log-compressed echoes are at
    /// least ~2 px thick; set lower for linear displays of very fine point-spread functions.
    pub min_blur_ratio: f64,
    /// The centre is the intensity-weighted centroid of the pixels above this fraction of the
    /// peak's height over the local background (default 0.8: close to the peak, which stays on
    /// the crossing when a tilted needle's cross-section smears to one side; still a centroid
    /// for saturated spots).
    pub core_level: f64,
    /// The centroid uses pixels within this distance of the peak along the beam, pixels
    /// (default 4: keeps reverberations one diameter deeper out of the centre).
    pub core_half_depth_px: f64,
    /// Weight of the near-wall arc correction (default 1): the echo of a needle's near wall is an
    /// arc of radius `axis_offset_px` curving away from the apex, so the centre's radial shift is
    /// reduced by `arc_correction * (lateral variance of the core) / (2 axis_offset_px)`, pixels.
    /// 0 disables it; no effect when `axis_offset_px` is 0.
    pub arc_correction: f64,
    /// Tail factor floor for compact, clean spots without a shadow below (default 0.8): the
    /// score's comet-tail factor runs from 0.2 (no reverberations one diameter apart) to 1; a
    /// weak needle echo lost in speckle shows no reverberations either, so spots whose low-level
    /// region has a major standard deviation of at most `compact_radius_px` and whose radial
    /// segment below is not darker than the surroundings (no shadow: calcifications have one)
    /// get at least this factor. 0.2 or less disables it; only used when `axis_offset_px > 0`.
    pub weak_tail_floor: f64,
    /// Largest major standard deviation of a spot's low-level region for the weak-tail floor,
    /// pixels (default 2.4: a needle echo after the spot-scale blur; larger blobs are tissue).
    pub compact_radius_px: f64,
    /// Clutter (annulus samples around the spot above half its height, outside the tail sector)
    /// beyond this fraction zeroes the score, linearly from 0 (default 0.1).
    pub max_clutter: f64,
    /// Clutter samples must also exceed the background by this many noise levels (default 3):
    /// around a weak echo, half its height is reached by plain speckle.
    pub clutter_noise_levels: f64,
    /// Weight of the contrast over the box-mean background against the contrast over the ring
    /// around the spot, in `[0, 1]` (default 0.5; the former is capped at the latter plus
    /// [`BACKGROUND_CONTRAST_CAP`]).
    pub background_contrast_weight: f64,
    /// Contrast (noise levels) at which the contrast factor of the score is 0.5; it rises
    /// toward 1 as `z^2 / (z^2 + this^2)` (default 4.8).
    pub half_score_contrast: f64,
    /// Weight of the needle's acoustic shadow as evidence for weak echoes, noise levels of
    /// contrast per noise level of shadow (default 1; 0 disables; used when `axis_offset_px`, the
    /// needle radius, is at least 1). Below a needle a dark streak one diameter wide runs
    /// radially; for a weak echo in speckle it is often plainer than the echo. A spot that is
    /// compact (`compact_radius_px`), thin along the beam (`max_shadowed_axial_sd_px`) and not
    /// bright (`max_shadowed_contrast`), at the top of such a streak (`min_shadow_contrast`),
    /// may score with `contrast + shadow_weight * shadow` as its contrast and no comet-tail or
    /// blur factor (the shadow is the needle's evidence below the echo; screen graphics cast none).
    pub shadow_weight: f64,
    /// Least shadow, noise levels (default 1.2): the darker of two bands two to three radii
    /// beside the beam through the spot minus a band within half a radius of it, averaged over
    /// three depth sections of the window (each at least half this: a long streak, not a round
    /// dark region), less the same darkening above the spot or in its comet tail just below
    /// (the streak must start at the spot).
    pub min_shadow_contrast: f64,
    /// Spots more than this many noise levels over the box-mean background get no shadow
    /// evidence (default 6.5: bright enough to score on their own; a bright spot over a shadow
    /// is more likely a calcification).
    pub max_shadowed_contrast: f64,
    /// Largest standard deviation along the beam of a spot's low-level region for the shadow
    /// evidence, pixels (default 1.5, about the spot-scale blur: a specular wall echo is one pulse
    /// long; calcifications are clusters of scatterers, thicker along the beam).
    pub max_shadowed_axial_sd_px: f64,
    /// Start of the shadow window below the echo centre along the beam, needle radii (default 6:
    /// past the far wall, two radii down, and the first reverberations and ring-down of the comet
    /// tail, which fill the top of the shadow).
    pub shadow_start_radii: f64,
    /// Length of the shadow window along the beam, needle radii (default 12).
    pub shadow_length_radii: f64,
}

impl Default for TSpotOptions {
    fn default() -> Self {
        TSpotOptions {
            axis_offset_px: 0.0,
            apex_px: None,
            max_spots: 1,
            min_separation_px: 10.0,
            min_score: 0.3,
            spot_sigma_px: 1.5,
            background_radius_px: 12,
            max_spot_radius_px: 16,
            max_elongation: 6.0,
            max_candidates: 64,
            core_half_depth_px: 4.0,
            core_level: 0.8,
            min_blur_ratio: 0.65,
            arc_correction: 1.0,
            weak_tail_floor: 0.8,
            compact_radius_px: 2.4,
            max_clutter: 0.1,
            clutter_noise_levels: 3.0,
            background_contrast_weight: 0.5,
            half_score_contrast: 4.8,
            shadow_weight: 1.0,
            min_shadow_contrast: 1.2,
            max_shadowed_contrast: 6.5,
            max_shadowed_axial_sd_px: 1.5,
            shadow_start_radii: 6.0,
            shadow_length_radii: 12.0,
        }
    }
}

/// Reusable buffers of [`detect_t_spots`] (grown on demand).
#[derive(Debug, Clone, Default)]
pub struct TScratch {
    tmp: Plane,
    smooth: Plane,
    integral: IntegralImage,
    bits: Vec<u64>,
    peaks: Vec<(f32, usize, usize)>,
    flood: FloodScratch,
    ring: Vec<f64>,
}

/// Finds up to `opts.max_spots` spots scoring at least `opts.min_score`, best first, as axis
/// points (pixels).
pub fn detect_t_spots(frame: &GrayImage, opts: &TSpotOptions, scratch: &mut TScratch) -> Vec<Detection> {
    let mut out = t_spot_candidates(frame, opts, scratch);
    out.retain(|d| d.score >= opts.min_score);
    out.truncate(opts.max_spots);
    out
}

/// All separated candidates whatever their score, best first (at most `max_candidates`).
pub fn t_spot_candidates(frame: &GrayImage, opts: &TSpotOptions, scratch: &mut TScratch) -> Vec<Detection> {
    // A non-finite or absurd axis shift or apex can only give meaningless pixels.
    let apex_ok = opts
        .apex_px
        .is_none_or(|(u, v)| u.is_finite() && v.is_finite() && u.abs() < 1e7 && v.abs() < 1e7);
    if !(opts.axis_offset_px.abs() <= crate::MAX_AXIS_OFFSET_PX) || !apex_ok {
        return Vec::new();
    }
    let (w, h) = (frame.width() as usize, frame.height() as usize);
    if w < 8 || h < 8 {
        return Vec::new();
    }
    let s = scratch;
    gaussian_blur_gray(frame, opts.spot_sigma_px, &mut s.tmp, &mut s.smooth);
    // the local background: box means of the frame at the points that need one
    integral_image(frame, &mut s.integral);
    let rb = opts.background_radius_px.max(2);
    let back = |u: usize, v: usize| s.integral.box_mean(u, v, rb).unwrap_or(0.0);
    // robust noise of the response (mean absolute value ~ 0.8 sd for Gaussian noise)
    let (mut acc, mut cnt) = (0.0f64, 0usize);
    for v in (0..h).step_by(3) {
        for (u, x) in s.smooth.row(v).iter().enumerate().step_by(3) {
            acc += f64::from((x - back(u, v)).abs());
            cnt += 1;
        }
    }
    let noise = (1.25 * acc / cnt.max(1) as f64).max(1.0);
    let thr = (3.0 * noise) as f32;
    s.peaks.clear();
    let n = w - 2;
    for v in 1..h - 1 {
        let (up, mid, dn) = (s.smooth.row(v - 1), s.smooth.row(v), s.smooth.row(v + 1));
        // strict local maxima (ties resolved toward the first in scan order), branch-free
        // (vectorised); then the height over the background at those few
        local_max_bits(up, mid, dn, n, &mut s.bits);
        for_each_set_bit(&s.bits, |i| {
            let u = i + 1;
            let r = mid[u] - back(u, v);
            if r > thr {
                s.peaks.push((r, u, v));
            }
        });
    }
    s.peaks
        .sort_unstable_by(|a, b| b.0.total_cmp(&a.0).then((a.2, a.1).cmp(&(b.2, b.1))));
    s.peaks.truncate(opts.max_candidates.max(1));
    s.flood.prepare(w * h);
    let mut found: Vec<Detection> = Vec::new();
    let peaks = std::mem::take(&mut s.peaks);
    for &(_, u, v) in &peaks {
        if let Some(d) = evaluate(frame, u, v, noise, opts, s) {
            found.push(d);
        }
    }
    s.peaks = peaks;
    found.sort_by(|a, b| {
        b.score
            .total_cmp(&a.score)
            .then(a.v.total_cmp(&b.v))
            .then(a.u.total_cmp(&b.u))
    });
    let mut out: Vec<Detection> = Vec::new();
    let sep2 = opts.min_separation_px * opts.min_separation_px;
    for d in found {
        if out
            .iter()
            .all(|o| (o.u - d.u).powi(2) + (o.v - d.v).powi(2) >= sep2)
        {
            out.push(d);
        }
    }
    out
}

/// Unit vector radially away from the apex at `(u, v)` (or `+v` without an apex).
fn radial(opts: &TSpotOptions, u: f64, v: f64) -> (f64, f64) {
    match opts.apex_px {
        Some((au, av)) => {
            let (du, dv) = (u - au, v - av);
            let n = du.hypot(dv);
            if n > 1e-9 {
                (du / n, dv / n)
            } else {
                (0.0, 1.0)
            }
        }
        None => (0.0, 1.0),
    }
}

fn sat(z: f64, z0: f64) -> f64 {
    if z > 0.0 {
        z * z / (z * z + z0 * z0)
    } else {
        0.0
    }
}

fn evaluate(
    frame: &GrayImage,
    u0: usize,
    v0: usize,
    noise: f64,
    opts: &TSpotOptions,
    s: &mut TScratch,
) -> Option<Detection> {
    let g = std::mem::take(&mut s.smooth);
    let d = evaluate_in(frame, &g, u0, v0, noise, opts, s);
    s.smooth = g;
    d
}

fn evaluate_in(
    frame: &GrayImage,
    g: &Plane,
    u0: usize,
    v0: usize,
    noise: f64,
    opts: &TSpotOptions,
    s: &mut TScratch,
) -> Option<Detection> {
    let peak = f64::from(g.row(v0)[u0]);
    let base = f64::from(
        s.integral
            .box_mean(u0, v0, opts.background_radius_px.max(2))
            .unwrap_or(0.0),
    );
    if !(peak > base) {
        return None;
    }
    let r = opts.max_spot_radius_px.max(2);
    // shape at a low level (20 % of the height, at least 3 noise levels): long boundaries and
    // streaks show here even when their bright core is compact
    let lo = (base + (0.2 * (peak - base)).max(3.0 * noise)).min(base + 0.5 * (peak - base));
    // (within a slab across the beam: the comet tail may be long, lateral extent may not)
    let (du, dv) = radial(opts, u0 as f64, v0 as f64);
    let outer = flood(
        g,
        u0,
        v0,
        lo as f32,
        r,
        Some(((du, dv), opts.core_half_depth_px + 2.0)),
        &mut s.flood,
    )?;
    if outer.touches {
        return None;
    }
    let elong = (outer.eig.0 / outer.eig.1).sqrt();
    if elong > opts.max_elongation {
        return None;
    }
    // centre: intensity-weighted centroid of the region above half height, within a slab across
    // the beam around the peak (reverberations a diameter further out may merge with the spot)
    let slab = Some(((du, dv), opts.core_half_depth_px));
    let core = flood(
        g,
        u0,
        v0,
        (base + opts.core_level * (peak - base)) as f32,
        r,
        slab,
        &mut s.flood,
    )?;
    let (cu, cv) = (u0 as f64 + core.mean.0, v0 as f64 + core.mean.1);
    // The echo is an arc of the near wall (radius `axis_offset_px`) curving away from the apex:
    // its centroid lies deeper than the arc's apex by about (lateral variance) / (2 radius).
    let arc_depth = if opts.axis_offset_px > 0.0 {
        let (pu, pv) = (-dv, du);
        let (cuu, cvv, cuv) = core.cov;
        let lat_var = (cuu * pu * pu + 2.0 * cuv * pu * pv + cvv * pv * pv).max(0.0);
        (opts.arc_correction * lat_var / (2.0 * opts.axis_offset_px)).min(0.5 * opts.axis_offset_px)
    } else {
        0.0
    };
    // ring just outside the low-level region and an annulus further out, leaving out the tail
    // sector (within 35 deg of the radial direction away from the apex)
    let ring_r = 2.0 * outer.eig.0.sqrt() + 3.0;
    s.ring.clear();
    let n_ring = 32;
    let (mut clutter, mut n_ann) = (0usize, 0usize);
    let half = (base + 0.5 * (peak - base)) as f32;
    // (clutter is counted above half the spot's height, but at least `clutter_noise_levels` noise
    // levels over the background: around a weak spot, half its height is within the speckle)
    let clutter_level = half.max((base + opts.clutter_noise_levels * noise) as f32);
    for k in 0..n_ring {
        let a = k as f64 * std::f64::consts::TAU / n_ring as f64;
        let (ru, rv) = (a.cos(), a.sin());
        if ru * du + rv * dv > 0.82 {
            continue;
        }
        if let Some(x) = g.sample(cu + ring_r * ru, cv + ring_r * rv) {
            s.ring.push(f64::from(x));
        }
        for f in [1.5, 2.0, 2.5, 3.0] {
            if let Some(x) = g.sample(cu + f * ring_r * ru, cv + f * ring_r * rv) {
                n_ann += 1;
                if x > clutter_level {
                    clutter += 1;
                }
            }
        }
    }
    if s.ring.len() < n_ring / 2 {
        return None;
    }
    let clutter = clutter as f64 / n_ann.max(1) as f64;
    let ring_mean = s.ring.iter().sum::<f64>() / s.ring.len() as f64;
    s.ring.sort_unstable_by(f64::total_cmp);
    let ring_p90 = s.ring[(s.ring.len() * 9 / 10).min(s.ring.len() - 1)];
    // contrast: over the ring's 90th percentile (neighbouring structures raise it) and over the
    // box-mean background (a weak echo stands out from the mean speckle more than from the ring)
    let z = (peak - ring_p90) / noise;
    // (at most `BACKGROUND_CONTRAST_CAP` over the ring's: glyphs on the black outside the fan
    // would gain a lot)
    let z_back = ((peak - base) / noise).min(z + BACKGROUND_CONTRAST_CAP);
    let z_contrast = (1.0 - opts.background_contrast_weight) * z + opts.background_contrast_weight * z_back;
    // comet tail (radially away from the apex) is evidence for the needle
    let t0 = 2.0 * outer.eig.0.sqrt().min(3.0 * outer.eig.1.sqrt()) + 2.0;
    let below = beam_profile(g, (cu, cv), (du, dv), (t0, t0 + 20.0), half);
    let z_tail = below.mean.map_or(0.0, |m| (m - ring_mean) / noise);
    // a radial line (e.g. a boundary running along the beam) looks like a spot with a bright,
    // continuous "tail"; a comet tail is dimmer and broken (reverberation lines)
    let tail_cont = below.above_level;
    // echoes are blurred by the point-spread function (and widened by log compression); screen
    // graphics are crisp: compare the peak after the spot-scale blur with the raw peak
    let raw_peak = {
        let (w, h) = (frame.width() as usize, frame.height() as usize);
        let raw = frame.as_raw();
        let mut m = 0u8;
        for v in v0.saturating_sub(1)..=(v0 + 1).min(h - 1) {
            for &x in &raw[v * w + u0.saturating_sub(1)..=v * w + (u0 + 1).min(w - 1)] {
                m = m.max(x);
            }
        }
        f64::from(m)
    };
    let smooth_ratio = (peak - base) / (raw_peak - base).max(1e-6);
    // (reverberations repeat one diameter, 2 x axis offset, apart along the beam)
    let reach = 5.0 * opts.axis_offset_px.max(0.0);
    let peak_above = beam_profile(g, (cu, cv), (-du, -dv), (t0, t0 + reach), half).max;
    let reverb = if peak_above > base + 0.6 * (peak - base) {
        0.5
    } else {
        1.0
    };
    let shape = if elong < 0.6 * opts.max_elongation {
        1.0
    } else {
        1.0 - 0.6 * (elong - 0.6 * opts.max_elongation) / (0.4 * opts.max_elongation)
    };
    let clear = (1.0 - clutter / opts.max_clutter.max(1e-6)).clamp(0.0, 1.0);
    let tail = if tail_cont > 0.6 {
        0.3
    } else if opts.axis_offset_px > 0.0 {
        // the needle's comet tail: reverberations one diameter (2 x radius) apart along the beam;
        // calcifications and other compact reflectors cast a shadow there instead
        let step = 2.0 * opts.axis_offset_px;
        let (z_rev, z_mod) = reverberations(g, (cu, cv), (du, dv), step, (peak, base, ring_mean), noise);
        0.2 + 0.8 * sat(z_rev.max(z_mod), 2.0)
    } else {
        0.75 + 0.25 * sat(z_tail, 1.5)
    };
    // A weak needle echo (low contrast, heavy speckle) may have no visible reverberations; if the
    // spot is compact and clean (no clutter around) and casts no shadow, the missing tail is not
    // held against it as hard. Calcifications cast a shadow (a dark segment radially below,
    // `z_tail` well below the ring's mean) and keep the full penalty; elongated blobs as well.
    let no_shadow = z_tail > -1.5;
    let compact = outer.eig.0.sqrt() <= opts.compact_radius_px;
    // (and blurred well beyond `min_blur_ratio`: crisp screen glyphs are compact and clean too)
    let blurred = smooth_ratio >= opts.min_blur_ratio + 0.05;
    let tail = if opts.axis_offset_px > 0.0 && tail_cont <= 0.6 && no_shadow && compact && blurred {
        tail.max(opts.weak_tail_floor)
    } else {
        tail
    };
    let crisp = ((smooth_ratio - opts.min_blur_ratio) / 0.15 + 1.0).clamp(0.0, 1.0);
    let score = sat(z_contrast, opts.half_score_contrast) * shape * clear * reverb * tail * crisp;
    // A weak needle echo at the top of the needle's shadow: the shadow stands in for the comet
    // tail and adds to the contrast (screen graphics cast no shadow: no blur factor either).
    let axial_sd = {
        let (cuu, cvv, cuv) = outer.cov;
        (cuu * du * du + 2.0 * cuv * du * dv + cvv * dv * dv)
            .max(0.0)
            .sqrt()
    };
    let score = if opts.shadow_weight > 0.0
        && opts.axis_offset_px > 0.0
        && tail_cont <= 0.6
        && compact
        && axial_sd <= opts.max_shadowed_axial_sd_px
        && z_back <= opts.max_shadowed_contrast
    {
        let win = ShadowWindow {
            radius_px: opts.axis_offset_px,
            start_radii: opts.shadow_start_radii,
            length_radii: opts.shadow_length_radii,
        };
        match needle_shadow(g, (cu, cv), (du, dv), win, noise, opts.min_shadow_contrast) {
            Some(z_s) => {
                let z = z_contrast + opts.shadow_weight * z_s;
                score.max(sat(z, opts.half_score_contrast) * shape * clear * reverb)
            }
            None => score,
        }
    } else {
        score
    };
    Some(Detection {
        u: cu + (opts.axis_offset_px - arc_depth) * du,
        v: cv + (opts.axis_offset_px - arc_depth) * dv,
        score: score.clamp(0.0, 1.0),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::test_rng::Rng;

    /// Gaussian spots (lateral sigma 2.5, axial 2.0: a log-compressed echo) with a comet tail
    /// along +v, over noise.
    fn render(spots: &[(f64, f64)], noise: f64, seed: u64) -> GrayImage {
        let mut rng = Rng(seed | 1);
        GrayImage::from_fn(320, 240, |x, y| {
            let mut val = 30.0 + noise * (rng.next() - 0.5);
            for &(su, sv) in spots {
                let (du, dv) = (x as f64 - su, y as f64 - sv);
                val += 180.0 * (-du * du / (2.0 * 2.5 * 2.5) - dv * dv / (2.0 * 2.0 * 2.0)).exp();
                if dv > 3.0 && dv < 25.0 {
                    val += 40.0 * (-du * du / (2.0 * 2.0 * 2.0)).exp() * (-(dv - 3.0) / 10.0).exp();
                }
            }
            image::Luma([val.clamp(0.0, 255.0) as u8])
        })
    }

    #[test]
    fn single_spot_centre_and_radial_shift() {
        let tip = (150.4, 90.7);
        let f = render(&[tip], 30.0, 3);
        let mut sc = TScratch::default();
        let d = detect_t_spots(&f, &TSpotOptions::default(), &mut sc);
        assert_eq!(d.len(), 1);
        assert!(
            (d[0].u - tip.0).abs() < 0.3 && (d[0].v - tip.1).abs() < 0.3,
            "{d:?}"
        );
        assert!(d[0].score > 0.7);
        // apex straight above: the axis lies one radius further along +v (the tail is radial)
        let opts = TSpotOptions {
            axis_offset_px: 5.0,
            apex_px: Some((150.4, -200.0)),
            ..Default::default()
        };
        let d = detect_t_spots(&f, &opts, &mut sc);
        assert_eq!(d.len(), 1);
        assert!(
            (d[0].u - tip.0).abs() < 0.3 && (d[0].v - tip.1 - 5.0).abs() < 0.3,
            "{d:?}"
        );
    }

    /// The near wall of a needle (axis at `c`, radius `r`, beams along +v): a specular arc whose
    /// brightness falls off away from the point facing the transducer, over noise.
    fn render_arc(c: (f64, f64), r: f64, noise: f64, seed: u64) -> GrayImage {
        let mut rng = Rng(seed | 1);
        GrayImage::from_fn(320, 240, |x, y| {
            let mut val = 30.0 + noise * (rng.next() - 0.5);
            let (du, dv) = (x as f64 - c.0, y as f64 - c.1);
            // blur the arc with a Gaussian point-spread function by sampling it densely
            let mut acc = 0.0;
            for k in -40..=40 {
                let a = k as f64 * 0.025; // angle from the point facing the transducer, rad
                let (pu, pv) = (r * a.sin(), -r * a.cos());
                let w = (-(a / 0.6).powi(2)).exp();
                acc += w
                    * (-((du - pu).powi(2) / (2.0 * 2.2 * 2.2) + (dv - pv).powi(2) / (2.0 * 1.4 * 1.4)))
                        .exp();
            }
            val += 180.0 * acc / 20.0;
            image::Luma([val.clamp(0.0, 255.0) as u8])
        })
    }

    #[test]
    fn arc_correction_removes_the_near_wall_bias() {
        let c = (160.3, 120.6);
        let r = 6.0;
        let f = render_arc(c, r, 20.0, 9);
        let mut sc = TScratch::default();
        let opts = TSpotOptions {
            axis_offset_px: r,
            apex_px: Some((160.3, -300.0)),
            ..Default::default()
        };
        // (no reverberations are drawn: the scores are low; the geometry is what is tested)
        let d = t_spot_candidates(&f, &opts, &mut sc);
        let plain = t_spot_candidates(
            &f,
            &TSpotOptions {
                arc_correction: 0.0,
                ..opts.clone()
            },
            &mut sc,
        );
        assert!(!d.is_empty() && !plain.is_empty(), "{d:?} {plain:?}");
        let (e, e0) = ((d[0].v - c.1).abs(), (plain[0].v - c.1).abs());
        assert!(e < 0.2 && (d[0].u - c.0).abs() < 0.2, "{d:?} vs {c:?}");
        assert!(e0 > e + 0.05, "without the correction {e0} px, with {e} px");
    }

    /// Bright blobs around a spot (above half its height) are clutter and lower its score, but
    /// only when they also exceed the background by `clutter_noise_levels` noise levels (the
    /// rule that keeps speckle around weak echoes from counting as clutter).
    #[test]
    fn clutter_counts_only_above_the_noise_level() {
        let tip = (160.0, 100.0);
        let mut f = render(&[tip], 30.0, 11);
        // isolated blobs in the annulus around the spot (not in the tail sector below)
        for (bu, bv) in [
            (-14.0, -6.0),
            (14.0, -6.0),
            (0.0, -15.0),
            (-15.0, 4.0),
            (15.0, 4.0),
        ] {
            for v in 0..240u32 {
                for u in 0..320u32 {
                    let (du, dv) = (u as f64 - tip.0 - bu, v as f64 - tip.1 - bv);
                    let add = 170.0 * (-(du * du + dv * dv) / (2.0 * 2.0 * 2.0)).exp();
                    let px = f.get_pixel_mut(u, v);
                    px[0] = (f64::from(px[0]) + add).min(255.0) as u8;
                }
            }
        }
        let score = |levels: f64| {
            let opts = TSpotOptions {
                axis_offset_px: 5.0,
                apex_px: Some((160.0, -300.0)),
                clutter_noise_levels: levels,
                ..Default::default()
            };
            let mut sc = TScratch::default();
            let d = t_spot_candidates(&f, &opts, &mut sc);
            d.iter()
                .find(|d| (d.u - tip.0).hypot(d.v - tip.1 - 5.0) < 1.5)
                .map_or(0.0, |d| d.score)
        };
        let (counted, ignored) = (score(3.0), score(1e6));
        assert!(ignored > 0.2, "{ignored}");
        assert!(
            counted < 0.5 * ignored,
            "clutter counted {counted}, ignored {ignored}"
        );
    }

    #[test]
    fn multi_spot_mode_and_rejections() {
        let spots = [
            (60.0, 60.0),
            (160.0, 62.0),
            (260.0, 64.0),
            (60.0, 150.0),
            (160.0, 152.0),
            (260.0, 154.0),
        ];
        let mut f = render(&spots, 20.0, 5);
        // a long bright boundary: must not be reported
        for x in 20..300u32 {
            for dy in 0..3u32 {
                f.put_pixel(x, 210 + dy, image::Luma([230]));
            }
        }
        let mut sc = TScratch::default();
        let opts = TSpotOptions {
            max_spots: 6,
            ..Default::default()
        };
        let d = detect_t_spots(&f, &opts, &mut sc);
        assert_eq!(d.len(), 6, "{d:?}");
        for s in spots {
            assert!(
                d.iter().any(|d| (d.u - s.0).hypot(d.v - s.1) < 0.5),
                "{s:?} {d:?}"
            );
        }
        let mut rng = Rng(7);
        let empty = GrayImage::from_fn(320, 240, |_, _| image::Luma([(30.0 + 30.0 * rng.next()) as u8]));
        assert!(detect_t_spots(&empty, &opts, &mut sc).is_empty());
    }

    /// A weak, thin echo (lateral sigma 2.5, axial 1.2 pixels, `amp` gray levels) at `spot` with
    /// two faint reverberations (`tail` times 0.3 and 0.15 of it, 10 and 20 pixels below) over
    /// speckle-like tissue (gray 70, noise grains of about 5 x 3 pixels, sd about 14), beams
    /// along +v; `dark(du, dv)` (offsets from the echo, pixels) scales the tissue there.
    fn render_weak(
        spot: (f64, f64),
        amp: f64,
        tail: f64,
        dark: &dyn Fn(f64, f64) -> f64,
        seed: u64,
    ) -> GrayImage {
        let (w, h) = (320usize, 240usize);
        let mut rng = Rng(seed | 1);
        let white: Vec<f64> = (0..w * h).map(|_| rng.next() - 0.5).collect();
        let grain = |x: usize, y: usize| {
            let mut acc = 0.0;
            for yy in y.saturating_sub(1)..=(y + 1).min(h - 1) {
                for xx in x.saturating_sub(2)..=(x + 2).min(w - 1) {
                    acc += white[yy * w + xx];
                }
            }
            acc
        };
        GrayImage::from_fn(w as u32, h as u32, |x, y| {
            let (du, dv) = (x as f64 - spot.0, y as f64 - spot.1);
            let tissue = dark(du, dv) * (70.0 + 12.0 * grain(x as usize, y as usize));
            let line =
                |depth: f64| (-du * du / (2.0 * 2.5 * 2.5) - (dv - depth).powi(2) / (2.0 * 1.2 * 1.2)).exp();
            let echo = amp * (line(0.0) + tail * (0.3 * line(10.0) + 0.15 * line(20.0)));
            image::Luma([(tissue + echo).clamp(0.0, 255.0) as u8])
        })
    }

    /// A weak echo (4 to 6 noise levels, faint reverberations) is found by the shadow below it,
    /// at the right place; without the shadow, or with the shadow evidence disabled, it is not. Dark regions that are not a needle's shadow give it nothing: a round cyst below it, a
    /// streak that began higher up (the spot is not its top), or a thick blob whose shadow starts
    /// right below it (a calcification).
    #[test]
    fn weak_echo_found_by_its_shadow() {
        let (spot, r) = ((160.3, 70.6), 5.0);
        let opts = TSpotOptions {
            axis_offset_px: r,
            apex_px: Some((160.3, -300.0)),
            ..Default::default()
        };
        let off = TSpotOptions {
            shadow_weight: 0.0,
            ..opts.clone()
        };
        let mut sc = TScratch::default();
        let streak = |from: f64| move |du: f64, dv: f64| if du.abs() <= r && dv >= from { 0.35 } else { 1.0 };
        for seed in [1, 5, 9] {
            let shadowed = render_weak(spot, 80.0, 1.0, &streak(2.0 * r), seed);
            let d = detect_t_spots(&shadowed, &opts, &mut sc);
            assert_eq!(d.len(), 1, "seed {seed}: {d:?}");
            assert!(
                (d[0].u - spot.0).hypot(d[0].v - spot.1 - r) < 1.0,
                "seed {seed}: {d:?}"
            );
            assert!(detect_t_spots(&shadowed, &off, &mut sc).is_empty(), "seed {seed}");
            let plain = render_weak(spot, 80.0, 1.0, &|_, _| 1.0, seed);
            assert!(detect_t_spots(&plain, &opts, &mut sc).is_empty(), "seed {seed}");
            let cyst = |du: f64, dv: f64| if du.hypot(dv - 35.0) < 25.0 { 0.35 } else { 1.0 };
            let cyst = render_weak(spot, 80.0, 1.0, &cyst, seed);
            assert!(detect_t_spots(&cyst, &opts, &mut sc).is_empty(), "seed {seed}");
            let inside = render_weak(spot, 80.0, 1.0, &streak(-60.0), seed);
            assert!(detect_t_spots(&inside, &opts, &mut sc).is_empty(), "seed {seed}");
            let mut thick = render_weak(spot, 0.0, 0.0, &streak(r), seed);
            for (x, y, p) in thick.enumerate_pixels_mut() {
                let (du, dv) = (f64::from(x) - spot.0, f64::from(y) - spot.1);
                let add = 80.0 * (-du * du / (2.0 * 2.5 * 2.5) - dv * dv / (2.0 * 3.0 * 3.0)).exp();
                p[0] = (f64::from(p[0]) + add).min(255.0) as u8;
            }
            assert!(detect_t_spots(&thick, &opts, &mut sc).is_empty(), "seed {seed}");
        }
    }
}
