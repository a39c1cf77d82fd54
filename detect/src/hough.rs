//! Weighted line Hough transform restricted to a range of line angles.
//!
//! A line of angle `theta` (direction `(cos theta, sin theta)` in `(u, v)` pixels; `v` points down,
//! so positive angles descend to the right) at signed offset `rho` is the set of points with
//! `-sin(theta) (u - uc) + cos(theta) (v - vc) = rho`, `(uc, vc)` the image centre. Restricting the
//! angle range (S-plane needles lie within about +-15 deg of the `u` axis) keeps the accumulator
//! small and ignores steep structures.

use crate::frame::Plane;

/// Options of [`hough_lines`].
#[derive(Debug, Clone, PartialEq)]
pub struct HoughOptions {
    /// Line angles searched, degrees from the `+u` axis toward `+v` (default `(-15, 15)`).
    pub angle_range_deg: (f64, f64),
    /// Angle bin width, degrees (default 0.5).
    pub angle_step_deg: f64,
    /// Offset bin width, pixels (default 1.0).
    pub rho_step_px: f64,
    /// Pixels with weight at or below this do not vote; the others vote `weight - threshold`
    /// (default 0).
    pub vote_threshold: f32,
    /// Number of peaks returned, strongest first (default 4).
    pub max_peaks: usize,
    /// Peaks closer than this in angle (deg) **and** offset (px) to a stronger one are suppressed
    /// (defaults 3 deg, 6 px).
    pub min_separation: (f64, f64),
}

impl Default for HoughOptions {
    fn default() -> Self {
        HoughOptions {
            angle_range_deg: (-15.0, 15.0),
            angle_step_deg: 0.5,
            rho_step_px: 1.0,
            vote_threshold: 0.0,
            max_peaks: 4,
            min_separation: (3.0, 6.0),
        }
    }
}

/// A line found by the Hough transform.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HoughLine {
    /// Line angle, degrees from `+u` toward `+v` (sub-bin, parabolic peak interpolation).
    pub angle_deg: f64,
    /// Signed offset from the image centre along the normal `(-sin, cos)`, pixels.
    pub rho_px: f64,
    /// Summed votes in the peak bin.
    pub votes: f64,
    /// The image centre `(uc, vc)` the offset refers to, pixels.
    pub centre_px: (f64, f64),
}

impl HoughLine {
    /// A point on the line (the foot of the normal from the centre) and the unit direction.
    pub fn point_direction(&self) -> ((f64, f64), (f64, f64)) {
        let (s, c) = self.angle_deg.to_radians().sin_cos();
        let (uc, vc) = self.centre_px;
        ((uc - s * self.rho_px, vc + c * self.rho_px), (c, s))
    }

    /// The same line in an image whose coordinates are `factor * x + offset_px` of this one's
    /// (e.g. `factor` 2, `offset_px` 0.5 for a line found at half resolution by
    /// [`crate::filters::downsample2`]); angle and votes are unchanged.
    pub fn rescaled(&self, factor: f64, offset_px: f64) -> HoughLine {
        HoughLine {
            angle_deg: self.angle_deg,
            rho_px: factor * self.rho_px,
            votes: self.votes,
            centre_px: (
                factor * self.centre_px.0 + offset_px,
                factor * self.centre_px.1 + offset_px,
            ),
        }
    }

    /// `v` of the line at column `u` (lines are within +-90 deg of the `u` axis).
    pub fn v_at(&self, u: f64) -> f64 {
        let (s, c) = self.angle_deg.to_radians().sin_cos();
        let (uc, vc) = self.centre_px;
        vc + (self.rho_px + s * (u - uc)) / c
    }
}

/// Bit `b` set where bin `b + 1` of `w` (at most 66 bins) passes the quick row test of a peak:
/// not `<= 0` and above its left neighbour, at least its right one (NaN passes, as the 3x3 test).
fn row_candidates(w: &[f32]) -> u64 {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2 (checked just above).
        return unsafe { row_candidates_avx2(w) };
    }
    row_candidates_scalar(w, 0, 0)
}

/// [`row_candidates`] from bit `b0` on, starting with `mask` (bins past the 64th are ignored).
fn row_candidates_scalar(w: &[f32], b0: usize, mut mask: u64) -> u64 {
    for (b, w3) in w.windows(3).enumerate().take(64).skip(b0) {
        let v0 = w3[1];
        let cand = !(v0 <= 0.0) & !(w3[0] >= v0) & !(w3[2] > v0);
        mask |= u64::from(cand) << b;
    }
    mask
}

