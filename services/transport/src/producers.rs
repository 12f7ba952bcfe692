//! Who produces a vehicle's own streams, and what was lost on the way: read from each
//! sample's publisher id and its [`SentBefore`](boresight_schemas::shm::SentBefore) count.
//!
//! - **Lost samples.** Each publisher port counts what it sent; a count that jumps from
//!   one of its samples to the next says how many this subscriber never saw (iceoryx2's
//!   safe overflow drops the oldest samples of a subscriber that falls behind, silently).
//! - **Several producers.** One stream of one vehicle should have one producer. A
//!   producer that restarts comes back as a new publisher and the old one never speaks
//!   again; two live producers alternate. So a stream has several producers when a
//!   publisher speaks again after another spoke, within [`ALTERNATION_WINDOW`].
//!
//! Generic over the publisher id so that the logic is tested without shared memory.
//!
//! # Examples
//!
//! ```
//! use std::time::{Duration, Instant};
//! use boresight_transport::producers::{Alternation, Gaps};
//!
//! let t0 = Instant::now();
//! let mut gaps = Gaps::<u32>::default();
//! gaps.saw(7, 0, 1); // publisher 7's first sample
//! gaps.saw(7, 5, 1); // its sixth: four were lost
//! assert_eq!(gaps.take_lost(), 4);
//!
//! let mut who = Alternation::<u32>::default();
//! assert!(!who.saw(1, t0));
//! assert!(!who.saw(2, t0 + Duration::from_millis(10))); // a restart looks like this...
//! assert!(who.saw(1, t0 + Duration::from_millis(20))); // ...but 1 speaks again: two producers
//! ```

use std::time::{Duration, Instant};

/// A publisher that speaks again within this long after another one spoke makes the
/// stream one of several producers. Longer than any gap of a live producer (the slowest
/// stream, camera intrinsics, is re-sent at least every second by the producers here),
/// short enough that a producer gone for good stops counting soon.
pub const ALTERNATION_WINDOW: Duration = Duration::from_secs(5);

/// Publishers remembered per stream: more than a real vehicle ever has; a flood of new
/// publishers forgets the oldest.
const REMEMBERED: usize = 8;

/// Each publisher's next expected count, and the samples lost in gaps.
#[derive(Debug)]
pub struct Gaps<P> {
    next: Vec<(P, u64)>,
    lost: u64,
}

impl<P> Default for Gaps<P> {
    fn default() -> Self {
        Self {
            next: Vec::new(),
            lost: 0,
        }
    }
}

impl<P: Copy + Eq> Gaps<P> {
    /// A sample (or slice of `len` samples) from `publisher`, which had sent `before`
    /// samples before it.
    pub fn saw(&mut self, publisher: P, before: u64, len: u64) {
        let after = before.saturating_add(len);
        if let Some(k) = self.next.iter().position(|(p, _)| *p == publisher) {
            let expected = self.next[k].1;
            // A count below the expected one is not a loss (it cannot happen with one
            // publisher port; a reused id starts afresh).
            self.lost = self.lost.saturating_add(before.saturating_sub(expected));
            self.next[k].1 = after;
            // Most recent first: the one that speaks is found at once.
            self.next[..=k].rotate_right(1);
        } else {
            // What a publisher sent before we first saw it was never ours to lose.
            if self.next.len() == REMEMBERED {
                self.next.pop();
            }
            self.next.insert(0, (publisher, after));
        }
    }

    /// The samples lost since the last call.
    pub fn take_lost(&mut self) -> u64 {
        std::mem::take(&mut self.lost)
    }
}

/// The last publisher of one stream, and when each publisher last spoke.
#[derive(Debug)]
pub struct Alternation<P> {
    last: Option<P>,
    seen: Vec<(P, Instant)>,
}

impl<P> Default for Alternation<P> {
    fn default() -> Self {
        Self {
            last: None,
            seen: Vec::new(),
        }
    }
}

impl<P: Copy + Eq> Alternation<P> {
    /// A sample from `publisher` at `now`; true when it shows several producers (this
    /// publisher spoke before, another spoke since, all within [`ALTERNATION_WINDOW`]).
    pub fn saw(&mut self, publisher: P, now: Instant) -> bool {
        let previous = self.last.replace(publisher);
        let k = self.seen.iter().position(|(p, _)| *p == publisher);
        let alternated = previous.is_some_and(|p| p != publisher)
            && k.is_some_and(|k| {
                now.saturating_duration_since(self.seen[k].1) <= ALTERNATION_WINDOW
            });
        match k {
            Some(k) => self.seen[k].1 = now,
            None => {
                if self.seen.len() == REMEMBERED {
                    // Forget the one silent longest.
                    if let Some(oldest) = (0..self.seen.len()).min_by_key(|&i| self.seen[i].1) {
                        self.seen.swap_remove(oldest);
                    }
                }
                self.seen.push((publisher, now));
            }
        }
        alternated
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_publisher_sending_every_sample_loses_none() {
        let mut g = Gaps::<u8>::default();
        for k in 0..100 {
            g.saw(1, k, 1);
        }
        assert_eq!(g.take_lost(), 0);
    }

    #[test]
    fn gaps_add_up_per_publisher_and_slices_count_elements() {
        let mut g = Gaps::<u8>::default();
        g.saw(1, 10, 3); // joined late: 10 before us are not lost
        g.saw(2, 0, 5);
        g.saw(1, 13, 2); // no gap
        g.saw(2, 9, 1); // 5..9 lost: 4
        g.saw(1, 20, 1); // 15..20 lost: 5
        assert_eq!(g.take_lost(), 9);
        assert_eq!(g.take_lost(), 0, "taken");
    }

    #[test]
    fn a_flood_of_publishers_is_bounded_and_forgets_the_oldest() {
        let mut g = Gaps::<u32>::default();
        for p in 0..1_000 {
            g.saw(p, 0, 1);
        }
        assert_eq!(g.next.len(), REMEMBERED);
        // Publisher 0 was forgotten: seen again, it is new, not a gap.
        g.saw(0, 50, 1);
        assert_eq!(g.take_lost(), 0);
    }

    #[test]
    fn a_restart_is_not_several_producers_but_interleaving_is() {
        let t0 = Instant::now();
        let ms = |n| t0 + Duration::from_millis(n);
        let mut a = Alternation::<u8>::default();
        for k in 0..10 {
            assert!(!a.saw(1, ms(k)));
        }
        // Producer 1 crashes, 2 takes over: never flagged.
        for k in 10..100 {
            assert!(!a.saw(2, ms(k)));
        }
        // A third starts beside 2: flagged from the moment one of them speaks again.
        assert!(!a.saw(3, ms(100)));
        assert!(a.saw(2, ms(101)));
        assert!(a.saw(3, ms(102)));
    }

    #[test]
    fn a_publisher_back_after_the_window_is_not_an_alternation() {
        let t0 = Instant::now();
        let mut a = Alternation::<u8>::default();
        a.saw(1, t0);
        a.saw(2, t0 + Duration::from_secs(1));
        assert!(!a.saw(1, t0 + ALTERNATION_WINDOW + Duration::from_secs(1)));
    }
}
