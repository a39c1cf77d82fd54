//! The report's tables: calibrated parameters, and the seed paper's tables filled with the
//! session's figures (initial parameter accuracy, motion fitting, system error per state).

use std::fmt::Write as _;

use serde_json::Value;
use truscal_geometry::frames::isometry_to_rows;
use truscal_geometry::metrics::ErrorStats;
use truscal_geometry::Plane;

use super::html::{deg, esc, head, mm, num, ratio, row, vec3};
use crate::calibrate::{CalibrationRun, StageResult};
use crate::truth::TruthComparison;

fn detail_f64(s: &StageResult, key: &str) -> Option<f64> {
    s.detail.get(key).and_then(Value::as_f64)
}

fn opt(v: Option<f64>, f: fn(f64) -> String) -> String {
    v.map_or_else(|| "–".to_string(), f)
}

/// The stage result named `name`.
pub fn stage<'a>(run: &'a CalibrationRun, name: &str) -> Option<&'a StageResult> {
    run.stages.iter().find(|s| s.name == name)
}

/// `used / frames`, and the outlier frame ids when there are any.
fn used(s: &StageResult) -> String {
    format!("{} / {}", s.used, s.frames)
}

fn outliers(s: &StageResult) -> String {
    let o = s.outliers();
    if o.is_empty() {
        "none".to_string()
    } else {
        let list: Vec<String> = o.iter().map(i64::to_string).collect();
        format!("frames {}", list.join(", "))
    }
}

/// Mean of the inlier residuals, mm.
fn inlier_mean(s: &StageResult) -> Option<f64> {
    let r: Vec<f64> = s
        .observations
        .iter()
        .filter(|o| o.inlier && o.residual_mm.is_finite())
        .map(|o| o.residual_mm)
        .collect();
    (!r.is_empty()).then(|| r.iter().sum::<f64>() / r.len() as f64)
}

fn table_open(out: &mut String, id: &str, caption: &str) {
    let _ = write!(out, "<table id=\"{id}\">\n<caption>{}</caption>\n", esc(caption));
}

/// The calibrated vectors and the two image-to-flange matrices.
pub fn parameters(out: &mut String, run: &CalibrationRun) {
    let c = &run.calibration;
    table_open(
        out,
        "table-parameters",
        "Needle parameters in R, probe motion parameters in L",
    );
    head(out, &["Parameter", "Frame", "Value", "Unit"]);
    let n = &c.needle;
    let p = &c.probe;
    let rows: [(&str, &str, String, &str); 6] = [
        (
            "P<sub>t</sub>(0), needle tip",
            "R",
            vec3(&[n.tip_mm.x, n.tip_mm.y, n.tip_mm.z], 3),
            "mm",
        ),
        (
            "v<sub>n</sub>, needle direction",
            "R",
            vec3(&[n.direction.x, n.direction.y, n.direction.z], 6),
            "unit",
        ),
        (
            "v<sub>p</sub>, probe translation direction",
            "L",
            vec3(
                &[
                    p.translation_direction.x,
                    p.translation_direction.y,
                    p.translation_direction.z,
                ],
                6,
            ),
            "unit",
        ),
        (
            "n, probe rotation axis",
            "L",
            vec3(&[p.rotation_axis.x, p.rotation_axis.y, p.rotation_axis.z], 6),
            "unit",
        ),
        (
            "c<sub>0</sub>, point on the rotation axis",
            "L",
            vec3(
                &[
                    p.rotation_center_mm.x,
                    p.rotation_center_mm.y,
                    p.rotation_center_mm.z,
                ],
                3,
            ),
            "mm",
        ),
        (
            "rotation radius of the tip (probe-rotation)",
            "L",
            opt(
                stage(run, "probe-rotation").and_then(|s| {
                    s.detail
                        .get("circle")
                        .and_then(|c| c.get("radius_mm"))
                        .and_then(Value::as_f64)
                        .or_else(|| detail_f64(s, "radius_mm"))
                }),
                mm,
            ),
            "mm",
        ),
    ];
    for (name, frame, value, unit) in rows {
        row(
            out,
            &[
                name.to_string(),
                frame.to_string(),
                format!("<code>{value}</code>"),
                unit.to_string(),
            ],
        );
    }
    out.push_str("</table>\n");

    out.push_str("<div class=\"matrices\" id=\"table-image-to-flange\">\n");
    for plane in Plane::ALL {
        let Some(pc) = c.planes.get(&plane) else {
            let _ = writeln!(out, "<p class=\"note\">Plane {plane}: not calibrated.</p>");
            continue;
        };
        let name = match plane {
            Plane::S => "sagittal (linear array)",
            Plane::T => "transverse (convex array)",
        };
        let _ = writeln!(
            out,
            "<table class=\"matrix\" id=\"table-image-to-flange-{plane}\">\n<caption><sup>L</sup>T<sub>{plane}</sub>(0,0): \
             {name} plane to L (translation in mm)</caption>"
        );
        for r in isometry_to_rows(&pc.image_to_flange.0) {
            out.push_str("<tr>");
            for (j, v) in r.iter().enumerate() {
                let d = if j == 3 { 3 } else { 6 };
                let _ = write!(out, "<td>{}</td>", num(*v, d));
            }
            out.push_str("</tr>\n");
        }
        let _ = writeln!(
            out,
            "<tr class=\"spacing\"><td colspan=\"4\">spacing s<sub>x</sub> = {} mm/px, s<sub>y</sub> = {} \
             mm/px</td></tr>\n</table>",
            num(pc.spacing.sx_mm, 5),
            num(pc.spacing.sy_mm, 5)
        );
    }
    out.push_str("</div>\n");
}

