//! `truscal calibrate`.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use std::io::Write as _;
use truscal_geometry::joint::JointOptions;
use truscal_pipeline::calibrate::{CalibrateOptions, SanityLimits};
use truscal_pipeline::corrections::DetectorOffset;
use truscal_pipeline::elevation::ElevationBeam;

use truscal_pipeline::run::{run_calibration, RunError, RunOptions, RunOutput, TrackSource};

use super::progress::Bar;
use super::shared::SharedArgs;
use super::summary;

/// Options of `truscal calibrate`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Session folders (each with session.toml), or folders holding several sessions.
    #[arg(required = true)]
    pub sessions: Vec<PathBuf>,
    /// Output folder (one session), or parent of one output folder per session.
    #[arg(long)]
    pub out: PathBuf,
    /// Calibrate from these pixel tracks (tracks.csv, or a labels-style file) instead of
    /// detecting the needle in the frames (the default).
    #[arg(long, conflicts_with = "labels")]
    pub tracks: Option<PathBuf>,
    /// Calibrate from each stage's labels.csv (true or hand-labelled pixels).
    #[arg(long)]
    pub labels: bool,
    /// Estimate the pixel spacing in probe-init even where session.toml gives it.
    #[arg(long)]
    pub estimate_spacing: bool,
    /// Write the calibration even when a stage's residuals exceed the sanity limits.
    #[arg(long)]
    pub accept_poor: bool,
    /// Largest acceptable pivot RMS residual, mm.
    #[arg(long, default_value_t = 1.0)]
    pub max_pivot_rms_mm: f64,
    /// Largest acceptable registration RMS residual, mm.
    #[arg(long, default_value_t = 2.0)]
    pub max_registration_rms_mm: f64,
    /// After the paper's sequential procedures, refine all parameters at once (robust loss,
    /// in-plane/elevation weighting) and report covariance, predicted mapping error and weakly
    /// determined parameters; the refined calibration is written.
    #[arg(long)]
    pub joint: bool,
    /// Standard deviation (not FWHM) of the T plane's elevation beam, mm: T-plane detections
    /// are shifted back by the echo offset a tilted needle shows in a beam this thick, then the
    /// session is calibrated again. Default: estimated from the probe-init/T registration (used
    /// when it lowers that RMS by 5 % or more, significantly). 0: no correction. Never applied
    /// with --labels, nor to a --tracks file without scores (labels).
    #[arg(long, value_name = "MM", value_parser = parse_sigma)]
    pub elevation_sigma_mm: Option<f64>,
    /// The S detections' offset along the needle, mm (positive: the echo of the tip ends short
    /// of the tip): every S detection is moved this far along the needle. Default: estimated
    /// from the probe-init/S registration across the needle (used when it lowers that RMS by
    /// 5 % or more with F >= 9). 0: no correction. Never applied with --labels, nor to a
    /// --tracks file without scores.
    #[arg(long, value_name = "MM", allow_negative_numbers = true)]
    pub s_tip_offset_mm: Option<f64>,
    /// The T detections' radial offset away from the fan's apex, mm (needs apex_px in
    /// session.toml). Default: estimated from probe-init/T. 0: no correction.
    #[arg(long, value_name = "MM", allow_negative_numbers = true)]
    pub t_radial_offset_mm: Option<f64>,
    /// When detecting: judge every frame on its own (no association of the frames' candidates
    /// over their stages with the robot's kinematics).
    #[arg(long, conflicts_with_all = ["tracks", "labels"])]
    pub independent_frames: bool,
    /// Print each step of a run on stderr as it begins, one line each, for scripts that follow
    /// a run: `step: load`, `step: detect` (then `step: frame K/N` per frame detected),
    /// `step: calibrate`, `step: write FILE` (tracks.csv, calibration.json, report.html).
    #[arg(long)]
    pub log_steps: bool,
    #[command(flatten)]
    pub shared: SharedArgs,
}

