//! A new user's first hour with the outputs (issue 21): `-q` hides progress and tables but
//! never warnings, and the last line counts them (4); `evaluate` refuses an old folder and
//! replaces it whole with --force (5); a refused calibration leaves its report (7); the
//! terminal is narrow and the detector's timings wait for --stats, calibration.json lists its
//! warnings and records the version, inputs and options (9).

mod first_hour_common;
mod reliability_common;

use std::path::Path;

use first_hour_common::{files, json, labelled_session, rendered_session, run_on, set_line, truscal, Run};
use reliability_common::{copy_dir, corrupt_pivot};

fn session() -> &'static Path {
    rendered_session("first-hour-output-session")
}

fn schema() -> jsonschema::Validator {
    let text = std::fs::read_to_string("docs/calibration.schema.json").expect("schema");
    jsonschema::validator_for(&serde_json::from_str(&text).expect("JSON")).expect("schema")
}

/// The lines of the program's own text wider than 80 columns (lines naming a path under `tmp`
/// may be longer).
fn wide_lines<'a>(text: &'a str, tmp: &Path) -> Vec<&'a str> {
    let tmp = tmp.display().to_string();
    text.lines()
        .filter(|l| l.chars().count() > 80 && !l.contains(&tmp) && !l.contains(env!("CARGO_TARGET_TMPDIR")))
        .collect()
}

/// Item 4: with -q every command prints no progress and no table, but its warnings, its
/// result and, last, the count of its warnings; without -q the tables are there.
#[test]
fn quiet_hides_tables_never_warnings() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let s = labelled_session(tmp.path(), 71);
    // a renamed section, far from any known key: the format's warning
    let toml = s.join("session.toml");
    set_line(&toml, 10, |l| l.replace("[needle]", "[probe]"));
    let out = tmp.path().join("cal");
    let run = run_on("calibrate", &s, &["--labels", "-q"], &out);
    assert_eq!(run.code, Some(0), "{run:?}");
    let warned = format!(
        "{}:10: unknown key `probe` at the top level ignored (not part of session/1)",
        toml.display()
    );
    assert_eq!(run.warnings(), [warned.as_str()]);
    assert_eq!(run.stderr.lines().last(), Some("1 warning(s)"));
    let lines: Vec<&str> = run.stdout.lines().collect();
    assert_eq!(lines.len(), 2, "{}", run.stdout);
    assert!(lines[0].starts_with(&format!("{}: calibrated; system error MAE ", s.display())));
    assert_eq!(
        lines[1],
        format!("  wrote {}", out.join("calibration.json").display())
    );
    assert_eq!(
        json(&out)["warnings"][0]["message"],
        warned.split(":10: ").nth(1).expect("message")
    );
    let loud = run_on("calibrate", &s, &["--labels", "--force"], &out);
    assert!(
        loud.stdout.contains("stage                       frames  used"),
        "{}",
        loud.stdout
    );
    assert_eq!(loud.warning_count(), Some(1));

    // the same in detect, evaluate and simulate
    for cmd in ["detect", "evaluate"] {
        let out = tmp.path().join(cmd);
        let run = run_on(cmd, Path::new("fixtures/sim"), &["-q"], &out);
        assert_eq!(run.code, Some(0), "{run:?}");
        assert!(
            !run.stdout.contains("plane  "),
            "{cmd}: a table with -q:\n{}",
            run.stdout
        );
        assert_eq!(run.warning_count(), Some(0), "{cmd}: {}", run.stderr);
    }
    let run = truscal([
        "simulate".as_ref(),
        "--no-images".as_ref(),
        "-q".as_ref(),
        "--out".as_ref(),
        tmp.path().join("sim").as_os_str(),
    ]);
    assert_eq!(
        run.stdout,
        format!("session written to {}\n", tmp.path().join("sim").display())
    );
    assert_eq!(run.warning_count(), Some(0));
}

