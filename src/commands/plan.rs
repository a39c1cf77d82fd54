//! `truscal plan`: how many poses, and which spread, each stage needs for a target accuracy,
//! from simulated sessions (no images: true labels plus detection-like pixel noise).

use std::process::ExitCode;

use anyhow::Context;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use truscal_pipeline::calibrate::{calibrate, CalibrateOptions};
use truscal_pipeline::elevation::ElevationBeam;
use truscal_pipeline::session::load_session;
use truscal_pipeline::tracks::{TrackPoint, Tracks};
use truscal_pipeline::truth::{compare, load_truth};
use truscal_sim::{SimOptions, StageOptions};

/// Options of `truscal plan`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Target system error (MAE over all validation states), mm.
    #[arg(long, default_value_t = 0.3)]
    pub target_mm: f64,
    /// Simulated sessions per configuration (seeds 1000, 1001, ...).
    #[arg(long, default_value_t = 5)]
    pub seeds: u64,
    /// 1-sigma pixel noise added to the true labels (detection error), px.
    #[arg(long, default_value_t = 0.5)]
    pub pixel_noise_px: f64,
    /// No progress and no tables: only the result and the warning count.
    #[arg(long, short)]
    pub quiet: bool,
}

/// One configuration of the stages to try.
#[derive(Debug, Clone, Copy)]
struct Config {
    pivot_poses: usize,
    pivot_spread_deg: f64,
    probe_init: usize,
    probe_init_spread_deg: f64,
}

/// Figures of one configuration over the seeds: (mean, worst).
#[derive(Debug, Default)]
struct Figures {
    tip_mm: Vec<f64>,
    fov_mm: Vec<f64>,
    mae_mm: Vec<f64>,
    failed: usize,
}

fn mean_worst(v: &[f64]) -> (f64, f64) {
    if v.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    (
        v.iter().sum::<f64>() / v.len() as f64,
        v.iter().copied().fold(f64::MIN, f64::max),
    )
}

fn noisy(tracks: &Tracks, sigma_px: f64, seed: u64) -> anyhow::Result<Tracks> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let noise = Normal::new(0.0, sigma_px.max(0.0)).context("pixel noise")?;
    Ok(tracks
        .points()
        .iter()
        .map(|p| TrackPoint {
            uv: p
                .uv
                .map(|(u, v)| (u + noise.sample(&mut rng), v + noise.sample(&mut rng))),
            ..p.clone()
        })
        .collect())
}

fn run_config(cfg: Config, args: &Args) -> anyhow::Result<Figures> {
    let mut f = Figures::default();
    for i in 0..args.seeds {
        let seed = 1000 + i;
        let tmp = tempfile::tempdir().context("temporary folder")?;
        let stages = StageOptions {
            pivot_poses: cfg.pivot_poses,
            pivot_spread_deg: cfg.pivot_spread_deg,
            probe_init_s: cfg.probe_init,
            probe_init_t: cfg.probe_init,
            probe_init_spread_deg: cfg.probe_init_spread_deg,
            ..StageOptions::default()
        };
        let sim = SimOptions {
            seed,
            stages,
            write_images: false,
            ..SimOptions::default()
        };
        truscal_sim::simulate_session(&sim, tmp.path())?;
        let session = load_session(tmp.path())?;
        let (labels, _) = Tracks::from_session_labels(&session);
        let tracks = noisy(&labels, args.pixel_noise_px, seed)?;
        let opts = CalibrateOptions {
            accept_poor: true,
            // noisy true labels: no echo offsets to correct
            elevation: ElevationBeam::Off,
            ..CalibrateOptions::default()
        };
        match calibrate(&session, &tracks, &opts) {
            Ok(run) => {
                let truth = load_truth(&tmp.path().join("truth.json"))?;
                let sizes = truscal_pipeline::run::plane_sizes(&session);
                let t = compare(&run.calibration, &truth, &sizes);
                f.tip_mm.push(t.tip_mm);
                f.fov_mm
                    .push(t.planes.values().map(|p| p.fov_max_mm).fold(0.0, f64::max));
                f.mae_mm.push(run.overall_validation().mae_mm);
            }
            Err(_) => f.failed += 1,
        }
    }
    Ok(f)
}

/// Runs `truscal plan`.
pub fn run(args: &Args) -> anyhow::Result<ExitCode> {
    anyhow::ensure!(args.seeds > 0, "--seeds must be at least 1");
    let mut configs = Vec::new();
    for &(pivot_poses, pivot_spread_deg) in &[(8, 15.0), (15, 20.0), (30, 30.0)] {
        for &probe_init in &[6, 10, 15, 30] {
            configs.push(Config {
                pivot_poses,
                pivot_spread_deg,
                probe_init,
                probe_init_spread_deg: 20.0,
            });
        }
    }
    configs.push(Config {
        pivot_poses: 30,
        pivot_spread_deg: 10.0,
        probe_init: 30,
        probe_init_spread_deg: 20.0,
    });
    configs.push(Config {
        pivot_poses: 30,
        pivot_spread_deg: 30.0,
        probe_init: 30,
        probe_init_spread_deg: 5.0,
    });
    if !args.quiet {
        println!(
            "{}",
            super::summary::wrap(
                &format!(
                    "{} simulated sessions per configuration, {:.2} px detection noise, target system MAE {:.2} mm; spreads in deg, figures in mm (mean and worst over the seeds)",
                    args.seeds, args.pixel_noise_px, args.target_mm
                ),
                2
            )
        );
        println!("pivot        probe-init    tip_mm        FOV_mm        MAE_mm");
        println!("poses spread states spread   mean  worst   mean  worst   mean  worst fail meets");
    }
    let mut best: Option<(usize, Config)> = None;
    for cfg in configs {
        let f = run_config(cfg, args)?;
        let (tip, tip_w) = mean_worst(&f.tip_mm);
        let (fov, fov_w) = mean_worst(&f.fov_mm);
        let (mae, mae_w) = mean_worst(&f.mae_mm);
        let meets = f.failed == 0 && mae_w <= args.target_mm;
        if !args.quiet {
            println!(
                "{:>5} {:>6.0} {:>6} {:>6.0} {:>6.3} {:>6.3} {:>6.3} {:>6.3} {:>6.3} {:>6.3} {:>4} {:>5}",
                cfg.pivot_poses,
                cfg.pivot_spread_deg,
                cfg.probe_init,
                cfg.probe_init_spread_deg,
                tip,
                tip_w,
                fov,
                fov_w,
                mae,
                mae_w,
                f.failed,
                if meets { "yes" } else { "no" }
            );
        }
        let cost = cfg.pivot_poses + 2 * cfg.probe_init;
        if meets && best.is_none_or(|(c, _)| cost < c) {
            best = Some((cost, cfg));
        }
    }
    let verdict = match best {
        Some((_, c)) => format!(
            "smallest configuration meeting {:.2} mm on every seed: {} pivot poses over +-{:.0} deg, {} probe-init states per plane over +-{:.0} deg (default sweeps for the motion stages)",
            args.target_mm, c.pivot_poses, c.pivot_spread_deg, c.probe_init, c.probe_init_spread_deg
        ),
        None => format!("no configuration tried meets {:.2} mm on every seed", args.target_mm),
    };
    println!("\n{}", super::summary::wrap(&verdict, 2));
    super::summary::finish(0);
    Ok(ExitCode::SUCCESS)
}
