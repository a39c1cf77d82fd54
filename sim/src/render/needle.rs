//! The needle's echoes: a specular echo from the wall nearest the transducer (half a
//! diameter off the axis toward the array), reverberation lines below it spaced one
//! diameter along the beam, and an acoustic shadow. The elevation beam profile weights
//! every part of the needle by its distance from the plane.

use nalgebra::Vector3;

use super::grid::BeamGrid;
use super::speckle::Field;
use super::{PlaneNeedle, RenderOptions};

/// Amplitude scales of a frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Levels {
    /// Tissue RMS envelope (0 dB).
    pub reference: f64,
    /// Peak gain of a continuous lateral line per unit density (sum of lateral taps).
    pub lateral_sum: f64,
    /// Sampling step along reflectors, mm.
    pub step_mm: f64,
}

impl Levels {
    /// Amplitude per lateral beam sample of a line whose peak is `db` over tissue.
    pub fn line_density(&self, db: f64) -> f64 {
        10f64.powf(db / 20.0) * self.reference / self.lateral_sum.max(1e-9)
    }
}

/// A shadow per beam: range sample where it starts and the fraction of echo removed.
pub(crate) type BeamShadows = Vec<(f32, f32)>;

pub(crate) fn no_shadows(grid: &BeamGrid) -> BeamShadows {
    vec![(f32::INFINITY, 0.0); grid.n_lat]
}

/// Adds a point echo of real amplitude `amp` and phase `phase` at fractional beam-space
/// position `ar`, spread bilinearly over the four neighbours with phases corrected to the
/// true range so the axial PSF stays coherent.
pub(crate) fn splat(f: &mut Field, grid: &BeamGrid, k_per_sample: f64, ar: [f64; 2], amp: f64, phase: f64) {
    let (a0, r0) = (ar[0].floor(), ar[1].floor());
    let (fa, fr) = (ar[0] - a0, ar[1] - r0);
    for (da, wa) in [(0.0, 1.0 - fa), (1.0, fa)] {
        let a = a0 + da;
        if a < 0.0 || a >= grid.n_lat as f64 || wa <= 0.0 {
            continue;
        }
        for (dr, wr) in [(0.0, 1.0 - fr), (1.0, fr)] {
            let r = r0 + dr;
            if r < 0.0 || r >= grid.n_ax as f64 || wr <= 0.0 {
                continue;
            }
            let ph = phase + k_per_sample * (r - ar[1]);
            let w = amp * wa * wr;
            let idx = r as usize * grid.n_lat + a as usize;
            f.re[idx] += (w * ph.cos()) as f32;
            f.im[idx] += (w * ph.sin()) as f32;
        }
    }
}

/// Phase advance of the echo per range sample (round trip).
pub(crate) fn k_per_sample(grid: &BeamGrid, opts: &RenderOptions) -> f64 {
    4.0 * std::f64::consts::PI * grid.ax_step_mm / opts.wavelength_mm.max(1e-3)
}

/// Records a shadow of `strength` cast by an occluder of lateral half-width
/// `half_width_mm` centred at beam-space `ar`, starting at range sample `start_r`.
pub(crate) fn cast_shadow(
    shadows: &mut BeamShadows,
    grid: &BeamGrid,
    ar: [f64; 2],
    half_width_mm: f64,
    start_r: f64,
    strength: f64,
) {
    if strength <= 0.01 {
        return;
    }
    let hw = half_width_mm / grid.lat_step_mm(ar[1]);
    let lo = (ar[0] - hw - 1.0).floor().max(0.0) as usize;
    let hi = (ar[0] + hw + 1.0).ceil().min(grid.n_lat as f64 - 1.0);
    if hi < 0.0 {
        return;
    }
    for a in lo..=hi as usize {
        let taper = (hw + 0.5 - (a as f64 - ar[0]).abs()).clamp(0.0, 1.0);
        let s = (strength * taper) as f32;
        if s <= 0.0 {
            continue;
        }
        let e = &mut shadows[a];
        e.0 = e.0.min(start_r as f32);
        e.1 = e.1.max(s);
    }
}

/// Multiplies the transmission map by the shadows (a short ramp at the shadow's start).
pub(crate) fn apply_shadows(transmission: &mut [f32], grid: &BeamGrid, shadows: &BeamShadows) {
    for (a, &(start, s)) in shadows.iter().enumerate() {
        if s <= 0.0 || !start.is_finite() {
            continue;
        }
        let r_lo = start.floor().max(0.0) as usize;
        for r in r_lo..grid.n_ax {
            let ramp = ((r as f32 - start) / 3.0).clamp(0.0, 1.0);
            transmission[r * grid.n_lat + a] *= 1.0 - s.min(1.0) * ramp;
        }
    }
}

/// Adds the needle's echoes to `specular` and its shadow to `transmission`.
pub(crate) fn render_needle(
    specular: &mut Field,
    transmission: &mut [f32],
    grid: &BeamGrid,
    opts: &RenderOptions,
    n: &PlaneNeedle,
    levels: &Levels,
    gain_db: f64,
) {
    let radius = 0.5 * n.diameter_mm.max(0.0);
    let d = n.direction.into_inner();
    let z_max = 4.0 * opts.elevation_sigma_mm + radius;
    let step = levels.step_mm.max(1e-3);
    let density = levels.line_density(opts.needle_echo_db + gain_db);
    let kps = k_per_sample(grid, opts);
    let reverb_gain = 10f64.powf(-opts.reverb_decay_db / 20.0);
    let reverb_step = n.diameter_mm / grid.ax_step_mm;
    let mut shadows = no_shadows(grid);
    // Long enough to cross any image: the image diagonals are < 150 mm.
    let n_steps = (250.0 / step) as usize;
    for i in 0..n_steps {
        let p = n.axis_point(i as f64 * step);
        if p.z.abs() > z_max {
            // Moving away from the plane for good once beyond the slab.
            if (p.z * d.z) < 0.0 && i > 0 {
                break;
            }
            continue;
        }
        let b = grid.beam_dir([p.x, p.y]);
        let b3 = Vector3::new(b[0], b[1], 0.0);
        let perp = b3 - d * b3.dot(&d);
        let sin = perp.norm();
        let c = grid.from_plane([p.x, p.y]);
        if !grid.contains(c, 3.0 + radius / grid.ax_step_mm) {
            continue;
        }
        let w_axis = opts.elevation_weight(p.z);
        if sin > 1e-3 {
            let wall = p - perp * (radius / sin);
            let w = opts.elevation_weight(wall.z);
            let ar = grid.from_plane([wall.x, wall.y]);
            let amp = density * step / grid.lat_step_mm(ar[1]) * w * sin.powf(opts.specular_exponent);
            if amp > 0.0 {
                splat(specular, grid, kps, ar, amp, 0.0);
                let mut ra = amp;
                for k in 1..=opts.reverb_count {
                    ra *= reverb_gain;
                    let rr = [ar[0], ar[1] + k as f64 * reverb_step];
                    splat(specular, grid, kps, rr, ra, 0.0);
                }
            }
        }
        cast_shadow(
            &mut shadows,
            grid,
            c,
            radius,
            c[1] + radius / grid.ax_step_mm,
            opts.shadow_strength * w_axis,
        );
    }
    apply_shadows(transmission, grid, &shadows);
}
