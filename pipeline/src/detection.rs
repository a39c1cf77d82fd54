//! The detection stage: every frame of every stage through the S-tip or T-spot detector,
//! in parallel over frames (rayon), streaming (each worker loads, detects and drops its
//! frame), with deterministic output in job order.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use rayon::prelude::*;
use truscal_detect::stage_clock::MAX_STAGES;
use truscal_detect::{
    detect_s_tip, detect_t_spots, s_tip_candidates, t_spot_candidates, with_thread_scratch, SScratch,
    STipOptions, TScratch, TSpotOptions,
};
use truscal_geometry::Plane;

use crate::error::{PipelineError, Warning};
use crate::frame_io::{load_frame_with, FrameBuffers};
use crate::kinematic_gaps::{fill_probe_init_gaps, KinematicOptions};
use crate::session::{Session, SessionConfig};
use crate::sweep::{gap_searches, pick_near, GapSearch, SweepFrame, SweepOptions};
use crate::tracks::{image_key, TrackPoint, Tracks};

/// Progress of a long run, reported from worker threads.
pub trait Progress: Sync {
    /// `total` units of work are about to start.
    fn start(&self, total: usize);
    /// One unit finished.
    fn tick(&self);
    /// All finished.
    fn finish(&self);
    /// A step of a run begins: `name` is one of `load`, `detect`, `calibrate` or
    /// `write <file>` (see [`crate::run::run_calibration`]). Nothing by default.
    fn step(&self, _name: &str) {}
}

/// Reports nothing.
#[derive(Debug, Clone, Copy, Default)]
pub struct NoProgress;

impl Progress for NoProgress {
    fn start(&self, _total: usize) {}
    fn tick(&self) {}
    fn finish(&self) {}
}

/// Options of the detection stage: one detector options struct per plane.
#[derive(Debug, Clone, Default)]
pub struct DetectOptions {
    /// S-plane tip detector.
    pub s: STipOptions,
    /// T-plane spot detector.
    pub t: TSpotOptions,
    /// Detect in this plane only (`None`: both).
    pub plane: Option<Plane>,
    /// Filling a sweep's gaps from its neighbouring frames (see [`crate::sweep`]).
    pub sweep: SweepOptions,
    /// Filling the probe-init stage's gaps from the robot's kinematics (see
    /// [`crate::kinematic_gaps`]; only where a session is at hand).
    pub kinematic: KinematicOptions,
}

impl DetectOptions {
    /// Detector options for a session: the echo-to-axis shift is the needle radius
    /// (`[needle] diameter_mm / 2`) over the plane's spacing along the beam (S: `sy`;
    /// T: `sx`, the spacing taken as isotropic), the T fan apex from `[planes.T] apex_px`.
    pub fn for_session(config: &SessionConfig) -> Self {
        let mut o = Self::default();
        if let Some(d) = config.needle.diameter_mm {
            if let Some(sp) = config.spacing(Plane::S) {
                o.s.axis_offset_px = 0.5 * d / sp.sy_mm;
            }
            if let Some(sp) = config.spacing(Plane::T) {
                o.t.axis_offset_px = 0.5 * d / (0.5 * (sp.sx_mm + sp.sy_mm));
            }
        }
        o.t.apex_px = config.plane(Plane::T).apex_px.map(|[u, v]| (u, v));
        o
    }
}

/// One frame to detect in.
#[derive(Debug, Clone, PartialEq)]
pub struct DetectJob {
    /// Stage folder relative to the session (e.g. `validation/combined`).
    pub stage: String,
    /// Frame id.
    pub frame: i64,
    /// Plane of the image.
    pub plane: Plane,
    /// Image path relative to the stage folder.
    pub image: PathBuf,
    /// The image file.
    pub path: PathBuf,
    /// `poses.csv` of the stage and the row's line, for warnings.
    pub poses_line: (PathBuf, usize),
}

/// The frames of every stage of `session` (both planes unless `plane` is given), in stage and
/// row order.
pub fn session_jobs(session: &Session, plane: Option<Plane>) -> Vec<DetectJob> {
    let mut jobs = Vec::new();
    for stage in &session.stages {
        for row in &stage.rows {
            for p in Plane::ALL {
                if plane.is_some_and(|only| only != p) {
                    continue;
                }
                if let Some(rel) = row.image(p) {
                    jobs.push(DetectJob {
                        stage: stage.name.clone(),
                        frame: row.frame,
                        plane: p,
                        image: rel.to_path_buf(),
                        path: stage.image_path(rel),
                        poses_line: (stage.poses_file(), row.line),
                    });
                }
            }
        }
    }
    jobs
}

