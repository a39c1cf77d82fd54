//! Header-indexed CSV reading with line numbers, and the checked relative paths of images,
//! shared by the `poses.csv`, `labels.csv` and `tracks.csv` readers.

use std::collections::HashMap;
use std::path::{Component, Path, PathBuf};

use truscal_geometry::frames::isometry_from_ros;

use crate::error::{PipelineError, Warning};

/// A normalised path relative to a stage folder, or why it is refused.
///
/// `\` is read as `/`; `.` components are dropped; `..`, roots and drive letters are refused.
pub(crate) fn relative_path(value: &str) -> Result<PathBuf, &'static str> {
    let value = value.replace('\\', "/");
    let mut out = PathBuf::new();
    for (i, c) in Path::new(&value).components().enumerate() {
        match c {
            Component::Normal(s) => {
                let b = s.as_encoded_bytes();
                if i == 0 && b.len() == 2 && b[1] == b':' && b[0].is_ascii_alphabetic() {
                    return Err("is absolute (must be relative to the stage folder)");
                }
                out.push(s);
            }
            Component::CurDir => {}
            Component::ParentDir => return Err("leaves the stage folder (\"..\")"),
            Component::RootDir | Component::Prefix(_) => {
                return Err("is absolute (must be relative to the stage folder)")
            }
        }
    }
    if out.as_os_str().is_empty() {
        return Err("names no file");
    }
    Ok(out)
}

/// A header-indexed CSV file: values trimmed, line numbers kept (line 1 = header).
pub(crate) struct CsvTable {
    pub path: PathBuf,
    index: HashMap<String, usize>,
    header: Vec<String>,
    pub records: Vec<(usize, csv::StringRecord)>,
}

/// Reads all records of a CSV file with a header row.
pub(crate) fn read_csv(bytes: &[u8], path: &Path) -> Result<CsvTable, PipelineError> {
    let bytes = bytes.strip_prefix("\u{feff}".as_bytes()).unwrap_or(bytes);
    let csv_err = |e: csv::Error| {
        let line = e.position().map(|p| p.line() as usize);
        let message = match e.kind() {
            csv::ErrorKind::UnequalLengths {
                expected_len, len, ..
            } => {
                format!("row has {len} fields, the header has {expected_len}")
            }
            csv::ErrorKind::Utf8 { err, .. } => format!("field {} is not UTF-8 text", err.field() + 1),
            _ => format!("bad CSV: {e}"),
        };
        PipelineError::Csv {
            path: path.to_path_buf(),
            line,
            message,
        }
    };
    let mut rdr = csv::ReaderBuilder::new()
        .has_headers(true)
        .trim(csv::Trim::All)
        .from_reader(bytes);
    let header: Vec<String> = rdr
        .headers()
        .map_err(csv_err)?
        .iter()
        .map(str::to_string)
        .collect();
    if header.iter().all(String::is_empty) {
        return Err(PipelineError::Csv {
            path: path.to_path_buf(),
            line: Some(1),
            message: "no header row (empty file?)".into(),
        });
    }
    let mut index = HashMap::new();
    for (i, name) in header.iter().enumerate().filter(|(_, n)| !n.is_empty()) {
        if index.insert(name.clone(), i).is_some() {
            return Err(PipelineError::DuplicateColumn {
                path: path.to_path_buf(),
                column: name.clone(),
            });
        }
    }
    let mut records = Vec::new();
    for rec in rdr.records() {
        let rec = rec.map_err(csv_err)?;
        let line = rec.position().map_or(0, |p| p.line() as usize);
        records.push((line, rec));
    }
    Ok(CsvTable {
        path: path.to_path_buf(),
        index,
        header,
        records,
    })
}

impl CsvTable {
    pub fn has(&self, col: &str) -> bool {
        self.index.contains_key(col)
    }

    pub fn require(&self, col: &str, why: &str) -> Result<(), PipelineError> {
        if self.has(col) {
            Ok(())
        } else {
            Err(PipelineError::MissingColumn {
                path: self.path.clone(),
                column: col.to_string(),
                why: why.to_string(),
            })
        }
    }

