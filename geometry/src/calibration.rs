//! The calibrated parameters and their file form (`calibration/1`, the schema of
//! `calibration.json` and of a simulated session's `truth.json`).

use std::collections::BTreeMap;

use nalgebra::{Point3, Unit, Vector3};
use serde::{Deserialize, Serialize};

use crate::frames::{isometry_from_rows, isometry_to_rows, ImageToFlange, PixelSpacing, Plane};
use crate::kinematics::{NeedleModel, ProbeModel};
use crate::GeometryError;

/// One image plane's calibration: `L_T_img(0, 0)` and the spacing it was solved with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlaneCalibration {
    /// `L_T_img(0, 0)`: plane metric frame (mm) to the left flange `L`.
    pub image_to_flange: ImageToFlange,
    /// Pixel spacing in mm per pixel.
    pub spacing: PixelSpacing,
}

/// Every parameter of the calibration, in the frames of the kinematic model.
#[derive(Debug, Clone, PartialEq)]
pub struct Calibration {
    /// Needle tip `P_t(0)` and direction `v_n`, in `R`.
    pub needle: NeedleModel,
    /// Image-to-flange transforms and spacings of the solved planes.
    pub planes: BTreeMap<Plane, PlaneCalibration>,
    /// Probe translation direction `v_p`, rotation axis `n` and centre `c0`, in `L`.
    pub probe: ProbeModel,
}

/// `needle` object of `calibration.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NeedleJson {
    /// `P_t(0)` in `R`, mm.
    pub tip_mm: [f64; 3],
    /// `v_n` in `R`, unit.
    pub direction: [f64; 3],
}

/// `planes.<S|T>` object of `calibration.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlaneJson {
    /// `L_T_img(0, 0)` as the rows of a 4x4 matrix (mm).
    pub image_to_flange: [[f64; 4]; 4],
    /// `[sx, sy]` in mm per pixel.
    pub spacing_mm: [f64; 2],
}

/// `probe` object of `calibration.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProbeJson {
    /// `v_p` in `L`, unit.
    pub translation_direction: [f64; 3],
    /// `n` in `L`, unit.
    pub rotation_axis: [f64; 3],
    /// `c0` in `L`, mm.
    pub rotation_center_mm: [f64; 3],
}

/// `stages.<stage>` object of `calibration.json`; extra keys are kept in `extra`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct StageJson {
    /// Frames (states) recorded in the stage.
    pub frames: usize,
    /// States used by the solver (after missing detections and outliers).
    pub used: usize,
    /// RMS residual of the stage's fit, mm.
    pub rms_mm: f64,
    /// Further keys (outliers, solver report, ...).
    #[serde(flatten)]
    pub extra: BTreeMap<String, serde_json::Value>,
}

/// `validation.<state>` object of `calibration.json`; extra keys are kept in `extra`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct ValidationJson {
    /// Number of compared tip positions.
    pub n: usize,
    /// Mean absolute (Euclidean) error, mm.
    pub mae_mm: f64,
    /// Root mean square error, mm.
    pub rmse_mm: f64,
    /// Standard deviation of the error magnitudes, mm.
    pub sd_mm: f64,
    /// Further keys (max, per-frame errors, ...).
    #[serde(flatten)]
    pub extra: BTreeMap<String, serde_json::Value>,
}

/// The whole `calibration.json` document (`format = "calibration/1"`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibrationJson {
    /// Always `"calibration/1"`.
    pub format: String,
    /// Needle parameters.
    pub needle: NeedleJson,
    /// Plane parameters by plane name (`"S"`, `"T"`).
    pub planes: BTreeMap<String, PlaneJson>,
    /// Probe motion parameters.
    pub probe: ProbeJson,
    /// Per-stage fit summaries.
    #[serde(default)]
    pub stages: BTreeMap<String, StageJson>,
    /// Per-state system error.
    #[serde(default)]
    pub validation: BTreeMap<String, ValidationJson>,
    /// Further top-level keys.
    #[serde(flatten)]
    pub extra: BTreeMap<String, serde_json::Value>,
}

/// The format tag of `calibration.json`.
pub const CALIBRATION_FORMAT: &str = "calibration/1";

fn arr(v: &Vector3<f64>) -> [f64; 3] {
    [v.x, v.y, v.z]
}

