//! Written sessions follow the spec, labels follow from the truth, rendering is deterministic.

use std::collections::{BTreeMap, HashSet};
use std::path::Path;

use nalgebra::{Point3, Vector3};
use truscal_geometry::calibration::{Calibration, CalibrationJson};
use truscal_geometry::frames::isometry_from_ros;
use truscal_geometry::kinematics::base_to_plane;
use truscal_geometry::{LeftFlangeToBase, MotorState, Plane};
use truscal_sim::write::POSE_COLUMNS;
mod common;

use common::small_options;
use truscal_sim::{simulate_session, AppearanceMode, SimOptions};

type Row = BTreeMap<String, String>;

fn read_csv(path: &Path) -> (Vec<String>, Vec<Row>) {
    let mut r = csv::Reader::from_path(path).expect("open csv");
    let header: Vec<String> = r.headers().expect("header").iter().map(String::from).collect();
    let rows = r
        .records()
        .map(|rec| {
            let rec = rec.expect("record");
            header.iter().cloned().zip(rec.iter().map(String::from)).collect()
        })
        .collect();
    (header, rows)
}

fn num(row: &Row, key: &str) -> f64 {
    row[key]
        .parse()
        .unwrap_or_else(|_| panic!("{key} = {:?} is not a number", row[key]))
}

fn pose(row: &Row, side: &str) -> nalgebra::Isometry3<f64> {
    let g = |k: &str| num(row, &format!("{side}_{k}"));
    isometry_from_ros([g("x"), g("y"), g("z")], [g("qx"), g("qy"), g("qz"), g("qw")]).expect("pose")
}

fn motors(row: &Row) -> MotorState {
    MotorState {
        needle_mm: num(row, "needle_mm"),
        probe_mm: num(row, "probe_mm"),
        probe_deg: num(row, "probe_deg"),
    }
}

const STAGES: [&str; 9] = [
    "pivot",
    "probe-init",
    "needle-translation",
    "probe-translation",
    "probe-rotation",
    "validation/needle-translation",
    "validation/probe-translation",
    "validation/probe-rotation",
    "validation/combined",
];

#[test]
fn written_session_follows_the_spec() {
    let dir = tempfile::tempdir().expect("tempdir");
    let opts = SimOptions {
        t_frames_in_translation: true,
        ..small_options(5)
    };
    let report = simulate_session(&opts, dir.path()).expect("simulate");
    assert_eq!(report.stages.len(), STAGES.len());
    assert_eq!(report.images_written, report.frames());

    let toml_text = std::fs::read_to_string(dir.path().join("session.toml")).expect("session.toml");
    let doc: toml::Table = toml::from_str(&toml_text).expect("toml");
    assert_eq!(doc["format"].as_str(), Some("session/1"));
    let planes = doc["planes"].as_table().expect("planes");
    let s_sp: Vec<f64> = planes["S"]["spacing_mm"]
        .as_array()
        .expect("S spacing")
        .iter()
        .map(|v| v.as_float().expect("float"))
        .collect();
    assert_eq!(s_sp, vec![0.10, 0.10]);
    let apex: Vec<f64> = planes["T"]["apex_px"]
        .as_array()
        .expect("apex")
        .iter()
        .map(|v| v.as_float().expect("float"))
        .collect();
    assert_eq!(apex, vec![320.0, -80.0]);
    assert_eq!(doc["needle"]["diameter_mm"].as_float(), Some(1.27));

    let truth: CalibrationJson =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("truth.json")).expect("truth"))
            .expect("json");
    assert_eq!(truth.format, "calibration/1");
    Calibration::from_json(&truth).expect("valid truth");
    assert!(truth.extra.contains_key("pivot_point_mm"));

    for stage in STAGES {
        let sdir = dir.path().join(stage);
        let (header, rows) = read_csv(&sdir.join("poses.csv"));
        assert_eq!(header, POSE_COLUMNS.to_vec(), "{stage} header");
        assert!(!rows.is_empty(), "{stage} has rows");
        let frames: HashSet<u32> = rows
            .iter()
            .map(|r| r["frame"].parse().expect("frame id"))
            .collect();
        assert_eq!(frames.len(), rows.len(), "{stage}: frame ids unique");
        let mut images = HashSet::new();
        for r in &rows {
            for key in ["time_s", "needle_mm", "probe_mm", "probe_deg"] {
                assert!(num(r, key).is_finite());
            }
            pose(r, "right");
            pose(r, "left");
            for (key, plane) in [("s_image", "S"), ("t_image", "T")] {
                let p = &r[key];
                if p.is_empty() {
                    continue;
                }
                assert!(p.starts_with(&format!("{plane}/")) && p.ends_with(".png"), "{p}");
                let img = image::open(sdir.join(p)).expect("frame decodes");
                assert_eq!(img.color(), image::ColorType::L8, "8-bit gray");
                let (w, h) = if plane == "S" { (800, 600) } else { (640, 480) };
                assert_eq!((img.width(), img.height()), (w, h));
                images.insert(p.clone());
            }
        }
        if stage == "pivot" {
            assert!(images.is_empty());
            assert!(!sdir.join("labels.csv").exists());
            continue;
        }
        let (lh, labels) = read_csv(&sdir.join("labels.csv"));
        assert_eq!(lh, vec!["image", "plane", "u", "v"]);
        let labelled: HashSet<String> = labels.iter().map(|l| l["image"].clone()).collect();
        assert_eq!(labelled, images, "{stage}: one label row per frame");
        for l in &labels {
            assert!(l["plane"] == "S" || l["plane"] == "T");
            assert!(l["image"].starts_with(&l["plane"]));
            assert_eq!(l["u"].is_empty(), l["v"].is_empty());
        }
    }
    // The option adds T frames to probe-translation.
    let pt = report
        .stages
        .iter()
        .find(|s| s.name == "probe-translation")
        .expect("stage");
    assert_eq!(pt.t_frames, pt.states);
    assert_eq!(pt.s_frames, pt.states);
}

