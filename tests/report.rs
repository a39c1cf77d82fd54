//! The calibration report: a simulated session calibrated from its labels, rendered to
//! `report.html`; every table and figure present, the run's numbers shown, thumbnails of the
//! worst frames embedded, deterministic output, missing frames noted instead of failing.
//!
//! Set `TRUSCAL_REPORT_KEEP=<folder>` to keep the rendered report (and the chromium
//! screenshot) for a look.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use truscal_pipeline::detection::NoProgress;
use truscal_pipeline::report::{render_report, ReportOptions};
use truscal_pipeline::run::{run_calibration, RunOptions, RunOutput, TrackSource};
use truscal_sim::SimOptions;

const TABLES: [&str; 11] = [
    "table-parameters",
    "table-image-to-flange",
    "table-image-to-flange-S",
    "table-image-to-flange-T",
    "table-initial-accuracy",
    "table-motion-fitting",
    "table-system-error",
    "table-cross-validation",
    "table-outliers",
    "table-uncertainty",
    "table-uncertainty-parameters",
];
const TRUTH_TABLES: [&str; 2] = ["table-initial-truth", "table-motion-truth"];
const PLOTS: [&str; 4] = [
    "plot-needle-translation",
    "plot-probe-translation",
    "plot-probe-rotation",
    "plot-validation-errors",
];

fn label_opts() -> RunOptions {
    RunOptions {
        tracks: TrackSource::Labels,
        ..RunOptions::default()
    }
}

/// A fresh simulated session in `dir` (removed first).
fn simulate(seed: u64, images: bool, dir: &Path) {
    let _ = std::fs::remove_dir_all(dir);
    let opts = SimOptions {
        seed,
        write_images: images,
        ..SimOptions::default()
    };
    truscal_sim::simulate_session(&opts, dir).expect("simulate");
}

/// One session with images, shared read-only by the tests (rendering frames takes seconds).
fn image_session() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("report-session-images");
        simulate(31, true, &dir);
        dir
    })
}

fn calibrate(session: &Path) -> (tempfile::TempDir, RunOutput) {
    let tmp = tempfile::tempdir().expect("tempdir");
    let out =
        run_calibration(session, &tmp.path().join("out"), &label_opts(), &NoProgress).expect("calibrate");
    (tmp, out)
}

/// The HTML of the element with `id` up to its closing tag `end` (e.g. `</table>`).
fn section<'a>(html: &'a str, id: &str, end: &str) -> &'a str {
    let key = format!("id=\"{id}\"");
    let start = html.find(&key).unwrap_or_else(|| panic!("no element with {key}"));
    let len = html[start..]
        .find(end)
        .unwrap_or_else(|| panic!("{id}: no {end}"));
    &html[start..start + len]
}

fn keep(name: &str, bytes: &[u8]) {
    if let Ok(dir) = std::env::var("TRUSCAL_REPORT_KEEP") {
        let _ = std::fs::create_dir_all(&dir);
        std::fs::write(Path::new(&dir).join(name), bytes).expect("keep a copy");
    }
}

/// Standard base64 (with padding) decoded, for checking the embedded PNGs.
fn unbase64(text: &str) -> Vec<u8> {
    let val = |c: u8| match c {
        b'A'..=b'Z' => c - b'A',
        b'a'..=b'z' => c - b'a' + 26,
        b'0'..=b'9' => c - b'0' + 52,
        b'+' => 62,
        b'/' => 63,
        _ => panic!("not base64: {c}"),
    };
    let bytes = text.as_bytes();
    assert_eq!(bytes.len() % 4, 0, "base64 length");
    let mut out = Vec::new();
    for chunk in bytes.chunks(4) {
        let pad = chunk.iter().filter(|&&c| c == b'=').count();
        let n = chunk
            .iter()
            .take(4 - pad)
            .enumerate()
            .fold(0u32, |n, (i, &c)| n | (u32::from(val(c)) << (18 - 6 * i)));
        out.extend_from_slice(&n.to_be_bytes()[1..4 - pad]);
    }
    out
}

