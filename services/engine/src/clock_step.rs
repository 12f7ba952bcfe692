//! A step of a vehicle's own clock, seen against its GNSS.
//!
//! A flight computer whose clock steps (an NTP correction, a reboot that restores a stale
//! time) stamps its attitude, gimbal angles and tracked pixels seconds away from the
//! GNSS fixes, which keep GNSS time. Every frame after the step then pairs a line of
//! sight with the wrong vehicle and target positions, and the gate rejects it as an
//! outlier or its target as suspect: the estimate is kept, but the reason given would
//! blame the target. This watch names the cause: at every GNSS fix of the vehicle it
//! takes how far the newest attitude stamp runs ahead of the fix, and reports a change of
//! that lead by more than [`STEP_S`] that holds for [`HOLD_FIXES`] fixes in a row.
//!
//! Only fixes that arrive while the attitude flows (its newest sample received at most
//! [`FRESH_S`] before the fix) are compared: a GNSS outage (no fixes) is not a step, nor
//! an attitude stream that stalls while GNSS goes on, nor a lead that jitters with how
//! the streams are batched (a few hundred ms). The comparison is of stamps as they
//! arrive, so it sees a clock that steps on board (samples sent at once, stamped
//! seconds off); a producer that also holds each sample back until its wrong stamp is
//! due (a replay of a restamped log) delivers stamps that agree again, and is not seen.
//!
//! # Examples
//!
//! ```
//! use boresight_engine::clock_step::ClockStepWatch;
//!
//! let mut watch = ClockStepWatch::default();
//! let s = 1_000_000_000u64;
//! let mut steps = Vec::new();
//! for k in 0..200u64 {
//!     let gnss_ns = k * s / 5; // 5 Hz fixes, received as they are stamped
//!     // From fix 100 on, the attitude stamps run 2 s ahead.
//!     let attitude_ns = gnss_ns + if k >= 100 { 2 * s } else { 0 };
//!     watch.attitude(attitude_ns, gnss_ns);
//!     steps.extend(watch.gnss(gnss_ns, gnss_ns));
//! }
//! assert_eq!(steps.len(), 1);
//! assert!((steps[0].step_s - 2.0).abs() < 1e-9);
//! ```

/// The smallest change of the attitude's lead over GNSS reported as a step, s.
pub const STEP_S: f64 = 1.0;

/// How many fixes in a row the new lead must hold.
pub const HOLD_FIXES: usize = 5;

/// How long before a fix the newest attitude sample may have arrived for the fix to be
/// compared, s.
pub const FRESH_S: f64 = 0.5;

/// How many fixes make the settled lead (its median).
const BASELINE_FIXES: usize = 15;

/// A step found: the own streams' stamps moved by `step_s` against GNSS time.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ClockStep {
    /// How far the own streams' stamps moved, s (positive: ahead of GNSS).
    pub step_s: f64,
    /// The GNSS stamp of the first fix that saw it, ns.
    pub at_gnss_ns: u64,
}

/// Watches the lead of a vehicle's attitude stamps over its GNSS stamps.
#[derive(Clone, Debug, Default)]
pub struct ClockStepWatch {
    /// The newest attitude stamp, and when it arrived (the receiver's clock, ns).
    newest_attitude_ns: Option<(u64, u64)>,
    /// The settled lead's recent values, s.
    baseline: Vec<f64>,
    /// Leads that left the baseline, with the stamp of the first, while they hold.
    departed: Vec<f64>,
    departed_at_ns: u64,
}

impl ClockStepWatch {
    /// An attitude sample of the vehicle, by its stamp, received at `arrived_ns` (any
    /// monotonic clock of the receiver, the same for both streams).
    pub fn attitude(&mut self, stamp_ns: u64, arrived_ns: u64) {
        self.newest_attitude_ns = Some((stamp_ns, arrived_ns));
    }

    /// A GNSS fix of the vehicle, by its stamp, received at `arrived_ns`: the step, if
    /// this fix confirms one.
    pub fn gnss(&mut self, stamp_ns: u64, arrived_ns: u64) -> Option<ClockStep> {
        let (attitude_ns, attitude_arrived_ns) = self.newest_attitude_ns?;
        if arrived_ns.saturating_sub(attitude_arrived_ns) as f64 * 1e-9 > FRESH_S {
            return None;
        }
        let lead_s = (attitude_ns as i128 - stamp_ns as i128) as f64 * 1e-9;
        if self.baseline.len() < BASELINE_FIXES {
            self.baseline.push(lead_s);
            return None;
        }
        let settled = median(&self.baseline);
        if (lead_s - settled).abs() <= STEP_S {
            self.departed.clear();
            // The oldest value goes: the baseline follows slow drift.
            self.baseline.remove(0);
            self.baseline.push(lead_s);
            return None;
        }
        if self.departed.is_empty() {
            self.departed_at_ns = stamp_ns;
        }
        self.departed.push(lead_s);
        if self.departed.len() < HOLD_FIXES {
            return None;
        }
        let new_lead = median(&self.departed);
        let step = ClockStep {
            step_s: new_lead - settled,
            at_gnss_ns: self.departed_at_ns,
        };
        // The new lead is the baseline from now on: one report per step.
        self.baseline = std::mem::take(&mut self.departed);
        Some(step)
    }
}

