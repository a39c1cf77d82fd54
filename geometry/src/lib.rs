//! Millimetre half of truscal: poses and frames, the kinematic models of the
//! robot's needle and probe end-effectors, and the calibration solvers.
//!
//! Frames (see `shared/spec/session-format.md`): `B` robot base, `R` right-arm
//! flange (needle), `L` left-arm flange (probe), `S`/`T` image planes (metric
//! plane frame `x = u * sx`, `y = v * sy`, `z = 0`). Lengths are millimetres,
//! angles degrees at the API unless a name says `_rad`.
//!
//! Solvers (one module per algorithm, each a free function with an options struct whose
//! `Default` is documented, returning a report with residuals and inlier flags):
//! [`pivot`] (needle tip, procedure 1), [`registration`] (image plane to left flange,
//! procedure 2), [`line_fit`] (needle and probe translation directions, procedures 3-4),
//! [`circle_fit`] (probe rotation axis and centre, procedure 5) and [`metrics`] (system
//! error, eq. 8-10). Beyond the paper: [`joint`] refines all parameters at once over all
//! stages' observations, [`observability`] reports what the data cannot determine and
//! [`uncertainty`] propagates the parameter covariance to mapped pixels; [`cross_validation`]
//! leaves each stage's observations out in turn; [`elevation`] models where a needle's echo lies
//! in a plane of finite elevation thickness. [`robust`] holds the shared outlier rejection, [`solver`] the
//! Levenberg-Marquardt plumbing.
#![deny(clippy::unwrap_used)]

pub mod calibration;
pub mod circle_fit;
pub mod cross_validation;
pub mod elevation;
pub mod error;
pub mod frames;
pub mod joint;
pub(crate) mod joint_model;
#[cfg(test)]
mod joint_sim;
mod joint_tracks;
pub mod kinematics;
pub mod line_fit;
pub mod metrics;
pub mod observability;
pub mod pivot;
mod pointset;
pub mod registration;
pub mod robust;
pub mod solver;
#[cfg(test)]
mod testutil;
pub mod uncertainty;

pub use circle_fit::{fit_circle, CircleFit, CircleFitOptions, CircleMethod};
pub use error::GeometryError;
pub use frames::{ImageToFlange, LeftFlangeToBase, PixelSpacing, Plane, RightFlangeToBase};
pub use joint::{
    refine_joint, GroupResiduals, ImagePoint, JointObservation, JointOptions, JointReport,
    ObservationResidual, RobustLoss,
};
pub use kinematics::{MotorState, NeedleModel, ProbeModel};
pub use line_fit::{fit_line, LineFit, LineFitOptions};
pub use metrics::{distances_mm, error_stats, ErrorStats};
pub use observability::{Observability, WeakDirection};
pub use pivot::{pivot_calibrate, PivotOptions, PivotReport};
pub use registration::{
    affine_image_to_flange, register_known_spacing, register_unknown_spacing, rigid_image_to_flange,
    RegistrationOptions, RegistrationReport,
};
pub use solver::SolverReport;
pub use uncertainty::{
    pixel_to_base_covariance_mm2, pixel_to_base_sigma_mm, system_error_covariance_mm2,
    tip_in_base_covariance_mm2, ParameterCovariance,
};
