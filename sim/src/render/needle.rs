//! The needle's echoes: a specular echo from the wall nearest the transducer (half a
//! diameter off the axis toward the array), reverberation lines below it (spaced
//! `reverb_spacing_diameters` along the beam), optionally the far wall's echo and a
//! ring-down, an acoustic shadow, and a bevel over which all of them fade toward the tip.
//! The elevation beam profile weights every part of the needle by its distance from the
//! plane.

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
    /// Peak gain of a coherent continuum along the beam (sum of axial envelope taps).
    pub axial_sum: f64,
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

/// Adds a point echo of real amplitude `amp` at fractional beam-space position `ar`,
/// spread bilinearly over the four neighbours with phases corrected to the true range.
/// `phase: None` makes the echo coherent with every other coherent echo (a smooth
/// specular surface seen with a steering-compensated aperture; directivity is modelled
/// by the specular exponent instead); `Some(phi)` gives a scatterer of that phase.
pub(crate) fn splat(
    f: &mut Field,
    grid: &BeamGrid,
    k_per_sample: f64,
    ar: [f64; 2],
    amp: f64,
    phase: Option<f64>,
) {
    let phase = phase.unwrap_or(k_per_sample * ar[1]);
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
    for (a, e) in shadows.iter_mut().enumerate().take(hi as usize + 1).skip(lo) {
        let taper = (hw + 0.5 - (a as f64 - ar[0]).abs()).clamp(0.0, 1.0);
        let s = (strength * taper) as f32;
        if s <= 0.0 {
            continue;
        }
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

/// Ring-down: `source` (coherent wall echoes) smeared along each beam behind the echo by
/// a decaying exponential (one-pole recursion, phase-advanced so it stays coherent), added
/// to `out` with the gain `gain`.
fn add_ring_down(out: &mut Field, source: &Field, grid: &BeamGrid, kps: f64, decay_mm: f64, gain: f64) {
    if gain.is_nan() || gain <= 0.0 || decay_mm.is_nan() || decay_mm <= 0.0 {
        return;
    }
    let alpha = (-grid.ax_step_mm / decay_mm).exp();
    let (c, s) = ((alpha * kps.cos()) as f32, (alpha * kps.sin()) as f32);
    let g = gain as f32;
    let nl = grid.n_lat;
    let mut yr = vec![0.0f32; nl];
    let mut yi = vec![0.0f32; nl];
    for r in 0..grid.n_ax {
        for a in 0..nl {
            let i = r * nl + a;
            out.re[i] += g * yr[a];
            out.im[i] += g * yi[a];
            // y <- alpha * e^{ik} * (y + x)
            let (xr, xi) = (yr[a] + source.re[i], yi[a] + source.im[i]);
            yr[a] = c * xr - s * xi;
            yi[a] = c * xi + s * xr;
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
    let z_max = opts.elevation_extent_mm() + radius;
    let step = levels.step_mm.max(1e-3);
    let density = levels.line_density(opts.needle_echo_db + gain_db);
    let kps = k_per_sample(grid, opts);
    let reverb_gain = 10f64.powf(-opts.reverb_decay_db / 20.0);
    let reverb_step = opts.reverb_spacing_diameters * n.diameter_mm / grid.ax_step_mm;
    let far_wall = opts.far_wall.map(|f| {
        (
            10f64.powf(f.level_db / 20.0),
            f.offset_diameters * n.diameter_mm / grid.ax_step_mm,
        )
    });
    let mut shadows = no_shadows(grid);
    let mut walls = Field::zeros(grid.n_lat, grid.n_ax);
    // Long enough to cross any image: the image diagonals are < 150 mm.
    let n_steps = (250.0 / step) as usize;
    for i in 0..n_steps {
        let behind_tip_mm = i as f64 * step;
        let p = n.axis_point(behind_tip_mm);
        // the bevel: less metal toward the point, a weaker echo and shadow
        let bevel = if opts.tip_falloff_mm > 0.0 {
            (behind_tip_mm / opts.tip_falloff_mm).min(1.0)
        } else {
            1.0
        };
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
        let c = grid.beam_at([p.x, p.y]);
        if !grid.contains(c, 3.0 + radius / grid.ax_step_mm) {
            continue;
        }
        let w_axis = opts.elevation_weight(p.z);
        if sin > 1e-3 {
            let wall = p - perp * (radius / sin);
            let w = opts.elevation_weight(wall.z);
            let ar = grid.beam_at([wall.x, wall.y]);
            let amp = density * step / grid.lat_step_mm(ar[1]) * w * sin.powf(opts.specular_exponent) * bevel;
            if amp > 0.0 {
                splat(specular, grid, kps, ar, amp, None);
                splat(&mut walls, grid, kps, ar, amp, None);
                if let Some((gain, offset)) = far_wall {
                    splat(specular, grid, kps, [ar[0], ar[1] + offset], amp * gain, None);
                }
                let mut ra = amp;
                for k in 1..=opts.reverb_count {
                    ra *= reverb_gain;
                    let rr = [ar[0], ar[1] + k as f64 * reverb_step];
                    splat(specular, grid, kps, rr, ra, None);
                }
            }
        }
        cast_shadow(
            &mut shadows,
            grid,
            c,
            radius,
            c[1] + radius / grid.ax_step_mm,
            opts.shadow_strength * w_axis * bevel,
        );
    }
    apply_shadows(transmission, grid, &shadows);
    if opts.comet_tail {
        let ring_gain = 10f64.powf(opts.ring_down_db / 20.0) / levels.axial_sum.max(1e-9);
        add_ring_down(specular, &walls, grid, kps, opts.ring_down_mm, ring_gain);
    }
}
