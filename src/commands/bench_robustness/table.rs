//! The benchmark's table: one row per session and the totals, for the terminal and as CSV.

use std::fmt::Write as _;

use truscal_geometry::Plane;

use super::figures::{PlaneFigures, SessionResult, Total};

/// The CSV header, in column order.
pub const CSV_COLUMNS: [&str; 40] = [
    "seed",
    "calibrated",
    "why",
    "s_visible",
    "s_found",
    "s_found_rate",
    "s_median_px",
    "s_p95_px",
    "t_visible",
    "t_found",
    "t_found_rate",
    "t_median_px",
    "t_p95_px",
    "s_needle_free",
    "s_false_positives",
    "t_needle_free",
    "t_false_positives",
    "system_mae_mm",
    "floor_mae_mm",
    "mae_over_floor",
    "needle_at_55_mm",
    "s_fov_max_mm",
    "t_fov_max_mm",
    "warnings",
    "simulate_s",
    "detect_s",
    "calibrate_s",
    "total_s",
    "s_needle_echo_db",
    "t_needle_echo_db",
    "s_shadow",
    "t_shadow",
    "s_reverberations",
    "t_reverberations",
    "s_comet_tail",
    "t_comet_tail",
    "tip_falloff_mm",
    "apex_in_session_toml",
    "s_screen_frame",
    "t_fan_half_angle_deg",
];

fn opt(x: Option<f64>, prec: usize) -> String {
    x.filter(|v| v.is_finite())
        .map_or_else(String::new, |v| format!("{v:.prec$}"))
}

fn num(x: f64, prec: usize) -> String {
    opt(Some(x), prec)
}

fn plane<'a>(r: &'a SessionResult, p: Plane) -> std::borrow::Cow<'a, PlaneFigures> {
    r.planes.get(&p).map_or_else(
        || std::borrow::Cow::Owned(PlaneFigures::default()),
        std::borrow::Cow::Borrowed,
    )
}

