//! Test support: random rotations, lines of sight and noise, built directly from the
//! model equations (independent of the engine's builder).
#![allow(dead_code)]

use nalgebra::{Rotation3, Unit, Vector3};
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};

/// A rotation about a uniformly random axis by an angle uniform in [0, max_angle_rad].
pub fn random_rotation(rng: &mut impl Rng, max_angle_rad: f64) -> Rotation3<f64> {
    let axis = Unit::new_normalize(random_unit(rng));
    Rotation3::from_axis_angle(&axis, rng.random_range(0.0..=max_angle_rad))
}

/// A uniformly random unit vector.
pub fn random_unit(rng: &mut impl Rng) -> Vector3<f64> {
    loop {
        let v = Vector3::new(
            StandardNormal.sample(rng),
            StandardNormal.sample(rng),
            StandardNormal.sample(rng),
        );
        if v.norm() > 1e-6 {
            return v.normalize();
        }
    }
}

/// A body-frame line of sight a belly pod would see: azimuth ±`az_deg`, elevation
/// between `el_deg.0` and `el_deg.1` (negative is below the horizon).
pub fn pod_like_los(rng: &mut impl Rng, az_deg: f64, el_deg: (f64, f64)) -> Vector3<f64> {
    let az = rng.random_range(-az_deg..=az_deg).to_radians();
    let el = rng.random_range(el_deg.0..=el_deg.1).to_radians();
    Vector3::new(el.cos() * az.cos(), el.cos() * az.sin(), -el.sin())
}

/// `v` perturbed by isotropic angular noise of `sigma_rad` per perpendicular axis.
pub fn perturb(rng: &mut impl Rng, v: &Vector3<f64>, sigma_rad: f64) -> Vector3<f64> {
    let n = Vector3::new(
        StandardNormal.sample(rng),
        StandardNormal.sample(rng),
        StandardNormal.sample(rng),
    ) * sigma_rad;
    (v + (n - v * v.dot(&n))).normalize()
}

/// Angle of `a·bᵀ`, radians.
pub fn angle_between(a: &Rotation3<f64>, b: &Rotation3<f64>) -> f64 {
    // Via quaternions: acos of a rotation matrix's trace is NaN when rounding pushes it
    // past 3.
    nalgebra::UnitQuaternion::from_rotation_matrix(a)
        .angle_to(&nalgebra::UnitQuaternion::from_rotation_matrix(b))
}

pub mod flight;
