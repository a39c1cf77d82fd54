//! PLUS sequence metafile reader (`.mha`, `.seq.mha`, `.igs.mha`, and `.mhd` with a separate data file).
//!
//! Layout: a text header of `Key = value` lines ending with `ElementDataFile = LOCAL` (or a data file
//! name), then the pixels, zlib-compressed when `CompressedData = True` (`CompressedDataSize` bytes).
//! `DimSize = W H N`. Per-frame fields are `Seq_FrameNNNN_<Name> = value` lines; they are kept as
//! strings per frame, with typed helpers for transforms (16 row-major numbers, mm), statuses,
//! timestamps and plain numbers (`ProbeRotation` in degrees, `ProbePosition` in mm).
//!
//! Frames are returned in PLUS's `MF` orientation (x toward the marked side of the transducer, y away
//! from the transducer), as PLUS does on reading: `UltrasoundImageOrientation = MN` is a vertical flip
//! (`y_MF = (H - 1) - y_file`), `UF` a horizontal flip, `UN` both; the RF orientations `FM`, `FU`,
//! `NM`, `NU` are transposed (width and height swapped); see [`Orientation`]. PLUS's result files
//! (segmentation baselines) use MF pixel coordinates.
//!
//! Only 8-bit single-channel pixels (`MET_UCHAR`) are read. Garbage or truncated input returns an
//! [`MhaError`] naming the file (and the header line where one is at fault); it never panics.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};

use flate2::read::ZlibDecoder;
use image::GrayImage;

/// Largest header accepted, in bytes (PLUS headers with thousands of frames are a few MB).
const MAX_HEADER_BYTES: usize = 256 << 20;
/// Largest decoded pixel payload accepted, in bytes (guards allocations against garbage headers).
const MAX_PIXEL_BYTES: u64 = 8 << 30;
/// Frame buffers are reserved up to this size before their data is read, then grow as it arrives.
const READ_CHUNK_BYTES: usize = 16 << 20;

/// Errors of the PLUS sequence reader. Every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum MhaError {
    /// The file (or its external data file) could not be opened or read.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A header line is malformed or has an unsupported value (`line` is 1-based).
    #[error("{path}:{line}: {message}")]
    Header {
        path: PathBuf,
        line: usize,
        message: String,
    },
    /// A required header key is missing (the header ended at `line`).
    #[error("{path}: header (ending at line {line}) has no `{key}`")]
    MissingKey {
        path: PathBuf,
        line: usize,
        key: &'static str,
    },
    /// The pixel data is shorter than `DimSize` says, or the zlib stream is corrupt.
    #[error("{path}: pixel data: {message}")]
    Data { path: PathBuf, message: String },
    /// A per-frame field exists but does not parse as the requested type.
    #[error("{path}: frame {frame}: field `{field}` = `{value}`: {message}")]
    Field {
        path: PathBuf,
        frame: usize,
        field: String,
        value: String,
        message: &'static str,
    },
    /// A frame index past the end of the sequence was requested.
    #[error("{path}: frame {frame} out of range (sequence has {count} frames)")]
    FrameOutOfRange {
        path: PathBuf,
        frame: usize,
        count: usize,
    },
}

pub use crate::mha_orientation::Orientation;

/// Parsed header of a sequence file (everything but the pixels).
#[derive(Debug, Clone)]
pub struct SequenceHeader {
    /// The file the header was read from.
    pub path: PathBuf,
    /// Width of a frame as returned (MF orientation) in pixels.
    pub width: u32,
    /// Height of a frame as returned (MF orientation) in pixels.
    pub height: u32,
    /// Number of frames (`DimSize` third value; 1 for 2-D images and `AMF` one-slice volumes).
    pub frame_count: usize,
    /// Orientation of the stored pixels (frames are returned reoriented to MF).
    pub orientation: Orientation,
    /// All header keys except the per-frame `Seq_Frame...` fields, verbatim (values trimmed).
    pub keys: BTreeMap<String, String>,
    /// Per-frame fields: `fields[i]["ProbeToReferenceTransform"]` is the value of
    /// `Seq_Frame000i_ProbeToReferenceTransform`, trimmed.
    pub fields: Vec<BTreeMap<String, String>>,
    /// Stored frame size (before reorientation), pixels.
    stored_width: u32,
    stored_height: u32,
    compressed: bool,
    compressed_size: Option<u64>,
    data_file: Option<PathBuf>,
    header_lines: usize,
}

