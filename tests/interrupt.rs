//! Nothing lost: `truscal calibrate` killed (SIGKILL, SIGINT) at several points of a run on a
//! rendered session leaves the output folder with either the complete previous output or no
//! calibration.json, never a partial file, and no stray files that look like outputs; a rerun
//! into a non-empty output folder is refused unless --force, before any work.
//!
//! The points are events of the run, not delays: the run prints each step as it begins
//! (`--log-steps`), and the signal follows that line (or the next change of the output folder
//! after it). A signal that arrives after the run ended (possible only at the short last steps)
//! is tried again, up to 5 times; every point must hit a running calibrate.

mod reliability_common;

use std::io::{BufRead, BufReader};
use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::OnceLock;

use reliability_common::{calibrate, calibrate_cmd, read_json, render_session};
use truscal_pipeline::tracks::Tracks;
use truscal_sim::SimOptions;

/// The files `truscal calibrate` writes into its output folder (besides them, e.g. report.html,
/// whatever a complete run writes).
const OUTPUTS: [&str; 2] = ["calibration.json", "tracks.csv"];

fn session() -> &'static Path {
    static S: OnceLock<PathBuf> = OnceLock::new();
    S.get_or_init(|| {
        render_session(
            "interrupt-session",
            &SimOptions {
                seed: 51,
                ..SimOptions::default()
            },
        )
    })
}

/// The names in `dir`, sorted.
fn names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = match std::fs::read_dir(dir) {
        Ok(rd) => rd
            .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
            .collect(),
        Err(_) => Vec::new(),
    };
    v.sort();
    v
}

/// A temporary file of the atomic writer: `.<name>.<pid>.<n>.tmp` (hidden).
fn is_temp(name: &str) -> bool {
    name.starts_with('.') && name.ends_with(".tmp")
}

/// The names a complete run writes into an empty folder.
fn complete_outputs() -> &'static [String] {
    static N: OnceLock<Vec<String>> = OnceLock::new();
    N.get_or_init(|| {
        let tmp = tempfile::tempdir().expect("tempdir");
        let out = tmp.path().join("out");
        let o = calibrate(session(), &out, &[], &[]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let n = names(&out);
        for must in OUTPUTS {
            assert!(
                n.iter().any(|x| x == must),
                "a complete run wrote no {must}: {n:?}"
            );
        }
        assert!(n.iter().all(|x| !is_temp(x)), "a complete run left {n:?}");
        n
    })
}

/// Checks an output folder after an interrupted run: every visible file is an output of a
/// complete run, calibration.json and tracks.csv complete and parseable; hidden files are only
/// the writer's temporary files.
fn check_folder(out: &Path, what: &str) {
    for name in names(out) {
        if is_temp(&name) {
            continue;
        }
        assert!(
            complete_outputs().contains(&name),
            "{what}: unexpected file {name}"
        );
        let bytes = std::fs::read(out.join(&name)).expect("read");
        match name.as_str() {
            "calibration.json" => {
                let v: serde_json::Value = serde_json::from_slice(&bytes).unwrap_or_else(|e| {
                    panic!("{what}: partial calibration.json ({} bytes): {e}", bytes.len())
                });
                assert_eq!(v["format"], "calibration/1", "{what}");
                assert!(
                    v["planes"]["S"]["image_to_flange"].is_array(),
                    "{what}: incomplete"
                );
            }
            "tracks.csv" => {
                let t = Tracks::parse(&bytes, Path::new(&name), None, None)
                    .unwrap_or_else(|e| panic!("{what}: partial tracks.csv: {e}"));
                assert!(!t.is_empty(), "{what}: empty tracks.csv");
                assert!(bytes.ends_with(b"\n"), "{what}: tracks.csv cut");
            }
            _ => {}
        }
    }
}

#[derive(Debug, Clone, Copy)]
enum Sig {
    Kill,
    Int,
}

