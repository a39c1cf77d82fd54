//! `session.toml` (format `session/1`, see `docs/format.md`): plane spacings, regions and fan
//! apex, needle diameter.
//!
//! Unknown keys give warnings naming them, as the format says, except a key within a small edit
//! distance of a known key of the same table (`spacng_mm` under `[planes.T]`): a likely typo,
//! which would otherwise change the result without a word, so an error with "did you mean"
//! unless [`ReadOptions::allow_unknown_keys`]. Wrong types and values are errors with the line.

use std::collections::BTreeMap;
use std::ops::Range;
use std::path::Path;

use toml::de::{DeTable, DeValue};
use toml::Spanned;
use truscal_geometry::{PixelSpacing, Plane};

use crate::error::{PipelineError, Warning};

/// The `format` value of `session.toml` this version reads.
pub const SESSION_FORMAT: &str = "session/1";

/// The keys of each table of `session/1`.
const ROOT_KEYS: [&str; 3] = ["format", "planes", "needle"];
const PLANE_NAMES: [&str; 2] = ["S", "T"];
const PLANE_KEYS: [&str; 3] = ["spacing_mm", "roi_px", "apex_px"];
const NEEDLE_KEYS: [&str; 1] = ["diameter_mm"];

/// How strictly a session's files are read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ReadOptions {
    /// Take an unknown `session.toml` key that is close to a known one (a likely typo) as any
    /// other unknown key: ignored with a warning instead of an error. Default false.
    pub allow_unknown_keys: bool,
}

/// A plane's region in a larger capture, in pixels of that capture.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RoiPx {
    /// Left column of the region.
    pub x0: u32,
    /// Top row of the region.
    pub y0: u32,
    /// Width in pixels (> 0).
    pub width: u32,
    /// Height in pixels (> 0).
    pub height: u32,
}

/// One plane's `[planes.S]` / `[planes.T]` table of `session.toml`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PlaneConfig {
    /// Pixel spacing, mm/px; `None`: to be estimated in probe-init.
    pub spacing: Option<PixelSpacing>,
    /// The plane's region in a larger capture (`roi_px = [x0, y0, width, height]`).
    pub roi_px: Option<RoiPx>,
    /// The convex array's fan apex `(u, v)` in pixels (may lie outside the image).
    pub apex_px: Option<[f64; 2]>,
}

/// The `[needle]` table of `session.toml`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct NeedleConfig {
    /// Needle outer diameter in mm (finite, > 0), when given.
    pub diameter_mm: Option<f64>,
}

/// The contents of `session.toml`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SessionConfig {
    /// The format version, always [`SESSION_FORMAT`] once parsed.
    pub format: String,
    /// The planes' tables that are present.
    pub planes: BTreeMap<Plane, PlaneConfig>,
    /// The needle table (all fields `None` when absent).
    pub needle: NeedleConfig,
}

impl SessionConfig {
    /// The configuration of `plane` (all fields `None` when its table is absent).
    pub fn plane(&self, plane: Plane) -> PlaneConfig {
        self.planes.get(&plane).copied().unwrap_or_default()
    }

    /// The pixel spacing of `plane` in mm/px, when given.
    pub fn spacing(&self, plane: Plane) -> Option<PixelSpacing> {
        self.plane(plane).spacing
    }

    /// Parses the text of a `session.toml` with the default [`ReadOptions`] (a likely typo of
    /// a key is an error); `file` only names it in errors and warnings.
    pub fn parse(text: &str, file: &Path) -> Result<(Self, Vec<Warning>), PipelineError> {
        Self::parse_with(text, file, &ReadOptions::default())
    }