/// A whole sequence in memory, frames in MF orientation.
#[derive(Debug, Clone)]
pub struct Sequence {
    /// Frame width in pixels.
    pub width: u32,
    /// Frame height in pixels.
    pub height: u32,
    /// Frames, reoriented to MF (PLUS's convention), 8-bit gray.
    pub frames: Vec<GrayImage>,
    /// Per-frame fields by name without the `Seq_FrameNNNN_` prefix (values as strings).
    pub fields: Vec<BTreeMap<String, String>>,
    /// Orientation the pixels were stored in (before reorientation to MF).
    pub orientation: Orientation,
    /// The parsed header (global keys, file path).
    pub header: SequenceHeader,
}

/// Reads a whole PLUS sequence file; frames come back in MF orientation.
pub fn read_sequence(path: &Path) -> Result<Sequence, MhaError> {
    let mut reader = SequenceReader::open(path)?;
    let mut frames = Vec::with_capacity(reader.header.frame_count.min(1 << 16));
    for frame in reader.by_ref() {
        frames.push(frame?);
    }
    let header = reader.header;
    Ok(Sequence {
        width: header.width,
        height: header.height,
        frames,
        fields: header.fields.clone(),
        orientation: header.orientation,
        header,
    })
}

/// Reads only the header of a sequence file (cheap: no pixel data is decoded).
pub fn read_header(path: &Path) -> Result<SequenceHeader, MhaError> {
    let file = File::open(path).map_err(|source| MhaError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let mut buf = BufReader::new(file);
    parse_header(&mut buf, path)
}

/// Streaming reader: yields frames one at a time (MF orientation), decompressing on the fly.
///
/// After an error it yields nothing more. A compressed stream is read to its end after the
/// last frame, so that a corrupt tail (the zlib checksum) is reported: as the last frame's
/// `Err`, or as one more item after it, depending on where the decoder meets it.
pub struct SequenceReader {
    /// The parsed header.
    pub header: SequenceHeader,
    data: Box<dyn Read>,
    next: usize,
    failed: bool,
    tail_checked: bool,
}

impl std::fmt::Debug for SequenceReader {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SequenceReader")
            .field("header", &self.header)
            .field("next", &self.next)
            .finish()
    }
}

impl SequenceReader {
    /// Opens a sequence file and parses its header; pixel data is read by iterating.
    pub fn open(path: &Path) -> Result<SequenceReader, MhaError> {
        let io_err = |source| MhaError::Io {
            path: path.to_path_buf(),
            source,
        };
        let file = File::open(path).map_err(io_err)?;
        let mut buf = BufReader::with_capacity(1 << 16, file);
        let header = parse_header(&mut buf, path)?;
        let raw: Box<dyn Read> = match &header.data_file {
            None => Box::new(buf),
            Some(p) => Box::new(BufReader::new(File::open(p).map_err(|source| MhaError::Io {
                path: p.clone(),
                source,
            })?)),
        };
        let header_compressed = header.compressed;
        let data: Box<dyn Read> = if header.compressed {
            match header.compressed_size {
                Some(n) => Box::new(ZlibDecoder::new(raw.take(n))),
                None => Box::new(ZlibDecoder::new(raw)),
            }
        } else {
            raw
        };
        Ok(SequenceReader {
            header,
            data,
            next: 0,
            failed: false,
            tail_checked: !header_compressed,
        })
    }

    fn read_frame(&mut self) -> Result<GrayImage, MhaError> {
        let h = &self.header;
        let n = h.stored_width as usize * h.stored_height as usize;
        // The buffer grows with the data actually read: a header claiming huge frames over a few
        // bytes of data must fail as truncated, not allocate gigabytes first.
        let mut pixels = Vec::with_capacity(n.min(READ_CHUNK_BYTES));
        if let Err(e) = (&mut self.data).take(n as u64).read_to_end(&mut pixels) {
            return Err(MhaError::Data {
                path: h.path.clone(),
                message: format!("frame {}: {e}", self.next),
            });
        }
        let got = pixels.len();
        if got < n {
            return Err(MhaError::Data {
                path: h.path.clone(),
                message: format!(
                    "truncated: frame {} of {} has {got} of {n} bytes ({} compressed)",
                    self.next,
                    h.frame_count,
                    if h.compressed { "zlib" } else { "not" }
                ),
            });
        }
        let pixels = h.orientation.reorient(pixels, h.stored_width, h.stored_height);
        GrayImage::from_raw(h.width, h.height, pixels).ok_or_else(|| MhaError::Data {
            path: h.path.clone(),
            message: "frame buffer size mismatch".into(),
        })
    }
}

