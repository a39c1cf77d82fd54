//! The data mask of a plane's frames: the background level, the pixels above it, closed, without
//! small or static connected parts (screen text and graphics), and the mask's extents per row and
//! column.

use super::RegionOptions;

/// Per-pixel maximum and minimum over a plane's frames (row-major).
pub(super) struct FrameStats<'a> {
    pub w: usize,
    pub h: usize,
    pub max: &'a [u8],
    pub min: &'a [u8],
    pub frames: usize,
}

/// A binary mask over the frame (row-major).
#[derive(Debug, Clone)]
pub(super) struct DataMask {
    pub w: usize,
    pub h: usize,
    pub bits: Vec<bool>,
}

impl DataMask {
    /// Pixels set.
    pub fn count(&self) -> usize {
        self.bits.iter().filter(|&&b| b).count()
    }

    /// The pixel at `(u, v)`; `false` outside the frame.
    #[inline]
    pub fn get(&self, u: isize, v: isize) -> bool {
        u >= 0
            && v >= 0
            && (u as usize) < self.w
            && (v as usize) < self.h
            && self.bits[v as usize * self.w + u as usize]
    }
}

/// The outside's gray level: the most common level (at most `max_background_level`) of the flat
/// pixels (their level spans at most `flat_levels` over the frames and their 3 x 3 neighbourhood);
/// `None` when fewer than `min_margin_fraction` of the frame's pixels are flat at that level.
pub(super) fn background_level(s: &FrameStats<'_>, opts: &RegionOptions) -> Option<u8> {
    let (w, h) = (s.w, s.h);
    // 3 x 3 max and min of the per-pixel maximum (clamped at the borders): rows, then columns
    let (mut rmax, mut rmin) = (vec![0u8; w * h], vec![0u8; w * h]);
    for v in 0..h {
        let row = &s.max[v * w..(v + 1) * w];
        for u in 0..w {
            let win = &row[u.saturating_sub(1)..(u + 2).min(w)];
            rmax[v * w + u] = win.iter().copied().max().unwrap_or(0);
            rmin[v * w + u] = win.iter().copied().min().unwrap_or(0);
        }
    }
    let mut hist = [0usize; 256];
    for v in 0..h {
        for u in 0..w {
            let (mut hi, mut lo) = (0u8, u8::MAX);
            for vv in v.saturating_sub(1)..(v + 2).min(h) {
                hi = hi.max(rmax[vv * w + u]);
                lo = lo.min(rmin[vv * w + u]);
            }
            let i = v * w + u;
            let still = s.frames < 2 || s.max[i] - s.min[i] <= opts.flat_levels;
            if hi - lo <= opts.flat_levels && still {
                hist[usize::from(s.max[i])] += 1;
            }
        }
    }
    let (level, count) = hist
        .iter()
        .enumerate()
        .take(usize::from(opts.max_background_level) + 1)
        .max_by_key(|&(level, &n)| (n, std::cmp::Reverse(level)))?;
    let enough = *count as f64 >= opts.min_margin_fraction * (w * h) as f64 && *count > 0;
    enough.then_some(u8::try_from(level).unwrap_or(0))
}

