//! `truscal`: calibrate a robot-held biplane TRUS probe and needle from ultrasound images.
//!
//! The binary is thin: argument parsing and printing; the work is in the workspace's crates.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod commands;

/// Calibrate a robot-held biplane TRUS probe and needle from the ultrasound images.
#[derive(Debug, Parser)]
#[command(name = "truscal", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Write a synthetic calibration session with ground truth (truth.json, labels.csv).
    Simulate(commands::simulate::Args),
    /// Simulate a session and calibrate it end to end; print the parameters against the truth.
    Demo(commands::demo::Args),
    /// Calibrate one or more recorded sessions: calibration.json and tracks.csv per session.
    Calibrate(commands::calibrate::Args),
    /// Find the needle in every frame: tracks.csv (and overlays).
    Detect(commands::detect::Args),
    /// Detection accuracy against labels: error in px and mm, found rate, false positives.
    Evaluate(commands::evaluate::Args),
    /// Hand labels: a local page (127.0.0.1) to mark and correct the needle-axis point of
    /// every frame, the detector's proposal pre-placed; saves labels.csv at every change.
    Label(commands::label::Args),
    /// Planning aid: poses and spread each stage needs for a target accuracy, from simulation.
    Plan(commands::plan::Args),
    /// Robustness benchmark: simulate sessions of random appearance, detect and calibrate each,
    /// tabulate detection and calibration against the truth.
    BenchRobustness(commands::bench_robustness::Args),
    /// A recording (ROS 2 bag, PLUS sequence, video + pose log) to a session folder.
    Import(commands::import::Args),
    /// A calibration.json to where the user works: ROS 2 launch file, 3D Slicer, PLUS, JSON.
    Export(commands::export::Args),
}

fn run() -> anyhow::Result<ExitCode> {
    let cli = Cli::parse();
    match cli.command {
        Command::Simulate(args) => commands::simulate::run(&args),
        Command::Demo(args) => commands::demo::run(&args),
        Command::Calibrate(args) => commands::calibrate::run(&args),
        Command::Detect(args) => commands::detect::run(&args),
        Command::Evaluate(args) => commands::evaluate::run(&args),
        Command::Label(args) => commands::label::run(&args),
        Command::Plan(args) => commands::plan::run(&args),
        Command::BenchRobustness(args) => commands::bench_robustness::run(&args),
        Command::Import(args) => commands::import::run(&args),
        Command::Export(args) => commands::export::run(&args),
    }
}

/// A closed stdout (`truscal evaluate ... | head`) ends the process quietly, as it does any
/// Unix filter, instead of a panic in `println!`: Rust starts programs with SIGPIPE ignored.
fn restore_sigpipe() {
    #[cfg(unix)]
    // SAFETY: called first thing in `main`, before any other thread exists; SIG_DFL is a valid
    // disposition for SIGPIPE.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

/// The message of `err` and of its causes, each said once: the workspace's error types already
/// include their causes' text (in the user's words), so the chain stops at the first of them;
/// a cause whose text the message so far already holds is left out.
fn message(err: &anyhow::Error) -> String {
    let mut out = String::new();
    for cause in err.chain() {
        let text = cause.to_string();
        if out.contains(&text) {
            continue;
        }
        if !out.is_empty() {
            out.push_str(": ");
        }
        out.push_str(&text);
        let ours = cause.is::<truscal_pipeline::error::PipelineError>()
            || cause.is::<truscal_pipeline::run::RunError>()
            || cause.is::<truscal_pipeline::calibrate::CalibrateError>()
            || cause.is::<truscal_pipeline::mha::MhaError>()
            || cause.is::<truscal_sim::SimError>();
        if ours {
            break;
        }
    }
    out
}

fn main() -> ExitCode {
    restore_sigpipe();
    match run() {
        Ok(code) => code,
        Err(err) => {
            use std::io::Write as _;
            let _ = std::io::stdout().flush();
            eprintln!("truscal: error: {}", message(&err));
            ExitCode::from(2)
        }
    }
}
