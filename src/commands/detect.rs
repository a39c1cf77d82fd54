//! `truscal detect`.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use truscal_geometry::Plane;
use truscal_pipeline::atomic::{check_outside_inputs, OutputDir};
use truscal_pipeline::detection::{
    detect_jobs, detect_sequence, detect_session_jobs_with, session_jobs, DetectJob, DetectOptions,
};
use truscal_pipeline::error::Warning;
use truscal_pipeline::evaluate::labelled_folder_with;
use truscal_pipeline::mha::SequenceReader;
use truscal_pipeline::overlay::overlay;
use truscal_pipeline::region::{
    prepare_regions, prepare_sequence_region, RegionEstimateOptions, RegionReport,
};
use truscal_pipeline::session::{load_frame, load_session_with, stage_of_session, Session};
use truscal_pipeline::tracks::Tracks;

use super::assumed::Assumed;
use super::progress::Bar;
use super::shared::SharedArgs;
use super::summary;

/// Options of `truscal detect`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// A session folder, one stage folder of a session, a folder of images with labels.csv,
    /// or a PLUS sequence file (.mha / .seq.mha).
    pub input: PathBuf,
    /// Output folder for tracks.csv (and overlays/).
    #[arg(long)]
    pub out: PathBuf,
    /// Detect in this plane only (required for a PLUS sequence).
    #[arg(long)]
    pub plane: Option<Plane>,
    /// T plane: return up to N separated spots per frame (e.g. 6 for a wire phantom).
    #[arg(long, default_value_t = 1)]
    pub max_spots: usize,
    /// T plane: fan apex "U,V" in pixels (default: session.toml's apex_px, else beams along +v).
    #[arg(long, value_parser = parse_pair)]
    pub apex: Option<(f64, f64)>,
    /// Echo-to-axis shift in pixels (default: needle radius / spacing from session.toml, else 0).
    #[arg(long, value_parser = parse_offset)]
    pub axis_offset_px: Option<f64>,
    /// Also write each frame with its detection drawn to OUT/overlays/.
    #[arg(long)]
    pub overlays: bool,
    /// Detect every frame on its own: do not search a sweep's gaps near the position the
    /// neighbouring frames predict, nor probe-init gaps near the tip pixel the robot's
    /// kinematics predict.
    #[arg(long)]
    pub independent_frames: bool,
    /// Do not estimate each plane's imaging region (the image data inside the screen's margins,
    /// a convex probe's fan): no T apex from the fan and no candidates removed near its edge.
    #[arg(long)]
    pub no_imaging_region: bool,
    #[command(flatten)]
    pub shared: SharedArgs,
}

fn parse_pair(s: &str) -> Result<(f64, f64), String> {
    let (a, b) = s
        .split_once(',')
        .ok_or_else(|| format!("expected U,V, got {s:?}"))?;
    let p = |t: &str| {
        t.trim()
            .parse::<f64>()
            .map_err(|e| format!("{t:?}: {e}"))
            .and_then(|x| finite(x, 1e7))
    };
    Ok((p(a)?, p(b)?))
}

/// `x` when finite and within `+-limit`.
fn finite(x: f64, limit: f64) -> Result<f64, String> {
    if x.is_finite() && x.abs() <= limit {
        Ok(x)
    } else {
        Err(format!("{x} is not a finite value within +-{limit}"))
    }
}

fn parse_offset(s: &str) -> Result<f64, String> {
    let x = s.trim().parse::<f64>().map_err(|e| format!("{s:?}: {e}"))?;
    finite(x, truscal_detect::MAX_AXIS_OFFSET_PX)
}

impl Args {
    fn apply(&self, mut o: DetectOptions) -> DetectOptions {
        o.plane = self.plane;
        o.t.max_spots = self.max_spots.max(1);
        o.associate.enabled &= !self.independent_frames;
        if let Some(a) = self.apex {
            o.t.apex_px = Some(a);
        }
        if let Some(off) = self.axis_offset_px {
            o.s.axis_offset_px = off;
            o.t.axis_offset_px = off;
        }
        o
    }

    fn region_options(&self) -> RegionEstimateOptions {
        RegionEstimateOptions {
            enabled: !self.no_imaging_region,
            ..RegionEstimateOptions::default()
        }
    }
}

/// The file a given T apex comes from, for the warning when it disagrees with the frames:
/// `session.toml` beside `input` (or one folder up, for a stage folder), else `input`.
fn apex_source(input: &Path, root: Option<&Path>) -> PathBuf {
    let toml = root.unwrap_or(input).join("session.toml");
    if toml.is_file() {
        toml
    } else {
        input.to_path_buf()
    }
}

/// What an input of `detect` or `evaluate` is, in a word for messages.
pub fn input_kind(p: &Path) -> &'static str {
    if is_sequence(p) {
        "sequence"
    } else if p.join("session.toml").is_file() {
        "session"
    } else if stage_of_session(p).is_some() {
        "stage folder"
    } else {
        "folder"
    }
}