/// The session folders named by `paths`: each path that holds a session.toml, else its
/// sub-folders that do (sorted); a path that is neither is kept, for the session reader to say
/// what it is instead.
pub fn expand_sessions(paths: &[PathBuf]) -> anyhow::Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for p in paths {
        if p.join("session.toml").is_file()
            || !p.is_dir()
            || truscal_pipeline::session::stage_of_session(p).is_some()
        {
            out.push(p.clone());
            continue;
        }
        let mut subs: Vec<PathBuf> = std::fs::read_dir(p)
            .with_context(|| format!("{}: cannot list folder", p.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|s| s.join("session.toml").is_file())
            .collect();
        subs.sort();
        if subs.is_empty() {
            // Let the session reader report the missing session.toml with its path.
            out.push(p.clone());
        }
        out.extend(subs);
    }
    Ok(out)
}

fn session_name(p: &Path) -> String {
    p.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "session".into())
}

/// Runs `truscal calibrate`.
pub fn run(args: &Args) -> anyhow::Result<ExitCode> {
    let sessions = expand_sessions(&args.sessions)?;
    let source = match (&args.tracks, args.labels) {
        (Some(file), _) => TrackSource::File(file.clone()),
        (None, true) => TrackSource::Labels,
        (None, false) => TrackSource::Detect,
    };
    let opts = RunOptions {
        tracks: source,
        calibrate: CalibrateOptions {
            estimate_spacing: args.estimate_spacing,
            accept_poor: args.accept_poor,
            joint: args.joint.then(JointOptions::default),
            limits: SanityLimits {
                pivot_rms_mm: args.max_pivot_rms_mm,
                registration_rms_mm: args.max_registration_rms_mm,
                ..SanityLimits::default()
            },
            elevation: match args.elevation_sigma_mm {
                None => ElevationBeam::Estimate,
                Some(s) if s > 0.0 => ElevationBeam::SigmaMm(s),
                Some(_) => ElevationBeam::Off,
            },
            s_tip_offset: offset_option(args.s_tip_offset_mm),
            t_radial_offset: offset_option(args.t_radial_offset_mm),
            ..CalibrateOptions::default()
        },
        force: args.shared.force,
        read: args.shared.read(),
        independent_frames: args.independent_frames,
    };
    let single = sessions.len() == 1;
    // with several sessions an error says which; one session was named by the user
    let prefix = |s: &Path| {
        if single {
            String::new()
        } else {
            format!("{}: ", s.display())
        }
    };
    let mut failed = 0;
    let mut warnings = 0;
    let mut rows = vec!["session,status,n,mae_mm,rmse_mm,sd_mm,max_mm,warnings,output".to_string()];
    for session in &sessions {
        let out_dir = if single {
            args.out.clone()
        } else {
            args.out.join(session_name(session))
        };
        let bar = Bar::new("detecting", args.shared.quiet).with_steps(args.log_steps);
        if !args.shared.quiet {
            println!("== {}", session.display());
        }
        match run_calibration(session, &out_dir, &opts, &bar) {
            Ok(out) => {
                print_run(&out, args);
                summary::print_warning_list(&out.warnings, 20, "calibration.json");
                warnings += out.warnings.len();
                let sys = out.run.overall_validation();
                let status = match (out.run.failures.is_empty(), args.accept_poor) {
                    (true, _) => "ok",
                    (false, true) => "accepted-poor",
                    (false, false) => "failed-checks",
                };
                rows.push(format!(
                    "{},{status},{},{:.4},{:.4},{:.4},{:.4},{},{}",
                    csv_field(&session.display().to_string()),
                    sys.n,
                    sys.mae_mm,
                    sys.rmse_mm,
                    sys.sd_mm,
                    sys.max_mm,
                    out.warnings.len(),
                    csv_field(&out_dir.display().to_string())
                ));
                println!(
                    "{}: calibrated; system error MAE {:.3} mm, RMSE {:.3} mm (n = {})",
                    session.display(),
                    sys.mae_mm,
                    sys.rmse_mm,
                    sys.n,
                );
                if !out.run.failures.is_empty() {
                    let _ = std::io::stdout().flush();
                    let what: Vec<String> = out.run.failures.iter().map(|f| format!("  {f}")).collect();
                    if args.accept_poor {
                        eprintln!(
                            "truscal: warning: {}{} failed check(s), accepted (--accept-poor):\n{}",
                            prefix(session),
                            what.len(),
                            summary::wrap(&what.join("\n"), 4)
                        );
                    } else {
                        failed += 1;
                        eprintln!(
                            "truscal: error: {}{} failed check(s); calibration.json written with them under \"failures\" (accept with --accept-poor):\n{}",
                            prefix(session),
                            what.len(),
                            summary::wrap(&what.join("\n"), 4)
                        );
                    }
                }
                for line in summary::estimated_spacing(&out) {
                    println!("  {line}");
                }
                println!("  wrote {}", out_dir.join("calibration.json").display());
            }
            Err(RunError::Refused(r)) => {
                failed += 1;
                print_run(&r.output, args);
                summary::print_warning_list(&r.output.warnings, 20, "report.html");
                warnings += r.output.warnings.len();
                let _ = std::io::stdout().flush();
                eprintln!(
                    "truscal: error: {}calibration refused:\n{}\n  no calibration.json written; the stages and their residuals: {}",
                    prefix(session),
                    summary::wrap(&format!("  {}", r.reason), 2),
                    r.report.display()
                );
                rows.push(format!(
                    "{},refused,,,,,,{},{}",
                    csv_field(&session.display().to_string()),
                    r.output.warnings.len(),
                    csv_field(&r.reason)
                ));
            }
            Err(e) => {
                failed += 1;
                let _ = std::io::stdout().flush();
                eprintln!("truscal: error: {}{e}", prefix(session));
                rows.push(format!(
                    "{},failed,,,,,,,{}",
                    csv_field(&session.display().to_string()),
                    csv_field(&e.to_string())
                ));
            }
        }
    }
    if !single {
        let table = rows.join("\n") + "\n";
        std::fs::create_dir_all(&args.out)
            .with_context(|| format!("{}: cannot create folder", args.out.display()))?;
        let path = args.out.join("summary.csv");
        truscal_pipeline::atomic::write_atomic(&path, table.as_bytes())?;
        if !args.shared.quiet {
            println!("\n{}", table.replace(',', "\t"));
        }
        println!(
            "{} of {} sessions calibrated; summary in {}",
            sessions.len() - failed,
            sessions.len(),
            path.display()
        );
    }
    summary::finish(warnings);
    Ok(if failed == 0 {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(2)
    })
}

