//! Each component's `time_boot_ms` to UTC (GNSS time when the autopilot has it).
//!
//! Sources, best first (see docs/MAVLINK.md, "Time"):
//! 1. SYSTEM_TIME from the same component: the autopilot's GNSS-disciplined Unix time and
//!    its boot time sampled together, so no link delay enters. Residual: the 1 ms
//!    quantisation of `time_boot_ms` (averaged by the running mean) plus crystal drift
//!    between updates (tens of µs at 1 Hz).
//! 2. TIMESYNC answered by the component to a request this bridge sent (broadcast, so
//!    every component with a clock answers it): the receiver's UTC clock, residual at most
//!    half the round trip plus its asymmetry.
//! 3. A source of another component of the same system, if this component's messages
//!    show it shares the clock (the stamp lands within the link-latency window).
//! 4. The earliest-arrival bound: the smallest receipt − boot time seen, i.e. the
//!    fastest delivery, minus an assumed latency. Residual: the link's minimum latency
//!    and the receiver clock's error.

use std::collections::{BTreeMap, VecDeque};

use crate::config::TimeConfig;

/// How a stamp was mapped to UTC.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum ClockSource {
    /// The component's own SYSTEM_TIME.
    SystemTime,
    /// A TIMESYNC exchange with the component.
    Timesync,
    /// Another component of the same system (the component id).
    Borrowed(u8),
    /// The earliest-arrival bound on receipt time.
    ReceiptBound,
}

/// Why a stamp could not be mapped.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum ClockError {
    /// The component has no clock source and the configuration requires one.
    #[error("no SYSTEM_TIME or TIMESYNC for system {0} component {1}")]
    NoSource(u8, u8),
    /// The mapped time is before the Unix epoch (a corrupt or unset clock).
    #[error("the mapped time is before the Unix epoch")]
    BeforeEpoch,
}

/// A running offset, UTC ns − boot ns.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Offset {
    ns: i128,
}

#[derive(Clone, Debug, Default, PartialEq)]
struct ComponentClock {
    system_time: Option<Offset>,
    timesync: Option<Offset>,
    /// Smallest (receipt ns − boot ns) seen.
    receipt_bound_ns: Option<i128>,
    last_boot_ms: Option<u32>,
}

/// Offsets of every component heard from.
#[derive(Clone, Debug)]
pub struct ClockMap {
    config: TimeConfig,
    components: BTreeMap<(u8, u8), ComponentClock>,
    /// `ts1` of TIMESYNC requests this bridge sent (its UTC ns), oldest first.
    pending_timesync: VecDeque<i64>,
    /// Clock restarts seen (reboots, clock set from GNSS).
    pub resets: u64,
}

/// Unix times below this are "clock not set" (ArduPilot sends 0 before a GNSS fix).
const MIN_VALID_UNIX_US: u64 = 1_000_000_000_000_000; // 2001-09-09
/// A boot time this far below the last one means the component rebooted, ms.
const REBOOT_BACKSTEP_MS: u32 = 1_000;
/// Outstanding TIMESYNC requests remembered.
const MAX_PENDING_TIMESYNC: usize = 16;

impl ClockMap {
    /// An empty map.
    pub fn new(config: TimeConfig) -> Self {
        Self {
            config,
            components: BTreeMap::new(),
            pending_timesync: VecDeque::new(),
            resets: 0,
        }
    }

    fn update(config: &TimeConfig, slot: &mut Option<Offset>, sample_ns: i128) -> bool {
        let reset_ns = (config.reset_threshold_s * 1e9) as i128;
        match slot {
            Some(o) if (sample_ns - o.ns).abs() <= reset_ns => {
                o.ns += (sample_ns - o.ns) / i128::from(config.smoothing.max(1));
                false
            }
            Some(_) => {
                *slot = Some(Offset { ns: sample_ns });
                true
            }
            None => {
                *slot = Some(Offset { ns: sample_ns });
                false
            }
        }
    }

    /// Records that a message stamped `boot_ms` from (system, component) arrived at
    /// `receipt_ns` (receiver UTC). Returns true when it shows the component rebooted.
    pub fn observe(&mut self, system: u8, component: u8, boot_ms: u32, receipt_ns: u64) -> bool {
        let clock = self.components.entry((system, component)).or_default();
        let mut rebooted = false;
        if let Some(last) = clock.last_boot_ms
            && boot_ms.saturating_add(REBOOT_BACKSTEP_MS) < last
        {
            *clock = ComponentClock::default();
            self.resets += 1;
            rebooted = true;
        }
        clock.last_boot_ms = Some(boot_ms);
        let bound = i128::from(receipt_ns) - i128::from(boot_ms) * 1_000_000;
        clock.receipt_bound_ns = Some(clock.receipt_bound_ns.map_or(bound, |b| b.min(bound)));
        rebooted
    }