fn is_sequence(p: &Path) -> bool {
    p.is_file() && p.extension().is_some_and(|e| e.eq_ignore_ascii_case("mha"))
}

/// What a labelled folder, a session or a stage folder gives to detect in.
struct FolderInput {
    jobs: Vec<DetectJob>,
    opts: DetectOptions,
    /// Problems found while reading.
    warnings: Vec<Warning>,
    /// The session, if the input is one or a stage of one.
    session: Option<Session>,
    /// The defaults assumed, where no session.toml applies.
    assumed: Option<Assumed>,
    /// The imaging regions estimated (and put into `opts`).
    region: Option<RegionReport>,
}

/// The frames named by a folder input, with their detector options: a stage folder of a
/// session (with the session's session.toml), a labelled folder (with its own session.toml, if
/// any), or a session.
fn folder_jobs(args: &Args) -> anyhow::Result<FolderInput> {
    let input = &args.input;
    if let Some((root, stage)) = stage_of_session(input) {
        let s = load_session_with(&root, &args.shared.read())?;
        let mut opts = args.apply(DetectOptions::for_session(&s.config));
        let jobs: Vec<DetectJob> = session_jobs(&s, opts.plane)
            .into_iter()
            .filter(|j| j.stage == stage)
            .collect();
        let mut warnings = s.warnings.clone();
        let source = apex_source(input, Some(&root));
        let region = prepare_regions(&jobs, &mut opts, &source, &args.region_options(), &mut warnings);
        return Ok(FolderInput {
            jobs,
            opts,
            warnings,
            session: Some(s),
            assumed: None,
            region,
        });
    }
    // A labelled folder (labels.csv at its root, which a session never has) may carry a
    // session.toml for spacing, apex and needle diameter.
    if input.join("labels.csv").is_file() {
        let mut set = labelled_folder_with(input, &args.shared.read())?;
        let mut opts = args.apply(set.detect_options());
        set.jobs.retain(|j| opts.plane.is_none_or(|p| p == j.plane));
        let source = apex_source(input, None);
        let region = prepare_regions(
            &set.jobs,
            &mut opts,
            &source,
            &args.region_options(),
            &mut set.warnings,
        );
        let assumed = (!input.join("session.toml").is_file()).then(|| {
            Assumed::without_session_toml(input, &opts, args.axis_offset_px.is_some(), args.apex.is_some())
        });
        return Ok(FolderInput {
            jobs: set.jobs,
            opts,
            warnings: set.warnings,
            session: None,
            assumed,
            region,
        });
    }
    if input.is_dir() && !input.join("session.toml").is_file() {
        anyhow::bail!(
            "{}: not a session (no session.toml), a stage folder of one (poses.csv, with \
             session.toml one folder up), a folder of images with labels.csv or a PLUS sequence \
             (.mha); see docs/format.md",
            input.display()
        );
    }
    let s = load_session_with(input, &args.shared.read())?;
    let mut opts = args.apply(DetectOptions::for_session(&s.config));
    let jobs = session_jobs(&s, opts.plane);
    let mut warnings = s.warnings.clone();
    let source = apex_source(input, None);
    let region = prepare_regions(&jobs, &mut opts, &source, &args.region_options(), &mut warnings);
    Ok(FolderInput {
        jobs,
        opts,
        warnings,
        session: Some(s),
        assumed: None,
        region,
    })
}

fn write_overlays(out: &OutputDir, tracks: &Tracks, jobs: &[DetectJob]) -> anyhow::Result<usize> {
    let mut n = 0;
    for job in jobs {
        let Ok(frame) = load_frame(&job.path) else {
            continue;
        };
        let key = truscal_pipeline::tracks::image_key(&job.image);
        let dets: Vec<(f64, f64)> = tracks
            .at_image(&job.stage, &key, job.plane)
            .filter_map(|p| p.uv)
            .collect();
        let name = format!(
            "overlays/{}/{}.png",
            job.stage.replace('/', "_"),
            overlay_stem(&key, job.plane)
        );
        save_overlay(out, &name, &frame, &dets)?;
        n += 1;
    }
    Ok(n)
}

/// An overlay's file name (without `.png`) for the frame at `key` (relative to its stage):
/// the key without its extension, `/` as `_`, led by the plane unless the key starts in the
/// plane's folder (`S/0003.png` -> `S_0003`, `0003.png` in T -> `T_0003`).
fn overlay_stem(key: &str, plane: Plane) -> String {
    let stem = Path::new(key).with_extension("");
    let stem = truscal_pipeline::tracks::image_key(&stem).replace('/', "_");
    if key.starts_with(&format!("{plane}/")) {
        stem
    } else {
        format!("{plane}_{stem}")
    }
}

