//! Helpers shared by the reliability tests (`bad_frames`, `interrupt`, `repeatability`,
//! `bad_input`, and the first-hour tests):
//! rendered simulated sessions, folder copies, running `truscal calibrate`, reading its outputs.
#![allow(dead_code)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use truscal_sim::SimOptions;

/// Renders a simulated session with PNG frames into `CARGO_TARGET_TMPDIR/<name>` (removed first).
pub fn render_session(name: &str, opts: &SimOptions) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&dir);
    truscal_sim::simulate_session(opts, &dir).expect("simulate");
    dir
}

/// Copies the folder `src` into `dst` (created), recursively.
pub fn copy_dir(src: &Path, dst: &Path) {
    std::fs::create_dir_all(dst).expect("mkdir");
    for entry in std::fs::read_dir(src).expect("list") {
        let entry = entry.expect("entry");
        let to = dst.join(entry.file_name());
        if entry.file_type().expect("type").is_dir() {
            copy_dir(&entry.path(), &to);
        } else {
            std::fs::copy(entry.path(), &to).expect("copy");
        }
    }
}

/// `truscal calibrate SESSION --out OUT` plus `extra` arguments, with `env` set.
pub fn calibrate_cmd(session: &Path, out: &Path, extra: &[&str], env: &[(&str, &str)]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_truscal"));
    c.arg("calibrate").arg(session).arg("--out").arg(out).args(extra);
    for (k, v) in env {
        c.env(k, v);
    }
    c
}

/// Runs `truscal calibrate` (needle detection, the default) to completion.
pub fn calibrate(session: &Path, out: &Path, extra: &[&str], env: &[(&str, &str)]) -> Output {
    calibrate_cmd(session, out, extra, env)
        .output()
        .expect("run truscal")
}

/// The number N of the final `N warning(s)` line of stderr, when that is the last line.
pub fn summary_warnings(stderr: &str) -> Option<usize> {
    let last = stderr.lines().rev().find(|l| !l.trim().is_empty())?;
    last.trim().strip_suffix(" warning(s)")?.parse().ok()
}

/// The warnings printed (`warning: ...` lines, without the "... and K more" line) and K.
pub fn printed_warnings(stderr: &str) -> (Vec<String>, usize) {
    let mut lines = Vec::new();
    let mut more = 0;
    for l in stderr.lines() {
        let Some(w) = l.strip_prefix("warning: ") else {
            continue;
        };
        if let Some(rest) = w.strip_prefix("... and ") {
            more = rest
                .split_whitespace()
                .next()
                .and_then(|n| n.parse().ok())
                .expect("count of more warnings");
        } else {
            lines.push(w.to_string());
        }
    }
    (lines, more)
}

/// `calibration.json` of `out`, parsed.
pub fn read_json(out: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(out.join("calibration.json")).expect("calibration.json");
    serde_json::from_str(&text).expect("calibration.json parses")
}

/// One row of a `tracks.csv`: (u, v) or `None` when not found.
pub type TrackRow = Option<(f64, f64)>;

/// `tracks.csv` rows keyed by (stage, plane, image); several detections per image keep the first.
pub fn read_tracks(path: &Path) -> BTreeMap<(String, String, String), TrackRow> {
    let text = std::fs::read_to_string(path).expect("tracks.csv");
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().expect("header").split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).expect("column");
    let (cs, cp, ci, cu, cv) = (col("stage"), col("plane"), col("image"), col("u"), col("v"));
    let mut out = BTreeMap::new();
    for l in lines {
        let f: Vec<&str> = l.split(',').collect();
        let uv = match (f[cu], f[cv]) {
            ("", "") => None,
            (u, v) => Some((u.parse().expect("u"), v.parse().expect("v"))),
        };
        out.entry((f[cs].to_string(), f[cp].to_string(), f[ci].to_string()))
            .or_insert(uv);
    }
    out
}

/// The rows of a stage's `poses.csv` with an image of `plane` ("S" or "T"): (frame, line, image).
pub fn stage_images(session: &Path, stage: &str, plane: &str) -> Vec<(i64, usize, String)> {
    let text = std::fs::read_to_string(session.join(stage).join("poses.csv")).expect("poses.csv");
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().expect("header").split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).expect("column");
    let (cf, ci) = (
        col("frame"),
        col(if plane == "S" { "s_image" } else { "t_image" }),
    );
    lines
        .enumerate()
        .filter_map(|(i, l)| {
            let f: Vec<&str> = l.split(',').collect();
            let img = f.get(ci).copied().unwrap_or("");
            (!img.is_empty()).then(|| (f[cf].parse().expect("frame"), i + 2, img.to_string()))
        })
        .collect()
}

/// Shifts every pivot pose of `session` by +-3 mm alternately: an RMS of about 3 mm, over the
/// 1 mm limit, with no single outlier to reject (30 poses).
pub fn corrupt_pivot(session: &Path) {
    let path = session.join("pivot/poses.csv");
    let text = std::fs::read_to_string(&path).expect("read");
    let header: Vec<&str> = text.lines().next().expect("header").split(',').collect();
    let ix = header.iter().position(|h| *h == "right_x").expect("right_x");
    let lines: Vec<String> = text
        .lines()
        .enumerate()
        .map(|(i, l)| {
            if i == 0 {
                return l.to_string();
            }
            let mut f: Vec<String> = l.split(',').map(String::from).collect();
            let x: f64 = f[ix].parse().expect("number");
            f[ix] = format!("{:.4}", x + if i % 2 == 0 { 3.0 } else { -3.0 });
            f.join(",")
        })
        .collect();
    std::fs::write(path, lines.join("\n") + "\n").expect("write");
}
