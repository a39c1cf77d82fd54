//! The format in the repository (`docs/format.md`, `docs/calibration.schema.json`) against
//! what truscal reads and writes: every documented example, read out of the document here so
//! that it cannot drift, parses with truscal's own readers; what `calibrate` writes validates
//! against the schema (which allows no undocumented key); the CSV headers truscal writes are
//! the documented ones.

mod first_hour_common;
mod reliability_common;

use std::path::Path;
use std::process::Command;

use first_hour_common::labelled_session;
use reliability_common::corrupt_pivot;

use serde_json::Value;
use truscal_geometry::Plane;
use truscal_pipeline::evaluate::frames_csv;
use truscal_pipeline::session::{parse_poses, SessionConfig, StageKind};
use truscal_pipeline::tracks::{parse_labels, Tracks};

const DOC: &str = "docs/format.md";

/// The fenced code blocks of docs/format.md that name their file: (info words after the
/// language, e.g. `["poses.csv", "pivot"]`, the body).
fn examples() -> Vec<(Vec<String>, String)> {
    let text = std::fs::read_to_string(DOC).expect("docs/format.md");
    let mut out = Vec::new();
    let mut lines = text.lines();
    while let Some(line) = lines.next() {
        let Some(info) = line.strip_prefix("```") else {
            continue;
        };
        let body: Vec<&str> = lines.by_ref().take_while(|l| !l.starts_with("```")).collect();
        let words: Vec<String> = info.split_whitespace().skip(1).map(String::from).collect();
        if !words.is_empty() {
            out.push((words, body.join("\n") + "\n"));
        }
    }
    out
}

/// The documented example of `file` (and `what`, e.g. the stage of a poses.csv).
fn example(file: &str, what: Option<&str>) -> String {
    examples()
        .into_iter()
        .find(|(w, _)| w[0] == file && what.is_none_or(|x| w.get(1).map(String::as_str) == Some(x)))
        .unwrap_or_else(|| panic!("{DOC}: no example of {file} {what:?}"))
        .1
}

fn schema() -> jsonschema::Validator {
    let text = std::fs::read_to_string("docs/calibration.schema.json").expect("schema");
    let schema: Value = serde_json::from_str(&text).expect("the schema is JSON");
    jsonschema::validator_for(&schema).expect("a valid JSON Schema")
}

/// Every error of `json` against the schema, with where it is.
fn schema_errors(json: &Value) -> Vec<String> {
    schema()
        .iter_errors(json)
        .map(|e| format!("{}: {e}", e.instance_path()))
        .collect()
}

fn truscal(args: &[&str], paths: &[&Path]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_truscal"))
        .args(args)
        .args(paths)
        .output()
        .expect("run truscal")
}

/// Every example names a file truscal reads or writes, and parses as that file: session.toml
/// without a warning and with the documented values, each stage's poses.csv, labels.csv,
/// tracks.csv, and the JSON examples (calibration.json against the schema).
#[test]
fn documented_examples_parse() {
    let all = examples();
    let names: Vec<&str> = all.iter().map(|(w, _)| w[0].as_str()).collect();
    for want in [
        "session.toml",
        "poses.csv",
        "labels.csv",
        "tracks.csv",
        "calibration.json",
        "frames.csv",
        "passes.csv",
        "summary.csv",
        "assumptions.json",
    ] {
        assert!(names.contains(&want), "{DOC}: no example of {want} in {names:?}");
    }
    for (words, body) in &all {
        let file = Path::new(&words[0]);
        match words[0].as_str() {
            "session.toml" => {
                let (cfg, warnings) = SessionConfig::parse(body, file).expect("session.toml parses");
                assert!(warnings.is_empty(), "{warnings:?}");
                let s = cfg.spacing(Plane::S).expect("S spacing");
                assert_eq!((s.sx_mm, s.sy_mm), (0.10, 0.10));
                assert_eq!(cfg.plane(Plane::T).apex_px, Some([320.0, -80.0]));
                assert_eq!(cfg.needle.diameter_mm, Some(1.27));
            }
            "poses.csv" => {
                let kind = StageKind::CALIBRATION
                    .into_iter()
                    .find(|k| Some(k.folder()) == words.get(1).map(String::as_str))
                    .unwrap_or_else(|| panic!("poses.csv example of an unknown stage {words:?}"));
                let (rows, warnings) = parse_poses(body.as_bytes(), file, kind).expect("poses.csv parses");
                assert!(warnings.is_empty(), "{words:?}: {warnings:?}");
                assert_eq!(rows.len(), body.lines().count() - 1, "{words:?}");
                assert!(rows.iter().all(|r| r.right.is_some()), "{words:?}");
            }
            "labels.csv" => {
                let (labels, warnings) = parse_labels(body.as_bytes(), file).expect("labels.csv parses");
                assert!(warnings.is_empty(), "{warnings:?}");
                assert_eq!(labels.labels.len(), 2);
                assert_eq!(labels.labels[0].uv, Some((312.4, 201.7)));
                assert_eq!(labels.labels[1].uv, None);
            }
            "tracks.csv" => {
                let t = Tracks::parse(body.as_bytes(), file, None, None).expect("tracks.csv parses");
                assert_eq!(t.len(), 2);
                assert_eq!(t.points()[0].uv, Some((412.81, 300.27)));
                assert_eq!(t.points()[1].uv, None);
            }
            "calibration.json" => {
                let json: Value = serde_json::from_str(body).expect("the example is JSON");
                assert_eq!(schema_errors(&json), Vec::<String>::new());
            }
            "assumptions.json" => {
                let json: Value = serde_json::from_str(body).expect("the example is JSON");
                assert!(json["session_toml"].is_null() && json["assumed"].is_object());
            }
            "frames.csv" | "summary.csv" | "passes.csv" => {
                // written, not read: their headers are checked against the writers below
                let rows: Vec<usize> = body.lines().map(|l| l.split(',').count()).collect();
                assert!(rows.iter().all(|&n| n == rows[0]), "{words:?}: ragged rows");
            }
            other => panic!("{DOC}: an example of {other}, which truscal neither reads nor writes"),
        }
    }
}

