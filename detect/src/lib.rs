//! Pixel half of truscal: finds the needle in B-mode frames.
//!
//! - S plane (linear array, beams down the columns): [`detect_s_tip`] finds the bright straight
//!   echo of the needle's near wall and the point where it ends (the tip).
//! - T plane (convex array, beams radial from the fan apex): [`detect_t_spots`] finds the compact
//!   bright spot (with a comet tail) where the needle crosses the plane; several separated spots in
//!   multi-spot mode (wire phantoms).
//!
//! Coordinates are pixels `(u, v)` = (column, row) with pixel centres at integers and `(0, 0)` the
//! centre of the top-left pixel. Detections are needle **axis** points: the echo comes from the
//! wall nearest the transducer, so it is shifted by the needle radius (`axis_offset_px`) along the
//! beam away from the transducer (S: `+v`; T: radially away from the apex).
//!
//! One module per algorithm: [`filters`] (blurs, ridge filter), [`hough`] (angle-restricted line
//! Hough), [`subpixel`] (peak, line and edge fits), [`s_tip`], [`t_spot`]; [`frame`] holds the
//! reusable `f32` buffers. Every detector takes a plain options struct with a documented `Default`
//! and a scratch struct whose buffers are reused across frames; [`detect_batch_s`] /
//! [`detect_batch_t`] run frames in parallel (rayon) with one scratch per worker, with results
//! identical to a serial loop.
#![deny(clippy::unwrap_used)]
// `!(x > 0.0)` is used on purpose: it also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod filters;
pub mod frame;
pub mod hough;
#[cfg(feature = "opencv")]
pub mod opencv_ref;
pub mod s_tip;
pub mod subpixel;
pub mod t_spot;
#[cfg(test)]
mod test_rng;

use image::GrayImage;
use rayon::prelude::*;

pub use s_tip::{detect_s_tip, s_tip_candidate, SScratch, STipOptions};
pub use t_spot::{detect_t_spots, t_spot_candidates, TScratch, TSpotOptions};

/// Largest accepted echo-to-axis shift, pixels: a needle radius is a few pixels; options
/// beyond this (or not finite) make the detectors report nothing found.
pub const MAX_AXIS_OFFSET_PX: f64 = 1000.0;

/// A detected needle axis point.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Detection {
    /// Column, pixels (pixel centres at integers).
    pub u: f64,
    /// Row, pixels (pixel centres at integers; grows away from the transducer).
    pub v: f64,
    /// Confidence in `[0, 1]`; compare with the options' `min_score`.
    pub score: f64,
}

/// [`detect_s_tip`] over many frames in parallel (one [`SScratch`] per rayon worker); the result
/// is in frame order and equal to a serial loop's.
pub fn detect_batch_s(frames: &[&GrayImage], opts: &STipOptions) -> Vec<Option<Detection>> {
    frames
        .par_iter()
        .map_init(SScratch::default, |sc, f| detect_s_tip(f, opts, sc))
        .collect()
}

/// [`detect_t_spots`] over many frames in parallel (one [`TScratch`] per rayon worker); the result
/// is in frame order and equal to a serial loop's.
pub fn detect_batch_t(frames: &[&GrayImage], opts: &TSpotOptions) -> Vec<Vec<Detection>> {
    frames
        .par_iter()
        .map_init(TScratch::default, |sc, f| detect_t_spots(f, opts, sc))
        .collect()
}
