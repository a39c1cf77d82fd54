//! Summed-area table (integral image) of an 8-bit frame, for box means at single points.
//!
//! Detectors that need a local background at a few thousand points (candidate peaks, noise
//! samples) query it in O(1) each instead of box-filtering the whole frame. Sums are exact
//! integers (`u32`: up to 16.8 M pixels of 255), so every query is exact and independent of the
//! order of evaluation.

use image::GrayImage;

/// Largest frame [`integral_image`] accepts, pixels (the sums must fit in `u32`).
pub const MAX_INTEGRAL_PIXELS: usize = (u32::MAX / 255) as usize;

/// Summed-area table of an 8-bit frame: `sum(u, v)` is the sum of all pixels `(x, y)` with
/// `x < u`, `y < v`. Reusable across frames (see [`integral_image`]).
#[derive(Debug, Clone, Default)]
pub struct IntegralImage {
    width: usize,
    height: usize,
    /// `(width + 1) x (height + 1)`, row-major.
    sums: Vec<u32>,
}

impl IntegralImage {
    /// Frame width, pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Frame height, pixels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Mean gray level over the `(2 r + 1)`-pixel square centred on pixel `(u, v)`, intersected
    /// with the frame (near the borders the window holds fewer pixels; none are repeated).
    /// `None` outside the frame.
    pub fn box_mean(&self, u: usize, v: usize, r: usize) -> Option<f32> {
        if u >= self.width || v >= self.height {
            return None;
        }
        let (u0, v0) = (u.saturating_sub(r), v.saturating_sub(r));
        // (saturating: any radius, however large, is the whole frame)
        let (u1, v1) = (
            u.saturating_add(r).saturating_add(1).min(self.width),
            v.saturating_add(r).saturating_add(1).min(self.height),
        );
        let stride = self.width + 1;
        let at = |x: usize, y: usize| u64::from(self.sums[y * stride + x]);
        let total = at(u1, v1) + at(u0, v0) - at(u0, v1) - at(u1, v0);
        let n = ((u1 - u0) * (v1 - v0)) as f64;
        Some((total as f64 / n) as f32)
    }
}

/// Builds the summed-area table of `frame` into `dst` (resized). Frames larger than
/// [`MAX_INTEGRAL_PIXELS`] give an empty table (every query `None`).
pub fn integral_image(frame: &GrayImage, dst: &mut IntegralImage) {
    let (w, h) = (frame.width() as usize, frame.height() as usize);
    if w * h > MAX_INTEGRAL_PIXELS {
        *dst = IntegralImage::default();
        return;
    }
    let stride = w + 1;
    dst.width = w;
    dst.height = h;
    // every entry is written below: no clearing pass over the reused table
    dst.sums.resize(stride * (h + 1), 0);
    dst.sums[..stride].fill(0);
    let raw = frame.as_raw();
    for v in 0..h {
        let (above, rest) = dst.sums.split_at_mut((v + 1) * stride);
        let above = &above[v * stride..];
        let row = &mut rest[..stride];
        row[0] = 0;
        // this row's running sum plus the table row above
        let mut run = 0u32;
        for ((o, &a), &x) in row[1..].iter_mut().zip(&above[1..]).zip(&raw[v * w..(v + 1) * w]) {
            run += u32::from(x);
            *o = a + run;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_means_match_brute_force_with_the_window_cut_at_the_borders() {
        let (w, h) = (23u32, 17u32);
        let img = GrayImage::from_fn(w, h, |x, y| {
            image::Luma([((x * 37 + y * 91 + x * y) % 256) as u8])
        });
        let mut ii = IntegralImage::default();
        integral_image(&img, &mut ii);
        assert_eq!((ii.width(), ii.height()), (23, 17));
        for r in [0usize, 1, 4, 12, 40] {
            for v in 0..h as usize {
                for u in 0..w as usize {
                    let (mut s, mut n) = (0u64, 0u64);
                    for y in v.saturating_sub(r)..(v + r + 1).min(h as usize) {
                        for x in u.saturating_sub(r)..(u + r + 1).min(w as usize) {
                            s += u64::from(img.get_pixel(x as u32, y as u32)[0]);
                            n += 1;
                        }
                    }
                    let want = s as f64 / n as f64;
                    let got = f64::from(ii.box_mean(u, v, r).expect("inside"));
                    assert!(
                        (got - want).abs() < 1e-4 * want.max(1.0),
                        "{u} {v} {r}: {got} vs {want}"
                    );
                }
            }
        }
        assert_eq!(ii.box_mean(23, 0, 1), None);
        // a radius beyond any frame is the whole frame (no overflow)
        let all = img.as_raw().iter().map(|&x| f64::from(x)).sum::<f64>() / f64::from(w * h);
        let got = f64::from(ii.box_mean(5, 5, usize::MAX).expect("inside"));
        assert!((got - all).abs() < 1e-3 * all, "{got} vs {all}");
        assert_eq!(ii.box_mean(0, 17, 1), None);
    }

    #[test]
    fn saturated_frames_sum_exactly_and_tables_are_reused() {
        let img = GrayImage::from_pixel(640, 480, image::Luma([255]));
        let mut ii = IntegralImage::default();
        integral_image(&img, &mut ii);
        assert_eq!(ii.box_mean(320, 240, 12), Some(255.0));
        let small = GrayImage::from_pixel(3, 2, image::Luma([7]));
        integral_image(&small, &mut ii);
        assert_eq!((ii.width(), ii.height()), (3, 2));
        assert_eq!(ii.box_mean(2, 1, 5), Some(7.0));
        let empty = GrayImage::new(0, 0);
        integral_image(&empty, &mut ii);
        assert_eq!(ii.box_mean(0, 0, 1), None);
    }
}
