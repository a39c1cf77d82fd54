//! Joint refinement of every calibration parameter over every stage's observations
//! ("beyond the paper").
//!
//! The seed paper (and [`crate::pivot`], [`crate::registration`], [`crate::line_fit`],
//! [`crate::circle_fit`]) calibrates sequentially, so each stage's error passes into the next.
//! [`refine_joint`] starts from such a sequential [`Calibration`] and minimises one weighted
//! least-squares cost over all observations at once (a bundle adjustment of the kinematic
//! model of the session spec):
//!
//! - **Pivot** (procedure 1, no image): `r = (B_T_R P_t(0) - p_B) / pivot_sigma_mm`, with the
//!   pivot point `p_B` (mm, in `B`) a parameter too;
//! - **Image, [`ImagePoint::Tip`]** (the needle tip seen in the plane, e.g. S frames): the tip of
//!   the needle kinematics `B_T_R P(d_n)` expressed in the plane frame at `(d_p, theta)`,
//!   `p = L_T_img(d_p, theta)^-1 B_T_L^-1 B_T_R P(d_n)` (mm), minus the seen point
//!   `(u sx, v sy, 0)`: `r = (p_x - u sx, p_y - v sy) / in_plane_sigma_mm` and
//!   `p_z / elevation_sigma_mm`. The elevation (off-plane) error of a detection is large (beam
//!   thickness), the in-plane error small, hence the two sigmas (as PLUS's 2D cost does);
//! - **Image, [`ImagePoint::TrackTip`]** (the tip seen in the plane while the needle advances
//!   along one track, e.g. the S frames of the needle translation): as `Tip`, but the track lies
//!   at one unknown elevation within the beam, so the elevation residuals of a track (same group
//!   and plane) count relative to their weighted mean (a nuisance offset per track, eliminated
//!   exactly); only the elevation's change along the track (the needle's tilt out of the plane)
//!   is information;
//! - **Image, [`ImagePoint::TipProjection`]** (the tip seen within the beam but off the plane
//!   by an unknown elevation, e.g. S frames of the probe translation): the in-plane part only;
//! - **Image, [`ImagePoint::AxisCrossing`]** (where the needle axis crosses the plane, e.g. T
//!   frames): the needle axis (through the kinematic tip, direction `R_R v_n`) intersected with
//!   the plane, `p - (p_z / d_z) d` in the plane frame, minus the seen point, in-plane only;
//! - **Image, [`ImagePoint::TrackCrossing`]** (the T frames of the probe rotation): as
//!   `AxisCrossing`, plus the tip's elevation relative to its track's mean as for `TrackTip`
//!   (a design prior on the tilt of `n`, see there).
//!
//! Frames: `P_t(0)`, `v_n` in `R`; `L_T_img(0,0)` plane (mm) to `L`; `v_p`, `n`, `c0` in `L`;
//! pixel `(u, v)` -> plane `(u sx, v sy, 0)` mm. Residuals are whitened (dimensionless).
//!
//! Parameters (see `joint_model` for the exact parameterisation and the analytic
//! Jacobian): rotations by local axis-angle increments on the right of the current estimate,
//! unit vectors by two tangent increments, `c0` only across `n` (a point on the axis is free
//! along it: that gauge is fixed), pixel spacings only with [`JointOptions::refine_spacing`].
//!
//! **Robust loss**: iteratively reweighted least squares around Levenberg-Marquardt. Each
//! observation's whitened residual block `r_i` gets the weight `w_i = rho'(|r_i|^2)` of the
//! chosen [`RobustLoss`] (Huber: 1 up to `|r_i| = k`, then `k / |r_i|`; Cauchy:
//! `1 / (1 + |r_i|^2 / c^2)`; the loss applies to the block norm, as in Ceres), LM minimises
//! `sum w_i |r_i|^2`, and the weights are recomputed until they change by less than 1e-3 or
//! after [`JointOptions::max_irls_rounds`] rounds.
//!
//! At the solution the report gives the per-group residuals before and after, the parameter
//! covariance (see [`crate::uncertainty`]) and which directions the data cannot determine
//! (see [`crate::observability`]); [`crate::uncertainty::evaluate_joint`] builds the same
//! report at given parameters (e.g. the sequential solution) without refining them.

