//! Writing the imported session: `session.toml`, one folder per stage with `poses.csv` and its
//! frames (`S/0003.png`, cropped to the plane's `roi_px`), and `import.json`. Frames are written
//! as the importer streams them, one at a time, so memory does not grow with the recording; the
//! `poses.csv` tables, `session.toml` and, last, `import.json` are written atomically after them,
//! so a session with an `import.json` is complete.

use std::collections::BTreeMap;
use std::io::Cursor;
use std::path::Path;

use image::{GrayImage, ImageBuffer, Luma};
use truscal_geometry::frames::isometry_to_ros;
use truscal_geometry::Plane;

use super::error::ImportError;
use super::map::ImportMap;
use super::recording::FrameId;
use super::report::{ImportReport, StateReport};
use super::stationary::Selected;
use crate::atomic::OutputDir;

/// A decoded frame: 8-bit or 16-bit gray.
#[derive(Debug, Clone, PartialEq)]
pub enum FrameImage {
    /// 8-bit gray.
    Gray8(GrayImage),
    /// 16-bit gray (kept 16-bit in the PNG).
    Gray16(ImageBuffer<Luma<u16>, Vec<u16>>),
}

impl FrameImage {
    /// Width and height, pixels.
    pub fn dimensions(&self) -> (u32, u32) {
        match self {
            FrameImage::Gray8(g) => g.dimensions(),
            FrameImage::Gray16(g) => g.dimensions(),
        }
    }

    /// The region `[x0, y0, w, h]` of the frame; `Err` says how it overhangs.
    fn crop(&self, roi: [u32; 4]) -> Result<FrameImage, String> {
        let [x0, y0, w, h] = roi;
        let (fw, fh) = self.dimensions();
        if x0.checked_add(w).is_none_or(|x| x > fw) || y0.checked_add(h).is_none_or(|y| y > fh) {
            return Err(format!("roi_px {roi:?} does not fit in the {fw} x {fh} image"));
        }
        Ok(match self {
            FrameImage::Gray8(g) => FrameImage::Gray8(image::imageops::crop_imm(g, x0, y0, w, h).to_image()),
            FrameImage::Gray16(g) => {
                FrameImage::Gray16(image::imageops::crop_imm(g, x0, y0, w, h).to_image())
            }
        })
    }

    fn png(&self) -> Result<Vec<u8>, String> {
        let mut out = Cursor::new(Vec::new());
        let r = match self {
            FrameImage::Gray8(g) => g.write_to(&mut out, image::ImageFormat::Png),
            FrameImage::Gray16(g) => g.write_to(&mut out, image::ImageFormat::Png),
        };
        r.map_err(|e| e.to_string())?;
        Ok(out.into_inner())
    }
}

/// Writes an imported session as its frames arrive.
#[derive(Debug)]
pub struct SessionWriter {
    out: OutputDir,
    /// Per frame: its plane and the files it goes to (relative to the session).
    wanted: BTreeMap<FrameId, (Plane, Vec<String>)>,
    written: usize,
    rois: [Option<[u32; 4]>; 2],
    poses: BTreeMap<String, String>,
    session_toml: String,
    states: Vec<StateReport>,
}

/// The relative image path of a frame, e.g. `S/0003.png`.
fn image_name(plane: Plane, frame: usize) -> String {
    format!("{}/{frame:04}.png", plane.as_str())
}

fn num(x: Option<f64>) -> String {
    x.map(|v| format!("{v:?}")).unwrap_or_default()
}

fn pose_cols(p: Option<&nalgebra::Isometry3<f64>>) -> String {
    match p {
        Some(p) => {
            let (t, q) = isometry_to_ros(p);
            [t[0], t[1], t[2], q[0], q[1], q[2], q[3]]
                .iter()
                .map(|v| format!("{v:?}"))
                .collect::<Vec<_>>()
                .join(",")
        }
        None => ",,,,,,".into(),
    }
}