/// [`row_candidates`] eight bins per compare (the same tests: unordered comparisons keep NaN).
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn row_candidates_avx2(w: &[f32]) -> u64 {
    use std::arch::x86_64::{
        _mm256_and_ps, _mm256_cmp_ps, _mm256_loadu_ps, _mm256_movemask_ps, _mm256_setzero_ps, _CMP_NGE_UQ,
        _CMP_NGT_UQ, _CMP_NLE_UQ,
    };
    let n = w.len().saturating_sub(2).min(64);
    let mut mask = 0u64;
    let mut b = 0;
    let p = w.as_ptr();
    while b + 8 <= n {
        // SAFETY: bins b..b + 8 and their neighbours, `w[b..b + 10]`, lie within `w`
        // (`b + 8 <= w.len() - 2`); unaligned loads.
        let m = unsafe {
            let (l, c, r) = (
                _mm256_loadu_ps(p.add(b)),
                _mm256_loadu_ps(p.add(b + 1)),
                _mm256_loadu_ps(p.add(b + 2)),
            );
            let pos = _mm256_cmp_ps::<_CMP_NLE_UQ>(c, _mm256_setzero_ps());
            let above_left = _mm256_cmp_ps::<_CMP_NGE_UQ>(l, c);
            let not_below_right = _mm256_cmp_ps::<_CMP_NGT_UQ>(r, c);
            _mm256_movemask_ps(_mm256_and_ps(pos, _mm256_and_ps(above_left, not_below_right)))
        };
        mask |= u64::from(m as u8) << b;
        b += 8;
    }
    row_candidates_scalar(w, b, mask)
}

/// Reusable accumulator of [`hough_lines`].
#[derive(Debug, Clone, Default)]
pub struct HoughScratch {
    acc: Vec<f32>,
    trig: Vec<(f32, f32)>,
    /// Voting pixels `(u - uc, v - vc, weight - threshold)`, in row-major scan order.
    voters: Vec<(f32, f32, f32)>,
}

