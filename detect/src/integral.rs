//! Summed-area table (integral image) of an 8-bit frame, for box means at single points and
//! along single rows.
//!
//! Detectors that need a local background at a few thousand points (candidate peaks) or along
//! a few rows (noise samples) query it in O(1) per pixel instead of box-filtering the whole
//! frame. Sums are exact integers (`u32`: up to 16.8 M pixels of 255), so every query is exact
//! and independent of the order of evaluation; a row's means (vectorised) equal the single
//! points' bit for bit.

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
        let n = (u1 - u0) * (v1 - v0);
        // (both below 2^63: converted as signed integers, cheaper, to the same values)
        Some((total as i64 as f64 / n as i64 as f64) as f32)
    }

    /// [`IntegralImage::box_mean`] at every pixel of row `v`, bit for bit, 0 where it is `None`:
    /// `out[u] = box_mean(u, v, r).unwrap_or(0.0)` for every `u < out.len()`. The columns whose
    /// window lies inside the frame's width share one pixel count, so their means come from four
    /// table rows at a time (vectorised).
    pub fn box_mean_row(&self, v: usize, r: usize, out: &mut [f32]) {
        let w = self.width.min(out.len());
        out[w..].fill(0.0);
        if v >= self.height {
            out.fill(0.0);
            return;
        }
        let out = &mut out[..w];
        let (v0, v1) = (
            v.saturating_sub(r),
            v.saturating_add(r).saturating_add(1).min(self.height),
        );
        let side = r.saturating_mul(2).saturating_add(1);
        let n = side.saturating_mul(v1 - v0);
        // Sums of at most `2^24` exact in `f32`, and an `f32` quotient of exact operands is the
        // `f64` one rounded to `f32` (division rounded twice, to 53 then 24 bits, is rounded
        // once: 53 >= 2 * 24 + 2); otherwise (huge windows) the single box means.
        if n.saturating_mul(255) >= 1 << 24 {
            for (u, o) in out.iter_mut().enumerate() {
                *o = self.box_mean(u, v, r).unwrap_or(0.0);
            }
            return;
        }
        let stride = self.width + 1;
        let top = &self.sums[v0 * stride..(v0 + 1) * stride];
        let bot = &self.sums[v1 * stride..(v1 + 1) * stride];
        // interior columns `lo..hi`: `u - r >= 0` and `u + r + 1 <= width`, whose windows span
        // table columns `u - r` and `u + r + 1` (and hold `n` pixels)
        let lo = r.min(w);
        let hi = self.width.saturating_sub(r).min(w).max(lo);
        if hi > lo {
            let (a0, a1) = (&top[lo - r..hi - r], &top[lo + r + 1..hi + r + 1]);
            let (b0, b1) = (&bot[lo - r..hi - r], &bot[lo + r + 1..hi + r + 1]);
            box_means_from(a0, a1, b0, b1, n as f32, &mut out[lo..hi]);
        }
        // the windows cut at the left and right borders
        let rows = v1 - v0;
        for u in (0..lo).chain(hi..w) {
            let (x0, x1) = (
                u.saturating_sub(r),
                u.saturating_add(r).saturating_add(1).min(self.width),
            );
            let t = bot[x1]
                .wrapping_sub(bot[x0])
                .wrapping_sub(top[x1])
                .wrapping_add(top[x0]);
            // (counts below 2^24: converted as signed, cheaper, to the same value)
            out[u] = t as f32 / ((x1 - x0) * rows) as i64 as f32;
        }
    }
}

/// `out[i] = (b1[i] - b0[i] - a1[i] + a0[i]) / n`: window sums from four table rows (exact
/// integers below `2^24`) over the pixel count `n` (the slices have one length).
#[inline]
fn box_means_from(a0: &[u32], a1: &[u32], b0: &[u32], b1: &[u32], n: f32, out: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2 (checked just above).
        unsafe { box_means_avx2(a0, a1, b0, b1, n, out) };
        return;
    }
    box_means_scalar(a0, a1, b0, b1, n, out, 0);
}

/// [`box_means_from`] from index `from` on (scalar).
fn box_means_scalar(a0: &[u32], a1: &[u32], b0: &[u32], b1: &[u32], n: f32, out: &mut [f32], from: usize) {
    let it = out[from..]
        .iter_mut()
        .zip(&a0[from..])
        .zip(&a1[from..])
        .zip(&b0[from..])
        .zip(&b1[from..]);
    for ((((o, &a0), &a1), &b0), &b1) in it {
        // (wrapping: the true sum is non-negative and small, whatever the order)
        let t = b1.wrapping_sub(b0).wrapping_sub(a1).wrapping_add(a0);
        *o = t as f32 / n;
    }
}

