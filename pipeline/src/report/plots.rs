//! The report's figures (like Fig. 7 of the seed paper): translation tracks with their
//! fitted lines, the rotation track with its fitted circle, residuals against the motor
//! command, and the validation error distribution.

use nalgebra::{Matrix3, Point3, Unit, Vector3};
use serde_json::Value;

use super::chart::{render_grid, Panel, Series, BLUE, FIT, ORANGE, RED};
use crate::calibrate::{StageResult, ValidationResult};

/// Size of a 2x2 figure, px.
const GRID_PX: (u32, u32) = (960, 720);

fn vec_at(v: &Value, path: &[&str]) -> Option<Vector3<f64>> {
    let mut cur = v;
    for key in path {
        cur = cur.get(key)?;
    }
    let a = cur.as_array()?;
    if a.len() != 3 {
        return None;
    }
    let x: Vec<f64> = a.iter().filter_map(Value::as_f64).collect();
    (x.len() == 3 && x.iter().all(|c| c.is_finite())).then(|| Vector3::new(x[0], x[1], x[2]))
}

fn f64_at(v: &Value, path: &[&str]) -> Option<f64> {
    let mut cur = v;
    for key in path {
        cur = cur.get(key)?;
    }
    cur.as_f64().filter(|x| x.is_finite())
}

/// Two unit vectors completing `d` to a right-handed orthonormal basis (deterministic).
fn perp_basis(d: &Unit<Vector3<f64>>) -> (Vector3<f64>, Vector3<f64>) {
    let a = d.into_inner();
    let helper = if a.x.abs() <= a.y.abs() && a.x.abs() <= a.z.abs() {
        Vector3::x()
    } else if a.y.abs() <= a.z.abs() {
        Vector3::y()
    } else {
        Vector3::z()
    };
    let e1 = a.cross(&helper).normalize();
    let e2 = a.cross(&e1);
    (e1, e2)
}

/// The observations' points (finite only) with their commands, residuals and inlier flags.
struct Track {
    points: Vec<Point3<f64>>,
    commands: Vec<f64>,
    residuals: Vec<f64>,
    inliers: Vec<bool>,
}

fn track(stage: &StageResult) -> Track {
    let mut t = Track {
        points: Vec::new(),
        commands: Vec::new(),
        residuals: Vec::new(),
        inliers: Vec::new(),
    };
    for o in &stage.observations {
        let p = Point3::from(o.point_mm);
        if p.iter().all(|c| c.is_finite()) && o.command.is_finite() {
            t.points.push(p);
            t.commands.push(o.command);
            t.residuals.push(o.residual_mm);
            t.inliers.push(o.inlier);
        }
    }
    t
}

/// Centroid and principal direction of the inliers (a fallback when the stage detail has
/// no fitted line).
fn principal_line(t: &Track) -> Option<(Point3<f64>, Unit<Vector3<f64>>)> {
    let pts: Vec<&Point3<f64>> = t
        .points
        .iter()
        .zip(&t.inliers)
        .filter(|(_, &k)| k)
        .map(|(p, _)| p)
        .collect();
    if pts.len() < 2 {
        return None;
    }
    let c = pts.iter().fold(Vector3::zeros(), |s, p| s + p.coords) / pts.len() as f64;
    let cov = pts.iter().fold(Matrix3::zeros(), |s, p| {
        let d = p.coords - c;
        s + d * d.transpose()
    });
    let eig = cov.symmetric_eigen();
    let i = eig.eigenvalues.imax();
    Unit::try_new(eig.eigenvectors.column(i).into_owned(), 1e-12).map(|d| (Point3::from(c), d))
}

/// Points of a panel: the inliers and the outliers, `(x, y)` in data units.
type Split = (Vec<(f64, f64)>, Vec<(f64, f64)>);

