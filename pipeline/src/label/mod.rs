//! The label store of `truscal label`: the frames of a session, a stage folder or a folder of
//! images, the detector's proposal for each, the hand labels, and their saving.
//!
//! Labels are the needle's **axis** point in pixels (`docs/format.md`, `labels.csv`): `(u, v)`
//! = (column, row), pixel centres at integers. Every change is saved at once: the stage's (or
//! folder's) labels file is rewritten through a temporary file and a rename
//! ([`crate::atomic::write_atomic`]), so a reader, or a server killed mid-save, sees the
//! previous file or the new one, never a part. The first save of a run keeps the file as it was
//! before the run in `<name>.bak` beside it (`labels.csv.bak`). A file changed on disk by
//! someone else since the store read or wrote it is not overwritten
//! ([`LabelError::ChangedOnDisk`]).
//!
//! - [`source`]: which frames a folder holds and which labels file each belongs to;
//! - [`proposals`]: the detector's proposal for every frame, and the order of the frames worth a
//!   look;
//! - [`compare`]: two label passes of the same frames against each other (inter-observer error);
//! - [`paths`]: the paths a page may ask for.

pub mod compare;
pub mod paths;
pub mod proposals;
pub mod source;

use std::fs;
use std::path::{Path, PathBuf};

use thiserror::Error;
use truscal_geometry::Plane;

use crate::atomic::write_atomic;
use crate::config::SessionConfig;
use crate::detection::DetectOptions;
use crate::error::PipelineError;
use crate::session::Session;

pub use paths::{resolve_inside, PathRefusal};
pub use proposals::AGREE_PX;
pub use source::{LabelInput, LabelOptions};

/// The label of one frame, as a row of its labels file says.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LabelState {
    /// No row: not labelled.
    Absent,
    /// A row with `u, v` empty: the needle is not visible in the frame.
    NoNeedle,
    /// A row with the needle-axis point, pixels.
    Point {
        /// Column, px (pixel centres at integers).
        u_px: f64,
        /// Row, px.
        v_px: f64,
    },
}

impl LabelState {
    /// The state of a labels file row (`None`: not visible).
    pub fn of_row(uv: Option<(f64, f64)>) -> Self {
        match uv {
            Some((u_px, v_px)) => Self::Point { u_px, v_px },
            None => Self::NoNeedle,
        }
    }

    /// The point, when there is one.
    pub fn point(self) -> Option<(f64, f64)> {
        match self {
            Self::Point { u_px, v_px } => Some((u_px, v_px)),
            _ => None,
        }
    }
}

/// The detector's answer for one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Proposal {
    /// The needle-axis point it reports, pixels; `None`: nothing found.
    pub uv: Option<(f64, f64)>,
    /// Its confidence, 0 to 1 (higher is better).
    pub score: f64,
}

/// One frame to label.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// The stage it belongs to (`probe-init`, `validation/combined`); the folder's name for a
    /// folder of images.
    pub stage: String,
    /// The image, relative to its stage folder, `/`-separated: the `image` of its labels row.
    pub image: String,
    /// The image relative to the labelled folder, `/`-separated: the name the page asks for.
    pub rel: String,
    /// The plane it shows.
    pub plane: Plane,
    /// The image file.
    pub path: PathBuf,
    /// Index of its labels file in [`LabelStore::files`].
    pub file: usize,
    /// Its frame id in the stage's `poses.csv`, when it is in one.
    pub frame_id: Option<i64>,
    /// The file and line that list it: a `poses.csv` row, a labels row, or (an image found in
    /// `S/` or `T/`) the image itself and line 0.
    pub listed_at: (PathBuf, usize),
    /// Why its image cannot be shown (missing, outside the folder); such a frame keeps its
    /// labels row but cannot be labelled.
    pub refused: Option<String>,
    /// The detector's proposal (after [`LabelStore::propose`]; `None` for a frame it could not
    /// read).
    pub proposal: Option<Proposal>,
}