/// The payloads of every `data:image/png;base64,` URI, in document order.
fn pngs(html: &str) -> Vec<Vec<u8>> {
    let key = "data:image/png;base64,";
    html.match_indices(key)
        .map(|(i, _)| {
            let start = i + key.len();
            let len = html[start..].find('"').expect("closing quote");
            unbase64(&html[start..start + len])
        })
        .collect()
}

/// The thumbnail captions' errors (mm), in document order.
fn shown_errors(html: &str) -> Vec<f64> {
    let key = "<span class=\"err\">";
    html.match_indices(key)
        .map(|(i, _)| {
            let start = i + key.len();
            let len = html[start..].find(" mm").expect("unit");
            html[start..start + len].parse().expect("a number")
        })
        .collect()
}

/// Without frame files: every table and figure is there with the run's numbers, and the
/// missing frames are noted, not fatal.
#[test]
fn report_shows_every_table_figure_and_the_runs_numbers() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let session = tmp.path().join("session");
    simulate(32, false, &session);
    let (_out_tmp, out) = calibrate(&session);
    let html = render_report(&out, &ReportOptions::default()).expect("a report");
    keep("report-no-images.html", html.as_bytes());

    assert!(html.starts_with("<!DOCTYPE html>") && html.trim_end().ends_with("</html>"));
    for id in TABLES.iter().chain(&TRUTH_TABLES).chain(&PLOTS) {
        assert!(html.contains(&format!("id=\"{id}\"")), "missing id {id}");
    }
    for id in PLOTS {
        assert!(
            section(&html, id, "</figure>").contains("<svg"),
            "{id} has no SVG"
        );
    }
    // Self-contained: no scripts, no external resources.
    assert!(!html.contains("<script"));
    assert!(!html.contains("src=\"http") && !html.contains("href=\"http"));

    // (c) system error: each state's and the overall figures, 3 decimals, in the table.
    let sys = section(&html, "table-system-error", "</table>");
    assert!(!out.run.validation.is_empty());
    for v in &out.run.validation {
        let needle = format!(
            "<th scope=\"row\">{}</th><td>{}</td><td>{:.3}</td><td>{:.3}</td><td>{:.3}</td>",
            v.stage, v.stats.n, v.stats.mae_mm, v.stats.rmse_mm, v.stats.sd_mm
        );
        assert!(sys.contains(&needle), "state row {needle} not in\n{sys}");
    }
    let all = out.run.overall_validation();
    let needle = format!(
        "<th scope=\"row\">all states</th><td>{}</td><td>{:.3}</td><td>{:.3}</td><td>{:.3}</td>",
        all.n, all.mae_mm, all.rmse_mm, all.sd_mm
    );
    assert!(sys.contains(&needle), "{needle} not in\n{sys}");

    // (a) pivot and registration RMS; (b) fits' RMS and proportions.
    let a = section(&html, "table-initial-accuracy", "</table>");
    let b = section(&html, "table-motion-fitting", "</table>");
    for s in &out.run.stages {
        let table = if ["pivot", "probe-init/S", "probe-init/T"].contains(&s.name.as_str()) {
            a
        } else {
            b
        };
        assert!(
            table.contains(&format!("<th scope=\"row\">{}</th>", s.name)),
            "{} has no row",
            s.name
        );
        assert!(
            table.contains(&format!("<td>{:.3}</td>", s.rms_mm)),
            "{}: RMS {:.3}",
            s.name,
            s.rms_mm
        );
        assert!(
            table.contains(&format!("<td>{} / {}</td>", s.used, s.frames)),
            "{}: used",
            s.name
        );
        for key in ["spacing_proportion", "angle_proportion"] {
            if let Some(p) = s.detail.get(key).and_then(|v| v.as_f64()) {
                assert!(table.contains(&format!("{p:.4}")), "{}: {key} {p:.4}", s.name);
            }
        }
    }
    let t = out.truth.as_ref().expect("simulated: truth compared");
    let at = section(&html, "table-initial-truth", "</table>");
    assert!(at.contains(&format!("<td>{:.3}</td>", t.tip_mm)));
    for p in t.planes.values() {
        assert!(at.contains(&format!("<td>{:.3}</td>", p.fov_max_mm)));
    }
    let bt = section(&html, "table-motion-truth", "</table>");
    assert!(bt.contains(&format!("<td>{:.3}</td>", t.needle_direction_deg)));
    assert!(bt.contains(&format!("<td>{:.3}</td>", t.rotation_center_mm)));

    // Leave-one-out cross-validation: a row per stage with its LOO RMS / max and fit RMS, and
    // the LOO error above the fit residual of the same observations in every stage.
    let cv = section(&html, "table-cross-validation", "</table>");
    assert_eq!(out.run.cross_validation.len(), out.run.stages.len());
    for c in &out.run.cross_validation {
        let needle = format!(
            "<th scope=\"row\">{}</th><td>{}</td><td>{:.3}</td><td>{:.3}</td>",
            c.stage, c.left_out, c.rms_mm, c.max_mm
        );
        assert!(cv.contains(&needle), "{needle} not in\n{cv}");
        assert!(
            c.rms_mm >= c.fit_rms_mm,
            "{}: LOO {} < fit {}",
            c.stage,
            c.rms_mm,
            c.fit_rms_mm
        );
        assert!(!c.spreads.is_empty());
    }
    // ... and in calibration.json, under each stage.
    let json = serde_json::to_value(out.run.to_json()).expect("calibration.json");
    for c in &out.run.cross_validation {
        let j = &json["stages"][&c.stage]["cross_validation"];
        assert_eq!(j["left_out"].as_u64(), Some(c.left_out as u64), "{}", c.stage);
        assert_eq!(j["rms_mm"].as_f64(), Some(c.rms_mm), "{}", c.stage);
        assert_eq!(j["errors_mm"].as_array().map(Vec::len), Some(c.left_out));
    }
    // Outliers: one row per rejected observation of every stage, with its residual.
    let outliers = section(&html, "table-outliers", "</table>");
    let rejected: Vec<(&str, &truscal_pipeline::calibrate::StageObservation)> = out
        .run
        .stages
        .iter()
        .flat_map(|s| {
            s.observations
                .iter()
                .filter(|o| !o.inlier)
                .map(move |o| (s.name.as_str(), o))
        })
        .collect();
    assert_eq!(
        outliers.matches("<tr><th scope=\"row\">").count(),
        rejected.len(),
        "{outliers}"
    );
    for (stage, o) in rejected {
        let needle = format!("<th scope=\"row\">{stage}</th><td>{}</td>", o.frame);
        assert!(outliers.contains(&needle), "{needle} not in\n{outliers}");
        assert!(outliers.contains(&format!("<td>{:.3}</td>", o.residual_mm)));
    }

    // Predicted uncertainty at the sequential solution (the default path): the tables show
    // what calibration.json holds under uncertainty.at_sequential_solution.
    assert!(out.run.joint.is_none());
    check_uncertainty(&html, &json, &["at_sequential_solution"]);
    assert!(json["uncertainty"].get("after_joint_refinement").is_none());

    // Parameters with their frames and units.
    let params = section(&html, "table-parameters", "</table>");
    let tip = out.run.calibration.needle.tip_mm;
    assert!(params.contains(&format!("({:.3}, {:.3}, {:.3})", tip.x, tip.y, tip.z)));
    let c0 = out.run.calibration.probe.rotation_center_mm;
    assert!(params.contains(&format!("({:.3}, {:.3}, {:.3})", c0.x, c0.y, c0.z)));
    let s_matrix = section(&html, "table-image-to-flange-S", "</table>");
    let m = out.run.calibration.planes[&truscal_geometry::Plane::S]
        .image_to_flange
        .0
        .to_homogeneous();
    assert!(s_matrix.contains(&format!("<td>{:.3}</td>", m[(0, 3)])));
    assert_eq!(s_matrix.matches("<tr>").count(), 4, "4x4 matrix rows");

    // Warnings: the count, once, and one line each ("none" without any).
    assert_eq!(html.matches("id=\"warning-count\"").count(), 1);
    if out.warnings.is_empty() {
        assert!(html.contains("id=\"warning-count\">none</span>"));
        assert!(!html.contains("0 warning"));
    } else {
        let warnings = section(&html, "warnings", "</details>");
        assert!(warnings.contains(&format!(
            "id=\"warning-count\">{}</span> warning",
            out.warnings.len()
        )));
        assert_eq!(warnings.matches("<li>").count(), out.warnings.len());
    }

    // No frame files: no thumbnails, a note, and the report still renders.
    assert!(pngs(&html).is_empty());
    let skipped = section(&html, "thumbnails-skipped", "</details>");
    assert!(skipped.contains("could not be read"), "{skipped}");
}

