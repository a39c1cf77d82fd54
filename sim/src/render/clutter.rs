//! Tissue clutter of the randomised appearance: curved specular interfaces (the cut of the
//! plane through a spherical cap), compact echoes with or without a shadow, and the posterior
//! enhancement of fluid-filled cysts.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::decoys::Decoy;
use super::grid::BeamGrid;
use super::needle::{cast_shadow, splat, BeamShadows, Levels};
use super::speckle::Field;

/// Where a decoy renders: the coherent echoes, the tissue transmission, the shadows (applied by
/// the caller) and the phase advance per range sample.
pub(crate) struct Target<'a> {
    pub specular: &'a mut Field,
    pub transmission: &'a mut [f32],
    pub shadows: &'a mut BeamShadows,
    pub kps: f64,
}

/// Adds a [`Decoy::Boundary`], [`Decoy::Echo`] or [`Decoy::Cyst`] to the frame (other kinds
/// are left to [`super::decoys::render_decoy`], which calls this and applies the shadows).
pub(crate) fn render_clutter(
    t: &mut Target,
    grid: &BeamGrid,
    decoy: &Decoy,
    levels: &Levels,
    rng: &mut ChaCha8Rng,
) {
    let kps = t.kps;
    match *decoy {
        Decoy::Boundary {
            center_mm,
            radius_mm,
            cap_axis,
            cap_half_angle_deg,
            echo_db,
            specular_exponent,
            shadow,
        } => {
            let [cx, cy, cz] = center_mm;
            let big_r = radius_mm.max(1e-3);
            if cz.abs() >= big_r {
                return;
            }
            // the plane cuts the sphere in a circle of radius r about (cx, cy)
            let r = (big_r * big_r - cz * cz).sqrt();
            let cap_cos = cap_half_angle_deg.to_radians().cos();
            let density = levels.line_density(echo_db);
            let step = levels.step_mm.max(1e-3);
            let n = (std::f64::consts::TAU * r / step).ceil().max(8.0) as usize;
            let dphi = std::f64::consts::TAU / n as f64;
            for k in 0..n {
                let (s, c) = (k as f64 * dphi).sin_cos();
                // outward 3-D normal of the sphere at the cut point (plane frame)
                let normal = [r * c / big_r, r * s / big_r, -cz / big_r];
                let in_cap = normal[0] * cap_axis[0] + normal[1] * cap_axis[1] + normal[2] * cap_axis[2];
                if in_cap < cap_cos {
                    continue;
                }
                let p = [cx + r * c, cy + r * s];
                let ar = grid.beam_at(p);
                if !grid.contains(ar, 2.0) {
                    continue;
                }
                let b = grid.beam_dir(p);
                let facing = (normal[0] * b[0] + normal[1] * b[1]).abs();
                let directivity = facing.powf(specular_exponent.max(0.0));
                // arc length per sample is r * dphi
                let amp = density * r * dphi / grid.lat_step_mm(ar[1]) * directivity;
                if amp <= 0.0 {
                    continue;
                }
                splat(t.specular, grid, kps, ar, amp, None);
                cast_shadow(
                    t.shadows,
                    grid,
                    ar,
                    0.5 * r * dphi,
                    ar[1] + 1.0,
                    shadow * directivity,
                );
            }
        }
        Decoy::Echo {
            center_mm,
            radius_mm,
            echo_db,
            scatterers,
            shadow,
        } => {
            let k = scatterers.max(1);
            let amp = 10f64.powf(echo_db / 20.0) * levels.reference / f64::from(k).sqrt();
            for _ in 0..k {
                let (p, phase) = if k == 1 {
                    (center_mm, None)
                } else {
                    let rho = radius_mm * rng.random::<f64>().sqrt();
                    let ang = rng.random_range(0.0..std::f64::consts::TAU);
                    let p = [center_mm[0] + rho * ang.cos(), center_mm[1] + rho * ang.sin()];
                    (p, Some(rng.random_range(0.0..std::f64::consts::TAU)))
                };
                splat(t.specular, grid, kps, grid.beam_at(p), amp, phase);
            }
            let c = grid.beam_at(center_mm);
            let half = radius_mm.max(0.5 * grid.lat_step_mm(c[1]));
            cast_shadow(
                t.shadows,
                grid,
                c,
                half,
                c[1] + radius_mm / grid.ax_step_mm,
                shadow,
            );
        }
        Decoy::Cyst {
            center_mm,
            radius_mm,
            enhancement_db_per_mm,
        } => enhance_behind(t.transmission, grid, center_mm, radius_mm, enhancement_db_per_mm),
        Decoy::Calcification { .. } | Decoy::Reflector { .. } => {}
    }
}

/// Posterior enhancement of a disc: every beam crossing it gains
/// `db_per_mm * chord` behind its exit (a 3-sample ramp), at most 12 dB.
fn enhance_behind(
    transmission: &mut [f32],
    grid: &BeamGrid,
    center: [f64; 2],
    radius_mm: f64,
    db_per_mm: f64,
) {
    if radius_mm <= 0.0 || db_per_mm <= 0.0 {
        return;
    }
    let nl = grid.n_lat;
    for a in 0..nl {
        let p0 = grid.plane_at(a as f64, 0.0);
        let b = grid.beam_dir(grid.plane_at(a as f64, (grid.n_ax / 2) as f64));
        let (dx, dy) = (center[0] - p0[0], center[1] - p0[1]);
        let along = dx * b[0] + dy * b[1];
        let off2 = dx * dx + dy * dy - along * along;
        if off2 >= radius_mm * radius_mm {
            continue;
        }
        let half = (radius_mm * radius_mm - off2).sqrt();
        let exit_r = ((along + half) / grid.ax_step_mm) as f32;
        let gain = 10f64.powf((db_per_mm * 2.0 * half).min(12.0) / 20.0) as f32;
        let lo = exit_r.floor().max(0.0) as usize;
        for r in lo..grid.n_ax {
            let ramp = ((r as f32 - exit_r) / 3.0).clamp(0.0, 1.0);
            transmission[r * nl + a] *= 1.0 + (gain - 1.0) * ramp;
        }
    }
}
