//! WGS84 geodesy: geodetic ↔ ECEF from `map_3d`, and lines of sight in local NED.
//!
//! The paper's spherical small-offset formula is kept as [`GeodesyModel::PaperSpherical`]
//! for comparison only: at 2.8 km it is off by about 0.6 m in height, the size of the
//! paper's best accuracy (MODEL.md, departure 1).

use map_3d::Ellipsoid;
use nalgebra::{Matrix3, Rotation3, Vector3};

/// The paper's mean Earth radius, metres (Section 3.1).
pub const PAPER_EARTH_RADIUS_M: f64 = 6_371_393.0;

/// A geodetic position on WGS84.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Geodetic {
    /// Geodetic latitude, radians.
    pub lat_rad: f64,
    /// Longitude, radians.
    pub lon_rad: f64,
    /// Height above the WGS84 ellipsoid, metres.
    pub alt_m: f64,
}

/// How a line of sight between two geodetic points is computed.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GeodesyModel {
    /// Exact: ECEF difference rotated into NED at the origin (MODEL.md step 3).
    #[default]
    Wgs84,
    /// The paper's Eq. (2): latitude/longitude differences times a mean radius.
    PaperSpherical,
}

impl Geodetic {
    /// Builds from degrees (the log's unit).
    pub fn from_degrees(lat_deg: f64, lon_deg: f64, alt_m: f64) -> Self {
        Self {
            lat_rad: lat_deg.to_radians(),
            lon_rad: lon_deg.to_radians(),
            alt_m,
        }
    }

    /// Earth-centred, Earth-fixed coordinates, metres.
    pub fn to_ecef(&self) -> Vector3<f64> {
        let (x, y, z) =
            map_3d::geodetic2ecef(self.lat_rad, self.lon_rad, self.alt_m, Ellipsoid::WGS84);
        Vector3::new(x, y, z)
    }

    /// Back from ECEF, metres.
    pub fn from_ecef(ecef_m: &Vector3<f64>) -> Self {
        let (lat_rad, lon_rad, alt_m) =
            map_3d::ecef2geodetic(ecef_m.x, ecef_m.y, ecef_m.z, Ellipsoid::WGS84);
        Self {
            lat_rad,
            lon_rad,
            alt_m,
        }
    }

    /// `R_ned_ecef` at this point: rows are the North, East and Down unit vectors in ECEF.
    pub fn ned_from_ecef(&self) -> Rotation3<f64> {
        let (sl, cl) = self.lat_rad.sin_cos();
        let (so, co) = self.lon_rad.sin_cos();
        Rotation3::from_matrix_unchecked(Matrix3::new(
            -sl * co,
            -sl * so,
            cl, //
            -so,
            co,
            0.0, //
            -cl * co,
            -cl * so,
            -sl,
        ))
    }

    /// The vector from `self` to `other` in `self`'s local NED frame, metres.
    pub fn ned_to(&self, other: &Geodetic, model: GeodesyModel) -> Vector3<f64> {
        match model {
            GeodesyModel::Wgs84 => self.ned_from_ecef() * (other.to_ecef() - self.to_ecef()),
            GeodesyModel::PaperSpherical => {
                // The extracted text of Eq. (2) garbles the cosine's argument; the physics
                // (east-west metres per radian of longitude) needs the latitude: we use the
                // vehicle's. See docs/ARCHITECTURE.md, "Departures".
                let dlon = crate::rotation::wrap_pi(other.lon_rad - self.lon_rad);
                Vector3::new(
                    (other.lat_rad - self.lat_rad) * PAPER_EARTH_RADIUS_M,
                    dlon * PAPER_EARTH_RADIUS_M * self.lat_rad.cos(),
                    self.alt_m - other.alt_m,
                )
            }
        }
    }

    /// The point reached from `self` by a displacement given in `self`'s NED, metres.
    pub fn offset_ned(&self, ned_m: &Vector3<f64>) -> Geodetic {
        Geodetic::from_ecef(&(self.to_ecef() + self.ned_from_ecef().inverse() * ned_m))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ned_rotation_agrees_with_map_3d() {
        let origin = Geodetic::from_degrees(31.46, 104.68, 720.0);
        let target = Geodetic::from_degrees(31.47, 104.70, 100.0);
        let ecef = target.to_ecef();
        let (n, e, d) = map_3d::ecef2ned(
            ecef.x,
            ecef.y,
            ecef.z,
            origin.lat_rad,
            origin.lon_rad,
            origin.alt_m,
            Ellipsoid::WGS84,
        );
        let ours = origin.ned_to(&target, GeodesyModel::Wgs84);
        assert!((ours - Vector3::new(n, e, d)).norm() < 1e-6);
    }

    #[test]
    fn offset_ned_inverts_ned_to() {
        let origin = Geodetic::from_degrees(-33.9, 151.2, 50.0);
        let ned = Vector3::new(1200.0, -800.0, 300.0);
        let p = origin.offset_ned(&ned);
        assert!((origin.ned_to(&p, GeodesyModel::Wgs84) - ned).norm() < 1e-6);
    }
}
