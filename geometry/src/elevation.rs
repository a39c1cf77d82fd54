//! Where the echo of a needle crossing an image plane lies, given the elevation beam.
//!
//! An image plane is not infinitely thin: the elevation beam profile weighs echoes at elevation
//! `z` (mm off the plane) by about `exp(-z^2 / (2 sigma^2))`. A needle crossing the plane at an
//! angle echoes from every part of its shaft inside that slab, and the part at elevation `z`
//! appears in the image at the in-plane offset `z (d_x, d_y) / d_z` from where the axis crosses
//! the plane (`d` the needle's unit direction in the plane frame). When the needle runs right
//! through the slab the offsets cancel; when its tip is inside the slab (as when the tip is put
//! in the plane for a calibration) only the shaft behind the tip echoes, and the echo's centroid
//! lies toward the shaft: for a tip in the plane, `sqrt(2/pi) sigma tan(tilt)` (about 0.2 mm for
//! `sigma` = 1 mm and 15 degrees, more than a pixel of a transverse plane).
//!
//! Frames: the plane's metric frame (`x = u sx`, `y = v sy`, `z` the elevation), millimetres.

use nalgebra::{Vector2, Vector3};

/// Smallest `|d_z|` of a needle direction (unit) for which [`echo_offset_mm`] gives an offset
/// (a tilt of at most 60 degrees from the plane's normal): at steeper tilts the echo smears into
/// a line and the offset, growing as `tan(tilt)`, rests on the beam model more than it should.
pub const MIN_ACROSS_COSINE: f64 = 0.5;

/// Smallest fraction of the beam profile the shaft must cover (the normal CDF at the tip's
/// elevation over sigma) for [`echo_elevation_mm`] to give a value: a tip more than about 1.6
/// sigma short of the plane echoes only from the beam's tail, where a Gaussian model of a real
/// beam (side lobes, depth-dependent thickness) is least trustworthy and the mean elevation
/// grows without bound.
pub const MIN_BEAM_FRACTION: f64 = 0.05;

/// Mean elevation (mm) of the echoing part of a needle's shaft: the shaft runs from the tip at
/// elevation `tip_elevation_mm` backward along `-d`, so it covers `z <= tip_elevation_mm` when
/// the direction's elevation component `dir_z > 0` (and `z >= tip_elevation_mm` when `dir_z < 0`),
/// weighed by the Gaussian elevation beam of standard deviation `sigma_mm`. `None` when the shaft
/// covers less than [`MIN_BEAM_FRACTION`] of the beam, or an input is not finite, `dir_z` is 0 or
/// `sigma_mm <= 0`.
pub fn echo_elevation_mm(tip_elevation_mm: f64, dir_z: f64, sigma_mm: f64) -> Option<f64> {
    let usable = sigma_mm > 0.0
        && sigma_mm.is_finite()
        && tip_elevation_mm.is_finite()
        && dir_z.is_finite()
        && dir_z != 0.0;
    if !usable {
        return None;
    }
    // with a = e / sigma, the shaft covers z/sigma <= a (dir_z > 0) or >= a (dir_z < 0); by
    // symmetry the second is the first for -a, with the sign of the mean flipped
    let (a, sign) = if dir_z > 0.0 {
        (tip_elevation_mm / sigma_mm, 1.0)
    } else {
        (-tip_elevation_mm / sigma_mm, -1.0)
    };
    // E[x | x <= a] = -phi(a) / Phi(a) for a standard normal x
    let cdf = normal_cdf(a);
    if cdf.is_nan() || cdf < MIN_BEAM_FRACTION {
        return None;
    }
    let pdf = (-0.5 * a * a).exp() / (2.0 * std::f64::consts::PI).sqrt();
    Some(-sign * sigma_mm * pdf / cdf)
}

/// In-plane offset (mm, plane frame `x`, `y`) of a needle's echo centroid from the point where
/// its axis crosses the plane: [`echo_elevation_mm`] times `(d_x, d_y) / d_z`, with `direction`
/// the needle's direction (tip forward) in the plane frame (normalised here) and the tip at
/// elevation `tip_elevation_mm`. `None` for a needle nearly in the plane (`|d_z|` below
/// [`MIN_ACROSS_COSINE`]) or where [`echo_elevation_mm`] has none.
pub fn echo_offset_mm(
    direction: &Vector3<f64>,
    tip_elevation_mm: f64,
    sigma_mm: f64,
) -> Option<Vector2<f64>> {
    let d = direction.try_normalize(1e-12)?;
    if d.z.abs() < MIN_ACROSS_COSINE || d.z.is_nan() {
        return None;
    }
    let z = echo_elevation_mm(tip_elevation_mm, d.z, sigma_mm)?;
    Some(Vector2::new(d.x, d.y) * (z / d.z))
}