use nalgebra::{DMatrix, DVector, Dyn, Isometry3, Owned, Point3};
use serde::Serialize;

use levenberg_marquardt::LeastSquaresProblem;

use crate::calibration::Calibration;
use crate::frames::{LeftFlangeToBase, Plane, RightFlangeToBase};
use crate::joint_model::{put_rows, Layout, MIN_CROSSING_COSINE};
use crate::joint_tracks::{TrackRow, Tracks};
use crate::kinematics::MotorState;
use crate::observability::{analyse, Observability};
use crate::solver::{minimize, SolverReport};
use crate::uncertainty::{robust_covariance, ParameterCovariance};
use crate::GeometryError;

const SOLVER: &str = "refine_joint";

/// Which point of the needle an image observation shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum ImagePoint {
    /// The needle tip itself, lying in the plane (S frames; T frames of probe-init).
    Tip,
    /// The needle tip, one of a track (the observations of one group and plane, e.g. the S
    /// frames of the needle translation) that lies at one unknown elevation within the beam:
    /// the track's common elevation is not taken as an error, its change along the track is.
    TrackTip,
    /// Where the needle axis crosses the plane (T frames with the needle passing through).
    AxisCrossing,
    /// Where the needle axis crosses the plane, one of a track (one group and plane) over
    /// which the plane turns about the rotation axis `n` while the needle stays still, with its
    /// tip at one unknown distance beyond the plane (the paper's procedure 5: a needle close to
    /// parallel to the probe, its tip up to centimetres past the T plane). In-plane residuals
    /// as [`ImagePoint::AxisCrossing`]; the tip's elevation, which is not seen, is held
    /// constant over the track as for [`ImagePoint::TrackTip`] (its common value is a
    /// nuisance): a design prior that keeps the tilt of `n` against the plane's normal, which
    /// the crossings of a near-parallel needle barely observe, where the design puts it (the
    /// elevation stays constant exactly when `n` is the plane's normal).
    TrackCrossing,
    /// The tip seen within the beam but not necessarily in the plane (e.g. S frames of the
    /// probe translation, where the plane moves past a still tip): in-plane residuals only,
    /// the tip's elevation is not taken as an error.
    TipProjection,
}

/// One observation of the joint refinement.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum JointObservation {
    /// Pivot calibration pose: the tip `B_T_R P_t(0)` is on one unknown fixed point in `B`.
    Pivot {
        /// `B_T_R` of the pose.
        right: RightFlangeToBase,
    },
    /// The needle seen at pixel `uv_px` of `plane` at a recorded state.
    Image {
        /// The plane the needle was seen in.
        plane: Plane,
        /// `B_T_R` at the state.
        right: RightFlangeToBase,
        /// `B_T_L` at the state.
        left: LeftFlangeToBase,
        /// Motor state `(d_n, d_p, theta)`.
        motors: MotorState,
        /// The seen pixel `(u, v)` (column, row; pixel centres at integers).
        uv_px: (f64, f64),
        /// Whether the pixel is the tip or the axis crossing.
        point: ImagePoint,
    },
}

/// Robust loss on each observation's whitened residual norm.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub enum RobustLoss {
    /// Plain least squares (one LM run).
    None,
    /// Huber: quadratic up to `|r| = k`, linear beyond (weight `k / |r|`).
    Huber {
        /// Threshold in whitened units.
        k: f64,
    },
    /// Cauchy (Lorentzian): weight `1 / (1 + |r|^2 / c^2)`.
    Cauchy {
        /// Scale in whitened units.
        c: f64,
    },
}

impl RobustLoss {
    /// The IRLS weight of a whitened residual norm `e`.
    pub(crate) fn weight(self, e: f64) -> f64 {
        match self {
            RobustLoss::None => 1.0,
            RobustLoss::Huber { k } => {
                if e <= k {
                    1.0
                } else {
                    k / e
                }
            }
            RobustLoss::Cauchy { c } => 1.0 / (1.0 + (e / c).powi(2)),
        }
    }

