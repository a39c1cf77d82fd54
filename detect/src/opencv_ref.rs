//! OpenCV reference detectors: the straightforward OpenCV pipelines that [`crate::detect_s_tip`]
//! and [`crate::detect_t_spots`] are benchmarked and compared against (feature `opencv`).
//!
//! - S plane, [`cv_s_tip`]: `GaussianBlur`, a global threshold (a high gray-level percentile, or
//!   Otsu), `HoughLinesP`; the longest segment within the angle range is the needle echo (the
//!   topmost of long parallel segments ending together: reverberations repeat the echo below it);
//!   its end toward `+u` (the furthest end of the segments collinear with it) is the tip, shifted by
//!   `axis_offset_px` along the segment's normal pointing to `+v` (the convention of
//!   [`crate::STipOptions::axis_offset_px`]). Integer pixel precision, no subpixel refinement.
//! - T plane, [`cv_t_spots`]: `GaussianBlur`, `minMaxLoc`, the intensity-weighted centroid (above
//!   half the peak's height over the window minimum) in a small window around the maximum, shifted
//!   by `axis_offset_px` radially away from the fan apex; for several spots the found spot is
//!   blanked with a filled `circle` and `minMaxLoc` repeats.
//!
//! Pixels `(u, v)` = (column, row) as in the rest of the crate. Frames are wrapped in an OpenCV
//! `Mat` without copying ([`gray_mat`]); [`CvScratch`] holds the reusable intermediate images.
//! OpenCV's own threading is left as configured by the caller (`opencv::core::set_num_threads`).

use image::GrayImage;
use opencv::boxed_ref::BoxedRef;
use opencv::core::{self, Mat, Point, Scalar, Size, ToInputArray, Vec4i, Vector};
use opencv::imgproc;
use opencv::prelude::*;

use crate::Detection;

/// Errors of the OpenCV reference detectors.
#[derive(Debug, thiserror::Error)]
pub enum CvRefError {
    /// An OpenCV call failed.
    #[error("OpenCV: {0}")]
    OpenCv(#[from] opencv::Error),
    /// The frame's size does not fit OpenCV's `i32` dimensions.
    #[error("frame of {width}x{height} pixels is too large for OpenCV")]
    TooLarge {
        /// Width in pixels.
        width: u32,
        /// Height in pixels.
        height: u32,
    },
    /// The input `Mat` is not 8-bit single-channel.
    #[error("expected an 8-bit single-channel image, got OpenCV type {0}")]
    NotGray8(i32),
}

/// Global threshold of the blurred S frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CvThreshold {
    /// Otsu's threshold (`THRESH_OTSU`).
    Otsu,
    /// The gray level below which this percentage of the frame's pixels lie (e.g. 99.5).
    Percentile(f64),
}

/// Options of [`cv_s_tip`].
#[derive(Debug, Clone, PartialEq)]
pub struct CvSTipOptions {
    /// Shift from the echo to the needle axis, pixels, along the segment's normal pointing to
    /// `+v` (as [`crate::STipOptions::axis_offset_px`]). Default 0.
    pub axis_offset_px: f64,
    /// Segment angles accepted, degrees from `+u` toward `+v` (default `(-15, 15)`).
    pub angle_range_deg: (f64, f64),
    /// `GaussianBlur` standard deviation, pixels (default 1.5; kernel size from sigma).
    pub blur_sigma_px: f64,
    /// Threshold of the blurred frame (default `Percentile(99.5)`: the needle echo is a few
    /// thousand of the frame's pixels).
    pub threshold: CvThreshold,
    /// `HoughLinesP` distance resolution, pixels (default 1).
    pub rho_px: f64,
    /// `HoughLinesP` angle resolution, degrees (default 0.5).
    pub theta_deg: f64,
    /// `HoughLinesP` accumulator threshold, votes (default 40).
    pub min_votes: i32,
    /// Shortest segment accepted, pixels (default 40).
    pub min_length_px: f64,
    /// Largest gap bridged within a segment, pixels (default 8).
    pub max_gap_px: f64,
    /// `true` (default): the needle enters from the left, the tip is the end toward `+u`.
    pub tip_toward_positive_u: bool,
}

impl Default for CvSTipOptions {
    fn default() -> Self {
        CvSTipOptions {
            axis_offset_px: 0.0,
            angle_range_deg: (-15.0, 15.0),
            blur_sigma_px: 1.5,
            threshold: CvThreshold::Percentile(99.5),
            rho_px: 1.0,
            theta_deg: 0.5,
            min_votes: 40,
            min_length_px: 40.0,
            max_gap_px: 8.0,
            tip_toward_positive_u: true,
        }
    }
}

