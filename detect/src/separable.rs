//! Separable convolution over row slices, into caller-supplied [`Plane`] buffers: the
//! horizontal pass fills a small ring of rows that the vertical pass reads while they are in
//! cache. Symmetric kernels are folded (one multiply per tap pair); the common radii run fully
//! unrolled, with explicit AVX2 or AVX-512 vectors when the CPU has them (chosen at run time),
//! always with the same operations in the same order, so the results do not depend on the CPU.
//! Borders clamp (edge pixels repeat).

use crate::filters::downsample_row;
#[cfg(target_arch = "x86_64")]
use crate::filters::{simd_level, Simd};
use crate::frame::Plane;

/// Convolves `src` with `kx` along rows and `ky` along columns (odd lengths, centred), using `tmp`
/// for the rows of the intermediate result the vertical pass needs; `dst` is resized to `src`'s size. Borders clamp.
pub fn convolve_separable(src: &Plane, kx: &[f32], ky: &[f32], tmp: &mut Plane, dst: &mut Plane) {
    let (w, h) = (src.width(), src.height());
    convolve_rows(
        w,
        h,
        |v, row| row.copy_from_slice(src.row(v)),
        (kx, ky),
        tmp,
        dst,
        None,
    );
}

/// [`convolve_separable`] of `height` rows of `width` pixels that `fill_row(v, row)` writes (so
/// that an 8-bit frame is converted row by row, inside the horizontal pass, instead of into a
/// whole `f32` plane first). With `half`, each pair of output rows is also averaged into
/// `half` ([`downsample2`]'s row; `half` already sized) as soon as it is final, while in cache.
#[inline(always)]
pub(crate) fn convolve_rows(
    w: usize,
    h: usize,
    fill_row: impl Fn(usize, &mut [f32]),
    (kx, ky): (&[f32], &[f32]),
    tmp: &mut Plane,
    dst: &mut Plane,
    mut half: Option<&mut Plane>,
) {
    dst.resize(w, h);
    if w == 0 || h == 0 {
        return;
    }
    let rx = kx.len() / 2;
    let ry = ky.len() / 2;
    // The horizontal pass fills a ring of the `2 ry + 1` rows the vertical pass needs (a few
    // tens of kilobytes that stay in cache), not a whole intermediate plane.
    let ring = (2 * ry + 1).min(h);
    tmp.resize(w, ring);
    let taps_x = Taps::new(kx);
    let taps_y = Taps::new(ky);
    let mut pad = vec![0.0f32; w + 2 * rx];
    let offs_x: Vec<usize> = (0..kx.len()).collect();
    let mut offs_y = vec![0usize; ky.len()];
    let mut next = 0; // the next source row to filter horizontally
    for v in 0..h {
        // rows up to v + ry (clamped) must be in the ring; rows are filtered once, in order
        let need = (v + ry).min(h - 1);
        while next <= need {
            fill_row(next, &mut pad[rx..rx + w]);
            let (first, last) = (pad[rx], pad[rx + w - 1]);
            pad[..rx].fill(first);
            pad[rx + w..].fill(last);
            taps_x.apply(&pad, &offs_x, tmp.row_mut(next % ring));
            next += 1;
        }
        for (j, o) in offs_y.iter_mut().enumerate() {
            *o = ((v + j).saturating_sub(ry).min(h - 1) % ring) * w;
        }
        taps_y.apply(tmp.data(), &offs_y, dst.row_mut(v));
        if let Some(hp) = half.as_deref_mut() {
            if v % 2 == 1 && v / 2 < hp.height() {
                downsample_row(dst.row(v - 1), dst.row(v), hp.row_mut(v / 2));
            }
        }
    }
}

/// Output pixels computed together on the portable path (two SSE registers; the accumulators
/// stay in registers while all taps are summed, instead of one read-modify-write pass over the
/// row per tap).
const LANES: usize = 8;
/// Output pixels computed together on the AVX2 path (two 256-bit registers).
#[cfg(target_arch = "x86_64")]
const LANES_AVX2: usize = 16;

/// `return $f::<R>(args)` for the radii with an unrolled vector loop (1 to 8); other radii
/// fall through.
#[cfg(target_arch = "x86_64")]
macro_rules! unrolled_radius {
    ($r:expr, $f:ident($($a:expr),*)) => {
        match $r {
            1 => return $f::<1>($($a),*),
            2 => return $f::<2>($($a),*),
            3 => return $f::<3>($($a),*),
            4 => return $f::<4>($($a),*),
            5 => return $f::<5>($($a),*),
            6 => return $f::<6>($($a),*),
            7 => return $f::<7>($($a),*),
            8 => return $f::<8>($($a),*),
            _ => {}
        }
    };
}

