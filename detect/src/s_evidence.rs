//! Evidence that an S-plane candidate line is the needle, measured on the smoothed frame in
//! gray levels (beams run down the columns, `v` is depth):
//! - [`measure_echo`]: the echo's contrast along the shaft and across its end over the line's
//!   surroundings, and its first reverberation one needle diameter deeper, in noise levels (the
//!   gray-level SD of the surroundings);
//! - [`measure_shadow`], [`entry_shadow`]: the needle's acoustic shadow, the beams below the
//!   metal carrying little echo whatever the echo's own strength: how much darker the band below
//!   the line is than the same depths beyond the tip and above the line, and where it ends
//!   laterally (the tip, when the echo's end is unclear);
//! - [`shadow_edge`]: a map of the upper edges of dark regions, where the Hough transform looks
//!   for a needle whose echo is lost in speckle; [`distinct_lines`]: Hough peaks whose votes are
//!   their own (not repeats of a stronger line);
//! - [`score_reading`]: the score of a candidate from all of these.

use crate::frame::Plane;
use crate::hough::HoughLine;
use crate::s_end::profile_at;
use crate::s_tip::STipOptions;
use crate::sat;
use crate::subpixel::Line2;

/// What a reading of a candidate line gives the score (see [`score_reading`]).
#[derive(Debug, Clone, Copy)]
pub(crate) struct ReadingFacts {
    /// The refined line, directed from the entry side to the tip side.
    pub line: Line2,
    /// Arc length of the echo's start, pixels.
    pub t_first: f64,
    /// Arc length of the echo's end (the erf fit's position), pixels.
    pub t_tip: f64,
    /// Blur of the end (erf sigma), pixels.
    pub edge_width: f64,
    /// Fraction of the shaft's ridge points within 1.5 px of the line.
    pub inlier_frac: f64,
    /// 1 if the echo starts at the image border, else 0.4.
    pub entry: f64,
    /// See [`entry_shadow`] (NaN if not measured).
    pub entry_shadow_gray: f64,
    /// Where the tip is the end of the needle's reverberations (the echo runs on past it, see
    /// `s_end::reverb_end`): their fall there, gray levels; else 0. It stands for the echo's
    /// own fall across the end, which the reflector running on past the tip hides.
    pub reverb_fall_gray: f64,
}

/// A reading's score and what the shadow says of its tip.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Evidence {
    /// Confidence in `[0, 1]`.
    pub score: f64,
    /// Arc length of the shadow's lateral end where it should place the tip (the echo's end is
    /// unclear and the shadow at least `shadow_noise_levels` deep), else NaN.
    pub shadow_end: f64,
    /// Gray-level SD of the line's surroundings (see [`Echo::noise`]).
    pub noise: f64,
    /// The measurements the score combines.
    pub facts: crate::s_tip::STipEvidence,
}

/// Echo contrast (noise levels) from which the needle's reverberations must show: the shadow
/// stands in for them less and less from `weak_echo_noise_levels` up to this.
const STRONG_ECHO_NOISE_LEVELS: f64 = 5.0;
/// Widest end (erf sigma, pixels) of a sharp echo: wider ends lower the score and leave the
/// tip to the shadow (the echo fades over several falls).
const WIDE_END_PX: f64 = 8.0;