/// Options of [`cv_t_spots`].
#[derive(Debug, Clone, PartialEq)]
pub struct CvTSpotOptions {
    /// Shift from the echo centre to the needle axis radially away from the apex, pixels
    /// (as [`crate::TSpotOptions::axis_offset_px`]). Default 0.
    pub axis_offset_px: f64,
    /// Fan apex `(u, v)`, pixels; `None` (default): the shift is along `+v`.
    pub apex_px: Option<(f64, f64)>,
    /// `GaussianBlur` standard deviation, pixels (default 1.5).
    pub blur_sigma_px: f64,
    /// Half-size of the centroid window around the maximum, pixels (default 4).
    pub window_radius_px: i32,
    /// Spots returned at most, best first (default 1).
    pub max_spots: usize,
    /// Radius blanked around a found spot before looking for the next one, pixels (default 10).
    pub min_separation_px: f64,
    /// A maximum must exceed the frame's mean gray level by this much to count, gray levels
    /// (default 40).
    pub min_contrast_gray: f64,
}

impl Default for CvTSpotOptions {
    fn default() -> Self {
        CvTSpotOptions {
            axis_offset_px: 0.0,
            apex_px: None,
            blur_sigma_px: 1.5,
            window_radius_px: 4,
            max_spots: 1,
            min_separation_px: 10.0,
            min_contrast_gray: 40.0,
        }
    }
}

/// Reusable OpenCV buffers of the reference detectors (reallocated by OpenCV only when the frame
/// size changes).
#[derive(Debug, Default)]
pub struct CvScratch {
    blurred: Mat,
    binary: Mat,
    lines: Vector<Vec4i>,
}

/// `frame` as an 8-bit single-channel `Mat` borrowing its pixels (no copy).
pub fn gray_mat(frame: &GrayImage) -> Result<BoxedRef<'_, Mat>, CvRefError> {
    let too_large = || CvRefError::TooLarge {
        width: frame.width(),
        height: frame.height(),
    };
    let rows = i32::try_from(frame.height()).map_err(|_| too_large())?;
    let cols = i32::try_from(frame.width()).map_err(|_| too_large())?;
    Ok(Mat::new_rows_cols_with_data(
        rows,
        cols,
        frame.as_raw().as_slice(),
    )?)
}

/// Needle tip (axis point, pixels) in an S frame by the OpenCV reference pipeline; `Ok(None)` if
/// no segment passes the angle and length limits.
pub fn cv_s_tip(
    frame: &GrayImage,
    opts: &CvSTipOptions,
    scratch: &mut CvScratch,
) -> Result<Option<Detection>, CvRefError> {
    cv_s_tip_mat(&gray_mat(frame)?, opts, scratch)
}

/// Spots (axis points, pixels, best first) in a T frame by the OpenCV reference pipeline.
pub fn cv_t_spots(
    frame: &GrayImage,
    opts: &CvTSpotOptions,
    scratch: &mut CvScratch,
) -> Result<Vec<Detection>, CvRefError> {
    cv_t_spots_mat(&gray_mat(frame)?, opts, scratch)
}

fn check_gray8(src: &impl MatTraitConst) -> Result<(), CvRefError> {
    if src.typ() != core::CV_8UC1 {
        return Err(CvRefError::NotGray8(src.typ()));
    }
    Ok(())
}

/// The blurred frame in `scratch.blurred` (8-bit, continuous).
fn blur(
    src: &(impl ToInputArray + MatTraitConst),
    sigma: f64,
    scratch: &mut CvScratch,
) -> Result<(), CvRefError> {
    check_gray8(src)?;
    if sigma > 0.0 {
        imgproc::gaussian_blur(
            src,
            &mut scratch.blurred,
            Size::new(0, 0),
            sigma,
            sigma,
            core::BORDER_DEFAULT,
        )?;
    } else {
        src.copy_to(&mut scratch.blurred)?;
    }
    Ok(())
}

/// The gray level below which `percent` % of `data` lies (the threshold of
/// [`CvThreshold::Percentile`]).
pub fn percentile_gray(data: &[u8], percent: f64) -> f64 {
    let mut hist = [0usize; 256];
    for &g in data {
        hist[usize::from(g)] += 1;
    }
    let target = (percent.clamp(0.0, 100.0) / 100.0 * data.len() as f64) as usize;
    let mut acc = 0usize;
    for (g, &n) in hist.iter().enumerate() {
        acc += n;
        if acc > target {
            return g as f64;
        }
    }
    255.0
}

