//! `truscal label`'s server over raw HTTP: only the page, its files, the frames and same-origin
//! label changes are answered; paths out of the folder (`..`, absolute, symbolic links out of
//! it) and requests from other origins are refused and change nothing; a server killed
//! mid-save leaves labels.csv as it was before the change or after it, never a part; a second
//! pass saved with --labels-out is compared with the first by `truscal evaluate
//! --compare-labels`.

mod label_common;

use std::os::unix::fs::symlink;
use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use label_common::{get, post, raw, rows, sim_copy, state, try_post, LabelServer};
use serde_json::json;

/// A copy of fixtures/sim with a file and a link beside and inside it that lead out of it.
fn folder_with_ways_out() -> (tempfile::TempDir, std::path::PathBuf) {
    let (tmp, dir) = sim_copy(false);
    std::fs::write(tmp.path().join("secret.png"), b"not for the page").expect("write");
    symlink(tmp.path().join("secret.png"), dir.join("S/evil.png")).expect("symlink");
    symlink(tmp.path(), dir.join("S/up")).expect("symlink");
    (tmp, dir)
}

#[test]
fn frames_are_served_and_paths_out_of_the_folder_refused() {
    let (_tmp, dir) = folder_with_ways_out();
    let server = LabelServer::start(&dir, &["--quiet"]);
    let port = server.port;
    let frame = get(port, "/frames/S/clean_00.png");
    assert_eq!(frame.status, 200, "{}", frame.text());
    assert_eq!(frame.header("content-type"), Some("image/png"));
    let want = std::fs::read(dir.join("S/clean_00.png")).expect("read");
    assert!(frame.body == want, "the frame's bytes as on disk");
    // the page and its files, with a policy that allows nothing but the server itself
    for (path, kind) in [
        ("/", "text/html"),
        ("/app.js", "text/javascript"),
        ("/app.css", "text/css"),
    ] {
        let a = get(port, path);
        assert_eq!(a.status, 200, "{path}");
        assert!(
            a.header("content-type").is_some_and(|t| t.starts_with(kind)),
            "{path}"
        );
        let csp = a.header("content-security-policy").unwrap_or_default();
        assert!(
            csp.contains("default-src 'none'") && csp.contains("script-src 'self'"),
            "{csp}"
        );
        // no CDN: nothing the page loads comes from another host
        let text = a.text();
        assert!(
            !text.contains("http://") && !text.contains("https://"),
            "{path} names another host"
        );
    }
    let refused = [
        ("/frames/../session.toml", 403),
        ("/frames/S/../../secret.png", 403),
        ("/frames/%2e%2e/secret.png", 403),
        ("/frames/S/%2E%2E%2F..%2Fsecret.png", 403),
        ("/frames//etc/passwd", 403),
        ("/frames/%2Fetc%2Fpasswd", 403),
        ("/frames/S%5C..%5C..%5Csecret.png", 403),
        // symbolic links out of the folder
        ("/frames/S/evil.png", 403),
        ("/frames/S/up/secret.png", 403),
        // inside, but not a frame
        ("/frames/session.toml", 404),
        ("/frames/S/missing.png", 404),
        ("/session.toml", 404),
        ("/../secret.png", 404),
        ("/frames/S/clean_00.png%00", 400),
    ];
    for (path, status) in refused {
        let a = get(port, path);
        assert_eq!(a.status, status, "GET {path}: {}", a.text());
        assert!(
            !a.text().contains("not for the page"),
            "GET {path} leaked the file"
        );
    }
    // an absolute request target (a proxy's form) is no way around it
    let a = raw(
        port,
        &format!("GET http://127.0.0.1:{port}/frames/../session.toml HTTP/1.1\r\nHost: 127.0.0.1:{port}"),
        b"",
    );
    assert!(a.status >= 400, "{} {}", a.status, a.text());
    // another Host (a name of another site bound to 127.0.0.1 by its DNS): refused
    let a = raw(port, "GET /api/state HTTP/1.1\r\nHost: evil.example", b"");
    assert_eq!(a.status, 403, "{}", a.text());
    let a = raw(
        port,
        &format!("PUT /api/label HTTP/1.1\r\nHost: 127.0.0.1:{port}"),
        b"{}",
    );
    assert_eq!(a.status, 405, "{}", a.text());
    let a = raw(
        port,
        &format!("DELETE /frames/S/clean_00.png HTTP/1.1\r\nHost: 127.0.0.1:{port}"),
        b"",
    );
    assert_eq!(a.status, 405, "{}", a.text());
    // the refused link is listed as a frame that cannot be shown
    let st = state(port);
    let evil = st["frames"]
        .as_array()
        .expect("frames")
        .iter()
        .find(|f| f["rel"] == "S/evil.png");
    assert!(evil.is_some_and(|f| f["refused"].is_string()), "{evil:?}");
    assert!(std::fs::read_to_string(dir.join("S/evil.png")).is_ok_and(|t| t == "not for the page"));
}

