//! A small declarative layer over plotters' SVG backend: a grid of scatter/line/bar panels
//! rendered to an SVG string (no font files needed: the SVG backend writes `<text>`).

use plotters::coord::Shift;
use plotters::prelude::*;

/// Colour of inliers and plain data points.
pub const BLUE: RGBColor = RGBColor(31, 119, 180);
/// Colour of outliers (drawn as crosses).
pub const RED: RGBColor = RGBColor(214, 39, 40);
/// Colour of fitted lines and circles.
pub const FIT: RGBColor = RGBColor(40, 40, 40);
/// Colour of secondary marks (means, centres).
pub const ORANGE: RGBColor = RGBColor(230, 120, 20);

/// One data series of a panel, in the panel's data units.
pub enum Series {
    /// Filled circles.
    Points {
        data: Vec<(f64, f64)>,
        color: RGBColor,
        label: String,
    },
    /// Crosses (outliers).
    Crosses {
        data: Vec<(f64, f64)>,
        color: RGBColor,
        label: String,
    },
    /// A polyline.
    Line {
        data: Vec<(f64, f64)>,
        color: RGBColor,
        label: String,
        dashed: bool,
    },
    /// Vertical bars `(x0, x1, height)`.
    Bars {
        data: Vec<(f64, f64, f64)>,
        color: RGBColor,
        label: String,
    },
}

impl Series {
    fn label(&self) -> &str {
        match self {
            Series::Points { label, .. }
            | Series::Crosses { label, .. }
            | Series::Line { label, .. }
            | Series::Bars { label, .. } => label,
        }
    }

    fn extent(&self, xs: &mut Vec<f64>, ys: &mut Vec<f64>) {
        match self {
            Series::Points { data, .. } | Series::Crosses { data, .. } | Series::Line { data, .. } => {
                for &(x, y) in data {
                    xs.push(x);
                    ys.push(y);
                }
            }
            Series::Bars { data, .. } => {
                for &(x0, x1, h) in data {
                    xs.extend([x0, x1]);
                    ys.extend([0.0, h]);
                }
            }
        }
    }
}

/// One chart panel.
pub struct Panel {
    /// Caption above the panel.
    pub title: String,
    /// Horizontal axis description (with unit).
    pub x_desc: String,
    /// Vertical axis description (with unit).
    pub y_desc: String,
    /// The series, drawn in order.
    pub series: Vec<Series>,
    /// Same scale on both axes (circles look round).
    pub equal_aspect: bool,
    /// Vertical axis starts at zero (histograms).
    pub y_from_zero: bool,
    /// Tick labels of the vertical axis at integer positions (categorical strip plots).
    pub y_categories: Vec<String>,
    /// Vertical tick labels as integers (counts).
    pub integer_y: bool,
}

impl Panel {
    /// A panel with no special axis options.
    pub fn new(title: impl Into<String>, x_desc: impl Into<String>, y_desc: impl Into<String>) -> Self {
        Self {
            title: title.into(),
            x_desc: x_desc.into(),
            y_desc: y_desc.into(),
            series: Vec::new(),
            equal_aspect: false,
            y_from_zero: false,
            y_categories: Vec::new(),
            integer_y: false,
        }
    }
}

/// `[lo, hi]` of the finite values with 6 % padding; a unit interval around a single value.
fn padded(values: &[f64]) -> (f64, f64) {
    let finite = values.iter().copied().filter(|v| v.is_finite());
    let (lo, hi) = finite.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
        (a.min(v), b.max(v))
    });
    if !lo.is_finite() {
        return (-1.0, 1.0);
    }
    let span = hi - lo;
    if span < 1e-9 * (1.0 + lo.abs().max(hi.abs())) {
        let pad = 0.5 * (1e-3_f64).max(lo.abs() * 0.05);
        return (lo - pad, hi + pad);
    }
    (lo - 0.06 * span, hi + 0.06 * span)
}

/// Widens one of the ranges so that one data unit has the same length on both axes, for a
/// plotting area of `w` x `h` pixels.
fn equalise(x: (f64, f64), y: (f64, f64), w: f64, h: f64) -> ((f64, f64), (f64, f64)) {
    let (sx, sy) = ((x.1 - x.0) / w, (y.1 - y.0) / h);
    if sx > sy {
        let c = 0.5 * (y.0 + y.1);
        let half = 0.5 * sx * h;
        (x, (c - half, c + half))
    } else {
        let c = 0.5 * (x.0 + x.1);
        let half = 0.5 * sy * w;
        ((c - half, c + half), y)
    }
}

/// Tick label text: decimals to suit the axis span, scientific for tiny spans, no `-0`.
fn tick(v: f64, span: f64, integer: bool) -> String {
    if integer {
        return format!("{:.0}", v.round()).trim_start_matches('-').to_string();
    }
    if span > 0.0 && span < 1e-3 {
        return if v.abs() < span * 1e-6 {
            "0".to_string()
        } else {
            format!("{v:.1e}")
        };
    }
    let decimals = if span >= 50.0 {
        0
    } else if span >= 5.0 {
        1
    } else if span >= 0.5 {
        2
    } else if span >= 0.05 {
        3
    } else {
        4
    };
    let s = format!("{v:.decimals$}");
    if s.trim_start_matches('-').chars().all(|c| c == '0' || c == '.') {
        s.trim_start_matches('-').to_string()
    } else {
        s
    }
}

