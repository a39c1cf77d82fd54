//! The association's per-stage table (see `truscal_pipeline::associate`).

use truscal_pipeline::associate::Association;

/// One line per stage and plane: the model fitted, the frames it explains, their RMS distance
/// from it (px), and how many frames it gave another candidate or left out.
pub fn table(a: &Association) -> String {
    let mut out = String::from(
        "association: plane  stage                          model         frames  detected  explained  gate_px  rms_px  changed  left-out\n",
    );
    for s in &a.stages {
        out.push_str(&format!(
            "             {:<5}  {:<30} {:<12} {:>7} {:>9} {:>10} {:>8} {:>7} {:>8} {:>9}\n",
            s.plane.as_str(),
            s.stage,
            s.model,
            s.frames,
            s.detected,
            s.explained,
            if s.gate_px.is_finite() {
                format!("{:.1}", s.gate_px)
            } else {
                "-".into()
            },
            if s.rms_px.is_finite() {
                format!("{:.2}", s.rms_px)
            } else {
                "-".into()
            },
            s.changed,
            s.contradicted,
        ));
        if let Some(n) = &s.note {
            out.push_str(&format!("               ({n})\n"));
        }
    }
    out
}
