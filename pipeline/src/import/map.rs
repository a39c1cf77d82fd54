//! `MAP.toml`: where an importer finds each input in a recording (topics, frame ids, joint
//! names, crops) and how it selects the robot's stationary states. Every key has a documented
//! default, so an empty file (or none) maps a bag that uses the default names. Unknown keys are
//! errors naming the line: a mapping silently misread would calibrate the wrong data.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::error::ImportError;
use crate::config::RoiPx;

/// Default PoseStamped topic of the left flange (the probe's arm, `B_T_L`).
pub const DEFAULT_LEFT_TOPIC: &str = "/left_arm/flange_pose";
/// Default PoseStamped topic of the right flange (the needle's arm, `B_T_R`).
pub const DEFAULT_RIGHT_TOPIC: &str = "/right_arm/flange_pose";
/// Default image topic of the sagittal plane.
pub const DEFAULT_S_TOPIC: &str = "/trus/sagittal/image";
/// Default image topic of the transverse plane.
pub const DEFAULT_T_TOPIC: &str = "/trus/transverse/image";
/// Default JointState topic of the end-effectors' motors.
pub const DEFAULT_MOTOR_TOPIC: &str = "/end_effectors/joint_states";
/// Default stage topic (`std_msgs/msg/String`, the stage folder from that time on).
pub const DEFAULT_STAGE_TOPIC: &str = "/calibration/stage";

/// The whole `MAP.toml`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ImportMap {
    /// Left flange `B_T_L` (carries the probe). Default: PoseStamped on [`DEFAULT_LEFT_TOPIC`].
    pub left: PoseSourceMap,
    /// Right flange `B_T_R` (carries the needle). Default: PoseStamped on [`DEFAULT_RIGHT_TOPIC`].
    pub right: PoseSourceMap,
    /// The image planes `S` and `T`.
    pub planes: PlanesMap,
    /// The end-effectors' motor values.
    pub motors: MotorsMap,
    /// Which stage each time belongs to.
    pub stages: StagesMap,
    /// Selection of the stationary states.
    pub stationary: StationaryOptions,
    /// The offset between the image clock and the pose clock.
    pub clock: ClockOptions,
    /// PLUS sequences (`truscal import plus`).
    pub plus: PlusMap,
    /// Keys copied into the session's `session.toml`.
    pub session: SessionMap,
}

/// Where a flange pose comes from: a `geometry_msgs/msg/PoseStamped` topic, or TF.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PoseSourceMap {
    /// PoseStamped topic; with `tf_parent`/`tf_child`: the `tf2_msgs/msg/TFMessage` topic
    /// (default `/tf`).
    pub topic: Option<String>,
    /// TF: the parent frame id (the robot base `B`). Setting it selects TF.
    pub tf_parent: Option<String>,
    /// TF: the child frame id (the flange). Chains of several transforms are looked up.
    pub tf_child: Option<String>,
    /// TF: the topic of static transforms (default `/tf_static`).
    pub tf_static_topic: Option<String>,
    /// Unit of the positions: `"m"` (ROS, default) or `"mm"`.
    pub position_unit: Option<String>,
    /// Frame id of this flange for `truscal export --to ros2` (default: `tf_child`, else
    /// `left_flange` / `right_flange`).
    pub frame_id: Option<String>,
}

/// A resolved pose source.
#[derive(Debug, Clone, PartialEq)]
pub enum PoseSource {
    /// `geometry_msgs/msg/PoseStamped` on `topic`.
    PoseStamped {
        /// The topic.
        topic: String,
    },
    /// The TF chain from `parent` to `child` on `topic` and `static_topic`.
    Tf {
        /// `tf2_msgs/msg/TFMessage` topic of moving transforms.
        topic: String,
        /// Topic of static transforms.
        static_topic: String,
        /// Parent frame id.
        parent: String,
        /// Child frame id.
        child: String,
    },
}

impl PoseSource {
    /// The topics this source reads.
    pub fn topics(&self) -> Vec<&str> {
        match self {
            PoseSource::PoseStamped { topic } => vec![topic.as_str()],
            PoseSource::Tf {
                topic, static_topic, ..
            } => vec![topic.as_str(), static_topic.as_str()],
        }
    }

