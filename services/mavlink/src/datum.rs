//! Mean-sea-level altitude to WGS84 ellipsoidal height: h = H + N, with N the geoid
//! undulation (geoid height above the ellipsoid).
//!
//! N comes from GPS_RAW_INT, whose MAVLink 2 extension `alt_ellipsoid` sits beside the
//! MSL `alt` of the same receiver solution, so N = alt_ellipsoid − alt is the receiver's
//! own geoid model at the fix. No geoid crate is used: the one published Rust EGM96 crate
//! fetches its grid over the network at build time, which neither this project's CI nor
//! an air-gapped ground station can do. See docs/MAVLINK.md, "Vertical datum".

use std::collections::BTreeMap;

use mavlink::dialects::common::{GPS_RAW_INT_DATA, GpsFixType};

use crate::config::{DatumConfig, UnknownDatum};

/// Where an undulation came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DatumSource {
    /// The system's own GPS_RAW_INT.
    Own,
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
}

impl Datum {
    /// Nothing learned yet.
    pub fn new(config: DatumConfig) -> Self {
        Self {
            config,
            per_system_m: BTreeMap::new(),
            latest_m: None,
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

    /// Ellipsoidal height of an MSL altitude reported by `system`, metres.
    pub fn ellipsoidal_m(
        &self,
        system: u8,
        alt_msl_m: f64,
    ) -> Result<(f64, DatumSource), DatumError> {
        if let Some(n) = self.per_system_m.get(&system) {
            return Ok((alt_msl_m + n, DatumSource::Own));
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

    #[test]
    fn learns_the_undulation_and_applies_it_in_order_of_preference() {
        let mut datum = Datum::new(DatumConfig {
            fallback_undulation_m: Some(30.0),
            ..DatumConfig::default()
        });
        assert_eq!(
            datum.ellipsoidal_m(1, 100.0),
            Ok((130.0, DatumSource::Configured))
        );
        // Near Munich N ≈ +47.5 m: ellipsoidal = MSL + 47.5.
        assert_eq!(
            datum.observe(1, &gps(500_000, 547_500, GpsFixType::GPS_FIX_TYPE_3D_FIX)),
            Some(47.5)
        );
        assert_eq!(datum.ellipsoidal_m(1, 100.0), Ok((147.5, DatumSource::Own)));
        assert_eq!(
            datum.ellipsoidal_m(2, 10.0),
            Ok((57.5, DatumSource::Shared))
        );
    }

    #[test]
    fn ignores_fixes_without_an_ellipsoid_height() {
        let mut datum = Datum::new(DatumConfig::default());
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
            datum.ellipsoidal_m(1, 100.0),
            Ok((100.0, DatumSource::AssumedZero))
        );
        let strict = Datum::new(DatumConfig {
            when_unknown: UnknownDatum::Drop,
            ..DatumConfig::default()
        });
        assert_eq!(strict.ellipsoidal_m(1, 100.0), Err(DatumError::Unknown));
    }
}
