//! Frame thumbnails: a crop around the detected pixel, rescaled, with a cross at the
//! detection, PNG-encoded for a `data:` URI. Worst residuals first.

use std::path::PathBuf;

use image::imageops::{self, FilterType};
use image::{GrayImage, ImageEncoder, Rgb, RgbImage};
use truscal_geometry::Plane;

use super::html::base64;
use crate::run::RunOutput;
use crate::session::load_frame;

/// Side of the square crop around the detection, in source pixels (smaller images: the
/// whole of the shorter side).
pub const CROP_PX: u32 = 96;

/// A frame worth showing: where it is, what was seen and how far off it was.
#[derive(Debug, Clone)]
pub struct Candidate {
    /// `"validation error"` or `"stage residual"`.
    pub kind: &'static str,
    /// Stage folder (`probe-init/S` for the probe-init S plane).
    pub stage: String,
    /// Frame id.
    pub frame: i64,
    /// Plane of the image.
    pub plane: Plane,
    /// The image file.
    pub path: PathBuf,
    /// The pixel where the needle was seen.
    pub uv: (f64, f64),
    /// The validation error or stage residual, mm.
    pub error_mm: f64,
    /// Whether the stage's solver kept the state (always true for validation).
    pub inlier: bool,
}

/// Every validation frame and every imaged stage observation with a finite error, worst first
/// (ties by stage, frame, plane).
pub fn candidates(out: &RunOutput) -> Vec<Candidate> {
    let mut c = Vec::new();
    for v in &out.run.validation {
        let Some(stage) = out.session.stage(&v.stage) else {
            continue;
        };
        for p in &v.points {
            let Some(rel) = stage.row(p.frame).and_then(|r| r.image(p.plane)) else {
                continue;
            };
            let Some(uv) = out.tracks.at_frame(&v.stage, p.frame, p.plane).find_map(|t| t.uv) else {
                continue;
            };
            c.push(Candidate {
                kind: "validation error",
                stage: v.stage.clone(),
                frame: p.frame,
                plane: p.plane,
                path: stage.image_path(rel),
                uv,
                error_mm: p.error_mm,
                inlier: true,
            });
        }
    }
    for s in &out.run.stages {
        // probe-init results are named `probe-init/S`: the folder is the part before the plane.
        let folder = s.name.split('/').next().unwrap_or(&s.name);
        let Some(stage) = out.session.stage(&s.name).or_else(|| out.session.stage(folder)) else {
            continue;
        };
        for o in &s.observations {
            let (Some(plane), Some(rel), Some(used)) = (o.plane, o.image.as_ref(), o.uv) else {
                continue;
            };
            // the detection as found (as for validation points); the stage may have used it
            // corrected for the elevation beam
            let uv = out
                .tracks
                .at_frame(folder, o.frame, plane)
                .find_map(|t| t.uv)
                .unwrap_or(used);
            c.push(Candidate {
                kind: "stage residual",
                stage: s.name.clone(),
                frame: o.frame,
                plane,
                path: stage.image_path(rel),
                uv,
                error_mm: o.residual_mm,
                inlier: o.inlier,
            });
        }
    }
    c.retain(|x| x.error_mm.is_finite() && x.uv.0.is_finite() && x.uv.1.is_finite());
    c.sort_by(|a, b| {
        b.error_mm
            .total_cmp(&a.error_mm)
            .then_with(|| a.stage.cmp(&b.stage))
            .then_with(|| a.frame.cmp(&b.frame))
            .then_with(|| a.plane.cmp(&b.plane))
            .then_with(|| a.kind.cmp(b.kind))
    });
    c
}

/// A `side_px` x `side_px` RGB thumbnail of `img` around `uv`, with a red cross (open at the
/// centre so the detection stays visible) at `uv`.
pub fn thumbnail(img: &GrayImage, uv: (f64, f64), side_px: u32) -> RgbImage {
    let (w, h) = img.dimensions();
    let crop = CROP_PX.min(w).min(h).max(1);
    let start = |c: f64, len: u32| -> u32 {
        let c = if c.is_finite() { c.round() } else { 0.0 };
        let s = c - f64::from(crop / 2);
        s.clamp(0.0, f64::from(len.saturating_sub(crop))) as u32
    };
    let (x0, y0) = (start(uv.0, w), start(uv.1, h));
    let cropped = imageops::crop_imm(img, x0, y0, crop.min(w), crop.min(h)).to_image();
    let scaled = imageops::resize(&cropped, side_px, side_px, FilterType::Triangle);
    let mut rgb = RgbImage::from_fn(side_px, side_px, |x, y| {
        let g = scaled.get_pixel(x, y)[0];
        Rgb([g, g, g])
    });
    let scale = f64::from(side_px) / f64::from(crop);
    // Pixel centres at integers: source x maps to (x + 0.5) * scale - 0.5.
    let cx = (uv.0 - f64::from(x0) + 0.5) * scale - 0.5;
    let cy = (uv.1 - f64::from(y0) + 0.5) * scale - 0.5;
    let arm = f64::from(side_px) / 9.0;
    let gap = 3.0_f64.max(scale);
    let mut put = |x: f64, y: f64| {
        let (xi, yi) = (x.round(), y.round());
        if xi >= 0.0 && yi >= 0.0 && xi < f64::from(side_px) && yi < f64::from(side_px) {
            rgb.put_pixel(xi as u32, yi as u32, Rgb([255, 40, 40]));
        }
    };
    let steps = (arm - gap).max(1.0).ceil() as usize;
    for i in 0..=steps {
        let d = gap + (arm - gap) * i as f64 / steps as f64;
        for t in [-0.5, 0.5] {
            put(cx + d, cy + t);
            put(cx - d, cy + t);
            put(cx + t, cy + d);
            put(cx + t, cy - d);
        }
    }
    rgb
}

