//! Every sequential calibration stage survives 10 % wrong detections (decoys), end to end
//! without images: a simulated session's true labels plus 0.5 px Gaussian detection noise,
//! then in every calibration stage with images (probe-init S and T, needle-translation,
//! probe-translation, probe-rotation) 10 % of each plane's image tracks (at least one) are
//! replaced by a wrong detection, a random pixel 30-300 px from the true one inside the image
//! (what a decoy reflector gives). The validation stages are left clean: they have no outlier
//! rejection, so the system error is measured over uncorrupted validation tips.
//!
//! Tolerances are those of the pipeline issue (as in `end_to_end.rs`): tip <= 0.2 mm, S and T
//! image-to-flange reconstruction over the field of view <= 0.25 mm, needle position at 55 mm
//! <= 0.4 mm, system error MAE <= 0.3 mm, as reported and against the truth (its image side,
//! see `truth_common`). On 12 seeds, with the default options (LMedS start,
//! then k-sigma rejection) and decoys:
//! - every seed whose decoy-free run (same noise, no decoys) meets the tolerances meets them
//!   too (the 0.5 px noise alone brings some figures near their tolerance, e.g. a system MAE
//!   of 0.298 mm without decoys on seed 35), and at least 10 of the 12 are checked so;
//! - on every seed the decoys cost at most 0.1 mm in any figure over the decoy-free run;
//! - every decoy kept as an inlier has a residual under 1 mm (indistinguishable from a
//!   detection, e.g. moved along the needle's track, hence harmless).
//!
//! The alternatives are compared with the default rather than required to fail (they may
//! improve): with outlier handling disabled (`outlier_sigma = inf` in every solver, poor
//! stages accepted) the worst figure relative to its tolerance is worse than the default's on
//! every seed, and the former behaviour (k-sigma rejection started from the least-squares fit
//! of all points, `robust_start = false`) is nowhere better by more than 0.05 of a tolerance
//! and not better on average over the seeds. All figures are printed (`--nocapture`) for the
//! record.
//!
//! The rejected observations are listed: in `calibration.json` (each stage's `outliers`) and
//! in `report.html` (`table-outliers`, one row per rejected frame); over the 12 seeds at
//! least 90 % of the injected decoys are listed in both (measured 130 of 132, 0.985; the two
//! unlisted ones, on seed 37, are harmless decoys kept as inliers with residuals of 0.33 and
//! 0.08 mm).

mod truth_common;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use truscal_geometry::Plane;
use truscal_pipeline::calibrate::{calibrate, CalibrateOptions, CalibrationRun};
use truscal_pipeline::elevation::ElevationBeam;
use truscal_pipeline::report::{render_report, ReportOptions};
use truscal_pipeline::run::RunOutput;
use truscal_pipeline::session::{load_session, Session};
use truscal_pipeline::tracks::{TrackPoint, Tracks};
use truscal_pipeline::truth::{compare, load_truth};
use truscal_sim::SimOptions;

/// Fraction of each calibration stage's image tracks (per plane) replaced by decoys.
const DECOY_FRACTION: f64 = 0.1;

/// Simulated sessions (seeds not used elsewhere).
const SEEDS: [u64; 12] = [31, 32, 33, 34, 35, 36, 37, 38, 39, 40, 41, 42];

/// Stage folders whose tracks are corrupted (every sequential procedure with images).
const CORRUPTED_STAGES: [&str; 4] = [
    "probe-init",
    "needle-translation",
    "probe-translation",
    "probe-rotation",
];

/// A replaced track point.
#[derive(Debug, Clone, Copy)]
struct Decoy {
    stage: &'static str,
    frame: i64,
    plane: Plane,
}

/// The figures the assertions look at.
#[derive(Debug, Clone, Copy)]
struct Figures {
    tip_mm: f64,
    fov_s_mm: f64,
    fov_t_mm: f64,
    needle_at_55_mm: f64,
    mae_mm: f64,
    /// The system error's image side against the truth (see `truth_common`), MAE mm.
    truth_mae_mm: f64,
    /// Validation tips the MAE is over.
    n: usize,
}