fn median(values: &[f64]) -> f64 {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: u64 = 1_000_000_000;

    /// Feeds 100 Hz attitude and 5 Hz GNSS for `seconds`, the attitude stamped with
    /// `offset_s(t)` added and batched as a receiver sees it (each fix after the attitude
    /// up to `batch_s` ahead of it), and returns every step reported.
    fn run(seconds: u64, batch_s: f64, offset_s: impl Fn(f64) -> f64) -> Vec<ClockStep> {
        let mut watch = ClockStepWatch::default();
        let mut steps = Vec::new();
        let t0 = 1_780_000_000 * S;
        let batch_ns = (batch_s * 1e9) as u64;
        for k in 0..seconds * 5 {
            let fix_ns = t0 + k * S / 5;
            // The attitude up to the batch's end, then the fix.
            let until_ns = fix_ns + batch_ns * (k % 3) / 2;
            // Received when taken (on board, a sample is sent at once).
            let mut a_ns = t0.max(until_ns.saturating_sub(S / 5));
            while a_ns <= until_ns {
                let t = (a_ns - t0) as f64 * 1e-9;
                watch.attitude(a_ns.saturating_add_signed((offset_s(t) * 1e9) as i64), a_ns);
                a_ns += S / 100;
            }
            steps.extend(watch.gnss(fix_ns, until_ns));
        }
        steps
    }

    #[test]
    fn steps_of_two_seconds_either_way_are_reported_once_with_their_size() {
        for step in [2.0, -2.0] {
            let got = run(120, 0.3, |t| if t >= 60.0 { step } else { 0.0 });
            assert_eq!(got.len(), 1, "{step}: {got:?}");
            // Within the batching jitter (0.3 s) of the true step.
            assert!((got[0].step_s - step).abs() < 0.3, "{got:?}");
            let at_s = (got[0].at_gnss_ns - 1_780_000_000 * S) as f64 * 1e-9;
            // The first fix after the step, or one a batch (0.3 s) before it whose
            // attitude already had it.
            assert!((59.7..61.0).contains(&at_s), "{at_s}");
        }
    }

    #[test]
    fn batching_jitter_and_slow_drift_are_not_steps() {
        // Leads scattered over 0.3 s, and a clock drifting 0.5 s over 10 minutes.
        assert!(run(600, 0.3, |t| 0.5 * t / 600.0).is_empty());
    }

    #[test]
    fn a_gnss_outage_is_not_a_step() {
        let mut watch = ClockStepWatch::default();
        let mut steps = Vec::new();
        for k in 0..3000u64 {
            let t_ns = k * S / 100;
            watch.attitude(t_ns, t_ns);
            // Fixes at 5 Hz, none between 10 s and 70 s.
            if k % 20 == 0 && !(1000..7000).contains(&k) {
                steps.extend(watch.gnss(t_ns, t_ns));
            }
        }
        assert!(steps.is_empty(), "{steps:?}");
    }

    #[test]
    fn an_attitude_stall_while_gnss_goes_on_is_not_a_step() {
        let mut watch = ClockStepWatch::default();
        let mut steps = Vec::new();
        for k in 0..6000u64 {
            let t_ns = k * S / 100;
            // No attitude between 20 s and 25 s: its newest stamp falls 5 s behind.
            if !(2000..2500).contains(&k) {
                watch.attitude(t_ns, t_ns);
            }
            if k % 20 == 0 {
                steps.extend(watch.gnss(t_ns, t_ns));
            }
        }
        assert!(steps.is_empty(), "{steps:?}");
    }

    #[test]
    fn a_short_excursion_is_not_a_step() {
        // Four fixes (fewer than HOLD_FIXES) see the attitude 3 s ahead, then it is back.
        let got = run(
            60,
            0.0,
            |t| if (30.0..30.7).contains(&t) { 3.0 } else { 0.0 },
        );
        assert!(got.is_empty(), "{got:?}");
    }
}
