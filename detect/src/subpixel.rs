//! Subpixel refinement: parabolic peak interpolation, weighted total-least-squares and robust
//! (Tukey IRLS, RANSAC) line fits, and a blurred-step (erf) fit of an intensity profile that
//! locates where a bright echo ends.

/// Error function (Abramowitz & Stegun 7.1.26; absolute error below 1.5e-7).
pub fn erf(x: f64) -> f64 {
    erf_and_gauss(x).0
}

/// `(erf(x), exp(-x^2))`, sharing the exponential (see [`erf`]).
#[inline]
fn erf_and_gauss(x: f64) -> (f64, f64) {
    let t = 1.0 / (1.0 + 0.327_591_1 * x.abs());
    let g = (-x * x).exp();
    let y = 1.0
        - (((((1.061_405_429 * t - 1.453_152_027) * t) + 1.421_413_741) * t - 0.284_496_736) * t
            + 0.254_829_592)
            * t
            * g;
    (if x >= 0.0 { y } else { -y }, g)
}

/// Offset in `[-1, 1]` of the vertex of the parabola through `(-1, a), (0, b), (1, c)`; 0 if the
/// samples are not a strict maximum-shaped triple.
#[inline]
pub fn parabolic_peak(a: f64, b: f64, c: f64) -> f64 {
    let d = a - 2.0 * b + c;
    if d < 0.0 {
        (0.5 * (a - c) / d).clamp(-1.0, 1.0)
    } else {
        0.0
    }
}

/// A 2-D line through `point` with unit direction `dir` (pixels).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Line2 {
    /// A point on the line `(u, v)`, pixels.
    pub point: (f64, f64),
    /// Unit direction `(du, dv)`.
    pub dir: (f64, f64),
}

impl Line2 {
    /// Signed perpendicular distance of `p` from the line (positive to the left of `dir` in the
    /// image, i.e. along `(-dv, du)`), pixels.
    #[inline]
    pub fn distance(&self, p: (f64, f64)) -> f64 {
        let (du, dv) = (p.0 - self.point.0, p.1 - self.point.1);
        -self.dir.1 * du + self.dir.0 * dv
    }

    /// The point at arc length `t` from `point` along `dir`.
    #[inline]
    pub fn at(&self, t: f64) -> (f64, f64) {
        (self.point.0 + t * self.dir.0, self.point.1 + t * self.dir.1)
    }

    /// Arc length of the projection of `p` on the line.
    #[inline]
    pub fn param(&self, p: (f64, f64)) -> f64 {
        (p.0 - self.point.0) * self.dir.0 + (p.1 - self.point.1) * self.dir.1
    }

    /// `v` at column `u` (`None` for a vertical line).
    pub fn v_at(&self, u: f64) -> Option<f64> {
        if self.dir.0.abs() < 1e-12 {
            None
        } else {
            Some(self.point.1 + (u - self.point.0) * self.dir.1 / self.dir.0)
        }
    }

    /// The same line with `dir` flipped if needed so that `dir.0 >= 0` (pointing toward `+u`).
    pub fn toward_positive_u(self) -> Line2 {
        if self.dir.0 < 0.0 {
            Line2 {
                point: self.point,
                dir: (-self.dir.0, -self.dir.1),
            }
        } else {
            self
        }
    }
}

/// Weighted total-least-squares line (principal axis of the weighted scatter). `None` with fewer
/// than two points of positive weight or a degenerate scatter.
pub fn fit_line_tls(points: &[(f64, f64)], weights: &[f64]) -> Option<Line2> {
    let (mut sw, mut su, mut sv) = (0.0, 0.0, 0.0);
    let mut n = 0usize;
    for (&(u, v), &w) in points.iter().zip(weights) {
        if w > 0.0 && w.is_finite() {
            sw += w;
            su += w * u;
            sv += w * v;
            n += 1;
        }
    }
    if n < 2 || !(sw > 0.0) {
        return None;
    }
    let (mu, mv) = (su / sw, sv / sw);
    let (mut cuu, mut cvv, mut cuv) = (0.0, 0.0, 0.0);
    for (&(u, v), &w) in points.iter().zip(weights) {
        if w > 0.0 && w.is_finite() {
            let (du, dv) = (u - mu, v - mv);
            cuu += w * du * du;
            cvv += w * dv * dv;
            cuv += w * du * dv;
        }
    }
    if !(cuu + cvv > 1e-12) {
        return None;
    }
    // principal eigenvector of [[cuu, cuv], [cuv, cvv]]
    let theta = 0.5 * (2.0 * cuv).atan2(cuu - cvv);
    let dir = (theta.cos(), theta.sin());
    Some(Line2 { point: (mu, mv), dir })
}

