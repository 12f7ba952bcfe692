//! Several inputs as one stream in GNSS-time order: a k-way merge of the inputs, each
//! first put in stamp order within a bounded reorder window ([`Reorder`]), so that memory
//! holds at most a window's worth of messages per input however long the files are.
//!
//! A message later than its input's window (stamped before what that input has already
//! handed on) is passed on at once rather than held or dropped, and counted
//! ([`Merge::late`]): the engine sorts each stream, and a calibration that must see a
//! vehicle's whole streams reads them again in full.
//!
//! # Examples
//!
//! ```
//! use boresight_inputs::merge::{Merge, DEFAULT_WINDOW_NS};
//! use boresight_inputs::source::Record;
//! use boresight_schemas::{Attitude, Message, VehicleId};
//!
//! let at = |s: u64| Record::Message(Message::Attitude(Attitude {
//!     vehicle: VehicleId::new("uav-1").unwrap(),
//!     stamp_ns: s,
//!     yaw_rad: 0.0,
//!     pitch_rad: 0.0,
//!     roll_rad: 0.0,
//! }));
//! let a = vec![at(1), at(4)].into_iter();
//! let b = vec![at(3), at(2)].into_iter(); // out of order within the window
//! let stamps: Vec<u64> = Merge::new(vec![a, b], DEFAULT_WINDOW_NS)
//!     .filter_map(|(_, r)| match r { Record::Message(m) => Some(m.stamp_ns()), _ => None })
//!     .collect();
//! assert_eq!(stamps, [1, 2, 3, 4]);
//! ```

use std::cmp::Reverse;
use std::collections::{BinaryHeap, VecDeque};

use crate::source::Record;

/// Default reorder window: 2 s of stamps (a recorder's batching and a tracker's latency
/// stay well inside it).
pub const DEFAULT_WINDOW_NS: u64 = 2_000_000_000;

/// Most messages one input holds back, whatever their stamps: past this the oldest is
/// handed on (bounded memory for an input whose stamps jump far ahead).
pub const MAX_HELD: usize = 1 << 20;

/// A held message: ordered by stamp, then by arrival (file order among equal stamps).
struct Held {
    stamp_ns: u64,
    seq: u64,
    record: Record,
}

impl PartialEq for Held {
    fn eq(&self, other: &Self) -> bool {
        (self.stamp_ns, self.seq) == (other.stamp_ns, other.seq)
    }
}
impl Eq for Held {}
impl PartialOrd for Held {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Held {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        (self.stamp_ns, self.seq).cmp(&(other.stamp_ns, other.seq))
    }
}

/// One input's records in stamp order within `window_ns`; bad records pass at once.
///
/// What it holds is a run in arrival order (`in_order`: each stamp at or after the one
/// before, as a logger writes, so O(1) in and out) and a heap of the strays that arrived
/// older than that run's newest: an input in stamp order never touches the heap, whose
/// cost per message grows with the window's contents.
pub struct Reorder<I> {
    inner: I,
    window_ns: u64,
    in_order: VecDeque<Held>,
    strays: BinaryHeap<Reverse<Held>>,
    newest_ns: u64,
    released_ns: u64,
    seq: u64,
    done: bool,
    late: u64,
}

impl<I: Iterator<Item = Record>> Reorder<I> {
    /// Wraps `inner`.
    pub fn new(inner: I, window_ns: u64) -> Self {
        Self {
            inner,
            window_ns,
            in_order: VecDeque::new(),
            strays: BinaryHeap::new(),
            newest_ns: 0,
            released_ns: 0,
            seq: 0,
            done: false,
            late: 0,
        }
    }

    /// Messages that came later than the window and were passed on out of order.
    pub fn late(&self) -> u64 {
        self.late
    }

    /// The oldest held message's stamp.
    fn oldest_ns(&self) -> Option<u64> {
        match (self.in_order.front(), self.strays.peek()) {
            (Some(a), Some(Reverse(b))) => Some(a.stamp_ns.min(b.stamp_ns)),
            (a, b) => a.map(|h| h.stamp_ns).or(b.map(|Reverse(h)| h.stamp_ns)),
        }
    }

    fn held(&self) -> usize {
        self.in_order.len() + self.strays.len()
    }

    fn hold(&mut self, held: Held) {
        match self.in_order.back() {
            Some(last) if held.stamp_ns < last.stamp_ns => self.strays.push(Reverse(held)),
            _ => self.in_order.push_back(held),
        }
    }

    /// Hands on the oldest held message (ties: the first to arrive).
    fn release(&mut self) -> Option<Record> {
        let stray_first = match (self.in_order.front(), self.strays.peek()) {
            (Some(a), Some(Reverse(b))) => b < a,
            (None, _) => true,
            (Some(_), None) => false,
        };
        let held = if stray_first {
            self.strays.pop()?.0
        } else {
            self.in_order.pop_front()?
        };
        self.released_ns = self.released_ns.max(held.stamp_ns);
        Some(held.record)
    }
}

