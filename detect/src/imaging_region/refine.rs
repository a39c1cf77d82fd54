//! Joint refinement of a fan's apex, edge angles and radii over the boundary points of its
//! edges and arcs (Gauss-Newton with Huber weights).

/// A fan's parameters; `None`: that edge or arc was not seen (not refined).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct FanParams {
    /// Apex `(u, v)`, pixels.
    pub apex: (f64, f64),
    /// Left edge angle about `+v`, radians.
    pub left: Option<f64>,
    /// Right edge angle about `+v`, radians.
    pub right: Option<f64>,
    /// Inner radius, pixels.
    pub inner: Option<f64>,
    /// Outer radius, pixels.
    pub outer: Option<f64>,
}

/// The boundary points of each part of a fan, pixels.
pub(super) struct FanPoints<'a> {
    pub left: &'a [(f64, f64)],
    pub right: &'a [(f64, f64)],
    pub inner: &'a [(f64, f64)],
    pub outer: &'a [(f64, f64)],
}

/// Huber weight of a residual (pixels) with a 1-pixel threshold.
fn huber(r: f64) -> f64 {
    let a = r.abs();
    if a <= 1.0 {
        1.0
    } else {
        1.0 / a
    }
}

/// Solves `a x = b` by Gaussian elimination with partial pivoting; `None` when singular.
pub(super) fn solve<const N: usize>(mut a: [[f64; N]; N], mut b: [f64; N]) -> Option<[f64; N]> {
    for col in 0..N {
        let piv = (col..N).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if !(a[piv][col].abs() > 1e-12) {
            return None;
        }
        a.swap(col, piv);
        b.swap(col, piv);
        let pivot_row = a[col];
        for row in col + 1..N {
            let f = a[row][col] / pivot_row[col];
            for (x, p) in a[row].iter_mut().zip(&pivot_row).skip(col) {
                *x -= f * p;
            }
            b[row] -= f * b[col];
        }
    }
    let mut x = [0.0; N];
    for row in (0..N).rev() {
        let s: f64 = (row + 1..N).map(|k| a[row][k] * x[k]).sum();
        x[row] = (b[row] - s) / a[row][row];
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// `p` refined over `pts`: the edge points' distances from the lines through the apex at the
/// edge angles and the arc points' distances from the circles about the apex, minimised together.
/// Parts not seen (or without points) stay as they are; the apex moves only when at least two
/// constraints hold it (two edges, or an edge and an arc, or an arc).
pub(super) fn refine_fan(p: &FanParams, pts: &FanPoints<'_>) -> FanParams {
    let has = |x: Option<f64>, q: &[(f64, f64)]| x.is_some() && !q.is_empty();
    let active = [
        false,
        false,
        has(p.left, pts.left),
        has(p.right, pts.right),
        has(p.inner, pts.inner),
        has(p.outer, pts.outer),
    ];
    let edges = usize::from(active[2]) + usize::from(active[3]);
    let arcs = usize::from(active[4]) + usize::from(active[5]);
    let apex_free = edges + 2 * arcs >= 2;
    let active = [apex_free, apex_free, active[2], active[3], active[4], active[5]];
    let mut x = [
        p.apex.0,
        p.apex.1,
        p.left.unwrap_or(0.0),
        p.right.unwrap_or(0.0),
        p.inner.unwrap_or(0.0),
        p.outer.unwrap_or(0.0),
    ];
    for _ in 0..30 {
        let mut ata = [[0.0; 6]; 6];
        let mut atb = [0.0; 6];
        let mut add = |r: f64, j: [f64; 6]| {
            let w = huber(r);
            for a in 0..6 {
                atb[a] += w * j[a] * r;
                for b in 0..6 {
                    ata[a][b] += w * j[a] * j[b];
                }
            }
        };
        let (au, av) = (x[0], x[1]);
        for (k, q) in [(2, pts.left), (3, pts.right)] {
            if !active[k] {
                continue;
            }
            let (s, c) = x[k].sin_cos();
            for &(qu, qv) in q {
                let (du, dv) = (qu - au, qv - av);
                let mut j = [-c, s, 0.0, 0.0, 0.0, 0.0];
                j[k] = -du * s - dv * c;
                add(du * c - dv * s, j);
            }
        }
        for (k, q) in [(4, pts.inner), (5, pts.outer)] {
            if !active[k] {
                continue;
            }
            for &(qu, qv) in q {
                let (du, dv) = (qu - au, qv - av);
                let rho = du.hypot(dv).max(1e-9);
                let mut j = [-du / rho, -dv / rho, 0.0, 0.0, 0.0, 0.0];
                j[k] = -1.0;
                add(rho - x[k], j);
            }
        }
        let trace: f64 = (0..6).map(|i| ata[i][i]).sum();
        for i in 0..6 {
            if active[i] {
                ata[i][i] += 1e-9 * trace + 1e-12;
            } else {
                ata[i] = [0.0; 6];
                for row in ata.iter_mut() {
                    row[i] = 0.0;
                }
                ata[i][i] = 1.0;
                atb[i] = 0.0;
            }
        }
        let Some(step) = solve(ata, atb.map(|b| -b)) else {
            break;
        };
        let mut size = 0.0f64;
        for i in 0..6 {
            if active[i] {
                x[i] += step[i];
                size = size.max(step[i].abs());
            }
        }
        if !(size > 1e-9) {
            break;
        }
    }
    if !x.iter().all(|v| v.is_finite()) {
        return *p;
    }
    let keep = |was: Option<f64>, i: usize| was.map(|w| if active[i] { x[i] } else { w });
    FanParams {
        apex: (x[0], x[1]),
        left: keep(p.left, 2),
        right: keep(p.right, 3),
        inner: keep(p.inner, 4),
        outer: keep(p.outer, 5),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn solve_recovers_a_known_solution() {
        let a = [[4.0, 1.0, 0.0], [1.0, 3.0, 1.0], [0.0, 1.0, 2.0]];
        let x = [1.0, -2.0, 0.5];
        let b = [0, 1, 2].map(|i| (0..3).map(|k| a[i][k] * x[k]).sum());
        let got = solve(a, b).expect("regular");
        for k in 0..3 {
            assert!((got[k] - x[k]).abs() < 1e-12);
        }
        assert!(solve([[1.0, 2.0], [2.0, 4.0]], [1.0, 2.0]).is_none());
    }
}
