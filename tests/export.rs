//! `truscal export` read back by the other side's readers (`tests/export/read_back.py`:
//! SimpleITK for the Slicer `.tfm` files, the launch XML and PLUS XML parsed as tf2_ros and PLUS
//! read them): every transform the same 4x4 (mm) as calibration.json's within 1e-9.

use std::path::Path;
use std::process::Command;

use truscal_pipeline::detection::NoProgress;
use truscal_pipeline::export::{export, ExportFormat};
use truscal_pipeline::run::{run_calibration, RunOptions, TrackSource};
use truscal_sim::SimOptions;

type M = [[f64; 4]; 4];

fn matrix(v: &serde_json::Value) -> M {
    let mut m = [[0.0; 4]; 4];
    for (i, row) in m.iter_mut().enumerate() {
        for (j, x) in row.iter_mut().enumerate() {
            *x = v[i][j].as_f64().expect("number");
        }
    }
    m
}

fn max_diff(a: &M, b: &M) -> f64 {
    a.iter()
        .flatten()
        .zip(b.iter().flatten())
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

fn translation(t: [f64; 3]) -> M {
    [
        [1.0, 0.0, 0.0, t[0]],
        [0.0, 1.0, 0.0, t[1]],
        [0.0, 0.0, 1.0, t[2]],
        [0.0, 0.0, 0.0, 1.0],
    ]
}

#[test]
fn exports_read_back_as_the_same_transforms() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let session = tmp.path().join("session");
    let sim = SimOptions {
        seed: 5,
        write_images: false,
        ..SimOptions::default()
    };
    truscal_sim::simulate_session(&sim, &session).expect("simulate");
    let cal_dir = tmp.path().join("cal");
    let opts = RunOptions {
        tracks: TrackSource::Labels,
        ..RunOptions::default()
    };
    run_calibration(&session, &cal_dir, &opts, &NoProgress).expect("calibrate");
    let cal_path = cal_dir.join("calibration.json");
    let cal: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&cal_path).expect("read")).expect("json");

    let map = tmp.path().join("map.toml");
    std::fs::write(
        &map,
        "[left]\nframe_id = \"probe_flange\"\n[planes.T]\nframe_id = \"trus_t\"\n",
    )
    .expect("map");
    let launch = tmp.path().join("calibration.launch.xml");
    let slicer = tmp.path().join("slicer");
    let plus = tmp.path().join("PlusCoordinates.xml");
    let json = tmp.path().join("copy.json");
    export(&cal_path, ExportFormat::Ros2, &launch, Some(&map)).expect("ros2");
    export(&cal_path, ExportFormat::Slicer, &slicer, None).expect("slicer");
    export(&cal_path, ExportFormat::Plus, &plus, None).expect("plus");
    export(&cal_path, ExportFormat::Json, &json, None).expect("json");
    let copy: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).expect("read")).expect("json");
    assert_eq!(copy, cal);

    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/export/read_back.py");
    let out = Command::new("python3")
        .arg(&script)
        .arg(&launch)
        .arg(&slicer)
        .arg(&plus)
        .output()
        .expect("run python3 (needs: pip install simpleitk)");
    assert!(
        out.status.success(),
        "read_back.py failed (needs: pip install simpleitk): {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let back: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json from read_back.py");

    let tip = translation(serde_json::from_value::<[f64; 3]>(cal["needle"]["tip_mm"].clone()).expect("tip"));
    let mut worst = 0.0f64;
    let mut check = |what: &str, got: &serde_json::Value, want: &M| {
        let d = max_diff(&matrix(got), want);
        assert!(d <= 1e-9, "{what}: differs by {d:e}");
        worst = worst.max(d);
    };
    for (plane, child) in [("S", "trus_sagittal"), ("T", "trus_t")] {
        let want = matrix(&cal["planes"][plane]["image_to_flange"]);
        check(
            &format!("ros2 {plane}"),
            &back["ros2"][format!("probe_flange->{child}")],
            &want,
        );
        check(
            &format!("slicer {plane}"),
            &back["slicer"][format!("ImageToFlange_{plane}")],
            &want,
        );
        // PLUS: pixels to mm, ImageToProbe = L_T_img * diag(sx, sy, 1, 1)
        let s = &cal["planes"][plane]["spacing_mm"];
        let (sx, sy) = (s[0].as_f64().expect("sx"), s[1].as_f64().expect("sy"));
        let mut px = want;
        for row in px.iter_mut().take(3) {
            row[0] *= sx;
            row[1] *= sy;
        }
        let p = &back["plus"][format!("Image{plane}ToProbe")];
        check(&format!("plus {plane}"), &p["matrix"], &px);
        let rms = cal["stages"][format!("probe-init/{plane}")]["rms_mm"]
            .as_f64()
            .expect("rms");
        assert!((p["error"].as_f64().expect("error") - rms).abs() <= 1e-12);
    }
    check("ros2 tip", &back["ros2"]["right_flange->needle_tip"], &tip);
    check("slicer tip", &back["slicer"]["NeedleTipToFlange"], &tip);
    check("plus tip", &back["plus"]["NeedleTipToNeedle"]["matrix"], &tip);
    eprintln!("ros2, slicer (SimpleITK), plus: every 4x4 within {worst:.1e} of calibration.json");
}

/// A file that is not a calibration names itself and the line.
#[test]
fn a_bad_calibration_file_is_named() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let p = tmp.path().join("calibration.json");
    std::fs::write(&p, "{\n  \"format\": \"calibration/1\",\n  \"needle\": 3\n}\n").expect("write");
    let e = export(&p, ExportFormat::Ros2, &tmp.path().join("x.xml"), None).expect_err("bad");
    let m = e.to_string();
    assert!(
        m.contains("calibration.json:3") && m.contains("not a calibration/1 document"),
        "{m}"
    );
}
