//! The imaging region of a plane: the pixels that carry echo data, as against the constant
//! (usually black) outside of the frame, screen text and graphics included.
//!
//! Real recordings put the image inside black margins (screen captures, PLUS frames), and a
//! convex array's image is a fan: an annular sector about the apex (the centre of the array's
//! curvature), black outside. [`estimate_imaging_region`] (or a [`RegionAccumulator`] fed frame by
//! frame) estimates it from a set of frames of one plane:
//!
//! 1. per-pixel maximum and minimum over the frames; the background is the most common level of
//!    the flat pixels (constant over the frames and over their 3 x 3 neighbourhood);
//! 2. the data mask: pixels whose maximum is above the background, closed, without the small
//!    connected parts and the parts that do not change over the frames (screen text, graphics);
//! 3. the mask's extents per row and column (its boundary, where it is not cut by the frame);
//! 4. a fan: its two straight edges as robust lines through the boundary points (RANSAC, then
//!    least squares), the apex where they meet, the inner and outer arcs along rays from the
//!    apex (circles about the apex, checked against circles fitted with their own centre), all
//!    refined together; else a rectangle (linear arrays), else the whole frame.
//!
//! Coordinates are pixels `(u, v)` = (column, row) with pixel centres at integers; angles are
//! about `+v` (the downward image axis), positive toward `+u`.

mod arcs;
mod edges;
mod fit;
mod mask;
mod rect;
mod refine;
#[cfg(test)]
mod tests;

use image::GrayImage;
use serde::{Deserialize, Serialize};

/// Options of [`estimate_imaging_region`], each with its unit and default.
#[derive(Debug, Clone, PartialEq)]
pub struct RegionOptions {
    /// A pixel carries data where its maximum over the frames exceeds the background by more
    /// than this, gray levels (default 4).
    pub data_levels: f64,
    /// A pixel is flat (background candidate) where its level spans at most this over the frames
    /// and over its 3 x 3 neighbourhood, gray levels (default 1).
    pub flat_levels: u8,
    /// The background is the most common level of the flat pixels at or below this, gray levels
    /// (default 100: the outside is dark).
    pub max_background_level: u8,
    /// Fewer flat pixels at the background level than this fraction of the frame: no margin, the
    /// region is the whole frame (default 0.002).
    pub min_margin_fraction: f64,
    /// A pixel is static where its range over the frames is at most `data_levels` plus this
    /// fraction of its maximum's height over the background, or where it is above the background
    /// (by `data_levels`) in every frame (default 0.25); connected parts of the mask that are
    /// mostly static (`static_part_fraction`) are screen text or graphics. Used with two frames or
    /// more, when at least `min_dynamic_fraction` of the data pixels are not static.
    pub static_fraction: f64,
    /// Fraction of static pixels that makes a connected part of the mask (other than the
    /// largest, the image's) screen graphics (default 0.5; echoes of a moving probe are hardly
    /// ever static).
    pub static_part_fraction: f64,
    /// Least fraction of data pixels that change over the frames for the static test to be used
    /// (default 0.3; a still probe shows constant speckle).
    pub min_dynamic_fraction: f64,
    /// Radius of the morphological closing of the data mask (fills dark speckle at the edges),
    /// pixels (default 1).
    pub close_radius_px: usize,
    /// Connected parts of the data mask (8-connected) smaller than this fraction of the largest
    /// are dropped (text, graphics, isolated noise; default 0.02).
    pub min_part_fraction: f64,
    /// Boundary points within this distance of the frame's border are taken as cut by the frame,
    /// not as an edge of the region, pixels (default 1).
    pub border_px: f64,
    /// Largest distance of a boundary point from an edge line or arc to count as on it, pixels
    /// (default 1.5).
    pub inlier_px: f64,
    /// Largest gap between neighbouring points along one straight edge, pixels (default 24;
    /// sparse data, such as a wire phantom in water, touch the edge here and there).
    pub max_edge_gap_px: f64,
    /// Shortest straight fan edge accepted, pixels (default 40).
    pub min_edge_length_px: f64,
    /// Largest bow of a straight edge's points over its length, pixels (default 0.5: a tangent
    /// to a curved boundary bows by `L^2 / 8R`, about 2 px over 80 px of a radius of 400).
    pub max_edge_sagitta_px: f64,
    /// Fan edges steeper than this from `+v` are taken as vertical (a rectangle's sides), degrees
    /// (default 3).
    pub min_edge_angle_deg: f64,
    /// Fan edges flatter than this from `+v` are not searched for, degrees (default 88).
    pub max_edge_angle_deg: f64,
    /// Least number of boundary points on a straight fan edge, and of rays (one every
    /// `ray_step_deg`) hitting an arc, for it to be seen (default 20).
    pub min_points: usize,
    /// A fan's edge is a supporting line of the data (the fan lies on one side of it): at most
    /// this fraction of the boundary points (and 2 more) may lie beyond it by more than
    /// `inlier_px` (default 0.002).
    pub max_beyond_fraction: f64,
    /// An arc is seen where at most this fraction of the rays from the apex (and 2 more) have
    /// data inside the inner arc, or beyond the outer one, by more than `inlier_px` (default 0.1:
    /// an echo that ends on a circle not about the apex, such as a tank wall, is no arc).
    pub max_arc_beyond_fraction: f64,
    /// Angle between the rays from the apex along which the arcs are looked for, degrees
    /// (default 0.25).
    pub ray_step_deg: f64,
    /// Largest fraction of the data pixels outside a fan or rectangle by more than `inlier_px`
    /// for the shape to be accepted (default 0.01).
    pub max_outside_fraction: f64,
    /// Least fraction of a rectangle's rows (columns) whose extent lies on one vertical
    /// (horizontal) line for that side to be seen as straight (default 0.6).
    pub min_side_fraction: f64,
    /// Pairs of points drawn per RANSAC search (default 600).
    pub ransac_iterations: usize,
}

