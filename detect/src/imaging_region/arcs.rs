//! A fan's arcs: along rays from a known apex (the first and last data along each ray, the
//! radius most rays agree on), or as circles through the boundary points when no apex is known
//! yet (RANSAC over triples), and a free-centre circle fit.

use super::edges::Draw;
use super::mask::DataMask;
use super::refine::solve;
use super::{Rect, RegionOptions};

/// The points of an arc about the apex, one per ray that hit it.
#[derive(Debug, Clone, Default)]
pub(super) struct ArcPoints {
    /// Boundary points, pixels.
    pub points: Vec<(f64, f64)>,
    /// Mean distance of the points from the apex, pixels.
    pub radius: f64,
    /// Angle spanned by the rays, degrees.
    pub span_deg: f64,
}

/// The inner and outer arcs found along rays from an apex.
#[derive(Debug, Clone, Default)]
pub(super) struct RayArcs {
    pub inner: Option<ArcPoints>,
    pub outer: Option<ArcPoints>,
}

/// The radii `r0..r1` (pixels, `r0 >= 0`) over which the ray from `a` along the unit `d` stays
/// within the pixels of `view` (a little inside its border, so that rounding stays in it).
fn ray_in_view(a: (f64, f64), d: (f64, f64), view: &Rect) -> Option<(f64, f64)> {
    let (mut lo, mut hi) = (0.0f64, f64::INFINITY);
    for (p, dp, first, last) in [(a.0, d.0, view.x0, view.x1), (a.1, d.1, view.y0, view.y1)] {
        let (min, max) = (first - 0.49, last + 0.49);
        if dp.abs() < 1e-12 {
            if p < min || p > max {
                return None;
            }
        } else {
            let (t1, t2) = ((min - p) / dp, (max - p) / dp);
            lo = lo.max(t1.min(t2));
            hi = hi.min(t1.max(t2));
        }
    }
    (hi - lo >= 1.0).then_some((lo, hi))
}

/// The arcs of the fan about `apex` over the angles `span` (radians about `+v`, a degree kept
/// off each edge): along a ray every `ray_step_deg`, the first data (inner arc) unless the ray
/// enters the viewport `view` in the data, and the last data (outer arc) unless it leaves the
/// viewport in the data; each arc is the radius with the most rays within `inlier_px`, seen when at least
/// `min_points` rays agree (the inner arc only beyond 2 pixels from the apex).
pub(super) fn ray_arcs(
    m: &DataMask,
    apex: (f64, f64),
    span: (f64, f64),
    view: &Rect,
    opts: &RegionOptions,
) -> RayArcs {
    let step = opts.ray_step_deg.max(0.01).to_radians();
    let margin = 1.0f64.to_radians();
    let (t0, t1) = (span.0 + margin, span.1 - margin);
    if !(t1 > t0) {
        return RayArcs::default();
    }
    let rays = (((t1 - t0) / step).floor() as usize + 1).min(20_000);
    let border = opts.border_px + 0.5;
    let (mut inner, mut outer) = (Vec::new(), Vec::new());
    for k in 0..rays {
        let t = t0 + k as f64 * step;
        let d = (t.sin(), t.cos());
        let Some((r0, r1)) = ray_in_view(apex, d, view) else {
            continue;
        };
        let samples = ((r1 - r0) / 0.5).floor() as usize + 1;
        let r_at = |s: usize| r0 + 0.5 * s as f64;
        let hit = |s: usize| {
            let r = r_at(s);
            m.get(
                (apex.0 + r * d.0).round() as isize,
                (apex.1 + r * d.1).round() as isize,
            )
        };
        let Some(first) = (0..samples).find(|&s| hit(s)) else {
            continue;
        };
        if r_at(first) - r0 >= border && first > 0 {
            inner.push((t, r_at(first) - 0.25));
        }
        if let Some(last) = (first..samples).rev().find(|&s| hit(s)) {
            if r1 - r_at(last) >= border {
                outer.push((t, r_at(last) + 0.25));
            }
        }
    }
    // (an arc is a supporting circle: (nearly) no ray has data inside the inner arc or beyond the
    // outer one)
    let allowed = |n: usize| (opts.max_arc_beyond_fraction * n as f64) as usize + 2;
    let arc = |samples: &[(f64, f64)], min_r: f64, beyond: &dyn Fn(f64, f64) -> bool| {
        let (radius, on) = radius_mode(samples, opts.inlier_px, opts.min_points)?;
        let out = samples.iter().filter(|s| beyond(s.1, radius)).count();
        (radius > min_r && out <= allowed(samples.len())).then(|| ArcPoints {
            points: on
                .iter()
                .map(|&(t, r)| (apex.0 + r * t.sin(), apex.1 + r * t.cos()))
                .collect(),
            radius,
            span_deg: span_deg(on.iter().map(|x| x.0)),
        })
    };
    let tol = opts.inlier_px;
    RayArcs {
        inner: arc(&inner, 2.0, &|r, r0| r < r0 - tol),
        outer: arc(&outer, 0.0, &|r, r0| r > r0 + tol),
    }
}

/// The span of `angles` (radians), degrees (0 for none).
fn span_deg(angles: impl Iterator<Item = f64>) -> f64 {
    let (lo, hi) = angles.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), t| {
        (a.min(t), b.max(t))
    });
    (hi - lo).max(0.0).to_degrees()
}

