//! Whole-session detection benchmarks: every frame of a small simulated session (S 800x600 and T
//! 640x480 PNGs, generated into a temporary folder at start) through
//! `truscal_pipeline::detection::detect_jobs` (PNG decode included) on rayon pools of 1 and 2
//! threads; decode alone for reference; with `--features opencv` the OpenCV reference pipelines
//! over the same frames with OpenCV's own decoder (`imgcodecs::imread`), frames in parallel on the
//! same pools and OpenCV's internal threading off (`set_num_threads(1)`), so ratios come from one run.
//!
//! `Throughput::Elements(frames)`: criterion's time is per session, its throughput in frames/s.
//!
//! Run: `cargo bench --bench session [--features opencv]`.

use std::hint::black_box;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, Criterion, SamplingMode, Throughput};
use rayon::prelude::*;
use truscal_pipeline::detection::{detect_jobs, session_jobs, DetectJob, DetectOptions, NoProgress};
use truscal_pipeline::frame_io::{load_frame_with, FrameBuffers};
use truscal_pipeline::session::load_session;
use truscal_sim::{SimOptions, StageOptions, Sweep};

const THREADS: [usize; 2] = [1, 2];

struct Fixture {
    _dir: tempfile::TempDir,
    jobs: Vec<DetectJob>,
    opts: DetectOptions,
}

/// A session of 55 frames (30 S, 25 T): a dozen probe-init poses per plane and the three sweeps at
/// the paper's steps over part of their range, no validation sweeps (a full session holds ~200).
fn fixture() -> Fixture {
    let dir = tempfile::tempdir().expect("temp dir");
    let sweep = |start: f64, end: f64, step: f64| Sweep { start, end, step };
    let opts = SimOptions {
        seed: 11,
        stages: StageOptions {
            pivot_poses: 6,
            probe_init_s: 12,
            probe_init_t: 12,
            needle_sweep_mm: sweep(0.0, 40.0, 5.0),
            probe_sweep_mm: sweep(0.0, 40.0, 5.0),
            rotation_sweep_deg: sweep(-24.0, 24.0, 4.0),
            validation: false,
            ..StageOptions::default()
        },
        ..SimOptions::default()
    };
    let report = truscal_sim::simulate_session(&opts, dir.path()).expect("simulate the session");
    let session = load_session(dir.path()).expect("load the session");
    let jobs = session_jobs(&session, None);
    let opts = DetectOptions::for_session(&session.config);
    let n_s = jobs
        .iter()
        .filter(|j| j.plane == truscal_geometry::Plane::S)
        .count();
    eprintln!(
        "session: {} PNG frames written, {} detection jobs ({} S, {} T) in {}",
        report.images_written,
        jobs.len(),
        n_s,
        jobs.len() - n_s,
        dir.path().display()
    );
    // One untimed run: where the time goes (summed over workers) and how many frames hit.
    let (_, _, st) = pool(1).install(|| detect_jobs(&jobs, &opts, &NoProgress));
    eprintln!(
        "session 1 thread: {:.2} ms/frame decode, {:.2} ms/frame detect, {}/{} frames with a detection",
        1e3 * st.decode_s / st.frames.max(1) as f64,
        1e3 * st.detect_s / st.frames.max(1) as f64,
        st.found,
        st.frames
    );
    Fixture {
        _dir: dir,
        jobs,
        opts,
    }
}

fn pool(n: usize) -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new()
        .num_threads(n)
        .build()
        .expect("rayon pool")
}

/// A named pipeline run over the whole fixture (see [`interleaved`]).
type Run<'a> = (String, Box<dyn Fn() + 'a>);

/// Rounds of the interleaved measurement (see [`interleaved`]).
const ROUNDS: usize = 15;

