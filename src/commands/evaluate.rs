//! `truscal evaluate`: detection accuracy against labels.

use std::collections::BTreeSet;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use truscal_pipeline::atomic::write_atomic;
use truscal_pipeline::atomic::OutputDir;
use truscal_pipeline::detection::{detect_jobs, detect_session_jobs_with};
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

/// The figures per plane and stage, when the set has frames of more than one stage (a
/// session): a plane's stages differ in what the needle does (S: tip in the plane or seen
/// through the probe's sweep; T: tip ending in the plane, or the needle crossing it), and so in
/// their errors. Frames left out count in no row (the figures are
/// [`PlaneEvaluation::of_frames`] of the stage's frames).
pub fn stage_table(evals: &[PlaneEvaluation]) -> Option<String> {
    let stages: BTreeSet<&str> = evals
        .iter()
        .flat_map(|e| e.frames.iter().map(|f| f.stage.as_str()))
        .collect();
    if stages.len() < 2 {
        return None;
    }
    let num = |x: f64, prec: usize| {
        if x.is_finite() {
            format!("{x:.prec$}")
        } else {
            "-".to_string()
        }
    };
    let mut s = String::from("by stage:\nplane  stage                          visible  found   rate   median_px  p95_px  false-pos\n");
    for e in evals {
        for stage in &stages {
            let frames = e.frames.iter().filter(|f| f.stage == *stage).cloned().collect();
            let st = PlaneEvaluation::of_frames(e.plane, frames, e.mm_per_px);
            if st.visible + st.needle_free == 0 {
                continue;
            }
            // (a stage of needle-free frames only has no rate and no errors: `-`)
            let rate = if st.visible == 0 {
                "-".to_string()
            } else {
                format!("{:.1}%", 100.0 * st.found_rate())
            };
            s += &format!(
                "{:<6} {:<30} {:>7} {:>6} {:>7} {:>10} {:>7} {:>10}\n",
                e.plane.as_str(),
                stage,
                st.visible,
                st.found,
                rate,
                num(st.median_px, 3),
                num(st.p95_px, 3),
                st.false_positives
            );
        }
    }
    Some(s)
}

/// Runs `truscal evaluate`.
pub fn run(args: &Args) -> anyhow::Result<ExitCode> {
    let session = if args.dir.join("labels.csv").is_file() {
        None
    } else {
        Some(load_session(&args.dir)?)
    };
    let set = match &session {
        None => labelled_folder(&args.dir)?,
        Some(s) => labelled_session(s),
    };
    anyhow::ensure!(
        !set.jobs.is_empty(),
        "{}: no labelled frames found",
        args.dir.display()
    );
    let opts = set.detect_options();
    let bar = Bar::new("detecting", args.quiet);
    let (tracks, warnings, stats) = match &session {
        Some(s) => {
            let (t, w, st, assoc) = detect_session_jobs_with(s, &set.jobs, &opts, &bar);
            print!("{}", super::association::table(&assoc));
            (t, w, st)
        }
        None => detect_jobs(&set.jobs, &opts, &bar),
    };
    for w in set.warnings.iter().chain(&warnings) {
        eprintln!("warning: {w}");
    }
    let evals = evaluate(&set, &tracks);
    println!("{}", summary::detect_stats(&stats));
    print!("{}", table(&evals));
    if let Some(t) = stage_table(&evals) {
        print!("{t}");
    }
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

#[cfg(test)]
mod tests {
    use super::*;
    use truscal_geometry::Plane;
    use truscal_pipeline::evaluate::FrameOutcome;

    fn frame(stage: &str, label: bool, error_px: Option<f64>, left_out: bool) -> FrameOutcome {
        FrameOutcome {
            stage: stage.into(),
            image: "T/0000.png".into(),
            path: "T/0000.png".into(),
            label: label.then_some((10.0, 10.0)),
            detection: error_px.map(|e| (10.0 + e, 10.0)),
            error_px: if label { error_px } else { None },
            chosen: None,
            left_out,
        }
    }

    fn plane(frames: Vec<FrameOutcome>) -> PlaneEvaluation {
        PlaneEvaluation::of_frames(Plane::T, frames, None)
    }

    /// One row per plane and stage with that stage's own counts and quantiles (frames left out
    /// in none); no table for a single stage.
    #[test]
    fn stage_rows_hold_each_stages_own_figures() {
        let e = plane(vec![
            frame("probe-init", true, Some(1.0), false),
            frame("probe-init", true, Some(3.0), false),
            frame("probe-init", true, None, false),
            frame("probe-init", true, None, true),
            frame("probe-rotation", true, Some(0.5), false),
            frame("probe-rotation", false, Some(2.0), false),
            frame("pivot-free", false, None, false),
        ]);
        let t = stage_table(std::slice::from_ref(&e)).expect("two stages");
        let row = |stage: &str| -> Vec<String> {
            t.lines()
                .find(|l| l.split_whitespace().nth(1) == Some(stage))
                .unwrap_or_else(|| panic!("no {stage} row in\n{t}"))
                .split_whitespace()
                .map(str::to_string)
                .collect()
        };
        // plane, stage, visible, found, rate, median, p95, false-pos
        assert_eq!(row("probe-init")[2..], ["3", "2", "66.7%", "2.000", "2.900", "0"]);
        assert_eq!(
            row("probe-rotation")[2..],
            ["1", "1", "100.0%", "0.500", "0.500", "1"]
        );
        let single = plane(vec![frame("sim", true, Some(1.0), false)]);
        assert!(stage_table(&[single]).is_none());
    }
}