impl Default for RegionOptions {
    fn default() -> Self {
        RegionOptions {
            data_levels: 4.0,
            flat_levels: 1,
            max_background_level: 100,
            min_margin_fraction: 0.002,
            static_fraction: 0.25,
            static_part_fraction: 0.5,
            min_dynamic_fraction: 0.3,
            close_radius_px: 1,
            min_part_fraction: 0.02,
            border_px: 1.0,
            inlier_px: 1.5,
            max_edge_gap_px: 24.0,
            min_edge_length_px: 40.0,
            max_edge_sagitta_px: 0.5,
            min_edge_angle_deg: 3.0,
            max_edge_angle_deg: 88.0,
            min_points: 20,
            max_beyond_fraction: 0.002,
            max_arc_beyond_fraction: 0.1,
            ray_step_deg: 0.25,
            max_outside_fraction: 0.01,
            min_side_fraction: 0.6,
            ransac_iterations: 600,
        }
    }
}

/// A convex array's image: the annular sector of radii `inner_radius_px..=outer_radius_px`
/// about `apex_px` between the edge angles `angle_range_deg`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Fan {
    /// The apex `(u, v)` (the centre of the array's curvature, where the beams meet), pixels;
    /// often above the frame (`v < 0`).
    pub apex_px: (f64, f64),
    /// Radius of the inner arc (the array's surface), pixels; 0 when the beams start at the apex.
    /// Where the arc is not seen (above the frame) the smallest radius of the data.
    pub inner_radius_px: f64,
    /// Radius of the outer arc (the imaging depth), pixels; where it is not seen (cut by the
    /// frame) the largest radius of the data.
    pub outer_radius_px: f64,
    /// Angles of the left and right edges about `+v`, positive toward `+u`, degrees (left
    /// negative, right positive; not necessarily symmetric). Where an edge is not seen (cut by the
    /// frame), the data's extreme angle.
    pub angle_range_deg: (f64, f64),
}

/// A linear array's image (or any rectangle of data within margins): columns `x0..=x1` and rows
/// `y0..=y1`, pixel centres (the region reaches half a pixel beyond them).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Rect {
    /// First column inside, pixels.
    pub x0: f64,
    /// First row inside, pixels.
    pub y0: f64,
    /// Last column inside, pixels.
    pub x1: f64,
    /// Last row inside, pixels.
    pub y1: f64,
}