/// Time and count figures of a detection run.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct DetectStats {
    /// Frames attempted.
    pub frames: usize,
    /// Frames with at least one detection.
    pub found: usize,
    /// Frames that could not be read.
    pub unreadable: usize,
    /// Frames left out because their size differs from their plane's (see [`detect_jobs`]).
    pub wrong_size: usize,
    /// Frames found only by searching near the position their sweep neighbours predict (see
    /// [`crate::sweep`]; counted in `found`).
    pub recovered: usize,
    /// Probe-init frames found only by searching near the tip pixel the robot's kinematics
    /// predict (see [`crate::kinematic_gaps`]; counted in `found`).
    pub recovered_kinematic: usize,
    /// Wall time of the whole run, seconds.
    pub wall_s: f64,
    /// Time spent reading and decoding frames, summed over workers, seconds.
    pub decode_s: f64,
    /// Time spent in the detectors, summed over workers, seconds (`s_plane` plus `t_plane`; the
    /// copies timed for the floor are not in it).
    pub detect_s: f64,
    /// The S-plane frames' share of the detector time.
    pub s_plane: PlaneTime,
    /// The T-plane frames' share of the detector time.
    pub t_plane: PlaneTime,
}

/// Detector time of one plane's frames, and the time of a plain copy of such a frame (the
/// memory-bandwidth floor: each decoded frame is copied into a reused buffer right after the
/// decode, as the detector then sees it, in the same run; the fastest copy counts, as the others
/// include preemption and the first touch of the buffer's pages).
#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct PlaneTime {
    /// Frames decoded and detected.
    pub frames: usize,
    /// Detector time summed over workers, seconds.
    pub detect_s: f64,
    /// Fastest plain copy of one frame, seconds (0 without frames).
    pub copy_s: f64,
    /// Detector time per stage, summed over workers, seconds: the plane's stages in order
    /// ([`truscal_detect::stage_clock::S_STAGES`] or [`truscal_detect::stage_clock::T_STAGES`]),
    /// the rest 0. Their sum is a little under `detect_s` (the result's assembly is in no
    /// stage).
    pub stage_s: [f64; MAX_STAGES],
}

impl PlaneTime {
    /// Mean detector time per frame, seconds (0 without frames).
    pub fn detect_per_frame_s(&self) -> f64 {
        self.detect_s / self.frames.max(1) as f64
    }

    /// Mean detector time per frame over the copy time of a frame (0 without a copy time).
    pub fn over_copy(&self) -> f64 {
        if self.copy_s > 0.0 {
            self.detect_per_frame_s() / self.copy_s
        } else {
            0.0
        }
    }
}

/// Per-plane accumulators of [`PlaneTime`] shared by the workers (nanoseconds).
struct PlaneClock {
    frames: AtomicUsize,
    detect_ns: AtomicU64,
    stage_ns: [AtomicU64; MAX_STAGES],
    /// Fastest copy so far (`u64::MAX`: none yet).
    copy_min_ns: AtomicU64,
}

impl Default for PlaneClock {
    fn default() -> Self {
        PlaneClock {
            frames: AtomicUsize::new(0),
            detect_ns: AtomicU64::new(0),
            stage_ns: Default::default(),
            copy_min_ns: AtomicU64::new(u64::MAX),
        }
    }
}

impl PlaneClock {
    /// Copies `img` into this thread's reused buffer (timed), then runs and times `detect`,
    /// which returns its result and its stages' nanoseconds.
    fn run<R>(&self, img: &image::GrayImage, detect: impl FnOnce() -> (R, [u64; MAX_STAGES])) -> R {
        thread_local! {
            static COPY: std::cell::RefCell<Vec<u8>> = const { std::cell::RefCell::new(Vec::new()) };
        }
        let t0 = Instant::now();
        COPY.with(|b| {
            let mut b = b.borrow_mut();
            b.clear();
            b.extend_from_slice(img.as_raw());
            std::hint::black_box(&*b);
        });
        let t1 = Instant::now();
        let (r, stages) = detect();
        for (acc, ns) in self.stage_ns.iter().zip(stages) {
            acc.fetch_add(ns, Ordering::Relaxed);
        }
        self.copy_min_ns.fetch_min(nanos(t1 - t0), Ordering::Relaxed);
        self.detect_ns.fetch_add(nanos(t1.elapsed()), Ordering::Relaxed);
        self.frames.fetch_add(1, Ordering::Relaxed);
        r
    }