#[test]
fn only_same_origin_json_posts_change_labels() {
    let (_tmp, dir) = sim_copy(false);
    let server = LabelServer::start(&dir, &["--quiet"]);
    let port = server.port;
    let body = json!({"kind": "point", "frame": 0, "u": 10.5, "v": 20.25}).to_string();
    let head = |extra: &str| format!("POST /api/label HTTP/1.1\r\nHost: 127.0.0.1:{port}{extra}");
    let cases = [
        ("no Origin", head("\r\nContent-Type: application/json"), 403),
        (
            "another origin",
            head("\r\nOrigin: http://evil.example\r\nContent-Type: application/json"),
            403,
        ),
        (
            "the same host on another port",
            head(&format!("\r\nOrigin: http://127.0.0.1:{}\r\nContent-Type: application/json", port ^ 1)),
            403,
        ),
        ("an opaque origin", head("\r\nOrigin: null\r\nContent-Type: application/json"), 403),
        (
            "a cross-site fetch",
            head(&format!(
                "\r\nOrigin: http://127.0.0.1:{port}\r\nSec-Fetch-Site: cross-site\r\nContent-Type: application/json"
            )),
            403,
        ),
        (
            "a form's body type",
            head(&format!("\r\nOrigin: http://127.0.0.1:{port}\r\nContent-Type: text/plain")),
            415,
        ),
    ];
    for (what, h, status) in cases {
        let a = raw(port, &h, body.as_bytes());
        assert_eq!(a.status, status, "{what}: {}", a.text());
        assert!(
            !dir.join("labels.csv").exists(),
            "{what}: a refused POST wrote labels.csv"
        );
    }
    assert_eq!(state(port)["frames"][0]["label"], serde_json::Value::Null);
    let a = post(
        port,
        "/api/label",
        &json!({"kind": "point", "frame": 0, "u": 10.5, "v": 20.25}),
    );
    assert_eq!(a.status, 200, "{}", a.text());
    assert_eq!(
        rows(&dir.join("labels.csv")),
        [[
            "S/clean_00.png".to_string(),
            "S".into(),
            "10.5".into(),
            "20.25".into()
        ]]
    );
    // bad changes are refused and change nothing
    for bad in [
        json!({"kind": "point", "frame": 999, "u": 1, "v": 2}),
        json!({"kind": "point", "frame": 1, "u": 1e300, "v": 2}),
        json!({"kind": "teleport", "frame": 1}),
    ] {
        let a = post(port, "/api/label", &bad);
        assert_eq!(a.status, 400, "{bad}: {}", a.text());
    }
    assert_eq!(rows(&dir.join("labels.csv")).len(), 1);
}