impl SequenceReader {
    /// Reads the compressed stream to its end, so that a truncated or corrupt tail (checksum)
    /// is reported; bytes after the last frame are ignored.
    fn check_tail(&mut self) -> Result<(), MhaError> {
        let mut tail = [0u8; 64];
        loop {
            match self.data.read(&mut tail) {
                Ok(0) => return Ok(()),
                Ok(_) => continue,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(e) => {
                    return Err(MhaError::Data {
                        path: self.header.path.clone(),
                        message: format!("zlib stream after the last frame: {e}"),
                    })
                }
            }
        }
    }
}

impl Iterator for SequenceReader {
    type Item = Result<GrayImage, MhaError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        if self.next >= self.header.frame_count {
            if self.tail_checked {
                return None;
            }
            self.tail_checked = true;
            return self.check_tail().err().map(Err);
        }
        let r = self.read_frame();
        if r.is_err() {
            self.failed = true;
        }
        self.next += 1;
        Some(r)
    }
}

fn parse_bool(v: &str) -> Option<bool> {
    match v.trim().to_ascii_lowercase().as_str() {
        "true" | "1" => Some(true),
        "false" | "0" => Some(false),
        _ => None,
    }
}

/// Parses the text header up to and including the `ElementDataFile` line; leaves `buf` positioned
/// at the first data byte.
fn parse_header<R: BufRead>(buf: &mut R, path: &Path) -> Result<SequenceHeader, MhaError> {
    let io_err = |source| MhaError::Io {
        path: path.to_path_buf(),
        source,
    };
    let herr = |line: usize, message: String| MhaError::Header {
        path: path.to_path_buf(),
        line,
        message,
    };
    let mut keys = BTreeMap::new();
    let mut frame_fields: Vec<(usize, usize, String, String)> = Vec::new(); // (line, frame, name, value)
    let mut line_bytes = Vec::with_capacity(256);
    let mut line_no = 0usize;
    let mut total = 0usize;
    let data_file: Option<String>;
    let mut dims: Option<(usize, Vec<u64>)> = None;
    let mut ndims: Option<(usize, usize)> = None;
    let mut compressed = false;
    let mut compressed_size = None;
    let mut orientation = None;
    let mut element_type: Option<(usize, String)> = None;
    loop {
        line_bytes.clear();
        let n = buf.read_until(b'\n', &mut line_bytes).map_err(io_err)?;
        if n == 0 {
            return Err(herr(line_no, "end of file before `ElementDataFile`".into()));
        }
        line_no += 1;
        total += n;
        if total > MAX_HEADER_BYTES {
            return Err(herr(
                line_no,
                "header too long (no `ElementDataFile` line?)".into(),
            ));
        }
        let text = std::str::from_utf8(&line_bytes)
            .map_err(|_| herr(line_no, "header line is not text (UTF-8)".into()))?;
        let text = text.trim_end_matches(['\n', '\r']);
        if text.trim().is_empty() {
            continue;
        }
        let Some((k, v)) = text.split_once('=') else {
            return Err(herr(
                line_no,
                format!("expected `Key = value`, found `{}`", truncate(text)),
            ));
        };
        let key = k.trim();
        let value = v.trim();
        if key.is_empty() {
            return Err(herr(line_no, "empty key".into()));
        }
        if let Some(rest) = key.strip_prefix("Seq_Frame") {
            let digits = rest.bytes().take_while(u8::is_ascii_digit).count();
            let name = rest[digits..].strip_prefix('_');
            match (rest[..digits].parse::<usize>(), name) {
                (Ok(i), Some(name)) if !name.is_empty() => {
                    frame_fields.push((line_no, i, name.to_string(), value.to_string()));
                    continue;
                }
                _ => {
                    return Err(herr(
                        line_no,
                        format!("malformed per-frame key `{}`", truncate(key)),
                    ))
                }
            }
        }
        match key {
            "NDims" => {
                let d = value
                    .parse::<usize>()
                    .map_err(|_| herr(line_no, format!("NDims `{}` is not an integer", truncate(value))))?;
                ndims = Some((line_no, d));
            }
            "DimSize" => {
                let d: Result<Vec<u64>, _> = value.split_whitespace().map(str::parse::<u64>).collect();
                let d =
                    d.map_err(|_| herr(line_no, format!("DimSize `{}` is not integers", truncate(value))))?;
                if !(2..=3).contains(&d.len()) {
                    return Err(herr(
                        line_no,
                        format!("DimSize needs 2 or 3 values, has {}", d.len()),
                    ));
                }
                dims = Some((line_no, d));
            }
            "CompressedData" => {
                compressed = parse_bool(value)
                    .ok_or_else(|| herr(line_no, format!("CompressedData `{}`", truncate(value))))?;
            }
            "CompressedDataSize" => {
                compressed_size = Some(value.parse::<u64>().map_err(|_| {
                    herr(
                        line_no,
                        format!("CompressedDataSize `{}` is not an integer", truncate(value)),
                    )
                })?);
            }
            "UltrasoundImageOrientation" => {
                orientation = Some((
                    line_no,
                    Orientation::parse(value).ok_or_else(|| {
                        herr(
                            line_no,
                            format!(
                                "UltrasoundImageOrientation `{}` (PLUS defines {})",
                                truncate(value),
                                crate::mha_orientation::ACCEPTED
                            ),
                        )
                    })?,
                ));
            }
            "ElementType" => element_type = Some((line_no, value.to_string())),
            "ElementNumberOfChannels" if value != "1" => {
                return Err(herr(
                    line_no,
                    format!("only 1 channel is supported, not `{}`", truncate(value)),
                ));
            }
            _ => {}
        }
        let is_data = key == "ElementDataFile";
        keys.insert(key.to_string(), value.to_string());
        if is_data {
            data_file = Some(value.to_string());
            break;
        }
    }
    let end = line_no;
    let missing = |key| MhaError::MissingKey {
        path: path.to_path_buf(),
        line: end,
        key,
    };
    let (dim_line, dims) = dims.ok_or_else(|| missing("DimSize"))?;
    if let Some((l, nd)) = ndims {
        if nd != dims.len() {
            return Err(herr(
                l,
                format!("NDims = {nd} but DimSize has {} values", dims.len()),
            ));
        }
    }
    match &element_type {
        None => return Err(missing("ElementType")),
        Some((l, t)) if t != "MET_UCHAR" => {
            return Err(herr(
                *l,
                format!("ElementType `{}` not supported (MET_UCHAR only)", truncate(t)),
            ))
        }
        _ => {}
    }
    let orientation = orientation.unwrap_or((0, Orientation::MF));
    let (w, h, count) = match (orientation.1, dims.as_slice()) {
        // x runs across the slices: one slice is an M x F frame, more are a volume.
        (Orientation::AMF, &[1, m, f]) => (m, f, 1),
        (Orientation::AMF, d) => {
            return Err(herr(
                orientation.0,
                format!(
                    "UltrasoundImageOrientation `AMF` puts the slice (elevation) axis along x, so a \
                     frame of DimSize {d:?} is not a 2-D B-mode (marked x far) image; only a \
                     one-slice volume `DimSize = 1 M F` reads as one frame"
                ),
            ))
        }
        (_, d) => (d[0], d[1], d.get(2).copied().unwrap_or(1)),
    };
    let too_big = || herr(dim_line, format!("DimSize {w} x {h} x {count} is too large"));
    let width = u32::try_from(w).map_err(|_| too_big())?;
    let height = u32::try_from(h).map_err(|_| too_big())?;
    let bytes = w
        .checked_mul(h)
        .and_then(|x| x.checked_mul(count))
        .ok_or_else(too_big)?;
    if bytes > MAX_PIXEL_BYTES || (bytes > 0 && (w == 0 || h == 0)) {
        return Err(too_big());
    }
    if (w == 0 || h == 0) && count > 0 {
        return Err(herr(dim_line, format!("DimSize {w} x {h} has an empty frame")));
    }
    let frame_count = usize::try_from(count).map_err(|_| too_big())?;
    let mut fields = vec![BTreeMap::new(); frame_count];
    for (line, i, name, value) in frame_fields {
        let slot = fields.get_mut(i).ok_or_else(|| {
            herr(
                line,
                format!("per-frame field for frame {i}, but DimSize has {count} frames"),
            )
        })?;
        slot.insert(name, value);
    }
    let data_file = match data_file.as_deref() {
        Some("LOCAL") | None => None,
        Some(name) => {
            if name.split_whitespace().count() != 1 || name.starts_with("LIST") {
                return Err(herr(
                    end,
                    format!("ElementDataFile `{}` not supported", truncate(name)),
                ));
            }
            Some(path.parent().unwrap_or(Path::new(".")).join(name))
        }
    };
    let (mf_width, mf_height) = orientation.1.mf_size(width, height);
    Ok(SequenceHeader {
        path: path.to_path_buf(),
        width: mf_width,
        height: mf_height,
        stored_width: width,
        stored_height: height,
        frame_count,
        orientation: orientation.1,
        keys,
        fields,
        compressed,
        compressed_size,
        data_file,
        header_lines: end,
    })
}

