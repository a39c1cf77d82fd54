//! Shapes fitted to the data mask's boundary: a fan (two straight edges meeting at the apex, arcs
//! about it), else a rectangle, else the whole frame.

use super::arcs::{find_arc, fit_circle, ray_arcs, RayArcs};
use super::edges::{find_edge, intersect, EdgeSegment};
use super::mask::{extents, DataMask, Extent, Extents};
use super::rect::{fit_rect, viewport};
use super::refine::{refine_fan, FanParams, FanPoints};
use super::{ArcFit, EdgeFit, Fan, Rect, RegionFit, RegionOptions, RegionShape};

/// The boundary points of the mask's extents that are not cut by the frame, pixels.
struct Boundary {
    /// Row starts (the region lies to their right).
    left: Vec<(f64, f64)>,
    /// Row ends.
    right: Vec<(f64, f64)>,
    /// Column starts (the region lies below).
    top: Vec<(f64, f64)>,
    /// Column ends.
    bottom: Vec<(f64, f64)>,
    /// The first and last data pixel (centre) of every row and column, cut by the frame or not.
    all: Vec<(f64, f64)>,
}

impl Boundary {
    fn of(ext: &Extents) -> Self {
        let rows = |e: &[Extent]| -> Vec<(f64, f64)> {
            e.iter()
                .enumerate()
                .filter_map(|(v, x)| match x {
                    Extent::At(u) => Some((*u, v as f64)),
                    _ => None,
                })
                .collect()
        };
        let cols = |e: &[Extent]| -> Vec<(f64, f64)> {
            e.iter()
                .enumerate()
                .filter_map(|(u, x)| match x {
                    Extent::At(v) => Some((u as f64, *v)),
                    _ => None,
                })
                .collect()
        };
        let mut all = Vec::new();
        for (v, (l, r)) in ext.left.iter().zip(&ext.right).enumerate() {
            all.extend(pixel(*l, ext.w, true).map(|u| (u, v as f64)));
            all.extend(pixel(*r, ext.w, false).map(|u| (u, v as f64)));
        }
        for (u, (t, b)) in ext.top.iter().zip(&ext.bottom).enumerate() {
            all.extend(pixel(*t, ext.h, true).map(|v| (u as f64, v)));
            all.extend(pixel(*b, ext.h, false).map(|v| (u as f64, v)));
        }
        Boundary {
            left: rows(&ext.left),
            right: rows(&ext.right),
            top: cols(&ext.top),
            bottom: cols(&ext.bottom),
            all,
        }
    }

    /// Without the points on the viewport's straight ends (they are no edge of a fan).
    fn inside_view(mut self, view: &Rect) -> Self {
        let off = |x: f64, end: f64| (x - end).abs() >= 0.75;
        self.left.retain(|p| off(p.0, view.x0 - 0.5));
        self.right.retain(|p| off(p.0, view.x1 + 0.5));
        self.top.retain(|p| off(p.1, view.y0 - 0.5));
        self.bottom.retain(|p| off(p.1, view.y1 + 0.5));
        self
    }
}

/// The pixel centre of a start (`low`) or end extent along a line of `n` pixels; `None` for an
/// empty line.
fn pixel(e: Extent, n: usize, low: bool) -> Option<f64> {
    match e {
        Extent::Empty => None,
        Extent::At(x) => Some(if low { x + 0.5 } else { x - 0.5 }),
        Extent::Cut => Some(if low { 0.0 } else { n as f64 - 1.0 }),
    }
}

/// What [`fit_shape`] found.
pub(super) struct Fitted {
    pub shape: RegionShape,
    /// The display viewport cutting a fan inside the frame, if any.
    pub viewport: Option<Rect>,
    pub fit: RegionFit,
}

