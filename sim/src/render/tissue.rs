//! Tissue echogenicity maps in a plane's metric frame (mm): background, a bright
//! near-field layer (rectal wall), and elliptic regions (a hypoechoic prostate-like
//! gland with a bright capsule, small lesions).

use rand::Rng;
use serde::{Deserialize, Serialize};

/// An elliptic region of the tissue map (plane frame, mm).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Ellipse {
    /// Centre `(x, y)`, mm.
    pub center_mm: [f64; 2],
    /// Semi-axes along the rotated x and y, mm.
    pub semi_axes_mm: [f64; 2],
    /// Rotation of the first semi-axis from `+x` toward `+y`, degrees.
    pub angle_deg: f64,
    /// Relative scattering power inside (1 = background tissue).
    pub echogenicity: f64,
    /// Relative scattering power of the boundary (capsule); 0 for none.
    pub capsule_echogenicity: f64,
    /// Capsule thickness, mm.
    pub capsule_mm: f64,
}

/// Echogenicity (relative scattering power) over a plane.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TissueMap {
    /// Scattering power of the background tissue.
    pub background: f64,
    /// Thickness of the bright near-field layer (rectal wall) below the array surface, mm (0: none).
    pub near_field_mm: f64,
    /// Scattering power of the near-field layer.
    pub near_field_echogenicity: f64,
    /// Regions, later ones drawn over earlier ones.
    pub regions: Vec<Ellipse>,
}

impl TissueMap {
    /// Uniform tissue of the given scattering power (0: water).
    pub fn uniform(echogenicity: f64) -> Self {
        Self {
            background: echogenicity,
            near_field_mm: 0.0,
            near_field_echogenicity: 1.0,
            regions: Vec::new(),
        }
    }

    /// A random prostate-like scene over a plane of `extent_mm = [width, height]`:
    /// a hypoechoic gland (about 0.35) with a bright capsule, centred near
    /// `gland_center_mm`, two to four small lesions, and a bright near-field layer.
    pub fn random_prostate<R: Rng>(extent_mm: [f64; 2], gland_center_mm: [f64; 2], rng: &mut R) -> Self {
        let mut regions = Vec::new();
        let gland = Ellipse {
            center_mm: [
                gland_center_mm[0] + rng.random_range(-4.0..4.0),
                gland_center_mm[1] + rng.random_range(-3.0..3.0),
            ],
            semi_axes_mm: [
                (0.32 * extent_mm[0]) * rng.random_range(0.85..1.15),
                (0.27 * extent_mm[1]) * rng.random_range(0.85..1.15),
            ],
            angle_deg: rng.random_range(-8.0..8.0),
            echogenicity: rng.random_range(0.3..0.45),
            capsule_echogenicity: rng.random_range(2.5..4.0),
            capsule_mm: rng.random_range(0.8..1.4),
        };
        regions.push(gland);
        let n = rng.random_range(2..=4);
        for _ in 0..n {
            let e = match rng.random_range(0..3) {
                0 => rng.random_range(0.05..0.2),
                1 => rng.random_range(0.5..0.8),
                _ => rng.random_range(1.5..2.5),
            };
            regions.push(Ellipse {
                center_mm: [
                    rng.random_range(0.05..0.95) * extent_mm[0],
                    rng.random_range(0.1..0.95) * extent_mm[1],
                ],
                semi_axes_mm: [rng.random_range(2.0..7.0), rng.random_range(1.5..5.0)],
                angle_deg: rng.random_range(-90.0..90.0),
                echogenicity: e,
                capsule_echogenicity: 0.0,
                capsule_mm: 0.0,
            });
        }
        Self {
            background: 1.0,
            near_field_mm: rng.random_range(1.5..3.0),
            near_field_echogenicity: rng.random_range(1.6..2.4),
            regions,
        }
    }

    /// Scattering power at plane point `(x, y)` (mm), `depth_mm` below the array surface.
    pub fn echogenicity(&self, x: f64, y: f64, depth_mm: f64) -> f64 {
        self.prepared().echogenicity(x, y, depth_mm)
    }

