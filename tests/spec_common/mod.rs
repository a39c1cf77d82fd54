//! Sessions written from the session spec's equations alone (`docs/format.md`,
//! `/work/shared/spec/session-format.md`), for tests that must not share a convention with the
//! code under test: no geometry-crate function builds the truth here. Quaternions are in ROS
//! order `(qx, qy, qz, qw)`; a pose `B_T_X` maps points of `X` to `B`; the needle tip in `R` is
//! `P(d_n) = P_t(0) + d_n v_n`; an image plane maps to `L` as
//! `L_T_img(d_p, theta) = Trans(d_p v_p) Rot(n, c0, theta) L_T_img(0, 0)`, `theta` right-handed
//! about `n` (degrees in `poses.csv`); a pixel `(u, v)` is the plane point `(u sx, v sy, 0)`.
//!
//! The design follows the paper's procedures, with one difference from truscal's simulator: in
//! the probe-rotation stage the needle, kept close to parallel to the probe, crosses the T plane
//! with its tip [`Design::rotation_tip_beyond_mm`] beyond it (the paper's procedure 5 tracks the
//! crossing point), while in `validation/probe-rotation` the tip lies in the plane. Labels are
//! the true axis pixels (S: the tip; T: where the axis crosses the plane). No images are
//! written (the image columns name files that do not exist): calibrate from labels or tracks.
#![allow(dead_code)]

/// A 3-vector, mm or unitless.
pub type V3 = [f64; 3];

pub fn add(a: V3, b: V3) -> V3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
pub fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
pub fn scale(a: V3, s: f64) -> V3 {
    [a[0] * s, a[1] * s, a[2] * s]
}
pub fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
pub fn cross(a: V3, b: V3) -> V3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
pub fn norm(a: V3) -> f64 {
    dot(a, a).sqrt()
}
pub fn unit(a: V3) -> V3 {
    scale(a, 1.0 / norm(a))
}

/// A unit quaternion in ROS order `[qx, qy, qz, qw]`.
pub type Quat = [f64; 4];

/// The rotation by `angle_rad` right-handed about the unit `axis`.
pub fn quat_axis_angle(axis: V3, angle_rad: f64) -> Quat {
    let a = unit(axis);
    let (s, c) = (0.5 * angle_rad).sin_cos();
    [a[0] * s, a[1] * s, a[2] * s, c]
}

/// `a * b` (apply `b` first).
pub fn quat_mul(a: Quat, b: Quat) -> Quat {
    let ([ax, ay, az, aw], [bx, by, bz, bw]) = (a, b);
    [
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ]
}

pub fn quat_conj(q: Quat) -> Quat {
    [-q[0], -q[1], -q[2], q[3]]
}

/// `q v q*`.
pub fn rotate(q: Quat, v: V3) -> V3 {
    let p = quat_mul(quat_mul(q, [v[0], v[1], v[2], 0.0]), quat_conj(q));
    [p[0], p[1], p[2]]
}

/// The rotation that takes the unit `a` to the unit `b` by the smallest angle.
pub fn quat_between(a: V3, b: V3) -> Quat {
    let (a, b) = (unit(a), unit(b));
    let c = cross(a, b);
    let d = dot(a, b);
    if norm(c) < 1e-12 {
        if d > 0.0 {
            return [0.0, 0.0, 0.0, 1.0];
        }
        let other = if a[0].abs() < 0.9 {
            [1.0, 0.0, 0.0]
        } else {
            [0.0, 1.0, 0.0]
        };
        return quat_axis_angle(cross(a, other), std::f64::consts::PI);
    }
    quat_axis_angle(c, d.clamp(-1.0, 1.0).acos())
}

/// A rigid transform: `x -> q x + t`.
#[derive(Debug, Clone, Copy)]
pub struct Pose {
    pub q: Quat,
    pub t: V3,
}

