//! What a frame shows of the world clutter ([`super::world`]): the cut of its plane through
//! each object, as decoys to render, and the needle-strength clutter of needle-free frames.
//! Placement and projection share the same visibility (an object counts as seen by a frame
//! exactly when the frame renders some of it).

use nalgebra::{Isometry3, Point3, Vector3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use truscal_geometry::Plane;

use super::world::{WorldBoundary, WorldCalcification, WorldClutter, WorldCyst, WorldSpot};
use super::{needle_peak_db, ranges, uniform};
use crate::labels::fan_contains;
use crate::options::ConvexPlane;
use crate::render::{Decoy, Ellipse, RenderOptions, TissueMap};

/// Where a frame is and how it renders.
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

/// Median of Rayleigh speckle over its RMS, dB: `10 log10(ln 2)`.
const SPECKLE_MEDIAN_DB: f64 = -1.592;
/// The speckle's 99th percentile over its median, dB: `10 log10(ln 100 / ln 2)`.
const SPECKLE_P99_OVER_MEDIAN_DB: f64 = 8.225;
/// Elevation sensitivity below which a point-like object counts as not seen.
const MIN_WEIGHT: f64 = 0.05;

impl FrameView<'_> {
    fn local(&self, c: &[f64; 3]) -> Point3<f64> {
        self.plane_to_base
            .inverse_transform_point(&Point3::new(c[0], c[1], c[2]))
    }

    /// Whether an in-plane point (mm) is imaged: inside the image and, in T, the fan.
    pub fn inside(&self, x: f64, y: f64) -> bool {
        let [w, h] = self.extent_mm;
        if !(0.0..=w).contains(&x) || !(0.0..=h).contains(&y) {
            return false;
        }
        match self.fan {
            Some(f) => fan_contains(f, x / f.spacing_mm[0], y / f.spacing_mm[1]),
            None => true,
        }
    }

    /// A random imaged point, mm.
    pub fn random_point(&self, rng: &mut ChaCha8Rng) -> [f64; 2] {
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

    /// The boundary's cut, when some point of it inside the cap is imaged.
    pub fn boundary(&self, b: &WorldBoundary) -> Option<Decoy> {
        let c = self.local(&b.center_mm);
        if c.z.abs() >= b.radius_mm {
            return None;
        }
        let cut = (b.radius_mm.powi(2) - c.z.powi(2)).sqrt();
        let a = self
            .plane_to_base
            .rotation
            .inverse_transform_vector(&Vector3::new(b.cap_axis[0], b.cap_axis[1], b.cap_axis[2]));
        let cap_cos = b.cap_half_angle_deg.to_radians().cos();
        let seen = (0..72).any(|k| {
            let (s, co) = (k as f64 * std::f64::consts::TAU / 72.0).sin_cos();
            let n = Vector3::new(cut * co, cut * s, -c.z) / b.radius_mm;
            n.dot(&a) >= cap_cos && self.inside(c.x + cut * co, c.y + cut * s)
        });
        seen.then(|| Decoy::Boundary {
            center_mm: [c.x, c.y, c.z],
            radius_mm: b.radius_mm,
            cap_axis: [a.x, a.y, a.z],
            cap_half_angle_deg: b.cap_half_angle_deg,
            echo_db: self.render.needle_echo_db + 20.0 * b.echo_fraction.max(1e-6).log10(),
            specular_exponent: b.specular_exponent,
            shadow: b.shadow,
        })
    }

    /// The cyst's anechoic disc and enhancement, when the disc (0.3 mm or more) is imaged.
    pub fn cyst(&self, cy: &WorldCyst) -> Option<(Ellipse, Decoy)> {
        let c = self.local(&cy.center_mm);
        if c.z.abs() >= cy.radius_mm {
            return None;
        }
        let disc = (cy.radius_mm.powi(2) - c.z.powi(2)).sqrt();
        let seen = disc >= 0.3
            && (self.inside(c.x, c.y)
                || (0..16).any(|k| {
                    let (s, co) = (k as f64 * std::f64::consts::TAU / 16.0).sin_cos();
                    self.inside(c.x + disc * co, c.y + disc * s)
                }));
        seen.then(|| {
            let region = Ellipse {
                center_mm: [c.x, c.y],
                semi_axes_mm: [disc, disc],
                angle_deg: 0.0,
                echogenicity: cy.echogenicity,
                capsule_echogenicity: 0.0,
                capsule_mm: 0.0,
            };
            let decoy = Decoy::Cyst {
                center_mm: [c.x, c.y],
                radius_mm: disc,
                enhancement_db_per_mm: self.render.attenuation_db_per_mm * cy.spared_attenuation,
            };
            (region, decoy)
        })
    }

    /// The calcification's echo, when its centre is imaged and it lies in the elevation beam.
    pub fn calcification(&self, ca: &WorldCalcification) -> Option<Decoy> {
        let c = self.local(&ca.center_mm);
        let w = self.render.elevation_weight((c.z.abs() - ca.radius_mm).max(0.0));
        if w < MIN_WEIGHT || !self.inside(c.x, c.y) {
            return None;
        }
        let disc = (ca.radius_mm.powi(2) - c.z.powi(2))
            .max((0.3 * ca.radius_mm).powi(2))
            .sqrt();
        Some(Decoy::Echo {
            center_mm: [c.x, c.y],
            radius_mm: disc,
            echo_db: ca.echo_db + 20.0 * w.log10(),
            scatterers: ca.scatterers,
            shadow: ca.shadow * w,
        })
    }

    /// Whether the spot is imaged and in the elevation beam.
    pub fn spot_seen(&self, s: &WorldSpot) -> bool {
        let c = self.local(&s.center_mm);
        self.render.elevation_weight(c.z) >= MIN_WEIGHT && self.inside(c.x, c.y)
    }

    /// The spot's echo over `tissue` (its level follows the local speckle), when seen.
    pub fn spot(&self, s: &WorldSpot, tissue: &TissueMap) -> Option<Decoy> {
        if !self.spot_seen(s) {
            return None;
        }
        let c = self.local(&s.center_mm);
        let w = self.render.elevation_weight(c.z);
        let e = tissue.echogenicity(c.x, c.y, self.depth_mm(c.x, c.y)).max(1e-4);
        let tissue_db = self.render.tissue_gain_db + self.tissue_gain_db;
        let peak_db =
            10.0 * e.log10() + tissue_db + SPECKLE_MEDIAN_DB + s.p99_multiple * SPECKLE_P99_OVER_MEDIAN_DB;
        Some(Decoy::Echo {
            center_mm: [c.x, c.y],
            radius_mm: 0.0,
            echo_db: peak_db + 20.0 * w.log10(),
            scatterers: 1,
            shadow: 0.0,
        })
    }
}

/// The clutter `view` shows: decoys to render, and the cysts' anechoic discs (tissue-map
/// regions, to be drawn over the frame's own).
pub(crate) fn project(
    world: &WorldClutter,
    view: &FrameView,
    tissue: &TissueMap,
) -> (Vec<Decoy>, Vec<Ellipse>) {
    let mut decoys: Vec<Decoy> = world.boundaries.iter().filter_map(|b| view.boundary(b)).collect();
    let mut regions = Vec::new();
    for (region, decoy) in world.cysts.iter().filter_map(|c| view.cyst(c)) {
        regions.push(region);
        decoys.push(decoy);
    }
    decoys.extend(world.calcifications.iter().filter_map(|c| view.calcification(c)));
    decoys.extend(world.spots.iter().filter_map(|s| view.spot(s, tissue)));
    (decoys, regions)
}

/// Clutter of a needle-free frame: specular segments and compact echoes as strong as the
/// needle's (its wall echo; in T its cross-section's peak), at random places in the image.
pub(crate) fn needle_free_clutter(rng: &mut ChaCha8Rng, view: &FrameView) -> Vec<Decoy> {
    let mut out = Vec::new();
    let (lo, hi) = ranges::NEEDLE_FREE_CLUTTER;
    for _ in 0..rng.random_range(lo..=hi) {
        let [x, y] = view.random_point(rng);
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
        let [x, y] = view.random_point(rng);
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
    use crate::appearance::world::WorldBoundary;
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
                            assert!(v.inside(c[0], c[1]));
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