/// The score of a reading: a product of evidence factors in `[0, 1]`. Brightness saturates
/// early (a weak needle, faded out of the plane or at -16 dB, is still a needle), while the
/// needle's own signs weigh more: entering from the border and reverberating below. A straight
/// tissue reflector or a decoy lacks both (scores <= ~0.1 however bright); speckle lines fail
/// straightness. The acoustic shadow, the needle's body whatever its echo's strength, stands in
/// for a weak echo, for reverberations that drown in speckle with it, and for an echo that
/// fades before the border. Measured on 20 simulated sessions with hard cases: needle-free
/// frames' best candidates score <= 0.23, weak needles mostly >= 0.3. `None` if the
/// surroundings or the shaft are too short to measure.
pub(crate) fn score_reading(
    img: &Plane,
    f: &ReadingFacts,
    opts: &STipOptions,
    bg: &mut Vec<f64>,
    buf: &mut ShadowBuf,
) -> Option<Evidence> {
    let line = &f.line;
    let (t_first, t_tip) = (f.t_first, f.t_tip);
    let reverb_depth = (opts.axis_offset_px > 0.0).then_some(2.0 * opts.axis_offset_px);
    let span = (t_first, t_tip);
    let echo = measure_echo(
        img,
        line,
        span,
        f.edge_width,
        reverb_depth,
        opts.min_length_px,
        bg,
    )?;
    let (noise, z_shaft) = (echo.noise, echo.z_shaft);
    let z_edge = echo.z_edge.max(f.reverb_fall_gray / noise);
    let len_factor = ((t_tip - t_first) / (2.0 * opts.min_length_px)).min(1.0);
    let sharp = if f.edge_width > WIDE_END_PX {
        WIDE_END_PX / f.edge_width
    } else {
        1.0
    };
    let reverb = echo.z_rev.map_or(1.0, |z| 0.25 + 0.75 * sat(z, 1.5));
    let weak_echo = z_shaft.min(z_edge) < opts.weak_echo_noise_levels;
    let (shadow, shadow_ev, entry_ev) = if shadow_enabled(opts) {
        let (search, depth) = (opts.shadow_search_px, opts.shadow_depth_px);
        // a weak echo's end says little: its shadow's end is searched along the whole line
        // (coarsely, then finely around the coarse end)
        let sh = if weak_echo {
            let far = (img.width() + img.height()) as f64;
            let back = (t_tip - t_first).max(search.0);
            let wide = ShadowSearch {
                span,
                range: (back, far),
                step_px: 4.0,
                nearest: true,
            };
            let coarse = measure_shadow(img, line, &wide, noise, depth, buf);
            if coarse.z > 0.0 && coarse.t_end.is_finite() {
                let fine = ShadowSearch {
                    span: (t_first, coarse.t_end),
                    range: (FINE_SEARCH_PX, FINE_SEARCH_PX),
                    step_px: 1.0,
                    nearest: false,
                };
                measure_shadow(img, line, &fine, noise, depth, buf)
            } else {
                coarse
            }
        } else {
            let local = ShadowSearch {
                span,
                range: search,
                step_px: 1.0,
                nearest: false,
            };
            measure_shadow(img, line, &local, noise, depth, buf)
        };
        let z0 = opts.shadow_noise_levels;
        let entry_ev = if f.entry_shadow_gray.is_finite() {
            steep(sh.z.min(f.entry_shadow_gray / noise), z0)
        } else {
            0.0
        };
        (sh, steep(sh.z, z0), entry_ev)
    } else {
        (
            Shadow {
                z: 0.0,
                t_end: f64::NAN,
            },
            0.0,
            0.0,
        )
    };
    let bright = sat(z_shaft, 1.2) * sat(z_edge, 1.2);
    // A weak echo's reverberations drown in speckle, and its shadow stands in for them; a
    // strong echo without them is no needle (a tissue reflector), whatever is dark below it.
    let zw = opts.weak_echo_noise_levels;
    let unseen_reverb =
        ((STRONG_ECHO_NOISE_LEVELS - z_shaft) / (STRONG_ECHO_NOISE_LEVELS - zw).max(1e-9)).clamp(0.0, 1.0);
    let score = (bright + (1.0 - bright) * shadow_ev)
        * f.inlier_frac.min(1.0).powi(2)
        * len_factor
        * sharp
        * f.entry.max(0.4 + 0.6 * entry_ev)
        * reverb.max(0.25 + 0.75 * shadow_ev * unseen_reverb);
    let end_unclear = weak_echo || f.edge_width > WIDE_END_PX;
    let placed = end_unclear && shadow.z >= opts.shadow_noise_levels;
    Some(Evidence {
        score,
        shadow_end: if placed { shadow.t_end } else { f64::NAN },
        noise,
        facts: crate::s_tip::STipEvidence {
            z_shaft,
            z_edge,
            z_reverberation: echo.z_rev.unwrap_or(0.0),
            z_shadow: shadow.z,
            length_px: t_tip - t_first,
            inlier_fraction: f.inlier_frac,
            enters_from_border: f.entry >= 1.0,
            end_width_px: f.edge_width,
        },
    })
}

/// The echo's evidence along a line (see [`measure_echo`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Echo {
    /// Gray-level SD of the line's surroundings (at least 1): the noise level.
    pub noise: f64,
    /// Median level along the shaft over the surroundings' mean, noise levels.
    pub z_shaft: f64,
    /// Drop across the end (20 px before it to 20 px after it, clear of its blur), noise levels.
    pub z_edge: f64,
    /// Mean level of the brightest depth below the shaft, from half a needle diameter to 1.3
    /// diameters (the first reverberation), over the surroundings' mean, noise levels (`None` if
    /// no diameter was given).
    pub z_rev: Option<f64>,
}

