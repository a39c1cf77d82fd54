//! What an importer reads from a recording before any selection: timed flange poses, motor
//! values, frame times and stage spans, all on the pose clock (seconds) except the frames' own
//! times, which are on the image clock until the clock offset is applied.

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use serde::Serialize;
use truscal_geometry::Plane;

use crate::session::StageKind;

/// A flange pose at a time: `B_T_L` or `B_T_R`, translation in mm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseSample {
    /// Time, s.
    pub t_s: f64,
    /// The pose (mm).
    pub pose: Isometry3<f64>,
}

/// Motor values at a time (`None`: not in that message).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MotorSample {
    /// Time, s.
    pub t_s: f64,
    /// Needle translation `d_n`, mm.
    pub needle_mm: Option<f64>,
    /// Probe translation `d_p`, mm.
    pub probe_mm: Option<f64>,
    /// Probe rotation `theta`, deg.
    pub probe_deg: Option<f64>,
}

impl MotorSample {
    /// The three values as an array (mm, mm, deg).
    pub fn values(&self) -> [Option<f64>; 3] {
        [self.needle_mm, self.probe_mm, self.probe_deg]
    }
}

/// One image frame of the recording: which plane, when (image clock, s), and the importer's own
/// id for fetching its pixels later (e.g. the message's ordinal on its topic).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
pub struct FrameId(pub u64);

/// A frame's plane, time and id.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameStamp {
    /// The plane it images.
    pub plane: Plane,
    /// Time, s (image clock when read; pose clock once the offset is applied).
    pub t_s: f64,
    /// The importer's id of the frame.
    pub id: FrameId,
}

/// A stage from `start_s` (inclusive) to `end_s` (exclusive), pose clock.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StageSpan {
    /// Start, s.
    pub start_s: f64,
    /// End, s (`f64::INFINITY` for the last span of a stage topic).
    pub end_s: f64,
    /// The stage folder, e.g. `probe-init` or `validation/combined`.
    pub stage: String,
}

/// Everything read from a recording.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Recording {
    /// Left flange poses `B_T_L`, in time order.
    pub left: Vec<PoseSample>,
    /// Right flange poses `B_T_R`, in time order.
    pub right: Vec<PoseSample>,
    /// Motor values, in time order (empty: no motor source).
    pub motors: Vec<MotorSample>,
    /// Image frames of both planes, in time order.
    pub frames: Vec<FrameStamp>,
    /// Stage spans, in time order, not overlapping.
    pub stages: Vec<StageSpan>,
}

impl Recording {
    /// Sorts every signal by time (stable: equal times keep their order).
    pub fn sort(&mut self) {
        self.left.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
        self.right.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
        self.motors.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
        self.frames.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
        self.stages.sort_by(|a, b| a.start_s.total_cmp(&b.start_s));
    }

    /// The stage at time `t`, if any.
    pub fn stage_at(&self, t: f64) -> Option<&str> {
        self.stages
            .iter()
            .rev()
            .find(|s| s.start_s <= t && t < s.end_s)
            .map(|s| s.stage.as_str())
    }
}

/// Stage spans from a stage topic's messages `(time, name)`: each runs to the next; an empty
/// name or `-` is "between stages". Names are checked with [`check_stage_name`].
pub fn spans_from_marks(mut marks: Vec<(f64, String)>) -> Vec<StageSpan> {
    marks.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut spans = Vec::new();
    for (i, (t, name)) in marks.iter().enumerate() {
        let name = name.trim();
        if name.is_empty() || name == "-" {
            continue;
        }
        let end = marks.get(i + 1).map_or(f64::INFINITY, |m| m.0);
        spans.push(StageSpan {
            start_s: *t,
            end_s: end,
            stage: name.to_string(),
        });
    }
    spans
}

/// Whether `name` is a stage folder of a session (`pivot`, ..., `validation/<state>`); the error
/// lists the accepted names.
pub fn check_stage_name(name: &str) -> Result<StageKind, String> {
    if let Some(k) = StageKind::CALIBRATION.iter().find(|k| k.folder() == name) {
        return Ok(*k);
    }
    if let Some(state) = name.strip_prefix("validation/") {
        let ok = !state.is_empty()
            && !state.starts_with('.')
            && state
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || "-_".contains(c));
        if ok {
            return Ok(StageKind::Validation);
        }
    }
    Err(format!(
        "stage {name:?} is not a stage folder (pivot, probe-init, needle-translation, \
         probe-translation, probe-rotation, validation/<state> with letters, digits, - or _)"
    ))
}

/// The mean of poses: the mean translation, and the normalised sum of the quaternions turned to
/// the first one's hemisphere (the chordal mean; exact for jitter that is symmetric about a pose).
pub fn mean_pose(poses: &[Isometry3<f64>]) -> Option<Isometry3<f64>> {
    let first = poses.first()?;
    let mut t = Vector3::zeros();
    let mut q = Quaternion::new(0.0, 0.0, 0.0, 0.0);
    let q0 = first.rotation.quaternion();
    for p in poses {
        t += p.translation.vector;
        let qi = p.rotation.quaternion();
        q += if qi.dot(q0) < 0.0 { -qi } else { *qi };
    }
    t /= poses.len() as f64;
    Some(Isometry3::from_parts(
        Translation3::from(t),
        UnitQuaternion::from_quaternion(q),
    ))
}

/// Position distance (mm) and rotation angle (deg) between two poses.
pub fn pose_distance(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
    let d = (a.translation.vector - b.translation.vector).norm();
    let ang = a.rotation.angle_to(&b.rotation).to_degrees();
    (d, ang)
}
