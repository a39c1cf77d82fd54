//! Region growing for spot detection: a flood fill from a seed over the pixels above a level,
//! inside a window (and optionally a slab across a direction), with the region's weighted
//! moments. Buffers are reused across calls ([`FloodScratch`]).

use crate::frame::Plane;

/// Reusable buffers of [`flood`]: visit marks per pixel (an epoch per call, so nothing is
/// cleared between calls) and the fill's stack.
#[derive(Debug, Clone, Default)]
pub struct FloodScratch {
    stack: Vec<(usize, usize)>,
    mark: Vec<u32>,
    epoch: u32,
}

impl FloodScratch {
    /// Makes room for frames of `pixels` pixels (marks of earlier frames never match a new
    /// epoch, so they need no clearing).
    pub fn prepare(&mut self, pixels: usize) {
        if self.mark.len() < pixels {
            self.mark = vec![0; pixels];
            self.epoch = 0;
        }
    }
}

/// Weighted moments of a 4-connected region above a level inside a window.
#[derive(Debug, Clone, Copy)]
pub struct Region {
    /// Weighted centroid offset from the seed, pixels.
    pub mean: (f64, f64),
    /// Weighted covariance eigenvalues (major, minor), pixels^2.
    pub eig: (f64, f64),
    /// Weighted covariance `(cuu, cvv, cuv)`, pixels^2.
    pub cov: (f64, f64, f64),
    /// The region reached the window's border.
    pub touches: bool,
}

/// Flood fill from `(u0, v0)` over pixels of `g` above `level` within `r` pixels (Chebyshev) and,
/// if `slab = Some((d, half))`, within `half` pixels of the seed along the unit direction `d`.
pub fn flood(
    g: &Plane,
    u0: usize,
    v0: usize,
    level: f32,
    r: usize,
    slab: Option<((f64, f64), f64)>,
    fs: &mut FloodScratch,
) -> Option<Region> {
    let (w, h) = (g.width(), g.height());
    let (ulo, uhi) = (u0.saturating_sub(r), u0.saturating_add(r).min(w - 1));
    let (vlo, vhi) = (v0.saturating_sub(r), v0.saturating_add(r).min(h - 1));
    fs.epoch = fs.epoch.wrapping_add(1);
    if fs.epoch == 0 {
        fs.mark.iter_mut().for_each(|m| *m = 0);
        fs.epoch = 1;
    }
    let epoch = fs.epoch;
    fs.stack.clear();
    fs.stack.push((u0, v0));
    fs.mark[v0 * w + u0] = epoch;
    let (mut sw, mut su, mut sv, mut suu, mut svv, mut suv) = (0.0f64, 0.0, 0.0, 0.0, 0.0, 0.0);
    let mut touches = false;
    while let Some((u, v)) = fs.stack.pop() {
        let wt = f64::from(g.row(v)[u] - level);
        let (fu, fv) = ((u as f64) - u0 as f64, (v as f64) - v0 as f64);
        sw += wt;
        su += wt * fu;
        sv += wt * fv;
        suu += wt * fu * fu;
        svv += wt * fv * fv;
        suv += wt * fu * fv;
        // (`(u, v)` lies in the window: a neighbour leaves it only across the side it steps to)
        let inside = [u > ulo, u < uhi, v > vlo, v < vhi];
        if inside.contains(&false) {
            touches = true;
        }
        for (ok, (nu, nv)) in inside.into_iter().zip([
            (u.wrapping_sub(1), v),
            (u + 1, v),
            (u, v.wrapping_sub(1)),
            (u, v + 1),
        ]) {
            if !ok {
                continue;
            }
            // (the cheap tests first: most neighbours are visited already or below the level)
            let i = nv * w + nu;
            if fs.mark[i] == epoch || !(g.row(nv)[nu] > level) {
                continue;
            }
            if let Some(((du, dv), half)) = slab {
                let along = (nu as f64 - u0 as f64) * du + (nv as f64 - v0 as f64) * dv;
                if along.abs() > half {
                    continue;
                }
            }
            fs.mark[i] = epoch;
            fs.stack.push((nu, nv));
        }
    }
    if !(sw > 0.0) {
        return None;
    }
    let (mu, mv) = (su / sw, sv / sw);
    let cuu = suu / sw - mu * mu;
    let cvv = svv / sw - mv * mv;
    let cuv = suv / sw - mu * mv;
    let half_tr = 0.5 * (cuu + cvv);
    let disc = (0.25 * (cuu - cvv).powi(2) + cuv * cuv).sqrt();
    Some(Region {
        mean: (mu, mv),
        eig: ((half_tr + disc).max(0.05), (half_tr - disc).max(0.05)),
        cov: (cuu, cvv, cuv),
        touches,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_disk_gives_its_centre_and_round_moments_and_a_long_streak_touches_the_window() {
        let mut g = Plane::new(40, 30);
        for v in 0..30 {
            for (u, x) in g.row_mut(v).iter_mut().enumerate() {
                let (du, dv) = (u as f64 - 20.0, v as f64 - 14.0);
                *x = if du * du + dv * dv <= 16.0 { 10.0 } else { 0.0 };
            }
        }
        let mut fs = FloodScratch::default();
        fs.prepare(40 * 30);
        let r = flood(&g, 21, 14, 5.0, 8, None, &mut fs).expect("region");
        // seed (21, 14), disk centre (20, 14): centroid offset (-1, 0)
        assert!(
            (r.mean.0 + 1.0).abs() < 1e-9 && r.mean.1.abs() < 1e-9,
            "{:?}",
            r.mean
        );
        assert!((r.eig.0 - r.eig.1).abs() < 1e-9 && !r.touches);
        // a second fill from the same seed (a new epoch) sees the whole region again
        let again = flood(&g, 21, 14, 5.0, 8, None, &mut fs).expect("region");
        assert_eq!(again.mean, r.mean);
        // a row-long streak runs out of a small window
        for x in g.row_mut(3) {
            *x = 10.0;
        }
        assert!(flood(&g, 5, 3, 5.0, 4, None, &mut fs).expect("streak").touches);
        // nothing above the level at the seed
        assert!(flood(&g, 0, 29, 5.0, 4, None, &mut fs).is_none());
    }
}
