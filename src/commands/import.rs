//! `truscal import`: a ROS 2 bag, a PLUS sequence or (feature `opencv`) a video with a pose log,
//! to a session folder that `truscal calibrate` reads as it is.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use truscal_pipeline::import::{ImportOptions, ImportSummary};

/// Options of `truscal import`.
#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(subcommand)]
    pub source: Source,
}

/// Options every importer shares.
#[derive(Debug, clap::Args)]
pub struct Common {
    /// MAP.toml: topics, frame ids, joint names, crops, stationary-window options (every key
    /// has a default; without it the defaults apply).
    #[arg(long)]
    pub map: Option<PathBuf>,
    /// The session folder to write (must not exist or be empty unless --force).
    #[arg(long)]
    pub out: PathBuf,
    /// Write into an existing non-empty folder.
    #[arg(long)]
    pub force: bool,
}

/// What to import.
#[derive(Debug, clap::Subcommand)]
pub enum Source {
    /// A ROS 2 bag (MCAP): flange poses (PoseStamped or TF), images (Image, CompressedImage),
    /// motors (JointState) and stage marks (String); states where the robot stands still.
    Mcap {
        /// The bag (.mcap).
        bag: PathBuf,
        #[command(flatten)]
        common: Common,
    },
    /// A tracked PLUS sequence (.mha): each frame's transform, ProbeRotation and ProbePosition.
    Plus {
        /// The sequence file.
        sequence: PathBuf,
        #[command(flatten)]
        common: Common,
    },
    /// A screen-capture video beside a CSV pose log (needs the `opencv` feature).
    Video {
        /// The video file.
        video: PathBuf,
        /// The pose log: time_s, left_*, right_* (mm, quaternions), needle_mm, probe_mm,
        /// probe_deg, and optionally stage.
        #[arg(long)]
        poses: PathBuf,
        #[command(flatten)]
        common: Common,
    },
}

fn options(c: &Common) -> ImportOptions {
    ImportOptions {
        map: c.map.clone(),
        out: c.out.clone(),
        force: c.force,
    }
}

fn print_summary(s: &ImportSummary, elapsed_s: f64, frames_read: Option<usize>) {
    for (stage, n) in &s.report.stage_counts {
        println!("  {stage}: {n} states");
    }
    println!(
        "clock: image offset {:.4} s applied ({})",
        s.report.clock.applied_offset_s, s.report.clock.method
    );
    if s.report.left_out.count > 0 {
        let why: Vec<String> = s
            .report
            .left_out
            .by_reason
            .iter()
            .map(|(r, n)| format!("{n} {r}"))
            .collect();
        println!("{} frames left out: {}", s.report.left_out.count, why.join("; "));
    }
    for n in &s.report.notes {
        println!("note: {n}");
    }
    if let Some(t) = &s.report.source.truncated {
        eprintln!(
            "truscal: warning: the recording ends early at byte {}{}: {}; kept what was read before",
            t.at_byte,
            t.last_time_s
                .map(|x| format!(" (last message at t = {x:.3} s)"))
                .unwrap_or_default(),
            t.message
        );
    }
    let rate = frames_read.map(|n| format!(", {:.0} frames/s read", n as f64 / elapsed_s.max(1e-9)));
    println!(
        "{} frames written in {elapsed_s:.2} s{}; session written to {} (see import.json)",
        s.frames_written,
        rate.unwrap_or_default(),
        s.session.display()
    );
}

/// Runs `truscal import`.
pub fn run(args: &Args) -> anyhow::Result<ExitCode> {
    let t0 = Instant::now();
    let summary = match &args.source {
        Source::Mcap { bag, common } => truscal_pipeline::import::mcap::import_mcap(bag, &options(common))?,
        Source::Plus { sequence, common } => {
            truscal_pipeline::import::plus::import_plus(sequence, &options(common))?
        }
        #[cfg(feature = "opencv")]
        Source::Video { video, poses, common } => {
            truscal_pipeline::import::video::import_video(video, poses, &options(common))?
        }
        #[cfg(not(feature = "opencv"))]
        Source::Video { .. } => anyhow::bail!(
            "truscal was built without video input: rebuild with `cargo build --release --features opencv` \
             (needs libopencv-dev, clang, libclang-dev)"
        ),
    };
    let read = summary.frames_written + summary.report.left_out.count;
    print_summary(&summary, t0.elapsed().as_secs_f64(), Some(read));
    Ok(ExitCode::SUCCESS)
}
