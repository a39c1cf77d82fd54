//! The stages' models of the needle point in the image (pixels), each with its minimal solver
//! and least-squares fit:
//! - [`MotorLine`]: a translation sweep (needle or probe); the point moves along a straight
//!   line in proportion to the motor: `p(d) = a + d b`;
//! - [`MotorCircle`]: the probe rotation; the point where the needle crosses the transverse
//!   plane turns about the axis' image in proportion to the angle: `p(theta) = c + R(s theta) q`
//!   (`s = +-1`: the image's handedness), in millimetres when the spacing is known;
//! - [`TipRegistration`]: the probe-init stage; one image-to-flange transform maps the chosen
//!   points onto the tip positions the robot's kinematics give in the flange frame `L`.

use nalgebra::Point3;
use truscal_geometry::{affine_image_to_flange, rigid_image_to_flange, ImageToFlange, PixelSpacing};

use super::ransac::StageModel;

/// Least-squares slope and intercept of `y` on `x` (`None` without spread in `x`).
fn regress(xs: &[f64], ys: &[f64]) -> Option<(f64, f64)> {
    let n = xs.len() as f64;
    let mx = xs.iter().sum::<f64>() / n;
    let my = ys.iter().sum::<f64>() / n;
    let sxx: f64 = xs.iter().map(|x| (x - mx).powi(2)).sum();
    let sxy: f64 = xs.iter().zip(ys).map(|(x, y)| (x - mx) * (y - my)).sum();
    if !(sxx > 1e-12) {
        return None;
    }
    let b = sxy / sxx;
    Some((my - b * mx, b))
}

/// A translation sweep: `p(d) = a + d b`, pixels, `d` the motor value (mm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct MotorLine {
    /// Point at `d = 0`, pixels.
    pub a: (f64, f64),
    /// Motion per motor unit, pixels per mm.
    pub b: (f64, f64),
}

impl StageModel for MotorLine {
    type Input = f64;
    const MINIMAL: usize = 2;

    fn fit(pairs: &[(f64, (f64, f64))]) -> Option<Self> {
        if pairs.len() < 2 {
            return None;
        }
        let ds: Vec<f64> = pairs.iter().map(|p| p.0).collect();
        let us: Vec<f64> = pairs.iter().map(|p| p.1 .0).collect();
        let vs: Vec<f64> = pairs.iter().map(|p| p.1 .1).collect();
        let (au, bu) = regress(&ds, &us)?;
        let (av, bv) = regress(&ds, &vs)?;
        Some(MotorLine {
            a: (au, av),
            b: (bu, bv),
        })
    }

    fn predict(&self, d: f64) -> Option<(f64, f64)> {
        Some((self.a.0 + d * self.b.0, self.a.1 + d * self.b.1))
    }
}

/// The probe rotation: `p(theta) = c + R(s theta) q` in the plane's metric frame (pixels times
/// `scale`), theta in degrees.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct MotorCircle {
    /// Centre (the rotation axis' image), metric units.
    pub c: (f64, f64),
    /// Offset of the point from the centre at `theta = 0`, metric units.
    pub q: (f64, f64),
    /// `+1` or `-1`: which way the image turns for a positive angle.
    pub sign: f64,
    /// Pixel spacing `(sx, sy)` (1 when unknown): the circle is round in metric units.
    pub scale: (f64, f64),
}

/// A circle model's input: the angle (degrees) and the settings the model works with.
///
/// Two points at different angles fit a circle exactly for either sign, so the sign is not
/// estimated from a minimal set: the search runs once per sign (see
/// [`super::ransac::search`]'s cost) and keeps the better.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Angle {
    /// The rotation command, degrees.
    pub deg: f64,
    /// `(sx, sy)`, mm per pixel (1 when unknown).
    pub scale: (f64, f64),
    /// Which way the image turns for a positive angle (`+1` or `-1`).
    pub sign: f64,
}

fn rot(a_deg: f64, (x, y): (f64, f64)) -> (f64, f64) {
    let (s, c) = a_deg.to_radians().sin_cos();
    (c * x - s * y, s * x + c * y)
}

impl StageModel for MotorCircle {
    type Input = Angle;
    const MINIMAL: usize = 2;

