//! The `calibrate` job: a session folder in, `calibration.json`, `tracks.csv` (and the
//! report) out, written atomically into an output folder.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use thiserror::Error;
use truscal_geometry::Plane;

use crate::atomic::OutputDir;
use crate::calibrate::{calibrate, CalibrateError, CalibrateOptions, CalibrationRun};
use crate::detection::{detect_session_jobs, session_jobs, DetectOptions, DetectStats, Progress};
use crate::elevation::ElevationBeam;
use crate::error::{PipelineError, Warning};
use crate::report::{render_report, ReportOptions};
use crate::session::{load_session, Session};
use crate::tracks::{read_tracks_file, Tracks};
use crate::truth::{compare, load_truth, TruthComparison};

/// Where the pixel tracks of a calibration come from.
#[derive(Debug, Clone, PartialEq)]
pub enum TrackSource {
    /// A `tracks.csv` (or labels-style file) given by the user.
    File(PathBuf),
    /// Each stage's own `labels.csv` (true or hand-labelled pixels).
    Labels,
    /// Detect the needle in every frame (options derived from `session.toml`).
    Detect,
}

/// Options of the calibrate job.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Where the tracks come from.
    pub tracks: TrackSource,
    /// The solvers' options.
    pub calibrate: CalibrateOptions,
    /// Write into an existing non-empty output folder.
    pub force: bool,
    /// With [`TrackSource::Detect`]: detect every frame on its own (no search of a sweep's gaps
    /// near the neighbours' prediction, nor of probe-init gaps near the kinematics' prediction),
    /// as `truscal detect --independent-frames`.
    pub independent_frames: bool,
}

/// The detector options [`run_calibration`] uses on `session` (see [`RunOptions::independent_frames`]).
pub fn detect_options(session: &Session, independent_frames: bool) -> DetectOptions {
    let mut o = DetectOptions::for_session(&session.config);
    o.associate.enabled &= !independent_frames;
    o
}

/// Detects the needle in every frame of `session` as [`run_calibration`] does: the tracks,
/// the warnings of detection, its figures.
pub fn detect_session(
    session: &Session,
    independent_frames: bool,
    progress: &dyn Progress,
) -> (Tracks, Vec<Warning>, DetectStats) {
    let jobs = session_jobs(session, None);
    detect_session_jobs(
        session,
        &jobs,
        &detect_options(session, independent_frames),
        progress,
    )
}

