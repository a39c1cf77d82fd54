//! Checks that keep a calibration from being a silent wrong answer (issue #17): a validation
//! state that loses most of its observations, a stage whose residuals jump in the joint
//! refinement, and a joint refinement that makes the held-out validation error worse.
//!
//! A joint refinement that fails a check is not adopted (the sequential calibration is kept);
//! every failed check is listed in [`crate::calibrate::CalibrationRun::failures`], in the
//! summary, the report and `calibration.json` (`failures`), and makes `truscal calibrate` exit
//! with an error unless `--accept-poor`.
//!
//! Why a validation state loses observations: the tip error compares the tip of the needle's
//! kinematics with the tip seen in the image, so frames whose kinematic tip lies more than
//! [`MAX_TIP_ELEVATION_MM`] off the imaged plane (under the calibration evaluated) are left out
//! as axis-crossing views. A calibration that puts a plane millimetres off leaves out the frames
//! that would show it: the error over the remaining states then looks fine.

use std::collections::BTreeMap;

use serde::Serialize;
use truscal_geometry::joint::JointReport;
use truscal_geometry::Plane;

use crate::validation::{ValidationResult, MAX_TIP_ELEVATION_MM};

/// A validation state must keep at least this fraction of its frames with a detection (the
/// others left out as axis-crossing views): below it the state "loses most of its
/// observations".
pub const MIN_KEPT_FRACTION: f64 = 0.5;

/// A joint-refinement group (stage) whose RMS in-plane (or elevation) residual grows by more than
/// this factor (and by more than [`RESIDUAL_JUMP_FLOOR_MM`], resp. [`ELEVATION_JUMP_FLOOR_MM`])
/// from the sequential solution to the refined one has "jumped": the refinement traded that
/// stage's fit for the others' (bench seed 7301: probe-init/T elevation 0.54 -> 1.95 mm with the
/// T plane turned 7 degrees, while the validation MAE fell 0.427 -> 0.404 mm).
pub const MAX_RESIDUAL_JUMP: f64 = 2.0;

/// Growth of a group's RMS in-plane residual (mm) below which it is not counted as a jump
/// whatever the factor (a stage fitted to 0.01 mm may well go to 0.03 mm).
pub const RESIDUAL_JUMP_FLOOR_MM: f64 = 0.05;

/// Growth of a group's RMS elevation residual (mm) below which it is not counted as a jump
/// whatever the factor (a quarter of a typical 1 mm beam sigma).
pub const ELEVATION_JUMP_FLOOR_MM: f64 = 0.25;

/// A joint refinement whose MAE over the validation frames both calibrations keep exceeds the
/// sequential one's by more than this fraction makes the held-out error worse (within it the
/// two are equal within the spread of a session's poses: seed 44 of `tests/joint.rs`,
/// 0.124 -> 0.126 mm, 0.114 mm against the truth both).
pub const MAX_VALIDATION_WORSENING: f64 = 0.03;

/// A validation state whose mean system error (the needle's kinematic tip against the tip seen
/// through the probe's kinematics) exceeds this, mm, fails: 2.5 times the paper's 0.80 mm, the
/// registration's own RMS limit; a calibration that bad has a wrong stage (detections on
/// another echo, a wrong motion parameter), however well each stage fitted its own points.
pub const MAX_VALIDATION_MAE_MM: f64 = 2.0;

/// A calibrated plane with at least this many validation frames must have at least this many
/// of them compared (found, and showing the tip): fewer do not confirm its image-to-flange
/// transform (6: the least number of frames the association trusts a model on).
pub const MIN_VALIDATED_FRAMES: usize = 6;

/// Which check failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum CheckKind {
    /// A validation state kept fewer than [`MIN_KEPT_FRACTION`] of its frames.
    ValidationCoverage,
    /// A stage's residuals jumped in the joint refinement ([`MAX_RESIDUAL_JUMP`]).
    ResidualJump,
    /// The joint refinement made the validation error worse (on the frames both calibrations
    /// keep).
    ValidationWorse,
    /// A validation state's MAE exceeds [`MAX_VALIDATION_MAE_MM`].
    ValidationError,
    /// A calibrated plane is compared in fewer than [`MIN_VALIDATED_FRAMES`] validation frames
    /// (of at least that many).
    PlaneUnvalidated,
}