impl Pose {
    pub fn apply(&self, x: V3) -> V3 {
        add(rotate(self.q, x), self.t)
    }
    pub fn inverse_apply(&self, y: V3) -> V3 {
        rotate(quat_conj(self.q), sub(y, self.t))
    }
    /// `self * other` (apply `other` first).
    pub fn then_after(&self, other: &Pose) -> Pose {
        Pose {
            q: quat_mul(self.q, other.q),
            t: self.apply(other.t),
        }
    }
    /// The rotation matrix, row-major.
    pub fn matrix(&self) -> [[f64; 4]; 4] {
        let col = |e: V3| rotate(self.q, e);
        let (c0, c1, c2) = (col([1.0, 0.0, 0.0]), col([0.0, 1.0, 0.0]), col([0.0, 0.0, 1.0]));
        [
            [c0[0], c1[0], c2[0], self.t[0]],
            [c0[1], c1[1], c2[1], self.t[1]],
            [c0[2], c1[2], c2[2], self.t[2]],
            [0.0, 0.0, 0.0, 1.0],
        ]
    }
}

/// A small, seeded random source (splitmix64; Box-Muller normals).
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Self(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 0xD1B5_4A32_D192_ED03)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in `[lo, hi)`.
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * ((self.next_u64() >> 11) as f64 / (1u64 << 53) as f64)
    }
    pub fn normal(&mut self, sigma: f64) -> f64 {
        let u1 = self.uniform(1e-12, 1.0);
        let u2 = self.uniform(0.0, 1.0);
        sigma * (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }
    /// A rotation by a random angle up to `max_deg` about a random axis.
    pub fn small_rotation(&mut self, max_deg: f64) -> Quat {
        let axis = unit([self.normal(1.0), self.normal(1.0), self.normal(1.0)]);
        quat_axis_angle(axis, self.uniform(-max_deg, max_deg).to_radians())
    }
}

/// The true parameters, in the spec's frames (mm; unit directions).
#[derive(Debug, Clone, Copy)]
pub struct Truth {
    pub tip_r: V3,
    pub v_n: V3,
    pub s: Pose,
    pub t: Pose,
    pub s_spacing: [f64; 2],
    pub t_spacing: [f64; 2],
    pub v_p: V3,
    pub n: V3,
    pub c0: V3,
    pub pivot_b: V3,
}

/// Motor state: `d_n`, `d_p` (mm), `theta` (degrees).
#[derive(Debug, Clone, Copy, Default)]
pub struct Motors {
    pub d_n: f64,
    pub d_p: f64,
    pub theta_deg: f64,
}

/// S or T.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Plane {
    S,
    T,
}

impl Plane {
    pub fn name(self) -> &'static str {
        match self {
            Plane::S => "S",
            Plane::T => "T",
        }
    }
}

impl Truth {
    fn plane(&self, p: Plane) -> (Pose, [f64; 2]) {
        match p {
            Plane::S => (self.s, self.s_spacing),
            Plane::T => (self.t, self.t_spacing),
        }
    }

    /// `L_T_img(d_p, theta) = Trans(d_p v_p) Rot(n, c0, theta) L_T_img(0, 0)`.
    pub fn image_to_flange(&self, p: Plane, m: &Motors) -> Pose {
        let (at_zero, _) = self.plane(p);
        let q = quat_axis_angle(self.n, m.theta_deg.to_radians());
        // Rot(n, c0, theta): x -> c0 + R (x - c0)
        let rot = Pose {
            q,
            t: sub(self.c0, rotate(q, self.c0)),
        };
        let trans = Pose {
            q: [0.0, 0.0, 0.0, 1.0],
            t: scale(self.v_p, m.d_p),
        };
        trans.then_after(&rot).then_after(&at_zero)
    }

    /// The needle tip in `B`: `B_T_R P(d_n)`.
    pub fn tip_b(&self, right: &Pose, d_n: f64) -> V3 {
        right.apply(add(self.tip_r, scale(self.v_n, d_n)))
    }

    /// The plane frame (mm) of the point `x_b` of `B` at the state.
    pub fn in_plane_frame(&self, p: Plane, left: &Pose, m: &Motors, x_b: V3) -> V3 {
        self.image_to_flange(p, m).inverse_apply(left.inverse_apply(x_b))
    }

