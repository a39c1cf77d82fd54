//! The figures of one benchmark session and their total, from the pipeline's own evaluation
//! (detection against labels), validation (system error) and truth comparison.

use std::collections::{BTreeMap, BTreeSet};

use anyhow::Context;
use serde::Serialize;
use truscal_geometry::Plane;
use truscal_pipeline::calibrate::{overall, validate, CalibrationRun};
use truscal_pipeline::evaluate::{evaluate, labelled_session, quantile};
use truscal_pipeline::session::Session;
use truscal_pipeline::tracks::Tracks;
use truscal_pipeline::truth::{compare_in, PixelRect};
use truscal_sim::SimReport;

/// Detection figures of one plane.
#[derive(Debug, Clone, Default, Serialize)]
pub struct PlaneFigures {
    /// Frames whose label marks a visible needle.
    pub visible: usize,
    /// Of those, frames with a detection.
    pub found: usize,
    /// Median detection error over found frames, px (against the labels).
    pub median_px: f64,
    /// 95th percentile of the error, px.
    pub p95_px: f64,
    /// Frames rendered without a needle (the `no-needle` hard case).
    pub needle_free: usize,
    /// Of those, frames with a detection.
    pub false_positives: usize,
    /// Every found frame's error, px (for the pooled total).
    #[serde(skip)]
    pub errors_px: Vec<f64>,
}

impl PlaneFigures {
    /// Found over visible (1 when nothing is visible).
    pub fn found_rate(&self) -> f64 {
        if self.visible == 0 {
            1.0
        } else {
            self.found as f64 / self.visible as f64
        }
    }
}

/// Wall time of a session's steps, seconds.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct Timing {
    /// Simulating (rendering and writing the frames).
    pub simulate: f64,
    /// Detecting in every frame.
    pub detect: f64,
    /// Calibrating, validating and writing the outputs.
    pub calibrate: f64,
    /// All of it.
    pub total: f64,
}

/// What one session gave.
#[derive(Debug, Clone, Serialize)]
pub struct SessionResult {
    /// Seed of the session.
    pub seed: u64,
    /// Whether the calibration was produced.
    pub calibrated: bool,
    /// Why not: the first line of the error.
    pub why: Option<String>,
    /// Detection figures per plane.
    pub planes: BTreeMap<Plane, PlaneFigures>,
    /// System error MAE over the validation states, mm.
    pub system_mae_mm: Option<f64>,
    /// The noise floor: the MAE the true parameters give with the true pixels (labels) on the
    /// same recorded poses, mm.
    pub floor_mae_mm: Option<f64>,
    /// Needle position error at `d_n = 55 mm`, mm.
    pub needle_at_55_mm: Option<f64>,
    /// Image-to-flange error per plane over the imaged region: the largest distance between the
    /// estimated and true positions of its corners and centre, mm.
    pub fov_max_mm: BTreeMap<Plane, f64>,
    /// The pixel region of each plane the field-of-view error covers (the image; in a screen
    /// frame the rendered image only).
    pub imaged_region: BTreeMap<Plane, PixelRect>,
    /// Warnings of loading, detection and calibration.
    pub warnings: usize,
    /// Wall time.
    pub seconds: Timing,
    /// What the random appearance drew (`None`: clean).
    pub appearance: Option<truscal_sim::Appearance>,
}

/// The `(stage, image key)` of every frame rendered without a needle, from the truth poses'
/// `hard` column.
fn needle_free_frames(session: &Session) -> anyhow::Result<BTreeSet<(String, String)>> {
    let mut out = BTreeSet::new();
    for stage in &session.stages {
        let path = session.root.join("truth").join(&stage.name).join("poses.csv");
        let mut r =
            csv::Reader::from_path(&path).with_context(|| format!("{}: cannot read", path.display()))?;
        let header = r
            .headers()
            .with_context(|| format!("{}: no header", path.display()))?
            .clone();
        let col = |name: &str| header.iter().position(|h| h == name);
        let (Some(hard), Some(s), Some(t)) = (col("hard"), col("s_image"), col("t_image")) else {
            anyhow::bail!("{}: no hard, s_image or t_image column", path.display());
        };
        for (i, rec) in r.records().enumerate() {
            let rec = rec.with_context(|| format!("{}: line {}", path.display(), i + 2))?;
            if rec
                .get(hard)
                .is_some_and(|h| h.split(';').any(|f| f == "no-needle"))
            {
                for c in [s, t] {
                    if let Some(img) = rec.get(c).filter(|x| !x.is_empty()) {
                        out.insert((stage.name.clone(), img.to_string()));
                    }
                }
            }
        }
    }
    Ok(out)
}

/// The imaged region of each plane: the rendered image inside a screen frame, else the image.
fn imaged_regions(report: &SimReport, session: &Session) -> BTreeMap<Plane, PixelRect> {
    let mut rects: BTreeMap<Plane, PixelRect> = truscal_pipeline::run::plane_sizes(session)
        .into_iter()
        .map(|(p, s)| (p, PixelRect::of_size(s)))
        .collect();
    if let Some(sc) = report.appearance.as_ref().and_then(|a| a.s_screen) {
        let (u0, v0) = (f64::from(sc.offset_px[0]), f64::from(sc.offset_px[1]));
        rects.insert(
            Plane::S,
            PixelRect {
                u0,
                v0,
                u1: u0 + f64::from(sc.image_px[0].max(1) - 1),
                v1: v0 + f64::from(sc.image_px[1].max(1) - 1),
            },
        );
    }
    rects
}

