//! Reading a calibration session folder (`docs/format.md`, version 1).
//!
//! [`load_session`] reads `session.toml`, every known stage folder (`pivot`, `probe-init`,
//! `needle-translation`, `probe-translation`, `probe-rotation`) and every `validation/<state>/`
//! folder: each stage's `poses.csv` into typed [`PoseRow`]s and its optional `labels.csv`
//! into [`Labels`]. Frames are read on demand with [`load_frame`].
//!
//! Errors name the file and the 1-based line (line 1 of a CSV file is its header) and the
//! column or TOML key. Non-fatal problems (missing stage, unknown key or column) are
//! collected as [`Warning`]s in [`Session::warnings`].

use std::collections::HashMap;
use std::fs;
use std::path::{Component, Path, PathBuf};

use truscal_geometry::{LeftFlangeToBase, MotorState, Plane, RightFlangeToBase};

pub use crate::config::{NeedleConfig, PlaneConfig, ReadOptions, RoiPx, SessionConfig, SESSION_FORMAT};
pub(crate) use crate::csv_table::{read_csv, relative_path, CsvRow, CsvTable};
use crate::error::{PipelineError, Warning};
pub use crate::frame_io::load_frame;
use crate::tracks::{parse_labels, Labels};

/// The stages of a session.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum StageKind {
    /// Procedure 1: needle tip on a fixed point from many right-arm poses, no images.
    Pivot,
    /// Procedure 2: many attitudes, the probe images the calibrated tip (S and/or T).
    ProbeInit,
    /// Procedure 3: the needle advances, the S plane tracks the tip.
    NeedleTranslation,
    /// Procedure 4: the probe translates, the S plane tracks the tip.
    ProbeTranslation,
    /// Procedure 5: the probe rotates, the T plane tracks the needle.
    ProbeRotation,
    /// A system-error state `validation/<state>`.
    Validation,
}

const RIGHT_COLS: [&str; 7] = [
    "right_x", "right_y", "right_z", "right_qx", "right_qy", "right_qz", "right_qw",
];
const LEFT_COLS: [&str; 7] = [
    "left_x", "left_y", "left_z", "left_qx", "left_qy", "left_qz", "left_qw",
];
const OTHER_COLS: [&str; 7] = [
    "frame",
    "time_s",
    "needle_mm",
    "probe_mm",
    "probe_deg",
    "s_image",
    "t_image",
];

/// Whether `name` is one of the `poses.csv` columns of the format.
pub(crate) fn is_known_column(name: &str) -> bool {
    RIGHT_COLS
        .iter()
        .chain(&LEFT_COLS)
        .chain(&OTHER_COLS)
        .any(|c| *c == name)
}

impl StageKind {
    /// The five calibration stages in procedure order.
    pub const CALIBRATION: [StageKind; 5] = [
        StageKind::Pivot,
        StageKind::ProbeInit,
        StageKind::NeedleTranslation,
        StageKind::ProbeTranslation,
        StageKind::ProbeRotation,
    ];

    /// The stage's folder in the session (`"validation"` holds one folder per state).
    pub fn folder(self) -> &'static str {
        match self {
            StageKind::Pivot => "pivot",
            StageKind::ProbeInit => "probe-init",
            StageKind::NeedleTranslation => "needle-translation",
            StageKind::ProbeTranslation => "probe-translation",
            StageKind::ProbeRotation => "probe-rotation",
            StageKind::Validation => "validation",
        }
    }

    /// The `poses.csv` columns this kind of stage cannot do without (checked when loading;
    /// probe-init and validation stages also need at least one of `s_image`, `t_image`).
    pub fn required_columns(self) -> Vec<&'static str> {
        let mut cols = vec!["frame"];
        match self {
            StageKind::Pivot => {}
            StageKind::NeedleTranslation => cols.push("needle_mm"),
            StageKind::ProbeTranslation => cols.push("probe_mm"),
            StageKind::ProbeRotation => cols.push("probe_deg"),
            StageKind::ProbeInit | StageKind::Validation => {}
        }
        cols.extend(RIGHT_COLS);
        if self != StageKind::Pivot {
            cols.extend(LEFT_COLS);
        }
        match self {
            StageKind::NeedleTranslation | StageKind::ProbeTranslation => cols.push("s_image"),
            StageKind::ProbeRotation => cols.push("t_image"),
            _ => {}
        }
        cols
    }

    fn needs_some_image(self) -> bool {
        matches!(self, StageKind::ProbeInit | StageKind::Validation)
    }
}

