//! The detection stage: every frame of every stage through the S-tip or T-spot detector,
//! in parallel over frames (rayon), streaming (each worker loads, detects and drops its
//! frame), with deterministic output in job order.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use rayon::prelude::*;
use truscal_detect::stage_clock::MAX_STAGES;
use truscal_detect::{
    s_tip_candidates_near, s_tip_candidates_with_evidence, t_spot_candidates_near,
    t_spot_candidates_with_evidence, with_thread_scratch, SScratch, STipOptions, TScratch, TSpotOptions,
};
use truscal_geometry::Plane;

use crate::associate::{
    associate_session, independent_picks, Association, AssociationOptions, Candidate, Chosen, Pick,
};
use crate::candidates::{s_candidate, t_candidate};
use crate::error::{PipelineError, Warning};
use crate::frame_io::{load_frame_with, FrameBuffers};
use crate::region::{detect_in_rect, mask_candidates, PlaneRegions, RegionMaskOptions, RegionReport};
use crate::session::{Session, SessionConfig};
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
    /// Association of each frame's candidates over a stage, using the robot (see
    /// [`crate::associate`]; only where a session is at hand).
    pub associate: AssociationOptions,
    /// Each plane's imaging region (see [`crate::region`]; none by default): candidates
    /// outside it or within `mask`'s margin of its edge are removed.
    pub regions: PlaneRegions,
    /// How the imaging regions mask the candidates.
    pub mask: RegionMaskOptions,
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
    /// Candidates removed as outside their plane's imaging region or within the margin of its
    /// edge (see [`crate::region::mask_candidates`]), over all frames.
    pub masked: usize,
    /// Frames whose point the association chose among their candidates where the frame alone
    /// gave none (see [`crate::associate`]; counted in `found`).
    pub recovered: usize,
    /// Frames given another candidate than their own detection by the association.
    pub reassigned: usize,
    /// Frames whose own detection the association left out (it contradicts the stage's model).
    pub contradicted: usize,
    /// Wall time of the whole run, seconds.
    pub wall_s: f64,
    /// Wall time of the association over the stages (second looks at frames included),
    /// seconds; part of `wall_s`.
    pub associate_s: f64,
    /// Time spent reading and decoding frames, summed over workers, seconds.
    pub decode_s: f64,
    /// Time spent in the detectors, summed over workers, seconds (`s_plane` plus `t_plane`; the
    /// copies timed for the floor are not in it).
    pub detect_s: f64,
    /// The S-plane frames' share of the detector time.
    pub s_plane: PlaneTime,
    /// The T-plane frames' share of the detector time.
    pub t_plane: PlaneTime,
    /// The imaging regions the detectors were given and where the T apex came from, when they
    /// were estimated (not written with the figures).
    #[serde(skip)]
    pub region: Option<RegionReport>,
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
    /// The frame's candidates, best first (in multi-spot mode its spots); `None` when it could
    /// not be read or is left out.
    cands: Option<Vec<Candidate>>,
    warning: Option<Warning>,
    /// (width, height) of the decoded frame; `None` when unreadable.
    dims: Option<(u32, u32)>,
    /// Candidates removed by the imaging region's mask.
    masked: usize,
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

/// Reads the frame at `path` into this worker's reused buffers and runs `f` on it; the buffers
/// are given back afterwards.
fn with_frame<R>(path: &Path, f: impl FnOnce(&image::GrayImage) -> R) -> Result<R, PipelineError> {
    let img = FRAME_BUFFERS.with_borrow_mut(|b| load_frame_with(path, b))?;
    let out = f(&img);
    FRAME_BUFFERS.with_borrow_mut(|b| b.recycle(img));
    Ok(out)
}

