//! Seeded synthetic sessions for the joint refinement's tests (no images): a true parameter
//! set in the typical geometry of the project (probe shaft along `+z_L`, S plane = the y-z
//! plane of `L` with `u` along `z_L` and `v` along `y_L`, T plane perpendicular to the shaft
//! at `z_L ~ 150` mm, `n ~ v_p ~ z_L`, needle ~ parallel to the shaft), the five procedures'
//! observations generated from it with pose noise (recorded `B_T_R`, `B_T_L` off by
//! N(0, 0.05 mm) per axis and N(0, 0.01 deg) per rotation axis) and pixel noise (N(0, 0.5 px)),
//! held-out validation states, and the sequential solution the pipeline computes.

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, Unit, UnitQuaternion, Vector3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use std::collections::BTreeMap;

use crate::calibration::{Calibration, PlaneCalibration};
use crate::circle_fit::{fit_circle, CircleFitOptions};
use crate::frames::{ImageToFlange, LeftFlangeToBase, PixelSpacing, Plane, RightFlangeToBase};
use crate::joint::{ImagePoint, JointObservation};
use crate::kinematics::{base_to_plane, pixel_to_base, MotorState, NeedleModel, ProbeModel};
use crate::line_fit::{fit_line, LineFitOptions};
use crate::pivot::{pivot_calibrate, PivotOptions};
use crate::registration::{register_known_spacing, RegistrationOptions};
use crate::testutil::{gauss, gauss3, rng, rotation_within};

/// Noise and design of a synthetic session.
#[derive(Debug, Clone, Copy)]
pub struct SimConfig {
    pub seed: u64,
    pub pixel_sigma_px: f64,
    pub pose_sigma_mm: f64,
    pub pose_sigma_deg: f64,
    /// Deviation of every true parameter from the nominal design (per rotation axis), degrees.
    pub perturb_deg: f64,
    /// Tilt of the needle against `z_L` in the probe-rotation stage, degrees.
    pub rotation_needle_tilt_deg: f64,
    /// 1-sigma distance off the plane (mm) of a tip that is seen "in" the plane (beam
    /// thickness): the probe-init and validation tips and the needle-translation track.
    pub elevation_sigma_mm: f64,
}

impl SimConfig {
    pub fn new(seed: u64) -> Self {
        Self {
            seed,
            pixel_sigma_px: 0.5,
            pose_sigma_mm: 0.05,
            pose_sigma_deg: 0.01,
            perturb_deg: 1.5,
            rotation_needle_tilt_deg: 4.0,
            elevation_sigma_mm: 0.5,
        }
    }
}

/// One recorded image state.
#[derive(Debug, Clone, Copy)]
pub struct Frame {
    pub plane: Plane,
    pub right: RightFlangeToBase,
    pub left: LeftFlangeToBase,
    pub motors: MotorState,
    pub uv: (f64, f64),
    pub uv_true: (f64, f64),
    pub point: ImagePoint,
    pub left_true: LeftFlangeToBase,
}

/// A synthetic session.
#[derive(Debug, Clone)]
pub struct Dataset {
    pub truth: Calibration,
    pub pivot_true: Point3<f64>,
    pub pivot_poses: Vec<RightFlangeToBase>,
    pub init: Vec<Frame>,
    pub needle: Vec<Frame>,
    pub probe: Vec<Frame>,
    /// T-plane axis crossings during the probe translation (not used by the sequential solver).
    pub probe_t: Vec<Frame>,
    pub rotation: Vec<Frame>,
    /// A second rotation sweep with the needle tilted 20 deg (not used by the sequential solver).
    pub rotation2: Vec<Frame>,
    pub validation: Vec<Frame>,
}

fn small(g: &mut ChaCha8Rng, deg: f64) -> UnitQuaternion<f64> {
    rotation_within(g, deg)
}

fn offset(g: &mut ChaCha8Rng, mm: f64) -> Vector3<f64> {
    Vector3::new(
        g.random_range(-mm..mm),
        g.random_range(-mm..mm),
        g.random_range(-mm..mm),
    )
}

