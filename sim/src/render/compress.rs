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
            // 20 log10(env) = 10 log10(power)
            let db = 10.0 * p.log10() as f64;
            out[i] = (opts.tissue_gray + db * slope).clamp(0.0, 255.0) as f32;
        }
    }
    out
}
