//! EGM96 geoid undulation at reading speed: a bilinear grid filled lazily from the exact
//! series.
//!
//! The exact undulation is EGM96's degree-360 spherical-harmonic series
//! ([`crate::vehicle::egm96_undulation_m`], the NGA's F477 algorithm as the `egm96` crate
//! implements it): ~0.7 ms a point optimised, so a log with 50 000 fixes AMSL spent most
//! of its reading time there. A [`GeoidGrid`] evaluates the series only at the corners of
//! [`CELL_DEG`] cells and interpolates bilinearly inside: a vehicle flies in a handful of
//! cells, so a whole flight costs a few dozen evaluations (tens of milliseconds).
//!
//! # The error bound
//!
//! A bilinear interpolant over a cell of side `h` is off by at most `h²/8 · max|∂²N|`
//! along each axis. EGM96's shortest wavelengths (degree 360: ~110 km) vary by centimetres
//! over a 0.05° cell (5.5 km) and by millimetres over a 0.02° cell (2.2 km), and most in the steepest geoid (the
//! Himalaya, the Andes, ocean trenches). Measured against the exact series
//! ([`tests`], `interpolation_error_against_the_exact_series`, and its ignored
//! 10 000-point twin): see [`MAX_ERROR_M`] and docs/INPUTS.md, "Heights".
//!
//! Memory is bounded: at most [`MAX_CORNERS`] corners are held, then the grid starts
//! afresh (a file whose positions jump about the world costs one exact evaluation per
//! new corner, never more memory).

use std::collections::HashMap;

/// Side of a grid cell, degrees of latitude and of longitude.
pub const CELL_DEG: f64 = 0.02;

/// The interpolation error the tests hold the grid to, metres: above the largest error
/// measured over 10 000 random points worldwide (3.1 mm) and in the Himalaya (5.8 mm),
/// docs/INPUTS.md.
pub const MAX_ERROR_M: f64 = 0.01;

/// Most corners one grid holds (~1.5 MB with the map's overhead).
pub const MAX_CORNERS: usize = 1 << 16;

/// Cells along a parallel (360°) and along a meridian (180°).
const COLS: i64 = (360.0 / CELL_DEG) as i64;
const ROWS: i64 = (180.0 / CELL_DEG) as i64;

/// One reader's grid of EGM96 undulations: exact at the corners it has needed, bilinear
/// in between.
#[derive(Debug, Default)]
pub struct GeoidGrid {
    corners: HashMap<(i64, i64), f64>,
    /// The last cell used and its corner values (SW, SE, NW, NE): a flight stays in a
    /// cell for minutes.
    last: Option<((i64, i64), [f64; 4])>,
    exact_evaluations: u64,
}

impl GeoidGrid {
    /// An empty grid.
    pub fn new() -> Self {
        Self::default()
    }

    /// Exact evaluations of the series so far (each a corner the grid had not held).
    pub fn exact_evaluations(&self) -> u64 {
        self.exact_evaluations
    }

    /// The EGM96 undulation N at a point, metres (ellipsoid height = AMSL + N), within
    /// [`MAX_ERROR_M`] of the exact series. A non-finite coordinate gives the series'
    /// own answer (not a number).
    pub fn undulation_m(&mut self, lat_deg: f64, lon_deg: f64) -> f64 {
        if !lat_deg.is_finite() || !lon_deg.is_finite() {
            return series(lat_deg, lon_deg);
        }
        let lat = lat_deg.clamp(-90.0, 90.0);
        // Longitude in [-180, 180): the cell grid wraps, the series is periodic.
        let lon = (lon_deg + 180.0).rem_euclid(360.0) - 180.0;
        let y = (lat + 90.0) / CELL_DEG;
        let x = (lon + 180.0) / CELL_DEG;
        // The last row's cell is the one below the pole.
        let row = (y.floor() as i64).min(ROWS - 1);
        let col = (x.floor() as i64).clamp(0, COLS - 1);
        let (fy, fx) = (
            (y - row as f64).clamp(0.0, 1.0),
            (x - col as f64).clamp(0.0, 1.0),
        );
        let values = match self.last {
            Some((cell, values)) if cell == (row, col) => values,
            _ => {
                let values = [
                    self.corner(row, col),
                    self.corner(row, col + 1),
                    self.corner(row + 1, col),
                    self.corner(row + 1, col + 1),
                ];
                self.last = Some(((row, col), values));
                values
            }
        };
        let [sw, se, nw, ne] = values;
        let south = sw + (se - sw) * fx;
        let north = nw + (ne - nw) * fx;
        south + (north - south) * fy
    }

    /// Height above the WGS84 ellipsoid of a height above mean sea level.
    pub fn amsl_to_ellipsoid_m(&mut self, lat_deg: f64, lon_deg: f64, amsl_m: f64) -> f64 {
        amsl_m + self.undulation_m(lat_deg, lon_deg)
    }

    /// Height above mean sea level of a WGS84 ellipsoidal height (the inverse of
    /// [`Self::amsl_to_ellipsoid_m`] on the same grid, exactly).
    pub fn ellipsoid_to_amsl_m(&mut self, lat_deg: f64, lon_deg: f64, ellipsoid_m: f64) -> f64 {
        ellipsoid_m - self.undulation_m(lat_deg, lon_deg)
    }