impl<I: Iterator<Item = Record>> Iterator for Reorder<I> {
    type Item = Record;

    fn next(&mut self) -> Option<Record> {
        if self.window_ns == 0 {
            // Nothing is held: every message is handed on as it comes, a late one counted.
            let record = self.inner.next()?;
            if let Some(stamp_ns) = record.stamp_ns() {
                if stamp_ns < self.released_ns {
                    self.late += 1;
                } else {
                    self.released_ns = stamp_ns;
                }
            }
            return Some(record);
        }
        loop {
            if let Some(oldest_ns) = self.oldest_ns()
                && (self.done
                    || self.newest_ns - oldest_ns >= self.window_ns
                    || self.held() >= MAX_HELD)
            {
                return self.release();
            }
            if self.done {
                return None;
            }
            match self.inner.next() {
                None => self.done = true,
                Some(record) => {
                    let Some(stamp_ns) = record.stamp_ns() else {
                        return Some(record);
                    };
                    if stamp_ns < self.released_ns {
                        self.late += 1;
                        return Some(record);
                    }
                    self.newest_ns = self.newest_ns.max(stamp_ns);
                    self.seq += 1;
                    let seq = self.seq;
                    self.hold(Held {
                        stamp_ns,
                        seq,
                        record,
                    });
                }
            }
        }
    }
}

/// The k-way merge: every input's records, tagged with the input's index, messages in
/// stamp order across inputs (ties: the lower index first). Bad records are handed on as
/// soon as they are found.
pub struct Merge<I> {
    inputs: Vec<Reorder<I>>,
    heads: Vec<Option<Record>>,
    /// (stamp, input) of each input's head message.
    order: BinaryHeap<Reverse<(u64, usize)>>,
    pending: VecDeque<(usize, Record)>,
    primed: bool,
}

impl<I: Iterator<Item = Record>> Merge<I> {
    /// Merges `inputs`, each reordered within `window_ns`.
    pub fn new(inputs: Vec<I>, window_ns: u64) -> Self {
        Self::with_windows(inputs.into_iter().map(|i| (i, window_ns)).collect())
    }

    /// Merges `inputs`, each reordered within its own window (0: an input known to be in
    /// stamp order, handed on as it comes).
    pub fn with_windows(inputs: Vec<(I, u64)>) -> Self {
        let inputs: Vec<Reorder<I>> = inputs
            .into_iter()
            .map(|(i, window_ns)| Reorder::new(i, window_ns))
            .collect();
        let heads = (0..inputs.len()).map(|_| None).collect();
        Self {
            inputs,
            heads,
            order: BinaryHeap::new(),
            pending: VecDeque::new(),
            primed: false,
        }
    }

    /// Messages, over every input, that came later than their input's window.
    pub fn late(&self) -> u64 {
        self.inputs.iter().map(Reorder::late).sum()
    }

    /// Pulls input `i`'s next message into its head; bad records on the way wait in
    /// `pending`.
    fn advance(&mut self, i: usize) {
        for record in self.inputs[i].by_ref() {
            match record.stamp_ns() {
                Some(stamp_ns) => {
                    self.order.push(Reverse((stamp_ns, i)));
                    self.heads[i] = Some(record);
                    return;
                }
                None => self.pending.push_back((i, record)),
            }
        }
    }
}

impl<I: Iterator<Item = Record>> Iterator for Merge<I> {
    type Item = (usize, Record);