    fn totals(&self) -> PlaneTime {
        PlaneTime {
            frames: self.frames.load(Ordering::Relaxed),
            detect_s: self.detect_ns.load(Ordering::Relaxed) as f64 * 1e-9,
            copy_s: match self.copy_min_ns.load(Ordering::Relaxed) {
                u64::MAX => 0.0,
                ns => ns as f64 * 1e-9,
            },
            stage_s: std::array::from_fn(|i| self.stage_ns[i].load(Ordering::Relaxed) as f64 * 1e-9),
        }
    }
}

impl DetectStats {
    /// Frames per second of wall time.
    pub fn frames_per_s(&self) -> f64 {
        if self.wall_s > 0.0 {
            self.frames as f64 / self.wall_s
        } else {
            0.0
        }
    }
}

struct JobOutcome {
    points: Vec<TrackPoint>,
    warning: Option<Warning>,
    /// (width, height) of the decoded frame; `None` when unreadable.
    dims: Option<(u32, u32)>,
}

/// Searches the gaps of every sweep near the position their neighbours predict (see
/// [`crate::sweep`]) and puts what is found into `outcomes`; returns how many frames were filled.
/// Frames are read again (only the gaps); multi-spot T detection is left alone.
fn fill_sweep_gaps(jobs: &[DetectJob], outcomes: &mut [JobOutcome], opts: &DetectOptions) -> usize {
    let frames: Vec<SweepFrame<'_>> = jobs
        .iter()
        .zip(outcomes.iter())
        .map(|(j, o)| SweepFrame {
            stage: &j.stage,
            plane: j.plane,
            frame: j.frame,
            found: o.points.iter().find_map(|p| p.uv),
            readable: o.dims.is_some(),
        })
        .collect();
    let searches: Vec<GapSearch> = gap_searches(&frames, &opts.sweep)
        .into_iter()
        .filter(|g| jobs[g.index].plane == Plane::S || opts.t.max_spots <= 1)
        .collect();
    let hits: Vec<(usize, (f64, f64, f64))> = searches
        .par_iter()
        .with_max_len(1)
        .filter_map(|g| {
            let job = &jobs[g.index];
            search_frame(&job.path, job.plane, opts, g).map(|c| (g.index, c))
        })
        .collect();
    for &(i, (u, v, score)) in &hits {
        for p in &mut outcomes[i].points {
            p.uv = Some((u, v));
            p.score = Some(score);
        }
    }
    hits.len()
}

/// The expected frame size of each plane: the most common size among the readable frames of
/// that plane, ties going to the size seen first (in job order).
fn plane_sizes(jobs: &[DetectJob], outcomes: &[JobOutcome]) -> Vec<(Plane, (u32, u32))> {
    let mut out = Vec::new();
    for plane in Plane::ALL {
        // (size, count) in order of first appearance.
        let mut counts: Vec<((u32, u32), usize)> = Vec::new();
        for (job, o) in jobs.iter().zip(outcomes) {
            let Some(d) = o.dims.filter(|_| job.plane == plane) else {
                continue;
            };
            match counts.iter_mut().find(|(s, _)| *s == d) {
                Some((_, n)) => *n += 1,
                None => counts.push((d, 1)),
            }
        }
        // `max_by_key` keeps the last maximum: search in reverse for the first.
        if let Some((size, _)) = counts.iter().rev().max_by_key(|(_, n)| *n) {
            out.push((plane, *size));
        }
    }
    out
}

fn nanos(d: Duration) -> u64 {
    u64::try_from(d.as_nanos()).unwrap_or(u64::MAX)
}

thread_local! {
    /// Each worker's file and pixel buffers, reused from frame to frame.
    static FRAME_BUFFERS: std::cell::RefCell<FrameBuffers> = std::cell::RefCell::default();
}