    /// A short description for messages, e.g. `TF base_link -> left_flange on /tf`.
    pub fn describe(&self) -> String {
        match self {
            PoseSource::PoseStamped { topic } => format!("PoseStamped on {topic}"),
            PoseSource::Tf {
                topic, parent, child, ..
            } => format!("TF {parent} -> {child} on {topic}"),
        }
    }
}

/// `[planes.S]` and `[planes.T]`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlanesMap {
    /// The sagittal plane. Default topic [`DEFAULT_S_TOPIC`].
    #[serde(rename = "S")]
    pub s: PlaneMap,
    /// The transverse plane. Default topic [`DEFAULT_T_TOPIC`].
    #[serde(rename = "T")]
    pub t: PlaneMap,
}

/// One image plane.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlaneMap {
    /// `sensor_msgs/msg/Image` or `sensor_msgs/msg/CompressedImage` topic (bags).
    pub topic: Option<String>,
    /// `[x0, y0, width, height]`: the plane's region of a capture holding both planes (pixels).
    pub roi_px: Option<[u32; 4]>,
    /// Pixel spacing `[sx, sy]` (mm/px) written to `session.toml`; omitted: estimated in probe-init.
    pub spacing_mm: Option<[f64; 2]>,
    /// Convex array's fan apex `(u, v)` written to `session.toml` (pixels of the cropped plane).
    pub apex_px: Option<[f64; 2]>,
    /// Frame id of the image plane for `truscal export --to ros2` (default `trus_sagittal` /
    /// `trus_transverse`; an import records the images' `header.frame_id` in `import.json`).
    pub frame_id: Option<String>,
}

impl PlaneMap {
    /// The crop as the session reader's type.
    pub fn roi(&self) -> Option<RoiPx> {
        self.roi_px.map(|[x0, y0, width, height]| RoiPx {
            x0,
            y0,
            width,
            height,
        })
    }
}

/// `[motors]`: the motor values `d_n`, `d_p`, `theta` from a `sensor_msgs/msg/JointState` topic.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MotorsMap {
    /// The JointState topic (default [`DEFAULT_MOTOR_TOPIC`]); `""`: no motors (all zero).
    pub topic: String,
    /// Joint name of the needle translation `d_n` (default `needle_translation`).
    pub needle: String,
    /// Joint name of the probe translation `d_p` (default `probe_translation`).
    pub probe_translation: String,
    /// Joint name of the probe rotation `theta` (default `probe_rotation`).
    pub probe_rotation: String,
    /// `"si"` (default, ROS: prismatic joints in m, revolute in rad) or `"mm-deg"`.
    pub units: String,
}

impl Default for MotorsMap {
    fn default() -> Self {
        Self {
            topic: DEFAULT_MOTOR_TOPIC.into(),
            needle: "needle_translation".into(),
            probe_translation: "probe_translation".into(),
            probe_rotation: "probe_rotation".into(),
            units: "si".into(),
        }
    }
}

/// `[stages]`: which stage folder each time belongs to.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StagesMap {
    /// `std_msgs/msg/String` topic whose data names the stage from that message on (default
    /// [`DEFAULT_STAGE_TOPIC`]; `""` or `"-"`: between stages).
    pub topic: Option<String>,
    /// A stage-by-time CSV (`start_s,end_s,stage`, relative to MAP.toml) instead of the topic.
    pub csv: Option<PathBuf>,
    /// One stage for the whole recording (e.g. a PLUS sweep: `probe-rotation`).
    pub all: Option<String>,
}

/// How frames of a state are kept.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FramesPerState {
    /// The frame nearest the window's middle (default).
    #[default]
    Middle,
    /// Every frame inside the window (one `poses.csv` row each, all with the window's pose).
    All,
}

/// What a state is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Selection {
    /// A window where both flanges (and the motors) stay still (default for bags and video).
    #[default]
    Windows,
    /// Every tracked frame is a state with its own pose (default for PLUS sequences, whose
    /// tracker gives each frame its pose).
    EveryFrame,
}