    /// A SYSTEM_TIME from (system, component). Unset clocks (Unix time 0) are ignored.
    pub fn system_time(&mut self, system: u8, component: u8, unix_us: u64, boot_ms: u32) {
        if unix_us < MIN_VALID_UNIX_US {
            return;
        }
        let sample = i128::from(unix_us) * 1_000 - i128::from(boot_ms) * 1_000_000;
        let clock = self.components.entry((system, component)).or_default();
        if Self::update(&self.config, &mut clock.system_time, sample) {
            self.resets += 1;
        }
    }

    /// Whether (system, component) has a SYSTEM_TIME offset yet.
    pub fn has_system_time(&self, system: u8, component: u8) -> bool {
        self.components
            .get(&(system, component))
            .is_some_and(|c| c.system_time.is_some())
    }

    /// Remembers a TIMESYNC request sent at `now_ns` (receiver UTC) and returns its `ts1`.
    pub fn timesync_request(&mut self, now_ns: u64) -> i64 {
        let ts1 = i64::try_from(now_ns).unwrap_or(i64::MAX);
        if self.pending_timesync.len() == MAX_PENDING_TIMESYNC {
            self.pending_timesync.pop_front();
        }
        self.pending_timesync.push_back(ts1);
        ts1
    }

    /// A TIMESYNC from (system, component). Only answers to this bridge's own requests
    /// count: a ground station's requests carry its clock, not UTC. Returns whether used.
    pub fn timesync(
        &mut self,
        system: u8,
        component: u8,
        tc1: i64,
        ts1: i64,
        receipt_ns: u64,
    ) -> bool {
        if tc1 <= 0 {
            return false; // a request, not an answer
        }
        // Requests are broadcast and every component with a clock answers the same one,
        // so a request stays pending after an answer; the round-trip limit ages it out.
        if !self.pending_timesync.contains(&ts1) {
            return false;
        }
        let rtt_ns = i128::from(receipt_ns) - i128::from(ts1);
        if rtt_ns < 0 || rtt_ns as f64 > self.config.timesync_max_rtt_s * 1e9 {
            return false;
        }
        // The answer was stamped (tc1, boot ns) about half-way through the round trip.
        let sample = (i128::from(ts1) + i128::from(receipt_ns)) / 2 - i128::from(tc1);
        let clock = self.components.entry((system, component)).or_default();
        if Self::update(&self.config, &mut clock.timesync, sample) {
            self.resets += 1;
        }
        true
    }

    fn own(&self, clock: &ComponentClock) -> Option<(Offset, ClockSource)> {
        let st = clock.system_time.map(|o| (o, ClockSource::SystemTime));
        let ts = clock.timesync.map(|o| (o, ClockSource::Timesync));
        if self.config.prefer_timesync {
            ts.or(st)
        } else {
            st.or(ts)
        }
    }

    /// Maps a boot time of (system, component), ns, to UTC ns.
    pub fn to_utc_ns(
        &self,
        system: u8,
        component: u8,
        boot_ns: i128,
    ) -> Result<(u64, ClockSource), ClockError> {
        let empty = ComponentClock::default();
        let clock = self.components.get(&(system, component)).unwrap_or(&empty);
        let (offset_ns, source) = if let Some((o, s)) = self.own(clock) {
            (o.ns, s)
        } else if let Some(o) = self.borrow(system, component, clock) {
            o
        } else if self.config.require_clock_source {
            return Err(ClockError::NoSource(system, component));
        } else if let Some(bound) = clock.receipt_bound_ns {
            let latency = (self.config.assumed_link_latency_s * 1e9) as i128;
            (bound - latency, ClockSource::ReceiptBound)
        } else {
            return Err(ClockError::NoSource(system, component));
        };
        u64::try_from(boot_ns + offset_ns)
            .map(|t| (t, source))
            .map_err(|_| ClockError::BeforeEpoch)
    }

