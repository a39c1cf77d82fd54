//! Helpers of the first-hour tests (`first_hour_input`, `first_hour_output`, issue 21): small
//! simulated sessions, running the CLI, reading its outputs.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use truscal_sim::{SimOptions, StageOptions, Sweep};

/// A simulated session without frames (labels and poses only: `calibrate --labels`).
pub fn labelled_session(dir: &Path, seed: u64) -> PathBuf {
    let s = dir.join(format!("s{seed}"));
    let opts = SimOptions {
        seed,
        write_images: false,
        ..SimOptions::default()
    };
    truscal_sim::simulate_session(&opts, &s).expect("simulate");
    s
}

/// A small rendered session (about 90 frames, every stage), made once per test binary in
/// `CARGO_TARGET_TMPDIR/<name>`; tests copy it before changing anything.
pub fn rendered_session(name: &str) -> &'static Path {
    static S: OnceLock<PathBuf> = OnceLock::new();
    S.get_or_init(|| {
        let sweep = |start, end, step| Sweep { start, end, step };
        let opts = SimOptions {
            seed: 77,
            stages: StageOptions {
                probe_init_s: 15,
                probe_init_t: 15,
                needle_sweep_mm: sweep(0.0, 50.0, 10.0),
                probe_sweep_mm: sweep(0.0, 60.0, 10.0),
                rotation_sweep_deg: sweep(-48.0, 48.0, 8.0),
                combined_states: 6,
                ..StageOptions::default()
            },
            ..SimOptions::default()
        };
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(name);
        let _ = std::fs::remove_dir_all(&dir);
        truscal_sim::simulate_session(&opts, &dir).expect("simulate");
        dir
    })
}

/// What a run of the CLI printed.
#[derive(Debug)]
pub struct Run {
    /// The exit code.
    pub code: Option<i32>,
    pub stdout: String,
    pub stderr: String,
}

impl Run {
    /// The last line of stderr, which counts the warnings.
    pub fn warning_count(&self) -> Option<usize> {
        self.stderr
            .lines()
            .last()?
            .strip_suffix(" warning(s)")?
            .parse()
            .ok()
    }

    /// The `warning: ` lines of stderr, without the prefix.
    pub fn warnings(&self) -> Vec<&str> {
        self.stderr
            .lines()
            .filter_map(|l| l.strip_prefix("warning: "))
            .collect()
    }
}

/// Runs `truscal` with `args` (strings and paths).
pub fn truscal<I, S>(args: I) -> Run
where
    I: IntoIterator<Item = S>,
    S: AsRef<std::ffi::OsStr>,
{
    let o = Command::new(env!("CARGO_BIN_EXE_truscal"))
        .args(args)
        .output()
        .expect("run truscal");
    Run {
        code: o.status.code(),
        stdout: String::from_utf8_lossy(&o.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&o.stderr).into_owned(),
    }
}

/// `truscal CMD INPUT [EXTRA...] --out OUT`.
pub fn run_on(cmd: &str, input: &Path, extra: &[&str], out: &Path) -> Run {
    let mut args: Vec<&std::ffi::OsStr> = vec![cmd.as_ref(), input.as_os_str()];
    args.extend(extra.iter().map(std::ffi::OsStr::new));
    args.push("--out".as_ref());
    args.push(out.as_os_str());
    truscal(args)
}

/// `calibration.json` of `out`, parsed.
pub fn json(out: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(out.join("calibration.json")).expect("calibration.json");
    serde_json::from_str(&text).expect("calibration.json parses")
}

/// Every file under `dir`, relative, sorted.
pub fn files(dir: &Path) -> Vec<String> {
    fn walk(root: &Path, dir: &Path, out: &mut Vec<String>) {
        let Ok(rd) = std::fs::read_dir(dir) else { return };
        for e in rd.flatten() {
            let p = e.path();
            if p.is_dir() {
                walk(root, &p, out);
            } else if let Ok(rel) = p.strip_prefix(root) {
                out.push(rel.display().to_string());
            }
        }
    }
    let mut out = Vec::new();
    walk(dir, dir, &mut out);
    out.sort();
    out
}

/// The median of `v` (NaN when empty).
pub fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    truscal_pipeline::evaluate::quantile(&v, 0.5)
}

/// One row of an evaluation's `frames.csv`.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameRow {
    pub stage: String,
    pub image: String,
    pub plane: String,
    pub outcome: String,
    pub error_px: Option<f64>,
    pub error_mm: Option<f64>,
}

/// `frames.csv` of an evaluation.
pub fn frames(out: &Path) -> Vec<FrameRow> {
    let text = std::fs::read_to_string(out.join("frames.csv")).expect("frames.csv");
    text.lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            FrameRow {
                stage: f[0].to_string(),
                image: f[1].to_string(),
                plane: f[2].to_string(),
                outcome: f[3].to_string(),
                error_px: f[8].parse().ok(),
                error_mm: f[9].parse().ok(),
            }
        })
        .collect()
}

/// Replaces line `n` (1-based) of a text file.
pub fn set_line(path: &Path, n: usize, f: impl Fn(&str) -> String) {
    let text = std::fs::read_to_string(path).expect("read");
    let lines: Vec<String> = text
        .lines()
        .enumerate()
        .map(|(i, l)| if i + 1 == n { f(l) } else { l.to_string() })
        .collect();
    std::fs::write(path, lines.join("\n") + "\n").expect("write");
}
