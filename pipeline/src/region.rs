//! The imaging region of each plane, estimated once over a sample of the plane's frames (see
//! [`truscal_detect::imaging_region`]), put into the detector options (the T fan's apex where
//! none is given) and reported.

use std::path::Path;
use std::time::Instant;

use image::GrayImage;
use rayon::prelude::*;
use serde::Serialize;
use truscal_detect::imaging_region::{ImagingRegion, RegionAccumulator, RegionOptions, RegionShape};
use truscal_geometry::Plane;

use crate::associate::Candidate;
use crate::detection::{DetectJob, DetectOptions};
use crate::error::Warning;
use crate::frame_io::{load_frame_with, FrameBuffers};
use crate::mha::{MhaError, SequenceReader};

/// Options of the region estimate in the pipeline.
#[derive(Debug, Clone, PartialEq)]
pub struct RegionEstimateOptions {
    /// Estimate the regions at all (default true).
    pub enabled: bool,
    /// Frames per plane the estimate reads at most, evenly spread over the plane's frames
    /// (default 32; a sequence file is read whole, every frame counted).
    pub max_frames: usize,
    /// A given T apex (`session.toml`'s `apex_px`, `--apex`) farther than this from the
    /// estimated fan apex gives a warning, pixels (default 3).
    pub apex_warn_px: f64,
    /// The estimator's own options.
    pub region: RegionOptions,
}

impl Default for RegionEstimateOptions {
    fn default() -> Self {
        RegionEstimateOptions {
            enabled: true,
            max_frames: 32,
            apex_warn_px: 3.0,
            region: RegionOptions::default(),
        }
    }
}

/// How an imaging region masks a frame's candidates (S tips, T spots) before the association.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RegionMaskOptions {
    /// Candidates closer than this to the region's edge (or outside it) are removed, pixels
    /// (default 3: about the half-width of the echo's point spread, so that an echo cut by the
    /// edge, such as a screen or fan corner, goes, while a needle in the image keeps its point).
    pub margin_px: f64,
}

impl Default for RegionMaskOptions {
    fn default() -> Self {
        RegionMaskOptions { margin_px: 3.0 }
    }
}

/// Removes from `cands` those outside `region` or within `opts.margin_px` of its edge (the
/// frame's border counting as an edge where it cuts the region) and returns how many; nothing is
/// removed without a region or where the region is the whole frame (no margin was seen).
pub fn mask_candidates(
    cands: &mut Vec<Candidate>,
    region: Option<&ImagingRegion>,
    opts: &RegionMaskOptions,
) -> usize {
    let Some(r) = region.filter(|r| !matches!(r.shape, RegionShape::Full)) else {
        return 0;
    };
    let before = cands.len();
    // (a NaN distance, from a non-finite point, is not kept)
    cands.retain(|c| r.distance_inside_px(c.uv.0, c.uv.1) >= opts.margin_px);
    before - cands.len()
}

/// Runs `detect` on the rectangle of `img` that a rectangular imaging region (a linear array's
/// image inside a screen capture's margins) covers, given the rectangle's corner in `img`
/// (pixels), and returns its candidates in `img`'s pixels; on the whole frame (corner
/// `(0, 0)`) where the region is not a rectangle (a fan, the whole frame, none). The detector
/// then sees the image as the scanner made it: the region's edges are the image's borders (a
/// needle entering from the side enters from the border) and the margin's black is not read as
/// the background past a tip.
pub(crate) fn detect_in_rect(
    img: &GrayImage,
    region: Option<&ImagingRegion>,
    detect: impl FnOnce(&GrayImage, (f64, f64)) -> Vec<Candidate>,
) -> Vec<Candidate> {
    let Some((x, y, w, h)) = region.and_then(|r| rect_crop(r, img.width(), img.height())) else {
        return detect(img, (0.0, 0.0));
    };
    let view = image::imageops::crop_imm(img, x, y, w, h).to_image();
    let mut cands = detect(&view, (f64::from(x), f64::from(y)));
    for c in &mut cands {
        c.uv = (c.uv.0 + f64::from(x), c.uv.1 + f64::from(y));
    }
    cands
}

