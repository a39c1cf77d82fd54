//! Needle tip in S-plane (linear array) frames.
//!
//! Beams run down the columns (`v` is depth). The needle, within a few degrees of the `u` axis,
//! shows as a bright straight line: the specular echo of the wall nearest the transducer (reverberation
//! lines and a shadow below it). The tip is where that echo ends. Steps:
//! 1. Gaussian denoise; at half resolution, Hessian ridge strength restricted to roughly
//!    horizontal ridges;
//! 2. weighted Hough (half resolution) over the plausible angle range, a few candidate lines
//!    (a peak whose votes a stronger line mostly explains is dropped: a bright short segment
//!    peaks at several angles); a few more from the upper edges of dark regions (quarter
//!    resolution) moved up by a needle diameter: the needle's shadow starts below its far wall,
//!    and shows where its echo is lost in speckle;
//! 3. per candidate: ridge points (column-wise subpixel peaks) and the intensity profile along the
//!    line; the shaft is the bright run found by a change-point split; a robust TLS fit of the shaft's
//!    ridge points gives the line; an erf (blurred step) fit of the profile along the refined line
//!    gives the subpixel end point, refitted over a short window at the tip's own step (the
//!    shaft's level drifts; a needle out of the plane fades before its end);
//! 4. score (see `s_evidence`) from the shaft's brightness over its surroundings, the sharpness
//!    of its end, straightness, length, entering from the border, reverberations and the
//!    acoustic shadow below the shaft (darker than the same depths beyond the tip and above the
//!    line, ending with it; it stands in for a weak echo); where the echo's end is unclear (weak,
//!    or spread over several falls) the tip is the shadow's lateral end less its overshoot;
//!    where the echo runs on past the end of the needle's reverberations (lines one diameter
//!    apart below it, see `s_end`), the tip is their end (a decoy crosses or touches the line);
//!    the best candidate wins, preferring the topmost of parallel lines ending together
//!    (reverberations repeat the echo below the needle; compared on the refined lines);
//!    with the tip end automatic (`tip_toward_positive_u: None`, the default) each line is read
//!    both ways and the better reading kept (the shaft reaches the border on the entry side, the
//!    tip ends inside the image with background after it);
//! 5. the end point is shifted by `axis_offset_px` along `+v` (away from the transducer) to the axis.

use image::GrayImage;

use crate::filters::{downsample2, gaussian_blur, gaussian_blur_gray_and_half, ridge_strength};
use crate::frame::Plane;
use crate::hough::{hough_lines, HoughLine, HoughOptions, HoughScratch};
use crate::s_end::{
    echo_fall_near, profile_at, profile_lin, refine_local_edge, reverb_end, ReverbBuf, ReverbQuery,
};
use crate::s_evidence::{
    distinct_lines, entry_shadow, median, round_pos, same_line, score_reading, shadow_edge, shadow_enabled,
    Evidence, ReadingFacts, ShadowBuf,
};
use crate::stage_clock::{StageClock, MAX_STAGES};
use crate::subpixel::{fit_falling_edge, fit_line_robust, parabolic_peak, Line2};
use crate::Detection;