    /// Parses the text of a `session.toml`; `file` only names it in errors and warnings.
    ///
    /// An unknown key gives a warning naming it, or, when it is close to a known key of its
    /// table and `read.allow_unknown_keys` is false, an error ([`PipelineError::UnknownKey`]);
    /// wrong types and values are errors with the line.
    pub fn parse_with(
        text: &str,
        file: &Path,
        read: &ReadOptions,
    ) -> Result<(Self, Vec<Warning>), PipelineError> {
        let doc = DeTable::parse(text).map_err(|e| PipelineError::TomlSyntax {
            path: file.to_path_buf(),
            line: e.span().map(|s| line_of(text, s.start)),
            message: e.message().trim().to_string(),
        })?;
        let mut cx = TomlCx {
            text,
            file,
            read: *read,
            warnings: Vec::new(),
        };
        let root = doc.get_ref();
        // a misspelt root key first: `fromat` is better reported as such than as no `format`
        for (k, _) in root.iter() {
            if !ROOT_KEYS.contains(&k.get_ref().as_ref()) {
                cx.unknown("at the top level", &ROOT_KEYS, k)?;
            }
        }
        let format = root.iter().find(|(k, _)| k.get_ref() == "format");
        let Some((_, fv)) = format else {
            return Err(PipelineError::BadValue {
                path: file.to_path_buf(),
                line: None,
                key: "format".into(),
                message: format!("missing (expected format = {SESSION_FORMAT:?})"),
            });
        };
        let found = fv
            .get_ref()
            .as_str()
            .ok_or_else(|| cx.bad("format", fv, format!("expected a string like {SESSION_FORMAT:?}")))?;
        if found != SESSION_FORMAT {
            return Err(PipelineError::UnsupportedFormat {
                path: file.to_path_buf(),
                line: cx.line(fv.span()),
                found: found.to_string(),
                expected: SESSION_FORMAT,
            });
        }
        let mut cfg = SessionConfig {
            format: found.to_string(),
            ..Default::default()
        };
        for (k, v) in root.iter() {
            match k.get_ref().as_ref() {
                "format" => {}
                "planes" => {
                    for (pk, pv) in cx.table(v, "planes")?.iter() {
                        let plane = match pk.get_ref().as_ref() {
                            "S" => Plane::S,
                            "T" => Plane::T,
                            _ => {
                                cx.unknown("in [planes]", &PLANE_NAMES, pk)?;
                                continue;
                            }
                        };
                        let pc = cx.plane(pv, plane)?;
                        cfg.planes.insert(plane, pc);
                    }
                }
                "needle" => {
                    for (nk, nv) in cx.table(v, "needle")?.iter() {
                        match nk.get_ref().as_ref() {
                            "diameter_mm" => {
                                let key = "needle.diameter_mm";
                                let d = cx.number(nv, key)?;
                                if !(d.is_finite() && d > 0.0) {
                                    return Err(cx.bad(key, nv, format!("{d} mm must be finite and > 0")));
                                }
                                cfg.needle.diameter_mm = Some(d);
                            }
                            _ => cx.unknown("in [needle]", &NEEDLE_KEYS, nk)?,
                        }
                    }
                }
                _ => {} // reported above
            }
        }
        Ok((cfg, cx.warnings))
    }
}

/// 1-based line of byte `offset` in `text`.
fn line_of(text: &str, offset: usize) -> usize {
    let end = offset.min(text.len());
    text.as_bytes()[..end].iter().filter(|&&b| b == b'\n').count() + 1
}

/// Context for walking a parsed `session.toml`.
struct TomlCx<'a> {
    text: &'a str,
    file: &'a Path,
    read: ReadOptions,
    warnings: Vec<Warning>,
}

type TomlValue<'i> = Spanned<DeValue<'i>>;

