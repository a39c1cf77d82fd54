//! `report.html`: a self-contained calibration report (inline SVG plots and `data:` PNG
//! thumbnails, no scripts, no network), deterministic (no dates: the same run gives the same
//! bytes).
//!
//! Contents, each table and figure with a stable `id`:
//! - header: session folder, stage and frame counts, warnings (`id="warnings"`, collapsible;
//!   its count `id="warning-count"`);
//! - for a refused calibration (`id="refused"`): why, every stage's RMS
//!   (`table-refused-stages`) and the failed stage's residuals (`table-refused-residuals`);
//! - the checks the run failed (`id="failed-checks"`, see [`crate::checks`]);
//! - calibrated parameters (`table-parameters`: `P_t(0)`, `v_n` in `R`; `v_p`, `n`, `c0` in
//!   `L`) and `L_T_S(0,0)`, `L_T_T(0,0)` as 4x4 matrices with their spacing
//!   (`table-image-to-flange`, `table-image-to-flange-S`, `-T`);
//! - the seed paper's tables: (a) `table-initial-accuracy` (and `table-initial-truth` for
//!   simulated sessions), (b) `table-motion-fitting` (and `table-motion-truth`), (c)
//!   `table-system-error` (per validation state and "all states");
//! - robustness: `table-cross-validation` (leave-one-out prediction error and parameter
//!   spread per stage) and `table-outliers` (every stage's rejected observations: frame,
//!   pixel, residual in mm and px, and why);
//! - predicted uncertainty: `table-uncertainty` (95 % radius and principal 1-sigma of a pixel
//!   mapped to the base at the centre and corners of each plane) and
//!   `table-uncertainty-parameters` (the main parameters' 1-sigma, the variance factors), each
//!   "at the sequential solution" and, when the joint refinement ran, "after joint refinement";
//! - figures: `plot-needle-translation`, `plot-probe-translation`, `plot-probe-rotation`,
//!   `plot-validation-errors`; outliers are red crosses;
//! - `thumbnails`: frames with the detection marked, worst residual first.
//!
//! Millimetres are shown with 3 decimals (`format!("{:.3}")`), proportions with 4, angles in
//! degrees with 3.

mod chart;
mod evaluation;
mod html;
mod plots;
mod robustness;
mod tables;
mod thumbs;
mod uncertainty;

use std::fmt::Write as _;

pub use evaluation::evaluation_figure;

use crate::error::PipelineError;
use crate::run::RunOutput;
use crate::session::StageKind;
use html::{esc, mm};

/// Options of [`render_report`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ReportOptions {
    /// Number of frame thumbnails (worst residuals first); 0 for none. Default 12.
    pub thumbnails: usize,
    /// Side of each square thumbnail, px (clamped to 16..=1024). Default 160.
    pub thumbnail_px: u32,
}

impl Default for ReportOptions {
    fn default() -> Self {
        Self {
            thumbnails: 12,
            thumbnail_px: 160,
        }
    }
}

/// The `id`s of the tables every report has.
pub const TABLE_IDS: [&str; 9] = [
    "table-parameters",
    "table-image-to-flange",
    "table-initial-accuracy",
    "table-motion-fitting",
    "table-system-error",
    "table-cross-validation",
    "table-outliers",
    "table-uncertainty",
    "table-uncertainty-parameters",
];

/// The `id`s of the figures every report has (a figure whose data is missing holds a note).
pub const PLOT_IDS: [&str; 4] = [
    "plot-needle-translation",
    "plot-probe-translation",
    "plot-probe-rotation",
    "plot-validation-errors",
];