/// Options of [`detect_s_tip`].
#[derive(Debug, Clone, PartialEq)]
pub struct STipOptions {
    /// Shift from the echo to the needle axis, pixels: the needle radius divided by the row
    /// spacing `sy`. Applied along the needle line's normal that points away from the transducer
    /// (`+v` for a horizontal needle; for a needle at angle `a` that is `(-sin a, cos a)` in
    /// `(u, v)`, since the echoing wall lies one radius from the axis perpendicular to it).
    /// Default 0 (report the echo's end itself).
    pub axis_offset_px: f64,
    /// Needle angles searched, degrees from `+u` toward `+v` (default `(-15, 15)`).
    pub angle_range_deg: (f64, f64),
    /// Detections scoring below this are "not found" (default 0.3).
    pub min_score: f64,
    /// Denoising Gaussian, pixels (default 1.5).
    pub smooth_sigma_px: f32,
    /// Scale of the Hessian ridge filter that feeds the Hough transform, pixels (default 2.5: the
    /// echo of a needle wall is a few pixels thick after log compression, speckle grains are finer).
    pub ridge_sigma_px: f32,
    /// Shortest visible shaft accepted, pixels (default 40).
    pub min_length_px: f64,
    /// Which end of the shaft is the tip. `Some(true)`: the needle enters from the left, the tip
    /// is the end toward `+u`; `Some(false)`: toward `-u`. `None` (default): automatic, each
    /// candidate line is evaluated both ways and the better-scoring reading wins (the shaft
    /// reaches the image border on the entry side and ends inside the image with a sharp falloff
    /// at the tip).
    pub tip_toward_positive_u: Option<bool>,
    /// Hough lines evaluated as candidates (default 6): the strongest peaks whose votes are
    /// mostly their own (not those of a stronger line crossing them at another angle).
    pub max_candidates: usize,
    /// Log-compression range of the display, dB over the 0..255 gray range (default 55). The end
    /// of the echo is fitted on amplitudes `10^(gray * range / 255 / 20)`: on log-compressed gray
    /// levels the blurred end would look longer than it is. 0: gray levels are taken as linear.
    pub display_range_db: f64,
    /// Depths below the echo along the beam (`+v`) where the needle's acoustic shadow is
    /// measured, pixels `(from, to)` (default `(40, 120)`: below the first reverberations,
    /// which repeat the echo every needle diameter inside the shadow).
    pub shadow_depth_px: (f64, f64),
    /// Where the shadow's lateral end is searched, pixels before and after the echo's end along
    /// the line (default `(5, 25)`: a weak echo may fade before the needle ends, its shadow
    /// does not).
    pub shadow_search_px: (f64, f64),
    /// Echo contrast below which its end is not taken for the tip, noise levels: the smaller
    /// of the shaft's and the end's contrast (default 2). The tip is then the shadow's lateral
    /// end (if the shadow is at least `shadow_noise_levels` deep), less
    /// `shadow_overshoot_radii` needle radii.
    pub weak_echo_noise_levels: f64,
    /// How far the shadow's lateral end lies beyond the tip along the line, in needle radii
    /// (`axis_offset_px`). Default 0.8, measured on simulated frames: the simulator's needle
    /// shadows a disc of its radius around each point of its axis, so its shadow overshoots the
    /// tip by about a radius, less the beam's blur. A real bevelled tip overshoots less.
    pub shadow_overshoot_radii: f64,
    /// Extra candidate lines proposed by the upper edge of a shadow (the echo one needle
    /// diameter, `2 axis_offset_px`, above it), for needles whose echo is lost in speckle
    /// (default 2; 0: none).
    pub shadow_candidates: usize,
    /// Depth of the shadow below the shaft, in noise levels (gray-level SDs of the line's
    /// surroundings), at which the shadow counts as half the evidence of a needle (default
    /// 1.5; the evidence rises steeply, as `z^4 / (z^4 + z0^4)`: a tissue reflector's weak
    /// shadow counts little). The shadow stands in for a weak echo, for reverberations and
    /// for an echo that fades before the border. 0: the shadow is not used.
    pub shadow_noise_levels: f64,
    /// Fall of the needle's reverberations at their end, in noise levels, from which an echo
    /// running on past that end is taken for another reflector's (a decoy crossing the line or
    /// touching the tip) and the tip for the reverberations' end (default 2; 0: not used). The
    /// reverberations (lines one needle diameter, `2 axis_offset_px`, apart below the echo)
    /// repeat the needle's echo up to its tip and no further; the echo past their end must
    /// also fall less than half as much (a needle fading out of the plane fades with them).
    /// Needs `axis_offset_px > 0`.
    pub reverb_end_noise_levels: f64,
    /// Shortest stretch of echo past the reverberations' end that moves the tip back to it,
    /// pixels of arc length (default 8: beyond the blur of both ends).
    pub reverb_overrun_px: f64,
}

impl Default for STipOptions {
    fn default() -> Self {
        STipOptions {
            axis_offset_px: 0.0,
            angle_range_deg: (-15.0, 15.0),
            min_score: 0.3,
            smooth_sigma_px: 1.5,
            ridge_sigma_px: 2.5,
            min_length_px: 40.0,
            tip_toward_positive_u: None,
            max_candidates: 6,
            display_range_db: 55.0,
            shadow_depth_px: (40.0, 120.0),
            shadow_search_px: (5.0, 25.0),
            shadow_noise_levels: 1.5,
            shadow_candidates: 2,
            weak_echo_noise_levels: 2.0,
            shadow_overshoot_radii: 0.8,
            reverb_end_noise_levels: 2.0,
            reverb_overrun_px: 8.0,
        }
    }
}

/// Reusable buffers of [`detect_s_tip`] (grown on demand).
#[derive(Debug, Clone, Default)]
pub struct SScratch {
    tmp: Plane,
    smooth: Plane,
    half: Plane,
    coarse: Plane,
    ridge: Plane,
    /// Quarter-resolution image and its shadow-edge map.
    quarter: Plane,
    edge: Plane,
    hough: HoughScratch,
    /// The current line's column peaks by increasing `u`, and reversed.
    line_cols: Vec<ColumnPeak>,
    cols: Vec<ColumnPeak>,
    pts: Vec<(f64, f64)>,
    wts: Vec<f64>,
    ts: Vec<f64>,
    ys: Vec<f64>,
    bg: Vec<f64>,
    /// Prefix sums of the current reading's column peaks, `0, 1, 2, ...` as floats, the split
    /// statistics and the levels after the shaft.
    pre: Vec<f64>,
    counts: Vec<f64>,
    stats: Vec<f64>,
    tail: Vec<f64>,
    /// Buffers of the shadow measurements.
    shadow: ShadowBuf,
    /// Buffers of the reverberations' end.
    reverb: ReverbBuf,
    lut: Vec<f32>,
    /// The exponent factor `lut` was made for.
    lut_k: f64,
    /// Time per stage ([`crate::stage_clock::S_STAGES`]).
    clock: StageClock,
}