/// One frame's candidates (pixels, best first, whatever their score: every candidate line's tip
/// in S, every separated spot in T; S inside a rectangular imaging region where `kinematics`
/// (the association) will judge them; in multi-spot mode the spots scoring at least the threshold,
/// at most `max_spots`), those the imaging region masks out removed (and counted), and the
/// detector's time per stage (nanoseconds).
fn detect_frame(
    img: &image::GrayImage,
    (plane, kinematics): (Plane, bool),
    opts: &DetectOptions,
    ss: &mut SScratch,
    ts: &mut TScratch,
) -> ((Vec<Candidate>, usize), [u64; MAX_STAGES]) {
    let region = opts.regions.get(plane);
    match plane {
        Plane::S => {
            ss.take_stage_ns();
            // where the robot's kinematics judge the candidates, the S image is read inside its
            // rectangle (see `detect_in_rect`); frames judged alone read the whole frame: there a
            // tissue layer reaching the rectangle's edge would read as a needle entering it
            let rect = region.filter(|_| kinematics);
            let mut found = detect_in_rect(img, rect, |view, _| {
                s_tip_candidates_with_evidence(view, &opts.s, ss)
                    .iter()
                    .map(|c| s_candidate(c, opts.associate.s_along_factor))
                    .collect()
            });
            let masked = mask_candidates(&mut found, region, &opts.mask);
            ((found, masked), ss.take_stage_ns())
        }
        Plane::T => {
            ts.take_stage_ns();
            let mut found: Vec<Candidate> = t_spot_candidates_with_evidence(img, &opts.t, ts)
                .iter()
                .map(|c| t_candidate(c, opts.t.shadow_weight))
                .collect();
            let masked = mask_candidates(&mut found, region, &opts.mask);
            if opts.t.max_spots > 1 {
                found.retain(|c| c.score >= opts.t.min_score);
                found.truncate(opts.t.max_spots);
            }
            ((found, masked), ts.take_stage_ns())
        }
    }
}

/// Local maxima levels of a second look near a predicted point, noise levels (the whole frame's
/// search starts at 3).
const NEAR_NOISE_LEVELS: f64 = 2.0;

/// The candidates of `job`'s frame near `p` (pixels) within `gate` of the axis point, the frame
/// read again (T: spots from lower local maxima, see [`truscal_detect::t_spot_candidates_near`];
/// S: the candidate lines' ends read near `p`, see [`truscal_detect::s_tip_candidates_near`]),
/// those the imaging region masks out removed (not counted); none if it cannot be read.
fn search_near(job: &DetectJob, p: (f64, f64), gate: f64, opts: &DetectOptions) -> Vec<Candidate> {
    with_frame(&job.path, |img| {
        let mut found: Vec<Candidate> = with_thread_scratch(|ss, ts| match job.plane {
            Plane::S => detect_in_rect(img, opts.regions.get(job.plane), |view, (x, y)| {
                s_tip_candidates_near(view, &opts.s, ss, (p.0 - x, p.1 - y), gate)
                    .iter()
                    .map(|c| s_candidate(c, opts.associate.s_along_factor))
                    .collect()
            }),
            Plane::T => {
                // the peak is the echo, a radius off the axis point
                let radius = gate + opts.t.axis_offset_px.abs();
                t_spot_candidates_near(img, &opts.t, ts, p, radius, NEAR_NOISE_LEVELS)
                    .iter()
                    .map(|c| t_candidate(c, opts.t.shadow_weight))
                    .collect()
            }
        });
        mask_candidates(&mut found, opts.regions.get(job.plane), &opts.mask);
        found
    })
    .unwrap_or_default()
}

/// The detector's own threshold of a plane.
fn plane_min_score(opts: &DetectOptions, plane: Plane) -> f64 {
    match plane {
        Plane::S => opts.s.min_score,
        Plane::T => opts.t.min_score,
    }
}

/// Whether a job's frames take part in the association (single-needle detection).
fn associable(opts: &DetectOptions, plane: Plane) -> bool {
    plane == Plane::S || opts.t.max_spots <= 1
}

/// [`detect_jobs`] on jobs of `session`, with every frame's candidates associated over its
/// stage using the robot (see [`crate::associate`]; `opts.associate`); also returns what the
/// association did per stage.
pub fn detect_session_jobs(
    session: &Session,
    jobs: &[DetectJob],
    opts: &DetectOptions,
    progress: &dyn Progress,
) -> (Tracks, Vec<Warning>, DetectStats) {
    let (tracks, warnings, stats, _) = detect_session_jobs_with(session, jobs, opts, progress);
    (tracks, warnings, stats)
}

