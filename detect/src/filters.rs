//! Separable Gaussian and box blurs and a Hessian ridge filter, all writing into caller-supplied
//! [`Plane`] buffers. Borders are handled by clamping coordinates (edge pixels repeat). The inner
//! loops run over whole row slices (axpy form) so they vectorise and carry no per-pixel bounds checks.

use crate::frame::Plane;

/// Normalised 1-D Gaussian kernel of standard deviation `sigma_px` (radius `ceil(3 sigma)`, at
/// least 1). `sigma_px <= 0` gives the identity kernel `[1]`.
pub fn gaussian_kernel(sigma_px: f32) -> Vec<f32> {
    if !(sigma_px > 0.0) {
        return vec![1.0];
    }
    let r = ((3.0 * sigma_px).ceil() as usize).max(1);
    let mut k: Vec<f32> = (0..=2 * r)
        .map(|i| (-((i as f32 - r as f32).powi(2)) / (2.0 * sigma_px * sigma_px)).exp())
        .collect();
    let s: f32 = k.iter().sum();
    k.iter_mut().for_each(|x| *x /= s);
    k
}

/// Convolves `src` with `kx` along rows and `ky` along columns (odd lengths, centred), using `tmp`
/// for the intermediate result; `dst` is resized to `src`'s size. Borders clamp.
pub fn convolve_separable(src: &Plane, kx: &[f32], ky: &[f32], tmp: &mut Plane, dst: &mut Plane) {
    let (w, h) = (src.width(), src.height());
    tmp.resize(w, h);
    dst.resize(w, h);
    if w == 0 || h == 0 {
        return;
    }
    let rx = kx.len() / 2;
    let mut pad = vec![0.0f32; w + 2 * rx];
    for v in 0..h {
        let row = src.row(v);
        pad[..rx].fill(row[0]);
        pad[rx..rx + w].copy_from_slice(row);
        pad[rx + w..].fill(row[w - 1]);
        let out = tmp.row_mut(v);
        out.fill(0.0);
        for (j, &kj) in kx.iter().enumerate() {
            for (o, &p) in out.iter_mut().zip(&pad[j..j + w]) {
                *o += kj * p;
            }
        }
    }
    let ry = ky.len() / 2;
    for v in 0..h {
        let out = dst.row_mut(v);
        out.fill(0.0);
        for (j, &kj) in ky.iter().enumerate() {
            let vs = (v + j).saturating_sub(ry).min(h - 1);
            for (o, &p) in out.iter_mut().zip(tmp.row(vs)) {
                *o += kj * p;
            }
        }
    }
}

/// Gaussian blur of standard deviation `sigma_px` (isotropic) into `dst`.
pub fn gaussian_blur(src: &Plane, sigma_px: f32, tmp: &mut Plane, dst: &mut Plane) {
    let k = gaussian_kernel(sigma_px);
    convolve_separable(src, &k, &k, tmp, dst);
}

/// Mean over a `(2 rx + 1) x (2 ry + 1)` box (running sums, O(1) per pixel) into `dst`. Borders clamp.
pub fn box_blur(src: &Plane, rx: usize, ry: usize, tmp: &mut Plane, dst: &mut Plane) {
    let (w, h) = (src.width(), src.height());
    tmp.resize(w, h);
    dst.resize(w, h);
    if w == 0 || h == 0 {
        return;
    }
    let nx = (2 * rx + 1) as f32;
    let mut pad = vec![0.0f32; w + 2 * rx + 1];
    for v in 0..h {
        let row = src.row(v);
        pad[..rx].fill(row[0]);
        pad[rx..rx + w].copy_from_slice(row);
        pad[rx + w..].fill(row[w - 1]);
        let out = tmp.row_mut(v);
        // f64 running sum limits drift on wide rows.
        let mut s: f64 = pad[..2 * rx + 1].iter().map(|&x| f64::from(x)).sum();
        for (u, o) in out.iter_mut().enumerate() {
            *o = (s as f32) / nx;
            s += f64::from(pad[u + 2 * rx + 1]) - f64::from(pad[u]);
        }
    }
    let ny = (2 * ry + 1) as f64;
    let mut acc = vec![0.0f64; w];
    for j in 0..=2 * ry {
        let vs = j.saturating_sub(ry).min(h - 1);
        for (a, &p) in acc.iter_mut().zip(tmp.row(vs)) {
            *a += f64::from(p);
        }
    }
    for v in 0..h {
        for (o, &a) in dst.row_mut(v).iter_mut().zip(&acc) {
            *o = (a / ny) as f32;
        }
        let add = (v + ry + 1).min(h - 1);
        let sub = v.saturating_sub(ry);
        let (ra, rs) = (tmp.row(add), tmp.row(sub));
        for ((a, &pa), &ps) in acc.iter_mut().zip(ra).zip(rs) {
            *a += f64::from(pa) - f64::from(ps);
        }
    }
}

