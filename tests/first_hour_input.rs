//! A new user's first hour with the inputs (issue 21): a stage folder is read with its
//! session's session.toml, and where none applies the defaults assumed are said (1); a typo in
//! a session.toml key is refused with "did you mean", and when allowed the estimated spacing is
//! said (2); every input that is not what a command reads gets a message naming it and saying
//! what it is (6); an output folder in or around the input is refused (8).

mod first_hour_common;
mod reliability_common;

use std::path::Path;

use first_hour_common::{files, frames, json, labelled_session, median, rendered_session, run_on, set_line};
use reliability_common::copy_dir;

fn session() -> &'static Path {
    rendered_session("first-hour-input-session")
}

/// The error line a failed run prints (then the count of no warnings).
fn error(run: &first_hour_common::Run) -> &str {
    assert_eq!(run.code, Some(2), "{run:?}");
    run.stderr
        .lines()
        .find_map(|l| l.strip_prefix("truscal: error: "))
        .unwrap_or_else(|| panic!("no error line: {run:?}"))
}

/// Item 1: `evaluate` and `detect` on `s/probe-init` use the session's session.toml (needle
/// diameter, spacing): the same errors as on the whole session, S below 1 px and in mm. The same
/// folder outside any session gets no session.toml: a warning and `assumptions.json` say what
/// was assumed, and the S errors show it (the echo, half the 1.27 mm diameter = 6.35 px off the
/// axis, is not shifted back).
#[test]
fn a_stage_folder_is_read_with_its_sessions_session_toml() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let stage = session().join("probe-init");
    let run = run_on("evaluate", &stage, &[], &tmp.path().join("ev"));
    assert_eq!(run.code, Some(0), "{run:?}");
    assert!(!run.stderr.contains("no session.toml applies"), "{}", run.stderr);
    let staged = frames(&tmp.path().join("ev"));
    assert!(staged.iter().all(|f| f.stage == "probe-init"), "{staged:?}");
    let s_px: Vec<f64> = staged
        .iter()
        .filter(|f| f.plane == "S")
        .filter_map(|f| f.error_px)
        .collect();
    assert_eq!(s_px.len(), 15, "every S frame found");
    assert!(median(s_px.clone()) < 1.0, "S median {} px", median(s_px));
    assert!(
        staged
            .iter()
            .all(|f| f.error_px.is_none() || f.error_mm.is_some()),
        "mm figures"
    );

    let whole = run_on("evaluate", session(), &[], &tmp.path().join("all"));
    assert_eq!(whole.code, Some(0), "{whole:?}");
    let mut of_stage: Vec<_> = frames(&tmp.path().join("all"))
        .into_iter()
        .filter(|f| f.stage == "probe-init")
        .collect();
    let mut staged = staged;
    of_stage.sort_by(|a, b| a.image.cmp(&b.image));
    staged.sort_by(|a, b| a.image.cmp(&b.image));
    assert_eq!(staged, of_stage, "the stage folder's errors are the session's");

    let run = run_on("detect", &stage, &["-q"], &tmp.path().join("det"));
    assert_eq!(run.code, Some(0), "{run:?}");
    let tracks = std::fs::read_to_string(tmp.path().join("det/tracks.csv")).expect("tracks.csv");
    let labels = std::fs::read_to_string(stage.join("labels.csv")).expect("labels.csv");
    let mut v_err = Vec::new();
    for l in labels.lines().skip(1).filter(|l| l.contains(",S,")) {
        let f: Vec<&str> = l.split(',').collect();
        let row = tracks
            .lines()
            .find(|t| t.split(',').nth(3) == Some(f[0]))
            .unwrap_or_else(|| panic!("no track of {}", f[0]));
        let t: Vec<&str> = row.split(',').collect();
        assert_eq!(t[0], "probe-init");
        v_err.push((t[5].parse::<f64>().expect("v") - f[3].parse::<f64>().expect("label v")).abs());
    }
    assert!(median(v_err.clone()) < 1.0, "S v off by {} px", median(v_err));
    assert!(!tmp.path().join("det/assumptions.json").exists());

    // the same frames and labels outside a session
    let loose = tmp.path().join("loose");
    copy_dir(&stage, &loose);
    std::fs::remove_file(loose.join("poses.csv")).expect("rm");
    let out = tmp.path().join("ev-loose");
    let run = run_on("evaluate", &loose, &[], &out);
    assert_eq!(run.code, Some(0), "{run:?}");
    // (the T fan's apex is not assumed away: it is estimated from the frames' fan)
    let said = format!(
        "{}: no session.toml applies: assumed no echo-to-axis shift (0 px: needle diameter and \
         spacing unknown), no pixel spacing (errors in pixels only); recorded in {}",
        loose.display(),
        out.join("assumptions.json").display()
    );
    assert_eq!(run.warnings(), [said.as_str()], "{}", run.stderr);
    assert_eq!(run.warning_count(), Some(1));
    let assumed: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("assumptions.json")).expect("assumptions.json"))
            .expect("JSON");
    assert_eq!(
        assumed["assumed"],
        serde_json::json!({ "axis_offset_px": 0.0, "spacing_mm": null })
    );
    let loose_frames = frames(&out);
    let s_px: Vec<f64> = loose_frames
        .iter()
        .filter(|f| f.plane == "S")
        .filter_map(|f| f.error_px)
        .collect();
    assert!(median(s_px.clone()) > 4.0, "S median {} px", median(s_px));
    assert!(
        loose_frames.iter().all(|f| f.error_mm.is_none()),
        "no mm without a spacing"
    );
    // detect writes it beside tracks.csv
    let det = tmp.path().join("det-loose");
    let run = run_on("detect", &loose, &["-q"], &det);
    assert_eq!(run.code, Some(0), "{run:?}");
    assert_eq!(files(&det), ["assumptions.json", "tracks.csv"]);
    assert_eq!(run.warning_count(), Some(1));
}

