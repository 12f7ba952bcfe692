//! A cooperative target's GNSS track: a GPX 1.1 file ([`gpx`]) or NMEA 0183 sentences
//! ([`nmea`]) from the logger a ground vehicle carries. Every fix becomes a
//! [`Message::Geo`] of the vehicle the caller names ([`ReadOptions::vehicle`]), its stamp
//! the fix's UTC time turned to GNSS time ([`fix_stamp_ns`]) and its height the
//! ellipsoidal height of the fix ([`ellipsoid_height_m`]).
//!
//! Neither format carries the accuracy of a fix in metres: GPX's `hdop`/`vdop` and GGA's
//! HDOP are dilutions of precision, a geometry factor that becomes metres only multiplied
//! by a user-equivalent range error the file does not give; `h_acc_m` and `v_acc_m` are
//! left `None` (the calibration's configured default applies), and so is the velocity
//! (GPX 1.1 has none; RMC's speed over ground has no vertical part).
//!
//! # Examples
//!
//! ```no_run
//! use boresight_inputs::gnss_track::{is_gpx, is_nmea, open_gpx, open_nmea};
//! use boresight_inputs::source::Record;
//! use boresight_inputs::vehicle::{ReadOptions, VehicleSettings};
//! use boresight_schemas::VehicleId;
//!
//! let options = ReadOptions {
//!     vehicle: VehicleId::new("ugv-1").unwrap(),
//!     settings: VehicleSettings::default(),
//!     clock_offset_ns: None,
//! };
//! let head = std::fs::read("car.gpx").unwrap();
//! if is_gpx(&head) {
//!     let mut reader = open_gpx("car.gpx".as_ref(), &options).unwrap();
//!     for record in reader.by_ref() {
//!         if let Record::Message(geo) = record {
//!             println!("{geo:?}");
//!         }
//!     }
//!     println!("{:?}", reader.summary());
//! } else if is_nmea(&head) {
//!     let reader = open_nmea("car.nmea".as_ref(), &options).unwrap();
//!     println!("{} fixes", reader.count());
//! }
//! ```

pub mod gpx;
pub mod nmea;
pub mod xml;

pub use gpx::{GpxReader, is_gpx, open_gpx};
pub use nmea::{NmeaReader, is_nmea, open_nmea};

use boresight_schemas::{Geo, Message, VehicleId};

use crate::clock::utc_to_gnss_ns;
use crate::source::Bad;
use crate::vehicle::{ReadOptions, amsl_to_ellipsoid_m};

/// Nanoseconds in one second.
const NS: i128 = 1_000_000_000;

/// Nanoseconds in one day.
const DAY_NS: i128 = 86_400 * NS;

/// GNSS time of a fix stamped `utc_ns` (UTC, ns since the Unix epoch): through the
/// leap-second table ([`utc_to_gnss_ns`]), or `utc_ns + clock_offset_ns` when the caller
/// gives the offset (`--clock-offset`), which then replaces the table. `None` before the
/// epoch or past `u64`.
pub fn fix_stamp_ns(utc_ns: i128, clock_offset_ns: Option<i128>) -> Option<u64> {
    match clock_offset_ns {
        Some(offset) => u64::try_from(utc_ns.checked_add(offset)?).ok(),
        None => utc_to_gnss_ns(utc_ns),
    }
}

/// [`fix_stamp_ns`] with the leap-second count kept for the UTC day at hand: leap
/// seconds take effect at 00:00 UTC, so the count is constant over a UTC day, and the
/// table is looked up once a day instead of once a fix.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct Stamper {
    /// The UTC day's first ns since the epoch, the next day's, and GNSS − UTC on it, ns.
    day: Option<(i128, i128, i128)>,
}

impl Stamper {
    pub(crate) fn stamp_ns(&mut self, utc_ns: i128, clock_offset_ns: Option<i128>) -> Option<u64> {
        if clock_offset_ns.is_some() {
            return fix_stamp_ns(utc_ns, clock_offset_ns);
        }
        // The day's bounds are compared, not divided by: an i128 division per fix costs
        // more than the rest of the stamp.
        let offset = match self.day {
            Some((start, end, offset)) if (start..end).contains(&utc_ns) => offset,
            _ => {
                let start = utc_ns.div_euclid(DAY_NS).checked_mul(DAY_NS)?;
                let Some(gnss) = utc_to_gnss_ns(start) else {
                    return fix_stamp_ns(utc_ns, None);
                };
                let offset = i128::from(gnss) - start;
                if let Some(end) = start.checked_add(DAY_NS) {
                    self.day = Some((start, end, offset));
                }
                offset
            }
        };
        u64::try_from(utc_ns.checked_add(offset)?).ok()
    }
}

