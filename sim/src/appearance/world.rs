//! Tissue clutter fixed in the robot base `B`: it is placed once per session around the
//! frames the session records, and every frame shows the part its plane cuts. As in tissue,
//! clutter moves in the image as the probe moves (probe translation and rotation, the
//! probe-init poses) and stays where it is while only the needle moves.
//!
//! Kinds (all in `B`, mm):
//! - boundaries: spherical caps, the interfaces of organs and fasciae; the plane cuts them in
//!   arcs, bright where the beam meets the surface head-on (directivity of the 3-D normal);
//! - cysts: fluid spheres, anechoic inside, brighter behind (posterior enhancement);
//! - calcifications: small bright spheres, half of them with an acoustic shadow;
//! - weak spots: point reflectors 1.5-3 times the local speckle's 99th percentile.
//!
//! Each frame draws, for each kind, a Poisson number (mean: the kind's rate) of candidates it
//! sees (inside its image and its elevation slab), and keeps each with probability one over the
//! number of the session's frames that see it (`appearance::cut`): a sweep that keeps its plane
//! still shares its clutter, and on average exactly the rate is seen per frame. Some boundaries
//! and cysts are anchored on the needle's path, through or close to its axis in a random frame,
//! on top.

use nalgebra::{Isometry3, Point3, Vector3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Poisson};
use serde::{Deserialize, Serialize};
use truscal_geometry::Plane;

use super::cut::FrameView;
use super::{ranges, uniform, ClutterRates};
use crate::options::ConvexPlane;
use crate::render::RenderOptions;

/// A spherical-cap interface in `B`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WorldBoundary {
    /// Sphere centre, mm.
    pub center_mm: [f64; 3],
    /// Sphere radius, mm.
    pub radius_mm: f64,
    /// Unit axis of the cap (outward normal at its middle).
    pub cap_axis: [f64; 3],
    /// Half-angle of the cap, degrees.
    pub cap_half_angle_deg: f64,
    /// Echo as a fraction of the needle's echo amplitude in the same plane.
    pub echo_fraction: f64,
    /// Directivity exponent.
    pub specular_exponent: f64,
    /// Shadow behind a head-on part.
    pub shadow: f64,
    /// Placed through the needle's path.
    pub anchored: bool,
}

/// A fluid-filled cyst in `B`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WorldCyst {
    /// Centre, mm.
    pub center_mm: [f64; 3],
    /// Radius, mm.
    pub radius_mm: f64,
    /// Scattering power inside (relative to background tissue; about 0).
    pub echogenicity: f64,
    /// Fraction of the tissue's attenuation the fluid spares (posterior enhancement).
    pub spared_attenuation: f64,
    /// Placed on or near the needle's path.
    pub anchored: bool,
}

/// A calcification in `B`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WorldCalcification {
    /// Centre, mm.
    pub center_mm: [f64; 3],
    /// Radius, mm.
    pub radius_mm: f64,
    /// Echo over tissue, dB.
    pub echo_db: f64,
    /// Strong scatterers in it.
    pub scatterers: u32,
    /// Shadow behind it (0: none).
    pub shadow: f64,
}

/// A weak compact spot in `B`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WorldSpot {
    /// Position, mm.
    pub center_mm: [f64; 3],
    /// Peak above the local speckle median in units of the speckle's 99th percentile above
    /// its median (gray levels), in the plane.
    pub p99_multiple: f64,
}

/// All clutter of a session.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct WorldClutter {
    /// Curved interfaces.
    pub boundaries: Vec<WorldBoundary>,
    /// Cysts.
    pub cysts: Vec<WorldCyst>,
    /// Calcifications.
    pub calcifications: Vec<WorldCalcification>,
    /// Weak spots.
    pub spots: Vec<WorldSpot>,
}

/// One recorded frame's geometry, for placing clutter.
#[derive(Debug, Clone)]
pub(crate) struct FrameGeom {
    /// The plane.
    pub plane: Plane,
    /// `B_T_img`: the plane's metric frame to the base.
    pub plane_to_base: Isometry3<f64>,
    /// Image extent `(width, height)`, mm (the rendered image).
    pub extent_mm: [f64; 2],
    /// The T fan (T frames).
    pub fan: Option<ConvexPlane>,
    /// The plane's renderer.
    pub render: RenderOptions,
    /// The needle's axis point at the plane (S: the tip; T: where the axis crosses), in `B`,
    /// and its direction, when the frame shows the needle.
    pub needle: Option<(Point3<f64>, Vector3<f64>)>,
}