    /// Another component's source, if this component's arrivals are consistent with it.
    fn borrow(
        &self,
        system: u8,
        component: u8,
        clock: &ComponentClock,
    ) -> Option<(i128, ClockSource)> {
        let bound = clock.receipt_bound_ns?;
        let slack = (self.config.clock_slack_s * 1e9) as i128;
        let window = (self.config.max_link_latency_s * 1e9) as i128;
        // The autopilot (component 1) first, then the others in id order.
        let donors = self
            .components
            .range((system, 0)..=(system, u8::MAX))
            .filter(|((_, c), _)| *c != component)
            .map(|((_, c), clock)| (*c, clock));
        let mut donors: Vec<(u8, &ComponentClock)> = donors.collect();
        donors.sort_by_key(|(c, _)| (*c != 1, *c));
        donors.into_iter().find_map(|(c, donor)| {
            let (o, _) = self.own(donor)?;
            let latency = bound - o.ns;
            (-slack..=window)
                .contains(&latency)
                .then_some((o.ns, ClockSource::Borrowed(c)))
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const T0_NS: u64 = 1_780_000_000_000_000_000;

    #[test]
    fn system_time_maps_boot_time_exactly_without_link_delay() {
        let mut clocks = ClockMap::new(TimeConfig::default());
        // Boot at T0 - 100 s; SYSTEM_TIME sampled at boot 100 000 ms.
        clocks.system_time(1, 1, T0_NS / 1000, 100_000);
        clocks.observe(1, 1, 100_500, T0_NS + 500_000_000 + 80_000_000); // 80 ms link
        let (t, source) = clocks.to_utc_ns(1, 1, 100_500 * 1_000_000).expect("mapped");
        assert_eq!(source, ClockSource::SystemTime);
        assert_eq!(t, T0_NS + 500_000_000);
    }

    #[test]
    fn without_a_source_uses_the_fastest_arrival() {
        let mut clocks = ClockMap::new(TimeConfig::default());
        for (boot_ms, latency_ms) in [(1_000u32, 30u64), (1_020, 12), (1_040, 55)] {
            let receipt = T0_NS + u64::from(boot_ms) * 1_000_000 + latency_ms * 1_000_000;
            clocks.observe(2, 1, boot_ms, receipt);
        }
        let (t, source) = clocks.to_utc_ns(2, 1, 2_000 * 1_000_000).expect("mapped");
        assert_eq!(source, ClockSource::ReceiptBound);
        assert_eq!(t, T0_NS + 2_000_000_000 + 12_000_000);
        let strict = TimeConfig {
            require_clock_source: true,
            ..TimeConfig::default()
        };
        let mut clocks = ClockMap::new(strict);
        clocks.observe(2, 1, 1_000, T0_NS);
        assert_eq!(clocks.to_utc_ns(2, 1, 0), Err(ClockError::NoSource(2, 1)));
    }

    #[test]
    fn borrows_only_a_clock_the_component_shares() {
        let mut clocks = ClockMap::new(TimeConfig::default());
        clocks.system_time(1, 1, T0_NS / 1000, 100_000);
        // Component 154 shares the autopilot's boot clock: arrivals 20 ms after stamp.
        clocks.observe(1, 154, 100_100, T0_NS + 120_000_000);
        assert_eq!(
            clocks
                .to_utc_ns(1, 154, 100_100 * 1_000_000)
                .map(|(_, s)| s),
            Ok(ClockSource::Borrowed(1))
        );
        // Component 100 booted 40 s later: its boot times are 40 s smaller.
        clocks.observe(1, 100, 60_100, T0_NS + 120_000_000);
        assert_eq!(
            clocks.to_utc_ns(1, 100, 60_100 * 1_000_000).map(|(_, s)| s),
            Ok(ClockSource::ReceiptBound)
        );
    }

    #[test]
    fn timesync_uses_only_answers_to_own_requests() {
        let mut clocks = ClockMap::new(TimeConfig::default());
        let sent = T0_NS;
        let ts1 = clocks.timesync_request(sent);
        // Vehicle booted at T0 - 50 s; answers at the midpoint of a 10 ms round trip.
        let tc1 = 50_000_000_000i64 + 5_000_000;
        assert!(!clocks.timesync(1, 1, tc1, ts1 + 1, sent + 10_000_000));
        assert!(clocks.timesync(1, 1, tc1, ts1, sent + 10_000_000));
        let (t, source) = clocks.to_utc_ns(1, 1, 50_000_000_000).expect("mapped");
        assert_eq!(source, ClockSource::Timesync);
        assert_eq!(t, T0_NS);
    }

    #[test]
    fn every_component_answering_a_broadcast_request_is_mapped() {
        let mut clocks = ClockMap::new(TimeConfig::default());
        let ts1 = clocks.timesync_request(T0_NS);
        // Two autopilots on their own boot clocks (booted 50 s and 900 s before T0), both
        // answering 2 ms into a 4 ms round trip.
        for (system, booted_s) in [(1u8, 50i64), (2, 900)] {
            let tc1 = booted_s * 1_000_000_000 + 2_000_000;
            assert!(clocks.timesync(system, 1, tc1, ts1, T0_NS + 4_000_000));
        }
        for (system, booted_s) in [(1u8, 50i128), (2, 900)] {
            let (t, source) = clocks
                .to_utc_ns(system, 1, booted_s * 1_000_000_000)
                .expect("mapped");
            assert_eq!(
                (t, source),
                (T0_NS, ClockSource::Timesync),
                "system {system}"
            );
        }
        // An answer after the round-trip limit is not used.
        assert!(!clocks.timesync(3, 1, 1, ts1, T0_NS + 300_000_000));
    }

    #[test]
    fn a_reboot_forgets_the_old_offset() {
        let mut clocks = ClockMap::new(TimeConfig::default());
        clocks.system_time(1, 1, T0_NS / 1000, 100_000);
        clocks.observe(1, 1, 100_000, T0_NS);
        assert!(clocks.observe(1, 1, 2_000, T0_NS + 5_000_000_000));
        assert_eq!(
            clocks.to_utc_ns(1, 1, 2_000 * 1_000_000).map(|(_, s)| s),
            Ok(ClockSource::ReceiptBound)
        );
    }
}
