//! Speckle: a complex Gaussian scatterer field convolved with a separable point-spread
//! function (Gaussian-modulated axially, Gaussian laterally; axial sharper than lateral).

use rand::RngCore;

use super::grid::{BeamGrid, GridKind};
use super::tissue::TissueMap;
use super::RenderOptions;

/// A complex field in beam space, row-major by range sample (`r * n_lat + a`).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Field {
    pub n_lat: usize,
    pub n_ax: usize,
    pub re: Vec<f32>,
    pub im: Vec<f32>,
}

impl Field {
    pub fn zeros(n_lat: usize, n_ax: usize) -> Self {
        Self {
            n_lat,
            n_ax,
            re: vec![0.0; n_lat * n_ax],
            im: vec![0.0; n_lat * n_ax],
        }
    }

    pub fn add(&mut self, other: &Field) {
        for (a, b) in self.re.iter_mut().zip(&other.re) {
            *a += *b;
        }
        for (a, b) in self.im.iter_mut().zip(&other.im) {
            *a += *b;
        }
    }
}

/// An approximately standard normal value from one 64-bit draw (Irwin-Hall sum of four
/// 16-bit uniforms; the PSF convolution sums many of them, so the field is Gaussian).
#[inline]
pub(crate) fn fast_normal<R: RngCore>(rng: &mut R) -> f32 {
    let x = rng.next_u64();
    let s = (x & 0xffff) + ((x >> 16) & 0xffff) + ((x >> 32) & 0xffff) + (x >> 48);
    // Mean 2 * 65535, variance 4 * (65536^2 - 1) / 12.
    (s as f32 - 131_070.0) / 37_837.2
}

/// The PSF taps of a grid.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Kernels {
    axial_re: Vec<f32>,
    axial_im: Vec<f32>,
    lateral: Vec<f32>,
}

impl Kernels {
    pub fn new(grid: &BeamGrid, opts: &RenderOptions) -> Self {
        let sa = (opts.axial_sigma_mm / grid.ax_step_mm).max(0.3);
        let ha = (3.0 * sa).ceil() as i64;
        let k = 4.0 * std::f64::consts::PI * grid.ax_step_mm / opts.wavelength_mm.max(1e-3);
        let mut axial_re = Vec::new();
        let mut axial_im = Vec::new();
        for j in -ha..=ha {
            let g = (-0.5 * (j as f64 / sa).powi(2)).exp();
            axial_re.push((g * (k * j as f64).cos()) as f32);
            axial_im.push((g * (k * j as f64).sin()) as f32);
        }
        let sl = grid.lateral_sigma_samples.max(0.3);
        let hl = (3.0 * sl).ceil() as i64;
        let lateral = (-hl..=hl)
            .map(|j| (-0.5 * (j as f64 / sl).powi(2)).exp() as f32)
            .collect();
        Self {
            axial_re,
            axial_im,
            lateral,
        }
    }

    /// RMS envelope of unit-power tissue after the PSF (the 0 dB tissue level).
    pub fn tissue_rms(&self) -> f64 {
        let a: f64 = self
            .axial_re
            .iter()
            .zip(&self.axial_im)
            .map(|(r, i)| (*r as f64).powi(2) + (*i as f64).powi(2))
            .sum();
        let l: f64 = self.lateral.iter().map(|v| (*v as f64).powi(2)).sum();
        (a * l).sqrt()
    }

    /// Sum of the lateral taps (peak gain of a continuous line along the beams' lateral axis).
    pub fn lateral_sum(&self) -> f64 {
        self.lateral.iter().map(|v| *v as f64).sum()
    }

    /// Sum of the axial envelope taps (peak gain of a coherent continuum along the beam).
    pub fn axial_sum(&self) -> f64 {
        self.axial_re
            .iter()
            .zip(&self.axial_im)
            .map(|(r, i)| (*r as f64).hypot(*i as f64))
            .sum()
    }