/// Splits `(x, y)` pairs into inliers and outliers.
fn split(xy: impl Iterator<Item = (f64, f64)>, inliers: &[bool]) -> Split {
    let (mut a, mut b) = (Vec::new(), Vec::new());
    for (p, &k) in xy.zip(inliers) {
        if p.0.is_finite() && p.1.is_finite() {
            if k {
                a.push(p);
            } else {
                b.push(p);
            }
        }
    }
    (a, b)
}

fn scatter(panel: &mut Panel, (inl, out): Split) {
    panel.series.push(Series::Points {
        data: inl,
        color: BLUE,
        label: "inliers".into(),
    });
    if !out.is_empty() {
        panel.series.push(Series::Crosses {
            data: out,
            color: RED,
            label: "outliers".into(),
        });
    }
}

/// The figure of a translation stage (needle- or probe-translation): the track's points in
/// coordinates along / across the fitted line (two projections of the 3D track, across-line
/// offsets magnified), along-line position against the command with the fitted slope, and
/// residuals against the command. `frame` names the fitting frame, `motor` the command.
pub fn translation_figure(stage: &StageResult, frame: &str, motor: &str) -> Result<String, String> {
    let t = track(stage);
    let from_detail = vec_at(&stage.detail, &["line", "point_mm"])
        .zip(vec_at(&stage.detail, &["line", "direction"]).and_then(|d| Unit::try_new(d, 1e-12)))
        .map(|(p, d)| (Point3::from(p), d));
    let (c, d) = from_detail
        .or_else(|| principal_line(&t))
        .ok_or_else(|| "fewer than two usable track points and no fitted line".to_string())?;
    let (e1, e2) = perp_basis(&d);
    let local: Vec<(f64, f64, f64)> = t
        .points
        .iter()
        .map(|p| {
            let r = p - c;
            (r.dot(&d), r.dot(&e1), r.dot(&e2))
        })
        .collect();
    let (smin, smax) = local
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), l| {
            (a.min(l.0), b.max(l.0))
        });
    let fitted = |label: &str| Series::Line {
        data: vec![(smin, 0.0), (smax, 0.0)],
        color: FIT,
        label: label.into(),
        dashed: false,
    };
    let mut p1 = Panel::new(
        format!("track in {frame}: across-line offset 1"),
        "along the fitted line (mm)",
        "offset ⊥1 (mm)",
    );
    scatter(&mut p1, split(local.iter().map(|l| (l.0, l.1)), &t.inliers));
    p1.series.push(fitted("fitted line"));
    let mut p2 = Panel::new(
        format!("track in {frame}: across-line offset 2"),
        "along the fitted line (mm)",
        "offset ⊥2 (mm)",
    );
    scatter(&mut p2, split(local.iter().map(|l| (l.0, l.2)), &t.inliers));
    p2.series.push(fitted("fitted line"));

    // Along-line position against the command; the fitted slope through the inliers' means.
    let mut p3 = Panel::new(
        "position along the line vs command",
        motor,
        "along the fitted line (mm)",
    );
    let along = split(t.commands.iter().zip(&local).map(|(&c, l)| (c, l.0)), &t.inliers);
    let slope = f64_at(&stage.detail, &["mm_per_mm"]);
    let inl = &along.0;
    if let (Some(k), false) = (slope, inl.is_empty()) {
        let n = inl.len() as f64;
        let (cm, sm) = inl
            .iter()
            .fold((0.0, 0.0), |(a, b), p| (a + p.0 / n, b + p.1 / n));
        let (cmin, cmax) = t
            .commands
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
                (a.min(x), b.max(x))
            });
        p3.series.push(Series::Line {
            data: vec![(cmin, sm + (cmin - cm) * k), (cmax, sm + (cmax - cm) * k)],
            color: FIT,
            label: format!("fit: {k:.4} mm/unit"),
            dashed: false,
        });
    }
    scatter(&mut p3, along);

    let mut p4 = Panel::new("residual vs command", motor, "residual (mm)");
    p4.y_from_zero = true;
    scatter(
        &mut p4,
        split(
            t.commands.iter().copied().zip(t.residuals.iter().copied()),
            &t.inliers,
        ),
    );
    render_grid(GRID_PX, 2, 2, &[p1, p2, p3, p4])
}

