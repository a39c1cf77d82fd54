//! The robot's CSV pose log beside a video: one row per sample, columns by header name:
//!
//! ```text
//! time_s,left_x,left_y,left_z,left_qx,left_qy,left_qz,left_qw,
//! right_x,right_y,right_z,right_qx,right_qy,right_qz,right_qw,needle_mm,probe_mm,probe_deg,stage
//! ```
//!
//! `time_s` on the robot's clock (s), poses `B_T_L` / `B_T_R` in mm with ROS-order quaternions
//! (the session's `poses.csv` convention), motors in mm and deg (empty: not recorded), `stage`
//! optional: the stage folder from that row on (empty or `-`: between stages).

use std::path::Path;

use super::error::ImportError;
use super::recording::{check_stage_name, spans_from_marks, MotorSample, PoseSample, Recording};

const LEFT: [&str; 7] = [
    "left_x", "left_y", "left_z", "left_qx", "left_qy", "left_qz", "left_qw",
];
const RIGHT: [&str; 7] = [
    "right_x", "right_y", "right_z", "right_qx", "right_qy", "right_qz", "right_qw",
];

/// Reads a pose log into a recording (no frames yet); stage spans from its `stage` column.
pub fn read_pose_log(path: &Path) -> Result<Recording, ImportError> {
    let bytes = std::fs::read(path).map_err(|e| ImportError::io(path, "read", e))?;
    let table = crate::session::read_csv(&bytes, path)?;
    table.require("time_s", "by a pose log")?;
    for c in [LEFT[0], RIGHT[0]] {
        table.require(c, "by a pose log (both flanges' poses)")?;
    }
    let mut rec = Recording::default();
    let mut marks: Vec<(f64, String)> = Vec::new();
    for row in table.rows() {
        let t = row.f64("time_s")?.ok_or_else(|| row.missing("time_s"))?;
        if let Some(p) = row.pose("left", &LEFT)? {
            rec.left.push(PoseSample { t_s: t, pose: p });
        }
        if let Some(p) = row.pose("right", &RIGHT)? {
            rec.right.push(PoseSample { t_s: t, pose: p });
        }
        let m = MotorSample {
            t_s: t,
            needle_mm: row.f64("needle_mm")?,
            probe_mm: row.f64("probe_mm")?,
            probe_deg: row.f64("probe_deg")?,
        };
        if m.values().iter().any(Option::is_some) {
            rec.motors.push(m);
        }
        if table.has("stage") {
            let name = row.text("stage").unwrap_or("").to_string();
            if !(name.is_empty() || name == "-") {
                check_stage_name(&name).map_err(|e| row.bad_field("stage", e))?;
            }
            if marks.last().is_none_or(|(_, last)| *last != name) {
                marks.push((t, name));
            }
        }
    }
    rec.stages = spans_from_marks(marks);
    rec.sort();
    Ok(rec)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_log_reads_and_bad_rows_name_their_line() {
        let dir = tempfile::tempdir().expect("tempdir");
        let p = dir.path().join("log.csv");
        let good = "time_s,left_x,left_y,left_z,left_qx,left_qy,left_qz,left_qw,right_x,right_y,right_z,right_qx,right_qy,right_qz,right_qw,needle_mm,stage\n\
                    0.0,1,2,3,0,0,0,1,4,5,6,0,0,0,1,0.5,pivot\n\
                    0.1,1,2,3,0,0,0,1,4,5,6,0,0,0,1,0.5,pivot\n\
                    0.2,1,2,3,0,0,0,1,4,5,6,0,0,0,1,0.5,probe-init\n";
        std::fs::write(&p, good).expect("write");
        let rec = read_pose_log(&p).expect("read");
        assert_eq!((rec.left.len(), rec.right.len(), rec.motors.len()), (3, 3, 3));
        assert_eq!(rec.stages.len(), 2);
        assert_eq!(rec.stage_at(0.15), Some("pivot"));
        assert_eq!(rec.stage_at(0.25), Some("probe-init"));
        std::fs::write(&p, good.replace("probe-init", "calib")).expect("write");
        let e = read_pose_log(&p).expect_err("bad stage").to_string();
        assert!(e.contains("log.csv:4") && e.contains("stage"), "{e}");
    }
}