    /// Least squares of `p_i = c + R(sign theta_i) q`, linear in `c` and `q`.
    fn fit(pairs: &[(Angle, (f64, f64))]) -> Option<Self> {
        let first = pairs.first()?.0;
        // the angles must differ: points at one angle say nothing of the centre
        let (lo, hi) = pairs
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), p| {
                (l.min(p.0.deg), h.max(p.0.deg))
            });
        if pairs.len() < 2 || !(hi - lo > 0.5) {
            return None;
        }
        let (scale, sign) = (first.scale, first.sign);
        // normal equations of the 4 unknowns [cx, cy, qx, qy]
        let mut ata = nalgebra::Matrix4::<f64>::zeros();
        let mut atb = nalgebra::Vector4::<f64>::zeros();
        for (a, (u, v)) in pairs {
            let (s, c) = (sign * a.deg).to_radians().sin_cos();
            let rx = nalgebra::Vector4::new(1.0, 0.0, c, -s);
            let ry = nalgebra::Vector4::new(0.0, 1.0, s, c);
            ata += rx * rx.transpose() + ry * ry.transpose();
            atb += rx * (u * scale.0) + ry * (v * scale.1);
        }
        let sol = ata.try_inverse()? * atb;
        Some(MotorCircle {
            c: (sol[0], sol[1]),
            q: (sol[2], sol[3]),
            sign,
            scale,
        })
    }

    fn predict(&self, a: Angle) -> Option<(f64, f64)> {
        let (x, y) = rot(self.sign * a.deg, self.q);
        Some(((self.c.0 + x) / self.scale.0, (self.c.1 + y) / self.scale.1))
    }
}

/// The probe-init stage: `L_T_img(0, 0)` (and the spacing) that maps a frame's needle point
/// onto the tip position in `L` the robot's kinematics give for it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct TipRegistration {
    /// Image plane (mm) to the left flange.
    pub image_to_flange: ImageToFlange,
    /// Pixel spacing, mm per pixel (given, or estimated by the affine fit).
    pub spacing: PixelSpacing,
    /// Whether the spacing is the session's own (else estimated with each fit).
    pub known_spacing: bool,
    /// Largest distance of the tip from the plane at which a frame shows it, mm.
    pub max_elevation_mm: f64,
}

/// A registration model's input: the tip in `L` (mm) and the settings of the fit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct TipInFlange {
    /// The tip, mm, in the left flange frame `L`.
    pub tip_mm: Point3<f64>,
    /// The session's spacing of the plane, when given.
    pub spacing: Option<PixelSpacing>,
    /// See [`TipRegistration::max_elevation_mm`].
    pub max_elevation_mm: f64,
}

impl StageModel for TipRegistration {
    type Input = TipInFlange;
    const MINIMAL: usize = 3;

    fn fit(pairs: &[(TipInFlange, (f64, f64))]) -> Option<Self> {
        let first = pairs.first()?.0;
        let pixels: Vec<(f64, f64)> = pairs.iter().map(|p| p.1).collect();
        let pts: Vec<Point3<f64>> = pairs.iter().map(|p| p.0.tip_mm).collect();
        // the pixels must span a triangle: collinear points leave the plane's tilt free
        let area = {
            let (a, b, c) = (pixels[0], pixels[1 % pixels.len()], pixels[2 % pixels.len()]);
            0.5 * ((b.0 - a.0) * (c.1 - a.1) - (c.0 - a.0) * (b.1 - a.1)).abs()
        };
        if pixels.len() == 3 && !(area > 25.0) {
            return None;
        }
        let (iso, spacing, known) = match first.spacing {
            Some(sp) => (rigid_image_to_flange(&pixels, &pts, &sp)?, sp, true),
            None => {
                let (iso, sp) = affine_image_to_flange(&pixels, &pts)?;
                (iso, sp, false)
            }
        };
        Some(TipRegistration {
            image_to_flange: iso,
            spacing,
            known_spacing: known,
            max_elevation_mm: first.max_elevation_mm,
        })
    }

    fn predict(&self, x: TipInFlange) -> Option<(f64, f64)> {
        let p = self.image_to_flange.0.inverse_transform_point(&x.tip_mm);
        (p.z.abs() <= self.max_elevation_mm).then(|| self.spacing.plane_mm_to_pixel(&p))
    }