/// The motor columns of a `poses.csv` row (`None`: column absent or empty).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Motors {
    /// Needle translation `d_n`, mm.
    pub needle_mm: Option<f64>,
    /// Probe translation `d_p`, mm.
    pub probe_mm: Option<f64>,
    /// Probe rotation `theta`, degrees.
    pub probe_deg: Option<f64>,
}

impl Motors {
    /// The motor state, taking an absent motor to be at its initial position (0).
    pub fn state(&self) -> MotorState {
        MotorState {
            needle_mm: self.needle_mm.unwrap_or(0.0),
            probe_mm: self.probe_mm.unwrap_or(0.0),
            probe_deg: self.probe_deg.unwrap_or(0.0),
        }
    }
}

/// One row of a stage's `poses.csv`: one recorded state.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseRow {
    /// 1-based line in `poses.csv` (the header is line 1).
    pub line: usize,
    /// Frame id, unique within the stage.
    pub frame: i64,
    /// Recording time in seconds, when given.
    pub time_s: Option<f64>,
    /// Motor states.
    pub motors: Motors,
    /// `B_T_R`, present when all 7 `right_*` columns are filled.
    pub right: Option<RightFlangeToBase>,
    /// `B_T_L`, present when all 7 `left_*` columns are filled.
    pub left: Option<LeftFlangeToBase>,
    /// S-plane frame, relative to the stage folder (normalised, no `..`).
    pub s_image: Option<PathBuf>,
    /// T-plane frame, relative to the stage folder (normalised, no `..`).
    pub t_image: Option<PathBuf>,
}

impl PoseRow {
    /// The frame recorded for `plane`, relative to the stage folder.
    pub fn image(&self, plane: Plane) -> Option<&Path> {
        match plane {
            Plane::S => self.s_image.as_deref(),
            Plane::T => self.t_image.as_deref(),
        }
    }
}

/// One stage folder of a session.
#[derive(Debug, Clone, PartialEq)]
pub struct Stage {
    /// The folder relative to the session, `/`-separated: `"pivot"`, `"validation/combined"`.
    pub name: String,
    /// What the stage is for.
    pub kind: StageKind,
    /// The stage folder.
    pub dir: PathBuf,
    /// The rows of `poses.csv`, in file order.
    pub rows: Vec<PoseRow>,
    /// `labels.csv`, when present.
    pub labels: Option<Labels>,
}

impl Stage {
    /// The stage's `poses.csv`.
    pub fn poses_file(&self) -> PathBuf {
        self.dir.join("poses.csv")
    }

    /// The file of an image path relative to the stage folder (as in [`PoseRow::s_image`]).
    ///
    /// Paths were checked when loading; here any `..`, root or `.` component is dropped,
    /// so the result never leaves the stage folder.
    pub fn image_path(&self, rel: &Path) -> PathBuf {
        let mut p = self.dir.clone();
        for c in rel.components() {
            if let Component::Normal(s) = c {
                p.push(s);
            }
        }
        p
    }

    /// The row of frame id `frame`.
    pub fn row(&self, frame: i64) -> Option<&PoseRow> {
        self.rows.iter().find(|r| r.frame == frame)
    }
}

/// A loaded session folder.
#[derive(Debug, Clone, PartialEq)]
pub struct Session {
    /// The session folder.
    pub root: PathBuf,
    /// `session.toml`.
    pub config: SessionConfig,
    /// The stages found: calibration stages in procedure order, then validation states by name.
    pub stages: Vec<Stage>,
    /// Non-fatal problems found while loading.
    pub warnings: Vec<Warning>,
}

impl Session {
    /// The stage named `name` (`"pivot"`, `"validation/combined"`, ...).
    pub fn stage(&self, name: &str) -> Option<&Stage> {
        self.stages.iter().find(|s| s.name == name)
    }

    /// The stages of one kind (several for [`StageKind::Validation`]).
    pub fn stages_of(&self, kind: StageKind) -> impl Iterator<Item = &Stage> {
        self.stages.iter().filter(move |s| s.kind == kind)
    }

    /// `truth.json` (simulated sessions only), when present.
    pub fn truth_path(&self) -> Option<PathBuf> {
        let p = self.root.join("truth.json");
        p.is_file().then_some(p)
    }
}

fn read_file(path: &Path) -> Result<Vec<u8>, PipelineError> {
    fs::read(path).map_err(|e| PipelineError::io(path, "read", e))
}

