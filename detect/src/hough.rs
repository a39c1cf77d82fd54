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
        for (u, &wt) in weights.row(v).iter().enumerate() {
            // `!(wt <= thr)` keeps NaN weights voting, as before
            if !(wt <= thr) {
                scratch.voters.push(((u as f64 - uc) as f32, dv, wt - thr));
            }
        }
    }
    for (acc_row, &(s, c)) in scratch.acc.chunks_exact_mut(n_r).zip(&scratch.trig) {
        for &(du, dv, wt) in &scratch.voters {
            let r = (c * dv - s * du) * inv + off;
            // r >= 0 in practice (off covers the image's half diagonal): truncation is floor
            // there and avoids a libm call; the fallback keeps negative r exact.
            let (i, f) = if r >= 0.0 {
                let i = r as usize;
                (i, r - i as f32)
            } else {
                let r0 = r.floor();
                (r0 as usize, r - r0)
            };
            if let Some(pair) = acc_row.get_mut(i..i + 2) {
                pair[0] += wt * (1.0 - f);
                pair[1] += wt * f;
            }
        }
    }
    // Peaks: local maxima of the accumulator (3x3, ties broken by index), strongest first.
    let at = |t: usize, r: usize| scratch.acc[t * n_r + r] as f64;
    let mut order: Vec<usize> = Vec::new();
    for t in 0..n_t {
        for r in 1..n_r - 1 {
            let i0 = t * n_r + r;
            let v0 = scratch.acc[i0];
            // quick rejects by the row neighbours (the same test as the full 3x3 loop below)
            if v0 <= 0.0 || scratch.acc[i0 - 1] >= v0 || scratch.acc[i0 + 1] > v0 {
                continue;
            }
            let v0 = f64::from(v0);
            let mut is_max = true;
            'nb: for tt in t.saturating_sub(1)..(t + 2).min(n_t) {
                for rr in r - 1..=r + 1 {
                    let x = at(tt, rr);
                    if x > v0 || (x == v0 && (tt * n_r + rr) < t * n_r + r) {
                        is_max = false;
                        break 'nb;
                    }
                }
            }
            if is_max {
                order.push(t * n_r + r);
            }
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