/// One labels file of the store (one per stage folder, or the folder's).
#[derive(Debug, Clone, PartialEq)]
pub struct LabelFile {
    /// The file (`<stage folder>/labels.csv`, or the `--labels-out` name).
    pub path: PathBuf,
    /// Its name relative to the labelled folder, `/`-separated, for messages.
    pub name: String,
    /// Its bytes as last read or written by the store (`None`: no file yet).
    on_disk: Option<Vec<u8>>,
    /// Whether this run has saved the file (and so made its backup).
    saved: bool,
}

impl LabelFile {
    /// The backup of the file as it was before this run: `<name>.bak` beside it.
    pub fn backup_path(&self) -> PathBuf {
        let mut name = self.path.file_name().unwrap_or_default().to_os_string();
        name.push(".bak");
        self.path.with_file_name(name)
    }
}

/// Why a change was not made.
#[derive(Debug, Error)]
pub enum LabelError {
    /// A frame number that is not one of the store's.
    #[error("frame {frame} does not exist ({count} frames)")]
    UnknownFrame {
        /// The number asked for.
        frame: usize,
        /// How many frames there are.
        count: usize,
    },
    /// A frame whose image cannot be shown.
    #[error("frame {image} cannot be labelled: {why}")]
    Refused {
        /// The frame's image.
        image: String,
        /// Why its image is refused.
        why: String,
    },
    /// A point that is not a finite pixel position.
    #[error("frame {image}: ({u}, {v}) is not a pixel position")]
    BadPoint {
        /// The frame's image.
        image: String,
        /// Column given.
        u: f64,
        /// Row given.
        v: f64,
    },
    /// The labels file changed on disk since the store read or wrote it (another program, or
    /// a second `truscal label` on the same folder): not overwritten.
    #[error("{}: changed on disk since truscal label read it (another program or a second truscal label?): not overwritten; restart truscal label to load it", path.display())]
    ChangedOnDisk {
        /// The labels file.
        path: PathBuf,
    },
    /// The file could not be written (the change is not kept).
    #[error(transparent)]
    Save(#[from] PipelineError),
}

/// The frames of a labelled folder with their labels and proposals; see the module docs.
#[derive(Debug)]
pub struct LabelStore {
    root: PathBuf,
    input: LabelInput,
    config: SessionConfig,
    session: Option<Session>,
    frames: Vec<Frame>,
    labels: Vec<LabelState>,
    files: Vec<LabelFile>,
    /// Every change made, oldest first: the frame and its state before the change.
    history: Vec<(usize, LabelState)>,
}

impl LabelStore {
    /// The labelled folder (canonical).
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// What the folder is.
    pub fn input(&self) -> &LabelInput {
        &self.input
    }

    /// The `session.toml` that applies (default when none does).
    pub fn config(&self) -> &SessionConfig {
        &self.config
    }

    /// The detector's options for these frames ([`DetectOptions::for_session`]): also the
    /// echo-to-axis shift (`s.axis_offset_px`, `t.axis_offset_px`) and the T fan apex
    /// (`t.apex_px`) the page draws.
    pub fn detect_options(&self) -> DetectOptions {
        let mut o = DetectOptions::for_session(&self.config);
        o.associate.enabled = self.session.is_some();
        o
    }

    /// The frames, in stage and `poses.csv` order (a folder: its labels file's order, then the
    /// other images of `S/` and `T/` by name).
    pub fn frames(&self) -> &[Frame] {
        &self.frames
    }

    /// The labels files.
    pub fn files(&self) -> &[LabelFile] {
        &self.files
    }

    /// The label of frame `i` (`Absent` for an unknown frame).
    pub fn label(&self, i: usize) -> LabelState {
        self.labels.get(i).copied().unwrap_or(LabelState::Absent)
    }

    /// How many changes [`LabelStore::undo`] can take back.
    pub fn history_len(&self) -> usize {
        self.history.len()
    }

