//! `truscal import plus` on PLUS's real USTC probe-rotation sequence (fixtures/plus, BSD-3): a
//! session whose rows are the sequence's tracked frames, poses and motor values as the file
//! states them, frames in MF orientation as PLUS reads them.

use std::path::{Path, PathBuf};
use std::process::Command;

use truscal_pipeline::mha::read_sequence;
use truscal_pipeline::session::{load_frame, load_session};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures/plus")
        .join(name)
}

#[test]
fn a_tracked_plus_sequence_becomes_a_session() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let seq_path = fixture("USTC_FrameGrabber_ProbeRotationData.igs.mha");
    let map = tmp.path().join("map.toml");
    std::fs::write(
        &map,
        "[stages]\nall = \"probe-rotation\"\n\n[plus]\nplane = \"T\"\n\n[planes.T]\nspacing_mm = [0.2, 0.2]\n",
    )
    .expect("map");
    let out = tmp.path().join("session");
    let run = Command::new(env!("CARGO_BIN_EXE_truscal"))
        .args(["import", "plus"])
        .arg(&seq_path)
        .arg("--map")
        .arg(&map)
        .arg("--out")
        .arg(&out)
        .output()
        .expect("run truscal");
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(stdout.contains("probe-rotation: 200 states"), "{stdout}");

    let seq = read_sequence(&seq_path).expect("sequence");
    let session = load_session(&out).expect("session");
    let stage = session.stage("probe-rotation").expect("stage");
    assert_eq!(stage.rows.len(), seq.frames.len());
    assert_eq!(
        session
            .config
            .spacing(truscal_geometry::Plane::T)
            .map(|s| s.sx_mm),
        Some(0.2)
    );
    let mut worst_mm = 0.0f64;
    for (i, row) in stage.rows.iter().enumerate() {
        let deg = seq.number(i, "ProbeRotation").expect("field").expect("rotation");
        let mm = seq.number(i, "ProbePosition").expect("field").expect("position");
        assert!(
            (row.motors.probe_deg.expect("deg") - deg).abs() < 1e-12,
            "frame {i}"
        );
        assert!((row.motors.probe_mm.expect("mm") - mm).abs() < 1e-12, "frame {i}");
        let m = seq
            .transform(i, "ProbeToReference")
            .expect("field")
            .expect("transform");
        let p = row.left.expect("pose").0 * nalgebra::Point3::origin();
        worst_mm = worst_mm.max((p - nalgebra::Point3::new(m[3], m[7], m[11])).norm());
        if i % 40 == 0 {
            let f = load_frame(&stage.image_path(row.t_image.as_deref().expect("T frame"))).expect("frame");
            assert_eq!(&f, &seq.frames[i], "frame {i}: pixels differ from the MF frame");
        }
    }
    assert!(worst_mm < 1e-9, "{worst_mm} mm");
    let report = std::fs::read_to_string(out.join("import.json")).expect("import.json");
    assert!(report.contains("\"kind\": \"plus\""));
}

/// Without a stage, the sequence cannot be placed: the message says what to add.
#[test]
fn a_plus_sequence_needs_its_stage() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let e = truscal_pipeline::import::plus::import_plus(
        &fixture("USTC_FrameGrabber_ProbeRotationData.igs.mha"),
        &truscal_pipeline::import::ImportOptions {
            map: None,
            out: tmp.path().join("s"),
            force: false,
        },
    )
    .expect_err("no stage");
    assert!(e.to_string().contains("[stages] all"), "{e}");
}
