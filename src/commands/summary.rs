//! Human-readable summaries of a calibration run, shared by `calibrate` and `demo`, and the
//! terminal conventions of every command: lines of the program's own text fit [`WIDTH`]
//! columns (a word longer than that, such as a path, stays whole); warnings always print, on
//! stderr, and the last line of every command counts them ([`finish`]).

use std::fmt::Write as _;
use std::io::Write as _;

use truscal_pipeline::error::Warning;

use truscal_detect::stage_clock::{S_STAGES, T_STAGES};
use truscal_geometry::joint::JointReport;
use truscal_pipeline::calibrate::overall;
use truscal_pipeline::checks::coverage_line;
use truscal_pipeline::detection::DetectStats;
use truscal_pipeline::refine::{main_sigmas, variance_factors, PixelUncertainty, UncertaintyBasis};
use truscal_pipeline::run::RunOutput;

/// The terminal width the program's own lines fit.
pub const WIDTH: usize = 80;

/// `text` (one line) wrapped at spaces into lines of at most [`WIDTH`] columns; continuation
/// lines are indented by the line's own leading spaces plus `indent`. A word longer than a
/// line stays whole.
pub fn wrap(text: &str, indent: usize) -> String {
    let lead = text.len() - text.trim_start_matches(' ').len();
    let pad = " ".repeat(lead + indent);
    let mut out = String::new();
    let mut line = " ".repeat(lead);
    let mut empty = true;
    for word in text.split(' ').filter(|w| !w.is_empty()) {
        if !empty && line.chars().count() + 1 + word.chars().count() > WIDTH {
            out.push_str(&line);
            out.push('\n');
            line = pad.clone();
            empty = true;
        }
        if !empty {
            line.push(' ');
        }
        line.push_str(word);
        empty = false;
    }
    out.push_str(&line);
    out
}

/// `head` as it is, then the words of `rest` after it, wrapped into lines of at most [`WIDTH`]
/// columns that continue under the first word of `rest`.
pub fn hang(head: &str, rest: &str) -> String {
    let indent = head.chars().count() + 1;
    let mut out = head.to_string();
    let mut len = indent - 1;
    for word in rest.split_whitespace() {
        let n = word.chars().count();
        if len > indent && len + 1 + n > WIDTH {
            out.push('\n');
            out.push_str(&" ".repeat(indent - 1));
            len = indent - 1;
        }
        out.push(' ');
        out.push_str(word);
        len += 1 + n;
    }
    out
}

/// Every line of `text` wrapped with [`wrap`] (continuations indented 2 more); the final
/// newline kept.
pub fn fit(text: &str) -> String {
    let mut out: String = text
        .lines()
        .map(|l| {
            if l.chars().count() > WIDTH {
                wrap(l, 2)
            } else {
                l.to_string()
            }
        })
        .collect::<Vec<_>>()
        .join("\n");
    if text.ends_with('\n') {
        out.push('\n');
    }
    out
}

/// Prints `warnings` on stderr, at most `limit` of them and then how many more and where they
/// are all listed (`listed_in`, e.g. `calibration.json`).
pub fn print_warning_list(warnings: &[Warning], limit: usize, listed_in: &str) {
    for w in warnings.iter().take(limit) {
        eprintln!("warning: {w}");
    }
    if warnings.len() > limit {
        eprintln!(
            "warning: ... and {} more (all are listed in {listed_in})",
            warnings.len() - limit
        );
    }
}

/// The last line of every command: how many warnings it printed (stdout flushed first, so that
/// on a terminal this line comes last).
pub fn finish(warnings: usize) {
    let _ = std::io::stdout().flush();
    eprintln!("{warnings} warning(s)");
}

/// The predicted uncertainty of one basis: per plane the 95 % radius at the centre and the
/// largest at a corner, the main parameters' 1-sigma and the variance factors.
fn uncertainty(s: &mut String, basis: UncertaintyBasis, report: &JointReport, pixels: &[PixelUncertainty]) {
    let _ = writeln!(
        s,
        "\npredicted uncertainty {}\n  95% radius of a pixel mapped to the base:",
        basis.label()
    );
    let Some(cov) = report.covariance.as_ref() else {
        let _ = writeln!(s, "  no parameter covariance (singular normal matrix)");
        return;
    };
    let mut planes: Vec<_> = pixels.iter().map(|u| u.plane).collect();
    planes.dedup();
    for plane in planes {
        let of: Vec<&PixelUncertainty> = pixels.iter().filter(|u| u.plane == plane).collect();
        let centre = of
            .iter()
            .find(|u| u.place == "centre")
            .map_or(f64::NAN, |u| u.radius95_mm);
        let (corner, at) = of
            .iter()
            .filter(|u| u.place != "centre")
            .map(|u| (u.radius95_mm, u.place))
            .fold(
                (f64::NAN, "-"),
                |a, b| if a.0.is_nan() || b.0 > a.0 { b } else { a },
            );
        let _ = writeln!(
            s,
            "    {plane} plane ({}): centre {centre:.3} mm, corners up to {corner:.3} mm ({at})",
            of.first().map_or("-", |u| u.extent)
        );
    }
    let _ = writeln!(s, "  1-sigma of the main parameters:");
    for m in main_sigmas(cov) {
        let d = if m.unit == "mm/px" { 6 } else { 3 };
        let _ = writeln!(s, "    {:<36} {:>9.d$} {}", m.parameter, m.sigma, m.unit);
    }
    let f: Vec<String> = variance_factors(cov)
        .iter()
        .map(|(k, v)| format!("{k} {v:.3}"))
        .collect();
    let _ = writeln!(
        s,
        "  variance factors (estimated / assumed variance):\n{}",
        wrap(&format!("    {}", f.join(", ")), 0)
    );
}

