//! Exact WGS84 geodesy through `map_3d`, plus the scenario's local tangent plane.

use map_3d::Ellipsoid;
use nalgebra::{Matrix3, Vector3};

/// A WGS84 geodetic position: latitude and longitude in radians, ellipsoidal height in metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Geodetic {
    /// Geodetic latitude, radians.
    pub lat_rad: f64,
    /// Longitude, radians.
    pub lon_rad: f64,
    /// Height above the WGS84 ellipsoid, metres.
    pub height_m: f64,
}

impl Geodetic {
    /// ECEF coordinates, metres.
    pub fn to_ecef(&self) -> Vector3<f64> {
        let (x, y, z) =
            map_3d::geodetic2ecef(self.lat_rad, self.lon_rad, self.height_m, Ellipsoid::WGS84);
        Vector3::new(x, y, z)
    }

    /// Geodetic position of an ECEF point.
    pub fn from_ecef(ecef_m: &Vector3<f64>) -> Self {
        let (lat_rad, lon_rad, height_m) =
            map_3d::ecef2geodetic(ecef_m.x, ecef_m.y, ecef_m.z, Ellipsoid::WGS84);
        Self {
            lat_rad,
            lon_rad,
            height_m,
        }
    }
}

/// `R_ned_ecef`: rotates ECEF vectors into the local North-East-Down frame at (lat, lon).
pub fn ned_from_ecef(lat_rad: f64, lon_rad: f64) -> Matrix3<f64> {
    let (sl, cl) = lat_rad.sin_cos();
    let (so, co) = lon_rad.sin_cos();
    Matrix3::new(
        -sl * co,
        -sl * so,
        cl,
        -so,
        co,
        0.0,
        -cl * co,
        -cl * so,
        -sl,
    )
}

/// Line of sight from `from` to `to` in the NED frame at `from` (MODEL.md step 3).
pub fn los_ned_m(from: &Geodetic, to: &Geodetic) -> Vector3<f64> {
    ned_from_ecef(from.lat_rad, from.lon_rad) * (to.to_ecef() - from.to_ecef())
}

/// The scenario's local frame: north and east on the tangent plane at the origin, and
/// height measured as ellipsoidal height above the origin's, so "level" means constant
/// ellipsoidal height rather than constant tangent-plane down.
#[derive(Clone, Copy, Debug)]
pub struct LocalFrame {
    /// The origin.
    pub origin: Geodetic,
}

impl LocalFrame {
    /// Geodetic position of local (north, east, up) metres.
    pub fn to_geodetic(&self, north_east_up_m: &Vector3<f64>) -> Geodetic {
        let (lat_rad, lon_rad, _) = map_3d::ned2geodetic(
            north_east_up_m.x,
            north_east_up_m.y,
            0.0,
            self.origin.lat_rad,
            self.origin.lon_rad,
            self.origin.height_m,
            Ellipsoid::WGS84,
        );
        Geodetic {
            lat_rad,
            lon_rad,
            height_m: self.origin.height_m + north_east_up_m.z,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ned_axes_point_where_they_should() {
        let here = Geodetic {
            lat_rad: 31.46f64.to_radians(),
            lon_rad: 104.68f64.to_radians(),
            height_m: 500.0,
        };
        let up = Geodetic {
            height_m: 600.0,
            ..here
        };
        let los = los_ned_m(&here, &up);
        assert!((los - Vector3::new(0.0, 0.0, -100.0)).norm() < 1e-6);
        let frame = LocalFrame { origin: here };
        let north = frame.to_geodetic(&Vector3::new(1000.0, 0.0, 0.0));
        let los = los_ned_m(&here, &north);
        assert!((los.x - 1000.0).abs() < 1e-3 && los.y.abs() < 1e-6, "{los}");
        // Constant ellipsoidal height: the point 1 km north is below the tangent plane.
        assert!(los.z > 0.07 && los.z < 0.09, "{los}");
    }
}
