//! Detection accuracy against labels: median / p95 / max error in pixels and millimetres per
//! plane, found rate, and false positives on frames labelled as needle-free.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Serialize;
use truscal_geometry::{PixelSpacing, Plane};

use crate::detection::{DetectJob, DetectOptions};
use crate::error::{PipelineError, Warning};
use crate::session::{ReadOptions, Session, SessionConfig};
use crate::tracks::{image_key, parse_labels, Tracks};

/// Frames with labels, ready for detection.
#[derive(Debug, Clone)]
pub struct LabelledSet {
    /// One detection job per labelled image and plane.
    pub jobs: Vec<DetectJob>,
    /// The label of each job (`None`: labelled as not visible).
    pub labels: Vec<Option<(f64, f64)>>,
    /// `session.toml` of the set (spacing, apex, needle diameter), default when absent.
    pub config: SessionConfig,
    /// Problems found while reading.
    pub warnings: Vec<Warning>,
    /// Whether the frames come from a session's stages (whose candidates are associated over
    /// each stage, see [`crate::associate`]); a folder of images has no order to go by.
    pub sweeps: bool,
}

impl LabelledSet {
    /// Detector options for the set (see [`DetectOptions::for_session`]); association only for
    /// a session's frames.
    pub fn detect_options(&self) -> DetectOptions {
        let mut o = DetectOptions::for_session(&self.config);
        o.associate.enabled = self.sweeps;
        o
    }
}

/// [`labelled_folder_with`] with the default [`ReadOptions`].
pub fn labelled_folder(dir: &Path) -> Result<LabelledSet, PipelineError> {
    labelled_folder_with(dir, &ReadOptions::default())
}

/// A folder of images with a `labels.csv` (`image,plane,u,v`, paths relative to the folder)
/// and, optionally, a `session.toml` giving spacing, fan apex and needle diameter (read as
/// `read` says).
pub fn labelled_folder_with(dir: &Path, read: &ReadOptions) -> Result<LabelledSet, PipelineError> {
    let file = dir.join("labels.csv");
    let bytes = std::fs::read(&file).map_err(|e| PipelineError::io(&file, "read", e))?;
    let (labels, mut warnings) = parse_labels(&bytes, &file)?;
    let toml = dir.join("session.toml");
    let config = if toml.is_file() {
        let text = std::fs::read_to_string(&toml).map_err(|e| PipelineError::io(&toml, "read", e))?;
        let (config, w) = SessionConfig::parse_with(&text, &toml, read)?;
        warnings.extend(w);
        config
    } else {
        SessionConfig::default()
    };
    let stage = dir
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let mut set = LabelledSet {
        jobs: Vec::new(),
        labels: Vec::new(),
        config,
        warnings,
        sweeps: false,
    };
    for (i, l) in labels.labels.iter().enumerate() {
        set.jobs.push(DetectJob {
            stage: stage.clone(),
            frame: i64::try_from(i).unwrap_or(i64::MAX),
            plane: l.plane,
            image: l.image.clone(),
            path: dir.join(&l.image),
            poses_line: (file.clone(), l.line),
        });
        set.labels.push(l.uv);
    }
    Ok(set)
}

/// Every stage's `labels.csv` of a session, as a labelled set.
pub fn labelled_session(session: &Session) -> LabelledSet {
    let mut set = LabelledSet {
        jobs: Vec::new(),
        labels: Vec::new(),
        config: session.config.clone(),
        warnings: Vec::new(),
        sweeps: true,
    };
    for stage in &session.stages {
        let Some(labels) = &stage.labels else { continue };
        for (i, l) in labels.labels.iter().enumerate() {
            let frame = stage
                .rows
                .iter()
                .find(|r| r.image(l.plane) == Some(l.image.as_path()))
                .map_or(i64::try_from(i).unwrap_or(i64::MAX), |r| r.frame);
            set.jobs.push(DetectJob {
                stage: stage.name.clone(),
                frame,
                plane: l.plane,
                image: l.image.clone(),
                path: stage.image_path(&l.image),
                poses_line: (labels.file.clone(), l.line),
            });
            set.labels.push(l.uv);
        }
    }
    set
}

