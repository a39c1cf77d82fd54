//! `truscal import mcap` against bags written by the official Python MCAP writer
//! (`tests/mcap/make_bag.py`, PyPI `mcap` + `mcap-ros2-support` + `pillow`; `.ci/run` installs
//! them): a simulated session goes into a bag (poses as PoseStamped and as TF, images as Image and
//! CompressedImage, states held still with jitter, frames streaming between states), comes back
//! as a session, and calibrates to the same parameters. Then each bad input a user meets, with
//! its message, and a fuzz of truncated and bit-flipped bags.

mod import_common;

use std::path::{Path, PathBuf};
use std::process::Command;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use truscal_pipeline::import::mcap::import_mcap;
use truscal_pipeline::import::{ImportError, ImportOptions};
use truscal_pipeline::session::load_session;

const MAP: &str = r#"
[right]
tf_parent = "base_link"
tf_child = "right_flange"

[planes.S]
spacing_mm = [0.1, 0.1]

[planes.T]
topic = "/trus/transverse/image/compressed"
spacing_mm = [0.12, 0.12]
apex_px = [320.0, -80.0]

[session]
needle_diameter_mm = 1.27
"#;

/// Writes a bag of `session` with the Python writer (extra arguments passed on).
fn make_bag(session: &Path, bag: &Path, extra: &[&str]) {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/mcap/make_bag.py");
    let out = Command::new("python3")
        .arg(&script)
        .arg(session)
        .arg(bag)
        .args(extra)
        .output()
        .expect("run python3 (needs: pip install mcap mcap-ros2-support pillow)");
    assert!(
        out.status.success(),
        "make_bag.py failed (needs: pip install mcap mcap-ros2-support pillow): {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

fn write_map(dir: &Path, extra: &str) -> PathBuf {
    let p = dir.join(format!("map-{}.toml", extra.len()));
    std::fs::write(&p, format!("{MAP}\n{extra}")).expect("write map");
    p
}

fn import(
    bag: &Path,
    map: &Path,
    out: &Path,
) -> Result<truscal_pipeline::import::ImportSummary, ImportError> {
    import_mcap(
        bag,
        &ImportOptions {
            map: Some(map.to_path_buf()),
            out: out.to_path_buf(),
            force: true,
        },
    )
}

#[test]
fn bag_round_trip_gives_the_same_session_and_calibration() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let session = import_common::simulate(tmp.path(), 10);
    let bag = tmp.path().join("session.mcap");
    make_bag(&session, &bag, &[]);
    let map = write_map(tmp.path(), "");
    let imported = tmp.path().join("imported");
    let t0 = std::time::Instant::now();
    let summary = import(&bag, &map, &imported).expect("import");
    eprintln!(
        "imported {} states, {} frames written, {} left out in {:.2} s; clock {:.4} s ({})",
        summary.report.stage_counts.values().sum::<usize>(),
        summary.frames_written,
        summary.report.left_out.count,
        t0.elapsed().as_secs_f64(),
        summary.report.clock.applied_offset_s,
        summary.report.clock.method
    );
    assert!(summary.report.source.truncated.is_none());
    assert_eq!(
        summary.report.clock.applied_offset_s, 0.0,
        "2 ms / 20 ms latencies are no clock offset"
    );
    let est = summary.report.clock.estimated_offset_s.expect("estimate");
    assert!((est - 0.018).abs() < 1e-3, "latency difference {est}");
    // every frame left out was streamed while moving or is a spare frame of a hold
    for reason in summary.report.left_out.by_reason.keys() {
        assert!(
            reason == "between states" || reason == "not the middle frame",
            "{reason}"
        );
    }

    import_common::same_sessions(&session, &imported);

    import_common::same_calibration(&session, &imported, tmp.path());
}

/// The bad inputs of a real lab, each with its message; a clock offset between the image and
/// pose computers estimated and corrected; a truncated bag kept up to where it breaks.
#[test]
fn bad_bags_name_topic_time_and_what_to_do() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let session = import_common::simulate(tmp.path(), 10);
    let bag = tmp.path().join("small.mcap");
    make_bag(&session, &bag, &["--states", "4"]);
    let out = tmp.path().join("out");
    let msg = |extra: &str, bag: &Path| {
        let e = import(bag, &write_map(tmp.path(), extra), &out).expect_err("must fail");
        e.to_string()
    };
    let has = |m: &str, parts: &[&str]| {
        for p in parts {
            assert!(m.contains(p), "{p:?} missing in: {m}");
        }
    };
    // a topic that is not in the bag: the message lists the bag's topics and the map key
    let m = msg("[motors]\ntopic = \"/nope/joints\"\n", &bag);
    has(
        &m,
        &[
            "small.mcap",
            "/nope/joints",
            "not in the bag",
            "/trus/sagittal/image (sensor_msgs/msg/Image)",
            "motors.topic",
        ],
    );
    // a topic of the wrong type
    let m = msg("[stages]\ntopic = \"/left_arm/flange_pose\"\n", &bag);
    has(
        &m,
        &[
            "/left_arm/flange_pose",
            "geometry_msgs/msg/PoseStamped",
            "std_msgs/msg/String",
        ],
    );
    // poses that never settle at the stated spread
    let m = msg("[stationary]\nmax_spread_mm = 0.001\n", &bag);
    has(
        &m,
        &[
            "stage pivot",
            "never settle",
            "0.001 mm",
            "max_spread_mm",
            "stays still for at most",
        ],
    );
    // an unknown MAP.toml key names its line
    let m = msg("[stationary]\nmax_spread = 0.1\n", &bag);
    has(&m, &["map-", ".toml:", "max_spread"]);
    // an encoding it cannot decode
    let bad = tmp.path().join("yuv.mcap");
    make_bag(&session, &bad, &["--states", "4", "--bad-encoding"]);
    let m = msg("", &bad);
    has(
        &m,
        &[
            "yuv.mcap",
            "/trus/sagittal/image",
            "at t = 1760000",
            "yuv422",
            "mono8",
        ],
    );

    // the image computer's clock 3 s behind: estimated from the stamps, applied, same states
    let reference = import(&bag, &write_map(tmp.path(), ""), &out).expect("import");
    let late = tmp.path().join("late.mcap");
    make_bag(
        &session,
        &late,
        &["--states", "4", "--image-clock-offset-s", "3.0"],
    );
    let s = import(&late, &write_map(tmp.path(), ""), &out).expect("import with offset");
    let est = s.report.clock.estimated_offset_s.expect("estimate");
    assert!((est - 3.018).abs() < 1e-3, "estimated {est} s");
    assert_eq!(s.report.clock.applied_offset_s, est);
    assert_eq!(s.report.stage_counts, reference.report.stage_counts);
    // without the correction the frames miss the states: reported, not guessed
    let off = import(
        &late,
        &write_map(tmp.path(), "[clock]\nimage_offset_s = 0.0\n"),
        &out,
    );
    match off {
        Ok(s) => {
            assert!(
                s.report.stage_counts.values().sum::<usize>()
                    < reference.report.stage_counts.values().sum::<usize>()
            )
        }
        Err(e) => assert!(
            e.to_string().contains("never settle") || e.to_string().contains("frame"),
            "{e}"
        ),
    }

    // a truncated bag: what was read is kept, import.json says where it stopped
    let bytes = std::fs::read(&bag).expect("read");
    let cut = tmp.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 3 / 5]).expect("write");
    let s = import(&cut, &write_map(tmp.path(), ""), &out).expect("truncated import keeps what was read");
    let t = s.report.source.truncated.as_ref().expect("truncation reported");
    assert!(t.at_byte > 0 && t.at_byte <= bytes.len() as u64 * 3 / 5);
    assert!(t.last_time_s.is_some());
    let all: usize = reference.report.stage_counts.values().sum();
    let kept: usize = s.report.stage_counts.values().sum();
    assert!(kept > 0 && kept < all, "kept {kept} of {all}");
    let report = std::fs::read_to_string(out.join("import.json")).expect("import.json");
    assert!(report.contains("\"truncated\": {"), "{report}");
    load_session(&out).expect("the kept part is a session");
}

