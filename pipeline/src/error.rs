//! Errors and warnings of the pipeline's session I/O.
//!
//! Every message names the file it is about and, where there is one, the line
//! (1-based, as an editor shows it; line 1 of a CSV file is its header) and the
//! column or TOML key, e.g. `pivot/poses.csv:7: column right_qw: "abc" is not a number`.

use std::fmt;
use std::path::{Path, PathBuf};

use thiserror::Error;
use truscal_geometry::GeometryError;

/// `file:line`, or `file` alone when there is no line.
fn at(file: &Path, line: Option<usize>) -> String {
    match line {
        Some(l) => format!("{}:{l}", file.display()),
        None => file.display().to_string(),
    }
}

/// An operating-system error in the user's terms: "no such file or folder" rather than
/// "No such file or directory (os error 2)"; other errors as the system words them.
fn io_text(e: &std::io::Error) -> String {
    use std::io::ErrorKind;
    match e.kind() {
        ErrorKind::NotFound => "no such file or folder".into(),
        ErrorKind::PermissionDenied => "permission denied".into(),
        ErrorKind::NotADirectory => "a part of the path is a file, not a folder".into(),
        ErrorKind::IsADirectory => "it is a folder, not a file".into(),
        ErrorKind::StorageFull => "the disk is full".into(),
        _ => e.to_string(),
    }
}