/// A 1-D kernel prepared for [`Taps::apply`]: symmetric odd kernels are folded (one multiply per
/// tap pair).
struct Taps<'a> {
    k: &'a [f32],
    symmetric: bool,
    #[cfg(target_arch = "x86_64")]
    avx2: bool,
    #[cfg(target_arch = "x86_64")]
    avx512: bool,
}

impl<'a> Taps<'a> {
    fn new(k: &'a [f32]) -> Self {
        let n = k.len();
        let symmetric = n % 2 == 1 && (0..n / 2).all(|i| k[i] == k[n - 1 - i]);
        Taps {
            k,
            symmetric,
            #[cfg(target_arch = "x86_64")]
            avx2: std::arch::is_x86_feature_detected!("avx2"),
            #[cfg(target_arch = "x86_64")]
            avx512: simd_level() == Simd::Avx512,
        }
    }

    /// `out[u] = sum_j k[j] base[offs[j] + u]`; `offs.len() == k.len()` and every
    /// `offs[j] + out.len() <= base.len()`. Same sums in the same order on every path (no fused
    /// multiply-add), so results do not depend on the CPU.
    fn apply(&self, base: &[f32], offs: &[usize], out: &mut [f32]) {
        #[cfg(target_arch = "x86_64")]
        if self.avx512 {
            // SAFETY: the CPU supports AVX-512F and AVX2 (checked at run time in `Taps::new`).
            unsafe { self.apply_avx512(base, offs, out) };
            return;
        }
        #[cfg(target_arch = "x86_64")]
        if self.avx2 {
            // SAFETY: the CPU supports AVX2 (checked at run time in `Taps::new`).
            unsafe { self.apply_avx2(base, offs, out) };
            return;
        }
        self.apply_lanes::<LANES>(base, offs, out);
    }

    /// [`Taps::apply`] with AVX2: symmetric kernels of the unrolled radii with explicit vectors
    /// (the same products and sums in the same order as [`Taps::symmetric_fixed`], so the same
    /// bits), others through the portable code compiled for AVX2.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn apply_avx2(&self, base: &[f32], offs: &[usize], out: &mut [f32]) {
        let (k, w) = (self.k, out.len());
        let fits = offs.len() == k.len() && offs.iter().all(|&o| o + w <= base.len());
        if self.symmetric && fits {
            // SAFETY (all arms): AVX2 is enabled here, and every row `offs[j]..offs[j] + w` lies
            // within `base` (checked just above).
            unsafe {
                unrolled_radius!(k.len() / 2, symmetric_avx2(k, base, offs, out));
            }
        }
        self.apply_lanes::<LANES_AVX2>(base, offs, out);
    }

    /// [`Taps::apply`] with AVX-512: symmetric kernels of the unrolled radii 32 pixels at a
    /// time (the same products and sums in the same order as [`Taps::symmetric_fixed`], so
    /// the same bits), others through [`Taps::apply_avx2`].
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx2")]
    unsafe fn apply_avx512(&self, base: &[f32], offs: &[usize], out: &mut [f32]) {
        let (k, w) = (self.k, out.len());
        let fits = offs.len() == k.len() && offs.iter().all(|&o| o + w <= base.len());
        if self.symmetric && fits {
            // SAFETY (all arms): AVX-512F is enabled here, and every row `offs[j]..offs[j] + w`
            // lies within `base` (checked just above).
            unsafe {
                unrolled_radius!(k.len() / 2, symmetric_avx512(k, base, offs, out));
            }
        }
        // SAFETY: AVX2 is enabled here.
        unsafe { self.apply_avx2(base, offs, out) }
    }

    #[inline(always)]
    fn apply_lanes<const N: usize>(&self, base: &[f32], offs: &[usize], out: &mut [f32]) {
        if self.symmetric {
            // the common radii get a fully unrolled tap loop with the kernel in registers
            match self.k.len() / 2 {
                1 => return self.symmetric_fixed::<1, N>(base, offs, out),
                2 => return self.symmetric_fixed::<2, N>(base, offs, out),
                3 => return self.symmetric_fixed::<3, N>(base, offs, out),
                4 => return self.symmetric_fixed::<4, N>(base, offs, out),
                5 => return self.symmetric_fixed::<5, N>(base, offs, out),
                6 => return self.symmetric_fixed::<6, N>(base, offs, out),
                7 => return self.symmetric_fixed::<7, N>(base, offs, out),
                8 => return self.symmetric_fixed::<8, N>(base, offs, out),
                _ => {}
            }
        }
        let k = self.k;
        let w = out.len();
        let nb = w - w % N;
        for (b, o) in out[..nb].chunks_exact_mut(N).enumerate() {
            let b = b * N;
            let mut acc = [0.0f32; N];
            for (&j, &kj) in offs.iter().zip(k) {
                let a = &base[j + b..j + b + N];
                for l in 0..N {
                    acc[l] += kj * a[l];
                }
            }
            o.copy_from_slice(&acc);
        }
        for u in nb..w {
            out[u] = offs.iter().zip(k).map(|(&j, &kj)| kj * base[j + u]).sum();
        }
    }

    /// A symmetric kernel of radius `R`: `out = k0 c + sum_j k_j (lo_j + hi_j)` over row slices,
    /// the pair nearest the centre first.
    #[inline(always)]
    fn symmetric_fixed<const R: usize, const N: usize>(&self, base: &[f32], offs: &[usize], out: &mut [f32]) {
        let w = out.len();
        let nb = w - w % N;
        let k = self.k;
        let row = |o: usize| &base[o..o + w];
        let centre = row(offs[R]);
        let lo: [&[f32]; R] = std::array::from_fn(|j| row(offs[R - 1 - j]));
        let hi: [&[f32]; R] = std::array::from_fn(|j| row(offs[R + 1 + j]));
        let kv: [f32; R] = std::array::from_fn(|j| k[R + 1 + j]);
        let k0 = k[R];
        for (b, o) in out[..nb].chunks_exact_mut(N).enumerate() {
            let b = b * N;
            let c = &centre[b..b + N];
            let mut acc = [0.0f32; N];
            for l in 0..N {
                acc[l] = k0 * c[l];
            }
            for j in 0..R {
                let (a, p) = (&lo[j][b..b + N], &hi[j][b..b + N]);
                for l in 0..N {
                    acc[l] += kv[j] * (a[l] + p[l]);
                }
            }
            o.copy_from_slice(&acc);
        }
        for u in nb..w {
            let mut s = k0 * centre[u];
            for j in 0..R {
                s += kv[j] * (lo[j][u] + hi[j][u]);
            }
            out[u] = s;
        }
    }
}

