//! The states of every stage: true motors and true flange poses that put the needle tip
//! where each procedure of the paper wants it, and the frames recorded at each state.

use nalgebra::{Isometry3, Point3, Translation3, Vector3};
use rand::Rng;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use truscal_geometry::{MotorState, Plane};

use crate::labels::fan_contains;
use crate::options::SimOptions;
use crate::scene::{derive_seed, small_rotation, Scene};

/// Hard cases applied to one state's frames.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct HardFlags {
    /// Rendered without the needle.
    pub no_needle: bool,
    /// Calcifications and a straight reflector added.
    pub decoys: bool,
    /// Weak needle echo.
    pub low_contrast: bool,
    /// Bright, heavy speckle.
    pub heavy_speckle: bool,
    /// Elevation shift of the true needle off the imaged plane, mm (0: none).
    pub out_of_plane_mm: f64,
}

impl HardFlags {
    /// The flags as `;`-separated names (empty for none), as in `truth/<stage>/poses.csv`.
    pub fn names(&self) -> String {
        let mut v = Vec::new();
        if self.no_needle {
            v.push("no-needle");
        }
        if self.decoys {
            v.push("decoys");
        }
        if self.low_contrast {
            v.push("low-contrast");
        }
        if self.heavy_speckle {
            v.push("heavy-speckle");
        }
        if self.out_of_plane_mm != 0.0 {
            v.push("out-of-plane");
        }
        v.join(";")
    }
}

/// One recorded state (true values).
#[derive(Debug, Clone, PartialEq)]
pub struct State {
    /// Frame id, unique within the stage.
    pub frame: u32,
    /// True motor values.
    pub motors: MotorState,
    /// True `B_T_R`.
    pub right: Isometry3<f64>,
    /// True `B_T_L`.
    pub left: Isometry3<f64>,
    /// Planes imaged at this state.
    pub planes: Vec<Plane>,
    /// Hard cases of this state's frames.
    pub hard: HardFlags,
}

/// A stage folder's states.
#[derive(Debug, Clone, PartialEq)]
pub struct StagePlan {
    /// Folder name relative to the session (e.g. `validation/combined`).
    pub name: String,
    /// The states in recording order.
    pub states: Vec<State>,
    /// Whether the stage is a calibration procedure (tip placed exactly in the imaged plane).
    pub calibration: bool,
}

struct Ctx<'a> {
    scene: &'a Scene,
    opts: &'a SimOptions,
}

fn motors(needle_mm: f64, probe_mm: f64, probe_deg: f64) -> MotorState {
    MotorState {
        needle_mm,
        probe_mm,
        probe_deg,
    }
}

fn roll(rng: &mut ChaCha8Rng) -> f64 {
    rng.random_range(-std::f64::consts::PI..std::f64::consts::PI)
}