/// Checks that `root` is a session folder before reading it, with a message in the user's
/// terms otherwise: missing, a file, a stage folder of a session, a folder without
/// `session.toml`.
pub fn check_session_folder(root: &Path) -> Result<(), PipelineError> {
    let input = |message: String| PipelineError::Input {
        path: root.to_path_buf(),
        message,
    };
    match fs::metadata(root) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(input("no such folder".into()));
        }
        Err(e) => return Err(PipelineError::io(root, "read", e)),
        Ok(m) if !m.is_dir() => {
            return Err(input(
                "is a file, not a session folder (a session is a folder holding session.toml \
                 and the stage folders; see docs/format.md)"
                    .into(),
            ));
        }
        Ok(_) => {}
    }
    if root.join("session.toml").is_file() {
        return Ok(());
    }
    if let Some((session, stage)) = stage_of_session(root) {
        return Err(input(format!(
            "is the stage {stage} of the session {}, not a session: give the session folder",
            session.display()
        )));
    }
    Err(input(
        "no session.toml in this folder: not a session (see docs/format.md)".into(),
    ))
}

/// When `dir` is a stage folder of a session (it holds `poses.csv` and the folder above it, or
/// for a validation state the one above `validation/`, holds `session.toml`): the session
/// folder and the stage's name in it (`probe-init`, `validation/combined`).
pub fn stage_of_session(dir: &Path) -> Option<(PathBuf, String)> {
    if !dir.join("poses.csv").is_file() {
        return None;
    }
    // `s1/probe-init/` as well as `s1/probe-init/.` or a relative `.` inside the stage
    let dir = fs::canonicalize(dir).ok()?;
    let name = dir.file_name()?.to_str()?.to_string();
    let parent = dir.parent()?;
    if parent.join("session.toml").is_file() {
        return Some((parent.to_path_buf(), name));
    }
    let grand = parent.parent()?;
    (parent.file_name()? == "validation" && grand.join("session.toml").is_file())
        .then(|| (grand.to_path_buf(), format!("validation/{name}")))
}

/// Loads the session folder `root` with the default [`ReadOptions`] (see [`load_session_with`]).
pub fn load_session(root: &Path) -> Result<Session, PipelineError> {
    load_session_with(root, &ReadOptions::default())
}

/// Loads the session folder `root`: `session.toml`, every stage folder and validation state.
///
/// A missing stage folder (or one without `poses.csv`) is skipped with a warning; unknown
/// folders, keys and columns give warnings (a likely typo of a `session.toml` key is an error
/// unless `read` allows it, see [`SessionConfig::parse_with`]). A path that is not a session
/// folder is refused with what it is instead ([`check_session_folder`]). Frames are not read
/// here (see [`load_frame`]).
pub fn load_session_with(root: &Path, read: &ReadOptions) -> Result<Session, PipelineError> {
    check_session_folder(root)?;
    let toml_path = root.join("session.toml");
    let bytes = read_file(&toml_path)?;
    let text = std::str::from_utf8(&bytes).map_err(|e| PipelineError::TomlSyntax {
        path: toml_path.clone(),
        line: Some(bytes[..e.valid_up_to()].iter().filter(|&&b| b == b'\n').count() + 1),
        message: "not UTF-8 text".into(),
    })?;
    let (config, mut warnings) = SessionConfig::parse_with(text, &toml_path, read)?;
    let mut stages = Vec::new();
    for kind in StageKind::CALIBRATION {
        let dir = root.join(kind.folder());
        if dir.is_dir() {
            stages.extend(load_stage(kind.folder().to_string(), kind, dir, &mut warnings)?);
        } else {
            warnings.push(Warning::new(
                dir,
                None,
                format!("stage {} missing: skipped", kind.folder()),
            ));
        }
    }
    let vdir = root.join("validation");
    if vdir.is_dir() {
        let mut states = Vec::new();
        for entry in fs::read_dir(&vdir).map_err(|e| PipelineError::io(&vdir, "list", e))? {
            let entry = entry.map_err(|e| PipelineError::io(&vdir, "list", e))?;
            let path = entry.path();
            if !path.is_dir() {
                continue;
            }
            match entry.file_name().to_str() {
                Some(n) if !n.starts_with('.') => states.push((n.to_string(), path)),
                Some(_) => {}
                None => warnings.push(Warning::new(
                    path,
                    None,
                    "validation state name is not UTF-8: skipped",
                )),
            }
        }
        states.sort();
        if states.is_empty() {
            warnings.push(Warning::new(
                &vdir,
                None,
                "no validation states: validation skipped",
            ));
        }
        for (state, dir) in states {
            let name = format!("validation/{state}");
            stages.extend(load_stage(name, StageKind::Validation, dir, &mut warnings)?);
        }
    } else {
        warnings.push(Warning::new(vdir, None, "stage validation missing: skipped"));
    }
    if let Ok(entries) = fs::read_dir(root) {
        let mut unknown: Vec<String> = entries
            .flatten()
            .filter(|e| e.path().is_dir())
            .map(|e| e.file_name().to_string_lossy().into_owned())
            // `truth/` sits beside `truth.json` in simulated sessions (noise-free poses).
            .filter(|n| {
                !n.starts_with('.')
                    && n != "validation"
                    && !(n == "truth" && root.join("truth.json").is_file())
            })
            .filter(|n| StageKind::CALIBRATION.iter().all(|k| k.folder() != n))
            .collect();
        unknown.sort();
        for n in unknown {
            warnings.push(Warning::new(
                root.join(&n),
                None,
                format!("unknown folder {n} ignored (not a stage)"),
            ));
        }
    }
    Ok(Session {
        root: root.to_path_buf(),
        config,
        stages,
        warnings,
    })
}

