//! Separable Gaussian and box blurs and a Hessian ridge filter, all writing into caller-supplied
//! [`Plane`] buffers. Borders are handled by clamping coordinates (edge pixels repeat). The inner
//! loops run over whole row slices (axpy form) so they vectorise and carry no per-pixel bounds checks.

use crate::frame::Plane;
use crate::separable::convolve_rows;
pub use crate::separable::convolve_separable;

/// Largest Gaussian sigma used, pixels (wider requests are clamped).
pub const MAX_SIGMA_PX: f32 = 64.0;

/// Normalised 1-D Gaussian kernel of standard deviation `sigma_px` (radius `ceil(3 sigma)`, at
/// least 1). `sigma_px <= 0` (or NaN) gives the identity kernel `[1]`; sigmas above
/// [`MAX_SIGMA_PX`] (infinite included) are clamped to it.
pub fn gaussian_kernel(sigma_px: f32) -> Vec<f32> {
    if !(sigma_px > 0.0) {
        return vec![1.0];
    }
    // A wider blur than any frame needs would only overflow the kernel length.
    let sigma_px = sigma_px.min(MAX_SIGMA_PX);
    let r = ((3.0 * sigma_px).ceil() as usize).max(1);
    let mut k: Vec<f32> = (0..=2 * r)
        .map(|i| (-((i as f32 - r as f32).powi(2)) / (2.0 * sigma_px * sigma_px)).exp())
        .collect();
    let s: f32 = k.iter().sum();
    k.iter_mut().for_each(|x| *x /= s);
    k
}

/// Gaussian blur of standard deviation `sigma_px` (isotropic) into `dst`.
pub fn gaussian_blur(src: &Plane, sigma_px: f32, tmp: &mut Plane, dst: &mut Plane) {
    let k = gaussian_kernel(sigma_px);
    convolve_separable(src, &k, &k, tmp, dst);
}

/// [`gaussian_blur`] of an 8-bit frame (gray levels as `f32`; the same result as blurring
/// [`Plane::load_gray`]'s plane, without that plane).
pub fn gaussian_blur_gray(src: &image::GrayImage, sigma_px: f32, tmp: &mut Plane, dst: &mut Plane) {
    blur_gray_rows(src, sigma_px, tmp, dst, None);
}

/// [`gaussian_blur_gray`] with each row converted from 8 bits inside the horizontal pass, and
/// with `half` (already sized) also its [`downsample2`] (see `convolve_rows`).
#[inline(always)]
fn blur_gray_rows(
    src: &image::GrayImage,
    sigma_px: f32,
    tmp: &mut Plane,
    dst: &mut Plane,
    half: Option<&mut Plane>,
) {
    let k = gaussian_kernel(sigma_px);
    let (w, h) = (src.width() as usize, src.height() as usize);
    let raw = src.as_raw();
    let fill = |v: usize, row: &mut [f32]| {
        for (o, &x) in row.iter_mut().zip(&raw[v * w..(v + 1) * w]) {
            *o = f32::from(x);
        }
    };
    convolve_rows(w, h, fill, (&k, &k), tmp, dst, half);
}

/// [`gaussian_blur_gray`] into `dst` and, in the same pass, its [`downsample2`] into `half`
/// (each pair of rows averaged while it is in cache; the same values as `downsample2(dst)`).
pub fn gaussian_blur_gray_and_half(
    src: &image::GrayImage,
    sigma_px: f32,
    tmp: &mut Plane,
    dst: &mut Plane,
    half: &mut Plane,
) {
    #[cfg(target_arch = "x86_64")]
    match simd_level() {
        // SAFETY (both arms): the CPU supports the features (checked at run time).
        Simd::Avx512 => return unsafe { blur_gray_and_half_avx512(src, sigma_px, tmp, dst, half) },
        Simd::Avx2 => return unsafe { blur_gray_and_half_avx2(src, sigma_px, tmp, dst, half) },
        Simd::Base => {}
    }
    blur_gray_and_half(src, sigma_px, tmp, dst, half);
}

