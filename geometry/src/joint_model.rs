//! Parameter layout, residuals and analytic Jacobian of the joint refinement
//! ([`crate::joint`]).
//!
//! # Parameterisation (all increments about a base calibration, zero at the base)
//!
//! | block | size | model |
//! |---|---|---|
//! | `P_t` | 3 | `P_t(0) = P_t,b + dP` (mm, in `R`) |
//! | `v_n` | 2 | `v_n = normalize(v_n,b + a f1 + b f2)`, `f1, f2` orthonormal, perpendicular to `v_n,b` |
//! | `pivot` | 3 | pivot point in `B`, `p_b + dp` (mm; only with pivot observations) |
//! | `<plane>.rot` | 3 | `R = R_b exp([w]x)`: axis-angle on the right, `w` in the plane's own axes (rad) |
//! | `<plane>.t` | 3 | `t = t_b + R_b dt`: origin shift in the plane's own axes (mm) |
//! | `<plane>.s` | 2 | `sx = sx_b + dsx`, `sy = sy_b + dsy` (mm/px; only with `refine_spacing`) |
//! | `v_p` | 2 | as `v_n`; `f1` = the S-plane normal made perpendicular to `v_p` ("out of the S plane") |
//! | `n` | 2 | as `v_n`; `f1, f2` = the T plane's u, v axes made perpendicular to `n` |
//! | `c0` | 2 | `c0 = c0_b + a g1 + b g2` with `g1, g2` = the basis of `n`: the gauge (a point on the axis
//! is free along it) is fixed by never moving `c0` along `n_b` |
//!
//! # Model
//!
//! For an image observation with `B_T_R = (R_R, t_R)`, `B_T_L = (R_L, t_L)`, motors
//! `(d_n, d_p, theta)`: `A = R_L^T R_R`, `a = R_L^T (t_R - t_L)`, the tip in `L` is
//! `p_L = A (P_t + d_n v_n) + a`, and with `Q = Rot(n, theta)` and `y = p_L - c0 - d_p v_p`,
//! the tip in the plane frame at `(d_p, theta)` is `p = R^T (Q^T y + c0 - t)` (mm). The needle
//! direction there is `d = R^T Q^T A v_n`. The derivatives used (`J_r` the right Jacobian of
//! SO(3), `D(y) = -sin(-theta) [y]x + (1 - cos(-theta)) ((n.y) I + n y^T)` the derivative of
//! `Rot(n, -theta) y` along a tangent change of `n`):
//! `dp/dP_t = R^T Q^T A`, `dp/dv_n = d_n R^T Q^T A dv_n`, `dp/dw = [p]x J_r(w)`, `dp/dt = -R^T R_b`,
//! `dp/dv_p = -d_p R^T Q^T dv_p`, `dp/dn = R^T D(y) dn`, `dp/dc0 = R^T (I - Q^T) g`;
//! `dd/dv_n = R^T Q^T A dv_n`, `dd/dw = [d]x J_r(w)`, `dd/dn = R^T D(A v_n) dn`.

use std::collections::BTreeMap;

use nalgebra::{
    DMatrix, DVector, Isometry3, Matrix3, Matrix3xX, Point3, Rotation3, Translation3, Unit, UnitQuaternion,
    Vector3,
};

use crate::calibration::{Calibration, PlaneCalibration};
use crate::frames::{ImageToFlange, PixelSpacing, Plane};
use crate::kinematics::{MotorState, NeedleModel, ProbeModel};
use crate::registration::left_jacobian;

/// Characteristic lever (mm) that turns an angle parameter (rad) into a length when the
/// columns of the Jacobian are made comparable (observability): 0.01 rad ~ 1 mm.
pub(crate) const ANGLE_SCALE_MM: f64 = 100.0;
/// Characteristic image extent (px) that turns a spacing parameter (mm/px) into a length.
pub(crate) const SPACING_SCALE_PX: f64 = 1000.0;
/// Smallest `|d_z|` (cosine of the angle between the needle and the plane's normal) for which
/// an axis crossing is computed; below it the needle lies (nearly) in the plane.
pub(crate) const MIN_CROSSING_COSINE: f64 = 1e-3;