    /// The pixel of a plane-frame point (its elevation dropped).
    pub fn pixel(&self, p: Plane, x: V3) -> (f64, f64) {
        let (_, sp) = self.plane(p);
        (x[0] / sp[0], x[1] / sp[1])
    }

    /// The point of `B` a pixel maps to at the state.
    pub fn pixel_to_b(&self, p: Plane, left: &Pose, m: &Motors, uv: (f64, f64)) -> V3 {
        let (_, sp) = self.plane(p);
        left.apply(
            self.image_to_flange(p, m)
                .apply([uv.0 * sp[0], uv.1 * sp[1], 0.0]),
        )
    }

    /// Where the needle's axis (through the tip, direction `B_T_R v_n`) crosses the plane, in
    /// the plane frame (mm).
    pub fn crossing(&self, p: Plane, left: &Pose, right: &Pose, m: &Motors) -> V3 {
        let tip = self.in_plane_frame(p, left, m, self.tip_b(right, m.d_n));
        let img = self.image_to_flange(p, m);
        let dir = rotate(
            quat_conj(img.q),
            rotate(quat_conj(left.q), rotate(right.q, self.v_n)),
        );
        let s = tip[2] / dir[2];
        sub(tip, scale(dir, s))
    }

    /// `B_T_R` putting the tip (at `d_n`) at `target_b` with the needle along `dir_b`,
    /// rolled by `roll_rad` about it.
    pub fn right_for(&self, target_b: V3, dir_b: V3, d_n: f64, roll_rad: f64) -> Pose {
        let q = quat_mul(quat_axis_angle(dir_b, roll_rad), quat_between(self.v_n, dir_b));
        let t = sub(target_b, rotate(q, add(self.tip_r, scale(self.v_n, d_n))));
        Pose { q, t }
    }

    /// `truth.json` (calibration/1).
    pub fn json(&self) -> String {
        let m = |p: &Pose| format!("{:?}", p.matrix());
        format!(
            r#"{{"format": "calibration/1",
"needle": {{"tip_mm": {:?}, "direction": {:?}}},
"planes": {{"S": {{"image_to_flange": {}, "spacing_mm": {:?}}},
           "T": {{"image_to_flange": {}, "spacing_mm": {:?}}}}},
"probe": {{"translation_direction": {:?}, "rotation_axis": {:?}, "rotation_center_mm": {:?}}},
"stages": {{}}, "validation": {{}}}}
"#,
            self.tip_r,
            self.v_n,
            m(&self.s),
            self.s_spacing,
            m(&self.t),
            self.t_spacing,
            self.v_p,
            self.n,
            self.c0
        )
    }
}

/// The design of a session and its noise.
#[derive(Debug, Clone, Copy)]
pub struct Design {
    pub seed: u64,
    /// Recorded poses off the true ones by N(0, this) mm per axis.
    pub pose_sigma_mm: f64,
    /// ... and by N(0, this) degrees about each axis.
    pub pose_sigma_deg: f64,
    /// Recorded motor values off by N(0, this) mm or degrees.
    pub motor_sigma: f64,
    /// How far beyond the T plane the tip lies in the probe-rotation stage (along the
    /// needle), mm.
    pub rotation_tip_beyond_mm: f64,
    /// The needle's largest tilt against the probe axis in probe-rotation, degrees.
    pub rotation_needle_tilt_deg: f64,
    /// Tilt of the true `n` against the T plane's normal, degrees.
    pub axis_tilt_deg: f64,
    /// Tilt of the true `v_p` out of the S plane, degrees.
    pub v_p_out_of_s_deg: f64,
    /// Largest turn of the needle within the S plane against the probe axis in probe-init, deg.
    pub probe_init_s_spread_deg: f64,
}

