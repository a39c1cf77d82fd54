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
    // The detection targets (as detect/tests/accuracy.rs holds the detectors to on these
    // frames): >= 98 % of the visible needles found, median error <= 0.7 px, p95 <= 2 px,
    // per plane, and no detection in more than 2 % of the needle-free frames.
    for plane in ["S", "T"] {
        let (mut errs, mut visible, mut empty, mut false_pos) = (Vec::new(), 0, 0, 0);
        for line in labels.lines().skip(1) {
            let f: Vec<&str> = line.split(',').collect();
            if f[1] != plane {
                continue;
            }
            let found = seen.get(f[0]);
            match (f[2].parse::<f64>(), f[3].parse::<f64>()) {
                (Ok(u), Ok(v)) => {
                    visible += 1;
                    if let Some(&(du, dv)) = found {
                        errs.push((du - u).hypot(dv - v));
                    }
                }
                _ => {
                    empty += 1;
                    false_pos += usize::from(found.is_some());
                }
            }
        }
        errs.sort_by(f64::total_cmp);
        assert!(
            visible > 0 && !errs.is_empty(),
            "{plane}: {} of {visible} found",
            errs.len()
        );
        // the quantiles as detect/tests/accuracy.rs takes them (the value at rank round((n - 1) q))
        let pick = |q: f64| errs[((errs.len() as f64 - 1.0) * q).round() as usize];
        let (found, median, p95) = (errs.len(), pick(0.5), pick(0.95));
        eprintln!(
            "{plane}: {found} of {visible} found, median {median:.3} px, p95 {p95:.3} px; {false_pos} of {empty} needle-free frames with a detection"
        );
        assert!(
            found as f64 >= 0.98 * visible as f64,
            "{plane}: {found} of {visible} found"
        );
        assert!(
            median <= 0.7 && p95 <= 2.0,
            "{plane}: median {median:.3} px, p95 {p95:.3} px"
        );
        assert!(
            false_pos as f64 <= 0.02 * empty as f64,
            "{plane}: {false_pos} of {empty} needle-free frames with a detection"
        );
    }
}

/// `--stats` prints the throughput, the time shares of decode and of each plane's detection, and
/// each plane's detection time per frame against a plain copy of its frames, and the shares of
/// each detector's stages, all measured in the run (positive, and the shares add up to 100 %).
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
    // the throughput is the frames counted over the time taken, both as printed (the time
    // to 10 ms), and the frames are the fixture's 40 labelled images
    let (frames, secs, fps) = (
        number_before(" frames, needle found"),
        number_before(" s ("),
        number_before(" frames/s"),
    );
    assert_eq!(frames, 40.0, "{text}");
    // the association's time is part of the whole
    let assoc = number_before(" s of it the association");
    assert!(assoc <= secs, "{assoc} s of {secs} s in:\n{text}");
    let rate = frames / secs;
    assert!(
        (fps - rate).abs() <= rate * 0.005 / secs + 0.1,
        "{fps} frames/s printed, {frames} frames in {secs} s in:\n{text}"
    );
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
        // the ratio is the detection time over the copy's, both as printed (the copy to
        // 0.1 us, the ratio to 1x)
        let copy_us: f64 = line
            .rsplit('(')
            .next()
            .and_then(|r| r.trim_end_matches(')').trim_end_matches("us").trim().parse().ok())
            .unwrap_or_else(|| panic!("copy time in {line}"));
        let want = 1000.0 * ms / copy_us;
        assert!(
            (ratio - want).abs() <= 0.5 + want * 0.05 / copy_us,
            "{line}: {ratio}x printed, {ms} ms / {copy_us} us = {want:.1}x"
        );
        // the detector's stages, named, with shares that add up to 100 % (each rounded)
        let line = text
            .lines()
            .find(|l| l.trim_start().starts_with(&format!("{plane} stages:")))
            .unwrap_or_else(|| panic!("no {plane} stages line in:\n{text}"));
        let shares: Vec<f64> = line
            .split(',')
            .map(|item| {
                let pct = item.trim().rsplit(' ').next().expect("share");
                pct.trim_end_matches('%').parse().expect("percent")
            })
            .collect();
        let want = if plane == "S" { 3 } else { 4 };
        assert_eq!(shares.len(), want, "{line}");
        let sum: f64 = shares.iter().sum();
        assert!((sum - 100.0).abs() <= 2.0, "{line}");
    }
}