/// One failed check.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CheckFailure {
    /// Which check.
    pub kind: CheckKind,
    /// Whose calibration it is about: `sequential` or `joint`.
    pub calibration: &'static str,
    /// The stage or validation state it concerns (`all states` for the overall error).
    pub subject: String,
    /// What is wrong, with figures, in the user's terms.
    pub message: String,
}

impl std::fmt::Display for CheckFailure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} calibration, {}: {}",
            self.calibration, self.subject, self.message
        )
    }
}

/// The validation states of `validation` (of the `calibration` named) that kept fewer than
/// [`MIN_KEPT_FRACTION`] of their frames with a detection.
pub fn coverage_failures(validation: &[ValidationResult], calibration: &'static str) -> Vec<CheckFailure> {
    validation
        .iter()
        .filter_map(|v| {
            let found = v.points.len() + v.axis_crossing_views;
            let kept = v.points.len();
            ((found > 0) && (kept as f64) < MIN_KEPT_FRACTION * found as f64).then(|| CheckFailure {
                kind: CheckKind::ValidationCoverage,
                calibration,
                subject: v.stage.clone(),
                message: format!(
                    "kept {kept} of its {found} frames with a detection: {} have the kinematic tip more than {MAX_TIP_ELEVATION_MM} mm off the imaged plane, so its error leaves out what it should measure (a plane or axis millimetres off?)",
                    v.axis_crossing_views
                ),
            })
        })
        .collect()
}

/// The calibrated planes that the validation states of `validation` (of the `calibration`
/// named) compare in fewer than [`MIN_VALIDATED_FRAMES`] frames, of at least that many: where the
/// needle is not found in a plane's validation frames, or found only where the calibration does
/// not put it, the system error says nothing of that plane, however small it is.
pub fn plane_failures(validation: &[ValidationResult], calibration: &'static str) -> Vec<CheckFailure> {
    let mut per_plane: BTreeMap<Plane, (usize, usize)> = BTreeMap::new();
    for v in validation {
        for &(plane, n) in &v.images {
            per_plane.entry(plane).or_default().0 += n;
        }
        for p in &v.points {
            per_plane.entry(p.plane).or_default().1 += 1;
        }
    }
    per_plane
        .into_iter()
        .filter(|&(_, (images, compared))| images >= MIN_VALIDATED_FRAMES && compared < MIN_VALIDATED_FRAMES)
        .map(|(plane, (images, compared))| CheckFailure {
            kind: CheckKind::PlaneUnvalidated,
            calibration,
            subject: format!("plane {plane}"),
            message: format!(
                "compared in {compared} of its {images} validation frames (at least {MIN_VALIDATED_FRAMES} needed): its image-to-flange transform is not confirmed (the needle not found in its frames, or found only where the calibration does not put it)"
            ),
        })
        .collect()
}

/// The validation states of `validation` (of the `calibration` named) whose MAE exceeds
/// [`MAX_VALIDATION_MAE_MM`].
pub fn error_failures(validation: &[ValidationResult], calibration: &'static str) -> Vec<CheckFailure> {
    validation
        .iter()
        .filter(|v| v.stats.n > 0 && !(v.stats.mae_mm <= MAX_VALIDATION_MAE_MM))
        .map(|v| CheckFailure {
            kind: CheckKind::ValidationError,
            calibration,
            subject: v.stage.clone(),
            message: format!(
                "system error MAE {:.3} mm over {} frames exceeds {MAX_VALIDATION_MAE_MM} mm: the needle's kinematics and its image through the probe's disagree (detections on another echo, or a wrong stage?)",
                v.stats.mae_mm, v.stats.n
            ),
        })
        .collect()
}