/// The fan, rectangle or whole frame that fits the data mask `m`, with its residuals (the
/// background level and data fraction are the caller's).
pub(super) fn fit_shape(m: &DataMask, opts: &RegionOptions) -> Fitted {
    let ext = extents(m, opts.border_px);
    let view = viewport(&ext, opts);
    let b = Boundary::of(&ext);
    let why_not_fan = match fit_fan(m, b, &view, opts) {
        Ok((fan, fit)) => {
            let frame = Rect {
                x0: 0.0,
                y0: 0.0,
                x1: (m.w - 1) as f64,
                y1: (m.h - 1) as f64,
            };
            return Fitted {
                shape: RegionShape::Fan(fan),
                viewport: (view != frame).then_some(view),
                fit,
            };
        }
        Err(why) => why,
    };
    let (rect, mut fit) = fit_rect(m, &ext, opts);
    let border = opts.border_px + 0.5;
    let (w, h) = (m.w as f64, m.h as f64);
    let whole =
        rect.x0 < border && rect.y0 < border && rect.x1 > w - 1.0 - border && rect.y1 > h - 1.0 - border;
    let shape = if whole {
        fit.note = format!("not a fan ({why_not_fan}); the data fill the frame");
        fit.left_edge = None;
        fit.right_edge = None;
        RegionShape::Full
    } else {
        fit.note = format!("not a fan ({why_not_fan}); {}", fit.note);
        RegionShape::Rect(rect)
    };
    Fitted {
        shape,
        viewport: None,
        fit,
    }
}

/// A fan's edges and arcs fitted to the boundary `b` of `m` within the viewport `view`, or why
/// there is none.
fn fit_fan(m: &DataMask, b: Boundary, view: &Rect, opts: &RegionOptions) -> Result<(Fan, RegionFit), String> {
    let b = b.inside_view(view);
    let left_cands: Vec<(f64, f64)> = b.left.iter().chain(&b.top).copied().collect();
    let right_cands: Vec<(f64, f64)> = b.right.iter().chain(&b.top).copied().collect();
    let left = find_edge(&left_cands, &b.all, -1.0, opts, 0x9e37_79b9_7f4a_7c15);
    let right = find_edge(&right_cands, &b.all, 1.0, opts, 0xd1b5_4a32_d192_ed03);
    let max_r = 4.0 * (m.w as f64).hypot(m.h as f64);
    // Apex candidates: where the edges meet, and the centres of arcs among the column ends
    // (with the edges, and without them in case they are not the fan's).
    let mut starts: Vec<((f64, f64), bool, bool)> = Vec::new();
    if let (Some(l), Some(r)) = (&left, &right) {
        if let Some(a) = intersect(&l.line, &r.line) {
            starts.push((a, true, true));
        }
    }
    let arcs_found = [
        find_arc(&b.top, opts, max_r, 0x2545_f491_4f6c_dd1d),
        find_arc(&b.bottom, opts, max_r, 0x6a09_e667_f3bc_c909),
    ];
    for arc in arcs_found.iter().flatten() {
        starts.push((arc.centre, left.is_some(), right.is_some()));
        if left.is_some() || right.is_some() {
            starts.push((arc.centre, false, false));
        }
    }
    if starts.is_empty() {
        let n = usize::from(left.is_some()) + usize::from(right.is_some());
        return Err(format!(
            "{n} straight edge(s) and no arc about an apex above the data"
        ));
    }
    let mut models: Vec<FanModel> = Vec::new();
    let mut why = String::new();
    for (apex0, use_left, use_right) in starts {
        let l = left.as_ref().filter(|_| use_left);
        let r = right.as_ref().filter(|_| use_right);
        match fan_from_apex(m, &b.all, view, apex0, l, r, opts) {
            Ok(model) => models.push(model),
            Err(e) => {
                if why.is_empty() {
                    why = e;
                }
            }
        }
    }
    // the best supported fan that holds the data
    models.sort_by_key(|m| std::cmp::Reverse(m.support));
    let mut best = None;
    for mut model in models {
        let fan = model.fan;
        model.outside = outside_fraction(m, opts.inlier_px, |u, v| {
            fan.distance_inside_px(u, v).min(view.distance_inside_px(u, v))
        });
        if model.outside <= opts.max_outside_fraction {
            best = Some(model);
            break;
        }
        if why.is_empty() {
            why = format!(
                "{:.1}% of the data lie outside the fan of apex ({:.1}, {:.1})",
                100.0 * model.outside,
                fan.apex_px.0,
                fan.apex_px.1
            );
        }
    }
    let FanModel {
        p,
        arcs,
        fan,
        outside,
        left,
        right,
        ..
    } = best.ok_or(why)?;
    let edge_fit = |e: &Option<EdgeSegment>, angle: Option<f64>| -> Option<EdgeFit> {
        let (e, t) = (e.as_ref()?, angle?);
        let n = (t.cos(), -t.sin());
        let rms = rms(e
            .points
            .iter()
            .map(|q| (q.0 - fan.apex_px.0) * n.0 + (q.1 - fan.apex_px.1) * n.1));
        Some(EdgeFit {
            points: e.points.len(),
            length_px: e.t_range.1 - e.t_range.0,
            rms_px: rms,
        })
    };
    let arc_fit = |a: &Option<super::arcs::ArcPoints>, r: Option<f64>| -> Option<ArcFit> {
        let (a, r) = (a.as_ref()?, r?);
        let rms = rms(a
            .points
            .iter()
            .map(|q| (q.0 - fan.apex_px.0).hypot(q.1 - fan.apex_px.1) - r));
        let centre_offset_px = (a.span_deg >= 20.0)
            .then(|| fit_circle(&a.points, fan.apex_px))
            .flatten()
            .map(|(c, _)| (c.0 - fan.apex_px.0).hypot(c.1 - fan.apex_px.1));
        Some(ArcFit {
            points: a.points.len(),
            span_deg: a.span_deg,
            rms_px: rms,
            centre_offset_px,
        })
    };
    let seen = |x: Option<f64>| if x.is_some() { "seen" } else { "not seen" };
    let fit = RegionFit {
        outside_fraction: outside,
        left_edge: edge_fit(&left, p.left),
        right_edge: edge_fit(&right, p.right),
        inner_arc: arc_fit(&arcs.inner, p.inner),
        outer_arc: arc_fit(&arcs.outer, p.outer),
        note: format!(
            "fan: left edge {}, right edge {}, inner arc {}, outer arc {}",
            seen(p.left),
            seen(p.right),
            seen(p.inner),
            seen(p.outer)
        ),
        ..RegionFit::default()
    };
    Ok((fan, fit))
}