/// The PNG bytes of `img`.
pub fn png(img: &RgbImage) -> Result<Vec<u8>, String> {
    let mut bytes = Vec::new();
    image::codecs::png::PngEncoder::new(&mut bytes)
        .write_image(
            img.as_raw(),
            img.width(),
            img.height(),
            image::ExtendedColorType::Rgb8,
        )
        .map_err(|e| e.to_string())?;
    Ok(bytes)
}

/// A shown thumbnail: the candidate and its PNG as base64.
pub struct Thumb {
    /// The frame.
    pub candidate: Candidate,
    /// `data:` URI payload (base64 PNG).
    pub png_base64: String,
}

/// The outcome of making thumbnails: the ones made and notes on frames skipped.
pub struct Thumbs {
    /// Worst first.
    pub shown: Vec<Thumb>,
    /// One note per frame that could not be read or encoded.
    pub skipped: Vec<String>,
    /// Candidates not tried after too many failures.
    pub not_tried: usize,
}

/// Up to `count` thumbnails of `side_px` pixels, worst first; unreadable frames are skipped
/// with a note, and after `count + 8` failures no further frames are tried.
pub fn make(out: &RunOutput, count: usize, side_px: u32) -> Thumbs {
    let side_px = side_px.clamp(16, 1024);
    let mut res = Thumbs {
        shown: Vec::new(),
        skipped: Vec::new(),
        not_tried: 0,
    };
    if count == 0 {
        return res;
    }
    let all = candidates(out);
    let max_failures = count + 8;
    for (i, c) in all.iter().enumerate() {
        if res.shown.len() >= count {
            break;
        }
        if res.skipped.len() >= max_failures {
            res.not_tried = all.len() - i;
            break;
        }
        // The same image can be a candidate twice (a validation frame is not a stage frame,
        // but keep this robust): show each image once.
        if res
            .shown
            .iter()
            .any(|t| t.candidate.path == c.path && t.candidate.plane == c.plane)
        {
            continue;
        }
        let made = load_frame(&c.path)
            .map_err(|e| e.to_string())
            .and_then(|img| png(&thumbnail(&img, c.uv, side_px)));
        match made {
            Ok(bytes) => res.shown.push(Thumb {
                candidate: c.clone(),
                png_base64: base64(&bytes),
            }),
            Err(e) => res.skipped.push(format!(
                "{} frame {} ({}): not shown: {e}",
                c.stage, c.frame, c.plane
            )),
        }
    }
    res
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cross_is_drawn_at_the_detection_and_the_centre_is_kept() {
        let img = GrayImage::from_pixel(400, 300, image::Luma([50]));
        let t = thumbnail(&img, (200.0, 150.0), 160);
        assert_eq!(t.dimensions(), (160, 160));
        let red = |p: &Rgb<u8>| p[0] == 255 && p[1] == 40;
        let n_red = t.pixels().filter(|p| red(p)).count();
        assert!(n_red > 20, "{n_red} red pixels");
        // The centre (the detection) stays the image's grey.
        let scale = 160.0 / f64::from(CROP_PX);
        let c = ((200.0 - 152.0 + 0.5) * scale - 0.5_f64).round() as u32;
        assert!(!red(t.get_pixel(c, c)));
        // A detection near the border keeps the crop inside the image.
        let t = thumbnail(&img, (2.0, 298.0), 64);
        assert_eq!(t.dimensions(), (64, 64));
        assert!(t.pixels().any(red));
        // A tiny image is upscaled as a whole.
        let t = thumbnail(&GrayImage::new(10, 8), (5.0, 4.0), 80);
        assert_eq!(t.dimensions(), (80, 80));
    }

    #[test]
    fn png_round_trips() {
        let img = RgbImage::from_pixel(8, 8, Rgb([1, 2, 3]));
        let bytes = png(&img).expect("encodes");
        assert_eq!(&bytes[1..4], b"PNG");
        let back = image::load_from_memory(&bytes).expect("decodes").to_rgb8();
        assert_eq!(back, img);
    }
}
