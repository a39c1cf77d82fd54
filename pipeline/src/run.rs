//! The `calibrate` job: a session folder in, `calibration.json`, `tracks.csv` (and the
//! report) out, written atomically into an output folder (formats: `docs/format.md`).
//!
//! A calibration refused by the sanity limits writes no `calibration.json`, but `tracks.csv`
//! and a `report.html` marked refused, so the user can see which stage failed and why.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use thiserror::Error;
use truscal_geometry::Plane;

use crate::atomic::{check_outside_inputs, OutputDir};
use crate::calibrate::{calibrate, CalibrateError, CalibrateOptions, CalibrationRun};
use crate::corrections::DetectorOffset;
use crate::detection::{detect_session_jobs, session_jobs, DetectOptions, DetectStats, Progress};
use crate::elevation::ElevationBeam;
use crate::error::{PipelineError, Warning};
use crate::region::{prepare_regions, RegionEstimateOptions};
use crate::report::{render_report, ReportOptions};
use crate::session::{load_session_with, ReadOptions, Session};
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
    /// Replace an existing non-empty output folder (see [`OutputDir::prepare`]).
    pub force: bool,
    /// How strictly the session is read (a likely typo of a `session.toml` key).
    pub read: ReadOptions,
    /// With [`TrackSource::Detect`]: judge every frame on its own (no association of the
    /// frames' candidates over their stages), as `truscal detect --independent-frames`.
    pub independent_frames: bool,
}

/// The detector options [`run_calibration`] uses on `session` (see [`RunOptions::independent_frames`]).
pub fn detect_options(session: &Session, independent_frames: bool) -> DetectOptions {
    let mut o = DetectOptions::for_session(&session.config);
    o.associate.enabled &= !independent_frames;
    o
}

/// Detects the needle in every frame of `session` as [`run_calibration`] does, each plane's
/// imaging region estimated first (see [`crate::region`]; in the figures' `region`): the
/// tracks, the warnings of detection, its figures.
pub fn detect_session(
    session: &Session,
    independent_frames: bool,
    progress: &dyn Progress,
) -> (Tracks, Vec<Warning>, DetectStats) {
    let jobs = session_jobs(session, None);
    let mut opts = detect_options(session, independent_frames);
    let mut warnings = Vec::new();
    let region = prepare_regions(
        &jobs,
        &mut opts,
        &session.root.join("session.toml"),
        &RegionEstimateOptions::default(),
        &mut warnings,
    );
    let (tracks, w, mut stats) = detect_session_jobs(session, &jobs, &opts, progress);
    warnings.extend(w);
    stats.region = region;
    (tracks, warnings, stats)
}

impl Default for RunOptions {
    /// Detection in the frames, the default solvers and limits, no `force`, strict reading.
    fn default() -> Self {
        Self {
            tracks: TrackSource::Detect,
            calibrate: CalibrateOptions::default(),
            force: false,
            read: ReadOptions::default(),
            independent_frames: false,
        }
    }
}

impl RunOptions {
    /// The options as recorded in `calibration.json` (`options`): those that shape the result
    /// (not `force`, so that a forced rerun writes the same bytes).
    pub fn to_json(&self) -> serde_json::Value {
        let tracks = match &self.tracks {
            TrackSource::File(p) => serde_json::json!({ "file": p }),
            TrackSource::Labels => serde_json::json!("labels"),
            TrackSource::Detect => serde_json::json!("detect"),
        };
        serde_json::json!({
            "tracks": tracks,
            "allow_unknown_keys": self.read.allow_unknown_keys,
            "independent_frames": self.independent_frames,
            "calibrate": self.calibrate,
        })
    }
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
    /// A stage exceeded its sanity limit: no `calibration.json`, but `tracks.csv` and a report
    /// marked refused were written.
    #[error("calibration refused: {}; no calibration.json written, the stages and their residuals are in {}",
        .0.reason, .0.report.display())]
    Refused(Box<RefusedRun>),
}