/// Item 2: `spacng_mm` under `[planes.T]` is refused by every command that reads the session,
/// with the line and the key meant, and no output; with --allow-unknown-keys it is the
/// format's warning, the spacing is estimated and the summary says so (close to the true
/// 0.12 mm/px); spelt right, the spacing is taken as given and the T field of view is within
/// 0.1 mm of the truth.
#[test]
fn a_typo_in_a_key_is_refused_and_an_estimated_spacing_is_said() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let s = labelled_session(tmp.path(), 61);
    let toml = s.join("session.toml");
    assert!(
        std::fs::read_to_string(&toml).expect("toml").lines().nth(6) == Some("spacing_mm = [0.12, 0.12]")
    );
    set_line(&toml, 7, |l| l.replace("spacing_mm", "spacng_mm"));
    let message = format!(
        "{}:7: unknown key `spacng_mm` in [planes.T]; did you mean `spacing_mm`?",
        toml.display()
    );
    let out = tmp.path().join("out");
    for cmd in ["calibrate", "detect", "evaluate"] {
        let extra: &[&str] = if cmd == "calibrate" { &["--labels"] } else { &[] };
        let run = run_on(cmd, &s, extra, &out);
        assert_eq!(error(&run), message, "{cmd}");
        assert!(!out.exists(), "{cmd} left an output folder");
    }

    let run = run_on("calibrate", &s, &["--labels", "--allow-unknown-keys"], &out);
    assert_eq!(run.code, Some(0), "{run:?}");
    let warned = format!(
        "{}:7: unknown key `spacng_mm` in [planes.T] ignored (did you mean `spacing_mm`?)",
        toml.display()
    );
    assert!(run.warnings().contains(&warned.as_str()), "{}", run.stderr);
    let line = run
        .stdout
        .lines()
        .find_map(|l| l.trim().strip_prefix("T spacing estimated: "))
        .unwrap_or_else(|| panic!("no estimated spacing line:\n{}", run.stdout));
    let (sx, sy) = line
        .strip_suffix(" mm/px")
        .and_then(|l| l.split_once(" x "))
        .map(|(a, b)| (a.parse::<f64>().expect("sx"), b.parse::<f64>().expect("sy")))
        .expect("sx x sy mm/px");
    let j = json(&out);
    let got = &j["planes"]["T"]["spacing_mm"];
    assert!(
        (got[0].as_f64().expect("sx") - sx).abs() < 1e-4 && (got[1].as_f64().expect("sy") - sy).abs() < 1e-4
    );
    for v in [sx, sy] {
        assert!(
            (v - 0.12).abs() < 0.0012,
            "estimated {v} mm/px against the true 0.12"
        );
    }
    assert_eq!(j["stages"]["probe-init/T"]["detail"]["spacing_estimated"], true);
    assert!(!run.stdout.contains("S spacing estimated"), "S was given");

    set_line(&toml, 7, |l| l.replace("spacng_mm", "spacing_mm"));
    let fixed = tmp.path().join("fixed");
    let run = run_on("calibrate", &s, &["--labels"], &fixed);
    assert_eq!(run.code, Some(0), "{run:?}");
    assert!(!run.stdout.contains("spacing estimated"), "{}", run.stdout);
    let j = json(&fixed);
    assert_eq!(j["planes"]["T"]["spacing_mm"], serde_json::json!([0.12, 0.12]));
    let fov = j["vs_truth"]["planes"]["T"]["fov_mean_mm"]
        .as_f64()
        .expect("T FOV error");
    assert!(fov < 0.1, "T field-of-view error {fov} mm");
}

