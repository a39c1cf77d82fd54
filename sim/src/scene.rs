//! The simulated robot scene: the true calibration (perturbed from the nominal design),
//! the pivot point and the arm placements, and the pose algebra that puts the needle
//! tip where a stage wants it.
//!
//! Nominal design (left flange `L`, mm): probe shaft along `+z_L`, radius about 10 mm.
//! S plane: `u` along `+z_L`, `v` (depth) along `+y_L`, pixel (0, 0) at
//! `(0, 10, 60)`, so S is the `y-z` plane of `L`. T plane: `u` along `+x_L`, `v` along
//! `+y_L`, at `z_L = 150`, fan apex (pixel `apex_px`) on the shaft axis. Probe
//! translation `v_p` and rotation axis `n` along `+z_L` through `c0 = 0`. Needle tip
//! `P_t(0)` about `(few, few, 150)` in `R`, `v_n` along `+z_R`.

use std::collections::BTreeMap;

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, Unit, UnitQuaternion, Vector3};
use rand::Rng;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use truscal_geometry::calibration::{Calibration, PlaneCalibration};
use truscal_geometry::{ImageToFlange, MotorState, NeedleModel, PixelSpacing, Plane, ProbeModel};

use crate::options::SimOptions;
use crate::render::PlaneNeedle;
use crate::SimError;

/// A 64-bit seed derived from a base seed, a text tag and an index (SplitMix64 over the bytes).
pub fn derive_seed(seed: u64, tag: &str, index: u64) -> u64 {
    fn mix(mut z: u64) -> u64 {
        z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    let mut h = mix(seed);
    for b in tag.bytes() {
        h = mix(h ^ b as u64);
    }
    mix(h ^ index.wrapping_mul(0x2545_F491_4F6C_DD1D))
}

/// A random unit vector (uniform on the sphere).
pub(crate) fn random_unit<R: Rng>(rng: &mut R) -> Unit<Vector3<f64>> {
    loop {
        let v = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        );
        let n = v.norm();
        if n > 0.1 && n <= 1.0 {
            return Unit::new_normalize(v);
        }
    }
}

/// A rotation about a random axis by an angle uniform in `[-max_deg, max_deg]`.
pub(crate) fn small_rotation<R: Rng>(rng: &mut R, max_deg: f64) -> UnitQuaternion<f64> {
    let axis = random_unit(rng);
    let ang = if max_deg > 0.0 {
        rng.random_range(-max_deg..max_deg)
    } else {
        0.0
    };
    UnitQuaternion::from_axis_angle(&axis, ang.to_radians())
}

/// The rotation taking `from` onto `to` (a half turn about a perpendicular axis when opposite).
pub(crate) fn rotation_between(from: &Vector3<f64>, to: &Vector3<f64>) -> UnitQuaternion<f64> {
    UnitQuaternion::rotation_between(from, to).unwrap_or_else(|| {
        let perp = if from.x.abs() < 0.9 {
            from.cross(&Vector3::x())
        } else {
            from.cross(&Vector3::y())
        };
        UnitQuaternion::from_axis_angle(&Unit::new_normalize(perp), std::f64::consts::PI)
    })
}

/// The simulated world.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    /// The true parameters (what a perfect calibration recovers).
    pub truth: Calibration,
    /// The point the tip touches in the pivot stage, in `B`, mm.
    pub pivot_point_mm: Point3<f64>,
    /// `B_T_L` of the calibration stages' sweeps.
    pub left_nominal: Isometry3<f64>,
    /// `B_T_L` of the validation stages.
    pub left_validation: Isometry3<f64>,
}

fn perturbed(rng: &mut ChaCha8Rng, v: Vector3<f64>, max_deg: f64) -> Unit<Vector3<f64>> {
    Unit::new_normalize(small_rotation(rng, max_deg) * v)
}

fn offset(rng: &mut ChaCha8Rng, max_mm: f64) -> Vector3<f64> {
    if max_mm <= 0.0 {
        return Vector3::zeros();
    }
    Vector3::new(
        rng.random_range(-max_mm..max_mm),
        rng.random_range(-max_mm..max_mm),
        rng.random_range(-max_mm..max_mm),
    )
}