/// Why a session, a tracks file, a frame or an output could not be read or written.
#[derive(Debug, Error)]
pub enum PipelineError {
    /// The operating system refused to read or write a file (missing, permissions, disk full).
    #[error("{}: cannot {op}: {}", path.display(), io_text(source))]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// What was attempted (`"read"`, `"write"`, `"create folder"`, ...).
        op: &'static str,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// A file that is not valid TOML (or not UTF-8).
    #[error("{}: TOML syntax error: {message}", at(path, *line))]
    TomlSyntax {
        /// The TOML file.
        path: PathBuf,
        /// Line of the error, when known.
        line: Option<usize>,
        /// The parser's message.
        message: String,
    },
    /// A TOML key whose value has the wrong type or an unknown value, or a missing required key.
    #[error("{}: key {key}: {message}", at(path, *line))]
    BadValue {
        /// The TOML file.
        path: PathBuf,
        /// Line of the value (`None` for a missing key).
        line: Option<usize>,
        /// Dotted key, e.g. `planes.S.spacing_mm`.
        key: String,
        /// What is wrong, with the value found.
        message: String,
    },
    /// A `session.toml` key that is not part of the format but close to one that is (a likely
    /// typo, which would otherwise change the result without a word).
    #[error("{}: unknown key `{key}` {table}; did you mean `{suggestion}`?", at(path, *line))]
    UnknownKey {
        /// The TOML file.
        path: PathBuf,
        /// Line of the key.
        line: Option<usize>,
        /// The key as written.
        key: String,
        /// Where it is: `in [planes.T]`, `in [needle]`, `at the top level`.
        table: String,
        /// The known key it is close to.
        suggestion: String,
    },
    /// An input that is not what the command reads (missing, a file for a folder, a folder
    /// without session.toml, ...).
    #[error("{}: {message}", path.display())]
    Input {
        /// The path given.
        path: PathBuf,
        /// What it is and what was expected, in the user's terms.
        message: String,
    },
    /// A `format` this version of the pipeline does not read.
    #[error("{}: key format: unsupported format version {found:?} (this version reads {expected:?})",
        at(path, *line))]
    UnsupportedFormat {
        /// The file.
        path: PathBuf,
        /// Line of the `format` value.
        line: Option<usize>,
        /// The format found.
        found: String,
        /// The format this version reads.
        expected: &'static str,
    },
    /// A pixel spacing that is not finite and positive.
    #[error("{}: key {key}: pixel spacing [{sx_mm}, {sy_mm}] mm must be finite and > 0", at(path, *line))]
    BadSpacing {
        /// The file.
        path: PathBuf,
        /// Line of the value.
        line: Option<usize>,
        /// Dotted key, e.g. `planes.S.spacing_mm`.
        key: String,
        /// The spacing found along `u`, mm/px.
        sx_mm: f64,
        /// The spacing found along `v`, mm/px.
        sy_mm: f64,
    },
    /// A CSV file that cannot be split into records (bad quoting, ragged rows, not UTF-8, empty).
    #[error("{}: {message}", at(path, *line))]
    Csv {
        /// The CSV file.
        path: PathBuf,
        /// Line of the offending record, when known.
        line: Option<usize>,
        /// What is wrong.
        message: String,
    },
    /// A CSV header without a column that is required.
    #[error("{}:1: missing column {column} (required {why})", path.display())]
    MissingColumn {
        /// The CSV file.
        path: PathBuf,
        /// The column's name.
        column: String,
        /// Who requires it, e.g. `by stage probe-rotation`.
        why: String,
    },
    /// A CSV header that names the same column twice.
    #[error("{}:1: column {column} appears twice in the header", path.display())]
    DuplicateColumn {
        /// The CSV file.
        path: PathBuf,
        /// The column's name.
        column: String,
    },
    /// A required value that is empty.
    #[error("{}:{line}: column {column}: empty, a value is required", path.display())]
    MissingValue {
        /// The CSV file.
        path: PathBuf,
        /// Line of the row.
        line: usize,
        /// The column's name.
        column: String,
    },
    /// A value that is not a (finite) number or not an integer.
    #[error("{}:{line}: column {column}: {value:?} is not {expected}", path.display())]
    BadNumber {
        /// The CSV file.
        path: PathBuf,
        /// Line of the row.
        line: usize,
        /// The column's name.
        column: String,
        /// The text found.
        value: String,
        /// What was expected: `"a number"`, `"a finite number"`, `"an integer"`.
        expected: &'static str,
    },
    /// A pose whose quaternion is zero, not finite or not normalisable.
    #[error("{}:{line}: columns {pose}_qx..{pose}_qw: {source}", path.display())]
    BadQuaternion {
        /// The CSV file.
        path: PathBuf,
        /// Line of the row.
        line: usize,
        /// Which pose: `"right"` or `"left"`.
        pose: &'static str,
        /// The geometry crate's reason.
        #[source]
        source: GeometryError,
    },
    /// A pose with some but not all of its 7 columns filled.
    #[error("{}:{line}: pose {pose} is partly filled (empty: {}); fill all 7 columns or none",
        path.display(), empty.join(", "))]
    PartialPose {
        /// The CSV file.
        path: PathBuf,
        /// Line of the row.
        line: usize,
        /// Which pose: `"right"` or `"left"`.
        pose: &'static str,
        /// The pose's empty columns.
        empty: Vec<String>,
    },
    /// A frame id used twice within one stage.
    #[error("{}:{line}: frame {frame} already used on line {first_line}", path.display())]
    DuplicateFrame {
        /// The CSV file.
        path: PathBuf,
        /// Line of the second use.
        line: usize,
        /// The frame id.
        frame: i64,
        /// Line of the first use.
        first_line: usize,
    },
    /// An image path that is absolute or leaves its stage folder.
    #[error("{}:{line}: column {column}: image path {value:?} {why}", path.display())]
    BadImagePath {
        /// The CSV file.
        path: PathBuf,
        /// Line of the row.
        line: usize,
        /// The column's name.
        column: String,
        /// The path found.
        value: String,
        /// Why it is refused.
        why: &'static str,
    },
    /// Any other bad value in a CSV field (plane name, half-filled `u, v`, ...).
    #[error("{}:{line}: column {column}: {message}", path.display())]
    BadField {
        /// The CSV file.
        path: PathBuf,
        /// Line of the row.
        line: usize,
        /// The column's name.
        column: String,
        /// What is wrong, with the value found.
        message: String,
    },
    /// A CSV row that contradicts another row or the session (duplicate label, unknown stage or image).
    #[error("{}:{line}: {message}", path.display())]
    BadRow {
        /// The CSV file.
        path: PathBuf,
        /// Line of the row.
        line: usize,
        /// What is wrong.
        message: String,
    },
    /// A labels-style file that does not say which stage it belongs to.
    #[error("{}: no stage column and not a stage's labels.csv of this session: cannot tell its stage",
        path.display())]
    NoStage {
        /// The file.
        path: PathBuf,
    },
    /// An image file that cannot be decoded (truncated, not an image, unsupported pixel type).
    #[error("{}: {message}", path.display())]
    Image {
        /// The image file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// An output folder or file that cannot be used as asked.
    #[error("{}: {message}", path.display())]
    Output {
        /// The folder or file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
}

impl PipelineError {
    /// The file the error is about.
    pub fn file(&self) -> &Path {
        use PipelineError::*;
        match self {
            Io { path, .. }
            | TomlSyntax { path, .. }
            | BadValue { path, .. }
            | UnknownKey { path, .. }
            | Input { path, .. }
            | UnsupportedFormat { path, .. }
            | BadSpacing { path, .. }
            | Csv { path, .. }
            | MissingColumn { path, .. }
            | DuplicateColumn { path, .. }
            | MissingValue { path, .. }
            | BadNumber { path, .. }
            | BadQuaternion { path, .. }
            | PartialPose { path, .. }
            | DuplicateFrame { path, .. }
            | BadImagePath { path, .. }
            | BadField { path, .. }
            | BadRow { path, .. }
            | NoStage { path }
            | Image { path, .. }
            | Output { path, .. } => path,
        }
    }

    /// The 1-based line the error is about, when there is one (1 = a CSV header).
    pub fn line(&self) -> Option<usize> {
        use PipelineError::*;
        match self {
            TomlSyntax { line, .. }
            | BadValue { line, .. }
            | UnknownKey { line, .. }
            | UnsupportedFormat { line, .. }
            | BadSpacing { line, .. }
            | Csv { line, .. } => *line,
            MissingColumn { .. } | DuplicateColumn { .. } => Some(1),
            MissingValue { line, .. }
            | BadNumber { line, .. }
            | BadQuaternion { line, .. }
            | PartialPose { line, .. }
            | DuplicateFrame { line, .. }
            | BadImagePath { line, .. }
            | BadField { line, .. }
            | BadRow { line, .. } => Some(*line),
            Io { .. } | Input { .. } | NoStage { .. } | Image { .. } | Output { .. } => None,
        }
    }

    /// An [`PipelineError::Io`] error.
    pub(crate) fn io(path: impl Into<PathBuf>, op: &'static str, source: std::io::Error) -> Self {
        PipelineError::Io {
            path: path.into(),
            op,
            source,
        }
    }
}

/// A non-fatal problem found while reading (missing stage, unknown key or column, ...).
///
/// The library collects warnings and returns them; it never prints them.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Warning {
    /// The file or folder the warning is about.
    pub file: PathBuf,
    /// 1-based line, when there is one.
    pub line: Option<usize>,
    /// What was found and what was done about it.
    pub message: String,
}

impl Warning {
    /// A warning about `file` (at `line`, when known).
    pub fn new(file: impl Into<PathBuf>, line: Option<usize>, message: impl Into<String>) -> Self {
        Self {
            file: file.into(),
            line,
            message: message.into(),
        }
    }
}

impl fmt::Display for Warning {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", at(&self.file, self.line), self.message)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_name_file_line_and_column() {
        let e = PipelineError::BadNumber {
            path: PathBuf::from("pivot/poses.csv"),
            line: 7,
            column: "right_qw".into(),
            value: "abc".into(),
            expected: "a number",
        };
        assert_eq!(
            e.to_string(),
            r#"pivot/poses.csv:7: column right_qw: "abc" is not a number"#
        );
        assert_eq!(e.line(), Some(7));
        assert_eq!(e.file(), Path::new("pivot/poses.csv"));
        let e = PipelineError::BadValue {
            path: PathBuf::from("session.toml"),
            line: None,
            key: "format".into(),
            message: "missing".into(),
        };
        assert_eq!(e.to_string(), "session.toml: key format: missing");
        let w = Warning::new("session.toml", Some(3), "unknown key foo ignored");
        assert_eq!(w.to_string(), "session.toml:3: unknown key foo ignored");
    }
}
