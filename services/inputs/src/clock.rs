//! Time scales. Log format v1's `stamp_ns` is **GNSS time** counted from the Unix epoch:
//! GPS time, which runs without leap seconds, labelled so that it equals UTC at the
//! epoch's leap-second count of zero. Today GNSS = UTC + 18 s. The files of an exercise
//! carry other clocks, each turned into GNSS time by exactly one function here:
//!
//! | clock | where | to GNSS |
//! |---|---|---|
//! | UTC (Unix ns) | ROS 2 header stamps, GPX `time`, NMEA `RMC`/`GGA`, PX4's `time_utc_usec` | [`utc_to_gnss_ns`] (leap-second table) |
//! | GPS week + ms of week | DataFlash `GPS.GWk`/`GMS` | [`gps_week_to_gnss_ns`] |
//! | a device's boot clock | ULog `timestamp`, DataFlash `TimeUS` | [`BootClock`], fitted to pairs of (boot, GNSS) read from the file |

/// Unix seconds of 1980-01-06T00:00:00Z, the GPS epoch.
pub const GPS_EPOCH_UNIX_S: i64 = 315_964_800;

/// Seconds in a GPS week.
pub const WEEK_S: i64 = 604_800;

/// The dates (year, month) from whose first day UTC was one more second behind GPS time:
/// every leap second since the GPS epoch (IERS Bulletin C; none announced after 2017).
const LEAP_SECONDS: [(i64, u32); 18] = [
    (1981, 7),
    (1982, 7),
    (1983, 7),
    (1985, 7),
    (1988, 1),
    (1990, 1),
    (1991, 1),
    (1992, 7),
    (1993, 7),
    (1994, 7),
    (1996, 1),
    (1997, 7),
    (1999, 1),
    (2006, 1),
    (2009, 1),
    (2012, 7),
    (2015, 7),
    (2017, 1),
];

/// Days from 1970-01-01 to the given proleptic Gregorian date (Howard Hinnant's
/// `days_from_civil`), for any year.
pub fn days_from_civil(year: i64, month: u32, day: u32) -> i64 {
    let y = if month <= 2 { year - 1 } else { year };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let m = i64::from(month);
    let doy = (153 * (if m > 2 { m - 3 } else { m + 9 }) + 2) / 5 + i64::from(day) - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    era * 146_097 + doe - 719_468
}

/// Unix seconds of a UTC calendar time (no leap second: `second` < 60 is expected; 60 is
/// taken as the next minute's 0).
pub fn unix_s_of(year: i64, month: u32, day: u32, hour: u32, minute: u32, second: u32) -> i64 {
    days_from_civil(year, month, day) * 86_400
        + i64::from(hour) * 3_600
        + i64::from(minute) * 60
        + i64::from(second)
}

/// GPS − UTC, seconds, at a UTC instant (Unix seconds). 0 before 1981-07-01.
pub fn leap_seconds_at_utc(unix_s: i64) -> i64 {
    LEAP_SECONDS
        .iter()
        .filter(|&&(y, m)| unix_s_of(y, m, 1, 0, 0, 0) <= unix_s)
        .count() as i64
}

/// GPS − UTC, seconds, at a GNSS instant (GNSS ns since the Unix epoch).
pub fn leap_seconds_at_gnss(gnss_ns: i128) -> i64 {
    let gnss_s = gnss_ns.div_euclid(1_000_000_000) as i64;
    // A leap second takes effect at UTC midnight, which is GNSS midnight + n seconds.
    LEAP_SECONDS
        .iter()
        .enumerate()
        .filter(|&(i, &(y, m))| unix_s_of(y, m, 1, 0, 0, 0) + (i as i64) < gnss_s)
        .count() as i64
}

/// GNSS time of a UTC instant, both ns since the Unix epoch. `None` before the epoch or
/// past `u64`.
pub fn utc_to_gnss_ns(utc_ns: i128) -> Option<u64> {
    let leap = leap_seconds_at_utc(utc_ns.div_euclid(1_000_000_000) as i64);
    u64::try_from(utc_ns + i128::from(leap) * 1_000_000_000).ok()
}

/// UTC of a GNSS instant, both ns since the Unix epoch (the inverse of
/// [`utc_to_gnss_ns`]).
pub fn gnss_to_utc_ns(gnss_ns: u64) -> i128 {
    let gnss = i128::from(gnss_ns);
    gnss - i128::from(leap_seconds_at_gnss(gnss)) * 1_000_000_000
}

/// GNSS time (ns since the Unix epoch) of a GPS week number (full, not modulo 1024) and
/// milliseconds of the week. `None` for a week before the epoch or a millisecond count
/// past the week.
pub fn gps_week_to_gnss_ns(week: u32, ms_of_week: u32) -> Option<u64> {
    if i64::from(ms_of_week) >= WEEK_S * 1_000 {
        return None;
    }
    let s = GPS_EPOCH_UNIX_S + i64::from(week) * WEEK_S;
    let ns = i128::from(s) * 1_000_000_000 + i128::from(ms_of_week) * 1_000_000;
    u64::try_from(ns).ok()
}