    /// The frame whose image is `rel` (relative to the folder), resolved inside the folder:
    /// refused for `..`, absolute paths, links out of the folder, and files that are not frames.
    pub fn frame_file(&self, rel: &str) -> Result<(usize, PathBuf), PathRefusal> {
        let path = resolve_inside(&self.root, rel)?;
        let key = paths::normalise(rel);
        self.frames
            .iter()
            .position(|f| f.rel == key && f.refused.is_none())
            .map(|i| (i, path))
            .ok_or(PathRefusal::NotAFrame { path: rel.into() })
    }

    /// Sets the label of frame `i` and saves its labels file; a change that changes nothing
    /// is not saved. Returns the file saved, if any. On error the label stays as it was.
    pub fn set(&mut self, i: usize, state: LabelState) -> Result<Option<PathBuf>, LabelError> {
        let frame = self.frames.get(i).ok_or(LabelError::UnknownFrame {
            frame: i,
            count: self.frames.len(),
        })?;
        if let Some(why) = &frame.refused {
            return Err(LabelError::Refused {
                image: frame.rel.clone(),
                why: why.clone(),
            });
        }
        if let LabelState::Point { u_px, v_px } = state {
            if !(u_px.is_finite() && v_px.is_finite()) || u_px.abs().max(v_px.abs()) > 1e6 {
                return Err(LabelError::BadPoint {
                    image: frame.rel.clone(),
                    u: u_px,
                    v: v_px,
                });
            }
        }
        let before = self.labels[i];
        if before == state {
            return Ok(None);
        }
        self.labels[i] = state;
        match self.save(self.frames[i].file) {
            Ok(p) => {
                self.history.push((i, before));
                Ok(Some(p))
            }
            Err(e) => {
                self.labels[i] = before;
                Err(e)
            }
        }
    }

    /// Takes back the last change (and saves): the frame it restored, `None` when there is
    /// nothing to take back.
    pub fn undo(&mut self) -> Result<Option<usize>, LabelError> {
        let Some((i, before)) = self.history.pop() else {
            return Ok(None);
        };
        let after = self.labels[i];
        self.labels[i] = before;
        if let Err(e) = self.save(self.frames[i].file) {
            self.labels[i] = after;
            self.history.push((i, before));
            return Err(e);
        }
        Ok(Some(i))
    }

    /// The text of labels file `file`: header `image,plane,u,v`, a row per labelled frame in
    /// frame order, numbers in Rust's shortest round-trip form.
    pub fn file_text(&self, file: usize) -> String {
        let mut w = csv::WriterBuilder::new()
            .terminator(csv::Terminator::Any(b'\n'))
            .from_writer(Vec::new());
        // Writing records to a Vec cannot fail.
        let _ = w.write_record(["image", "plane", "u", "v"]);
        for (f, l) in self.frames.iter().zip(&self.labels) {
            if f.file != file {
                continue;
            }
            let (u, v) = match l {
                LabelState::Absent => continue,
                LabelState::NoNeedle => (String::new(), String::new()),
                LabelState::Point { u_px, v_px } => (u_px.to_string(), v_px.to_string()),
            };
            let _ = w.write_record([f.image.as_str(), f.plane.as_str(), &u, &v]);
        }
        let bytes = w.into_inner().unwrap_or_default();
        String::from_utf8_lossy(&bytes).into_owned()
    }

    /// Writes labels file `file` atomically, after a backup of the file as it was before this
    /// run (at its first save); refuses a file changed on disk meanwhile.
    fn save(&mut self, file: usize) -> Result<PathBuf, LabelError> {
        let text = self.file_text(file);
        let f = &mut self.files[file];
        let now = match fs::read(&f.path) {
            Ok(b) => Some(b),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
            Err(e) => return Err(PipelineError::io(&f.path, "read", e).into()),
        };
        if now != f.on_disk {
            return Err(LabelError::ChangedOnDisk { path: f.path.clone() });
        }
        if !f.saved {
            if let Some(before) = &now {
                write_atomic(&f.backup_path(), before)?;
            }
        }
        write_atomic(&f.path, text.as_bytes())?;
        f.on_disk = Some(text.into_bytes());
        f.saved = true;
        Ok(f.path.clone())
    }
}

#[cfg(test)]
mod tests;
