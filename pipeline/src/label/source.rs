//! Which frames a labelled folder holds, and which labels file each belongs to.
//!
//! - A session: every stage with images (each row of its `poses.csv`, both planes), labelled
//!   in the stage's own labels file (`<stage>/labels.csv`).
//! - A stage folder of a session (`s1/probe-init`): that stage alone, read with the session's
//!   `session.toml`.
//! - A folder of images: the images of its `labels.csv`, then the other PNG files directly in
//!   `S/` and `T/` (plane by folder), with an optional `session.toml` of its own.
//!
//! A labels row whose image is in no `poses.csv` row is a frame too, so that no row is lost
//! when the file is rewritten.

use std::collections::HashMap;
use std::fs;
use std::path::{Path, PathBuf};

use truscal_geometry::Plane;

use super::{resolve_inside, Frame, LabelFile, LabelState, LabelStore};
use crate::atomic::remove_stale_temps;
use crate::config::{ReadOptions, SessionConfig};
use crate::error::{PipelineError, Warning};
use crate::session::{load_session_with, read_csv, stage_of_session, Session, StageKind};
use crate::tracks::{image_key, parse_labels};

/// The default labels file of a stage folder (the spec's).
pub const LABELS_CSV: &str = "labels.csv";

/// Frames that cannot be shown get a warning each up to this many, then one for the rest.
const MAX_REFUSED_WARNINGS: usize = 10;

/// What the labelled folder is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LabelInput {
    /// A session folder.
    Session,
    /// One stage folder of a session.
    Stage {
        /// The session folder.
        session: PathBuf,
        /// The stage's name (`probe-init`, `validation/combined`).
        stage: String,
    },
    /// A folder of images.
    Folder,
}

/// Options of [`LabelStore::open`].
#[derive(Debug, Clone, PartialEq)]
pub struct LabelOptions {
    /// The labels file's name in each stage folder (or in the folder of images). Another name
    /// than `labels.csv` keeps a second observer's pass apart (`truscal label --labels-out`):
    /// its labels are the ones shown and saved, and `labels.csv` only tells which frames a
    /// folder of images has. A plain `.csv` file name. Default `labels.csv`.
    pub labels_file: String,
    /// How strictly `session.toml` is read.
    pub read: ReadOptions,
}

impl Default for LabelOptions {
    fn default() -> Self {
        Self {
            labels_file: LABELS_CSV.into(),
            read: ReadOptions::default(),
        }
    }
}

/// Checks a labels file name: a plain `.csv` file name (no folder), not `poses.csv`.
pub fn check_labels_name(name: &str) -> Result<(), PipelineError> {
    let bad = |why: &str| {
        Err(PipelineError::Input {
            path: PathBuf::from(name),
            message: format!("not a labels file name: {why}"),
        })
    };
    if name.contains(['/', '\\']) || name.starts_with('.') || name.chars().any(char::is_control) {
        return bad("give a plain file name (it is written in each stage folder), no folder");
    }
    if !name.ends_with(".csv") || name.len() <= 4 {
        return bad("a labels file name ends in .csv");
    }
    if name == "poses.csv" || name == "tracks.csv" {
        return bad("that file is not a labels file");
    }
    Ok(())
}

/// One folder whose frames share a labels file.
struct Folder {
    /// Stage name (a folder of images: the folder's name).
    stage: String,
    /// The folder.
    dir: PathBuf,
    /// Its path relative to the labelled folder, with a final `/` (empty for the folder
    /// itself).
    prefix: String,
    /// The frames of its `poses.csv`: frame id, plane, image key, line.
    poses: Vec<(i64, Plane, String, usize)>,
    /// Its `poses.csv` (a stage folder).
    poses_file: PathBuf,
    /// List the PNG files of `S/` and `T/` (a folder of images).
    scan: bool,
}

/// Whether `dir` is a session folder: a `session.toml` and at least one stage folder.
fn is_session(dir: &Path) -> bool {
    dir.join("session.toml").is_file()
        && (dir.join("validation").is_dir()
            || StageKind::CALIBRATION
                .iter()
                .any(|k| dir.join(k.folder()).join("poses.csv").is_file()))
}

/// The folders of a session's stages (only `only`, when given) that have images.
fn stage_folders(session: &Session, only: Option<&str>) -> Vec<Folder> {
    let mut out = Vec::new();
    for stage in &session.stages {
        if only.is_some_and(|o| o != stage.name) {
            continue;
        }
        let poses: Vec<(i64, Plane, String, usize)> = stage
            .rows
            .iter()
            .flat_map(|r| {
                Plane::ALL
                    .into_iter()
                    .filter_map(move |p| r.image(p).map(|img| (r.frame, p, image_key(img), r.line)))
            })
            .collect();
        if poses.is_empty() && stage.labels.is_none() {
            continue;
        }
        out.push(Folder {
            stage: stage.name.clone(),
            dir: stage.dir.clone(),
            prefix: if only.is_some() {
                String::new()
            } else {
                format!("{}/", stage.name)
            },
            poses_file: stage.poses_file(),
            poses,
            scan: false,
        });
    }
    out
}