/// [`detect_session_jobs`], also returning the association's per-stage figures.
pub fn detect_session_jobs_with(
    session: &Session,
    jobs: &[DetectJob],
    opts: &DetectOptions,
    progress: &dyn Progress,
) -> (Tracks, Vec<Warning>, DetectStats, Association) {
    let kinematics = opts.associate.enabled;
    let (outcomes, mut warnings, mut stats) = detect_candidates(jobs, opts, kinematics, progress);
    let started = Instant::now();
    let cands: Vec<Option<Vec<Candidate>>> = outcomes
        .iter()
        .zip(jobs)
        .map(|(o, j)| o.cands.clone().filter(|_| associable(opts, j.plane)))
        .collect();
    let research = |i: usize, p: (f64, f64), gate: f64| search_near(&jobs[i], p, gate, opts);
    let mut assoc = associate_session(
        session,
        jobs,
        &cands,
        |i| plane_min_score(opts, jobs[i].plane),
        &research,
        &opts.associate,
    );
    // multi-spot frames keep every spot
    for (i, (o, j)) in outcomes.iter().zip(jobs).enumerate() {
        if !associable(opts, j.plane) {
            assoc.picks[i] = Pick {
                uv: None,
                score: o.cands.as_ref().map(|_| 0.0),
                chosen: Chosen::None,
            };
        }
    }
    let own = independent_picks(&cands, |i| plane_min_score(opts, jobs[i].plane));
    stats.recovered = own
        .iter()
        .zip(&assoc.picks)
        .filter(|(o, a)| o.uv.is_none() && a.uv.is_some())
        .count();
    stats.reassigned = own
        .iter()
        .zip(&assoc.picks)
        .filter(|(o, a)| o.uv.is_some() && a.uv.is_some() && o.uv != a.uv)
        .count();
    stats.contradicted = assoc
        .picks
        .iter()
        .filter(|p| p.chosen == Chosen::Contradicts)
        .count();
    warnings.extend(assoc.warnings.iter().cloned());
    let tracks = build_tracks(jobs, &outcomes, &assoc.picks, opts, &mut stats);
    stats.associate_s = started.elapsed().as_secs_f64();
    stats.wall_s += stats.associate_s;
    (tracks, warnings, stats, assoc)
}

/// The tracks of `jobs` from their picks (single-needle frames) or their spots (multi-spot
/// frames); counts the frames found into `stats`.
fn build_tracks(
    jobs: &[DetectJob],
    outcomes: &[JobOutcome],
    picks: &[Pick],
    opts: &DetectOptions,
    stats: &mut DetectStats,
) -> Tracks {
    let mut tracks = Tracks::new();
    let mut found = 0;
    for ((job, o), pick) in jobs.iter().zip(outcomes).zip(picks) {
        let point = |uv: Option<(f64, f64)>, score: Option<f64>, chosen: Chosen| TrackPoint {
            stage: job.stage.clone(),
            frame: job.frame,
            plane: job.plane,
            image: image_key(&job.image),
            uv,
            score,
            chosen: Some(chosen),
        };
        if associable(opts, job.plane) {
            found += usize::from(pick.uv.is_some());
            tracks.push(point(pick.uv, pick.score, pick.chosen));
            continue;
        }
        match &o.cands {
            Some(spots) if !spots.is_empty() => {
                found += 1;
                for c in spots {
                    tracks.push(point(Some(c.uv), Some(c.score), Chosen::Frame));
                }
            }
            Some(_) => tracks.push(point(None, Some(0.0), Chosen::None)),
            None => tracks.push(point(None, None, Chosen::None)),
        }
    }
    stats.found = found;
    tracks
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
    let (outcomes, warnings, mut stats) = detect_candidates(jobs, opts, false, progress);
    let cands: Vec<Option<Vec<Candidate>>> = outcomes.iter().map(|o| o.cands.clone()).collect();
    let picks = independent_picks(&cands, |i| plane_min_score(opts, jobs[i].plane));
    let tracks = build_tracks(jobs, &outcomes, &picks, opts, &mut stats);
    (tracks, warnings, stats)
}