/// The true parameters, pivot point and nominal `B_T_L` of a seed.
fn truth(g: &mut ChaCha8Rng, ang: f64) -> (Calibration, Point3<f64>, Isometry3<f64>) {
    let r_s = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[
        Vector3::z(),
        Vector3::y(),
        -Vector3::x(),
    ]));
    let s = Isometry3::from_parts(
        Translation3::from(Vector3::new(0.0, 10.0, 60.0) + offset(g, 1.0)),
        small(g, ang) * UnitQuaternion::from_rotation_matrix(&r_s),
    );
    let t = Isometry3::from_parts(
        Translation3::from(Vector3::new(-30.0, 5.0, 150.0) + offset(g, 1.0)),
        small(g, ang),
    );
    let mut planes = BTreeMap::new();
    for (p, iso, sp) in [(Plane::S, s, (0.10, 0.10)), (Plane::T, t, (0.12, 0.12))] {
        planes.insert(
            p,
            PlaneCalibration {
                image_to_flange: ImageToFlange(iso),
                spacing: PixelSpacing::new(sp.0, sp.1).expect("valid"),
            },
        );
    }
    let z = Vector3::z();
    let cal = Calibration {
        needle: NeedleModel {
            tip_mm: Point3::new(
                g.random_range(-4.0..4.0),
                g.random_range(-4.0..4.0),
                150.0 + g.random_range(-2.0..2.0),
            ),
            direction: Unit::new_normalize(small(g, ang) * z),
        },
        planes,
        probe: ProbeModel {
            translation_direction: Unit::new_normalize(small(g, ang) * z),
            rotation_axis: Unit::new_normalize(small(g, ang) * z),
            rotation_center_mm: Point3::new(g.random_range(-1.0..1.0), g.random_range(-1.0..1.0), 0.0),
        },
    };
    let r_bl = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[
        -Vector3::y(),
        -Vector3::z(),
        Vector3::x(),
    ]));
    let left = Isometry3::from_parts(
        Translation3::new(350.0, 250.0, 400.0),
        UnitQuaternion::from_rotation_matrix(&r_bl),
    );
    let pivot = Point3::new(480.0, 260.0, 330.0) + offset(g, 5.0);
    (cal, pivot, left)
}

struct Gen<'a> {
    g: ChaCha8Rng,
    cfg: SimConfig,
    truth: &'a Calibration,
}