/// The echo of the line `line` (directed to the tip, shaft from `t_first` to the end `t_tip`
/// blurred by `edge_width`, pixels of arc length) over its surroundings: the band 8-16 px above
/// the line (away from shadow and reverberations) and the line's continuation beyond the tip.
/// `reverb_depth_px`: the needle's diameter along the beam, pixels. `None` if the surroundings
/// or the shaft are too short (fewer than 10 or 5 samples, or the shaft shorter than
/// `min_length_px`).
pub(crate) fn measure_echo(
    img: &Plane,
    line: &Line2,
    (t_first, t_tip): (f64, f64),
    edge_width: f64,
    reverb_depth_px: Option<f64>,
    min_length_px: f64,
    bg: &mut Vec<f64>,
) -> Option<Echo> {
    bg.clear();
    let (nu, nv) = (-line.dir.1, line.dir.0); // normal pointing to +v (below) for a +u direction
    let sign = if line.dir.0 >= 0.0 { -1.0 } else { 1.0 }; // toward -v (above the needle)
    let mut t = t_first;
    while t < t_tip {
        let (u, v) = line.at(t);
        for off in [8.0, 12.0, 16.0] {
            if let Some(x) = img.sample(u + sign * off * nu, v + sign * off * nv) {
                bg.push(f64::from(x));
            }
        }
        t += 2.0;
    }
    let mut t = t_tip + 3.0 * edge_width + 2.0;
    while let Some(y) = profile_at(img, line, t) {
        bg.push(y);
        t += 2.0;
        if t > t_tip + 200.0 {
            break;
        }
    }
    if bg.len() < 10 {
        return None;
    }
    let bg_mean = bg.iter().sum::<f64>() / bg.len() as f64;
    let noise = (bg.iter().map(|x| (x - bg_mean).powi(2)).sum::<f64>() / bg.len() as f64)
        .sqrt()
        .max(1.0);
    let mut shaft: Vec<f64> = Vec::new();
    let mut t = t_first;
    while t < t_tip - 2.0 * edge_width {
        if let Some(y) = profile_at(img, line, t) {
            shaft.push(y);
        }
        t += 2.0;
    }
    if shaft.len() < 5 || t_tip - t_first < min_length_px {
        return None;
    }
    let z_shaft = (median(&mut shaft) - bg_mean) / noise;
    let mean_gray = |a: f64, b: f64| {
        let (mut acc, mut n) = (0.0, 0usize);
        let mut t = a;
        while t < b {
            if let Some(y) = profile_at(img, line, t) {
                acc += y;
                n += 1;
            }
            t += 1.0;
        }
        if n > 0 {
            Some(acc / n as f64)
        } else {
            None
        }
    };
    let gap = 2.0 * edge_width + 2.0;
    let z_edge = match (
        mean_gray(t_tip - gap - 20.0, t_tip - gap),
        mean_gray(t_tip + gap, t_tip + gap + 20.0),
    ) {
        (Some(a), Some(b)) => (a - b) / noise,
        (Some(a), None) => (a - bg_mean) / noise,
        _ => 0.0,
    };
    // Reverberations: the echo repeats below, about a diameter deeper along the beam (the
    // spacing depends on the needle's wall and on sound speeds: searched from half a diameter
    // to 1.3 diameters, the brightest depth kept).
    let z_rev = reverb_depth_px.map(|d| {
        let mut best = f64::NEG_INFINITY;
        let (lo, hi) = ((0.5 * d).max(2.0), 1.3 * d);
        let mut depth = lo;
        while depth <= hi {
            let (mut acc, mut n) = (0.0, 0usize);
            let mut t = t_first;
            while t < t_tip - 2.0 * edge_width {
                let (u, v) = line.at(t);
                if let Some(x) = img.sample(u, v + depth) {
                    acc += f64::from(x);
                    n += 1;
                }
                t += 2.0;
            }
            if n > 0 {
                best = best.max((acc / n as f64 - bg_mean) / noise);
            }
            depth += 1.0;
        }
        if best.is_finite() {
            best
        } else {
            0.0
        }
    });
    Some(Echo {
        noise,
        z_shaft,
        z_edge,
        z_rev,
    })
}

