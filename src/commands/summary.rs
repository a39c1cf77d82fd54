//! Human-readable summaries of a calibration run, shared by `calibrate` and `demo`.

use std::fmt::Write as _;

use truscal_detect::stage_clock::{S_STAGES, T_STAGES};
use truscal_geometry::joint::JointReport;
use truscal_pipeline::detection::DetectStats;
use truscal_pipeline::refine::{main_sigmas, variance_factors, PixelUncertainty, UncertaintyBasis};
use truscal_pipeline::run::RunOutput;

/// The predicted uncertainty of one basis: per plane the 95 % radius at the centre and the
/// largest at a corner, the main parameters' 1-sigma and the variance factors.
fn uncertainty(s: &mut String, basis: UncertaintyBasis, report: &JointReport, pixels: &[PixelUncertainty]) {
    let _ = writeln!(
        s,
        "\npredicted uncertainty {} (95% radius of a pixel mapped to the base)",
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
            "  {plane} plane ({}): centre {centre:.3} mm, corners up to {corner:.3} mm ({at})",
            of.first().map_or("-", |u| u.extent)
        );
    }
    let sig: Vec<String> = main_sigmas(cov)
        .iter()
        .map(|m| {
            let d = if m.unit == "mm/px" { 6 } else { 3 };
            format!("{} {:.d$} {}", m.parameter, m.sigma, m.unit)
        })
        .collect();
    let _ = writeln!(s, "  1-sigma: {}", sig.join(", "));
    let f: Vec<String> = variance_factors(cov)
        .iter()
        .map(|(k, v)| format!("{k} {v:.3}"))
        .collect();
    let _ = writeln!(
        s,
        "  variance factors (estimated / assumed variance): {}",
        f.join(", ")
    );
}

/// The per-stage, per-state and (for simulated sessions) against-truth tables.
pub fn render(out: &RunOutput) -> String {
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
    if !out.run.cross_validation.is_empty() {
        let _ = writeln!(
            s,
            "\nleave-one-out cross-validation  left-out  loo_rms_mm  loo_max_mm (frame)  fit_rms_mm  parameter spread over the refits"
        );
        for cv in &out.run.cross_validation {
            let spreads: Vec<String> = cv
                .spreads
                .iter()
                .map(|p| {
                    format!(
                        "{} SE {:.3} {u}, max shift {:.3} {u}",
                        p.parameter,
                        p.jackknife_se,
                        p.max,
                        u = p.unit
                    )
                })
                .collect();
            let worst = cv.worst_frame.map_or_else(|| "-".to_string(), |f| f.to_string());
            let _ = writeln!(
                s,
                "{:<26} {:>13} {:>11.3} {:>11.3} {:<6} {:>11.3}  {}",
                cv.stage,
                cv.left_out,
                cv.rms_mm,
                cv.max_mm,
                format!("({worst})"),
                cv.fit_rms_mm,
                spreads.join("; ")
            );
        }
    }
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
    if let Some(j) = &out.run.joint {
        let seq: Vec<f64> = out
            .run
            .sequential_validation
            .iter()
            .flat_map(|v| v.points.iter().map(|p| p.error_mm))
            .collect();
        let seq = truscal_geometry::metrics::error_stats(&seq);
        let _ = writeln!(
            s,
            "\njoint refinement ({}): system error MAE {:.3} mm sequential -> {:.3} mm joint ({})",
            j.report.solver.termination,
            seq.mae_mm,
            all.mae_mm,
            if j.adopted { "adopted" } else { "not adopted" }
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
                "  weakly determined: {} (relative singular value {:.1e})",
                w.description, w.singular_value_rel
            );
        }
    }
    if let Some(e) = &out.run.elevation {
        let how = if e.estimated { "estimated" } else { "given" };
        let [before, after] = e.fixed_set_rms_mm;
        let _ = if e.applied {
            writeln!(
                s,
                "\nT-plane elevation beam: sigma {:.2} mm ({how}); applied: {} detections shifted back by median {:.2} px, max {:.2} px; probe-init/T RMS on its {} inliers {before:.3} -> {after:.3} mm (F = {:.0})",
                e.sigma_mm, e.points, e.median_shift_px, e.max_shift_px, e.fixed_set_frames, e.f_statistic
            )
        } else {
            writeln!(
                s,
                "\nT-plane elevation beam: sigma {:.2} mm ({how}); not applied ({}): it would shift {} detections by median {:.2} px, probe-init/T RMS {before:.3} -> {after:.3} mm",
                e.sigma_mm,
                e.reason.as_deref().unwrap_or("-"),
                e.points,
                e.median_shift_px
            )
        };
    }
    if let Some(u) = &out.run.sequential_uncertainty {
        uncertainty(&mut s, UncertaintyBasis::Sequential, &u.report, &u.uncertainty);
    }
    if let Some(j) = &out.run.joint {
        uncertainty(&mut s, UncertaintyBasis::Joint, &j.report, &j.uncertainty);
    }
    if let Some(t) = &out.truth {
        let _ = writeln!(s, "\nagainst the simulator's truth");
        let _ = writeln!(s, "  needle tip P_t(0)           {:>8.3} mm", t.tip_mm);
        let _ = writeln!(
            s,
            "  needle direction v_n        {:>8.3} deg",
            t.needle_direction_deg
        );
        let _ = writeln!(s, "  needle position at 55 mm    {:>8.3} mm", t.needle_at_55_mm);
        for (plane, p) in &t.planes {
            let _ = writeln!(
                s,
                "  {plane} image-to-flange (FOV)     {:>8.3} mm mean, {:.3} mm max, {:.3} deg, spacing {:.2}%",
                p.fov_mean_mm,
                p.fov_max_mm,
                p.rotation_deg,
                100.0 * p.spacing_rel
            );
        }
        let _ = writeln!(
            s,
            "  probe direction v_p         {:>8.3} deg ({:.3} deg within the S plane)",
            t.probe_direction_deg, t.probe_direction_in_s_plane_deg
        );
        let _ = writeln!(
            s,
            "  rotation axis n             {:>8.3} deg (true axis is {:.3} deg off the T-plane normal)",
            t.rotation_axis_deg, t.true_axis_tilt_from_t_normal_deg
        );
        let _ = writeln!(
            s,
            "  rotation centre c0          {:>8.3} mm (off the true axis)",
            t.rotation_center_mm
        );
    }
    s
}

/// Prints the warnings (at most `limit`, then a count) and the summary line counting them.
pub fn print_warnings(out: &RunOutput, limit: usize) {
    for w in out.warnings.iter().take(limit) {
        eprintln!("warning: {w}");
    }
    if out.warnings.len() > limit {
        eprintln!(
            "warning: ... and {} more (all are counted in calibration.json)",
            out.warnings.len() - limit
        );
    }
    eprintln!("{} warning(s)", out.warnings.len());
}

/// Detection figures: frames, found, frames/s, the time shares (decode, S and T detection) and,
/// per plane, the detector time per frame against a plain copy of the same frame.
pub fn detect_stats(st: &DetectStats) -> String {
    let busy = (st.decode_s + st.detect_s).max(1e-12);
    let mut out = format!(
        "detected in {} frames ({} found; the stage models chose a candidate in {} frames without a detection of their own, another candidate in {} and left out {} contradicting detections; {} unreadable) in {:.2} s: {:.1} frames/s; time: decode {:.0}%, detect S {:.0}%, detect T {:.0}%",
        st.frames,
        st.found,
        st.recovered,
        st.reassigned,
        st.contradicted,
        st.unreadable,
        st.wall_s,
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