/// What `calibrate` writes validates against the schema: a plain run from labels and a joint
/// refinement (a run with detection, the elevation correction and the detector's options, is
/// validated in `first_hour.rs`); tracks.csv has the documented header; a refused session's
/// summary.csv row and the header are the documented ones.
#[test]
fn calibrate_output_matches_the_schema_and_the_documented_headers() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let s = labelled_session(tmp.path(), 31);
    for (name, extra) in [("plain", &[][..]), ("joint", &["--joint"][..])] {
        let out = tmp.path().join(name);
        let mut args = vec!["calibrate", "--labels", "-q"];
        args.extend(extra);
        args.push("--out");
        let o = truscal(&args, &[&out, &s]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let json: Value = serde_json::from_slice(&std::fs::read(out.join("calibration.json")).expect("json"))
            .expect("JSON");
        assert_eq!(schema_errors(&json), Vec::<String>::new(), "{name}");
        assert_eq!(json["joint"].is_object(), name == "joint");
        let tracks = std::fs::read_to_string(out.join("tracks.csv")).expect("tracks.csv");
        assert_eq!(tracks.lines().next(), example("tracks.csv", None).lines().next());
    }
    // The schema allows no undocumented key: one more key fails it, by name.
    let mut json: Value =
        serde_json::from_slice(&std::fs::read(tmp.path().join("plain/calibration.json")).expect("json"))
            .expect("JSON");
    json["stages"]["pivot"]["colour"] = Value::from("red");
    let errors = schema_errors(&json);
    assert!(errors.len() == 1 && errors[0].contains("colour"), "{errors:?}");

    // summary.csv of two sessions, the second refused (its pivot poses corrupted)
    let many = tmp.path().join("many");
    std::fs::create_dir_all(&many).expect("mkdir");
    std::fs::rename(&s, many.join("a")).expect("move");
    let b = labelled_session(&many, 32);
    std::fs::rename(&b, many.join("b")).expect("move");
    corrupt_pivot(&many.join("b"));
    let out = tmp.path().join("summary");
    let o = truscal(&["calibrate", "--labels", "-q", "--out"], &[&out, &many]);
    assert_eq!(o.status.code(), Some(2), "{}", String::from_utf8_lossy(&o.stderr));
    let summary = std::fs::read_to_string(out.join("summary.csv")).expect("summary.csv");
    let documented = example("summary.csv", None);
    assert_eq!(summary.lines().next(), documented.lines().next());
    let refused = summary.lines().nth(2).expect("row b");
    let want = documented.lines().nth(2).expect("documented refused row");
    // the session's path and the figures differ; the fields around them do not
    let tail = |l: &str| l.split(',').skip(1).map(String::from).collect::<Vec<_>>();
    assert_eq!(tail(refused)[..6], tail(want)[..6], "{refused}");
    assert!(
        refused.ends_with("(poor or wrong data; accept with --accept-poor)"),
        "{refused}"
    );
}

/// evaluate's frames.csv and passes.csv headers are the documented ones.
#[test]
fn frames_csv_has_the_documented_header() {
    assert_eq!(
        frames_csv(&[]).lines().next(),
        example("frames.csv", None).lines().next()
    );
    assert_eq!(
        truscal_pipeline::label::compare::passes_csv(&[]).lines().next(),
        example("passes.csv", None).lines().next()
    );
}