/// The radius most `(angle, radius)` samples agree on within `tol` (the mean of the largest
/// group within a window of `2 tol`) and the samples of that group; `None` with fewer than
/// `min_count` in it.
fn radius_mode(samples: &[(f64, f64)], tol: f64, min_count: usize) -> Option<(f64, Vec<(f64, f64)>)> {
    let mut s = samples.to_vec();
    s.sort_by(|a, b| a.1.total_cmp(&b.1));
    let (mut best, mut j) = ((0usize, 0usize), 0usize);
    for i in 0..s.len() {
        while s[i].1 - s[j].1 > 2.0 * tol {
            j += 1;
        }
        if i + 1 - j > best.1 - best.0 {
            best = (j, i + 1);
        }
    }
    if best.1 - best.0 < min_count.max(1) {
        return None;
    }
    let mean = s[best.0..best.1].iter().map(|x| x.1).sum::<f64>() / (best.1 - best.0) as f64;
    let on: Vec<(f64, f64)> = s.into_iter().filter(|x| (x.1 - mean).abs() <= tol).collect();
    let radius = on.iter().map(|x| x.1).sum::<f64>() / on.len().max(1) as f64;
    (on.len() >= min_count.max(1)).then_some((radius, on))
}

/// Least-squares circle (geometric distances, Gauss-Newton) through `points`, starting from the
/// centre `init`: `(centre, radius)`, pixels; `None` when it does not converge to a finite circle.
pub(super) fn fit_circle(points: &[(f64, f64)], init: (f64, f64)) -> Option<((f64, f64), f64)> {
    if points.len() < 3 {
        return None;
    }
    let mean_r = |c: (f64, f64)| {
        points.iter().map(|p| (p.0 - c.0).hypot(p.1 - c.1)).sum::<f64>() / points.len() as f64
    };
    let mut x = [init.0, init.1, mean_r(init)];
    for _ in 0..50 {
        let mut ata = [[0.0; 3]; 3];
        let mut atb = [0.0; 3];
        for p in points {
            let (du, dv) = (p.0 - x[0], p.1 - x[1]);
            let rho = du.hypot(dv).max(1e-9);
            let j = [-du / rho, -dv / rho, -1.0];
            let r = rho - x[2];
            for a in 0..3 {
                atb[a] -= j[a] * r;
                for b in 0..3 {
                    ata[a][b] += j[a] * j[b];
                }
            }
        }
        let step = solve(ata, atb)?;
        for k in 0..3 {
            x[k] += step[k];
        }
        if step.iter().all(|s| s.abs() < 1e-9) {
            break;
        }
    }
    x.iter().all(|v| v.is_finite()).then_some(((x[0], x[1]), x[2]))
}

/// A circle found among boundary points.
#[derive(Debug, Clone)]
pub(super) struct CircleArc {
    /// Centre, pixels.
    pub centre: (f64, f64),
}

/// The circle through three points, `(centre, radius)`; `None` when they are (nearly) collinear.
fn circle_through(a: (f64, f64), b: (f64, f64), c: (f64, f64)) -> Option<((f64, f64), f64)> {
    let d = 2.0 * (a.0 * (b.1 - c.1) + b.0 * (c.1 - a.1) + c.0 * (a.1 - b.1));
    if d.abs() < 1e-9 {
        return None;
    }
    let (a2, b2, c2) = (
        a.0 * a.0 + a.1 * a.1,
        b.0 * b.0 + b.1 * b.1,
        c.0 * c.0 + c.1 * c.1,
    );
    let u = (a2 * (b.1 - c.1) + b2 * (c.1 - a.1) + c2 * (a.1 - b.1)) / d;
    let v = (a2 * (c.0 - b.0) + b2 * (a.0 - c.0) + c2 * (b.0 - a.0)) / d;
    Some(((u, v), (a.0 - u).hypot(a.1 - v)))
}

/// An arc among `cands` (column ends of the mask) about a centre above it: RANSAC over triples
/// of points, radius 10 pixels to `max_r`, scored by the points within `inlier_px`, refined by
/// [`fit_circle`]; it must hold `min_points` points spanning at least 20 degrees.
pub(super) fn find_arc(
    cands: &[(f64, f64)],
    opts: &RegionOptions,
    max_r: f64,
    seed: u64,
) -> Option<CircleArc> {
    let n = cands.len();
    if n < 3 {
        return None;
    }
    let on = |c: (f64, f64), r: f64| -> Vec<(f64, f64)> {
        cands
            .iter()
            .copied()
            .filter(|p| ((p.0 - c.0).hypot(p.1 - c.1) - r).abs() < opts.inlier_px)
            .collect()
    };
    let mut draw = Draw(seed | 1);
    let mut best: Option<(usize, (f64, f64), f64)> = None;
    for _ in 0..opts.ransac_iterations {
        let i = draw.below(n);
        let k = 5 + draw.below(80);
        let (a, b, c) = (cands[i], cands[(i + k).min(n - 1)], cands[(i + 2 * k).min(n - 1)]);
        let Some((centre, r)) = circle_through(a, b, c) else {
            continue;
        };
        let above = centre.1 < a.1.min(b.1).min(c.1);
        if !(above && (10.0..=max_r).contains(&r)) {
            continue;
        }
        let count = on(centre, r).len();
        if best.is_none_or(|(s, _, _)| count > s) {
            best = Some((count, centre, r));
        }
    }
    let (_, mut centre, mut r) = best?;
    let mut points = on(centre, r);
    for _ in 0..3 {
        let Some((c, rr)) = fit_circle(&points, centre) else {
            break;
        };
        (centre, r) = (c, rr);
        points = on(centre, r);
    }
    let span = span_deg(points.iter().map(|p| (p.0 - centre.0).atan2(p.1 - centre.1)));
    let ok = points.len() >= opts.min_points && span >= 20.0 && (10.0..=max_r).contains(&r);
    ok.then_some(CircleArc { centre })
}
