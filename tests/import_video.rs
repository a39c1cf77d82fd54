//! `truscal import video` (feature `opencv`): a simulated session played as a robot records it
//! with a frame grabber: a lossless video (FFV1) of the scanner's screen, S on the left and T on
//! the right (black where a plane shows nothing), written with OpenCV's VideoWriter, and a CSV pose
//! log at 50 Hz on the robot's clock, which runs 1.76e9 s + 37.25 s ahead of the video's. States
//! are held for uneven times, with the screen moving (images rolled further each frame) between
//! them. The import
//! finds the clock offset from the image change alone and gives back the same session.
#![cfg(feature = "opencv")]

mod import_common;

use std::fmt::Write as _;
use std::path::Path;

use image::GrayImage;
use opencv::core::Size;
use opencv::prelude::*;
use opencv::videoio::VideoWriter;
use truscal_geometry::frames::isometry_to_ros;
use truscal_geometry::Plane;
use truscal_pipeline::import::video::import_video;
use truscal_pipeline::import::ImportOptions;
use truscal_pipeline::session::{load_frame, load_session};

const FPS: f64 = 10.0;
const RATE_HZ: f64 = 50.0;
const MOVE_S: f64 = 0.6;
const T0: f64 = 1_760_000_000.0;
/// Robot-clock time of the video's first frame.
const VIDEO_START: f64 = T0 + 37.25;
const SCREEN: (u32, u32) = (1440, 600);
const T_AT: u32 = 800;

struct State {
    stage: String,
    left: nalgebra::Isometry3<f64>,
    right: nalgebra::Isometry3<f64>,
    motors: [f64; 3],
    screen: GrayImage,
    start: f64,
    end: f64,
}

fn screen(s: Option<&GrayImage>, t: Option<&GrayImage>) -> GrayImage {
    let mut out = GrayImage::new(SCREEN.0, SCREEN.1);
    if let Some(s) = s {
        image::imageops::replace(&mut out, s, 0, 0);
    }
    if let Some(t) = t {
        image::imageops::replace(&mut out, t, i64::from(T_AT), 0);
    }
    out
}

/// The screen while the probe moves: the image rolled down by `k` rows (a new picture each frame).
fn roll(g: &GrayImage, k: u32) -> GrayImage {
    let (w, h) = g.dimensions();
    GrayImage::from_fn(w, h, |x, y| *g.get_pixel(x, (y + h - k % h) % h))
}

fn row(
    t: f64,
    stage: &str,
    l: &nalgebra::Isometry3<f64>,
    r: &nalgebra::Isometry3<f64>,
    m: [f64; 3],
) -> String {
    let mut s = format!("{t:?}");
    for p in [l, r] {
        let (tr, q) = isometry_to_ros(p);
        for v in tr.iter().chain(&q) {
            write!(s, ",{v:?}").expect("write");
        }
    }
    writeln!(s, ",{:?},{:?},{:?},{stage}", m[0], m[1], m[2]).expect("write");
    s
}

/// The states of `session`, held for uneven times after a move each, on the robot's clock.
fn schedule(session: &Path) -> Vec<State> {
    let s = load_session(session).expect("session");
    let mut out = Vec::new();
    let mut t = VIDEO_START + 1.0;
    for stage in &s.stages {
        for (i, r) in stage.rows.iter().enumerate() {
            let img = |p: Plane| {
                r.image(p)
                    .map(|rel| load_frame(&stage.image_path(rel)).expect("frame"))
            };
            t += MOVE_S;
            // uneven holds, 0.8-1.4 s (a robot waits as long as its controller settles)
            let hold = 0.8 + 0.6 * ((out.len() as f64 * 0.618_034 + 0.3 * i as f64).fract());
            out.push(State {
                stage: stage.name.clone(),
                left: r.left.expect("left").0,
                right: r.right.map_or(nalgebra::Isometry3::identity(), |p| p.0),
                motors: [
                    r.motors.state().needle_mm,
                    r.motors.state().probe_mm,
                    r.motors.state().probe_deg,
                ],
                screen: screen(img(Plane::S).as_ref(), img(Plane::T).as_ref()),
                start: t,
                end: t + hold,
            });
            t += hold;
        }
    }
    out
}

