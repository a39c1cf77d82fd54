//! The true needle-axis pixel of a frame (the label), from the needle in plane coordinates.
//!
//! S: the tip's projection onto the plane. T: the point where the needle axis crosses
//! the plane (the tip itself when the tip lies in the plane). The label is `None`
//! (empty in `labels.csv`) when that point is outside the image (T: outside the fan),
//! when the needle is absent, or when the tip (T: the part of the needle at the plane)
//! is too far out of the plane for the elevation beam to see it
//! ([`RenderOptions::visibility_threshold`]).

use crate::options::{ConvexPlane, LinearPlane};
use crate::render::{PlaneNeedle, RenderOptions};

fn in_rect(u: f64, v: f64, w: u32, h: u32) -> bool {
    u >= 0.0 && v >= 0.0 && u <= (w.max(1) - 1) as f64 && v <= (h.max(1) - 1) as f64
}

/// Whether pixel `(u, v)` lies inside the T image and its fan (between the array radius
/// and the image border, within the half-angle).
pub fn fan_contains(plane: &ConvexPlane, u: f64, v: f64) -> bool {
    if !in_rect(u, v, plane.width_px, plane.height_px) {
        return false;
    }
    let dx = (u - plane.apex_px[0]) * plane.spacing_mm[0];
    let dy = (v - plane.apex_px[1]) * plane.spacing_mm[1];
    let rho = dx.hypot(dy);
    rho >= plane.radius_mm && dx.atan2(dy).abs() <= plane.half_angle_deg.to_radians()
}

/// The S label of a needle: the tip pixel, or `None` when it is not visible.
pub fn s_axis_label(plane: &LinearPlane, opts: &RenderOptions, n: &PlaneNeedle) -> Option<[f64; 2]> {
    let (u, v) = (n.tip_mm.x / plane.spacing_mm[0], n.tip_mm.y / plane.spacing_mm[1]);
    let visible = opts.elevation_weight(n.tip_mm.z) >= opts.visibility_threshold;
    (visible && in_rect(u, v, plane.width_px, plane.height_px)).then_some([u, v])
}

/// The T label of a needle: where its axis crosses the plane, or `None` when not visible.
///
/// When the axis crosses the plane behind the tip (the needle pierces the plane) the
/// crossing is visible; when the tip stops short of the plane, the crossing of the
/// axis' extension counts only while the tip is within the elevation beam.
pub fn t_axis_label(plane: &ConvexPlane, opts: &RenderOptions, n: &PlaneNeedle) -> Option<[f64; 2]> {
    let dz = n.direction.z;
    let tip_seen = opts.elevation_weight(n.tip_mm.z) >= opts.visibility_threshold;
    let (p, visible) = if dz.abs() > 1e-9 {
        let s = n.tip_mm.z / dz;
        (n.axis_point(s), s >= 0.0 || tip_seen)
    } else {
        (n.tip_mm, tip_seen)
    };
    let (u, v) = (p.x / plane.spacing_mm[0], p.y / plane.spacing_mm[1]);
    (visible && fan_contains(plane, u, v)).then_some([u, v])
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn t_label_is_the_crossing_point() {
        let plane = ConvexPlane::default();
        let opts = RenderOptions::default();
        // Tip 2 mm past the plane, needle tilted in x: the crossing is 2 mm back along the axis.
        let n = PlaneNeedle::from_pixel(
            [320.0, 200.0],
            2.0,
            Vector3::new(0.1, 0.0, 1.0),
            [0.12, 0.12],
            1.27,
        );
        let l = t_axis_label(&plane, &opts, &n).expect("visible");
        let back = n.axis_point(2.0 / n.direction.z);
        assert!((l[0] - back.x / 0.12).abs() < 1e-9 && (l[1] - 200.0).abs() < 1e-9);
        assert!(l[0] < 320.0);
        // Tip 5 mm short of the plane: not visible.
        let n = PlaneNeedle::from_pixel(
            [320.0, 200.0],
            -5.0,
            Vector3::new(0.0, 0.0, 1.0),
            [0.12, 0.12],
            1.27,
        );
        assert!(t_axis_label(&plane, &opts, &n).is_none());
        // Outside the fan (above the array).
        let n = PlaneNeedle::from_pixel([320.0, 2.0], 0.0, Vector3::new(0.0, 0.0, 1.0), [0.12, 0.12], 1.27);
        assert!(!fan_contains(&plane, 320.0, 2.0));
        assert!(t_axis_label(&plane, &opts, &n).is_none());
    }

    #[test]
    fn s_label_is_the_tip_and_hides_out_of_plane_tips() {
        let plane = LinearPlane::default();
        let opts = RenderOptions::default();
        let n = PlaneNeedle::from_pixel([400.5, 300.25], 0.3, Vector3::x(), [0.1, 0.1], 1.27);
        let l = s_axis_label(&plane, &opts, &n).expect("visible");
        assert!((l[0] - 400.5).abs() < 1e-9 && (l[1] - 300.25).abs() < 1e-9);
        let n = PlaneNeedle::from_pixel([400.0, 300.0], 3.0, Vector3::x(), [0.1, 0.1], 1.27);
        assert!(s_axis_label(&plane, &opts, &n).is_none());
    }
}