/// Standard normal cumulative distribution, absolute error below 1e-7 (the complementary
/// error function of Numerical Recipes' `erfcc`, Chebyshev fit, fractional error < 1.2e-7).
fn normal_cdf(x: f64) -> f64 {
    let z = (x / std::f64::consts::SQRT_2).abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let poly = -z * z - 1.265_512_23
        + t * (1.000_023_68
            + t * (0.374_091_96
                + t * (0.096_784_18
                    + t * (-0.186_288_06
                        + t * (0.278_868_07
                            + t * (-1.135_203_98
                                + t * (1.488_515_87 + t * (-0.822_152_23 + t * 0.170_872_77))))))));
    let erfc = t * poly.exp();
    if x >= 0.0 {
        1.0 - 0.5 * erfc
    } else {
        0.5 * erfc
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The echo centroid by brute force: points along the shaft behind the tip, each weighed by
    /// the elevation beam, their mean in-plane position relative to the axis crossing.
    fn centroid_by_sum(d: Vector3<f64>, tip_elevation_mm: f64, sigma_mm: f64) -> Vector2<f64> {
        let d = d.normalize();
        let tip = Vector3::new(1.0, -2.0, tip_elevation_mm);
        let crossing = tip - d * (tip.z / d.z);
        let (mut sw, mut sx, mut sy) = (0.0, 0.0, 0.0);
        let ds = 1e-4;
        for i in 0..400_000 {
            let p = tip - d * (i as f64 * ds);
            let w = (-p.z * p.z / (2.0 * sigma_mm * sigma_mm)).exp();
            sw += w;
            sx += w * (p.x - crossing.x);
            sy += w * (p.y - crossing.y);
        }
        Vector2::new(sx / sw, sy / sw)
    }

    #[test]
    fn offset_matches_a_sum_over_the_shaft() {
        for &(d, e, s) in &[
            (Vector3::new(0.25, -0.1, 0.96), 0.0, 1.0),
            (Vector3::new(-0.3, 0.2, 0.93), 0.8, 1.5),
            (Vector3::new(0.1, 0.3, -0.95), -0.5, 0.7),
            (Vector3::new(0.05, 0.0, 1.0), -1.2, 1.0),
        ] {
            let got = echo_offset_mm(&d, e, s).expect("offset");
            let want = centroid_by_sum(d, e, s);
            assert!((got - want).norm() < 2e-4, "{d:?} e {e}: {got:?} vs {want:?}");
        }
    }

    #[test]
    fn tip_in_the_plane_gives_the_half_gaussian_mean() {
        // sqrt(2/pi) sigma tan(tilt) toward the shaft (-d in plane)
        let tilt = 15f64.to_radians();
        let d = Vector3::new(tilt.sin(), 0.0, tilt.cos());
        let o = echo_offset_mm(&d, 0.0, 1.0).expect("offset");
        let want = -(2.0 / std::f64::consts::PI).sqrt() * tilt.tan();
        assert!((o.x - want).abs() < 1e-6 && o.y.abs() < 1e-12, "{o:?}");
    }

    #[test]
    fn through_needles_and_degenerate_inputs() {
        let d = Vector3::new(0.2, 0.1, 0.97);
        // the tip far past the plane: the whole slab echoes, symmetric, no offset
        assert!(echo_offset_mm(&d, 6.0, 1.0).expect("offset").norm() < 1e-6);
        // perpendicular needles have no in-plane offset whatever the tip
        assert!(echo_offset_mm(&Vector3::z(), 0.0, 1.0).expect("offset").norm() < 1e-15);
        // the tip short of the plane by more than the beam's core: left to the tail, no value
        assert!(echo_offset_mm(&d, -1.5, 1.0).is_some());
        assert!(echo_offset_mm(&d, -1.7, 1.0).is_none());
        assert!(echo_offset_mm(&d, -8.0, 1.0).is_none());
        // tilted more than 60 degrees, no beam, not finite
        assert!(echo_offset_mm(&Vector3::new(0.86, 0.0, 0.51), 0.0, 1.0).is_some());
        assert!(echo_offset_mm(&Vector3::new(0.87, 0.0, 0.49), 0.0, 1.0).is_none());
        assert!(echo_offset_mm(&d, 0.0, 0.0).is_none());
        assert!(echo_offset_mm(&d, 0.0, f64::INFINITY).is_none());
        assert!(echo_elevation_mm(0.0, f64::INFINITY, 1.0).is_none());
        assert!(echo_offset_mm(&d, f64::NAN, 1.0).is_none());
        assert!(echo_offset_mm(&Vector3::zeros(), 0.0, 1.0).is_none());
    }

    #[test]
    fn normal_cdf_reference_values() {
        for &(x, want) in &[
            (0.0, 0.5),
            (1.0, 0.841_344_746_068_543),
            (-1.96, 0.024_997_895_148_220_4),
            (3.0, 0.998_650_101_968_37),
            (-4.5, 3.397_673_124_730_06e-6),
        ] {
            assert!((normal_cdf(x) - want).abs() < 1e-7, "{x}");
        }
    }
}