impl SScratch {
    /// Nanoseconds spent in each of [`crate::stage_clock::S_STAGES`] (in order; the rest 0)
    /// since the last call, over every frame detected with this scratch.
    pub fn take_stage_ns(&mut self) -> [u64; MAX_STAGES] {
        self.clock.take()
    }
}

#[derive(Debug, Clone, Copy)]
struct ColumnPeak {
    u: f64,
    v: f64,
    value: f64,
}

/// A candidate line's result (before the axis shift).
#[derive(Debug, Clone, Copy)]
struct Candidate {
    tip: (f64, f64),
    score: f64,
    line: Line2,
    angle_deg: f64,
    evidence: STipEvidence,
}

/// What an S-plane candidate shows, in the units the score combines.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct STipEvidence {
    /// The shaft's median level over its surroundings (above the line and past the tip), noise
    /// levels (the surroundings' gray-level SD).
    pub z_shaft: f64,
    /// The drop across the end, noise levels.
    pub z_edge: f64,
    /// The first reverberation below the shaft (the brightest depth from half a diameter to
    /// 1.3 diameters) over the surroundings, noise levels; 0 without a needle radius.
    pub z_reverberation: f64,
    /// The acoustic shadow below the shaft, noise levels.
    pub z_shadow: f64,
    /// Visible shaft length, pixels.
    pub length_px: f64,
    /// Fraction of the shaft's ridge points within 1.5 px of the line.
    pub inlier_fraction: f64,
    /// The shaft reaches the image border on its entry side.
    pub enters_from_border: bool,
    /// Blur of the end (the erf's sigma), pixels.
    pub end_width_px: f64,
}

/// An S-plane candidate: the tip's axis point with its score, the line's angle and the
/// evidence the score comes from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct STipCandidate {
    /// The tip on the needle axis (pixels) and its score.
    pub tip: Detection,
    /// The needle line's angle, degrees from `+u` toward `+v`.
    pub angle_deg: f64,
    /// What the candidate shows.
    pub evidence: STipEvidence,
}

/// Half-height of the column search window around a candidate line, pixels.
const SEARCH_HALF_PX: isize = 4;
/// Image length that must follow the tip along the line, pixels.
const MIN_TAIL_PX: f64 = 8.0;
/// Half-length of the profile window for the edge fit, pixels.
const EDGE_HALF_PX: f64 = 30.0;
/// The shaft "reaches the border" if it starts within this arc length of the line's entry
/// into the image, pixels.
const MAX_ENTRY_GAP_PX: f64 = 20.0;

/// Finds the needle tip (axis point) in an S-plane frame; `None` if no candidate scores at least
/// `opts.min_score`.
pub fn detect_s_tip(frame: &GrayImage, opts: &STipOptions, scratch: &mut SScratch) -> Option<Detection> {
    s_tip_candidate(frame, opts, scratch).filter(|d| d.score >= opts.min_score)
}

/// Every candidate line's better reading (before the axis shift), in Hough order.
fn line_candidates(frame: &GrayImage, opts: &STipOptions, scratch: &mut SScratch) -> Vec<Candidate> {
    line_candidates_ending(frame, opts, scratch, None)
}

/// Where a second look expects the tip: the echo point (pixels) and how far from it, along a
/// candidate line, the end is read (pixels).
#[derive(Debug, Clone, Copy)]
struct ExpectedEnd {
    echo_px: (f64, f64),
    radius_px: f64,
}