/// Table (a): pivot and registration residuals; with truth, the parameter errors.
pub fn initial_accuracy(out: &mut String, run: &CalibrationRun, truth: Option<&TruthComparison>) {
    table_open(
        out,
        "table-initial-accuracy",
        "(a) Initial parameter accuracy: pivot calibration and image-to-flange registration",
    );
    head(
        out,
        &[
            "Procedure",
            "States used / recorded",
            "RMS (mm)",
            "Mean (mm)",
            "Max (mm)",
            "Outliers",
            "Notes",
        ],
    );
    for name in ["pivot", "probe-init/S", "probe-init/T"] {
        let Some(s) = stage(run, name) else {
            row(
                out,
                &[
                    esc(name),
                    "not run".into(),
                    "–".into(),
                    "–".into(),
                    "–".into(),
                    "–".into(),
                    String::new(),
                ],
            );
            continue;
        };
        let mean = if name == "pivot" {
            detail_f64(s, "mean_mm").or_else(|| inlier_mean(s))
        } else {
            inlier_mean(s)
        };
        let note = if name == "pivot" {
            opt(detail_f64(s, "rotation_spread_deg"), |v| {
                format!("rotation spread {} deg", num(v, 1))
            })
        } else {
            let spacing = s.detail.get("spacing_mm").and_then(Value::as_array).map(|a| {
                a.iter()
                    .filter_map(Value::as_f64)
                    .map(|v| num(v, 5))
                    .collect::<Vec<_>>()
                    .join(" × ")
            });
            let est = s.detail.get("spacing_estimated").and_then(Value::as_bool);
            match (spacing, est) {
                (Some(sp), Some(true)) => format!("spacing {sp} mm/px (estimated)"),
                (Some(sp), _) => format!("spacing {sp} mm/px (given)"),
                _ => String::new(),
            }
        };
        row(
            out,
            &[
                esc(&s.name),
                used(s),
                mm(s.rms_mm),
                opt(mean, mm),
                mm(s.max_mm),
                esc(&outliers(s)),
                esc(&note),
            ],
        );
    }
    out.push_str("</table>\n");
    let Some(t) = truth else {
        return;
    };
    table_open(
        out,
        "table-initial-truth",
        "(a′) Initial parameters against the simulator's truth",
    );
    head(out, &["Parameter", "Error", "Unit", "Measure"]);
    row(
        out,
        &[
            "P<sub>t</sub>(0)".into(),
            mm(t.tip_mm),
            "mm".into(),
            "|P<sub>t</sub>(0) − P<sub>t</sub>*(0)| in R".into(),
        ],
    );
    for (plane, p) in &t.planes {
        row(
            out,
            &[
                format!("{plane} plane field of view, mean"),
                mm(p.fov_mean_mm),
                "mm".into(),
                "9×9 pixel grid mapped into L".into(),
            ],
        );
        row(
            out,
            &[
                format!("{plane} plane field of view, max"),
                mm(p.fov_max_mm),
                "mm".into(),
                String::new(),
            ],
        );
        row(
            out,
            &[
                format!("{plane} plane orientation"),
                deg(p.rotation_deg),
                "deg".into(),
                String::new(),
            ],
        );
        row(
            out,
            &[
                format!("{plane} plane spacing"),
                num(p.spacing_rel * 100.0, 3),
                "%".into(),
                "largest relative error".into(),
            ],
        );
    }
    out.push_str("</table>\n");
}

