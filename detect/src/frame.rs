//! Reusable `f32` image buffers (row-major, pixel centres at integer `(u, v)`), conversion from
//! 8-bit frames and bilinear sampling.

use image::GrayImage;

/// A row-major `f32` image used as a filter buffer. Grown on demand, never shrunk, so it can be
/// reused across frames without allocating.
#[derive(Debug, Clone, Default)]
pub struct Plane {
    width: usize,
    height: usize,
    data: Vec<f32>,
}

impl Plane {
    /// A zero-filled plane of `width x height` pixels.
    pub fn new(width: usize, height: usize) -> Plane {
        Plane {
            width,
            height,
            data: vec![0.0; width * height],
        }
    }

    /// Resizes to `width x height` (contents unspecified afterwards; no allocation if it fits).
    pub fn resize(&mut self, width: usize, height: usize) {
        self.width = width;
        self.height = height;
        let n = width * height;
        if self.data.len() < n {
            self.data.resize(n, 0.0);
        }
    }

    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// All pixels, row-major.
    pub fn data(&self) -> &[f32] {
        &self.data[..self.width * self.height]
    }

    /// All pixels, row-major, mutable.
    pub fn data_mut(&mut self) -> &mut [f32] {
        let n = self.width * self.height;
        &mut self.data[..n]
    }

    /// Row `v` (panics if `v >= height`, like slice indexing).
    #[inline]
    pub fn row(&self, v: usize) -> &[f32] {
        &self.data[v * self.width..(v + 1) * self.width]
    }

    /// Row `v`, mutable.
    #[inline]
    pub fn row_mut(&mut self, v: usize) -> &mut [f32] {
        let w = self.width;
        &mut self.data[v * w..(v + 1) * w]
    }

    /// Pixel at integer `(u, v)`, or `None` outside.
    #[inline]
    pub fn get(&self, u: isize, v: isize) -> Option<f32> {
        if u < 0 || v < 0 || u as usize >= self.width || v as usize >= self.height {
            None
        } else {
            Some(self.data[v as usize * self.width + u as usize])
        }
    }

    /// Bilinear sample at `(u, v)` (pixel centres at integers); `None` outside the pixel-centre hull.
    #[inline(always)]
    pub fn sample(&self, u: f64, v: f64) -> Option<f32> {
        if !(u >= 0.0 && v >= 0.0) || self.width == 0 || self.height == 0 {
            return None;
        }
        // (sizes and cells as `i64`, exact: a plane's pixel count fits in `isize`; cheaper
        // conversions than from `usize`)
        let (wm, hm) = ((self.width - 1) as i64, (self.height - 1) as i64);
        if u > wm as f64 || v > hm as f64 {
            return None;
        }
        // (within `0..=wm`, truncation is the floor)
        let u0 = (u as i64).min(wm - 1).max(0);
        let v0 = (v as i64).min(hm - 1).max(0);
        let fu = (u - u0 as f64) as f32;
        let fv = (v - v0 as f64) as f32;
        let (u0, v0) = (u0 as usize, v0 as usize);
        let i = v0 * self.width + u0;
        let d = &self.data;
        let (u1, v1) = (
            usize::from(self.width > 1),
            if self.height > 1 { self.width } else { 0 },
        );
        let a = d[i] + (d[i + u1] - d[i]) * fu;
        let b = d[i + v1] + (d[i + v1 + u1] - d[i + v1]) * fu;
        Some(a + (b - a) * fv)
    }