/// [`line_candidates`]; with `expected`, every reading of a line passing within its radius of
/// the expected echo point has its end read there (the coarse end taken at the point's
/// projection) instead of where the shaft's ridge stops.
fn line_candidates_ending(
    frame: &GrayImage,
    opts: &STipOptions,
    scratch: &mut SScratch,
    expected: Option<ExpectedEnd>,
) -> Vec<Candidate> {
    let (w, h) = (frame.width() as usize, frame.height() as usize);
    // A non-finite or absurd axis shift (more than any frame is wide) can only give
    // meaningless pixels: nothing is found.
    if w < 16 || h < 16 || !(opts.axis_offset_px.abs() <= crate::MAX_AXIS_OFFSET_PX) {
        return Vec::new();
    }
    let k = opts.display_range_db.max(0.0) / 255.0 / 20.0;
    // the gray-to-amplitude table only changes with the display range
    if scratch.lut.len() != 256 || scratch.lut_k.to_bits() != k.to_bits() {
        scratch.lut.clear();
        scratch.lut.extend((0..256).map(|g| {
            if k > 0.0 {
                10f64.powf(g as f64 * k) as f32
            } else {
                g as f32
            }
        }));
        scratch.lut_k = k;
    }
    scratch.clock.start();
    // the smoothed frame and its 2x2 block mean (below) in one pass
    gaussian_blur_gray_and_half(
        frame,
        opts.smooth_sigma_px,
        &mut scratch.tmp,
        &mut scratch.smooth,
        &mut scratch.half,
    );
    scratch.clock.lap(0);
    let max_abs = opts.angle_range_deg.0.abs().max(opts.angle_range_deg.1.abs());
    let cos2 = ((max_abs + 10.0).min(80.0).to_radians().cos().powi(2)) as f32;
    // The line search runs at half resolution: the ridge filter works at the echo's scale
    // (coarser than speckle grains), which the 2x2 block mean does not harm, and a quarter of the
    // pixels filter and vote. The extra blur brings the total to `ridge_sigma_px` (full-resolution
    // pixels: the smoothing, the block mean's 0.25 px^2 and the rest), in half-resolution pixels.
    let extra = (opts.ridge_sigma_px.powi(2) - opts.smooth_sigma_px.powi(2) - 0.25)
        .max(0.0)
        .sqrt();
    gaussian_blur(&scratch.half, 0.5 * extra, &mut scratch.tmp, &mut scratch.coarse);
    ridge_strength(&scratch.coarse, cos2, &mut scratch.ridge);
    let thr = vote_threshold(&scratch.ridge);
    let hopts = HoughOptions {
        // a little margin so that needles at the range's ends are not clamped to the edge bin
        angle_range_deg: (
            opts.angle_range_deg.0.min(opts.angle_range_deg.1) - 2.0,
            opts.angle_range_deg.0.max(opts.angle_range_deg.1) + 2.0,
        ),
        vote_threshold: thr,
        max_peaks: opts.max_candidates.max(1).saturating_mul(PEAKS_PER_CANDIDATE),
        ..HoughOptions::default()
    };
    let peaks = hough_lines(&scratch.ridge, &hopts, &mut scratch.hough);
    let mut lines: Vec<HoughLine> = distinct_lines(&scratch.ridge, thr, &peaks, opts.max_candidates.max(1))
        .iter()
        .map(|l| l.rescaled(2.0, 0.5))
        .collect();
    // A needle whose echo drowns in speckle still casts its shadow: the shadow's upper edge,
    // one needle diameter below the echo, proposes the line too.
    if shadow_enabled(opts) && opts.shadow_candidates > 0 {
        // at quarter resolution: the shadow is a large structure
        downsample2(&scratch.half, &mut scratch.quarter);
        shadow_edge(&scratch.quarter, &mut scratch.edge);
        let sopts = HoughOptions {
            vote_threshold: vote_threshold(&scratch.edge),
            max_peaks: opts.shadow_candidates,
            ..hopts.clone()
        };
        let shift = 2.0 * opts.axis_offset_px + SHADOW_RAMP_PX;
        for l in hough_lines(&scratch.edge, &sopts, &mut scratch.hough) {
            let mut l = l.rescaled(4.0, 1.5);
            // up by `shift` along v: the echo lies above the shadow's edge
            l.rho_px -= shift * l.angle_deg.to_radians().cos();
            if !lines.iter().any(|m| same_line(m, &l, w as f64)) {
                lines.push(l);
            }
        }
    }
    scratch.clock.lap(1);
    let mut cands: Vec<Candidate> = Vec::new();
    let dirs: &[bool] = match opts.tip_toward_positive_u {
        Some(true) => &[true],
        Some(false) => &[false],
        None => &[true, false],
    };
    let mut fwd = std::mem::take(&mut scratch.line_cols);
    let mut rev = std::mem::take(&mut scratch.cols);
    for l in &lines {
        column_peaks(&scratch.smooth, l, &mut fwd);
        rev.clear();
        rev.extend(fwd.iter().rev());
        // Both readings of a line in automatic mode, the better one kept (the first in `dirs` on
        // a tie). The reading with the higher bound is finished first; the other only if its
        // bound can beat that score (most often the backward reading of a needle, which does
        // not enter from the border, is settled without its edge fit).
        let mut readings: Vec<(usize, Reading)> = dirs
            .iter()
            .enumerate()
            .filter_map(|(i, &pos)| {
                let cols = if pos { &fwd } else { &rev };
                let r = read_line(cols, l, pos, opts, scratch)?;
                match expected {
                    None => Some((i, r)),
                    Some(e) => {
                        let t = r.line.param(e.echo_px);
                        let off = r.line.distance(e.echo_px);
                        (off <= e.radius_px && t > r.t_first).then_some((i, Reading { t_end0: t, ..r }))
                    }
                }
            })
            .collect();
        readings.sort_by(|a, b| b.1.bound.total_cmp(&a.1.bound).then(a.0.cmp(&b.0)));
        let mut best: Option<(usize, Candidate)> = None;
        for (i, r) in &readings {
            // a relative margin for the rounding of the score's longer product
            let cannot_win = |j: usize, b: &Candidate| {
                let ub = r.bound * (1.0 + 1e-9);
                ub < b.score || (ub == b.score && *i > j)
            };
            if best.as_ref().is_some_and(|(j, b)| cannot_win(*j, b)) {
                continue;
            }
            if let Some(c) = finish(frame, r, l, opts, scratch) {
                let wins = best
                    .as_ref()
                    .is_none_or(|(j, b)| c.score > b.score || (c.score == b.score && *i < *j));
                if wins {
                    best = Some((*i, c));
                }
            }
        }
        cands.extend(best.map(|(_, c)| c));
    }
    scratch.line_cols = fwd;
    scratch.cols = rev;
    scratch.clock.lap(2);
    cands
}