/// The best of all the candidates (`u, v, score`, pixels) of the frame at `path` for
/// `search` (see [`pick_near`]), the frame read again; `None` if it cannot be read or no
/// candidate qualifies.
pub(crate) fn search_frame(
    path: &Path,
    plane: Plane,
    opts: &DetectOptions,
    search: &GapSearch,
) -> Option<(f64, f64, f64)> {
    let cands: Vec<(f64, f64, f64)> = with_frame(path, |img| {
        with_thread_scratch(|ss, ts| match plane {
            Plane::S => s_tip_candidates(img, &opts.s, ss)
                .iter()
                .map(|d| (d.u, d.v, d.score))
                .collect(),
            Plane::T => t_spot_candidates(img, &opts.t, ts)
                .iter()
                .map(|d| (d.u, d.v, d.score))
                .collect(),
        })
    })
    .ok()?;
    pick_near(&cands, search)
}

/// Reads the frame at `path` into this worker's reused buffers and runs `f` on it; the buffers
/// are given back afterwards.
fn with_frame<R>(path: &Path, f: impl FnOnce(&image::GrayImage) -> R) -> Result<R, PipelineError> {
    let img = FRAME_BUFFERS.with_borrow_mut(|b| load_frame_with(path, b))?;
    let out = f(&img);
    FRAME_BUFFERS.with_borrow_mut(|b| b.recycle(img));
    Ok(out)
}

/// One frame's detections `(u, v, score)` (pixels) with the plane's detector (at most one tip in
/// S, up to `max_spots` spots in T, best first) and the detector's time per stage (nanoseconds).
fn detect_frame(
    img: &image::GrayImage,
    plane: Plane,
    opts: &DetectOptions,
    ss: &mut SScratch,
    ts: &mut TScratch,
) -> (Vec<(f64, f64, f64)>, [u64; MAX_STAGES]) {
    match plane {
        Plane::S => {
            // (and nothing the sweep-gap searches left on this thread's clock)
            ss.take_stage_ns();
            let found = detect_s_tip(img, &opts.s, ss)
                .map(|d| (d.u, d.v, d.score))
                .into_iter()
                .collect();
            (found, ss.take_stage_ns())
        }
        Plane::T => {
            ts.take_stage_ns();
            let found = detect_t_spots(img, &opts.t, ts)
                .iter()
                .map(|d| (d.u, d.v, d.score))
                .collect();
            (found, ts.take_stage_ns())
        }
    }
}

/// [`detect_jobs`] on jobs of `session` (see [`session_jobs`]), then the probe-init frames
/// where nothing was found searched again near the tip pixel the robot's kinematics predict
/// (see [`crate::kinematic_gaps`]; `opts.kinematic`).
pub fn detect_session_jobs(
    session: &Session,
    jobs: &[DetectJob],
    opts: &DetectOptions,
    progress: &dyn Progress,
) -> (Tracks, Vec<Warning>, DetectStats) {
    let (mut tracks, warnings, mut stats) = detect_jobs(jobs, opts, progress);
    let started = Instant::now();
    let filled = fill_probe_init_gaps(session, &mut tracks, opts);
    stats.recovered_kinematic = filled;
    stats.found += filled;
    stats.wall_s += started.elapsed().as_secs_f64();
    (tracks, warnings, stats)
}