/// The per-stage table (every stage's frames, used, outliers, RMS and largest residual).
pub fn stage_table(out: &RunOutput) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "stage                       frames  used  outliers   rms_mm   max_mm"
    );
    for st in &out.run.stages {
        let _ = writeln!(
            s,
            "{:<26} {:>7} {:>5} {:>9} {:>8.3} {:>8.3}",
            st.name,
            st.frames,
            st.used,
            st.outliers().len(),
            st.rms_mm,
            st.max_mm
        );
    }
    consistency(&mut s, out);
    s
}

/// Per image stage, the RMS in pixels against its peers' median (what the detector's noise
/// predicts), flagged beyond `CONSISTENCY_FACTOR`.
fn consistency(s: &mut String, out: &RunOutput) {
    let rows = truscal_pipeline::consistency::consistency(&out.run);
    if rows.is_empty() {
        return;
    }
    let _ = writeln!(
        s,
        "\nconsistency (RMS in pixels against the other image stages' median; flagged > {}x)\n{:<26} {:>5} {:>8} {:>8} {:>6}",
        truscal_pipeline::consistency::CONSISTENCY_FACTOR,
        "stage",
        "plane",
        "rms_px",
        "peers_px",
        "ratio"
    );
    for r in &rows {
        let _ = writeln!(
            s,
            "{:<26} {:>5} {:>8.2} {:>8.2} {:>6.2}{}",
            r.stage,
            r.plane.to_string(),
            r.rms_px,
            r.peers_px,
            r.ratio,
            if r.flagged {
                "  FLAGGED: bad frames, a loose probe or a wrong spacing?"
            } else {
                ""
            }
        );
    }
}

/// The leave-one-out cross-validation table: per stage the left-out count, their RMS and
/// largest prediction error (with its frame), the fit RMS, then each parameter's spread.
fn cross_validation(s: &mut String, out: &RunOutput) {
    if out.run.cross_validation.is_empty() {
        return;
    }
    let _ = writeln!(
        s,
        "\nleave-one-out cross-validation (each used frame left out and predicted)\n{:<26} {:>8} {:>11} {:>11} {:<7} {:>10}",
        "stage", "left-out", "loo_rms_mm", "loo_max_mm", "(frame)", "fit_rms_mm"
    );
    for cv in &out.run.cross_validation {
        let worst = cv.worst_frame.map_or_else(|| "-".to_string(), |f| f.to_string());
        let _ = writeln!(
            s,
            "{:<26} {:>8} {:>11.3} {:>11.3} {:<7} {:>10.3}",
            cv.stage,
            cv.left_out,
            cv.rms_mm,
            cv.max_mm,
            format!("({worst})"),
            cv.fit_rms_mm,
        );
        for p in &cv.spreads {
            let _ = writeln!(
                s,
                "  {}: SE {:.3} {u}, largest shift {:.3} {u}",
                p.parameter,
                p.jackknife_se,
                p.max,
                u = p.unit
            );
        }
    }
}