/// Recomputes every label from truth.json and the noise-free poses with the geometry crate.
#[test]
fn labels_are_reproduced_by_projecting_the_truth() {
    let dir = tempfile::tempdir().expect("tempdir");
    // a random appearance whose S frames sit in a screen frame: labels and truth of the frame
    let framed = (1..200)
        .find(|s| {
            truscal_sim::Appearance::draw(&SimOptions {
                seed: *s,
                appearance: AppearanceMode::Random,
                ..SimOptions::default()
            })
            .s_screen
            .is_some()
        })
        .expect("a framed seed");
    for (seed, t_frames, appearance) in [
        (11, false, AppearanceMode::Clean),
        (11, true, AppearanceMode::Clean),
        (framed, true, AppearanceMode::Random),
    ] {
        let opts = SimOptions {
            seed,
            write_images: false,
            t_frames_in_translation: t_frames,
            appearance,
            ..SimOptions::default()
        };
        simulate_session(&opts, dir.path()).expect("simulate");
        let truth: CalibrationJson =
            serde_json::from_str(&std::fs::read_to_string(dir.path().join("truth.json")).expect("truth"))
                .expect("json");
        let cal = Calibration::from_json(&truth).expect("truth");
        let pivot = truth.extra["pivot_point_mm"].as_array().expect("pivot").clone();
        let pivot = Point3::new(
            pivot[0].as_f64().expect("x"),
            pivot[1].as_f64().expect("y"),
            pivot[2].as_f64().expect("z"),
        );
        let (_, pivot_rows) = read_csv(&dir.path().join("truth/pivot/poses.csv"));
        for r in &pivot_rows {
            let tip = pose(r, "right") * cal.needle.tip_mm;
            assert!(
                (tip - pivot).norm() < 1e-9,
                "pivot tip off by {}",
                (tip - pivot).norm()
            );
        }
        let mut checked = 0;
        for stage in &STAGES[1..] {
            let (_, rows) = read_csv(&dir.path().join("truth").join(stage).join("poses.csv"));
            let (_, rec_rows) = read_csv(&dir.path().join(stage).join("poses.csv"));
            let (_, labels) = read_csv(&dir.path().join(stage).join("labels.csv"));
            let by_image: BTreeMap<String, &Row> = labels.iter().map(|l| (l["image"].clone(), l)).collect();
            let mut elevations = Vec::new();
            for (r, rec) in rows.iter().zip(&rec_rows) {
                // Recorded poses are the truth plus small noise.
                let dt = (pose(r, "right").translation.vector - pose(rec, "right").translation.vector).norm();
                assert!(dt > 0.0 && dt < 0.4, "{stage}: recorded pose noise {dt} mm");
                let m = motors(r);
                let right = pose(r, "right");
                let left = LeftFlangeToBase(pose(r, "left"));
                let tip_b = right * cal.needle.tip_in_flange(m.needle_mm);
                let dir_b = right.rotation * cal.needle.direction.into_inner();
                for (key, plane) in [("s_image", Plane::S), ("t_image", Plane::T)] {
                    if r[key].is_empty() {
                        continue;
                    }
                    let pc = cal.planes[&plane];
                    let p = base_to_plane(&left, &cal.probe, &pc.image_to_flange, &m, &tip_b);
                    let img = cal
                        .probe
                        .image_to_flange(&pc.image_to_flange, m.probe_mm, m.probe_deg);
                    let d: Vector3<f64> = (left.0 * img.0).rotation.inverse_transform_vector(&dir_b);
                    let axis = if plane == Plane::S { p } else { p - d * (p.z / d.z) };
                    let expect = [axis.x / pc.spacing.sx_mm, axis.y / pc.spacing.sy_mm];
                    let l = by_image[&r[key]];
                    let z_written: f64 = num(r, &format!("{}_elevation_mm", plane.as_str().to_lowercase()));
                    assert!((z_written - p.z).abs() < 1e-9);
                    if l["u"].is_empty() {
                        continue;
                    }
                    let got = [num(l, "u"), num(l, "v")];
                    let err = (got[0] - expect[0]).hypot(got[1] - expect[1]);
                    assert!(err < 1e-6, "{stage} {}: label off by {err} px", r[key]);
                    elevations.push((m, p.z, plane));
                    checked += 1;
                }
            }
            // The tip lies in the labelled plane in the calibration stages (exactly where the
            // motion keeps it there, to within the mechanism's misalignment otherwise).
            for (m, z, plane) in &elevations {
                let tol = match *stage {
                    "probe-init" | "needle-translation" => 1e-9,
                    "probe-translation" if *plane == Plane::S => 0.04 * (m.probe_mm - 32.5).abs() + 1e-9,
                    "probe-rotation" => 0.04 * 30.0 * (m.probe_deg.to_radians().abs()) + 1e-9,
                    _ => f64::INFINITY,
                };
                assert!(z.abs() <= tol, "{stage}: tip elevation {z} mm (tol {tol})");
            }
            if *stage == "probe-rotation" {
                assert!(elevations
                    .iter()
                    .any(|(m, z, _)| m.probe_deg == 0.0 && z.abs() < 1e-9));
            }
        }
        assert!(checked > 150, "checked {checked} labels");
    }
}

