//! Two label passes of the same frames against each other: the inter-observer error in
//! pixels and millimetres, and the frames on whose needle the two disagree.
//!
//! The first pass is each stage folder's `labels.csv`, the second the file of another name
//! beside it (what `truscal label --labels-out NAME` writes).

use std::collections::BTreeMap;
use std::path::Path;

use serde::Serialize;
use truscal_geometry::Plane;

use super::source::LABELS_CSV;
use super::{LabelOptions, LabelState, LabelStore};
use crate::config::ReadOptions;
use crate::error::{PipelineError, Warning};
use crate::evaluate::quantile;

/// One frame's labels in the two passes.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PassFrame {
    /// Stage (or folder) name.
    pub stage: String,
    /// Image, relative to the stage folder.
    pub image: String,
    /// The first pass's point, pixels (`None`: no needle, or no row; see `outcome`).
    pub first: Option<(f64, f64)>,
    /// The second pass's point, pixels.
    pub second: Option<(f64, f64)>,
    /// Distance between the two points, pixels, when both give one.
    pub distance_px: Option<f64>,
    /// `both` (two points), `both-none` (no needle in either), `one-needle` (one pass saw
    /// the needle, the other marked none), `first-only` / `second-only` (a row in one file).
    pub outcome: &'static str,
}

/// The two passes' agreement on one plane.
#[derive(Debug, Clone, Serialize)]
pub struct PassAgreement {
    /// The plane.
    pub plane: Plane,
    /// Frames with a point in both passes.
    pub both: usize,
    /// Frames marked "no needle" in both.
    pub both_none: usize,
    /// Frames one pass gives a point and the other marks "no needle".
    pub one_needle: usize,
    /// Frames labelled in the first pass only.
    pub first_only: usize,
    /// Frames labelled in the second pass only.
    pub second_only: usize,
    /// Median distance over the frames with two points, pixels (NaN without any).
    pub median_px: f64,
    /// 95th percentile of the distance, pixels.
    pub p95_px: f64,
    /// Largest distance, pixels.
    pub max_px: f64,
    /// Pixel spacing of the millimetre figures (mean of sx and sy), when `session.toml` gives it.
    pub mm_per_px: Option<f64>,
    /// Every frame labelled in either pass: `one-needle` first, then by decreasing distance,
    /// then the rest.
    pub frames: Vec<PassFrame>,
}

impl PassAgreement {
    /// `px` in millimetres, when the spacing is known.
    pub fn mm(&self, px: f64) -> Option<f64> {
        self.mm_per_px.map(|s| px * s)
    }
}

/// Compares every `labels.csv` under `dir` (a session, a stage folder or a folder of images,
/// as `truscal label` reads them) with the file `second` beside it. Folders with only one of
/// the two files are left out with a warning; none with both is an error.
pub fn compare_passes(
    dir: &Path,
    second: &str,
    read: &ReadOptions,
) -> Result<(Vec<PassAgreement>, Vec<Warning>), PipelineError> {
    let open = |name: &str| {
        LabelStore::open(
            dir,
            &LabelOptions {
                labels_file: name.into(),
                read: *read,
            },
        )
    };
    if second == LABELS_CSV {
        return Err(PipelineError::Input {
            path: second.into(),
            message: "compare labels.csv with a file of another name".into(),
        });
    }
    let (a, mut warnings) = open(LABELS_CSV)?;
    let (b, _) = open(second)?;
    // the two stores list the same folders in the same order: file k of one is beside file k
    // of the other
    let compared: Vec<bool> = a
        .files
        .iter()
        .zip(&b.files)
        .map(|(fa, fb)| {
            if fa.on_disk.is_some() != fb.on_disk.is_some() {
                let (has, lacks) = if fa.on_disk.is_some() { (fa, fb) } else { (fb, fa) };
                warnings.push(Warning::new(
                    &lacks.path,
                    None,
                    format!("missing beside {}: that folder is not compared", has.name),
                ));
            }
            fa.on_disk.is_some() && fb.on_disk.is_some()
        })
        .collect();
    if !compared.contains(&true) {
        return Err(PipelineError::Input {
            path: dir.to_path_buf(),
            message: format!("no folder holds both {LABELS_CSV} and {second}: nothing to compare"),
        });
    }
    // (stage, image, plane) -> (first, second)
    let mut both: BTreeMap<(String, String, Plane), (LabelState, LabelState)> = BTreeMap::new();
    let mut order = Vec::new();
    for (which, s) in [&a, &b].into_iter().enumerate() {
        for (i, f) in s.frames.iter().enumerate() {
            let state = s.label(i);
            if state == LabelState::Absent || !compared[f.file] {
                continue;
            }
            let key = (f.stage.clone(), f.image.clone(), f.plane);
            let e = both.entry(key.clone()).or_insert_with(|| {
                order.push(key);
                (LabelState::Absent, LabelState::Absent)
            });
            if which == 0 {
                e.0 = state;
            } else {
                e.1 = state;
            }
        }
    }
    let mut by_plane: BTreeMap<Plane, Vec<PassFrame>> = BTreeMap::new();
    for key in order {
        let (first, second) = both[&key];
        let (p1, p2) = (first.point(), second.point());
        let distance_px = p1.zip(p2).map(|(x, y)| (x.0 - y.0).hypot(x.1 - y.1));
        let outcome = match (first, second) {
            (LabelState::Absent, _) => "second-only",
            (_, LabelState::Absent) => "first-only",
            (LabelState::NoNeedle, LabelState::NoNeedle) => "both-none",
            _ if distance_px.is_some() => "both",
            _ => "one-needle",
        };
        by_plane.entry(key.2).or_default().push(PassFrame {
            stage: key.0,
            image: key.1,
            first: p1,
            second: p2,
            distance_px,
            outcome,
        });
    }
    let config = a.config();
    let agreements = by_plane
        .into_iter()
        .map(|(plane, frames)| {
            let mm_per_px = config.spacing(plane).map(|s| 0.5 * (s.sx_mm + s.sy_mm));
            agreement(plane, frames, mm_per_px)
        })
        .collect();
    Ok((agreements, warnings))
}