/// Where the shadow starts below the far wall (the transmission falls over a few samples),
/// pixels.
const SHADOW_RAMP_PX: f64 = 2.0;

/// Hough peaks examined per candidate line: the strongest peaks may repeat one line.
const PEAKS_PER_CANDIDATE: usize = 3;

/// The best tip candidate whatever its score (for reporting the score of "not found" frames).
pub fn s_tip_candidate(frame: &GrayImage, opts: &STipOptions, scratch: &mut SScratch) -> Option<Detection> {
    let cands = line_candidates(frame, opts, scratch);
    let chosen = choose(&cands)?;
    Some(axis_point(&chosen, opts))
}

/// Every candidate line's tip whatever its score, the one [`s_tip_candidate`] picks first and
/// the others by decreasing score (e.g. for the association of a stage's frames).
pub fn s_tip_candidates(frame: &GrayImage, opts: &STipOptions, scratch: &mut SScratch) -> Vec<Detection> {
    s_tip_candidates_with_evidence(frame, opts, scratch)
        .into_iter()
        .map(|c| c.tip)
        .collect()
}

/// [`s_tip_candidates`] with each candidate's line angle and evidence.
pub fn s_tip_candidates_with_evidence(
    frame: &GrayImage,
    opts: &STipOptions,
    scratch: &mut SScratch,
) -> Vec<STipCandidate> {
    let mut cands = line_candidates(frame, opts, scratch);
    let Some(chosen) = choose(&cands) else {
        return Vec::new();
    };
    cands.sort_by(|a, b| b.score.total_cmp(&a.score));
    std::iter::once(chosen)
        .chain(cands.into_iter().filter(|c| c.tip != chosen.tip))
        .map(|c| STipCandidate {
            tip: axis_point(&c, opts),
            angle_deg: c.angle_deg,
            evidence: c.evidence,
        })
        .collect()
}

/// A second look at a frame where a stage's model expects the tip's axis point at `center_px`
/// (pixels): the candidate lines' ends read within `radius_px` of it (see
/// [`s_tip_candidates_with_evidence`]; the echo's fall nearest the expected point, not the end
/// of the brightest stretch: a tissue boundary running on from the tip, or a needle fading in
/// steps, moves that end), the candidates whose axis point lies within `radius_px` of
/// `center_px`, by decreasing score.
pub fn s_tip_candidates_near(
    frame: &GrayImage,
    opts: &STipOptions,
    scratch: &mut SScratch,
    center_px: (f64, f64),
    radius_px: f64,
) -> Vec<STipCandidate> {
    if !(radius_px > 0.0 && center_px.0.is_finite() && center_px.1.is_finite()) {
        return Vec::new();
    }
    // the echo lies a radius above the axis point (toward the transducer); the reading's line
    // passes within the radius of the echo point whatever its angle, with the offset added
    let echo_px = (center_px.0, center_px.1 - opts.axis_offset_px);
    let expected = ExpectedEnd {
        echo_px,
        radius_px: radius_px + opts.axis_offset_px.abs(),
    };
    let mut cands: Vec<STipCandidate> = line_candidates_ending(frame, opts, scratch, Some(expected))
        .iter()
        .map(|c| STipCandidate {
            tip: axis_point(c, opts),
            angle_deg: c.angle_deg,
            evidence: c.evidence,
        })
        .filter(|c| (c.tip.u - center_px.0).hypot(c.tip.v - center_px.1) <= radius_px)
        .collect();
    cands.sort_by(|a, b| b.tip.score.total_cmp(&a.tip.score));
    cands
}

/// The best-scoring candidate, or the topmost parallel line with a comparable score ending at
/// about the same place (reverberations repeat the echo below the needle).
fn choose(cands: &[Candidate]) -> Option<Candidate> {
    let best = cands.iter().copied().max_by(|a, b| a.score.total_cmp(&b.score))?;
    let mut chosen = best;
    for c in cands {
        let parallel = (c.angle_deg - best.angle_deg).abs() < 2.0;
        // measured on the refined lines at the candidate's tip: two Hough peaks on one echo
        // refine to the same line and must not count as a reverberation pair
        let rise = |l: &Line2| l.v_at(c.tip.0).map_or(0.0, |v| v - c.tip.1);
        let above = rise(&chosen.line) > 3.0 && rise(&best.line) < 40.0;
        let same_end = (c.tip.0 - best.tip.0).abs() < 25.0;
        if parallel && above && same_end && c.score >= 0.5 * best.score {
            chosen = *c;
        }
    }
    Some(chosen)
}

/// The echo is the wall nearest the transducer: the axis lies one radius further along the
/// line's normal that points away from the transducer (+v).
fn axis_point(c: &Candidate, opts: &STipOptions) -> Detection {
    let (mut nu, mut nv) = (-c.line.dir.1, c.line.dir.0);
    if nv < 0.0 {
        (nu, nv) = (-nu, -nv);
    }
    Detection {
        u: c.tip.0 + opts.axis_offset_px * nu,
        v: c.tip.1 + opts.axis_offset_px * nv,
        score: c.score.clamp(0.0, 1.0),
    }
}