impl Design {
    pub fn new(seed: u64) -> Self {
        Self {
            seed,
            pose_sigma_mm: 0.05,
            pose_sigma_deg: 0.01,
            motor_sigma: 0.01,
            rotation_tip_beyond_mm: 10.0,
            rotation_needle_tilt_deg: 4.0,
            axis_tilt_deg: 0.5,
            v_p_out_of_s_deg: 0.0,
            probe_init_s_spread_deg: 20.0,
        }
    }

    /// No noise at all.
    pub fn exact(seed: u64) -> Self {
        Self {
            pose_sigma_mm: 0.0,
            pose_sigma_deg: 0.0,
            motor_sigma: 0.0,
            ..Self::new(seed)
        }
    }
}

/// One recorded state: true poses, recorded poses, motors, and the true pixel per plane.
#[derive(Debug, Clone)]
pub struct State {
    pub frame: usize,
    pub motors: Motors,
    pub recorded: Motors,
    pub right: Pose,
    pub left: Pose,
    pub right_rec: Pose,
    pub left_rec: Pose,
    /// The plane imaged and its true axis pixel (`None`: no image).
    pub image: Option<(Plane, (f64, f64))>,
}

/// A stage folder's states.
#[derive(Debug, Clone)]
pub struct Stage {
    pub name: String,
    pub states: Vec<State>,
}

/// A session: truth and stages.
#[derive(Debug, Clone)]
pub struct SpecSession {
    pub truth: Truth,
    pub stages: Vec<Stage>,
}

fn noisy(rng: &mut Rng, p: &Pose, d: &Design) -> Pose {
    let q = quat_mul(
        quat_mul(
            quat_axis_angle([1.0, 0.0, 0.0], rng.normal(d.pose_sigma_deg).to_radians()),
            quat_axis_angle([0.0, 1.0, 0.0], rng.normal(d.pose_sigma_deg).to_radians()),
        ),
        quat_axis_angle([0.0, 0.0, 1.0], rng.normal(d.pose_sigma_deg).to_radians()),
    );
    Pose {
        q: quat_mul(q, p.q),
        t: add(
            p.t,
            [
                rng.normal(d.pose_sigma_mm),
                rng.normal(d.pose_sigma_mm),
                rng.normal(d.pose_sigma_mm),
            ],
        ),
    }
}

/// The true parameters of `seed`: probe shaft along `+z_L`; S plane with `u` along the shaft,
/// `v` along `+y_L` (normal `-x_L`); T plane perpendicular to the shaft at `z_L` about 150 mm,
/// `u` along `+x_L`, `v` along `+y_L`; each off its nominal by up to 1.5 degrees.
pub fn truth_of(rng: &mut Rng, d: &Design) -> Truth {
    let s_nominal = quat_between([0.0, 0.0, 1.0], [-1.0, 0.0, 0.0]); // normal z -> -x_L
                                                                     // then make u (x of the plane) go to +z_L: about the normal (-x_L)
    let u_now = rotate(s_nominal, [1.0, 0.0, 0.0]);
    let fix = quat_between(u_now, [0.0, 0.0, 1.0]);
    let s_q = quat_mul(rng.small_rotation(1.5), quat_mul(fix, s_nominal));
    let s = Pose {
        q: s_q,
        t: [
            rng.uniform(-1.0, 1.0),
            rng.uniform(7.0, 10.0),
            rng.uniform(55.0, 62.0),
        ],
    };
    let t_q = rng.small_rotation(1.5);
    let t = Pose {
        q: t_q,
        t: [
            rng.uniform(-44.0, -40.0),
            rng.uniform(6.0, 9.0),
            rng.uniform(146.0, 152.0),
        ],
    };
    // n: the T normal tilted by axis_tilt_deg about a random in-plane direction
    let t_normal = rotate(t_q, [0.0, 0.0, 1.0]);
    let phi = rng.uniform(0.0, std::f64::consts::TAU);
    let in_t = add(
        scale(rotate(t_q, [1.0, 0.0, 0.0]), phi.cos()),
        scale(rotate(t_q, [0.0, 1.0, 0.0]), phi.sin()),
    );
    let n = rotate(quat_axis_angle(in_t, d.axis_tilt_deg.to_radians()), t_normal);
    // v_p: along the shaft within the S plane (a small in-plane tilt), then out of it
    let s_normal = rotate(s_q, [0.0, 0.0, 1.0]);
    let s_u = rotate(s_q, [1.0, 0.0, 0.0]);
    let v_p_in = rotate(
        quat_axis_angle(s_normal, rng.uniform(-0.5, 0.5).to_radians()),
        s_u,
    );
    let v_p = rotate(
        quat_axis_angle(cross(s_normal, v_p_in), d.v_p_out_of_s_deg.to_radians()),
        v_p_in,
    );
    let v_p = unit(v_p);
    let c0_any = [rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0), 0.0];
    Truth {
        tip_r: [
            rng.uniform(-3.0, 3.0),
            rng.uniform(-3.0, 3.0),
            rng.uniform(145.0, 155.0),
        ],
        v_n: unit([rng.uniform(-0.01, 0.01), rng.uniform(-0.01, 0.01), 1.0]),
        s,
        t,
        s_spacing: [0.1, 0.1],
        t_spacing: [0.12, 0.12],
        v_p,
        n: unit(n),
        c0: c0_any,
        pivot_b: [480.0, 250.0, 320.0],
    }
}