fn write_log(states: &[State], path: &Path) {
    let mut text = String::from(
        "time_s,left_x,left_y,left_z,left_qx,left_qy,left_qz,left_qw,right_x,right_y,right_z,right_qx,right_qy,right_qz,right_qw,needle_mm,probe_mm,probe_deg,stage\n",
    );
    let dt = 1.0 / RATE_HZ;
    let away = nalgebra::Isometry3::translation(5.0, 4.0, -3.0);
    for (i, s) in states.iter().enumerate() {
        // the move from the previous state, through a detour
        let (pl, pr, pm) = match i.checked_sub(1).map(|k| &states[k]) {
            Some(p) => (p.left, p.right, p.motors),
            None => (away * s.left, away * s.right, s.motors),
        };
        // integer steps: times near 1.76e9 s are 2.4e-7 s apart, so no accumulated sums
        let n = (MOVE_S * RATE_HZ).round() as u32;
        for j in 1..n {
            let t = s.start - MOVE_S + f64::from(j) * dt;
            let f = f64::from(j) / f64::from(n);
            let h = 1.0 - (2.0 * f - 1.0).abs();
            let det = nalgebra::Isometry3::translation(5.0 * h, 4.0 * h, -3.0 * h);
            let l = det * pl.lerp_slerp(&s.left, f);
            let r = det * pr.lerp_slerp(&s.right, f);
            let m = [0, 1, 2].map(|k| pm[k] + f * (s.motors[k] - pm[k]));
            text += &row(t, &s.stage, &l, &r, m);
        }
        let m = ((s.end - s.start) * RATE_HZ).floor() as u32;
        for j in 0..=m {
            text += &row(s.start + f64::from(j) * dt, &s.stage, &s.left, &s.right, s.motors);
        }
    }
    std::fs::write(path, text).expect("write log");
}

/// FFV1 in Matroska: lossless, gray frames.
fn write_video(states: &[State], path: &Path) {
    let fourcc = VideoWriter::fourcc('F', 'F', 'V', '1').expect("fourcc");
    let size = Size::new(SCREEN.0 as i32, SCREEN.1 as i32);
    let mut w = VideoWriter::new(path.to_str().expect("utf-8"), fourcc, FPS, size, false).expect("writer");
    assert!(w.is_opened().expect("opened"), "no FFV1 writer in this OpenCV");
    let end = states.last().map_or(VIDEO_START, |s| s.end) + 1.0;
    let mut k = 0u32;
    loop {
        let t = VIDEO_START + f64::from(k) / FPS;
        if t > end {
            break;
        }
        let i = states.partition_point(|s| s.end < t);
        let frame = match states.get(i) {
            Some(s) if s.start <= t => s.screen.clone(),
            _ => i.checked_sub(1).map_or_else(
                || GrayImage::new(SCREEN.0, SCREEN.1),
                |p| roll(&states[p].screen, 3 * k + 1),
            ),
        };
        let m = truscal_detect::opencv_ref::gray_mat(&frame).expect("mat");
        w.write(&m).expect("write frame");
        k += 1;
    }
    w.release().expect("close video");
}

#[test]
fn video_round_trip_gives_the_same_session_and_calibration() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let session = import_common::simulate(tmp.path(), 6);
    let states = schedule(&session);
    let (video, log) = (tmp.path().join("screen.mkv"), tmp.path().join("robot.csv"));
    write_log(&states, &log);
    write_video(&states, &video);
    let map = tmp.path().join("map.toml");
    std::fs::write(
        &map,
        format!(
            "[planes.S]\nroi_px = [0, 0, 800, 600]\nspacing_mm = [0.1, 0.1]\n\n[planes.T]\nroi_px = [{T_AT}, 0, 640, 480]\n\
             spacing_mm = [0.12, 0.12]\napex_px = [320.0, -80.0]\n\n[session]\nneedle_diameter_mm = 1.27\n"
        ),
    )
    .expect("map");
    let imported = tmp.path().join("imported");
    let s = import_video(
        &video,
        &log,
        &ImportOptions {
            map: Some(map),
            out: imported.clone(),
            force: false,
        },
    )
    .expect("import");
    let d = s.report.clock.applied_offset_s;
    eprintln!(
        "video offset estimated {d:.3} s (true {VIDEO_START:.3} s), {} states, {} frames left out",
        s.report.stage_counts.values().sum::<usize>(),
        s.report.left_out.count
    );
    assert!(
        (d - VIDEO_START).abs() <= 0.5 / FPS,
        "offset {d} vs {VIDEO_START}"
    );
    import_common::same_sessions(&session, &imported);
    import_common::same_calibration(&session, &imported, tmp.path());
}