/// Why the joint refinement's calibration must not be adopted: its validation (`joint`, the
/// same states as `sequential`) loses most of a state's observations, a group of `report` jumps
/// ([`MAX_RESIDUAL_JUMP`]), or its mean error over the frames both calibrations keep is larger
/// than the sequential one's by more than [`MAX_VALIDATION_WORSENING`]. Empty: adopt.
pub fn joint_failures(
    sequential: &[ValidationResult],
    joint: &[ValidationResult],
    report: &JointReport,
) -> Vec<CheckFailure> {
    let mut out = coverage_failures(joint, "joint");
    for (s, j) in sequential.iter().zip(joint) {
        let (ns, nj) = (s.points.len(), j.points.len());
        let already = out.iter().any(|f| f.subject == j.stage);
        if !already && ns > 0 && (nj as f64) < MIN_KEPT_FRACTION * ns as f64 {
            out.push(CheckFailure {
                kind: CheckKind::ValidationCoverage,
                calibration: "joint",
                subject: j.stage.clone(),
                message: format!(
                    "kept {nj} of the {ns} frames the sequential calibration keeps (the others' kinematic tip lies more than {MAX_TIP_ELEVATION_MM} mm off the plane under the refined calibration)"
                ),
            });
        }
    }
    for (b, a) in report.before.iter().zip(&report.after) {
        let jumps = [
            (
                "in-plane",
                b.rms_in_plane_mm,
                a.rms_in_plane_mm,
                RESIDUAL_JUMP_FLOOR_MM,
            ),
            (
                "elevation",
                b.rms_elevation_mm,
                a.rms_elevation_mm,
                ELEVATION_JUMP_FLOOR_MM,
            ),
        ];
        for (what, rb, ra, floor) in jumps {
            if ra > MAX_RESIDUAL_JUMP * rb && ra - rb > floor {
                out.push(CheckFailure {
                    kind: CheckKind::ResidualJump,
                    calibration: "joint",
                    subject: b.group.clone(),
                    message: format!(
                        "{what} RMS residual {rb:.3} mm at the sequential solution -> {ra:.3} mm refined (more than {MAX_RESIDUAL_JUMP}x): the refinement gave up this stage's fit"
                    ),
                });
            }
        }
    }
    let (ms, mj, n) = common_mae(sequential, joint);
    if n > 0 && mj > (1.0 + MAX_VALIDATION_WORSENING) * ms {
        out.push(CheckFailure {
            kind: CheckKind::ValidationWorse,
            calibration: "joint",
            subject: "all states".into(),
            message: format!(
                "system error MAE {ms:.3} mm sequential -> {mj:.3} mm joint over the {n} validation frames both keep (more than {:.0} % worse): the refinement makes the held-out error worse",
                100.0 * MAX_VALIDATION_WORSENING
            ),
        });
    }
    out
}

/// The MAE (mm) of `a` and of `b` over the validation frames both keep, and their count.
pub fn common_mae(a: &[ValidationResult], b: &[ValidationResult]) -> (f64, f64, usize) {
    let key = |v: &ValidationResult| -> BTreeMap<(String, i64, Plane), f64> {
        v.points
            .iter()
            .map(|p| ((v.stage.clone(), p.frame, p.plane), p.error_mm))
            .collect()
    };
    let ea: BTreeMap<_, _> = a.iter().flat_map(key).collect();
    let eb: BTreeMap<_, _> = b.iter().flat_map(key).collect();
    let (mut sa, mut sb, mut n) = (0.0, 0.0, 0usize);
    for (k, x) in &ea {
        if let Some(y) = eb.get(k) {
            sa += x;
            sb += y;
            n += 1;
        }
    }
    if n == 0 {
        (f64::NAN, f64::NAN, 0)
    } else {
        (sa / n as f64, sb / n as f64, n)
    }
}