/// Bright-ridge strength from the Hessian of an already smoothed image: with eigenvalues
/// `l1 <= l2`, `max(0, -l1 - |l2|)` (strong across a bright line, near zero on blobs and flat areas).
/// If `min_normal_cos2 > 0`, pixels whose ridge normal is further from the `v` axis than
/// `acos(sqrt(min_normal_cos2))` are zeroed (keeps roughly horizontal ridges: S-plane needles).
/// Border pixels are 0. `dst` is resized to `smoothed`'s size.
pub fn ridge_strength(smoothed: &Plane, min_normal_cos2: f32, dst: &mut Plane) {
    let (w, h) = (smoothed.width(), smoothed.height());
    dst.resize(w, h);
    dst.data_mut().fill(0.0);
    if w < 3 || h < 3 {
        return;
    }
    for v in 1..h - 1 {
        let (up, mid, dn) = (smoothed.row(v - 1), smoothed.row(v), smoothed.row(v + 1));
        let out = &mut dst.row_mut(v)[1..w - 1];
        let it = out
            .iter_mut()
            .zip(mid.windows(3))
            .zip(up.windows(3).zip(dn.windows(3)))
            .map(|((o, m), (a, b))| (o, m, a, b));
        for (o, m, a, b) in it {
            let iuu = m[0] - 2.0 * m[1] + m[2];
            let ivv = a[1] - 2.0 * m[1] + b[1];
            let iuv = 0.25 * (b[2] - b[0] - a[2] + a[0]);
            let half_tr = 0.5 * (iuu + ivv);
            let disc = (0.25 * (iuu - ivv) * (iuu - ivv) + iuv * iuv).sqrt();
            let l1 = half_tr - disc;
            let l2 = half_tr + disc;
            let r = -l1 - l2.abs();
            let keep = r > 0.0 && (min_normal_cos2 <= 0.0 || -ivv >= min_normal_cos2 * -l1);
            *o = if keep { r } else { 0.0 };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plane_from(w: usize, h: usize, f: impl Fn(usize, usize) -> f32) -> Plane {
        let mut p = Plane::new(w, h);
        for v in 0..h {
            for (u, x) in p.row_mut(v).iter_mut().enumerate() {
                *x = f(u, v);
            }
        }
        p
    }

    #[test]
    fn gaussian_kernel_is_normalised_symmetric_with_right_variance() {
        for sigma in [0.7f32, 1.5, 3.0] {
            let k = gaussian_kernel(sigma);
            let r = (k.len() / 2) as f32;
            assert!((k.iter().sum::<f32>() - 1.0).abs() < 1e-5);
            for i in 0..k.len() {
                assert!((k[i] - k[k.len() - 1 - i]).abs() < 1e-7);
            }
            let var: f32 = k
                .iter()
                .enumerate()
                .map(|(i, &x)| x * (i as f32 - r).powi(2))
                .sum();
            assert!(
                (var.sqrt() - sigma).abs() < 0.03 * sigma + 0.02,
                "{sigma} {}",
                var.sqrt()
            );
        }
        assert_eq!(gaussian_kernel(0.0), vec![1.0]);
    }

    #[test]
    fn blur_preserves_constants_and_linear_ramps_inside() {
        let p = plane_from(40, 30, |u, v| 3.0 + 0.5 * u as f32 - 0.25 * v as f32);
        let (mut t, mut g, mut b) = (Plane::default(), Plane::default(), Plane::default());
        gaussian_blur(&p, 1.5, &mut t, &mut g);
        box_blur(&p, 3, 2, &mut t, &mut b);
        for v in 6..24 {
            for u in 6..34 {
                let want = 3.0 + 0.5 * u as f32 - 0.25 * v as f32;
                assert!((g.get(u as isize, v as isize).expect("in") - want).abs() < 1e-3);
                assert!((b.get(u as isize, v as isize).expect("in") - want).abs() < 1e-3);
            }
        }
        let c = plane_from(7, 5, |_, _| 9.0);
        gaussian_blur(&c, 2.0, &mut t, &mut g);
        box_blur(&c, 4, 4, &mut t, &mut b);
        assert!(g.data().iter().chain(b.data()).all(|&x| (x - 9.0).abs() < 1e-4));
    }

    #[test]
    fn box_blur_matches_brute_force_with_clamped_borders() {
        let p = plane_from(13, 9, |u, v| ((u * 7 + v * 13) % 11) as f32);
        let (mut t, mut b) = (Plane::default(), Plane::default());
        let (rx, ry) = (2usize, 3usize);
        box_blur(&p, rx, ry, &mut t, &mut b);
        for v in 0..9isize {
            for u in 0..13isize {
                let mut s = 0.0;
                for dv in -(ry as isize)..=ry as isize {
                    for du in -(rx as isize)..=rx as isize {
                        s += p.get((u + du).clamp(0, 12), (v + dv).clamp(0, 8)).expect("in");
                    }
                }
                let want = s / ((2 * rx + 1) * (2 * ry + 1)) as f32;
                assert!((b.get(u, v).expect("in") - want).abs() < 1e-4, "{u} {v}");
            }
        }
    }

    #[test]
    fn gaussian_blur_of_impulse_is_the_kernel_outer_product() {
        let p = plane_from(21, 21, |u, v| if u == 10 && v == 10 { 1.0 } else { 0.0 });
        let (mut t, mut g) = (Plane::default(), Plane::default());
        gaussian_blur(&p, 1.2, &mut t, &mut g);
        let k = gaussian_kernel(1.2);
        let r = k.len() / 2;
        for dv in 0..k.len() {
            for du in 0..k.len() {
                let x = g.get((10 + du - r) as isize, (10 + dv - r) as isize).expect("in");
                assert!((x - k[du] * k[dv]).abs() < 1e-6);
            }
        }
    }

    #[test]
    fn ridge_responds_to_lines_not_blobs_and_respects_orientation() {
        // horizontal bright line at v = 20, bright blob at (60, 40), vertical line at u = 90
        let p = plane_from(120, 60, |u, v| {
            let line = (-((v as f32 - 20.0).powi(2)) / 4.0).exp() * if u < 50 { 100.0 } else { 0.0 };
            let blob = 100.0 * (-((u as f32 - 80.0).powi(2) + (v as f32 - 40.0).powi(2)) / 8.0).exp();
            let vline = 100.0 * (-((u as f32 - 100.0).powi(2)) / 4.0).exp();
            line + blob + vline
        });
        let (mut t, mut g, mut r) = (Plane::default(), Plane::default(), Plane::default());
        gaussian_blur(&p, 1.0, &mut t, &mut g);
        ridge_strength(&g, 0.0, &mut r);
        let on_line = r.get(25, 20).expect("in");
        let on_blob = r.get(80, 40).expect("in");
        let on_vline = r.get(100, 30).expect("in");
        assert!(on_line > 5.0, "{on_line}");
        assert!(on_blob < 0.1 * on_line, "{on_blob} vs {on_line}");
        assert!(on_vline > 5.0);
        ridge_strength(&g, 0.75, &mut r);
        assert!(r.get(100, 30).expect("in") == 0.0);
        assert!(r.get(25, 20).expect("in") > 5.0);
        assert_eq!(r.get(0, 20), Some(0.0));
    }
}