/// Result of [`fit_line_robust`].
#[derive(Debug, Clone, PartialEq)]
pub struct LineFit {
    /// The fitted line.
    pub line: Line2,
    /// Weighted RMS perpendicular residual of the inliers, pixels.
    pub rms_px: f64,
    /// Number of points within the Tukey cut-off at the end.
    pub inliers: usize,
}

/// Robust weighted TLS line: starting from `init` (or a plain TLS fit), iteratively reweights with
/// Tukey's biweight of cut-off `cutoff_px` (residuals beyond it get weight 0).
pub fn fit_line_robust(
    points: &[(f64, f64)],
    weights: &[f64],
    init: Option<Line2>,
    cutoff_px: f64,
    iterations: usize,
) -> Option<LineFit> {
    let mut line = match init {
        Some(l) => l,
        None => fit_line_tls(points, weights)?,
    };
    let mut w2 = vec![0.0; points.len()];
    for _ in 0..iterations.max(1) {
        for ((w, &p), &w0) in w2.iter_mut().zip(points).zip(weights) {
            let r = line.distance(p) / cutoff_px;
            *w = if r.abs() < 1.0 {
                w0 * (1.0 - r * r).powi(2)
            } else {
                0.0
            };
        }
        match fit_line_tls(points, &w2) {
            Some(l) => line = l,
            None => break,
        }
    }
    let (mut s, mut sw, mut n) = (0.0, 0.0, 0usize);
    for (&p, &w0) in points.iter().zip(weights) {
        let r = line.distance(p);
        if r.abs() < cutoff_px && w0 > 0.0 {
            s += w0 * r * r;
            sw += w0;
            n += 1;
        }
    }
    if n < 2 {
        return None;
    }
    Some(LineFit {
        line,
        rms_px: (s / sw).sqrt(),
        inliers: n,
    })
}

/// Deterministic RANSAC line: `iterations` pairs drawn by a fixed-seed generator, the line with the
/// largest inlier weight (distance `< inlier_px`) is refined by [`fit_line_robust`].
pub fn ransac_line(
    points: &[(f64, f64)],
    weights: &[f64],
    inlier_px: f64,
    iterations: usize,
    seed: u64,
) -> Option<LineFit> {
    let n = points.len();
    if n < 2 {
        return None;
    }
    let mut state = seed | 1;
    let mut next = || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state % n as u64) as usize
    };
    let mut best: Option<(f64, Line2)> = None;
    for _ in 0..iterations {
        let (i, j) = (next(), next());
        let (a, b) = (points[i], points[j]);
        let (du, dv) = (b.0 - a.0, b.1 - a.1);
        let len = du.hypot(dv);
        if i == j || len < 1e-9 {
            continue;
        }
        let line = Line2 {
            point: a,
            dir: (du / len, dv / len),
        };
        let score: f64 = points
            .iter()
            .zip(weights)
            .filter(|(&p, _)| line.distance(p).abs() < inlier_px)
            .map(|(_, &w)| w)
            .sum();
        if best.is_none_or(|(s, _)| score > s) {
            best = Some((score, line));
        }
    }
    let (_, line) = best?;
    fit_line_robust(points, weights, Some(line), 2.0 * inlier_px, 5)
}

/// Result of [`fit_falling_edge`]: the profile is modelled as
/// `low + (high - low) * 0.5 * erfc((t - position) / (sqrt(2) width))`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EdgeFit {
    /// Where the level falls halfway from `high` to `low` (same unit as the sample positions).
    pub position: f64,
    /// Gaussian blur (standard deviation) of the step.
    pub width: f64,
    /// Level before the edge.
    pub high: f64,
    /// Level after the edge.
    pub low: f64,
    /// RMS residual of the fit.
    pub rms: f64,
}

fn edge_model(t: f64, p: &[f64; 4]) -> (f64, [f64; 4]) {
    let (t0, s, a, b) = (p[0], p[1], p[2], p[3]);
    let z = (t - t0) / (std::f64::consts::SQRT_2 * s);
    let (erf_z, gauss_z) = erf_and_gauss(z);
    let e = 0.5 * (1.0 - erf_z);
    let g = gauss_z / (std::f64::consts::PI.sqrt() * std::f64::consts::SQRT_2 * s);
    // d/dt0 = a g ; d/ds = a g (t - t0)/s ; d/da = e ; d/db = 1
    (b + a * e, [a * g, a * g * (t - t0) / s, e, 1.0])
}