/// Weighted Hough transform of `weights` (e.g. ridge strength) over the angle range; returns up to
/// `max_peaks` lines, strongest first.
pub fn hough_lines(weights: &Plane, opts: &HoughOptions, scratch: &mut HoughScratch) -> Vec<HoughLine> {
    let (w, h) = (weights.width(), weights.height());
    // Line angles repeat every 180 degrees: a wider range adds nothing (and could overflow).
    let (a0, a1) = (
        opts.angle_range_deg.0.min(opts.angle_range_deg.1).max(-90.0),
        opts.angle_range_deg.0.max(opts.angle_range_deg.1).min(90.0),
    );
    if w == 0
        || h == 0
        || !(a1 - a0).is_finite()
        || a1 < a0
        || !(opts.angle_step_deg > 0.0 && opts.rho_step_px > 0.0)
    {
        return Vec::new();
    }
    let n_t = ((a1 - a0) / opts.angle_step_deg).round() as usize + 1;
    let (uc, vc) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
    let rho_max = 0.5 * ((w * w + h * h) as f64).sqrt() + 2.0;
    let n_r = (2.0 * rho_max / opts.rho_step_px).ceil() as usize + 2;
    scratch.trig.clear();
    for i in 0..n_t {
        let a = (a0 + i as f64 * opts.angle_step_deg).to_radians();
        scratch.trig.push((a.sin() as f32, a.cos() as f32));
    }
    scratch.acc.clear();
    scratch.acc.resize(n_t * n_r, 0.0);
    let inv = (1.0 / opts.rho_step_px) as f32;
    let off = (rho_max / opts.rho_step_px) as f32;
    let thr = opts.vote_threshold;
    // Collect the voters first (a cheap scan; most pixels are below the threshold), then vote
    // angle by angle: each accumulator row stays in L1 and every bin still receives its votes in
    // the same (pixel scan) order, so the sums are bit-identical to pixel-major voting.
    scratch.voters.clear();
    for v in 0..h {
        let dv = (v as f64 - vc) as f32;
        let row = weights.row(v);
        // 16 pixels at a time are skipped when none votes (a branch-free test that vectorises)
        for (b, chunk) in row.chunks(16).enumerate() {
            // `!(wt <= thr)` keeps NaN weights voting, as before
            if !chunk.iter().fold(false, |a, &wt| a | !(wt <= thr)) {
                continue;
            }
            for (k, &wt) in chunk.iter().enumerate() {
                if !(wt <= thr) {
                    let u = 16 * b + k;
                    scratch.voters.push(((u as f64 - uc) as f32, dv, wt - thr));
                }
            }
        }
    }
    // r >= 0 in practice (off covers the image's half diagonal): truncation is floor there and
    // avoids a libm call; the fallback keeps negative r exact.
    let bin = |r: f32| -> (usize, f32) {
        if r >= 0.0 {
            let i = r as usize;
            (i, r - i as f32)
        } else {
            let r0 = r.floor();
            (r0 as usize, r - r0)
        }
    };
    let vote = |acc_row: &mut [f32], (i, f): (usize, f32), wt: f32| {
        if let Some(pair) = acc_row.get_mut(i..i + 2) {
            pair[0] += wt * (1.0 - f);
            pair[1] += wt * f;
        }
    };
    // Four angles at a time: neighbouring voters often hit the same bin of one angle (a chain
    // of dependent read-modify-writes); four independent rows overlap their latencies. Each
    // bin still receives its votes in scan order.
    const GROUP: usize = 4;
    let voters = &scratch.voters;
    for (rows, trig) in scratch
        .acc
        .chunks_mut(GROUP * n_r)
        .zip(scratch.trig.chunks(GROUP))
    {
        if let (true, &[(s0, c0), (s1, c1), (s2, c2), (s3, c3)]) = (rows.len() == GROUP * n_r, trig) {
            let (r0, rest) = rows.split_at_mut(n_r);
            let (r1, rest) = rest.split_at_mut(n_r);
            let (r2, r3) = rest.split_at_mut(n_r);
            for &(du, dv, wt) in voters {
                let b0 = bin((c0 * dv - s0 * du) * inv + off);
                let b1 = bin((c1 * dv - s1 * du) * inv + off);
                let b2 = bin((c2 * dv - s2 * du) * inv + off);
                let b3 = bin((c3 * dv - s3 * du) * inv + off);
                vote(r0, b0, wt);
                vote(r1, b1, wt);
                vote(r2, b2, wt);
                vote(r3, b3, wt);
            }
            continue;
        }
        for (acc_row, &(s, c)) in rows.chunks_exact_mut(n_r).zip(trig) {
            for &(du, dv, wt) in voters {
                vote(acc_row, bin((c * dv - s * du) * inv + off), wt);
            }
        }
    }
    // Peaks: local maxima of the accumulator (3x3, ties broken by index), strongest first.
    let at = |t: usize, r: usize| scratch.acc[t * n_r + r] as f64;
    let mut order: Vec<usize> = Vec::new();
    // Whether a bin is a maximum is unpredictable: the row test runs branch-free into a bit mask
    // of 64 bins, whose set bits get the 3x3 test (branch-free too); the same tests as before.
    let acc = &scratch.acc;
    for t in 0..n_t {
        let row = &acc[t * n_r..(t + 1) * n_r];
        let mut r0 = 1;
        while r0 < n_r - 1 {
            let r1 = (r0 + 64).min(n_r - 1);
            let mut mask = row_candidates(&row[r0 - 1..r1 + 1]);
            while mask != 0 {
                let r = r0 + mask.trailing_zeros() as usize;
                mask &= mask - 1;
                let i0 = t * n_r + r;
                let v0 = acc[i0];
                let mut is_max = true;
                for tt in t.saturating_sub(1)..(t + 2).min(n_t) {
                    for rr in r - 1..=r + 1 {
                        let j = tt * n_r + rr;
                        let x = acc[j];
                        is_max &= !((x > v0) | ((x == v0) & (j < i0)));
                    }
                }
                if is_max {
                    order.push(i0);
                }
            }
            r0 = r1;
        }
    }
    order.sort_unstable_by(|&a, &b| scratch.acc[b].total_cmp(&scratch.acc[a]).then(a.cmp(&b)));
    let mut peaks: Vec<HoughLine> = Vec::new();
    for idx in order {
        if peaks.len() >= opts.max_peaks {
            break;
        }
        let (t, r) = (idx / n_r, idx % n_r);
        let v0 = at(t, r);
        let interp = |m: f64, c: f64, p: f64| {
            let d = m - 2.0 * c + p;
            if d < 0.0 {
                (0.5 * (m - p) / d).clamp(-0.5, 0.5)
            } else {
                0.0
            }
        };
        let dt = if t > 0 && t + 1 < n_t {
            interp(at(t - 1, r), v0, at(t + 1, r))
        } else {
            0.0
        };
        let dr = if r > 0 && r + 1 < n_r {
            interp(at(t, r - 1), v0, at(t, r + 1))
        } else {
            0.0
        };
        let line = HoughLine {
            angle_deg: a0 + (t as f64 + dt) * opts.angle_step_deg,
            rho_px: (r as f64 + dr - off as f64) * opts.rho_step_px,
            votes: v0,
            centre_px: (uc, vc),
        };
        let close = peaks.iter().any(|p| {
            (p.angle_deg - line.angle_deg).abs() < opts.min_separation.0
                && (p.rho_px - line.rho_px).abs() < opts.min_separation.1
        });
        if !close {
            peaks.push(line);
        }
    }
    peaks
}

