//! Bad frames through `truscal calibrate` (needle detection): a frame that is missing,
//! truncated, not an image, of the wrong size, 16-bit, or without a needle. Each bad frame
//! gives a warning naming it and is left out; calibration.json is still written, the exit
//! code is 0 and the final `N warning(s)` line counts every warning. A 16-bit frame is read
//! (scaled to 8 bits) and detected exactly like its 8-bit original.
//!
//! One rendered session (no validation stages, to keep it quick) is shared; each case
//! corrupts a copy: one S and one T frame of probe-init, both found in the clean baseline.

mod reliability_common;

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use image::{GrayImage, ImageBuffer, Luma};
use reliability_common::{
    calibrate, copy_dir, printed_warnings, read_json, read_tracks, render_session, stage_images,
    summary_warnings,
};
use truscal_geometry::Plane;
use truscal_pipeline::detection::{detect_jobs, DetectJob, DetectOptions, NoProgress};
use truscal_sim::{SimOptions, StageOptions};

const STAGE: &str = "probe-init";

/// The clean session and its calibration (the baseline every case is compared with).
struct Baseline {
    session: PathBuf,
    out: PathBuf,
    warnings: usize,
}

fn baseline() -> &'static Baseline {
    static B: OnceLock<Baseline> = OnceLock::new();
    B.get_or_init(|| {
        let opts = SimOptions {
            seed: 41,
            stages: StageOptions {
                validation: false,
                ..StageOptions::default()
            },
            ..SimOptions::default()
        };
        let session = render_session("bad-frames-session", &opts);
        let out = Path::new(env!("CARGO_TARGET_TMPDIR")).join("bad-frames-baseline");
        let _ = std::fs::remove_dir_all(&out);
        let o = calibrate(&session, &out, &[], &[]);
        let stderr = String::from_utf8_lossy(&o.stderr).into_owned();
        assert!(o.status.success(), "clean session: {stderr}");
        let warnings = summary_warnings(&stderr).expect("summary line");
        Baseline {
            session,
            out,
            warnings,
        }
    })
}

/// A frame to corrupt.
#[derive(Debug, Clone)]
struct Target {
    plane: &'static str,
    frame: i64,
    line: usize,
    /// Relative to the stage folder, e.g. `S/0003.png`.
    image: String,
}

impl Target {
    fn path(&self, session: &Path) -> PathBuf {
        session.join(STAGE).join(&self.image)
    }
    fn key(&self) -> (String, String, String) {
        (STAGE.into(), self.plane.into(), self.image.clone())
    }
    fn stage_key(&self) -> String {
        format!("{STAGE}/{}", self.plane)
    }
}

/// The 4th S and the 4th T frame of probe-init (each found in the baseline).
fn targets() -> Vec<Target> {
    let b = baseline();
    let tracks = read_tracks(&b.out.join("tracks.csv"));
    ["S", "T"]
        .into_iter()
        .map(|plane| {
            let (frame, line, image) = stage_images(&b.session, STAGE, plane)[3].clone();
            let t = Target {
                plane,
                frame,
                line,
                image,
            };
            assert!(
                tracks.get(&t.key()).is_some_and(Option::is_some),
                "{t:?} not found in the baseline"
            );
            t
        })
        .collect()
}

fn used(json: &serde_json::Value, stage: &str) -> u64 {
    json["stages"][stage]["used"]
        .as_u64()
        .expect("stages.<stage>.used")
}

/// What a bad frame must produce.
enum Expect {
    /// A warning naming the image file and containing this text; the frame left out.
    FileWarning(fn(&Target) -> String),
    /// A warning naming the frame's poses.csv line: needle not found; the frame left out.
    NotFound,
}