/// A refused calibration: the run as far as it went and the report written for it.
#[derive(Debug)]
pub struct RefusedRun {
    /// The run: every stage's result, the refused calibration and its validation.
    pub output: RunOutput,
    /// Why: the stage, its RMS residual and the limit.
    pub reason: String,
    /// The report written (`report.html`, marked refused).
    pub report: PathBuf,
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
    /// Why the calibration was refused, when it was: then `run` is the refused calibration
    /// and no `calibration.json` was written.
    pub refused: Option<Refusal>,
}

/// A stage over its sanity limit, which refuses the calibration.
#[derive(Debug, Clone, PartialEq)]
pub struct Refusal {
    /// The stage (as in [`crate::calibrate::StageResult::name`]).
    pub stage: String,
    /// Its RMS residual, mm.
    pub rms_mm: f64,
    /// Its limit, mm.
    pub limit_mm: f64,
    /// The whole message, e.g. `stage pivot: RMS residual 3.001 mm exceeds the limit of ...`.
    pub reason: String,
    /// Every stage's limit, mm, in stage order (the first stage over it refused the run).
    pub limits_mm: Vec<(String, f64)>,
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
    let session = load_session_with(session_dir, &opts.read)?;
    let mut inputs = vec![("session", session_dir)];
    if let TrackSource::File(p) = &opts.tracks {
        inputs.push(("tracks file", p.as_path()));
    }
    check_outside_inputs(out_dir, &inputs)?;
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
    // themselves, not echoes: nothing to correct (no elevation beam, no detector offsets).
    let unscored = tracks.points().iter().all(|p| p.score.is_none());
    if matches!(opts.tracks, TrackSource::Labels) || (matches!(opts.tracks, TrackSource::File(_)) && unscored)
    {
        cal_opts.elevation = ElevationBeam::Off;
        cal_opts.s_tip_offset = DetectorOffset::Off;
        cal_opts.t_radial_offset = DetectorOffset::Off;
    }
    let record = record(&session, session_dir, opts, &cal_opts, detect_stats.as_ref());
    finish(
        session,
        (tracks, warnings, detect_stats),
        &out,
        &cal_opts,
        &record,
        progress,
    )
}

/// Calibrates `session` from tracks already detected ([`detect_session`]) and writes the
/// outputs into `out_dir`, as [`run_calibration`] with [`TrackSource::Detect`] does; `warnings`
/// are the session's and detection's, `session_dir` the folder it was read from.
pub fn calibrate_detected(
    session: Session,
    session_dir: &Path,
    (tracks, warnings, detect_stats): (Tracks, Vec<Warning>, DetectStats),
    out_dir: &Path,
    opts: &RunOptions,
) -> Result<RunOutput, RunError> {
    check_outside_inputs(out_dir, &[("session", session_dir)])?;
    let out = OutputDir::prepare(out_dir, opts.force)?;
    let record = record(&session, session_dir, opts, &opts.calibrate, Some(&detect_stats));
    finish(
        session,
        (tracks, warnings, Some(detect_stats)),
        &out,
        &opts.calibrate,
        &record,
        &crate::detection::NoProgress,
    )
}

/// What `calibration.json` records of a run of `opts` on the session read from `session_dir`
/// (with detection, its figures `stats`: the imaging regions and the T apex used).
fn record(
    session: &Session,
    session_dir: &Path,
    opts: &RunOptions,
    cal_opts: &CalibrateOptions,
    stats: Option<&DetectStats>,
) -> Record {
    Record {
        inputs: serde_json::json!({
            "session": absolute(session_dir),
            "tracks": match &opts.tracks {
                TrackSource::File(p) => serde_json::json!(absolute(p)),
                TrackSource::Labels => serde_json::json!("labels.csv of each stage"),
                TrackSource::Detect => serde_json::json!("detected in the frames"),
            },
        }),
        options: {
            let mut o = opts.to_json();
            o["calibrate"] = serde_json::json!(cal_opts);
            if matches!(opts.tracks, TrackSource::Detect) {
                let d = detect_options(session, opts.independent_frames);
                let region = stats.and_then(|s| s.region.as_ref());
                let apex = region.map_or(d.t.apex_px, |r| r.t_apex_px);
                o["detect"] = serde_json::json!({
                    "axis_offset_px": { "S": d.s.axis_offset_px, "T": d.t.axis_offset_px },
                    "apex_px": apex.map(|(u, v)| [u, v]),
                    "apex_source": region.map(|r| r.t_apex_source),
                    "imaging_region": region.map(|r| r.summary_json()),
                    "association": d.associate.enabled,
                });
            }
            o
        },
    }
}

