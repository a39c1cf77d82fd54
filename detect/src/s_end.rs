//! Where a candidate line's echo ends, on the profiles along the line (`v` is depth, beams
//! run down the columns):
//! - [`profile_at`]: the smoothed frame across the line;
//! - [`profile_lin`]: the echo's linear amplitude across the line (the end is fitted on
//!   amplitudes, not on log-compressed gray levels);
//! - [`refine_local_edge`]: the tip's own step refitted over a short window (the shaft's level
//!   drifts and may fall in stages);
//! - [`reverb_end`]: where the needle's reverberations end before its echo does: the echo
//!   running on at its level past that point is another reflector's (a decoy crossing the
//!   line or touching the tip), since the needle repeats its own echo below itself up to its
//!   tip.

use image::GrayImage;

use crate::frame::Plane;
use crate::subpixel::{fit_falling_edge, EdgeFit, Line2};

/// Sample of the smoothed image averaged over perpendicular offsets -1, 0, 1 px at arc length `t`.
pub(crate) fn profile_at(img: &Plane, line: &Line2, t: f64) -> Option<f64> {
    let (nu, nv) = (-line.dir.1, line.dir.0);
    let (u, v) = line.at(t);
    let mut s = 0.0;
    for k in [-1.0, 0.0, 1.0] {
        s += f64::from(img.sample(u + k * nu, v + k * nv)?);
    }
    Some(s / 3.0)
}

/// Linear amplitude of the raw frame at `(u, v)` (bilinear over the amplitudes of the four
/// neighbouring pixels).
pub(crate) fn sample_lin(raw: &GrayImage, lut: &[f32], u: f64, v: f64) -> Option<f64> {
    let (w, h) = (raw.width() as usize, raw.height() as usize);
    if !(u >= 0.0 && v >= 0.0) || u > (w - 1) as f64 || v > (h - 1) as f64 {
        return None;
    }
    // (truncation is the floor here, `u, v >= 0`, without a library call)
    let (u0, v0) = (u as usize, v as usize);
    let (u1, v1) = ((u0 + 1).min(w - 1), (v0 + 1).min(h - 1));
    let (fu, fv) = (u - u0 as f64, v - v0 as f64);
    let px = raw.as_raw();
    let a = |uu: usize, vv: usize| f64::from(lut[usize::from(px[vv * w + uu])]);
    let top = a(u0, v0) + (a(u1, v0) - a(u0, v0)) * fu;
    let bot = a(u0, v1) + (a(u1, v1) - a(u0, v1)) * fu;
    Some(top + (bot - top) * fv)
}

/// Linear amplitude profile across the echo (perpendicular offsets -2..2 px) at arc length `t`.
pub(crate) fn profile_lin(raw: &GrayImage, lut: &[f32], line: &Line2, t: f64) -> Option<f64> {
    let (nu, nv) = (-line.dir.1, line.dir.0);
    let (u, v) = line.at(t);
    let mut s = 0.0;
    for k in [-2.0, -1.0, 0.0, 1.0, 2.0] {
        s += sample_lin(raw, lut, u + k * nu, v + k * nv)?;
    }
    Some(s / 5.0)
}

/// Widest end (erf sigma, pixels) taken as one clean step: the lateral point-spread of the
/// echo's end; wider fits span several falls.
pub(crate) const MAX_STEP_WIDTH_PX: f64 = 4.0;
/// Half-length of the window of the second, local edge fit, pixels.
const LOCAL_EDGE_HALF_PX: f64 = 10.0;

