//! `truscal evaluate`: detection accuracy against labels.

use std::collections::BTreeSet;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use truscal_pipeline::atomic::{check_outside_inputs, OutputDir};
use truscal_pipeline::detection::{detect_jobs, detect_session_jobs_with};
use truscal_pipeline::error::Warning;
use truscal_pipeline::evaluate::{
    evaluate, frames_csv, labelled_folder_with, labelled_session, LabelledSet, PlaneEvaluation,
};
use truscal_pipeline::overlay::overlay;
use truscal_pipeline::region::{prepare_regions, RegionEstimateOptions};
use truscal_pipeline::report::evaluation_figure;
use truscal_pipeline::session::{load_frame, load_session_with, stage_of_session, Session};

use super::assumed::Assumed;
use super::progress::Bar;
use super::shared::SharedArgs;
use super::summary;

/// Options of `truscal evaluate`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// A folder of images with labels.csv (and optionally session.toml), or a session folder
    /// whose stages carry labels.csv.
    pub dir: PathBuf,
    /// Folder for `frames.csv` (every frame's label, detection, error and outcome, worst
    /// first), `errors.svg` (each plane's error distribution) and the worst frames' overlays
    /// (label: green circle, detection: red cross); a non-empty folder needs --force.
    #[arg(long, default_value = "truscal-evaluate")]
    pub out: PathBuf,
    /// Overlays written per plane, worst first.
    #[arg(long, default_value_t = 8)]
    pub worst: usize,
    /// Compare two label passes instead of the detector with the labels: each labels.csv
    /// against the file NAME beside it (a second pass, `truscal label --labels-out NAME`).
    /// Prints the inter-observer error (px and mm) and writes passes.csv into --out.
    #[arg(long, value_name = "NAME")]
    pub compare_labels: Option<String>,
    #[command(flatten)]
    pub shared: SharedArgs,
}

fn mm(e: &PlaneEvaluation, px: f64) -> String {
    e.mm_per_px
        .map_or_else(|| "-".to_string(), |s| format!("{:.3}", px * s))
}

/// The evaluation tables, one row per plane: the counts (visible, found, rate, needle-free,
/// false positives, left out), then the errors (median, p95, max in px; median, p95 in mm).
pub fn table(evals: &[PlaneEvaluation]) -> String {
    let mut s = String::from("plane  visible  found    rate  needle-free  false-pos  left-out\n");
    for e in evals {
        s += &format!(
            "{:<6} {:>7} {:>6} {:>6.1}% {:>12} {:>10} {:>9}\n",
            e.plane.as_str(),
            e.visible,
            e.found,
            100.0 * e.found_rate(),
            e.needle_free,
            e.false_positives,
            e.left_out
        );
    }
    s += "plane  median_px  p95_px  max_px  median_mm  p95_mm\n";
    for e in evals {
        s += &format!(
            "{:<6} {:>9.3} {:>7.3} {:>7.2} {:>10} {:>7}\n",
            e.plane.as_str(),
            e.median_px,
            e.p95_px,
            e.max_px,
            mm(e, e.median_px),
            mm(e, e.p95_px),
        );
    }
    s
}