/// Sample positions of a series, for placing the legend where it hides the least.
fn samples(s: &Series) -> Vec<(f64, f64)> {
    match s {
        Series::Points { data, .. } | Series::Crosses { data, .. } => data.clone(),
        Series::Line { data, .. } => data
            .windows(2)
            .flat_map(|w| {
                (0..20).map(move |i| {
                    let t = f64::from(i) / 20.0;
                    (w[0].0 + (w[1].0 - w[0].0) * t, w[0].1 + (w[1].1 - w[0].1) * t)
                })
            })
            .chain(data.last().copied())
            .collect(),
        Series::Bars { data, .. } => data
            .iter()
            .flat_map(|&(x0, x1, h)| {
                (0..=10).flat_map(move |i| {
                    let y = h * f64::from(i) / 10.0;
                    [(x0, y), (0.5 * (x0 + x1), y), (x1, y)]
                })
            })
            .collect(),
    }
}

/// The corner whose legend-sized box (40 % x 30 % of the plot) covers the fewest samples;
/// ties prefer upper right, upper left, lower right, lower left.
fn legend_corner(series: &[Series], x: (f64, f64), y: (f64, f64)) -> SeriesLabelPosition {
    let pts: Vec<(f64, f64)> = series.iter().flat_map(samples).collect();
    let (xs, ys) = (x.1 - x.0, y.1 - y.0);
    let count = |right: bool, upper: bool| {
        let (xa, xb) = if right {
            (x.1 - 0.4 * xs, x.1)
        } else {
            (x.0, x.0 + 0.4 * xs)
        };
        let (ya, yb) = if upper {
            (y.1 - 0.3 * ys, y.1)
        } else {
            (y.0, y.0 + 0.3 * ys)
        };
        pts.iter()
            .filter(|p| p.0 >= xa && p.0 <= xb && p.1 >= ya && p.1 <= yb)
            .count()
    };
    let options = [
        (SeriesLabelPosition::UpperRight, count(true, true)),
        (SeriesLabelPosition::UpperLeft, count(false, true)),
        (SeriesLabelPosition::LowerRight, count(true, false)),
        (SeriesLabelPosition::LowerLeft, count(false, false)),
    ];
    let best = options.iter().map(|o| o.1).min().unwrap_or(0);
    options
        .into_iter()
        .find(|o| o.1 == best)
        .map_or(SeriesLabelPosition::UpperRight, |o| o.0)
}

type DrawResult = Result<(), String>;

fn err<E: std::fmt::Debug>(e: E) -> String {
    format!("{e:?}")
}

