//! The report's predicted uncertainty: `table-uncertainty` (the predicted 95 % radius of a
//! pixel mapped to the base, at the centre and corners of each plane) and
//! `table-uncertainty-parameters` (the main parameters' 1-sigma and the variance factors),
//! each with a column per basis: "at the sequential solution" (always: the joint model's
//! covariance evaluated at the sequential parameters, not refined) and "after joint
//! refinement" (when `--joint` ran).

use std::fmt::Write as _;

use truscal_geometry::joint::JointReport;

use super::html::{esc, head, mm, num, row};
use crate::calibrate::CalibrationRun;
use crate::refine::{main_sigmas, variance_factors, PixelUncertainty, UncertaintyBasis, CHI3_95};

/// One basis of the tables: its label, report and pixel uncertainties.
struct Basis<'a> {
    basis: UncertaintyBasis,
    report: &'a JointReport,
    pixels: &'a [PixelUncertainty],
}

fn bases(run: &CalibrationRun) -> Vec<Basis<'_>> {
    let mut out = Vec::new();
    if let Some(s) = &run.sequential_uncertainty {
        out.push(Basis {
            basis: UncertaintyBasis::Sequential,
            report: &s.report,
            pixels: &s.uncertainty,
        });
    }
    if let Some(j) = &run.joint {
        out.push(Basis {
            basis: UncertaintyBasis::Joint,
            report: &j.report,
            pixels: &j.uncertainty,
        });
    }
    out
}

/// A value in `unit` as the tables show it (mm and deg with 3 decimals, mm/px with 6).
fn value(v: f64, unit: &str) -> String {
    if unit == "mm/px" {
        num(v, 6)
    } else {
        mm(v)
    }
}

/// Both tables and the one-line explanation.
pub fn uncertainty(out: &mut String, run: &CalibrationRun) {
    let b = bases(run);
    let _ = writeln!(
        out,
        "<p class=\"note\">{}</p>",
        esc(&format!(
            "95 % radius: the calibration's part of the error of a pixel mapped to the base B lies within \
             this distance with 95 % probability ({CHI3_95} × the RMS 1σ of its covariance; pixel, motors \
             at zero and arm poses taken as exact). 1σ: standard deviation of a parameter's error (a \
             block's components summed in quadrature). Variance factor: estimated over assumed noise \
             variance of a kind of residual (1 = the assumed sigma was right). “At the sequential \
             solution”: the joint model's covariance evaluated at the sequential parameters without \
             refining them; “after joint refinement”: at the joint solution."
        ))
    );
    pixels(out, &b);
    parameters(out, &b);
}