impl Gen<'_> {
    fn noisy(&mut self, iso: &Isometry3<f64>) -> Isometry3<f64> {
        let dr = UnitQuaternion::from_scaled_axis(gauss3(&mut self.g, self.cfg.pose_sigma_deg.to_radians()));
        let dt = gauss3(&mut self.g, self.cfg.pose_sigma_mm);
        Isometry3::from_parts(Translation3::from(iso.translation.vector + dt), dr * iso.rotation)
    }

    /// `B_T_R` putting the tip at `d_n` on `target` (B) with the needle along `dir` (B).
    fn place(&mut self, target: &Point3<f64>, dir: &Vector3<f64>, d_n: f64) -> Isometry3<f64> {
        let v_n = self.truth.needle.direction.into_inner();
        let spin =
            UnitQuaternion::from_axis_angle(&Unit::new_normalize(*dir), self.g.random_range(-1.0..1.0));
        let r = spin * UnitQuaternion::rotation_between(&v_n, dir).unwrap_or_else(UnitQuaternion::identity);
        let tip = self.truth.needle.tip_in_flange(d_n);
        Isometry3::from_parts(Translation3::from(target.coords - r * tip.coords), r)
    }

    fn plane(&self, p: Plane) -> PlaneCalibration {
        self.truth.planes[&p]
    }

    /// A recorded frame of the true state (right, left, motors), seen in `plane`.
    fn frame(
        &mut self,
        plane: Plane,
        right: &Isometry3<f64>,
        left: &Isometry3<f64>,
        m: MotorState,
        point: ImagePoint,
    ) -> Frame {
        let pc = self.plane(plane);
        let tip_b = right * self.truth.needle.tip_in_flange(m.needle_mm);
        let ll = LeftFlangeToBase(*left);
        let q = base_to_plane(&ll, &self.truth.probe, &pc.image_to_flange, &m, &tip_b);
        let q = match point {
            ImagePoint::Tip | ImagePoint::TrackTip | ImagePoint::TipProjection => q,
            ImagePoint::AxisCrossing | ImagePoint::TrackCrossing => {
                let img = self
                    .truth
                    .probe
                    .image_to_flange(&pc.image_to_flange, m.probe_mm, m.probe_deg);
                let d =
                    img.0.inverse_transform_vector(&left.inverse_transform_vector(
                        &(right.rotation * self.truth.needle.direction.into_inner()),
                    ));
                q - d * (q.z / d.z)
            }
        };
        let uv_true = pc.spacing.plane_mm_to_pixel(&q);
        let s = self.cfg.pixel_sigma_px;
        let uv = (
            uv_true.0 + gauss(&mut self.g, s),
            uv_true.1 + gauss(&mut self.g, s),
        );
        Frame {
            plane,
            right: RightFlangeToBase(self.noisy(right)),
            left: LeftFlangeToBase(self.noisy(left)),
            motors: m,
            uv,
            uv_true,
            point,
            left_true: ll,
        }
    }

    /// The base point of pixel `uv` of `plane` at motors `m` and `B_T_L = left` (truth).
    fn pixel_point(
        &self,
        plane: Plane,
        left: &Isometry3<f64>,
        m: &MotorState,
        uv: (f64, f64),
    ) -> Point3<f64> {
        let pc = self.plane(plane);
        pixel_to_base(
            &LeftFlangeToBase(*left),
            &self.truth.probe,
            &pc.image_to_flange,
            &pc.spacing,
            m,
            uv.0,
            uv.1,
        )
    }

    /// `p` (B) moved off `plane` (at motors `m`, `B_T_L = left`) by N(0, elevation sigma).
    fn off_plane(
        &mut self,
        plane: Plane,
        left: &Isometry3<f64>,
        m: &MotorState,
        p: Point3<f64>,
    ) -> Point3<f64> {
        let img =
            self.truth
                .probe
                .image_to_flange(&self.plane(plane).image_to_flange, m.probe_mm, m.probe_deg);
        let normal = left.rotation * (img.0.rotation * Vector3::z());
        p + normal * gauss(&mut self.g, self.cfg.elevation_sigma_mm)
    }

    fn random_pixel(&mut self, plane: Plane) -> (f64, f64) {
        match plane {
            Plane::S => (self.g.random_range(40.0..560.0), self.g.random_range(30.0..370.0)),
            Plane::T => (self.g.random_range(40.0..460.0), self.g.random_range(30.0..370.0)),
        }
    }

    /// A needle direction in `B` within `deg` of `z_L` (per rotation axis).
    fn dir_near_shaft(&mut self, left: &Isometry3<f64>, deg: f64) -> Vector3<f64> {
        left.rotation * (small(&mut self.g, deg) * Vector3::z())
    }
}

