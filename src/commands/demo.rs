//! `truscal demo`: simulate a session, calibrate it, print the result against the truth.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context;
use truscal_pipeline::calibrate::CalibrateOptions;
use truscal_pipeline::run::{run_calibration, RunOptions, TrackSource};
use truscal_sim::SimOptions;

use super::progress::Bar;
use super::summary;

/// Options of `truscal demo`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Working folder: the session goes to OUT/session, the calibration to OUT/calibration.
    #[arg(long, default_value = "truscal-demo")]
    pub out: PathBuf,
    /// Seed of the simulated session.
    #[arg(long, default_value_t = 7)]
    pub seed: u64,
}

/// Runs `truscal demo` (replaces the previous demo's output in OUT).
pub fn run(args: &Args) -> anyhow::Result<ExitCode> {
    let started = Instant::now();
    let session_dir = args.out.join("session");
    let cal_dir = args.out.join("calibration");
    for d in [&session_dir, &cal_dir] {
        if d.exists() {
            std::fs::remove_dir_all(d)
                .with_context(|| format!("{}: cannot remove old demo output", d.display()))?;
        }
    }
    let sim = SimOptions {
        seed: args.seed,
        ..SimOptions::default()
    };
    println!(
        "simulating a biplane TRUS calibration session (seed {}) into {}",
        args.seed,
        session_dir.display()
    );
    let report = truscal_sim::simulate_session(&sim, &session_dir).context("simulating the demo session")?;
    println!(
        "{} stages, {} frames written in {:.1} s (rendering {:.1} s)",
        report.stages.len(),
        report.images_written,
        report.elapsed.as_secs_f64(),
        report.render_elapsed.as_secs_f64()
    );
    let opts = RunOptions {
        tracks: TrackSource::Detect,
        calibrate: CalibrateOptions::default(),
        force: true,
        independent_frames: false,
    };
    println!(
        "detecting the needle in every frame and calibrating into {}",
        cal_dir.display()
    );
    let out = run_calibration(&session_dir, &cal_dir, &opts, &Bar::new("detecting", false))?;
    if let Some(st) = &out.detect_stats {
        println!("{}", summary::detect_stats(st));
    }
    print!("\n{}", summary::render(&out));
    summary::print_warnings(&out, 10);
    let sys = out.run.overall_validation();
    println!(
        "\nsystem error over all validation states: MAE {:.3} mm, RMSE {:.3} mm, SD {:.3} mm (n = {}); paper: 0.80 +- 0.23 mm",
        sys.mae_mm, sys.rmse_mm, sys.sd_mm, sys.n
    );
    println!("calibration: {}", cal_dir.join("calibration.json").display());
    println!("report:      {}", cal_dir.join("report.html").display());
    println!("done in {:.1} s", started.elapsed().as_secs_f64());
    Ok(ExitCode::SUCCESS)
}
