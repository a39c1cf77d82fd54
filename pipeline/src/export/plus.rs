//! PLUS: a `CoordinateDefinitions` XML fragment to paste into a PLUS device set configuration.
//!
//! Conventions: PLUS's `Image` frame is in pixels (MF orientation: x toward the marked side, y
//! away from the transducer; the session's frames are used as recorded) and `Probe` is the
//! tracked body carrying the probe, here the left flange `L`. So `Image<P>ToProbe` is
//! `L_T_img(0, 0) * diag(sx, sy, 1, 1)`: pixels to mm, 16 numbers row by row. `Error` is the RMS
//! residual of the plane's registration (`probe-init/<P>`, mm). The needle tip is `NeedleTipToNeedle`
//! (PLUS's `StylusTipToStylus`: `P_t(0)` in the right flange `R`, identity rotation) with the
//! pivot RMS as its error.

use super::{num, Loaded};

fn transform(from: &str, to: &str, m: &[[f64; 4]; 4], error: Option<f64>) -> String {
    let nums: Vec<String> = m.iter().flatten().map(|v| num(*v)).collect();
    let err = error
        .map(|e| format!(" Error=\"{}\"", num(e)))
        .unwrap_or_default();
    format!(
        "  <Transform From=\"{from}\" To=\"{to}\"\n    Matrix=\"{}\"{err} />\n",
        nums.join(" ")
    )
}

/// The fragment's text.
pub fn coordinate_definitions(cal: &Loaded) -> String {
    let mut s = format!(
        "<!-- truscal export to plus, from {}: ImageToProbe in pixels to mm (Probe = left flange L), errors in mm -->\n<CoordinateDefinitions>\n",
        super::xml_comment(&cal.path.display().to_string())
    );
    for (plane, rows, [sx, sy]) in cal.planes() {
        let reg = cal
            .stage_rms_mm(&format!("probe-init/{plane}"))
            .or_else(|| cal.stage_rms_mm("probe-init"));
        let mut m = *rows;
        for row in m.iter_mut().take(3) {
            row[0] *= sx;
            row[1] *= sy;
        }
        s += &transform(&format!("Image{plane}"), "Probe", &m, reg);
    }
    let tip = cal.tip_matrix();
    s += &transform("NeedleTip", "Needle", &tip, cal.stage_rms_mm("pivot"));
    s += "</CoordinateDefinitions>\n";
    s
}