/// `[stationary]`: the robot stops at each state; a state is a window where both flanges and
/// the motors stay still.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StationaryOptions {
    /// Windows (default) or every frame (PLUS).
    pub select: Option<Selection>,
    /// Shortest stillness kept as a state, s. Default 0.5.
    pub min_still_s: f64,
    /// Largest distance of a flange position from the window's first sample, mm. Default 0.1.
    pub max_spread_mm: f64,
    /// Largest rotation of a flange from the window's first sample, deg. Default 0.1.
    pub max_spread_deg: f64,
    /// Largest change of `d_n` or `d_p` within a window, mm. Default 0.05.
    pub max_motor_spread_mm: f64,
    /// Largest change of `theta` within a window, deg. Default 0.05.
    pub max_motor_spread_deg: f64,
    /// Largest gap between two samples of one signal inside a window, s. Default 0.5.
    pub max_sample_gap_s: f64,
    /// A frame may lie this far outside a window and still belong to it, s. Default 0.05.
    pub frame_tolerance_s: f64,
    /// The frame nearest the middle (default) or all of them.
    pub frames: FramesPerState,
}

impl Default for StationaryOptions {
    fn default() -> Self {
        Self {
            select: None,
            min_still_s: 0.5,
            max_spread_mm: 0.1,
            max_spread_deg: 0.1,
            max_motor_spread_mm: 0.05,
            max_motor_spread_deg: 0.05,
            max_sample_gap_s: 0.5,
            frame_tolerance_s: 0.05,
            frames: FramesPerState::Middle,
        }
    }
}

/// `[clock]`: image stamps on the pose clock are `stamp + offset`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ClockOptions {
    /// Seconds added to image times to put them on the pose clock (video: the log time of the
    /// video's first frame); `None` (default): estimated where the data allow (bags: from each
    /// topic's header stamps against the recorder's log times, applied when at least
    /// `min_offset_s`; video: from the image change against the log's still windows).
    pub image_offset_s: Option<f64>,
    /// Bags: smallest estimated offset that is applied, s (smaller ones are latency). Default 0.1.
    pub min_offset_s: f64,
}

impl Default for ClockOptions {
    fn default() -> Self {
        Self {
            image_offset_s: None,
            min_offset_s: 0.1,
        }
    }
}

/// `[plus]`: the fields of a tracked PLUS sequence.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlusMap {
    /// The plane the sequence images (default `T`).
    pub plane: String,
    /// Transform giving `B_T_L` (default `ProbeToReferenceTransform`).
    pub left_transform: String,
    /// Transform giving `B_T_R` (default none: the right pose columns stay empty).
    pub right_transform: Option<String>,
    /// Field of `theta`, deg (default `ProbeRotation`).
    pub probe_rotation: String,
    /// Field of `d_p`, mm (default `ProbePosition`).
    pub probe_position: String,
}

impl Default for PlusMap {
    fn default() -> Self {
        Self {
            plane: "T".into(),
            left_transform: "ProbeToReferenceTransform".into(),
            right_transform: None,
            probe_rotation: "ProbeRotation".into(),
            probe_position: "ProbePosition".into(),
        }
    }
}

/// `[session]`: values for `session.toml` that no recording holds.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SessionMap {
    /// Needle outer diameter, mm.
    pub needle_diameter_mm: Option<f64>,
}

impl ImportMap {
    /// Reads `MAP.toml`; `None` gives the defaults.
    pub fn load(path: Option<&Path>) -> Result<ImportMap, ImportError> {
        let Some(path) = path else {
            return Ok(ImportMap::default());
        };
        let text = std::fs::read_to_string(path).map_err(|e| ImportError::io(path, "read", e))?;
        let mut map: ImportMap = toml::from_str(&text).map_err(|e| ImportError::Map {
            path: path.to_path_buf(),
            line: e.span().map(|s| {
                text.as_bytes()[..s.start.min(text.len())]
                    .iter()
                    .filter(|&&b| b == b'\n')
                    .count()
                    + 1
            }),
            message: e.message().trim().to_string(),
        })?;
        if let Some(csv) = &map.stages.csv {
            if csv.is_relative() {
                map.stages.csv = Some(path.parent().unwrap_or(Path::new(".")).join(csv));
            }
        }
        map.validate(path)?;
        Ok(map)
    }