/// `truscal evaluate` on the fixtures: `frames.csv` holds every labelled image once, its labels
/// are those of labels.csv, its errors are the distances between label and detection, the
/// outcomes agree with the fields, rows run worst first per plane, and the printed found counts
/// are those of the file.
#[test]
fn evaluate_writes_every_frame_with_its_label_detection_and_error() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().join("eval");
    let o = Command::new(env!("CARGO_BIN_EXE_truscal"))
        .args(["evaluate", "fixtures/sim", "--worst", "2", "--out"])
        .arg(&out)
        .output()
        .expect("run truscal");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let stdout = String::from_utf8_lossy(&o.stdout);
    let labels = std::fs::read_to_string("fixtures/sim/labels.csv").expect("labels");
    let want: HashMap<String, Option<(f64, f64)>> = labels
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            let uv = f[2].parse::<f64>().ok().zip(f[3].parse::<f64>().ok());
            (f[0].to_string(), uv)
        })
        .collect();
    let csv = std::fs::read_to_string(out.join("frames.csv")).expect("frames.csv");
    let mut lines = csv.lines();
    assert_eq!(
        lines.next(),
        Some("stage,image,plane,outcome,label_u,label_v,u,v,error_px,error_mm,chosen")
    );
    let num = |s: &str| s.parse::<f64>().ok();
    let mut seen = HashMap::new();
    let mut found: HashMap<String, usize> = HashMap::new();
    let mut last_err: HashMap<String, f64> = HashMap::new();
    for l in lines {
        let f: Vec<&str> = l.split(',').collect();
        assert_eq!(f.len(), 11, "{l}");
        let image = f[1].to_string();
        let label = num(f[4]).zip(num(f[5]));
        let det = num(f[6]).zip(num(f[7]));
        assert_eq!(label, want[&image], "{image}: label as in labels.csv");
        assert!(
            image.starts_with(&format!("{}/", f[2])),
            "{image} in plane {}",
            f[2]
        );
        let outcome = match (label.is_some(), det.is_some()) {
            (true, true) => "hit",
            (true, false) => "miss",
            (false, true) => "false-positive",
            (false, false) => "empty",
        };
        assert_eq!(f[3], outcome, "{l}");
        if let (Some(a), Some(b)) = (label, det) {
            let e = num(f[8]).expect("error_px");
            assert!((e - (a.0 - b.0).hypot(a.1 - b.1)).abs() < 1e-9, "{l}");
            // hits run by decreasing error within a plane (after misses and false positives)
            let prev = last_err.insert(f[2].to_string(), e).unwrap_or(f64::INFINITY);
            assert!(e <= prev, "{l}: not worst first");
            *found.entry(f[2].to_string()).or_default() += 1;
        } else {
            assert!(f[8].is_empty(), "{l}");
        }
        assert!(seen.insert(image.clone(), ()).is_none(), "{image} twice");
    }
    assert_eq!(seen.len(), want.len(), "every labelled image once");
    // the printed table's found counts are the file's hits
    for plane in ["S", "T"] {
        let row = stdout
            .lines()
            .find(|l| l.starts_with(&format!("{plane} ")))
            .expect("table row");
        let cols: Vec<&str> = row.split_whitespace().collect();
        assert_eq!(cols[2].parse::<usize>().ok(), found.get(plane).copied(), "{row}");
    }
    let svg = std::fs::read_to_string(out.join("errors.svg")).expect("errors.svg");
    assert!(svg.starts_with("<svg") && svg.contains("S: ") && svg.contains("T: "));
    // at most --worst overlays per plane
    let overlays = std::fs::read_dir(&out)
        .expect("out dir")
        .filter(|e| {
            e.as_ref()
                .is_ok_and(|e| e.file_name().to_string_lossy().starts_with("worst_"))
        })
        .count();
    assert!((1..=4).contains(&overlays), "{overlays} overlays");
}