/// Below this (2^52) a positive `f64`'s integer part converts exactly through `u64`.
const EXACT_INT: f64 = 4_503_599_627_370_496.0;

/// `x.floor()`, without a library call for positive `x` below 2^52 (the build targets plain
/// x86-64, which has no rounding instruction): the integer part by truncation, exact there.
#[inline]
pub(crate) fn floor_pos(x: f64) -> f64 {
    if x > 0.0 && x < EXACT_INT {
        (x as u64) as f64
    } else {
        x.floor()
    }
}

/// `x.ceil()`, as [`floor_pos`].
#[inline]
pub(crate) fn ceil_pos(x: f64) -> f64 {
    if x > 0.0 && x < EXACT_INT {
        let t = (x as u64) as f64;
        if t < x {
            t + 1.0
        } else {
            t
        }
    } else {
        x.ceil()
    }
}

/// `x.round()` (half away from zero), as [`floor_pos`]: the fraction `x - trunc(x)` is exact.
#[inline]
pub(crate) fn round_pos(x: f64) -> f64 {
    if x > 0.0 && x < EXACT_INT {
        let t = (x as u64) as f64;
        if x - t >= 0.5 {
            t + 1.0
        } else {
            t
        }
    } else {
        x.round()
    }
}

/// Median (the upper one of an even count; 0 if empty); reorders `xs`.
pub(crate) fn median(xs: &mut [f64]) -> f64 {
    if xs.is_empty() {
        return 0.0;
    }
    let m = xs.len() / 2;
    xs.select_nth_unstable_by(m, f64::total_cmp);
    xs[m]
}

/// Steep evidence map `z^4 / (z^4 + z0^4)` for `z > 0`, else 0.
pub(crate) fn steep(z: f64, z0: f64) -> f64 {
    if z > 0.0 {
        let (a, b) = ((z * z).powi(2), (z0 * z0).powi(2));
        a / (a + b)
    } else {
        0.0
    }
}

/// Acoustic shadow of a reading (see [`measure_shadow`]).
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Shadow {
    /// Depth of the shadow below the shaft near its lateral end, in noise levels: the smaller of
    /// (same depths beyond the end - below the shaft) and (above the line - below the shaft).
    pub z: f64,
    /// Arc length of the shadow's lateral end along the line, pixels (NaN if not measured).
    pub t_end: f64,
}

/// Mean gray level of the smoothed image in the column at arc length `t` of `line`, over the
/// depths `v(t) + d` for `d` in `[d_lo, d_hi]` (every `step` rows; `None` if less than
/// [`SHADOW_MIN_SPAN_PX`] of the band lies in the image).
fn band_mean(img: &Plane, line: &Line2, t: f64, d_lo: f64, d_hi: f64, step: usize) -> Option<f64> {
    let (u, v) = line.at(t);
    let (w, h) = (img.width(), img.height());
    let u = round_pos(u);
    if !(u >= 0.0 && u < w as f64) {
        return None;
    }
    let r0 = ceil_pos(v + d_lo).max(0.0);
    let r1 = floor_pos(v + d_hi).min((h - 1) as f64);
    if !(r1 - r0 >= SHADOW_MIN_SPAN_PX) {
        return None;
    }
    let (u, r0, r1) = (u as usize, r0 as usize, r1 as usize);
    let data = img.data();
    let (mut acc, mut n) = (0.0f32, 0usize);
    let mut r = r0;
    while r <= r1 {
        acc += data[r * w + u];
        n += 1;
        r += step;
    }
    Some(f64::from(acc) / n as f64)
}

/// [`band_mean`] of the two halves `[d_lo, d_mid]` and `[d_mid, d_hi]` of a band (NaN for a
/// half not measured).
fn band_halves(
    img: &Plane,
    line: &Line2,
    t: f64,
    (d_lo, d_mid, d_hi): (f64, f64, f64),
    step: usize,
) -> (f64, f64) {
    let half = |a: f64, b: f64| band_mean(img, line, t, a, b, step).unwrap_or(f64::NAN);
    (half(d_lo, d_mid), half(d_mid, d_hi))
}