/// The data mask: pixels whose maximum exceeds the background by more than `data_levels`,
/// closed (`close_radius_px`), keeping the 8-connected parts of at least `min_part_fraction` of
/// the largest that are not static screen graphics (see [`RegionOptions::static_fraction`]; the
/// largest part is the image's, never graphics).
pub(super) fn data_mask(s: &FrameStats<'_>, bg: u8, opts: &RegionOptions) -> DataMask {
    let (w, h) = (s.w, s.h);
    let thr = f64::from(bg) + opts.data_levels;
    let bright: Vec<bool> = s.max.iter().map(|&m| f64::from(m) > thr).collect();
    // screen graphics: unchanged over the frames, or (thin text jittered by a frame grabber)
    // above the background in every frame, as echoes of a moving probe are not
    let is_static = |i: usize| {
        let range = f64::from(s.max[i] - s.min[i]);
        let height = f64::from(s.max[i]) - f64::from(bg);
        range <= opts.data_levels + opts.static_fraction * height || f64::from(s.min[i]) > thr
    };
    let n_bright = bright.iter().filter(|&&b| b).count();
    let n_dynamic = (0..w * h).filter(|&i| bright[i] && !is_static(i)).count();
    let use_static =
        s.frames >= 2 && n_bright > 0 && n_dynamic as f64 >= opts.min_dynamic_fraction * n_bright as f64;
    let closed = close(&bright, w, h, opts.close_radius_px);
    let (labels, parts) = label_parts(&closed, w, h);
    // per part: pixels, bright pixels, static bright pixels
    let mut stats = vec![(0usize, 0usize, 0usize); parts];
    for i in 0..w * h {
        let Some(l) = labels[i] else { continue };
        let st = &mut stats[l];
        st.0 += 1;
        if bright[i] {
            st.1 += 1;
            if use_static && is_static(i) {
                st.2 += 1;
            }
        }
    }
    // (the largest part is the image, whatever part of it is still)
    let biggest = (0..parts).max_by_key(|&k| stats[k].0);
    let graphics = |k: usize| {
        let st = stats[k];
        use_static && Some(k) != biggest && st.2 as f64 >= opts.static_part_fraction * st.1 as f64
    };
    let largest = (0..parts)
        .filter(|&k| !graphics(k))
        .map(|k| stats[k].0)
        .max()
        .unwrap_or(0);
    let keep: Vec<bool> = (0..parts)
        .map(|k| {
            !graphics(k) && stats[k].0 as f64 >= opts.min_part_fraction * largest as f64 && stats[k].0 > 0
        })
        .collect();
    let bits: Vec<bool> = labels.iter().map(|l| l.is_some_and(|l| keep[l])).collect();
    DataMask { w, h, bits }
}

/// Morphological closing by a `(2r+1)` square: dilation (nothing outside the frame), then
/// erosion (everything outside the frame set, so parts cut by the frame keep their border).
fn close(bits: &[bool], w: usize, h: usize, r: usize) -> Vec<bool> {
    if r == 0 {
        return bits.to_vec();
    }
    let dilated = dilate(bits, w, h, r);
    let inverse: Vec<bool> = dilated.iter().map(|b| !b).collect();
    dilate(&inverse, w, h, r).iter().map(|b| !b).collect()
}

/// Dilation by a `(2r+1)` square (running counts along each row, then down the columns, row
/// by row).
fn dilate(bits: &[bool], w: usize, h: usize, r: usize) -> Vec<bool> {
    let mut rows = vec![false; w * h];
    for v in 0..h {
        let out = &mut rows[v * w..(v + 1) * w];
        any_in_window(&bits[v * w..(v + 1) * w], r, |u, b| out[u] = b);
    }
    let mut out = vec![false; w * h];
    let mut count = vec![0u32; w];
    let add = |count: &mut [u32], v: usize, up: bool| {
        for (c, &b) in count.iter_mut().zip(&rows[v * w..(v + 1) * w]) {
            if b {
                if up {
                    *c += 1;
                } else {
                    *c -= 1;
                }
            }
        }
    };
    for v in 0..r.min(h) {
        add(&mut count, v, true);
    }
    for v in 0..h {
        if v + r < h {
            add(&mut count, v + r, true);
        }
        if v > r {
            add(&mut count, v - r - 1, false);
        }
        for (o, &c) in out[v * w..(v + 1) * w].iter_mut().zip(&count) {
            *o = c > 0;
        }
    }
    out
}

/// Calls `set(i, any of line[i-r..=i+r])` for every `i` (cut at the ends).
fn any_in_window(line: &[bool], r: usize, mut set: impl FnMut(usize, bool)) {
    let n = line.len();
    let mut count = line[..r.min(n)].iter().filter(|&&b| b).count();
    for i in 0..n {
        if i + r < n && line[i + r] {
            count += 1;
        }
        if i > r && line[i - r - 1] {
            count -= 1;
        }
        set(i, count > 0);
    }
}

