//! Per-frame detection benchmarks: our S-tip and T-spot detectors (1 and 2 threads) on simulated frames (S
//! 800x600, T 640x480) and on real PLUS frames (640x480, six wires), each filter and the Hough
//! stage alone, PNG decode and a plain copy of an 800x600 frame (the memory-bandwidth floor), and
//! with `--features opencv` the OpenCV reference pipelines on the same frames (single-threaded:
//! `opencv::core::set_num_threads(1)`), so ours/OpenCV ratios come from one run.
//!
//! Every benchmark processes a fixed set of frames per iteration and reports
//! `Throughput::Elements(frames)`: criterion's time is per set, its throughput in frames/s.
//!
//! Run: `cargo bench --bench detect [--features opencv] [-- <filter>]`.

use std::hint::black_box;
use std::path::Path;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, BenchmarkGroup, Criterion, SamplingMode, Throughput};
use image::GrayImage;
use nalgebra::Vector3;
use rayon::prelude::*;
use truscal_detect::filters::{
    box_blur, downsample2, gaussian_blur, gaussian_blur_gray, gaussian_blur_gray_and_half, ridge_strength,
};
use truscal_detect::frame::Plane;
use truscal_detect::hough::{hough_lines, HoughOptions, HoughScratch};
use truscal_detect::integral::{integral_image, IntegralImage};
use truscal_detect::{
    detect_batch_s, detect_batch_t, detect_s_tip, detect_t_spots, SScratch, STipOptions, TScratch,
    TSpotOptions,
};
use truscal_pipeline::frame_io::{load_frame, load_frame_with, FrameBuffers};
use truscal_sim::{
    render_s_frame, render_t_frame, ConvexPlane, FrameSpec, LinearPlane, PlaneNeedle, RenderOptions,
};

/// Simulated frames per set.
const SIM_FRAMES: usize = 8;
/// Real frames per set (every 20th of the 200-frame PLUS sequence).
const REAL_STRIDE: usize = 20;
const NEEDLE_DIAMETER_MM: f64 = 1.27;

/// Frames shared by every benchmark (rendered once).
struct Frames {
    s: Vec<GrayImage>,
    t: Vec<GrayImage>,
    real: Vec<GrayImage>,
    s_opts: STipOptions,
    t_opts: TSpotOptions,
    real_opts: TSpotOptions,
}

fn frames() -> &'static Frames {
    static F: std::sync::OnceLock<Frames> = std::sync::OnceLock::new();
    F.get_or_init(|| {
        let (sp, tp, ro) = (
            LinearPlane::default(),
            ConvexPlane::default(),
            RenderOptions::default(),
        );
        let s = (0..SIM_FRAMES)
            .into_par_iter()
            .map(|i| {
                let x = i as f64 / SIM_FRAMES as f64;
                let a = (-8.0 + 16.0 * x).to_radians();
                let tip = [
                    300.0 + 400.0 * x,
                    200.0 + 250.0 * ((3 * i) % SIM_FRAMES) as f64 / SIM_FRAMES as f64,
                ];
                let n = PlaneNeedle::from_pixel(
                    tip,
                    0.0,
                    Vector3::new(a.cos(), a.sin(), 0.0),
                    sp.spacing_mm,
                    NEEDLE_DIAMETER_MM,
                );
                render_s_frame(&sp, &ro, &FrameSpec::with_needle(Some(n)), 100 + i as u64).image
            })
            .collect();
        let t = (0..SIM_FRAMES)
            .into_par_iter()
            .map(|i| {
                let x = i as f64 / SIM_FRAMES as f64;
                let tip = [
                    200.0 + 240.0 * x,
                    120.0 + 260.0 * ((5 * i) % SIM_FRAMES) as f64 / SIM_FRAMES as f64,
                ];
                let d = Vector3::new(0.2 * (x - 0.5), 0.1, 1.0);
                let n = PlaneNeedle::from_pixel(tip, 0.0, d, tp.spacing_mm, NEEDLE_DIAMETER_MM);
                render_t_frame(&tp, &ro, &FrameSpec::with_needle(Some(n)), 200 + i as u64).image
            })
            .collect();
        let mha = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("fixtures/plus/USTC_FrameGrabber_ProbeRotationData.igs.mha");
        let seq = truscal_pipeline::mha::read_sequence(&mha).expect("read the PLUS fixture");
        let real = seq.frames.into_iter().step_by(REAL_STRIDE).collect();
        Frames {
            s,
            t,
            real,
            s_opts: STipOptions {
                axis_offset_px: 0.5 * NEEDLE_DIAMETER_MM / sp.spacing_mm[1],
                ..STipOptions::default()
            },
            t_opts: TSpotOptions {
                axis_offset_px: 0.5 * NEEDLE_DIAMETER_MM / tp.spacing_mm[0],
                apex_px: Some((tp.apex_px[0], tp.apex_px[1])),
                ..TSpotOptions::default()
            },
            real_opts: TSpotOptions {
                max_spots: 6,
                ..TSpotOptions::default()
            },
        }
    })
}