/// Runs the detectors on `jobs` in parallel on the current rayon pool; `progress` ticks
/// once per finished frame (from worker threads). Unreadable frames give a warning naming the
/// file and a "not found" track point; every job gives at least one track point.
///
/// All frames of a plane must have the same size (the image-to-flange transform and the
/// spacing hold for one image geometry): the plane's size is the most common size among its
/// readable frames (ties: the first seen), and a frame of another size is left out (a "not
/// found" point) with a warning naming the file and both sizes.
pub fn detect_jobs(
    jobs: &[DetectJob],
    opts: &DetectOptions,
    progress: &dyn Progress,
) -> (Tracks, Vec<Warning>, DetectStats) {
    progress.start(jobs.len());
    let started = Instant::now();
    let decode_ns = AtomicU64::new(0);
    let unreadable = AtomicUsize::new(0);
    let (s_clock, t_clock) = (PlaneClock::default(), PlaneClock::default());
    // The costlier S frames go first and the cheaper T frames last, so that the last frames
    // the workers share out are short ones (less idle time at the end); results are put back
    // in job order.
    let mut order: Vec<usize> = (0..jobs.len()).collect();
    order.sort_by_key(|&i| jobs[i].plane != Plane::S);
    // One frame per rayon job: each takes milliseconds, and rayon's default split (a few
    // contiguous runs per thread, a run not stolen once started) left one worker idle while the
    // other finished a run of the costlier S frames (session bench, 2 threads over 1: 1.64-1.71
    // before, 1.78-1.98 after, in runs on a quiet machine).
    let mut indexed: Vec<(usize, JobOutcome)> = order
        .par_iter()
        .with_max_len(1)
        .map(|&i| (i, &jobs[i]))
        .map(|(i, job)| {
            let outcome = with_thread_scratch(|ss, ts| {
                let t0 = Instant::now();
                let mut decoded = None;
                let frame = with_frame(&job.path, |img| {
                    decoded = Some(Instant::now());
                    let clock = if job.plane == Plane::S { &s_clock } else { &t_clock };
                    let found = clock.run(img, || detect_frame(img, job.plane, opts, ss, ts));
                    (found, img.dimensions())
                });
                let decode_end = decoded.unwrap_or_else(Instant::now);
                decode_ns.fetch_add(nanos(decode_end.duration_since(t0)), Ordering::Relaxed);
                let point = |uv: Option<(f64, f64)>, score: Option<f64>| TrackPoint {
                    stage: job.stage.clone(),
                    frame: job.frame,
                    plane: job.plane,
                    image: image_key(&job.image),
                    uv,
                    score,
                };
                let outcome = match frame {
                    Err(e) => {
                        unreadable.fetch_add(1, Ordering::Relaxed);
                        JobOutcome {
                            points: vec![point(None, None)],
                            warning: Some(Warning::new(
                                job.poses_line.0.clone(),
                                Some(job.poses_line.1),
                                format!("frame {} ({}): {e}: left out", job.frame, job.plane),
                            )),
                            dims: None,
                        }
                    }
                    Ok((found, dims)) => {
                        let points = if found.is_empty() {
                            vec![point(None, Some(0.0))]
                        } else {
                            found
                                .into_iter()
                                .map(|(u, v, s)| point(Some((u, v)), Some(s)))
                                .collect()
                        };
                        JobOutcome {
                            points,
                            warning: None,
                            dims: Some(dims),
                        }
                    }
                };
                progress.tick();
                outcome
            });
            (i, outcome)
        })
        .collect();
    indexed.sort_by_key(|(i, _)| *i);
    let mut outcomes: Vec<JobOutcome> = indexed.into_iter().map(|(_, o)| o).collect();
    progress.finish();
    let recovered = fill_sweep_gaps(jobs, &mut outcomes, opts);
    let sizes = plane_sizes(jobs, &outcomes);
    let mut wrong_size = 0;
    let mut tracks = Tracks::new();
    let mut warnings = Vec::new();
    let mut found = 0;
    for (job, mut o) in jobs.iter().zip(outcomes) {
        let expected = sizes.iter().find(|(p, _)| *p == job.plane).map(|(_, s)| *s);
        if let (Some(d), Some(e)) = (o.dims, expected) {
            if d != e {
                wrong_size += 1;
                o.points = vec![TrackPoint {
                    stage: job.stage.clone(),
                    frame: job.frame,
                    plane: job.plane,
                    image: image_key(&job.image),
                    uv: None,
                    score: None,
                }];
                o.warning = Some(Warning::new(
                    job.poses_line.0.clone(),
                    Some(job.poses_line.1),
                    format!(
                        "frame {} ({}): {}: image is {}x{} pixels, the plane's frames are {}x{}: left out",
                        job.frame,
                        job.plane,
                        job.path.display(),
                        d.0,
                        d.1,
                        e.0,
                        e.1
                    ),
                ));
            }
        }
        if o.points.iter().any(|p| p.uv.is_some()) {
            found += 1;
        }
        for p in o.points {
            tracks.push(p);
        }
        warnings.extend(o.warning);
    }
    let (s_plane, t_plane) = (s_clock.totals(), t_clock.totals());
    let stats = DetectStats {
        frames: jobs.len(),
        found,
        unreadable: unreadable.into_inner(),
        wrong_size,
        recovered,
        recovered_kinematic: 0,
        wall_s: started.elapsed().as_secs_f64(),
        decode_s: decode_ns.into_inner() as f64 * 1e-9,
        detect_s: s_plane.detect_s + t_plane.detect_s,
        s_plane,
        t_plane,
    };
    (tracks, warnings, stats)
}

