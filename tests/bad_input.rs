//! Bad input through the CLI: each corruption of a simulated session gives exit code != 0,
//! a message naming the file (and line or key), and no calibration.json.

mod reliability_common;

use std::path::{Path, PathBuf};
use std::process::Command;

use reliability_common::corrupt_pivot;

use truscal_sim::SimOptions;

fn session(dir: &Path) -> PathBuf {
    let s = dir.join("session");
    let opts = SimOptions {
        seed: 21,
        write_images: false,
        ..SimOptions::default()
    };
    truscal_sim::simulate_session(&opts, &s).expect("simulate");
    s
}

/// Runs `truscal calibrate --labels` and returns (success, stderr, calibration.json written).
fn calibrate(session: &Path, out: &Path) -> (bool, String, bool) {
    let o = Command::new(env!("CARGO_BIN_EXE_truscal"))
        .arg("calibrate")
        .arg(session)
        .arg("--labels")
        .arg("--out")
        .arg(out)
        .output()
        .expect("run truscal");
    (
        o.status.success(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
        out.join("calibration.json").exists(),
    )
}

/// Replaces field `col` of data line `line` (1-based, header = 1) of a CSV file.
fn set_field(path: &Path, line: usize, col: &str, value: &str) {
    let text = std::fs::read_to_string(path).expect("read");
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    let header: Vec<&str> = lines[0].split(',').collect();
    let idx = header.iter().position(|h| *h == col).expect("column");
    let mut fields: Vec<String> = lines[line - 1].split(',').map(String::from).collect();
    fields[idx] = value.to_string();
    lines[line - 1] = fields.join(",");
    std::fs::write(path, lines.join("\n") + "\n").expect("write");
}

fn drop_column(path: &Path, col: &str) {
    let text = std::fs::read_to_string(path).expect("read");
    let header: Vec<&str> = text.lines().next().expect("header").split(',').collect();
    let idx = header.iter().position(|h| *h == col).expect("column");
    let out: Vec<String> = text
        .lines()
        .map(|l| {
            let f: Vec<&str> = l
                .split(',')
                .enumerate()
                .filter(|(i, _)| *i != idx)
                .map(|(_, v)| v)
                .collect();
            f.join(",")
        })
        .collect();
    std::fs::write(path, out.join("\n") + "\n").expect("write");
}

#[test]
fn corrupt_sessions_fail_naming_file_and_line() {
    type Corrupt = fn(&Path);
    let cases: Vec<(&str, Corrupt, &[&str])> = vec![
        (
            "missing session.toml",
            |s| std::fs::remove_file(s.join("session.toml")).expect("rm"),
            &["session.toml"],
        ),
        (
            "malformed session.toml",
            |s| std::fs::write(s.join("session.toml"), "format = \"session/1\"\n[planes.S\n").expect("write"),
            &["session.toml", ":2"],
        ),
        (
            "spacing <= 0",
            |s| {
                let t = std::fs::read_to_string(s.join("session.toml")).expect("read");
                let t = t.replacen("spacing_mm = [", "spacing_mm = [-", 1);
                std::fs::write(s.join("session.toml"), t).expect("write");
            },
            &["session.toml", "spacing"],
        ),
        (
            "missing column",
            |s| drop_column(&s.join("pivot/poses.csv"), "right_qw"),
            &["pivot/poses.csv", "right_qw"],
        ),
        (
            "NaN",
            |s| set_field(&s.join("pivot/poses.csv"), 4, "right_x", "NaN"),
            &["pivot/poses.csv:4", "right_x"],
        ),
        (
            "text",
            |s| set_field(&s.join("pivot/poses.csv"), 5, "right_y", "abc"),
            &["pivot/poses.csv:5", "right_y"],
        ),
        (
            "zero quaternion",
            |s| {
                let p = s.join("probe-init/poses.csv");
                for c in ["left_qx", "left_qy", "left_qz", "left_qw"] {
                    set_field(&p, 3, c, "0");
                }
            },
            &["probe-init/poses.csv:3", "quaternion"],
        ),
        (
            "duplicate frame id",
            |s| set_field(&s.join("needle-translation/poses.csv"), 3, "frame", "0"),
            &["needle-translation/poses.csv:3", "frame"],
        ),
    ];
    for (name, corrupt, expect) in cases {
        let tmp = tempfile::tempdir().expect("tempdir");
        let s = session(tmp.path());
        corrupt(&s);
        let (ok, stderr, wrote) = calibrate(&s, &tmp.path().join("out"));
        assert!(!ok, "{name}: calibrate succeeded");
        assert!(!wrote, "{name}: calibration.json was written");
        assert!(!stderr.contains("panicked"), "{name}: panic: {stderr}");
        for e in expect {
            assert!(stderr.contains(e), "{name}: message lacks {e:?}: {stderr}");
        }
    }
}

#[test]
fn too_few_pivot_poses_is_a_clear_error() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let s = session(tmp.path());
    let p = s.join("pivot/poses.csv");
    let text = std::fs::read_to_string(&p).expect("read");
    let keep: Vec<&str> = text.lines().take(4).collect(); // header + 3 poses
    std::fs::write(&p, keep.join("\n") + "\n").expect("write");
    let (ok, stderr, wrote) = calibrate(&s, &tmp.path().join("out"));
    assert!(!ok && !wrote);
    assert!(
        stderr.contains("pivot") && stderr.contains("at least 4"),
        "{stderr}"
    );
}

/// A pivot whose poses were corrupted by a few millimetres everywhere exceeds the 1 mm pivot RMS
/// limit: refused, naming the stage; with --accept-poor it is written with a warning.
#[test]
fn poor_pivot_is_refused_unless_accepted() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let s = session(tmp.path());
    // +-3 mm alternating: an RMS of ~3 mm, no single outlier to reject.
    corrupt_pivot(&s);
    let (ok, stderr, wrote) = calibrate(&s, &tmp.path().join("out"));
    assert!(!ok && !wrote, "poor pivot accepted: {stderr}");
    assert!(
        stderr.contains("stage pivot") && stderr.contains("exceeds the limit"),
        "{stderr}"
    );
    let o = Command::new(env!("CARGO_BIN_EXE_truscal"))
        .args(["calibrate", "--labels", "--accept-poor", "--out"])
        .arg(tmp.path().join("out2"))
        .arg(&s)
        .output()
        .expect("run");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stderr).contains("(accepted)"));
    assert!(tmp.path().join("out2/calibration.json").is_file());
}