impl Ctx<'_> {
    /// Right pose placing the tip at plane point `q` (mm) with plane direction `d`.
    fn place(
        &self,
        plane: Plane,
        left: &Isometry3<f64>,
        m: &MotorState,
        q: Point3<f64>,
        d: Vector3<f64>,
        roll_rad: f64,
    ) -> Isometry3<f64> {
        let b = self.scene.plane_to_base(plane, left, m);
        self.scene
            .right_for_tip(&(b * q), &(b.rotation * d), m.needle_mm, roll_rad)
    }

    fn s_extent_mm(&self) -> [f64; 2] {
        let p = &self.opts.s_plane;
        [
            (p.width_px.max(1) - 1) as f64 * p.spacing_mm[0],
            (p.height_px.max(1) - 1) as f64 * p.spacing_mm[1],
        ]
    }

    /// A random tip point (mm) in the T fan, `rho` from the apex between the given limits.
    fn random_fan_point(&self, rng: &mut ChaCha8Rng, rho_mm: (f64, f64), max_angle_deg: f64) -> Point3<f64> {
        let t = &self.opts.t_plane;
        let [sx, sy] = t.spacing_mm;
        let apex = [t.apex_px[0] * sx, t.apex_px[1] * sy];
        let half = max_angle_deg.min(t.half_angle_deg - 10.0).max(1.0);
        let mut last = Point3::new(apex[0], apex[1] + rho_mm.0, 0.0);
        for _ in 0..200 {
            let rho = rng.random_range(rho_mm.0..rho_mm.1.max(rho_mm.0 + 1e-3));
            let phi = rng.random_range(-half..half).to_radians();
            let p = Point3::new(apex[0] + rho * phi.sin(), apex[1] + rho * phi.cos(), 0.0);
            let (u, v) = (p.x / sx, p.y / sy);
            last = p;
            if fan_contains(t, u, v)
                && u > 20.0
                && v > 20.0
                && u < t.width_px as f64 - 20.0
                && v < t.height_px as f64 - 20.0
            {
                return p;
            }
        }
        last
    }

    fn tilted_across(rng: &mut ChaCha8Rng, max_deg: f64) -> Vector3<f64> {
        let a = rng.random_range(-max_deg..=max_deg).to_radians();
        let b = rng.random_range(-max_deg..=max_deg).to_radians();
        Vector3::new(a.tan(), b.tan(), 1.0).normalize()
    }

    fn in_plane(alpha_deg: f64, beta_deg: f64, sign: f64) -> Vector3<f64> {
        let (a, b) = (alpha_deg.to_radians(), beta_deg.to_radians());
        Vector3::new(sign * a.cos() * b.cos(), a.sin() * b.cos(), b.sin())
    }

    fn pivot(&self, rng: &mut ChaCha8Rng) -> Vec<State> {
        let sc = self.scene;
        let v_n = sc.truth.needle.direction.into_inner();
        let nominal = crate::scene::rotation_between(&v_n, &-Vector3::z());
        let spread = self.opts.stages.pivot_spread_deg;
        (0..self.opts.stages.pivot_poses)
            .map(|i| {
                let rot = nominal * small_rotation(rng, spread);
                let t = sc.pivot_point_mm - rot * sc.truth.needle.tip_mm;
                State {
                    frame: i as u32,
                    motors: MotorState::default(),
                    right: Isometry3::from_parts(Translation3::from(t), rot),
                    left: sc.left_nominal,
                    planes: Vec::new(),
                    hard: HardFlags::default(),
                }
            })
            .collect()
    }

    fn probe_init(&self, rng: &mut ChaCha8Rng) -> Vec<State> {
        let st = &self.opts.stages;
        let ext = self.s_extent_mm();
        let m = MotorState::default();
        let mut out = Vec::new();
        let n_total = st.probe_init_s + st.probe_init_t;
        for i in 0..n_total {
            let spread = st.probe_init_spread_deg;
            let left = Translation3::from(Vector3::new(
                rng.random_range(-20.0..20.0),
                rng.random_range(-20.0..20.0),
                rng.random_range(-20.0..20.0),
            )) * self.scene.left_nominal
                * small_rotation(rng, spread);
            let (plane, q, d) = if i < st.probe_init_s {
                let q = Point3::new(
                    rng.random_range(0.1..0.9) * ext[0],
                    rng.random_range(0.12..0.9) * ext[1],
                    0.0,
                );
                let d = Self::in_plane(rng.random_range(-10.0..10.0), rng.random_range(-2.0..2.0), 1.0);
                (Plane::S, q, d)
            } else {
                let r0 = self.opts.t_plane.radius_mm;
                let q = self.random_fan_point(rng, (r0 + 6.0, r0 + 45.0), 50.0);
                (Plane::T, q, Self::tilted_across(rng, 15.0))
            };
            let right = self.place(plane, &left, &m, q, d, roll(rng));
            out.push(State {
                frame: i as u32,
                motors: m,
                right,
                left,
                planes: vec![plane],
                hard: HardFlags::default(),
            });
        }
        out
    }

    fn needle_translation(&self, rng: &mut ChaCha8Rng, left: Isometry3<f64>) -> Vec<State> {
        let values = self.opts.stages.needle_sweep_mm.values();
        let (lo, hi) = (
            values.first().copied().unwrap_or(0.0),
            values.last().copied().unwrap_or(0.0),
        );
        let ext = self.s_extent_mm();
        let alpha = rng.random_range(-4.0f64..4.0);
        let d = Self::in_plane(alpha, 0.0, 1.0);
        let span = hi - lo;
        let q0 = Point3::new(
            0.5 * (ext[0] - span * d.x),
            rng.random_range(0.3..0.7) * ext[1] - 0.5 * span * d.y,
            0.0,
        );
        let m0 = motors(lo, 0.0, 0.0);
        let right = self.place(Plane::S, &left, &m0, q0, d, roll(rng));
        values
            .iter()
            .enumerate()
            .map(|(i, &dn)| State {
                frame: i as u32,
                motors: motors(dn, 0.0, 0.0),
                right,
                left,
                planes: vec![Plane::S],
                hard: HardFlags::default(),
            })
            .collect()
    }

    fn probe_translation(&self, rng: &mut ChaCha8Rng, left: Isometry3<f64>) -> Vec<State> {
        let values = self.opts.stages.probe_sweep_mm.values();
        let mid = 0.5 * (values.first().copied().unwrap_or(0.0) + values.last().copied().unwrap_or(0.0));
        let ext = self.s_extent_mm();
        let reversed = self.opts.t_frames_in_translation;
        let d = Self::in_plane(
            rng.random_range(-3.0..3.0),
            0.0,
            if reversed { -1.0 } else { 1.0 },
        );
        let q = Point3::new(0.5 * ext[0], rng.random_range(0.3..0.7) * ext[1], 0.0);
        let right = self.place(Plane::S, &left, &motors(0.0, mid, 0.0), q, d, roll(rng));
        let planes = if reversed {
            vec![Plane::S, Plane::T]
        } else {
            vec![Plane::S]
        };
        values
            .iter()
            .enumerate()
            .map(|(i, &dp)| State {
                frame: i as u32,
                motors: motors(0.0, dp, 0.0),
                right,
                left,
                planes: planes.clone(),
                hard: HardFlags::default(),
            })
            .collect()
    }

    fn probe_rotation(&self, rng: &mut ChaCha8Rng, left: Isometry3<f64>) -> Vec<State> {
        let t = &self.opts.t_plane;
        let apex = [t.apex_px[0] * t.spacing_mm[0], t.apex_px[1] * t.spacing_mm[1]];
        let rho = self.opts.stages.rotation_radius_mm + rng.random_range(0.0..5.0);
        let phi = rng.random_range(-5.0f64..5.0).to_radians();
        let q = Point3::new(apex[0] + rho * phi.sin(), apex[1] + rho * phi.cos(), 0.0);
        let d = Self::tilted_across(rng, 5.0);
        let right = self.place(Plane::T, &left, &MotorState::default(), q, d, roll(rng));
        self.opts
            .stages
            .rotation_sweep_deg
            .values()
            .iter()
            .enumerate()
            .map(|(i, &th)| State {
                frame: i as u32,
                motors: motors(0.0, 0.0, th),
                right,
                left,
                planes: vec![Plane::T],
                hard: HardFlags::default(),
            })
            .collect()
    }

    fn combined(&self, rng: &mut ChaCha8Rng, left: Isometry3<f64>) -> Vec<State> {
        let ext = self.s_extent_mm();
        (0..self.opts.stages.combined_states)
            .map(|i| {
                let dn = rng.random_range(0.0..40.0);
                let dp = rng.random_range(0.0..40.0);
                let (plane, m, q, d) = if i % 2 == 0 {
                    let q = Point3::new(
                        rng.random_range(0.15..0.85) * ext[0],
                        rng.random_range(0.15..0.85) * ext[1],
                        0.0,
                    );
                    let d = Self::in_plane(rng.random_range(-5.0..5.0), 0.0, 1.0);
                    (Plane::S, motors(dn, dp, 0.0), q, d)
                } else {
                    let th = rng.random_range(-40.0..40.0);
                    let r0 = self.opts.t_plane.radius_mm;
                    let q = self.random_fan_point(rng, (r0 + 8.0, r0 + 40.0), 40.0);
                    (Plane::T, motors(dn, dp, th), q, Self::tilted_across(rng, 8.0))
                };
                State {
                    frame: i as u32,
                    motors: m,
                    right: self.place(plane, &left, &m, q, d, roll(rng)),
                    left,
                    planes: vec![plane],
                    hard: HardFlags::default(),
                }
            })
            .collect()
    }

    /// Draws the hard cases of a stage's imaged states and shifts out-of-plane needles.
    fn apply_hard_cases(&self, rng: &mut ChaCha8Rng, states: &mut [State]) {
        let h = &self.opts.hard;
        for s in states.iter_mut().filter(|s| !s.planes.is_empty()) {
            let mut f = HardFlags {
                no_needle: rng.random::<f64>() < h.no_needle,
                decoys: rng.random::<f64>() < h.decoys,
                low_contrast: rng.random::<f64>() < h.low_contrast,
                heavy_speckle: rng.random::<f64>() < h.heavy_speckle,
                out_of_plane_mm: 0.0,
            };
            let oop = rng.random::<f64>() < h.out_of_plane;
            let mag = rng.random_range(0.4..1.0) * h.out_of_plane_mm;
            let sign = if rng.random::<bool>() { 1.0 } else { -1.0 };
            if oop && !f.no_needle && mag > 0.0 {
                f.out_of_plane_mm = sign * mag;
                let b = self.scene.plane_to_base(s.planes[0], &s.left, &s.motors);
                let normal = b.rotation * Vector3::z();
                s.right = Translation3::from(normal * f.out_of_plane_mm) * s.right;
            }
            s.hard = f;
        }
    }
}