/// Item 5: a second evaluation into the same folder is refused; with --force the folder is
/// replaced whole: the files of the earlier run it does not write again (here an overlay of
/// another session) are gone.
#[test]
fn evaluate_refuses_an_old_folder_and_force_replaces_it() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().join("ev");
    let args = |force: bool| {
        let mut a = vec![
            "evaluate".to_string(),
            "fixtures/sim".into(),
            "--worst".into(),
            "2".into(),
        ];
        if force {
            a.push("--force".into());
        }
        a.push("--out".into());
        a.push(out.display().to_string());
        a
    };
    let run = truscal(args(false));
    assert_eq!(run.code, Some(0), "{run:?}");
    let first = files(&out);
    let stray = out.join("worst_S_00_9.9px_other-session_S_0001.png");
    std::fs::write(&stray, b"an overlay of another session").expect("write");
    let run = truscal(args(false));
    assert_eq!(run.code, Some(2));
    assert_eq!(
        run.stderr,
        format!(
            "truscal: error: {}: output folder exists and is not empty (--force replaces it)\n",
            out.display()
        )
    );
    assert!(stray.exists());
    let run = truscal(args(true));
    assert_eq!(run.code, Some(0), "{run:?}");
    assert!(!stray.exists(), "a file of an earlier run kept");
    assert_eq!(files(&out), first);
}

/// Item 7: a calibration refused by a sanity limit (pivot poses corrupted by +-3 mm) exits 2
/// naming the stage, its RMS and the limit, and where the report is; the output holds the
/// report marked refused (every stage's RMS against its limit, the pivot's 30 residuals) and
/// tracks.csv, and no calibration.json, not even one of an earlier run (--force).
#[test]
fn a_refused_calibration_leaves_its_report() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let s = tmp.path().join("s");
    copy_dir(session(), &s);
    let out = tmp.path().join("out");
    let run = run_on("calibrate", &s, &["-q"], &out);
    assert_eq!(run.code, Some(0), "{run:?}");
    assert!(out.join("calibration.json").is_file());
    corrupt_pivot(&s);
    let run = run_on("calibrate", &s, &["--force"], &out);
    assert_eq!(run.code, Some(2), "{run:?}");
    let rms = run
        .stdout
        .lines()
        .find(|l| l.starts_with("pivot "))
        .and_then(|l| l.split_whitespace().nth(4))
        .expect("the stage table's pivot row");
    let rms_mm: f64 = rms.parse().expect("rms");
    assert!(rms_mm > 2.0, "pivot RMS {rms_mm} mm");
    let tail: Vec<&str> = run.stderr.lines().rev().take(4).collect();
    assert!(tail[0].ends_with(" warning(s)"), "{}", run.stderr);
    assert_eq!(
        tail[1..],
        [
            format!(
                "  no calibration.json written; the stages and their residuals: {}",
                out.join("report.html").display()
            )
            .as_str(),
            "    wrong data; accept with --accept-poor)",
            format!("  stage pivot: RMS residual {rms} mm exceeds the limit of 1.000 mm (poor or").as_str(),
        ]
    );
    assert!(
        run.stderr.contains("truscal: error: calibration refused:\n"),
        "{}",
        run.stderr
    );
    assert_eq!(files(&out), ["report.html", "tracks.csv"]);
    let html = std::fs::read_to_string(out.join("report.html")).expect("report");
    assert!(html.contains("<h1>truscal calibration report: refused</h1>"));
    let at = html.find("id=\"table-refused-stages\"").expect("stage table");
    let stages = &html[at..at + html[at..].find("</table>").expect("end")];
    assert!(
        stages.contains(&format!("<tr><td>pivot</td><td>30</td><td>30</td><td>{rms}</td>")),
        "{stages}"
    );
    assert!(stages.contains("<td>1.000</td><td><span class=\"refused\">over the limit</span>"));
    let at = html
        .find("id=\"table-refused-residuals\"")
        .expect("residual table");
    let residuals = &html[at..at + html[at..].find("</table>").expect("end")];
    assert_eq!(
        residuals.matches("<tr><td>").count(),
        30,
        "one row per pivot pose"
    );
}