/// [`box_means_from`] with AVX2, eight columns at a time.
///
/// # Safety
/// AVX2 must be available.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn box_means_avx2(a0: &[u32], a1: &[u32], b0: &[u32], b1: &[u32], n: f32, out: &mut [f32]) {
    use std::arch::x86_64::{
        __m256i, _mm256_add_epi32, _mm256_cvtepi32_ps, _mm256_div_ps, _mm256_loadu_si256, _mm256_set1_ps,
        _mm256_storeu_ps, _mm256_sub_epi32,
    };
    let len = out.len().min(a0.len()).min(a1.len()).min(b0.len()).min(b1.len());
    let nb = len - len % 8;
    let nv = _mm256_set1_ps(n);
    let ld = |s: &[u32], i: usize| {
        // SAFETY: `i + 8 <= len <= s.len()`; unaligned load.
        unsafe { _mm256_loadu_si256(s.as_ptr().add(i).cast::<__m256i>()) }
    };
    let mut i = 0;
    while i < nb {
        let t = _mm256_add_epi32(
            _mm256_sub_epi32(_mm256_sub_epi32(ld(b1, i), ld(b0, i)), ld(a1, i)),
            ld(a0, i),
        );
        // (sums below 2^24: exact as signed integers and as f32)
        let m = _mm256_div_ps(_mm256_cvtepi32_ps(t), nv);
        // SAFETY: `i + 8 <= len <= out.len()`; unaligned store.
        unsafe { _mm256_storeu_ps(out.as_mut_ptr().add(i), m) };
        i += 8;
    }
    box_means_scalar(
        &a0[..len],
        &a1[..len],
        &b0[..len],
        &b1[..len],
        n,
        &mut out[..len],
        nb,
    );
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
        table_row(&above[1..], &raw[v * w..(v + 1) * w], &mut row[1..]);
    }
}

/// `out[i] = above[i] + px[0] + ... + px[i]` (this row's running sum plus the table row above);
/// the three slices have one length.
fn table_row(above: &[u32], px: &[u8], out: &mut [u32]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2 (checked just above).
        unsafe { table_row_avx2(above, px, out) };
        return;
    }
    table_row_from(above, px, out, 0, 0);
}

/// [`table_row`] from index `from` on, the running sum so far being `run` (scalar: a serial
/// chain of adds).
fn table_row_from(above: &[u32], px: &[u8], out: &mut [u32], from: usize, mut run: u32) {
    for ((o, &a), &x) in out[from..].iter_mut().zip(&above[from..]).zip(&px[from..]) {
        run += u32::from(x);
        *o = a + run;
    }
}