/// The pixels `(x, y, width, height)` of a rectangular region inside a `width x height` frame,
/// `None` where the region is not a rectangle or covers the whole frame.
fn rect_crop(region: &ImagingRegion, width: u32, height: u32) -> Option<(u32, u32, u32, u32)> {
    let RegionShape::Rect(r) = region.shape else {
        return None;
    };
    if region.width_px != width || region.height_px != height {
        return None;
    }
    let lo = |a: f64| a.ceil().max(0.0) as u32;
    let (x0, y0) = (lo(r.x0), lo(r.y0));
    let x1 = (r.x1.floor().max(0.0) as u32).min(width.saturating_sub(1));
    let y1 = (r.y1.floor().max(0.0) as u32).min(height.saturating_sub(1));
    let (w, h) = ((x1 + 1).saturating_sub(x0), (y1 + 1).saturating_sub(y0));
    // (a region too small to detect in, or the whole frame: the frame as it is)
    let whole = w == width && h == height;
    (w >= MIN_CROP_PX && h >= MIN_CROP_PX && !whole).then_some((x0, y0, w, h))
}

/// The smallest rectangle detected in on its own, pixels a side.
const MIN_CROP_PX: u32 = 16;

/// Where the T detector's fan apex comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum ApexSource {
    /// Given (`session.toml`'s `apex_px` or `--apex`).
    Given,
    /// The estimated fan's apex.
    Estimated,
    /// None: the beams are taken as running along `+v`.
    None,
}

/// The imaging region estimated for each plane.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct PlaneRegions {
    /// The S plane's, if it has frames.
    #[serde(rename = "S")]
    pub s: Option<ImagingRegion>,
    /// The T plane's, if it has frames.
    #[serde(rename = "T")]
    pub t: Option<ImagingRegion>,
}

impl PlaneRegions {
    /// The region of `plane`.
    pub fn get(&self, plane: Plane) -> Option<&ImagingRegion> {
        match plane {
            Plane::S => self.s.as_ref(),
            Plane::T => self.t.as_ref(),
        }
    }

    fn set(&mut self, plane: Plane, r: ImagingRegion) {
        match plane {
            Plane::S => self.s = Some(r),
            Plane::T => self.t = Some(r),
        }
    }

    /// Whether no plane has a region.
    pub fn is_empty(&self) -> bool {
        self.s.is_none() && self.t.is_none()
    }
}

/// The regions as estimated and how they were used: the content of `region.json` and of
/// `calibration.json`'s `imaging_region`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RegionReport {
    /// Each plane's region.
    #[serde(flatten)]
    pub regions: PlaneRegions,
    /// The T detector's fan apex `(u, v)`, pixels.
    pub t_apex_px: Option<(f64, f64)>,
    /// Where that apex comes from.
    pub t_apex_source: ApexSource,
    /// Time the estimate took (frames read and the fits), seconds (not written: outputs stay
    /// byte-identical from run to run).
    #[serde(skip)]
    pub seconds: f64,
}

impl RegionReport {
    /// One line per plane, e.g. `T fan: apex (320.1, -79.8) px, radii 83-560 px, edges
    /// -64.9/65.1 deg, estimated from 60 frames` or `S: image region x 186-631, y 12-600,
    /// estimated from 21 frames`, with the apex used by the T detector.
    pub fn lines(&self) -> Vec<String> {
        let mut out = Vec::new();
        for plane in Plane::ALL {
            let Some(r) = self.regions.get(plane) else {
                continue;
            };
            let sep = if r.fan().is_some() { " " } else { ": " };
            let frames = if r.frames == 1 { "frame" } else { "frames" };
            let mut line = format!("{plane}{sep}{r}, estimated from {} {frames}", r.frames);
            if plane == Plane::T {
                line += &match (self.t_apex_source, self.t_apex_px) {
                    (ApexSource::Estimated, _) => "; its apex used for the T detector".to_string(),
                    (ApexSource::Given, Some((u, v))) => {
                        format!("; the T detector uses the given apex ({u:.1}, {v:.1}) px")
                    }
                    _ => "; the T detector takes the beams along +v".to_string(),
                };
            }
            out.push(line);
        }
        out
    }

