//! Importers: recordings in the forms robots and scanners write them, to a `session/1` folder that
//! `truscal calibrate` reads as it is, with an `import.json` saying what was taken from where.
//!
//! - [`mcap::import_mcap`]: a ROS 2 bag (MCAP) with flange poses (PoseStamped or TF), images
//!   (Image, CompressedImage), motor values (JointState) and stage marks.
//! - [`plus::import_plus`]: a tracked PLUS sequence (`.mha`).
//! - `video::import_video` (feature `opencv`): a screen-capture video and a CSV pose log.
//!
//! All three read a [`recording::Recording`], select its states ([`stationary`]) and write the
//! session ([`write::SessionWriter`]) and its [`report::ImportReport`]. `MAP.toml`
//! ([`map::ImportMap`]) says where each input is; every key has a default.

pub mod clock;
pub mod error;
pub mod map;
pub mod mcap;
pub mod plus;
pub mod pose_log;
pub mod recording;
pub mod report;
pub mod ros_msgs;
pub mod stationary;
pub mod tf;
#[cfg(feature = "opencv")]
pub mod video;
pub mod write;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use truscal_geometry::Plane;

pub use error::ImportError;
use map::{ImportMap, Selection, StationaryOptions};
use recording::{check_stage_name, Recording, StageSpan};
use report::{ClockReport, ImportReport, SourceInfo, StreamUse};
use stationary::{select_every_frame, select_windows};
use write::SessionWriter;

/// Options every importer takes.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ImportOptions {
    /// `MAP.toml` (`None`: the defaults).
    pub map: Option<PathBuf>,
    /// The session folder to write.
    pub out: PathBuf,
    /// Write into an existing non-empty folder.
    pub force: bool,
}

/// What an import did: the session folder, the frames written and the report (`import.json`).
#[derive(Debug, Clone, PartialEq)]
pub struct ImportSummary {
    /// The session folder written.
    pub session: PathBuf,
    /// Frames written.
    pub frames_written: usize,
    /// The contents of `import.json`.
    pub report: ImportReport,
}

/// Where a recording's data came from: the source, its streams, the clock offset and the
/// images' frame ids, for `import.json`.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Provenance {
    /// The recording.
    pub source: SourceInfo,
    /// The streams read.
    pub streams: Vec<StreamUse>,
    /// The clock offset.
    pub clock: ClockReport,
    /// Per plane, the images' frame id.
    pub frame_ids: BTreeMap<Plane, String>,
}

/// Stage spans from `[stages] csv` (`start_s,end_s,stage`, `end_s` may be empty: to the next
/// row) or `[stages] all` (one stage from the first sample to the last).
pub(crate) fn load_stage_csv(map: &ImportMap, rec: &Recording) -> Result<Vec<StageSpan>, ImportError> {
    if let Some(all) = &map.stages.all {
        check_stage_name(all).map_err(|e| ImportError::Map {
            path: map
                .stages
                .csv
                .clone()
                .unwrap_or_else(|| PathBuf::from("MAP.toml")),
            line: None,
            message: format!("stages.all: {e}"),
        })?;
        return Ok(vec![StageSpan {
            start_s: f64::NEG_INFINITY,
            end_s: f64::INFINITY,
            stage: all.clone(),
        }]);
    }
    let Some(path) = &map.stages.csv else {
        return Ok(rec.stages.clone());
    };
    let bytes = std::fs::read(path).map_err(|e| ImportError::io(path, "read", e))?;
    let table = crate::session::read_csv(&bytes, path)?;
    for col in ["start_s", "stage"] {
        table.require(col, "by a stage-by-time file")?;
    }
    let mut rows = Vec::new();
    for row in table.rows() {
        let start = row.f64("start_s")?.ok_or_else(|| row.missing("start_s"))?;
        let end = row.f64("end_s")?;
        let stage = row.text("stage").unwrap_or("").to_string();
        check_stage_name(&stage).map_err(|e| row.bad_field("stage", e))?;
        rows.push((start, end, stage));
    }
    rows.sort_by(|a, b| a.0.total_cmp(&b.0));
    let spans = (0..rows.len())
        .map(|i| StageSpan {
            start_s: rows[i].0,
            end_s: rows[i]
                .1
                .unwrap_or_else(|| rows.get(i + 1).map_or(f64::INFINITY, |r| r.0)),
            stage: rows[i].2.clone(),
        })
        .collect();
    Ok(spans)
}

/// Selects the states of `rec`, writes the session (the importer's `put_frames` streams the
/// kept frames into the writer) and `import.json`.
pub(crate) fn finish_import(
    source_path: &Path,
    map: &ImportMap,
    opts: &ImportOptions,
    rec: &Recording,
    provenance: Provenance,
    put_frames: impl FnOnce(&mut SessionWriter) -> Result<(), ImportError>,
) -> Result<ImportSummary, ImportError> {
    if rec.stages.is_empty() {
        return Err(ImportError::content(
            source_path,
            "no stage marks: publish the stage names on the stage topic, or give [stages] csv or all in MAP.toml",
        ));
    }
    let sel_opts: &StationaryOptions = &map.stationary;
    let sel = match sel_opts.select.unwrap_or_default() {
        Selection::Windows => select_windows(rec, sel_opts).map_err(|message| ImportError::NeverSettles {
            path: source_path.to_path_buf(),
            message,
        })?,
        Selection::EveryFrame => select_every_frame(rec, sel_opts),
    };
    let mut writer = SessionWriter::new(&opts.out, opts.force, &sel, map)?;
    put_frames(&mut writer)?;
    let mut report = ImportReport::new(
        provenance.source,
        opts.map.clone(),
        provenance.streams,
        provenance.clock,
        sel_opts,
        &sel,
    );
    report.image_frame_ids = provenance.frame_ids;
    let frames_written = writer.planned();
    let report = writer.finish(source_path, report)?;
    Ok(ImportSummary {
        session: opts.out.clone(),
        frames_written,
        report,
    })
}