/// [`cv_s_tip`] on an 8-bit single-channel `Mat` (e.g. from `imgcodecs::imread`).
pub fn cv_s_tip_mat(
    src: &(impl ToInputArray + MatTraitConst),
    opts: &CvSTipOptions,
    scratch: &mut CvScratch,
) -> Result<Option<Detection>, CvRefError> {
    blur(src, opts.blur_sigma_px, scratch)?;
    match opts.threshold {
        CvThreshold::Otsu => {
            imgproc::threshold(
                &scratch.blurred,
                &mut scratch.binary,
                0.0,
                255.0,
                imgproc::THRESH_BINARY | imgproc::THRESH_OTSU,
            )?;
        }
        CvThreshold::Percentile(p) => {
            let t = percentile_gray(scratch.blurred.data_bytes()?, p);
            imgproc::threshold(
                &scratch.blurred,
                &mut scratch.binary,
                t,
                255.0,
                imgproc::THRESH_BINARY,
            )?;
        }
    }
    imgproc::hough_lines_p(
        &scratch.binary,
        &mut scratch.lines,
        opts.rho_px,
        opts.theta_deg.to_radians(),
        opts.min_votes,
        opts.min_length_px,
        opts.max_gap_px,
    )?;
    let (a0, a1) = (
        opts.angle_range_deg.0.min(opts.angle_range_deg.1),
        opts.angle_range_deg.0.max(opts.angle_range_deg.1),
    );
    // Segments oriented toward the tip side: (start, end, angle, length).
    let sign = if opts.tip_toward_positive_u { 1.0 } else { -1.0 };
    let segs: Vec<Segment> = scratch
        .lines
        .iter()
        .filter_map(|l| {
            let (mut p, mut q) = (
                (f64::from(l[0]), f64::from(l[1])),
                (f64::from(l[2]), f64::from(l[3])),
            );
            if (q.0 - p.0) * sign < 0.0 {
                std::mem::swap(&mut p, &mut q);
            }
            let (du, dv) = (q.0 - p.0, q.1 - p.1);
            let len = du.hypot(dv);
            // angle of the line, in (-90, 90]
            let ang = if du == 0.0 {
                90.0
            } else {
                (dv / du).atan().to_degrees()
            };
            (len >= opts.min_length_px && ang >= a0 && ang <= a1).then_some(Segment { p, q, ang, len })
        })
        .collect();
    let Some(best) = segs.iter().copied().max_by(|a, b| a.len.total_cmp(&b.len)) else {
        return Ok(None);
    };
    // Reverberations repeat the echo one diameter below: prefer the topmost long parallel segment
    // ending at about the same place.
    let mut chosen = best;
    for s in &segs {
        let parallel = (s.ang - best.ang).abs() < 2.0;
        let dv = s.v_at(best.q.0) - chosen.v_at(best.q.0);
        let above = dv < -6.0 && s.v_at(best.q.0) > best.v_at(best.q.0) - 40.0;
        let same_end = (s.q.0 - best.q.0).abs() < 25.0;
        if parallel && above && same_end && s.len >= 0.5 * best.len {
            chosen = *s;
        }
    }
    // The tip: the furthest end (toward the tip side) of the segments collinear with the chosen one.
    let mut tip = chosen.q;
    for s in &segs {
        if (s.ang - chosen.ang).abs() < 2.0
            && (s.q.1 - chosen.v_at(s.q.0)).abs() <= 3.0
            && (s.q.0 - tip.0) * sign > 0.0
        {
            tip = s.q;
        }
    }
    let (sn, cs) = chosen.ang.to_radians().sin_cos();
    let (mut nu, mut nv) = (-sn, cs);
    if nv < 0.0 {
        (nu, nv) = (-nu, -nv);
    }
    Ok(Some(Detection {
        u: tip.0 + opts.axis_offset_px * nu,
        v: tip.1 + opts.axis_offset_px * nv,
        score: chosen.len / (chosen.len + opts.min_length_px.max(1.0)),
    }))
}

#[derive(Debug, Clone, Copy)]
struct Segment {
    /// Shaft-side end, pixels.
    p: (f64, f64),
    /// Tip-side end, pixels.
    q: (f64, f64),
    ang: f64,
    len: f64,
}

impl Segment {
    fn v_at(&self, u: f64) -> f64 {
        let du = self.q.0 - self.p.0;
        if du.abs() < 1e-9 {
            return self.q.1;
        }
        self.p.1 + (u - self.p.0) * (self.q.1 - self.p.1) / du
    }
}