    /// `calibration.json`'s `options.detect.imaging_region`: per plane its one-line description
    /// (see [`ImagingRegion`]'s `Display`) with the frames it was estimated from, or null.
    pub fn summary_json(&self) -> serde_json::Value {
        let line = |p: Plane| {
            self.regions
                .get(p)
                .map(|r| format!("{r}, estimated from {} frames", r.frames))
        };
        serde_json::json!({ "S": line(Plane::S), "T": line(Plane::T) })
    }
}

/// Each plane's region over an evenly spread sample of at most `max_frames` of that plane's
/// `jobs` (frames read in parallel; unreadable ones and those of another size than the plane's
/// first readable frame are left out, as detection leaves them out).
pub fn estimate_job_regions(jobs: &[DetectJob], opts: &RegionEstimateOptions) -> PlaneRegions {
    let mut regions = PlaneRegions::default();
    for plane in Plane::ALL {
        let of_plane: Vec<&DetectJob> = jobs.iter().filter(|j| j.plane == plane).collect();
        if of_plane.is_empty() {
            continue;
        }
        let n = of_plane.len().min(opts.max_frames.max(1));
        let sample: Vec<&DetectJob> = (0..n).map(|k| of_plane[k * of_plane.len() / n]).collect();
        let parts: Vec<RegionAccumulator> = sample
            .par_iter()
            .with_max_len(1)
            .fold(
                || (FrameBuffers::default(), None::<RegionAccumulator>),
                |(mut bufs, mut acc), job| {
                    if let Ok(img) = load_frame_with(&job.path, &mut bufs) {
                        let a = acc.get_or_insert_with(|| RegionAccumulator::new(img.width(), img.height()));
                        a.add(&img);
                        bufs.recycle(img);
                    }
                    (bufs, acc)
                },
            )
            .filter_map(|(_, acc)| acc)
            .collect();
        // the plane's size: that of its first readable frame (in job order)
        let size = sample.iter().find_map(|j| image::image_dimensions(&j.path).ok());
        let Some((w, h)) = size else { continue };
        let mut acc = RegionAccumulator::new(w, h);
        for p in &parts {
            acc.merge(p);
        }
        regions.set(plane, acc.estimate(&opts.region));
    }
    regions
}

/// The region of a PLUS sequence's frames (all of them, read once; PLUS's MF orientation).
/// Frames after a break in the pixel data are left out.
pub fn estimate_sequence_region(
    path: &Path,
    opts: &RegionEstimateOptions,
) -> Result<ImagingRegion, MhaError> {
    let reader = SequenceReader::open(path)?;
    let mut acc: Option<RegionAccumulator> = None;
    for frame in reader {
        let Ok(img) = frame else { break };
        acc.get_or_insert_with(|| RegionAccumulator::new(img.width(), img.height()))
            .add(&img);
    }
    Ok(match acc {
        Some(a) => a.estimate(&opts.region),
        None => ImagingRegion::full(0, 0, 0, "no frames"),
    })
}

