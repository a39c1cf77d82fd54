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
//!    show no reverberations; calcifications cast a shadow and do not get it); a spot whose
//!    low-level region joins a line (a reflector ending at the needle or running through it) is
//!    looked at near its peak instead, where it separates from a dimmer line (`t_line`; then the
//!    ring and the clutter leave out the line's directions and a comet tail is required); a
//!    bright tail counts as a radial line unless it is the needle's comb of reverberations one
//!    diameter apart (see [`TSpotOptions::min_comb_modulation`]); weak, compact,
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
use crate::sat;
use crate::stage_clock::{StageClock, MAX_STAGES};
use crate::t_evidence::{beam_profile, comb_modulation, needle_shadow, reverberations, ShadowWindow};
use crate::t_line::{line_sectors, split_from_line, SplitParams, RING_ANGLES, TAIL_SECTOR_COS};
use crate::Detection;

pub use crate::t_spot_options::{TSpotOptions, BACKGROUND_CONTRAST_CAP};

/// Reusable buffers of [`detect_t_spots`] (grown on demand).
#[derive(Debug, Clone, Default)]
pub struct TScratch {
    tmp: Plane,
    smooth: Plane,
    integral: IntegralImage,
    /// Box means of one row.
    back_row: Vec<f32>,
    bits: Vec<u64>,
    peaks: Vec<(f32, usize, usize)>,
    flood: FloodScratch,
    ring: Vec<f64>,
    /// Time per stage ([`crate::stage_clock::T_STAGES`]).
    clock: StageClock,
}

impl TScratch {
    /// Nanoseconds spent in each of [`crate::stage_clock::T_STAGES`] (in order) since the last
    /// call, over every frame detected with this scratch.
    pub fn take_stage_ns(&mut self) -> [u64; MAX_STAGES] {
        self.clock.take()
    }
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
    t_spot_candidates_with_evidence(frame, opts, scratch)
        .into_iter()
        .map(|c| c.spot)
        .collect()
}

/// A T-plane candidate: the axis point with its score, and the evidence the score comes from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpotCandidate {
    /// The axis point (pixels) and its score.
    pub spot: Detection,
    /// What the spot shows (see [`spot_score`]).
    pub evidence: TSpotEvidence,
}

/// [`t_spot_candidates`] with each candidate's evidence.
pub fn t_spot_candidates_with_evidence(
    frame: &GrayImage,
    opts: &TSpotOptions,
    scratch: &mut TScratch,
) -> Vec<SpotCandidate> {
    spot_candidates(frame, opts, scratch, None)
}

/// A search of a small window where the needle is expected (e.g. where the robot's kinematics
/// put it): the candidates whose peak lies within `radius_px` of `center_px` (pixels), from
/// local maxima `noise_levels` noise levels over the background upward (the whole frame's
/// search starts at 3: in a small window fewer speckle maxima compete), best first.
pub fn t_spot_candidates_near(
    frame: &GrayImage,
    opts: &TSpotOptions,
    scratch: &mut TScratch,
    center_px: (f64, f64),
    radius_px: f64,
    noise_levels: f64,
) -> Vec<SpotCandidate> {
    spot_candidates(frame, opts, scratch, Some((center_px, radius_px, noise_levels)))
}