/// Rows of frames that cannot be shown (kept as they are) make the file large enough that a
/// save takes a while; the server is killed when the save's temporary file appears.
#[test]
fn a_server_killed_mid_save_leaves_the_old_or_the_new_file() {
    let (_tmp, dir) = sim_copy(false);
    let mut original = String::from("image,plane,u,v\nS/clean_00.png,S,100,50\n");
    for i in 0..60_000 {
        original += &format!("S/gone_{i:05}.png,S,{}.25,{}.75\n", 100 + i % 500, 200 + i % 300);
    }
    std::fs::write(dir.join("labels.csv"), &original).expect("write");
    let row0 = |u: usize| format!("\nS/clean_00.png,S,{u},50\n");
    let (mut old_kept, mut new_kept) = (0, 0);
    let mut partial = Vec::new();
    let mut u = 100;
    for round in 0..3 {
        let mut server = LabelServer::start(&dir, &["--quiet"]);
        let names = || -> Vec<String> {
            std::fs::read_dir(&dir)
                .expect("dir")
                .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
                .collect()
        };
        // an earlier round's temporary file was removed when the server started
        assert!(
            !names().iter().any(|n| n.ends_with(".tmp")),
            "round {round}: {:?}",
            names()
        );
        let pid = server.child.id() as libc::pid_t;
        let hit = Arc::new(AtomicBool::new(false));
        let stop = Arc::new(AtomicBool::new(false));
        let watcher = {
            let (dir, hit, stop) = (dir.clone(), hit.clone(), stop.clone());
            std::thread::spawn(move || loop {
                if stop.load(Ordering::SeqCst) {
                    return;
                }
                let Ok(rd) = std::fs::read_dir(&dir) else { continue };
                let saving = rd.flatten().any(|e| {
                    let n = e.file_name().to_string_lossy().into_owned();
                    n.starts_with(".labels.csv.") && !n.starts_with(".labels.csv.bak.") && n.ends_with(".tmp")
                });
                if saving {
                    // SAFETY: kill(2) on the pid of our own child process.
                    unsafe { libc::kill(pid, libc::SIGKILL) };
                    hit.store(true, Ordering::SeqCst);
                    return;
                }
            })
        };
        let mut before = std::fs::read_to_string(dir.join("labels.csv")).expect("read");
        for _ in 0..1000 {
            let next = u + 1;
            let change = json!({"kind": "point", "frame": 0, "u": next, "v": 50});
            // (no answer: the server was killed)
            let answered = try_post(server.port, "/api/label", &change).is_ok_and(|a| a.status == 200);
            if !answered {
                break;
            }
            u = next;
            before = std::fs::read_to_string(dir.join("labels.csv")).expect("read");
            assert!(before.contains(&row0(u)));
        }
        stop.store(true, Ordering::SeqCst);
        watcher.join().expect("watcher");
        assert!(hit.load(Ordering::SeqCst), "round {round}: no save was caught");
        server.kill();
        let after = std::fs::read_to_string(dir.join("labels.csv")).expect("read");
        let newer = before.replace(&row0(u), &row0(u + 1));
        if after == before {
            // the kill came before the rename: the save's temporary file is still there, the
            // part of the new file written by then
            let temps: Vec<u64> = std::fs::read_dir(&dir)
                .expect("dir")
                .flatten()
                .filter(|e| e.file_name().to_string_lossy().ends_with(".tmp"))
                .map(|e| e.metadata().map_or(0, |m| m.len()))
                .collect();
            assert!(
                !temps.is_empty(),
                "round {round}: the old file and no temporary file"
            );
            partial.push(format!("{} of {} bytes", temps[0], newer.len()));
            old_kept += 1;
        } else {
            assert!(
                after == newer,
                "round {round}: labels.csv is neither the old nor the new file ({} bytes)",
                after.len()
            );
            new_kept += 1;
            u += 1;
        }
        // the backup is the file as it was before the first run
        assert!(std::fs::read_to_string(dir.join("labels.csv.bak")).is_ok_and(|b| b == original));
    }
    // the next run starts from the file the kill left, and removes the temporary file
    let server = LabelServer::start(&dir, &["--quiet"]);
    assert_eq!(state(server.port)["frames"][0]["label"]["u"], json!(u as f64));
    println!(
        "killed mid-save 3 times: the old file kept {old_kept} times (temporary file left: {}), the new one {new_kept}",
        partial.join(", ")
    );
}

