//! Session I/O (folders per `docs/format.md`, PLUS `.mha` sequences),
//! stage orchestration (detection, the five calibration procedures, validation) and reports.
#![deny(clippy::unwrap_used)]
// `!(x > 0.0)` is used on purpose: it also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod associate;
pub mod atomic;
pub mod calibrate;
mod calibrate_error;
mod calibrate_json;
mod candidates;
pub mod checks;
pub mod config;
pub mod consistency;
pub mod corrections;
pub mod cross_validation;
mod csv_table;
pub mod detection;
pub mod elevation;
pub mod error;
pub mod evaluate;
pub mod export;
pub mod frame_io;
pub mod import;
pub mod label;
pub mod mha;
mod mha_orientation;
pub mod overlay;
pub mod refine;
pub mod region;
pub mod report;
pub mod run;
mod sanity;
pub mod session;
mod suggest;
pub mod tracks;
pub mod truth;
mod validation;