/// The widest vector extension of the CPU that the multiversioned filters use.
#[cfg(target_arch = "x86_64")]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Simd {
    Avx512,
    Avx2,
    Base,
}

#[cfg(target_arch = "x86_64")]
pub(crate) fn simd_level() -> Simd {
    use std::arch::is_x86_feature_detected as has;
    if has!("avx512f") && has!("avx2") {
        Simd::Avx512
    } else if has!("avx2") {
        Simd::Avx2
    } else {
        Simd::Base
    }
}

/// [`blur_gray_and_half_avx2`] with AVX-512 for the conversion and the block means.
///
/// # Safety
/// The CPU must support AVX-512F and AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2")]
unsafe fn blur_gray_and_half_avx512(
    src: &image::GrayImage,
    sigma_px: f32,
    tmp: &mut Plane,
    dst: &mut Plane,
    half: &mut Plane,
) {
    blur_gray_and_half(src, sigma_px, tmp, dst, half);
}

/// [`gaussian_blur_gray_and_half`] with the row conversion and the block means compiled for
/// AVX2 (exact conversions and the same single-precision sums: the same bits).
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn blur_gray_and_half_avx2(
    src: &image::GrayImage,
    sigma_px: f32,
    tmp: &mut Plane,
    dst: &mut Plane,
    half: &mut Plane,
) {
    blur_gray_and_half(src, sigma_px, tmp, dst, half);
}

#[inline(always)]
fn blur_gray_and_half(
    src: &image::GrayImage,
    sigma_px: f32,
    tmp: &mut Plane,
    dst: &mut Plane,
    half: &mut Plane,
) {
    half.resize(src.width() as usize / 2, src.height() as usize / 2);
    blur_gray_rows(src, sigma_px, tmp, dst, Some(half));
}

/// Mean over a `(2 rx + 1) x (2 ry + 1)` box (running sums, O(1) per pixel) into `dst`. Borders clamp.
pub fn box_blur(src: &Plane, rx: usize, ry: usize, tmp: &mut Plane, dst: &mut Plane) {
    let (w, h) = (src.width(), src.height());
    // A radius beyond the image averages the same clamped pixels: cap it (no overflow).
    let (rx, ry) = (rx.min(w.max(1)), ry.min(h.max(1)));
    tmp.resize(w, h);
    dst.resize(w, h);
    if w == 0 || h == 0 {
        return;
    }
    // Horizontal running sums, ROWS rows at a time: the f64 running sum is a serial dependency
    // chain per row, so interleaving independent rows hides its latency.
    const ROWS: usize = 4;
    let inv_nx = 1.0 / (2 * rx + 1) as f64;
    let span = w + 2 * rx + 1;
    let mut pad = vec![0.0f32; ROWS * span];
    let mut v0 = 0;
    while v0 < h {
        let nrows = (h - v0).min(ROWS);
        let mut s = [0.0f64; ROWS];
        for (q, (p, sq)) in pad.chunks_exact_mut(span).zip(&mut s).take(nrows).enumerate() {
            let row = src.row(v0 + q);
            p[..rx].fill(row[0]);
            p[rx..rx + w].copy_from_slice(row);
            p[rx + w..].fill(row[w - 1]);
            // f64 running sum limits drift on wide rows.
            *sq = p[..2 * rx + 1].iter().map(|&x| f64::from(x)).sum();
        }
        let out = &mut tmp.data_mut()[v0 * w..(v0 + nrows) * w];
        if nrows == ROWS {
            let (o01, o23) = out.split_at_mut(2 * w);
            let (o0, o1) = o01.split_at_mut(w);
            let (o2, o3) = o23.split_at_mut(w);
            let (p0, rest) = pad.split_at(span);
            let (p1, rest) = rest.split_at(span);
            let (p2, p3) = rest.split_at(span);
            let d = 2 * rx + 1;
            let (p0a, p1a, p2a, p3a) = (&p0[d..d + w], &p1[d..d + w], &p2[d..d + w], &p3[d..d + w]);
            let (p0s, p1s, p2s, p3s) = (&p0[..w], &p1[..w], &p2[..w], &p3[..w]);
            let (o0, o1, o2, o3) = (&mut o0[..w], &mut o1[..w], &mut o2[..w], &mut o3[..w]);
            for u in 0..w {
                o0[u] = (s[0] * inv_nx) as f32;
                o1[u] = (s[1] * inv_nx) as f32;
                o2[u] = (s[2] * inv_nx) as f32;
                o3[u] = (s[3] * inv_nx) as f32;
                s[0] += f64::from(p0a[u]) - f64::from(p0s[u]);
                s[1] += f64::from(p1a[u]) - f64::from(p1s[u]);
                s[2] += f64::from(p2a[u]) - f64::from(p2s[u]);
                s[3] += f64::from(p3a[u]) - f64::from(p3s[u]);
            }
        } else {
            for ((o, p), sq) in out.chunks_exact_mut(w).zip(pad.chunks_exact(span)).zip(&mut s) {
                for (u, o) in o.iter_mut().enumerate() {
                    *o = (*sq * inv_nx) as f32;
                    *sq += f64::from(p[u + 2 * rx + 1]) - f64::from(p[u]);
                }
            }
        }
        v0 += nrows;
    }
    let inv_ny = 1.0 / (2 * ry + 1) as f64;
    let mut acc = vec![0.0f64; w];
    for j in 0..=2 * ry {
        let vs = j.saturating_sub(ry).min(h - 1);
        for (a, &p) in acc.iter_mut().zip(tmp.row(vs)) {
            *a += f64::from(p);
        }
    }
    for v in 0..h {
        for (o, &a) in dst.row_mut(v).iter_mut().zip(&acc) {
            *o = (a * inv_ny) as f32;
        }
        let add = (v + ry + 1).min(h - 1);
        let sub = v.saturating_sub(ry);
        let (ra, rs) = (tmp.row(add), tmp.row(sub));
        for ((a, &pa), &ps) in acc.iter_mut().zip(ra).zip(rs) {
            *a += f64::from(pa) - f64::from(ps);
        }
    }
}

