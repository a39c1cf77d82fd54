//! `truscal simulate`.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use truscal_sim::{AppearanceMode, HardCaseOptions, SimOptions, StageOptions};

/// How the frames look (`--appearance`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Appearance {
    /// The simulator's fixed look.
    Clean,
    /// Every appearance factor drawn per session from the seed (see the README).
    Random,
}

impl From<Appearance> for AppearanceMode {
    fn from(a: Appearance) -> Self {
        match a {
            Appearance::Clean => AppearanceMode::Clean,
            Appearance::Random => AppearanceMode::Random,
        }
    }
}

/// Checks a `--stage-scale` value: finite, 0.05 to 1.
pub fn parse_stage_scale(s: &str) -> Result<f64, String> {
    let x = s.trim().parse::<f64>().map_err(|e| format!("{s:?}: {e}"))?;
    if (0.05..=1.0).contains(&x) {
        Ok(x)
    } else {
        Err(format!("{s:?}: expected a scale from 0.05 to 1"))
    }
}

/// Options of `truscal simulate`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Output session folder (created; must not exist or be empty unless --force).
    #[arg(long)]
    pub out: PathBuf,
    /// Seed of the truth, poses, noise and frames.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Fraction (0-1) of frames given each hard case (no needle, decoys, low contrast,
    /// heavy speckle, out of plane).
    #[arg(long, default_value_t = 0.0)]
    pub hard: f64,
    /// Also record T frames during probe-translation (the needle crosses the T plane).
    #[arg(long)]
    pub t_in_translation: bool,
    /// How the frames look: clean (the fixed look) or random (every appearance factor drawn
    /// from the seed; what was drawn goes to appearance.json).
    #[arg(long, value_enum, default_value_t = Appearance::Clean)]
    pub appearance: Appearance,
    /// Stage sizes: about this fraction (0.05-1) of the default frames per stage (fewer
    /// poses, longer sweep steps over the same ranges).
    #[arg(long, default_value_t = 1.0, value_parser = parse_stage_scale)]
    pub stage_scale: f64,
    /// Write poses and labels only, no PNG frames.
    #[arg(long)]
    pub no_images: bool,
    /// Write into an existing non-empty folder.
    #[arg(long)]
    pub force: bool,
    /// No progress and no tables: only the result and the warning count.
    #[arg(long, short)]
    pub quiet: bool,
}

impl Args {
    /// The simulator options these arguments select.
    pub fn sim_options(&self) -> anyhow::Result<SimOptions> {
        anyhow::ensure!(
            (0.0..=1.0).contains(&self.hard),
            "--hard must be between 0 and 1, got {}",
            self.hard
        );
        Ok(SimOptions {
            seed: self.seed,
            hard: HardCaseOptions::mixed(self.hard),
            t_frames_in_translation: self.t_in_translation,
            write_images: !self.no_images,
            appearance: self.appearance.into(),
            stages: if self.stage_scale < 1.0 {
                StageOptions::scaled(self.stage_scale)
            } else {
                StageOptions::default()
            },
            ..SimOptions::default()
        })
    }
}

/// Refuses a non-empty existing folder unless `force`.
pub fn check_out_dir(out: &std::path::Path, force: bool) -> anyhow::Result<()> {
    if let Ok(mut entries) = std::fs::read_dir(out) {
        anyhow::ensure!(
            force || entries.next().is_none(),
            "{}: folder exists and is not empty (use --force to write into it)",
            out.display()
        );
    }
    Ok(())
}

/// Runs `truscal simulate`.
pub fn run(args: &Args) -> anyhow::Result<ExitCode> {
    let opts = args.sim_options()?;
    check_out_dir(&args.out, args.force)?;
    let report = truscal_sim::simulate_session(&opts, &args.out)
        .with_context(|| format!("simulating into {}", args.out.display()))?;
    if !args.quiet {
        println!(
            "{} stages, {} frames written in {:.1} s (rendering {:.1} s)",
            report.stages.len(),
            report.images_written,
            report.elapsed.as_secs_f64(),
            report.render_elapsed.as_secs_f64()
        );
    }
    println!("session written to {}", args.out.display());
    super::summary::finish(0);
    Ok(ExitCode::SUCCESS)
}