/// Image sizes, pixels.
pub const S_SIZE: (f64, f64) = (640.0, 480.0);
pub const T_SIZE: (f64, f64) = (640.0, 480.0);

struct Builder<'a> {
    truth: &'a Truth,
    design: &'a Design,
    rng: Rng,
}

impl Builder<'_> {
    fn state(&mut self, frame: usize, m: Motors, right: Pose, left: Pose, plane: Option<Plane>) -> State {
        let d = *self.design;
        // labels mark the axis: S the tip (its in-plane position), T where the axis crosses
        let image = plane.map(|p| {
            let x = match p {
                Plane::S => self
                    .truth
                    .in_plane_frame(p, &left, &m, self.truth.tip_b(&right, m.d_n)),
                Plane::T => self.truth.crossing(p, &left, &right, &m),
            };
            (p, self.truth.pixel(p, x))
        });
        let recorded = Motors {
            d_n: m.d_n + self.rng.normal(d.motor_sigma),
            d_p: m.d_p + self.rng.normal(d.motor_sigma),
            theta_deg: m.theta_deg + self.rng.normal(d.motor_sigma),
        };
        State {
            frame,
            motors: m,
            recorded,
            right,
            left,
            right_rec: noisy(&mut self.rng, &right, &d),
            left_rec: noisy(&mut self.rng, &left, &d),
            image,
        }
    }

    /// `B_T_R` placing the tip at the plane point `x_plane` (mm) with the needle along the
    /// plane-frame direction `dir_plane`.
    fn place(&mut self, p: Plane, left: &Pose, m: &Motors, x_plane: V3, dir_plane: V3) -> Pose {
        let img = self.truth.image_to_flange(p, m);
        let target = left.apply(img.apply(x_plane));
        let dir = rotate(left.q, rotate(img.q, dir_plane));
        let roll = self.rng.uniform(-3.0, 3.0);
        self.truth.right_for(target, dir, m.d_n, roll)
    }

    fn s_point(&mut self, lo: f64, hi: f64) -> V3 {
        let sp = self.truth.s_spacing;
        [
            self.rng.uniform(lo, hi) * S_SIZE.0 * sp[0],
            self.rng.uniform(lo, hi) * S_SIZE.1 * sp[1],
            0.0,
        ]
    }

    /// A T-plane point `rho` mm from the probe axis (where the plane meets `c0`'s line).
    fn t_point(&mut self, rho: f64, max_angle_deg: f64) -> V3 {
        let axis_px = self.truth.t.inverse_apply(self.truth.c0);
        let phi = self.rng.uniform(-max_angle_deg, max_angle_deg).to_radians();
        [axis_px[0] + rho * phi.sin(), axis_px[1] + rho * phi.cos(), 0.0]
    }

    /// A direction within `max_deg` of the plane's `u` axis in the plane, and up to
    /// `out_deg` out of it.
    fn in_plane_dir(&mut self, max_deg: f64, out_deg: f64) -> V3 {
        let a = self.rng.uniform(-max_deg, max_deg).to_radians();
        let b = self.rng.uniform(-out_deg, out_deg).to_radians();
        [a.cos() * b.cos(), a.sin() * b.cos(), b.sin()]
    }

    fn across_dir(&mut self, max_deg: f64) -> V3 {
        let a = self.rng.uniform(-max_deg, max_deg).to_radians();
        let b = self.rng.uniform(-max_deg, max_deg).to_radians();
        unit([a.tan(), b.tan(), 1.0])
    }
}

