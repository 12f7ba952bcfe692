//! Mean-sea-level altitude to WGS84 ellipsoidal height: h = H + N, with N the geoid
//! undulation (geoid height above the ellipsoid).
//!
//! N comes first from GPS_RAW_INT, whose MAVLink 2 extension `alt_ellipsoid` sits beside
//! the MSL `alt` of the same receiver solution, so N = alt_ellipsoid − alt is the
//! receiver's own geoid model at the fix; then from EGM96 evaluated at the fix (the
//! `egm96` crate's spherical-harmonic series, built offline from its own coefficients).
//! See docs/MAVLINK.md, "Vertical datum".

use std::collections::BTreeMap;

use mavlink::dialects::common::{GPS_RAW_INT_DATA, GpsFixType};

use crate::config::{DatumConfig, GeoidModel, UnknownDatum};

/// Where an undulation came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DatumSource {
    /// The system's own GPS_RAW_INT.
    Own,
    /// The geoid model at the fix.
    Model,
    /// Another system's GPS_RAW_INT (shared).
    Shared,
    /// The configured fallback.
    Configured,
    /// None known: MSL used as ellipsoidal for every system alike.
    AssumedZero,
}

/// Why no ellipsoidal height can be given.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum DatumError {
    /// No undulation is known and the configuration says to drop.
    #[error("no geoid undulation known")]
    Unknown,
}

/// Undulations learned so far.
#[derive(Clone, Debug)]
pub struct Datum {
    config: DatumConfig,
    per_system_m: BTreeMap<u8, f64>,
    latest_m: Option<f64>,
    /// Per system: where the model was last evaluated (lat, lon, degrees) and N there.
    model_m: BTreeMap<u8, (f64, f64, f64)>,
}

/// Horizontal distance, metres, on a sphere (for the recompute threshold only).
fn distance_m(lat1_deg: f64, lon1_deg: f64, lat2_deg: f64, lon2_deg: f64) -> f64 {
    let dn = (lat2_deg - lat1_deg).to_radians();
    let de = (lon2_deg - lon1_deg).to_radians() * lat1_deg.to_radians().cos();
    6_371_000.0 * dn.hypot(de)
}

/// EGM96 geoid undulation at a point, metres.
pub fn egm96_undulation_m(lat_deg: f64, lon_deg: f64) -> f64 {
    egm96::egm96_compute_altitude_offset(lat_deg, lon_deg)
}

impl Datum {
    /// Nothing learned yet.
    pub fn new(config: DatumConfig) -> Self {
        Self {
            config,
            per_system_m: BTreeMap::new(),
            latest_m: None,
            model_m: BTreeMap::new(),
        }
    }

    /// The undulation a GPS_RAW_INT implies, if it carries one: a 3D fix and a non-zero
    /// `alt_ellipsoid` (zero is what a MAVLink 1 sender or a truncated MAVLink 2 payload
    /// leaves there), within the configured physical range.
    pub fn undulation_from(&self, gps: &GPS_RAW_INT_DATA) -> Option<f64> {
        let fix_3d = !matches!(
            gps.fix_type,
            GpsFixType::GPS_FIX_TYPE_NO_GPS
                | GpsFixType::GPS_FIX_TYPE_NO_FIX
                | GpsFixType::GPS_FIX_TYPE_2D_FIX
        );
        if !self.config.use_gps_raw_int || !fix_3d || gps.alt_ellipsoid == 0 {
            return None;
        }
        // In i64: two arbitrary i32 from the wire can overflow an i32 difference.
        let n_m = (i64::from(gps.alt_ellipsoid) - i64::from(gps.alt)) as f64 / 1000.0;
        (n_m.abs() <= self.config.max_undulation_m).then_some(n_m)
    }

    /// Learns from a GPS_RAW_INT of `system`; returns the undulation if it had one.
    pub fn observe(&mut self, system: u8, gps: &GPS_RAW_INT_DATA) -> Option<f64> {
        let n_m = self.undulation_from(gps)?;
        self.per_system_m.insert(system, n_m);
        self.latest_m = Some(n_m);
        Some(n_m)
    }

    /// Whether `system` has an undulation of its own.
    pub fn knows(&self, system: u8) -> bool {
        self.per_system_m.contains_key(&system)
    }

