//! Beam space: lateral beam index `a` and range sample `r`, and their map to the plane frame (mm).

use crate::options::{ConvexPlane, LinearPlane};
use crate::render::RenderOptions;

/// Geometry of the beams.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum GridKind {
    /// Parallel beams along `+y`, beam `a` at `x = a * sx`.
    Linear { sx_mm: f64 },
    /// Radial beams from the apex: angle `phi0 + a * dphi` from `+y` (positive toward `+x`),
    /// range `r0 + r * ax_step` from the apex.
    Convex {
        apex_mm: [f64; 2],
        r0_mm: f64,
        phi0_rad: f64,
        dphi_rad: f64,
    },
}

/// A beam-space sampling grid, stored row-major by range sample: index `r * n_lat + a`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct BeamGrid {
    pub n_lat: usize,
    pub n_ax: usize,
    pub ax_step_mm: f64,
    /// Lateral PSF standard deviation in beam samples.
    pub lateral_sigma_samples: f64,
    pub kind: GridKind,
}

impl BeamGrid {
    /// The S image grid itself: beams are the columns, samples the rows.
    pub fn linear(plane: &LinearPlane) -> Self {
        Self {
            n_lat: plane.width_px as usize,
            n_ax: plane.height_px as usize,
            ax_step_mm: plane.spacing_mm[1],
            lateral_sigma_samples: 0.0,
            kind: GridKind::Linear {
                sx_mm: plane.spacing_mm[0],
            },
        }
    }

    /// A polar grid covering the T fan; beam spacing equals the pixel size at the focus.
    pub fn convex(plane: &ConvexPlane, opts: &RenderOptions) -> Self {
        let [sx, sy] = plane.spacing_mm;
        let apex = [plane.apex_px[0] * sx, plane.apex_px[1] * sy];
        let (w, h) = (
            (plane.width_px.max(1) - 1) as f64 * sx,
            (plane.height_px.max(1) - 1) as f64 * sy,
        );
        let corners = [[0.0, 0.0], [w, 0.0], [0.0, h], [w, h]];
        let rmax = corners
            .iter()
            .map(|c| (c[0] - apex[0]).hypot(c[1] - apex[1]))
            .fold(0.0, f64::max);
        let r0 = plane.radius_mm.max(0.0);
        let ax_step = sx.min(sy);
        let n_ax = (((rmax - r0).max(0.0) / ax_step).ceil() as usize + 2).max(2);
        let focus_range = r0 + opts.focus_depth_mm.max(1.0);
        let dphi = sx.min(sy) / focus_range;
        let half = plane.half_angle_deg.to_radians().clamp(0.01, 1.55);
        let n_lat = ((2.0 * half / dphi).ceil() as usize + 1).max(2);
        // Symmetric about the middle beam, which points along +y.
        let phi0 = -((n_lat - 1) as f64) * dphi / 2.0;
        Self {
            n_lat,
            n_ax,
            ax_step_mm: ax_step,
            lateral_sigma_samples: 0.0,
            kind: GridKind::Convex {
                apex_mm: apex,
                r0_mm: r0,
                phi0_rad: phi0,
                dphi_rad: dphi,
            },
        }
    }

    /// The grid with its lateral PSF width set (samples), from the options.
    pub fn with_lateral_sigma(mut self, opts: &RenderOptions) -> Self {
        let step = match self.kind {
            GridKind::Linear { sx_mm } => sx_mm,
            GridKind::Convex { r0_mm, dphi_rad, .. } => (r0_mm + opts.focus_depth_mm.max(1.0)) * dphi_rad,
        };
        self.lateral_sigma_samples = opts.lateral_sigma_mm.max(1e-3) / step;
        self
    }

    /// Plane-frame point (mm) of the beam-space position `(a, r)`.
    pub fn plane_at(&self, a: f64, r: f64) -> [f64; 2] {
        match self.kind {
            GridKind::Linear { sx_mm } => [a * sx_mm, r * self.ax_step_mm],
            GridKind::Convex {
                apex_mm,
                r0_mm,
                phi0_rad,
                dphi_rad,
            } => {
                let phi = phi0_rad + a * dphi_rad;
                let rho = r0_mm + r * self.ax_step_mm;
                [apex_mm[0] + rho * phi.sin(), apex_mm[1] + rho * phi.cos()]
            }
        }
    }

    /// Beam-space position `(a, r)` (fractional) of a plane-frame point (mm).
    pub fn beam_at(&self, p: [f64; 2]) -> [f64; 2] {
        match self.kind {
            GridKind::Linear { sx_mm } => [p[0] / sx_mm, p[1] / self.ax_step_mm],
            GridKind::Convex {
                apex_mm,
                r0_mm,
                phi0_rad,
                dphi_rad,
            } => {
                let (dx, dy) = (p[0] - apex_mm[0], p[1] - apex_mm[1]);
                let rho = dx.hypot(dy);
                let phi = dx.atan2(dy);
                [(phi - phi0_rad) / dphi_rad, (rho - r0_mm) / self.ax_step_mm]
            }
        }
    }

    /// Unit direction of the beam (away from the transducer) through a plane-frame point.
    pub fn beam_dir(&self, p: [f64; 2]) -> [f64; 2] {
        match self.kind {
            GridKind::Linear { .. } => [0.0, 1.0],
            GridKind::Convex { apex_mm, .. } => {
                let (dx, dy) = (p[0] - apex_mm[0], p[1] - apex_mm[1]);
                let n = dx.hypot(dy);
                if n < 1e-9 {
                    [0.0, 1.0]
                } else {
                    [dx / n, dy / n]
                }
            }
        }
    }

    /// Lateral distance between neighbouring beams at range sample `r`, mm.
    pub fn lat_step_mm(&self, r: f64) -> f64 {
        match self.kind {
            GridKind::Linear { sx_mm } => sx_mm,
            GridKind::Convex { r0_mm, dphi_rad, .. } => ((r0_mm + r * self.ax_step_mm) * dphi_rad).max(1e-6),
        }
    }

    /// Depth below the transducer surface of range sample `r`, mm.
    pub fn depth_mm(&self, r: f64) -> f64 {
        r * self.ax_step_mm
    }

    /// Whether a beam-space position lies within the grid, with a margin in samples.
    pub fn contains(&self, ar: [f64; 2], margin: f64) -> bool {
        ar[0] >= -margin
            && ar[1] >= -margin
            && ar[0] <= self.n_lat as f64 - 1.0 + margin
            && ar[1] <= self.n_ax as f64 - 1.0 + margin
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn beam_space_round_trips_and_beams_point_away_from_the_apex() {
        let opts = RenderOptions::default();
        let g = BeamGrid::convex(&ConvexPlane::default(), &opts).with_lateral_sigma(&opts);
        let p = g.plane_at(123.4, 56.7);
        let back = g.beam_at(p);
        assert!((back[0] - 123.4).abs() < 1e-9 && (back[1] - 56.7).abs() < 1e-9);
        // The middle beam points straight down (+y) from the apex (320, -80) px.
        let mid = (g.n_lat - 1) as f64 / 2.0;
        let q = g.plane_at(mid, 0.0);
        assert!((q[0] - 38.4).abs() < 0.01 && (q[1] - (-9.6 + 10.0)).abs() < 0.01);
        let b = g.beam_dir(g.plane_at(0.0, 100.0));
        assert!(b[0] < -0.8, "leftmost beam tilts toward -x: {b:?}");
        let l = BeamGrid::linear(&LinearPlane::default());
        assert_eq!(l.beam_at(l.plane_at(10.0, 20.0)), [10.0, 20.0]);
    }
}