/// The figure of the probe-rotation stage: the points projected onto the fitted circle's
/// plane with the circle, the radial and axial deviations, and residuals against the angle.
pub fn rotation_figure(stage: &StageResult) -> Result<String, String> {
    let t = track(stage);
    let center = vec_at(&stage.detail, &["circle", "center_mm"]).map(Point3::from);
    let axis = vec_at(&stage.detail, &["circle", "axis"]).and_then(|a| Unit::try_new(a, 1e-12));
    let radius =
        f64_at(&stage.detail, &["circle", "radius_mm"]).or_else(|| f64_at(&stage.detail, &["radius_mm"]));
    let (Some(c), Some(n), Some(r)) = (center, axis, radius) else {
        return Err("the stage has no fitted circle (centre, axis, radius)".into());
    };
    let (e1, e2) = perp_basis(&n);
    let local: Vec<(f64, f64, f64)> = t
        .points
        .iter()
        .map(|p| {
            let d = p - c;
            (d.dot(&e1), d.dot(&e2), d.dot(&n))
        })
        .collect();
    let mut p1 = Panel::new(
        "points projected onto the circle's plane (in L)",
        "in-plane e1 (mm)",
        "in-plane e2 (mm)",
    );
    p1.equal_aspect = true;
    let circle: Vec<(f64, f64)> = (0..=360)
        .map(|i| {
            let a = f64::from(i).to_radians();
            (r * a.cos(), r * a.sin())
        })
        .collect();
    p1.series.push(Series::Line {
        data: circle,
        color: FIT,
        label: format!("fitted circle, r = {r:.2} mm"),
        dashed: false,
    });
    p1.series.push(Series::Points {
        data: vec![(0.0, 0.0)],
        color: ORANGE,
        label: "centre c0".into(),
    });
    scatter(&mut p1, split(local.iter().map(|l| (l.0, l.1)), &t.inliers));

    let mut p2 = Panel::new(
        "radial deviation vs angle",
        "probe rotation θ (deg)",
        "radius − r (mm)",
    );
    scatter(
        &mut p2,
        split(
            t.commands
                .iter()
                .zip(&local)
                .map(|(&a, l)| (a, l.0.hypot(l.1) - r)),
            &t.inliers,
        ),
    );
    let mut p3 = Panel::new("axial offset vs angle", "probe rotation θ (deg)", "along n (mm)");
    scatter(
        &mut p3,
        split(t.commands.iter().zip(&local).map(|(&a, l)| (a, l.2)), &t.inliers),
    );
    let mut p4 = Panel::new("residual vs angle", "probe rotation θ (deg)", "residual (mm)");
    p4.y_from_zero = true;
    scatter(
        &mut p4,
        split(
            t.commands.iter().copied().zip(t.residuals.iter().copied()),
            &t.inliers,
        ),
    );
    render_grid(GRID_PX, 2, 2, &[p1, p2, p3, p4])
}

/// Tukey's upper fence `Q3 + 1.5 IQR` of `values` (`+inf` for fewer than 4 values): the
/// validation errors above it are drawn as outliers.
pub fn upper_fence(values: &[f64]) -> f64 {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.len() < 4 {
        return f64::INFINITY;
    }
    v.sort_by(f64::total_cmp);
    let q = |p: f64| {
        let pos = p * (v.len() - 1) as f64;
        let (i, f) = (pos.floor() as usize, pos.fract());
        let hi = v.get(i + 1).copied().unwrap_or(v[i]);
        v[i] + (hi - v[i]) * f
    };
    let (q1, q3) = (q(0.25), q(0.75));
    q3 + 1.5 * (q3 - q1)
}