/// The figures per plane and stage, when the set has frames of more than one stage (a
/// session): a plane's stages differ in what the needle does (S: tip in the plane or seen
/// through the probe's sweep; T: tip ending in the plane, or the needle crossing it), and so in
/// their errors. One block per plane (`S plane by stage:`), a row per stage. Frames left out
/// count in no row (the figures are [`PlaneEvaluation::of_frames`] of the stage's frames).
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
    let w = stages.iter().map(|s| s.len()).max().unwrap_or(0).max(5);
    let mut s = String::new();
    for e in evals {
        s += &format!(
            "{} plane by stage:\n{:<w$} {:>7} {:>5} {:>6} {:>9} {:>6} {:>9}\n",
            e.plane, "stage", "visible", "found", "rate", "median_px", "p95_px", "false-pos"
        );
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
                "{:<w$} {:>7} {:>5} {:>6} {:>9} {:>6} {:>9}\n",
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

/// The labelled frames `dir` names, with the session they belong to (a session, or a stage
/// folder of one: then only that stage's frames), and the defaults assumed where no
/// session.toml applies (a labelled folder without one).
fn labelled_set(args: &Args) -> anyhow::Result<(Option<Session>, LabelledSet, Option<Assumed>)> {
    let read = args.shared.read();
    let dir = &args.dir;
    if let Some((root, stage)) = stage_of_session(dir) {
        let s = load_session_with(&root, &read)?;
        let mut set = labelled_session(&s);
        let keep: Vec<bool> = set.jobs.iter().map(|j| j.stage == stage).collect();
        let mut k = keep.iter();
        set.jobs.retain(|_| *k.next().unwrap_or(&false));
        let mut k = keep.iter();
        set.labels.retain(|_| *k.next().unwrap_or(&false));
        anyhow::ensure!(
            !set.jobs.is_empty(),
            "{}: stage {stage} has no labels.csv: nothing to evaluate against",
            dir.display()
        );
        return Ok((Some(s), set, None));
    }
    if dir.join("labels.csv").is_file() {
        let set = labelled_folder_with(dir, &read)?;
        let assumed = (!dir.join("session.toml").is_file())
            .then(|| Assumed::without_session_toml(dir, &set.detect_options(), false, false));
        return Ok((None, set, assumed));
    }
    if dir.is_dir() && !dir.join("session.toml").is_file() {
        anyhow::bail!(
            "{}: not a session (no session.toml), a stage folder of one (poses.csv, with \
             session.toml one folder up) or a folder of images with labels.csv; see docs/format.md",
            dir.display()
        );
    }
    let s = load_session_with(dir, &read)?;
    let set = labelled_session(&s);
    Ok((Some(s), set, None))
}

/// Runs `truscal evaluate`.
pub fn run(args: &Args) -> anyhow::Result<ExitCode> {
    if let Some(second) = &args.compare_labels {
        return super::passes::run(args, second);
    }
    let (session, set, mut assumed) = labelled_set(args)?;
    anyhow::ensure!(
        !set.jobs.is_empty(),
        "{}: no labelled frames found (no stage has a labels.csv)",
        args.dir.display()
    );
    check_outside_inputs(
        &args.out,
        &[(super::detect::input_kind(&args.dir), args.dir.as_path())],
    )?;
    let out = OutputDir::prepare(&args.out, args.shared.force)?;
    let mut opts = set.detect_options();
    let mut region_warnings = Vec::new();
    let toml = args.dir.join("session.toml");
    let source = if toml.is_file() { toml } else { args.dir.clone() };
    let region = prepare_regions(
        &set.jobs,
        &mut opts,
        &source,
        &RegionEstimateOptions::default(),
        &mut region_warnings,
    );
    if let Some(a) = assumed.as_mut() {
        // the T apex may now come from the fan
        *a = Assumed::without_session_toml(&args.dir, &opts, false, false);
    }
    let bar = Bar::new("detecting", args.shared.quiet);
    let (tracks, detect_warnings, stats) = match &session {
        Some(s) => {
            let (t, w, st, assoc) = detect_session_jobs_with(s, &set.jobs, &opts, &bar);
            if !args.shared.quiet {
                print!("{}", super::association::table(&assoc));
            }
            (t, w, st)
        }
        None => detect_jobs(&set.jobs, &opts, &bar),
    };
    let mut warnings: Vec<Warning> = set
        .warnings
        .iter()
        .chain(&region_warnings)
        .chain(&detect_warnings)
        .cloned()
        .collect();
    if let Some(a) = &assumed {
        let file = a.write(&out)?;
        warnings.insert(0, a.warning(&file));
    }
    let evals = evaluate(&set, &tracks);
    let figure = evaluation_figure(&evals);
    if let Err(why) = &figure {
        warnings.push(Warning::new(out.dir(), None, format!("no error figure: {why}")));
    }
    for w in &warnings {
        eprintln!("warning: {w}");
    }
    if args.shared.stats {
        println!("{}", summary::detect_stats(&stats));
    }
    if let (Some(r), false) = (&region, args.shared.quiet) {
        print!("{}", summary::region_lines(r, stats.masked));
    }
    if !args.shared.quiet {
        print!("{}", table(&evals));
        if let Some(t) = stage_table(&evals) {
            print!("{t}");
        }
    }
    let left_out: usize = evals.iter().map(|e| e.left_out).sum();
    if left_out > 0 {
        println!(
            "{left_out} labelled frame(s) left out (unreadable, or not their plane's frame\n  size; see the warnings): in no figure above"
        );
    }
    let csv_path = out.write("frames.csv", frames_csv(&evals).as_bytes())?;
    println!("every frame's outcome in {}", csv_path.display());
    if let Ok(svg) = figure {
        let path = out.write("errors.svg", svg.as_bytes())?;
        println!("error distribution per plane in {}", path.display());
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
            let path = out.claim(&name)?;
            img.save(&path)
                .with_context(|| format!("{}: cannot write overlay", path.display()))?;
            written += 1;
        }
    }
    out.finish()?;
    println!("{written} worst-frame overlays in {}", out.dir().display());
    summary::finish(warnings.len());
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
        assert!(t.starts_with("T plane by stage:\n"), "{t}");
        let row = |stage: &str| -> Vec<String> {
            t.lines()
                .find(|l| l.split_whitespace().next() == Some(stage))
                .unwrap_or_else(|| panic!("no {stage} row in\n{t}"))
                .split_whitespace()
                .map(str::to_string)
                .collect()
        };
        // stage, visible, found, rate, median, p95, false-pos
        assert_eq!(row("probe-init")[1..], ["3", "2", "66.7%", "2.000", "2.900", "0"]);
        assert_eq!(
            row("probe-rotation")[1..],
            ["1", "1", "100.0%", "0.500", "0.500", "1"]
        );
        let single = plane(vec![frame("sim", true, Some(1.0), false)]);
        assert!(stage_table(&[single]).is_none());
    }
}