/// A group of `n`-frame sets; `Flat` sampling for the slow (whole-detector) groups keeps the
/// iteration count, and so the run time, low.
fn configure<'a>(
    c: &'a mut Criterion,
    name: &str,
    n: usize,
    mode: SamplingMode,
) -> BenchmarkGroup<'a, criterion::measurement::WallTime> {
    let mut g = c.benchmark_group(name);
    g.sampling_mode(mode)
        .sample_size(15)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(3))
        .throughput(Throughput::Elements(n as u64));
    g
}

/// `ours_2t`: the same frames through the batch detector (frames in parallel, one scratch per
/// worker) on a pool of 2 threads, for the per-detector scaling.
fn two_threads(
    g: &mut BenchmarkGroup<'_, criterion::measurement::WallTime>,
    run: impl Fn(&[&GrayImage]) + Sync,
    frames: &[GrayImage],
) {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .expect("rayon pool");
    let refs: Vec<&GrayImage> = frames.iter().collect();
    g.bench_function("ours_2t", |b| b.iter(|| pool.install(|| run(&refs))));
}

/// (a) our detectors per frame, 1 and 2 threads, (e) the OpenCV reference on the same frames.
fn detectors(c: &mut Criterion) {
    let f = frames();
    let mut g = configure(c, "s_tip_sim_800x600", f.s.len(), SamplingMode::Flat);
    g.bench_function("ours", |b| {
        let mut sc = SScratch::default();
        b.iter(|| {
            for img in &f.s {
                black_box(detect_s_tip(black_box(img), &f.s_opts, &mut sc));
            }
        })
    });
    two_threads(
        &mut g,
        |fs| {
            black_box(detect_batch_s(fs, &f.s_opts));
        },
        &f.s,
    );
    #[cfg(feature = "opencv")]
    cv::s_tip(&mut g, &f.s, &f.s_opts);
    g.finish();

    let mut g = configure(c, "t_spot_sim_640x480", f.t.len(), SamplingMode::Flat);
    g.bench_function("ours", |b| {
        let mut sc = TScratch::default();
        b.iter(|| {
            for img in &f.t {
                black_box(detect_t_spots(black_box(img), &f.t_opts, &mut sc));
            }
        })
    });
    two_threads(
        &mut g,
        |fs| {
            black_box(detect_batch_t(fs, &f.t_opts));
        },
        &f.t,
    );
    #[cfg(feature = "opencv")]
    cv::t_spots(&mut g, &f.t, &f.t_opts);
    g.finish();

    let mut g = configure(c, "t_spots6_real_plus_640x480", f.real.len(), SamplingMode::Flat);
    g.bench_function("ours", |b| {
        let mut sc = TScratch::default();
        b.iter(|| {
            for img in &f.real {
                black_box(detect_t_spots(black_box(img), &f.real_opts, &mut sc));
            }
        })
    });
    #[cfg(feature = "opencv")]
    cv::t_spots(&mut g, &f.real, &f.real_opts);
    g.finish();
}

/// Ridge-strength vote threshold as `detect_s_tip` computes it (mean + 3 sd of the non-zero ridge
/// values, every other row and column).
fn vote_threshold(ridge: &Plane) -> f32 {
    let (mut s, mut s2, mut n) = (0.0f64, 0.0f64, 0usize);
    for v in (0..ridge.height()).step_by(2) {
        for &x in ridge.row(v).iter().step_by(2) {
            if x > 0.0 {
                s += f64::from(x);
                s2 += f64::from(x) * f64::from(x);
                n += 1;
            }
        }
    }
    let m = s / n.max(1) as f64;
    (m + 3.0 * (s2 / n.max(1) as f64 - m * m).max(0.0).sqrt()) as f32
}