/// Height above the WGS84 ellipsoid of a fix whose height above mean sea level is
/// `amsl_m`: with the receiver's own geoid height (GPX `geoidheight`, GGA's geoid
/// separation: "height of geoid above WGS84 ellipsoid") where the file gives it, else
/// EGM96 ([`amsl_to_ellipsoid_m`], the exact series; the readers interpolate it through
/// [`crate::geoid::GeoidGrid`], within [`crate::geoid::MAX_ERROR_M`]).
pub fn ellipsoid_height_m(lat_deg: f64, lon_deg: f64, amsl_m: f64, geoid_m: Option<f64>) -> f64 {
    match geoid_m {
        Some(n) => amsl_m + n,
        None => amsl_to_ellipsoid_m(lat_deg, lon_deg, amsl_m),
    }
}

/// The inverse of [`ellipsoid_height_m`]: the height above mean sea level a file carries
/// for an ellipsoidal height (what a writer puts in `ele` or GGA's altitude).
pub fn amsl_height_m(lat_deg: f64, lon_deg: f64, ellipsoid_m: f64, geoid_m: Option<f64>) -> f64 {
    match geoid_m {
        Some(n) => ellipsoid_m - n,
        None => crate::vehicle::ellipsoid_to_amsl_m(lat_deg, lon_deg, ellipsoid_m),
    }
}

/// One fix as both formats give it, before the mapping.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Fix {
    pub utc_ns: i128,
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub amsl_m: f64,
    pub geoid_m: Option<f64>,
}

/// Maps a fix to a validated log format v1 geo message, or says why not.
pub(crate) fn geo_of(
    fix: Fix,
    vehicle: &VehicleId,
    options: &ReadOptions,
    stamper: &mut Stamper,
    geoid: &mut crate::geoid::GeoidGrid,
    offset: u64,
    line: Option<u64>,
) -> Result<Message, Bad> {
    let bad = |reason: &'static str, detail: String| Bad {
        offset,
        line,
        reason,
        detail,
    };
    let stamp_ns = stamper
        .stamp_ns(fix.utc_ns, options.clock_offset_ns)
        .ok_or_else(|| {
            bad(
                "bad_time",
                format!(
                    "UTC {} s is before the Unix epoch in GNSS time",
                    fix.utc_ns.div_euclid(NS)
                ),
            )
        })?;
    // The receiver's own geoid height where given, else EGM96 through the reader's grid.
    let alt_m = match fix.geoid_m {
        Some(n) => fix.amsl_m + n,
        None => geoid.amsl_to_ellipsoid_m(fix.lat_deg, fix.lon_deg, fix.amsl_m),
    };
    let message = Message::Geo(Geo {
        vehicle: vehicle.clone(),
        stamp_ns,
        lat_deg: fix.lat_deg,
        lon_deg: fix.lon_deg,
        alt_m,
        vel_ned_mps: None,
        h_acc_m: None,
        v_acc_m: None,
    });
    message
        .validate()
        .map_err(|e| bad("invalid_fix", e.to_string()))?;
    Ok(message)
}

/// Parses a decimal number the way both formats write one (`-12.5`, `7`, `+0.25`; no
/// exponent, no `inf`/`nan`), `None` otherwise.
///
/// The digits are gathered in one pass; when they fit 2⁵³ and at most 22 follow the
/// point (every coordinate, height and time a logger writes), the value is the integer
/// divided by a power of ten that `f64` holds exactly, which IEEE 754 rounds correctly
/// (Clinger's fast path), so it equals `str::parse`'s result; anything longer goes to
/// `str::parse`.
pub(crate) fn decimal(text: &str) -> Option<f64> {
    decimal_bytes(text.as_bytes())
}

