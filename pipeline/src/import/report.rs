//! `import.json` (`import/1`): what an import took from where: the source and where it stopped,
//! the topics (or streams) and their roles and counts, the clock offset, the selection options,
//! every state with its window and images, and the frames left out and why.

use std::collections::BTreeMap;
use std::path::PathBuf;

use serde::Serialize;
use truscal_geometry::Plane;

use super::map::StationaryOptions;
use super::stationary::{LeftOut, Selected, Spread, StateRow};

/// The `format` of `import.json`.
pub const IMPORT_FORMAT: &str = "import/1";

/// Left-out frames listed one by one in `import.json` (the counts cover all of them).
const LEFT_OUT_LISTED: usize = 2000;

/// Where the recording ended early.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Truncation {
    /// Bytes read before the reader stopped.
    pub at_byte: u64,
    /// Time of the last message read, s (recorder's log clock), when any was read.
    pub last_time_s: Option<f64>,
    /// The reader's message.
    pub message: String,
}

/// The recording read.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SourceInfo {
    /// `mcap`, `video` or `plus`.
    pub kind: &'static str,
    /// The recording's file(s).
    pub files: Vec<PathBuf>,
    /// Size of the main file, bytes.
    pub bytes: u64,
    /// Set when the file ended early: what was read before is kept.
    pub truncated: Option<Truncation>,
}

/// One input stream and what it was used for.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StreamUse {
    /// Topic (bags), file or field name.
    pub name: String,
    /// Message type or format.
    pub message_type: String,
    /// What it gave, e.g. `left flange B_T_L`.
    pub role: String,
    /// Messages (or rows, frames) read.
    pub messages: usize,
}

/// The clock offset between images and poses.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ClockReport {
    /// How it was found: `given in MAP.toml`, `header stamps against log times`, ...
    pub method: String,
    /// The estimate (image clock to pose clock), s, where the data allowed one.
    pub estimated_offset_s: Option<f64>,
    /// The offset added to every image time, s.
    pub applied_offset_s: f64,
    /// Per stream, the median of (log time - header stamp), s, the estimate's inputs.
    pub per_stream_s: BTreeMap<String, f64>,
}

/// One selected state as written.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StateReport {
    /// Stage folder.
    pub stage: String,
    /// The `frame` ids of its rows in `poses.csv`.
    pub frames: Vec<usize>,
    /// Window start, s (pose clock).
    pub start_s: f64,
    /// Window end, s.
    pub end_s: f64,
    /// Samples averaged: left, right, motors.
    pub samples: [usize; 3],
    /// Spread of the left and right poses about the mean.
    pub spread: [Spread; 2],
    /// The frames of its rows (times on the pose clock).
    pub rows: Vec<StateRow>,
}

/// Frames left out.
#[derive(Debug, Clone, PartialEq, Default, Serialize)]
pub struct LeftOutReport {
    /// How many.
    pub count: usize,
    /// How many per reason (the reason's text up to its first `:`).
    pub by_reason: BTreeMap<String, usize>,
    /// The frames, in time order (the first 2000).
    pub frames: Vec<LeftOut>,
}

/// The whole `import.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ImportReport {
    /// Always [`IMPORT_FORMAT`].
    pub format: &'static str,
    /// The recording.
    pub source: SourceInfo,
    /// The MAP.toml used (none: defaults).
    pub map: Option<PathBuf>,
    /// The streams read.
    pub streams: Vec<StreamUse>,
    /// The clock offset.
    pub clock: ClockReport,
    /// The selection options in force.
    pub stationary: StationaryOptions,
    /// States per stage.
    pub stage_counts: BTreeMap<String, usize>,
    /// Every state.
    pub states: Vec<StateReport>,
    /// Frames in no state.
    pub left_out: LeftOutReport,
    /// States dropped or written without images, and other remarks.
    pub notes: Vec<String>,
    /// Per plane, the frame id of its images (`header.frame_id`), where the recording has one.
    pub image_frame_ids: BTreeMap<Plane, String>,
}

impl SourceInfo {
    /// A source of `kind` read from `files` (the first is the main file), read to its end.
    pub fn of(kind: &'static str, files: &[&std::path::Path]) -> Self {
        Self {
            kind,
            files: files.iter().map(|p| p.to_path_buf()).collect(),
            bytes: files
                .first()
                .and_then(|p| std::fs::metadata(p).ok())
                .map_or(0, |m| m.len()),
            truncated: None,
        }
    }
}

impl ClockReport {
    /// A clock found by `method`, with no per-stream inputs.
    pub fn new(method: impl Into<String>, estimated_offset_s: Option<f64>, applied_offset_s: f64) -> Self {
        Self {
            method: method.into(),
            estimated_offset_s,
            applied_offset_s,
            per_stream_s: BTreeMap::new(),
        }
    }
}

impl LeftOutReport {
    /// Counts and lists the left-out frames of a selection.
    pub fn of(sel: &Selected) -> Self {
        let mut by_reason = BTreeMap::new();
        for l in &sel.left_out {
            let key = l.reason.split(':').next().unwrap_or("").trim().to_string();
            *by_reason.entry(key).or_insert(0) += 1;
        }
        Self {
            count: sel.left_out.len(),
            by_reason,
            frames: sel.left_out.iter().take(LEFT_OUT_LISTED).cloned().collect(),
        }
    }
}

impl ImportReport {
    /// A report of `sel` from `source`; the states are filled in by the session writer.
    pub fn new(
        source: SourceInfo,
        map: Option<PathBuf>,
        streams: Vec<StreamUse>,
        clock: ClockReport,
        opts: &StationaryOptions,
        sel: &Selected,
    ) -> Self {
        let mut stage_counts = BTreeMap::new();
        for s in &sel.states {
            *stage_counts.entry(s.stage.clone()).or_insert(0) += 1;
        }
        Self {
            format: IMPORT_FORMAT,
            source,
            map,
            streams,
            clock,
            stationary: opts.clone(),
            stage_counts,
            states: Vec::new(),
            left_out: LeftOutReport::of(sel),
            notes: sel.notes.clone(),
            image_frame_ids: BTreeMap::new(),
        }
    }
}