/// The inverse of [`gps_week_to_gnss_ns`]: (week, ms of week). `None` before the epoch.
pub fn gnss_ns_to_gps_week(gnss_ns: u64) -> Option<(u32, u32)> {
    let since = i128::from(gnss_ns) - i128::from(GPS_EPOCH_UNIX_S) * 1_000_000_000;
    if since < 0 {
        return None;
    }
    let week_ns = i128::from(WEEK_S) * 1_000_000_000;
    let week = u32::try_from(since / week_ns).ok()?;
    let ms = u32::try_from((since % week_ns) / 1_000_000).ok()?;
    Some((week, ms))
}

/// A device's boot clock mapped to GNSS time, fitted to pairs (boot ns, GNSS ns) that the
/// file carries (a GPS message's own stamp against the GNSS time it reports).
///
/// The offset GNSS − boot is kept at most once per [`BootClock::SPACING_NS`] of boot time
/// and interpolated linearly between those knots, so the crystal's drift (tens of ppm:
/// tens of ms an hour) is followed; before the first and after the last knot the nearest
/// offset holds. A pair whose offset is more than [`BootClock::MAX_JUMP_NS`] from the
/// previous knot's, while the knot is younger than a minute, is an outlier (a receiver's
/// glitch) and is refused.
#[derive(Clone, Debug, Default)]
pub struct BootClock {
    /// (boot ns, GNSS − boot ns), boot strictly increasing.
    knots: Vec<(u64, i128)>,
    refused: u64,
}

impl BootClock {
    /// Boot time between two knots.
    pub const SPACING_NS: u64 = 1_000_000_000;
    /// Largest step of the offset accepted between neighbouring knots.
    pub const MAX_JUMP_NS: i128 = 500_000_000;

    /// An empty fit (maps nothing until a pair is added).
    pub fn new() -> Self {
        Self::default()
    }

    /// A fit with one constant offset (`--clock-offset`, or a file whose GPS gives one).
    pub fn constant(gnss_minus_boot_ns: i128) -> Self {
        Self {
            knots: vec![(0, gnss_minus_boot_ns)],
            refused: 0,
        }
    }

    /// Adds one pair. Pairs must come in boot order; one older than the newest knot, or
    /// within [`Self::SPACING_NS`] of it, is skipped. Returns whether it became a knot.
    pub fn add(&mut self, boot_ns: u64, gnss_ns: u64) -> bool {
        let offset = i128::from(gnss_ns) - i128::from(boot_ns);
        if let Some(&(last_boot, last_offset)) = self.knots.last() {
            if boot_ns < last_boot.saturating_add(Self::SPACING_NS) {
                return false;
            }
            if boot_ns - last_boot < 60_000_000_000
                && (offset - last_offset).abs() > Self::MAX_JUMP_NS
            {
                self.refused += 1;
                return false;
            }
        }
        self.knots.push((boot_ns, offset));
        true
    }

    /// Whether any pair was added.
    pub fn is_empty(&self) -> bool {
        self.knots.is_empty()
    }

    /// Pairs refused as outliers.
    pub fn refused(&self) -> u64 {
        self.refused
    }