/// The uncertainty tables against calibration.json's `uncertainty.<basis>` for each of `bases`
/// (one column each, in order): every plane's centre and corners with the 95 % radius and the
/// principal 1-sigma (mm, 3 decimals), every main parameter's 1-sigma in its unit, every
/// variance factor; the captions name the bases.
fn check_uncertainty(html: &str, json: &serde_json::Value, bases: &[&str]) {
    let table = section(html, "table-uncertainty", "</table>");
    let params = section(html, "table-uncertainty-parameters", "</table>");
    let f3 = |v: &serde_json::Value| format!("{:.3}", v.as_f64().expect("a number"));
    let entries: Vec<&serde_json::Value> = bases.iter().map(|b| &json["uncertainty"][*b]).collect();
    for e in &entries {
        let label = e["basis"].as_str().expect("basis label");
        assert!(table.contains(&format!("95 % radius, {label} (mm)")), "{label}");
        assert!(params.contains(&format!("1σ {label}")), "{label}");
    }
    assert_eq!(
        entries[0]["basis"].as_str(),
        Some(if bases[0] == "at_sequential_solution" {
            "at the sequential solution"
        } else {
            "after joint refinement"
        })
    );
    let first = entries[0]["predicted_mapping_error"].as_array().expect("pixels");
    assert_eq!(first.len(), 10, "centre and 4 corners of S and T");
    assert_eq!(
        table.matches("<tr><th scope=\"row\">").count(),
        first.len(),
        "{table}"
    );
    for p in first {
        let (plane, place, extent) = (
            p["plane"].as_str().expect("plane"),
            p["place"].as_str().expect("place"),
            p["extent"].as_str().expect("extent"),
        );
        let mut needle = format!("<th scope=\"row\">{plane} {place} ({extent})</th><td>(");
        let start = table
            .find(&needle)
            .unwrap_or_else(|| panic!("{needle} not in\n{table}"));
        let line = &table[start..table[start..].find("</tr>").expect("row end") + start];
        needle.clear();
        for e in &entries {
            let q = e["predicted_mapping_error"]
                .as_array()
                .expect("pixels")
                .iter()
                .find(|q| q["plane"] == p["plane"] && q["place"] == p["place"])
                .expect("same places in every basis");
            let r = q["radius95_mm"].as_f64().expect("radius");
            assert!(r.is_finite() && r > 0.0 && r < 5.0, "{plane} {place}: radius {r}");
            let s = q["sigma_mm"].as_array().expect("sigmas");
            let _ = std::fmt::Write::write_fmt(
                &mut needle,
                format_args!(
                    "<td>{}</td><td>{}, {}, {}</td>",
                    f3(&q["radius95_mm"]),
                    f3(&s[0]),
                    f3(&s[1]),
                    f3(&s[2])
                ),
            );
        }
        assert!(
            line.ends_with(&needle),
            "{plane} {place}: {needle} not at the end of\n{line}"
        );
    }
    let main = entries[0]["main_parameter_sigma"]
        .as_array()
        .expect("main sigmas");
    for name in [
        "needle tip P_t(0)",
        "needle direction v_n",
        "S image-to-flange rotation",
        "T image-to-flange translation",
        "probe direction v_p",
        "rotation axis n",
        "rotation centre c0 (across n)",
    ] {
        assert!(main.iter().any(|m| m["parameter"] == name), "{name} missing");
    }
    for m in main {
        let mut needle = format!(
            "<th scope=\"row\">{}</th><td>{}</td>",
            m["parameter"].as_str().expect("name"),
            m["unit"].as_str().expect("unit")
        );
        for e in &entries {
            let q = e["main_parameter_sigma"]
                .as_array()
                .expect("main sigmas")
                .iter()
                .find(|q| q["parameter"] == m["parameter"])
                .expect("same parameters in every basis");
            let v = q["sigma"].as_f64().expect("sigma");
            assert!(v.is_finite() && v > 0.0, "{}: {v}", m["parameter"]);
            needle.push_str(&format!("<td>{}</td>", f3(&q["sigma"])));
        }
        assert!(params.contains(&needle), "{needle} not in\n{params}");
    }
    for kind in ["in-plane S", "in-plane T", "elevation", "pivot"] {
        let mut needle =
            format!("<th scope=\"row\">variance factor, {kind}</th><td>estimated / assumed variance</td>");
        for e in &entries {
            needle.push_str(&format!("<td>{}</td>", f3(&e["variance_factors"][kind])));
        }
        assert!(params.contains(&needle), "{needle} not in\n{params}");
    }
}