/// A fan refined from one apex candidate.
struct FanModel {
    p: FanParams,
    arcs: RayArcs,
    fan: Fan,
    /// Fraction of the data outside it (set when verified).
    outside: f64,
    /// Boundary points within `inlier_px` of its edges and arcs.
    support: usize,
    left: Option<EdgeSegment>,
    right: Option<EdgeSegment>,
}

/// The fan refined from the apex `apex0` with the straight edges given: arcs along rays from
/// the apex, all refined together, twice (rays again from the refined apex); `Err` when its
/// edges do not meet at the apex above their stretches. Whether it holds the data is checked
/// by the caller.
fn fan_from_apex(
    m: &DataMask,
    all: &[(f64, f64)],
    view: &Rect,
    apex0: (f64, f64),
    left: Option<&EdgeSegment>,
    right: Option<&EdgeSegment>,
    opts: &RegionOptions,
) -> Result<FanModel, String> {
    let far = 20.0 * (m.w.max(m.h) as f64);
    if !(apex0.0.abs() < far && apex0.1.abs() < far) {
        return Err(format!(
            "apex ({:.0}, {:.0}) too far from the frame",
            apex0.0, apex0.1
        ));
    }
    let mut p = FanParams {
        apex: apex0,
        left: left.map(EdgeSegment::angle),
        right: right.map(EdgeSegment::angle),
        inner: None,
        outer: None,
    };
    let mut arcs = RayArcs::default();
    for _ in 0..2 {
        let span = angle_span(all, &p);
        arcs = ray_arcs(m, p.apex, span, view, opts);
        p.inner = arcs.inner.as_ref().map(|a| a.radius);
        p.outer = arcs.outer.as_ref().map(|a| a.radius);
        let pts = FanPoints {
            left: left.map_or(&[][..], |e| &e.points),
            right: right.map_or(&[][..], |e| &e.points),
            inner: arcs.inner.as_ref().map_or(&[][..], |a| &a.points),
            outer: arcs.outer.as_ref().map_or(&[][..], |a| &a.points),
        };
        p = refine_fan(&p, &pts);
    }
    for e in [left, right].into_iter().flatten() {
        // the edge's stretch lies beyond the apex along the beams
        if e.line.param(p.apex) > e.t_range.0 + opts.inlier_px {
            return Err(format!(
                "its straight edges meet at ({:.1}, {:.1}), not above both",
                p.apex.0, p.apex.1
            ));
        }
    }
    let fan = complete_fan(all, &p);
    if !(fan.outer_radius_px > fan.inner_radius_px) {
        return Err("its arcs leave no room between them".into());
    }
    let a = fan.apex_px;
    let mut support = 0;
    for (e, t) in [(left, p.left), (right, p.right)] {
        if let (Some(e), Some(t)) = (e, t) {
            let n = (t.cos(), -t.sin());
            let d = |q: &(f64, f64)| (q.0 - a.0) * n.0 + (q.1 - a.1) * n.1;
            let on = e.points.iter().filter(|q| d(q).abs() < opts.inlier_px).count();
            // a straight stretch that is no edge through the apex
            if (on as f64) < 0.8 * e.points.len() as f64 {
                return Err(format!(
                    "a straight edge does not pass through the apex ({:.1}, {:.1})",
                    a.0, a.1
                ));
            }
            support += on;
        }
    }
    for (arc, r) in [(&arcs.inner, p.inner), (&arcs.outer, p.outer)] {
        if let (Some(arc), Some(r)) = (arc, r) {
            let d = |q: &(f64, f64)| (q.0 - a.0).hypot(q.1 - a.1) - r;
            support += arc.points.iter().filter(|q| d(q).abs() < opts.inlier_px).count();
        }
    }
    if support == 0 {
        return Err(format!(
            "no edge or arc of a fan about ({:.0}, {:.0}) is seen",
            apex0.0, apex0.1
        ));
    }
    Ok(FanModel {
        p,
        arcs,
        fan,
        outside: 0.0,
        support,
        left: left.cloned(),
        right: right.cloned(),
    })
}

