//! A fan's straight edges among the data mask's boundary points: supporting lines of the data
//! through the most points (RANSAC over pairs, least squares), without bow.

use super::RegionOptions;
use crate::subpixel::{fit_line_tls, Line2};

/// Deterministic xorshift64 draws for the RANSAC searches.
pub(super) struct Draw(pub u64);

impl Draw {
    /// Uniform in `0..n` (`n > 0`).
    pub fn below(&mut self, n: usize) -> usize {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 % n as u64) as usize
    }
}

/// A straight edge found among boundary points: its line (direction with `dv > 0`, away from the
/// apex), the points on its longest stretch and that stretch's ends along the line.
#[derive(Debug, Clone)]
pub(super) struct EdgeSegment {
    pub line: Line2,
    pub points: Vec<(f64, f64)>,
    pub t_range: (f64, f64),
}

impl EdgeSegment {
    /// Edge angle about `+v`, radians.
    pub fn angle(&self) -> f64 {
        self.line.dir.0.atan2(self.line.dir.1)
    }
}

/// Where two lines cross; `None` when (nearly) parallel.
pub(super) fn intersect(a: &Line2, b: &Line2) -> Option<(f64, f64)> {
    let cross = a.dir.0 * b.dir.1 - a.dir.1 * b.dir.0;
    if cross.abs() < 1e-6 {
        return None;
    }
    let (du, dv) = (b.point.0 - a.point.0, b.point.1 - a.point.1);
    let t = (du * b.dir.1 - dv * b.dir.0) / cross;
    Some(a.at(t))
}

/// The points of `cands` within `inlier_px` of `line` on its largest cluster along it (no gap
/// above `max_edge_gap_px` between neighbours), and that cluster's range along the line.
fn on_line(cands: &[(f64, f64)], line: &Line2, opts: &RegionOptions) -> (Vec<(f64, f64)>, (f64, f64)) {
    let mut on: Vec<(f64, (f64, f64))> = cands
        .iter()
        .filter(|&&p| line.distance(p).abs() < opts.inlier_px)
        .map(|&p| (line.param(p), p))
        .collect();
    on.sort_by(|a, b| a.0.total_cmp(&b.0));
    let (mut best, mut start) = ((0usize, 0usize), 0usize);
    for i in 0..on.len() {
        if i > start && on[i].0 - on[i - 1].0 > opts.max_edge_gap_px {
            start = i;
        }
        if i + 1 - start > best.1 - best.0 {
            best = (start, i + 1);
        }
    }
    let run = &on[best.0..best.1];
    match (run.first(), run.last()) {
        (Some(a), Some(b)) => (run.iter().map(|x| x.1).collect(), (a.0, b.0)),
        _ => (Vec::new(), (0.0, 0.0)),
    }
}

/// `dir` turned to point along `+v` (away from an apex above).
fn downward(dir: (f64, f64)) -> (f64, f64) {
    if dir.1 < 0.0 || (dir.1 == 0.0 && dir.0 < 0.0) {
        (-dir.0, -dir.1)
    } else {
        dir
    }
}

/// The straight fan edge among `cands` whose angle about `+v` has the sign `side` (-1: left
/// edge, going down toward `-u`; +1: right edge) within `min_edge_angle_deg ..
/// max_edge_angle_deg`: a supporting line of the data (at most `max_beyond_fraction` of the
/// points `all` beyond it, on the side away from the fan) through the most points of `cands`
/// in one cluster along it ([`on_line`]).
/// RANSAC over pairs of points (half of them near each other in `cands`' order), refined by
/// least squares; `None` without `min_points` points over `min_edge_length_px`, or when they bow
/// by more than `max_edge_sagitta_px` ([`sagitta`]: a tangent to an arc).
pub(super) fn find_edge(
    cands: &[(f64, f64)],
    all: &[(f64, f64)],
    side: f64,
    opts: &RegionOptions,
    seed: u64,
) -> Option<EdgeSegment> {
    let n = cands.len();
    if n < 2 {
        return None;
    }
    let (lo, hi) = (
        opts.min_edge_angle_deg.to_radians(),
        opts.max_edge_angle_deg.to_radians(),
    );
    let angle_ok = |d: (f64, f64)| {
        let a = side * d.0.atan2(d.1);
        a >= lo && a <= hi
    };
    // (the left of a downward direction is outside a left edge and inside a right one)
    let allowed = (opts.max_beyond_fraction * all.len() as f64) as usize + 2;
    let supports = |line: &Line2| {
        all.iter()
            .filter(|&&p| -side * line.distance(p) > opts.inlier_px)
            .take(allowed + 1)
            .count()
            <= allowed
    };
    let mut draw = Draw(seed | 1);
    let mut best: Option<(usize, Line2)> = None;
    for it in 0..opts.ransac_iterations {
        let i = draw.below(n);
        let j = if it % 2 == 0 {
            draw.below(n)
        } else {
            let k = 4 + draw.below(60);
            if draw.below(2) == 0 {
                i.saturating_sub(k)
            } else {
                (i + k).min(n - 1)
            }
        };
        let (a, b) = (cands[i], cands[j]);
        let len = (b.0 - a.0).hypot(b.1 - a.1);
        if len < 4.0 {
            continue;
        }
        let dir = downward(((b.0 - a.0) / len, (b.1 - a.1) / len));
        if !angle_ok(dir) {
            continue;
        }
        let line = Line2 { point: a, dir };
        let count = on_line(cands, &line, opts).0.len();
        if best.as_ref().is_some_and(|(s, _)| count <= *s) || !supports(&line) {
            continue;
        }
        best = Some((count, line));
    }
    let (_, mut line) = best?;
    let (mut points, mut t_range) = on_line(cands, &line, opts);
    for _ in 0..4 {
        let w = vec![1.0; points.len()];
        let Some(l) = fit_line_tls(&points, &w) else { break };
        let refined = Line2 {
            point: l.point,
            dir: downward(l.dir),
        };
        if !supports(&refined) {
            break;
        }
        line = refined;
        (points, t_range) = on_line(cands, &line, opts);
    }
    let ok = angle_ok(line.dir)
        && points.len() >= opts.min_points
        && t_range.1 - t_range.0 >= opts.min_edge_length_px
        && sagitta(&points, &line).abs() <= opts.max_edge_sagitta_px;
    ok.then_some(EdgeSegment {
        line,
        points,
        t_range,
    })
}

/// How far the points bow away from `line` over their stretch, pixels: the least-squares
/// parabola `d = a + b t + c t^2` of their distances `d` at the positions `t` along the line, its
/// `c (L/2)^2` over the stretch's length `L` (0 when it cannot be fitted). A tangent to an arc
/// bows by about `L^2 / 8R`; a straight edge not at all.
fn sagitta(points: &[(f64, f64)], line: &Line2) -> f64 {
    let td: Vec<(f64, f64)> = points
        .iter()
        .map(|&p| (line.param(p), line.distance(p)))
        .collect();
    let (lo, hi) = td.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
        (a.min(x.0), b.max(x.0))
    });
    let mid = 0.5 * (lo + hi);
    let mut ata = [[0.0; 3]; 3];
    let mut atb = [0.0; 3];
    for &(t, d) in &td {
        let x = [1.0, t - mid, (t - mid) * (t - mid)];
        for i in 0..3 {
            atb[i] += x[i] * d;
            for j in 0..3 {
                ata[i][j] += x[i] * x[j];
            }
        }
    }
    match super::refine::solve(ata, atb) {
        Some(c) => c[2] * (0.5 * (hi - lo)).powi(2),
        None => 0.0,
    }
}