/// Frames that cannot be read (truncated, not an image, missing) are left out of the figures,
/// not counted as the detector's misses or its correct "not found"s: the table's visible and
/// needle-free counts hold only the frames read, a line says how many were left out, and
/// `frames.csv` lists them first as `left-out`.
#[test]
fn evaluate_leaves_unreadable_frames_out_of_the_figures() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let dir = tmp.path().join("set");
    std::fs::create_dir_all(dir.join("T")).expect("mkdir");
    std::fs::copy("fixtures/sim/session.toml", dir.join("session.toml")).expect("copy");
    std::fs::copy("fixtures/sim/T/clean_00.png", dir.join("T/ok.png")).expect("copy");
    let png = std::fs::read("fixtures/sim/T/clean_01.png").expect("read");
    std::fs::write(dir.join("T/truncated.png"), &png[..png.len() / 3]).expect("write");
    std::fs::write(dir.join("T/text.png"), b"not an image").expect("write");
    let labels = std::fs::read_to_string("fixtures/sim/labels.csv").expect("labels");
    let ok = labels
        .lines()
        .find(|l| l.starts_with("T/clean_00.png,"))
        .expect("label")
        .replacen("T/clean_00.png", "T/ok.png", 1);
    let rows = format!(
        "image,plane,u,v\n{ok}\nT/truncated.png,T,300,200\nT/text.png,T,,\nT/missing.png,T,100,100\n"
    );
    std::fs::write(dir.join("labels.csv"), rows).expect("write");
    let out = tmp.path().join("eval");
    let o = Command::new(env!("CARGO_BIN_EXE_truscal"))
        .args(["evaluate", "--out"])
        .arg(&out)
        .arg(&dir)
        .output()
        .expect("run truscal");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let stdout = String::from_utf8_lossy(&o.stdout);
    let row = stdout.lines().find(|l| l.starts_with("T ")).expect("T row");
    let cols: Vec<&str> = row.split_whitespace().collect();
    // visible 1, found 1, rate 100 %, ..., needle-free 0, false-pos 0, left-out 3
    assert_eq!((cols[1], cols[2], cols[3]), ("1", "1", "100.0%"), "{row}");
    assert_eq!(&cols[cols.len() - 3..], ["0", "0", "3"], "{row}");
    assert!(stdout.contains("3 labelled frame(s) left out"), "{stdout}");
    let stderr = String::from_utf8_lossy(&o.stderr);
    for name in ["truncated.png", "text.png", "missing.png"] {
        assert!(stderr.contains(name), "no warning names {name}:\n{stderr}");
    }
    let csv = std::fs::read_to_string(out.join("frames.csv")).expect("frames.csv");
    let outcomes: Vec<(String, String)> = csv
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f[1].to_string(), f[3].to_string())
        })
        .collect();
    assert_eq!(outcomes.len(), 4, "{csv}");
    assert!(outcomes[..3].iter().all(|(_, o)| o == "left-out"), "{csv}");
    assert_eq!(outcomes[3], ("T/ok.png".to_string(), "hit".to_string()), "{csv}");
}

/// A closed stdout (`truscal evaluate ... | head -1`) ends the process by SIGPIPE, quietly, as
/// it does any Unix filter: no panic message from `println!`.
#[cfg(unix)]
#[test]
fn a_closed_stdout_ends_the_run_quietly() {
    use std::os::unix::process::ExitStatusExt;
    use std::process::Stdio;
    let tmp = tempfile::tempdir().expect("tempdir");
    let mut child = Command::new(env!("CARGO_BIN_EXE_truscal"))
        .args(["evaluate", "fixtures/sim", "--quiet", "--out"])
        .arg(tmp.path().join("eval"))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("run truscal");
    // the reader goes away before the first line (detection takes a while)
    drop(child.stdout.take());
    let o = child.wait_with_output().expect("wait");
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!stderr.contains("panicked"), "{stderr}");
    // (13: SIGPIPE on Linux and the BSDs)
    assert_eq!(o.status.signal(), Some(13), "{:?}", o.status);
}