fn load_stage(
    name: String,
    kind: StageKind,
    dir: PathBuf,
    warnings: &mut Vec<Warning>,
) -> Result<Option<Stage>, PipelineError> {
    let poses = dir.join("poses.csv");
    if !poses.is_file() {
        warnings.push(Warning::new(
            &poses,
            None,
            format!("stage {name} has no poses.csv: skipped"),
        ));
        return Ok(None);
    }
    let (rows, w) = parse_poses(&read_file(&poses)?, &poses, kind)?;
    warnings.extend(w);
    let labels_path = dir.join("labels.csv");
    let labels = if labels_path.is_file() {
        let (labels, w) = parse_labels(&read_file(&labels_path)?, &labels_path)?;
        warnings.extend(w);
        Some(labels)
    } else {
        None
    };
    Ok(Some(Stage {
        name,
        kind,
        dir,
        rows,
        labels,
    }))
}

/// Parses the bytes of a `poses.csv` of a stage of `kind`; `file` only names it in messages.
///
/// Columns are found by header name, in any order; the columns `kind` requires
/// ([`StageKind::required_columns`]) must be present. Unknown columns give a warning.
pub fn parse_poses(
    bytes: &[u8],
    file: &Path,
    kind: StageKind,
) -> Result<(Vec<PoseRow>, Vec<Warning>), PipelineError> {
    let table = read_csv(bytes, file)?;
    let why = format!("by a {} stage", kind.folder());
    for col in kind.required_columns() {
        table.require(col, &why)?;
    }
    if kind.needs_some_image() && !table.has("s_image") && !table.has("t_image") {
        return Err(PipelineError::MissingColumn {
            path: file.to_path_buf(),
            column: "s_image or t_image".into(),
            why,
        });
    }
    let known: Vec<&str> = RIGHT_COLS
        .iter()
        .chain(&LEFT_COLS)
        .chain(&OTHER_COLS)
        .copied()
        .collect();
    let warnings = table.unknown_columns(&known);
    let mut rows = Vec::with_capacity(table.records.len());
    let mut seen: HashMap<i64, usize> = HashMap::new();
    for row in table.rows() {
        let frame = row.i64("frame")?.ok_or_else(|| row.missing("frame"))?;
        if let Some(&first_line) = seen.get(&frame) {
            return Err(PipelineError::DuplicateFrame {
                path: file.to_path_buf(),
                line: row.line,
                frame,
                first_line,
            });
        }
        seen.insert(frame, row.line);
        rows.push(PoseRow {
            line: row.line,
            frame,
            time_s: row.f64("time_s")?,
            motors: Motors {
                needle_mm: row.f64("needle_mm")?,
                probe_mm: row.f64("probe_mm")?,
                probe_deg: row.f64("probe_deg")?,
            },
            right: row.pose("right", &RIGHT_COLS)?.map(RightFlangeToBase),
            left: row.pose("left", &LEFT_COLS)?.map(LeftFlangeToBase),
            s_image: row.rel_path("s_image")?,
            t_image: row.rel_path("t_image")?,
        });
    }
    Ok((rows, warnings))
}

#[cfg(test)]
#[path = "session_tests.rs"]
mod tests;