    /// The exact undulation at corner (`row`, `col`), computed once.
    fn corner(&mut self, row: i64, col: i64) -> f64 {
        // Column COLS is column 0 again (180° E = 180° W): one value for both.
        let key = (row, col.rem_euclid(COLS));
        if let Some(&n) = self.corners.get(&key) {
            return n;
        }
        if self.corners.len() >= MAX_CORNERS {
            self.corners.clear();
        }
        let lat = key.0 as f64 * CELL_DEG - 90.0;
        let lon = key.1 as f64 * CELL_DEG - 180.0;
        let n = series(lat, lon);
        self.exact_evaluations += 1;
        self.corners.insert(key, n);
        n
    }
}

/// The exact series ([`crate::vehicle::egm96_undulation_m`]).
#[cfg(not(fuzzing))]
fn series(lat_deg: f64, lon_deg: f64) -> f64 {
    crate::vehicle::egm96_undulation_m(lat_deg, lon_deg)
}

/// Under the fuzzer, a smooth stand-in of the same size: the series is the `egm96` crate's,
/// not the readers' code, and instrumented for coverage it took four fifths of every ULog
/// execution (docs/RELIABILITY.md). The grid around it is what the fuzzer exercises.
#[cfg(fuzzing)]
fn series(lat_deg: f64, lon_deg: f64) -> f64 {
    30.0 * lat_deg.to_radians().sin() * lon_deg.to_radians().cos()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vehicle::egm96_undulation_m;

    /// splitmix64: reproducible points without a dependency.
    struct Points(u64);
    impl Points {
        fn unit(&mut self) -> f64 {
            self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    /// The largest |grid − exact| over `count` random points in the box, and where.
    fn max_error(count: usize, seed: u64, lat: (f64, f64), lon: (f64, f64)) -> (f64, f64, f64) {
        let mut points = Points(seed);
        let mut worst = (0.0, 0.0, 0.0);
        for _ in 0..count {
            // A fresh grid per point: each point pays its own corners, as a reader
            // entering new cells does.
            let mut grid = GeoidGrid::new();
            let la = lat.0 + (lat.1 - lat.0) * points.unit();
            let lo = lon.0 + (lon.1 - lon.0) * points.unit();
            let e = (grid.undulation_m(la, lo) - egm96_undulation_m(la, lo)).abs();
            if e > worst.0 {
                worst = (e, la, lo);
            }
        }
        worst
    }

    fn report(label: &str, count: usize, (e, la, lo): (f64, f64, f64)) {
        eprintln!("{label}: {count} points, max |grid - exact| = {e:.5} m at {la:.3}, {lo:.3}");
    }

    #[test]
    fn interpolation_error_against_the_exact_series() {
        // Worldwide (latitudes uniform, which over-weights the poles: harmless here) and
        // in the Himalaya-Tibet box, where the geoid is steepest on land.
        let world = max_error(300, 1, (-90.0, 90.0), (-180.0, 180.0));
        report("worldwide", 300, world);
        let himalaya = max_error(300, 2, (26.0, 36.0), (78.0, 98.0));
        report("himalaya", 300, himalaya);
        assert!(world.0 < MAX_ERROR_M && himalaya.0 < MAX_ERROR_M);
    }

    #[test]
    #[ignore = "10⁵ exact evaluations: minutes; the figures in docs/INPUTS.md"]
    fn interpolation_error_10000_points() {
        let world = max_error(10_000, 11, (-90.0, 90.0), (-180.0, 180.0));
        report("worldwide", 10_000, world);
        let himalaya = max_error(10_000, 12, (26.0, 36.0), (78.0, 98.0));
        report("himalaya", 10_000, himalaya);
        assert!(world.0 < MAX_ERROR_M && himalaya.0 < MAX_ERROR_M);
    }

    #[test]
    fn corners_are_exact_and_the_grid_wraps_and_reaches_the_poles() {
        let mut grid = GeoidGrid::new();
        for (la, lo) in [(0.0, 0.0), (31.46, 104.68), (-90.0, 180.0), (90.0, -180.0)] {
            assert!((grid.undulation_m(la, lo) - egm96_undulation_m(la, lo)).abs() < 1e-9);
        }
        // 180° E and 180° W are one meridian; 190° is -170°.
        let e = grid.undulation_m(10.02, 179.99);
        let w = grid.undulation_m(10.02, -180.01);
        assert!((e - w).abs() < MAX_ERROR_M);
        assert_eq!(
            grid.undulation_m(10.0, 190.0),
            grid.undulation_m(10.0, -170.0)
        );
        assert!(grid.undulation_m(f64::NAN, 0.0).is_nan());
        let h = grid.amsl_to_ellipsoid_m(31.46, 104.68, 500.0);
        assert_eq!(grid.ellipsoid_to_amsl_m(31.46, 104.68, h), 500.0);
    }

    #[test]
    fn a_flight_costs_a_few_corners() {
        // 10 km by 10 km around one point, 10 000 fixes: at most 6 × 6 cells, 49 corners.
        let mut grid = GeoidGrid::new();
        let mut points = Points(3);
        for _ in 0..10_000 {
            let la = 31.41 + 0.09 * points.unit();
            let lo = 104.61 + 0.09 * points.unit();
            grid.undulation_m(la, lo);
        }
        assert!(
            grid.exact_evaluations() <= 49,
            "{}",
            grid.exact_evaluations()
        );
    }
}