/// When to send the signal: on an event of the run, never after a delay (a loaded machine
/// moves every delay, not the order of events). The run prints its steps (`--log-steps`).
#[derive(Debug, Clone, Copy)]
enum When {
    /// As soon as the run prints this line on stderr.
    Step(&'static str),
    /// After that line, as soon as the output folder changes (a temporary file appears, or
    /// one is renamed over an output): inside that step's write.
    StepThenChange(&'static str),
}

/// (name, length, modification time) of every entry of `dir`.
fn snapshot(dir: &Path) -> Vec<(String, u64, Option<std::time::SystemTime>)> {
    let mut v: Vec<_> = match std::fs::read_dir(dir) {
        Ok(rd) => rd
            .flatten()
            .map(|e| {
                let m = e.metadata().ok();
                (
                    e.file_name().to_string_lossy().into_owned(),
                    m.as_ref().map_or(0, |m| m.len()),
                    m.and_then(|m| m.modified().ok()),
                )
            })
            .collect(),
        Err(_) => Vec::new(),
    };
    v.sort();
    v
}

/// Starts `truscal calibrate --log-steps`, waits for `when` and sends `sig` if the run still
/// runs then; returns whether the signal ended the run (false: the run ended first, or never
/// printed the step).
fn interrupted_run(out: &Path, extra: &[&str], sig: Sig, when: When) -> bool {
    let mut args = vec!["--log-steps"];
    args.extend_from_slice(extra);
    let mut child = calibrate_cmd(session(), out, &args, &[])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn");
    let (tx, rx) = std::sync::mpsc::channel::<String>();
    let stderr = child.stderr.take().expect("stderr");
    let reader = std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            // the receiver may be gone once the step was seen: keep draining the pipe
            let _ = tx.send(line);
        }
    });
    let step = match when {
        When::Step(s) | When::StepThenChange(s) => s,
    };
    let want = format!("step: {step}");
    // every line until the step (or the end of stderr: the run ended without it)
    let seen = rx.iter().any(|line| line.starts_with(&want));
    if seen {
        if let When::StepThenChange(_) = when {
            let last = snapshot(out);
            while snapshot(out) == last && child.try_wait().expect("try_wait").is_none() {
                std::thread::yield_now();
            }
        }
    }
    let running = seen && child.try_wait().expect("try_wait").is_none();
    if running {
        match sig {
            Sig::Kill => child.kill().expect("kill"),
            Sig::Int => {
                let s = Command::new("kill")
                    .args(["-INT", &child.id().to_string()])
                    .status()
                    .expect("kill -INT");
                assert!(s.success());
            }
        }
    }
    let status = child.wait().expect("wait");
    drop(rx);
    reader.join().expect("stderr reader");
    // Hit only if the signal ended the run (no SIGINT handler: the default action, or an
    // exit with 128 + 2): a run that ended just before the signal arrived exits cleanly.
    let hit = running
        && match sig {
            Sig::Kill => status.signal() == Some(9),
            Sig::Int => status.signal() == Some(2) || status.code() == Some(130),
        };
    if !hit {
        assert!(status.success(), "{sig:?} at {when:?}: {status:?}");
    }
    hit
}

/// Attempts per point: a signal can only miss when the run ends between printing its step and
/// the signal's arrival (the last steps are short); such a point is tried again.
const ATTEMPTS: usize = 5;

/// Runs `interrupted_run` at `when` until the signal hits a running calibrate, checking the
/// folder after each attempt with `check`; fails when no attempt hits.
fn hit(out: &Path, extra: &[&str], sig: Sig, when: When, check: &mut dyn FnMut(&str)) {
    for attempt in 1..=ATTEMPTS {
        let hit = interrupted_run(out, extra, sig, when);
        check(&format!("{sig:?} at {when:?}, attempt {attempt}"));
        if hit {
            eprintln!("{sig:?} at {when:?}: hit a running calibrate at attempt {attempt}");
            return;
        }
    }
    panic!("{sig:?} at {when:?}: the run ended before the signal in {ATTEMPTS} attempts");
}

/// During loading and detection, then during the calibration and while the outputs are written.
const POINTS: [(Sig, When); 10] = [
    (Sig::Kill, When::Step("load")),
    (Sig::Int, When::Step("detect")),
    (Sig::Kill, When::Step("frame 1/")),
    (Sig::Int, When::Step("frame 20/")),
    (Sig::Kill, When::Step("calibrate")),
    (Sig::Kill, When::Step("write tracks.csv")),
    (Sig::Int, When::StepThenChange("write tracks.csv")),
    (Sig::Kill, When::StepThenChange("write calibration.json")),
    (Sig::Int, When::Step("write calibration.json")),
    (Sig::Kill, When::StepThenChange("write report.html")),
];