/// The shaft's echo level drifts along the needle (attenuation, speckle, a needle tilted out
/// of the plane fading toward its tip), and may fall in stages (bright stretches before the
/// end). One erf over the whole window averages the high level over the shaft and, over staged
/// falls, comes out wide and centred between them: short of the tip either way. So the end is
/// refitted within [`LOCAL_EDGE_HALF_PX`] of a local start: the first fit's position, or, if
/// that fit is wider than [`MAX_STEP_WIDTH_PX`], the steepest fall inside its transition (means
/// of 3 samples either side), the tip's own sharp step. `None` keeps the first fit.
pub(crate) fn refine_local_edge(ts: &[f64], ys: &[f64], first: EdgeFit) -> Option<EdgeFit> {
    if ts.len() < 8 {
        return None;
    }
    let t0 = if first.width > MAX_STEP_WIDTH_PX {
        let (lo, hi) = (
            first.position - 2.0 * first.width,
            first.position + 2.0 * first.width,
        );
        let mut steepest = (f64::NEG_INFINITY, 0.0);
        for i in 3..ys.len() - 2 {
            let t = 0.5 * (ts[i - 1] + ts[i]);
            if t < lo || t > hi {
                continue;
            }
            let drop = (ys[i - 3] + ys[i - 2] + ys[i - 1]) - (ys[i] + ys[i + 1] + ys[i + 2]);
            if drop > steepest.0 {
                steepest = (drop, t);
            }
        }
        if !(steepest.0 > 0.0) {
            return None;
        }
        steepest.1
    } else {
        first.position
    };
    // the samples are in increasing `t` (one `y` each): those within the window, `|t - t0| <=
    // LOCAL_EDGE_HALF_PX`, are a run of them
    let near = |t: f64| (t - t0).abs() <= LOCAL_EDGE_HALF_PX;
    let lo = ts.partition_point(|&t| t < t0 && !near(t));
    let hi = ts.partition_point(|&t| t <= t0 || near(t)).min(ys.len());
    let local = fit_falling_edge(&ts[lo..hi], &ys[lo..hi], t0, first.width.min(MAX_STEP_WIDTH_PX))?;
    // a local step that is itself wide, or wandered off, is no better than the first fit
    (local.width <= MAX_STEP_WIDTH_PX && (local.position - t0).abs() < 5.0).then_some(local)
}

/// Half-length of the window in which the echo's own fall refines the reverberations' end,
/// pixels (short: a reflector running on from the tip brightens the echo again within a few
/// pixels).
const ECHO_NEAR_HALF_PX: f64 = 5.0;
/// Largest shift from the reverberations' end to the echo's own fall, pixels.
const ECHO_NEAR_MAX_SHIFT_PX: f64 = 3.0;
/// Largest level after the echo's own fall, as a fraction of the level before it (linear
/// amplitudes): a fall to the background, not the dip where a reflector touches the tip.
const ECHO_NEAR_MAX_RESIDUAL: f64 = 0.5;

/// The echo's own fall near the reverberations' end `end` (arc length along `line`, pixels):
/// an erf fit of the linear-amplitude profile of `raw` within [`ECHO_NEAR_HALF_PX`] of it,
/// the sharper estimate of the tip where the echo does fall there (the reverberations' end
/// carries their own blur and the level of what lies below). `None` (keep `end`) unless the fit
/// falls cleanly (width at most [`MAX_STEP_WIDTH_PX`]) within [`ECHO_NEAR_MAX_SHIFT_PX`] to at
/// most [`ECHO_NEAR_MAX_RESIDUAL`] of its level.
/// `ts` and `ys` are scratch.
pub(crate) fn echo_fall_near(
    raw: &GrayImage,
    lut: &[f32],
    line: &Line2,
    end: &EdgeFit,
    ts: &mut Vec<f64>,
    ys: &mut Vec<f64>,
) -> Option<f64> {
    ts.clear();
    ys.clear();
    let mut t = end.position - ECHO_NEAR_HALF_PX;
    while t <= end.position + ECHO_NEAR_HALF_PX {
        if let Some(y) = profile_lin(raw, lut, line, t) {
            ts.push(t);
            ys.push(y);
        }
        t += 1.0;
    }
    let fit = fit_falling_edge(ts, ys, end.position, end.width.clamp(0.5, MAX_STEP_WIDTH_PX))?;
    (fit.width <= MAX_STEP_WIDTH_PX
        && (fit.position - end.position).abs() <= ECHO_NEAR_MAX_SHIFT_PX
        && fit.high > 0.0
        && fit.low <= ECHO_NEAR_MAX_RESIDUAL * fit.high)
        .then_some(fit.position)
}

