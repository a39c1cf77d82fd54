//! `truscal import video` (feature `opencv`): a frame-grabber video of the scanner's screen and
//! the robot's CSV pose log ([`super::pose_log`]) to a session folder.
//!
//! The video is read with OpenCV's `videoio`, twice, one frame at a time: the first pass notes
//! each frame's time in the container (`CAP_PROP_POS_MSEC`) and how much it changed from the one
//! before; the second writes the frames kept. Each plane is the `roi_px` crop of the screen
//! (`[planes.S]`, `[planes.T]`; a plane without one is not in the video); a region that is all
//! black shows no frame of its plane at that time. Colour frames are converted to luma. The video's clock starts at 0: the pose-clock time of its first frame is
//! `[clock] image_offset_s`, or, by default, estimated from the image change against the log's
//! still windows ([`super::clock`]). The stationary windows are those of the log.

use std::collections::BTreeMap;
use std::path::Path;

use image::{DynamicImage, GrayImage, RgbImage};
use opencv::core::Mat;
use opencv::prelude::*;
use opencv::videoio;
use truscal_geometry::Plane;

use super::clock::offset_by_motion;
use super::error::ImportError;
use super::map::ImportMap;
use super::pose_log::read_pose_log;
use super::recording::{FrameId, FrameStamp};
use super::report::{ClockReport, SourceInfo, StreamUse};
use super::stationary::still_windows;
use super::write::FrameImage;
use super::{finish_import, load_stage_csv, ImportOptions, ImportSummary, Provenance};

/// Grid step of the change signal, pixels.
const CHANGE_STEP_PX: usize = 4;

fn cv_err(path: &Path, e: opencv::Error) -> ImportError {
    ImportError::content(path, format!("OpenCV: {e}"))
}

fn open(path: &Path) -> Result<videoio::VideoCapture, ImportError> {
    let name = path
        .to_str()
        .ok_or_else(|| ImportError::content(path, "the path is not UTF-8"))?;
    if !path.is_file() {
        return Err(ImportError::io(
            path,
            "read",
            std::io::Error::from(std::io::ErrorKind::NotFound),
        ));
    }
    let cap = videoio::VideoCapture::from_file(name, videoio::CAP_ANY).map_err(|e| cv_err(path, e))?;
    if !cap.is_opened().map_err(|e| cv_err(path, e))? {
        return Err(ImportError::content(
            path,
            "OpenCV cannot open this video (not a video, or no decoder for its codec)",
        ));
    }
    Ok(cap)
}

/// A decoded frame as 8-bit gray (3-channel BGR converted to luma).
fn gray(path: &Path, m: &Mat) -> Result<GrayImage, ImportError> {
    let (w, h) = (m.cols() as u32, m.rows() as u32);
    let ch = m.channels();
    let bytes = m.data_bytes().map_err(|e| cv_err(path, e))?;
    let bad = || {
        ImportError::content(
            path,
            format!("a {w} x {h} frame with {ch} channels of {} bytes", bytes.len()),
        )
    };
    match ch {
        1 => GrayImage::from_raw(w, h, bytes.to_vec()).ok_or_else(bad),
        3 | 4 => {
            let rgb: Vec<u8> = bytes
                .chunks_exact(ch as usize)
                .flat_map(|p| [p[2], p[1], p[0]])
                .collect();
            let img = RgbImage::from_raw(w, h, rgb).ok_or_else(bad)?;
            Ok(DynamicImage::ImageRgb8(img).to_luma8())
        }
        _ => Err(bad()),
    }
}

fn change(prev: Option<&GrayImage>, cur: &GrayImage) -> f64 {
    let Some(prev) = prev.filter(|p| p.dimensions() == cur.dimensions()) else {
        return 0.0;
    };
    let (w, h) = cur.dimensions();
    let (mut s, mut n) = (0.0, 0usize);
    for y in (0..h).step_by(CHANGE_STEP_PX) {
        for x in (0..w).step_by(CHANGE_STEP_PX) {
            s += (f64::from(cur.get_pixel(x, y)[0]) - f64::from(prev.get_pixel(x, y)[0])).abs();
            n += 1;
        }
    }
    s / n.max(1) as f64
}

/// Whether the plane's region of a frame is black (the scanner shows nothing there: no frame of
/// that plane at that time). A region outside the frame is not blank (the crop reports it).
fn blank(g: &GrayImage, roi: Option<[u32; 4]>) -> bool {
    let Some([x0, y0, w, h]) = roi else { return true };
    let (fw, fh) = g.dimensions();
    if x0.saturating_add(w) > fw || y0.saturating_add(h) > fh {
        return false;
    }
    (y0..y0 + h).all(|y| {
        let row = &g.as_raw()[(y * fw + x0) as usize..(y * fw + x0 + w) as usize];
        row.iter().all(|&p| p == 0)
    })
}