/// The synthetic session of `cfg`.
pub fn generate(cfg: &SimConfig) -> Dataset {
    let mut g = rng(cfg.seed);
    let (truth, pivot_true, left0) = truth(&mut g, cfg.perturb_deg);
    let mut gen = Gen {
        g,
        cfg: *cfg,
        truth: &truth,
    };
    let zero = MotorState::default();
    // 1. pivot: 30 poses within +-30 deg of a common attitude.
    let base_att = UnitQuaternion::from_euler_angles(0.3, -0.2, 1.1);
    let pivot_poses = (0..30)
        .map(|_| {
            let r = small(&mut gen.g, 30.0) * base_att;
            let iso = Isometry3::from_parts(
                Translation3::from(pivot_true.coords - r * truth.needle.tip_mm.coords),
                r,
            );
            RightFlangeToBase(gen.noisy(&iso))
        })
        .collect();
    // 2. probe-init: the tip at random pixels of S (40) and T (30), probe at varied attitudes.
    let mut init = Vec::new();
    for (plane, count) in [(Plane::S, 40), (Plane::T, 30)] {
        for _ in 0..count {
            let left = Isometry3::from_parts(
                Translation3::from(offset(&mut gen.g, 10.0)),
                small(&mut gen.g, 5.0),
            ) * left0;
            let uv = gen.random_pixel(plane);
            let target = gen.pixel_point(plane, &left, &zero, uv);
            let target = gen.off_plane(plane, &left, &zero, target);
            let dir = gen.dir_near_shaft(&left, 15.0);
            let right = gen.place(&target, &dir, 0.0);
            init.push(gen.frame(plane, &right, &left, zero, ImagePoint::Tip));
        }
    }
    // Needle direction within the S plane (u axis turned 3 deg towards v), in B.
    let s_u = |gen: &Gen<'_>, left: &Isometry3<f64>| {
        let r = gen.plane(Plane::S).image_to_flange.0.rotation;
        left.rotation * (r * Vector3::new(1.0, 0.05, 0.0).normalize())
    };
    // 3. needle-translation: d_n = 0..40 mm in 2 mm steps, tip tracked in S from u = 100 px; the
    // whole track lies at one elevation off the plane (N(0, elevation sigma)).
    let target = gen.pixel_point(Plane::S, &left0, &zero, (100.0, 200.0));
    let target = gen.off_plane(Plane::S, &left0, &zero, target);
    let dir = s_u(&gen, &left0);
    let right = gen.place(&target, &dir, 0.0);
    let needle = (0..=20)
        .map(|i| {
            let m = MotorState {
                needle_mm: 2.0 * i as f64,
                ..zero
            };
            gen.frame(Plane::S, &right, &left0, m, ImagePoint::TrackTip)
        })
        .collect();
    // 4. probe-translation: d_p = -20..20 mm in 2 mm steps, needle still at d_n = 20 mm.
    let target = gen.pixel_point(Plane::S, &left0, &zero, (300.0, 200.0));
    let right = gen.place(&target, &dir, 20.0);
    let (mut probe, mut probe_t) = (Vec::new(), Vec::new());
    for i in -10..=10 {
        let m = MotorState {
            needle_mm: 20.0,
            probe_mm: 2.0 * i as f64,
            probe_deg: 0.0,
        };
        probe.push(gen.frame(Plane::S, &right, &left0, m, ImagePoint::TipProjection));
        probe_t.push(gen.frame(Plane::T, &right, &left0, m, ImagePoint::AxisCrossing));
    }
    // 5. probe-rotation: theta = -40..40 deg in 4 deg steps, needle through (0, 30, 150) in L,
    // tilted against z_L.
    let tilt = cfg.rotation_needle_tilt_deg.to_radians();
    let dir_l = Vector3::new(tilt.sin(), 0.3 * tilt.sin(), tilt.cos()).normalize();
    let target = left0 * Point3::new(0.0, 30.0, 150.0);
    let right = gen.place(&target, &(left0.rotation * dir_l), 10.0);
    let sweep = |gen: &mut Gen<'_>, right: &Isometry3<f64>| -> Vec<Frame> {
        (-10..=10)
            .map(|i| {
                let m = MotorState {
                    needle_mm: 10.0,
                    probe_mm: 0.0,
                    probe_deg: 4.0 * i as f64,
                };
                gen.frame(Plane::T, right, &left0, m, ImagePoint::AxisCrossing)
            })
            .collect()
    };
    let rotation = sweep(&mut gen, &right);
    // The second sweep: the needle tilted 20 deg (towards -x_L), through (5, 20, 150) in L.
    let dir2 = Vector3::new(-(20f64.to_radians().sin()), 0.0, 20f64.to_radians().cos());
    let right2 = gen.place(
        &(left0 * Point3::new(5.0, 20.0, 150.0)),
        &(left0.rotation * dir2),
        10.0,
    );
    let rotation2 = sweep(&mut gen, &right2);
    // Validation: 40 combined states at another probe pose, tips at random pixels of S and T.
    let left_v = Isometry3::from_parts(
        Translation3::new(20.0, -15.0, 10.0),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 8f64.to_radians()),
    ) * left0
        * Isometry3::rotation(Vector3::new(0.0, 0.0, 6f64.to_radians()));
    let mut validation = Vec::new();
    for k in 0..40 {
        let plane = if k % 2 == 0 { Plane::S } else { Plane::T };
        let m = MotorState {
            needle_mm: gen.g.random_range(0.0..30.0),
            probe_mm: gen.g.random_range(-15.0..15.0),
            probe_deg: gen.g.random_range(-30.0..30.0),
        };
        let uv = gen.random_pixel(plane);
        let target = gen.pixel_point(plane, &left_v, &m, uv);
        let target = gen.off_plane(plane, &left_v, &m, target);
        let dir = gen.dir_near_shaft(&left_v, 10.0);
        let right = gen.place(&target, &dir, m.needle_mm);
        validation.push(gen.frame(plane, &right, &left_v, m, ImagePoint::Tip));
    }
    Dataset {
        truth: truth.clone(),
        pivot_true,
        pivot_poses,
        init,
        needle,
        probe,
        probe_t,
        rotation,
        rotation2,
        validation,
    }
}

