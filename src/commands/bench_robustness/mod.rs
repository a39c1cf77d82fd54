//! `truscal bench-robustness`: simulates sessions of randomised appearance, detects and
//! calibrates each as `truscal calibrate` does, and tabulates per session how detection and
//! calibration held against the truth.

mod figures;
mod table;

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use truscal_pipeline::atomic::write_atomic;
use truscal_pipeline::calibrate::CalibrateOptions;
use truscal_pipeline::detection::NoProgress;
use truscal_pipeline::run::{calibrate_detected, detect_session, RunOptions, TrackSource};
use truscal_pipeline::session::load_session;
use truscal_sim::{HardCaseOptions, SimOptions, StageOptions};

use super::simulate::{check_out_dir, parse_stage_scale, Appearance};
use figures::{SessionResult, Timing};

/// Options of `truscal bench-robustness`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Sessions to simulate and calibrate.
    #[arg(long, default_value_t = 8)]
    pub sessions: u64,
    /// Seed of the first session; the others follow (S, S+1, ..., S+N-1).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Folder for robustness.csv, robustness.json, warnings.txt, and the sessions
    /// (sessions/seed-N) and their calibrations (calibrations/seed-N: calibration.json,
    /// tracks.csv, report.html; only tracks.csv where the calibration failed), kept. Default: a
    /// new temporary folder for the tables (its path printed); sessions deleted after use.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Detect every frame on its own (no association of the candidates over each stage with
    /// the robot's kinematics), to see what the association adds.
    #[arg(long)]
    pub independent_frames: bool,
    /// Fraction (0-1) of frames given each hard case (no needle, decoys, low contrast, heavy
    /// speckle, out of plane).
    #[arg(long, default_value_t = 0.1)]
    pub hard: f64,
    /// How the frames look: random (every appearance factor drawn per session) or clean.
    #[arg(long, value_enum, default_value_t = Appearance::Random)]
    pub appearance: Appearance,
    /// Stage sizes: about this fraction (0.05-1) of the default frames per stage.
    #[arg(long, default_value_t = 1.0, value_parser = parse_stage_scale)]
    pub stage_scale: f64,
    /// Write into an existing non-empty --out folder (its earlier sessions are replaced).
    #[arg(long)]
    pub force: bool,
    /// No progress bar (warnings are still printed).
    #[arg(long, short)]
    pub quiet: bool,
}

impl Args {
    fn sim_options(&self, seed: u64) -> SimOptions {
        SimOptions {
            seed,
            hard: HardCaseOptions::mixed(self.hard),
            appearance: self.appearance.into(),
            stages: StageOptions::scaled(self.stage_scale),
            ..SimOptions::default()
        }
    }
}

/// A bar over the sessions on stderr (hidden when quiet or not a terminal).
fn session_bar(n: u64, quiet: bool) -> ProgressBar {
    let bar = ProgressBar::with_draw_target(Some(n), ProgressDrawTarget::hidden());
    if !quiet && std::io::stderr().is_terminal() {
        bar.set_draw_target(ProgressDrawTarget::stderr());
    }
    let style = ProgressStyle::with_template("[{bar:30}] {pos}/{len} sessions ({eta} left) {msg}")
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> ");
    bar.set_style(style);
    bar
}

/// Removes a folder of ours, warning (never failing) when it cannot.
fn remove(dir: &Path, bar: &ProgressBar) {
    if dir.exists() {
        if let Err(e) = std::fs::remove_dir_all(dir) {
            bar.suspend(|| eprintln!("warning: {}: cannot remove ({e})", dir.display()));
        }
    }
}