    fn next(&mut self) -> Option<(usize, Record)> {
        if !self.primed {
            self.primed = true;
            for i in 0..self.inputs.len() {
                self.advance(i);
            }
        }
        if let Some(bad) = self.pending.pop_front() {
            return Some(bad);
        }
        let Reverse((_, i)) = self.order.pop()?;
        let record = self.heads[i].take()?;
        self.advance(i);
        Some((i, record))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::source::Bad;
    use boresight_schemas::{Attitude, Message, VehicleId};

    fn at(vehicle: &str, stamp_ns: u64) -> Record {
        Record::Message(Message::Attitude(Attitude {
            vehicle: VehicleId::new(vehicle).unwrap(),
            stamp_ns,
            yaw_rad: 0.0,
            pitch_rad: 0.0,
            roll_rad: 0.0,
        }))
    }

    fn bad(offset: u64) -> Record {
        Record::Bad(Bad {
            offset,
            line: None,
            reason: "test",
            detail: String::new(),
        })
    }

    fn stamps(records: impl Iterator<Item = (usize, Record)>) -> Vec<(usize, u64)> {
        records
            .filter_map(|(i, r)| match r {
                Record::Message(m) => Some((i, m.stamp_ns())),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn sorted_inputs_interleave_by_stamp_ties_by_input() {
        let a = vec![at("a", 1), at("a", 3), at("a", 5)];
        let b = vec![at("b", 2), at("b", 3), at("b", 6)];
        let got = stamps(Merge::new(vec![a.into_iter(), b.into_iter()], 10));
        assert_eq!(got, [(0, 1), (1, 2), (0, 3), (1, 3), (0, 5), (1, 6)]);
    }

    #[test]
    fn disorder_within_the_window_is_sorted_and_beyond_it_is_passed_on_and_counted() {
        let s = 1_000_000_000;
        // 5 s then 4 s: within a 2 s window. 1 s arrives after 6 s was seen and 4 s
        // handed on: later than the window.
        let a = vec![
            at("a", 5 * s),
            at("a", 4 * s),
            at("a", 8 * s),
            at("a", s),
            at("a", 9 * s),
        ];
        let mut merge = Merge::new(vec![a.into_iter()], 2 * s);
        let got: Vec<u64> = stamps(&mut merge).into_iter().map(|(_, t)| t / s).collect();
        assert_eq!(got, [4, 5, 1, 8, 9]);
        assert_eq!(merge.late(), 1);
    }

    #[test]
    fn an_input_with_no_window_is_merged_as_it_comes_and_its_disorder_counted() {
        // b is said to be in order (window 0) and is, but for 3 after 4: handed on as it
        // came, counted late; a, with its window, is still sorted.
        let a = vec![at("a", 3), at("a", 1), at("a", 6)];
        let b = vec![at("b", 2), at("b", 4), at("b", 3), at("b", 5)];
        let mut merge = Merge::with_windows(vec![(a.into_iter(), 10), (b.into_iter(), 0)]);
        let got = stamps(&mut merge);
        assert_eq!(
            got,
            [(0, 1), (1, 2), (0, 3), (1, 4), (1, 3), (1, 5), (0, 6)]
        );
        assert_eq!(merge.late(), 1);
        // In order, window 0 gives what a window gives.
        let sorted = || vec![at("a", 1), at("a", 1), at("a", 5)].into_iter();
        let other = || vec![at("b", 1), at("b", 2)].into_iter();
        assert_eq!(
            stamps(Merge::with_windows(vec![(sorted(), 0), (other(), 0)])),
            stamps(Merge::new(vec![sorted(), other()], 10))
        );
    }

    #[test]
    fn bad_records_come_out_as_found_and_empty_inputs_are_fine() {
        let a = vec![bad(0), at("a", 2), bad(7), at("a", 4)];
        let b: Vec<Record> = Vec::new();
        let c = vec![at("c", 3)];
        let all: Vec<(usize, Record)> =
            Merge::new(vec![a.into_iter(), b.into_iter(), c.into_iter()], 10).collect();
        assert_eq!(all.len(), 5);
        assert!(matches!(all[0], (0, Record::Bad(_))));
        assert_eq!(stamps(all.into_iter()), [(0, 2), (2, 3), (0, 4)]);
    }

    #[test]
    fn disorder_within_the_window_comes_out_as_a_stable_sort_would() {
        // A deterministic mix of runs in order, repeats and strays, all within the
        // window: the output is the input sorted by stamp, file order among equals.
        let mut x = 7u64;
        let mut stamp = 1_000u64;
        let mut input = Vec::new();
        for k in 0..5_000u64 {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            stamp += (x >> 60) * 10;
            // One in four arrives up to 150 units older than the newest so far.
            let s = if (x >> 40).is_multiple_of(4) {
                stamp.saturating_sub((x >> 20) % 150)
            } else {
                stamp
            };
            input.push((s, k));
        }
        let records = input.iter().map(|&(s, k)| at(&format!("a{}", k % 3), s));
        let mut merge = Merge::new(vec![records], 1_000);
        let got: Vec<u64> = stamps(&mut merge).into_iter().map(|(_, t)| t).collect();
        let mut sorted = input.clone();
        sorted.sort_by_key(|&(s, _)| s);
        assert_eq!(got, sorted.iter().map(|&(s, _)| s).collect::<Vec<_>>());
        assert_eq!(merge.late(), 0);
        // File order among equal stamps: the vehicles (k % 3) come out as sorted.
        let vehicles: Vec<String> = Merge::new(
            vec![input.iter().map(|&(s, k)| at(&format!("a{}", k % 3), s))],
            1_000,
        )
        .filter_map(|(_, r)| match r {
            Record::Message(m) => Some(m.vehicle().to_string()),
            _ => None,
        })
        .collect();
        let expected: Vec<String> = sorted.iter().map(|&(_, k)| format!("a{}", k % 3)).collect();
        assert_eq!(vehicles, expected);
    }

    #[test]
    fn a_long_input_is_held_to_its_window_not_read_whole() {
        // A counting source: the merge must not pull the whole of a sorted input before
        // handing on its first message.
        let pulled = std::cell::Cell::new(0u64);
        let a = (0..1_000_000u64).map(|k| {
            pulled.set(pulled.get() + 1);
            at("a", k * 1_000_000)
        });
        let mut merge = Merge::new(vec![a], DEFAULT_WINDOW_NS);
        let first = merge.next();
        assert!(first.is_some());
        // 2 s at 1 kHz, plus the one that shows the window has passed.
        assert!(pulled.get() <= 2_002, "pulled {}", pulled.get());
    }
}
