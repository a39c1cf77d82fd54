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
    /// Planning aid: poses and spread each stage needs for a target accuracy, from simulation.
    Plan(commands::plan::Args),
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
        Command::Plan(args) => commands::plan::run(&args),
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

fn main() -> ExitCode {
    restore_sigpipe();
    match run() {
        Ok(code) => code,
        Err(err) => {
            eprintln!("truscal: error: {err:#}");
            ExitCode::from(2)
        }
    }
}