/// The stages of a session, in folder order.
pub fn plan_session(scene: &Scene, opts: &SimOptions) -> Vec<StagePlan> {
    let ctx = Ctx { scene, opts };
    let rng_for = |name: &str| ChaCha8Rng::seed_from_u64(derive_seed(opts.seed, name, 0));
    let mut stages = Vec::new();
    let mut add = |name: &str, calibration: bool, f: &dyn Fn(&mut ChaCha8Rng) -> Vec<State>| {
        let mut rng = rng_for(name);
        let mut states = f(&mut rng);
        let mut hard_rng = ChaCha8Rng::seed_from_u64(derive_seed(opts.seed, name, 1));
        ctx.apply_hard_cases(&mut hard_rng, &mut states);
        stages.push(StagePlan {
            name: name.to_string(),
            states,
            calibration,
        });
    };
    let (ln, lv) = (scene.left_nominal, scene.left_validation);
    add("pivot", true, &|r| ctx.pivot(r));
    add("probe-init", true, &|r| ctx.probe_init(r));
    add("needle-translation", true, &|r| ctx.needle_translation(r, ln));
    add("probe-translation", true, &|r| ctx.probe_translation(r, ln));
    add("probe-rotation", true, &|r| ctx.probe_rotation(r, ln));
    if opts.stages.validation {
        add("validation/needle-translation", false, &|r| {
            ctx.needle_translation(r, lv)
        });
        add("validation/probe-translation", false, &|r| {
            ctx.probe_translation(r, lv)
        });
        add("validation/probe-rotation", false, &|r| ctx.probe_rotation(r, lv));
        add("validation/combined", false, &|r| ctx.combined(r, lv));
    }
    stages
}