/// The figures of one plane's frames; sorts them worst first.
fn agreement(plane: Plane, mut frames: Vec<PassFrame>, mm_per_px: Option<f64>) -> PassAgreement {
    let mut d: Vec<f64> = frames.iter().filter_map(|f| f.distance_px).collect();
    d.sort_by(f64::total_cmp);
    let rank = |f: &PassFrame| match f.outcome {
        "one-needle" => (0, 0.0),
        "both" => (1, -f.distance_px.unwrap_or(0.0)),
        _ => (2, 0.0),
    };
    frames.sort_by(|x, y| {
        let (a, b) = (rank(x), rank(y));
        a.0.cmp(&b.0).then(a.1.total_cmp(&b.1))
    });
    let count = |o: &str| frames.iter().filter(|f| f.outcome == o).count();
    PassAgreement {
        plane,
        both: count("both"),
        both_none: count("both-none"),
        one_needle: count("one-needle"),
        first_only: count("first-only"),
        second_only: count("second-only"),
        median_px: quantile(&d, 0.5),
        p95_px: quantile(&d, 0.95),
        max_px: d.last().copied().unwrap_or(f64::NAN),
        mm_per_px,
        frames,
    }
}

/// Every frame of `planes` as CSV, plane by plane, worst first: header
/// `stage,image,plane,outcome,first_u,first_v,second_u,second_v,distance_px,distance_mm`
/// (pixels; millimetres through the plane's mean spacing when known; empty where there is
/// nothing).
pub fn passes_csv(planes: &[PassAgreement]) -> String {
    let mut w = csv::WriterBuilder::new()
        .terminator(csv::Terminator::Any(b'\n'))
        .from_writer(Vec::new());
    // Writing records to a Vec cannot fail.
    let _ = w.write_record([
        "stage",
        "image",
        "plane",
        "outcome",
        "first_u",
        "first_v",
        "second_u",
        "second_v",
        "distance_px",
        "distance_mm",
    ]);
    let num = |x: Option<f64>| x.map(|v| v.to_string()).unwrap_or_default();
    for p in planes {
        for f in &p.frames {
            let (u1, v1) = f.first.unzip();
            let (u2, v2) = f.second.unzip();
            let _ = w.write_record([
                f.stage.clone(),
                f.image.clone(),
                p.plane.to_string(),
                f.outcome.to_string(),
                num(u1),
                num(v1),
                num(u2),
                num(v2),
                num(f.distance_px),
                num(f.distance_px.and_then(|d| p.mm(d))),
            ]);
        }
    }
    String::from_utf8_lossy(&w.into_inner().unwrap_or_default()).into_owned()
}