    fn validate(&self, path: &Path) -> Result<(), ImportError> {
        let bad = |key: &str, message: String| ImportError::Map {
            path: path.to_path_buf(),
            line: None,
            message: format!("{key}: {message}"),
        };
        for (name, side) in [("left", &self.left), ("right", &self.right)] {
            if side.tf_parent.is_some() != side.tf_child.is_some() {
                return Err(bad(name, "give both tf_parent and tf_child, or neither".into()));
            }
            if let Some(u) = &side.position_unit {
                if u != "m" && u != "mm" {
                    return Err(bad(
                        &format!("{name}.position_unit"),
                        format!("{u:?} is not \"m\" or \"mm\""),
                    ));
                }
            }
        }
        if self.motors.units != "si" && self.motors.units != "mm-deg" {
            return Err(bad(
                "motors.units",
                format!("{:?} is not \"si\" or \"mm-deg\"", self.motors.units),
            ));
        }
        let s = &self.stationary;
        for (k, v) in [
            ("min_still_s", s.min_still_s),
            ("max_spread_mm", s.max_spread_mm),
            ("max_spread_deg", s.max_spread_deg),
            ("max_motor_spread_mm", s.max_motor_spread_mm),
            ("max_motor_spread_deg", s.max_motor_spread_deg),
            ("max_sample_gap_s", s.max_sample_gap_s),
            ("frame_tolerance_s", s.frame_tolerance_s),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(bad(
                    &format!("stationary.{k}"),
                    format!("{v} must be finite and >= 0"),
                ));
            }
        }
        for (k, p) in [("planes.S", &self.planes.s), ("planes.T", &self.planes.t)] {
            if let Some([_, _, w, h]) = p.roi_px {
                if w == 0 || h == 0 {
                    return Err(bad(&format!("{k}.roi_px"), "width and height must be > 0".into()));
                }
            }
            if let Some([sx, sy]) = p.spacing_mm {
                if !(sx.is_finite() && sy.is_finite() && sx > 0.0 && sy > 0.0) {
                    return Err(bad(
                        &format!("{k}.spacing_mm"),
                        format!("[{sx}, {sy}] must be finite and > 0"),
                    ));
                }
            }
        }
        if self.plus.plane != "S" && self.plus.plane != "T" {
            return Err(bad(
                "plus.plane",
                format!("{:?} is not \"S\" or \"T\"", self.plus.plane),
            ));
        }
        Ok(())
    }

    /// The resolved source of the left (`left = true`) or right flange.
    pub fn pose_source(&self, left: bool) -> PoseSource {
        let (side, default) = if left {
            (&self.left, DEFAULT_LEFT_TOPIC)
        } else {
            (&self.right, DEFAULT_RIGHT_TOPIC)
        };
        match (&side.tf_parent, &side.tf_child) {
            (Some(parent), Some(child)) => PoseSource::Tf {
                topic: side.topic.clone().unwrap_or_else(|| "/tf".into()),
                static_topic: side
                    .tf_static_topic
                    .clone()
                    .unwrap_or_else(|| "/tf_static".into()),
                parent: parent.clone(),
                child: child.clone(),
            },
            _ => PoseSource::PoseStamped {
                topic: side.topic.clone().unwrap_or_else(|| default.into()),
            },
        }
    }

    /// Millimetres per unit of the positions of the left or right source.
    pub fn position_scale_mm(&self, left: bool) -> f64 {
        let side = if left { &self.left } else { &self.right };
        match side.position_unit.as_deref() {
            Some("mm") => 1.0,
            _ => 1000.0,
        }
    }

    /// The image topic of a plane (`S` or `T`).
    pub fn image_topic(&self, plane: truscal_geometry::Plane) -> String {
        match plane {
            truscal_geometry::Plane::S => self
                .planes
                .s
                .topic
                .clone()
                .unwrap_or_else(|| DEFAULT_S_TOPIC.into()),
            truscal_geometry::Plane::T => self
                .planes
                .t
                .topic
                .clone()
                .unwrap_or_else(|| DEFAULT_T_TOPIC.into()),
        }
    }

    /// The map of a plane.
    pub fn plane(&self, plane: truscal_geometry::Plane) -> &PlaneMap {
        match plane {
            truscal_geometry::Plane::S => &self.planes.s,
            truscal_geometry::Plane::T => &self.planes.t,
        }
    }

    /// The frame id of the left or right flange for exports.
    pub fn flange_frame_id(&self, left: bool) -> String {
        let side = if left { &self.left } else { &self.right };
        side.frame_id
            .clone()
            .or_else(|| side.tf_child.clone())
            .unwrap_or_else(|| if left { "left_flange" } else { "right_flange" }.into())
    }
}