#[cfg(test)]
mod tests {
    use super::*;

    fn draw_line(p: &mut Plane, angle_deg: f64, v_at_0: f64, weight: f32) {
        let t = angle_deg.to_radians().tan();
        for u in 0..p.width() {
            let v = (v_at_0 + t * u as f64).round();
            if v >= 0.0 && (v as usize) < p.height() {
                p.row_mut(v as usize)[u] += weight;
            }
        }
    }

    #[test]
    fn finds_lines_in_range_strongest_first() {
        let mut p = Plane::new(200, 120);
        draw_line(&mut p, 8.0, 30.0, 2.0);
        draw_line(&mut p, -5.0, 100.0, 1.0);
        draw_line(&mut p, 40.0, 0.0, 5.0); // outside the range: ignored
        let lines = hough_lines(&p, &HoughOptions::default(), &mut HoughScratch::default());
        assert!(lines.len() >= 2);
        assert!((lines[0].angle_deg - 8.0).abs() < 0.6, "{:?}", lines[0]);
        assert!((lines[0].v_at(100.0) - (30.0 + 100.0 * 8f64.to_radians().tan())).abs() < 1.0);
        assert!((lines[1].angle_deg + 5.0).abs() < 0.6, "{:?}", lines[1]);
        assert!((lines[1].v_at(0.0) - 100.0).abs() < 1.0);
        let ((pu, pv), _) = lines[1].point_direction();
        assert!((lines[1].v_at(pu) - pv).abs() < 1e-9);
    }

    #[test]
    fn threshold_and_empty_inputs() {
        let mut p = Plane::new(50, 40);
        draw_line(&mut p, 0.0, 20.0, 1.0);
        let opts = HoughOptions {
            vote_threshold: 1.0,
            ..Default::default()
        };
        assert!(hough_lines(&p, &opts, &mut HoughScratch::default()).is_empty());
        assert!(hough_lines(
            &Plane::default(),
            &HoughOptions::default(),
            &mut HoughScratch::default()
        )
        .is_empty());
    }