/// The per-stage, cross-validation, per-state and (for simulated sessions) against-truth
/// tables, every line within [`WIDTH`] columns.
pub fn render(out: &RunOutput) -> String {
    let mut s = stage_table(out);
    cross_validation(&mut s, out);
    let _ = writeln!(
        s,
        "\nsystem error (validation)       n   MAE_mm  RMSE_mm    SD_mm   max_mm"
    );
    for v in &out.run.validation {
        let st = &v.stats;
        let _ = writeln!(
            s,
            "{:<28} {:>4} {:>8.3} {:>8.3} {:>8.3} {:>8.3}",
            v.stage, st.n, st.mae_mm, st.rmse_mm, st.sd_mm, st.max_mm
        );
    }
    let all = out.run.overall_validation();
    let _ = writeln!(
        s,
        "{:<28} {:>4} {:>8.3} {:>8.3} {:>8.3} {:>8.3}",
        "all states", all.n, all.mae_mm, all.rmse_mm, all.sd_mm, all.max_mm
    );
    let _ = writeln!(s, "{}", wrap(&coverage_line(&out.run.validation), 2));
    if let Some(j) = &out.run.joint {
        let seq = overall(&out.run.sequential_validation);
        let joint = if j.validation.is_empty() {
            "-".to_string()
        } else {
            let jv = overall(&j.validation);
            format!("{:.3} mm (n = {})", jv.mae_mm, jv.n)
        };
        let _ = writeln!(
            s,
            "\n{}",
            wrap(
                &format!(
                    "joint refinement: system error MAE {:.3} mm (n = {}) sequential -> {joint} joint ({}; solver: {})",
                    seq.mae_mm,
                    seq.n,
                    if j.adopted { "adopted" } else { "not adopted" },
                    j.report.solver.termination,
                ),
                2
            )
        );
        for (b, a) in j.report.before.iter().zip(&j.report.after) {
            let _ = writeln!(
                s,
                "  {:<24} {:>4} obs  in-plane RMS {:.3} -> {:.3} mm",
                b.group, b.count, b.rms_in_plane_mm, a.rms_in_plane_mm
            );
        }
        for w in &j.report.observability.weak {
            let _ = writeln!(
                s,
                "  weakly determined (relative singular value {:.1e}):\n    {}",
                w.singular_value_rel, w.description
            );
        }
    }
    if let Some(e) = &out.run.elevation {
        let how = if e.estimated { "estimated" } else { "given" };
        let [before, after] = e.fixed_set_rms_mm;
        let text = if e.applied {
            format!(
                "T-plane elevation beam: sigma {:.2} mm ({how}); applied: {} detections shifted back by median {:.2} px, max {:.2} px; probe-init/T RMS on its {} inliers {before:.3} -> {after:.3} mm (F = {:.0})",
                e.sigma_mm, e.points, e.median_shift_px, e.max_shift_px, e.fixed_set_frames, e.f_statistic
            )
        } else {
            format!(
                "T-plane elevation beam: sigma {:.2} mm ({how}); not applied ({}): it would shift {} detections by median {:.2} px, probe-init/T RMS {before:.3} -> {after:.3} mm",
                e.sigma_mm,
                e.reason.as_deref().unwrap_or("-"),
                e.points,
                e.median_shift_px
            )
        };
        let _ = writeln!(s, "\n{}", wrap(&text, 2));
    }
    if let Some(u) = &out.run.sequential_uncertainty {
        uncertainty(&mut s, UncertaintyBasis::Sequential, &u.report, &u.uncertainty);
    }
    if let Some(j) = &out.run.joint {
        uncertainty(&mut s, UncertaintyBasis::Joint, &j.report, &j.uncertainty);
    }
    if let Some(t) = &out.truth {
        let _ = writeln!(s, "\nagainst the simulator's truth");
        // label, value, unit and the rest (continuation lines under the rest)
        let mut row = |label: &str, value: f64, rest: &str| {
            let _ = writeln!(s, "{}", hang(&format!("  {label:<26} {value:>7.3}"), rest));
        };
        row("needle tip P_t(0)", t.tip_mm, "mm");
        row("needle direction v_n", t.needle_direction_deg, "deg");
        row("needle position at 55 mm", t.needle_at_55_mm, "mm");
        for (plane, p) in &t.planes {
            row(
                &format!("{plane} image-to-flange FOV"),
                p.fov_mean_mm,
                &format!("mm mean, {:.3} mm max", p.fov_max_mm),
            );
            row(
                &format!("{plane} image-to-flange rotation"),
                p.rotation_deg,
                &format!("deg; spacing {:.2}% off", 100.0 * p.spacing_rel),
            );
        }
        row(
            "probe direction v_p",
            t.probe_direction_deg,
            &format!(
                "deg ({:.3} deg within the S plane)",
                t.probe_direction_in_s_plane_deg
            ),
        );
        row("rotation axis n", t.rotation_axis_deg, "deg");
        row(
            "  true axis to T normal",
            t.true_axis_tilt_from_t_normal_deg,
            "deg (a tilt the procedures cannot observe)",
        );
        row(
            "rotation centre c0",
            t.rotation_center_mm,
            "mm (off the true axis)",
        );
    }
    failures(&mut s, out);
    fit(&s)
}

