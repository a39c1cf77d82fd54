//! Strict local maxima of a 3x3 neighbourhood, a row at a time, branch-free (vectorised; AVX2
//! when the CPU has it), as a bit mask whose set bits are walked directly (local maxima are
//! sparse: a flag per pixel would be scanned mostly for zeros).

/// Bit `i % 64` of `bits[i / 64]` is set where `mid[i + 1]` is a strict local maximum of its 3x3
/// neighbourhood in the rows `up`, `mid`, `dn` (ties resolved toward the first in scan order:
/// strictly above the left and upper neighbours, at least the right and lower ones), for
/// `i < n`; `n + 2` pixels per row are read. `bits` is resized to `n.div_ceil(64)` words; bits
/// from `n` on are clear.
pub fn local_max_bits(up: &[f32], mid: &[f32], dn: &[f32], n: usize, bits: &mut Vec<u64>) {
    bits.clear();
    bits.resize(n.div_ceil(64), 0);
    let (up, mid, dn) = (&up[..n + 2], &mid[..n + 2], &dn[..n + 2]);
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2 (checked just above); the rows hold `n + 2` values.
        unsafe { local_max_bits_avx2(up, mid, dn, n, bits) };
        return;
    }
    local_max_bits_portable(up, mid, dn, 0, n, bits);
}

/// Calls `f(i)` for every set bit `i` of `bits`, in increasing order.
pub fn for_each_set_bit(bits: &[u64], mut f: impl FnMut(usize)) {
    for (k, &word) in bits.iter().enumerate() {
        let mut b = word;
        while b != 0 {
            f(64 * k + b.trailing_zeros() as usize);
            b &= b - 1;
        }
    }
}

/// Whether `mid[i + 1]` is a strict local maximum (the test of [`local_max_bits`]).
#[inline(always)]
fn is_local_max(up: &[f32], mid: &[f32], dn: &[f32], i: usize) -> bool {
    let c = mid[i + 1];
    c > mid[i]
        && c > up[i]
        && c > up[i + 1]
        && c > up[i + 2]
        && c >= mid[i + 2]
        && c >= dn[i]
        && c >= dn[i + 1]
        && c >= dn[i + 2]
}

/// The bits of `i` in `from..n` (scalar; the AVX2 path's remainder and the portable path).
fn local_max_bits_portable(up: &[f32], mid: &[f32], dn: &[f32], from: usize, n: usize, bits: &mut [u64]) {
    for i in from..n {
        if is_local_max(up, mid, dn, i) {
            bits[i / 64] |= 1 << (i % 64);
        }
    }
}

/// [`local_max_bits`] with AVX2: eight pixels per compare, their bits from one movemask, eight
/// movemasks to a word built in a register.
///
/// # Safety
/// AVX2 must be available; `up`, `mid` and `dn` hold at least `n + 2` values and `bits` at least
/// `n.div_ceil(64)` words, all clear.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn local_max_bits_avx2(up: &[f32], mid: &[f32], dn: &[f32], n: usize, bits: &mut [u64]) {
    let words = n / 64;
    for (k, word) in bits[..words].iter_mut().enumerate() {
        let mut acc = 0u64;
        for j in 0..8 {
            // SAFETY: AVX2 (caller); `64 k + 8 j + 8 <= 64 words <= n`.
            acc |= unsafe { local_max_mask8(up, mid, dn, 64 * k + 8 * j) } << (8 * j);
        }
        *word = acc;
    }
    let nb = n - n % 8;
    let mut i = 64 * words;
    while i < nb {
        // SAFETY: AVX2 (caller); `i + 8 <= n`.
        let mask = unsafe { local_max_mask8(up, mid, dn, i) };
        // eight-bit groups never straddle a word (64 is a multiple of 8)
        bits[i / 64] |= mask << (i % 64);
        i += 8;
    }
    let rest = n - nb;
    if rest > 0 && n >= 8 {
        // the last `rest` pixels: the eight ending at `n`, less those done already (all in the
        // word of `nb`: `nb % 64 + rest <= 64`)
        // SAFETY: AVX2 (caller); `n - 8 + 10 <= n + 2`.
        let mask = unsafe { local_max_mask8(up, mid, dn, n - 8) } >> (8 - rest);
        bits[nb / 64] |= mask << (nb % 64);
    } else {
        local_max_bits_portable(up, mid, dn, nb, n, bits);
    }
}