/// Which validation states an overall figure covers, for the line under "all states": each
/// state's name (without `validation/`) and n, and the frames left out.
pub fn coverage_line(validation: &[ValidationResult]) -> String {
    let parts: Vec<String> = validation
        .iter()
        .map(|v| {
            let name = v.stage.strip_prefix("validation/").unwrap_or(&v.stage);
            if v.axis_crossing_views > 0 {
                format!("{name} {} (+{} left out)", v.points.len(), v.axis_crossing_views)
            } else {
                format!("{name} {}", v.points.len())
            }
        })
        .collect();
    format!(
        "all states = {} of {} validation state(s): {}",
        validation.iter().filter(|v| !v.points.is_empty()).count(),
        validation.len(),
        parts.join(", ")
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::validation::ValidationPoint;
    use truscal_geometry::metrics::error_stats;

    fn state(name: &str, errors: &[f64], left_out: usize) -> ValidationResult {
        let points: Vec<ValidationPoint> = errors
            .iter()
            .enumerate()
            .map(|(i, &e)| ValidationPoint {
                frame: i as i64,
                plane: Plane::T,
                error_mm: e,
                tip_kinematic_mm: [0.0; 3],
                tip_image_mm: [0.0; 3],
            })
            .collect();
        ValidationResult {
            stage: name.into(),
            stats: error_stats(errors),
            points,
            axis_crossing_views: left_out,
            images: vec![(Plane::T, errors.len() + left_out)],
        }
    }

    /// A plane compared in 1 of 33 validation frames fails (seed 24269 of the robustness
    /// benchmark: T found in 13 % of its frames, its image-to-flange 105 mm off, the system error
    /// over the S states 0.39 mm); 6 of 33 passes; a plane with fewer than 6 validation frames
    /// is not judged.
    #[test]
    fn a_plane_the_validation_hardly_sees_fails() {
        let mut v = [state("validation/a", &[0.4], 0), state("validation/b", &[], 0)];
        v[1].images = vec![(Plane::T, 32), (Plane::S, 20)];
        let f = plane_failures(&v, "sequential");
        assert_eq!(f.len(), 2, "{f:?}");
        assert_eq!(f[0].subject, "plane S");
        assert_eq!(f[1].subject, "plane T");
        assert!(
            f[1].message.contains("compared in 1 of its 33"),
            "{}",
            f[1].message
        );
        let v = [state("validation/a", &[0.4; 6], 27)];
        assert!(plane_failures(&v, "sequential").is_empty());
        let v = [state("validation/a", &[0.4], 4)];
        assert!(plane_failures(&v, "sequential").is_empty());
    }

    /// A state that keeps 0 of 33 frames fails; one that keeps 30 of 33 passes.
    #[test]
    fn a_state_that_loses_most_frames_fails() {
        let v = [
            state("validation/a", &[], 33),
            state("validation/b", &[0.2; 30], 3),
        ];
        let f = coverage_failures(&v, "joint");
        assert_eq!(f.len(), 1);
        assert_eq!(f[0].subject, "validation/a");
        assert!(f[0].message.contains("kept 0 of its 33"), "{}", f[0].message);
    }

    /// A state 2.5 times the paper's error fails, one at it passes; an empty state is not judged.
    #[test]
    fn a_state_far_off_fails() {
        let v = [
            state("validation/a", &[0.8; 10], 0),
            state("validation/b", &[3.0, 1.5], 0),
            state("validation/c", &[], 4),
        ];
        let f = error_failures(&v, "sequential");
        assert_eq!(f.len(), 1);
        assert_eq!(
            (f[0].kind, f[0].subject.as_str()),
            (CheckKind::ValidationError, "validation/b")
        );
        assert!(
            f[0].message.contains("MAE 2.250 mm over 2 frames"),
            "{}",
            f[0].message
        );
    }

    /// The MAE over the frames both keep: frames only one calibration keeps do not count.
    #[test]
    fn common_mae_compares_like_with_like() {
        let a = [state("v", &[0.1, 0.2, 0.3], 0)];
        let b = [state("v", &[0.3, 0.4], 1)];
        let (ma, mb, n) = common_mae(&a, &b);
        assert_eq!(n, 2);
        assert!(
            (ma - 0.15).abs() < 1e-12 && (mb - 0.35).abs() < 1e-12,
            "{ma} {mb}"
        );
    }
}