/// Table (b): line and circle fits with their proportions; with truth, the angle errors.
pub fn motion_fitting(out: &mut String, run: &CalibrationRun, truth: Option<&TruthComparison>) {
    table_open(
        out,
        "table-motion-fitting",
        "(b) Motion parameter fitting error and proportion",
    );
    head(
        out,
        &[
            "Procedure",
            "Fit",
            "States used / recorded",
            "RMS (mm)",
            "Max (mm)",
            "Proportion",
            "Outliers",
            "Notes",
        ],
    );
    for (name, fit, prop_key, prop_name) in [
        ("needle-translation", "3D line", "spacing_proportion", "spacing"),
        ("probe-translation", "3D line", "spacing_proportion", "spacing"),
        ("probe-rotation", "3D circle", "angle_proportion", "angle"),
    ] {
        let Some(s) = stage(run, name) else {
            row(
                out,
                &[
                    esc(name),
                    fit.into(),
                    "not run".into(),
                    "–".into(),
                    "–".into(),
                    "–".into(),
                    "–".into(),
                    String::new(),
                ],
            );
            continue;
        };
        let prop = opt(detail_f64(s, prop_key), ratio);
        let note = if name == "probe-rotation" {
            opt(
                s.detail
                    .get("circle")
                    .and_then(|c| c.get("radius_mm"))
                    .and_then(Value::as_f64),
                |r| format!("radius {} mm", num(r, 3)),
            )
        } else {
            let mut n = opt(detail_f64(s, "mm_per_mm"), |k| {
                format!("slope {} mm/mm", num(k, 4))
            });
            if let Some(d) = detail_f64(s, "tip_at_zero_vs_pivot_mm") {
                let _ = write!(n, "; tip at d_n = 0 vs pivot {} mm", num(d, 3));
            }
            n
        };
        row(
            out,
            &[
                esc(&s.name),
                fit.into(),
                used(s),
                mm(s.rms_mm),
                mm(s.max_mm),
                format!("{prop_name} {prop}"),
                esc(&outliers(s)),
                esc(&note),
            ],
        );
    }
    out.push_str("</table>\n");
    let Some(t) = truth else {
        return;
    };
    table_open(
        out,
        "table-motion-truth",
        "(b′) Motion parameters against the simulator's truth",
    );
    head(out, &["Parameter", "Error", "Unit", "Measure"]);
    let rows: [(&str, String, &str, &str); 7] = [
        (
            "v<sub>n</sub>",
            deg(t.needle_direction_deg),
            "deg",
            "angle to the true v<sub>n</sub>",
        ),
        (
            "needle tip at 55 mm",
            mm(t.needle_at_55_mm),
            "mm",
            "|P(55) − P*(55)| in R",
        ),
        (
            "v<sub>p</sub>",
            deg(t.probe_direction_deg),
            "deg",
            "angle to the true v<sub>p</sub>",
        ),
        (
            "v<sub>p</sub> within the S plane",
            deg(t.probe_direction_in_s_plane_deg),
            "deg",
            "the part S-plane tracks observe",
        ),
        ("n", deg(t.rotation_axis_deg), "deg", "angle to the true n"),
        (
            "true n vs T-plane normal",
            deg(t.true_axis_tilt_from_t_normal_deg),
            "deg",
            "unobservable by a T-plane circle",
        ),
        (
            "c<sub>0</sub>",
            mm(t.rotation_center_mm),
            "mm",
            "distance to the true axis",
        ),
    ];
    for (a, b, c, d) in rows {
        row(out, &[a.into(), b, c.into(), d.into()]);
    }
    out.push_str("</table>\n");
}

fn stats_cells(name: String, s: &ErrorStats) -> Vec<String> {
    vec![
        name,
        s.n.to_string(),
        mm(s.mae_mm),
        mm(s.rmse_mm),
        mm(s.sd_mm),
        mm(s.median_mm),
        mm(s.max_mm),
    ]
}

/// Table (c): system error per validation state and over all states.
pub fn system_error(out: &mut String, run: &CalibrationRun) {
    table_open(
        out,
        "table-system-error",
        "(c) System error per motion state (tip from the needle's kinematics vs tip seen in the image)",
    );
    head(
        out,
        &[
            "State",
            "n",
            "MAE (mm)",
            "RMSE (mm)",
            "SD (mm)",
            "Median (mm)",
            "Max (mm)",
        ],
    );
    if run.validation.is_empty() {
        out.push_str("<tr><td colspan=\"7\">No validation states in the session.</td></tr>\n");
    }
    for v in &run.validation {
        row(out, &stats_cells(esc(&v.stage), &v.stats));
    }
    out.push_str("<tfoot>");
    row(out, &stats_cells("all states".into(), &run.overall_validation()));
    out.push_str("</tfoot></table>\n");
    let _ = writeln!(
        out,
        "<p class=\"meta\">{}</p>",
        esc(&crate::checks::coverage_line(&run.validation))
    );
    consistency(out, run);
}

/// `table-consistency`: per image stage, the RMS residual in pixels against the median of the
/// other image stages' (see [`crate::consistency`]), flagged beyond the factor.
fn consistency(out: &mut String, run: &CalibrationRun) {
    let rows = crate::consistency::consistency(run);
    if rows.is_empty() {
        return;
    }
    table_open(
        out,
        "table-consistency",
        &format!(
            "Consistency: each image stage's RMS residual in pixels against the median of the other image stages' (what the detector's noise predicts); flagged beyond {}x",
            crate::consistency::CONSISTENCY_FACTOR
        ),
    );
    head(out, &["Stage", "Plane", "RMS (px)", "Peers (px)", "Ratio", ""]);
    for r in &rows {
        row(
            out,
            &[
                esc(&r.stage),
                r.plane.to_string(),
                format!("{:.2}", r.rms_px),
                format!("{:.2}", r.peers_px),
                format!("{:.2}", r.ratio),
                if r.flagged {
                    "<span class=\"refused\">flagged: bad frames, a loose probe or a wrong spacing?</span>"
                        .into()
                } else {
                    String::new()
                },
            ],
        );
    }
    out.push_str("</table>\n");
}