fn solve4(mut m: [[f64; 5]; 4]) -> Option<[f64; 4]> {
    for c in 0..4 {
        let piv = (c..4).max_by(|&i, &j| m[i][c].abs().total_cmp(&m[j][c].abs()))?;
        if m[piv][c].abs() < 1e-300 {
            return None;
        }
        m.swap(c, piv);
        for r in 0..4 {
            if r != c {
                let f = m[r][c] / m[c][c];
                let pivot_row = m[c];
                for (x, &p) in m[r].iter_mut().zip(&pivot_row).skip(c) {
                    *x -= f * p;
                }
            }
        }
    }
    Some([
        m[0][4] / m[0][0],
        m[1][4] / m[1][1],
        m[2][4] / m[2][2],
        m[3][4] / m[3][3],
    ])
}

/// Levenberg-Marquardt fit of a falling blurred step (see [`EdgeFit`]) to samples `(ts[i], ys[i])`,
/// starting at `position0` with blur `width0`. The position is kept within the sampled range and
/// the width within `[0.3, span / 2]`. `None` if there are fewer than 6 samples, the fit diverges,
/// or the fitted step does not fall (`high <= low`).
pub fn fit_falling_edge(ts: &[f64], ys: &[f64], position0: f64, width0: f64) -> Option<EdgeFit> {
    let n = ts.len().min(ys.len());
    if n < 6 {
        return None;
    }
    let (tmin, tmax) = ts[..n]
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &t| {
            (a.min(t), b.max(t))
        });
    let span = tmax - tmin;
    if !(span > 0.0) {
        return None;
    }
    let smax = (0.5 * span).max(0.31);
    // initial levels: means before / after the guess
    let (mut hi, mut nh, mut lo, mut nl) = (0.0, 0, 0.0, 0);
    for (&t, &y) in ts.iter().zip(ys) {
        if t < position0 {
            hi += y;
            nh += 1;
        } else {
            lo += y;
            nl += 1;
        }
    }
    if nh == 0 || nl == 0 {
        return None;
    }
    let mut p = [
        position0,
        width0.clamp(0.3, smax),
        hi / nh as f64 - lo / nl as f64,
        lo / nl as f64,
    ];
    // The model and its Jacobian at the current parameters, kept from the cost evaluation that
    // accepted them (the next step's normal equations need exactly these values: computing
    // them once halves the erf evaluations).
    let eval = |p: &[f64; 4], out: &mut Vec<(f64, [f64; 4])>| -> f64 {
        out.clear();
        // a sequential sum from -0 (as `Iterator::sum`)
        let mut c = -0.0;
        for (&t, &y) in ts[..n].iter().zip(&ys[..n]) {
            let (f, j) = edge_model(t, p);
            c += (f - y).powi(2);
            out.push((f, j));
        }
        c
    };
    let (mut cur, mut trial) = (Vec::with_capacity(n), Vec::with_capacity(n));
    let mut c = eval(&p, &mut cur);
    let mut lambda = 1e-3;
    for _ in 0..60 {
        let mut jtj = [[0.0; 4]; 4];
        let mut jtr = [0.0; 4];
        for (&(f, j), &y) in cur.iter().zip(&ys[..n]) {
            let r = y - f;
            for a in 0..4 {
                jtr[a] += j[a] * r;
                // the upper triangle (j[a] j[b] and j[b] j[a] are the same products)
                for b in a..4 {
                    jtj[a][b] += j[a] * j[b];
                }
            }
        }
        let upper = jtj;
        for (a, row) in jtj.iter_mut().enumerate() {
            for (b, x) in row.iter_mut().enumerate().take(a) {
                *x = upper[b][a];
            }
        }
        let mut improved = false;
        for _ in 0..10 {
            let mut m = [[0.0; 5]; 4];
            for a in 0..4 {
                for b in 0..4 {
                    m[a][b] = jtj[a][b];
                }
                m[a][a] += lambda * jtj[a][a].max(1e-12);
                m[a][4] = jtr[a];
            }
            let Some(d) = solve4(m) else { break };
            let q = [
                (p[0] + d[0]).clamp(tmin, tmax),
                (p[1] + d[1]).clamp(0.3, smax),
                p[2] + d[2],
                p[3] + d[3],
            ];
            let cq = eval(&q, &mut trial);
            if cq.is_finite() && cq < c {
                std::mem::swap(&mut cur, &mut trial);
                let rel = (c - cq) / c.max(1e-300);
                // converged once the cost stalls or the edge moves by less than 1e-4 px
                let moved = (q[0] - p[0]).abs() > 1e-4 || (q[1] - p[1]).abs() > 1e-4;
                p = q;
                c = cq;
                lambda = (lambda * 0.3).max(1e-9);
                improved = rel > 1e-6 && moved;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    if !(p[2] > 0.0) || !p.iter().all(|x| x.is_finite()) {
        return None;
    }
    Some(EdgeFit {
        position: p[0],
        width: p[1],
        high: p[3] + p[2],
        low: p[3],
        rms: (c / n as f64).sqrt(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn erf_matches_reference_values() {
        for &(x, want) in &[
            (0.0, 0.0),
            (0.5, 0.520_499_877_8),
            (1.0, 0.842_700_792_9),
            (2.0, 0.995_322_265),
            (-1.5, -0.966_105_146_5),
        ] {
            assert!((erf(x) - want).abs() < 3e-7, "{x}");
        }
    }

    #[test]
    fn parabolic_peak_recovers_vertex() {
        let f = |x: f64| 5.0 - 2.0 * (x - 0.3).powi(2);
        assert!((parabolic_peak(f(-1.0), f(0.0), f(1.0)) - 0.3).abs() < 1e-12);
        assert_eq!(parabolic_peak(1.0, 0.0, 1.0), 0.0);
    }

    #[test]
    fn tls_fits_steep_and_flat_lines_and_distance_sign() {
        let pts: Vec<(f64, f64)> = (0..20).map(|i| (i as f64, 3.0 + 0.2 * i as f64)).collect();
        let l = fit_line_tls(&pts, &[1.0; 20]).expect("fit").toward_positive_u();
        assert!((l.dir.1 / l.dir.0 - 0.2).abs() < 1e-9);
        assert!((l.v_at(10.0).expect("v") - 5.0).abs() < 1e-9);
        assert!(l.distance((10.0, 6.0)) > 0.0); // below the line (v grows downward) is +
        let vert: Vec<(f64, f64)> = (0..10).map(|i| (4.0, i as f64)).collect();
        let lv = fit_line_tls(&vert, &[1.0; 10]).expect("fit");
        assert!(lv.dir.0.abs() < 1e-9 && lv.v_at(4.0).is_none());
        assert!(fit_line_tls(&pts[..1], &[1.0]).is_none());
    }

    #[test]
    fn robust_fits_ignore_outliers() {
        let mut pts: Vec<(f64, f64)> = (0..100)
            .map(|i| {
                (
                    i as f64,
                    50.0 - 0.1 * i as f64 + 0.05 * ((i * 7 % 5) as f64 - 2.0),
                )
            })
            .collect();
        for i in 0..25 {
            pts.push((i as f64 * 4.0, 80.0 + (i % 3) as f64));
        }
        let w = vec![1.0; pts.len()];
        for fit in [
            fit_line_robust(
                &pts,
                &w,
                Some(Line2 {
                    point: (0.0, 50.5),
                    dir: (1.0, 0.0),
                }),
                3.0,
                10,
            ),
            ransac_line(&pts, &w, 1.0, 200, 7),
        ] {
            let f = fit.expect("fit");
            let l = f.line.toward_positive_u();
            assert!((l.dir.1 / l.dir.0 + 0.1).abs() < 2e-3, "{l:?}");
            assert!((l.v_at(50.0).expect("v") - 45.0).abs() < 0.05);
            assert!(f.inliers >= 100 && f.inliers < 110);
            assert!(f.rms_px < 0.1);
        }
    }

    #[test]
    fn edge_fit_recovers_position_width_levels() {
        for &(pos, width) in &[(20.3, 1.5), (17.77, 3.0), (25.0, 0.6)] {
            let ts: Vec<f64> = (0..45).map(|i| i as f64).collect();
            let ys: Vec<f64> = ts
                .iter()
                .map(|&t| 10.0 + 90.0 * 0.5 * (1.0 - erf((t - pos) / (std::f64::consts::SQRT_2 * width))))
                .collect();
            let f = fit_falling_edge(&ts, &ys, 22.0, 2.0).expect("fit");
            assert!((f.position - pos).abs() < 1e-3, "{f:?}");
            assert!((f.width - width).abs() < 1e-2, "{f:?}");
            assert!((f.high - 100.0).abs() < 0.05 && (f.low - 10.0).abs() < 0.05);
        }
        // rising profile: not a falling edge
        let ts: Vec<f64> = (0..30).map(|i| i as f64).collect();
        let ys: Vec<f64> = ts.iter().map(|&t| if t < 15.0 { 0.0 } else { 50.0 }).collect();
        assert!(fit_falling_edge(&ts, &ys, 15.0, 1.0).is_none());
        assert!(fit_falling_edge(&ts[..4], &ys[..4], 1.0, 1.0).is_none());
    }
}
