//! Shared by the import round-trip tests: a small simulated session, and the checks that an
//! imported session is the original one (poses, motors, pixels) and calibrates the same.

use std::path::{Path, PathBuf};

use truscal_pipeline::detection::NoProgress;
use truscal_pipeline::run::{run_calibration, RunOptions, TrackSource};
use truscal_pipeline::session::{load_frame, load_session};
use truscal_sim::{SimOptions, StageOptions, Sweep};

/// A simulated session with `n` probe-init states per plane and short sweeps (the default
/// geometry and images).
pub fn simulate(dir: &Path, n: usize) -> PathBuf {
    let session = dir.join("session");
    let sweep = |start: f64, end: f64, step: f64| Sweep { start, end, step };
    let opts = SimOptions {
        seed: 11,
        stages: StageOptions {
            pivot_poses: 12,
            probe_init_s: n,
            probe_init_t: n,
            needle_sweep_mm: sweep(0.0, 25.0, 5.0),
            probe_sweep_mm: sweep(0.0, 25.0, 5.0),
            rotation_sweep_deg: sweep(-15.0, 15.0, 3.0),
            combined_states: 4,
            ..StageOptions::default()
        },
        ..SimOptions::default()
    };
    truscal_sim::simulate_session(&opts, &session).expect("simulate");
    session
}

/// The imported session `b` has the stages, rows, motors (1e-9), poses (1e-6 mm, 1e-9 rad) and
/// pixels (identical) of the original `a`; returns the number of frames compared.
pub fn same_sessions(session: &Path, imported: &Path) -> usize {
    let a = load_session(session).expect("original");
    let b = load_session(imported).expect("imported");
    assert_eq!(a.config, b.config, "session.toml");
    assert_eq!(a.stages.len(), b.stages.len());
    let (mut worst_mm, mut worst_rad, mut frames) = (0.0f64, 0.0f64, 0);
    for (sa, sb) in a.stages.iter().zip(&b.stages) {
        assert_eq!(sa.name, sb.name);
        assert_eq!(sa.rows.len(), sb.rows.len(), "{}", sa.name);
        for (ra, rb) in sa.rows.iter().zip(&sb.rows) {
            assert_eq!(ra.frame, rb.frame, "{}", sa.name);
            let ma = ra.motors.state();
            let mb = rb.motors.state();
            for (x, y) in [
                (ma.needle_mm, mb.needle_mm),
                (ma.probe_mm, mb.probe_mm),
                (ma.probe_deg, mb.probe_deg),
            ] {
                assert!(
                    (x - y).abs() <= 1e-9,
                    "{} frame {}: motor {x} vs {y}",
                    sa.name,
                    ra.frame
                );
            }
            for (pa, pb) in [
                (ra.left.map(|p| p.0), rb.left.map(|p| p.0)),
                (ra.right.map(|p| p.0), rb.right.map(|p| p.0)),
            ] {
                let (pa, pb) = (pa.expect("pose"), pb.expect("pose"));
                worst_mm = worst_mm.max((pa.translation.vector - pb.translation.vector).norm());
                worst_rad = worst_rad.max(pa.rotation.angle_to(&pb.rotation));
            }
            for plane in [truscal_geometry::Plane::S, truscal_geometry::Plane::T] {
                match (ra.image(plane), rb.image(plane)) {
                    (Some(ia), Some(ib)) => {
                        let fa = load_frame(&sa.image_path(ia)).expect("frame");
                        let fb = load_frame(&sb.image_path(ib)).expect("frame");
                        assert_eq!(fa, fb, "{} frame {} {plane}: pixels differ", sa.name, ra.frame);
                        frames += 1;
                    }
                    (None, None) => {}
                    other => panic!("{} frame {} {plane}: {other:?}", sa.name, ra.frame),
                }
            }
        }
    }
    eprintln!("poses within {worst_mm:.2e} mm and {worst_rad:.2e} rad; {frames} frames identical");
    assert!(worst_mm <= 1e-6, "{worst_mm} mm");
    assert!(worst_rad <= 1e-9, "{worst_rad} rad");
    assert!(frames > 20, "{frames} frames");

    frames
}

pub fn calibrate(session: &Path, out: &Path) -> serde_json::Value {
    let opts = RunOptions {
        tracks: TrackSource::Detect,
        calibrate: truscal_pipeline::calibrate::CalibrateOptions {
            accept_poor: true,
            ..Default::default()
        },
        force: true,
        ..RunOptions::default()
    };
    run_calibration(session, out, &opts, &NoProgress).expect("calibrate");
    let text = std::fs::read_to_string(out.join("calibration.json")).expect("calibration.json");
    serde_json::from_str(&text).expect("json")
}

/// Every number under the parameter keys of two calibration.json documents, paired.
fn parameters(a: &serde_json::Value, b: &serde_json::Value) -> Vec<(String, f64, f64)> {
    fn walk(path: String, a: &serde_json::Value, b: &serde_json::Value, out: &mut Vec<(String, f64, f64)>) {
        match (a, b) {
            (serde_json::Value::Number(x), serde_json::Value::Number(y)) => out.push((
                path,
                x.as_f64().unwrap_or(f64::NAN),
                y.as_f64().unwrap_or(f64::NAN),
            )),
            (serde_json::Value::Array(x), serde_json::Value::Array(y)) => {
                assert_eq!(x.len(), y.len(), "{path}");
                for (i, (x, y)) in x.iter().zip(y).enumerate() {
                    walk(format!("{path}[{i}]"), x, y, out);
                }
            }
            (serde_json::Value::Object(x), serde_json::Value::Object(y)) => {
                for (k, v) in x {
                    let w = y.get(k).unwrap_or_else(|| panic!("{path}.{k} missing"));
                    walk(format!("{path}.{k}"), v, w, out);
                }
            }
            _ => {}
        }
    }
    let mut out = Vec::new();
    for key in ["needle", "planes", "probe"] {
        walk(key.to_string(), &a[key], &b[key], &mut out);
    }
    out
}

/// Both sessions calibrate (from detection) to the same parameters within 1e-6.
pub fn same_calibration(a: &Path, b: &Path, tmp: &Path) {
    let ca = calibrate(a, &tmp.join("cal-a"));
    let cb = calibrate(b, &tmp.join("cal-b"));
    let p = parameters(&ca, &cb);
    assert!(p.len() > 40);
    let worst = p.iter().map(|(_, x, y)| (x - y).abs()).fold(0.0, f64::max);
    eprintln!(
        "calibration parameters ({} numbers) agree within {worst:.2e}",
        p.len()
    );
    for (k, x, y) in &p {
        assert!((x - y).abs() <= 1e-6, "{k}: {x} vs {y}");
    }
}