    /// The field convolved with the axial (complex) then the lateral (real) kernel.
    pub fn convolve(&self, f: &Field) -> Field {
        let (nl, na) = (f.n_lat, f.n_ax);
        let mut tmp = Field::zeros(nl, na);
        let ha = (self.axial_re.len() / 2) as isize;
        for r in 0..na as isize {
            let out = r as usize * nl..(r as usize + 1) * nl;
            let (ore, oim) = (&mut tmp.re[out.clone()], &mut tmp.im[out]);
            for (j, (hr, hi)) in self.axial_re.iter().zip(&self.axial_im).enumerate() {
                let src = r - (j as isize - ha);
                if src < 0 || src >= na as isize {
                    continue;
                }
                let s = src as usize * nl..(src as usize + 1) * nl;
                let (sre, sim) = (&f.re[s.clone()], &f.im[s]);
                for i in 0..nl {
                    ore[i] += hr * sre[i] - hi * sim[i];
                    oim[i] += hr * sim[i] + hi * sre[i];
                }
            }
        }
        let mut out = Field::zeros(nl, na);
        let hl = self.lateral.len() / 2;
        for r in 0..na {
            let row = r * nl..(r + 1) * nl;
            let (sre, sim) = (&tmp.re[row.clone()], &tmp.im[row.clone()]);
            let (ore, oim) = (&mut out.re[row.clone()], &mut out.im[row]);
            for (j, g) in self.lateral.iter().enumerate() {
                // out[i] += g * src[i + j - hl]
                let lo = hl.saturating_sub(j);
                let hi = (nl + hl).saturating_sub(j).min(nl);
                for i in lo..hi {
                    let s = i + j - hl;
                    ore[i] += g * sre[s];
                    oim[i] += g * sim[s];
                }
            }
        }
        out
    }
}

/// Fills `field` with tissue scatterers: complex Gaussian samples scaled by
/// `sqrt(echogenicity) * gain * transmission`. With `fraction < 1` only that fraction of the
/// samples (drawn at random) holds a scatterer, `1 / sqrt(fraction)` stronger: the same mean
/// power, sparser speckle.
#[allow(clippy::needless_range_loop, clippy::too_many_arguments)]
pub(crate) fn fill_tissue<R: RngCore>(
    field: &mut Field,
    transmission: &[f32],
    grid: &BeamGrid,
    tissue: &TissueMap,
    gain: f64,
    fraction: f64,
    rng: &mut R,
) {
    if !gain.is_finite() || gain <= 0.0 {
        return;
    }
    // (fraction 1 draws nothing extra, so fully developed speckle is what it always was)
    let sparse = fraction < 1.0;
    let keep_below = (fraction.clamp(0.0, 1.0) * u32::MAX as f64) as u32;
    let gain = if sparse {
        gain / fraction.max(1e-6).sqrt()
    } else {
        gain
    };
    let nl = grid.n_lat;
    let trig: Vec<(f64, f64)> = match grid.kind {
        GridKind::Convex {
            phi0_rad, dphi_rad, ..
        } => (0..nl)
            .map(|a| (phi0_rad + a as f64 * dphi_rad).sin_cos())
            .collect(),
        GridKind::Linear { .. } => Vec::new(),
    };
    let inv_sqrt2 = std::f32::consts::FRAC_1_SQRT_2;
    let tissue = tissue.prepared();
    for r in 0..grid.n_ax {
        let depth = grid.depth_mm(r as f64);
        for a in 0..nl {
            let idx = r * nl + a;
            let p = match grid.kind {
                GridKind::Linear { .. } => grid.plane_at(a as f64, r as f64),
                GridKind::Convex { apex_mm, r0_mm, .. } => {
                    let rho = r0_mm + r as f64 * grid.ax_step_mm;
                    let (s, c) = trig[a];
                    [apex_mm[0] + rho * s, apex_mm[1] + rho * c]
                }
            };
            let e = tissue.echogenicity(p[0], p[1], depth);
            let mut amp = (e.sqrt() * gain) as f32 * transmission[idx] * inv_sqrt2;
            if sparse && rng.next_u32() >= keep_below {
                amp = 0.0;
            }
            let (g1, g2) = (fast_normal(rng), fast_normal(rng));
            field.re[idx] = amp * g1;
            field.im[idx] = amp * g2;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn fast_normal_has_unit_variance() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let n = 200_000;
        let xs: Vec<f64> = (0..n).map(|_| fast_normal(&mut rng) as f64).collect();
        let m = xs.iter().sum::<f64>() / n as f64;
        let v = xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n as f64;
        assert!(m.abs() < 0.01, "mean {m}");
        assert!((v - 1.0).abs() < 0.02, "variance {v}");
    }
}