/// One frame's outcome.
#[derive(Debug, Clone, Serialize)]
pub struct FrameOutcome {
    /// Stage (or folder) name.
    pub stage: String,
    /// Image path relative to the stage folder.
    pub image: String,
    /// The image file.
    pub path: PathBuf,
    /// Label, pixels.
    pub label: Option<(f64, f64)>,
    /// Best detection, pixels.
    pub detection: Option<(f64, f64)>,
    /// Distance between them, pixels (`None` when either is missing).
    pub error_px: Option<f64>,
    /// How the detection was chosen among the frame's candidates (see
    /// [`crate::associate::Chosen`]), when the tracks say.
    pub chosen: Option<crate::associate::Chosen>,
    /// The frame was left out of detection (unreadable, or not the plane's frame size): it
    /// counts in none of the plane's figures.
    pub left_out: bool,
}

/// Accuracy of one plane's detector on a labelled set.
#[derive(Debug, Clone, Serialize)]
pub struct PlaneEvaluation {
    /// The plane.
    pub plane: Plane,
    /// Frames whose label marks a visible needle (frames left out not counted).
    pub visible: usize,
    /// Of those, frames with a detection.
    pub found: usize,
    /// Frames labelled needle-free.
    pub needle_free: usize,
    /// Of those, frames with a detection (false positives).
    pub false_positives: usize,
    /// Labelled frames left out of detection (unreadable, or the wrong size): not in the
    /// figures above.
    pub left_out: usize,
    /// Median error over found frames, pixels.
    pub median_px: f64,
    /// 95th percentile error, pixels.
    pub p95_px: f64,
    /// Largest error, pixels.
    pub max_px: f64,
    /// Pixel spacing used for the millimetre figures (mean of sx, sy), when known.
    pub mm_per_px: Option<f64>,
    /// Every frame, worst first: frames left out, misses and false positives, then by
    /// decreasing error, then needle-free frames left empty (in set order among equals).
    pub frames: Vec<FrameOutcome>,
}

impl PlaneEvaluation {
    /// Found rate over visible frames (1 when there are none).
    pub fn found_rate(&self) -> f64 {
        if self.visible == 0 {
            1.0
        } else {
            self.found as f64 / self.visible as f64
        }
    }

    /// False-positive rate over needle-free frames (0 when there are none).
    pub fn false_positive_rate(&self) -> f64 {
        if self.needle_free == 0 {
            0.0
        } else {
            self.false_positives as f64 / self.needle_free as f64
        }
    }
}

/// The `q`-quantile (0..1) of sorted values by linear interpolation; NaN when empty.
pub fn quantile(sorted: &[f64], q: f64) -> f64 {
    match sorted.len() {
        0 => f64::NAN,
        1 => sorted[0],
        n => {
            let x = q.clamp(0.0, 1.0) * (n - 1) as f64;
            let i = x.floor() as usize;
            let j = (i + 1).min(n - 1);
            sorted[i] + (sorted[j] - sorted[i]) * (x - i as f64)
        }
    }
}

/// Compares the detections in `tracks` with the set's labels, per plane.
pub fn evaluate(set: &LabelledSet, tracks: &Tracks) -> Vec<PlaneEvaluation> {
    let mut by_plane: BTreeMap<Plane, Vec<FrameOutcome>> = BTreeMap::new();
    for (job, label) in set.jobs.iter().zip(&set.labels) {
        let key = image_key(&job.image);
        // (a frame the detector never saw has no point, or only points without a score)
        let left_out = tracks
            .at_image(&job.stage, &key, job.plane)
            .all(|p| p.score.is_none());
        let detection = tracks.at_image(&job.stage, &key, job.plane).find_map(|p| p.uv);
        let chosen = tracks
            .at_image(&job.stage, &key, job.plane)
            .find_map(|p| p.chosen);
        let error_px = match (label, detection) {
            (Some(l), Some(d)) => Some(((l.0 - d.0).powi(2) + (l.1 - d.1).powi(2)).sqrt()),
            _ => None,
        };
        by_plane.entry(job.plane).or_default().push(FrameOutcome {
            stage: job.stage.clone(),
            image: key,
            path: job.path.clone(),
            label: *label,
            detection,
            error_px,
            chosen,
            left_out,
        });
    }
    by_plane
        .into_iter()
        .map(|(plane, frames)| {
            let mm_per_px: Option<f64> = set
                .config
                .spacing(plane)
                .map(|s: PixelSpacing| 0.5 * (s.sx_mm + s.sy_mm));
            PlaneEvaluation::of_frames(plane, frames, mm_per_px)
        })
        .collect()
}