/// What `calibration.json` records of the run besides its results: the inputs and options.
struct Record {
    inputs: serde_json::Value,
    options: serde_json::Value,
}

/// `p` as an absolute path (as given when that fails).
fn absolute(p: &Path) -> PathBuf {
    std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf())
}

/// The warnings as `calibration.json` lists them: file, line (or null), message.
fn warnings_json(warnings: &[Warning]) -> serde_json::Value {
    warnings
        .iter()
        .map(|w| serde_json::json!({ "file": w.file, "line": w.line, "message": w.message }))
        .collect()
}

/// Calibrates a loaded session from `tracks` and writes the outputs into `out` (see
/// [`run_calibration`]).
fn finish(
    session: Session,
    (tracks, mut warnings, detect_stats): (Tracks, Vec<Warning>, Option<DetectStats>),
    out: &OutputDir,
    opts: &CalibrateOptions,
    record: &Record,
    progress: &dyn Progress,
) -> Result<RunOutput, RunError> {
    progress.step("calibrate");
    let (run, refused) = match calibrate(&session, &tracks, opts) {
        Ok(run) => (run, None),
        Err(e @ CalibrateError::Poor { .. }) => {
            let reason = e.to_string();
            let CalibrateError::Poor {
                stage,
                rms_mm,
                limit_mm,
                refused: Some(run),
            } = e
            else {
                return Err(e.into());
            };
            let refusal = Refusal {
                stage,
                rms_mm,
                limit_mm,
                reason,
                limits_mm: run
                    .stages
                    .iter()
                    .map(|st| (st.name.clone(), opts.limits.for_stage(&st.name)))
                    .collect(),
            };
            (*run, Some(refusal))
        }
        Err(e) => return Err(e.into()),
    };
    warnings.extend(run.warnings.iter().cloned());
    let truth = match session.truth_path() {
        Some(p) => Some(compare(
            &run.calibration,
            &load_truth(&p)?,
            &plane_sizes(&session),
        )),
        None => None,
    };
    let mut written = Vec::new();
    if refused.is_some() {
        // an earlier run's calibration.json must not look like this run's result
        out.remove_stale(&["calibration.json"])?;
        progress.step("write tracks.csv");
        written.push(out.write("tracks.csv", tracks.to_csv().as_bytes())?);
    } else {
        let mut json = run.to_json();
        if let Some(t) = &truth {
            if let Ok(v) = serde_json::to_value(t) {
                json.extra.insert("vs_truth".into(), v);
            }
        }
        json.extra.insert(
            "truscal_version".into(),
            serde_json::json!(env!("CARGO_PKG_VERSION")),
        );
        json.extra.insert("inputs".into(), record.inputs.clone());
        json.extra.insert("options".into(), record.options.clone());
        json.extra.insert("warnings".into(), warnings_json(&warnings));
        progress.step("write tracks.csv");
        written.push(out.write("tracks.csv", tracks.to_csv().as_bytes())?);
        progress.step("write calibration.json");
        written.push(out.write_json("calibration.json", &json)?);
    }
    let mut result = RunOutput {
        session,
        tracks,
        run,
        truth,
        warnings,
        written,
        detect_stats,
        refused,
    };
    progress.step("write report.html");
    let html = render_report(&result, &ReportOptions::default())?;
    let report = out.write("report.html", html.as_bytes())?;
    result.written.push(report.clone());
    out.finish()?;
    match result.refused.as_ref().map(|r| r.reason.clone()) {
        None => Ok(result),
        Some(reason) => Err(RunError::Refused(Box::new(RefusedRun {
            output: result,
            reason,
            report,
        }))),
    }
}