/// Corrupts the targets of a copy of the session, calibrates it and checks the outcome.
fn bad_frame_case(name: &str, corrupt: fn(&Target, &Path), expect: Expect) {
    let b = baseline();
    let tmp = tempfile::tempdir().expect("tempdir");
    let session = tmp.path().join("session");
    copy_dir(&b.session, &session);
    let targets = targets();
    for t in &targets {
        corrupt(t, &t.path(&session));
    }
    let out = tmp.path().join("out");
    let o = calibrate(&session, &out, &[], &[]);
    let stderr = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(o.status.success(), "{name}: exit {:?}: {stderr}", o.status.code());
    assert!(!stderr.contains("panicked"), "{name}: {stderr}");

    // The final line counts every warning: those printed, those summarised, calibration.json's.
    let n =
        summary_warnings(&stderr).unwrap_or_else(|| panic!("{name}: no final N warning(s) line: {stderr}"));
    let (lines, more) = printed_warnings(&stderr);
    assert_eq!(n, lines.len() + more, "{name}: {stderr}");
    let json = read_json(&out);
    assert_eq!(json["format"], "calibration/1", "{name}");
    assert_eq!(json["warnings"].as_array().map(Vec::len), Some(n), "{name}");
    assert!(
        n >= b.warnings + targets.len(),
        "{name}: {n} warnings, clean run {}: {stderr}",
        b.warnings
    );

    let base_json = read_json(&b.out);
    let tracks = read_tracks(&out.join("tracks.csv"));
    for t in &targets {
        let file = format!("{STAGE}/{}", t.image);
        match &expect {
            Expect::FileWarning(what) => {
                let what = what(t);
                assert!(
                    lines.iter().any(|w| w.contains(&file) && w.contains(&what)),
                    "{name}: no warning naming {file} with {what:?}: {stderr}"
                );
            }
            Expect::NotFound => {
                let at = format!("{STAGE}/poses.csv:{}", t.line);
                let what = format!("frame {} ({}): needle not found", t.frame, t.plane);
                assert!(
                    lines.iter().any(|w| w.contains(&at) && w.contains(&what)),
                    "{name}: no warning {at}: {what}: {stderr}"
                );
            }
        }
        assert_eq!(
            tracks.get(&t.key()),
            Some(&None),
            "{name}: {file} was not left out"
        );
        assert_eq!(
            used(&json, &t.stage_key()),
            used(&base_json, &t.stage_key()) - 1,
            "{name}: {} should use one frame fewer",
            t.stage_key()
        );
    }
}

fn decoded(path: &Path) -> GrayImage {
    image::open(path).expect("open frame").to_luma8()
}

#[test]
fn missing_frame_is_left_out_with_a_warning() {
    bad_frame_case(
        "missing",
        |_, p| std::fs::remove_file(p).expect("rm"),
        Expect::FileWarning(|_| "cannot read".into()),
    );
}

#[test]
fn truncated_frame_is_left_out_with_a_warning() {
    bad_frame_case(
        "truncated",
        |_, p| {
            let bytes = std::fs::read(p).expect("read");
            std::fs::write(p, &bytes[..bytes.len() / 2]).expect("write");
        },
        Expect::FileWarning(|_| "not a readable image".into()),
    );
}

#[test]
fn text_instead_of_image_is_left_out_with_a_warning() {
    bad_frame_case(
        "text",
        |_, p| std::fs::write(p, "frame,u,v\nthis is not a PNG\n").expect("write"),
        Expect::FileWarning(|_| "not a readable image".into()),
    );
}

#[test]
fn frame_of_the_wrong_size_is_left_out_with_a_warning() {
    fn half(t: &Target, p: &Path) {
        let img = decoded(p);
        let small =
            image::imageops::resize(&img, img.width() / 2, img.height() / 2, image::imageops::Triangle);
        assert_eq!(small.width() * 2, img.width(), "{t:?}");
        small.save(p).expect("save");
    }
    bad_frame_case(
        "wrong size",
        half,
        // S frames are 800x600, T frames 640x480.
        Expect::FileWarning(|t| {
            if t.plane == "S" {
                "400x300".into()
            } else {
                "320x240".into()
            }
        }),
    );
}

#[test]
fn frame_without_needle_is_left_out_with_a_warning() {
    bad_frame_case(
        "no needle",
        |t, p| {
            // A rendered frame of the same size without a needle (fixtures/sim/README.md).
            let f = Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("fixtures/sim")
                .join(t.plane)
                .join("no-needle_00.png");
            assert_eq!(
                image::image_dimensions(&f).expect("fixture"),
                image::image_dimensions(p).expect("frame"),
                "fixture size"
            );
            std::fs::copy(&f, p).expect("copy");
        },
        Expect::NotFound,
    );
}

