//! Session I/O (folders per `shared/spec/session-format.md`, PLUS `.mha` sequences),
//! stage orchestration (detection, the five calibration procedures, validation) and reports.
#![deny(clippy::unwrap_used)]

pub mod atomic;
pub mod calibrate;
mod calibrate_json;
pub mod config;
pub mod cross_validation;
mod csv_table;
pub mod detection;
pub mod elevation;
pub mod error;
pub mod evaluate;
pub mod export;
pub mod frame_io;
pub mod import;
pub mod kinematic_gaps;
pub mod mha;
mod mha_orientation;
pub mod overlay;
pub mod refine;
pub mod report;
pub mod run;
pub mod session;
pub mod sweep;
pub mod tracks;
pub mod truth;
mod validation;