impl Figures {
    /// Each figure with its tolerance (mm).
    fn checks(&self) -> [(&'static str, f64, f64); 6] {
        [
            ("tip", self.tip_mm, 0.2),
            ("S FOV", self.fov_s_mm, 0.25),
            ("T FOV", self.fov_t_mm, 0.25),
            ("needle at 55 mm", self.needle_at_55_mm, 0.4),
            ("system MAE", self.mae_mm, 0.3),
            ("system error against the truth", self.truth_mae_mm, 0.3),
        ]
    }

    /// The tolerances this test holds the calibration to; `None` when all are met, else the
    /// first one missed.
    fn missed(&self) -> Option<String> {
        self.checks()
            .iter()
            // `x <= tol` is false for NaN: a NaN figure misses.
            .find(|(_, x, tol)| {
                !matches!(
                    x.partial_cmp(tol),
                    Some(std::cmp::Ordering::Less | std::cmp::Ordering::Equal)
                )
            })
            .map(|(name, x, tol)| format!("{name} {x:.3} mm > {tol}"))
    }

    /// The largest figure relative to its tolerance (above 1: a tolerance missed; NaN counts
    /// as infinite).
    fn worst_ratio(&self) -> f64 {
        self.checks()
            .iter()
            .map(|(_, x, tol)| if x.is_nan() { f64::INFINITY } else { x / tol })
            .fold(0.0, f64::max)
    }

    fn line(&self) -> String {
        format!(
            "tip {:.3} mm, FOV S/T {:.3}/{:.3} mm, needle@55 {:.3} mm, system MAE {:.3} mm over {} clean tips \
             ({:.3} mm against the truth)",
            self.tip_mm, self.fov_s_mm, self.fov_t_mm, self.needle_at_55_mm, self.mae_mm, self.n, self.truth_mae_mm
        )
    }
}

/// A pixel `30-300 px` from `uv` in a random direction, inside a `w x h` image.
fn decoy_pixel(rng: &mut ChaCha8Rng, uv: (f64, f64), (w, h): (u32, u32)) -> (f64, f64) {
    let (w, h) = (f64::from(w) - 1.0, f64::from(h) - 1.0);
    for _ in 0..1000 {
        let a = rng.random_range(0.0..std::f64::consts::TAU);
        let d = rng.random_range(30.0..300.0);
        let (u, v) = (uv.0 + d * a.cos(), uv.1 + d * a.sin());
        if (0.0..=w).contains(&u) && (0.0..=h).contains(&v) {
            return (u, v);
        }
    }
    panic!("no in-image decoy pixel 30-300 px from {uv:?} in a {w} x {h} image");
}

/// The labels with 0.5 px noise, and `fraction` of each corrupted stage's image tracks (per
/// plane, at least one unless `fraction` is 0) replaced by decoys; also how many were
/// replaced. The noise does not depend on `fraction`.
fn corrupted_tracks(labels: &Tracks, seed: u64, sim: &SimOptions, fraction: f64) -> (Tracks, Vec<Decoy>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xdec0);
    let noise = Normal::new(0.0, 0.5).expect("sigma");
    let mut points: Vec<TrackPoint> = labels
        .points()
        .iter()
        .map(|p| TrackPoint {
            uv: p
                .uv
                .map(|(u, v)| (u + noise.sample(&mut rng), v + noise.sample(&mut rng))),
            ..p.clone()
        })
        .collect();
    let mut replaced = Vec::new();
    if fraction <= 0.0 {
        return (points.into_iter().collect(), replaced);
    }
    for stage in CORRUPTED_STAGES {
        for plane in Plane::ALL {
            let idx: Vec<usize> = points
                .iter()
                .enumerate()
                .filter(|(_, p)| p.stage == stage && p.plane == plane && p.uv.is_some())
                .map(|(i, _)| i)
                .collect();
            if idx.is_empty() {
                continue;
            }
            let k = ((fraction * idx.len() as f64).round() as usize).max(1);
            let mut chosen: Vec<usize> = Vec::new();
            while chosen.len() < k {
                let i = idx[rng.random_range(0..idx.len())];
                if !chosen.contains(&i) {
                    chosen.push(i);
                }
            }
            let size = match plane {
                Plane::S => (sim.s_plane.width_px, sim.s_plane.height_px),
                Plane::T => (sim.t_plane.width_px, sim.t_plane.height_px),
            };
            for i in chosen {
                if let Some(uv) = points[i].uv {
                    points[i].uv = Some(decoy_pixel(&mut rng, uv, size));
                    replaced.push(Decoy {
                        stage,
                        frame: points[i].frame,
                        plane,
                    });
                }
            }
        }
    }
    (points.into_iter().collect(), replaced)
}