/// Imports `video` with the pose log `poses` into the session folder of `opts`.
pub fn import_video(video: &Path, poses: &Path, opts: &ImportOptions) -> Result<ImportSummary, ImportError> {
    let map = ImportMap::load(opts.map.as_deref())?;
    let planes: Vec<Plane> = [Plane::S, Plane::T]
        .into_iter()
        .filter(|p| map.plane(*p).roi_px.is_some())
        .collect();
    if planes.is_empty() {
        return Err(ImportError::Map {
            path: opts.map.clone().unwrap_or_else(|| "MAP.toml".into()),
            line: None,
            message: "a video needs the screen region of each plane it shows: give planes.S.roi_px and/or planes.T.roi_px"
                .into(),
        });
    }
    let mut rec = read_pose_log(poses)?;
    if map.stages.csv.is_some() || map.stages.all.is_some() {
        rec.stages = load_stage_csv(&map, &rec)?;
    }
    if rec.left.is_empty() || rec.right.is_empty() {
        return Err(ImportError::content(
            poses,
            "the pose log has no rows with both flanges' poses",
        ));
    }
    // pass 1: frame times and change
    let mut cap = open(video)?;
    let mut m = Mat::default();
    let (mut times, mut changes) = (Vec::new(), Vec::new());
    let mut shown: Vec<Vec<Plane>> = Vec::new();
    let mut prev: Option<GrayImage> = None;
    while cap.read(&mut m).map_err(|e| cv_err(video, e))? {
        if m.empty() {
            break;
        }
        let t = cap
            .get(videoio::CAP_PROP_POS_MSEC)
            .map_err(|e| cv_err(video, e))?
            * 1e-3;
        let g = gray(video, &m)?;
        shown.push(
            planes
                .iter()
                .copied()
                .filter(|p| !blank(&g, map.plane(*p).roi_px))
                .collect(),
        );
        changes.push(change(prev.as_ref(), &g));
        times.push(t);
        prev = Some(g);
    }
    if times.is_empty() {
        return Err(ImportError::content(
            video,
            "the video has no frames OpenCV can decode",
        ));
    }
    let (windows, _) = still_windows(&rec, &map.stationary);
    let log_span = (rec.left[0].t_s, rec.left[rec.left.len() - 1].t_s);
    let video_span = (times[0], times[times.len() - 1]);
    let estimate = offset_by_motion(
        &times,
        &changes,
        &windows,
        (log_span.0 - video_span.1, log_span.1 - video_span.0),
    );
    let (method, applied) = match (map.clock.image_offset_s, estimate) {
        (Some(x), _) => ("given in MAP.toml ([clock] image_offset_s)".to_string(), x),
        (None, Some((d, score))) => (
            format!("estimated from the image change against the log's still windows (correlation {score:.3})"),
            d,
        ),
        (None, None) => {
            return Err(ImportError::content(
                video,
                format!(
                    "cannot place the video on the log's clock ({} still windows in the log, {} frames): give [clock] \
                     image_offset_s = the log time of the video's first frame",
                    windows.len(),
                    times.len()
                ),
            ))
        }
    };
    for (k, t) in times.iter().enumerate() {
        for p in &shown[k] {
            rec.frames.push(FrameStamp {
                plane: *p,
                t_s: t + applied,
                id: FrameId(k as u64 * 2 + u64::from(*p == Plane::T)),
            });
        }
    }
    rec.sort();
    let streams = vec![
        StreamUse {
            name: video.display().to_string(),
            message_type: "video (OpenCV videoio)".into(),
            role: format!(
                "{} images (roi_px crops)",
                planes.iter().map(|p| p.as_str()).collect::<Vec<_>>().join("+")
            ),
            messages: times.len(),
        },
        StreamUse {
            name: poses.display().to_string(),
            message_type: "CSV pose log (mm, quaternions)".into(),
            role: "flange poses, motors, stages".into(),
            messages: rec.left.len(),
        },
    ];
    let provenance = Provenance {
        source: SourceInfo::of("video", &[video, poses]),
        streams,
        clock: ClockReport::new(method, estimate.map(|e| e.0), applied),
        frame_ids: BTreeMap::new(),
    };
    finish_import(video, &map, opts, &rec, provenance, |w| {
        let mut cap = open(video)?;
        let mut m = Mat::default();
        let mut k = 0u64;
        while cap.read(&mut m).map_err(|e| cv_err(video, e))? && !m.empty() {
            let ids: Vec<FrameId> = planes
                .iter()
                .map(|p| FrameId(k * 2 + u64::from(*p == Plane::T)))
                .filter(|id| w.wants(*id))
                .collect();
            if !ids.is_empty() {
                let g = FrameImage::Gray8(gray(video, &m)?);
                for id in ids {
                    w.put(id, &g)
                        .map_err(|e| ImportError::content(video, format!("frame {k}: {e}")))?;
                }
            }
            k += 1;
        }
        Ok(())
    })
}
