//! Errors of the importers. Each names the file and, where there is one, the topic and the time
//! (seconds on the recording's clock), and says what to do.

use std::path::{Path, PathBuf};

use thiserror::Error;

use crate::error::PipelineError;

/// Why a recording could not be imported.
#[derive(Debug, Error)]
pub enum ImportError {
    /// `MAP.toml` is not valid or has an unknown key or a bad value.
    #[error("{}{}: {message}", path.display(), line.map(|l| format!(":{l}")).unwrap_or_default())]
    Map {
        /// The map file.
        path: PathBuf,
        /// Line of the error, when known.
        line: Option<usize>,
        /// What is wrong.
        message: String,
    },
    /// A topic the map names is not in the recording.
    #[error("{}: topic {topic} {detail}", path.display())]
    MissingTopic {
        /// The recording.
        path: PathBuf,
        /// The topic looked for.
        topic: String,
        /// What it was for, the topics the bag has, and the MAP.toml key to set.
        detail: String,
    },
    /// A topic whose message type (or encoding, or stored schema) does not fit its role.
    #[error("{}: topic {topic}: {detail}", path.display())]
    UnknownMessageType {
        /// The recording.
        path: PathBuf,
        /// The topic.
        topic: String,
        /// The type and encoding found, the role, and the types accepted.
        detail: String,
    },
    /// A message that does not decode (bad CDR, an image encoding that is not supported, ...).
    #[error("{}: topic {topic} at t = {time_s:.6} s: {message}", path.display())]
    Decode {
        /// The recording.
        path: PathBuf,
        /// The topic.
        topic: String,
        /// Log time of the message, s.
        time_s: f64,
        /// What is wrong and what to do.
        message: String,
    },
    /// The flanges never stay still long enough for a state.
    #[error("{}: {message}", path.display())]
    NeverSettles {
        /// The recording.
        path: PathBuf,
        /// Which stage and time span, the smallest spread seen, and what to change.
        message: String,
    },
    /// Anything else wrong with the recording's content (no poses, bad stage names, ...).
    #[error("{}: {message}", path.display())]
    Content {
        /// The recording (or the file at fault).
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A file could not be read or written, or a CSV file of the map is not valid.
    #[error(transparent)]
    Session(#[from] PipelineError),
    /// The PLUS sequence could not be read.
    #[error(transparent)]
    Plus(#[from] crate::mha::MhaError),
}

impl ImportError {
    /// A file that could not be read or written.
    pub(crate) fn io(path: &Path, op: &'static str, source: std::io::Error) -> Self {
        ImportError::Session(PipelineError::io(path, op, source))
    }

    /// An [`ImportError::Content`].
    pub(crate) fn content(path: &Path, message: impl Into<String>) -> Self {
        ImportError::Content {
            path: path.to_path_buf(),
            message: message.into(),
        }
    }
}