/// The run's figures, unless quiet: the detection line (or `--stats` figures), the imaging
/// regions and the tables.
fn print_run(out: &RunOutput, args: &Args) {
    if let Some(st) = &out.detect_stats {
        if args.shared.stats {
            println!("{}", summary::detect_stats(st));
        } else if !args.shared.quiet {
            println!("{}", summary::detect_line(st));
        }
        if let (Some(r), false) = (&st.region, args.shared.quiet) {
            print!("{}", summary::region_lines(r, st.masked));
        }
    }
    if !args.shared.quiet {
        print!("{}", summary::render(out));
    }
}

/// A CSV field, quoted when it holds a comma, quote or newline.
fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// A detector offset option: none given, estimated; 0, off; else the value, mm.
fn offset_option(mm: Option<f64>) -> DetectorOffset {
    match mm {
        None => DetectorOffset::Estimate,
        Some(0.0) => DetectorOffset::Off,
        Some(x) => DetectorOffset::Mm(x),
    }
}

/// A beam standard deviation: finite, 0 (off) up to 10 mm (no TRUS beam is thicker).
fn parse_sigma(s: &str) -> Result<f64, String> {
    let x = s.trim().parse::<f64>().map_err(|e| format!("{s:?}: {e}"))?;
    if (0.0..=10.0).contains(&x) {
        Ok(x)
    } else {
        Err(format!(
            "{s:?}: expected a standard deviation from 0 (off) to 10 mm"
        ))
    }
}