/// Ridge pixels above `mean + 3 std` (of the non-zero ridge values) vote in the Hough transform.
fn vote_threshold(ridge: &Plane) -> f32 {
    let (mut s, mut s2, mut n) = (0.0f64, 0.0f64, 0usize);
    for v in (0..ridge.height()).step_by(2) {
        for &x in ridge.row(v).iter().step_by(2) {
            // branch-free: adding 0 leaves the sums' bits as skipping would (they start at +0)
            let pos = x > 0.0;
            let xf = if pos { f64::from(x) } else { 0.0 };
            s += xf;
            s2 += xf * xf;
            n += usize::from(pos);
        }
    }
    if n == 0 {
        return 0.0;
    }
    let m = s / n as f64;
    let sd = (s2 / n as f64 - m * m).max(0.0).sqrt();
    (m + 3.0 * sd) as f32
}

/// Column-wise ridge peaks of the smoothed image within [`SEARCH_HALF_PX`] rows of the Hough line
/// `hl`, in order of increasing `u` (subpixel `v` by a parabola; `value` NaN where the peak is
/// on the window's edge). Shared by both readings of the line.
fn column_peaks(img: &Plane, hl: &HoughLine, cols: &mut Vec<ColumnPeak>) {
    let (w, h) = (img.width(), img.height());
    cols.clear();
    let m = SEARCH_HALF_PX;
    // `hl.v_at(u)` with the line's sine and cosine taken once (the same operations, so the
    // same values)
    let (sn, cs) = hl.angle_deg.to_radians().sin_cos();
    let (uc, vc0) = hl.centre_px;
    for u in 0..w {
        let vl = vc0 + (hl.rho_px + sn * (u as f64 - uc)) / cs;
        // Outside the rows (or not finite: a near-vertical line) before any integer cast.
        if !(vl >= (m + 1) as f64 && vl < (h as isize - m - 2) as f64) {
            continue;
        }
        let vc = round_pos(vl) as isize;
        if vc - m - 1 < 0 || vc + m + 1 >= h as isize {
            continue;
        }
        let mut best = (f32::NEG_INFINITY, 0isize);
        for v in vc - m..=vc + m {
            let x = img.row(v as usize)[u];
            // selects, not branches (the peak's row is unpredictable)
            let gt = x > best.0;
            best = (if gt { x } else { best.0 }, if gt { v } else { best.1 });
        }
        let vb = best.1;
        let at = |v: isize| f64::from(img.row(v as usize)[u]);
        let dv = parabolic_peak(at(vb - 1), at(vb), at(vb + 1));
        let on_edge = vb == vc - m || vb == vc + m;
        cols.push(ColumnPeak {
            u: u as f64,
            v: vb as f64 + dv,
            value: if on_edge { f64::NAN } else { at(vb) },
        });
    }
}

/// One reading of a candidate line (which end is the tip) up to the subpixel end: the shaft's
/// refined line and the score factors known before the edge fit.
#[derive(Debug, Clone, Copy)]
struct Reading {
    /// The shaft's line, directed from the entry side to the tip side.
    line: Line2,
    inlier_frac: f64,
    /// Arc length of the coarse end (the change point), pixels.
    t_end0: f64,
    /// Arc length where the shaft starts, pixels.
    t_first: f64,
    entry: f64,
    /// Where the echo does not reach the border: how much darker the shadow band is below the
    /// line than above it between the border and the echo's start, gray levels (else NaN).
    entry_shadow_gray: f64,
    /// Upper bound of the reading's score (the factors not known yet taken as 1).
    bound: f64,
}