/// Item 9: the detector's timings only with --stats; every line of the program's own text
/// within 80 columns; calibration.json valid against the schema, with the version, the inputs,
/// the options, and every warning listed (more than the 20 printed); the report says "no
/// warnings" once; no probe-rotation axis spread (0 by construction).
#[test]
fn the_terminal_is_narrow_and_calibration_json_says_what_it_rests_on() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().join("out");
    let plain = run_on("calibrate", session(), &[], &out);
    assert_eq!(plain.code, Some(0), "{plain:?}");
    assert!(plain.stdout.contains("needle found in "), "{}", plain.stdout);
    assert!(
        !plain.stdout.contains("frames/s"),
        "timings without --stats:\n{}",
        plain.stdout
    );
    assert!(!plain.stdout.contains("rotation axis: SE"), "{}", plain.stdout);
    let stats = run_on("calibrate", session(), &["--stats", "--force"], &out);
    assert!(
        stats.stdout.contains(" frames/s\n") && stats.stdout.contains("  S detection: "),
        "{}",
        stats.stdout
    );
    for run in [&plain, &stats] {
        let all = format!("{}{}", run.stdout, run.stderr);
        assert_eq!(wide_lines(&all, tmp.path()), Vec::<&str>::new());
    }
    let j = json(&out);
    let errors: Vec<String> = schema()
        .iter_errors(&j)
        .map(|e| format!("{}: {e}", e.instance_path()))
        .collect();
    assert_eq!(errors, Vec::<String>::new());
    assert_eq!(j["truscal_version"], env!("CARGO_PKG_VERSION"));
    assert_eq!(
        j["inputs"]["session"],
        std::path::absolute(session())
            .expect("absolute")
            .display()
            .to_string()
    );
    assert_eq!(j["inputs"]["tracks"], "detected in the frames");
    assert_eq!(j["options"]["tracks"], "detect");
    assert_eq!(j["options"]["calibrate"]["limits"]["pivot_rms_mm"], 1.0);
    let offset = j["options"]["detect"]["axis_offset_px"]["S"]
        .as_f64()
        .expect("S shift");
    assert!(
        (offset - 0.5 * 1.27 / 0.1).abs() < 1e-9,
        "S echo-to-axis shift {offset} px"
    );
    assert!(j["elevation_correction"].is_object());
    let spreads = j["stages"]["probe-rotation"]["cross_validation"]["spreads"]
        .as_array()
        .expect("spreads");
    assert!(
        spreads.iter().all(|p| p["parameter"] != "rotation axis"),
        "{spreads:?}"
    );
    let listed = j["warnings"].as_array().expect("warnings").len();
    assert_eq!(Some(listed), stats.warning_count());
    let html = std::fs::read_to_string(out.join("report.html")).expect("report");
    assert_eq!(listed, 0, "the small session calibrates without a warning");
    assert!(html.contains("<b>Warnings:</b> <span class=\"badge\" id=\"warning-count\">none</span>"));
    assert!(!html.contains("0 warning"), "the count of no warnings repeated");

    // 25 unknown columns: 20 warnings printed, then how many more and where they all are
    let tmp2 = tempfile::tempdir().expect("tempdir");
    let s = labelled_session(tmp2.path(), 72);
    let pivot = s.join("pivot/poses.csv");
    let text = std::fs::read_to_string(&pivot).expect("read");
    let extra: Vec<String> = (0..25).map(|i| format!("note{i:02}")).collect();
    let widened: Vec<String> = text
        .lines()
        .enumerate()
        .map(|(i, l)| {
            let add = if i == 0 {
                extra.join(",")
            } else {
                vec!["x"; 25].join(",")
            };
            format!("{l},{add}")
        })
        .collect();
    std::fs::write(&pivot, widened.join("\n") + "\n").expect("write");
    let out2 = tmp2.path().join("out");
    let run: Run = run_on("calibrate", &s, &["--labels", "-q"], &out2);
    assert_eq!(run.code, Some(0), "{run:?}");
    let printed = run.warnings();
    assert_eq!(printed.len(), 21, "{}", run.stderr);
    assert_eq!(printed[20], "... and 5 more (all are listed in calibration.json)");
    assert_eq!(run.warning_count(), Some(25));
    let listed: Vec<String> = json(&out2)["warnings"]
        .as_array()
        .expect("warnings")
        .iter()
        .map(|w| {
            format!(
                "{}:{}: {}",
                w["file"].as_str().expect("file"),
                w["line"],
                w["message"].as_str().expect("message")
            )
        })
        .collect();
    assert_eq!(listed.len(), 25);
    for (i, name) in extra.iter().enumerate() {
        assert_eq!(
            listed[i],
            format!("{}:1: unknown column {name} ignored", pivot.display())
        );
    }
    assert_eq!(
        &printed[..20],
        listed[..20].iter().map(String::as_str).collect::<Vec<_>>()
    );
}