impl SessionResult {
    /// The detection figures of `tracks` on `session` (against its labels; false positives on
    /// the frames rendered without a needle) and the noise floor.
    pub fn measure_detection(
        seed: u64,
        session: &Session,
        tracks: &Tracks,
        report: &SimReport,
    ) -> anyhow::Result<Self> {
        let set = labelled_session(session);
        let free = needle_free_frames(session)?;
        let mut planes = BTreeMap::new();
        for e in evaluate(&set, tracks) {
            let mut f = PlaneFigures {
                visible: e.visible,
                found: e.found,
                median_px: e.median_px,
                p95_px: e.p95_px,
                errors_px: e.frames.iter().filter_map(|f| f.error_px).collect(),
                ..PlaneFigures::default()
            };
            for fr in e
                .frames
                .iter()
                .filter(|fr| !fr.left_out && free.contains(&(fr.stage.clone(), fr.image.clone())))
            {
                f.needle_free += 1;
                f.false_positives += fr.detection.is_some() as usize;
            }
            planes.insert(e.plane, f);
        }
        let (labels, _) = Tracks::from_session_labels(session);
        let floor = validate(session, &labels, &report.truth);
        let floor_mae_mm = Some(overall(&floor).mae_mm).filter(|x| x.is_finite());
        Ok(Self {
            seed,
            calibrated: false,
            why: None,
            planes,
            system_mae_mm: None,
            floor_mae_mm,
            needle_at_55_mm: None,
            fov_max_mm: BTreeMap::new(),
            imaged_region: imaged_regions(report, session),
            warnings: 0,
            seconds: Timing::default(),
            appearance: None,
        })
    }

    /// The calibration's figures against the truth.
    pub fn measure_calibration(&mut self, run: &CalibrationRun, report: &SimReport) {
        self.calibrated = true;
        self.system_mae_mm = Some(run.overall_validation().mae_mm);
        let cmp = compare_in(&run.calibration, &report.truth, &self.imaged_region);
        self.needle_at_55_mm = Some(cmp.needle_at_55_mm);
        self.fov_max_mm = cmp.planes.iter().map(|(p, c)| (*p, c.fov_max_mm)).collect();
    }

    /// The calibration failed with `error`.
    pub fn failed(&mut self, error: &str) {
        self.calibrated = false;
        self.why = Some(error.lines().next().unwrap_or("").to_string());
    }

    /// MAE over the noise floor.
    pub fn ratio(&self) -> Option<f64> {
        match (self.system_mae_mm, self.floor_mae_mm) {
            (Some(m), Some(f)) if f > 0.0 => Some(m / f),
            _ => None,
        }
    }
}

/// Detection pooled over all sessions, and the calibration figures' mean and worst over the
/// calibrated ones.
#[derive(Debug, Clone, Serialize)]
pub struct Total {
    /// Sessions.
    pub sessions: usize,
    /// Sessions calibrated.
    pub calibrated: usize,
    /// Per plane, pooled: every session's frames together.
    pub planes: BTreeMap<Plane, PlaneFigures>,
    /// Per plane, the lowest found rate of a session.
    pub worst_found_rate: BTreeMap<Plane, f64>,
    /// Mean system error MAE over calibrated sessions, mm.
    pub mean_mae_mm: Option<f64>,
    /// Largest system error MAE of a calibrated session, mm.
    pub max_mae_mm: Option<f64>,
    /// Mean noise floor over all sessions, mm.
    pub mean_floor_mae_mm: Option<f64>,
    /// Mean needle error at 55 mm over calibrated sessions, mm.
    pub mean_needle_at_55_mm: Option<f64>,
    /// Mean field-of-view error per plane over calibrated sessions, mm.
    pub mean_fov_max_mm: BTreeMap<Plane, f64>,
    /// Mean wall time per session, s.
    pub mean_seconds: f64,
}

fn mean(xs: impl Iterator<Item = f64>) -> Option<f64> {
    let v: Vec<f64> = xs.filter(|x| x.is_finite()).collect();
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

impl Total {
    /// The total of `results`.
    pub fn of(results: &[SessionResult]) -> Self {
        let mut planes: BTreeMap<Plane, PlaneFigures> = BTreeMap::new();
        let mut worst: BTreeMap<Plane, f64> = BTreeMap::new();
        for r in results {
            for (p, f) in &r.planes {
                let t = planes.entry(*p).or_default();
                t.visible += f.visible;
                t.found += f.found;
                t.needle_free += f.needle_free;
                t.false_positives += f.false_positives;
                t.errors_px.extend(&f.errors_px);
                let w = worst.entry(*p).or_insert(1.0);
                *w = w.min(f.found_rate());
            }
        }
        for t in planes.values_mut() {
            t.errors_px.sort_by(f64::total_cmp);
            t.median_px = quantile(&t.errors_px, 0.5);
            t.p95_px = quantile(&t.errors_px, 0.95);
        }
        let cal: Vec<&SessionResult> = results.iter().filter(|r| r.calibrated).collect();
        let mut fov = BTreeMap::new();
        for p in Plane::ALL {
            if let Some(m) = mean(cal.iter().filter_map(|r| r.fov_max_mm.get(&p).copied())) {
                fov.insert(p, m);
            }
        }
        Self {
            sessions: results.len(),
            calibrated: cal.len(),
            planes,
            worst_found_rate: worst,
            mean_mae_mm: mean(cal.iter().filter_map(|r| r.system_mae_mm)),
            max_mae_mm: cal.iter().filter_map(|r| r.system_mae_mm).reduce(f64::max),
            mean_floor_mae_mm: mean(results.iter().filter_map(|r| r.floor_mae_mm)),
            mean_needle_at_55_mm: mean(cal.iter().filter_map(|r| r.needle_at_55_mm)),
            mean_fov_max_mm: fov,
            mean_seconds: mean(results.iter().map(|r| r.seconds.total)).unwrap_or(0.0),
        }
    }
}
