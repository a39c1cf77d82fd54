//! Envelope, depth attenuation with time-gain compensation, electronic noise, and log
//! compression to display gray levels.

use rand::RngCore;

use super::grid::BeamGrid;
use super::speckle::{fast_normal, Field};
use super::RenderOptions;

/// Gray levels (0..255, not yet rounded) of a beam-space field, row-major by range sample.
///
/// Echoes lose `attenuation_db_per_mm` and regain `tgc_db_per_mm` per mm of depth; the
/// electronic noise is added before the TGC, so it grows with depth. The tissue level
/// `reference` maps to `tissue_gray`, and `dynamic_range_db` spans the 255 gray levels.
pub(crate) fn to_gray<R: RngCore>(
    field: &Field,
    grid: &BeamGrid,
    opts: &RenderOptions,
    reference: f64,
    rng: &mut R,
) -> Vec<f32> {
    let nl = grid.n_lat;
    let mut out = vec![0.0f32; nl * grid.n_ax];
    let noise0 = reference * 10f64.powf(opts.noise_floor_db / 20.0) * std::f64::consts::FRAC_1_SQRT_2;
    let slope = 255.0 / opts.dynamic_range_db.max(1.0);
    let inv_ref = 1.0 / reference.max(1e-12);
    let (gray0, slope32) = (opts.tissue_gray as f32, slope as f32);
    for r in 0..grid.n_ax {
        let depth = grid.depth_mm(r as f64);
        let tgc = 10f64.powf(opts.tgc_db_per_mm * depth / 20.0);
        let echo_gain = (10f64.powf(-opts.attenuation_db_per_mm * depth / 20.0) * tgc * inv_ref) as f32;
        let noise = (noise0 * tgc * inv_ref) as f32;
        for a in 0..nl {
            let i = r * nl + a;
            let re = field.re[i] * echo_gain + noise * fast_normal(rng);
            let im = field.im[i] * echo_gain + noise * fast_normal(rng);
            let p = (re * re + im * im).max(1e-20);
            // 20 log10(env) = 10 log10(power) = 10 log10(2) log2(power)
            let db = 3.010_3 * fast_log2(p);
            out[i] = (gray0 + db * slope32).clamp(0.0, 255.0);
        }
    }
    out
}

/// `log2(x)` for positive normal `x`, within 1e-4: exponent bits plus the atanh series of
/// the mantissa, `ln m = 2 (t + t^3/3 + t^5/5 + t^7/7)` with `t = (m - 1) / (m + 1)`.
#[inline]
fn fast_log2(x: f32) -> f32 {
    let bits = x.to_bits();
    let e = ((bits >> 23) & 0xff) as i32 - 127;
    let m = f32::from_bits((bits & 0x007f_ffff) | 0x3f80_0000);
    let t = (m - 1.0) / (m + 1.0);
    let t2 = t * t;
    let ln_m = 2.0 * t * (1.0 + t2 * (1.0 / 3.0 + t2 * (0.2 + t2 * (1.0 / 7.0))));
    e as f32 + ln_m * std::f32::consts::LOG2_E
}

#[cfg(test)]
mod tests {
    use super::fast_log2;

    #[test]
    fn fast_log2_is_accurate() {
        for x in [1e-12f32, 0.003, 0.5, 1.0, 1.7, 2.0, 123.4, 9.9e7] {
            assert!((fast_log2(x) - x.log2()).abs() < 2e-4, "{x}");
        }
    }
}