/// Steps 2-3 of a reading of the line `hl` whose column peaks `cols` run from the entry side to
/// the tip side: the change point where the shaft ends, the robust line through its ridge
/// points, and the score's upper bound.
fn read_line(
    cols: &[ColumnPeak],
    hl: &HoughLine,
    toward_pos: bool,
    opts: &STipOptions,
    s: &mut SScratch,
) -> Option<Reading> {
    let n = cols.len();
    if (n as f64) < opts.min_length_px + 5.0 {
        return None;
    }
    // 2. change point: the shaft's end maximises the t statistic of (before - after)
    s.pre.clear();
    s.pre.resize(n + 1, 0.0);
    let mut acc = 0.0;
    for (p, c) in s.pre[1..].iter_mut().zip(cols) {
        acc += if c.value.is_nan() { 0.0 } else { c.value };
        *p = acc;
    }
    // sample counts as floats, for the statistics' vectorised loop
    if s.counts.len() <= n {
        s.counts.clear();
        s.counts.extend((0..=n).map(|k| k as f64));
    }
    let kmin = opts.min_length_px.max(5.0) as usize;
    split_stats(&s.pre, &s.counts, n, kmin..n.saturating_sub(5), &mut s.stats);
    let mut end = (f64::NEG_INFINITY, 0usize);
    for (i, &t) in s.stats.iter().enumerate() {
        if t > end.0 {
            end = (t, kmin + i);
        }
    }
    // no brighter run before a darker one: this reading has no shaft ending in a tip
    if end.1 == 0 || !(end.0 > 0.0) {
        return None;
    }
    let k_end = end.1;
    // where the shaft starts (the needle may fade near the entry side): a rising split before the end
    let mut start = (0.0, 0usize);
    if k_end > kmin + 10 {
        split_stats(&s.pre, &s.counts, k_end, 5..k_end - kmin, &mut s.stats);
        for (i, &t) in s.stats.iter().enumerate() {
            let t = -t;
            if t > start.0 {
                start = (t, 5 + i);
            }
        }
    }
    let k_start = if start.0 > 0.5 * end.0 { start.1 } else { 0 };
    // 3. robust line through the shaft's ridge points
    s.pts.clear();
    s.wts.clear();
    let tail = &mut s.tail;
    tail.clear();
    for c in &cols[k_end..] {
        if !c.value.is_nan() {
            tail.push(c.value);
        }
    }
    let bg_level = median(tail);
    for c in &cols[k_start..k_end.saturating_sub(3)] {
        if !c.value.is_nan() && c.value > bg_level {
            s.pts.push((c.u, c.v));
            s.wts.push(c.value - bg_level);
        }
    }
    if s.pts.len() < 10 {
        return None;
    }
    let (p0, d0) = hl.point_direction();
    let init = Line2 { point: p0, dir: d0 };
    let fit = fit_line_robust(&s.pts, &s.wts, Some(init), 2.5, 6)?;
    let mut line = fit.line.toward_positive_u();
    if !toward_pos {
        line.dir = (-line.dir.0, -line.dir.1);
    }
    let shaft_pts = cols[k_start..k_end.saturating_sub(3)]
        .iter()
        .filter(|c| !c.value.is_nan())
        .count();
    let inlier_frac = {
        let close = s
            .pts
            .iter()
            .filter(|&&p| fit.line.distance(p).abs() < 1.5)
            .count();
        close as f64 / shaft_pts.max(1) as f64
    };
    let c_end = cols[k_end.min(n - 1)];
    let t_end0 = line.param((c_end.u, line.v_at(c_end.u).unwrap_or(c_end.v)));
    let t_first = line.param((cols[k_start].u, cols[k_start].v));
    // A needle enters the image: its shaft reaches the border on the entry side (a straight
    // tissue reflector ends inside the image).
    let c0 = cols[0];
    let t_entry = line.param((c0.u, line.v_at(c0.u).unwrap_or(c0.v)));
    let entry = if t_first - t_entry < MAX_ENTRY_GAP_PX {
        1.0
    } else {
        0.4
    };
    // A needle whose echo fades toward the border still shadows the beams up to it.
    let entry_shadow_gray = if entry < 1.0 && shadow_enabled(opts) {
        entry_shadow(&s.smooth, &line, t_entry, t_first, opts.shadow_depth_px)
    } else {
        f64::NAN
    };
    // the entry factor can reach 1 with a shadow on the entry side
    let entry_max = if entry_shadow_gray > 0.0 { 1.0 } else { entry };
    // The edge fit keeps the tip within the profile window, so the shaft is at most this long.
    let len_max = t_end0 + EDGE_HALF_PX - t_first;
    let bound =
        inlier_frac.min(1.0).powi(2) * (len_max / (2.0 * opts.min_length_px)).clamp(0.0, 1.0) * entry_max;
    Some(Reading {
        line,
        inlier_frac,
        t_end0,
        t_first,
        entry,
        entry_shadow_gray,
        bound,
    })
}

/// The t statistics of splitting the samples `0..hi` (prefix sums `pre`) at each `k` in `ks`
/// (`1 <= k < hi`): `(mean before - mean after) * sqrt(nl nr / (nl + nr))`, into `out`.
/// `counts[i]` is `i` as a float (`counts.len() > hi`). Compiled for AVX2 where the CPU has it
/// (four splits per vector; the same IEEE operations, so the same bits).
fn split_stats(pre: &[f64], counts: &[f64], hi: usize, ks: std::ops::Range<usize>, out: &mut Vec<f64>) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2 (checked just above).
        return unsafe { split_stats_avx2(pre, counts, hi, ks, out) };
    }
    split_stats_body(pre, counts, hi, ks, out);
}

/// [`split_stats`] compiled for AVX2.
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn split_stats_avx2(
    pre: &[f64],
    counts: &[f64],
    hi: usize,
    ks: std::ops::Range<usize>,
    out: &mut Vec<f64>,
) {
    split_stats_body(pre, counts, hi, ks, out);
}

#[inline(always)]
fn split_stats_body(pre: &[f64], counts: &[f64], hi: usize, ks: std::ops::Range<usize>, out: &mut Vec<f64>) {
    out.clear();
    let (k0, k1) = (ks.start.max(1), ks.end.min(hi));
    if k0 >= k1 {
        return;
    }
    out.resize(k1 - k0, 0.0);
    let (p0, ph) = (pre[0], pre[hi]);
    // nl = k, nr = hi - k (the latter runs backwards through `counts`)
    let (nls, nrs) = (&counts[k0..k1], &counts[hi - k1 + 1..hi - k0 + 1]);
    for (((o, &pk), &nl), &nr) in out.iter_mut().zip(&pre[k0..k1]).zip(nls).zip(nrs.iter().rev()) {
        let ml = (pk - p0) / nl;
        let mr = (ph - pk) / nr;
        *o = (ml - mr) * (nl * nr / (nl + nr)).sqrt();
    }
}