fn plane_point(cal: &Calibration, f: &Frame) -> Point3<f64> {
    let pc = cal.planes[&f.plane];
    pc.image_to_flange.0 * pc.spacing.pixel_to_plane_mm(f.uv.0, f.uv.1)
}

/// The sequential solution (the pipeline's five procedures, known spacings): calibration and
/// pivot point.
pub fn sequential(ds: &Dataset) -> (Calibration, Point3<f64>) {
    let piv = pivot_calibrate(&ds.pivot_poses, &PivotOptions::default()).expect("pivot");
    let tip = piv.tip_in_flange_mm;
    let mut planes = BTreeMap::new();
    for plane in Plane::ALL {
        let fr: Vec<&Frame> = ds.init.iter().filter(|f| f.plane == plane).collect();
        let px: Vec<(f64, f64)> = fr.iter().map(|f| f.uv).collect();
        let pts: Vec<Point3<f64>> = fr
            .iter()
            .map(|f| f.left.0.inverse_transform_point(&(f.right.0 * tip)))
            .collect();
        let sp = ds.truth.planes[&plane].spacing;
        let rep =
            register_known_spacing(&px, &pts, sp, &RegistrationOptions::default()).expect("registration");
        planes.insert(
            plane,
            PlaneCalibration {
                image_to_flange: rep.image_to_flange,
                spacing: sp,
            },
        );
    }
    let mut cal = Calibration {
        needle: NeedleModel {
            tip_mm: tip,
            direction: Vector3::z_axis(),
        },
        planes,
        probe: ds.truth.probe,
    };
    let pts: Vec<Point3<f64>> = ds
        .needle
        .iter()
        .map(|f| {
            f.right
                .0
                .inverse_transform_point(&(f.left.0 * plane_point(&cal, f)))
        })
        .collect();
    let cmds: Vec<f64> = ds.needle.iter().map(|f| f.motors.needle_mm).collect();
    cal.needle.direction = fit_line(&pts, &cmds, &LineFitOptions::default())
        .expect("v_n")
        .direction;
    let disp: Vec<Point3<f64>> = ds
        .probe
        .iter()
        .map(|f| {
            let tip_l = f
                .left
                .0
                .inverse_transform_point(&cal.needle.tip_in_base(&f.right, f.motors.needle_mm));
            Point3::from(tip_l - plane_point(&cal, f))
        })
        .collect();
    let cmds: Vec<f64> = ds.probe.iter().map(|f| f.motors.probe_mm).collect();
    cal.probe.translation_direction = fit_line(&disp, &cmds, &LineFitOptions::default())
        .expect("v_p")
        .direction;
    let pts: Vec<Point3<f64>> = ds.rotation.iter().map(|f| plane_point(&cal, f)).collect();
    let angles: Vec<f64> = ds.rotation.iter().map(|f| -f.motors.probe_deg).collect();
    let c = fit_circle(&pts, &angles, &CircleFitOptions::default()).expect("circle");
    cal.probe.rotation_axis = c.axis;
    cal.probe.rotation_center_mm = c.center_mm;
    (cal, piv.pivot_in_base_mm)
}