/// [`decimal`] of bytes as a file has them (`None` unless they are one).
pub(crate) fn decimal_bytes(bytes: &[u8]) -> Option<f64> {
    const POW10: [f64; 23] = [
        1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11, 1e12, 1e13, 1e14, 1e15, 1e16,
        1e17, 1e18, 1e19, 1e20, 1e21, 1e22,
    ];
    let (negative, digits) = match bytes.first() {
        Some(b'-') => (true, &bytes[1..]),
        Some(b'+') => (false, &bytes[1..]),
        _ => (false, bytes),
    };
    if digits.len() > 40 {
        return None;
    }
    // The integer digits, an optional point, the fraction's digits, and nothing else.
    let mut mantissa = 0u64;
    let mut i = 0;
    // A run of digits from `i` onto the (wrapping) mantissa, eight at a time first.
    let mut run = |i: &mut usize| {
        while let Some(eight) = boresight_schemas::ascii::eight_digits(digits.get(*i..)) {
            mantissa = mantissa.wrapping_mul(100_000_000).wrapping_add(eight);
            *i += 8;
        }
        while let Some(&b @ b'0'..=b'9') = digits.get(*i) {
            mantissa = mantissa.wrapping_mul(10).wrapping_add(u64::from(b - b'0'));
            *i += 1;
        }
    };
    run(&mut i);
    let integer = i;
    let mut scale = 0;
    if digits.get(i) == Some(&b'.') {
        i += 1;
        run(&mut i);
        scale = i - integer - 1;
    }
    let count = integer + scale;
    if i != digits.len() || count == 0 {
        return None;
    }
    // Significant digits: from the first non-zero one (at most `count`).
    let significant = if count <= 15 {
        count
    } else {
        let zeros = digits
            .iter()
            .take_while(|&&b| b == b'0' || b == b'.')
            .filter(|&&b| b == b'0')
            .count();
        count - zeros
    };
    if significant <= 15 && scale < POW10.len() {
        // At most 15 significant digits: below 2⁵³, exact in an f64.
        let value = mantissa as f64 / POW10[scale];
        return Some(if negative { -value } else { value });
    }
    // Only sign, digits and a point are left: ASCII, so UTF-8.
    std::str::from_utf8(bytes).ok()?.parse().ok()
}

/// Whole nanoseconds of a run of fractional-second digits (after the point): at most
/// nine kept, the rest truncated. `None` unless all are digits.
pub(crate) fn fraction_ns(digits: &[u8]) -> Option<i128> {
    if !digits.iter().all(u8::is_ascii_digit) {
        return None;
    }
    let mut ns: i128 = 0;
    for i in 0..9 {
        let d = digits.get(i).map_or(0, |b| i128::from(b - b'0'));
        ns = ns * 10 + d;
    }
    Some(ns)
}

