//! `truscal evaluate DIR --compare-labels NAME`: two label passes of the same frames against
//! each other (the inter-observer error), [`truscal_pipeline::label::compare`].

use std::process::ExitCode;

use truscal_pipeline::atomic::{check_outside_inputs, OutputDir};
use truscal_pipeline::label::compare::{compare_passes, passes_csv, PassAgreement};

use super::evaluate::Args;
use super::summary;

/// `x` with `prec` decimals, `-` when it is not a number (no frames to measure).
fn num(x: Option<f64>, prec: usize) -> String {
    match x {
        Some(v) if v.is_finite() => format!("{v:.prec$}"),
        _ => "-".to_string(),
    }
}

/// The agreement table, one row per plane: the counts, then the distances between the two
/// passes' points (median, p95, max in px; median, p95 in mm).
pub fn table(planes: &[PassAgreement]) -> String {
    let mut s = String::from("plane  both  both-none  one-needle  first-only  second-only\n");
    for p in planes {
        s += &format!(
            "{:<6} {:>4} {:>10} {:>11} {:>11} {:>12}\n",
            p.plane.as_str(),
            p.both,
            p.both_none,
            p.one_needle,
            p.first_only,
            p.second_only
        );
    }
    s += "plane  median_px  p95_px  max_px  median_mm  p95_mm\n";
    for p in planes {
        s += &format!(
            "{:<6} {:>9} {:>7} {:>7} {:>10} {:>7}\n",
            p.plane.as_str(),
            num(Some(p.median_px), 3),
            num(Some(p.p95_px), 3),
            num(Some(p.max_px), 2),
            num(p.mm(p.median_px), 3),
            num(p.mm(p.p95_px), 3),
        );
    }
    s
}

/// Runs `truscal evaluate DIR --compare-labels NAME`: prints the table and writes
/// `passes.csv` (every frame labelled in either pass, worst first) into `--out`.
pub fn run(args: &Args, second: &str) -> anyhow::Result<ExitCode> {
    let (planes, warnings) = compare_passes(&args.dir, second, &args.shared.read())?;
    check_outside_inputs(
        &args.out,
        &[(super::detect::input_kind(&args.dir), args.dir.as_path())],
    )?;
    let out = OutputDir::prepare(&args.out, args.shared.force)?;
    for w in &warnings {
        eprintln!("warning: {w}");
    }
    println!("inter-observer error: labels.csv (first) against {second} (second)");
    print!("{}", table(&planes));
    let path = out.write("passes.csv", passes_csv(&planes).as_bytes())?;
    out.finish()?;
    println!("every frame of both passes in {}", path.display());
    summary::finish(warnings.len());
    Ok(ExitCode::SUCCESS)
}