/// The shape of an imaging region.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum RegionShape {
    /// A convex array's fan (beams radial from the apex).
    Fan(Fan),
    /// A rectangle (beams along `+v`).
    Rect(Rect),
    /// The whole frame (no margin; beams along `+v`).
    Full,
}

/// How well a straight edge (a fan's edge, a rectangle's side) fits its boundary points.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EdgeFit {
    /// Boundary points on it.
    pub points: usize,
    /// Length of the stretch seen, pixels.
    pub length_px: f64,
    /// RMS distance of its points from it, pixels.
    pub rms_px: f64,
}

/// How well a fan's arc fits its boundary points (one per ray from the apex).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ArcFit {
    /// Rays that hit it.
    pub points: usize,
    /// Angle spanned by those rays, degrees.
    pub span_deg: f64,
    /// RMS distance of its points from the circle about the apex, pixels.
    pub rms_px: f64,
    /// Distance from the apex of the centre of a circle fitted to the arc's points on its own
    /// (the check that the arc and the edges share the apex), pixels; `None` for arcs shorter
    /// than 20 degrees (their centre is poorly determined).
    pub centre_offset_px: Option<f64>,
}

/// Fit residuals and diagnostics of an [`ImagingRegion`].
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct RegionFit {
    /// The outside's gray level; `None` without a margin.
    pub background_level: Option<u8>,
    /// Fraction of the frame's pixels in the data mask.
    pub data_fraction: f64,
    /// Fraction of the data mask's pixels outside the shape by more than `inlier_px`.
    pub outside_fraction: f64,
    /// A fan's left edge or a rectangle's left side, where seen.
    pub left_edge: Option<EdgeFit>,
    /// A fan's right edge or a rectangle's right side, where seen.
    pub right_edge: Option<EdgeFit>,
    /// A fan's inner arc, where seen.
    pub inner_arc: Option<ArcFit>,
    /// A fan's outer arc, where seen.
    pub outer_arc: Option<ArcFit>,
    /// Why the shape is what it is, in words (e.g. why a frame is not a fan).
    pub note: String,
}

/// The imaging region of a plane, estimated from its frames.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ImagingRegion {
    /// Frame width, pixels.
    pub width_px: u32,
    /// Frame height, pixels.
    pub height_px: u32,
    /// Frames it was estimated from.
    pub frames: usize,
    /// Its shape (clipped to the frame).
    pub shape: RegionShape,
    /// Where a fan is cut by a display viewport inside the frame (the data end on straight
    /// vertical or horizontal lines there), that rectangle; `None`: only the frame cuts it.
    pub viewport: Option<Rect>,
    /// Fit residuals and diagnostics.
    pub fit: RegionFit,
}

impl ImagingRegion {
    /// The whole `width x height` frame, with `note` saying why.
    pub fn full(width_px: u32, height_px: u32, frames: usize, note: &str) -> Self {
        ImagingRegion {
            width_px,
            height_px,
            frames,
            shape: RegionShape::Full,
            viewport: None,
            fit: RegionFit {
                note: note.to_string(),
                ..RegionFit::default()
            },
        }
    }

    /// The fan, if the region is one.
    pub fn fan(&self) -> Option<&Fan> {
        match &self.shape {
            RegionShape::Fan(f) => Some(f),
            _ => None,
        }
    }

    /// Whether pixel position `(u, v)` lies in the region (and the frame).
    pub fn contains(&self, u: f64, v: f64) -> bool {
        self.distance_inside_px(u, v) >= 0.0
    }

    /// Signed distance of `(u, v)` from the region's boundary (the shape's edges and the frame's
    /// border, which cuts it), pixels: positive inside; negative outside, its magnitude at most the
    /// distance to the region. NaN for a non-finite position.
    pub fn distance_inside_px(&self, u: f64, v: f64) -> f64 {
        if !(u.is_finite() && v.is_finite()) {
            return f64::NAN;
        }
        let frame = frame_distance(u, v, self.width_px, self.height_px);
        let shape = match &self.shape {
            RegionShape::Fan(f) => f.distance_inside_px(u, v),
            RegionShape::Rect(r) => r.distance_inside_px(u, v),
            RegionShape::Full => f64::INFINITY,
        };
        let view = self
            .viewport
            .map_or(f64::INFINITY, |r| r.distance_inside_px(u, v));
        frame.min(shape).min(view)
    }