impl PlaneEvaluation {
    /// The figures of `frames` (one plane's, or any subset of them such as one stage's), the
    /// frames sorted worst first (see [`PlaneEvaluation::frames`]); frames left out count in
    /// none of the figures.
    pub fn of_frames(plane: Plane, mut frames: Vec<FrameOutcome>, mm_per_px: Option<f64>) -> Self {
        let seen = || frames.iter().filter(|f| !f.left_out);
        let visible = seen().filter(|f| f.label.is_some()).count();
        let found = seen()
            .filter(|f| f.label.is_some() && f.detection.is_some())
            .count();
        let needle_free = seen().filter(|f| f.label.is_none()).count();
        let false_positives = seen()
            .filter(|f| f.label.is_none() && f.detection.is_some())
            .count();
        let left_out = frames.len() - visible - needle_free;
        let mut errors: Vec<f64> = frames.iter().filter_map(|f| f.error_px).collect();
        errors.sort_by(f64::total_cmp);
        // Frames left out, misses and false positives first, then by error (a stable sort:
        // set order among equals), then the frames correctly left empty.
        let badness = |f: &FrameOutcome| match (f.label.is_some(), f.detection.is_some()) {
            _ if f.left_out => (3, 0.0),
            (true, false) | (false, true) => (2, 0.0),
            (true, true) => (1, f.error_px.unwrap_or(0.0)),
            (false, false) => (0, 0.0),
        };
        frames.sort_by(|a, b| {
            let (ka, kb) = (badness(a), badness(b));
            kb.0.cmp(&ka.0).then(kb.1.total_cmp(&ka.1))
        });
        PlaneEvaluation {
            plane,
            visible,
            found,
            needle_free,
            false_positives,
            left_out,
            median_px: quantile(&errors, 0.5),
            p95_px: quantile(&errors, 0.95),
            max_px: errors.last().copied().unwrap_or(f64::NAN),
            mm_per_px,
            frames,
        }
    }
}

/// What became of a frame: `hit` (labelled and detected), `miss` (labelled, not detected),
/// `false-positive` (needle-free, detected), `empty` (needle-free, not detected) or `left-out`
/// (not read, see [`FrameOutcome::left_out`]).
pub fn outcome(f: &FrameOutcome) -> &'static str {
    if f.left_out {
        return "left-out";
    }
    match (f.label.is_some(), f.detection.is_some()) {
        (true, true) => "hit",
        (true, false) => "miss",
        (false, true) => "false-positive",
        (false, false) => "empty",
    }
}

/// Every frame of `evals` as CSV, plane by plane, worst first: header
/// `stage,image,plane,outcome,label_u,label_v,u,v,error_px,error_mm` (pixels; millimetres
/// through the plane's mean spacing when known; empty fields where there is nothing).
pub fn frames_csv(evals: &[PlaneEvaluation]) -> String {
    let mut w = csv::WriterBuilder::new()
        .terminator(csv::Terminator::Any(b'\n'))
        .from_writer(Vec::new());
    // Writing records to a Vec cannot fail.
    let _ = w.write_record([
        "stage", "image", "plane", "outcome", "label_u", "label_v", "u", "v", "error_px", "error_mm",
        "chosen",
    ]);
    let num = |x: Option<f64>| x.map(|v| v.to_string()).unwrap_or_default();
    for e in evals {
        for f in &e.frames {
            let (lu, lv) = f.label.unzip();
            let (u, v) = f.detection.unzip();
            let rec = [
                f.stage.clone(),
                f.image.clone(),
                e.plane.to_string(),
                outcome(f).to_string(),
                num(lu),
                num(lv),
                num(u),
                num(v),
                num(f.error_px),
                num(f.error_px.zip(e.mm_per_px).map(|(px, s)| px * s)),
                f.chosen.map(|c| c.as_str().to_string()).unwrap_or_default(),
            ];
            let _ = w.write_record(&rec);
        }
    }
    let bytes = w.into_inner().unwrap_or_default();
    String::from_utf8_lossy(&bytes).into_owned()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_interpolate() {
        let v = [1.0, 2.0, 3.0, 4.0, 5.0];
        assert_eq!(quantile(&v, 0.5), 3.0);
        assert!((quantile(&v, 0.95) - 4.8).abs() < 1e-12);
        assert!(quantile(&[], 0.5).is_nan());
        assert_eq!(quantile(&[7.0], 0.95), 7.0);
    }
}