/// Each pipeline once per round, in an order rotated from round to round, so that slow drifts of
/// the host's speed (seconds to minutes here) hit every pipeline alike: prints each one's median
/// frames/s and the median and range over rounds of the ratios taken within a round. Criterion's
/// groups below time each pipeline on its own, seconds apart.
fn interleaved(fx: &Fixture, runs: &[Run<'_>], ratios: &[(usize, usize, &str)]) {
    let n = runs.len();
    let mut secs = vec![Vec::with_capacity(ROUNDS); n];
    for round in 0..ROUNDS + 1 {
        for k in 0..n {
            let i = (k + round) % n;
            let t = std::time::Instant::now();
            (runs[i].1)();
            // round 0 warms up (page cache, pools, lazily built tables)
            if round > 0 {
                secs[i].push(t.elapsed().as_secs_f64());
            }
        }
    }
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let frames = fx.jobs.len() as f64;
    eprintln!(
        "interleaved, {ROUNDS} rounds of {} frames (median frames/s):",
        fx.jobs.len()
    );
    for (i, (name, _)) in runs.iter().enumerate() {
        eprintln!("  {name:<28} {:8.1}", frames / median(secs[i].clone()));
    }
    for &(a, b, what) in ratios {
        // time of b over time of a: the speed ratio of a to b, per round
        let r: Vec<f64> = (0..ROUNDS).map(|k| secs[b][k] / secs[a][k]).collect();
        let (lo, hi) = r
            .iter()
            .fold((f64::INFINITY, 0.0f64), |(l, h), &x| (l.min(x), h.max(x)));
        eprintln!(
            "  {what:<44} median {:.2}  range {lo:.2}-{hi:.2}",
            median(r.clone())
        );
    }
}

fn session(c: &mut Criterion) {
    let fx = fixture();
    let pools: Vec<(usize, rayon::ThreadPool)> = THREADS.iter().map(|&n| (n, pool(n))).collect();
    {
        let fx = &fx;
        let mut runs: Vec<Run<'_>> = Vec::new();
        for (n, p) in &pools {
            runs.push((
                format!("ours_decode+detect/{n}t"),
                Box::new(move || {
                    p.install(|| black_box(detect_jobs(&fx.jobs, &fx.opts, &NoProgress)));
                }),
            ));
        }
        #[allow(unused_mut)]
        let mut ratios = vec![(1, 0, "ours 2t / ours 1t")];
        #[cfg(feature = "opencv")]
        {
            for (n, p) in &pools {
                runs.push((
                    format!("opencv_imread+detect/{n}t"),
                    Box::new(move || {
                        p.install(|| black_box(cv::run(fx)));
                    }),
                ));
            }
            ratios.extend([
                (3, 2, "opencv 2t / opencv 1t"),
                (0, 2, "ours / opencv at 1t"),
                (1, 3, "ours / opencv at 2t"),
            ]);
        }
        interleaved(fx, &runs, &ratios);
    }
    let mut g = c.benchmark_group("session_detect");
    g.sampling_mode(SamplingMode::Flat)
        .sample_size(10)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(4))
        .throughput(Throughput::Elements(fx.jobs.len() as u64));
    for (n, p) in &pools {
        g.bench_function(format!("ours_decode+detect/{n}t"), |b| {
            b.iter(|| p.install(|| black_box(detect_jobs(&fx.jobs, &fx.opts, &NoProgress))))
        });
        // read and decode into reused buffers (one set per rayon split here; detect_jobs keeps one
        // per worker thread)
        g.bench_function(format!("ours_decode_only/{n}t"), |b| {
            b.iter(|| {
                p.install(|| {
                    fx.jobs
                        .par_iter()
                        .with_max_len(1)
                        .for_each_init(FrameBuffers::default, |bufs, j| {
                            let frame = load_frame_with(&j.path, bufs).expect("decode");
                            black_box(frame.as_raw()[0]);
                            bufs.recycle(frame);
                        })
                })
            })
        });
        #[cfg(feature = "opencv")]
        cv::session(&mut g, &fx, *n, p);
    }
    g.finish();
}

#[cfg(feature = "opencv")]
mod cv {
    use super::*;
    use opencv::imgcodecs;
    use truscal_detect::opencv_ref::{
        cv_s_tip_mat, cv_t_spots_mat, CvSTipOptions, CvScratch, CvTSpotOptions,
    };
    use truscal_geometry::Plane;

    type Group<'a> = criterion::BenchmarkGroup<'a, criterion::measurement::WallTime>;

    fn imread(path: &std::path::Path) -> opencv::core::Mat {
        let mat = imgcodecs::imread(path, imgcodecs::IMREAD_GRAYSCALE).expect("imread");
        assert!(
            opencv::prelude::MatTraitConst::rows(&mat) > 0,
            "imread {}",
            path.display()
        );
        mat
    }

    /// The reference pipeline over every frame of `fx` on the current rayon pool (OpenCV's own
    /// threading off), one frame per job as `detect_jobs` schedules ours; the number of frames
    /// with a detection.
    pub fn run(fx: &Fixture) -> usize {
        opencv::core::set_num_threads(1).expect("cv::setNumThreads");
        let (s, t) = options(fx);
        fx.jobs
            .par_iter()
            .with_max_len(1)
            .map_init(CvScratch::default, |sc, j| {
                let mat = imread(&j.path);
                match j.plane {
                    Plane::S => usize::from(cv_s_tip_mat(&mat, &s, sc).expect("opencv").is_some()),
                    Plane::T => usize::from(!cv_t_spots_mat(&mat, &t, sc).expect("opencv").is_empty()),
                }
            })
            .sum()
    }

    fn options(fx: &Fixture) -> (CvSTipOptions, CvTSpotOptions) {
        let s = CvSTipOptions {
            axis_offset_px: fx.opts.s.axis_offset_px,
            angle_range_deg: fx.opts.s.angle_range_deg,
            min_length_px: fx.opts.s.min_length_px,
            ..CvSTipOptions::default()
        };
        let t = CvTSpotOptions {
            axis_offset_px: fx.opts.t.axis_offset_px,
            apex_px: fx.opts.t.apex_px,
            max_spots: fx.opts.t.max_spots,
            ..CvTSpotOptions::default()
        };
        (s, t)
    }

    pub fn session(g: &mut Group<'_>, fx: &Fixture, n: usize, p: &rayon::ThreadPool) {
        opencv::core::set_num_threads(1).expect("cv::setNumThreads");
        g.bench_function(format!("opencv_imread+detect/{n}t"), |b| {
            b.iter(|| p.install(|| black_box(run(fx))))
        });
        g.bench_function(format!("opencv_imread_only/{n}t"), |b| {
            b.iter(|| {
                p.install(|| {
                    fx.jobs.par_iter().with_max_len(1).for_each(|j| {
                        black_box(imread(&j.path));
                    })
                })
            })
        });
    }
}

criterion_group!(benches, session);
criterion_main!(benches);