/// Mean of (band above the line - band below it) between the line's entry into the image
/// (`t_entry`) and the echo's start (`t_first`), gray levels: positive where the needle's
/// shadow runs on toward the border. NaN if fewer than 4 columns were measured.
pub(crate) fn entry_shadow(
    img: &Plane,
    line: &Line2,
    t_entry: f64,
    t_first: f64,
    (d_lo, d_hi): (f64, f64),
) -> f64 {
    let (mut acc, mut m) = (0.0, 0usize);
    let mut t = t_entry;
    while t < t_first {
        if let (Some(b), Some(a)) = (
            band_mean(img, line, t, d_lo, d_hi, 4),
            band_mean(img, line, t, -d_hi, -d_lo, 4),
        ) {
            acc += a - b;
            m += 1;
        }
        t += 4.0;
    }
    if m >= 4 {
        acc / m as f64
    } else {
        f64::NAN
    }
}

/// Shortest stretch of a band (along the beam) that counts as a measurement, pixels.
const SHADOW_MIN_SPAN_PX: f64 = 16.0;
/// Windows either side of a shadow's end that place it (after the long windows found it),
/// pixels.
const SHADOW_LOCAL_PX: f64 = 6.0;
/// Shadow ends rising at least this fraction of the greatest rise compete by their distance
/// from the echo's end (see [`measure_shadow`]).
const NEAR_END_FRACTION: f64 = 0.6;
/// Half-width of the fine search around a coarse shadow end, pixels.
const FINE_SEARCH_PX: f64 = 16.0;
/// Largest difference between the lateral ends of the shadow's upper and lower halves,
/// pixels: a shadow's edge runs along the beam (a cyst's or organ's boundary is inclined).
const SHADOW_EDGE_TILT_PX: f64 = 6.0;
/// Columns either side of a shadow's lateral end whose band means give its two levels, pixels.
const SHADOW_WINDOW_PX: f64 = 40.0;
/// Gap between the lateral end and the two windows, pixels (the end's own blur).
const SHADOW_GAP_PX: f64 = 3.0;

/// Where [`measure_shadow`] looks for a shadow's lateral end.
#[derive(Debug, Clone, Copy)]
pub(crate) struct ShadowSearch {
    /// Arc lengths of the echo's start and end along the line, pixels.
    pub span: (f64, f64),
    /// How far before and after the echo's end the lateral end may lie, pixels.
    pub range: (f64, f64),
    /// Spacing of the profile's columns along the line, pixels (at least 1).
    pub step_px: f64,
    /// Of the ends rising nearly as much as the greatest, take the one nearest the echo's end
    /// (else the greatest).
    pub nearest: bool,
}

/// Reusable buffers of [`measure_shadow`].
#[derive(Debug, Clone, Default)]
pub(crate) struct ShadowBuf {
    /// Band means `(full, upper half, lower half)` of each profile column.
    samples: Vec<f64>,
    /// Prefix sums and counts of the measured samples per series.
    sums: Vec<[f64; 3]>,
    counts: Vec<[usize; 3]>,
}