/// Reverberation lines below the echo whose contrast makes the reverberation profile (the first
/// two: each further one is fainter, 7 dB on simulated frames, and a spacing a little off the
/// nominal diameter adds up).
const REVERB_LINES: usize = 2;
/// Depth offsets around each reverberation line, and around the gap half a spacing below it,
/// averaged, pixels along the beam.
const REVERB_BAND_PX: [f64; 3] = [-1.0, 0.0, 1.0];
/// How far before the echo's end the reverberations' end is searched, pixels of arc length.
const REVERB_SEARCH_PX: f64 = 120.0;
/// Spacing of the reverberation profile's samples along the line, pixels (the frame is
/// smoothed; the step is placed by a fit on samples 1 px apart).
const REVERB_STEP_PX: f64 = 2.0;
/// Window before the reverberations' end giving their level, pixels.
const REVERB_WINDOW_PX: f64 = 20.0;
/// Gap either side of the reverberations' end (their blur), pixels.
const REVERB_GAP_PX: f64 = 2.0;
/// Short windows after the reverberations' end that must all stay below the midpoint of the
/// two levels (the reverberations stop, they are not interrupted), pixels.
const REVERB_SHORT_PX: f64 = 6.0;
/// Largest level of a reverberation line's contrast past its end, as a fraction of its level
/// before it (the lines stop: speckle and shadow have no contrast).
const REVERB_RESIDUAL: f64 = 0.3;
/// Largest fall of the echo across the reverberations' end, as a fraction of the greatest fall
/// of a reverberation line: the echo of a needle that fades (out of the plane) falls at least as
/// much as its reverberations, which repeat it a fixed number of dB lower.
const ECHO_FALL_FRACTION: f64 = 0.5;

/// Where the needle's reverberations end (see [`reverb_end`]).
#[derive(Debug, Clone, Copy)]
pub(crate) struct ReverbEnd {
    /// The blurred step of their linear amplitude (position: arc length along the line, pixels).
    pub edge: EdgeFit,
    /// Their fall there on the smoothed frame, gray levels.
    pub fall_gray: f64,
}

/// The contrast of the needle's `k`-th reverberation line (`k >= 1`) in the column through
/// `(u, v)` (a point of the echo): the level `k d` below the echo (`+v`) minus that of the gap
/// half a spacing below it (`(k + 1/2) d`), each the mean over [`REVERB_BAND_PX`]. Speckle and
/// a shadow give about 0, whatever their level. `None` if a sample is outside.
fn comb(sample: &impl Fn(f64, f64) -> Option<f64>, u: f64, v: f64, d: f64, k: usize) -> Option<f64> {
    let (line, gap) = (v + k as f64 * d, v + (k as f64 + 0.5) * d);
    let mut acc = 0.0;
    for o in REVERB_BAND_PX {
        acc += sample(u, line + o)? - sample(u, gap + o)?;
    }
    Some(acc / REVERB_BAND_PX.len() as f64)
}

/// The mean [`comb`] contrast of the first [`REVERB_LINES`] reverberation lines.
fn comb_mean(sample: &impl Fn(f64, f64) -> Option<f64>, u: f64, v: f64, d: f64) -> Option<f64> {
    let mut acc = 0.0;
    for k in 1..=REVERB_LINES {
        acc += comb(sample, u, v, d, k)?;
    }
    Some(acc / REVERB_LINES as f64)
}

/// Reusable buffers of [`reverb_end`].
#[derive(Debug, Clone, Default)]
pub(crate) struct ReverbBuf {
    /// Prefix sums and counts of the [`comb`] contrast of each reverberation line (gray levels).
    sums: Vec<[f64; REVERB_LINES]>,
    counts: Vec<[usize; REVERB_LINES]>,
    ts: Vec<f64>,
    ys: Vec<f64>,
}