/// Defines `$name::<R>(k, base, offs, out)`: a symmetric kernel `k` of radius `R` over the rows
/// of `base` starting at `offs`, into `out`, with `$lanes`-wide vectors of `$feature`: two
/// vectors at a time, then one, then pixel by pixel. Each pixel is `k0 c + sum_j k_j (lo_j +
/// hi_j)`, the pair nearest the centre first, as in [`Taps::symmetric_fixed`]: the same
/// operations in the same order whatever the vector width, so the same bits.
///
/// Safety of the defined function: `$feature` must be available, `k.len() == offs.len() == 2 R
/// + 1`, and every `offs[j] + out.len() <= base.len()`.
#[cfg(target_arch = "x86_64")]
macro_rules! symmetric_simd {
    ($name:ident, $feature:literal, $lanes:literal, $vec:ident, $set1:ident, $load:ident, $store:ident, $add:ident, $mul:ident) => {
        #[target_feature(enable = $feature)]
        unsafe fn $name<const R: usize>(k: &[f32], base: &[f32], offs: &[usize], out: &mut [f32]) {
            use std::arch::x86_64::{$add, $load, $mul, $set1, $store, $vec};
            const L: usize = $lanes;
            let w = out.len();
            let p = base.as_ptr();
            let k0 = $set1(k[R]);
            let kv: [$vec; R] = std::array::from_fn(|j| $set1(k[R + 1 + j]));
            // SAFETY: the row starts are within `base` (caller's contract).
            let (c, lo, hi) = unsafe {
                let lo: [*const f32; R] = std::array::from_fn(|j| p.add(offs[R - 1 - j]));
                let hi: [*const f32; R] = std::array::from_fn(|j| p.add(offs[R + 1 + j]));
                (p.add(offs[R]), lo, hi)
            };
            let o = out.as_mut_ptr();
            let mut u = 0;
            while u + 2 * L <= w {
                // SAFETY: `u + 2 L <= w`, and every row holds `w` values from its start
                // (caller's contract); unaligned loads and stores.
                unsafe {
                    let mut a0 = $mul(k0, $load(c.add(u)));
                    let mut a1 = $mul(k0, $load(c.add(u + L)));
                    for j in 0..R {
                        let s0 = $add($load(lo[j].add(u)), $load(hi[j].add(u)));
                        let s1 = $add($load(lo[j].add(u + L)), $load(hi[j].add(u + L)));
                        a0 = $add(a0, $mul(kv[j], s0));
                        a1 = $add(a1, $mul(kv[j], s1));
                    }
                    $store(o.add(u), a0);
                    $store(o.add(u + L), a1);
                }
                u += 2 * L;
            }
            if u + L <= w {
                // SAFETY: as above, `u + L <= w`.
                unsafe {
                    let mut a0 = $mul(k0, $load(c.add(u)));
                    for j in 0..R {
                        let s0 = $add($load(lo[j].add(u)), $load(hi[j].add(u)));
                        a0 = $add(a0, $mul(kv[j], s0));
                    }
                    $store(o.add(u), a0);
                }
                u += L;
            }
            for u in u..w {
                let mut acc = k[R] * base[offs[R] + u];
                for j in 0..R {
                    acc += k[R + 1 + j] * (base[offs[R - 1 - j] + u] + base[offs[R + 1 + j] + u]);
                }
                out[u] = acc;
            }
        }
    };
}