const STYLE: &str = r#"
:root { --ink: #222; --muted: #666; --rule: #ccc; --band: #f4f6f8; --bad: #b3261e; }
* { box-sizing: border-box; }
body { font: 14px/1.45 -apple-system, "Segoe UI", "DejaVu Sans", Helvetica, Arial, sans-serif;
  color: var(--ink); margin: 0; background: #fff; }
main { max-width: 1000px; margin: 0 auto; padding: 24px 28px 48px; }
h1 { font-size: 24px; margin: 0 0 6px; }
h2 { font-size: 18px; margin: 32px 0 10px; padding-bottom: 4px; border-bottom: 2px solid var(--rule); }
h3 { font-size: 15px; margin: 20px 0 6px; }
code, .mono { font-family: "DejaVu Sans Mono", Menlo, Consolas, monospace; font-size: 13px; }
.meta { color: var(--muted); margin: 2px 0; }
.meta b { color: var(--ink); font-weight: 600; }
.badge { display: inline-block; padding: 1px 8px; border-radius: 10px; background: var(--band); }
.badge.warn { background: #fdecea; color: var(--bad); }
#refused { border: 2px solid var(--bad); border-radius: 4px; padding: 4px 14px; margin: 16px 0; }
#refused h2, #failed-checks h2 { color: var(--bad); border: none; margin-top: 8px; }
#failed-checks { border: 2px solid var(--bad); border-radius: 4px; padding: 4px 14px; margin: 16px 0; }
.refused { font-weight: 600; color: var(--bad); }
table { border-collapse: collapse; margin: 8px 0 16px; width: 100%; }
caption { text-align: left; font-weight: 600; padding: 4px 0 6px; }
th, td { padding: 4px 8px; border-bottom: 1px solid #e3e3e3; text-align: right; vertical-align: top; }
th[scope=row], td:first-child { text-align: left; }
thead th { background: var(--band); border-bottom: 1px solid var(--rule); text-align: right; }
thead th:first-child { text-align: left; }
tfoot th, tfoot td { font-weight: 700; border-top: 2px solid var(--rule); }
th[scope=row] { white-space: nowrap; }
#table-motion-fitting td:nth-child(2), #table-motion-fitting td:nth-child(6) { white-space: nowrap; }
#table-parameters th, #table-parameters td { text-align: left; }
#table-initial-accuracy td:last-child, #table-motion-fitting td:last-child,
#table-initial-truth td:last-child, #table-initial-truth thead th:last-child,
#table-motion-truth td:last-child, #table-motion-truth thead th:last-child,
#table-cross-validation td:last-child, #table-cross-validation thead th:last-child,
#table-outliers td:last-child, #table-outliers thead th:last-child,
#table-uncertainty-parameters td:last-child, #table-uncertainty-parameters thead th:last-child,
#table-initial-accuracy thead th:last-child, #table-motion-fitting thead th:last-child { text-align: left; }
.matrices { display: flex; flex-wrap: wrap; gap: 24px; }
table.matrix { width: auto; font-family: "DejaVu Sans Mono", Menlo, Consolas, monospace; font-size: 13px;
  border-left: 2px solid var(--ink); border-right: 2px solid var(--ink); }
table.matrix caption { font-family: -apple-system, "Segoe UI", "DejaVu Sans", Arial, sans-serif; font-size: 14px; }
table.matrix td { border: none; padding: 2px 10px; }
table.matrix tr.spacing td { font-family: -apple-system, "Segoe UI", "DejaVu Sans", Arial, sans-serif;
  text-align: left; color: var(--muted); border-top: 1px solid #e3e3e3; }
figure { margin: 12px 0 24px; break-inside: avoid; page-break-inside: avoid; }
figure svg { width: 100%; height: auto; display: block; border: 1px solid #e6e6e6; }
figcaption { color: var(--muted); font-size: 13px; margin-top: 4px; }
.note { color: var(--muted); font-style: italic; }
details { background: var(--band); padding: 6px 10px; border-radius: 4px; margin: 10px 0; }
details summary { cursor: pointer; font-weight: 600; }
details li { font-family: "DejaVu Sans Mono", Menlo, Consolas, monospace; font-size: 12px; overflow-wrap: anywhere; }
.thumbs { display: flex; flex-wrap: wrap; gap: 12px; }
.thumb { margin: 0; width: calc(var(--px) + 2px); break-inside: avoid; }
.thumb img { display: block; border: 1px solid #999; image-rendering: auto; }
.thumb figcaption { font-size: 11.5px; line-height: 1.3; color: var(--ink); }
.thumb figcaption .err { font-weight: 700; }
.thumb.outlier figcaption .err { color: var(--bad); }
@media print {
  main { max-width: none; padding: 0; }
  details { background: none; }
  details > *:not(summary) { display: block; }
  h2 { break-after: avoid; }
  table { break-inside: avoid; }
}
"#;

fn header(out: &mut String, o: &RunOutput) {
    let s = &o.session;
    let frames: usize = s.stages.iter().map(|st| st.rows.len()).sum();
    let _ = write!(
        out,
        "<header>\n<h1>truscal calibration report{}</h1>\n<p class=\"meta\"><b>Session:</b> <code>{}</code></p>\n",
        if o.refused.is_some() { ": refused" } else { "" },
        esc(&s.root.display().to_string())
    );
    let _ = writeln!(
        out,
        "<p class=\"meta\"><b>Stages:</b> {} ({} recorded states, {} track points); <b>ground truth:</b> {}</p>",
        s.stages.len(),
        frames,
        o.tracks.len(),
        if o.truth.is_some() { "truth.json compared" } else { "none" }
    );
    let sys = o.run.overall_validation();
    let _ = writeln!(
        out,
        "<p class=\"meta\"><b>System error (all states):</b> MAE {} mm, RMSE {} mm, SD {} mm over {} tips ({})</p>",
        mm(sys.mae_mm),
        mm(sys.rmse_mm),
        mm(sys.sd_mm),
        sys.n,
        esc(&crate::checks::coverage_line(&o.run.validation))
    );
    // the count once: a line without warnings, else the list's summary
    let n = o.warnings.len();
    if n == 0 {
        out.push_str(
            "<p class=\"meta\" id=\"warnings\"><b>Warnings:</b> <span class=\"badge\" id=\"warning-count\">none</span></p>\n",
        );
    } else {
        let _ = writeln!(
            out,
            "<details id=\"warnings\"><summary><span class=\"badge warn\" id=\"warning-count\">{n}</span> warning{}</summary>\n<ol>",
            if n == 1 { "" } else { "s" }
        );
        for w in &o.warnings {
            let _ = writeln!(out, "<li>{}</li>", esc(&w.to_string()));
        }
        out.push_str("</ol>\n</details>\n");
    }
    out.push_str("</header>\n");
    if let Some(r) = &o.refused {
        refusal(out, o, r);
    }
    if !o.run.failures.is_empty() {
        let _ = writeln!(
            out,
            "<section id=\"failed-checks\">\n<h2>Failed checks: do not trust this calibration as it stands</h2>\n<ol>"
        );
        for f in &o.run.failures {
            let _ = writeln!(out, "<li class=\"refused\">{}</li>", esc(&f.to_string()));
        }
        out.push_str("</ol>\n</section>\n");
    }
}

/// The refusal (`id="refused"`): why, that no calibration.json was written, every stage's RMS
/// with the one over its limit marked, and that stage's residual per observation.
fn refusal(out: &mut String, o: &RunOutput, r: &crate::run::Refusal) {
    let _ = writeln!(
        out,
        "<section id=\"refused\">\n<h2>Calibration refused</h2>\n<p class=\"refused\">{}</p>\n\
         <p>No <code>calibration.json</code> was written: stage <b>{}</b> has an RMS residual of {} mm \
         against its limit of {} mm, which points to poor or wrong data (poses, tracks, or a \
         detector that missed the needle). The figures below are those of the refused \
         calibration; rerun with <code>--accept-poor</code> to write it anyway.</p>",
        esc(&r.reason),
        esc(&r.stage),
        mm(r.rms_mm),
        mm(r.limit_mm)
    );
    let _ = writeln!(
        out,
        "<table id=\"table-refused-stages\">\n<caption>RMS residual of every stage</caption>\n\
         <thead><tr><th>Stage</th><th>Frames</th><th>Used</th><th>RMS (mm)</th><th>Max (mm)</th>\
         <th>Limit (mm)</th><th></th></tr></thead>\n<tbody>"
    );
    for st in &o.run.stages {
        let limit = r
            .limits_mm
            .iter()
            .find(|(n, _)| *n == st.name)
            .map_or(f64::NAN, |(_, l)| *l);
        let mark = if st.rms_mm.is_nan() || st.rms_mm > limit {
            "<span class=\"refused\">over the limit</span>"
        } else {
            ""
        };
        let _ = writeln!(
            out,
            "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{mark}</td></tr>",
            esc(&st.name),
            st.frames,
            st.used,
            mm(st.rms_mm),
            mm(st.max_mm),
            mm(limit)
        );
    }
    out.push_str("</tbody>\n</table>\n");
    if let Some(st) = o.run.stages.iter().find(|s| s.name == r.stage) {
        let _ = writeln!(
            out,
            "<table id=\"table-refused-residuals\">\n<caption>Residuals of stage {} (worst first)</caption>\n\
             <thead><tr><th>Frame</th><th>Residual (mm)</th><th>Kept</th></tr></thead>\n<tbody>",
            esc(&st.name)
        );
        let mut obs: Vec<_> = st.observations.iter().collect();
        obs.sort_by(|a, b| b.residual_mm.total_cmp(&a.residual_mm));
        for ob in obs {
            let _ = writeln!(
                out,
                "<tr><td>{}</td><td>{}</td><td>{}</td></tr>",
                ob.frame,
                mm(ob.residual_mm),
                if ob.inlier { "yes" } else { "outlier" }
            );
        }
        out.push_str("</tbody>\n</table>\n");
    }
    out.push_str("</section>\n");
}

fn figure(out: &mut String, id: &str, svg: Result<String, String>, caption: &str) {
    let _ = writeln!(out, "<figure id=\"{id}\">");
    match svg {
        Ok(svg) => out.push_str(&svg),
        Err(why) => {
            let _ = write!(out, "<p class=\"note\">Not drawn: {}</p>", esc(&why));
        }
    }
    let _ = writeln!(out, "\n<figcaption>{caption}</figcaption>\n</figure>");
}

fn figures(out: &mut String, o: &RunOutput) {
    out.push_str("<h2>Trajectory fits (cf. Fig. 7 of the paper)</h2>\n");
    let kinds = [
        (
            StageKind::NeedleTranslation,
            "plot-needle-translation",
            "R",
            "needle translation d_n (mm)",
            "Needle translation: the S-plane tip mapped into R while the needle advances, in \
             coordinates along and across the fitted line v<sub>n</sub> (across-line offsets \
             magnified); the along-line position against d<sub>n</sub>; residuals against d<sub>n</sub>.",
        ),
        (
            StageKind::ProbeTranslation,
            "plot-probe-translation",
            "L",
            "probe translation d_p (mm)",
            "Probe translation: the displacement d<sub>p</sub>·v<sub>p</sub> in L, in coordinates along \
             and across the fitted line v<sub>p</sub>; the along-line position against d<sub>p</sub>; \
             residuals against d<sub>p</sub>.",
        ),
    ];
    for (kind, id, frame, motor, caption) in kinds {
        let title = kind.folder();
        let _ = writeln!(out, "<h3>{title}</h3>");
        let svg = tables::stage(&o.run, title)
            .ok_or_else(|| format!("stage {title} was not run"))
            .and_then(|s| plots::translation_figure(s, frame, motor));
        figure(
            out,
            id,
            svg,
            &format!("{caption} Blue: inliers; red crosses: outliers."),
        );
    }
    out.push_str("<h3>probe-rotation</h3>\n");
    let svg = tables::stage(&o.run, "probe-rotation")
        .ok_or_else(|| "stage probe-rotation was not run".to_string())
        .and_then(plots::rotation_figure);
    figure(
        out,
        "plot-probe-rotation",
        svg,
        "Probe rotation: the T-plane points in L (at d<sub>p</sub> = 0, θ = 0) projected onto the fitted \
         circle's plane, with the circle and its centre c<sub>0</sub>; radial and axial deviations and \
         residuals against the commanded angle θ. Blue: inliers; red crosses: outliers.",
    );
    out.push_str("<h2>Validation error distribution</h2>\n");
    let fence = plots::upper_fence(
        &o.run
            .validation
            .iter()
            .flat_map(|v| v.points.iter().map(|p| p.error_mm))
            .collect::<Vec<_>>(),
    );
    let fence_text = if fence.is_finite() {
        format!("errors above Q3 + 1.5 IQR = {} mm are red crosses", mm(fence))
    } else {
        "too few errors for an outlier fence".to_string()
    };
    figure(
        out,
        "plot-validation-errors",
        plots::validation_figure(&o.run.validation),
        &format!(
            "Tip error |B_T_R P(d<sub>n</sub>) − B_T_L L_T_img(d<sub>p</sub>, θ) p| of every validation \
             frame: histogram over all states (dashed: MAE) and per state; {fence_text}."
        ),
    );
}

fn thumbnails(out: &mut String, o: &RunOutput, opts: &ReportOptions) {
    out.push_str("<h2>Frames with the largest errors</h2>\n<section id=\"thumbnails\">\n");
    if opts.thumbnails == 0 {
        out.push_str("<p class=\"note\">Thumbnails turned off.</p>\n</section>\n");
        return;
    }
    let t = thumbs::make(o, opts.thumbnails, opts.thumbnail_px);
    let px = opts.thumbnail_px.clamp(16, 1024);
    let _ = writeln!(
        out,
        "<p class=\"note\">Validation errors and stage residuals, worst first; a {crop}×{crop} px crop \
         around the detected pixel (red cross) scaled to {px}×{px} px.</p>",
        crop = thumbs::CROP_PX
    );
    let _ = writeln!(out, "<div class=\"thumbs\" style=\"--px: {px}px\">");
    for th in &t.shown {
        let c = &th.candidate;
        let class = if c.inlier { "thumb" } else { "thumb outlier" };
        let alt = format!("{} frame {} plane {}", c.stage, c.frame, c.plane);
        let _ = writeln!(
            out,
            "<figure class=\"{class}\"><img width=\"{px}\" height=\"{px}\" alt=\"{}\" \
             src=\"data:image/png;base64,{}\"><figcaption>{}<br>frame {} · plane {} · uv ({}, {})<br>\
             {}: <span class=\"err\">{} mm</span>{}</figcaption></figure>",
            esc(&alt),
            th.png_base64,
            esc(&c.stage),
            c.frame,
            c.plane,
            html::num(c.uv.0, 1),
            html::num(c.uv.1, 1),
            c.kind,
            mm(c.error_mm),
            if c.inlier { "" } else { " (outlier)" }
        );
    }
    out.push_str("</div>\n");
    if t.shown.is_empty() {
        out.push_str("<p class=\"note\">No frame could be shown.</p>\n");
    }
    if !t.skipped.is_empty() || t.not_tried > 0 {
        let _ = writeln!(
            out,
            "<details id=\"thumbnails-skipped\"{}><summary>{} frame{} could not be read</summary><ul>",
            if t.skipped.len() <= 3 { " open" } else { "" },
            t.skipped.len(),
            if t.skipped.len() == 1 { "" } else { "s" }
        );
        for s in &t.skipped {
            let _ = writeln!(out, "<li>{}</li>", esc(s));
        }
        if t.not_tried > 0 {
            let _ = writeln!(out, "<li>{} further frames not tried</li>", t.not_tried);
        }
        out.push_str("</ul></details>\n");
    }
    out.push_str("</section>\n");
}

/// The calibration report of a run as one self-contained HTML document.
///
/// Frames that cannot be read are skipped with a note in the report; a figure whose data is
/// missing holds a note instead. The output depends only on `out` and `opts` (and the frame
/// files): no dates, no randomness. Errors are reserved for future inputs; this version
/// always returns `Ok`.
pub fn render_report(out: &RunOutput, opts: &ReportOptions) -> Result<String, PipelineError> {
    let mut h = String::with_capacity(1 << 20);
    h.push_str("<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n");
    h.push_str("<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n");
    let name = out
        .session
        .root
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| out.session.root.display().to_string());
    let refused = if out.refused.is_some() { " (refused)" } else { "" };
    let _ = writeln!(
        h,
        "<title>truscal calibration report{refused}: {}</title>",
        esc(&name)
    );
    let _ = writeln!(h, "<style>{STYLE}</style>\n</head>\n<body>\n<main>");
    header(&mut h, out);
    h.push_str("<h2>Calibrated parameters</h2>\n");
    h.push_str(
        "<p class=\"note\">R: right flange (needle end-effector); L: left flange (probe end-effector); \
         image planes in mm with z = 0 in plane, pixel (u, v) at (u·s<sub>x</sub>, v·s<sub>y</sub>).</p>\n",
    );
    tables::parameters(&mut h, &out.run);
    h.push_str("<h2>Accuracy tables</h2>\n");
    tables::initial_accuracy(&mut h, &out.run, out.truth.as_ref());
    tables::motion_fitting(&mut h, &out.run, out.truth.as_ref());
    tables::system_error(&mut h, &out.run);
    h.push_str("<h2>Cross-validation and outliers</h2>\n");
    robustness::cross_validation(&mut h, &out.run);
    robustness::outliers(&mut h, &out.run);
    h.push_str("<h2>Predicted uncertainty</h2>\n");
    uncertainty::uncertainty(&mut h, &out.run);
    figures(&mut h, out);
    thumbnails(&mut h, out, opts);
    h.push_str("</main>\n</body>\n</html>\n");
    Ok(h)
}
