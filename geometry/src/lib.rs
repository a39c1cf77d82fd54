//! Millimetre half of truscal: poses and frames, the kinematic models of the
//! robot's needle and probe end-effectors, and the calibration solvers.
//!
//! Frames (see `shared/spec/session-format.md`): `B` robot base, `R` right-arm
//! flange (needle), `L` left-arm flange (probe), `S`/`T` image planes (metric
//! plane frame `x = u * sx`, `y = v * sy`, `z = 0`). Lengths are millimetres,
//! angles degrees at the API unless a name says `_rad`.
#![deny(clippy::unwrap_used)]

pub mod calibration;
pub mod error;
pub mod frames;
pub mod kinematics;

pub use error::GeometryError;
pub use frames::{ImageToFlange, LeftFlangeToBase, PixelSpacing, Plane, RightFlangeToBase};
pub use kinematics::{MotorState, NeedleModel, ProbeModel};