/// A PLUS sequence whose pixel data breaks off (a recording cut short) keeps what was read:
/// exit 0, a warning naming the file and the first frame lost, the frames read with the same
/// rows as from the whole file (and an overlay each), and every frame after the break a row
/// without a score. Cut
/// inside the first frame, nothing can be salvaged: exit 2, naming the file.
#[test]
fn a_truncated_sequence_keeps_the_frames_read_before_the_break() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let full = std::path::Path::new("fixtures/plus/USTC_FrameGrabber_ProbeRotationData.igs.mha");
    let bytes = std::fs::read(full).expect("read the fixture");
    let data = bytes
        .windows(24)
        .position(|w| w == b"ElementDataFile = LOCAL\n")
        .expect("header end")
        + 24;
    // (without the imaging region, estimated from the frames read: the cut file's own would
    // differ from the whole file's a little, and so would the detections)
    let run = |input: &std::path::Path, out: &str| {
        Command::new(env!("CARGO_BIN_EXE_truscal"))
            .args([
                "detect",
                "--plane",
                "T",
                "--max-spots",
                "6",
                "--no-imaging-region",
                "--overlays",
                "--quiet",
                "--out",
            ])
            .arg(tmp.path().join(out))
            .arg(input)
            .output()
            .expect("run truscal")
    };
    let overlays = |out: &str, file: &str| {
        std::fs::read_dir(tmp.path().join(out).join("overlays").join(file))
            .map_or(0, |d| d.filter(|e| e.is_ok()).count())
    };
    let rows = |out: &str| -> Vec<Vec<String>> {
        std::fs::read_to_string(tmp.path().join(out).join("tracks.csv"))
            .expect("tracks.csv")
            .lines()
            .skip(1)
            .map(|l| l.split(',').map(str::to_string).collect())
            .collect()
    };
    let o = run(full, "full");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let whole = rows("full");
    assert_eq!(
        overlays("full", "USTC_FrameGrabber_ProbeRotationData.igs.mha"),
        200
    );
    // about a tenth of the compressed pixel data
    let cut = tmp.path().join("cut.mha");
    std::fs::write(&cut, &bytes[..data + (bytes.len() - data) / 10]).expect("write");
    let o = run(&cut, "cut");
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    assert!(
        stderr.contains("cut.mha") && stderr.contains("not read (left out)"),
        "{stderr}"
    );
    let got = rows("cut");
    let frame = |r: &Vec<String>| r[1].parse::<usize>().expect("frame");
    let lost = got
        .iter()
        .filter(|r| r[6].is_empty())
        .map(frame)
        .collect::<Vec<_>>();
    let first_lost = *lost.first().expect("some frames are lost");
    assert!(first_lost > 0 && first_lost < 199, "{first_lost}");
    assert_eq!(
        lost,
        (first_lost..200).collect::<Vec<_>>(),
        "every frame after the break, once"
    );
    assert!(
        stderr.contains(&format!("frames {first_lost} to 199")),
        "{stderr}"
    );
    let kept: Vec<&Vec<String>> = got.iter().filter(|r| frame(r) < first_lost).collect();
    let want: Vec<&Vec<String>> = whole.iter().filter(|r| frame(r) < first_lost).collect();
    assert_eq!(kept.len(), want.len());
    for (k, w) in kept.iter().zip(&want) {
        // (stage and image are the file's name)
        assert_eq!(
            (&k[1..3], &k[4..]),
            (&w[1..3], &w[4..]),
            "frames read agree with the whole file's"
        );
    }
    // cut inside the first frame: nothing to keep
    std::fs::write(&cut, &bytes[..data + 1000]).expect("write");
    let o = run(&cut, "none");
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("cut.mha"), "{stderr}");
}