/// 8-connected parts of the mask: each pixel's part (`None` off the mask) and the number of parts.
fn label_parts(bits: &[bool], w: usize, h: usize) -> (Vec<Option<usize>>, usize) {
    let mut labels: Vec<Option<usize>> = vec![None; w * h];
    let mut parts = 0;
    let mut stack = Vec::new();
    for start in 0..w * h {
        if !bits[start] || labels[start].is_some() {
            continue;
        }
        labels[start] = Some(parts);
        stack.push(start);
        while let Some(i) = stack.pop() {
            let (u, v) = (i % w, i / w);
            for vv in v.saturating_sub(1)..(v + 2).min(h) {
                for uu in u.saturating_sub(1)..(u + 2).min(w) {
                    let j = vv * w + uu;
                    if bits[j] && labels[j].is_none() {
                        labels[j] = Some(parts);
                        stack.push(j);
                    }
                }
            }
        }
        parts += 1;
    }
    (labels, parts)
}

/// Where a row's (column's) run of data begins or ends.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Extent {
    /// No data in that row (column).
    Empty,
    /// The data reach the frame's border (within `border_px`): the region is cut there.
    Cut,
    /// The boundary between the last pixel outside and the first inside, pixels (along the row:
    /// a column coordinate; along a column: a row coordinate).
    At(f64),
}

/// The data mask's extents: per row its left and right end, per column its top and bottom end.
#[derive(Debug, Clone)]
pub(super) struct Extents {
    /// Frame width, pixels.
    pub w: usize,
    /// Frame height, pixels.
    pub h: usize,
    pub left: Vec<Extent>,
    pub right: Vec<Extent>,
    pub top: Vec<Extent>,
    pub bottom: Vec<Extent>,
}

/// The extents of `m`; ends within `border_px` of the frame's border are [`Extent::Cut`].
pub(super) fn extents(m: &DataMask, border_px: f64) -> Extents {
    let (w, h) = (m.w, m.h);
    let ends = |n: usize, at: &dyn Fn(usize) -> bool| -> (Extent, Extent) {
        let first = (0..n).find(|&i| at(i));
        let last = (0..n).rev().find(|&i| at(i));
        let lo = match first {
            None => Extent::Empty,
            Some(i) if (i as f64) < border_px => Extent::Cut,
            Some(i) => Extent::At(i as f64 - 0.5),
        };
        let hi = match last {
            None => Extent::Empty,
            Some(i) if ((n - 1 - i) as f64) < border_px => Extent::Cut,
            Some(i) => Extent::At(i as f64 + 0.5),
        };
        (lo, hi)
    };
    let (mut left, mut right) = (Vec::with_capacity(h), Vec::with_capacity(h));
    for v in 0..h {
        let (a, b) = ends(w, &|u| m.bits[v * w + u]);
        left.push(a);
        right.push(b);
    }
    let (mut top, mut bottom) = (Vec::with_capacity(w), Vec::with_capacity(w));
    for u in 0..w {
        let (a, b) = ends(h, &|v| m.bits[v * w + u]);
        top.push(a);
        bottom.push(b);
    }
    Extents {
        w,
        h,
        left,
        right,
        top,
        bottom,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn closing_fills_holes_and_keeps_parts_cut_by_the_frame() {
        let (w, h) = (12, 8);
        // a block from column 0 to 7 with a one-pixel hole
        let mut bits = vec![false; w * h];
        for v in 0..h {
            for u in 0..8 {
                bits[v * w + u] = !(u == 4 && v == 3);
            }
        }
        let c = close(&bits, w, h, 1);
        assert!(c[3 * w + 4], "the hole is filled");
        assert!(
            c[0] && c[(h - 1) * w],
            "the part keeps its pixels on the frame's border"
        );
        assert!(!c[3 * w + 9], "nothing grows beyond the block's edge");
        assert_eq!(c.iter().filter(|&&b| b).count(), 8 * h);
    }

    #[test]
    fn parts_are_8_connected() {
        let (w, h) = (5, 3);
        let mut bits = vec![false; w * h];
        bits[0] = true;
        bits[w + 1] = true; // diagonal neighbour: same part
        bits[4] = true; // apart
        let (labels, n) = label_parts(&bits, w, h);
        assert_eq!(n, 2);
        assert_eq!(labels[0], labels[w + 1]);
        assert_ne!(labels[0], labels[4]);
    }
}
