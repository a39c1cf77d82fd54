//! Errors of the simulator.

use std::path::PathBuf;

/// Everything that can go wrong while writing a simulated session.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// An option is out of its valid range.
    #[error("invalid option {what}: {why}")]
    BadOption {
        /// The option's name.
        what: &'static str,
        /// Why it is rejected.
        why: String,
    },
    /// A file or folder could not be written.
    #[error("cannot write {path}: {source}")]
    Io {
        /// The path being written.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// A CSV file could not be written.
    #[error("cannot write CSV {path}: {source}")]
    Csv {
        /// The path being written.
        path: PathBuf,
        /// The underlying error.
        source: csv::Error,
    },
    /// A PNG frame could not be encoded or written.
    #[error("cannot write image {path}: {source}")]
    Image {
        /// The path being written.
        path: PathBuf,
        /// The underlying error.
        source: image::ImageError,
    },
    /// A document could not be serialised.
    #[error("cannot serialise {what}: {why}")]
    Serialise {
        /// What was being serialised.
        what: &'static str,
        /// The serialiser's message.
        why: String,
    },
    /// The geometry library rejected a value.
    #[error(transparent)]
    Geometry(#[from] truscal_geometry::GeometryError),
}