    fn valid(self) -> bool {
        match self {
            RobustLoss::None => true,
            RobustLoss::Huber { k } => k.is_finite() && k > 0.0,
            RobustLoss::Cauchy { c } => c.is_finite() && c > 0.0,
        }
    }
}

/// Options of [`refine_joint`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct JointOptions {
    /// Robust loss. Default `Huber { k: 1.345 }` (95 % efficiency on Gaussian scalars).
    pub loss: RobustLoss,
    /// 1-sigma in-plane error of an image observation, mm (detection plus pose noise).
    /// Default 0.1.
    pub in_plane_sigma_mm: f64,
    /// 1-sigma elevation (off-plane) error of a tip observation, mm (beam thickness).
    /// Default 1.0.
    pub elevation_sigma_mm: f64,
    /// 1-sigma error of a pivot pose (the tip's slip on the pivot point plus pose noise), mm.
    /// Default 0.1.
    pub pivot_sigma_mm: f64,
    /// 1-sigma of the change of the unseen tip elevation over an
    /// [`ImagePoint::TrackCrossing`] track, mm: the design prior on the tilt of `n` against
    /// the plane's normal (about `sigma / r` rad per frame at `r` mm from the axis). Default 0.1
    /// (as tight as the in-plane fit: the crossings' own pull on the tilt, a few hundredths of a
    /// millimetre, is below the pose noise and took `n` 1.7-2.1 degrees off in the spec
    /// sessions of issue #17).
    pub rotation_track_sigma_mm: f64,
    /// Also refine the planes' pixel spacings. Default false.
    pub refine_spacing: bool,
    /// Most IRLS rounds (each one LM run); 0 is treated as 1. Default 10.
    pub max_irls_rounds: usize,
    /// Relative singular value (to the largest, of the scaled whitened Jacobian) below which
    /// a direction is reported weak (see [`crate::observability`]). Default 0.01.
    pub weak_singular_value_rel: f64,
}

impl JointOptions {
    /// The elevation sigma of a tracked point kind (mm): [`JointOptions::rotation_track_sigma_mm`]
    /// for [`ImagePoint::TrackCrossing`], else [`JointOptions::elevation_sigma_mm`].
    pub fn track_sigma_mm(&self, point: ImagePoint) -> f64 {
        if point == ImagePoint::TrackCrossing {
            self.rotation_track_sigma_mm
        } else {
            self.elevation_sigma_mm
        }
    }
}

impl Default for JointOptions {
    fn default() -> Self {
        Self {
            loss: RobustLoss::Huber { k: 1.345 },
            in_plane_sigma_mm: 0.1,
            elevation_sigma_mm: 1.0,
            rotation_track_sigma_mm: 0.1,
            pivot_sigma_mm: 0.1,
            refine_spacing: false,
            max_irls_rounds: 10,
            weak_singular_value_rel: 0.01,
        }
    }
}

/// Residual summary of one observation group (caller-given name, e.g. a stage folder).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GroupResiduals {
    /// The group name.
    pub group: String,
    /// Observations in the group.
    pub count: usize,
    /// RMS in-plane residual, mm (pivot observations: the 3D distance to the pivot point).
    pub rms_in_plane_mm: f64,
    /// RMS elevation residual over the group's tip observations, mm (0 when it has none).
    pub rms_elevation_mm: f64,
    /// Largest in-plane residual, mm.
    pub max_in_plane_mm: f64,
}

/// The residual of one observation at the solution (input order), mm.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ObservationResidual {
    /// In-plane distance between predicted and seen point, mm (pivot: 3D distance to the
    /// pivot point).
    pub in_plane_mm: f64,
    /// `|elevation|` of the predicted tip off the plane, mm (tip observations only; 0 for the
    /// others).
    pub elevation_mm: f64,
    /// IRLS weight used in the final round (1 = full weight, near 0 = treated as outlier).
    pub weight: f64,
}