/// What [`reverb_end`] compares.
#[derive(Debug, Clone, Copy)]
pub(crate) struct ReverbQuery {
    /// Arc lengths of the echo's start and end along the line, pixels.
    pub span: (f64, f64),
    /// Blur of the echo's end (erf sigma), pixels: the echo runs on at its level up to two of
    /// them before its end.
    pub edge_width_px: f64,
    /// Spacing of the reverberation lines along the beam (`+v`): the needle's diameter, pixels.
    pub depth_px: f64,
    /// Gray-level SD of the line's surroundings.
    pub noise: f64,
    /// Fall of the reverberations at their end, noise levels, from which it counts.
    pub min_fall_noise_levels: f64,
    /// Shortest stretch of echo past the reverberations' end that counts, pixels.
    pub min_overrun_px: f64,
}

/// The needle repeats its echo one diameter (`q.depth_px`) deeper, and again, up to its tip
/// (the lines of its reverberations). Where their [`comb`] contrast (`img` the smoothed frame,
/// gray levels) stops at least `q.min_overrun_px` before the echo's end `q.span.1` (less two
/// blurs `q.edge_width_px`) along the line (directed to the tip), falling by at least
/// `q.min_fall_noise_levels` noise levels on average and half that on each line, to stay
/// below [`REVERB_RESIDUAL`] of its level up to the echo's end, while the echo itself falls
/// much less ([`ECHO_FALL_FRACTION`]), the echo past that point is not the needle's: the
/// blurred step of the contrast's linear amplitude (the raw frame through `lut`) there is the
/// tip. `None` if the reverberations run on to the echo's end, or fade or weaken with it, or
/// no clean step is found.
pub(crate) fn reverb_end(
    img: &Plane,
    raw: &GrayImage,
    lut: &[f32],
    line: &Line2,
    q: &ReverbQuery,
    buf: &mut ReverbBuf,
) -> Option<ReverbEnd> {
    let (t_first, t_tip) = q.span;
    let d = q.depth_px;
    if !(d > 0.0 && q.noise > 0.0 && q.min_fall_noise_levels > 0.0 && t_tip > t_first) {
        return None;
    }
    // window lengths in samples, REVERB_STEP_PX apart
    let samples = |px: f64| (px / REVERB_STEP_PX).ceil() as usize;
    let (win, gap, short) = (
        samples(REVERB_WINDOW_PX),
        samples(REVERB_GAP_PX),
        samples(REVERB_SHORT_PX),
    );
    // (clamped: a longer overrun than the search cannot be found; NaN counts as 0)
    let overrun = samples(q.min_overrun_px.clamp(0.0, REVERB_SEARCH_PX)).max(gap + short);
    // up to where the echo's own end begins
    let t_run = t_tip - 2.0 * q.edge_width_px.clamp(0.0, MAX_STEP_WIDTH_PX);
    let t_a = t_first.max(t_run - REVERB_SEARCH_PX).ceil();
    let n = ((t_run - t_a) / REVERB_STEP_PX).floor();
    if !(n >= (win + gap + overrun) as f64) {
        return None;
    }
    let n = n as usize;
    let ReverbBuf { sums, counts, ts, ys } = buf;
    sums.clear();
    counts.clear();
    sums.push([0.0; REVERB_LINES]);
    counts.push([0; REVERB_LINES]);
    // the contrast down the nearest column (the line is within a few degrees of `u`; the frame
    // is smoothed), linear in `v`
    let (w, h, data) = (img.width(), img.height(), img.data());
    let down = |c: usize, v: f64| -> Option<f64> {
        if !(v >= 0.0 && v <= (h - 1) as f64) {
            return None;
        }
        // (truncation is the floor here: `v >= 0`)
        let r0 = (v as usize).min(h.saturating_sub(2));
        let (a, b) = (data[r0 * w + c], data[(r0 + 1).min(h - 1) * w + c]);
        Some(f64::from(a) + f64::from(b - a) * (v - r0 as f64))
    };
    for i in 0..n {
        let (u, v) = line.at(t_a + i as f64 * REVERB_STEP_PX);
        let (mut s, mut c) = (sums[i], counts[i]);
        // the nearest column (`u + 0.5 >= 0`: truncation rounds)
        if u >= -0.5 && u + 0.5 < w as f64 {
            let uc = (u + 0.5) as usize;
            for k in 1..=REVERB_LINES {
                if let Some(x) = comb(&|_, v| down(uc, v), u, v, d, k) {
                    s[k - 1] += x;
                    c[k - 1] += 1;
                }
            }
        }
        sums.push(s);
        counts.push(c);
    }
    // mean contrast of line k over samples [a, b), at least half of them measured
    let mean = |k: usize, a: usize, b: usize| -> Option<f64> {
        let c = counts[b][k - 1] - counts[a][k - 1];
        (b > a && 2 * c >= b - a).then(|| (sums[b][k - 1] - sums[a][k - 1]) / c as f64)
    };
    // the fall of line k's contrast from the window before the end (between samples i - 1 and
    // i) to the rest up to the echo's end, and their mean
    let fall_at = |k: usize, i: usize| Some(mean(k, i - gap - win, i - gap)? - mean(k, i + gap, n)?);
    let mean_fall = |i: usize| {
        let mut acc = 0.0;
        for k in 1..=REVERB_LINES {
            acc += fall_at(k, i)?;
        }
        Some(acc / REVERB_LINES as f64)
    };
    let mut best: Option<(f64, usize)> = None;
    for i in win + gap..=n - overrun {
        if let Some(fall) = mean_fall(i) {
            if best.is_none_or(|b| fall > b.0) {
                best = Some((fall, i));
            }
        }
    }
    let (fall, i) = best?;
    if !(fall >= q.min_fall_noise_levels * q.noise) {
        return None;
    }
    // every line ends there (each falls by half as much at least: a single line's fall is a
    // crossing structure's), and stops: no short window after the end comes back above the
    // midpoint of its levels
    let mut max_fall = 0.0f64;
    for k in 1..=REVERB_LINES {
        let (before, fall_k) = (mean(k, i - gap - win, i - gap)?, fall_at(k, i)?);
        max_fall = max_fall.max(fall_k);
        if !(fall_k >= 0.5 * q.min_fall_noise_levels * q.noise) {
            return None;
        }
        // they are gone, not weaker
        if !(before - fall_k <= REVERB_RESIDUAL * before) {
            return None;
        }
        let mid = before - 0.5 * fall_k;
        let mut a = i + gap;
        while a + short <= n {
            if mean(k, a, a + short).is_some_and(|x| x > mid) {
                return None;
            }
            a += short;
        }
    }
    // the echo runs on (clear of its own end's blur): it is not a needle fading out, whose echo
    // falls at least as much as each of its reverberations
    let te = t_a + (i as f64 - 0.5) * REVERB_STEP_PX;
    let echo_mean = |a: f64, b: f64| {
        let (mut acc, mut m) = (0.0, 0usize);
        let mut t = a;
        while t < b {
            if let Some(y) = profile_at(img, line, t) {
                acc += y;
                m += 1;
            }
            t += 1.0;
        }
        (m > 0).then(|| acc / m as f64)
    };
    let g = gap as f64 * REVERB_STEP_PX;
    let echo_fall = echo_mean(te - g - REVERB_WINDOW_PX, te - g)? - echo_mean(te + g, t_run)?;
    if !(echo_fall < ECHO_FALL_FRACTION * max_fall) {
        return None;
    }
    // the step on the linear amplitudes of the reverberations
    ts.clear();
    ys.clear();
    let hi = (te + LOCAL_EDGE_HALF_PX).min(t_run);
    let mut t = (te - LOCAL_EDGE_HALF_PX).max(t_first);
    while t <= hi {
        let (u, v) = line.at(t);
        if let Some(c) = comb_mean(&|u, v| sample_lin(raw, lut, u, v), u, v, d) {
            ts.push(t);
            ys.push(c);
        }
        t += 1.0;
    }
    let fit = fit_falling_edge(ts, ys, te, 1.5)?;
    (fit.width <= MAX_STEP_WIDTH_PX && (fit.position - te).abs() < 5.0 && fit.high > fit.low).then_some(
        ReverbEnd {
            edge: fit,
            fall_gray: fall,
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::s_tip::{detect_s_tip, SScratch, STipOptions};
    use crate::test_rng::Rng;
    use image::GrayImage;

    /// A horizontal echo along row 50 falling (erf, sigma 1.5 px) at `u = 100.3` to `after`,
    /// then, from `u = back` on, at `160` again (a reflector touching the tip), over 50.
    fn profile_frame(after: f64, back: f64) -> GrayImage {
        let erf = crate::subpixel::erf;
        GrayImage::from_fn(200, 100, |x, y| {
            let (x, y) = (x as f64, y as f64);
            let fall = 0.5 * (1.0 - erf((x - 100.3) / (std::f64::consts::SQRT_2 * 1.5)));
            let level = after + (160.0 - after) * fall;
            let level = if x >= back { 160.0 } else { level };
            let across = (-(y - 50.0).powi(2) / (2.0 * 1.5 * 1.5)).exp();
            image::Luma([(50.0 + level * across).round().clamp(0.0, 255.0) as u8])
        })
    }

    #[test]
    fn the_echos_own_fall_refines_the_reverberations_end_only_where_it_falls_cleanly() {
        let lut: Vec<f32> = (0..256).map(|g| g as f32).collect();
        let line = Line2 {
            point: (0.0, 50.0),
            dir: (1.0, 0.0),
        };
        let end = |position: f64| EdgeFit {
            position,
            width: 2.0,
            high: 1.0,
            low: 0.0,
            rms: 0.0,
        };
        let (mut ts, mut ys) = (Vec::new(), Vec::new());
        // a clean fall to the background, 2.2 px before the reverberations' end
        let f = profile_frame(0.0, f64::INFINITY);
        let t = echo_fall_near(&f, &lut, &line, &end(102.5), &mut ts, &mut ys).expect("a fall");
        assert!((t - 100.3).abs() < 0.3, "{t}");
        // too far from it: not this end's fall
        assert_eq!(
            echo_fall_near(&f, &lut, &line, &end(104.5), &mut ts, &mut ys),
            None
        );
        // a shallow dip where a reflector touches the tip is no fall: keep the end
        let dip = profile_frame(110.0, 101.5);
        assert_eq!(
            echo_fall_near(&dip, &lut, &line, &end(101.0), &mut ts, &mut ys),
            None
        );
    }

    /// A needle entering from the left border at 2 degrees, its echo (160 gray levels over 50)
    /// ending at `tip`, shadowed (gray 15) below it with three reverberation lines one diameter
    /// (12 px) apart, each 0.6 of the previous; `fade_px` > 0 fades echo and reverberations
    /// together over that length before the tip (a needle leaving the plane; negative: both
    /// at half their amplitude over that length, a needle partly out of the plane). Beyond the tip, a
    /// reflector without reverberations touches it and runs on along the line for `decoy_px`
    /// (`decoy_deg` from the needle's angle, 0: collinear).
    fn render(tip: (f64, f64), decoy_px: f64, decoy_deg: f64, fade_px: f64, seed: u64) -> GrayImage {
        let mut rng = Rng(seed | 1);
        let (s, c) = 2f64.to_radians().sin_cos();
        let (sd, cd) = (2.0 + decoy_deg).to_radians().sin_cos();
        let erf = crate::subpixel::erf;
        GrayImage::from_fn(400, 300, |x, y| {
            let (x, y) = (x as f64, y as f64);
            // along (<= 0 on the shaft) and across the needle's echo line, shifted by dv along v
            let coords = |dv: f64| {
                let (du, dv) = (x - tip.0, y - dv - tip.1);
                (du * c + dv * s, -du * s + dv * c)
            };
            let ridge = |across: f64| (-across * across / (2.0 * 1.2 * 1.2)).exp();
            let shaft = |along: f64| {
                let fade = if fade_px > 0.0 {
                    (-along / fade_px).clamp(0.0, 1.0)
                } else if -along < -fade_px {
                    0.5
                } else {
                    1.0
                };
                fade * 0.5 * (1.0 - erf(along / (std::f64::consts::SQRT_2 * 1.5)))
            };
            let (along0, across0) = coords(0.0);
            let mut val = 50.0 + 160.0 * shaft(along0) * ridge(across0);
            // the shadow: below the far wall, in the needle's columns
            if across0 > 14.0 && along0 < 0.0 {
                val = 15.0;
            }
            let mut gain = 160.0;
            for k in 1..=3 {
                gain *= 0.6;
                let (a, b) = coords(12.0 * k as f64);
                val += gain * shaft(a) * ridge(b);
            }
            // the decoy from the tip on
            let (du, dv) = (x - tip.0, y - tip.1);
            let (a, b) = (du * cd + dv * sd, -du * sd + dv * cd);
            let on = 0.5 * (1.0 + erf(a / 2.0)) * 0.5 * (1.0 - erf((a - decoy_px) / 2.0));
            val = val.max(50.0 + 150.0 * on * ridge(b));
            image::Luma([(val + 30.0 * (rng.next() - 0.5)).clamp(0.0, 255.0) as u8])
        })
    }

    fn opts(reverb_end_noise_levels: f64) -> STipOptions {
        STipOptions {
            axis_offset_px: 6.0,
            display_range_db: 0.0,
            reverb_end_noise_levels,
            ..Default::default()
        }
    }

    #[test]
    fn echo_running_on_past_the_reverberations_ends_where_they_do() {
        let mut sc = SScratch::default();
        let tip = (250.3, 140.6);
        let (s, c) = 2f64.to_radians().sin_cos();
        let want = (tip.0 - 6.0 * s, tip.1 + 6.0 * c);
        for (i, &(len, ang)) in [(40.0, 0.0), (30.0, 0.0), (50.0, -4.0)].iter().enumerate() {
            let f = render(tip, len, ang, 0.0, i as u64 + 1);
            let d = detect_s_tip(&f, &opts(2.0), &mut sc).expect("found");
            assert!(
                (d.u - want.0).abs() < 1.0 && (d.v - want.1).abs() < 0.7,
                "{d:?} vs {want:?}"
            );
            // without the reverberations' end the decoy's end is taken for the tip
            let d = detect_s_tip(&f, &opts(0.0), &mut sc).expect("found");
            assert!((d.u - want.0).abs() > 10.0, "{d:?}");
        }
    }

    #[test]
    fn any_reverberation_options_do_not_panic() {
        let mut sc = SScratch::default();
        let f = render((250.3, 140.6), 40.0, 0.0, 0.0, 3);
        let odd = [
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            -1.0,
            0.0,
            1e-300,
            1e300,
        ];
        for &a in &odd {
            for &b in &odd {
                let o = STipOptions {
                    reverb_end_noise_levels: a,
                    reverb_overrun_px: b,
                    ..opts(2.0)
                };
                if let Some(d) = detect_s_tip(&f, &o, &mut sc) {
                    assert!(d.u.is_finite() && d.v.is_finite() && d.score.is_finite(), "{d:?}");
                }
            }
        }
    }

    #[test]
    fn needle_without_decoy_or_fading_with_its_reverberations_is_unchanged() {
        let mut sc = SScratch::default();
        let tip = (250.3, 140.6);
        for (i, &fade) in [0.0, 60.0, 120.0, -40.0, -60.0].iter().enumerate() {
            let f = render(tip, 0.0, 0.0, fade, i as u64 + 7);
            let on = detect_s_tip(&f, &opts(2.0), &mut sc);
            let off = detect_s_tip(&f, &opts(0.0), &mut sc);
            assert_eq!(on, off, "fade {fade}");
            if fade == 0.0 {
                let d = on.expect("found");
                assert!((d.u - tip.0).abs() < 1.0, "{d:?}");
            }
        }
    }
}