/// The failed checks (see `truscal_pipeline::checks`), one wrapped line each, last so that
/// they are not missed.
fn failures(s: &mut String, out: &RunOutput) {
    if out.run.failures.is_empty() {
        return;
    }
    let _ = writeln!(
        s,
        "\nFAILED CHECKS ({}): do not trust this calibration as it stands",
        out.run.failures.len()
    );
    for f in &out.run.failures {
        let _ = writeln!(s, "{}", wrap(&format!("  {f}"), 4));
    }
}

/// The pixel spacings estimated in probe-init (none given by `session.toml`), one line each:
/// `S spacing estimated: 0.1003 x 0.0998 mm/px`.
pub fn estimated_spacing(out: &RunOutput) -> Vec<String> {
    out.run
        .estimated_spacing()
        .into_iter()
        .map(|(plane, sp)| {
            format!(
                "{plane} spacing estimated: {:.4} x {:.4} mm/px",
                sp.sx_mm, sp.sy_mm
            )
        })
        .collect()
}

/// One line of what the detection found: frames, found (of them by the stage models among
/// weaker candidates), left out as contradicting the models, unreadable.
pub fn detect_line(st: &DetectStats) -> String {
    let mut s = format!("needle found in {} of {} frames", st.found, st.frames);
    if st.recovered > 0 {
        let _ = write!(
            s,
            " ({} taken by the stage models among weaker candidates)",
            st.recovered
        );
    }
    if st.contradicted > 0 {
        let _ = write!(
            s,
            "; {} detections left out (off the stage models)",
            st.contradicted
        );
    }
    if st.unreadable > 0 {
        let _ = write!(s, "; {} unreadable", st.unreadable);
    }
    s
}

/// Detection figures (`--stats`): frames, found, frames/s, the time shares (decode, S and T
/// detection) and, per plane, the detector time per frame against a plain copy of the same
/// frame and the shares of the detector's stages.
pub fn detect_stats(st: &DetectStats) -> String {
    let busy = (st.decode_s + st.detect_s).max(1e-12);
    let mut out = wrap(
        &format!(
            "detection: {} frames, needle found in {} (the stage models took a candidate in {} frames without a detection of their own, another candidate in {}, and left out {} detections that contradict them), {} unreadable",
            st.frames, st.found, st.recovered, st.reassigned, st.contradicted, st.unreadable,
        ),
        2,
    );
    let _ = write!(
        out,
        "\n  {:.2} s ({:.2} s of it the association), {:.1} frames/s\n  time: decode {:.0}%, detect S {:.0}%, detect T {:.0}%",
        st.wall_s,
        st.associate_s,
        st.frames_per_s(),
        100.0 * st.decode_s / busy,
        100.0 * st.s_plane.detect_s / busy,
        100.0 * st.t_plane.detect_s / busy,
    );
    for (name, p) in [("S", &st.s_plane), ("T", &st.t_plane)] {
        if p.frames > 0 && p.copy_s > 0.0 {
            out.push_str(&format!(
                "\n  {name} detection: {:.3} ms per frame, {:.0}x a plain copy of the frame ({:.1} us)",
                1e3 * p.detect_per_frame_s(),
                p.over_copy(),
                1e6 * p.copy_s,
            ));
        }
        let names: &[&str] = if name == "S" { &S_STAGES } else { &T_STAGES };
        let total: f64 = p.stage_s.iter().sum();
        if p.frames > 0 && total > 0.0 {
            let shares: Vec<String> = names
                .iter()
                .zip(p.stage_s)
                .map(|(n, t)| format!("{n} {:.0}%", 100.0 * t / total))
                .collect();
            out.push_str(&format!("\n    {name} stages: {}", shares.join(", ")));
        }
    }
    out
}

/// The imaging regions the detectors were given, a line each (wrapped), and how many
/// candidates they removed (`masked`).
pub fn region_lines(r: &truscal_pipeline::region::RegionReport, masked: usize) -> String {
    let mut out = String::new();
    for line in r.lines() {
        out += &wrap(&format!("imaging region: {line}"), 2);
        out.push('\n');
    }
    if !r.regions.is_empty() {
        out += &wrap(
            &format!("{masked} candidates outside the imaging regions or at their edges removed"),
            2,
        );
        out.push('\n');
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrap_fits_the_width_and_keeps_long_words_whole() {
        let text = format!("  {}", ["word"; 40].join(" "));
        let w = wrap(&text, 2);
        assert!(w.lines().count() > 1, "{w}");
        assert!(w.lines().all(|l| l.chars().count() <= WIDTH), "{w}");
        assert!(w.lines().skip(1).all(|l| l.starts_with("    word")), "{w}");
        assert_eq!(w.split_whitespace().count(), 40);
        let path = format!("see /{}", "p".repeat(100));
        assert_eq!(wrap(&path, 2).lines().nth(1).map(str::trim), Some(&path[4..]));
        assert_eq!(fit("short\n"), "short\n");
    }
}