/// `frame` with `dets` drawn, written to `name` (relative to the output folder; its folder is
/// created).
fn save_overlay(
    out: &OutputDir,
    name: &str,
    frame: &image::GrayImage,
    dets: &[(f64, f64)],
) -> anyhow::Result<()> {
    let path = out.claim(name)?;
    overlay(frame, None, dets)
        .save(&path)
        .with_context(|| format!("{}: cannot write overlay", path.display()))
}

/// Overlays of a PLUS sequence's frames, `overlays/<file name>/<plane>_<frame>.png`: the file
/// is streamed a second time (the detection pass keeps no frames); frames that could not be
/// read then (see the detection's warnings) get no overlay.
fn write_sequence_overlays(
    out: &OutputDir,
    tracks: &Tracks,
    input: &Path,
    plane: Plane,
) -> anyhow::Result<usize> {
    let reader = SequenceReader::open(input)?;
    let name = input
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let dir = format!("overlays/{}", name.replace(['/', '\\'], "_"));
    let mut n = 0;
    for (index, frame) in reader.enumerate() {
        let Ok(frame) = frame else { break };
        let id = i64::try_from(index).unwrap_or(i64::MAX);
        let dets: Vec<(f64, f64)> = tracks.at_frame(&name, id, plane).filter_map(|p| p.uv).collect();
        save_overlay(out, &format!("{dir}/{plane}_{index:04}.png"), &frame, &dets)?;
        n += 1;
    }
    Ok(n)
}

/// Runs `truscal detect`.
pub fn run(args: &Args) -> anyhow::Result<ExitCode> {
    let input = &args.input;
    if !input.exists() {
        anyhow::bail!("{}: no such file or folder", input.display());
    }
    if input.is_file() && !is_sequence(input) {
        anyhow::bail!(
            "{}: is a file, not a PLUS sequence (.mha); detect reads a session folder, a stage \
             folder of one, a folder of images with labels.csv, or a .mha file",
            input.display()
        );
    }
    check_outside_inputs(&args.out, &[(input_kind(input), input.as_path())])?;
    let out = OutputDir::prepare(&args.out, args.shared.force)?;
    let bar = Bar::new("detecting", args.shared.quiet);
    let (tracks, stats, mut warnings, assumed, jobs) = if is_sequence(input) {
        let plane = args
            .plane
            .context("a PLUS sequence holds one plane: say which with --plane S or --plane T")?;
        let mut opts = args.apply(DetectOptions::default());
        let mut warnings = Vec::new();
        let region = prepare_sequence_region(input, plane, &mut opts, &args.region_options(), &mut warnings);
        let assumed =
            Assumed::without_session_toml(input, &opts, args.axis_offset_px.is_some(), args.apex.is_some());
        let (tracks, mut stats, w) = detect_sequence(input, plane, &opts, &bar)?;
        warnings.extend(w);
        stats.region = region;
        (tracks, stats, warnings, Some(assumed), None)
    } else {
        let FolderInput {
            jobs,
            opts,
            mut warnings,
            session,
            assumed,
            region,
        } = folder_jobs(args)?;
        let (tracks, w, stats) = match &session {
            Some(s) => {
                let (t, w, st, assoc) = detect_session_jobs_with(s, &jobs, &opts, &bar);
                if !args.shared.quiet {
                    print!("{}", super::association::table(&assoc));
                }
                (t, w, st)
            }
            None => detect_jobs(&jobs, &opts, &bar),
        };
        warnings.extend(w);
        let mut stats = stats;
        stats.region = region;
        (tracks, stats, warnings, assumed, Some(jobs))
    };
    let path = out.write("tracks.csv", tracks.to_csv().as_bytes())?;
    if let Some(a) = &assumed {
        let file = a.write(&out)?;
        warnings.insert(0, a.warning(&file));
    }
    if args.overlays {
        let n = match (&jobs, args.plane) {
            (Some(jobs), _) => write_overlays(&out, &tracks, jobs)?,
            (None, Some(plane)) => write_sequence_overlays(&out, &tracks, input, plane)?,
            (None, None) => 0,
        };
        println!("{n} overlays written to {}", out.dir().join("overlays").display());
    }
    out.finish()?;
    for w in &warnings {
        eprintln!("warning: {w}");
    }
    if args.shared.stats {
        println!("{}", summary::detect_stats(&stats));
    }
    if let (Some(r), false) = (&stats.region, args.shared.quiet) {
        print!("{}", summary::region_lines(r, stats.masked));
    }
    println!(
        "{} frames, needle found in {}; wrote {}",
        stats.frames,
        stats.found,
        path.display()
    );
    summary::finish(warnings.len());
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod overlay_tests {
    use super::*;

    #[test]
    fn overlay_names_carry_the_plane_once_and_no_extension() {
        assert_eq!(overlay_stem("S/clean_00.png", Plane::S), "S_clean_00");
        assert_eq!(overlay_stem("T/0007.png", Plane::T), "T_0007");
        assert_eq!(overlay_stem("0007.png", Plane::T), "T_0007");
        assert_eq!(overlay_stem("frames/a/0001.bmp", Plane::S), "S_frames_a_0001");
    }
}