    /// A warning for each header column not in `known`.
    pub fn unknown_columns(&self, known: &[&str]) -> Vec<Warning> {
        self.header
            .iter()
            .filter(|h| !h.is_empty() && !known.contains(&h.as_str()))
            .map(|h| {
                let hint = crate::suggest::closest(h, known)
                    .filter(|k| !self.has(k))
                    .map(|k| format!(" (did you mean {k}?)"))
                    .unwrap_or_default();
                Warning::new(&self.path, Some(1), format!("unknown column {h} ignored{hint}"))
            })
            .collect()
    }

    pub fn rows(&self) -> impl Iterator<Item = CsvRow<'_>> {
        self.records.iter().map(move |(line, rec)| CsvRow {
            table: self,
            line: *line,
            rec,
        })
    }
}

/// One record of a [`CsvTable`].
pub(crate) struct CsvRow<'a> {
    table: &'a CsvTable,
    pub line: usize,
    rec: &'a csv::StringRecord,
}

impl<'a> CsvRow<'a> {
    /// The value of `col`; `None` when the column is absent or the value empty.
    pub fn text(&self, col: &str) -> Option<&'a str> {
        let i = *self.table.index.get(col)?;
        self.rec.get(i).filter(|s| !s.is_empty())
    }

    pub fn missing(&self, col: &str) -> PipelineError {
        PipelineError::MissingValue {
            path: self.table.path.clone(),
            line: self.line,
            column: col.to_string(),
        }
    }

    pub fn bad_field(&self, col: &str, message: String) -> PipelineError {
        PipelineError::BadField {
            path: self.table.path.clone(),
            line: self.line,
            column: col.to_string(),
            message,
        }
    }

    fn bad_number(&self, col: &str, value: &str, expected: &'static str) -> PipelineError {
        PipelineError::BadNumber {
            path: self.table.path.clone(),
            line: self.line,
            column: col.to_string(),
            value: value.to_string(),
            expected,
        }
    }

    /// A finite number, or `None` when absent or empty.
    pub fn f64(&self, col: &str) -> Result<Option<f64>, PipelineError> {
        let Some(s) = self.text(col) else { return Ok(None) };
        match s.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(Some(v)),
            Ok(_) => Err(self.bad_number(col, s, "a finite number")),
            Err(_) => Err(self.bad_number(col, s, "a number")),
        }
    }

    /// An integer, or `None` when absent or empty.
    pub fn i64(&self, col: &str) -> Result<Option<i64>, PipelineError> {
        let Some(s) = self.text(col) else { return Ok(None) };
        s.parse::<i64>()
            .map(Some)
            .map_err(|_| self.bad_number(col, s, "an integer"))
    }

    /// A path relative to the stage folder, or `None` when absent or empty.
    pub fn rel_path(&self, col: &str) -> Result<Option<PathBuf>, PipelineError> {
        let Some(s) = self.text(col) else { return Ok(None) };
        relative_path(s)
            .map(Some)
            .map_err(|why| PipelineError::BadImagePath {
                path: self.table.path.clone(),
                line: self.line,
                column: col.to_string(),
                value: s.to_string(),
                why,
            })
    }

    /// A pose from 7 columns `[x, y, z, qx, qy, qz, qw]`: all empty -> `None`, partly -> error.
    pub fn pose(
        &self,
        name: &'static str,
        cols: &[&str; 7],
    ) -> Result<Option<nalgebra::Isometry3<f64>>, PipelineError> {
        let texts = cols.map(|c| self.text(c));
        if texts.iter().all(Option::is_none) {
            return Ok(None);
        }
        if texts.iter().any(Option::is_none) {
            let empty = cols
                .iter()
                .zip(&texts)
                .filter(|(_, t)| t.is_none())
                .map(|(c, _)| c.to_string());
            return Err(PipelineError::PartialPose {
                path: self.table.path.clone(),
                line: self.line,
                pose: name,
                empty: empty.collect(),
            });
        }
        let mut v = [0.0; 7];
        for (x, c) in v.iter_mut().zip(cols) {
            *x = self.f64(c)?.ok_or_else(|| self.missing(c))?;
        }
        isometry_from_ros([v[0], v[1], v[2]], [v[3], v[4], v[5], v[6]])
            .map(Some)
            .map_err(|source| PipelineError::BadQuaternion {
                path: self.table.path.clone(),
                line: self.line,
                pose: name,
                source,
            })
    }
}