fn truncate(s: &str) -> String {
    if s.chars().count() > 60 {
        let t: String = s.chars().take(60).collect();
        format!("{t}...")
    } else {
        s.to_string()
    }
}

impl SequenceHeader {
    /// Number of header lines (the data starts after this line).
    pub fn header_lines(&self) -> usize {
        self.header_lines
    }

    /// Whether the pixel data is zlib-compressed.
    pub fn is_compressed(&self) -> bool {
        self.compressed
    }

    fn field(&self, frame: usize, name: &str) -> Result<Option<&str>, MhaError> {
        let f = self.fields.get(frame).ok_or_else(|| MhaError::FrameOutOfRange {
            path: self.path.clone(),
            frame,
            count: self.frame_count,
        })?;
        Ok(f.get(name).map(String::as_str))
    }

    fn field_err(&self, frame: usize, name: &str, value: &str, message: &'static str) -> MhaError {
        MhaError::Field {
            path: self.path.clone(),
            frame,
            field: name.to_string(),
            value: truncate(value),
            message,
        }
    }

    /// The 4x4 transform `<name>` (e.g. `ProbeToReferenceTransform`; the `Transform` suffix may be
    /// omitted) of a frame as 16 row-major numbers, translation in mm. `Ok(None)` if absent.
    pub fn transform(&self, frame: usize, name: &str) -> Result<Option<[f64; 16]>, MhaError> {
        let key = transform_key(name);
        let Some(v) = self.field(frame, &key)? else {
            return Ok(None);
        };
        let mut m = [0.0; 16];
        let mut it = v.split_whitespace();
        for slot in m.iter_mut() {
            let tok = it
                .next()
                .ok_or_else(|| self.field_err(frame, &key, v, "fewer than 16 numbers"))?;
            *slot = tok
                .parse()
                .map_err(|_| self.field_err(frame, &key, v, "not a number"))?;
        }
        if it.next().is_some() {
            return Err(self.field_err(frame, &key, v, "more than 16 numbers"));
        }
        Ok(Some(m))
    }