/// The bits of `i..i + 8` of [`local_max_bits`] (bit `j` for `i + j`).
///
/// # Safety
/// AVX2 must be available; `up`, `mid` and `dn` hold at least `i + 10` values.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn local_max_mask8(up: &[f32], mid: &[f32], dn: &[f32], i: usize) -> u64 {
    use std::arch::x86_64::{
        _mm256_and_ps, _mm256_cmp_ps, _mm256_loadu_ps, _mm256_movemask_ps, _CMP_GE_OQ, _CMP_GT_OQ,
    };
    debug_assert!(i + 10 <= up.len().min(mid.len()).min(dn.len()));
    let (a, m, d) = (up.as_ptr(), mid.as_ptr(), dn.as_ptr());
    // SAFETY: `i + 8 + 2` values of each row (caller's contract); unaligned loads.
    unsafe {
        let c = _mm256_loadu_ps(m.add(i + 1));
        let gt = |p: *const f32| _mm256_cmp_ps::<_CMP_GT_OQ>(c, _mm256_loadu_ps(p));
        let ge = |p: *const f32| _mm256_cmp_ps::<_CMP_GE_OQ>(c, _mm256_loadu_ps(p));
        let above = _mm256_and_ps(
            _mm256_and_ps(gt(m.add(i)), gt(a.add(i))),
            _mm256_and_ps(gt(a.add(i + 1)), gt(a.add(i + 2))),
        );
        let below = _mm256_and_ps(
            _mm256_and_ps(ge(m.add(i + 2)), ge(d.add(i))),
            _mm256_and_ps(ge(d.add(i + 1)), ge(d.add(i + 2))),
        );
        _mm256_movemask_ps(_mm256_and_ps(above, below)) as u32 as u64
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_rng::Rng;

    fn set_bits(bits: &[u64]) -> Vec<usize> {
        let mut v = Vec::new();
        for_each_set_bit(bits, |i| v.push(i));
        v
    }

    #[test]
    fn strict_maxima_with_ties_to_the_first_in_scan_order() {
        // 3 rows of 7: a peak at column 2; a plateau of two equal values at columns 4 and 5
        let up = [0.0f32, 1.0, 2.0, 1.0, 0.0, 0.0, 0.0];
        let mid = [0.0f32, 2.0, 5.0, 2.0, 3.0, 3.0, 0.0];
        let dn = [0.0f32, 1.0, 2.0, 1.0, 0.0, 0.0, 0.0];
        let mut bits = vec![u64::MAX; 3];
        local_max_bits(&up, &mid, &dn, 5, &mut bits);
        // bit i is about mid[i + 1]: the peak (column 2) and the first of the tie (column 4)
        assert_eq!(bits, [0b01010]);
        assert_eq!(set_bits(&bits), [1, 3]);
        // equal to the pixel above: not a strict maximum
        let up2 = [0.0f32, 1.0, 5.0, 1.0, 0.0, 0.0, 0.0];
        local_max_bits(&up2, &mid, &dn, 5, &mut bits);
        assert_eq!(set_bits(&bits), [3]);
    }

    /// Each path against the scalar test of every pixel: the portable path (forced, whatever
    /// the CPU) and the AVX2 path where the CPU has it, each called directly; the paths that ran
    /// are printed.
    #[test]
    fn vector_path_matches_the_scalar_test_on_every_length() {
        // coarse levels make ties and plateaus common; NaN is never a maximum
        let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
        #[cfg(target_arch = "x86_64")]
        let avx2 = std::arch::is_x86_feature_detected!("avx2");
        #[cfg(not(target_arch = "x86_64"))]
        let avx2 = false;
        let mut cases = 0;
        for n in [0usize, 1, 7, 8, 9, 63, 64, 65, 127, 128, 129, 130, 193, 638] {
            let mut row = || -> Vec<f32> {
                (0..n + 2)
                    .map(|_| {
                        let x = rng.next();
                        if x < 0.01 {
                            f32::NAN
                        } else {
                            (x * 4.0).floor() as f32
                        }
                    })
                    .collect()
            };
            let (up, mid, dn) = (row(), row(), row());
            let want: Vec<usize> = (0..n).filter(|&i| is_local_max(&up, &mid, &dn, i)).collect();
            let mut portable = vec![0u64; n.div_ceil(64)];
            local_max_bits_portable(&up, &mid, &dn, 0, n, &mut portable);
            assert_eq!(set_bits(&portable), want, "portable, n = {n}");
            #[cfg(target_arch = "x86_64")]
            if avx2 {
                let mut bits = vec![0u64; n.div_ceil(64)];
                // SAFETY: the CPU has AVX2 (checked above); the rows hold n + 2 values and
                // `bits` n.div_ceil(64) clear words.
                unsafe { local_max_bits_avx2(&up, &mid, &dn, n, &mut bits) };
                assert_eq!(bits, portable, "AVX2, n = {n}");
            }
            // and the dispatching entry point, whichever path it takes here
            let mut bits = Vec::new();
            local_max_bits(&up, &mid, &dn, n, &mut bits);
            assert_eq!(bits, portable, "local_max_bits, n = {n}");
            cases += 1;
        }
        eprintln!(
            "peaks: portable path checked in {cases} cases; AVX2 {}",
            if avx2 {
                "checked against it"
            } else {
                "not on this CPU"
            }
        );
    }
}
