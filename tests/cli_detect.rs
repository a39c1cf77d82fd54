//! `truscal detect` on the committed labelled fixtures (a folder with labels.csv and a
//! session.toml for spacing/apex/diameter): every labelled image gets a tracks.csv row, and the
//! detections agree with the labels to within the fixture accuracy bounds.

use std::collections::HashMap;
use std::process::Command;

#[test]
fn detect_on_a_labelled_folder_writes_one_row_per_image() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().join("out");
    let o = Command::new(env!("CARGO_BIN_EXE_truscal"))
        .args(["detect", "fixtures/sim", "--quiet", "--out"])
        .arg(&out)
        .output()
        .expect("run truscal");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let labels = std::fs::read_to_string("fixtures/sim/labels.csv").expect("labels");
    let tracks = std::fs::read_to_string(out.join("tracks.csv")).expect("tracks");
    let mut seen: HashMap<String, (f64, f64)> = HashMap::new();
    let mut rows = 0;
    for line in tracks.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        rows += 1;
        if let (Ok(u), Ok(v)) = (f[4].parse::<f64>(), f[5].parse::<f64>()) {
            seen.insert(f[3].to_string(), (u, v));
        }
    }
    assert_eq!(
        rows,
        labels.lines().count() - 1,
        "one tracks.csv row per labelled image"
    );
    // Visible needles found within 5 px (the fixture set's hard cases included).
    let mut close = 0;
    let mut visible = 0;
    for line in labels.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        if let (Ok(u), Ok(v)) = (f[2].parse::<f64>(), f[3].parse::<f64>()) {
            visible += 1;
            if seen
                .get(f[0])
                .is_some_and(|&(du, dv)| (du - u).hypot(dv - v) <= 5.0)
            {
                close += 1;
            }
        }
    }
    assert!(
        close as f64 >= 0.8 * visible as f64,
        "{close} of {visible} within 5 px"
    );
}

/// `--stats` prints the throughput, the time shares of decode and of each plane's detection, and
/// each plane's detection time per frame against a plain copy of its frames, all measured in
/// the run (positive, and the shares add up to 100 %).
#[test]
fn stats_print_throughput_shares_and_the_copy_floor() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let o = Command::new(env!("CARGO_BIN_EXE_truscal"))
        .args(["detect", "fixtures/sim", "--stats", "--out"])
        .arg(tmp.path().join("out"))
        .output()
        .expect("run truscal");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    let number_before = |pat: &str| -> f64 {
        let at = text.find(pat).unwrap_or_else(|| panic!("no {pat:?} in:\n{text}"));
        let head = text[..at].trim_end();
        let start = head
            .rfind(|c: char| !(c.is_ascii_digit() || c == '.'))
            .map_or(0, |i| i + 1);
        head[start..]
            .parse()
            .unwrap_or_else(|_| panic!("no number before {pat:?} in:\n{text}"))
    };
    assert!(number_before(" frames/s") > 0.0);
    let shares = number_before("%, detect S") + number_before("%, detect T") + number_before("%\n");
    assert!(
        (shares - 100.0).abs() <= 2.0,
        "shares add to {shares} in:\n{text}"
    );
    for plane in ["S", "T"] {
        let line = text
            .lines()
            .find(|l| l.trim_start().starts_with(&format!("{plane} detection:")))
            .unwrap_or_else(|| panic!("no {plane} line in:\n{text}"));
        let words: Vec<&str> = line.split_whitespace().collect();
        let ms: f64 = words[2].parse().expect("ms per frame");
        let ratio: f64 = words[6].trim_end_matches('x').parse().expect("copy ratio");
        assert!(ms > 0.0 && ratio > 1.0, "{line}");
    }
}