/// The physical kind of a parameter (its unit).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Kind {
    /// mm.
    Length,
    /// rad.
    Angle,
    /// mm per px.
    Spacing,
}

impl Kind {
    /// Multiplier making the parameter a length-equivalent (mm).
    pub(crate) fn scale(self) -> f64 {
        match self {
            Kind::Length => 1.0,
            Kind::Angle => ANGLE_SCALE_MM,
            Kind::Spacing => SPACING_SCALE_PX,
        }
    }
}

/// Name, human description and unit of one parameter.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct ParamInfo {
    pub name: String,
    pub description: String,
    pub kind: Kind,
}

#[derive(Debug, Clone, PartialEq)]
struct PlaneBlock {
    plane: Plane,
    rot: usize,
    trans: usize,
    spacing: Option<usize>,
    base: PlaneCalibration,
}

/// Where each parameter block sits in the vector, and the base it is an increment of.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Layout {
    base: Calibration,
    pivot_base: Point3<f64>,
    tip: usize,
    vn: usize,
    pivot: Option<usize>,
    planes: Vec<PlaneBlock>,
    vp: usize,
    axis: usize,
    center: usize,
    vn_basis: [Vector3<f64>; 2],
    vp_basis: [Vector3<f64>; 2],
    n_basis: [Vector3<f64>; 2],
    pub params: Vec<ParamInfo>,
}

/// Two unit vectors perpendicular to `v` and each other, `f1` from `hint` (projected) when it
/// is not (nearly) parallel to `v`.
fn tangent_basis(v: &Vector3<f64>, hint: Option<Vector3<f64>>) -> [Vector3<f64>; 2] {
    let project = |h: Vector3<f64>| {
        let p = h - v * v.dot(&h);
        (p.norm() > 0.1 * h.norm()).then(|| p.normalize())
    };
    let f1 = hint.and_then(project).unwrap_or_else(|| {
        let helper = if v.x.abs() < 0.9 {
            Vector3::x()
        } else {
            Vector3::y()
        };
        v.cross(&helper).normalize()
    });
    [f1, v.cross(&f1)]
}

fn unit_of(
    base: &Vector3<f64>,
    basis: &[Vector3<f64>; 2],
    a: f64,
    b: f64,
) -> (Vector3<f64>, [Vector3<f64>; 2]) {
    let w = base + basis[0] * a + basis[1] * b;
    let s = w.norm();
    let v = w / s;
    let proj = Matrix3::identity() - v * v.transpose();
    (v, [proj * basis[0] / s, proj * basis[1] / s])
}

/// One plane's current values.
#[derive(Debug, Clone)]
pub(crate) struct PlaneState {
    r: Matrix3<f64>,
    t: Vector3<f64>,
    jr: Matrix3<f64>,
    rb: Matrix3<f64>,
    spacing: PixelSpacing,
    block: usize,
}

/// All parameters' current values and the derivative helpers at them.
#[derive(Debug, Clone)]
pub(crate) struct State {
    tip: Vector3<f64>,
    vn: Vector3<f64>,
    dvn: [Vector3<f64>; 2],
    pivot: Vector3<f64>,
    planes: BTreeMap<Plane, PlaneState>,
    vp: Vector3<f64>,
    dvp: [Vector3<f64>; 2],
    n: Vector3<f64>,
    dn: [Vector3<f64>; 2],
    c0: Vector3<f64>,
}

/// The plane-frame tip `p` and needle direction `d` of one image observation, with their
/// Jacobians (3 x parameters; empty when not requested).
pub(crate) struct ImageEval {
    pub p: Vector3<f64>,
    pub d: Vector3<f64>,
    pub jp: Matrix3xX<f64>,
    pub jd: Matrix3xX<f64>,
    pub spacing: PixelSpacing,
    pub spacing_idx: Option<usize>,
}