/// Result of [`refine_joint`].
#[derive(Debug, Clone)]
pub struct JointReport {
    /// The refined calibration (spacings unchanged unless `refine_spacing`).
    pub calibration: Calibration,
    /// The refined pivot point in `B`, mm (the input one when there are no pivot observations).
    pub pivot_in_base_mm: Point3<f64>,
    /// Per group (order of first appearance): residuals at the initial calibration.
    pub before: Vec<GroupResiduals>,
    /// Per group: residuals at the refined calibration.
    pub after: Vec<GroupResiduals>,
    /// Per observation (input order) at the refined calibration.
    pub residuals: Vec<ObservationResidual>,
    /// The LM runs: termination and evaluations of the last round (evaluations summed);
    /// `initial_cost` of the first round (unit weights), `final_cost` of the last; costs are
    /// `0.5 * sum w |r|^2` in whitened units.
    pub solver: SolverReport,
    /// Parameter covariance at the solution (`None` when the normal matrix is singular or
    /// there are no more residuals than parameters).
    pub covariance: Option<ParameterCovariance>,
    /// Weak directions of the whitened Jacobian at the solution.
    pub observability: Observability,
}

/// Rows of an observation's residual block.
pub(crate) fn rows_of(o: &JointObservation) -> usize {
    match o {
        JointObservation::Pivot { .. } => 3,
        JointObservation::Image {
            point: ImagePoint::Tip | ImagePoint::TrackTip | ImagePoint::TrackCrossing,
            ..
        } => 3,
        JointObservation::Image { .. } => 2,
    }
}

/// Per observation: residual block in mm (rows as [`rows_of`]) and whitening divisors.
pub(crate) struct Evaluation {
    /// Whitened, weighted residuals.
    pub r: DVector<f64>,
    /// Whitened, weighted Jacobian (when requested).
    j: Option<DMatrix<f64>>,
    /// Per observation: (in-plane mm, elevation mm, whitened norm without weight).
    per_obs: Vec<(f64, f64, f64)>,
}