/// The PNG files directly in `dir/S` and `dir/T`, by plane and name.
fn scan_images(dir: &Path) -> Vec<(Plane, String)> {
    let mut out = Vec::new();
    for plane in Plane::ALL {
        let Ok(entries) = fs::read_dir(dir.join(plane.as_str())) else {
            continue;
        };
        let mut names: Vec<String> = entries
            .flatten()
            .filter_map(|e| e.file_name().into_string().ok())
            .filter(|n| !n.starts_with('.') && n.to_ascii_lowercase().ends_with(".png"))
            .collect();
        names.sort();
        out.extend(names.into_iter().map(|n| (plane, format!("{plane}/{n}"))));
    }
    out
}

/// A labels row: image key, plane, label, line.
type Row = (String, Plane, LabelState, usize);

/// A labels file's bytes and its rows.
type FileRows = (Vec<u8>, Vec<Row>);

/// The rows of a labels file; `None` when there is no file.
/// A file with columns besides `image,plane,u,v` is refused: rewriting it would drop them.
fn read_rows(path: &Path, warnings: &mut Vec<Warning>) -> Result<Option<FileRows>, PipelineError> {
    let bytes = match fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(PipelineError::io(path, "read", e)),
    };
    let extra = read_csv(&bytes, path)?.unknown_columns(&["image", "plane", "u", "v"]);
    if let Some(w) = extra.first() {
        return Err(PipelineError::Input {
            path: path.to_path_buf(),
            message: format!(
                "{}: truscal label rewrites the file with the columns image,plane,u,v only and \
                 would drop it; remove the column or label into another file (--labels-out)",
                w.message.trim_end_matches(" ignored")
            ),
        });
    }
    let (labels, w) = parse_labels(&bytes, path)?;
    warnings.extend(w);
    let rows = labels
        .labels
        .into_iter()
        .map(|l| (image_key(&l.image), l.plane, LabelState::of_row(l.uv), l.line))
        .collect();
    Ok(Some((bytes, rows)))
}

/// The store being filled.
struct Builder {
    root: PathBuf,
    frames: Vec<Frame>,
    labels: Vec<LabelState>,
    files: Vec<LabelFile>,
    index: HashMap<(usize, String, Plane), usize>,
}

impl Builder {
    /// The frame of `folder`'s image `key` in `plane` (added when new).
    fn frame(
        &mut self,
        folder: &Folder,
        key: &str,
        plane: Plane,
        frame_id: Option<i64>,
        listed_at: (PathBuf, usize),
    ) -> usize {
        let file = self.files.len() - 1;
        if let Some(&i) = self.index.get(&(file, key.to_string(), plane)) {
            return i;
        }
        let rel = format!("{}{key}", folder.prefix);
        let (path, refused) = match resolve_inside(&self.root, &rel) {
            Ok(p) if p.is_file() => (p, None),
            Ok(p) => (p, Some("not a file".to_string())),
            Err(e) => (folder.dir.join(key), Some(e.to_string())),
        };
        let i = self.frames.len();
        self.frames.push(Frame {
            stage: folder.stage.clone(),
            image: key.to_string(),
            rel,
            plane,
            path,
            file,
            frame_id,
            listed_at,
            refused,
            proposal: None,
        });
        self.labels.push(LabelState::Absent);
        self.index.insert((file, key.to_string(), plane), i);
        i
    }

    /// Adds `folder`'s labels file and frames.
    fn folder(
        &mut self,
        folder: &Folder,
        opts: &LabelOptions,
        warnings: &mut Vec<Warning>,
    ) -> Result<(), PipelineError> {
        let path = folder.dir.join(&opts.labels_file);
        // temporary files of an earlier `truscal label` killed mid-save
        remove_stale_temps(&folder.dir);
        let rows = read_rows(&path, warnings)?;
        self.files.push(LabelFile {
            path: path.clone(),
            name: format!("{}{}", folder.prefix, opts.labels_file),
            on_disk: rows.as_ref().map(|(b, _)| b.clone()),
            saved: false,
        });
        for (id, plane, key, line) in &folder.poses {
            self.frame(folder, key, *plane, Some(*id), (folder.poses_file.clone(), *line));
        }
        for (key, plane, state, line) in rows.map(|(_, r)| r).unwrap_or_default() {
            let at = (path.clone(), line);
            let i = self.frame(folder, &key, plane, None, at);
            self.labels[i] = state;
        }
        if opts.labels_file != LABELS_CSV {
            // the first pass's frames (not its labels): both passes label the same frames
            let first = folder.dir.join(LABELS_CSV);
            for (key, plane, _, line) in read_rows(&first, &mut Vec::new())?
                .map(|(_, r)| r)
                .unwrap_or_default()
            {
                self.frame(folder, &key, plane, None, (first.clone(), line));
            }
        }
        if folder.scan {
            for (plane, key) in scan_images(&folder.dir) {
                let at = (folder.dir.join(&key), 0);
                self.frame(folder, &key, plane, None, at);
            }
        }
        Ok(())
    }
}