/// Frames decoded and detected together when streaming a sequence file (bounds memory).
pub const SEQUENCE_CHUNK_FRAMES: usize = 64;

/// Detects in every frame of a PLUS sequence (`.mha`) of one plane, streaming it in chunks
/// of [`SEQUENCE_CHUNK_FRAMES`]; `stage` is the sequence's file name and `frame` its index,
/// as the spec says for sequences. Pixels are in PLUS's MF orientation.
///
/// A header that cannot be read is an error, and so is pixel data that breaks off before the
/// first frame is complete. Later, it is not: the frames read before it keep their
/// detections, the frames after it get rows without a score (left out, as unreadable frames of
/// a folder), and a warning says from which frame on and why; a corrupt stream found only
/// after the last frame (its checksum) is a warning too.
pub fn detect_sequence(
    path: &std::path::Path,
    plane: Plane,
    opts: &DetectOptions,
    progress: &dyn Progress,
) -> Result<(Tracks, DetectStats, Vec<Warning>), crate::mha::MhaError> {
    let started = Instant::now();
    let mut reader = crate::mha::SequenceReader::open(path)?;
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    progress.start(reader.header.frame_count);
    let mut tracks = Tracks::new();
    let mut stats = DetectStats::default();
    let clock = PlaneClock::default();
    let mut index = 0usize;
    let mut warnings = Vec::new();
    let frame_count = reader.header.frame_count;
    let point = |frame: usize, uv, score| TrackPoint {
        stage: name.clone(),
        frame: i64::try_from(frame).unwrap_or(i64::MAX),
        plane,
        image: name.clone(),
        uv,
        score,
    };
    loop {
        let t0 = Instant::now();
        let mut chunk = Vec::with_capacity(SEQUENCE_CHUNK_FRAMES);
        let mut broken = None;
        for frame in reader.by_ref().take(SEQUENCE_CHUNK_FRAMES) {
            match frame {
                Ok(f) => chunk.push(f),
                Err(e) => broken = Some(e),
            }
        }
        stats.decode_s += t0.elapsed().as_secs_f64();
        if chunk.is_empty() && broken.is_none() {
            break;
        }
        let found: Vec<Vec<(f64, f64, f64)>> = chunk
            .par_iter()
            .with_max_len(1)
            .map(|img| {
                let r = clock.run(img, || {
                    with_thread_scratch(|ss, ts| detect_frame(img, plane, opts, ss, ts))
                });
                progress.tick();
                r
            })
            .collect();
        for spots in found {
            stats.frames += 1;
            if spots.is_empty() {
                tracks.push(point(index, None, Some(0.0)));
            } else {
                stats.found += 1;
                for (u, v, s) in spots {
                    tracks.push(point(index, Some((u, v)), Some(s)));
                }
            }
            index += 1;
        }
        if let Some(e) = broken {
            // nothing to salvage: the sequence cannot be read
            if index == 0 {
                return Err(e);
            }
            // the reader yields nothing after an error: the frames not read are left out
            let lost = frame_count.saturating_sub(index);
            let what = if lost > 0 {
                format!("frames {index} to {} not read (left out)", frame_count - 1)
            } else {
                "the frames' pixels may be damaged".to_string()
            };
            // (the warning names the file: the error's own message without it)
            let why = match e {
                crate::mha::MhaError::Data { message, .. } => format!("pixel data: {message}"),
                other => other.to_string(),
            };
            warnings.push(Warning::new(path, None, format!("{why}: {what}")));
            for frame in index..frame_count {
                stats.frames += 1;
                stats.unreadable += 1;
                tracks.push(point(frame, None, None));
                progress.tick();
            }
            break;
        }
    }
    progress.finish();
    stats.wall_s = started.elapsed().as_secs_f64();
    let times = clock.totals();
    stats.detect_s = times.detect_s;
    match plane {
        Plane::S => stats.s_plane = times,
        Plane::T => stats.t_plane = times,
    }
    Ok((tracks, stats, warnings))
}