impl SessionWriter {
    /// Prepares `out` (refused when not empty unless `force`) and plans the files of `sel`.
    pub fn new(out: &Path, force: bool, sel: &Selected, map: &ImportMap) -> Result<Self, ImportError> {
        let out = OutputDir::prepare_import(out, force)?;
        let mut wanted: BTreeMap<FrameId, (Plane, Vec<String>)> = BTreeMap::new();
        let mut poses: BTreeMap<String, String> = BTreeMap::new();
        let mut next: BTreeMap<String, usize> = BTreeMap::new();
        let mut states = Vec::with_capacity(sel.states.len());
        for state in &sel.states {
            let mut frames = Vec::with_capacity(state.rows.len());
            let csv = poses.entry(state.stage.clone()).or_insert_with(|| {
                "frame,time_s,needle_mm,probe_mm,probe_deg,right_x,right_y,right_z,right_qx,right_qy,right_qz,right_qw,\
                 left_x,left_y,left_z,left_qx,left_qy,left_qz,left_qw,s_image,t_image\n"
                    .to_string()
            });
            for row in &state.rows {
                let n = next.entry(state.stage.clone()).or_insert(0);
                let frame = *n;
                *n += 1;
                frames.push(frame);
                let mut image = |plane: Plane, f: Option<super::stationary::FrameRef>| match f {
                    Some(f) => {
                        let name = image_name(plane, frame);
                        wanted
                            .entry(f.id)
                            .or_insert_with(|| (plane, Vec::new()))
                            .1
                            .push(format!("{}/{name}", state.stage));
                        name
                    }
                    None => String::new(),
                };
                let s = image(Plane::S, row.s);
                let t = image(Plane::T, row.t);
                let [dn, dp, th] = state.motors;
                csv.push_str(&format!(
                    "{frame},{:?},{},{},{},{},{},{s},{t}\n",
                    0.5 * (state.start_s + state.end_s),
                    num(dn),
                    num(dp),
                    num(th),
                    pose_cols(state.right.as_ref()),
                    pose_cols(state.left.as_ref()),
                ));
            }
            states.push(StateReport {
                stage: state.stage.clone(),
                frames,
                start_s: state.start_s,
                end_s: state.end_s,
                samples: state.samples,
                spread: state.spread,
                rows: state.rows.clone(),
            });
        }
        let mut toml = String::from("format = \"session/1\"\n");
        for (plane, pm) in [("S", &map.planes.s), ("T", &map.planes.t)] {
            if pm.spacing_mm.is_none() && pm.apex_px.is_none() {
                continue;
            }
            toml.push_str(&format!("\n[planes.{plane}]\n"));
            if let Some([sx, sy]) = pm.spacing_mm {
                toml.push_str(&format!("spacing_mm = [{sx:?}, {sy:?}]\n"));
            }
            if let Some([u, v]) = pm.apex_px {
                toml.push_str(&format!("apex_px = [{u:?}, {v:?}]\n"));
            }
        }
        if let Some(d) = map.session.needle_diameter_mm {
            toml.push_str(&format!("\n[needle]\ndiameter_mm = {d:?}\n"));
        }
        Ok(Self {
            out,
            wanted,
            written: 0,
            rois: [map.planes.s.roi_px, map.planes.t.roi_px],
            poses,
            session_toml: toml,
            states,
        })
    }

    /// Whether frame `id` is written (the importer decodes only these).
    pub fn wants(&self, id: FrameId) -> bool {
        self.wanted.contains_key(&id)
    }

    /// Frames planned.
    pub fn planned(&self) -> usize {
        self.wanted.len()
    }

    /// Writes frame `id` (cropped to its plane's `roi_px`) to every file it goes to; `Err` is the
    /// reason it cannot be written (for the importer's message, which knows topic and time).
    pub fn put(&mut self, id: FrameId, img: &FrameImage) -> Result<(), String> {
        let Some((plane, names)) = self.wanted.get(&id) else {
            return Ok(());
        };
        let cropped;
        let img = match self.rois[usize::from(*plane == Plane::T)] {
            Some(roi) => {
                cropped = img.crop(roi).map_err(|e| format!("plane {plane}: {e}"))?;
                &cropped
            }
            None => img,
        };
        let png = img.png()?;
        // Frames are plain writes (no fsync each: that would bound the import at the disk's sync
        // rate); the tables and import.json, written last and atomically, mark a complete session.
        for name in names {
            let path = self.out.path(name).map_err(|e| e.to_string())?;
            if let Some(dir) = path.parent() {
                std::fs::create_dir_all(dir)
                    .map_err(|e| format!("{}: cannot create folder: {e}", dir.display()))?;
            }
            std::fs::write(&path, &png).map_err(|e| format!("{}: cannot write: {e}", path.display()))?;
        }
        self.written += 1;
        Ok(())
    }

    /// Writes `poses.csv` of every stage, `session.toml` and `import.json` (the report with the
    /// states as written, returned). Frames planned but never put are an error naming `source`.
    pub fn finish(self, source: &Path, mut report: ImportReport) -> Result<ImportReport, ImportError> {
        if self.written < self.wanted.len() {
            return Err(ImportError::content(
                source,
                format!(
                    "{} of {} selected frames could not be read back from the recording (it changed, or broke, between the passes)",
                    self.wanted.len() - self.written,
                    self.wanted.len()
                ),
            ));
        }
        for (stage, csv) in &self.poses {
            self.out.write(&format!("{stage}/poses.csv"), csv.as_bytes())?;
        }
        self.out.write("session.toml", self.session_toml.as_bytes())?;
        report.states = self.states;
        self.out.write_json("import.json", &report)?;
        Ok(report)
    }
}