fn labels(b: &[Basis<'_>]) -> String {
    b.iter().map(|x| x.basis.label()).collect::<Vec<_>>().join(" / ")
}

/// The bases for a caption, e.g. "at the sequential solution and after joint refinement".
fn caption_bases(b: &[Basis<'_>]) -> String {
    if b.is_empty() {
        "not available".into()
    } else {
        b.iter()
            .map(|x| x.basis.label())
            .collect::<Vec<_>>()
            .join(" and ")
    }
}

/// `table-uncertainty`: per plane and place, the pixel and per basis the 95 % radius and the
/// 1-sigma along the covariance's principal axes (mm).
fn pixels(out: &mut String, b: &[Basis<'_>]) {
    let _ = write!(
        out,
        "<table id=\"table-uncertainty\">\n<caption>{}</caption>\n",
        esc(&format!(
            "Predicted error of a pixel mapped to the base, at the centre and corners of each plane ({})",
            caption_bases(b)
        ))
    );
    let mut cols = vec!["Plane, place".to_string(), "Pixel (u, v) (px)".to_string()];
    for x in b {
        cols.push(format!("95 % radius, {} (mm)", x.basis.label()));
        cols.push(format!("1σ principal axes, {} (mm)", x.basis.label()));
    }
    let cols_ref: Vec<&str> = cols.iter().map(String::as_str).collect();
    head(out, &cols_ref);
    let Some(first) = b.iter().find(|x| !x.pixels.is_empty()) else {
        let _ = writeln!(
            out,
            "<tr><td colspan=\"{}\">No covariance or no plane extent: the predicted error could not be \
             computed.</td></tr>",
            cols.len()
        );
        out.push_str("</table>\n");
        return;
    };
    for p in first.pixels {
        let mut cells = vec![
            esc(&format!("{} {} ({})", p.plane, p.place, p.extent)),
            format!("({}, {})", num(p.uv_px.0, 1), num(p.uv_px.1, 1)),
        ];
        for x in b {
            match x.pixels.iter().find(|q| q.plane == p.plane && q.place == p.place) {
                Some(q) => {
                    cells.push(mm(q.radius95_mm));
                    cells.push(format!(
                        "{}, {}, {}",
                        mm(q.sigma_mm[0]),
                        mm(q.sigma_mm[1]),
                        mm(q.sigma_mm[2])
                    ));
                }
                None => cells.extend(["–".to_string(), "–".to_string()]),
            }
        }
        row(out, &cells);
    }
    out.push_str("</table>\n");
}

/// `table-uncertainty-parameters`: the main parameters' 1-sigma (and their components') and
/// the variance factors, per basis.
fn parameters(out: &mut String, b: &[Basis<'_>]) {
    let _ = write!(
        out,
        "<table id=\"table-uncertainty-parameters\">\n<caption>{}</caption>\n",
        esc(&format!(
            "1σ of the main parameters and the variance factors ({})",
            caption_bases(b)
        ))
    );
    let mut cols = vec!["Parameter".to_string(), "Unit".to_string()];
    for x in b {
        cols.push(format!("1σ {} (in Unit)", x.basis.label()));
    }
    cols.push(format!("Components: 1σ ({})", labels(b)));
    let cols_ref: Vec<&str> = cols.iter().map(String::as_str).collect();
    head(out, &cols_ref);
    let sig: Vec<_> = b
        .iter()
        .map(|x| x.report.covariance.as_ref().map(main_sigmas).unwrap_or_default())
        .collect();
    let Some(names) = sig.iter().find(|s| !s.is_empty()) else {
        let _ = writeln!(
            out,
            "<tr><td colspan=\"{}\">No parameter covariance (singular normal matrix or too few \
             residuals).</td></tr>",
            cols.len()
        );
        out.push_str("</table>\n");
        return;
    };
    for m in names {
        let mut cells = vec![esc(&m.parameter), esc(m.unit)];
        let found: Vec<_> = sig
            .iter()
            .map(|s| s.iter().find(|q| q.parameter == m.parameter))
            .collect();
        for f in &found {
            cells.push(f.map_or_else(|| "–".into(), |q| value(q.sigma, q.unit)));
        }
        let comps: Vec<String> = m
            .components
            .iter()
            .map(|(name, _)| {
                let vals: Vec<String> = found
                    .iter()
                    .map(|f| {
                        f.and_then(|q| q.components.iter().find(|(n, _)| n == name))
                            .map_or_else(|| "–".into(), |(_, v)| value(*v, m.unit))
                    })
                    .collect();
                format!("{} {}", esc(name), vals.join(" / "))
            })
            .collect();
        cells.push(comps.join("<br>"));
        row(out, &cells);
    }
    let factors: Vec<_> = b
        .iter()
        .map(|x| x.report.covariance.as_ref().map(variance_factors))
        .collect();
    for (k, kind) in truscal_geometry::uncertainty::VARIANCE_KINDS.iter().enumerate() {
        let mut cells = vec![
            esc(&format!("variance factor, {kind}")),
            "estimated / assumed variance".into(),
        ];
        for f in &factors {
            cells.push(f.as_ref().map_or_else(|| "–".into(), |f| num(f[k].1, 3)));
        }
        cells.push(String::new());
        row(out, &cells);
    }
    out.push_str("</table>\n");
}
