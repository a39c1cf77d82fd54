//! Repeatability: `truscal calibrate` (needle detection) on a rendered session writes
//! byte-identical tracks.csv and calibration.json with 1 and 2 rayon threads and across runs.

mod reliability_common;

use std::path::Path;

use reliability_common::{calibrate, render_session};
use truscal_sim::SimOptions;

/// The JSON paths (`a.b[2].c`) whose values differ between `a` and `b`.
fn differing_keys(a: &serde_json::Value, b: &serde_json::Value, at: &str, out: &mut Vec<String>) {
    use serde_json::Value;
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            for k in x.keys().chain(y.keys().filter(|k| !x.contains_key(*k))) {
                let (va, vb) = (x.get(k).unwrap_or(&Value::Null), y.get(k).unwrap_or(&Value::Null));
                differing_keys(va, vb, &format!("{at}.{k}"), out);
            }
        }
        (Value::Array(x), Value::Array(y)) if x.len() == y.len() => {
            for (i, (va, vb)) in x.iter().zip(y).enumerate() {
                differing_keys(va, vb, &format!("{at}[{i}]"), out);
            }
        }
        _ if a != b => out.push(at.to_string()),
        _ => {}
    }
}

/// The first differing line of two text files.
fn first_difference(a: &[u8], b: &[u8]) -> String {
    let (a, b) = (String::from_utf8_lossy(a), String::from_utf8_lossy(b));
    a.lines()
        .zip(b.lines())
        .enumerate()
        .find(|(_, (x, y))| x != y)
        .map_or_else(
            || format!("{} vs {} lines", a.lines().count(), b.lines().count()),
            |(i, (x, y))| format!("line {}: {x:?} vs {y:?}", i + 1),
        )
}

#[test]
fn calibrate_is_repeatable_across_threads_and_runs() {
    let session = render_session(
        "repeatability-session",
        &SimOptions {
            seed: 61,
            ..SimOptions::default()
        },
    );
    let tmp = tempfile::tempdir().expect("tempdir");
    let runs = [("1 thread", "1"), ("2 threads", "2"), ("2 threads again", "2")];
    let outputs: Vec<(Vec<u8>, Vec<u8>)> = runs
        .iter()
        .enumerate()
        .map(|(i, (what, threads))| {
            let out = tmp.path().join(format!("out{i}"));
            let o = calibrate(&session, &out, &[], &[("RAYON_NUM_THREADS", threads)]);
            assert!(
                o.status.success(),
                "{what}: {}",
                String::from_utf8_lossy(&o.stderr)
            );
            let read = |name: &str| std::fs::read(Path::new(&out).join(name)).expect("output");
            (read("tracks.csv"), read("calibration.json"))
        })
        .collect();
    let (tracks0, json0) = &outputs[0];
    // The runs calibrated from detections: most frames found.
    let text = String::from_utf8_lossy(tracks0);
    let found = text.lines().skip(1).filter(|l| !l.contains(",,,")).count();
    assert!(
        found * 10 >= text.lines().count() * 9,
        "{found} detections of {}",
        text.lines().count() - 1
    );
    for ((what, _), (tracks, json)) in runs.iter().zip(&outputs).skip(1) {
        assert!(
            tracks == tracks0,
            "tracks.csv, {what} vs 1 thread: {}",
            first_difference(tracks0, tracks)
        );
        if json != json0 {
            let (a, b): (serde_json::Value, serde_json::Value) = (
                serde_json::from_slice(json0).expect("json"),
                serde_json::from_slice(json).expect("json"),
            );
            let mut keys = Vec::new();
            differing_keys(&a, &b, "", &mut keys);
            panic!("calibration.json, {what} vs 1 thread: keys differ: {keys:?}");
        }
    }
}