    /// Copies an 8-bit frame into this plane (as gray levels 0..255).
    pub fn load_gray(&mut self, frame: &GrayImage) {
        let (w, h) = (frame.width() as usize, frame.height() as usize);
        self.resize(w, h);
        for (dst, &src) in self.data_mut().iter_mut().zip(frame.as_raw().iter()) {
            *dst = f32::from(src);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bilinear_sampling_is_exact_on_planes_and_none_outside() {
        let mut p = Plane::new(5, 4);
        for v in 0..4 {
            for (u, x) in p.row_mut(v).iter_mut().enumerate() {
                *x = 2.0 * u as f32 + 3.0 * v as f32;
            }
        }
        for &(u, v) in &[(0.0, 0.0), (1.25, 2.5), (4.0, 3.0), (3.9, 0.1)] {
            let s = p.sample(u, v).expect("inside");
            assert!((f64::from(s) - (2.0 * u + 3.0 * v)).abs() < 1e-5, "{u} {v} {s}");
        }
        assert!(p.sample(-0.1, 1.0).is_none());
        assert!(p.sample(4.01, 1.0).is_none());
        assert!(p.sample(f64::NAN, 1.0).is_none());
        assert_eq!(p.get(4, 3), Some(2.0 * 4.0 + 9.0));
        assert_eq!(p.get(5, 0), None);
    }

    /// The former `sample` (floors through `f64::floor`, indices and sizes as `usize`).
    fn sample_ref(p: &Plane, u: f64, v: f64) -> Option<f32> {
        if !(u >= 0.0 && v >= 0.0) || p.width == 0 || p.height == 0 {
            return None;
        }
        let (wm, hm) = ((p.width - 1) as f64, (p.height - 1) as f64);
        if u > wm || v > hm {
            return None;
        }
        let u0 = (u.floor() as usize).min(p.width.saturating_sub(2));
        let v0 = (v.floor() as usize).min(p.height.saturating_sub(2));
        let fu = (u - u0 as f64) as f32;
        let fv = (v - v0 as f64) as f32;
        let i = v0 * p.width + u0;
        let d = &p.data;
        let (u1, v1) = (usize::from(p.width > 1), if p.height > 1 { p.width } else { 0 });
        let a = d[i] + (d[i + u1] - d[i]) * fu;
        let b = d[i + v1] + (d[i + v1 + u1] - d[i + v1]) * fu;
        Some(a + (b - a) * fv)
    }

    #[test]
    fn sampling_equals_the_former_code_bit_for_bit() {
        let mut x = 0x2545_f491_4f6c_dd1du64;
        let mut next = move || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x >> 11) as f64 / (1u64 << 53) as f64
        };
        for (w, h) in [(1usize, 1usize), (1, 5), (5, 1), (2, 2), (7, 4), (64, 48)] {
            let mut p = Plane::new(w, h);
            for x in p.data_mut() {
                *x = (next() * 255.0) as f32;
            }
            let (wf, hf) = (w as f64, h as f64);
            let mut pts = vec![(0.0, 0.0), (wf - 1.0, hf - 1.0), (-0.0, 0.5), (f64::NAN, 0.0)];
            pts.extend([
                (f64::INFINITY, 0.0),
                (0.0, -1e-300),
                (wf - 1.0 + 1e-12, 0.0),
                (1e30, 1.0),
            ]);
            for _ in 0..2000 {
                pts.push((next() * (wf + 1.0) - 0.5, next() * (hf + 1.0) - 0.5));
                // (on pixel centres and cell edges)
                pts.push(((next() * wf).floor(), (next() * hf).floor() + 0.5));
            }
            for (u, v) in pts {
                let (got, want) = (p.sample(u, v), sample_ref(&p, u, v));
                assert_eq!(
                    got.map(f32::to_bits),
                    want.map(f32::to_bits),
                    "{w}x{h} at ({u}, {v})"
                );
            }
        }
    }

    #[test]
    fn load_gray_and_resize_reuse() {
        let img = GrayImage::from_fn(3, 2, |x, y| image::Luma([(x + 10 * y) as u8]));
        let mut p = Plane::new(10, 10);
        p.load_gray(&img);
        assert_eq!((p.width(), p.height()), (3, 2));
        assert_eq!(p.data(), &[0.0, 1.0, 2.0, 10.0, 11.0, 12.0]);
    }
}