    /// `<name>TransformStatus` of a frame: `Some(true)` for `OK`, `Some(false)` for anything else
    /// (`INVALID`), `None` if absent.
    pub fn transform_ok(&self, frame: usize, name: &str) -> Result<Option<bool>, MhaError> {
        let key = format!("{}Status", transform_key(name));
        Ok(self.field(frame, &key)?.map(|v| v.eq_ignore_ascii_case("OK")))
    }

    /// A frame's single-number field (e.g. `Timestamp` in s, `ProbeRotation` in degrees,
    /// `ProbePosition` in mm). `Ok(None)` if absent.
    pub fn number(&self, frame: usize, name: &str) -> Result<Option<f64>, MhaError> {
        let Some(v) = self.field(frame, name)? else {
            return Ok(None);
        };
        let mut it = v.split_whitespace();
        let x = it
            .next()
            .ok_or_else(|| self.field_err(frame, name, v, "empty"))?
            .parse::<f64>()
            .map_err(|_| self.field_err(frame, name, v, "not a number"))?;
        if it.next().is_some() {
            return Err(self.field_err(frame, name, v, "more than one number"));
        }
        Ok(Some(x))
    }

    /// A frame's `Timestamp` field in seconds. `Ok(None)` if absent.
    pub fn timestamp_s(&self, frame: usize) -> Result<Option<f64>, MhaError> {
        self.number(frame, "Timestamp")
    }
}

fn transform_key(name: &str) -> String {
    if name.ends_with("Transform") {
        name.to_string()
    } else {
        format!("{name}Transform")
    }
}

impl Sequence {
    /// See [`SequenceHeader::transform`].
    pub fn transform(&self, frame: usize, name: &str) -> Result<Option<[f64; 16]>, MhaError> {
        self.header.transform(frame, name)
    }

    /// See [`SequenceHeader::transform_ok`].
    pub fn transform_ok(&self, frame: usize, name: &str) -> Result<Option<bool>, MhaError> {
        self.header.transform_ok(frame, name)
    }

    /// See [`SequenceHeader::number`].
    pub fn number(&self, frame: usize, name: &str) -> Result<Option<f64>, MhaError> {
        self.header.number(frame, name)
    }

    /// See [`SequenceHeader::timestamp_s`].
    pub fn timestamp_s(&self, frame: usize) -> Result<Option<f64>, MhaError> {
        self.header.timestamp_s(frame)
    }
}

#[cfg(test)]
#[path = "mha_tests.rs"]
mod tests;
