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
//! One module per algorithm: [`filters`] (blurs, ridge filter), [`integral`] (box means at
//! points), [`peaks`] (3x3 local maxima), [`region`] (flood fill with moments), [`hough`]
//! (angle-restricted line Hough), [`subpixel`] (peak, line and edge fits), [`s_tip`] (its evidence
//! measurements, echo and acoustic shadow, in `s_evidence`), [`t_spot`]; [`frame`] holds the
//! reusable `f32` buffers. Every detector takes a plain options struct with a documented `Default`
//! and a scratch struct whose buffers are reused across frames; [`detect_batch_s`] /
//! [`detect_batch_t`] run frames in parallel (rayon) with one scratch per worker thread, with results
//! identical to a serial loop.
#![deny(clippy::unwrap_used)]
// `!(x > 0.0)` is used on purpose: it also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod filters;
pub mod frame;
pub mod hough;
pub mod imaging_region;
pub mod integral;
#[cfg(feature = "opencv")]
pub mod opencv_ref;
pub mod peaks;
pub mod region;
mod s_end;
mod s_evidence;
pub mod s_tip;
mod separable;
pub mod stage_clock;
pub mod subpixel;
mod t_evidence;
mod t_line;
pub mod t_spot;
mod t_spot_options;
#[cfg(test)]
mod test_rng;

use image::GrayImage;
use rayon::prelude::*;

pub use imaging_region::{
    estimate_imaging_region, ImagingRegion, RegionAccumulator, RegionOptions, RegionShape,
};
pub use s_tip::{
    detect_s_tip, s_tip_candidate, s_tip_candidates, s_tip_candidates_near, s_tip_candidates_with_evidence,
    SScratch, STipCandidate, STipEvidence, STipOptions,
};
pub use t_spot::{
    detect_t_spots, spot_score, t_spot_candidates, t_spot_candidates_near, t_spot_candidates_with_evidence,
    SpotCandidate, TScratch, TSpotEvidence, TSpotOptions,
};

/// Largest accepted echo-to-axis shift, pixels: a needle radius is a few pixels; options
/// beyond this (or not finite) make the detectors report nothing found.
pub const MAX_AXIS_OFFSET_PX: f64 = 1000.0;

/// Saturating evidence map of both detectors' scores: `z^2 / (z^2 + z0^2)` for `z > 0` (0.5 at
/// `z = z0`, toward 1 above), else 0.
pub(crate) fn sat(z: f64, z0: f64) -> f64 {
    if z > 0.0 {
        z * z / (z * z + z0 * z0)
    } else {
        0.0
    }
}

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

thread_local! {
    static SCRATCH: std::cell::RefCell<(SScratch, TScratch)> = std::cell::RefCell::default();
}

/// Runs `f` with this thread's detector buffers. They live as long as the thread, so rayon
/// workers reuse them across frames and batches (not once per work split: each new scratch
/// would fault in a few megabytes of fresh pages, which also limits the scaling over threads).
/// A nested call (from inside `f`) gets fresh buffers.
pub fn with_thread_scratch<R>(f: impl FnOnce(&mut SScratch, &mut TScratch) -> R) -> R {
    SCRATCH.with(|cell| match cell.try_borrow_mut() {
        Ok(mut guard) => {
            let (s, t) = &mut *guard;
            f(s, t)
        }
        Err(_) => f(&mut SScratch::default(), &mut TScratch::default()),
    })
}

/// [`detect_s_tip`] over many frames in parallel (each rayon worker with its own buffers, see
/// [`with_thread_scratch`]); the result is in frame order and equal to a serial loop's.
pub fn detect_batch_s(frames: &[&GrayImage], opts: &STipOptions) -> Vec<Option<Detection>> {
    frames
        .par_iter()
        .with_max_len(1)
        .map(|f| with_thread_scratch(|sc, _| detect_s_tip(f, opts, sc)))
        .collect()
}

/// [`detect_t_spots`] over many frames in parallel (each rayon worker with its own buffers, see
/// [`with_thread_scratch`]); the result is in frame order and equal to a serial loop's.
pub fn detect_batch_t(frames: &[&GrayImage], opts: &TSpotOptions) -> Vec<Vec<Detection>> {
    frames
        .par_iter()
        .with_max_len(1)
        .map(|f| with_thread_scratch(|_, sc| detect_t_spots(f, opts, sc)))
        .collect()
}