/// Candidates of the whole frame (local maxima 3 noise levels over the background), or of a
/// window `(centre, radius, noise levels)`.
fn spot_candidates(
    frame: &GrayImage,
    opts: &TSpotOptions,
    scratch: &mut TScratch,
    window: Option<((f64, f64), f64, f64)>,
) -> Vec<SpotCandidate> {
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
    s.clock.start();
    gaussian_blur_gray(frame, opts.spot_sigma_px, &mut s.tmp, &mut s.smooth);
    s.clock.lap(0);
    // the local background: box means of the frame at the points that need one
    integral_image(frame, &mut s.integral);
    let rb = opts.background_radius_px.max(2);
    let back = |u: usize, v: usize| s.integral.box_mean(u, v, rb).unwrap_or(0.0);
    // robust noise of the response (mean absolute value ~ 0.8 sd for Gaussian noise), over
    // every third pixel of every third row (the row's box means at once; the sum in scan order)
    let (mut acc, mut cnt) = (0.0f64, 0usize);
    s.back_row.resize(w, 0.0);
    for v in (0..h).step_by(3) {
        s.integral.box_mean_row(v, rb, &mut s.back_row);
        for (x, b) in s.smooth.row(v).chunks(3).zip(s.back_row.chunks(3)) {
            acc += f64::from((x[0] - b[0]).abs());
            cnt += 1;
        }
    }
    let noise = (1.25 * acc / cnt.max(1) as f64).max(1.0);
    let levels = window.map_or(3.0, |w| w.2);
    let thr = (levels * noise) as f32;
    s.clock.lap(1);
    s.peaks.clear();
    let n = w - 2;
    // (a window's rows only; its peaks beyond the radius are dropped below)
    let rows = match window {
        Some(((_, cv), r, _)) => {
            let lo = (cv - r - 1.0).floor().max(1.0) as usize;
            let hi = ((cv + r + 2.0).ceil().max(0.0) as usize).min(h - 1);
            lo.min(hi)..hi
        }
        None => 1..h - 1,
    };
    for v in rows {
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
    if let Some(((cu, cv), r, _)) = window {
        s.peaks
            .retain(|&(_, u, v)| (u as f64 - cu).hypot(v as f64 - cv) <= r);
    }
    s.peaks
        .sort_unstable_by(|a, b| b.0.total_cmp(&a.0).then((a.2, a.1).cmp(&(b.2, b.1))));
    s.peaks.truncate(opts.max_candidates.max(1));
    s.clock.lap(2);
    s.flood.prepare(w * h);
    let mut found: Vec<SpotCandidate> = Vec::new();
    let peaks = std::mem::take(&mut s.peaks);
    for &(_, u, v) in &peaks {
        if let Some(d) = evaluate(frame, u, v, noise, opts, s) {
            found.push(d);
        }
    }
    s.peaks = peaks;
    found.sort_by(|a, b| {
        let (a, b) = (&a.spot, &b.spot);
        b.score
            .total_cmp(&a.score)
            .then(a.v.total_cmp(&b.v))
            .then(a.u.total_cmp(&b.u))
    });
    let mut out: Vec<SpotCandidate> = Vec::new();
    let sep2 = opts.min_separation_px * opts.min_separation_px;
    for d in found {
        if out
            .iter()
            .all(|o| (o.spot.u - d.spot.u).powi(2) + (o.spot.v - d.spot.v).powi(2) >= sep2)
        {
            out.push(d);
        }
    }
    s.clock.lap(3);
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

fn evaluate(
    frame: &GrayImage,
    u0: usize,
    v0: usize,
    noise: f64,
    opts: &TSpotOptions,
    s: &mut TScratch,
) -> Option<SpotCandidate> {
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
) -> Option<SpotCandidate> {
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
    let elong = (outer.eig.0 / outer.eig.1).sqrt();
    // A needle's spot at the end of (or on) a line-like reflector: the low-level region joins the
    // line; close to the peak the spot separates from a dimmer line (needles only: the comet tail
    // is the evidence asked for then).
    let on_line = outer.touches || elong > opts.max_elongation;
    // (a spot that does not separate from the line is scored on its whole region: its
    // elongation lowers the score; it is not dropped, a needle may touch a boundary)
    let (outer, on_line) = if on_line {
        let params = SplitParams {
            level: opts.line_split_level,
            window_px: r,
            max_sd_px: opts.compact_radius_px,
            max_elongation: 0.5 * opts.max_elongation,
        };
        match split_from_line(g, (u0, v0), (peak, base), params, &mut s.flood) {
            Some(split) => (split, true),
            None => (outer, true),
        }
    } else {
        (outer, false)
    };
    // whether it separated: a spot that does not separate from its line is barely a spot
    let separated = !on_line || {
        let e = (outer.eig.0 / outer.eig.1).sqrt();
        !(outer.touches || e > opts.max_elongation)
    };
    let elong = (outer.eig.0 / outer.eig.1).sqrt();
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
    // (around a spot split from a line, at least the ring of the largest compact spot: the region
    // near the peak is smaller than the low-level one the radius is meant for)
    let ring_sd = if on_line {
        outer.eig.0.sqrt().max(opts.compact_radius_px)
    } else {
        outer.eig.0.sqrt()
    };
    let ring_r = 2.0 * ring_sd + 3.0;
    // (the directions a line leaves the spot in are left out too; the spot must stand clearly
    // above the line beside it)
    // (a spot that stands barely above the line beside it, or on a line as bright as itself,
    // is more likely a bright patch of the line: its score is lowered, not dropped)
    let (line_mask, clear_of_line) = if on_line && separated {
        let max_run = opts.max_line_width_angles;
        match line_sectors(g, (cu, cv), (du, dv), ring_r, lo, max_run) {
            Some(ls) => {
                let clear = peak - ls.level >= opts.min_line_margin * noise
                    && ls.level - base <= opts.max_line_height * (peak - base);
                (ls.mask, clear)
            }
            None => (0, false),
        }
    } else {
        (0, !on_line)
    };
    s.ring.clear();
    let n_ring = RING_ANGLES;
    let (mut clutter, mut n_ann) = (0usize, 0usize);
    let half = (base + 0.5 * (peak - base)) as f32;
    // (clutter is counted above half the spot's height, but at least `clutter_noise_levels` noise
    // levels over the background: around a weak spot, half its height is within the speckle)
    let clutter_level = half.max((base + opts.clutter_noise_levels * noise) as f32);
    for k in 0..n_ring {
        let a = k as f64 * std::f64::consts::TAU / n_ring as f64;
        let (ru, rv) = (a.cos(), a.sin());
        if ru * du + rv * dv > TAIL_SECTOR_COS || line_mask & (1 << k) != 0 {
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
    let z_below = below.mean.map_or(0.0, |m| (m - ring_mean) / noise);
    // a radial line (e.g. a boundary running along the beam) looks like a spot with a bright,
    // continuous "tail"; a comet tail is dimmer and broken (reverberation lines)
    let tail_continuous = below.above_level > 0.6;
    let needle = opts.axis_offset_px > 0.0;
    let step = 2.0 * opts.axis_offset_px;
    let z_tail = if !needle {
        0.0
    } else if tail_continuous {
        // (unless it is the needle's comb: strong reverberations one diameter apart that fill
        // the tail above half the spot's height)
        if opts.min_comb_modulation > 0.0 {
            comb_modulation(g, (cu, cv), (du, dv), step, peak, noise)
        } else {
            0.0
        }
    } else {
        let (z_rev, z_mod) = reverberations(g, (cu, cv), (du, dv), step, (peak, base, ring_mean), noise);
        z_rev.max(z_mod)
    };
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
    let axial_sd = {
        let (cuu, cvv, cuv) = outer.cov;
        (cuu * du * du + 2.0 * cuv * du * dv + cvv * dv * dv)
            .max(0.0)
            .sqrt()
    };
    let compact = outer.eig.0.sqrt() <= opts.compact_radius_px;
    // the needle's acoustic shadow below every spot (the association judges a candidate by
    // what it shows near where the robot puts the needle, not by its frame-alone score); the
    // score takes it where it may stand in for a weak echo's tail: a compact spot, thin along
    // the beam (a wall echo is one pulse long), without a continuous tail, off lines
    let win = ShadowWindow {
        radius_px: opts.axis_offset_px,
        start_radii: opts.shadow_start_radii,
        length_radii: opts.shadow_length_radii,
    };
    let shadow = if opts.shadow_weight > 0.0 && needle {
        needle_shadow(g, (cu, cv), (du, dv), win, noise, opts.min_shadow_contrast)
    } else {
        Default::default()
    };
    let z_shadow = shadow
        .beyond_tail
        .filter(|_| !on_line && !tail_continuous && compact && axial_sd <= opts.max_shadowed_axial_sd_px);
    let shadow_below = shadow.from_spot;
    let ev = TSpotEvidence {
        z_contrast,
        z_background: z_back,
        z_tail,
        z_below,
        z_shadow,
        z_shadow_below: shadow_below.unwrap_or(0.0),
        elongation: elong,
        clutter,
        blur_ratio: smooth_ratio,
        compact,
        below_brighter_echo: peak_above > base + 0.6 * (peak - base),
        tail_continuous,
        on_line,
        clear_of_line,
    };
    let score = spot_score(&ev, opts);
    Some(SpotCandidate {
        spot: Detection {
            u: cu + (opts.axis_offset_px - arc_depth) * du,
            v: cv + (opts.axis_offset_px - arc_depth) * dv,
            score: score.clamp(0.0, 1.0),
        },
        evidence: ev,
    })
}

/// What a T-plane spot shows, in the units the score combines (see [`spot_score`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TSpotEvidence {
    /// The spot's peak over its surroundings (a blend of the ring around it and the box-mean
    /// background, see [`TSpotOptions::background_contrast_weight`]), noise levels: its
    /// significance against the local speckle.
    pub z_contrast: f64,
    /// The peak over the box-mean background alone, noise levels.
    pub z_background: f64,
    /// Comet-tail evidence radially below the spot (reverberations one diameter apart, or the
    /// comb modulation of a continuous tail), noise levels; 0 without a needle radius.
    pub z_tail: f64,
    /// The mean level of the beam just below the spot over the ring around it, noise levels
    /// (below -1.5: a shadow starts right under it).
    pub z_below: f64,
    /// The needle's acoustic shadow below the spot, noise levels, where measured (see
    /// [`TSpotOptions::shadow_weight`]).
    pub z_shadow: Option<f64>,
    /// The needle's acoustic shadow below the spot whatever the spot's shape (a streak of the
    /// needle's diameter starting under it, darker than the beam beside it), noise levels; 0
    /// where there is none or no needle radius is known. The score uses it only as
    /// [`TSpotEvidence::z_shadow`]; the association adds it to the spot's contrast.
    pub z_shadow_below: f64,
    /// Ratio of the principal axes of the spot's low-level region.
    pub elongation: f64,
    /// Fraction of the annulus around the spot as bright as the spot (other structures).
    pub clutter: f64,
    /// The peak's height after the spot-scale blur over the raw peak's (screen graphics are
    /// crisp, echoes are blurred by the point-spread function).
    pub blur_ratio: f64,
    /// The low-level region's major standard deviation is at most
    /// [`TSpotOptions::compact_radius_px`].
    pub compact: bool,
    /// A brighter echo lies one to five diameters above along the beam (the spot may be its
    /// reverberation).
    pub below_brighter_echo: bool,
    /// The spot's bright "tail" runs on continuously along the beam (a radial boundary, unless
    /// its comb modulation says reverberations).
    pub tail_continuous: bool,
    /// The spot's low-level region joins a line-like structure.
    pub on_line: bool,
    /// Off lines, or standing clearly above the line it sits on (see
    /// [`TSpotOptions::line_split_level`]).
    pub clear_of_line: bool,
}

/// The score of a T-plane spot in `[0, 1]`, the frame-alone confidence that it is the needle
/// (compare with [`TSpotOptions::min_score`]). Its contrast, `z^2 / (z^2 + half_score_contrast^2)`,
/// times factors: the needle's comet tail (from 0.2 without one to 1; compact, clean spots
/// without a shadow keep at least [`TSpotOptions::weak_tail_floor`], as a weak echo lost in
/// speckle shows no tail either), elongation (a boundary), clutter around it, crispness (screen
/// graphics), a brighter echo just above (a reverberation), a continuous radial tail that is no
/// comb (a radial boundary), and a line it does not stand out of (0.1). A weak, compact spot at
/// the top of a long narrow shadow may score with the shadow added to its contrast instead. On a
/// frame alone a needle's cross-section is told from a calcification or a bright speck by such
/// signs; with the robot's kinematics (`truscal_pipeline::associate`), the candidates are
/// judged by their contrast and their place instead, so none is dropped here.
pub fn spot_score(ev: &TSpotEvidence, opts: &TSpotOptions) -> f64 {
    let me = opts.max_elongation;
    let shape = if ev.elongation < 0.6 * me {
        1.0
    } else {
        (1.0 - 0.6 * (ev.elongation - 0.6 * me) / (0.4 * me)).max(0.0)
    };
    let clear = (1.0 - ev.clutter / opts.max_clutter.max(1e-6)).clamp(0.0, 1.0);
    let crisp = ((ev.blur_ratio - opts.min_blur_ratio) / 0.15 + 1.0).clamp(0.0, 1.0);
    let reverb = if ev.below_brighter_echo { 0.5 } else { 1.0 };
    let line = if ev.clear_of_line { 1.0 } else { 0.1 };
    let needle = opts.axis_offset_px > 0.0;
    let tail = if ev.tail_continuous && needle {
        if ev.z_tail >= opts.min_comb_modulation {
            0.2 + 0.8 * sat(ev.z_tail, 2.0)
        } else {
            0.3
        }
    } else if ev.tail_continuous {
        0.3
    } else if needle {
        let t = 0.2 + 0.8 * sat(ev.z_tail, 2.0);
        // a spot on a line needs its comet tail: a bright speckle on a boundary has none
        if ev.on_line && ev.z_tail < opts.min_line_tail {
            0.1
        } else {
            t
        }
    } else {
        0.75 + 0.25 * sat(ev.z_below, 1.5)
    };
    // a weak needle echo may show no reverberations: compact, clean, unshadowed and blurred
    // spots keep a floor (calcifications cast a shadow and keep the full penalty)
    let blurred = ev.blur_ratio >= opts.min_blur_ratio + 0.05;
    let tail = if needle && !ev.on_line && !ev.tail_continuous && ev.z_below > -1.5 && ev.compact && blurred {
        tail.max(opts.weak_tail_floor)
    } else {
        tail
    };
    let score = sat(ev.z_contrast, opts.half_score_contrast) * shape * clear * reverb * tail * crisp * line;
    // a weak echo at the top of the needle's shadow: the shadow stands in for the comet tail
    // and adds to the contrast (not for bright spots: a bright spot over a shadow is more
    // likely a calcification)
    match ev.z_shadow {
        Some(z_s) if ev.z_background <= opts.max_shadowed_contrast => {
            let z = ev.z_contrast + opts.shadow_weight * z_s;
            score.max(sat(z, opts.half_score_contrast) * shape * clear * reverb * line)
        }
        _ => score,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::test_rng::{Grain, Rng};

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
        let grain = Grain::new(w, h, &mut rng);
        GrayImage::from_fn(w as u32, h as u32, |x, y| {
            let (du, dv) = (x as f64 - spot.0, y as f64 - spot.1);
            let tissue = dark(du, dv) * (70.0 + 12.0 * grain.at(x as usize, y as usize));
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