/// A CSV field, quoted when it holds a comma, quote or newline.
fn field(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// `robustness.csv`: one row per session ([`CSV_COLUMNS`]; empty where there is no value).
pub fn csv(results: &[SessionResult]) -> String {
    let mut out = CSV_COLUMNS.join(",") + "\n";
    for r in results {
        let (s, t) = (plane(r, Plane::S), plane(r, Plane::T));
        let a = r.appearance.as_ref();
        let look = |p: Plane| a.map(|a| *a.render(p));
        let flag = |b: Option<bool>| b.map_or_else(String::new, |b| b.to_string());
        let mut row = vec![
            r.seed.to_string(),
            r.calibrated.to_string(),
            field(r.why.as_deref().unwrap_or("")),
        ];
        for f in [&s, &t] {
            row.extend([
                f.visible.to_string(),
                f.found.to_string(),
                num(f.found_rate(), 4),
                num(f.median_px, 3),
                num(f.p95_px, 3),
            ]);
        }
        for f in [&s, &t] {
            row.extend([f.needle_free.to_string(), f.false_positives.to_string()]);
        }
        row.extend([
            opt(r.system_mae_mm, 4),
            opt(r.floor_mae_mm, 4),
            opt(r.ratio(), 3),
            opt(r.needle_at_55_mm, 4),
            opt(r.fov_max_mm.get(&Plane::S).copied(), 4),
            opt(r.fov_max_mm.get(&Plane::T).copied(), 4),
            r.warnings.to_string(),
            num(r.seconds.simulate, 2),
            num(r.seconds.detect, 2),
            num(r.seconds.calibrate, 2),
            num(r.seconds.total, 2),
        ]);
        for p in Plane::ALL {
            row.push(opt(look(p).map(|l| l.needle_echo_db), 2));
        }
        for p in Plane::ALL {
            row.push(opt(look(p).map(|l| l.shadow_strength), 3));
        }
        for p in Plane::ALL {
            row.push(look(p).map_or_else(String::new, |l| l.reverb_count.to_string()));
        }
        for p in Plane::ALL {
            row.push(flag(look(p).map(|l| l.comet_tail)));
        }
        row.extend([
            opt(a.map(|a| a.s_render.tip_falloff_mm), 3),
            flag(a.map(|a| a.apex_in_session_toml)),
            flag(a.map(|a| a.s_screen.is_some())),
            opt(a.map(|a| a.t_plane.half_angle_deg), 1),
        ]);
        debug_assert_eq!(row.len(), CSV_COLUMNS.len());
        out += &row.join(",");
        out.push('\n');
    }
    out
}

fn pct(f: &PlaneFigures) -> String {
    if f.visible == 0 {
        "-".into()
    } else {
        format!("{:.1}%", 100.0 * f.found_rate())
    }
}

fn dash(s: String) -> String {
    if s.is_empty() {
        "-".into()
    } else {
        s
    }
}

const HEADER: &str = "seed        cal  S found  S med  S p95  T found  T med  T p95   FP (free)   MAE mm  floor mm  ratio  n@55 mm  S fov mm  T fov mm   time s";

fn row(
    s: &mut String,
    name: &str,
    cal: &str,
    sp: &PlaneFigures,
    tp: &PlaneFigures,
    calib: [Option<f64>; 6],
    seconds: f64,
) {
    let fp = sp.false_positives + tp.false_positives;
    let free = sp.needle_free + tp.needle_free;
    let [mae, floor, ratio, n55, sfov, tfov] = calib.map(|x| dash(opt(x, 3)));
    let _ = writeln!(
        s,
        "{name:<10} {cal:>4} {:>8} {:>6} {:>6} {:>8} {:>6} {:>6} {:>11} {:>8} {:>9} {:>6} {:>8} {:>9} {:>9} {:>8.1}",
        pct(sp),
        dash(num(sp.median_px, 2)),
        dash(num(sp.p95_px, 2)),
        pct(tp),
        dash(num(tp.median_px, 2)),
        dash(num(tp.p95_px, 2)),
        format!("{fp}/{free}"),
        mae,
        floor,
        ratio,
        n55,
        sfov,
        tfov,
        seconds
    );
}

/// The terminal table: a row per session (a failed session's reason below it), the pooled
/// total and the worst session.
pub fn render(results: &[SessionResult], total: &Total) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "{HEADER}");
    for r in results {
        let (sp, tp) = (plane(r, Plane::S), plane(r, Plane::T));
        row(
            &mut s,
            &r.seed.to_string(),
            if r.calibrated { "yes" } else { "no" },
            &sp,
            &tp,
            [
                r.system_mae_mm,
                r.floor_mae_mm,
                r.ratio(),
                r.needle_at_55_mm,
                r.fov_max_mm.get(&Plane::S).copied(),
                r.fov_max_mm.get(&Plane::T).copied(),
            ],
            r.seconds.total,
        );
        if let Some(why) = &r.why {
            let _ = writeln!(s, "           why: {why}");
        }
    }
    let empty = PlaneFigures::default();
    let (sp, tp) = (
        total.planes.get(&Plane::S).unwrap_or(&empty),
        total.planes.get(&Plane::T).unwrap_or(&empty),
    );
    let ratio = match (total.mean_mae_mm, total.mean_floor_mae_mm) {
        (Some(m), Some(f)) if f > 0.0 => Some(m / f),
        _ => None,
    };
    row(
        &mut s,
        "total",
        &format!("{}/{}", total.calibrated, total.sessions),
        sp,
        tp,
        [
            total.mean_mae_mm,
            total.mean_floor_mae_mm,
            ratio,
            total.mean_needle_at_55_mm,
            total.mean_fov_max_mm.get(&Plane::S).copied(),
            total.mean_fov_max_mm.get(&Plane::T).copied(),
        ],
        total.mean_seconds,
    );
    let worst = |p: Plane| {
        total
            .worst_found_rate
            .get(&p)
            .map_or("-".into(), |r| format!("{:.1}%", 100.0 * r))
    };
    let _ = writeln!(
        s,
        "(total: detection pooled over all frames; calibration figures the mean over calibrated sessions, time the mean per session; \
         lowest found rate of a session: S {}, T {}; largest MAE {} mm)",
        worst(Plane::S),
        worst(Plane::T),
        dash(opt(total.max_mae_mm, 3))
    );
    s
}
