//! `truscal evaluate`: detection accuracy against labels.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use truscal_pipeline::atomic::write_atomic;
use truscal_pipeline::atomic::OutputDir;
use truscal_pipeline::detection::detect_jobs;
use truscal_pipeline::evaluate::{evaluate, frames_csv, labelled_folder, labelled_session, PlaneEvaluation};
use truscal_pipeline::overlay::overlay;
use truscal_pipeline::report::evaluation_figure;
use truscal_pipeline::session::{load_frame, load_session};

use super::progress::Bar;
use super::summary;

/// Options of `truscal evaluate`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// A folder of images with labels.csv (and optionally session.toml), or a session folder
    /// whose stages carry labels.csv.
    pub dir: PathBuf,
    /// Folder for `frames.csv` (every frame's label, detection, error and outcome, worst
    /// first), `errors.svg` (each plane's error distribution) and the worst frames' overlays (label: green circle, detection: red cross);
    /// files of an earlier evaluation there are replaced.
    #[arg(long, default_value = "truscal-evaluate")]
    pub out: PathBuf,
    /// Overlays written per plane, worst first.
    #[arg(long, default_value_t = 8)]
    pub worst: usize,
    /// No progress bar.
    #[arg(long, short)]
    pub quiet: bool,
}

fn mm(e: &PlaneEvaluation, px: f64) -> String {
    e.mm_per_px
        .map_or_else(|| "-".to_string(), |s| format!("{:.3}", px * s))
}

/// The evaluation table, one row per plane.
pub fn table(evals: &[PlaneEvaluation]) -> String {
    let mut s = String::from(
        "plane  visible  found   rate   median_px  p95_px  max_px  median_mm  p95_mm  needle-free  false-pos  left-out\n",
    );
    for e in evals {
        s += &format!(
            "{:<6} {:>7} {:>6} {:>6.1}% {:>10.3} {:>7.3} {:>7.2} {:>10} {:>7} {:>12} {:>10} {:>9}\n",
            e.plane.as_str(),
            e.visible,
            e.found,
            100.0 * e.found_rate(),
            e.median_px,
            e.p95_px,
            e.max_px,
            mm(e, e.median_px),
            mm(e, e.p95_px),
            e.needle_free,
            e.false_positives,
            e.left_out
        );
    }
    s
}

/// Runs `truscal evaluate`.
pub fn run(args: &Args) -> anyhow::Result<ExitCode> {
    let set = if args.dir.join("labels.csv").is_file() {
        labelled_folder(&args.dir)?
    } else {
        labelled_session(&load_session(&args.dir)?)
    };
    anyhow::ensure!(
        !set.jobs.is_empty(),
        "{}: no labelled frames found",
        args.dir.display()
    );
    let opts = set.detect_options();
    let (tracks, warnings, stats) = detect_jobs(&set.jobs, &opts, &Bar::new("detecting", args.quiet));
    for w in set.warnings.iter().chain(&warnings) {
        eprintln!("warning: {w}");
    }
    let evals = evaluate(&set, &tracks);
    println!("{}", summary::detect_stats(&stats));
    print!("{}", table(&evals));
    let left_out: usize = evals.iter().map(|e| e.left_out).sum();
    if left_out > 0 {
        println!(
            "{left_out} labelled frame(s) left out (unreadable, or not their plane's frame size; see the warnings): in no figure above"
        );
    }
    let out = OutputDir::prepare(&args.out, true)?;
    let csv_path = out.path("frames.csv")?;
    write_atomic(&csv_path, frames_csv(&evals).as_bytes())?;
    println!("every frame's outcome in {}", csv_path.display());
    match evaluation_figure(&evals) {
        Ok(svg) => {
            let path = out.write("errors.svg", svg.as_bytes())?;
            println!("error distribution per plane in {}", path.display());
        }
        Err(why) => eprintln!("warning: no error figure: {why}"),
    }
    let mut written = 0;
    for e in &evals {
        // worst first; frames correctly left empty are not worth a picture
        let bad = e
            .frames
            .iter()
            .filter(|f| !f.left_out && (f.label.is_some() || f.detection.is_some()));
        for (rank, f) in bad.take(args.worst).enumerate() {
            let Ok(frame) = load_frame(&f.path) else { continue };
            let img = overlay(&frame, f.label, f.detection.as_slice());
            let err = f
                .error_px
                .map_or_else(|| "miss".to_string(), |x| format!("{x:.1}px"));
            // stage and image name (without its extension) identify the frame; stages such
            // as `validation/needle-translation` hold a path separator
            let image = f.image.strip_suffix(".png").unwrap_or(&f.image);
            let name = format!("worst_{}_{rank:02}_{}_{}_{}.png", e.plane, err, f.stage, image)
                .replace(['/', '\\'], "_");
            let path = out.path(&name)?;
            img.save(&path)
                .with_context(|| format!("{}: cannot write overlay", path.display()))?;
            written += 1;
        }
    }
    println!("{written} worst-frame overlays in {}", out.dir().display());
    Ok(ExitCode::SUCCESS)
}