impl LabelStore {
    /// Opens the labelled folder `dir` (a session, a stage folder of one, or a folder of
    /// images; see the module docs of [`super::source`]) with its labels; no detection yet
    /// ([`LabelStore::propose`]). Returns the store and the warnings of reading it.
    pub fn open(dir: &Path, opts: &LabelOptions) -> Result<(Self, Vec<Warning>), PipelineError> {
        check_labels_name(&opts.labels_file)?;
        let input_error = |message: &str| PipelineError::Input {
            path: dir.to_path_buf(),
            message: message.into(),
        };
        match fs::metadata(dir) {
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Err(input_error("no such folder")),
            Err(e) => return Err(PipelineError::io(dir, "read", e)),
            Ok(m) if !m.is_dir() => {
                return Err(input_error(
                    "is a file: give a session, a stage folder or a folder of images",
                ))
            }
            Ok(_) => {}
        }
        let root = fs::canonicalize(dir).map_err(|e| PipelineError::io(dir, "read", e))?;
        let mut warnings = Vec::new();
        let (input, config, session, folders) = if let Some((sroot, stage)) = stage_of_session(&root) {
            let s = load_session_with(&sroot, &opts.read)?;
            let stage_dir = root.clone();
            warnings.extend(
                s.warnings
                    .iter()
                    .filter(|w| w.file.starts_with(&stage_dir) || w.file.ends_with("session.toml"))
                    .cloned(),
            );
            let folders = stage_folders(&s, Some(&stage));
            let input = LabelInput::Stage {
                session: sroot,
                stage,
            };
            (input, s.config.clone(), Some(s), folders)
        } else if is_session(&root) {
            let s = load_session_with(&root, &opts.read)?;
            warnings.extend(s.warnings.iter().cloned());
            let folders = stage_folders(&s, None);
            (LabelInput::Session, s.config.clone(), Some(s), folders)
        } else {
            let toml = root.join("session.toml");
            let config = if toml.is_file() {
                let text = fs::read_to_string(&toml).map_err(|e| PipelineError::io(&toml, "read", e))?;
                let (c, w) = SessionConfig::parse_with(&text, &toml, &opts.read)?;
                warnings.extend(w);
                c
            } else {
                SessionConfig::default()
            };
            let folder = Folder {
                stage: root
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default(),
                dir: root.clone(),
                prefix: String::new(),
                poses_file: PathBuf::new(),
                poses: Vec::new(),
                scan: true,
            };
            (LabelInput::Folder, config, None, vec![folder])
        };
        let mut b = Builder {
            root,
            frames: Vec::new(),
            labels: Vec::new(),
            files: Vec::new(),
            index: HashMap::new(),
        };
        for folder in &folders {
            b.folder(folder, opts, &mut warnings)?;
        }
        if b.frames.is_empty() {
            return Err(input_error(
                "no frames to label: not a session with image stages, a stage folder with \
                 images, nor a folder of images (PNG files in S/ and T/, or a labels.csv); see \
                 docs/format.md",
            ));
        }
        let refused: Vec<&Frame> = b.frames.iter().filter(|f| f.refused.is_some()).collect();
        for f in refused.iter().take(MAX_REFUSED_WARNINGS) {
            let why = f.refused.as_deref().unwrap_or_default();
            let (file, line) = &f.listed_at;
            let message = format!(
                "frame {}: {why}: cannot be shown or labelled (its row is kept)",
                f.rel
            );
            warnings.push(Warning::new(file, (*line > 0).then_some(*line), message));
        }
        if refused.len() > MAX_REFUSED_WARNINGS {
            warnings.push(Warning::new(
                &b.root,
                None,
                format!(
                    "{} more frames cannot be shown or labelled",
                    refused.len() - MAX_REFUSED_WARNINGS
                ),
            ));
        }
        let store = LabelStore {
            root: b.root,
            input,
            config,
            session,
            frames: b.frames,
            labels: b.labels,
            files: b.files,
            history: Vec::new(),
        };
        Ok((store, warnings))
    }
}