impl FrameGeom {
    /// The frame as [`super::cut`] sees it.
    pub fn view(&self) -> FrameView<'_> {
        FrameView {
            plane_to_base: &self.plane_to_base,
            plane: self.plane,
            render: &self.render,
            extent_mm: self.extent_mm,
            fan: self.fan.as_ref(),
            tissue_gain_db: 0.0,
        }
    }

    fn to_base(&self, x: f64, y: f64, z: f64) -> Point3<f64> {
        self.plane_to_base * Point3::new(x, y, z)
    }
}

fn arr(p: &Point3<f64>) -> [f64; 3] {
    [p.x, p.y, p.z]
}

/// A random unit vector in a frame's plane coordinates whose out-of-plane part is at most `max_z`.
fn tilted_unit(rng: &mut ChaCha8Rng, max_z: f64) -> Vector3<f64> {
    let z = rng.random_range(-max_z..=max_z);
    let a = rng.random_range(0.0..std::f64::consts::TAU);
    let r = (1.0 - z * z).sqrt();
    Vector3::new(r * a.cos(), r * a.sin(), z)
}

fn poisson(rng: &mut ChaCha8Rng, mean: f64) -> u64 {
    if mean <= 0.0 {
        return 0;
    }
    Poisson::new(mean).map_or(0, |p| p.sample(rng) as u64)
}

fn boundary_through(rng: &mut ChaCha8Rng, f: &FrameGeom, q: Point3<f64>, anchored: bool) -> WorldBoundary {
    // normal in the frame's plane coordinates, mostly in plane (the plane cuts the surface)
    let n = tilted_unit(rng, 0.5);
    let radius_mm = rng.random_range(5.0..30.0);
    let c = q - n * radius_mm;
    let n_b = f.plane_to_base.rotation * n;
    WorldBoundary {
        center_mm: arr(&(f.plane_to_base * c)),
        radius_mm,
        cap_axis: [n_b.x, n_b.y, n_b.z],
        cap_half_angle_deg: rng.random_range(20.0..70.0),
        echo_fraction: uniform(rng, ranges::BOUNDARY_ECHO_FRACTION),
        specular_exponent: rng.random_range(1.0..4.0),
        shadow: rng.random_range(0.0..0.3),
        anchored,
    }
}

fn cyst_at(rng: &mut ChaCha8Rng, center_b: Point3<f64>, radius_mm: f64, anchored: bool) -> WorldCyst {
    WorldCyst {
        center_mm: arr(&center_b),
        radius_mm,
        echogenicity: rng.random_range(0.0..0.05),
        spared_attenuation: rng.random_range(0.6..1.0),
        anchored,
    }
}

/// How many of `frames` see an object (by `sees`), at least 1.
fn seen_by(frames: &[FrameGeom], sees: impl Fn(&FrameView) -> bool) -> usize {
    frames.iter().filter(|g| sees(&g.view())).count().max(1)
}