/// [`cv_t_spots`] on an 8-bit single-channel `Mat` (e.g. from `imgcodecs::imread`).
pub fn cv_t_spots_mat(
    src: &(impl ToInputArray + MatTraitConst),
    opts: &CvTSpotOptions,
    scratch: &mut CvScratch,
) -> Result<Vec<Detection>, CvRefError> {
    blur(src, opts.blur_sigma_px, scratch)?;
    let mean = core::mean(&scratch.blurred, &core::no_array())?[0];
    let (w, h) = (scratch.blurred.cols(), scratch.blurred.rows());
    let r = opts.window_radius_px.max(1);
    let mut out = Vec::new();
    while out.len() < opts.max_spots {
        let (mut max_val, mut max_loc) = (0.0f64, Point::default());
        core::min_max_loc(
            &scratch.blurred,
            None,
            Some(&mut max_val),
            None,
            Some(&mut max_loc),
            &core::no_array(),
        )?;
        if max_val - mean < opts.min_contrast_gray {
            break;
        }
        let data = scratch.blurred.data_bytes()?;
        let at = |u: i32, v: i32| f64::from(data[(v * w + u) as usize]);
        let (u0, u1) = ((max_loc.x - r).max(0), (max_loc.x + r).min(w - 1));
        let (v0, v1) = ((max_loc.y - r).max(0), (max_loc.y + r).min(h - 1));
        let mut lo = max_val;
        for v in v0..=v1 {
            for u in u0..=u1 {
                lo = lo.min(at(u, v));
            }
        }
        let floor = lo + 0.5 * (max_val - lo);
        let (mut sw, mut su, mut sv) = (0.0, 0.0, 0.0);
        for v in v0..=v1 {
            for u in u0..=u1 {
                let wt = (at(u, v) - floor).max(0.0);
                sw += wt;
                su += wt * f64::from(u);
                sv += wt * f64::from(v);
            }
        }
        let (cu, cv) = if sw > 0.0 {
            (su / sw, sv / sw)
        } else {
            (f64::from(max_loc.x), f64::from(max_loc.y))
        };
        let (du, dv) = match opts.apex_px {
            Some((au, av)) => {
                let (du, dv) = (cu - au, cv - av);
                let n = du.hypot(dv);
                if n > 1e-9 {
                    (du / n, dv / n)
                } else {
                    (0.0, 1.0)
                }
            }
            None => (0.0, 1.0),
        };
        out.push(Detection {
            u: cu + opts.axis_offset_px * du,
            v: cv + opts.axis_offset_px * dv,
            score: ((max_val - mean) / (255.0 - mean).max(1.0)).clamp(0.0, 1.0),
        });
        if out.len() < opts.max_spots {
            imgproc::circle(
                &mut scratch.blurred,
                max_loc,
                opts.min_separation_px.max(1.0).round() as i32,
                Scalar::all(0.0),
                imgproc::FILLED,
                imgproc::LINE_8,
                0,
            )?;
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentile_of_a_ramp() {
        let data: Vec<u8> = (0..=255u8).flat_map(|g| [g; 4]).collect();
        assert_eq!(percentile_gray(&data, 50.0), 128.0);
        assert_eq!(percentile_gray(&data, 100.0), 255.0);
        assert_eq!(percentile_gray(&data, 0.0), 0.0);
    }

    #[test]
    fn bright_bar_and_spot_on_dark_frames() {
        // S: a bright horizontal bar from u = 100 to 300 at rows 200..=203.
        let s = GrayImage::from_fn(400, 300, |u, v| {
            image::Luma([if (100..=300).contains(&u) && (200..=203).contains(&v) {
                250
            } else {
                10
            }])
        });
        let mut sc = CvScratch::default();
        let d = cv_s_tip(&s, &CvSTipOptions::default(), &mut sc)
            .expect("opencv")
            .expect("found");
        assert!((d.u - 300.0).abs() <= 3.0 && (d.v - 201.5).abs() <= 2.5, "{d:?}");
        // T: a bright 5x5 spot centred at (60, 40).
        let t = GrayImage::from_fn(120, 100, |u, v| {
            image::Luma([if u.abs_diff(60) <= 2 && v.abs_diff(40) <= 2 {
                240
            } else {
                5
            }])
        });
        let opts = CvTSpotOptions {
            axis_offset_px: 2.0,
            ..CvTSpotOptions::default()
        };
        let spots = cv_t_spots(&t, &opts, &mut sc).expect("opencv");
        assert_eq!(spots.len(), 1);
        assert!(
            (spots[0].u - 60.0).abs() < 0.5 && (spots[0].v - 42.0).abs() < 0.5,
            "{spots:?}"
        );
        let flat = GrayImage::from_pixel(50, 50, image::Luma([30]));
        assert!(cv_t_spots(&flat, &opts, &mut sc).expect("opencv").is_empty());
        assert!(cv_s_tip(&flat, &CvSTipOptions::default(), &mut sc)
            .expect("opencv")
            .is_none());
    }
}