/// (b) each stage alone, with the parameters and at the resolutions the detectors use: S blurs
/// the 8-bit frame at full resolution (`smooth_sigma_px`), searches lines at half resolution
/// (2x2 block mean, the rest of `ridge_sigma_px`, ridge filter, Hough); T blurs at full
/// resolution and takes box-mean backgrounds from an integral image.
fn stages(c: &mut Criterion) {
    let f = frames();
    let s_img = &f.s[0];
    let t_img = &f.t[0];
    let (mut tmp, mut smooth, mut half) = (Plane::default(), Plane::default(), Plane::default());
    let (mut coarse, mut ridge) = (Plane::default(), Plane::default());
    gaussian_blur_gray(s_img, f.s_opts.smooth_sigma_px, &mut tmp, &mut smooth);
    downsample2(&smooth, &mut half);
    let extra = 0.5
        * (f.s_opts.ridge_sigma_px.powi(2) - f.s_opts.smooth_sigma_px.powi(2) - 0.25)
            .max(0.0)
            .sqrt();
    gaussian_blur(&half, extra, &mut tmp, &mut coarse);
    // as detect_s_tip: ridge normals within (max |angle| + 10) deg of the v axis
    let max_abs = f
        .s_opts
        .angle_range_deg
        .0
        .abs()
        .max(f.s_opts.angle_range_deg.1.abs());
    let cos2 = ((max_abs + 10.0).min(80.0).to_radians().cos().powi(2)) as f32;
    ridge_strength(&coarse, cos2, &mut ridge);
    let hopts = HoughOptions {
        angle_range_deg: f.s_opts.angle_range_deg,
        vote_threshold: vote_threshold(&ridge),
        max_peaks: f.s_opts.max_candidates,
        ..HoughOptions::default()
    };
    let mut g = configure(c, "stages_s_800x600", 1, SamplingMode::Auto);
    g.bench_function("load_gray_u8_to_f32", |b| {
        let mut p = Plane::default();
        b.iter(|| p.load_gray(black_box(s_img)))
    });
    g.bench_function("gaussian_blur_u8_sigma1.5", |b| {
        let (mut t, mut d) = (Plane::default(), Plane::default());
        b.iter(|| gaussian_blur_gray(black_box(s_img), f.s_opts.smooth_sigma_px, &mut t, &mut d))
    });
    // what `detect_s_tip` runs: the blur and its 2x2 block mean in one pass
    g.bench_function("gaussian_blur_u8_sigma1.5_and_half", |b| {
        let (mut t, mut d, mut hf) = (Plane::default(), Plane::default(), Plane::default());
        b.iter(|| {
            gaussian_blur_gray_and_half(
                black_box(s_img),
                f.s_opts.smooth_sigma_px,
                &mut t,
                &mut d,
                &mut hf,
            )
        })
    });
    g.bench_function("downsample2", |b| {
        let mut d = Plane::default();
        b.iter(|| downsample2(black_box(&smooth), &mut d))
    });
    g.bench_function("half_res_gaussian_blur", |b| {
        let (mut t, mut d) = (Plane::default(), Plane::default());
        b.iter(|| gaussian_blur(black_box(&half), extra, &mut t, &mut d))
    });
    g.bench_function("half_res_ridge_strength", |b| {
        let mut d = Plane::default();
        b.iter(|| ridge_strength(black_box(&coarse), cos2, &mut d))
    });
    g.bench_function("half_res_vote_threshold", |b| {
        b.iter(|| vote_threshold(black_box(&ridge)))
    });
    g.bench_function("half_res_hough_lines_15deg", |b| {
        let mut hs = HoughScratch::default();
        b.iter(|| black_box(hough_lines(black_box(&ridge), &hopts, &mut hs)))
    });
    #[cfg(feature = "opencv")]
    cv::s_stages(&mut g, s_img);
    g.finish();

    let mut g = configure(c, "stages_t_640x480", 1, SamplingMode::Auto);
    g.bench_function("gaussian_blur_u8_sigma1.5", |b| {
        let (mut t, mut d) = (Plane::default(), Plane::default());
        b.iter(|| gaussian_blur_gray(black_box(t_img), f.t_opts.spot_sigma_px, &mut t, &mut d))
    });
    g.bench_function("integral_image", |b| {
        let mut ii = IntegralImage::default();
        b.iter(|| integral_image(black_box(t_img), &mut ii))
    });
    g.bench_function("box_blur_r12_whole_frame", |b| {
        let mut tpl = Plane::default();
        tpl.load_gray(t_img);
        let (mut t, mut d) = (Plane::default(), Plane::default());
        let r = f.t_opts.background_radius_px;
        b.iter(|| box_blur(black_box(&tpl), r, r, &mut t, &mut d))
    });
    g.finish();
}