fn file_bytes(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).expect("read_dir") {
            let p = e.expect("entry").path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(dir).expect("prefix").to_string_lossy().to_string();
                out.insert(rel, std::fs::read(&p).expect("read"));
            }
        }
    }
    out
}

#[test]
fn sessions_are_deterministic_regardless_of_threads() {
    let opts = small_options(21);
    let a = tempfile::tempdir().expect("tempdir");
    let b = tempfile::tempdir().expect("tempdir");
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("pool");
    one.install(|| simulate_session(&opts, a.path()))
        .expect("simulate 1 thread");
    let many = rayon::ThreadPoolBuilder::new()
        .num_threads(3)
        .build()
        .expect("pool");
    many.install(|| simulate_session(&opts, b.path()))
        .expect("simulate 3 threads");
    let (fa, fb) = (file_bytes(a.path()), file_bytes(b.path()));
    assert_eq!(fa.keys().collect::<Vec<_>>(), fb.keys().collect::<Vec<_>>());
    let pngs = fa.keys().filter(|k| k.ends_with(".png")).count();
    assert!(pngs > 10);
    for (k, v) in &fa {
        assert!(v == &fb[k], "{k} differs between thread counts");
    }
    // Another seed changes the frames.
    let c = tempfile::tempdir().expect("tempdir");
    simulate_session(&small_options(22), c.path()).expect("simulate");
    let fc = file_bytes(c.path());
    let k = "probe-init/S/0000.png";
    assert_ne!(fa[k], fc[k]);
}

/// The needle in a written S frame is where its label says: bright along the wall just
/// above the label behind the tip, darker beyond the tip.
#[test]
fn session_frames_show_the_needle_at_the_label() {
    let dir = tempfile::tempdir().expect("tempdir");
    let opts = small_options(3);
    simulate_session(&opts, dir.path()).expect("simulate");
    let sdir = dir.path().join("needle-translation");
    let (_, labels) = read_csv(&sdir.join("labels.csv"));
    assert!(!labels.is_empty());
    for l in &labels {
        let img = image::open(sdir.join(&l["image"])).expect("png").to_luma8();
        let (u, v) = (num(l, "u"), num(l, "v"));
        let wall_v = (v - 0.5 * 1.27 / 0.1).round() as i64;
        let mean = |u0: f64, u1: f64| {
            let mut s = 0.0f64;
            let mut n = 0.0f64;
            for uu in (u0.round() as i64)..=(u1.round() as i64) {
                // The brightest of a few rows around the wall (the needle may tilt slightly).
                let best = (wall_v - 3..=wall_v + 3)
                    .filter(|vv| *vv >= 0 && *vv < img.height() as i64 && uu >= 0 && uu < img.width() as i64)
                    .map(|vv| img.get_pixel(uu as u32, vv as u32).0[0] as f64)
                    .fold(0.0, f64::max);
                s += best;
                n += 1.0;
            }
            s / n.max(1.0)
        };
        let shaft = mean(u - 60.0, u - 10.0);
        let beyond = mean(u + 15.0, u + 60.0);
        assert!(shaft > 170.0, "{}: shaft brightness {shaft}", l["image"]);
        assert!(
            shaft - beyond > 50.0,
            "{}: shaft {shaft} vs beyond {beyond}",
            l["image"]
        );
    }
}
