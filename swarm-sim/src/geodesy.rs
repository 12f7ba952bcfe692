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
///
/// Every vehicle position of every sample goes through [`LocalFrame::to_geodetic`], so
/// the origin's ECEF position and trigonometry are computed once here instead of on each
/// call (as `map_3d::ned2geodetic` does). The arithmetic that remains is the same, in the
/// same order, so results are bit for bit those of `map_3d::ned2geodetic` (unit test).
#[derive(Clone, Copy, Debug)]
pub struct LocalFrame {
    /// The origin.
    pub origin: Geodetic,
    origin_ecef_m: [f64; 3],
    sin_lat0: f64,
    cos_lat0: f64,
    sin_lon0: f64,
    cos_lon0: f64,
}

impl LocalFrame {
    /// The frame at `origin`.
    pub fn new(origin: Geodetic) -> Self {
        let (x0, y0, z0) = map_3d::geodetic2ecef(
            origin.lat_rad,
            origin.lon_rad,
            origin.height_m,
            Ellipsoid::WGS84,
        );
        Self {
            origin,
            origin_ecef_m: [x0, y0, z0],
            sin_lat0: origin.lat_rad.sin(),
            cos_lat0: origin.lat_rad.cos(),
            sin_lon0: origin.lon_rad.sin(),
            cos_lon0: origin.lon_rad.cos(),
        }
    }

    /// Geodetic position of local (north, east, up) metres.
    pub fn to_geodetic(&self, north_east_up_m: &Vector3<f64>) -> Geodetic {
        let (north, east) = (north_east_up_m.x, north_east_up_m.y);
        // The tangent-plane point (down = 0, i.e. up = −0.0) rotated from ENU into ECEF
        // and added to the origin's ECEF position.
        let up = -0.0;
        let t = self.cos_lat0 * up - self.sin_lat0 * north;
        let dx = self.cos_lon0 * t - self.sin_lon0 * east;
        let dy = self.sin_lon0 * t + self.cos_lon0 * east;
        let dz = self.sin_lat0 * up + self.cos_lat0 * north;
        let [x0, y0, z0] = self.origin_ecef_m;
        let (lat_rad, lon_rad, _) =
            map_3d::ecef2geodetic(x0 + dx, y0 + dy, z0 + dz, Ellipsoid::WGS84);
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
        let frame = LocalFrame::new(here);
        let north = frame.to_geodetic(&Vector3::new(1000.0, 0.0, 0.0));
        let los = los_ned_m(&here, &north);
        assert!((los.x - 1000.0).abs() < 1e-3 && los.y.abs() < 1e-6, "{los}");
        // Constant ellipsoidal height: the point 1 km north is below the tangent plane.
        assert!(los.z > 0.07 && los.z < 0.09, "{los}");
    }

    #[test]
    fn to_geodetic_is_bit_for_bit_map_3d() {
        let origin = Geodetic {
            lat_rad: 31.46f64.to_radians(),
            lon_rad: 104.68f64.to_radians(),
            height_m: 520.0,
        };
        let frame = LocalFrame::new(origin);
        // A deterministic spread over ±100 km, zero and negative coordinates included.
        let mut x = 0.123_456_789f64;
        for k in 0..2000 {
            x = (x * 3.987_654_321 + 0.317).fract();
            let north = (x - 0.5) * 2.0e5 * if k % 7 == 0 { 0.0 } else { 1.0 };
            x = (x * 3.987_654_321 + 0.317).fract();
            let east = (x - 0.5) * 2.0e5;
            let up = (x - 0.3) * 800.0;
            let ours = frame.to_geodetic(&Vector3::new(north, east, up));
            let (lat, lon, _) = map_3d::ned2geodetic(
                north,
                east,
                0.0,
                origin.lat_rad,
                origin.lon_rad,
                origin.height_m,
                Ellipsoid::WGS84,
            );
            assert_eq!(ours.lat_rad.to_bits(), lat.to_bits(), "{north} {east}");
            assert_eq!(ours.lon_rad.to_bits(), lon.to_bits(), "{north} {east}");
            assert_eq!(ours.height_m, origin.height_m + up);
        }
    }
}