/// Every job's candidates (see [`detect_frame`]; `kinematics`: the association will judge
/// them), in job order, with the warnings of frames that cannot be read or have another size
/// than their plane's, and the run's figures (all but `found`).
fn detect_candidates(
    jobs: &[DetectJob],
    opts: &DetectOptions,
    kinematics: bool,
    progress: &dyn Progress,
) -> (Vec<JobOutcome>, Vec<Warning>, DetectStats) {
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
                    let found = clock.run(img, || detect_frame(img, (job.plane, kinematics), opts, ss, ts));
                    (found, img.dimensions())
                });
                let decode_end = decoded.unwrap_or_else(Instant::now);
                decode_ns.fetch_add(nanos(decode_end.duration_since(t0)), Ordering::Relaxed);
                let outcome = match frame {
                    Err(e) => {
                        unreadable.fetch_add(1, Ordering::Relaxed);
                        JobOutcome {
                            masked: 0,
                            cands: None,
                            warning: Some(Warning::new(
                                job.poses_line.0.clone(),
                                Some(job.poses_line.1),
                                format!("frame {} ({}): {e}: left out", job.frame, job.plane),
                            )),
                            dims: None,
                        }
                    }
                    Ok(((found, masked), dims)) => JobOutcome {
                        masked,
                        cands: Some(found),
                        warning: None,
                        dims: Some(dims),
                    },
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
    let sizes = plane_sizes(jobs, &outcomes);
    let mut wrong_size = 0;
    let mut warnings = Vec::new();
    for (job, o) in jobs.iter().zip(outcomes.iter_mut()) {
        let expected = sizes.iter().find(|(p, _)| *p == job.plane).map(|(_, s)| *s);
        if let (Some(d), Some(e)) = (o.dims, expected) {
            if d != e {
                wrong_size += 1;
                o.cands = None;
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
        warnings.extend(o.warning.take());
    }
    let (s_plane, t_plane) = (s_clock.totals(), t_clock.totals());
    let stats = DetectStats {
        frames: jobs.len(),
        found: 0,
        unreadable: unreadable.into_inner(),
        wrong_size,
        masked: outcomes.iter().map(|o| o.masked).sum(),
        recovered: 0,
        reassigned: 0,
        contradicted: 0,
        wall_s: started.elapsed().as_secs_f64(),
        associate_s: 0.0,
        decode_s: decode_ns.into_inner() as f64 * 1e-9,
        detect_s: s_plane.detect_s + t_plane.detect_s,
        s_plane,
        t_plane,
        region: None,
    };
    (outcomes, warnings, stats)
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
    let point = |frame: usize, uv: Option<(f64, f64)>, score| TrackPoint {
        stage: name.clone(),
        frame: i64::try_from(frame).unwrap_or(i64::MAX),
        plane,
        image: name.clone(),
        uv,
        score,
        chosen: Some(if uv.is_some() { Chosen::Frame } else { Chosen::None }),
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
        let found: Vec<(Vec<Candidate>, usize)> = chunk
            .par_iter()
            .with_max_len(1)
            .map(|img| {
                let r = clock.run(img, || {
                    with_thread_scratch(|ss, ts| detect_frame(img, (plane, false), opts, ss, ts))
                });
                progress.tick();
                r
            })
            .collect();
        for (cands, masked) in found {
            stats.frames += 1;
            stats.masked += masked;
            // single-needle frames: the best candidate if it scores enough; spots: all
            let spots: Vec<Candidate> = if associable(opts, plane) {
                cands
                    .first()
                    .filter(|c| c.score >= plane_min_score(opts, plane))
                    .copied()
                    .into_iter()
                    .collect()
            } else {
                cands
            };
            if spots.is_empty() {
                tracks.push(point(index, None, Some(0.0)));
            } else {
                stats.found += 1;
                for c in spots {
                    tracks.push(point(index, Some(c.uv), Some(c.score)));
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