pub(crate) fn evaluate(
    layout: &Layout,
    x: &DVector<f64>,
    obs: &[(String, JointObservation)],
    opts: &JointOptions,
    sqrt_w: &[f64],
    jac: bool,
) -> Option<Evaluation> {
    let st = layout.state(x);
    let m: usize = obs.iter().map(|(_, o)| rows_of(o)).sum();
    let mut r = DVector::zeros(m);
    let mut j = jac.then(|| DMatrix::zeros(m, layout.len()));
    let mut per_obs = Vec::with_capacity(obs.len());
    let mut tracks = Tracks::default();
    let mut row = 0;
    for ((g, o), &sw) in obs.iter().zip(sqrt_w) {
        match o {
            JointObservation::Pivot { right } => {
                let (e, je) = layout.pivot_eval(&st, &right.0, jac);
                let s = sw / opts.pivot_sigma_mm;
                for k in 0..3 {
                    r[row + k] = e[k] * s;
                }
                if let Some(j) = j.as_mut() {
                    put_rows(j, row, &je, 3, &[s; 3]);
                }
                per_obs.push((e.norm(), 0.0, e.norm() / opts.pivot_sigma_mm));
            }
            JointObservation::Image {
                plane,
                right,
                left,
                motors,
                uv_px: (u, v),
                point,
            } => {
                let ev = layout.image_eval(&st, *plane, &right.0, &left.0, motors, jac)?;
                let (sx, sy) = (ev.spacing.sx_mm, ev.spacing.sy_mm);
                let si = sw / opts.in_plane_sigma_mm;
                let se = sw / opts.track_sigma_mm(*point);
                let (ex, ey, ez, rows) = match point {
                    ImagePoint::Tip | ImagePoint::TrackTip => (ev.p.x - u * sx, ev.p.y - v * sy, ev.p.z, 3),
                    ImagePoint::TipProjection => (ev.p.x - u * sx, ev.p.y - v * sy, 0.0, 2),
                    ImagePoint::AxisCrossing | ImagePoint::TrackCrossing => {
                        let dz = if ev.d.z.abs() < MIN_CROSSING_COSINE {
                            MIN_CROSSING_COSINE.copysign(ev.d.z)
                        } else {
                            ev.d.z
                        };
                        let s = ev.p.z / dz;
                        let (ex, ey) = (ev.p.x - s * ev.d.x - u * sx, ev.p.y - s * ev.d.y - v * sy);
                        if *point == ImagePoint::TrackCrossing {
                            (ex, ey, ev.p.z, 3)
                        } else {
                            (ex, ey, 0.0, 2)
                        }
                    }
                };
                r[row] = ex * si;
                r[row + 1] = ey * si;
                if rows == 3 {
                    r[row + 2] = ez * se;
                }
                if let Some(j) = j.as_mut() {
                    match point {
                        ImagePoint::Tip | ImagePoint::TrackTip => put_rows(j, row, &ev.jp, 3, &[si, si, se]),
                        ImagePoint::TipProjection => put_rows(j, row, &ev.jp, 2, &[si, si, 0.0]),
                        ImagePoint::AxisCrossing | ImagePoint::TrackCrossing => {
                            if *point == ImagePoint::TrackCrossing {
                                for c in 0..layout.len() {
                                    j[(row + 2, c)] = ev.jp[(2, c)] * se;
                                }
                            }
                            let dz = ev.d.z;
                            let (p, d) = (ev.p, ev.d);
                            for c in 0..layout.len() {
                                let (dp, dd) = (ev.jp.column(c), ev.jd.column(c));
                                // x = p_x - p_z d_x / d_z (and y likewise).
                                for (k, rr) in [(0usize, row), (1, row + 1)] {
                                    let g = dp[k] - (dp[2] * d[k] + p.z * dd[k]) / dz
                                        + p.z * d[k] * dd[2] / (dz * dz);
                                    j[(rr, c)] = g * si;
                                }
                            }
                        }
                    }
                    if let Some(i) = ev.spacing_idx {
                        j[(row, i)] -= u * si;
                        j[(row + 1, i + 1)] -= v * si;
                    }
                }
                if matches!(point, ImagePoint::TrackTip | ImagePoint::TrackCrossing) {
                    let t = tracks.index(g, *plane);
                    tracks.rows.push(TrackRow {
                        track: t,
                        row: row + 2,
                        obs: per_obs.len(),
                        weight: sw * sw,
                        elevation_mm: ez,
                        sigma_mm: opts.track_sigma_mm(*point),
                        jac: jac.then(|| ev.jp.row(2).clone_owned()),
                    });
                }
                let ip = (ex * ex + ey * ey).sqrt();
                let wn = white_norm(ip, ez, opts.in_plane_sigma_mm, opts.track_sigma_mm(*point));
                per_obs.push((ip, ez.abs(), wn));
            }
        }
        row += rows_of(o);
    }
    tracks.remove_means(&mut r, j.as_mut(), &mut per_obs, sqrt_w, opts);
    Some(Evaluation { r, j, per_obs })
}

/// The whitened norm of an image observation's residual block.
pub(crate) fn white_norm(
    in_plane_mm: f64,
    elevation_mm: f64,
    in_plane_sigma_mm: f64,
    elevation_sigma_mm: f64,
) -> f64 {
    ((in_plane_mm / in_plane_sigma_mm).powi(2) + (elevation_mm / elevation_sigma_mm).powi(2)).sqrt()
}

/// The LM problem of one IRLS round: increments about the round's base calibration.
struct JointProblem<'a> {
    layout: &'a Layout,
    obs: &'a [(String, JointObservation)],
    opts: &'a JointOptions,
    sqrt_w: Vec<f64>,
    x: DVector<f64>,
}

impl LeastSquaresProblem<f64, Dyn, Dyn> for JointProblem<'_> {
    type ResidualStorage = Owned<f64, Dyn>;
    type JacobianStorage = Owned<f64, Dyn, Dyn>;
    type ParameterStorage = Owned<f64, Dyn>;

    // LM sees the parameters in length-equivalents (`x * kind.scale()`, see
    // [`crate::joint_model::Kind`]), which conditions the problem far better than mm and rad.
    fn set_params(&mut self, x: &DVector<f64>) {
        for (i, p) in self.layout.params.iter().enumerate() {
            self.x[i] = x[i] / p.kind.scale();
        }
    }

    fn params(&self) -> DVector<f64> {
        DVector::from_fn(self.x.len(), |i, _| {
            self.x[i] * self.layout.params[i].kind.scale()
        })
    }

    fn residuals(&self) -> Option<DVector<f64>> {
        evaluate(self.layout, &self.x, self.obs, self.opts, &self.sqrt_w, false).map(|e| e.r)
    }

    fn jacobian(&self) -> Option<DMatrix<f64>> {
        let mut j =
            evaluate(self.layout, &self.x, self.obs, self.opts, &self.sqrt_w, true).and_then(|e| e.j)?;
        for (c, p) in self.layout.params.iter().enumerate() {
            j.column_mut(c).scale_mut(1.0 / p.kind.scale());
        }
        Some(j)
    }
}