    /// GNSS ns of a boot instant; `None` with no knot, or before the Unix epoch.
    pub fn to_gnss_ns(&self, boot_ns: u64) -> Option<u64> {
        let offset = match self.knots.binary_search_by_key(&boot_ns, |k| k.0) {
            Ok(i) => self.knots[i].1,
            Err(0) => self.knots.first()?.1,
            Err(i) if i == self.knots.len() => self.knots[i - 1].1,
            Err(i) => {
                let (b0, o0) = self.knots[i - 1];
                let (b1, o1) = self.knots[i];
                let span = i128::from(b1 - b0);
                let done = i128::from(boot_ns - b0);
                match (o1 - o0).checked_mul(done) {
                    Some(product) => o0 + product / span,
                    // Knots minutes apart with offsets that differ by years (a file's
                    // junk): the product passes i128; f64 keeps it within microseconds.
                    None => o0 + ((o1 - o0) as f64 * (done as f64 / span as f64)) as i128,
                }
            }
        };
        u64::try_from(i128::from(boot_ns) + offset).ok()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: i128 = 1_000_000_000;

    /// Found by the DataFlash fuzzer: interpolating between knots whose offsets differ by
    /// most of the u64 range overflowed i128 (a debug panic).
    #[test]
    fn knots_far_apart_with_wild_offsets_interpolate_without_overflow() {
        let mut clock = BootClock::new();
        assert!(clock.add(0, u64::MAX));
        assert!(clock.add(u64::MAX - 1, 0));
        // Half way: the offset is half way between 2^64 - 1 and -(2^64 - 2), about 0.
        let q = (u64::MAX - 1) / 2;
        let gnss = clock.to_gnss_ns(q).expect("after the epoch");
        assert!(gnss.abs_diff(q) <= 10_000, "{gnss} vs {q}");
    }

    #[test]
    fn civil_dates_against_known_unix_times() {
        assert_eq!(days_from_civil(1970, 1, 1), 0);
        // 2000-03-01 is 11 017 days after the epoch; 1980-01-06 is the GPS epoch.
        assert_eq!(days_from_civil(2000, 3, 1), 11_017);
        assert_eq!(unix_s_of(1980, 1, 6, 0, 0, 0), GPS_EPOCH_UNIX_S);
        assert_eq!(unix_s_of(2017, 1, 1, 0, 0, 0), 1_483_228_800);
        assert_eq!(unix_s_of(1969, 12, 31, 23, 59, 59), -1);
    }

    #[test]
    fn eighteen_leap_seconds_since_2017() {
        let utc_2026 = unix_s_of(2026, 12, 23, 12, 0, 0);
        assert_eq!(leap_seconds_at_utc(utc_2026), 18);
        assert_eq!(leap_seconds_at_utc(unix_s_of(2016, 12, 31, 23, 59, 59)), 17);
        assert_eq!(leap_seconds_at_utc(unix_s_of(2017, 1, 1, 0, 0, 0)), 18);
        assert_eq!(leap_seconds_at_utc(unix_s_of(1980, 1, 6, 0, 0, 0)), 0);
        let utc_ns = i128::from(utc_2026) * S + 123_456_789;
        assert_eq!(
            utc_to_gnss_ns(utc_ns),
            Some((utc_ns + 18 * S) as u64),
            "fractions kept"
        );
    }

    #[test]
    fn utc_and_gnss_round_trip_both_ways_across_a_leap_second() {
        let leap = i128::from(unix_s_of(2017, 1, 1, 0, 0, 0)) * S;
        for utc_ns in [
            leap - 2 * S,
            leap - 1,
            leap,
            leap + 1,
            leap + 5 * S + 7,
            i128::from(unix_s_of(2026, 6, 1, 0, 0, 0)) * S,
            i128::from(unix_s_of(1985, 1, 1, 0, 0, 0)) * S,
        ] {
            let gnss = utc_to_gnss_ns(utc_ns).unwrap();
            assert_eq!(gnss_to_utc_ns(gnss), utc_ns, "utc {utc_ns}");
            assert_eq!(utc_to_gnss_ns(gnss_to_utc_ns(gnss)), Some(gnss));
        }
        assert_eq!(utc_to_gnss_ns(-S), None);
    }

    #[test]
    fn gps_week_both_ways() {
        // GPS week 2400 began on 2026-01-04 (Sunday) 00:00:00 GPS time.
        let gnss = gps_week_to_gnss_ns(2400, 0).unwrap();
        assert_eq!(
            i128::from(gnss),
            i128::from(unix_s_of(2026, 1, 4, 0, 0, 0)) * S
        );
        let gnss = gps_week_to_gnss_ns(2400, 345_600_250).unwrap();
        assert_eq!(gnss_ns_to_gps_week(gnss), Some((2400, 345_600_250)));
        // UTC is 18 s behind: GPS 00:00:18 on the week's start is UTC midnight.
        let midnight_utc = i128::from(unix_s_of(2026, 1, 4, 0, 0, 0)) * S;
        assert_eq!(
            gps_week_to_gnss_ns(2400, 18_000).map(gnss_to_utc_ns),
            Some(midnight_utc)
        );
        assert_eq!(gps_week_to_gnss_ns(2400, 604_800_000), None);
        assert_eq!(gnss_ns_to_gps_week(0), None);
    }

    #[test]
    fn boot_clock_follows_drift_and_refuses_glitches() {
        let mut clock = BootClock::new();
        assert_eq!(clock.to_gnss_ns(5), None);
        let base: u64 = 1_800_000_000_000_000_000;
        // 50 ppm drift: the offset grows 50 µs per second of boot.
        for k in 0..100u64 {
            let boot = 10_000_000_000 + k * 1_000_000_000;
            assert!(clock.add(boot, base + boot + k * 50_000));
            // A second pair within the spacing is skipped.
            assert!(!clock.add(boot + 100_000_000, base + boot + 100_000_000));
        }
        // A glitch of 3 s is refused.
        assert!(!clock.add(111_000_000_000, base + 114_000_000_000));
        assert_eq!(clock.refused(), 1);
        // Halfway between knots 10 and 11: 10.5 × 50 µs.
        let boot = 10_000_000_000 + 10_500_000_000;
        assert_eq!(clock.to_gnss_ns(boot), Some(base + boot + 525_000));
        // Before the first knot the first offset holds, after the last the last.
        assert_eq!(clock.to_gnss_ns(0), Some(base));
        let last = 10_000_000_000 + 99 * 1_000_000_000;
        assert_eq!(
            clock.to_gnss_ns(last + 7_000_000_000),
            Some(base + last + 7_000_000_000 + 99 * 50_000)
        );
        assert_eq!(
            BootClock::constant(-5).to_gnss_ns(3),
            None,
            "before the epoch"
        );
    }
}