    /// The map with its regions' trigonometry precomputed, for evaluation per sample.
    pub(crate) fn prepared(&self) -> PreparedTissue {
        PreparedTissue {
            background: self.background,
            near_field_mm: self.near_field_mm,
            near_field_echogenicity: self.near_field_echogenicity,
            regions: self
                .regions
                .iter()
                .map(|r| {
                    let (s, c) = r.angle_deg.to_radians().sin_cos();
                    let (a, b) = (r.semi_axes_mm[0].max(1e-3), r.semi_axes_mm[1].max(1e-3));
                    let h = 0.5 * r.capsule_mm;
                    PreparedEllipse {
                        cx: r.center_mm[0],
                        cy: r.center_mm[1],
                        c,
                        s,
                        inv_a: 1.0 / a,
                        inv_b: 1.0 / b,
                        min_ab: a.min(b),
                        // Beyond this distance outside, neither the blend nor the capsule matter.
                        reach_mm: 0.5
                            + if r.capsule_echogenicity > 0.0 && h > 0.0 {
                                4.0 * h
                            } else {
                                0.0
                            },
                        e: r.echogenicity,
                        cap_e: if h > 0.0 { r.capsule_echogenicity } else { 0.0 },
                        inv_h: if h > 0.0 { 1.0 / h } else { 0.0 },
                    }
                })
                .collect(),
        }
    }
}

#[derive(Debug, Clone, Copy)]
pub(crate) struct PreparedEllipse {
    cx: f64,
    cy: f64,
    c: f64,
    s: f64,
    inv_a: f64,
    inv_b: f64,
    min_ab: f64,
    reach_mm: f64,
    e: f64,
    cap_e: f64,
    inv_h: f64,
}

/// A [`TissueMap`] ready for fast evaluation.
#[derive(Debug, Clone)]
pub(crate) struct PreparedTissue {
    background: f64,
    near_field_mm: f64,
    near_field_echogenicity: f64,
    regions: Vec<PreparedEllipse>,
}

impl PreparedTissue {
    /// Scattering power at plane point `(x, y)` (mm), `depth_mm` below the array surface.
    #[inline]
    pub fn echogenicity(&self, x: f64, y: f64, depth_mm: f64) -> f64 {
        let mut e = self.background;
        if self.near_field_mm > 0.0 && depth_mm >= 0.0 && depth_mm < self.near_field_mm {
            e = self.near_field_echogenicity;
        }
        for r in &self.regions {
            let (dx, dy) = (x - r.cx, y - r.cy);
            let xr = (r.c * dx + r.s * dy) * r.inv_a;
            let yr = (-r.s * dx + r.c * dy) * r.inv_b;
            let q2 = xr * xr + yr * yr;
            // Quick reject: far outside (q - 1) * min_ab > reach.
            let lim = 1.0 + r.reach_mm / r.min_ab;
            if q2 > lim * lim {
                continue;
            }
            // Approximate signed distance to the boundary (mm), negative inside.
            let dist = (q2.sqrt() - 1.0) * r.min_ab;
            if dist < 0.5 {
                let t = (0.5 - dist).clamp(0.0, 1.0);
                e += (r.e - e) * t;
            }
            if r.cap_e > 0.0 {
                let z = dist * r.inv_h;
                if z.abs() < 4.0 {
                    let g = (-0.5 * z * z).exp();
                    e = e.max(r.cap_e * g + e * (1.0 - g));
                }
            }
        }
        e.max(0.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn gland_is_darker_inside_and_capsule_brighter() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut t = TissueMap::random_prostate([80.0, 60.0], [40.0, 30.0], &mut rng);
        t.regions.truncate(1);
        let g = t.regions[0];
        let inside = t.echogenicity(g.center_mm[0], g.center_mm[1], 30.0);
        assert!(inside < 0.5, "inside {inside}");
        // A point on the boundary along the rotated x semi-axis.
        let (s, c) = g.angle_deg.to_radians().sin_cos();
        let (bx, by) = (
            g.center_mm[0] + c * g.semi_axes_mm[0],
            g.center_mm[1] + s * g.semi_axes_mm[0],
        );
        assert!(t.echogenicity(bx, by, 30.0) > 2.0);
        assert!((t.echogenicity(1.0, 59.0, 59.0) - 1.0).abs() < 1e-9);
        assert!(t.echogenicity(1.0, 59.0, 0.5) > 1.5);
    }
}