/// Puts `regions` into `opts` (`opts.regions`, for the detectors) and, where no T apex is given
/// (`opts.t.apex_px` is `None`), the T fan's estimated apex as `opts.t.apex_px`, exactly as a
/// given one; a given apex farther than `apex_warn_px` from the estimate gives a warning about
/// `source` (the file the apex comes from). Returns the report of what was used.
pub fn apply_regions(
    opts: &mut DetectOptions,
    regions: PlaneRegions,
    source: &Path,
    est: &RegionEstimateOptions,
    seconds: f64,
    warnings: &mut Vec<Warning>,
) -> RegionReport {
    let fan_apex = regions.t.as_ref().and_then(|r| r.fan()).map(|f| f.apex_px);
    let source_kind = match (opts.t.apex_px, fan_apex) {
        (Some(given), Some(est_apex)) => {
            let d = (given.0 - est_apex.0).hypot(given.1 - est_apex.1);
            if d > est.apex_warn_px {
                warnings.push(Warning::new(
                    source,
                    None,
                    format!(
                        "the given T apex ({:.1}, {:.1}) px is {d:.1} px from the fan apex estimated from the frames ({:.1}, {:.1}) px: the given one is used",
                        given.0, given.1, est_apex.0, est_apex.1
                    ),
                ));
            }
            ApexSource::Given
        }
        (Some(_), None) => ApexSource::Given,
        (None, Some(a)) => {
            opts.t.apex_px = Some(a);
            ApexSource::Estimated
        }
        (None, None) => ApexSource::None,
    };
    opts.regions = regions.clone();
    RegionReport {
        regions,
        t_apex_px: opts.t.apex_px,
        t_apex_source: source_kind,
        seconds,
    }
}

/// [`estimate_job_regions`] then [`apply_regions`], timed; `None` (and `opts` untouched) when
/// the estimate is turned off or there are no jobs.
pub fn prepare_regions(
    jobs: &[DetectJob],
    opts: &mut DetectOptions,
    source: &Path,
    est: &RegionEstimateOptions,
    warnings: &mut Vec<Warning>,
) -> Option<RegionReport> {
    if !est.enabled || jobs.is_empty() {
        return None;
    }
    let t0 = Instant::now();
    let regions = estimate_job_regions(jobs, est);
    let seconds = t0.elapsed().as_secs_f64();
    Some(apply_regions(opts, regions, source, est, seconds, warnings))
}

/// [`estimate_sequence_region`] of the PLUS sequence at `path` (frames of `plane`), then
/// [`apply_regions`], timed; `None` (and `opts` untouched) when the estimate is turned off or
/// the sequence cannot be read (detection then says why).
pub fn prepare_sequence_region(
    path: &Path,
    plane: Plane,
    opts: &mut DetectOptions,
    est: &RegionEstimateOptions,
    warnings: &mut Vec<Warning>,
) -> Option<RegionReport> {
    if !est.enabled {
        return None;
    }
    let t0 = Instant::now();
    let region = estimate_sequence_region(path, est).ok()?;
    let mut regions = PlaneRegions::default();
    regions.set(plane, region);
    let seconds = t0.elapsed().as_secs_f64();
    Some(apply_regions(opts, regions, path, est, seconds, warnings))
}

#[cfg(test)]
mod tests {
    use super::*;
    use truscal_detect::imaging_region::{Fan, RegionFit, RegionShape};

    fn fan_region(apex: (f64, f64)) -> ImagingRegion {
        ImagingRegion {
            width_px: 640,
            height_px: 480,
            frames: 32,
            shape: RegionShape::Fan(Fan {
                apex_px: apex,
                inner_radius_px: 83.4,
                outer_radius_px: 644.6,
                angle_range_deg: (-65.05, 65.04),
            }),
            viewport: None,
            fit: RegionFit::default(),
        }
    }

    fn regions(apex: (f64, f64)) -> PlaneRegions {
        PlaneRegions {
            s: Some(ImagingRegion::full(800, 600, 32, "no constant margin")),
            t: Some(fan_region(apex)),
        }
    }