fn finite_iso(iso: &Isometry3<f64>) -> bool {
    iso.to_homogeneous().iter().all(|v| v.is_finite())
}

fn validate(
    initial: &Calibration,
    pivot: &Point3<f64>,
    obs: &[(String, JointObservation)],
    opts: &JointOptions,
) -> Result<(), GeometryError> {
    let positive = |v: f64| v.is_finite() && v > 0.0;
    if !(positive(opts.in_plane_sigma_mm)
        && positive(opts.elevation_sigma_mm)
        && positive(opts.rotation_track_sigma_mm)
        && positive(opts.pivot_sigma_mm))
    {
        return Err(GeometryError::Degenerate {
            solver: SOLVER,
            why: format!(
                "sigmas must be finite and positive (in-plane {}, elevation {}, pivot {} mm)",
                opts.in_plane_sigma_mm, opts.elevation_sigma_mm, opts.pivot_sigma_mm
            ),
        });
    }
    if !opts.loss.valid() {
        return Err(GeometryError::Degenerate {
            solver: SOLVER,
            why: format!("robust loss {:?} needs a finite positive scale", opts.loss),
        });
    }
    if !pivot.coords.iter().all(|v| v.is_finite()) {
        return Err(GeometryError::NotFinite { what: "pivot point" });
    }
    let j = initial.to_json();
    let finite_cal = j
        .needle
        .tip_mm
        .iter()
        .chain(&j.needle.direction)
        .all(|v| v.is_finite())
        && j.probe
            .translation_direction
            .iter()
            .chain(&j.probe.rotation_axis)
            .chain(&j.probe.rotation_center_mm)
            .all(|v| v.is_finite())
        && j.planes
            .values()
            .all(|p| p.image_to_flange.iter().flatten().all(|v| v.is_finite()));
    if !finite_cal {
        return Err(GeometryError::NotFinite {
            what: "initial calibration",
        });
    }
    for (_, o) in obs {
        match o {
            JointObservation::Pivot { right } => {
                if !finite_iso(&right.0) {
                    return Err(GeometryError::NotFinite {
                        what: "right-arm pose",
                    });
                }
            }
            JointObservation::Image {
                plane,
                right,
                left,
                motors,
                uv_px,
                ..
            } => {
                if !finite_iso(&right.0) || !finite_iso(&left.0) {
                    return Err(GeometryError::NotFinite { what: "arm pose" });
                }
                if ![
                    motors.needle_mm,
                    motors.probe_mm,
                    motors.probe_deg,
                    uv_px.0,
                    uv_px.1,
                ]
                .iter()
                .all(|v| v.is_finite())
                {
                    return Err(GeometryError::NotFinite {
                        what: "motor state or pixel",
                    });
                }
                if !initial.planes.contains_key(plane) {
                    return Err(GeometryError::Degenerate {
                        solver: SOLVER,
                        why: format!("an observation is in plane {plane}, which the calibration lacks"),
                    });
                }
            }
        }
    }
    Ok(())
}