/// Why the calibrate job failed.
#[derive(Debug, Error)]
pub enum RunError {
    /// Reading the session or writing the outputs failed.
    #[error(transparent)]
    Pipeline(#[from] PipelineError),
    /// The calibration could not be produced.
    #[error("calibration failed: {0}")]
    Calibrate(#[from] CalibrateError),
}

/// What the calibrate job produced.
#[derive(Debug)]
pub struct RunOutput {
    /// The session as loaded.
    pub session: Session,
    /// The tracks as detected or read (tracks.csv). The calibration's T-plane observations may
    /// be these corrected for the elevation beam (see [`CalibrationRun::elevation`]); the
    /// stages' `observations` hold the pixels used.
    pub tracks: Tracks,
    /// The calibration and its stage and validation results.
    pub run: CalibrationRun,
    /// Against `truth.json`, for simulated sessions.
    pub truth: Option<TruthComparison>,
    /// Every warning: session loading, tracks, calibration.
    pub warnings: Vec<Warning>,
    /// The files written.
    pub written: Vec<PathBuf>,
    /// Detection figures, when the tracks were detected.
    pub detect_stats: Option<DetectStats>,
}

/// The image size (width, height) in pixels of each plane, read from the first frame of
/// that plane found in the session (image headers only).
pub fn plane_sizes(session: &Session) -> BTreeMap<Plane, (u32, u32)> {
    let mut sizes = BTreeMap::new();
    for stage in &session.stages {
        for row in &stage.rows {
            for plane in Plane::ALL {
                if sizes.contains_key(&plane) {
                    continue;
                }
                if let Some(rel) = row.image(plane) {
                    if let Ok(dims) = image::image_dimensions(stage.image_path(rel)) {
                        sizes.insert(plane, dims);
                    }
                }
            }
        }
        if sizes.len() == Plane::ALL.len() {
            break;
        }
    }
    sizes
}

/// Loads `session_dir`, gets its tracks, calibrates, and writes `calibration.json`,
/// `tracks.csv` and `report.html` into `out_dir` (each file through a temporary file and a rename; nothing is
/// written when the calibration fails).
///
/// `progress` hears each step as it begins ([`Progress::step`]): `load` (the session, then
/// the output folder is checked), `detect` (only when detecting; its frames tick),
/// `calibrate`, then `write tracks.csv`, `write calibration.json`, `write report.html`.
pub fn run_calibration(
    session_dir: &Path,
    out_dir: &Path,
    opts: &RunOptions,
    progress: &dyn Progress,
) -> Result<RunOutput, RunError> {
    progress.step("load");
    let session = load_session(session_dir)?;
    // Refuse an existing output folder before any long work.
    let out = OutputDir::prepare(out_dir, opts.force)?;
    let mut warnings = session.warnings.clone();
    let mut detect_stats = None;
    let tracks = match &opts.tracks {
        TrackSource::File(path) => read_tracks_file(path, &session)?,
        TrackSource::Labels => {
            let (tracks, w) = Tracks::from_session_labels(&session);
            warnings.extend(w);
            tracks
        }
        TrackSource::Detect => {
            progress.step("detect");
            let (tracks, w, stats) = detect_session(&session, opts.independent_frames, progress);
            warnings.extend(w);
            detect_stats = Some(stats);
            tracks
        }
    };
    let mut cal_opts = opts.calibrate.clone();
    // Labels (from labels.csv, or a tracks file without scores) are the axis crossings
    // themselves, not echoes: nothing to correct.
    let unscored = tracks.points().iter().all(|p| p.score.is_none());
    if matches!(opts.tracks, TrackSource::Labels) || (matches!(opts.tracks, TrackSource::File(_)) && unscored)
    {
        cal_opts.elevation = ElevationBeam::Off;
    }
    finish(session, tracks, warnings, detect_stats, &out, &cal_opts, progress)
}

/// Calibrates `session` from tracks already detected ([`detect_session`]) and writes the
/// outputs into `out_dir`, as [`run_calibration`] with [`TrackSource::Detect`] does; `warnings`
/// are the session's and detection's.
pub fn calibrate_detected(
    session: Session,
    tracks: Tracks,
    warnings: Vec<Warning>,
    detect_stats: DetectStats,
    out_dir: &Path,
    opts: &RunOptions,
) -> Result<RunOutput, RunError> {
    let out = OutputDir::prepare(out_dir, opts.force)?;
    finish(
        session,
        tracks,
        warnings,
        Some(detect_stats),
        &out,
        &opts.calibrate,
        &crate::detection::NoProgress,
    )
}

/// Calibrates a loaded session from `tracks` and writes the outputs into `out` (see
/// [`run_calibration`]).
fn finish(
    session: Session,
    tracks: Tracks,
    mut warnings: Vec<Warning>,
    detect_stats: Option<DetectStats>,
    out: &OutputDir,
    opts: &CalibrateOptions,
    progress: &dyn Progress,
) -> Result<RunOutput, RunError> {
    progress.step("calibrate");
    let run = calibrate(&session, &tracks, opts)?;
    warnings.extend(run.warnings.iter().cloned());
    let truth = match session.truth_path() {
        Some(p) => Some(compare(
            &run.calibration,
            &load_truth(&p)?,
            &plane_sizes(&session),
        )),
        None => None,
    };
    let mut json = run.to_json();
    if let Some(t) = &truth {
        if let Ok(v) = serde_json::to_value(t) {
            json.extra.insert("vs_truth".into(), v);
        }
    }
    json.extra
        .insert("warnings".into(), serde_json::json!(warnings.len()));
    progress.step("write tracks.csv");
    let mut written = vec![out.write("tracks.csv", tracks.to_csv().as_bytes())?];
    progress.step("write calibration.json");
    written.push(out.write_json("calibration.json", &json)?);
    let mut result = RunOutput {
        session,
        tracks,
        run,
        truth,
        warnings,
        written,
        detect_stats,
    };
    progress.step("write report.html");
    let html = render_report(&result, &ReportOptions::default())?;
    result.written.push(out.write("report.html", html.as_bytes())?);
    Ok(result)
}