    /// Ellipsoidal height of an MSL altitude reported by `system` at (`lat_deg`,
    /// `lon_deg`), metres.
    pub fn ellipsoidal_m(
        &mut self,
        system: u8,
        lat_deg: f64,
        lon_deg: f64,
        alt_msl_m: f64,
    ) -> Result<(f64, DatumSource), DatumError> {
        if let Some(n) = self.per_system_m.get(&system) {
            return Ok((alt_msl_m + n, DatumSource::Own));
        }
        if self.config.geoid_model == GeoidModel::Egm96
            && lat_deg.is_finite()
            && lon_deg.is_finite()
            && lat_deg.abs() <= 90.0
        {
            let cached = self.model_m.get(&system).filter(|(lat, lon, _)| {
                distance_m(*lat, *lon, lat_deg, lon_deg) <= self.config.model_recompute_m
            });
            let n = match cached {
                Some(&(_, _, n)) => n,
                None => {
                    let n = egm96_undulation_m(lat_deg, lon_deg);
                    self.model_m.insert(system, (lat_deg, lon_deg, n));
                    n
                }
            };
            return Ok((alt_msl_m + n, DatumSource::Model));
        }
        if self.config.share_undulation
            && let Some(n) = self.latest_m
        {
            return Ok((alt_msl_m + n, DatumSource::Shared));
        }
        if let Some(n) = self.config.fallback_undulation_m {
            return Ok((alt_msl_m + n, DatumSource::Configured));
        }
        match self.config.when_unknown {
            UnknownDatum::TreatMslAsEllipsoid => Ok((alt_msl_m, DatumSource::AssumedZero)),
            UnknownDatum::Drop => Err(DatumError::Unknown),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gps(alt_mm: i32, alt_ellipsoid_mm: i32, fix: GpsFixType) -> GPS_RAW_INT_DATA {
        GPS_RAW_INT_DATA {
            alt: alt_mm,
            alt_ellipsoid: alt_ellipsoid_mm,
            fix_type: fix,
            ..Default::default()
        }
    }

    const MUNICH: (f64, f64) = (48.14, 11.58);

    /// NGA's published EGM96 test values (the F477 program's `INPUT.DAT` and
    /// `OUTINTPT.DAT`: latitude, longitude east, undulation to the mm).
    const NGA_EGM96: [(f64, f64, f64); 6] = [
        (38.628_155, 269.779_155, -31.628),
        (-14.621_217, 305.021_114, -2.969),
        (46.874_319, 102.448_729, -43.575),
        (-23.617_446, 133.874_712, 15.871),
        (38.625_473, 359.999_5, 50.066),
        (-0.466_744, 0.002_3, 17.329),
    ];

    #[test]
    fn egm96_matches_the_published_test_values() {
        // The series against NGA's 15' grid interpolation: a few mm.
        for (lat, lon, want) in NGA_EGM96 {
            let got = egm96_undulation_m(lat, lon);
            assert!((got - want).abs() < 0.01, "({lat}, {lon}): {got} vs {want}");
        }
    }

    #[test]
    fn the_model_comes_after_the_receiver_and_is_recomputed_as_a_system_moves() {
        let mut datum = Datum::new(DatumConfig::default());
        let (lat, lon) = (NGA_EGM96[2].0, NGA_EGM96[2].1);
        let (h, source) = datum.ellipsoidal_m(2, lat, lon, 1000.0).unwrap();
        assert_eq!(source, DatumSource::Model);
        assert!((h - (1000.0 - 43.575)).abs() < 0.01, "{h}");
        // 300 m on: the cached value; 50 km on: evaluated again.
        let near = datum.ellipsoidal_m(2, lat + 0.0027, lon, 1000.0).unwrap().0;
        assert_eq!(near, h);
        let far = datum.ellipsoidal_m(2, lat + 0.45, lon, 1000.0).unwrap().0;
        let n_far = egm96_undulation_m(lat + 0.45, lon);
        assert!((far - (1000.0 + n_far)).abs() < 1e-9 && (far - h).abs() > 0.01);
        // A receiver's own undulation wins over the model.
        datum.observe(2, &gps(500_000, 457_000, GpsFixType::GPS_FIX_TYPE_3D_FIX));
        assert_eq!(
            datum.ellipsoidal_m(2, lat, lon, 1000.0),
            Ok((957.0, DatumSource::Own))
        );
    }

    #[test]
    fn learns_the_undulation_and_applies_it_in_order_of_preference() {
        let (lat, lon) = MUNICH;
        let mut datum = Datum::new(DatumConfig {
            fallback_undulation_m: Some(30.0),
            geoid_model: GeoidModel::None,
            ..DatumConfig::default()
        });
        assert_eq!(
            datum.ellipsoidal_m(1, lat, lon, 100.0),
            Ok((130.0, DatumSource::Configured))
        );
        // Near Munich N ≈ +47.5 m: ellipsoidal = MSL + 47.5.
        assert_eq!(
            datum.observe(1, &gps(500_000, 547_500, GpsFixType::GPS_FIX_TYPE_3D_FIX)),
            Some(47.5)
        );
        assert_eq!(
            datum.ellipsoidal_m(1, lat, lon, 100.0),
            Ok((147.5, DatumSource::Own))
        );
        assert_eq!(
            datum.ellipsoidal_m(2, lat, lon, 10.0),
            Ok((57.5, DatumSource::Shared))
        );
    }

    #[test]
    fn ignores_fixes_without_an_ellipsoid_height() {
        let (lat, lon) = MUNICH;
        let no_model = DatumConfig {
            geoid_model: GeoidModel::None,
            ..DatumConfig::default()
        };
        let mut datum = Datum::new(no_model);
        assert_eq!(
            datum.observe(1, &gps(500_000, 0, GpsFixType::GPS_FIX_TYPE_3D_FIX)),
            None
        );
        assert_eq!(
            datum.observe(1, &gps(500_000, 547_500, GpsFixType::GPS_FIX_TYPE_2D_FIX)),
            None
        );
        assert_eq!(
            datum.observe(
                1,
                &gps(500_000, 700_000, GpsFixType::GPS_FIX_TYPE_RTK_FIXED)
            ),
            None
        );
        assert_eq!(
            datum.ellipsoidal_m(1, lat, lon, 100.0),
            Ok((100.0, DatumSource::AssumedZero))
        );
        let mut strict = Datum::new(DatumConfig {
            when_unknown: UnknownDatum::Drop,
            ..no_model
        });
        assert_eq!(
            strict.ellipsoidal_m(1, lat, lon, 100.0),
            Err(DatumError::Unknown)
        );
    }
}