#[cfg(target_arch = "x86_64")]
symmetric_simd!(
    symmetric_avx2,
    "avx2",
    8,
    __m256,
    _mm256_set1_ps,
    _mm256_loadu_ps,
    _mm256_storeu_ps,
    _mm256_add_ps,
    _mm256_mul_ps
);
#[cfg(target_arch = "x86_64")]
symmetric_simd!(
    symmetric_avx512,
    "avx512f",
    16,
    __m512,
    _mm512_set1_ps,
    _mm512_loadu_ps,
    _mm512_storeu_ps,
    _mm512_add_ps,
    _mm512_mul_ps
);

#[cfg(test)]
mod tests {
    use super::*;
    use crate::filters::gaussian_kernel;

    /// Every path sums in the same order: the portable path (forced, whatever the CPU) against
    /// the plain sum, and each vector path this CPU has (AVX2, AVX-512) against the portable
    /// one, bit for bit, for symmetric kernels of every unrolled radius and a general kernel,
    /// every row length. The paths that ran and those this CPU lacks are printed.
    #[test]
    fn vector_paths_agree_bit_for_bit() {
        let base: Vec<f32> = (0..600)
            .map(|i| ((i * 37 % 101) as f32).sin() * 50.0 + 60.0)
            .collect();
        let mut kernels: Vec<Vec<f32>> = (1..=9).map(|r| gaussian_kernel(r as f32 / 3.0 + 0.2)).collect();
        kernels.push(vec![0.1, -0.3, 0.9, 0.25, 0.05]);
        // (name, available on this CPU, the flags that force it)
        #[cfg(target_arch = "x86_64")]
        let paths: Vec<(&str, bool, [bool; 2])> = vec![
            ("AVX2", std::arch::is_x86_feature_detected!("avx2"), [true, false]),
            ("AVX-512", simd_level() == Simd::Avx512, [true, true]),
        ];
        #[cfg(not(target_arch = "x86_64"))]
        let paths: Vec<(&str, bool, [bool; 2])> = Vec::new();
        let mut compared = vec![0usize; paths.len()];
        for k in &kernels {
            let offs: Vec<usize> = (0..k.len()).map(|j| j * 13).collect();
            for w in [1usize, 7, 8, 15, 16, 17, 31, 32, 33, 47, 48, 49, 250] {
                let mut t = Taps::new(k);
                #[cfg(target_arch = "x86_64")]
                {
                    (t.avx2, t.avx512) = (false, false);
                }
                let mut portable = vec![0.0f32; w];
                t.apply(&base, &offs, &mut portable);
                for u in 0..w {
                    let want: f32 = offs.iter().zip(k.iter()).map(|(&o, &kj)| kj * base[o + u]).sum();
                    assert!(
                        (portable[u] - want).abs() < 1e-3,
                        "portable, kernel {k:?} width {w}: {u}"
                    );
                }
                #[cfg(target_arch = "x86_64")]
                for (i, (name, available, [avx2, avx512])) in paths.iter().enumerate() {
                    if !available {
                        continue;
                    }
                    (t.avx2, t.avx512) = (*avx2, *avx512);
                    let mut out = vec![0.0f32; w];
                    t.apply(&base, &offs, &mut out);
                    assert_eq!(out, portable, "kernel {k:?} width {w}: {name} vs portable");
                    compared[i] += 1;
                }
            }
        }
        let ran: Vec<String> = paths
            .iter()
            .zip(&compared)
            .map(|((name, available, _), n)| {
                if *available {
                    format!("{name} ({n} cases)")
                } else {
                    format!("{name} not on this CPU")
                }
            })
            .collect();
        eprintln!(
            "separable: portable path checked against the plain sum; against it: {}",
            ran.join(", ")
        );
        for ((name, available, _), n) in paths.iter().zip(&compared) {
            assert!(!available || *n > 0, "{name} available but never compared");
        }
    }
}