#[test]
fn a_second_pass_is_compared_with_the_first() {
    let (tmp, dir) = sim_copy(true);
    let first = rows(&dir.join("labels.csv"));
    let server = LabelServer::start(&dir, &["--quiet", "--labels-out", "second.csv"]);
    let st = state(server.port);
    // the second pass starts empty on the first pass's frames
    assert!(st["frames"]
        .as_array()
        .expect("frames")
        .iter()
        .all(|f| f["label"].is_null()));
    assert_eq!(st["frames"][0]["rel"], "S/clean_00.png");
    let f = |i: usize| -> (f64, f64) { (first[i][2].parse().expect("u"), first[i][3].parse().expect("v")) };
    let (u0, v0) = f(0);
    let (u2, v2) = f(2);
    for change in [
        json!({"kind": "point", "frame": 0, "u": u0 + 3.0, "v": v0 + 4.0}),
        json!({"kind": "point", "frame": 2, "u": u2 - 3.0, "v": v2 - 4.0}),
        json!({"kind": "no-needle", "frame": 1}),
    ] {
        assert_eq!(post(server.port, "/api/label", &change).status, 200);
    }
    drop(server);
    assert_eq!(rows(&dir.join("labels.csv")), first, "labels.csv is not touched");
    assert_eq!(rows(&dir.join("second.csv")).len(), 3);
    let out = tmp.path().join("cmp");
    let run = Command::new(env!("CARGO_BIN_EXE_truscal"))
        .args(["evaluate", "--compare-labels", "second.csv", "--out"])
        .arg(&out)
        .arg(&dir)
        .output()
        .expect("run truscal evaluate");
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let row = |plane: &str, header: &str| -> Vec<String> {
        let mut lines = stdout.lines().skip_while(|l| !l.starts_with(header));
        lines
            .find(|l| l.split_whitespace().next() == Some(plane))
            .unwrap_or_else(|| panic!("no {plane} row after {header} in\n{stdout}"))
            .split_whitespace()
            .map(str::to_string)
            .collect()
    };
    // plane, both, both-none, one-needle, first-only, second-only
    assert_eq!(
        row("S", "plane  both")[1..],
        ["2", "0", "0", "18", "0"],
        "{stdout}"
    );
    assert_eq!(
        row("T", "plane  both")[1..],
        ["0", "0", "1", "19", "0"],
        "{stdout}"
    );
    // two points 5 px apart; S pixels are 0.1 mm
    assert_eq!(
        row("S", "plane  median_px")[1..],
        ["5.000", "5.000", "5.00", "0.500", "0.500"],
        "{stdout}"
    );
    let csv = std::fs::read_to_string(out.join("passes.csv")).expect("passes.csv");
    assert!(csv.starts_with(
        "stage,image,plane,outcome,first_u,first_v,second_u,second_v,distance_px,distance_mm\n"
    ));
    let both: Vec<Vec<&str>> = csv
        .lines()
        .map(|l| l.split(',').collect())
        .filter(|r: &Vec<&str>| r[3] == "both")
        .collect();
    assert_eq!(both.len(), 2, "{csv}");
    for r in &both {
        let (px, mm): (f64, f64) = (r[8].parse().expect("px"), r[9].parse().expect("mm"));
        assert!((px - 5.0).abs() < 1e-9 && (mm - 0.5).abs() < 1e-9, "{r:?}");
    }
    assert_eq!(
        csv.lines().filter(|l| l.contains(",T,one-needle,")).count(),
        1,
        "{csv}"
    );
}