fn draw_panel(area: &DrawingArea<SVGBackend<'_>, Shift>, panel: &Panel) -> DrawResult {
    let (mut xs, mut ys) = (Vec::new(), Vec::new());
    for s in &panel.series {
        s.extent(&mut xs, &mut ys);
    }
    if panel.y_from_zero {
        ys.push(0.0);
    }
    let mut x = padded(&xs);
    let mut y = padded(&ys);
    if panel.y_from_zero {
        y.0 = 0.0;
    }
    if !panel.y_categories.is_empty() {
        y = (-0.6, panel.y_categories.len() as f64 - 0.4);
    }
    let y_label_px: u32 = if panel.y_categories.is_empty() {
        62
    } else {
        let longest = panel
            .y_categories
            .iter()
            .map(|c| c.chars().count())
            .max()
            .unwrap_or(4);
        (longest as u32 * 7 + 16).clamp(62, 220)
    };
    let (w, h) = area.dim_in_pixel();
    if panel.equal_aspect {
        // Room above the data for the legend.
        y.1 += 0.3 * (y.1 - y.0);
        let plot_w = f64::from(w.saturating_sub(y_label_px + 20).max(10));
        let plot_h = f64::from(h.saturating_sub(45 + 30 + 10).max(10));
        (x, y) = equalise(x, y, plot_w, plot_h);
    }
    let mut chart = ChartBuilder::on(area)
        .caption(&panel.title, ("sans-serif", 17))
        .margin(10)
        .x_label_area_size(45)
        .y_label_area_size(y_label_px)
        .build_cartesian_2d(x.0..x.1, y.0..y.1)
        .map_err(err)?;
    let (xspan, yspan) = (x.1 - x.0, y.1 - y.0);
    let xfmt = move |v: &f64| tick(*v, xspan, false);
    let integer_y = panel.integer_y;
    let cats = panel.y_categories.clone();
    let yfmt = move |v: &f64| {
        if cats.is_empty() {
            tick(*v, yspan, integer_y)
        } else {
            let i = v.round();
            if (v - i).abs() < 1e-6 && i >= 0.0 {
                cats.get(i as usize).cloned().unwrap_or_default()
            } else {
                String::new()
            }
        }
    };
    let mut mesh = chart.configure_mesh();
    mesh.x_desc(panel.x_desc.as_str())
        .y_desc(panel.y_desc.as_str())
        .x_labels(6)
        .x_label_formatter(&xfmt)
        .y_label_formatter(&yfmt)
        .light_line_style(RGBColor(235, 235, 235))
        .bold_line_style(RGBColor(210, 210, 210))
        .label_style(("sans-serif", 13))
        .axis_desc_style(("sans-serif", 14));
    if panel.y_categories.is_empty() {
        // Integer labels: no more ticks than integers in range (no repeated labels).
        let n = if panel.integer_y {
            ((y.1 - y.0).floor() as usize + 1).clamp(2, 6)
        } else {
            6
        };
        mesh.y_labels(n);
    } else {
        mesh.y_labels(panel.y_categories.len() * 2 + 1);
    }
    mesh.draw().map_err(err)?;
    let mut labelled = false;
    for s in &panel.series {
        let label = s.label().to_string();
        match s {
            Series::Points { data, color, .. } => {
                let c = *color;
                let a = chart
                    .draw_series(data.iter().map(|&p| Circle::new(p, 3, c.filled())))
                    .map_err(err)?;
                if !label.is_empty() {
                    a.label(label).legend(move |p| Circle::new(p, 3, c.filled()));
                }
            }
            Series::Crosses { data, color, .. } => {
                let c = *color;
                let a = chart
                    .draw_series(data.iter().map(|&p| Cross::new(p, 5, c.stroke_width(2))))
                    .map_err(err)?;
                if !label.is_empty() {
                    a.label(label)
                        .legend(move |p| Cross::new(p, 5, c.stroke_width(2)));
                }
            }
            Series::Line {
                data, color, dashed, ..
            } => {
                let c = *color;
                let a = if *dashed {
                    chart
                        .draw_series(DashedLineSeries::new(
                            data.iter().copied(),
                            6,
                            4,
                            c.stroke_width(1),
                        ))
                        .map_err(err)?
                } else {
                    chart
                        .draw_series(LineSeries::new(data.iter().copied(), c.stroke_width(2)))
                        .map_err(err)?
                };
                if !label.is_empty() {
                    a.label(label)
                        .legend(move |(px, py)| PathElement::new(vec![(px - 8, py), (px + 8, py)], c));
                }
            }
            Series::Bars { data, color, .. } => {
                let c = *color;
                let a =
                    chart
                        .draw_series(data.iter().map(|&(x0, x1, hgt)| {
                            Rectangle::new([(x0, 0.0), (x1, hgt)], c.mix(0.75).filled())
                        }))
                        .map_err(err)?;
                if !label.is_empty() {
                    a.label(label).legend(move |(px, py)| {
                        Rectangle::new([(px - 6, py - 5), (px + 6, py + 5)], c.filled())
                    });
                }
            }
        }
        labelled |= !s.label().is_empty();
    }
    if labelled {
        chart
            .configure_series_labels()
            .position(legend_corner(&panel.series, x, y))
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(180, 180, 180))
            .label_font(("sans-serif", 13))
            .draw()
            .map_err(err)?;
    }
    Ok(())
}

/// Renders `panels` on a `rows` x `cols` grid of `size` pixels into an SVG document.
///
/// Fails with plotters' message (never for finite data in practice).
pub fn render_grid(size: (u32, u32), rows: usize, cols: usize, panels: &[Panel]) -> Result<String, String> {
    let mut buf = String::new();
    {
        let root = SVGBackend::with_string(&mut buf, size).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let areas = root.split_evenly((rows, cols));
        for (area, panel) in areas.iter().zip(panels) {
            draw_panel(area, panel)?;
        }
        root.present().map_err(err)?;
    }
    Ok(buf)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_renders_svg_with_titles_and_survives_degenerate_data() {
        let mut a = Panel::new("A & B", "x (mm)", "y (mm)");
        a.series.push(Series::Points {
            data: vec![(1.0, 1.0), (1.0, 1.0), (f64::NAN, 2.0)],
            color: BLUE,
            label: "inliers".into(),
        });
        let mut b = Panel::new("hist", "e (mm)", "count");
        b.y_from_zero = true;
        b.series.push(Series::Bars {
            data: vec![(0.0, 0.1, 3.0), (0.1, 0.2, 1.0)],
            color: BLUE,
            label: String::new(),
        });
        let svg = render_grid((600, 300), 1, 2, &[a, b]).expect("renders");
        assert!(svg.starts_with("<svg"), "{}", &svg[..40.min(svg.len())]);
        // the title is escaped (a bare `&` is not XML)
        assert!(svg.contains("A &amp; B"), "{svg}");
        assert!(!svg.contains("A & B"), "unescaped title in {svg}");
        assert!(svg.contains("hist"));
    }

    #[test]
    fn equal_aspect_matches_scales() {
        let ((x0, x1), (y0, y1)) = equalise((0.0, 10.0), (0.0, 1.0), 200.0, 100.0);
        assert!(((x1 - x0) / 200.0 - (y1 - y0) / 100.0).abs() < 1e-12);
        assert!(x0 == 0.0 && x1 == 10.0);
    }
}