fn figures(
    sim: &SimOptions,
    session: &Session,
    tracks: &Tracks,
    opts: &CalibrateOptions,
    dir: &std::path::Path,
) -> (Figures, CalibrationRun) {
    // labels with noise: no echo offsets to correct
    let opts = &CalibrateOptions {
        elevation: ElevationBeam::Off,
        ..opts.clone()
    };
    let run = calibrate(session, tracks, opts).expect("calibrate");
    let truth = load_truth(&dir.join("truth.json")).expect("truth.json");
    let sizes = truscal_pipeline::run::plane_sizes(session);
    let t = compare(&run.calibration, &truth, &sizes);
    let fov = |p: Plane| t.planes.get(&p).map_or(f64::NAN, |c| c.fov_max_mm);
    let sys = run.overall_validation();
    let f = Figures {
        tip_mm: t.tip_mm,
        fov_s_mm: fov(Plane::S),
        fov_t_mm: fov(Plane::T),
        needle_at_55_mm: t.needle_at_55_mm,
        mae_mm: sys.mae_mm,
        truth_mae_mm: truth_common::image_mae_mm(&truth_common::validation_against_truth(sim, session, &run)),
        n: sys.n,
    };
    (f, run)
}

/// The decoys a run kept as inliers, with their residuals (mm).
fn kept_decoys(run: &CalibrationRun, decoys: &[Decoy]) -> Vec<(Decoy, f64)> {
    decoys
        .iter()
        .filter_map(|d| {
            let stage = run
                .stages
                .iter()
                .find(|s| s.name == d.stage || s.name == format!("{}/{}", d.stage, d.plane))?;
            let o = stage
                .observations
                .iter()
                .find(|o| o.frame == d.frame && o.plane == Some(d.plane))?;
            o.inlier.then_some((*d, o.residual_mm))
        })
        .collect()
}

/// The decoys listed as outliers in `calibration.json` (stage `outliers`) and in the report's
/// `table-outliers` (a row with the stage and frame): `(listed in the JSON, listed in the
/// report)`.
fn listed_decoys(
    run: &CalibrationRun,
    session: &Session,
    tracks: &Tracks,
    decoys: &[Decoy],
) -> (usize, usize) {
    let json = serde_json::to_value(run.to_json()).expect("calibration.json");
    let out = RunOutput {
        session: session.clone(),
        tracks: tracks.clone(),
        run: run.clone(),
        truth: None,
        warnings: Vec::new(),
        written: Vec::new(),
        detect_stats: None,
        refused: None,
    };
    let html = render_report(
        &out,
        &ReportOptions {
            thumbnails: 0,
            ..ReportOptions::default()
        },
    )
    .expect("report");
    let start = html.find("id=\"table-outliers\"").expect("outlier table");
    let table = &html[start..start + html[start..].find("</table>").expect("table end")];
    let (mut in_json, mut in_html) = (0, 0);
    for d in decoys {
        let Some(stage) = run
            .stages
            .iter()
            .find(|s| s.name == d.stage || s.name == format!("{}/{}", d.stage, d.plane))
        else {
            continue;
        };
        let listed = json["stages"][&stage.name]["outliers"]
            .as_array()
            .is_some_and(|a| a.iter().any(|f| f.as_i64() == Some(d.frame)));
        in_json += usize::from(listed);
        let row = format!("<th scope=\"row\">{}</th><td>{}</td>", stage.name, d.frame);
        in_html += usize::from(table.contains(&row));
    }
    (in_json, in_html)
}