/// Where a state's tip is drawn: in S, a point within `s_range` of the image's extent and a
/// direction within `s_spread_deg` of `u` (up to 2 degrees out of the plane); in T, a point
/// `rho_mm` from the probe axis within `angle_deg` of `+v`, the needle within `across_deg`
/// of the normal.
struct Target {
    s_range: (f64, f64),
    s_spread_deg: f64,
    rho_mm: (f64, f64),
    angle_deg: f64,
    across_deg: f64,
}

impl Builder<'_> {
    /// A state at motors `m` and probe pose `left` with the tip drawn by `t` in `plane`.
    fn imaged(&mut self, frame: usize, m: Motors, left: Pose, plane: Plane, t: &Target) -> State {
        let (x, dir) = match plane {
            Plane::S => {
                let x = self.s_point(t.s_range.0, t.s_range.1);
                (x, self.in_plane_dir(t.s_spread_deg, 2.0))
            }
            Plane::T => {
                let rho = self.rng.uniform(t.rho_mm.0, t.rho_mm.1);
                (self.t_point(rho, t.angle_deg), self.across_dir(t.across_deg))
            }
        };
        let right = self.place(plane, &left, &m, x, dir);
        self.state(frame, m, right, left, Some(plane))
    }
}

/// The left-arm pose of the probe at rest (calibration) and for validation.
fn left_nominal(validation: bool) -> Pose {
    let q = quat_mul(
        quat_axis_angle([0.0, 1.0, 0.0], 90f64.to_radians()),
        quat_axis_angle([0.0, 0.0, 1.0], 90f64.to_radians()),
    );
    let t = if validation {
        [360.0, 240.0, 395.0]
    } else {
        [350.0, 250.0, 400.0]
    };
    Pose { q, t }
}