    /// With the spacing known, two tips' distance in `L` bounds their points' distance in the
    /// image (mm): equal for tips in the plane, the 3-D distance longer by their elevations'
    /// difference at most; each point may be off by the gate.
    fn pair_consistent(a: (TipInFlange, (f64, f64)), b: (TipInFlange, (f64, f64)), gate_px: f64) -> bool {
        let Some(sp) = a.0.spacing else {
            return true;
        };
        let d_l = (a.0.tip_mm - b.0.tip_mm).norm();
        let d_img = sp
            .pixel_to_plane_mm(a.1 .0, a.1 .1)
            .coords
            .metric_distance(&sp.pixel_to_plane_mm(b.1 .0, b.1 .1).coords);
        let slack = 2.0 * gate_px * sp.sx_mm.max(sp.sy_mm);
        let dz = 2.0 * a.0.max_elevation_mm;
        d_img <= d_l + slack && d_img + slack >= (d_l * d_l - dz * dz).max(0.0).sqrt()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn line_fits_and_predicts() {
        let truth = MotorLine {
            a: (100.0, 200.0),
            b: (10.0, -0.5),
        };
        let pairs: Vec<(f64, (f64, f64))> = [0.0, 5.0, 10.0, 20.0]
            .iter()
            .map(|&d| (d, truth.predict(d).unwrap_or_default()))
            .collect();
        let m = MotorLine::fit(&pairs).expect("fit");
        assert!(
            (m.a.0 - 100.0).abs() < 1e-9 && (m.b.1 + 0.5).abs() < 1e-9,
            "{m:?}"
        );
        assert!(MotorLine::fit(&[(1.0, (0.0, 0.0)), (1.0, (5.0, 5.0))]).is_none());
    }

    #[test]
    fn circle_finds_its_sign_and_centre() {
        for sign in [1.0, -1.0] {
            for scale in [(1.0, 1.0), (0.12, 0.12)] {
                let truth = MotorCircle {
                    c: (320.0 * scale.0, 40.0 * scale.1),
                    q: (15.0 * scale.0, 180.0 * scale.1),
                    sign,
                    scale,
                };
                let pairs = |s: f64| -> Vec<(Angle, (f64, f64))> {
                    (-8..=8)
                        .map(|k| {
                            let deg = 6.0 * f64::from(k);
                            let p = truth.predict(Angle { deg, scale, sign }).unwrap_or_default();
                            (Angle { deg, scale, sign: s }, p)
                        })
                        .collect()
                };
                let m = MotorCircle::fit(&pairs(sign)).expect("fit");
                assert!((m.c.0 - truth.c.0).abs() < 1e-6 && (m.c.1 - truth.c.1).abs() < 1e-6);
                // the wrong sign cannot explain the points; a minimal set fits either sign
                let wrong = MotorCircle::fit(&pairs(-sign)).expect("fit");
                let worst = pairs(-sign)
                    .iter()
                    .map(|(a, p)| {
                        let q = wrong.predict(*a).unwrap_or_default();
                        (q.0 - p.0).hypot(q.1 - p.1)
                    })
                    .fold(0.0, f64::max);
                assert!(worst > 5.0, "{worst}");
                for s in [sign, -sign] {
                    let all = pairs(s);
                    let two = [all[2], all[9]];
                    let m2 = MotorCircle::fit(&two).expect("fit");
                    for (a, p) in two {
                        let q = m2.predict(a).unwrap_or_default();
                        assert!((q.0 - p.0).hypot(q.1 - p.1) < 1e-6, "{q:?} {p:?}");
                    }
                }
            }
        }
    }

    #[test]
    fn registration_round_trips_and_gates_the_elevation() {
        let iso = nalgebra::Isometry3::new(
            nalgebra::Vector3::new(10.0, -4.0, 30.0),
            nalgebra::Vector3::new(0.3, -0.2, 0.9),
        );
        let sp = PixelSpacing::new(0.1, 0.1).expect("spacing");
        let px = [(100.0, 80.0), (600.0, 120.0), (300.0, 500.0), (450.0, 300.0)];
        for spacing in [Some(sp), None] {
            let pairs: Vec<(TipInFlange, (f64, f64))> = px
                .iter()
                .map(|&p| {
                    let x = TipInFlange {
                        tip_mm: iso * sp.pixel_to_plane_mm(p.0, p.1),
                        spacing,
                        max_elevation_mm: 2.0,
                    };
                    (x, p)
                })
                .collect();
            let m = TipRegistration::fit(&pairs[..3]).expect("fit");
            let q = m.predict(pairs[3].0).expect("in plane");
            assert!((q.0 - 450.0).abs() < 1e-6 && (q.1 - 300.0).abs() < 1e-6, "{q:?}");
            let off = TipInFlange {
                tip_mm: iso * Point3::new(30.0, 20.0, 3.0),
                ..pairs[0].0
            };
            assert!(m.predict(off).is_none());
        }
    }
}