/// The needle's acoustic shadow (the beams below the metal carry little echo) for the line
/// `line` (directed to the tip; echo from `t_first` to `t_tip`): band means `shadow_depth_px`
/// below the line along the beam (`+v`, below the reverberations), column by column every
/// `dt` pixels of arc length. The shadow's lateral end is the split with the greatest rise
/// from the shaft side to the far side (means over [`SHADOW_WINDOW_PX`] either side) within
/// `[t_tip - back, t_tip + fwd]` (the echo may fade before the needle ends, the shadow does
/// not); its depth is compared with the far side and with the same depths above the line (a
/// dark region under a line is no shadow unless it ends with it). Levels in units of `noise`
/// (the gray-level SD of the line's surroundings).
pub(crate) fn measure_shadow(
    img: &Plane,
    line: &Line2,
    search: &ShadowSearch,
    noise: f64,
    (d_lo, d_hi): (f64, f64),
    buf: &mut ShadowBuf,
) -> Shadow {
    let ShadowSearch {
        span: (t_first, t_tip),
        range: (back, fwd),
        step_px: dt,
        nearest,
    } = *search;
    let ShadowBuf {
        samples: prof,
        sums: sum,
        counts: cnt,
    } = buf;
    let mut out = Shadow {
        z: 0.0,
        t_end: f64::NAN,
    };
    if !(d_hi > d_lo && d_lo >= 0.0 && noise > 0.0 && dt >= 1.0) {
        return out;
    }
    let rows = (2.0 * dt).round().clamp(4.0, 8.0) as usize;
    let (back, fwd) = (back.max(0.0), fwd.max(0.0));
    let win = (SHADOW_WINDOW_PX / dt).round() as isize;
    let gap = (SHADOW_GAP_PX / dt).ceil() as isize;
    let reach = (win + gap + 1) as f64 * dt;
    // the band profile from t_a: samples of (full band, upper half, lower half), NaN where not
    // measured
    let t_a = (t_tip - back - reach).max(t_first).floor();
    // up to where the line leaves the image's columns
    let (pu, du) = (line.at(0.0).0, line.dir.0);
    let t_exit = if du > 1e-9 {
        (img.width() as f64 - 1.0 - pu) / du
    } else if du < -1e-9 {
        -pu / du
    } else {
        f64::INFINITY
    };
    let t_b = (t_tip + fwd + reach).min(t_exit);
    let d_mid = 0.5 * (d_lo + d_hi);
    prof.clear();
    let mut t = t_a;
    while t <= t_b {
        let (up, low) = band_halves(img, line, t, (d_lo, d_mid, d_hi), rows);
        let full = match (up.is_finite(), low.is_finite()) {
            (true, true) => 0.5 * (up + low),
            (true, false) => up,
            _ => low,
        };
        prof.extend([full, up, low]);
        t += dt;
    }
    let n = (prof.len() / 3) as isize;
    // prefix sums of the measured samples and their counts, per series
    sum.clear();
    sum.resize(n as usize + 1, [0.0; 3]);
    cnt.clear();
    cnt.resize(n as usize + 1, [0; 3]);
    for i in 0..n as usize {
        for j in 0..3 {
            let x = prof[3 * i + j];
            let ok = x.is_finite();
            sum[i + 1][j] = sum[i][j] + if ok { x } else { 0.0 };
            cnt[i + 1][j] = cnt[i][j] + usize::from(ok);
        }
    }
    let mean = |j: usize, a: isize, b: isize| -> Option<f64> {
        // samples [a, b) of series j clipped to the profile, at least half of them measured
        let (a, b) = (a.clamp(0, n) as usize, b.clamp(0, n) as usize);
        let c = cnt[b][j].saturating_sub(cnt[a][j]);
        (b > a && 2 * c as isize >= win).then(|| (sum[b][j] - sum[a][j]) / c as f64)
    };
    let mean_short = |a: isize, b: isize| -> Option<f64> {
        let (a, b) = (a.clamp(0, n) as usize, b.clamp(0, n) as usize);
        let c = cnt[b][0].saturating_sub(cnt[a][0]);
        (b > a && c > 0).then(|| (sum[b][0] - sum[a][0]) / c as f64)
    };
    let levels = |j: usize, k: isize| {
        // the end between samples k and k + 1: the mean before it and after it
        mean(j, k - gap - win, k - gap).zip(mean(j, k + gap + 1, k + gap + 1 + win))
    };
    let k_lo = ((t_tip - back - t_a) / dt).ceil().max(0.0) as isize;
    let k_hi = (((t_tip + fwd - t_a) / dt).floor() as isize).min(n - 1);
    let mut best: Option<(f64, isize, f64, f64)> = None;
    for k in k_lo..=k_hi {
        if let Some((dark, bright)) = levels(0, k) {
            if best.is_none_or(|b| bright - dark > b.0) {
                best = Some((bright - dark, k, dark, bright));
            }
        }
    }
    let Some(mut best) = best else {
        return out;
    };
    if nearest {
        // of the ends rising nearly as much as the greatest (local maxima of the rise), the one
        // nearest the echo's end: a shadow may be interrupted (bright tissue below the needle)
        // before it ends
        let k_tip = (t_tip - t_a) / dt;
        let rise_at = |k: isize| levels(0, k).map_or(f64::NEG_INFINITY, |(d, b)| b - d);
        for k in k_lo..=k_hi {
            let r = rise_at(k);
            if r >= NEAR_END_FRACTION * best.0
                && r >= rise_at(k - 1)
                && r >= rise_at(k + 1)
                && (k as f64 - k_tip).abs() < (best.1 as f64 - k_tip).abs()
            {
                if let Some((dark, bright)) = levels(0, k) {
                    best = (r, k, dark, bright);
                }
            }
        }
    }
    let (rise, k, dark, bright) = best;
    // The long windows detect the end but place it loosely (their rise is flat near the edge):
    // it is the steepest short rise within half a window of the split.
    let short = ((SHADOW_LOCAL_PX / dt).round() as isize).max(1);
    let mut k = k;
    let mut steepest = f64::NEG_INFINITY;
    let k0 = k;
    for kk in (k0 - win / 2).max(k_lo)..=(k0 + win / 2).min(k_hi) {
        if let (Some(a), Some(b)) = (
            mean_short(kk + 1 - short, kk + 1),
            mean_short(kk + 1, kk + 1 + short),
        ) {
            if b - a > steepest {
                steepest = b - a;
                k = kk;
            }
        }
    }
    // where series j crosses halfway between its levels, nearest the split
    let mid = t_a + (k as f64 + 0.5) * dt;
    let crossing = |j: usize, lo: f64, hi: f64| -> Option<f64> {
        let half = 0.5 * (lo + hi);
        let mut found: Option<f64> = None;
        for i in (k - gap - 2).max(0)..(k + gap + 2).min(n - 1) {
            let (y0, y1) = (prof[3 * i as usize + j], prof[3 * (i as usize + 1) + j]);
            if y0.is_finite() && y1.is_finite() && y0 < half && y1 >= half {
                let tc = t_a + (i as f64 + (half - y0) / (y1 - y0)) * dt;
                if found.is_none_or(|f| (tc - mid).abs() < (f - mid).abs()) {
                    found = Some(tc);
                }
            }
        }
        found
    };
    out.t_end = crossing(0, dark, bright).unwrap_or(mid);
    // the edge runs along the beam: both halves of the band end at the same place (where both
    // are measured)
    if let (Some((d1, b1)), Some((d2, b2))) = (levels(1, k), levels(2, k)) {
        let vertical = match (crossing(1, d1, b1), crossing(2, d2, b2)) {
            (Some(t1), Some(t2)) => (t1 - t2).abs() <= SHADOW_EDGE_TILT_PX,
            _ => false,
        };
        if !vertical {
            return out;
        }
    }
    // a shadow followed past the echo's end must cover the whole way there
    let k_tip = ((t_tip - t_a) / dt).round() as isize;
    if k_tip + 1 < k - gap {
        if let Some(way) = mean(0, k_tip, k - gap) {
            if way > dark + 0.25 * rise {
                return out;
            }
        }
    }
    // above the line over the dark window
    let (mut acc, mut m) = (0.0, 0isize);
    let mut i = (k - gap - win).max(0);
    while i < k - gap {
        if let Some(x) = band_mean(img, line, t_a + i as f64 * dt, -d_hi, -d_lo, rows) {
            acc += x;
            m += 1;
        }
        i += 2;
    }
    if 4 * m >= win {
        out.z = (rise / noise).min((acc / m as f64 - dark) / noise);
    }
    out
}