    /// Straightforward reference: pixel-major voting with `floor`, brute-force 3x3 maxima, same
    /// interpolation and suppression.
    fn naive_hough(weights: &Plane, opts: &HoughOptions) -> Vec<HoughLine> {
        let (w, h) = (weights.width(), weights.height());
        let (a0, a1) = (opts.angle_range_deg.0, opts.angle_range_deg.1);
        let n_t = ((a1 - a0) / opts.angle_step_deg).round() as usize + 1;
        let (uc, vc) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
        let rho_max = 0.5 * ((w * w + h * h) as f64).sqrt() + 2.0;
        let n_r = (2.0 * rho_max / opts.rho_step_px).ceil() as usize + 2;
        let (inv, off) = (
            (1.0 / opts.rho_step_px) as f32,
            (rho_max / opts.rho_step_px) as f32,
        );
        let mut acc = vec![0.0f32; n_t * n_r];
        for v in 0..h {
            for u in 0..w {
                let wt = weights.row(v)[u];
                if wt <= opts.vote_threshold {
                    continue;
                }
                for t in 0..n_t {
                    let a = (a0 + t as f64 * opts.angle_step_deg).to_radians();
                    let (s, c) = (a.sin() as f32, a.cos() as f32);
                    let r = (c * (v as f64 - vc) as f32 - s * (u as f64 - uc) as f32) * inv + off;
                    let i = r.floor() as usize;
                    let f = r - r.floor();
                    acc[t * n_r + i] += (wt - opts.vote_threshold) * (1.0 - f);
                    acc[t * n_r + i + 1] += (wt - opts.vote_threshold) * f;
                }
            }
        }
        let at = |t: usize, r: usize| f64::from(acc[t * n_r + r]);
        let mut order = Vec::new();
        for t in 0..n_t {
            for r in 1..n_r - 1 {
                let i0 = t * n_r + r;
                let nb = (t.saturating_sub(1)..(t + 2).min(n_t))
                    .flat_map(|tt| (r - 1..=r + 1).map(move |rr| (tt, rr)));
                let beaten = nb
                    .filter(|&(tt, rr)| tt * n_r + rr != i0)
                    .any(|(tt, rr)| at(tt, rr) > at(t, r) || (at(tt, rr) == at(t, r) && tt * n_r + rr < i0));
                if at(t, r) > 0.0 && !beaten {
                    order.push(i0);
                }
            }
        }
        order.sort_by(|&a, &b| acc[b].total_cmp(&acc[a]).then(a.cmp(&b)));
        let mut peaks: Vec<HoughLine> = Vec::new();
        for idx in order {
            if peaks.len() >= opts.max_peaks {
                break;
            }
            let (t, r) = (idx / n_r, idx % n_r);
            let interp = |m: f64, c: f64, p: f64| {
                let d = m - 2.0 * c + p;
                if d < 0.0 {
                    (0.5 * (m - p) / d).clamp(-0.5, 0.5)
                } else {
                    0.0
                }
            };
            let dt = if t > 0 && t + 1 < n_t {
                interp(at(t - 1, r), at(t, r), at(t + 1, r))
            } else {
                0.0
            };
            let dr = interp(at(t, r - 1), at(t, r), at(t, r + 1));
            let line = HoughLine {
                angle_deg: a0 + (t as f64 + dt) * opts.angle_step_deg,
                rho_px: (r as f64 + dr - off as f64) * opts.rho_step_px,
                votes: at(t, r),
                centre_px: (uc, vc),
            };
            if !peaks.iter().any(|p| {
                (p.angle_deg - line.angle_deg).abs() < opts.min_separation.0
                    && (p.rho_px - line.rho_px).abs() < opts.min_separation.1
            }) {
                peaks.push(line);
            }
        }
        peaks
    }

    /// The vector row test equals the scalar one bit for bit, NaN, zeros and ties included,
    /// at every row length.
    #[test]
    fn row_candidates_vector_and_scalar_agree() {
        let mut x = 12345u64;
        let vals: Vec<f32> = (0..400)
            .map(|i| {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                match x % 11 {
                    0 => f32::NAN,
                    1 => 0.0,
                    2 => -1.0,
                    3 => 2.0, // ties
                    _ => (x % 5) as f32 + (i % 3) as f32 * 0.5,
                }
            })
            .collect();
        for len in 0..=66 {
            for start in [0usize, 1, 7, 100, 300] {
                let w = &vals[start..start + len];
                let want = row_candidates_scalar(w, 0, 0);
                assert_eq!(row_candidates(w), want, "len {len} start {start}");
                // and the plain definition
                for b in 0..len.saturating_sub(2) {
                    let (l, c, r) = (w[b], w[b + 1], w[b + 2]);
                    let cand = !(c <= 0.0) && !(l >= c) && !(r > c);
                    assert_eq!(want >> b & 1 == 1, cand, "len {len} start {start} bin {b}");
                }
            }
        }
    }

    #[test]
    fn peaks_equal_naive_reference_on_a_noisy_image() {
        let mut p = Plane::new(173, 97);
        let mut x = 0x9e37_79b9_7f4a_7c15u64;
        for v in 0..97 {
            for o in p.row_mut(v) {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                *o = (x % 1000) as f32 / 1000.0;
            }
        }
        draw_line(&mut p, 6.5, 20.0, 3.0);
        draw_line(&mut p, -11.0, 80.0, 2.0);
        draw_line(&mut p, 1.0, 50.0, 1.5);
        for (thr, step) in [(0.0f32, 0.5f64), (0.9, 0.5), (0.95, 0.25)] {
            let opts = HoughOptions {
                vote_threshold: thr,
                angle_step_deg: step,
                max_peaks: 8,
                ..Default::default()
            };
            let got = hough_lines(&p, &opts, &mut HoughScratch::default());
            let want = naive_hough(&p, &opts);
            assert!(want.len() >= 3);
            assert_eq!(got, want, "threshold {thr}");
        }
    }
}