    /// Unit vector along the beam through `(u, v)`, away from the transducer: radially away from
    /// a fan's apex (`+v` at the apex itself), `(0, 1)` for a rectangle or the whole frame.
    pub fn beam_direction(&self, u: f64, v: f64) -> (f64, f64) {
        match &self.shape {
            RegionShape::Fan(f) => f.beam_direction(u, v),
            _ => (0.0, 1.0),
        }
    }
}

impl std::fmt::Display for ImagingRegion {
    /// One line: `fan: apex (320.1, -79.8) px, radii 83-560 px, edges -64.9/65.1 deg`,
    /// `image region x 186-631, y 12-600` or `whole frame (...)`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match &self.shape {
            RegionShape::Fan(fan) => {
                write!(
                    f,
                    "fan: apex ({:.1}, {:.1}) px, radii {:.0}-{:.0} px, edges {:.1}/{:.1} deg",
                    fan.apex_px.0,
                    fan.apex_px.1,
                    fan.inner_radius_px,
                    fan.outer_radius_px,
                    fan.angle_range_deg.0,
                    fan.angle_range_deg.1
                )?;
                match &self.viewport {
                    Some(r) => write!(
                        f,
                        ", shown in x {:.0}-{:.0}, y {:.0}-{:.0}",
                        r.x0, r.x1, r.y0, r.y1
                    ),
                    None => Ok(()),
                }
            }
            RegionShape::Rect(r) => write!(
                f,
                "image region x {:.0}-{:.0}, y {:.0}-{:.0}",
                r.x0, r.x1, r.y0, r.y1
            ),
            RegionShape::Full => write!(f, "whole frame ({})", self.fit.note),
        }
    }
}

/// Signed distance from the frame's border (pixel-centre convention: the frame spans
/// `-0.5..width-0.5`), positive inside.
fn frame_distance(u: f64, v: f64, w: u32, h: u32) -> f64 {
    let (w, h) = (f64::from(w), f64::from(h));
    (u + 0.5).min(w - 0.5 - u).min(v + 0.5).min(h - 0.5 - v)
}

impl Fan {
    /// Edge angles in radians.
    fn angles_rad(&self) -> (f64, f64) {
        (
            self.angle_range_deg.0.to_radians(),
            self.angle_range_deg.1.to_radians(),
        )
    }

    /// Signed distance of `(u, v)` from the annular sector's boundary (the frame aside), pixels:
    /// positive inside, negative outside (exact on both sides).
    pub fn distance_inside_px(&self, u: f64, v: f64) -> f64 {
        let (du, dv) = (u - self.apex_px.0, v - self.apex_px.1);
        let r = du.hypot(dv);
        let th = du.atan2(dv);
        let (tl, tr) = self.angles_rad();
        let (r0, r1) = (self.inner_radius_px, self.outer_radius_px);
        let edge = |t: f64| segment_distance((du, dv), (t.sin(), t.cos()), r0, r1);
        let in_angle = th >= tl && th <= tr;
        if in_angle && r >= r0 && r <= r1 {
            (r - r0).min(r1 - r).min(edge(tl)).min(edge(tr))
        } else if in_angle {
            -(r0 - r).max(r - r1)
        } else {
            -edge(tl).min(edge(tr))
        }
    }

    /// Unit vector radially away from the apex at `(u, v)` (`(0, 1)` at the apex).
    pub fn beam_direction(&self, u: f64, v: f64) -> (f64, f64) {
        let (du, dv) = (u - self.apex_px.0, v - self.apex_px.1);
        let n = du.hypot(dv);
        if n > 1e-9 {
            (du / n, dv / n)
        } else {
            (0.0, 1.0)
        }
    }
}

/// Distance of `p` from the segment of the ray along the unit `d` from the origin between
/// radii `r0` and `r1`.
fn segment_distance(p: (f64, f64), d: (f64, f64), r0: f64, r1: f64) -> f64 {
    let t = (p.0 * d.0 + p.1 * d.1).clamp(r0, r1.max(r0));
    (p.0 - t * d.0).hypot(p.1 - t * d.1)
}