/// Steps 4-5 of a reading: the subpixel end and the evidence, the candidate with its score.
fn finish(
    frame: &GrayImage,
    r: &Reading,
    hl: &HoughLine,
    opts: &STipOptions,
    s: &mut SScratch,
) -> Option<Candidate> {
    let img = &s.smooth;
    let (w, h) = (img.width(), img.height());
    let Reading {
        line,
        inlier_frac,
        t_end0,
        t_first,
        entry,
        entry_shadow_gray,
        ..
    } = *r;
    // 4. subpixel end: erf fit of the profile along the refined line around the coarse end
    s.ts.clear();
    s.ys.clear();
    let mut t = t_end0 - EDGE_HALF_PX;
    while t <= t_end0 + EDGE_HALF_PX {
        if let Some(y) = profile_lin(frame, &s.lut, &line, t) {
            s.ts.push(t);
            s.ys.push(y);
        }
        t += 1.0;
    }
    // bright speckle or a calcification on the line must not dominate the linear-amplitude fit:
    // clip at twice the shaft's median level
    let mut shaft_lin: Vec<f64> =
        s.ts.iter()
            .zip(&s.ys)
            .filter(|(&t, _)| t < t_end0)
            .map(|(_, &y)| y)
            .collect();
    let cap = 2.0 * median(&mut shaft_lin);
    if cap > 0.0 {
        s.ys.iter_mut().for_each(|y| *y = y.min(cap));
    }
    let edge = fit_falling_edge(&s.ts, &s.ys, t_end0, 2.0)?;
    let edge = refine_local_edge(&s.ts, &s.ys, edge).unwrap_or(edge);
    let t_tip = edge.position;
    let tip = line.at(t_tip);
    if !(tip.0 >= -0.5 && tip.1 >= -0.5 && tip.0 <= w as f64 - 0.5 && tip.1 <= h as f64 - 0.5) {
        return None;
    }
    // the tip ends the echo inside the image: some background must follow it (a reading whose
    // "tip" is where the shaft leaves the image is the entry side read backwards)
    profile_at(img, &line, t_tip + MIN_TAIL_PX)?;
    // 5. evidence and score
    let facts = ReadingFacts {
        line,
        t_first,
        t_tip,
        edge_width: edge.width,
        inlier_frac,
        entry,
        entry_shadow_gray,
        reverb_fall_gray: 0.0,
    };
    let mut ev = score_reading(img, &facts, opts, &mut s.bg, &mut s.shadow)?;
    let mut tip = tip;
    // The needle's reverberations end at its tip: an echo running on past their end at its
    // level is another reflector's (a decoy crossing the line or touching the tip), and the
    // reading ends where they do, a clear end (the shadow does not place it).
    if opts.axis_offset_px > 0.0 && opts.reverb_end_noise_levels > 0.0 {
        let q = ReverbQuery {
            span: (t_first, t_tip),
            edge_width_px: edge.width,
            depth_px: 2.0 * opts.axis_offset_px,
            noise: ev.noise,
            min_fall_noise_levels: opts.reverb_end_noise_levels,
            min_overrun_px: opts.reverb_overrun_px,
        };
        if let Some(end) = reverb_end(img, frame, &s.lut, &line, &q, &mut s.reverb) {
            // where the echo itself falls there, its fall is the sharper end
            let t_end = echo_fall_near(frame, &s.lut, &line, &end.edge, &mut s.ts, &mut s.ys)
                .unwrap_or(end.edge.position);
            let cut = ReadingFacts {
                t_tip: t_end,
                edge_width: end.edge.width,
                reverb_fall_gray: end.fall_gray,
                ..facts
            };
            if let Some(e) = score_reading(img, &cut, opts, &mut s.bg, &mut s.shadow) {
                ev = Evidence {
                    shadow_end: f64::NAN,
                    ..e
                };
                tip = line.at(t_end);
            }
        }
    }
    let (score, evidence) = (ev.score, ev.facts);
    // A weak echo's end, or one spread over several falls, is not the tip's best estimate: the
    // shadow's lateral end is, less the shadow's overshoot.
    if ev.shadow_end.is_finite() {
        let t = ev.shadow_end - opts.shadow_overshoot_radii * opts.axis_offset_px;
        let p = line.at(t);
        if p.0 >= -0.5
            && p.1 >= -0.5
            && p.0 <= w as f64 - 0.5
            && p.1 <= h as f64 - 0.5
            && profile_at(img, &line, t + MIN_TAIL_PX).is_some()
        {
            tip = p;
        }
    }
    Some(Candidate {
        tip,
        score,
        line,
        angle_deg: hl.angle_deg,
        evidence,
    })
}

#[cfg(test)]
#[path = "s_tip_tests.rs"]
mod tests;
