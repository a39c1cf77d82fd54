//! `truscal bench-robustness` end to end on small sessions: every column of robustness.csv
//! against values computed here from the kept files (labels.csv, tracks.csv, the truth poses,
//! truth.json, calibration.json), not through the pipeline's own evaluation.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

use nalgebra::Point3;
use truscal_geometry::calibration::{Calibration, CalibrationJson};
use truscal_geometry::frames::isometry_from_ros;
use truscal_geometry::kinematics::{base_to_plane, pixel_to_base};
use truscal_geometry::{LeftFlangeToBase, MotorState, Plane, RightFlangeToBase};

type Row = BTreeMap<String, String>;

fn read_csv(path: &Path) -> Vec<Row> {
    let mut r = csv::Reader::from_path(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let header: Vec<String> = r.headers().expect("header").iter().map(String::from).collect();
    r.records()
        .map(|rec| {
            header
                .iter()
                .cloned()
                .zip(rec.expect("record").iter().map(String::from))
                .collect()
        })
        .collect()
}

fn num(row: &Row, key: &str) -> Option<f64> {
    row.get(key).and_then(|v| v.parse().ok())
}

fn bench(out: &Path, args: &[&str]) {
    let status = Command::new(env!("CARGO_BIN_EXE_truscal"))
        .args(["bench-robustness", "--sessions", "2", "-q", "--out"])
        .arg(out)
        .args(args)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .status()
        .expect("run truscal");
    assert!(status.success(), "bench-robustness failed");
}

/// Stages of a session (folders with labels.csv), relative names.
fn stages(session: &Path) -> Vec<String> {
    let mut out = Vec::new();
    for name in [
        "probe-init",
        "needle-translation",
        "probe-translation",
        "probe-rotation",
    ] {
        out.push(name.to_string());
    }
    for e in std::fs::read_dir(session.join("validation")).expect("validation") {
        let name = e.expect("entry").file_name().to_string_lossy().into_owned();
        out.push(format!("validation/{name}"));
    }
    out
}

/// The `q`-quantile by linear interpolation of sorted values.
fn quantile(v: &[f64], q: f64) -> f64 {
    let x = q * (v.len() - 1) as f64;
    let (i, j) = (x.floor() as usize, (x.floor() as usize + 1).min(v.len() - 1));
    v[i] + (v[j] - v[i]) * (x - i as f64)
}

struct Detection {
    visible: usize,
    found: usize,
    errors: Vec<f64>,
    needle_free: usize,
    false_positives: usize,
}

/// One plane's detection figures from labels.csv, tracks.csv and the truth poses' `hard` flags.
fn detection(session: &Path, tracks: &[Row], plane: &str) -> Detection {
    let mut d = Detection {
        visible: 0,
        found: 0,
        errors: Vec::new(),
        needle_free: 0,
        false_positives: 0,
    };
    let uv = |r: &Row| num(r, "u").zip(num(r, "v"));
    for stage in stages(session) {
        let labels = read_csv(&session.join(&stage).join("labels.csv"));
        let truth = read_csv(&session.join("truth").join(&stage).join("poses.csv"));
        for l in labels.iter().filter(|l| l["plane"] == plane) {
            let det = tracks
                .iter()
                .find(|t| t["stage"] == stage && t["image"] == l["image"])
                .and_then(uv);
            let free = truth.iter().any(|t| {
                (t["s_image"] == l["image"] || t["t_image"] == l["image"]) && t["hard"].contains("no-needle")
            });
            if free {
                d.needle_free += 1;
                d.false_positives += det.is_some() as usize;
            }
            if let Some((lu, lv)) = uv(l) {
                d.visible += 1;
                if let Some((u, v)) = det {
                    d.found += 1;
                    d.errors.push((u - lu).hypot(v - lv));
                }
            }
        }
    }
    d.errors.sort_by(f64::total_cmp);
    d
}

fn load_cal(path: &Path) -> Calibration {
    let text = std::fs::read_to_string(path).expect("calibration json");
    let j: CalibrationJson = serde_json::from_str(&text).expect("calibration/1");
    Calibration::from_json(&j).expect("calibration")
}

fn pose(r: &Row, side: &str) -> nalgebra::Isometry3<f64> {
    let g = |k: &str| num(r, &format!("{side}_{k}")).expect("pose field");
    isometry_from_ros([g("x"), g("y"), g("z")], [g("qx"), g("qy"), g("qz"), g("qw")]).expect("pose")
}

/// The noise floor: the truth with the labels on the recorded validation poses (frames whose
/// kinematic tip lies over 3 mm off the plane show an axis crossing and are left out).
fn floor_mae(session: &Path, truth: &Calibration) -> f64 {
    let mut errs = Vec::new();
    for stage in stages(session)
        .into_iter()
        .filter(|s| s.starts_with("validation/"))
    {
        let labels = read_csv(&session.join(&stage).join("labels.csv"));
        for r in read_csv(&session.join(&stage).join("poses.csv")) {
            let m = MotorState {
                needle_mm: num(&r, "needle_mm").expect("d_n"),
                probe_mm: num(&r, "probe_mm").expect("d_p"),
                probe_deg: num(&r, "probe_deg").expect("theta"),
            };
            let (right, left) = (
                RightFlangeToBase(pose(&r, "right")),
                LeftFlangeToBase(pose(&r, "left")),
            );
            for (key, plane) in [("s_image", Plane::S), ("t_image", Plane::T)] {
                let Some(l) = labels.iter().find(|l| !r[key].is_empty() && l["image"] == r[key]) else {
                    continue;
                };
                let (Some(u), Some(v)) = (num(l, "u"), num(l, "v")) else {
                    continue;
                };
                let pc = truth.planes[&plane];
                let kin = truth.needle.tip_in_base(&right, m.needle_mm);
                if base_to_plane(&left, &truth.probe, &pc.image_to_flange, &m, &kin)
                    .z
                    .abs()
                    > 3.0
                {
                    continue;
                }
                let seen = pixel_to_base(&left, &truth.probe, &pc.image_to_flange, &pc.spacing, &m, u, v);
                errs.push((kin - seen).norm());
            }
        }
    }
    errs.iter().sum::<f64>() / errs.len() as f64
}

/// Largest distance between the estimated and true positions of the region's corners and centre.
fn fov_max(est: &Calibration, truth: &Calibration, plane: Plane, u: (f64, f64), v: (f64, f64)) -> f64 {
    let (e, t) = (est.planes[&plane], truth.planes[&plane]);
    let pts = [
        (u.0, v.0),
        (u.1, v.0),
        (u.0, v.1),
        (u.1, v.1),
        (0.5 * (u.0 + u.1), 0.5 * (v.0 + v.1)),
    ];
    pts.iter()
        .map(|&(a, b)| {
            let p: Point3<f64> = e.image_to_flange.0 * e.spacing.pixel_to_plane_mm(a, b);
            let q: Point3<f64> = t.image_to_flange.0 * t.spacing.pixel_to_plane_mm(a, b);
            (p - q).norm()
        })
        .fold(0.0, f64::max)
}

fn close(what: &str, table: Option<f64>, mine: f64, tol: f64) {
    let t = table.unwrap_or_else(|| panic!("{what}: no value in the table"));
    assert!((t - mine).abs() <= tol, "{what}: table {t}, computed {mine}");
}

/// Checks every row of a benchmark folder; returns the number of calibrated sessions.
fn check(out: &Path, seeds: [u64; 2]) -> usize {
    let rows = read_csv(&out.join("robustness.csv"));
    assert_eq!(rows.len(), 2);
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("robustness.json")).expect("json"))
            .expect("json");
    assert_eq!(json["sessions"].as_array().map(Vec::len), Some(2));
    let mut calibrated = 0;
    for (i, (row, seed)) in rows.iter().zip(seeds).enumerate() {
        assert_eq!(row["seed"], seed.to_string());
        let session = out.join("sessions").join(format!("seed-{seed}"));
        let cal_dir = out.join("calibrations").join(format!("seed-{seed}"));
        let tracks = read_csv(&cal_dir.join("tracks.csv"));
        for plane in ["S", "T"] {
            let p = plane.to_lowercase();
            let d = detection(&session, &tracks, plane);
            assert!(d.visible > 0);
            assert_eq!(row[&format!("{p}_visible")], d.visible.to_string());
            assert_eq!(row[&format!("{p}_found")], d.found.to_string());
            close(
                &format!("{plane} found rate"),
                num(row, &format!("{p}_found_rate")),
                d.found as f64 / d.visible as f64,
                1e-4,
            );
            if !d.errors.is_empty() {
                close(
                    &format!("{plane} median"),
                    num(row, &format!("{p}_median_px")),
                    quantile(&d.errors, 0.5),
                    1e-3,
                );
                close(
                    &format!("{plane} p95"),
                    num(row, &format!("{p}_p95_px")),
                    quantile(&d.errors, 0.95),
                    1e-3,
                );
            }
            assert_eq!(row[&format!("{p}_needle_free")], d.needle_free.to_string());
            assert_eq!(
                row[&format!("{p}_false_positives")],
                d.false_positives.to_string()
            );
        }
        let truth = load_cal(&session.join("truth.json"));
        let floor = floor_mae(&session, &truth);
        close("noise floor", num(row, "floor_mae_mm"), floor, 1e-4);
        let total: f64 = ["simulate_s", "detect_s", "calibrate_s"]
            .iter()
            .filter_map(|k| num(row, k))
            .sum();
        assert!(num(row, "total_s").expect("time") >= total - 0.05);
        if row["calibrated"] == "true" {
            calibrated += 1;
            assert!(row["why"].is_empty());
            let est = load_cal(&cal_dir.join("calibration.json"));
            let cj: serde_json::Value = serde_json::from_str(
                &std::fs::read_to_string(cal_dir.join("calibration.json")).expect("calibration.json"),
            )
            .expect("json");
            let mae = cj["system_error"]["mae_mm"].as_f64().expect("system error");
            close("system MAE", num(row, "system_mae_mm"), mae, 1e-4);
            close("MAE over floor", num(row, "mae_over_floor"), mae / floor, 2e-3);
            let n55 = (est.needle.tip_in_flange(55.0) - truth.needle.tip_in_flange(55.0)).norm();
            close("needle at 55 mm", num(row, "needle_at_55_mm"), n55, 1e-4);
            // the imaged S region: the rendered image inside its screen frame, if any
            let a = &json["sessions"][i]["appearance"];
            let (ou, ov) = match a["s_screen"].as_object() {
                Some(sc) => (
                    sc["offset_px"][0].as_f64().expect("u"),
                    sc["offset_px"][1].as_f64().expect("v"),
                ),
                None => (0.0, 0.0),
            };
            let s_fov = fov_max(&est, &truth, Plane::S, (ou, ou + 799.0), (ov, ov + 599.0));
            close("S fov", num(row, "s_fov_max_mm"), s_fov, 1e-4);
            close(
                "T fov",
                num(row, "t_fov_max_mm"),
                fov_max(&est, &truth, Plane::T, (0.0, 639.0), (0.0, 479.0)),
                1e-4,
            );
        } else {
            assert!(
                !row["why"].is_empty(),
                "seed {seed}: not calibrated and no reason"
            );
            assert!(num(row, "system_mae_mm").is_none());
        }
    }
    calibrated
}

/// Random appearance (the default): detection figures and the floor whether or not the
/// calibration holds.
#[test]
fn random_sessions_columns_match_the_kept_files() {
    let dir = tempfile::tempdir().expect("tempdir");
    bench(
        dir.path(),
        &["--seed", "9001", "--hard", "0.2", "--stage-scale", "0.25"],
    );
    check(dir.path(), [9001, 9002]);
}

/// Clean appearance: the sessions calibrate, and the calibration columns match too.
#[test]
fn clean_sessions_calibrate_and_their_columns_match() {
    let dir = tempfile::tempdir().expect("tempdir");
    // (small stages: 12 probe-init frames per plane, enough with a tenth of them hard)
    let args = [
        "--seed",
        "31",
        "--hard",
        "0.1",
        "--stage-scale",
        "0.4",
        "--appearance",
        "clean",
    ];
    bench(dir.path(), &args);
    assert_eq!(
        check(dir.path(), [31, 32]),
        2,
        "clean small sessions should calibrate"
    );
}