/// Rows above and below a pixel whose means the shadow-edge map compares, pixels of the
/// quarter-resolution plane (8 and 20 full-resolution pixels: the band between the echo and
/// the shadow's start; the shadow below).
const EDGE_ROWS: (usize, usize) = (2, 5);

/// Upper edges of dark regions: mean of the [`EDGE_ROWS`]`.0` rows above
/// each pixel minus the mean of the `.1` rows below it, kept where positive and a maximum down
/// its column (0 elsewhere and near the top and bottom). `dst` is resized to `img`'s size.
pub(crate) fn shadow_edge(img: &Plane, dst: &mut Plane) {
    let (w, h) = (img.width(), img.height());
    dst.resize(w, h);
    dst.data_mut().fill(0.0);
    let (ka, kb) = EDGE_ROWS;
    if h < ka + kb + 2 {
        return;
    }
    let (fa, fb) = (1.0 / ka as f32, 1.0 / kb as f32);
    let mut above = vec![0.0f32; w];
    let mut below = vec![0.0f32; w];
    for r in 0..ka {
        above.iter_mut().zip(img.row(r)).for_each(|(a, &x)| *a += x);
    }
    for r in ka + 1..ka + 1 + kb {
        below.iter_mut().zip(img.row(r)).for_each(|(b, &x)| *b += x);
    }
    for v in ka..h - kb - 1 {
        {
            let out = dst.row_mut(v);
            for ((o, &a), &b) in out.iter_mut().zip(&above).zip(&below) {
                *o = (a * fa - b * fb).max(0.0);
            }
        }
        // slide both windows down one row
        let (add_a, sub_a) = (img.row(v), img.row(v - ka));
        for ((a, &x), &y) in above.iter_mut().zip(add_a).zip(sub_a) {
            *a += x - y;
        }
        let (add_b, sub_b) = (img.row(v + kb + 1), img.row(v + 1));
        for ((b, &x), &y) in below.iter_mut().zip(add_b).zip(sub_b) {
            *b += x - y;
        }
    }
    // thin to the strongest row of each column's edge (local maxima down the column): one
    // voter per column and edge
    let mut prev = vec![0.0f32; w];
    for v in ka..h - kb - 1 {
        let (head, tail) = dst.data_mut().split_at_mut((v + 1) * w);
        let (row, next) = (&mut head[v * w..], &tail[..w]);
        // branch-free (a select, not a conditional store): whether a pixel is kept is
        // unpredictable, and the loop vectorises
        for ((x, p), &n) in row.iter_mut().zip(prev.iter_mut()).zip(next) {
            let xv = *x;
            let keep = (xv > 0.0) & (xv >= *p) & (xv > n);
            *p = xv;
            *x = if keep { xv } else { 0.0 };
        }
    }
}