/// A 16-bit copy of every corrupted frame (gray `g` -> `257 g`, which scales back exactly):
/// read and detected like the original, so both outputs are byte-identical to the baseline.
#[test]
fn sixteen_bit_frame_is_read_like_the_8_bit_one() {
    let b = baseline();
    let tmp = tempfile::tempdir().expect("tempdir");
    let session = tmp.path().join("session");
    copy_dir(&b.session, &session);
    let targets = targets();
    for t in &targets {
        let p = t.path(&session);
        let img = decoded(&p);
        let wide: ImageBuffer<Luma<u16>, Vec<u16>> =
            ImageBuffer::from_fn(img.width(), img.height(), |x, y| {
                Luma([257 * u16::from(img.get_pixel(x, y)[0])])
            });
        wide.save(&p).expect("save 16-bit");
        assert!(matches!(
            image::open(&p).expect("reopen"),
            image::DynamicImage::ImageLuma16(_)
        ));
    }
    let out = tmp.path().join("out");
    let o = calibrate(&session, &out, &[], &[]);
    let stderr = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(o.status.success(), "{stderr}");
    assert_eq!(summary_warnings(&stderr), Some(b.warnings), "{stderr}");
    for t in &targets {
        assert!(!stderr.contains(&t.image), "{t:?}: {stderr}");
    }
    assert!(
        std::fs::read(out.join("tracks.csv")).expect("read")
            == std::fs::read(b.out.join("tracks.csv")).expect("read"),
        "tracks.csv differs from the 8-bit baseline"
    );
    // the same calibration.json but for the session's path (its inputs, the warnings' files)
    let without_inputs = |dir: &Path| {
        let mut j = read_json(dir);
        j.as_object_mut().expect("object").remove("inputs");
        for w in j["warnings"].as_array_mut().expect("warnings") {
            w.as_object_mut().expect("warning").remove("file");
        }
        j
    };
    assert!(
        without_inputs(&out) == without_inputs(&b.out),
        "calibration.json differs from the 8-bit baseline"
    );
}

/// The plane's size is its most common frame size, ties going to the first readable frame;
/// frames of another size are left out with a warning naming them and both sizes.
#[test]
fn plane_size_is_the_most_common_or_first_readable() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let write = |name: &str, w: u32, h: u32| -> PathBuf {
        let p = tmp.path().join(name);
        GrayImage::from_pixel(w, h, Luma([20])).save(&p).expect("save");
        p
    };
    let job = |frame: i64, plane: Plane, path: PathBuf| DetectJob {
        stage: "st".into(),
        frame,
        plane,
        image: PathBuf::from(path.file_name().expect("name")),
        path,
        poses_line: (tmp.path().join("poses.csv"), frame as usize + 2),
    };
    let missing = tmp.path().join("missing.png");
    let cases: Vec<(Vec<DetectJob>, Vec<i64>)> = vec![
        // 2 of 64x48 against 1 of 32x32, whatever the order: frame 1 is left out.
        (
            vec![
                job(0, Plane::S, write("a0.png", 64, 48)),
                job(1, Plane::S, write("a1.png", 32, 32)),
                job(2, Plane::S, write("a2.png", 64, 48)),
            ],
            vec![1],
        ),
        (
            vec![
                job(0, Plane::S, write("b0.png", 32, 32)),
                job(1, Plane::S, write("b1.png", 64, 48)),
                job(2, Plane::S, write("b2.png", 64, 48)),
            ],
            vec![0],
        ),
        // A tie: the first readable frame (after an unreadable one) sets the size.
        (
            vec![
                job(0, Plane::S, missing.clone()),
                job(1, Plane::S, write("c1.png", 32, 32)),
                job(2, Plane::S, write("c2.png", 64, 48)),
            ],
            vec![0, 2],
        ),
        // Planes are sized separately: one T frame of another size than the S frames is fine.
        (
            vec![
                job(0, Plane::S, write("d0.png", 64, 48)),
                job(1, Plane::T, write("d1.png", 32, 32)),
            ],
            vec![],
        ),
    ];
    for (i, (jobs, bad)) in cases.into_iter().enumerate() {
        let (tracks, warnings, stats) = detect_jobs(&jobs, &DetectOptions::default(), &NoProgress);
        let flagged: Vec<i64> = jobs
            .iter()
            .filter(|j| {
                warnings
                    .iter()
                    .any(|w| w.to_string().contains(&format!("frame {} ", j.frame)))
            })
            .map(|j| j.frame)
            .collect();
        assert_eq!(flagged, bad, "case {i}: {warnings:?}");
        assert_eq!(tracks.len(), jobs.len(), "case {i}: one point per frame");
        let unreadable = usize::from(jobs.iter().any(|j| j.path == missing));
        assert_eq!(stats.unreadable, unreadable, "case {i}");
        assert_eq!(stats.wrong_size, bad.len() - unreadable, "case {i}");
        for w in warnings
            .iter()
            .map(ToString::to_string)
            .filter(|w| w.contains("pixels"))
        {
            assert!(
                w.contains("32x32 pixels, the plane's frames are 64x48")
                    || w.contains("64x48 pixels, the plane's frames are 32x32"),
                "case {i}: {w}"
            );
            assert!(
                w.contains(tmp.path().to_string_lossy().as_ref()),
                "case {i}: names the file: {w}"
            );
        }
    }
}