/// Adds a count to a summary's `ignored` map.
pub(crate) fn count_ignored(summary: &mut crate::source::Summary, name: &str) {
    match summary.ignored.get_mut(name) {
        Some(n) => *n += 1,
        None => {
            summary.ignored.insert(name.to_string(), 1);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::unix_s_of;
    use crate::vehicle::egm96_undulation_m;

    #[test]
    fn heights_both_ways_with_and_without_the_receivers_geoid() {
        let (lat, lon) = (31.46, 104.68);
        assert_eq!(ellipsoid_height_m(lat, lon, 500.0, Some(-31.5)), 468.5);
        assert_eq!(amsl_height_m(lat, lon, 468.5, Some(-31.5)), 500.0);
        let h = ellipsoid_height_m(lat, lon, 500.0, None);
        assert!((h - 500.0 - egm96_undulation_m(lat, lon)).abs() < 1e-12);
        assert!((amsl_height_m(lat, lon, h, None) - 500.0).abs() < 1e-9);
    }

    #[test]
    fn utc_to_gnss_by_the_table_or_the_given_offset() {
        let utc = i128::from(unix_s_of(2026, 5, 28, 20, 26, 40)) * NS + 250_000_000;
        assert_eq!(fix_stamp_ns(utc, None), Some((utc + 18 * NS) as u64));
        assert_eq!(
            fix_stamp_ns(utc, Some(17 * NS)),
            Some((utc + 17 * NS) as u64)
        );
        assert_eq!(fix_stamp_ns(-NS, None), None);
        assert_eq!(fix_stamp_ns(i128::MAX, Some(1)), None);
    }

    #[test]
    fn the_days_leap_seconds_are_the_tables_on_either_side_of_a_leap() {
        let mut stamper = Stamper::default();
        let leap = i128::from(unix_s_of(2017, 1, 1, 0, 0, 0)) * NS;
        for utc in [
            leap - 2 * NS,
            leap - 1,
            leap,
            leap + 1,
            leap - 1,
            leap + DAY_NS,
            0,
            -1,
            -DAY_NS,
        ] {
            assert_eq!(
                stamper.stamp_ns(utc, None),
                fix_stamp_ns(utc, None),
                "{utc}"
            );
        }
        assert_eq!(stamper.stamp_ns(5, Some(-10)), None);
    }

    /// Random byte mutations of a valid file of each format: every message handed over
    /// validates, every offset lies in the input (the fuzz target's check, on stable).
    #[test]
    fn mutated_files_never_panic_and_hand_over_only_valid_fixes() {
        use crate::source::Record;
        use crate::vehicle::VehicleSettings;
        let options = ReadOptions {
            vehicle: VehicleId::new("ugv-1").unwrap(),
            settings: VehicleSettings::default(),
            clock_offset_ns: None,
        };
        let gpx = b"<?xml version=\"1.0\"?><gpx version=\"1.1\"><trk><trkseg>\n\
            <trkpt lat=\"31.46\" lon=\"104.68\"><ele>520.25</ele><time>2026-05-28T20:26:40.125Z</time>\
            <geoidheight>-31.5</geoidheight></trkpt>\n<trkpt lat=\"31.47\" lon=\"104.69\"><ele>1</ele>\
            <time>2026-05-28T20:26:41Z</time></trkpt></trkseg></trk></gpx>\n";
        let nmea = b"$GPRMC,235959.50,A,0100.0,N,00200.0,E,0,0,311226,,*31\r\n\
            $GPGGA,235959.50,3127.60000,N,10440.80000,E,1,12,0.8,551.500,M,-31.500,M,,*45\r\n\
            $GNGGA,000000.25,3127.60000,S,10440.80000,W,2,12,0.8,500.0,M,,M,,*61\r\n";
        let mut state: u64 = 0x9e37_79b9_7f4a_7c15;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        let geo_count = |records: Vec<Record>| {
            records
                .iter()
                .filter(|r| matches!(r, Record::Message(_)))
                .count()
        };
        assert_eq!(
            geo_count(gpx::GpxReader::from_reader(&gpx[..], &options).collect()),
            2
        );
        assert_eq!(
            geo_count(nmea::NmeaReader::from_reader(&nmea[..], &options).collect()),
            2
        );
        for round in 0..4000 {
            let base: &[u8] = if round % 2 == 0 { gpx } else { nmea };
            let mut bytes = base.to_vec();
            for _ in 0..(next() % 4 + 1) {
                let at = (next() % bytes.len() as u64) as usize;
                match next() % 3 {
                    0 => bytes[at] = next() as u8,
                    1 => {
                        bytes.remove(at);
                    }
                    _ => bytes.insert(at, b"<>$*,.-0123456789:TZ/\"\n"[(next() % 23) as usize]),
                }
            }
            let records: Vec<Record> = if round % 2 == 0 {
                gpx::GpxReader::from_reader(&bytes[..], &options).collect()
            } else {
                nmea::NmeaReader::from_reader(&bytes[..], &options).collect()
            };
            for r in records {
                match r {
                    Record::Message(m) => assert!(m.validate().is_ok(), "{m:?}"),
                    Record::Bad(b) => assert!(b.offset as usize <= bytes.len(), "{b:?}"),
                    Record::Horizon(h) => panic!("a GNSS track has no gimbal: {h:?}"),
                }
            }
        }
    }

    #[test]
    fn decimals_and_fractions() {
        assert_eq!(decimal("-12.5"), Some(-12.5));
        assert_eq!(decimal("+7"), Some(7.0));
        assert_eq!(decimal(".5"), Some(0.5));
        for bad in [
            "", "-", ".", "1e3", "inf", "NaN", "1.2.3", "1,5", " 1", "--1", "1-",
        ] {
            assert_eq!(decimal(bad), None, "{bad:?}");
        }
        // The fast path gives std's correctly rounded value, bit for bit: coordinates and
        // heights as loggers write them, long fractions, leading zeros, 15 and more digits.
        let mut x = 0x2545_f491_4f6c_dd1du64;
        for k in 0..200_000u64 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            let text = match k % 5 {
                0 => format!("{}.{:07}", (x % 360) as i64 - 180, x % 10_000_000),
                1 => format!("-{}.{:09}", x % 100, (x >> 20) % 1_000_000_000),
                2 => format!("{}", (x >> 11) % 1_000_000_000_000_000),
                3 => format!("0.{:021}", x % 1_000_000_000_000_000_000),
                _ => format!("+00{}.{}", x % 10_000, (x >> 30) % 100_000_000),
            };
            let want: f64 = text.parse().unwrap();
            assert_eq!(
                decimal(&text).map(f64::to_bits),
                Some(want.to_bits()),
                "{text}"
            );
        }
        assert_eq!(fraction_ns(b"25"), Some(250_000_000));
        assert_eq!(fraction_ns(b"1234567899"), Some(123_456_789));
        assert_eq!(fraction_ns(b""), Some(0));
        assert_eq!(fraction_ns(b"2x"), None);
    }
}