fn groups(obs: &[(String, JointObservation)], per_obs: &[(f64, f64, f64)]) -> Vec<GroupResiduals> {
    let mut names: Vec<&str> = Vec::new();
    for (g, _) in obs {
        if !names.contains(&g.as_str()) {
            names.push(g);
        }
    }
    names
        .into_iter()
        .map(|name| {
            let (mut n, mut ip2, mut el2, mut nel, mut max) = (0usize, 0.0, 0.0, 0usize, 0.0_f64);
            for ((g, o), &(ip, el, _)) in obs.iter().zip(per_obs) {
                if g != name {
                    continue;
                }
                n += 1;
                ip2 += ip * ip;
                max = max.max(ip);
                if matches!(
                    o,
                    JointObservation::Image {
                        point: ImagePoint::Tip,
                        ..
                    }
                ) {
                    el2 += el * el;
                    nel += 1;
                }
            }
            GroupResiduals {
                group: name.to_string(),
                count: n,
                rms_in_plane_mm: (ip2 / n.max(1) as f64).sqrt(),
                rms_elevation_mm: (el2 / nel.max(1) as f64).sqrt(),
                max_in_plane_mm: max,
            }
        })
        .collect()
}

/// What [`refine_joint`] and [`evaluate_joint`] check and evaluate before anything else.
pub(crate) struct Start {
    pub has_pivot: bool,
    pub before: Vec<GroupResiduals>,
}

/// Validates the inputs, checks the residual count and that every axis crossing exists, and
/// evaluates the residuals at `initial` (unit weights).
pub(crate) fn start(
    initial: &Calibration,
    pivot_in_base_mm: Point3<f64>,
    obs: &[(String, JointObservation)],
    opts: &JointOptions,
) -> Result<Start, GeometryError> {
    validate(initial, &pivot_in_base_mm, obs, opts)?;
    let has_pivot = obs
        .iter()
        .any(|(_, o)| matches!(o, JointObservation::Pivot { .. }));
    let layout0 = Layout::new(initial, pivot_in_base_mm, has_pivot, opts.refine_spacing);
    let m: usize = obs.iter().map(|(_, o)| rows_of(o)).sum();
    if m <= layout0.len() {
        return Err(GeometryError::TooFew {
            solver: SOLVER,
            got: m,
            need: layout0.len() + 1,
        });
    }
    let zero = DVector::zeros(layout0.len());
    let start = evaluate(&layout0, &zero, obs, opts, &vec![1.0; obs.len()], false).ok_or_else(|| {
        GeometryError::Degenerate {
            solver: SOLVER,
            why: "the model cannot be evaluated at the initial calibration".into(),
        }
    })?;
    // A needle lying (nearly) in the plane of an axis-crossing observation has no crossing.
    let st0 = layout0.state(&zero);
    for (g, o) in obs {
        if let JointObservation::Image {
            plane,
            right,
            left,
            motors,
            point: ImagePoint::AxisCrossing,
            ..
        } = o
        {
            let d = layout0
                .image_eval(&st0, *plane, &right.0, &left.0, motors, false)
                .map_or(0.0, |e| e.d.z);
            if d.abs() < 10.0 * MIN_CROSSING_COSINE {
                return Err(GeometryError::Degenerate {
                    solver: SOLVER,
                    why: format!(
                        "group {g}: the needle lies in plane {plane} (|cos| = {:.2e})",
                        d.abs()
                    ),
                });
            }
        }
    }
    Ok(Start {
        has_pivot,
        before: groups(obs, &start.per_obs),
    })
}

/// The IRLS weights after one reweighting at `cal` (residuals evaluated with the weights
/// `weights`, which enter the tracks' weighted means) and their largest change; `None` when
/// the model cannot be evaluated.
pub(crate) fn reweight(
    cal: &Calibration,
    pivot: Point3<f64>,
    has_pivot: bool,
    obs: &[(String, JointObservation)],
    opts: &JointOptions,
    weights: &[f64],
) -> Option<(Vec<f64>, f64)> {
    let lf = Layout::new(cal, pivot, has_pivot, opts.refine_spacing);
    let sw: Vec<f64> = weights.iter().map(|w| w.sqrt()).collect();
    let e = evaluate(&lf, &DVector::zeros(lf.len()), obs, opts, &sw, false)?;
    let next: Vec<f64> = e.per_obs.iter().map(|&(_, _, w)| opts.loss.weight(w)).collect();
    let change = next
        .iter()
        .zip(weights)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    Some((next, change))
}