/// Whether the shadow counts as evidence (see [`STipOptions::shadow_noise_levels`]).
pub(crate) fn shadow_enabled(opts: &STipOptions) -> bool {
    let (d_lo, d_hi) = opts.shadow_depth_px;
    opts.shadow_noise_levels > 0.0 && opts.shadow_noise_levels.is_finite() && d_lo >= 0.0 && d_hi > d_lo
}

/// Whether two lines (within the searched angles) lie within 3 pixels of each other across
/// an image `width` pixels wide.
pub(crate) fn same_line(a: &HoughLine, b: &HoughLine, width: f64) -> bool {
    [0.0, 0.5 * width, width]
        .iter()
        .all(|&u| (a.v_at(u) - b.v_at(u)).abs() < 3.0)
}

/// Half-width of the band around a line whose ridge pixels it explains, pixels of the ridge
/// plane (half resolution; reverberations lie a needle diameter apart).
const EXPLAIN_HALF_PX: f64 = 2.0;

/// Up to `max` of the Hough `peaks` (strongest first), each kept only if most of its votes
/// (the ridge above `thr` along it) come from pixels no stronger kept line explains: a bright
/// segment makes peaks at several angles through it, which would crowd out a fainter needle.
pub(crate) fn distinct_lines(ridge: &Plane, thr: f32, peaks: &[HoughLine], max: usize) -> Vec<HoughLine> {
    let (w, h) = (ridge.width(), ridge.height());
    // v = a + b u of each line
    let ab = |l: &HoughLine| {
        let (s, c) = l.angle_deg.to_radians().sin_cos();
        let (uc, vc) = l.centre_px;
        (vc + (l.rho_px - s * uc) / c, s / c)
    };
    let mut kept: Vec<(HoughLine, (f64, f64))> = Vec::new();
    for p in peaks {
        if kept.len() >= max {
            break;
        }
        let (a, b) = ab(p);
        if !(a.is_finite() && b.is_finite()) {
            continue;
        }
        if kept.is_empty() {
            kept.push((*p, (a, b)));
            continue;
        }
        // every other column is enough for the fraction
        let (mut all, mut own) = (0.0f64, 0.0f64);
        for u in (0..w).step_by(2) {
            let uf = u as f64;
            let v = a + b * uf;
            if !(v >= 0.0 && v <= (h - 1) as f64) {
                continue;
            }
            let vi = round_pos(v) as usize;
            let mut x = 0.0f32;
            for vv in vi.saturating_sub(1)..=(vi + 1).min(h - 1) {
                x += (ridge.row(vv)[u] - thr).max(0.0);
            }
            if !(x > 0.0) {
                continue;
            }
            all += f64::from(x);
            if !kept
                .iter()
                .any(|(_, (ka, kb))| (ka + kb * uf - v).abs() < EXPLAIN_HALF_PX)
            {
                own += f64::from(x);
            }
        }
        if all > 0.0 && own >= 0.5 * all {
            kept.push((*p, (a, b)));
        }
    }
    kept.into_iter().map(|(l, _)| l).collect()
}

#[cfg(test)]
#[path = "s_evidence_tests.rs"]
mod tests;
