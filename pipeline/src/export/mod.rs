//! Exports of a `calibration.json` to where the user works. Each writer's frame and unit
//! conventions are in its module and in the README:
//!
//! - [`ros2`]: a ROS 2 launch file (XML) of `tf2_ros` `static_transform_publisher`s (metres);
//! - [`slicer`]: ITK transform files (`.tfm`) as 3D Slicer loads them (LPS, mm);
//! - [`plus`]: a PLUS `CoordinateDefinitions` XML fragment (pixels to mm, with errors);
//! - `json`: the `calibration/1` document itself.

pub mod plus;
pub mod ros2;
pub mod slicer;

use std::path::{Path, PathBuf};

use thiserror::Error;
use truscal_geometry::calibration::{CalibrationJson, CALIBRATION_FORMAT};
use truscal_geometry::frames::isometry_from_rows;

use crate::atomic::write_atomic;
use crate::import::map::ImportMap;
use crate::import::ImportError;

/// Why an export failed.
#[derive(Debug, Error)]
pub enum ExportError {
    /// The calibration file is not a usable `calibration/1` document.
    #[error("{}{}: {message}", path.display(), line.map(|l| format!(":{l}")).unwrap_or_default())]
    Calibration {
        /// The calibration file.
        path: PathBuf,
        /// Line, when known.
        line: Option<usize>,
        /// What is wrong.
        message: String,
    },
    /// The MAP.toml with the frame ids could not be read.
    #[error(transparent)]
    Map(#[from] ImportError),
    /// A file could not be read or written.
    #[error(transparent)]
    File(#[from] crate::error::PipelineError),
}

/// The formats `truscal export` writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExportFormat {
    /// ROS 2 launch file.
    Ros2,
    /// 3D Slicer (ITK `.tfm` files in a folder).
    Slicer,
    /// PLUS `CoordinateDefinitions` XML.
    Plus,
    /// `calibration/1` JSON.
    Json,
}

/// A calibration read for export: the document and its file.
#[derive(Debug, Clone)]
pub struct Loaded {
    /// The file.
    pub path: PathBuf,
    /// The document.
    pub json: CalibrationJson,
}

impl Loaded {
    /// `image_to_flange` of each plane present (`"S"`, `"T"`): rows of a 4x4 matrix, mm.
    pub fn planes(&self) -> impl Iterator<Item = (&str, &[[f64; 4]; 4], [f64; 2])> {
        self.json
            .planes
            .iter()
            .map(|(k, p)| (k.as_str(), &p.image_to_flange, p.spacing_mm))
    }

    /// `P_t(0)` as a translation (rows of a 4x4 matrix, mm; identity rotation).
    pub fn tip_matrix(&self) -> [[f64; 4]; 4] {
        let t = self.json.needle.tip_mm;
        [
            [1.0, 0.0, 0.0, t[0]],
            [0.0, 1.0, 0.0, t[1]],
            [0.0, 0.0, 1.0, t[2]],
            [0.0, 0.0, 0.0, 1.0],
        ]
    }

    /// RMS of a stage, mm, when the document has it.
    pub fn stage_rms_mm(&self, stage: &str) -> Option<f64> {
        self.json.stages.get(stage).map(|s| s.rms_mm)
    }
}

/// Reads and checks a `calibration.json`: format, rigid image-to-flange transforms.
pub fn load(path: &Path) -> Result<Loaded, ExportError> {
    let text = std::fs::read_to_string(path).map_err(|e| crate::error::PipelineError::io(path, "read", e))?;
    let json: CalibrationJson = serde_json::from_str(&text).map_err(|e| ExportError::Calibration {
        path: path.to_path_buf(),
        line: Some(e.line()),
        message: format!("not a calibration/1 document: {e}"),
    })?;
    let bad = |message: String| ExportError::Calibration {
        path: path.to_path_buf(),
        line: None,
        message,
    };
    if json.format != CALIBRATION_FORMAT {
        return Err(bad(format!(
            "format {:?}, expected {CALIBRATION_FORMAT:?}",
            json.format
        )));
    }
    if json.planes.is_empty() {
        return Err(bad("no planes: nothing to export".into()));
    }
    for (k, p) in &json.planes {
        isometry_from_rows(&p.image_to_flange)
            .map_err(|e| bad(format!("planes.{k}.image_to_flange: {e}")))?;
    }
    Ok(Loaded {
        path: path.to_path_buf(),
        json,
    })
}

/// Writes `calibration` to `out` in `format` (frame ids from `map`); returns the files written.
pub fn export(
    calibration: &Path,
    format: ExportFormat,
    out: &Path,
    map: Option<&Path>,
) -> Result<Vec<PathBuf>, ExportError> {
    let cal = load(calibration)?;
    let map = ImportMap::load(map)?;
    match format {
        ExportFormat::Ros2 => {
            write_atomic(out, ros2::launch_xml(&cal, &map).as_bytes())?;
            Ok(vec![out.to_path_buf()])
        }
        ExportFormat::Slicer => slicer::write(&cal, out),
        ExportFormat::Plus => {
            write_atomic(out, plus::coordinate_definitions(&cal).as_bytes())?;
            Ok(vec![out.to_path_buf()])
        }
        ExportFormat::Json => {
            let mut text = serde_json::to_string_pretty(&cal.json).map_err(|e| ExportError::Calibration {
                path: cal.path.clone(),
                line: None,
                message: e.to_string(),
            })?;
            text.push('\n');
            write_atomic(out, text.as_bytes())?;
            Ok(vec![out.to_path_buf()])
        }
    }
}

/// Numbers as Rust prints them (shortest text that reads back to the same `f64`).
pub(crate) fn num(x: f64) -> String {
    let s = format!("{x:?}");
    if s == "-0.0" {
        "0.0".into()
    } else {
        s
    }
}

/// Text safe inside an XML comment (which may not hold `--`).
pub(crate) fn xml_comment(s: &str) -> String {
    s.replace("--", "- -")
}