impl Rect {
    /// Signed distance of `(u, v)` from the rectangle's boundary (half a pixel beyond its first
    /// and last pixel centres), pixels: positive inside, negative outside.
    pub fn distance_inside_px(&self, u: f64, v: f64) -> f64 {
        let dx = (u - (self.x0 - 0.5)).min(self.x1 + 0.5 - u);
        let dy = (v - (self.y0 - 0.5)).min(self.y1 + 0.5 - v);
        if dx >= 0.0 && dy >= 0.0 {
            dx.min(dy)
        } else {
            -(dx.min(0.0)).hypot(dy.min(0.0))
        }
    }
}

/// Per-pixel statistics of a plane's frames for [`RegionAccumulator::estimate`]: frames are
/// added one at a time (they need not be kept).
#[derive(Debug, Clone)]
pub struct RegionAccumulator {
    width: u32,
    height: u32,
    max: Vec<u8>,
    min: Vec<u8>,
    frames: usize,
}

impl RegionAccumulator {
    /// An accumulator for frames of `width x height` pixels.
    pub fn new(width: u32, height: u32) -> Self {
        let n = width as usize * height as usize;
        RegionAccumulator {
            width,
            height,
            max: vec![0; n],
            min: vec![u8::MAX; n],
            frames: 0,
        }
    }

    /// Adds a frame; a frame of another size is not added (`false`).
    pub fn add(&mut self, frame: &GrayImage) -> bool {
        if frame.dimensions() != (self.width, self.height) {
            return false;
        }
        for ((mx, mn), &p) in self.max.iter_mut().zip(self.min.iter_mut()).zip(frame.as_raw()) {
            *mx = (*mx).max(p);
            *mn = (*mn).min(p);
        }
        self.frames += 1;
        true
    }

    /// Adds the frames of `other` (of the same size; else nothing is added, `false`).
    pub fn merge(&mut self, other: &RegionAccumulator) -> bool {
        if (other.width, other.height) != (self.width, self.height) {
            return false;
        }
        for (a, b) in self.max.iter_mut().zip(&other.max) {
            *a = (*a).max(*b);
        }
        for (a, b) in self.min.iter_mut().zip(&other.min) {
            *a = (*a).min(*b);
        }
        self.frames += other.frames;
        true
    }

    /// Frame size `(width, height)`, pixels.
    pub fn size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    /// Frames added so far.
    pub fn frames(&self) -> usize {
        self.frames
    }

    /// The imaging region of the frames added (the whole frame, with a note, when there are none
    /// or nothing but background).
    pub fn estimate(&self, opts: &RegionOptions) -> ImagingRegion {
        let (w, h) = (self.width, self.height);
        if self.frames == 0 || w == 0 || h == 0 {
            return ImagingRegion::full(w, h, self.frames, "no frames");
        }
        let stats = mask::FrameStats {
            w: w as usize,
            h: h as usize,
            max: &self.max,
            min: &self.min,
            frames: self.frames,
        };
        let Some(bg) = mask::background_level(&stats, opts) else {
            return ImagingRegion::full(w, h, self.frames, "no constant margin");
        };
        let data = mask::data_mask(&stats, bg, opts);
        let count = data.count();
        if count == 0 {
            let mut r = ImagingRegion::full(w, h, self.frames, "no echo data: nothing above the background");
            r.fit.background_level = Some(bg);
            return r;
        }
        let fit::Fitted {
            shape,
            viewport,
            mut fit,
        } = fit::fit_shape(&data, opts);
        fit.background_level = Some(bg);
        fit.data_fraction = count as f64 / (w as f64 * h as f64);
        ImagingRegion {
            width_px: w,
            height_px: h,
            frames: self.frames,
            shape,
            viewport,
            fit,
        }
    }
}

/// The imaging region of `frames` (all of one plane; frames of another size than the first are
/// left out): see the [module documentation](self).
pub fn estimate_imaging_region(frames: &[&GrayImage], opts: &RegionOptions) -> ImagingRegion {
    let Some(first) = frames.first() else {
        return ImagingRegion::full(0, 0, 0, "no frames");
    };
    let mut acc = RegionAccumulator::new(first.width(), first.height());
    for f in frames {
        acc.add(f);
    }
    acc.estimate(opts)
}
