//! A rectangle of data (a linear array's image within margins, or the data's bounding box), and
//! the display viewport: straight vertical or horizontal ends of the data inside the frame.

use super::fit::{outside_fraction, rms};
use super::mask::{DataMask, Extent, Extents};
use super::{EdgeFit, Rect, RegionFit, RegionOptions};

/// A straight end of the data inside the frame (a display viewport cutting the image): the
/// longest run of consecutive rows (columns, for `ext` of columns) whose start (`low`) or end
/// lies on one pixel boundary, at least `min_edge_length_px` long, with (nearly) no data beyond
/// it; its boundary coordinate, pixels.
fn viewport_end(ext: &[Extent], low: bool, opts: &RegionOptions) -> Option<f64> {
    let mut best: Option<(usize, f64)> = None;
    let mut run: Option<(f64, usize)> = None;
    for e in ext {
        run = match (e, run) {
            (Extent::At(x), Some((x0, k))) if (x - x0).abs() < 0.5 => Some((x0, k + 1)),
            (Extent::At(x), _) => Some((*x, 1)),
            _ => None,
        };
        if let Some((x0, k)) = run {
            if best.is_none_or(|(b, _)| k > b) {
                best = Some((k, x0));
            }
        }
    }
    let (k, x) = best?;
    if (k as f64) < opts.min_edge_length_px {
        return None;
    }
    let beyond = ext
        .iter()
        .filter(|e| match e {
            Extent::At(y) => (if low { x - y } else { y - x }) > opts.inlier_px,
            Extent::Cut => true,
            Extent::Empty => false,
        })
        .count();
    (beyond <= (opts.max_beyond_fraction * ext.len() as f64) as usize + 2).then_some(x)
}

/// The viewport the data are shown in: the frame, narrowed to the straight ends of the data
/// inside it ([`viewport_end`]); first and last pixel centres inside.
pub(super) fn viewport(ext: &Extents, opts: &RegionOptions) -> Rect {
    let (w, h) = (ext.w as f64, ext.h as f64);
    Rect {
        x0: viewport_end(&ext.left, true, opts).map_or(0.0, |x| x + 0.5),
        x1: viewport_end(&ext.right, false, opts).map_or(w - 1.0, |x| x - 0.5),
        y0: viewport_end(&ext.top, true, opts).map_or(0.0, |y| y + 0.5),
        y1: viewport_end(&ext.bottom, false, opts).map_or(h - 1.0, |y| y - 0.5),
    }
}

/// One side of a rectangle from its rows' (columns') extents: `(first inside, straight side
/// seen)`. Cut by the frame: the frame's first (last) pixel. Straight: most extents on one line.
/// Else the extents' extreme (0.5 % quantile) as a bounding box.
fn rect_side(ext: &[Extent], low: bool, last_px: f64, opts: &RegionOptions) -> (f64, Option<EdgeFit>) {
    let vals: Vec<f64> = ext
        .iter()
        .filter_map(|e| match e {
            Extent::At(x) => Some(*x),
            _ => None,
        })
        .collect();
    let cut = ext.iter().filter(|e| matches!(e, Extent::Cut)).count();
    let used = vals.len() + cut;
    let frame_end = if low { 0.0 } else { last_px };
    if vals.is_empty() || cut as f64 >= 0.5 * used as f64 {
        return (frame_end, None);
    }
    // the boundary is half a pixel outside the first (last) pixel inside
    let inside = |x: f64| if low { x + 0.5 } else { x - 0.5 };
    let mut sorted = vals.clone();
    sorted.sort_by(f64::total_cmp);
    let median = sorted[sorted.len() / 2];
    let on: Vec<f64> = vals
        .iter()
        .copied()
        .filter(|x| (x - median).abs() <= opts.inlier_px)
        .collect();
    if on.len() as f64 >= opts.min_side_fraction * used as f64 && on.len() as f64 >= opts.min_edge_length_px {
        let mean = on.iter().sum::<f64>() / on.len() as f64;
        let fit = EdgeFit {
            points: on.len(),
            length_px: on.len() as f64,
            rms_px: rms(on.iter().map(|x| x - mean)),
        };
        return (inside(mean).round(), Some(fit));
    }
    let k = ((sorted.len() - 1) as f64 * 0.005).round() as usize;
    let x = if low {
        sorted[k]
    } else {
        sorted[sorted.len() - 1 - k]
    };
    (inside(x), None)
}

/// The rectangle of the data: straight sides where most rows (columns) end on one line, else the
/// data's bounding box; the note says which sides are straight.
pub(super) fn fit_rect(m: &DataMask, ext: &Extents, opts: &RegionOptions) -> (Rect, RegionFit) {
    let (wl, hl) = ((m.w - 1) as f64, (m.h - 1) as f64);
    let (x0, left) = rect_side(&ext.left, true, wl, opts);
    let (x1, right) = rect_side(&ext.right, false, wl, opts);
    // top and bottom over the columns between the sides
    let cols = |e: &[Extent]| -> Vec<Extent> {
        e.iter()
            .enumerate()
            .filter(|(u, _)| (*u as f64) >= x0 && (*u as f64) <= x1)
            .map(|(_, x)| *x)
            .collect()
    };
    let (y0, top) = rect_side(&cols(&ext.top), true, hl, opts);
    let (y1, bottom) = rect_side(&cols(&ext.bottom), false, hl, opts);
    let rect = Rect { x0, y0, x1, y1 };
    let outside = outside_fraction(m, opts.inlier_px, |u, v| rect.distance_inside_px(u, v));
    let straight: Vec<&str> = [
        ("left", &left),
        ("right", &right),
        ("top", &top),
        ("bottom", &bottom),
    ]
    .iter()
    .filter(|(_, s)| s.is_some())
    .map(|(n, _)| *n)
    .collect();
    let note = if straight.is_empty() {
        "the data's bounding box".to_string()
    } else {
        format!("a rectangle, straight {}", straight.join(", "))
    };
    let fit = RegionFit {
        outside_fraction: outside,
        left_edge: left,
        right_edge: right,
        note,
        ..RegionFit::default()
    };
    (rect, fit)
}