impl Layout {
    /// The layout about `base` (all its planes), with a pivot block when `has_pivot`.
    pub(crate) fn new(
        base: &Calibration,
        pivot_base: Point3<f64>,
        has_pivot: bool,
        refine_spacing: bool,
    ) -> Self {
        let mut params = Vec::new();
        let mut push = |name: String, description: String, kind: Kind| {
            params.push(ParamInfo {
                name,
                description,
                kind,
            });
            params.len() - 1
        };
        let tip = push("P_t.x".into(), "needle tip P_t(0) along x_R".into(), Kind::Length);
        push("P_t.y".into(), "needle tip P_t(0) along y_R".into(), Kind::Length);
        push("P_t.z".into(), "needle tip P_t(0) along z_R".into(), Kind::Length);
        let vn = push(
            "v_n.a".into(),
            "needle direction v_n tilt (1st tangent)".into(),
            Kind::Angle,
        );
        push(
            "v_n.b".into(),
            "needle direction v_n tilt (2nd tangent)".into(),
            Kind::Angle,
        );
        let pivot = has_pivot.then(|| {
            let i = push("pivot.x".into(), "pivot point along x_B".into(), Kind::Length);
            push("pivot.y".into(), "pivot point along y_B".into(), Kind::Length);
            push("pivot.z".into(), "pivot point along z_B".into(), Kind::Length);
            i
        });
        let mut planes = Vec::new();
        for (&plane, pc) in &base.planes {
            let p = plane.as_str();
            let rot = push(
                format!("{p}.rot_u"),
                format!("{p} plane tilt about its u axis"),
                Kind::Angle,
            );
            push(
                format!("{p}.rot_v"),
                format!("{p} plane tilt about its v axis"),
                Kind::Angle,
            );
            push(
                format!("{p}.rot_normal"),
                format!("{p} plane rotation about its normal"),
                Kind::Angle,
            );
            let trans = push(
                format!("{p}.t_u"),
                format!("{p} plane shift along its u axis"),
                Kind::Length,
            );
            push(
                format!("{p}.t_v"),
                format!("{p} plane shift along its v axis"),
                Kind::Length,
            );
            push(
                format!("{p}.t_normal"),
                format!("{p} plane shift along its normal (elevation)"),
                Kind::Length,
            );
            let spacing = refine_spacing.then(|| {
                let i = push(format!("{p}.sx"), format!("{p} pixel spacing sx"), Kind::Spacing);
                push(format!("{p}.sy"), format!("{p} pixel spacing sy"), Kind::Spacing);
                i
            });
            planes.push(PlaneBlock {
                plane,
                rot,
                trans,
                spacing,
                base: *pc,
            });
        }
        let plane_axis = |plane: Plane, k: usize| {
            base.planes
                .get(&plane)
                .map(|pc| pc.image_to_flange.0.rotation * Vector3::ith(k, 1.0))
        };
        let s_normal = plane_axis(Plane::S, 2);
        let vp_basis = tangent_basis(&base.probe.translation_direction, s_normal);
        let (vp_a, vp_b) = if s_normal.is_some() {
            ("v_p out of the S plane", "v_p tilt within the S plane")
        } else {
            ("v_p tilt (1st tangent)", "v_p tilt (2nd tangent)")
        };
        let vp = push("v_p.out_of_S".into(), vp_a.into(), Kind::Angle);
        push("v_p.in_S".into(), vp_b.into(), Kind::Angle);
        let t_u = plane_axis(Plane::T, 0);
        let n_basis = tangent_basis(&base.probe.rotation_axis, t_u);
        let axis = push(
            "n.a".into(),
            "rotation axis n tilt towards the T plane's u axis".into(),
            Kind::Angle,
        );
        push(
            "n.b".into(),
            "rotation axis n tilt towards the T plane's v axis".into(),
            Kind::Angle,
        );
        let center = push(
            "c0.a".into(),
            "rotation centre c0 across n (T plane's u axis)".into(),
            Kind::Length,
        );
        push(
            "c0.b".into(),
            "rotation centre c0 across n (T plane's v axis)".into(),
            Kind::Length,
        );
        let vn_basis = tangent_basis(&base.needle.direction, None);
        Self {
            base: base.clone(),
            pivot_base,
            tip,
            vn,
            pivot,
            planes,
            vp,
            axis,
            center,
            vn_basis,
            vp_basis,
            n_basis,
            params,
        }
    }