/// [`table_row`] with AVX2: the running sum of eight pixels at a time as an in-register prefix
/// sum (shifts and adds within the 128-bit halves, then the low half's total into the high
/// one), plus the total so far; exact integers, so the same table as the scalar code.
///
/// # Safety
/// AVX2 must be available.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn table_row_avx2(above: &[u32], px: &[u8], out: &mut [u32]) {
    use std::arch::x86_64::{
        __m128i, __m256i, _mm256_add_epi32, _mm256_cvtepu8_epi32, _mm256_extract_epi32, _mm256_loadu_si256,
        _mm256_permute2x128_si256, _mm256_permutevar8x32_epi32, _mm256_set1_epi32, _mm256_setzero_si256,
        _mm256_shuffle_epi32, _mm256_slli_si256, _mm256_storeu_si256, _mm_loadl_epi64,
    };
    let n = out.len().min(above.len()).min(px.len());
    let nb = n - n % 8;
    let last = _mm256_set1_epi32(7);
    let mut carry = _mm256_setzero_si256();
    let mut i = 0;
    while i < nb {
        // SAFETY: `i + 8 <= n` elements of each slice; unaligned loads and stores.
        unsafe {
            let mut x = _mm256_cvtepu8_epi32(_mm_loadl_epi64(px.as_ptr().add(i).cast::<__m128i>()));
            x = _mm256_add_epi32(x, _mm256_slli_si256::<4>(x));
            x = _mm256_add_epi32(x, _mm256_slli_si256::<8>(x));
            // the low half's total (its element 3) added to every element of the high half
            let t = _mm256_shuffle_epi32::<0xFF>(x);
            x = _mm256_add_epi32(x, _mm256_permute2x128_si256::<0x08>(t, t));
            x = _mm256_add_epi32(x, carry);
            carry = _mm256_permutevar8x32_epi32(x, last);
            let a = _mm256_loadu_si256(above.as_ptr().add(i).cast::<__m256i>());
            _mm256_storeu_si256(out.as_mut_ptr().add(i).cast::<__m256i>(), _mm256_add_epi32(x, a));
        }
        i += 8;
    }
    let run = _mm256_extract_epi32::<0>(carry) as u32;
    table_row_from(&above[..n], &px[..n], &mut out[..n], nb, run);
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
    fn row_means_equal_the_single_box_means_bit_for_bit() {
        let mut x = 777u32;
        let mut ii = IntegralImage::default();
        let mut out = Vec::new();
        for (w, h) in [
            (1u32, 1u32),
            (5, 3),
            (24, 9),
            (25, 26),
            (26, 25),
            (41, 7),
            (67, 30),
        ] {
            let img = GrayImage::from_fn(w, h, |_, _| {
                x = x.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                // (mostly saturated in one frame: the largest sums)
                image::Luma([if w == 41 { 255 } else { (x >> 24) as u8 }])
            });
            integral_image(&img, &mut ii);
            let (w, h) = (w as usize, h as usize);
            for r in [0usize, 1, 2, 5, 12, 13, 33, 1000, usize::MAX] {
                for len in [w, w + 3, w.saturating_sub(2)] {
                    for v in 0..h + 1 {
                        out.clear();
                        out.resize(len, f32::NAN);
                        ii.box_mean_row(v, r, &mut out);
                        for (u, &got) in out.iter().enumerate() {
                            let want = ii.box_mean(u, v, r).unwrap_or(0.0);
                            assert_eq!(
                                got.to_bits(),
                                want.to_bits(),
                                "{w}x{h} r {r} len {len} ({u}, {v})"
                            );
                        }
                    }
                }
            }
        }
        // an empty table: zeros
        integral_image(&GrayImage::new(0, 0), &mut ii);
        out.resize(4, f32::NAN);
        ii.box_mean_row(0, 3, &mut out);
        assert_eq!(out, [0.0; 4]);
    }

    #[test]
    fn vector_window_means_equal_the_scalar_ones_at_every_length() {
        let mut x = 99u32;
        let mut next = || {
            x = x.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            x >> 16
        };
        for len in 0..40 {
            // a0 <= a1 <= b1 and a0 <= b0 <= b1 with b1 - b0 - a1 + a0 >= 0: table corners
            let (mut a0, mut a1, mut b0, mut b1) = (vec![], vec![], vec![], vec![]);
            for _ in 0..len {
                let (p, q, r) = (next(), next(), next());
                a0.push(p);
                a1.push(p + q);
                b0.push(p + r);
                b1.push(p + q + r + next() % 5000);
            }
            let (mut got, mut want) = (vec![0.0f32; len], vec![0.0f32; len]);
            box_means_from(&a0, &a1, &b0, &b1, 625.0, &mut got);
            box_means_scalar(&a0, &a1, &b0, &b1, 625.0, &mut want, 0);
            assert_eq!(got, want, "len {len}");
            for i in 0..len {
                assert_eq!(want[i], (b1[i] - b0[i] + a0[i] - a1[i]) as f32 / 625.0);
            }
        }
    }

    /// [`IntegralImage::box_mean_row`] divides in `f32` what [`IntegralImage::box_mean`]
    /// divides in `f64`: the same result for every window sum of every pixel count up to 25 x 25
    /// (the default background box) and of the full windows up to 33 x 33.
    #[test]
    fn f32_quotients_of_window_sums_equal_the_f64_ones_rounded() {
        let full = (13usize..=16).flat_map(|r| (r + 1..=2 * r + 1).map(move |rows| (2 * r + 1) * rows));
        for n in (1usize..=625).chain(full) {
            for t in 0..=255 * n {
                let want = (t as f64 / n as f64) as f32;
                assert_eq!((t as f32 / n as f32).to_bits(), want.to_bits(), "{t} / {n}");
            }
        }
    }

    #[test]
    fn vector_rows_equal_the_scalar_running_sums_at_every_length() {
        let mut x = 12345u32;
        for n in [0usize, 1, 7, 8, 9, 15, 16, 17, 640, 801] {
            let px: Vec<u8> = (0..n)
                .map(|_| {
                    x = x.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                    (x >> 24) as u8
                })
                .collect();
            let above: Vec<u32> = (0..n as u32).map(|i| i * 1000).collect();
            let (mut got, mut want) = (vec![0u32; n], vec![0u32; n]);
            table_row(&above, &px, &mut got);
            table_row_from(&above, &px, &mut want, 0, 0);
            assert_eq!(got, want, "n = {n}");
            let mut run = 0u32;
            for i in 0..n {
                run += u32::from(px[i]);
                assert_eq!(got[i], above[i] + run);
            }
        }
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