/// With `--joint`: both bases side by side, as in calibration.json, and the sequential
/// column equal to the default run's (the same sequential solution).
#[test]
fn uncertainty_tables_show_both_bases_with_joint() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let session = tmp.path().join("session");
    simulate(33, false, &session);
    let mut opts = label_opts();
    opts.calibrate.joint = Some(truscal_geometry::joint::JointOptions::default());
    opts.calibrate.cross_validate = false;
    let out = run_calibration(&session, &tmp.path().join("joint"), &opts, &NoProgress).expect("calibrate");
    assert!(out.run.joint.is_some(), "the joint refinement ran");
    let html = render_report(&out, &ReportOptions::default()).expect("a report");
    let json = serde_json::to_value(out.run.to_json()).expect("calibration.json");
    check_uncertainty(
        &html,
        &json,
        &["at_sequential_solution", "after_joint_refinement"],
    );
    let (_t, default) = calibrate(&session);
    let plain = serde_json::to_value(default.run.to_json()).expect("calibration.json");
    assert_eq!(
        plain["uncertainty"]["at_sequential_solution"]["predicted_mapping_error"],
        json["uncertainty"]["at_sequential_solution"]["predicted_mapping_error"]
    );
}

/// With frames: the default 12 thumbnails as PNG data URIs of 160x160 px, worst first, the
/// first being the largest validation error or imaged stage residual of the run.
#[test]
fn thumbnails_are_embedded_worst_first() {
    let (_tmp, out) = calibrate(image_session());
    let html = render_report(&out, &ReportOptions::default()).expect("a report");
    keep("report.html", html.as_bytes());
    let images = pngs(&html);
    assert_eq!(images.len(), 12, "default thumbnail count");
    for bytes in &images {
        let img = image::load_from_memory(bytes).expect("a PNG");
        assert_eq!((img.width(), img.height()), (160, 160));
        // The red detection cross is drawn.
        let rgb = img.to_rgb8();
        assert!(rgb.pixels().any(|p| p[0] == 255 && p[1] == 40 && p[2] == 40));
    }
    let errs = shown_errors(&html);
    assert_eq!(errs.len(), 12);
    assert!(errs.windows(2).all(|w| w[0] >= w[1]), "not worst first: {errs:?}");
    let worst_validation = out
        .run
        .validation
        .iter()
        .flat_map(|v| v.points.iter().map(|p| p.error_mm))
        .fold(0.0_f64, f64::max);
    let worst_stage = out
        .run
        .stages
        .iter()
        .flat_map(|s| {
            s.observations
                .iter()
                .filter(|o| o.image.is_some())
                .map(|o| o.residual_mm)
        })
        .fold(0.0_f64, f64::max);
    let worst = worst_validation.max(worst_stage);
    assert!(
        (errs[0] - worst).abs() < 6e-4,
        "first {} vs worst {worst:.3}",
        errs[0]
    );

    let small = ReportOptions {
        thumbnails: 3,
        thumbnail_px: 64,
    };
    let html = render_report(&out, &small).expect("a report");
    let images = pngs(&html);
    assert_eq!(images.len(), 3);
    let img = image::load_from_memory(&images[0]).expect("a PNG");
    assert_eq!((img.width(), img.height()), (64, 64));
    let none = ReportOptions {
        thumbnails: 0,
        ..ReportOptions::default()
    };
    assert!(pngs(&render_report(&out, &none).expect("a report")).is_empty());
}

