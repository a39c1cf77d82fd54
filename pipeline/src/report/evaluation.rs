//! The figure of `truscal evaluate`: per plane, the cumulative distribution of the tip error
//! against the labels (pixels), with its median and 95th percentile marked and the found rate
//! and false positives in the caption.

use super::chart::{render_grid, Panel, Series, BLUE, ORANGE, RED};
use crate::evaluate::PlaneEvaluation;

/// Size of the figure, px.
const FIGURE_PX: (u32, u32) = (960, 420);

/// Errors beyond this many times the 95th percentile (and beyond 3 px) are left off the axis
/// and counted in the legend, so that a few gross errors do not squeeze the curve.
const AXIS_P95_FACTOR: f64 = 2.0;

/// An SVG with one panel per plane in `evals`: the empirical cumulative distribution of the error
/// of found frames, pixels (a step at every frame). `Err` when no plane has a found frame.
pub fn evaluation_figure(evals: &[PlaneEvaluation]) -> Result<String, String> {
    let mut panels = Vec::new();
    for e in evals {
        let mut errors: Vec<f64> = e
            .frames
            .iter()
            .filter_map(|f| f.error_px)
            .filter(|x| x.is_finite())
            .collect();
        if errors.is_empty() {
            continue;
        }
        errors.sort_by(f64::total_cmp);
        let n = errors.len() as f64;
        // the evaluation's own figures (the table's)
        let (median, p95) = (e.median_px, e.p95_px);
        let x_max = (AXIS_P95_FACTOR * p95).max(3.0);
        let beyond = errors.iter().filter(|&&x| x > x_max).count();
        let mut curve = vec![(0.0, 0.0)];
        for (i, &x) in errors.iter().take_while(|&&x| x <= x_max).enumerate() {
            curve.push((x, 100.0 * i as f64 / n));
            curve.push((x, 100.0 * (i + 1) as f64 / n));
        }
        let last = curve.last().map_or(0.0, |p| p.1);
        curve.push((x_max, last));
        let mut p = Panel::new(
            format!(
                "{}: {}/{} found ({:.1} %), false positives {}/{}",
                e.plane,
                e.found,
                e.visible,
                100.0 * e.found_rate(),
                e.false_positives,
                e.needle_free
            ),
            "tip error against the label (px)",
            "found frames within (%)",
        );
        p.y_from_zero = true;
        let label = if beyond > 0 {
            format!("{} frames ({beyond} beyond {x_max:.1} px)", errors.len())
        } else {
            format!("{} frames", errors.len())
        };
        p.series.push(Series::Line {
            data: curve,
            color: BLUE,
            label,
            dashed: false,
        });
        for (x, color, what) in [(median, ORANGE, "median"), (p95, RED, "p95")] {
            p.series.push(Series::Line {
                data: vec![(x, 0.0), (x, 100.0)],
                color,
                label: format!("{what} {x:.3} px"),
                dashed: true,
            });
        }
        panels.push(p);
    }
    if panels.is_empty() {
        return Err("no found frames to plot".into());
    }
    let cols = panels.len();
    render_grid(FIGURE_PX, 1, cols, &panels)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::evaluate::{quantile, FrameOutcome};
    use truscal_geometry::Plane;

    fn plane_eval(plane: Plane, errors: &[f64], misses: usize) -> PlaneEvaluation {
        let frame = |e: Option<f64>| FrameOutcome {
            stage: "s".into(),
            image: "i.png".into(),
            path: "i.png".into(),
            label: Some((1.0, 1.0)),
            detection: e.map(|e| (1.0 + e, 1.0)),
            error_px: e,
            chosen: None,
            left_out: false,
        };
        let mut frames: Vec<FrameOutcome> = errors.iter().map(|&e| frame(Some(e))).collect();
        frames.extend((0..misses).map(|_| frame(None)));
        let mut sorted = errors.to_vec();
        sorted.sort_by(f64::total_cmp);
        PlaneEvaluation {
            plane,
            visible: frames.len(),
            found: errors.len(),
            needle_free: 0,
            false_positives: 0,
            left_out: 0,
            median_px: quantile(&sorted, 0.5),
            p95_px: quantile(&sorted, 0.95),
            max_px: sorted.last().copied().unwrap_or(f64::NAN),
            mm_per_px: None,
            frames,
        }
    }

    #[test]
    fn one_panel_per_plane_with_found_rate_quantiles_and_the_clipped_tail() {
        // 0.1 to 2.0 px and one gross error: median 1.1, p95 2.0, the axis to 4 px
        let mut e: Vec<f64> = (1..=20).map(|i| 0.1 * i as f64).collect();
        e.push(40.0);
        let s = plane_eval(Plane::S, &e, 1);
        let t = plane_eval(Plane::T, &[0.5, 1.0], 0);
        let svg = evaluation_figure(&[s, t]).expect("figure");
        assert!(svg.starts_with("<svg"), "{}", &svg[..40.min(svg.len())]);
        for want in [
            "S: 21/22 found (95.5 %)",
            "T: 2/2 found (100.0 %)",
            "21 frames (1 beyond 4.0 px)",
            "median 1.100 px",
            "p95 2.000 px",
            "median 0.750 px",
        ] {
            assert!(svg.contains(want), "figure lacks {want:?}");
        }
        // nothing found: no figure
        assert!(evaluation_figure(&[plane_eval(Plane::S, &[], 3)]).is_err());
    }
}
