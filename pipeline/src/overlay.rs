//! Frames with detections drawn, for people to look at.

use image::{GrayImage, Rgb, RgbImage};

/// Colour of a detection mark (red).
pub const DETECTION_RGB: [u8; 3] = [255, 40, 40];
/// Colour of a label mark (green).
pub const LABEL_RGB: [u8; 3] = [40, 255, 80];

fn put(img: &mut RgbImage, x: i64, y: i64, c: [u8; 3]) {
    if x >= 0 && y >= 0 && x < i64::from(img.width()) && y < i64::from(img.height()) {
        img.put_pixel(x as u32, y as u32, Rgb(c));
    }
}

/// A cross of half-size `r` pixels centred on `(u, v)`.
pub fn draw_cross(img: &mut RgbImage, (u, v): (f64, f64), r: i64, c: [u8; 3]) {
    let (x, y) = (u.round() as i64, v.round() as i64);
    for d in -r..=r {
        if d.abs() > 2 {
            put(img, x + d, y, c);
            put(img, x, y + d, c);
        }
    }
}

/// A circle of radius `r` pixels centred on `(u, v)`.
pub fn draw_circle(img: &mut RgbImage, (u, v): (f64, f64), r: f64, c: [u8; 3]) {
    let n = (r * 8.0).max(16.0) as usize;
    for i in 0..n {
        let a = i as f64 / n as f64 * std::f64::consts::TAU;
        put(
            img,
            (u + r * a.cos()).round() as i64,
            (v + r * a.sin()).round() as i64,
            c,
        );
    }
}

/// The frame in colour with the label (green circle) and the detection (red cross) drawn.
pub fn overlay(frame: &GrayImage, label: Option<(f64, f64)>, detections: &[(f64, f64)]) -> RgbImage {
    let mut img = RgbImage::from_fn(frame.width(), frame.height(), |x, y| {
        let g = frame.get_pixel(x, y).0[0];
        Rgb([g, g, g])
    });
    if let Some(l) = label {
        draw_circle(&mut img, l, 9.0, LABEL_RGB);
    }
    for &d in detections {
        draw_cross(&mut img, d, 12, DETECTION_RGB);
    }
    img
}