    /// Number of parameters.
    pub(crate) fn len(&self) -> usize {
        self.params.len()
    }

    /// Parameter names in vector order.
    pub(crate) fn names(&self) -> Vec<String> {
        self.params.iter().map(|p| p.name.clone()).collect()
    }

    /// The values and derivative helpers at the increments `x` (length [`Self::len`]).
    pub(crate) fn state(&self, x: &DVector<f64>) -> State {
        let v3 = |i: usize| Vector3::new(x[i], x[i + 1], x[i + 2]);
        let (vn, dvn) = unit_of(
            &self.base.needle.direction,
            &self.vn_basis,
            x[self.vn],
            x[self.vn + 1],
        );
        let (vp, dvp) = unit_of(
            &self.base.probe.translation_direction,
            &self.vp_basis,
            x[self.vp],
            x[self.vp + 1],
        );
        let (n, dn) = unit_of(
            &self.base.probe.rotation_axis,
            &self.n_basis,
            x[self.axis],
            x[self.axis + 1],
        );
        let c0 = self.base.probe.rotation_center_mm.coords
            + self.n_basis[0] * x[self.center]
            + self.n_basis[1] * x[self.center + 1];
        let mut planes = BTreeMap::new();
        for (k, b) in self.planes.iter().enumerate() {
            let w = v3(b.rot);
            let rb = b
                .base
                .image_to_flange
                .0
                .rotation
                .to_rotation_matrix()
                .into_inner();
            let r = rb * Rotation3::new(w).into_inner();
            let t = b.base.image_to_flange.0.translation.vector + rb * v3(b.trans);
            let spacing = match b.spacing {
                Some(i) => PixelSpacing {
                    sx_mm: (b.base.spacing.sx_mm + x[i]).max(1e-9),
                    sy_mm: (b.base.spacing.sy_mm + x[i + 1]).max(1e-9),
                },
                None => b.base.spacing,
            };
            planes.insert(
                b.plane,
                PlaneState {
                    r,
                    t,
                    jr: left_jacobian(&(-w)),
                    rb,
                    spacing,
                    block: k,
                },
            );
        }
        let pivot = self
            .pivot
            .map_or(self.pivot_base.coords, |i| self.pivot_base.coords + v3(i));
        State {
            tip: self.base.needle.tip_mm.coords + v3(self.tip),
            vn,
            dvn,
            pivot,
            planes,
            vp,
            dvp,
            n,
            dn,
            c0,
        }
    }