/// Halves the resolution: `dst(i, j)` is the mean of the 2x2 block `src(2i..2i+2, 2j..2j+2)`
/// (a trailing odd row or column is dropped). `dst` pixel centre `(i, j)` lies at `src`
/// coordinates `(2 i + 0.5, 2 j + 0.5)`; the block mean adds a blur of variance 0.25 src px^2 per
/// axis. `dst` is resized to `(w / 2, h / 2)`.
pub fn downsample2(src: &Plane, dst: &mut Plane) {
    let (w, h) = (src.width() / 2, src.height() / 2);
    dst.resize(w, h);
    for j in 0..h {
        downsample_row(src.row(2 * j), src.row(2 * j + 1), dst.row_mut(j));
    }
}

/// One row of [`downsample2`]: `out[i]` is the mean of `r0[2i..2i+2]` and `r1[2i..2i+2]`.
#[inline]
pub(crate) fn downsample_row(r0: &[f32], r1: &[f32], out: &mut [f32]) {
    let n = out.len();
    let (r0, r1) = (&r0[..2 * n], &r1[..2 * n]);
    for ((o, a), b) in out.iter_mut().zip(r0.chunks_exact(2)).zip(r1.chunks_exact(2)) {
        *o = 0.25 * ((a[0] + a[1]) + (b[0] + b[1]));
    }
}

/// Bright-ridge strength from the Hessian of an already smoothed image: with eigenvalues
/// `l1 <= l2`, `max(0, -l1 - |l2|)` (strong across a bright line, near zero on blobs and flat areas).
/// If `min_normal_cos2 > 0`, pixels whose ridge normal is further from the `v` axis than
/// `acos(sqrt(min_normal_cos2))` are zeroed (keeps roughly horizontal ridges: S-plane needles).
/// Border pixels are 0. `dst` is resized to `smoothed`'s size.
pub fn ridge_strength(smoothed: &Plane, min_normal_cos2: f32, dst: &mut Plane) {
    #[cfg(target_arch = "x86_64")]
    match simd_level() {
        // SAFETY (both arms): the CPU supports the features (checked at run time).
        Simd::Avx512 => return unsafe { ridge_strength_avx512(smoothed, min_normal_cos2, dst) },
        Simd::Avx2 => return unsafe { ridge_strength_avx2(smoothed, min_normal_cos2, dst) },
        Simd::Base => {}
    }
    ridge_strength_rows(smoothed, min_normal_cos2, dst);
}

