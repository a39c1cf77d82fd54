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
//! Each frame draws, for each kind, a Poisson number of objects inside its own slab (the
//! plane +- 1.5 elevation sigma) with a mean of the kind's rate over the number of frames of
//! its stage that see the same place (a sweep that keeps the plane still shares its clutter),
//! so that about the rate is seen per frame. Some boundaries and cysts are anchored on the
//! needle's path: through, or close to, the needle's axis in a random frame.

use nalgebra::{Isometry3, Point3, Vector3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Poisson};
use serde::{Deserialize, Serialize};
use truscal_geometry::Plane;

use super::{needle_peak_db, ranges, uniform, ClutterRates};
use crate::labels::fan_contains;
use crate::options::ConvexPlane;
use crate::render::{Decoy, Ellipse, RenderOptions, TissueMap};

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

/// One recorded frame's geometry, for placing and projecting clutter.
#[derive(Debug, Clone)]
pub(crate) struct FrameGeom {
    /// Frames of one stage and plane share a group.
    pub group: usize,
    /// The plane.
    pub plane: Plane,
    /// `B_T_img`: the plane's metric frame to the base.
    pub plane_to_base: Isometry3<f64>,
    /// Image extent `(width, height)`, mm (the rendered image).
    pub extent_mm: [f64; 2],
    /// The T fan (T frames).
    pub fan: Option<ConvexPlane>,
    /// Elevation sigma of the plane, mm.
    pub elevation_sigma_mm: f64,
    /// The needle's axis point at the plane (S: the tip; T: where the axis crosses), in `B`,
    /// and its direction, when the frame shows the needle.
    pub needle: Option<(Point3<f64>, Vector3<f64>)>,
}

impl FrameGeom {
    fn inside(&self, x: f64, y: f64) -> bool {
        let [w, h] = self.extent_mm;
        if !(0.0..=w).contains(&x) || !(0.0..=h).contains(&y) {
            return false;
        }
        match &self.fan {
            Some(f) => fan_contains(f, x / f.spacing_mm[0], y / f.spacing_mm[1]),
            None => true,
        }
    }

    /// A random in-plane point of the image (inside the fan), mm.
    fn random_point(&self, rng: &mut ChaCha8Rng) -> [f64; 2] {
        let [w, h] = self.extent_mm;
        let mut p = [0.5 * w, 0.5 * h];
        for _ in 0..40 {
            p = [rng.random_range(0.03..0.97) * w, rng.random_range(0.05..0.97) * h];
            if self.inside(p[0], p[1]) {
                break;
            }
        }
        p
    }

    fn to_base(&self, x: f64, y: f64, z: f64) -> Point3<f64> {
        self.plane_to_base * Point3::new(x, y, z)
    }