fn image_obs(f: &Frame) -> JointObservation {
    JointObservation::Image {
        plane: f.plane,
        right: f.right,
        left: f.left,
        motors: f.motors,
        uv_px: f.uv,
        point: f.point,
    }
}

/// Observations beyond the paper's protocol that only the joint refinement can use.
#[derive(Debug, Clone, Copy)]
pub struct Extras {
    /// T-plane axis crossings during the probe translation.
    pub probe_t: bool,
    /// The second rotation sweep (needle tilted 20 deg against the shaft).
    pub rotation2: bool,
}

/// The joint observations of the calibration stages (with the chosen extras), grouped by stage.
pub fn joint_obs_with(ds: &Dataset, extras: Extras) -> Vec<(String, JointObservation)> {
    let mut out = joint_obs(ds, extras.probe_t);
    if extras.rotation2 {
        out.extend(
            ds.rotation2
                .iter()
                .map(|f| ("probe-rotation".to_string(), image_obs(f))),
        );
    }
    out
}

/// The joint observations of the calibration stages (T crossings of the probe translation
/// only with `with_probe_t`), grouped by stage.
pub fn joint_obs(ds: &Dataset, with_probe_t: bool) -> Vec<(String, JointObservation)> {
    let mut out: Vec<(String, JointObservation)> = ds
        .pivot_poses
        .iter()
        .map(|&right| ("pivot".to_string(), JointObservation::Pivot { right }))
        .collect();
    let stages: [(&str, &[Frame]); 4] = [
        ("probe-init", &ds.init),
        ("needle-translation", &ds.needle),
        ("probe-translation", &ds.probe),
        ("probe-rotation", &ds.rotation),
    ];
    for (name, frames) in stages {
        out.extend(frames.iter().map(|f| (name.to_string(), image_obs(f))));
    }
    if with_probe_t {
        out.extend(
            ds.probe_t
                .iter()
                .map(|f| ("probe-translation".to_string(), image_obs(f))),
        );
    }
    out
}

/// Per validation frame: `|B_T_R P(d_n) - B_T_L L_T_img(d_p, theta) p|` (mm) with the recorded
/// poses and seen pixels, as the pipeline's validation computes it.
pub fn system_errors(cal: &Calibration, frames: &[Frame]) -> Vec<f64> {
    frames
        .iter()
        .map(|f| {
            let pc = cal.planes[&f.plane];
            let kin = cal.needle.tip_in_base(&f.right, f.motors.needle_mm);
            let seen = pixel_to_base(
                &f.left,
                &cal.probe,
                &pc.image_to_flange,
                &pc.spacing,
                &f.motors,
                f.uv.0,
                f.uv.1,
            );
            (kin - seen).norm()
        })
        .collect()
}

/// The error (mm, in `B`) of mapping the true pixel of a validation frame with `cal` instead
/// of the truth (true `B_T_L`): the calibration's part of the mapping error.
pub fn mapping_error(cal: &Calibration, truth: &Calibration, f: &Frame) -> Vector3<f64> {
    let map = |c: &Calibration| {
        let pc = c.planes[&f.plane];
        pixel_to_base(
            &f.left_true,
            &c.probe,
            &pc.image_to_flange,
            &pc.spacing,
            &f.motors,
            f.uv_true.0,
            f.uv_true.1,
        )
    };
    map(cal) - map(truth)
}