/// The validation figure: a histogram of all states' tip errors with the MAE marked, and a
/// per-state strip plot; errors above [`upper_fence`] are drawn as red crosses.
pub fn validation_figure(validation: &[ValidationResult]) -> Result<String, String> {
    let all: Vec<f64> = validation
        .iter()
        .flat_map(|v| v.points.iter().map(|p| p.error_mm))
        .filter(|e| e.is_finite())
        .collect();
    if all.is_empty() {
        return Err("no validation errors to plot".into());
    }
    let fence = upper_fence(&all);
    let max = all.iter().copied().fold(0.0_f64, f64::max).max(1e-6);
    let bins = ((all.len() as f64).sqrt().round() as usize).clamp(5, 30);
    let width = max * 1.0001 / bins as f64;
    let mut counts = vec![0usize; bins];
    for e in &all {
        let i = ((e / width).floor().max(0.0) as usize).min(bins - 1);
        counts[i] += 1;
    }
    let mae = all.iter().sum::<f64>() / all.len() as f64;
    let peak = counts.iter().copied().max().unwrap_or(1) as f64;
    let mut h = Panel::new(
        format!("tip error, all states (n = {})", all.len()),
        "error (mm)",
        "frames",
    );
    h.y_from_zero = true;
    h.integer_y = true;
    h.series.push(Series::Bars {
        data: counts
            .iter()
            .enumerate()
            .map(|(i, &c)| (i as f64 * width, (i + 1) as f64 * width, c as f64))
            .collect(),
        color: BLUE,
        label: "frames per bin".into(),
    });
    h.series.push(Series::Line {
        data: vec![(mae, 0.0), (mae, peak * 1.05)],
        color: ORANGE,
        label: format!("MAE {mae:.3} mm"),
        dashed: true,
    });
    if fence.is_finite() && fence < max {
        h.series.push(Series::Line {
            data: vec![(fence, 0.0), (fence, peak * 1.05)],
            color: RED,
            label: format!("outlier fence {fence:.3} mm"),
            dashed: true,
        });
    }

    let mut s = Panel::new("tip error per state", "error (mm)", "");
    s.y_categories = validation.iter().map(|v| v.stage.clone()).collect();
    let (mut inl, mut out) = (Vec::new(), Vec::new());
    for (k, v) in validation.iter().enumerate() {
        for (j, p) in v.points.iter().enumerate() {
            if !p.error_mm.is_finite() {
                continue;
            }
            // Deterministic spread across the row so that equal errors stay visible.
            let jitter = ((j * 7919) % 11) as f64 / 10.0 * 0.5 - 0.25;
            let xy = (p.error_mm, k as f64 + jitter);
            if p.error_mm > fence {
                out.push(xy);
            } else {
                inl.push(xy);
            }
        }
    }
    s.series.push(Series::Points {
        data: inl,
        color: BLUE,
        label: String::new(),
    });
    if !out.is_empty() {
        s.series.push(Series::Crosses {
            data: out,
            color: RED,
            label: "above fence".into(),
        });
    }
    let rows = validation.len().max(1) as u32;
    let strip_h = (rows * 34 + 110).clamp(240, 700);
    render_grid((960, 360 + strip_h), 2, 1, &[h, s])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn perp_basis_is_orthonormal_and_right_handed() {
        for d in [
            Vector3::new(0.1, 0.2, 1.0),
            Vector3::x(),
            Vector3::new(-3.0, 1.0, 0.5),
        ] {
            let d = Unit::new_normalize(d);
            let (e1, e2) = perp_basis(&d);
            assert!(e1.dot(&d).abs() < 1e-12 && e2.dot(&d).abs() < 1e-12 && e1.dot(&e2).abs() < 1e-12);
            assert!((e1.norm() - 1.0).abs() < 1e-12 && (e2.norm() - 1.0).abs() < 1e-12);
            assert!((d.cross(&e1) - e2).norm() < 1e-12);
        }
    }

    #[test]
    fn fence_flags_a_far_value_only() {
        let mut v: Vec<f64> = (0..20).map(|i| 0.5 + 0.01 * f64::from(i)).collect();
        v.push(5.0);
        let f = upper_fence(&v);
        assert!(f > 0.69 && f < 5.0, "fence {f}");
        assert!(upper_fence(&[1.0, 2.0]).is_infinite());
    }
}