/// (c) PNG decode of an 800x600 frame and a plain copy of it (memory-bandwidth floor).
fn io(c: &mut Criterion) {
    let f = frames();
    let img = &f.s[0];
    let mut png = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .expect("encode PNG");
    let mut g = configure(c, "io_800x600", 1, SamplingMode::Auto);
    g.bench_function("png_decode_image_crate", |b| {
        b.iter(|| black_box(image::load_from_memory(black_box(&png)).expect("decode")))
    });
    // what `truscal detect` does per frame: read the file and decode, with fresh or reused buffers
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("s.png");
    std::fs::write(&path, &png).expect("write PNG");
    g.bench_function("png_read_decode_fresh_buffers", |b| {
        b.iter(|| black_box(load_frame(black_box(&path)).expect("decode")))
    });
    g.bench_function("png_read_decode_reused_buffers", |b| {
        let mut bufs = FrameBuffers::default();
        b.iter(|| {
            let frame = load_frame_with(black_box(&path), &mut bufs).expect("decode");
            black_box(frame.as_raw()[0]);
            bufs.recycle(frame);
        })
    });
    g.bench_function("copy_u8_frame", |b| {
        let mut dst = vec![0u8; img.as_raw().len()];
        b.iter(|| {
            dst.copy_from_slice(black_box(img.as_raw()));
            black_box(&mut dst);
        })
    });
    #[cfg(feature = "opencv")]
    cv::decode(&mut g, &png);
    g.finish();
}

#[cfg(feature = "opencv")]
mod cv {
    use super::*;
    use opencv::core::{Mat, Size, Vec4i, Vector};
    use opencv::prelude::*;
    use opencv::{imgcodecs, imgproc};
    use truscal_detect::opencv_ref::{
        cv_s_tip, cv_t_spots, gray_mat, percentile_gray, CvSTipOptions, CvScratch, CvTSpotOptions,
    };

    type Group<'a> = BenchmarkGroup<'a, criterion::measurement::WallTime>;

    fn single_threaded() {
        opencv::core::set_num_threads(1).expect("cv::setNumThreads");
    }

    pub fn s_opts(ours: &STipOptions) -> CvSTipOptions {
        CvSTipOptions {
            axis_offset_px: ours.axis_offset_px,
            angle_range_deg: ours.angle_range_deg,
            min_length_px: ours.min_length_px,
            ..CvSTipOptions::default()
        }
    }

    pub fn t_opts(ours: &TSpotOptions) -> CvTSpotOptions {
        CvTSpotOptions {
            axis_offset_px: ours.axis_offset_px,
            apex_px: ours.apex_px,
            max_spots: ours.max_spots,
            min_separation_px: ours.min_separation_px,
            ..CvTSpotOptions::default()
        }
    }

    pub fn s_tip(g: &mut Group<'_>, frames: &[GrayImage], ours: &STipOptions) {
        single_threaded();
        let opts = s_opts(ours);
        g.bench_function("opencv_ref", |b| {
            let mut sc = CvScratch::default();
            b.iter(|| {
                for img in frames {
                    black_box(cv_s_tip(black_box(img), &opts, &mut sc).expect("opencv"));
                }
            })
        });
    }

    pub fn t_spots(g: &mut Group<'_>, frames: &[GrayImage], ours: &TSpotOptions) {
        single_threaded();
        let opts = t_opts(ours);
        g.bench_function("opencv_ref", |b| {
            let mut sc = CvScratch::default();
            b.iter(|| {
                for img in frames {
                    black_box(cv_t_spots(black_box(img), &opts, &mut sc).expect("opencv"));
                }
            })
        });
    }

    pub fn s_stages(g: &mut Group<'_>, img: &GrayImage) {
        single_threaded();
        let src = gray_mat(img).expect("wrap frame");
        let mut blurred = Mat::default();
        imgproc::gaussian_blur(
            &src,
            &mut blurred,
            Size::new(0, 0),
            1.5,
            1.5,
            opencv::core::BORDER_DEFAULT,
        )
        .expect("blur");
        let mut binary = Mat::default();
        let thr = percentile_gray(blurred.data_bytes().expect("continuous"), 99.5);
        imgproc::threshold(&blurred, &mut binary, thr, 255.0, imgproc::THRESH_BINARY).expect("threshold");
        g.bench_function("opencv_gaussian_blur_u8_sigma1.5", |b| {
            let mut dst = Mat::default();
            b.iter(|| {
                imgproc::gaussian_blur(
                    &src,
                    &mut dst,
                    Size::new(0, 0),
                    1.5,
                    1.5,
                    opencv::core::BORDER_DEFAULT,
                )
                .expect("blur")
            })
        });
        g.bench_function("opencv_hough_lines_p", |b| {
            let mut lines = Vector::<Vec4i>::new();
            b.iter(|| {
                imgproc::hough_lines_p(&binary, &mut lines, 1.0, 0.5f64.to_radians(), 40, 40.0, 8.0)
                    .expect("hough")
            })
        });
    }

    pub fn decode(g: &mut Group<'_>, png: &[u8]) {
        single_threaded();
        let buf = Vector::<u8>::from_slice(png);
        g.bench_function("png_decode_opencv_imdecode", |b| {
            b.iter(|| black_box(imgcodecs::imdecode(&buf, imgcodecs::IMREAD_GRAYSCALE).expect("decode")))
        });
    }
}

criterion_group!(benches, detectors, stages, io);
criterion_main!(benches);
