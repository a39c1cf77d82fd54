//! Bright decoys: calcifications (compact bright spots with a shadow) and straight
//! specular reflectors (a second line, e.g. a catheter or a fascia plane).

use nalgebra::Vector3;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::grid::BeamGrid;
use super::needle::{apply_shadows, cast_shadow, k_per_sample, no_shadows, splat, Levels};
use super::speckle::Field;
use super::RenderOptions;

/// A bright structure that is not the needle, in the plane frame (mm, in plane).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Decoy {
    /// A calcification: a cluster of strong scatterers in a disc, with an acoustic shadow.
    Calcification {
        /// Centre `(x, y)`, mm.
        center_mm: [f64; 2],
        /// Radius, mm.
        radius_mm: f64,
        /// Peak echo over tissue, dB.
        echo_db: f64,
    },
    /// A straight specular reflector from `from_mm` to `to_mm` with a weak shadow.
    Reflector {
        /// One end `(x, y)`, mm.
        from_mm: [f64; 2],
        /// The other end `(x, y)`, mm.
        to_mm: [f64; 2],
        /// Echo over tissue for a perpendicular beam, dB.
        echo_db: f64,
    },
    /// A curved tissue interface: the cut of the plane through a spherical cap (an organ's
    /// capsule, a fascia, a vessel wall). Specular: each point echoes with
    /// `|normal . beam|^specular_exponent`, the normal being the sphere's 3-D normal (a cap
    /// the plane cuts at a slant turns its echo away from the array).
    Boundary {
        /// Sphere centre in the plane frame `(x, y, z)`, mm (`z`: distance off the plane).
        center_mm: [f64; 3],
        /// Sphere radius, mm.
        radius_mm: f64,
        /// Unit axis of the cap, plane frame: the cap holds the sphere's points whose
        /// outward normal lies within `cap_half_angle_deg` of it.
        cap_axis: [f64; 3],
        /// Half-angle of the cap, degrees.
        cap_half_angle_deg: f64,
        /// Echo over tissue where the beam meets the surface head-on, dB.
        echo_db: f64,
        /// Directivity exponent (tissue interfaces are rougher than a needle: about 1-4).
        specular_exponent: f64,
        /// Fraction of the echo removed behind a head-on part of the interface.
        shadow: f64,
    },
    /// A compact echo: a calcification, or a small point-like reflector, with a chosen shadow.
    Echo {
        /// Centre `(x, y)`, mm.
        center_mm: [f64; 2],
        /// Radius of the disc holding the scatterers, mm.
        radius_mm: f64,
        /// RMS echo of the cluster over tissue, dB (one scatterer: its peak).
        echo_db: f64,
        /// Strong scatterers in the disc (random phases; 1: one point at the centre).
        scatterers: u32,
        /// Fraction of the echo removed behind it (0: none).
        shadow: f64,
    },
    /// A fluid-filled cyst's posterior enhancement: behind the disc, the tissue echo is
    /// stronger by the attenuation the fluid spared (`enhancement_db_per_mm` times the
    /// beam's chord through the disc). The anechoic inside is a region of the tissue map.
    Cyst {
        /// Centre `(x, y)`, mm.
        center_mm: [f64; 2],
        /// Radius of the disc, mm.
        radius_mm: f64,
        /// Enhancement per mm of fluid crossed (round trip), dB/mm.
        enhancement_db_per_mm: f64,
    },
}

impl Decoy {
    /// A random calcification or reflector inside the plane-frame box `extent_mm`
    /// (`[width, height]`), avoiding the top `min_depth_mm`.
    pub fn random(extent_mm: [f64; 2], min_depth_mm: f64, reflector: bool, rng: &mut ChaCha8Rng) -> Self {
        let cx = rng.random_range(0.1..0.9) * extent_mm[0];
        let cy = min_depth_mm + rng.random_range(0.1..0.9) * (extent_mm[1] - min_depth_mm).max(1.0);
        if reflector {
            let len = rng.random_range(0.15..0.4) * extent_mm[0];
            let ang = rng.random_range(-15.0f64..15.0).to_radians();
            let (s, c) = ang.sin_cos();
            Decoy::Reflector {
                from_mm: [cx - 0.5 * len * c, cy - 0.5 * len * s],
                to_mm: [cx + 0.5 * len * c, cy + 0.5 * len * s],
                echo_db: rng.random_range(20.0..28.0),
            }
        } else {
            Decoy::Calcification {
                center_mm: [cx, cy],
                radius_mm: rng.random_range(0.3..1.0),
                echo_db: rng.random_range(22.0..32.0),
            }
        }
    }
}

pub(crate) fn render_decoy(
    specular: &mut Field,
    transmission: &mut [f32],
    grid: &BeamGrid,
    opts: &RenderOptions,
    decoy: &Decoy,
    levels: &Levels,
    rng: &mut ChaCha8Rng,
) {
    let kps = k_per_sample(grid, opts);
    let mut shadows = no_shadows(grid);
    match *decoy {
        Decoy::Boundary { .. } | Decoy::Echo { .. } | Decoy::Cyst { .. } => {
            let mut target = super::clutter::Target {
                specular,
                transmission,
                shadows: &mut shadows,
                kps,
            };
            super::clutter::render_clutter(&mut target, grid, decoy, levels, rng);
        }
        Decoy::Calcification {
            center_mm,
            radius_mm,
            echo_db,
        } => {
            let k = 14;
            let peak = 10f64.powf(echo_db / 20.0) * levels.reference / (k as f64).sqrt();
            for _ in 0..k {
                let rho = radius_mm * rng.random::<f64>().sqrt();
                let ang = rng.random_range(0.0..std::f64::consts::TAU);
                let p = [center_mm[0] + rho * ang.cos(), center_mm[1] + rho * ang.sin()];
                let amp = 2.5 * peak * rng.random_range(0.5..1.0);
                let phase = rng.random_range(0.0..std::f64::consts::TAU);
                splat(specular, grid, kps, grid.beam_at(p), amp, Some(phase));
            }
            let c = grid.beam_at(center_mm);
            cast_shadow(
                &mut shadows,
                grid,
                c,
                radius_mm,
                c[1] + radius_mm / grid.ax_step_mm,
                0.9,
            );
        }
        Decoy::Reflector {
            from_mm,
            to_mm,
            echo_db,
        } => {
            let dv = Vector3::new(to_mm[0] - from_mm[0], to_mm[1] - from_mm[1], 0.0);
            let len = dv.norm();
            if len < 1e-6 {
                return;
            }
            let d = dv / len;
            let density = levels.line_density(echo_db);
            let step = levels.step_mm.max(1e-3);
            let n = (len / step).ceil() as usize;
            for i in 0..=n {
                let t = (i as f64 * step).min(len);
                let p = [from_mm[0] + d.x * t, from_mm[1] + d.y * t];
                let b = grid.beam_dir(p);
                let b3 = Vector3::new(b[0], b[1], 0.0);
                let sin = (b3 - d * b3.dot(&d)).norm();
                let ar = grid.beam_at(p);
                let amp = density * step / grid.lat_step_mm(ar[1]) * sin.powf(opts.specular_exponent);
                splat(specular, grid, kps, ar, amp, None);
                cast_shadow(&mut shadows, grid, ar, 0.5 * step, ar[1] + 1.0, 0.4);
            }
        }
    }
    apply_shadows(transmission, grid, &shadows);
}