/// Places the session's clutter around `frames` at `rates`.
pub(crate) fn place(rng: &mut ChaCha8Rng, frames: &[FrameGeom], rates: &ClutterRates) -> WorldClutter {
    let mut world = WorldClutter::default();
    // keep a candidate seen by n frames with probability 1 / n
    let keep = |rng: &mut ChaCha8Rng, n: usize| rng.random::<f64>() * n as f64 <= 1.0;
    for f in frames {
        let view = f.view();
        let slab = 1.5 * f.render.elevation_sigma_mm;
        for _ in 0..poisson(rng, rates.boundaries_per_frame) {
            let [x, y] = view.random_point(rng);
            let b = boundary_through(rng, f, Point3::new(x, y, 0.0), false);
            if keep(rng, seen_by(frames, |v| v.boundary(&b).is_some())) {
                world.boundaries.push(b);
            }
        }
        for _ in 0..poisson(rng, rates.cysts_per_frame) {
            let [x, y] = view.random_point(rng);
            let r = uniform(rng, ranges::CYST_RADIUS_MM);
            let z = rng.random_range(-0.5..0.5) * r;
            let c = cyst_at(rng, f.to_base(x, y, z), r, false);
            if keep(rng, seen_by(frames, |v| v.cyst(&c).is_some())) {
                world.cysts.push(c);
            }
        }
        for _ in 0..poisson(rng, rates.calcifications_per_frame) {
            let [x, y] = view.random_point(rng);
            let z = rng.random_range(-slab..slab);
            let shadowed = rng.random_bool(ranges::CALCIFICATION_SHADOW_PROBABILITY);
            let c = WorldCalcification {
                center_mm: arr(&f.to_base(x, y, z)),
                radius_mm: rng.random_range(0.3..1.5),
                echo_db: uniform(rng, ranges::CALCIFICATION_ECHO_DB),
                scatterers: rng.random_range(6..=16),
                shadow: if shadowed {
                    uniform(rng, ranges::CALCIFICATION_SHADOW)
                } else {
                    0.0
                },
            };
            if keep(rng, seen_by(frames, |v| v.calcification(&c).is_some())) {
                world.calcifications.push(c);
            }
        }
        for _ in 0..poisson(rng, rates.spots_per_frame) {
            let [x, y] = view.random_point(rng);
            let z = rng.random_range(-slab..slab);
            let s = WorldSpot {
                center_mm: arr(&f.to_base(x, y, z)),
                p99_multiple: uniform(rng, ranges::SPOT_P99_MULTIPLE),
            };
            if keep(rng, seen_by(frames, |v| v.spot_seen(&s))) {
                world.spots.push(s);
            }
        }
    }
    let with_needle: Vec<&FrameGeom> = frames.iter().filter(|f| f.needle.is_some()).collect();
    if with_needle.is_empty() {
        return world;
    }
    for k in 0..rates.anchored_boundaries + rates.anchored_cysts {
        let f = with_needle[rng.random_range(0..with_needle.len())];
        let Some((axis_b, dir_b)) = f.needle else { continue };
        // S: a point of the shaft up to 12 mm behind the tip; T: the crossing itself
        let back = if f.plane == Plane::S {
            rng.random_range(0.0..12.0)
        } else {
            0.0
        };
        let anchor_b = axis_b - dir_b * back;
        let anchor = f.plane_to_base.inverse_transform_point(&anchor_b);
        if k < rates.anchored_boundaries {
            // the surface passes within 0.5 mm of the axis
            let off = Vector3::new(0.0, rng.random_range(-0.5..0.5), 0.0);
            world
                .boundaries
                .push(boundary_through(rng, f, anchor + off, true));
        } else {
            let r = uniform(rng, ranges::CYST_RADIUS_MM);
            // from the needle inside the cyst to the cyst 2 mm beside it
            let dist = rng.random_range(0.0..r + 2.0);
            let c = anchor + tilted_unit(rng, 0.3) * dist;
            world.cysts.push(cyst_at(rng, f.plane_to_base * c, r, true));
        }
    }
    world
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// Anchored boundaries pass within 0.5 mm of the needle's axis (within 12 mm behind the tip)
    /// where their cap holds that point; anchored cysts hold the axis or lie within 2 mm of it.
    #[test]
    fn anchored_clutter_touches_the_needle_path() {
        let frames: Vec<FrameGeom> = (0..3)
            .map(|i| FrameGeom {
                plane: Plane::S,
                plane_to_base: Isometry3::translation(0.0, 0.0, 10.0 * i as f64),
                extent_mm: [80.0, 60.0],
                fan: None,
                render: RenderOptions::default(),
                needle: Some((Point3::new(50.0, 30.0, 10.0 * i as f64), Vector3::x())),
            })
            .collect();
        let rates = ClutterRates {
            boundaries_per_frame: 0.0,
            anchored_boundaries: 12,
            cysts_per_frame: 0.0,
            anchored_cysts: 12,
            calcifications_per_frame: 0.0,
            spots_per_frame: 0.0,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let w = place(&mut rng, &frames, &rates);
        assert_eq!(w.boundaries.len(), 12);
        assert_eq!(w.cysts.len(), 12);
        let axis_points = |z: f64| (0..=120).map(move |k| Point3::new(50.0 - 0.1 * k as f64, 30.0, z));
        for b in &w.boundaries {
            let c = Point3::from(b.center_mm);
            let a = Vector3::from(b.cap_axis);
            let best = (0..3)
                .flat_map(|i| axis_points(10.0 * i as f64))
                .filter(|p| ((p - c) / b.radius_mm).dot(&a) >= b.cap_half_angle_deg.to_radians().cos() - 1e-9)
                .map(|p| ((p - c).norm() - b.radius_mm).abs())
                .fold(f64::INFINITY, f64::min);
            assert!(best <= 0.5 + 1e-9, "anchored boundary {best} mm off the needle");
        }
        for cy in &w.cysts {
            let c = Point3::from(cy.center_mm);
            let d = (0..3)
                .flat_map(|i| axis_points(10.0 * i as f64))
                .map(|p| (p - c).norm())
                .fold(f64::INFINITY, f64::min);
            assert!(
                d <= cy.radius_mm + 2.0 + 1e-9,
                "anchored cyst {d} mm from the needle"
            );
        }
    }
}