/// [`ridge_strength`] compiled for AVX2 (wider vectors, the same per-pixel arithmetic:
/// IEEE single-precision operations without fused multiply-add give the same bits).
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn ridge_strength_avx2(smoothed: &Plane, min_normal_cos2: f32, dst: &mut Plane) {
    ridge_strength_rows(smoothed, min_normal_cos2, dst);
}

/// [`ridge_strength_avx2`] with AVX-512 (on the half-resolution S plane, side by side: 0.55 of
/// the plain x86-64 build's time, AVX2 0.68).
///
/// # Safety
/// The CPU must support AVX-512F and AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2")]
unsafe fn ridge_strength_avx512(smoothed: &Plane, min_normal_cos2: f32, dst: &mut Plane) {
    ridge_strength_rows(smoothed, min_normal_cos2, dst);
}

#[inline(always)]
fn ridge_strength_rows(smoothed: &Plane, min_normal_cos2: f32, dst: &mut Plane) {
    let (w, h) = (smoothed.width(), smoothed.height());
    dst.resize(w, h);
    if w < 3 || h < 3 {
        dst.data_mut().fill(0.0);
        return;
    }
    // only the border needs zeroing: every interior pixel is written below
    dst.row_mut(0).fill(0.0);
    dst.row_mut(h - 1).fill(0.0);
    let n = w - 2;
    for v in 1..h - 1 {
        let (up, mid, dn) = (smoothed.row(v - 1), smoothed.row(v), smoothed.row(v + 1));
        let row = dst.row_mut(v);
        row[0] = 0.0;
        row[w - 1] = 0.0;
        // equal-length slices: no bounds checks in the loop, which vectorises
        let out = &mut row[1..1 + n];
        let (m0, m1, m2) = (&mid[..n], &mid[1..1 + n], &mid[2..2 + n]);
        let (a0, a1, a2) = (&up[..n], &up[1..1 + n], &up[2..2 + n]);
        let (b0, b1, b2) = (&dn[..n], &dn[1..1 + n], &dn[2..2 + n]);
        for i in 0..n {
            let iuu = m0[i] - 2.0 * m1[i] + m2[i];
            let ivv = a1[i] - 2.0 * m1[i] + b1[i];
            let iuv = 0.25 * (b2[i] - b0[i] - a2[i] + a0[i]);
            let half_tr = 0.5 * (iuu + ivv);
            let disc = (0.25 * (iuu - ivv) * (iuu - ivv) + iuv * iuv).sqrt();
            let l1 = half_tr - disc;
            let l2 = half_tr + disc;
            let r = -l1 - l2.abs();
            let keep = r > 0.0 && (min_normal_cos2 <= 0.0 || -ivv >= min_normal_cos2 * -l1);
            out[i] = if keep { r } else { 0.0 };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plane_from(w: usize, h: usize, f: impl Fn(usize, usize) -> f32) -> Plane {
        let mut p = Plane::new(w, h);
        for v in 0..h {
            for (u, x) in p.row_mut(v).iter_mut().enumerate() {
                *x = f(u, v);
            }
        }
        p
    }

    #[test]
    fn gaussian_kernel_is_normalised_symmetric_with_right_variance() {
        for sigma in [0.7f32, 1.5, 3.0] {
            let k = gaussian_kernel(sigma);
            let r = (k.len() / 2) as f32;
            assert!((k.iter().sum::<f32>() - 1.0).abs() < 1e-5);
            for i in 0..k.len() {
                assert!((k[i] - k[k.len() - 1 - i]).abs() < 1e-7);
            }
            let var: f32 = k
                .iter()
                .enumerate()
                .map(|(i, &x)| x * (i as f32 - r).powi(2))
                .sum();
            assert!(
                (var.sqrt() - sigma).abs() < 0.03 * sigma + 0.02,
                "{sigma} {}",
                var.sqrt()
            );
        }
        assert_eq!(gaussian_kernel(0.0), vec![1.0]);
    }

    #[test]
    fn blur_preserves_constants_and_linear_ramps_inside() {
        let p = plane_from(40, 30, |u, v| 3.0 + 0.5 * u as f32 - 0.25 * v as f32);
        let (mut t, mut g, mut b) = (Plane::default(), Plane::default(), Plane::default());
        gaussian_blur(&p, 1.5, &mut t, &mut g);
        box_blur(&p, 3, 2, &mut t, &mut b);
        for v in 6..24 {
            for u in 6..34 {
                let want = 3.0 + 0.5 * u as f32 - 0.25 * v as f32;
                assert!((g.get(u as isize, v as isize).expect("in") - want).abs() < 1e-3);
                assert!((b.get(u as isize, v as isize).expect("in") - want).abs() < 1e-3);
            }
        }
        let c = plane_from(7, 5, |_, _| 9.0);
        gaussian_blur(&c, 2.0, &mut t, &mut g);
        box_blur(&c, 4, 4, &mut t, &mut b);
        assert!(g.data().iter().chain(b.data()).all(|&x| (x - 9.0).abs() < 1e-4));
    }

    #[test]
    fn blurring_an_8_bit_frame_equals_blurring_its_plane() {
        let img = image::GrayImage::from_fn(37, 23, |x, y| {
            image::Luma([((x * 29 + y * 53 + x * y) % 256) as u8])
        });
        let mut p = Plane::default();
        p.load_gray(&img);
        let (mut t, mut a, mut b) = (Plane::default(), Plane::default(), Plane::default());
        for sigma in [0.0f32, 0.8, 1.5, 2.6, 9.0] {
            gaussian_blur(&p, sigma, &mut t, &mut a);
            gaussian_blur_gray(&img, sigma, &mut t, &mut b);
            assert_eq!(a.data()[..37 * 23], b.data()[..37 * 23], "sigma {sigma}");
        }
    }

    #[test]
    fn blur_and_half_in_one_pass_equal_blur_then_downsample2() {
        for (w, h) in [(37u32, 23u32), (36, 24), (2, 2), (1, 5), (17, 1)] {
            let img = image::GrayImage::from_fn(w, h, |x, y| {
                image::Luma([((x * 29 + y * 53 + x * y * 7) % 256) as u8])
            });
            let (mut t, mut a, mut b) = (Plane::default(), Plane::default(), Plane::default());
            let (mut ha, mut hb) = (Plane::default(), Plane::new(3, 3));
            for sigma in [0.0f32, 1.5, 2.6] {
                gaussian_blur_gray(&img, sigma, &mut t, &mut a);
                downsample2(&a, &mut ha);
                gaussian_blur_gray_and_half(&img, sigma, &mut t, &mut b, &mut hb);
                assert_eq!(a.data(), b.data(), "{w}x{h} sigma {sigma}");
                assert_eq!((ha.width(), ha.height()), (hb.width(), hb.height()));
                assert_eq!(ha.data(), hb.data(), "{w}x{h} sigma {sigma}");
            }
        }
    }

    #[test]
    fn downsample2_averages_blocks_and_drops_odd_edges() {
        let p = plane_from(7, 5, |u, v| (u + 10 * v) as f32);
        let mut d = Plane::default();
        downsample2(&p, &mut d);
        assert_eq!((d.width(), d.height()), (3, 2));
        for j in 0..2 {
            for i in 0..3 {
                // mean of (2i, 2j), (2i+1, 2j), (2i, 2j+1), (2i+1, 2j+1): centre (2i + 0.5, 2j + 0.5)
                let want = (2 * i) as f32 + 0.5 + 10.0 * ((2 * j) as f32 + 0.5);
                assert!((d.get(i as isize, j as isize).expect("in") - want).abs() < 1e-5);
            }
        }
    }

    #[test]
    fn box_blur_matches_brute_force_with_clamped_borders() {
        let p = plane_from(13, 9, |u, v| ((u * 7 + v * 13) % 11) as f32);
        let (mut t, mut b) = (Plane::default(), Plane::default());
        let (rx, ry) = (2usize, 3usize);
        box_blur(&p, rx, ry, &mut t, &mut b);
        for v in 0..9isize {
            for u in 0..13isize {
                let mut s = 0.0;
                for dv in -(ry as isize)..=ry as isize {
                    for du in -(rx as isize)..=rx as isize {
                        s += p.get((u + du).clamp(0, 12), (v + dv).clamp(0, 8)).expect("in");
                    }
                }
                let want = s / ((2 * rx + 1) * (2 * ry + 1)) as f32;
                assert!((b.get(u, v).expect("in") - want).abs() < 1e-4, "{u} {v}");
            }
        }
    }

    #[test]
    fn gaussian_blur_of_impulse_is_the_kernel_outer_product() {
        let p = plane_from(21, 21, |u, v| if u == 10 && v == 10 { 1.0 } else { 0.0 });
        let (mut t, mut g) = (Plane::default(), Plane::default());
        gaussian_blur(&p, 1.2, &mut t, &mut g);
        let k = gaussian_kernel(1.2);
        let r = k.len() / 2;
        for dv in 0..k.len() {
            for du in 0..k.len() {
                let x = g.get((10 + du - r) as isize, (10 + dv - r) as isize).expect("in");
                assert!((x - k[du] * k[dv]).abs() < 1e-6);
            }
        }
    }

    #[test]
    fn ridge_responds_to_lines_not_blobs_and_respects_orientation() {
        // horizontal bright line at v = 20, bright blob at (60, 40), vertical line at u = 90
        let p = plane_from(120, 60, |u, v| {
            let line = (-((v as f32 - 20.0).powi(2)) / 4.0).exp() * if u < 50 { 100.0 } else { 0.0 };
            let blob = 100.0 * (-((u as f32 - 80.0).powi(2) + (v as f32 - 40.0).powi(2)) / 8.0).exp();
            let vline = 100.0 * (-((u as f32 - 100.0).powi(2)) / 4.0).exp();
            line + blob + vline
        });
        let (mut t, mut g, mut r) = (Plane::default(), Plane::default(), Plane::default());
        gaussian_blur(&p, 1.0, &mut t, &mut g);
        ridge_strength(&g, 0.0, &mut r);
        let on_line = r.get(25, 20).expect("in");
        let on_blob = r.get(80, 40).expect("in");
        let on_vline = r.get(100, 30).expect("in");
        assert!(on_line > 5.0, "{on_line}");
        assert!(on_blob < 0.1 * on_line, "{on_blob} vs {on_line}");
        assert!(on_vline > 5.0);
        ridge_strength(&g, 0.75, &mut r);
        assert!(r.get(100, 30).expect("in") == 0.0);
        assert!(r.get(25, 20).expect("in") > 5.0);
        assert_eq!(r.get(0, 20), Some(0.0));
    }

    /// Pseudo-random test image (xorshift), values 0..255.
    fn noise_plane(w: usize, h: usize, seed: u64) -> Plane {
        let mut x = seed | 1;
        let mut p = Plane::new(w, h);
        for o in p.data_mut() {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            *o = (x % 256) as f32;
        }
        p
    }

    /// Straightforward separable convolution with clamped borders (f64 accumulation).
    fn naive_separable(src: &Plane, kx: &[f32], ky: &[f32]) -> Plane {
        let (w, h) = (src.width() as isize, src.height() as isize);
        let (rx, ry) = ((kx.len() / 2) as isize, (ky.len() / 2) as isize);
        let at = |p: &Plane, u: isize, v: isize| {
            f64::from(p.get(u.clamp(0, w - 1), v.clamp(0, h - 1)).expect("in"))
        };
        let mut t = Plane::new(w as usize, h as usize);
        for v in 0..h {
            for u in 0..w {
                let s: f64 = kx
                    .iter()
                    .enumerate()
                    .map(|(j, &k)| f64::from(k) * at(src, u + j as isize - rx, v))
                    .sum();
                t.row_mut(v as usize)[u as usize] = s as f32;
            }
        }
        let mut d = Plane::new(w as usize, h as usize);
        for v in 0..h {
            for u in 0..w {
                let s: f64 = ky
                    .iter()
                    .enumerate()
                    .map(|(j, &k)| f64::from(k) * at(&t, u, v + j as isize - ry))
                    .sum();
                d.row_mut(v as usize)[u as usize] = s as f32;
            }
        }
        d
    }

    fn assert_close(got: &Plane, want: &Plane, rel: f32, what: &str) {
        assert_eq!((got.width(), got.height()), (want.width(), want.height()));
        // relative error, with an absolute floor of `rel` for values below 1 gray level
        for (i, (&g, &e)) in got.data().iter().zip(want.data()).enumerate() {
            assert!(
                (g - e).abs() <= rel * e.abs().max(1.0),
                "{what} at {i}: {g} vs {e}"
            );
        }
    }

    #[test]
    fn separable_blur_matches_naive_reference() {
        let (mut t, mut d) = (Plane::default(), Plane::default());
        // widths around the 8-lane block size, kernels as the detectors request (sigma 1.5, 2.0,
        // 2.5), an asymmetric and an even kernel (general path), and the identity
        for (w, h) in [(37usize, 23usize), (8, 8), (3, 17), (1, 1), (61, 2)] {
            let p = noise_plane(w, h, (w * 31 + h) as u64);
            for sigma in [1.5f32, 2.0, 2.5, 0.0] {
                let k = gaussian_kernel(sigma);
                gaussian_blur(&p, sigma, &mut t, &mut d);
                assert_close(
                    &d,
                    &naive_separable(&p, &k, &k),
                    1e-4,
                    &format!("sigma {sigma} {w}x{h}"),
                );
            }
            let (ka, kb) = ([0.1f32, 0.5, 0.2, 0.15, 0.05], [0.25f32, 0.75]);
            convolve_separable(&p, &ka, &kb, &mut t, &mut d);
            assert_close(&d, &naive_separable(&p, &ka, &kb), 1e-4, &format!("asym {w}x{h}"));
            convolve_separable(&p, &kb, &ka, &mut t, &mut d);
            assert_close(&d, &naive_separable(&p, &kb, &ka), 1e-4, &format!("even {w}x{h}"));
        }
    }

    #[test]
    fn ridge_matches_naive_reference() {
        let p = noise_plane(45, 19, 7);
        let (mut t, mut g, mut r) = (Plane::default(), Plane::default(), Plane::default());
        gaussian_blur(&p, 1.0, &mut t, &mut g);
        for cos2 in [0.0f32, 0.75] {
            r.data_mut().fill(f32::NAN); // stale contents must not leak through
            ridge_strength(&g, cos2, &mut r);
            for v in 0..19isize {
                for u in 0..45isize {
                    let want = if u == 0 || v == 0 || u == 44 || v == 18 {
                        0.0
                    } else {
                        let x = |du: isize, dv: isize| g.get(u + du, v + dv).expect("in");
                        let iuu = x(-1, 0) - 2.0 * x(0, 0) + x(1, 0);
                        let ivv = x(0, -1) - 2.0 * x(0, 0) + x(0, 1);
                        let iuv = 0.25 * (x(1, 1) - x(-1, 1) - x(1, -1) + x(-1, -1));
                        let disc = (0.25 * (iuu - ivv) * (iuu - ivv) + iuv * iuv).sqrt();
                        let (l1, l2) = (0.5 * (iuu + ivv) - disc, 0.5 * (iuu + ivv) + disc);
                        let s = -l1 - l2.abs();
                        if s > 0.0 && (cos2 <= 0.0 || -ivv >= cos2 * -l1) {
                            s
                        } else {
                            0.0
                        }
                    };
                    assert_eq!(r.get(u, v), Some(want), "{u} {v}");
                }
            }
        }
    }
}
