//! Seeded synthetic geometry for the unit tests.

use nalgebra::{Isometry3, Point3, Translation3, Unit, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// A ChaCha8 generator with the given seed.
pub fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

/// A vector of independent N(0, sigma^2) components (sigma = 0 gives zero).
pub fn gauss3(rng: &mut ChaCha8Rng, sigma: f64) -> Vector3<f64> {
    if sigma <= 0.0 {
        return Vector3::zeros();
    }
    let n = Normal::new(0.0, sigma).expect("valid sigma");
    Vector3::new(n.sample(rng), n.sample(rng), n.sample(rng))
}

/// One N(0, sigma^2) sample.
pub fn gauss(rng: &mut ChaCha8Rng, sigma: f64) -> f64 {
    if sigma <= 0.0 {
        return 0.0;
    }
    Normal::new(0.0, sigma).expect("valid sigma").sample(rng)
}

/// A uniformly random unit vector.
pub fn unit_vector(rng: &mut ChaCha8Rng) -> Unit<Vector3<f64>> {
    loop {
        let v = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        );
        let n = v.norm();
        if n > 0.1 && n <= 1.0 {
            return Unit::new_normalize(v);
        }
    }
}

/// A rotation with each scaled-axis component uniform in `[-max_deg, max_deg]`.
pub fn rotation_within(rng: &mut ChaCha8Rng, max_deg: f64) -> UnitQuaternion<f64> {
    let m = max_deg.to_radians();
    UnitQuaternion::from_scaled_axis(Vector3::new(
        rng.random_range(-m..=m),
        rng.random_range(-m..=m),
        rng.random_range(-m..=m),
    ))
}

/// A random rigid transform: any rotation, translation components uniform in `[-t_mm, t_mm]`.
pub fn random_isometry(rng: &mut ChaCha8Rng, t_mm: f64) -> Isometry3<f64> {
    let axis = unit_vector(rng);
    let angle = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
    Isometry3::from_parts(
        Translation3::new(
            rng.random_range(-t_mm..=t_mm),
            rng.random_range(-t_mm..=t_mm),
            rng.random_range(-t_mm..=t_mm),
        ),
        UnitQuaternion::from_axis_angle(&axis, angle),
    )
}

/// Angle in degrees between two directions.
pub fn angle_deg(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    a.angle(b).to_degrees()
}

/// A point with the given coordinates (shorthand).
pub fn p3(x: f64, y: f64, z: f64) -> Point3<f64> {
    Point3::new(x, y, z)
}