/// Killed while re-running into a folder with a complete earlier output (--force): the folder
/// always holds that output complete (the run is deterministic, so a finished rewrite is the
/// same bytes); a final run leaves no temporary file behind.
#[test]
fn killed_rerun_keeps_the_previous_output_complete() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().join("out");
    let o = calibrate(session(), &out, &[], &[]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let all = complete_outputs();
    assert_eq!(names(&out), all, "outputs of a complete run");
    let before: Vec<Vec<u8>> = all
        .iter()
        .map(|n| std::fs::read(out.join(n)).expect("output"))
        .collect();
    let mut check = |what: &str| {
        check_folder(&out, what);
        for (name, old) in all.iter().zip(&before) {
            let now = std::fs::read(out.join(name)).unwrap_or_else(|_| panic!("{what}: {name} lost"));
            assert!(now == *old, "{what}: {name} changed");
        }
    };
    for (sig, when) in POINTS {
        hit(&out, &["--force"], sig, when, &mut check);
    }
    let o = calibrate(session(), &out, &["--force"], &[]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(names(&out), all, "stray files left");
}

/// Killed on a first run into a new folder: afterwards there is no calibration.json or a
/// complete one, never a partial file; the folder is then reused (or refused while it holds
/// outputs, unless --force).
#[test]
fn killed_first_run_leaves_no_partial_output() {
    let tmp = tempfile::tempdir().expect("tempdir");
    for (i, (sig, when)) in POINTS.into_iter().enumerate() {
        let out = tmp.path().join(format!("out{i}"));
        let mut check = |what: &str| {
            check_folder(&out, what);
            // Rerun without --force: allowed when no output was written (stale temporary
            // files of the killed writer do not count and are removed).
            let visible = names(&out).iter().any(|n| !is_temp(n));
            if i == 0 {
                let o = calibrate(session(), &out, &[], &[]);
                assert_eq!(
                    o.status.success(),
                    !visible,
                    "{what}: {}",
                    String::from_utf8_lossy(&o.stderr)
                );
                if o.status.success() {
                    read_json(&out);
                    assert!(
                        names(&out).iter().all(|n| !is_temp(n)),
                        "{what}: {:?}",
                        names(&out)
                    );
                }
            }
            // the next attempt starts from an empty folder again
            let _ = std::fs::remove_dir_all(&out);
        };
        hit(&out, &[], sig, when, &mut check);
    }
}

/// A rerun into a folder holding outputs is refused before any work unless --force, and leaves
/// the outputs untouched; with --force it succeeds.
#[test]
fn rerun_into_non_empty_folder_needs_force() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().join("out");
    std::fs::create_dir_all(&out).expect("mkdir");
    // Temporary files left by a killed writer (pid above any Linux pid_max) do not count.
    let stale = format!(".calibration.json.{}.0.tmp", u32::MAX);
    std::fs::write(out.join(&stale), b"{\"format\": \"calib").expect("stale temp");
    let o = calibrate(session(), &out, &[], &[]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(!out.join(&stale).exists(), "stale temporary file kept");
    let before = std::fs::read(out.join("calibration.json")).expect("json");

    let o = calibrate(session(), &out, &["--log-steps"], &[]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("not empty") && stderr.contains("force"),
        "{stderr}"
    );
    assert!(std::fs::read(out.join("calibration.json")).expect("json") == before);
    // refused before any work: the run loaded the session and went no further
    let steps: Vec<&str> = stderr.lines().filter(|l| l.starts_with("step: ")).collect();
    assert_eq!(steps, ["step: load"], "refused after these steps:\n{stderr}");

    // A folder with any other file is not empty either.
    let other = tmp.path().join("other");
    std::fs::create_dir_all(&other).expect("mkdir");
    std::fs::write(other.join("notes.txt"), b"mine").expect("write");
    assert_eq!(calibrate(session(), &other, &[], &[]).status.code(), Some(2));
    assert!(!other.join("calibration.json").exists());

    let o = calibrate(session(), &out, &["--force"], &[]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    read_json(&out);
}