/// The report at `cal` (increments zero there) with the IRLS `weights`: residuals,
/// covariance, observability.
#[allow(clippy::too_many_arguments)]
pub(crate) fn report_at(
    cal: Calibration,
    pivot: Point3<f64>,
    has_pivot: bool,
    obs: &[(String, JointObservation)],
    opts: &JointOptions,
    weights: &[f64],
    before: Vec<GroupResiduals>,
    solver: SolverReport,
) -> Result<JointReport, GeometryError> {
    let layout = Layout::new(&cal, pivot, has_pivot, opts.refine_spacing);
    let sqrt_w: Vec<f64> = weights.iter().map(|w| w.sqrt()).collect();
    let fin =
        evaluate(&layout, &DVector::zeros(layout.len()), obs, opts, &sqrt_w, true).ok_or_else(|| {
            GeometryError::Degenerate {
                solver: SOLVER,
                why: "the model cannot be evaluated at the solution".into(),
            }
        })?;
    let jw = fin.j.unwrap_or_else(|| DMatrix::zeros(fin.r.len(), layout.len()));
    let observability = analyse(&jw, &layout.params, opts.weak_singular_value_rel);
    let covariance = robust_covariance(&jw, &fin.r, obs, &sqrt_w, opts, &layout);
    let residuals = fin
        .per_obs
        .iter()
        .zip(weights)
        .map(|(&(ip, el, _), &w)| ObservationResidual {
            in_plane_mm: ip,
            elevation_mm: el,
            weight: w,
        })
        .collect();
    let after = groups(obs, &fin.per_obs);
    Ok(JointReport {
        calibration: cal,
        pivot_in_base_mm: pivot,
        before,
        after,
        residuals,
        solver,
        covariance,
        observability,
    })
}

/// Refines every parameter of `initial` (and the pivot point `pivot_in_base_mm`, mm in `B`)
/// on all observations at once; `obs` pairs each observation with a group name for the
/// residual summaries. See the module docs.
///
/// # Errors
/// [`GeometryError::NotFinite`] (poses, motors, pixels, initial values), [`GeometryError::TooFew`]
/// (fewer residuals than parameters) and [`GeometryError::Degenerate`] (bad options, an
/// observation in a plane the calibration lacks, a needle lying in the plane of an axis-crossing
/// observation, or the model not evaluable at the start).
pub fn refine_joint(
    initial: &Calibration,
    pivot_in_base_mm: Point3<f64>,
    obs: &[(String, JointObservation)],
    opts: &JointOptions,
) -> Result<JointReport, GeometryError> {
    let Start { has_pivot, before } = start(initial, pivot_in_base_mm, obs, opts)?;
    let mut cal = initial.clone();
    let mut pivot = pivot_in_base_mm;
    let mut weights: Vec<f64> = vec![1.0; obs.len()];
    let mut evaluations = 0;
    let mut initial_cost = f64::NAN;
    let mut last = None;
    for round in 0..opts.max_irls_rounds.max(1) {
        let layout = Layout::new(&cal, pivot, has_pivot, opts.refine_spacing);
        let problem = JointProblem {
            layout: &layout,
            obs,
            opts,
            sqrt_w: weights.iter().map(|w| w.sqrt()).collect(),
            x: DVector::zeros(layout.len()),
        };
        let (problem, report) = minimize(problem);
        evaluations += report.evaluations;
        if round == 0 {
            initial_cost = report.initial_cost;
        }
        let st = layout.state(&problem.x);
        cal = st.calibration();
        pivot = st.pivot();
        last = Some(report);
        if opts.loss == RobustLoss::None {
            break;
        }
        let Some((next, change)) = reweight(&cal, pivot, has_pivot, obs, opts, &weights) else {
            break;
        };
        weights = next;
        if change < 1e-3 {
            break;
        }
    }
    let last = last.ok_or_else(|| GeometryError::Degenerate {
        solver: SOLVER,
        why: "no refinement round ran".into(),
    })?;
    let solver = SolverReport {
        termination: last.termination,
        evaluations,
        initial_cost,
        final_cost: last.final_cost,
        converged: last.converged,
    };
    report_at(cal, pivot, has_pivot, obs, opts, &weights, before, solver)
}

#[cfg(test)]
#[path = "joint_tests.rs"]
mod tests;
