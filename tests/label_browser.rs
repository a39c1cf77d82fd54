//! `truscal label` end to end in a real headless Chromium: points placed with mouse events
//! (also zoomed and panned), a proposal accepted with a key, a frame marked "no needle", a
//! change undone; after a reload the page and labels.csv hold exactly those rows. Then the
//! labelling speed when accepting every proposal of fixtures/sim (printed, not asserted).
//!
//! Chromium is `/usr/bin/chromium` (`.ci/run` installs it); without it the tests say so and
//! pass, except under CI, where they fail.

mod label_common;

use std::time::{Duration, Instant};

use label_common::{chromium, rows, sim_copy, state, Browser, LabelServer};
use serde_json::Value;

/// The browser, or `None` (with a note) where it is not installed outside CI.
fn browser() -> Option<Browser> {
    match chromium() {
        Some(c) => Some(Browser::launch(&c, 1200, 800)),
        None if std::env::var_os("CI").is_some() => panic!("/usr/bin/chromium is missing under CI"),
        None => {
            println!("note: /usr/bin/chromium not found: the page was not tested in a browser");
            None
        }
    }
}

/// The label of frame `i` as the page holds it.
fn page_label(b: &mut Browser, i: usize) -> Value {
    b.eval(&format!("truscal.labels()[{i}]"))
}

/// The number as labels.csv writes it (Rust's shortest round-trip form).
fn num(v: &Value) -> String {
    v.as_f64().expect("a number").to_string()
}