/// Truncated and bit-flipped bags: an error or a session, never a panic.
#[test]
fn fuzzed_bags_never_panic() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let session = import_common::simulate(tmp.path(), 10);
    let bag = tmp.path().join("tiny.mcap");
    make_bag(&session, &bag, &["--states", "2", "--crop", "40x32"]);
    let map = write_map(tmp.path(), "");
    let clean = std::fs::read(&bag).expect("read");
    import(&bag, &map, &tmp.path().join("ok")).expect("the clean bag imports");
    let mut rng = ChaCha8Rng::seed_from_u64(0x6d63_6170);
    let (mut ok, mut failed) = (0, 0);
    let fuzzed = tmp.path().join("fuzzed.mcap");
    for i in 0..300 {
        let mut b = clean.clone();
        if i % 3 != 1 {
            for _ in 0..rng.random_range(1..=8) {
                let k = rng.random_range(0..b.len());
                b[k] ^= 1 << rng.random_range(0..8);
            }
        }
        if i % 3 != 0 {
            b.truncate(rng.random_range(0..=b.len()));
        }
        std::fs::write(&fuzzed, &b).expect("write");
        match import(&fuzzed, &map, &tmp.path().join("f")) {
            Ok(_) => ok += 1,
            Err(e) => {
                assert!(
                    e.to_string().contains("fuzzed.mcap") || e.to_string().contains("MAP"),
                    "{e}"
                );
                failed += 1
            }
        }
    }
    eprintln!("fuzz: {ok} imported, {failed} refused with an error, no panic");
    assert!(ok > 0 && failed > 0);
}