/// Item 6: each input that is not what the command reads gets one message naming it and
/// saying what it is, without an operating system's error text repeated; none leaves an
/// output folder.
#[test]
fn messages_name_the_file_and_say_what_is_wrong() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let s = labelled_session(tmp.path(), 62);
    let png = session().join("probe-init/S/0000.png");
    let empty = tmp.path().join("empty");
    std::fs::create_dir_all(&empty).expect("mkdir");
    let missing = tmp.path().join("missing");
    let stage = s.join("probe-init");
    let canonical = std::fs::canonicalize(&s).expect("canonical");
    let out = tmp.path().join("out");
    let cases = [
        (
            png.clone(),
            format!(
                "{}: is a file, not a session folder (a session is a folder holding session.toml and \
                 the stage folders; see docs/format.md)",
                png.display()
            ),
        ),
        (
            empty.clone(),
            format!(
                "{}: no session.toml in this folder: not a session (see docs/format.md)",
                empty.display()
            ),
        ),
        (missing.clone(), format!("{}: no such folder", missing.display())),
        (
            stage.clone(),
            format!(
                "{}: is the stage probe-init of the session {}, not a session: give the session folder",
                stage.display(),
                canonical.display()
            ),
        ),
    ];
    for (input, want) in &cases {
        let run = run_on("calibrate", input, &["--labels"], &out);
        assert_eq!(error(&run), want);
        assert!(!out.exists(), "{want}: output folder left");
    }
    // detect names what it reads instead
    let run = run_on("detect", &missing, &[], &out);
    assert_eq!(
        error(&run),
        format!("{}: no such file or folder", missing.display())
    );
    let run = run_on("detect", &png, &[], &out);
    assert_eq!(
        error(&run),
        format!(
            "{}: is a file, not a PLUS sequence (.mha); detect reads a session folder, a stage folder \
             of one, a folder of images with labels.csv, or a .mha file",
            png.display()
        )
    );
    let run = run_on("evaluate", &empty, &[], &out);
    assert_eq!(
        error(&run),
        format!(
            "{}: not a session (no session.toml), a stage folder of one (poses.csv, with session.toml \
             one folder up) or a folder of images with labels.csv; see docs/format.md",
            empty.display()
        )
    );
    // a file that cannot be read: the reason once, in words
    let tracks = missing.join("tracks.csv");
    let run = run_on(
        "calibrate",
        &s,
        &["--tracks", tracks.to_str().expect("UTF-8")],
        &out,
    );
    assert_eq!(
        error(&run),
        format!(
            "{}: cannot read: no such file or folder",
            missing.join("tracks.csv").display()
        )
    );
    assert!(!out.exists(), "output folder left by a failed run");
    // a renamed image column: the file, the line, the column and what the header has instead
    let poses = s.join("probe-init/poses.csv");
    set_line(&poses, 1, |l| l.replace("s_image", "s_img"));
    let run = run_on("calibrate", &s, &["--labels"], &out);
    assert_eq!(
        error(&run),
        format!(
            "calibration failed: {}:1: stage probe-init/S: no S-plane frames recorded (no column \
             s_image; the header has s_img: rename it to s_image?)",
            poses.display()
        )
    );
    assert!(!out.exists(), "output folder left by a failed run");
    for (_, want) in &cases {
        assert!(!want.contains("os error"), "{want}");
    }
}

/// Item 8: an output folder that is the session, lies inside it or holds it is refused by
/// every command, even with --force, before anything is written; the session is unchanged.
#[test]
fn an_output_in_or_around_the_input_is_refused() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let s = labelled_session(tmp.path(), 63);
    let before = files(&s);
    let inside = s.join("out");
    let cases = [
        (
            s.clone(),
            format!(
                "{}: the output folder is the input session itself: choose a folder outside it",
                s.display()
            ),
        ),
        (
            inside.clone(),
            format!(
                "{}: the output folder is inside the input session {}: choose a folder outside it",
                inside.display(),
                s.display()
            ),
        ),
        (
            tmp.path().to_path_buf(),
            format!(
                "{}: the output folder holds the input session {}: choose another folder",
                tmp.path().display(),
                s.display()
            ),
        ),
    ];
    for (out, want) in &cases {
        let run = run_on("calibrate", &s, &["--labels", "--force"], out);
        assert_eq!(error(&run), want);
    }
    for cmd in ["detect", "evaluate"] {
        let run = run_on(cmd, &s, &["--force"], &inside);
        assert_eq!(
            error(&run),
            format!(
                "{}: the output folder is inside the input session {}: choose a folder outside it",
                inside.display(),
                s.display()
            ),
            "{cmd}"
        );
    }
    assert_eq!(files(&s), before, "the session changed");
}