/// Every solver's rejection disabled (`outlier_sigma = inf`), poor stages accepted.
fn no_outlier_handling() -> CalibrateOptions {
    let mut o = CalibrateOptions {
        accept_poor: true,
        ..CalibrateOptions::default()
    };
    o.pivot.outlier_sigma = f64::INFINITY;
    o.registration.outlier_sigma = f64::INFINITY;
    o.line.outlier_sigma = f64::INFINITY;
    o.circle.outlier_sigma = f64::INFINITY;
    o
}

/// The former behaviour: k-sigma rejection started from the least-squares fit of all points.
fn least_squares_start() -> CalibrateOptions {
    let mut o = CalibrateOptions {
        accept_poor: true,
        ..CalibrateOptions::default()
    };
    o.pivot.robust_start = false;
    o.registration.robust_start = false;
    o.line.robust_start = false;
    o.circle.robust_start = false;
    o
}

#[test]
fn ten_percent_decoys_in_every_stage_are_survived_best_with_outlier_handling() {
    let mut failures = Vec::new();
    let mut former_missed = 0;
    let mut ratio_sum = [0.0_f64; 2];
    let mut checked = 0;
    let (mut total_decoys, mut listed_json, mut listed_html) = (0, 0, 0);
    for seed in SEEDS {
        let tmp = tempfile::tempdir().expect("tempdir");
        let dir = tmp.path();
        let sim = SimOptions {
            seed,
            write_images: false,
            ..SimOptions::default()
        };
        truscal_sim::simulate_session(&sim, dir).expect("simulate");
        let session = load_session(dir).expect("load session");
        let (labels, _) = Tracks::from_session_labels(&session);
        let (clean, none) = corrupted_tracks(&labels, seed, &sim, 0.0);
        let (tracks, decoys) = corrupted_tracks(&labels, seed, &sim, DECOY_FRACTION);
        // probe-init S and T (30 each: 3 + 3), needle-translation (12: 1),
        // probe-translation (14: 1), probe-rotation (33: 3), plus any T frames of the
        // translation stages.
        assert!(none.is_empty());
        let replaced = decoys.len();
        assert!(replaced >= 11, "seed {seed}: only {replaced} decoys");

        let (baseline, _) = figures(&sim, &session, &clean, &CalibrateOptions::default(), dir);
        let (robust, robust_run) = figures(&sim, &session, &tracks, &CalibrateOptions::default(), dir);
        let (former, _) = figures(&sim, &session, &tracks, &least_squares_start(), dir);
        let (off, _) = figures(&sim, &session, &tracks, &no_outlier_handling(), dir);
        let missed = |f: &Figures| f.missed().map_or(String::new(), |m| format!("  [misses: {m}]"));
        eprintln!("seed {seed}, {replaced} decoys:");
        eprintln!("  no decoys (0.5 px noise only), defaults:  {}", baseline.line());
        eprintln!(
            "  outlier handling (LMedS start + k-sigma): {}{}",
            robust.line(),
            missed(&robust)
        );
        eprintln!(
            "  k-sigma from least squares (former):      {}{}",
            former.line(),
            missed(&former)
        );
        eprintln!(
            "  no outlier handling:                      {}{}",
            off.line(),
            missed(&off)
        );
        let kept = kept_decoys(&robust_run, &decoys);
        eprintln!("  decoys kept as inliers (stage, frame, plane, residual mm): {kept:?}");
        let (j, h) = listed_decoys(&robust_run, &session, &tracks, &decoys);
        eprintln!("  decoys listed as outliers: {j} of {replaced} in calibration.json, {h} in report.html");
        total_decoys += replaced;
        listed_json += j;
        listed_html += h;
        former_missed += usize::from(former.missed().is_some());
        if robust.n < 40 {
            failures.push(format!("seed {seed}: only {} validation tips", robust.n));
        }
        // A kept decoy must be one the fit cannot tell from a detection (e.g. moved along the
        // needle's track), hence harmless: every grossly inconsistent one is rejected.
        for (d, e) in &kept {
            if e.partial_cmp(&1.0) != Some(std::cmp::Ordering::Less) {
                failures.push(format!("seed {seed}: decoy {d:?} kept with residual {e:.3} mm"));
            }
        }
        // Absolute tolerances wherever the decoy-free run meets them (the noise alone could
        // cost one) ...
        if baseline.missed().is_none() {
            checked += 1;
            if let Some(why) = robust.missed() {
                failures.push(format!(
                    "seed {seed}: with outlier handling {why} ({})",
                    robust.line()
                ));
            }
        }
        // ... and on every seed the decoys cost at most 0.1 mm in any figure.
        let cost = [
            robust.tip_mm - baseline.tip_mm,
            robust.fov_s_mm - baseline.fov_s_mm,
            robust.fov_t_mm - baseline.fov_t_mm,
            robust.needle_at_55_mm - baseline.needle_at_55_mm,
            robust.mae_mm - baseline.mae_mm,
            robust.truth_mae_mm - baseline.truth_mae_mm,
        ];
        if !cost.iter().all(|c| *c <= 0.1) {
            failures.push(format!(
                "seed {seed}: decoys cost {cost:.3?} mm over the decoy-free run"
            ));
        }
        // The alternatives are compared with the default, not required to fail: without
        // outlier handling the worst figure (relative to its tolerance) is worse on every
        // seed, and k-sigma rejection from the least-squares fit is nowhere better by more
        // than 0.05 of a tolerance.
        let (r, f, o) = (robust.worst_ratio(), former.worst_ratio(), off.worst_ratio());
        if o <= r {
            failures.push(format!(
                "seed {seed}: without outlier handling worst/tolerance {o:.3}, with {r:.3} ({})",
                off.line()
            ));
        }
        if r > f + 0.05 {
            failures.push(format!(
                "seed {seed}: worst/tolerance {r:.3} with the LMedS start, {f:.3} from least squares"
            ));
        }
        ratio_sum[0] += r;
        ratio_sum[1] += f;
    }
    let (fj, fh) = (
        listed_json as f64 / total_decoys as f64,
        listed_html as f64 / total_decoys as f64,
    );
    eprintln!(
        "decoys listed as outliers over {} seeds: {listed_json} / {total_decoys} ({fj:.3}) in calibration.json, \
         {listed_html} / {total_decoys} ({fh:.3}) in report.html",
        SEEDS.len()
    );
    assert!(fj >= 0.9 && fh >= 0.9, "listed fractions {fj:.3} / {fh:.3}");
    // Over the seeds the robust start is at least as good as the least-squares one.
    let [r, f] = ratio_sum;
    eprintln!(
        "mean worst/tolerance over {} seeds: {:.3} (LMedS start), {:.3} (least-squares start); \
         {former_missed} seeds miss a tolerance from least squares",
        SEEDS.len(),
        r / SEEDS.len() as f64,
        f / SEEDS.len() as f64
    );
    assert!(
        r <= f,
        "mean worst/tolerance {r:.3} (LMedS start) vs {f:.3} (least-squares start), summed"
    );
    assert!(
        checked >= 10,
        "only {checked} seeds met the tolerances without decoys"
    );
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