/// The same session calibrated twice renders byte-identical reports.
#[test]
fn report_is_deterministic() {
    let (_a, first) = calibrate(image_session());
    let (_b, second) = calibrate(image_session());
    let opts = ReportOptions::default();
    let x = render_report(&first, &opts).expect("a report");
    let y = render_report(&first, &opts).expect("a report");
    let z = render_report(&second, &opts).expect("a report");
    assert!(x == y, "two renders of one run differ");
    assert!(x == z, "two runs of one session render differently");
}

/// Deleting the frame of the worst thumbnail: the report still renders, notes the frame, and
/// fills the thumbnails from the next candidates.
#[test]
fn missing_frame_is_noted_not_fatal() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let session = tmp.path().join("session");
    simulate(33, true, &session);
    let (_out_tmp, out) = calibrate(&session);
    let opts = ReportOptions {
        thumbnails: 4,
        thumbnail_px: 96,
    };
    let html = render_report(&out, &opts).expect("a report");
    // The first thumbnail's alt text: "<stage> frame <id> plane <P>".
    let start = html.find("alt=\"").expect("a thumbnail") + 5;
    let alt = &html[start..start + html[start..].find('"').expect("quote")];
    let parts: Vec<&str> = alt.split(' ').collect();
    assert_eq!(parts.len(), 5, "{alt}");
    let (stage_name, frame, plane) = (parts[0], parts[2].parse::<i64>().expect("frame"), parts[4]);
    let plane: truscal_geometry::Plane = plane.parse().expect("plane");
    let folder = stage_name.split('/').next().expect("stage");
    let stage = out
        .session
        .stage(stage_name)
        .or_else(|| out.session.stage(folder))
        .expect("stage");
    let rel = stage.row(frame).and_then(|r| r.image(plane)).expect("an image");
    std::fs::remove_file(stage.image_path(rel)).expect("delete the frame");

    let html = render_report(&out, &opts).expect("a missing frame does not fail the report");
    assert_eq!(pngs(&html).len(), 4, "the next frames fill in");
    assert!(
        !html.contains(&format!("alt=\"{alt}\"")),
        "the deleted frame is not shown"
    );
    let skipped = section(&html, "thumbnails-skipped", "</details>");
    assert!(
        skipped.contains(&format!("{stage_name} frame {frame} ({plane})")),
        "{skipped}"
    );
}

