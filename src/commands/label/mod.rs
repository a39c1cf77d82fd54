//! `truscal label`: a local page to mark and correct the needle-axis point of every frame,
//! with the detector's proposal to accept. The store (frames, proposals, saving) is
//! [`truscal_pipeline::label`]; the HTTP layer is [`server`], the JSON [`api`], the page the
//! files of `page/`, built into the binary.

pub mod api;
pub mod server;

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use truscal_geometry::Plane;
use truscal_pipeline::label::{LabelOptions, LabelState, LabelStore};
use truscal_pipeline::session::ReadOptions;

use super::progress::Bar;

/// Options of `truscal label`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// A session, one stage folder of a session, or a folder of images (PNG files in S/ and
    /// T/, or those of its labels.csv) with an optional session.toml.
    pub dir: PathBuf,
    /// Port on 127.0.0.1 (0: a free port chosen by the system). Only this machine can reach
    /// the page.
    #[arg(long, default_value_t = 0)]
    pub port: u16,
    /// Save into this file name in each stage folder (or the folder) instead of labels.csv:
    /// a second observer's pass, compared with `truscal evaluate DIR --compare-labels NAME`.
    /// labels.csv is neither shown nor changed.
    #[arg(long, value_name = "NAME")]
    pub labels_out: Option<String>,
    /// Take an unknown session.toml key that looks like a typo of a known one as any unknown
    /// key: ignored with a warning instead of an error.
    #[arg(long)]
    pub allow_unknown_keys: bool,
    /// No progress bar.
    #[arg(long, short)]
    pub quiet: bool,
}

/// Runs `truscal label`: opens the folder, runs the detector for the proposals, then serves
/// the page until the process is stopped (Ctrl+C); every change is saved when it is made.
pub fn run(args: &Args) -> anyhow::Result<ExitCode> {
    let opts = LabelOptions {
        labels_file: args.labels_out.clone().unwrap_or_else(|| "labels.csv".into()),
        read: ReadOptions {
            allow_unknown_keys: args.allow_unknown_keys,
        },
    };
    let (mut store, mut warnings) = LabelStore::open(&args.dir, &opts)?;
    let bar = Bar::new("proposals", args.quiet);
    let (w, stats) = store.propose(&bar);
    warnings.extend(w);
    for w in &warnings {
        eprintln!("warning: {w}");
    }
    let frames = store.frames();
    let count = |p: Plane| frames.iter().filter(|f| f.plane == p).count();
    let labelled = (0..frames.len())
        .filter(|&i| store.label(i) != LabelState::Absent)
        .count();
    println!(
        "{} frames (S {}, T {}), {labelled} labelled in {}; the detector proposes a point in {} of {}",
        frames.len(),
        count(Plane::S),
        count(Plane::T),
        store
            .files()
            .iter()
            .map(|f| f.name.as_str())
            .collect::<Vec<_>>()
            .join(", "),
        stats.found,
        stats.frames,
    );
    let http = tiny_http::Server::http(("127.0.0.1", args.port))
        .map_err(|e| anyhow::anyhow!("cannot serve on 127.0.0.1:{}: {e}", args.port))?;
    let port = http
        .server_addr()
        .to_ip()
        .map(|a| a.port())
        .context("the server has no IP address")?;
    println!("truscal label: open http://127.0.0.1:{port}/ (Ctrl+C stops; every change is saved at once)");
    if !warnings.is_empty() {
        println!("{} warning(s), see above", warnings.len());
    }
    use std::io::Write as _;
    let _ = std::io::stdout().flush();
    let mut app = server::App { store, port };
    server::serve(&http, &mut app);
    Ok(ExitCode::SUCCESS)
}