impl Scene {
    /// The scene of `opts.seed`: nominal design perturbed by `opts.perturbation`.
    pub fn new(opts: &SimOptions) -> Result<Self, SimError> {
        let mut rng = ChaCha8Rng::seed_from_u64(derive_seed(opts.seed, "scene", 0));
        let ang = opts.perturbation.angle_deg.max(0.0);
        let off = opts.perturbation.offset_mm.max(0.0);
        let s_sp = PixelSpacing::new(opts.s_plane.spacing_mm[0], opts.s_plane.spacing_mm[1])?;
        let t_sp = PixelSpacing::new(opts.t_plane.spacing_mm[0], opts.t_plane.spacing_mm[1])?;

        // S: columns of the rotation are the plane axes in L: x_S = z_L, y_S = y_L, z_S = -x_L.
        let r_s = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[
            Vector3::z(),
            Vector3::y(),
            -Vector3::x(),
        ]));
        let s_rot = small_rotation(&mut rng, ang) * UnitQuaternion::from_rotation_matrix(&r_s);
        let s_origin = Vector3::new(0.0, 10.0, 60.0) + offset(&mut rng, off);
        let l_t_s = Isometry3::from_parts(Translation3::from(s_origin), s_rot);

        // T: plane axes along L; apex pixel on the shaft axis at z_L = 150.
        let t_rot = small_rotation(&mut rng, ang);
        let apex = Vector3::new(
            opts.t_plane.apex_px[0] * t_sp.sx_mm,
            opts.t_plane.apex_px[1] * t_sp.sy_mm,
            0.0,
        );
        let t_origin = Vector3::new(0.0, 0.0, 150.0) - apex + offset(&mut rng, off);
        let l_t_t = Isometry3::from_parts(Translation3::from(t_origin), t_rot);

        let probe = ProbeModel {
            translation_direction: perturbed(&mut rng, Vector3::z(), ang),
            rotation_axis: perturbed(&mut rng, Vector3::z(), ang),
            rotation_center_mm: Point3::new(
                rng.random_range(-1.0..=1.0) * off.min(1.0),
                rng.random_range(-1.0..=1.0) * off.min(1.0),
                0.0,
            ),
        };
        let needle = NeedleModel {
            tip_mm: Point3::new(
                rng.random_range(-4.0..4.0),
                rng.random_range(-4.0..4.0),
                150.0 + rng.random_range(-2.0..2.0),
            ),
            direction: perturbed(&mut rng, Vector3::z(), ang),
        };
        let mut planes = BTreeMap::new();
        planes.insert(
            Plane::S,
            PlaneCalibration {
                image_to_flange: ImageToFlange(l_t_s),
                spacing: s_sp,
            },
        );
        planes.insert(
            Plane::T,
            PlaneCalibration {
                image_to_flange: ImageToFlange(l_t_t),
                spacing: t_sp,
            },
        );
        // Left flange: shaft (z_L) along +x_B, depth (y_L) down (-z_B), x_L = -y_B.
        let r_bl = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[
            -Vector3::y(),
            -Vector3::z(),
            Vector3::x(),
        ]));
        let left_nominal = Isometry3::from_parts(
            Translation3::new(350.0, 250.0, 400.0),
            UnitQuaternion::from_rotation_matrix(&r_bl),
        );
        let left_validation = Isometry3::from_parts(
            Translation3::new(20.0, -15.0, 10.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 8f64.to_radians()),
        ) * left_nominal
            * Isometry3::rotation(Vector3::new(0.0, 0.0, 6f64.to_radians()));
        let pivot_point_mm = Point3::new(480.0, 260.0, 330.0) + offset(&mut rng, 5.0);
        Ok(Self {
            truth: Calibration {
                needle,
                planes,
                probe,
            },
            pivot_point_mm,
            left_nominal,
            left_validation,
        })
    }

    /// `L_T_img(0, 0)` of a plane.
    pub fn image_to_flange(&self, plane: Plane) -> Isometry3<f64> {
        self.truth
            .planes
            .get(&plane)
            .map(|p| p.image_to_flange.0)
            .unwrap_or_else(Isometry3::identity)
    }

    /// `B_T_img`: the plane's metric frame to the base at the left pose and probe motors.
    pub fn plane_to_base(&self, plane: Plane, left: &Isometry3<f64>, motors: &MotorState) -> Isometry3<f64> {
        let at_zero = ImageToFlange(self.image_to_flange(plane));
        left * self
            .truth
            .probe
            .image_to_flange(&at_zero, motors.probe_mm, motors.probe_deg)
            .0
    }

    /// The right-flange pose `B_T_R` that puts the tip at `tip_b` (base, mm) pointing
    /// along `dir_b` after the needle translation `needle_mm`, rolled `roll_rad` about
    /// the needle direction.
    pub fn right_for_tip(
        &self,
        tip_b: &Point3<f64>,
        dir_b: &Vector3<f64>,
        needle_mm: f64,
        roll_rad: f64,
    ) -> Isometry3<f64> {
        let v_n = self.truth.needle.direction.into_inner();
        let d = Unit::new_normalize(*dir_b);
        let rot = UnitQuaternion::from_axis_angle(&d, roll_rad) * rotation_between(&v_n, &d);
        let p = rot * self.truth.needle.tip_in_flange(needle_mm);
        Isometry3::from_parts(Translation3::from(tip_b - p), rot)
    }

    /// The true needle in a plane's metric frame for the given poses and motors.
    pub fn needle_in_plane(
        &self,
        plane: Plane,
        right: &Isometry3<f64>,
        left: &Isometry3<f64>,
        motors: &MotorState,
        diameter_mm: f64,
    ) -> PlaneNeedle {
        let b_t_img = self.plane_to_base(plane, left, motors);
        let tip_b = right * self.truth.needle.tip_in_flange(motors.needle_mm);
        let dir_b = right.rotation * self.truth.needle.direction.into_inner();
        PlaneNeedle {
            tip_mm: b_t_img.inverse_transform_point(&tip_b),
            direction: Unit::new_normalize(b_t_img.rotation.inverse_transform_vector(&dir_b)),
            diameter_mm,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn truth_is_near_nominal_and_right_pose_places_the_tip() {
        let opts = SimOptions::default();
        let sc = Scene::new(&opts).expect("scene");
        let s = sc.image_to_flange(Plane::S);
        // Pixel (0, 0) near (0, 10, 60) in L; u along +z_L.
        assert!((s.translation.vector - Vector3::new(0.0, 10.0, 60.0)).norm() < 3.0);
        assert!((s.rotation * Vector3::x() - Vector3::z()).norm() < 0.03);
        let t = sc.image_to_flange(Plane::T);
        let apex = t * Point3::new(320.0 * 0.12, -80.0 * 0.12, 0.0);
        assert!((apex - Point3::new(0.0, 0.0, 150.0)).norm() < 4.0);
        assert!(sc.truth.probe.translation_direction.z > 0.999);
        let tip = Point3::new(500.0, 200.0, 300.0);
        let dir = Vector3::new(0.2, -0.1, 1.0);
        let r = sc.right_for_tip(&tip, &dir, 12.0, 0.7);
        let got = sc
            .truth
            .needle
            .tip_in_base(&truscal_geometry::RightFlangeToBase(r), 12.0);
        assert!((got - tip).norm() < 1e-9);
        let d = r.rotation * sc.truth.needle.direction.into_inner();
        assert!((d - dir.normalize()).norm() < 1e-12);
    }

    #[test]
    fn derived_seeds_differ_by_tag_and_index() {
        assert_ne!(derive_seed(1, "a", 0), derive_seed(1, "b", 0));
        assert_ne!(derive_seed(1, "a", 0), derive_seed(1, "a", 1));
        assert_eq!(derive_seed(5, "pivot", 3), derive_seed(5, "pivot", 3));
    }
}