/// Simulates, detects and calibrates the session of `seed` in `work` (session and calibration
/// folders), measuring everything the table reports.
fn bench_one(
    args: &Args,
    seed: u64,
    work: &Path,
    bar: &ProgressBar,
) -> anyhow::Result<(SessionResult, Vec<String>)> {
    let session_dir = work.join("sessions").join(format!("seed-{seed}"));
    let cal_dir = work.join("calibrations").join(format!("seed-{seed}"));
    remove(&session_dir, bar);
    remove(&cal_dir, bar);
    let total = Instant::now();
    bar.set_message(format!("seed {seed}: simulating"));
    let report = truscal_sim::simulate_session(&args.sim_options(seed), &session_dir)
        .with_context(|| format!("simulating seed {seed} into {}", session_dir.display()))?;
    let simulate_s = total.elapsed().as_secs_f64();
    let session = load_session(&session_dir)?;
    bar.set_message(format!("seed {seed}: detecting"));
    let t = Instant::now();
    let (tracks, detect_warnings, stats) = detect_session(&session, args.independent_frames, &NoProgress);
    let detect_s = t.elapsed().as_secs_f64();
    let mut result = SessionResult::measure_detection(seed, &session, &tracks, &report)?;
    let mut warnings: Vec<String> = session
        .warnings
        .iter()
        .chain(&detect_warnings)
        .map(ToString::to_string)
        .collect();
    bar.set_message(format!("seed {seed}: calibrating"));
    let t = Instant::now();
    let opts = RunOptions {
        tracks: TrackSource::Detect,
        calibrate: CalibrateOptions::default(),
        force: true,
        independent_frames: args.independent_frames,
        ..RunOptions::default()
    };
    let mut all_warnings = session.warnings.clone();
    all_warnings.extend(detect_warnings);
    // (a failed calibration writes nothing: its tracks are kept for analysis all the same)
    let kept_tracks = tracks.clone();
    let root = session.root.clone();
    match calibrate_detected(session, &root, (tracks, all_warnings, stats), &cal_dir, &opts) {
        Ok(out) => {
            warnings = out.warnings.iter().map(ToString::to_string).collect();
            result.measure_calibration(&out.run, &report);
            // a calibration that fails its checks is not counted as calibrated (calibrate
            // exits 2 on it)
            if let Some(f) = out.run.failures.first() {
                result.failed(&format!("{} failed check(s): {f}", out.run.failures.len()));
            }
        }
        Err(e) => {
            result.failed(&e.to_string());
            std::fs::create_dir_all(&cal_dir)
                .with_context(|| format!("{}: cannot create", cal_dir.display()))?;
            kept_tracks.write_file(&cal_dir.join("tracks.csv"))?;
        }
    }
    result.warnings = warnings.len();
    result.seconds = Timing {
        simulate: simulate_s,
        detect: detect_s,
        calibrate: t.elapsed().as_secs_f64(),
        total: total.elapsed().as_secs_f64(),
    };
    result.appearance = report.appearance;
    Ok((result, warnings))
}

/// Runs `truscal bench-robustness`.
pub fn run(args: &Args) -> anyhow::Result<ExitCode> {
    anyhow::ensure!(args.sessions > 0, "--sessions must be at least 1");
    anyhow::ensure!(
        (0.0..=1.0).contains(&args.hard),
        "--hard must be between 0 and 1, got {}",
        args.hard
    );
    anyhow::ensure!(
        args.seed.checked_add(args.sessions - 1).is_some(),
        "--seed {} with --sessions {} runs past the largest seed",
        args.seed,
        args.sessions
    );
    let keep = args.out.is_some();
    let out = match &args.out {
        Some(dir) => {
            check_out_dir(dir, args.force)?;
            std::fs::create_dir_all(dir)
                .with_context(|| format!("{}: cannot create folder", dir.display()))?;
            dir.clone()
        }
        None => tempfile::Builder::new()
            .prefix("truscal-robustness-")
            .tempdir()
            .context("cannot create a temporary folder")?
            .keep(),
    };
    let bar = session_bar(args.sessions, args.quiet);
    let mut results = Vec::new();
    let mut warning_lines = Vec::new();
    for seed in args.seed..args.seed + args.sessions {
        let (result, warnings) = bench_one(args, seed, &out, &bar)?;
        if !warnings.is_empty() {
            bar.suspend(|| {
                eprintln!(
                    "warning: seed {seed}: {} warning(s) from loading, detection and calibration, listed in {}",
                    warnings.len(),
                    out.join("warnings.txt").display()
                )
            });
        }
        warning_lines.extend(warnings.into_iter().map(|w| format!("seed {seed}: {w}")));
        if !keep {
            remove(&out.join("sessions"), &bar);
            remove(&out.join("calibrations"), &bar);
        }
        results.push(result);
        bar.inc(1);
    }
    bar.finish_and_clear();
    let total = figures::Total::of(&results);
    println!("{}", table::render(&results, &total));
    let csv_path = out.join("robustness.csv");
    write_atomic(&csv_path, table::csv(&results).as_bytes())?;
    let json = serde_json::json!({
        "command": {
            "sessions": args.sessions,
            "seed": args.seed,
            "hard": args.hard,
            "appearance": format!("{:?}", args.appearance).to_lowercase(),
            "independent_frames": args.independent_frames,
            "stage_scale": args.stage_scale,
        },
        "total": total,
        "sessions": results,
    });
    let json_path = out.join("robustness.json");
    write_atomic(&json_path, serde_json::to_string_pretty(&json)?.as_bytes())?;
    write_atomic(
        &out.join("warnings.txt"),
        (warning_lines.join("\n") + "\n").as_bytes(),
    )?;
    println!("tables: {} and {}", csv_path.display(), json_path.display());
    if keep {
        println!(
            "sessions: {}, calibrations: {}",
            out.join("sessions").display(),
            out.join("calibrations").display()
        );
    }
    Ok(ExitCode::SUCCESS)
}
