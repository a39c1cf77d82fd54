//! Synthetic biplane TRUS calibration sessions with ground truth.
//!
//! [`simulate_session`] writes a session folder in the `session/1` format
//! (`shared/spec/session-format.md`): the five procedures of the seed paper (pivot,
//! probe-init, needle-translation, probe-translation, probe-rotation) and validation
//! sweeps, with noisy recorded poses, B-mode PNG frames rendered from the *true*
//! geometry, true axis-pixel labels, `truth.json` (the true calibration, calibration/1
//! schema) and the noise-free poses under `truth/<stage>/poses.csv`.
//!
//! Frame-level rendering for tests and benches: [`render_s_frame`] (linear array, S) and
//! [`render_t_frame`] (convex array, T) take the needle in plane coordinates
//! ([`PlaneNeedle`]) and return the image and the true axis pixel.
//!
//! Frames: `B` robot base, `R` right flange (needle), `L` left flange (probe), `S`/`T`
//! image planes (metric frame `x = u * sx`, `y = v * sy`, `z` = elevation). Millimetres
//! and degrees at the API.
#![deny(clippy::unwrap_used)]

pub mod appearance;
pub mod error;
pub mod labels;
pub mod options;
pub mod plan;
pub mod render;
pub mod scene;
pub mod session;
pub mod write;

pub use appearance::{Appearance, AppearanceMode, ScreenFrame};
pub use error::SimError;
pub use labels::{fan_contains, s_axis_label, t_axis_label};
pub use options::{
    ConvexPlane, HardCaseOptions, LinearPlane, NoiseOptions, PerturbationOptions, SimOptions, StageOptions,
    Sweep,
};
pub use render::{
    render_s_frame, render_t_frame, Decoy, ElevationProfile, Ellipse, FarWall, FrameSpec, PlaneNeedle,
    RenderOptions, RenderedFrame, TissueMap,
};
pub use scene::{derive_seed, Scene};
pub use session::{simulate_session, SimReport, StageReport};