/// RMS of `xs` (0 for none).
pub(super) fn rms(xs: impl Iterator<Item = f64>) -> f64 {
    let (s, n) = xs.fold((0.0, 0usize), |(s, n), x| (s + x * x, n + 1));
    if n == 0 {
        0.0
    } else {
        (s / n as f64).sqrt()
    }
}

/// The angles about the apex `p.apex` the rays must cover: the edges where seen, else the data's
/// extreme angles (radians).
fn angle_span(all: &[(f64, f64)], p: &FanParams) -> (f64, f64) {
    let (lo, hi, _, _) = polar_extremes(all, p.apex);
    (p.left.unwrap_or(lo), p.right.unwrap_or(hi))
}

/// Smallest and largest angle (radians, about `+v`) and radius (pixels) about `apex` of the
/// pixels `all`: the first and last data pixel of every row and column hold the data's extremes
/// (every vertex of the data's convex hull is one, and so is the data pixel nearest to a point
/// outside the data).
fn polar_extremes(all: &[(f64, f64)], apex: (f64, f64)) -> (f64, f64, f64, f64) {
    let (mut tlo, mut thi, mut rlo, mut rhi) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, 0.0f64);
    for &(u, v) in all {
        let (du, dv) = (u - apex.0, v - apex.1);
        let t = du.atan2(dv);
        let r = du.hypot(dv);
        tlo = tlo.min(t);
        thi = thi.max(t);
        rlo = rlo.min(r);
        rhi = rhi.max(r);
    }
    (tlo, thi, rlo, rhi)
}

/// The fan of the refined parameters, what was not seen taken from the data's extremes about
/// the apex (half a pixel beyond the outermost pixel centres).
fn complete_fan(all: &[(f64, f64)], p: &FanParams) -> Fan {
    let (tlo, thi, rlo, rhi) = polar_extremes(all, p.apex);
    let margin = |r: f64| if r > 1.0 { (0.5 / r).atan() } else { 0.0 };
    let tl = p.left.unwrap_or(tlo - margin(rhi));
    let tr = p.right.unwrap_or(thi + margin(rhi));
    Fan {
        apex_px: p.apex,
        inner_radius_px: p.inner.unwrap_or((rlo - 0.5).max(0.0)),
        outer_radius_px: p.outer.unwrap_or(rhi + 0.5),
        angle_range_deg: (tl.to_degrees(), tr.to_degrees()),
    }
}

/// Fraction of the mask's pixels whose signed distance (`dist`, positive inside) is below
/// `-tolerance`, over every second pixel of every second row.
pub(super) fn outside_fraction(m: &DataMask, tolerance: f64, dist: impl Fn(f64, f64) -> f64) -> f64 {
    let (mut n, mut out) = (0usize, 0usize);
    for v in (0..m.h).step_by(2) {
        for u in (0..m.w).step_by(2) {
            if m.bits[v * m.w + u] {
                n += 1;
                if dist(u as f64, v as f64) < -tolerance {
                    out += 1;
                }
            }
        }
    }
    if n == 0 {
        0.0
    } else {
        out as f64 / n as f64
    }
}