fn unit(what: &'static str, a: [f64; 3]) -> Result<Unit<Vector3<f64>>, GeometryError> {
    let v = Vector3::from(a);
    if !v.iter().all(|x| x.is_finite()) {
        return Err(GeometryError::NotFinite { what });
    }
    Unit::try_new(v, 1e-9).ok_or(GeometryError::Degenerate {
        solver: "calibration",
        why: format!("{what} is a zero vector"),
    })
}

impl Calibration {
    /// The file form, with empty `stages` and `validation`.
    pub fn to_json(&self) -> CalibrationJson {
        CalibrationJson {
            format: CALIBRATION_FORMAT.to_string(),
            needle: NeedleJson {
                tip_mm: arr(&self.needle.tip_mm.coords),
                direction: arr(&self.needle.direction),
            },
            planes: self
                .planes
                .iter()
                .map(|(plane, pc)| {
                    (
                        plane.as_str().to_string(),
                        PlaneJson {
                            image_to_flange: isometry_to_rows(&pc.image_to_flange.0),
                            spacing_mm: [pc.spacing.sx_mm, pc.spacing.sy_mm],
                        },
                    )
                })
                .collect(),
            probe: ProbeJson {
                translation_direction: arr(&self.probe.translation_direction),
                rotation_axis: arr(&self.probe.rotation_axis),
                rotation_center_mm: arr(&self.probe.rotation_center_mm.coords),
            },
            stages: BTreeMap::new(),
            validation: BTreeMap::new(),
            extra: BTreeMap::new(),
        }
    }

    /// The parameters of a file form; directions are normalised, matrices checked.
    pub fn from_json(j: &CalibrationJson) -> Result<Self, GeometryError> {
        let mut planes = BTreeMap::new();
        for (name, pj) in &j.planes {
            let plane: Plane = name.parse().map_err(|why| GeometryError::Degenerate {
                solver: "calibration",
                why,
            })?;
            planes.insert(
                plane,
                PlaneCalibration {
                    image_to_flange: ImageToFlange(isometry_from_rows(&pj.image_to_flange)?),
                    spacing: PixelSpacing::new(pj.spacing_mm[0], pj.spacing_mm[1])?,
                },
            );
        }
        Ok(Self {
            needle: NeedleModel {
                tip_mm: Point3::from(j.needle.tip_mm),
                direction: unit("needle.direction", j.needle.direction)?,
            },
            planes,
            probe: ProbeModel {
                translation_direction: unit("probe.translation_direction", j.probe.translation_direction)?,
                rotation_axis: unit("probe.rotation_axis", j.probe.rotation_axis)?,
                rotation_center_mm: Point3::from(j.probe.rotation_center_mm),
            },
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Isometry3;

    #[test]
    fn json_round_trip() {
        let mut planes = BTreeMap::new();
        planes.insert(
            Plane::S,
            PlaneCalibration {
                image_to_flange: ImageToFlange(Isometry3::new(
                    Vector3::new(1.0, 2.0, 3.0),
                    Vector3::new(0.3, -0.2, 0.1),
                )),
                spacing: PixelSpacing::new(0.1, 0.11).expect("valid"),
            },
        );
        let c = Calibration {
            needle: NeedleModel {
                tip_mm: Point3::new(1.0, 2.0, 150.0),
                direction: Vector3::z_axis(),
            },
            planes,
            probe: ProbeModel {
                translation_direction: Vector3::z_axis(),
                rotation_axis: Vector3::z_axis(),
                rotation_center_mm: Point3::new(0.5, 0.0, 0.0),
            },
        };
        let text = serde_json::to_string(&c.to_json()).expect("serialise");
        assert!(text.contains("\"format\":\"calibration/1\""));
        let back: CalibrationJson = serde_json::from_str(&text).expect("parse");
        let c2 = Calibration::from_json(&back).expect("valid");
        assert!((c2.needle.tip_mm - c.needle.tip_mm).norm() < 1e-12);
        let a = c2.planes[&Plane::S].image_to_flange.0.to_homogeneous();
        let b = c.planes[&Plane::S].image_to_flange.0.to_homogeneous();
        assert!((a - b).abs().max() < 1e-12);
    }
}
