//! From beam space to the displayed image: the S grid is the image; T is scan-converted
//! from polar samples to the fan (bilinear), black outside the fan.

use image::GrayImage;

use super::grid::{BeamGrid, GridKind};
use crate::options::{ConvexPlane, LinearPlane};

/// The S image of gray levels laid out as the grid (rows = range samples = image rows).
pub(crate) fn linear_image(gray: &[f32], plane: &LinearPlane) -> GrayImage {
    let data: Vec<u8> = gray.iter().map(|g| g.round().clamp(0.0, 255.0) as u8).collect();
    GrayImage::from_raw(plane.width_px, plane.height_px, data)
        .unwrap_or_else(|| GrayImage::new(plane.width_px, plane.height_px))
}

/// The T image: every pixel inside the fan samples the polar gray levels bilinearly.
pub(crate) fn convex_image(gray: &[f32], grid: &BeamGrid, plane: &ConvexPlane) -> GrayImage {
    let mut img = GrayImage::new(plane.width_px, plane.height_px);
    let GridKind::Convex { .. } = grid.kind else {
        return img;
    };
    let [sx, sy] = plane.spacing_mm;
    let (nl, na) = (grid.n_lat, grid.n_ax);
    for (u, v, px) in img.enumerate_pixels_mut() {
        let ar = grid.beam_at([u as f64 * sx, v as f64 * sy]);
        if !(ar[0] >= 0.0 && ar[1] >= 0.0 && ar[0] <= (nl - 1) as f64 && ar[1] <= (na - 1) as f64) {
            continue;
        }
        let (a0, r0) = (ar[0].floor() as usize, ar[1].floor() as usize);
        let (a1, r1) = ((a0 + 1).min(nl - 1), (r0 + 1).min(na - 1));
        let (fa, fr) = ((ar[0] - a0 as f64) as f32, (ar[1] - r0 as f64) as f32);
        let g = |a: usize, r: usize| gray[r * nl + a];
        let top = g(a0, r0) * (1.0 - fa) + g(a1, r0) * fa;
        let bot = g(a0, r1) * (1.0 - fa) + g(a1, r1) * fa;
        px.0[0] = (top * (1.0 - fr) + bot * fr).round().clamp(0.0, 255.0) as u8;
    }
    img
}
