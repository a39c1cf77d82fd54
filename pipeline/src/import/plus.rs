//! `truscal import plus`: a tracked PLUS sequence (`.mha`) to a session folder.
//!
//! Each frame of the sequence has its tracked transforms (PLUS interpolates them to the frame's
//! time), so by default every frame is a state ([`Selection::EveryFrame`]): its `B_T_L` is the
//! frame's `ProbeToReferenceTransform` (or the transform MAP.toml names), `B_T_R` the optional
//! `right_transform`, `theta` its `ProbeRotation` (deg) and `d_p` its `ProbePosition` (mm).
//! Frames whose transform status is not `OK` are left out. The frames are written in MF
//! orientation, as PLUS reads them. The stage comes from `[stages] all` (or a stage-by-time CSV
//! against the frames' `Timestamp`s).

use std::collections::BTreeMap;
use std::path::Path;

use truscal_geometry::frames::isometry_from_rows;
use truscal_geometry::Plane;

use super::error::ImportError;
use super::map::{ImportMap, Selection};
use super::recording::{FrameId, FrameStamp, MotorSample, PoseSample, Recording};
use super::report::{ClockReport, SourceInfo, StreamUse};
use super::write::FrameImage;
use super::{finish_import, load_stage_csv, ImportOptions, ImportSummary, Provenance};
use crate::mha::{read_header, SequenceHeader, SequenceReader};

fn pose(h: &SequenceHeader, i: usize, name: &str) -> Result<Option<nalgebra::Isometry3<f64>>, ImportError> {
    if h.transform_ok(i, name)? == Some(false) {
        return Ok(None);
    }
    let Some(m) = h.transform(i, name)? else {
        return Ok(None);
    };
    let rows = [
        [m[0], m[1], m[2], m[3]],
        [m[4], m[5], m[6], m[7]],
        [m[8], m[9], m[10], m[11]],
        [m[12], m[13], m[14], m[15]],
    ];
    isometry_from_rows(&rows).map(Some).map_err(|e| {
        ImportError::content(
            &h.path,
            format!("frame {i}: {name}: {e} (a tracked pose must be rigid, mm)"),
        )
    })
}

/// Imports the PLUS sequence `seq` into the session folder of `opts`.
pub fn import_plus(seq: &Path, opts: &ImportOptions) -> Result<ImportSummary, ImportError> {
    let mut map = ImportMap::load(opts.map.as_deref())?;
    if map.stationary.select.is_none() {
        map.stationary.select = Some(Selection::EveryFrame);
    }
    if map.stages.all.is_none() && map.stages.csv.is_none() {
        return Err(ImportError::Map {
            path: opts.map.clone().unwrap_or_else(|| "MAP.toml".into()),
            line: None,
            message: "a PLUS sequence has no stage marks: give [stages] all = \"probe-rotation\" (or the \
                      stage it records), or [stages] csv"
                .into(),
        });
    }
    let h = read_header(seq)?;
    let plane = if map.plus.plane == "S" { Plane::S } else { Plane::T };
    let mut rec = Recording::default();
    let mut counts: BTreeMap<&str, usize> = BTreeMap::new();
    for i in 0..h.frame_count {
        let t = h.timestamp_s(i)?.unwrap_or(i as f64);
        if let Some(p) = pose(&h, i, &map.plus.left_transform)? {
            rec.left.push(PoseSample { t_s: t, pose: p });
            *counts.entry("left").or_insert(0) += 1;
        }
        if let Some(name) = &map.plus.right_transform {
            if let Some(p) = pose(&h, i, name)? {
                rec.right.push(PoseSample { t_s: t, pose: p });
                *counts.entry("right").or_insert(0) += 1;
            }
        }
        let m = MotorSample {
            t_s: t,
            needle_mm: None,
            probe_mm: h.number(i, &map.plus.probe_position)?,
            probe_deg: h.number(i, &map.plus.probe_rotation)?,
        };
        if m.probe_mm.is_some() || m.probe_deg.is_some() {
            rec.motors.push(m);
            *counts.entry("motors").or_insert(0) += 1;
        }
        rec.frames.push(FrameStamp {
            plane,
            t_s: t,
            id: FrameId(i as u64),
        });
    }
    if rec.left.is_empty() {
        let known: Vec<&str> = h
            .fields
            .first()
            .map(|f| {
                f.keys()
                    .map(String::as_str)
                    .filter(|k| k.ends_with("Transform"))
                    .collect()
            })
            .unwrap_or_default();
        return Err(ImportError::content(
            seq,
            format!(
                "no frame has a valid {} (transforms in the file: {}): name the probe's transform in \
                 MAP.toml [plus] left_transform",
                map.plus.left_transform,
                if known.is_empty() {
                    "none".into()
                } else {
                    known.join(", ")
                }
            ),
        ));
    }
    rec.stages = load_stage_csv(&map, &rec)?;
    rec.sort();
    let streams = vec![
        StreamUse {
            name: map.plus.left_transform.clone(),
            message_type: "PLUS transform (4x4, mm)".into(),
            role: "left flange pose B_T_L".into(),
            messages: counts.get("left").copied().unwrap_or(0),
        },
        StreamUse {
            name: format!("{} / {}", map.plus.probe_position, map.plus.probe_rotation),
            message_type: "PLUS frame field (mm / deg)".into(),
            role: "motor values d_p, theta".into(),
            messages: counts.get("motors").copied().unwrap_or(0),
        },
        StreamUse {
            name: "image".into(),
            message_type: format!(
                "{} x {} MET_UCHAR, {:?} (written MF)",
                h.width, h.height, h.orientation
            ),
            role: format!("{plane} images"),
            messages: h.frame_count,
        },
    ];
    let provenance = Provenance {
        source: SourceInfo::of("plus", &[seq]),
        streams,
        clock: ClockReport::new(
            "PLUS frames carry their own tracked transforms (one clock)",
            None,
            0.0,
        ),
        frame_ids: BTreeMap::new(),
    };
    finish_import(seq, &map, opts, &rec, provenance, |w| {
        for (i, frame) in SequenceReader::open(seq)?.enumerate() {
            let id = FrameId(i as u64);
            let frame = frame?;
            if w.wants(id) {
                w.put(id, &FrameImage::Gray8(frame))
                    .map_err(|e| ImportError::content(seq, format!("frame {i}: {e}")))?;
            }
        }
        Ok(())
    })
}