/// Builds the session of `design`.
pub fn build(design: &Design) -> SpecSession {
    let mut rng = Rng::new(design.seed);
    let truth = truth_of(&mut rng, design);
    let mut b = Builder {
        truth: &truth,
        design,
        rng,
    };
    let mut stages = Vec::new();
    let zero = Motors::default();
    let left0 = left_nominal(false);
    let leftv = left_nominal(true);

    // procedure 1: pivot
    let mut st = Vec::new();
    for i in 0..30 {
        let dir = rotate(b.rng.small_rotation(30.0), [0.0, 0.0, -1.0]);
        let roll = b.rng.uniform(-3.0, 3.0);
        let right = truth.right_for(truth.pivot_b, dir, 0.0, roll);
        st.push(b.state(i, zero, right, left0, None));
    }
    stages.push(Stage {
        name: "pivot".into(),
        states: st,
    });

    // procedure 2: probe-init, the probe at many attitudes, the tip in S, then in T
    let mut st = Vec::new();
    for i in 0..60 {
        let left = Pose {
            q: quat_mul(left0.q, b.rng.small_rotation(20.0)),
            t: add(
                left0.t,
                [
                    b.rng.uniform(-20.0, 20.0),
                    b.rng.uniform(-20.0, 20.0),
                    b.rng.uniform(-20.0, 20.0),
                ],
            ),
        };
        let s = Target {
            s_range: (0.1, 0.9),
            s_spread_deg: design.probe_init_s_spread_deg,
            rho_mm: (15.0, 45.0),
            angle_deg: 45.0,
            across_deg: 15.0,
        };
        st.push(b.imaged(i, zero, left, if i < 30 { Plane::S } else { Plane::T }, &s));
    }
    stages.push(Stage {
        name: "probe-init".into(),
        states: st,
    });

    let needle_translation = |b: &mut Builder, left: Pose| {
        // the tip advances 55 mm along u from near the image's left edge
        let x = [
            b.rng.uniform(3.0, 6.0),
            b.rng.uniform(0.3, 0.7) * S_SIZE.1 * 0.1,
            0.0,
        ];
        // in the plane: procedure 3 sees only the in-plane projection of the needle's advance
        let dir = b.in_plane_dir(4.0, 0.0);
        let m0 = zero;
        let right = b.place(Plane::S, &left, &m0, x, dir);
        (0..12)
            .map(|i| {
                let m = Motors {
                    d_n: 5.0 * i as f64,
                    ..zero
                };
                b.state(i, m, right, left, Some(Plane::S))
            })
            .collect::<Vec<_>>()
    };
    let probe_translation = |b: &mut Builder, left: Pose| {
        let mid = Motors { d_p: 30.0, ..zero };
        let x = b.s_point(0.45, 0.55);
        let dir = b.in_plane_dir(3.0, 2.0);
        let right = b.place(Plane::S, &left, &mid, x, dir);
        (0..13)
            .map(|i| {
                let m = Motors {
                    d_p: 5.0 * i as f64,
                    ..zero
                };
                b.state(i, m, right, left, Some(Plane::S))
            })
            .collect::<Vec<_>>()
    };
    let probe_rotation = |b: &mut Builder, left: Pose, beyond_mm: f64| {
        let rho = b.rng.uniform(25.0, 30.0);
        let x = b.t_point(rho, 5.0);
        let dir = b.across_dir(design.rotation_needle_tilt_deg);
        // the crossing at theta = 0 is x; the tip lies beyond it along the needle
        let tip = add(x, scale(dir, beyond_mm));
        let right = b.place(Plane::T, &left, &zero, tip, dir);
        (0..33)
            .map(|i| {
                let m = Motors {
                    theta_deg: -40.0 + 2.5 * i as f64,
                    ..zero
                };
                b.state(i, m, right, left, Some(Plane::T))
            })
            .collect::<Vec<_>>()
    };

    let st = needle_translation(&mut b, left0);
    stages.push(Stage {
        name: "needle-translation".into(),
        states: st,
    });
    let st = probe_translation(&mut b, left0);
    stages.push(Stage {
        name: "probe-translation".into(),
        states: st,
    });
    let st = probe_rotation(&mut b, left0, design.rotation_tip_beyond_mm);
    stages.push(Stage {
        name: "probe-rotation".into(),
        states: st,
    });
    let st = needle_translation(&mut b, leftv);
    stages.push(Stage {
        name: "validation/needle-translation".into(),
        states: st,
    });
    let st = probe_translation(&mut b, leftv);
    stages.push(Stage {
        name: "validation/probe-translation".into(),
        states: st,
    });
    let st = probe_rotation(&mut b, leftv, 0.0);
    stages.push(Stage {
        name: "validation/probe-rotation".into(),
        states: st,
    });
    // combined: every motor at once, the tip in S or T
    let mut st = Vec::new();
    for i in 0..16 {
        let m = Motors {
            d_n: b.rng.uniform(0.0, 40.0),
            d_p: b.rng.uniform(0.0, 40.0),
            theta_deg: if i % 2 == 0 {
                0.0
            } else {
                b.rng.uniform(-40.0, 40.0)
            },
        };
        let s = Target {
            s_range: (0.15, 0.85),
            s_spread_deg: 5.0,
            rho_mm: (15.0, 40.0),
            angle_deg: 40.0,
            across_deg: 8.0,
        };
        st.push(b.imaged(i, m, leftv, if i % 2 == 0 { Plane::S } else { Plane::T }, &s));
    }
    stages.push(Stage {
        name: "validation/combined".into(),
        states: st,
    });
    SpecSession { truth, stages }
}

mod write;