    /// The plane-frame tip and needle direction of an image observation (`None` when the
    /// plane is not in the layout).
    pub(crate) fn image_eval(
        &self,
        st: &State,
        plane: Plane,
        right: &Isometry3<f64>,
        left: &Isometry3<f64>,
        m: &MotorState,
        jac: bool,
    ) -> Option<ImageEval> {
        let ps = st.planes.get(&plane)?;
        let block = &self.planes[ps.block];
        let rr = right.rotation.to_rotation_matrix().into_inner();
        let rl = left.rotation.to_rotation_matrix().into_inner();
        let a_m = rl.transpose() * rr;
        let a_v = rl.transpose() * (right.translation.vector - left.translation.vector);
        let p_l = a_m * (st.tip + st.vn * m.needle_mm) + a_v;
        let y = p_l - st.c0 - st.vp * m.probe_mm;
        let theta = m.probe_deg.to_radians();
        let q = UnitQuaternion::from_axis_angle(&Unit::new_unchecked(st.n), theta)
            .to_rotation_matrix()
            .into_inner();
        let qt = q.transpose();
        let rt = ps.r.transpose();
        let z = qt * y + st.c0 - ps.t;
        let p = rt * z;
        let av = a_m * st.vn;
        let d = rt * qt * av;
        let np = if jac { self.len() } else { 0 };
        let mut jp = Matrix3xX::zeros(np);
        let mut jd = Matrix3xX::zeros(np);
        if jac {
            let rtqt = rt * qt;
            let rtqta = rtqt * a_m;
            jp.fixed_view_mut::<3, 3>(0, self.tip).copy_from(&rtqta);
            for k in 0..2 {
                jp.column_mut(self.vn + k)
                    .copy_from(&(rtqta * st.dvn[k] * m.needle_mm));
                jd.column_mut(self.vn + k).copy_from(&(rtqta * st.dvn[k]));
                jp.column_mut(self.vp + k)
                    .copy_from(&(-(rtqt * st.dvp[k]) * m.probe_mm));
                let (s, c) = (-theta).sin_cos();
                let dmat = |v: &Vector3<f64>| {
                    -v.cross_matrix() * s
                        + (Matrix3::identity() * st.n.dot(v) + st.n * v.transpose()) * (1.0 - c)
                };
                jp.column_mut(self.axis + k)
                    .copy_from(&(rt * dmat(&y) * st.dn[k]));
                jd.column_mut(self.axis + k)
                    .copy_from(&(rt * dmat(&av) * st.dn[k]));
                jp.column_mut(self.center + k)
                    .copy_from(&(rt * (Matrix3::identity() - qt) * self.n_basis[k]));
            }
            jp.fixed_view_mut::<3, 3>(0, block.rot)
                .copy_from(&(p.cross_matrix() * ps.jr));
            jd.fixed_view_mut::<3, 3>(0, block.rot)
                .copy_from(&(d.cross_matrix() * ps.jr));
            jp.fixed_view_mut::<3, 3>(0, block.trans)
                .copy_from(&(-rt * ps.rb));
        }
        Some(ImageEval {
            p,
            d,
            jp,
            jd,
            spacing: ps.spacing,
            spacing_idx: block.spacing,
        })
    }

    /// The pivot residual `B_T_R P_t(0) - pivot` (mm) and its Jacobian (3 x parameters).
    pub(crate) fn pivot_eval(
        &self,
        st: &State,
        right: &Isometry3<f64>,
        jac: bool,
    ) -> (Vector3<f64>, Matrix3xX<f64>) {
        let rr = right.rotation.to_rotation_matrix().into_inner();
        let e = rr * st.tip + right.translation.vector - st.pivot;
        let mut j = Matrix3xX::zeros(if jac { self.len() } else { 0 });
        if jac {
            j.fixed_view_mut::<3, 3>(0, self.tip).copy_from(&rr);
            if let Some(i) = self.pivot {
                j.fixed_view_mut::<3, 3>(0, i).copy_from(&(-Matrix3::identity()));
            }
        }
        (e, j)
    }
}

impl State {
    /// The calibration these values describe.
    pub(crate) fn calibration(&self) -> Calibration {
        Calibration {
            needle: NeedleModel {
                tip_mm: Point3::from(self.tip),
                direction: Unit::new_normalize(self.vn),
            },
            planes: self
                .planes
                .iter()
                .map(|(&plane, ps)| {
                    let iso = Isometry3::from_parts(
                        Translation3::from(ps.t),
                        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(ps.r)),
                    );
                    (
                        plane,
                        PlaneCalibration {
                            image_to_flange: ImageToFlange(iso),
                            spacing: ps.spacing,
                        },
                    )
                })
                .collect(),
            probe: ProbeModel {
                translation_direction: Unit::new_normalize(self.vp),
                rotation_axis: Unit::new_normalize(self.n),
                rotation_center_mm: Point3::from(self.c0),
            },
        }
    }

    /// The pivot point in `B`, mm.
    pub(crate) fn pivot(&self) -> Point3<f64> {
        Point3::from(self.pivot)
    }
}

/// A dense copy of the 3 x p block `j` scaled by `s` into rows `row..row + rows` of `out`.
pub(crate) fn put_rows(out: &mut DMatrix<f64>, row: usize, j: &Matrix3xX<f64>, rows: usize, s: &[f64; 3]) {
    for r in 0..rows {
        for c in 0..j.ncols() {
            out[(row + r, c)] = j[(r, c)] * s[r];
        }
    }
}