impl TomlCx<'_> {
    fn line(&self, span: Range<usize>) -> Option<usize> {
        Some(line_of(self.text, span.start))
    }

    fn bad(&self, key: &str, v: &TomlValue<'_>, message: String) -> PipelineError {
        PipelineError::BadValue {
            path: self.file.to_path_buf(),
            line: self.line(v.span()),
            key: key.to_string(),
            message,
        }
    }

    /// An unknown key `k` in `table` (`in [planes.T]`, `at the top level`) whose known keys are
    /// `known`: an error when it is close to one of them (unless allowed), else a warning.
    fn unknown(
        &mut self,
        table: &str,
        known: &[&str],
        k: &Spanned<toml::de::DeString<'_>>,
    ) -> Result<(), PipelineError> {
        let line = self.line(k.span());
        let key = k.get_ref().to_string();
        let suggestion = crate::suggest::closest(&key, known);
        match suggestion {
            Some(s) if !self.read.allow_unknown_keys => Err(PipelineError::UnknownKey {
                path: self.file.to_path_buf(),
                line,
                key,
                table: table.to_string(),
                suggestion: s.to_string(),
            }),
            _ => {
                let why = suggestion.map_or_else(
                    || format!("not part of {SESSION_FORMAT}"),
                    |s| format!("did you mean `{s}`?"),
                );
                self.warnings.push(Warning::new(
                    self.file,
                    line,
                    format!("unknown key `{key}` {table} ignored ({why})"),
                ));
                Ok(())
            }
        }
    }

    fn table<'v, 'i>(&self, v: &'v TomlValue<'i>, key: &str) -> Result<&'v DeTable<'i>, PipelineError> {
        v.get_ref().as_table().ok_or_else(|| {
            self.bad(
                key,
                v,
                format!("expected a table, found {}", v.get_ref().type_str()),
            )
        })
    }

    fn number(&self, v: &TomlValue<'_>, key: &str) -> Result<f64, PipelineError> {
        toml_number(v.get_ref()).ok_or_else(|| {
            self.bad(
                key,
                v,
                format!("expected a number, found {}", v.get_ref().type_str()),
            )
        })
    }

    /// An array of exactly `n` numbers.
    fn numbers(&self, v: &TomlValue<'_>, key: &str, n: usize, what: &str) -> Result<Vec<f64>, PipelineError> {
        let wrong = || {
            self.bad(
                key,
                v,
                format!("expected {what}, found {}", describe(v.get_ref())),
            )
        };
        let arr = v.get_ref().as_array().ok_or_else(wrong)?;
        if arr.len() != n {
            return Err(wrong());
        }
        arr.iter()
            .map(|x| toml_number(x.get_ref()).ok_or_else(wrong))
            .collect()
    }

    fn plane(&mut self, v: &TomlValue<'_>, plane: Plane) -> Result<PlaneConfig, PipelineError> {
        let mut pc = PlaneConfig::default();
        for (k, v) in self.table(v, &format!("planes.{plane}"))?.iter() {
            let key = format!("planes.{plane}.{}", k.get_ref());
            match k.get_ref().as_ref() {
                "spacing_mm" => {
                    let s = self.numbers(v, &key, 2, "an array of 2 numbers [sx, sy]")?;
                    let spacing = PixelSpacing::new(s[0], s[1]).map_err(|_| PipelineError::BadSpacing {
                        path: self.file.to_path_buf(),
                        line: self.line(v.span()),
                        key: key.clone(),
                        sx_mm: s[0],
                        sy_mm: s[1],
                    })?;
                    pc.spacing = Some(spacing);
                }
                "roi_px" => {
                    let what = "an array of 4 non-negative integers [x0, y0, width, height]";
                    let r = self.numbers(v, &key, 4, what)?;
                    let ok = r
                        .iter()
                        .all(|x| x.fract() == 0.0 && (0.0..=f64::from(u32::MAX)).contains(x));
                    if !ok || r[2] < 1.0 || r[3] < 1.0 {
                        return Err(self.bad(
                            &key,
                            v,
                            format!("expected {what} with width, height > 0, found {r:?}"),
                        ));
                    }
                    pc.roi_px = Some(RoiPx {
                        x0: r[0] as u32,
                        y0: r[1] as u32,
                        width: r[2] as u32,
                        height: r[3] as u32,
                    });
                }
                "apex_px" => {
                    let a = self.numbers(v, &key, 2, "an array of 2 numbers [u, v]")?;
                    if !a.iter().all(|x| x.is_finite()) {
                        return Err(self.bad(&key, v, format!("apex {a:?} must be finite")));
                    }
                    pc.apex_px = Some([a[0], a[1]]);
                }
                _ => self.unknown(&format!("in [planes.{plane}]"), &PLANE_KEYS, k)?,
            }
        }
        Ok(pc)
    }
}

/// A TOML integer or float as `f64`.
fn toml_number(v: &DeValue<'_>) -> Option<f64> {
    match v {
        DeValue::Integer(i) => i64::from_str_radix(i.as_str(), i.radix()).ok().map(|x| x as f64),
        DeValue::Float(f) => f.as_str().replace('_', "").parse().ok(),
        _ => None,
    }
}

/// A short description of a TOML value for messages: its type, or an array's length.
fn describe(v: &DeValue<'_>) -> String {
    match v.as_array() {
        Some(a) => format!("an array of {} values", a.len()),
        None => v.type_str().to_string(),
    }
}