    /// How many frames of the same group see this frame's image (at five points, mean).
    fn overlap(&self, group: &[&FrameGeom]) -> f64 {
        let [w, h] = self.extent_mm;
        let pts = [[0.5, 0.5], [0.25, 0.25], [0.75, 0.25], [0.25, 0.75], [0.75, 0.75]];
        let mut seen = 0usize;
        for [a, b] in pts {
            let p = self.to_base(a * w, b * h, 0.0);
            seen += group
                .iter()
                .filter(|g| {
                    let q = g.plane_to_base.inverse_transform_point(&p);
                    q.z.abs() < 1.5 * g.elevation_sigma_mm && g.inside(q.x, q.y)
                })
                .count();
        }
        (seen as f64 / pts.len() as f64).max(1.0)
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

/// Places the session's clutter around `frames` at `rates`.
pub(crate) fn place(rng: &mut ChaCha8Rng, frames: &[FrameGeom], rates: &ClutterRates) -> WorldClutter {
    let mut world = WorldClutter::default();
    for f in frames {
        let group: Vec<&FrameGeom> = frames.iter().filter(|g| g.group == f.group).collect();
        let share = f.overlap(&group);
        let slab = 1.5 * f.elevation_sigma_mm;
        for _ in 0..poisson(rng, rates.boundaries_per_frame / share) {
            let [x, y] = f.random_point(rng);
            let b = boundary_through(rng, f, Point3::new(x, y, 0.0), false);
            world.boundaries.push(b);
        }
        for _ in 0..poisson(rng, rates.cysts_per_frame / share) {
            let [x, y] = f.random_point(rng);
            let r = uniform(rng, ranges::CYST_RADIUS_MM);
            let z = rng.random_range(-0.5..0.5) * r;
            world.cysts.push(cyst_at(rng, f.to_base(x, y, z), r, false));
        }
        for _ in 0..poisson(rng, rates.calcifications_per_frame / share) {
            let [x, y] = f.random_point(rng);
            let z = rng.random_range(-slab..slab);
            let shadowed = rng.random_bool(ranges::CALCIFICATION_SHADOW_PROBABILITY);
            world.calcifications.push(WorldCalcification {
                center_mm: arr(&f.to_base(x, y, z)),
                radius_mm: rng.random_range(0.3..1.5),
                echo_db: uniform(rng, ranges::CALCIFICATION_ECHO_DB),
                scatterers: rng.random_range(6..=16),
                shadow: if shadowed {
                    uniform(rng, ranges::CALCIFICATION_SHADOW)
                } else {
                    0.0
                },
            });
        }
        for _ in 0..poisson(rng, rates.spots_per_frame / share) {
            let [x, y] = f.random_point(rng);
            let z = rng.random_range(-slab..slab);
            world.spots.push(WorldSpot {
                center_mm: arr(&f.to_base(x, y, z)),
                p99_multiple: uniform(rng, ranges::SPOT_P99_MULTIPLE),
            });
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

/// Where a frame is and how it renders, for [`project`].
pub(crate) struct FrameView<'a> {
    /// `B_T_img` of the frame.
    pub plane_to_base: &'a Isometry3<f64>,
    /// The plane.
    pub plane: Plane,
    /// Its renderer.
    pub render: &'a RenderOptions,
    /// Image extent, mm.
    pub extent_mm: [f64; 2],
    /// The T fan (T frames).
    pub fan: Option<&'a ConvexPlane>,
    /// Tissue brightness change of the frame, dB (heavy speckle).
    pub tissue_gain_db: f64,
}

impl FrameView<'_> {
    fn local(&self, c: &[f64; 3]) -> Point3<f64> {
        self.plane_to_base
            .inverse_transform_point(&Point3::new(c[0], c[1], c[2]))
    }

    /// Depth below the array surface of an in-plane point, mm.
    fn depth_mm(&self, x: f64, y: f64) -> f64 {
        match self.fan {
            None => y,
            Some(f) => {
                let (ax, ay) = (f.apex_px[0] * f.spacing_mm[0], f.apex_px[1] * f.spacing_mm[1]);
                ((x - ax).hypot(y - ay) - f.radius_mm).max(0.0)
            }
        }
    }

    fn near_image(&self, x: f64, y: f64, margin_mm: f64) -> bool {
        let [w, h] = self.extent_mm;
        x > -margin_mm && y > -margin_mm && x < w + margin_mm && y < h + margin_mm
    }
}

/// Median of Rayleigh speckle over its RMS, dB: `10 log10(ln 2)`.
const SPECKLE_MEDIAN_DB: f64 = -1.592;
/// The speckle's 99th percentile over its median, dB: `10 log10(ln 100 / ln 2)`.
const SPECKLE_P99_OVER_MEDIAN_DB: f64 = 8.225;

/// The clutter `view` shows: decoys to render, and the cysts' anechoic discs (tissue-map
/// regions, to be drawn over the frame's own).
pub(crate) fn project(
    world: &WorldClutter,
    view: &FrameView,
    tissue: &TissueMap,
) -> (Vec<Decoy>, Vec<Ellipse>) {
    let r = view.render;
    let mut decoys = Vec::new();
    let mut regions = Vec::new();
    let needle_db = r.needle_echo_db;
    for b in &world.boundaries {
        let c = view.local(&b.center_mm);
        if c.z.abs() >= b.radius_mm {
            continue;
        }
        let cut = (b.radius_mm.powi(2) - c.z.powi(2)).sqrt();
        if !view.near_image(c.x, c.y, cut) {
            continue;
        }
        let a = view
            .plane_to_base
            .rotation
            .inverse_transform_vector(&Vector3::new(b.cap_axis[0], b.cap_axis[1], b.cap_axis[2]));
        decoys.push(Decoy::Boundary {
            center_mm: [c.x, c.y, c.z],
            radius_mm: b.radius_mm,
            cap_axis: [a.x, a.y, a.z],
            cap_half_angle_deg: b.cap_half_angle_deg,
            echo_db: needle_db + 20.0 * b.echo_fraction.max(1e-6).log10(),
            specular_exponent: b.specular_exponent,
            shadow: b.shadow,
        });
    }
    for cy in &world.cysts {
        let c = view.local(&cy.center_mm);
        if c.z.abs() >= cy.radius_mm {
            continue;
        }
        let disc = (cy.radius_mm.powi(2) - c.z.powi(2)).sqrt();
        if disc < 0.3 || !view.near_image(c.x, c.y, disc) {
            continue;
        }
        regions.push(Ellipse {
            center_mm: [c.x, c.y],
            semi_axes_mm: [disc, disc],
            angle_deg: 0.0,
            echogenicity: cy.echogenicity,
            capsule_echogenicity: 0.0,
            capsule_mm: 0.0,
        });
        decoys.push(Decoy::Cyst {
            center_mm: [c.x, c.y],
            radius_mm: disc,
            enhancement_db_per_mm: r.attenuation_db_per_mm * cy.spared_attenuation,
        });
    }
    for ca in &world.calcifications {
        let c = view.local(&ca.center_mm);
        let w = r.elevation_weight((c.z.abs() - ca.radius_mm).max(0.0));
        if w < 0.05 || !view.near_image(c.x, c.y, 0.0) {
            continue;
        }
        let disc = (ca.radius_mm.powi(2) - c.z.powi(2))
            .max((0.3 * ca.radius_mm).powi(2))
            .sqrt();
        decoys.push(Decoy::Echo {
            center_mm: [c.x, c.y],
            radius_mm: disc,
            echo_db: ca.echo_db + 20.0 * w.log10(),
            scatterers: ca.scatterers,
            shadow: ca.shadow * w,
        });
    }
    let tissue_db = r.tissue_gain_db + view.tissue_gain_db;
    for s in &world.spots {
        let c = view.local(&s.center_mm);
        let w = r.elevation_weight(c.z);
        if w < 0.05 || !view.near_image(c.x, c.y, 0.0) {
            continue;
        }
        let e = tissue.echogenicity(c.x, c.y, view.depth_mm(c.x, c.y)).max(1e-4);
        let peak_db =
            10.0 * e.log10() + tissue_db + SPECKLE_MEDIAN_DB + s.p99_multiple * SPECKLE_P99_OVER_MEDIAN_DB;
        decoys.push(Decoy::Echo {
            center_mm: [c.x, c.y],
            radius_mm: 0.0,
            echo_db: peak_db + 20.0 * w.log10(),
            scatterers: 1,
            shadow: 0.0,
        });
    }
    (decoys, regions)
}

/// Clutter of a needle-free frame: specular segments and compact echoes as strong as the
/// needle's (its wall echo; in T its cross-section's peak), at random places in the image.
pub(crate) fn needle_free_clutter(rng: &mut ChaCha8Rng, view: &FrameView) -> Vec<Decoy> {
    let geom = FrameGeom {
        group: 0,
        plane: view.plane,
        plane_to_base: *view.plane_to_base,
        extent_mm: view.extent_mm,
        fan: view.fan.copied(),
        elevation_sigma_mm: view.render.elevation_sigma_mm,
        needle: None,
    };
    let mut out = Vec::new();
    let (lo, hi) = ranges::NEEDLE_FREE_CLUTTER;
    for _ in 0..rng.random_range(lo..=hi) {
        let [x, y] = geom.random_point(rng);
        let len = rng.random_range(5.0..25.0);
        // about perpendicular to the beam there (the angle a specular echo needs)
        let beam = match view.fan {
            None => 0.0,
            Some(f) => {
                let (ax, ay) = (f.apex_px[0] * f.spacing_mm[0], f.apex_px[1] * f.spacing_mm[1]);
                (x - ax).atan2(y - ay)
            }
        };
        let ang = -beam + rng.random_range(-20.0f64..20.0).to_radians();
        let (s, c) = ang.sin_cos();
        out.push(Decoy::Reflector {
            from_mm: [x - 0.5 * len * c, y - 0.5 * len * s],
            to_mm: [x + 0.5 * len * c, y + 0.5 * len * s],
            echo_db: view.render.needle_echo_db + uniform(rng, ranges::NEEDLE_FREE_LEVEL_DB),
        });
    }
    let peak = needle_peak_db(view.render, view.plane);
    for _ in 0..rng.random_range(lo..=hi) {
        let [x, y] = geom.random_point(rng);
        out.push(Decoy::Echo {
            center_mm: [x, y],
            radius_mm: rng.random_range(0.2..0.6),
            echo_db: peak + uniform(rng, ranges::NEEDLE_FREE_LEVEL_DB),
            scatterers: rng.random_range(1..=3),
            shadow: rng.random_range(0.0..0.8),
        });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::{render_s_frame, FrameSpec, PlaneNeedle};
    use crate::LinearPlane;
    use rand::SeedableRng;

    fn view<'a>(id: &'a Isometry3<f64>, r: &'a RenderOptions) -> FrameView<'a> {
        FrameView {
            plane_to_base: id,
            plane: Plane::S,
            render: r,
            extent_mm: [80.0, 60.0],
            fan: None,
            tissue_gain_db: 0.0,
        }
    }

    fn gray(img: &image::GrayImage, u: i64, v: i64) -> f64 {
        f64::from(img.get_pixel(u.clamp(0, 799) as u32, v.clamp(0, 599) as u32).0[0])
    }

    /// A weak spot of multiple k peaks about k times as far above the local speckle median as
    /// the speckle's own 99th percentile (mean over spots and seeds within 25 %).
    #[test]
    fn weak_spots_peak_at_their_multiple_of_the_speckle_p99() {
        let id = Isometry3::identity();
        let r = RenderOptions::default();
        let tissue = TissueMap::uniform(1.0);
        for k in [1.5, 3.0] {
            let centres = [[20.0, 20.0], [60.0, 20.0], [20.0, 45.0], [60.0, 45.0]];
            let world = WorldClutter {
                spots: centres
                    .iter()
                    .map(|c| WorldSpot {
                        center_mm: [c[0], c[1], 0.0],
                        p99_multiple: k,
                    })
                    .collect(),
                ..WorldClutter::default()
            };
            let (decoys, _) = project(&world, &view(&id, &r), &tissue);
            assert_eq!(decoys.len(), 4);
            let mut ratios = Vec::new();
            for seed in 0..8 {
                let mut spec = FrameSpec::with_needle(None);
                spec.decoys = decoys.clone();
                let f = render_s_frame(&LinearPlane::default(), &r, &spec, seed);
                for c in centres {
                    let (u, v) = ((c[0] / 0.1) as i64, (c[1] / 0.1) as i64);
                    let mut peak = 0.0f64;
                    for dv in -2..=2 {
                        for du in -3..=3 {
                            peak = peak.max(gray(&f.image, u + du, v + dv));
                        }
                    }
                    let mut around: Vec<f64> = Vec::new();
                    for dv in -60..=60 {
                        for du in -60..=60 {
                            if du * du + dv * dv > 400 {
                                around.push(gray(&f.image, u + du, v + dv));
                            }
                        }
                    }
                    around.sort_by(f64::total_cmp);
                    let med = around[around.len() / 2];
                    let p99 = around[(around.len() as f64 * 0.99) as usize];
                    ratios.push((peak - med) / (p99 - med));
                }
            }
            let mean = ratios.iter().sum::<f64>() / ratios.len() as f64;
            assert!(
                (mean - k).abs() < 0.25 * k,
                "multiple {k}: spots peak at {mean:.2} x p99"
            );
        }
    }

    /// A boundary of echo fraction f facing the beam peaks 20 log10(f) dB under the needle's
    /// wall echo of the same look (within 2 dB).
    #[test]
    fn boundaries_echo_at_their_fraction_of_the_needle() {
        let id = Isometry3::identity();
        let r = RenderOptions {
            needle_echo_db: 22.0,
            reverb_count: 0,
            comet_tail: false,
            shadow_strength: 0.0,
            ..RenderOptions::default()
        };
        let tissue = TissueMap::uniform(1.0);
        let f = 0.4;
        // sphere of 40 mm about (40, 70): its top at (40, 30), facing the array
        let world = WorldClutter {
            boundaries: vec![WorldBoundary {
                center_mm: [40.0, 70.0, 0.0],
                radius_mm: 40.0,
                cap_axis: [0.0, -1.0, 0.0],
                cap_half_angle_deg: 20.0,
                echo_fraction: f,
                specular_exponent: 2.0,
                shadow: 0.0,
                anchored: false,
            }],
            ..WorldClutter::default()
        };
        let (decoys, _) = project(&world, &view(&id, &r), &tissue);
        let level = |spec: &FrameSpec| {
            let mut s = 0.0;
            for seed in 0..4 {
                let img = render_s_frame(&LinearPlane::default(), &r, spec, seed).image;
                for u in 385..=415 {
                    s += (290..=310).map(|v| gray(&img, u, v)).fold(0.0, f64::max);
                }
            }
            s / (4.0 * 31.0) / (255.0 / r.dynamic_range_db)
        };
        let mut boundary = FrameSpec::with_needle(None);
        boundary.decoys = decoys;
        // a needle whose near wall runs along v = 300 (axis one radius below)
        let n = PlaneNeedle::from_pixel([700.0, 306.35], 0.0, nalgebra::Vector3::x(), [0.1, 0.1], 1.27);
        let needle = FrameSpec::with_needle(Some(n));
        let got = level(&boundary) - level(&needle);
        let want = 20.0 * f.log10();
        assert!(
            (got - want).abs() < 2.0,
            "boundary {got:.1} dB against the needle, expected {want:.1}"
        );
    }

    /// Anchored boundaries pass within 0.5 mm of the needle's axis (within 12 mm behind the tip)
    /// where their cap holds that point; anchored cysts hold the axis or lie within 2 mm of it.
    #[test]
    fn anchored_clutter_touches_the_needle_path() {
        let frames: Vec<FrameGeom> = (0..3)
            .map(|i| FrameGeom {
                group: 0,
                plane: Plane::S,
                plane_to_base: Isometry3::translation(0.0, 0.0, 10.0 * i as f64),
                extent_mm: [80.0, 60.0],
                fan: None,
                elevation_sigma_mm: 1.0,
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
    /// Needle-free frames get 1-3 specular segments at the needle's wall level and 1-3 compact
    /// echoes at its peak level (each +-3 dB), inside the image (T: inside the fan).
    #[test]
    fn needle_free_clutter_is_as_strong_as_the_needle() {
        let id = Isometry3::identity();
        let fan = crate::ConvexPlane::default();
        let r = RenderOptions {
            needle_echo_db: 12.0,
            ..RenderOptions::default()
        };
        for plane in [Plane::S, Plane::T] {
            let mut v = view(&id, &r);
            v.plane = plane;
            if plane == Plane::T {
                v.fan = Some(&fan);
                v.extent_mm = [76.8, 57.6];
            }
            let peak = needle_peak_db(&r, plane);
            for seed in 0..20 {
                let mut rng = ChaCha8Rng::seed_from_u64(seed);
                let d = needle_free_clutter(&mut rng, &v);
                let segments = d.iter().filter(|d| matches!(d, Decoy::Reflector { .. })).count();
                let echoes = d.len() - segments;
                assert!(
                    (1..=3).contains(&segments) && (1..=3).contains(&echoes),
                    "{segments} {echoes}"
                );
                for x in &d {
                    match *x {
                        Decoy::Reflector {
                            from_mm,
                            to_mm,
                            echo_db,
                        } => {
                            assert!((echo_db - 12.0).abs() <= 3.0);
                            let c = [0.5 * (from_mm[0] + to_mm[0]), 0.5 * (from_mm[1] + to_mm[1])];
                            assert!(v.near_image(c[0], c[1], 0.0));
                        }
                        Decoy::Echo {
                            center_mm, echo_db, ..
                        } => {
                            assert!((echo_db - peak).abs() <= 3.0);
                            if plane == Plane::T {
                                assert!(fan_contains(&fan, center_mm[0] / 0.12, center_mm[1] / 0.12));
                            }
                        }
                        _ => panic!("unexpected clutter {x:?}"),
                    }
                }
            }
        }
    }
}