#[test]
fn marks_accepts_and_undoes_then_reloads_to_the_same_labels() {
    let Some(mut b) = browser() else { return };
    let (_tmp, dir) = sim_copy(false);
    let server = LabelServer::start(&dir, &["--quiet"]);
    let st = state(server.port);
    let frames = st["frames"].as_array().expect("frames");
    // no labels.csv: the frames are S/ then T/ by name
    assert_eq!(frames[0]["rel"], "S/clean_00.png");
    assert_eq!(frames[1]["rel"], "S/clean_01.png");
    let proposal1 = frames[1]["proposal"]["uv"].clone();
    assert!(
        proposal1.is_array(),
        "S/clean_01.png has a proposal: {}",
        frames[1]
    );

    b.navigate(&server.url());
    b.settle();
    assert_eq!(b.eval("truscal.frame()"), 0);

    // frame 0: a click at image pixel (400.25, 300.5) places the axis point there
    let (x, y) = b.screen_of(400.25, 300.5);
    b.click(x, y);
    b.settle();
    let scale = b.eval("truscal.view().scale").as_f64().expect("scale");
    let l = page_label(&mut b, 0);
    assert_eq!(l["kind"], "point", "{l}");
    // a click lands within half a screen pixel of the point aimed at (the mouse is at a whole
    // CSS pixel; the page rounds to 0.01 px)
    let tol = 0.5 / scale + 0.006;
    assert!(
        (l["u"].as_f64().expect("u") - 400.25).abs() <= tol,
        "{l} (scale {scale})"
    );
    assert!((l["v"].as_f64().expect("v") - 300.5).abs() <= tol, "{l}");

    // zoom in with the wheel and correct the point: the mapping follows the zoom
    let (x, y) = b.screen_of(420.0, 320.0);
    b.wheel(x, y, -600.0);
    let zoomed = b.eval("truscal.view().scale").as_f64().expect("scale");
    assert!(zoomed > 2.0 * scale, "the wheel zooms: {scale} -> {zoomed}");
    // a drag pans and places nothing
    let ox = b.eval("truscal.view().ox").as_f64().expect("ox");
    b.drag((x, y), (x - 120.0, y - 40.0));
    let panned = b.eval("truscal.view().ox").as_f64().expect("ox");
    assert!(
        (panned - (ox - 120.0)).abs() < 1.0,
        "the drag pans: {ox} -> {panned}"
    );
    b.settle();
    assert_eq!(page_label(&mut b, 0), l, "a drag is not a click");
    let (x, y) = b.screen_of(420.0, 320.0);
    b.click(x, y);
    b.settle();
    let l0 = page_label(&mut b, 0);
    let tol = 0.5 / zoomed + 0.006;
    assert!(
        (l0["u"].as_f64().expect("u") - 420.0).abs() <= tol,
        "{l0} (scale {zoomed})"
    );
    assert!((l0["v"].as_f64().expect("v") - 320.0).abs() <= tol, "{l0}");

    // skip on; accept frame 1's proposal with a key; frame 2: no needle
    b.key("s");
    b.settle();
    assert_eq!(b.eval("truscal.frame()"), 1);
    b.key("a");
    b.settle();
    assert_eq!(b.eval("truscal.frame()"), 2, "accepting moves on");
    b.key("x");
    b.settle();
    assert_eq!(b.eval("truscal.frame()"), 3);
    // frame 3 (still zoomed and panned as frame 0 was: the key 0 fits it): a point, undone
    b.key("0");
    b.settle();
    let fitted = b.eval("truscal.view()");
    // the whole image in view again (the canvas may have changed height with the status line)
    let fit_scale = fitted["scale"].as_f64().expect("scale");
    assert!(
        (fit_scale / scale - 1.0).abs() < 0.05,
        "{fitted} (first fit: {scale})"
    );
    assert!(
        fitted["ox"].as_f64() >= Some(0.0) && fitted["oy"].as_f64() >= Some(0.0),
        "{fitted}"
    );
    let (x, y) = b.screen_of(300.0, 200.0);
    b.click(x, y);
    b.settle();
    assert_eq!(page_label(&mut b, 3)["kind"], "point");
    b.key("z");
    b.settle();
    assert_eq!(page_label(&mut b, 3), Value::Null, "undo takes the point back");

    let expected = vec![
        [
            "S/clean_00.png".to_string(),
            "S".into(),
            num(&l0["u"]),
            num(&l0["v"]),
        ],
        [
            "S/clean_01.png".into(),
            "S".into(),
            num(&proposal1[0]),
            num(&proposal1[1]),
        ],
        ["S/clean_02.png".into(), "S".into(), String::new(), String::new()],
    ];
    assert_eq!(rows(&dir.join("labels.csv")), expected);
    assert!(
        !dir.join("labels.csv.bak").exists(),
        "no file before the run: no backup"
    );

    // a reload shows the saved labels, at the frame it was on
    b.eval("window.before_reload = 1");
    b.call("Page.reload", serde_json::json!({}));
    b.wait_for(
        "!window.before_reload && window.truscal && truscal.ready",
        Duration::from_secs(20),
    );
    assert_eq!(b.eval("truscal.frame()"), 3);
    let labels = b.eval("truscal.labels()");
    let labels = labels.as_array().expect("labels");
    assert_eq!(labels[0], l0);
    assert_eq!(labels[1]["u"], proposal1[0]);
    assert_eq!(labels[1]["v"], proposal1[1]);
    assert_eq!(labels[2]["kind"], "none");
    assert_eq!(labels.iter().filter(|l| !l.is_null()).count(), 3, "{labels:?}");
    assert_eq!(
        rows(&dir.join("labels.csv")),
        expected,
        "a reload changes nothing"
    );
}

/// Accepting every proposal of fixtures/sim with one key each, waiting for each frame to be
/// drawn as a person would: every row is the detector's proposal; the rate is printed.
#[test]
fn accepting_proposals_takes_one_key_per_frame() {
    let Some(mut b) = browser() else { return };
    let (_tmp, dir) = sim_copy(false);
    let server = LabelServer::start(&dir, &["--quiet"]);
    let st = state(server.port);
    let frames = st["frames"].as_array().expect("frames").clone();
    b.navigate(&server.url());
    b.settle();
    let started = Instant::now();
    for i in 0..frames.len() {
        assert_eq!(b.eval("truscal.frame()"), i);
        b.key("a");
        b.settle();
    }
    let secs = started.elapsed().as_secs_f64();
    let got = rows(&dir.join("labels.csv"));
    assert_eq!(got.len(), frames.len());
    for (row, f) in got.iter().zip(&frames) {
        let uv = &f["proposal"]["uv"];
        let want = if uv.is_null() {
            [String::new(), String::new()]
        } else {
            [num(&uv[0]), num(&uv[1])]
        };
        assert_eq!(row[0], f["image"].as_str().expect("image"));
        assert_eq!(row[2..], want, "{}", f["rel"]);
    }
    println!(
        "labelling speed: {} frames accepted in {secs:.2} s, {:.0} frames/min, 1 keystroke per frame",
        frames.len(),
        frames.len() as f64 / secs * 60.0
    );
}
