//! What `detect` and `evaluate` assume where no `session.toml` applies (a folder of images, a
//! PLUS sequence): said as a warning and recorded in `assumptions.json` beside the outputs.

use std::path::{Path, PathBuf};

use serde_json::{json, Value};
use truscal_geometry::Plane;
use truscal_pipeline::atomic::OutputDir;
use truscal_pipeline::detection::DetectOptions;
use truscal_pipeline::error::{PipelineError, Warning};

/// The file beside `tracks.csv` (or `frames.csv`) that records the defaults assumed.
pub const FILE: &str = "assumptions.json";

/// The defaults a run assumed for the values a `session.toml` would give.
#[derive(Debug, Clone)]
pub struct Assumed {
    /// What was read (a folder or a sequence file).
    input: PathBuf,
    /// Per assumed value: its `session.toml`-like key, the value used, and what it means.
    items: Vec<(&'static str, Value, String)>,
}

impl Assumed {
    /// The defaults behind `opts` for `input`, which no `session.toml` applies to: the
    /// echo-to-axis shift (unless given on the command line), the pixel spacing, the T plane's
    /// fan apex (unless given); only for the planes detected.
    pub fn without_session_toml(
        input: &Path,
        opts: &DetectOptions,
        shift_given: bool,
        apex_given: bool,
    ) -> Self {
        let planes: Vec<Plane> = Plane::ALL
            .into_iter()
            .filter(|p| opts.plane.is_none_or(|only| only == *p))
            .collect();
        let mut items = Vec::new();
        if !shift_given {
            items.push((
                "axis_offset_px",
                json!(0.0),
                "no echo-to-axis shift (0 px: needle diameter and spacing unknown)".to_string(),
            ));
        }
        items.push((
            "spacing_mm",
            Value::Null,
            "no pixel spacing (errors in pixels only)".to_string(),
        ));
        if planes.contains(&Plane::T) && !apex_given && opts.t.apex_px.is_none() {
            items.push((
                "planes.T.apex_px",
                Value::Null,
                "T-plane beams along +v (no fan apex)".to_string(),
            ));
        }
        Self {
            input: input.to_path_buf(),
            items,
        }
    }

    /// The warning saying what was assumed and where it is recorded (`recorded_in`).
    pub fn warning(&self, recorded_in: &Path) -> Warning {
        let what: Vec<&str> = self.items.iter().map(|(_, _, t)| t.as_str()).collect();
        Warning::new(
            &self.input,
            None,
            format!(
                "no session.toml applies: assumed {}; recorded in {}",
                what.join(", "),
                recorded_in.display()
            ),
        )
    }

    /// Writes `assumptions.json` into `out` and returns its path.
    pub fn write(&self, out: &OutputDir) -> Result<PathBuf, PipelineError> {
        let assumed: serde_json::Map<String, Value> = self
            .items
            .iter()
            .map(|(k, v, _)| ((*k).to_string(), v.clone()))
            .collect();
        let notes: Vec<&str> = self.items.iter().map(|(_, _, t)| t.as_str()).collect();
        out.write_json(
            FILE,
            &json!({
                "input": self.input,
                "session_toml": Value::Null,
                "why": "no session.toml applies to the input: give one (docs/format.md) for the \
                        needle's echo-to-axis shift, millimetre figures and the T plane's fan apex",
                "assumed": assumed,
                "notes": notes,
            }),
        )
    }
}