    #[test]
    fn a_rectangle_is_detected_in_alone_and_its_candidates_come_back_in_frame_pixels() {
        use truscal_detect::imaging_region::Rect;
        let img = GrayImage::new(800, 600);
        let rect = ImagingRegion {
            shape: RegionShape::Rect(Rect {
                x0: 154.6,
                y0: 74.0,
                x1: 954.0,
                y1: 673.2,
            }),
            ..ImagingRegion::full(800, 600, 32, "")
        };
        // (the frame cuts the rectangle at its right and bottom edges)
        let mut seen = None;
        let got = detect_in_rect(&img, Some(&rect), |view, corner| {
            seen = Some((view.dimensions(), corner));
            vec![Candidate::at((10.0, 20.5), 0.9, 4.0)]
        });
        assert_eq!(seen, Some(((645, 526), (155.0, 74.0))));
        assert_eq!(got[0].uv, (165.0, 94.5));
        // a fan, the whole frame or no region: the frame as it is
        for region in [
            Some(fan_region((320.0, -80.0))),
            Some(ImagingRegion::full(800, 600, 1, "")),
            None,
        ] {
            let got = detect_in_rect(&img, region.as_ref(), |view, corner| {
                assert_eq!((view.dimensions(), corner), ((800, 600), (0.0, 0.0)));
                vec![Candidate::at((10.0, 20.5), 0.9, 4.0)]
            });
            assert_eq!(got[0].uv, (10.0, 20.5));
        }
    }

    #[test]
    fn the_fan_apex_is_used_only_where_none_is_given_and_a_distant_one_is_warned_about() {
        let est = RegionEstimateOptions::default();
        let src = Path::new("s/session.toml");
        // none given: the estimate is the apex
        let mut opts = DetectOptions::default();
        let mut w = Vec::new();
        let r = apply_regions(&mut opts, regions((320.2, -79.9)), src, &est, 0.1, &mut w);
        assert_eq!(opts.t.apex_px, Some((320.2, -79.9)));
        assert_eq!(r.t_apex_source, ApexSource::Estimated);
        assert!(w.is_empty());
        assert_eq!(opts.regions, r.regions);
        // given and close: kept, no warning
        let mut opts = DetectOptions::default();
        opts.t.apex_px = Some((320.0, -80.0));
        let r = apply_regions(&mut opts, regions((321.0, -81.0)), src, &est, 0.1, &mut w);
        assert_eq!(
            (opts.t.apex_px, r.t_apex_source),
            (Some((320.0, -80.0)), ApexSource::Given)
        );
        assert!(w.is_empty());
        // given and 5 px off: kept, one warning naming the file
        let r = apply_regions(&mut opts, regions((325.0, -80.0)), src, &est, 0.1, &mut w);
        assert_eq!(r.t_apex_px, Some((320.0, -80.0)));
        assert_eq!(w.len(), 1);
        assert!(
            w[0].to_string().starts_with("s/session.toml") && w[0].message.contains("5.0 px"),
            "{}",
            w[0]
        );
        // not a fan: the beams stay vertical
        let mut opts = DetectOptions::default();
        let mut flat = regions((0.0, 0.0));
        flat.t = Some(ImagingRegion::full(640, 480, 3, "no constant margin"));
        let r = apply_regions(&mut opts, flat, src, &est, 0.1, &mut w);
        assert_eq!((opts.t.apex_px, r.t_apex_source), (None, ApexSource::None));
    }

    #[test]
    fn report_lines_say_what_each_plane_is_and_which_apex_is_used() {
        let mut opts = DetectOptions::default();
        let r = apply_regions(
            &mut opts,
            regions((320.04, -79.96)),
            Path::new("x"),
            &RegionEstimateOptions::default(),
            0.1,
            &mut Vec::new(),
        );
        assert_eq!(
            r.lines(),
            [
                "S: whole frame (no constant margin), estimated from 32 frames",
                "T fan: apex (320.0, -80.0) px, radii 83-645 px, edges -65.0/65.0 deg, estimated from 32 frames; its apex used for the T detector",
            ]
        );
        let json = serde_json::to_value(&r).expect("json");
        assert_eq!(json["T"]["shape"]["kind"], "fan");
        assert_eq!(json["S"]["shape"]["kind"], "full");
        assert_eq!(json["t_apex_source"], "estimated");
    }
}
