//! `truscal demo`: simulate a session, calibrate it, print the result against the truth.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context;
use truscal_pipeline::run::{run_calibration, RunOptions};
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
    /// Also print the detection's figures: frames/s, the time shares of decode and of S and T
    /// detection, each detector's time per frame and stage shares.
    #[arg(long)]
    pub stats: bool,
    /// No progress and no tables: only the warnings, the result and the warning count.
    #[arg(long, short)]
    pub quiet: bool,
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
    let say = |text: String| {
        if !args.quiet {
            println!("{}", summary::wrap(&text, 2));
        }
    };
    say(format!(
        "simulating a biplane TRUS calibration session (seed {}) into {}",
        args.seed,
        session_dir.display()
    ));
    let report = truscal_sim::simulate_session(&sim, &session_dir).context("simulating the demo session")?;
    say(format!(
        "{} stages, {} frames written in {:.1} s (rendering {:.1} s)",
        report.stages.len(),
        report.images_written,
        report.elapsed.as_secs_f64(),
        report.render_elapsed.as_secs_f64()
    ));
    let opts = RunOptions {
        force: true,
        ..RunOptions::default()
    };
    say(format!(
        "detecting the needle in every frame and calibrating into {}",
        cal_dir.display()
    ));
    let out = run_calibration(&session_dir, &cal_dir, &opts, &Bar::new("detecting", args.quiet))?;
    if let Some(st) = &out.detect_stats {
        if args.stats {
            println!("{}", summary::detect_stats(st));
        } else {
            say(summary::detect_line(st));
        }
    }
    if !args.quiet {
        print!("\n{}", summary::render(&out));
    }
    summary::print_warning_list(&out.warnings, 10, "calibration.json");
    let sys = out.run.overall_validation();
    println!(
        "\nsystem error over all validation states: MAE {:.3} mm, RMSE {:.3} mm,\n  SD {:.3} mm (n = {}); the paper: 0.80 +- 0.23 mm",
        sys.mae_mm, sys.rmse_mm, sys.sd_mm, sys.n
    );
    println!("calibration: {}", cal_dir.join("calibration.json").display());
    println!("report:      {}", cal_dir.join("report.html").display());
    println!("done in {:.1} s", started.elapsed().as_secs_f64());
    summary::finish(out.warnings.len());
    Ok(ExitCode::SUCCESS)
}
