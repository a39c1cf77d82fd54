//! The S image inside a larger black frame, as a screen capture or a PLUS recording shows it
//! (the image at an offset, black margins, depth ticks in the left margin).

use image::{GrayImage, Luma};
use nalgebra::{Isometry3, Translation3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::ranges;
use crate::options::LinearPlane;

/// Where the rendered image sits in the written frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ScreenFrame {
    /// Pixel `(u, v)` of the written frame holding the rendered image's pixel `(0, 0)`.
    pub offset_px: [u32; 2],
    /// Size of the written frame `(width, height)`, pixels.
    pub size_px: [u32; 2],
    /// Size of the rendered image inside it `(width, height)`, pixels.
    pub image_px: [u32; 2],
    /// Depth ticks every 10 mm in the left margin (bright marks, as scanners draw them).
    pub depth_ticks: bool,
}

impl ScreenFrame {
    /// A frame around `plane`'s image with margins from [`ranges`].
    pub fn draw(rng: &mut ChaCha8Rng, plane: &LinearPlane) -> Self {
        let side = ranges::SCREEN_MARGIN_SIDE_PX;
        let (left, right) = (
            rng.random_range(side.0..=side.1),
            rng.random_range(side.0..=side.1),
        );
        let top = rng.random_range(ranges::SCREEN_MARGIN_TOP_PX.0..=ranges::SCREEN_MARGIN_TOP_PX.1);
        let bottom = rng.random_range(ranges::SCREEN_MARGIN_BOTTOM_PX.0..=ranges::SCREEN_MARGIN_BOTTOM_PX.1);
        Self {
            offset_px: [left, top],
            size_px: [plane.width_px + left + right, plane.height_px + top + bottom],
            image_px: [plane.width_px, plane.height_px],
            depth_ticks: rng.random_bool(0.5),
        }
    }

    /// A rendered pixel `(u, v)` in the written frame.
    pub fn to_frame(&self, uv: [f64; 2]) -> [f64; 2] {
        [uv[0] + self.offset_px[0] as f64, uv[1] + self.offset_px[1] as f64]
    }

    /// `L_T_img(0, 0)` of the written frame from that of the rendered image: the frame's pixel
    /// `(0, 0)` lies `offset * spacing` before the image's in the plane (mm).
    pub fn image_to_flange(&self, rendered: &Isometry3<f64>, spacing_mm: [f64; 2]) -> Isometry3<f64> {
        rendered
            * Translation3::new(
                -(self.offset_px[0] as f64) * spacing_mm[0],
                -(self.offset_px[1] as f64) * spacing_mm[1],
                0.0,
            )
    }

    /// The written frame: black, the image at the offset, the depth ticks.
    pub fn embed(&self, image: &GrayImage, spacing_mm: [f64; 2]) -> GrayImage {
        let mut out = GrayImage::new(self.size_px[0], self.size_px[1]);
        let [ou, ov] = self.offset_px;
        for (u, v, px) in image.enumerate_pixels() {
            if u + ou < out.width() && v + ov < out.height() {
                out.put_pixel(u + ou, v + ov, *px);
            }
        }
        if self.depth_ticks && ou >= 8 {
            let every = (10.0 / spacing_mm[1].max(1e-3)).round().max(2.0) as u32;
            let mut v = ov;
            while v < ov + image.height() && v + 1 < out.height() {
                for du in 2..7 {
                    for dv in 0..2 {
                        out.put_pixel(ou - du, v + dv, Luma([210]));
                    }
                }
                v += every;
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;

    #[test]
    fn the_image_sits_at_the_offset_and_the_transform_follows_it() {
        let sc = ScreenFrame {
            offset_px: [30, 12],
            size_px: [60, 40],
            image_px: [20, 25],
            depth_ticks: true,
        };
        let img = GrayImage::from_fn(20, 25, |u, v| Luma([(1 + u + 10 * v) as u8]));
        let out = sc.embed(&img, [0.1, 0.4]);
        assert_eq!(out.dimensions(), (60, 40));
        for (u, v, px) in img.enumerate_pixels() {
            assert_eq!(out.get_pixel(u + 30, v + 12), px);
        }
        // black but for the ticks (every 10 mm = 25 rows at 0.4 mm: rows 12, 13), left of the image
        for (u, v, px) in out.enumerate_pixels() {
            let inside = (30..50).contains(&u) && (12..37).contains(&v);
            let tick = (24..=28).contains(&u) && (12..14).contains(&v);
            if !inside {
                assert_eq!(px.0[0] > 0, tick, "({u}, {v})");
            }
        }
        // framed pixel (u + ou, v + ov) maps where the rendered (u, v) did
        let rendered = Isometry3::translation(5.0, -2.0, 1.0)
            * nalgebra::UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3);
        let framed = sc.image_to_flange(&rendered, [0.1, 0.4]);
        let (u, v) = (7.0, 3.0);
        let a = rendered * Point3::new(u * 0.1, v * 0.4, 0.0);
        let [fu, fv] = sc.to_frame([u, v]);
        let b = framed * Point3::new(fu * 0.1, fv * 0.4, 0.0);
        assert!((a - b).norm() < 1e-12);
    }
}
