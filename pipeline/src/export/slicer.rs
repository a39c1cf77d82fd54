//! 3D Slicer: one ITK transform file (`.tfm`, text) per plane, `ImageToFlange_<P>.tfm`, and
//! `NeedleTipToFlange.tfm`, in a folder.
//!
//! Conventions: millimetres. Slicer's world is RAS; the calibration's frames (the flange `L`, the
//! image plane) are taken as RAS in Slicer (x = R, y = A, z = S). Slicer, like ITK, stores a
//! transform in a file as the resampling transform ("from parent") in LPS, so the file holds
//! `F * inverse(L_T_img) * F` with `F = diag(-1, -1, 1)`: loaded in Slicer, the transform node's
//! "to parent" matrix is `L_T_img(0, 0)` itself (image-plane mm to flange mm). The pixel scale is
//! not in the transform: give the image volume the spacing `sx, sy` (in each file's comment).

use std::path::{Path, PathBuf};

use nalgebra::Matrix4;

use super::{num, ExportError, Loaded};
use crate::atomic::OutputDir;

/// The ITK text of the resampling (LPS) transform for a RAS "to parent" matrix `m` (rows, mm).
pub fn tfm_text(m: &[[f64; 4]; 4], comment: &str) -> String {
    let m = Matrix4::from_fn(|i, j| m[i][j]);
    let f = Matrix4::from_diagonal(&nalgebra::Vector4::new(-1.0, -1.0, 1.0, 1.0));
    let inv = m.try_inverse().unwrap_or_else(Matrix4::identity);
    let itk = f * inv * f;
    let mut p: Vec<String> = Vec::with_capacity(12);
    for i in 0..3 {
        for j in 0..3 {
            p.push(num(itk[(i, j)]));
        }
    }
    for i in 0..3 {
        p.push(num(itk[(i, 3)]));
    }
    format!(
        "#Insight Transform File V1.0\n# {comment}\n#Transform 0\nTransform: AffineTransform_double_3_3\nParameters: {}\nFixedParameters: 0 0 0\n",
        p.join(" ")
    )
}

/// Writes the `.tfm` files into the folder `out` (created); returns them.
pub fn write(cal: &Loaded, out: &Path) -> Result<Vec<PathBuf>, ExportError> {
    let dir = OutputDir::prepare(out, true)?;
    let mut files = Vec::new();
    for (plane, rows, [sx, sy]) in cal.planes() {
        let text = tfm_text(
            rows,
            &format!(
                "truscal: L_T_img(0,0) of plane {plane} (to parent, RAS, mm); image spacing {} {} mm/px",
                num(sx),
                num(sy)
            ),
        );
        files.push(dir.write(&format!("ImageToFlange_{plane}.tfm"), text.as_bytes())?);
    }
    let tip = cal.tip_matrix();
    let text = tfm_text(
        &tip,
        "truscal: needle tip P_t(0) in the right flange R (to parent, RAS, mm)",
    );
    files.push(dir.write("NeedleTipToFlange.tfm", text.as_bytes())?);
    Ok(files)
}