/// A headless browser renders the report (skipped without /usr/bin/chromium).
#[test]
fn chromium_renders_the_report() {
    let chromium = Path::new("/usr/bin/chromium");
    if !chromium.exists() {
        println!("note: /usr/bin/chromium not found: headless rendering not checked");
        return;
    }
    let (_tmp, out) = calibrate(image_session());
    let html = render_report(&out, &ReportOptions::default()).expect("a report");
    let dir = tempfile::tempdir().expect("tempdir");
    let page = dir.path().join("report.html");
    std::fs::write(&page, &html).expect("write the report");
    let shot = dir.path().join("shot.png");
    let status = Command::new(chromium)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--no-first-run",
            "--hide-scrollbars",
        ])
        .arg(format!(
            "--user-data-dir={}",
            dir.path().join("profile").display()
        ))
        .arg(format!("--screenshot={}", shot.display()))
        .arg("--window-size=1200,3000")
        .arg(format!("file://{}", page.display()))
        .output()
        .expect("run chromium");
    assert!(
        status.status.success(),
        "chromium failed: {}",
        String::from_utf8_lossy(&status.stderr)
    );
    let bytes = std::fs::read(&shot).expect("a screenshot");
    let img = image::load_from_memory(&bytes).expect("a PNG screenshot");
    assert_eq!((img.width(), img.height()), (1200, 3000));
    // Not a blank page: the tables and plots put dark pixels on it.
    let gray = img.to_luma8();
    let dark = gray.pixels().filter(|p| p[0] < 100).count();
    assert!(dark > 10_000, "only {dark} dark pixels: blank page?");
    keep("shot.png", &bytes);
}
