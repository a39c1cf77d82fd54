//! Strict local maxima of a 3x3 neighbourhood, a row at a time, branch-free (vectorised; AVX2
//! when the CPU has it).

/// `flags[i] = 1` where `mid[i + 1]` is a strict local maximum of its 3x3 neighbourhood in the
/// rows `up`, `mid`, `dn` (ties resolved toward the first in scan order: strictly above the
/// left and upper neighbours, at least the right and lower ones), else 0; `flags.len() + 2`
/// pixels per row.
pub fn local_max_flags(up: &[f32], mid: &[f32], dn: &[f32], flags: &mut [u32]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2 (checked just above).
        unsafe { local_max_flags_avx2(up, mid, dn, flags) };
        return;
    }
    local_max_flags_portable(up, mid, dn, flags);
}

/// [`local_max_flags`] compiled for AVX2 (the same code; 8 pixels per compare).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn local_max_flags_avx2(up: &[f32], mid: &[f32], dn: &[f32], flags: &mut [u32]) {
    local_max_flags_portable(up, mid, dn, flags);
}

#[inline(always)]
fn local_max_flags_portable(up: &[f32], mid: &[f32], dn: &[f32], flags: &mut [u32]) {
    let n = flags.len();
    let (m0, m1, m2) = (&mid[..n], &mid[1..n + 1], &mid[2..n + 2]);
    let (a0, a1, a2) = (&up[..n], &up[1..n + 1], &up[2..n + 2]);
    let (b0, b1, b2) = (&dn[..n], &dn[1..n + 1], &dn[2..n + 2]);
    for i in 0..n {
        let c = m1[i];
        // (32-bit 0/1 arithmetic rather than `&&`: no branches and no narrowing of the compare
        // masks, so the loop vectorises)
        let above = u32::from(c > m0[i]) & u32::from(c > a0[i]) & u32::from(c > a1[i]) & u32::from(c > a2[i]);
        let below =
            u32::from(c >= m2[i]) & u32::from(c >= b0[i]) & u32::from(c >= b1[i]) & u32::from(c >= b2[i]);
        flags[i] = above & below;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn strict_maxima_with_ties_to_the_first_in_scan_order() {
        // 3 rows of 7: a peak at column 2; a plateau of two equal values at columns 4 and 5
        let up = [0.0f32, 1.0, 2.0, 1.0, 0.0, 0.0, 0.0];
        let mid = [0.0f32, 2.0, 5.0, 2.0, 3.0, 3.0, 0.0];
        let dn = [0.0f32, 1.0, 2.0, 1.0, 0.0, 0.0, 0.0];
        let mut flags = [9u32; 5];
        local_max_flags(&up, &mid, &dn, &mut flags);
        // flags[i] is about mid[i + 1]: the peak (column 2) and the first of the tie (column 4)
        assert_eq!(flags, [0, 1, 0, 1, 0]);
        // equal to the pixel above: not a strict maximum
        let up2 = [0.0f32, 1.0, 5.0, 1.0, 0.0, 0.0, 0.0];
        local_max_flags(&up2, &mid, &dn, &mut flags);
        assert_eq!(flags[1], 0);
    }
}
