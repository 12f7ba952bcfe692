//! The fast path of a log line: a scanner for the shape every writer here produces
//! (`"type"` first, the variant's known keys once each, plain numbers, identifiers without
//! escapes), which reads a line in one pass over its bytes with no allocation for a vehicle
//! id seen before ([`Ids`]).
//!
//! It decides nothing on its own: a line it does not recognise in every detail (another
//! key order, an escape, a number it cannot read exactly as `serde_json` does, an error of
//! any kind) gives `None` and goes the general `serde_json` way, which then accepts it or
//! says what is wrong. A line it does read gives the very message `serde_json` would,
//! bit for bit: numbers are turned into `f64` with `serde_json`'s own (not correctly
//! rounded, "best effort") arithmetic, the significand as an integer scaled once by a
//! power of ten, so that a calibration from the same log stays byte-identical. The tests
//! check that against `serde_json` on generated lines.

use std::collections::HashMap;
use std::sync::LazyLock;

use crate::{Attitude, Camera, Geo, Gimbal, Message, Mount, Track, VehicleId};

/// Vehicle ids already seen, so that a repeated id is a reference count, not an
/// allocation and a validation. Bounded: cleared when it reaches [`Ids::MAX`] entries (a
/// log that names more vehicles than that is read correctly, only slower).
pub(crate) struct Ids {
    known: HashMap<Box<[u8]>, VehicleId, foldhash::fast::FixedState>,
    /// Whether to keep ids at all (not for one line parsed alone).
    keep: bool,
}

impl Ids {
    /// Most ids kept.
    const MAX: usize = 4096;

    /// Ids kept across the lines of one log.
    pub(crate) fn kept() -> Self {
        Self {
            known: HashMap::default(),
            keep: true,
        }
    }

    /// No ids kept: for a line parsed alone.
    pub(crate) fn none() -> Self {
        Self {
            known: HashMap::default(),
            keep: false,
        }
    }

    /// The id for `text`, or `None` when it is not a valid id (the general path says why).
    fn get(&mut self, text: &[u8]) -> Option<VehicleId> {
        if let Some(id) = self.known.get(text) {
            return Some(id.clone());
        }
        let id = VehicleId::new(std::str::from_utf8(text).ok()?).ok()?;
        if !self.keep {
            return Some(id);
        }
        if self.known.len() >= Self::MAX {
            self.known.clear();
        }
        self.known.insert(text.into(), id.clone());
        Some(id)
    }
}

/// `10^k` for k in 0..=308 as `f64` literals are (correctly rounded), the table
/// `serde_json` scales by.
static POW10: LazyLock<[f64; 309]> = LazyLock::new(|| {
    let mut table = [0.0; 309];
    for (k, slot) in table.iter_mut().enumerate() {
        *slot = format!("1e{k}").parse().expect("a power of ten parses");
    }
    table
});

/// Reads `line` as one message when it has the canonical shape; `None` otherwise. A line
/// it reads is ASCII (so valid UTF-8): every byte it accepts is.
pub(crate) fn scan_line(line: &[u8], ids: &mut Ids) -> Option<Message> {
    let mut s = Scanner { bytes: line, at: 0 };
    s.expect(b'{')?;
    if s.string()? != b"type" {
        return None;
    }
    s.expect(b':')?;
    let kind = s.string()?;
    let message = match kind {
        b"camera" => Message::Camera(s.camera(ids)?),
        b"mount" => Message::Mount(s.mount(ids)?),
        b"attitude" => {
            let (vehicle, stamp_ns, [yaw_rad, pitch_rad, roll_rad]) = s.angles(ids)?;
            Message::Attitude(Attitude {
                vehicle,
                stamp_ns,
                yaw_rad,
                pitch_rad,
                roll_rad,
            })
        }
        b"gimbal" => {
            let (vehicle, stamp_ns, [yaw_rad, pitch_rad, roll_rad]) = s.angles(ids)?;
            Message::Gimbal(Gimbal {
                vehicle,
                stamp_ns,
                yaw_rad,
                pitch_rad,
                roll_rad,
            })
        }
        b"geo" => Message::Geo(s.geo(ids)?),
        b"track" => Message::Track(s.track(ids)?),
        _ => return None,
    };
    s.whitespace();
    (s.at == s.bytes.len()).then_some(message)
}

/// Sets a field that must not have been set before (a repeated key is the general path's
/// error to report).
fn once<T>(slot: &mut Option<T>, value: T) -> Option<()> {
    if slot.is_some() {
        return None;
    }
    *slot = Some(value);
    Some(())
}

struct Scanner<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Scanner<'a> {
    fn peek(&self) -> Option<u8> {
        self.bytes.get(self.at).copied()
    }

    /// JSON's whitespace, the same four bytes `serde_json` skips.
    fn whitespace(&mut self) {
        while let Some(b' ' | b'\t' | b'\n' | b'\r') = self.peek() {
            self.at += 1;
        }
    }

    /// `byte` after optional whitespace.
    fn expect(&mut self, byte: u8) -> Option<()> {
        self.whitespace();
        (self.peek()? == byte).then(|| self.at += 1)
    }

    /// After a value: `Some(true)` for `,` (another key follows), `Some(false)` for `}`.
    fn more(&mut self) -> Option<bool> {
        self.whitespace();
        let more = match self.peek()? {
            b',' => true,
            b'}' => false,
            _ => return None,
        };
        self.at += 1;
        Some(more)
    }

    /// A string without escapes or control characters, ASCII only (every key and id of
    /// a valid line is).
    fn string(&mut self) -> Option<&'a [u8]> {
        self.expect(b'"')?;
        let start = self.at;
        while let Some(plain) = crate::ascii::plain_string_bytes(self.bytes.get(self.at..)) {
            self.at += plain;
            if plain < 8 {
                break;
            }
        }
        loop {
            match self.peek()? {
                b'"' => break,
                b'\\' => return None,
                b' '..=b'~' => self.at += 1,
                _ => return None,
            }
        }
        let text = &self.bytes[start..self.at];
        self.at += 1;
        Some(text)
    }

    /// A key and its colon.
    fn key(&mut self) -> Option<&'a [u8]> {
        let key = self.string()?;
        self.expect(b':')?;
        Some(key)
    }

    fn id(&mut self, ids: &mut Ids) -> Option<VehicleId> {
        ids.get(self.string()?)
    }

    /// Decimal digits into a `u64`; `None` when there are none or they overflow.
    /// Returns the value and how many digits there were.
    fn digits(&mut self, mut value: u64) -> Option<(u64, usize)> {
        let start = self.at;
        // Eight at a time first: a value overflows in eight-digit steps exactly when it
        // does digit by digit (each step's value is one of the digit steps' values).
        while let Some(eight) = crate::ascii::eight_digits(self.bytes.get(self.at..)) {
            value = value.checked_mul(100_000_000)?.checked_add(eight)?;
            self.at += 8;
        }
        while let Some(c @ b'0'..=b'9') = self.peek() {
            value = value.checked_mul(10)?.checked_add(u64::from(c - b'0'))?;
            self.at += 1;
        }
        let count = self.at - start;
        (count > 0).then_some((value, count))
    }

    /// The integer part of a JSON number: `0` or a digit string without a leading zero.
    fn integer_part(&mut self) -> Option<u64> {
        let leading_zero = self.peek()? == b'0';
        let (value, count) = self.digits(0)?;
        (!leading_zero || count == 1).then_some(value)
    }

    /// An unsigned integer (`stamp_ns`, a resolution): plain digits only.
    fn unsigned(&mut self) -> Option<u64> {
        self.whitespace();
        let value = self.integer_part()?;
        match self.peek()? {
            b'.' | b'e' | b'E' => None,
            _ => Some(value),
        }
    }

    fn u32(&mut self) -> Option<u32> {
        u32::try_from(self.unsigned()?).ok()
    }

    /// A number as `serde_json` (without its `float_roundtrip` feature) makes an `f64` of
    /// it: every digit into one integer significand, then one multiplication or division
    /// by a power of ten from the table (in steps of 1e308 below it). Numbers whose
    /// significand overflows 64 bits go the general path.
    fn number(&mut self) -> Option<f64> {
        self.whitespace();
        let positive = if self.peek()? == b'-' {
            self.at += 1;
            false
        } else {
            true
        };
        let mut significand = self.integer_part()?;
        let mut exponent: i64 = 0;
        if self.peek() == Some(b'.') {
            self.at += 1;
            let (value, count) = self.digits(significand)?;
            significand = value;
            exponent = -(count as i64);
        }
        if let Some(b'e' | b'E') = self.peek() {
            self.at += 1;
            let negative = match self.peek()? {
                b'-' => {
                    self.at += 1;
                    true
                }
                b'+' => {
                    self.at += 1;
                    false
                }
                _ => false,
            };
            let (value, count) = self.digits(0)?;
            if count > 4 {
                return None;
            }
            let value = value as i64;
            exponent += if negative { -value } else { value };
        }
        let mut value = significand as f64;
        loop {
            match POW10.get(exponent.unsigned_abs() as usize) {
                Some(&scale) if exponent >= 0 => {
                    value *= scale;
                    if value.is_infinite() {
                        return None;
                    }
                    break;
                }
                Some(&scale) => {
                    value /= scale;
                    break;
                }
                // Beyond the table: zero stays zero, a large number is out of range (the
                // general path's error), a small one is divided down in steps of 1e308.
                None if value == 0.0 => break,
                None if exponent >= 0 => return None,
                None => {
                    value /= POW10[308];
                    exponent += 308;
                }
            }
        }
        Some(if positive { value } else { -value })
    }

    /// `[n, n, …]` of exactly `N` numbers.
    fn numbers<const N: usize>(&mut self) -> Option<[f64; N]> {
        self.expect(b'[')?;
        let mut out = [0.0; N];
        for (i, slot) in out.iter_mut().enumerate() {
            if i > 0 {
                self.expect(b',')?;
            }
            *slot = self.number()?;
        }
        self.expect(b']')?;
        Some(out)
    }

    /// `null`, for an optional field (what `serde_json` reads as `None`).
    fn null(&mut self) -> bool {
        self.whitespace();
        if self.bytes[self.at..].starts_with(b"null") {
            self.at += 4;
            true
        } else {
            false
        }
    }

    /// The rest of an object after `"type"`: calls `field` for each key (which reads its
    /// value and says whether it knew the key) until `}`.
    fn fields(&mut self, mut field: impl FnMut(&mut Self, &'a [u8]) -> Option<()>) -> Option<()> {
        while self.more()? {
            let key = self.key()?;
            field(self, key)?;
        }
        Some(())
    }

    fn camera(&mut self, ids: &mut Ids) -> Option<Camera> {
        let (mut vehicle, mut stamp_ns, mut focal, mut pitch, mut resolution, mut principal) =
            (None, None, None, None, None, None);
        self.fields(|s, key| match key {
            b"vehicle" => once(&mut vehicle, s.id(ids)?),
            b"stamp_ns" => once(&mut stamp_ns, s.unsigned()?),
            b"focal_length_m" => once(&mut focal, s.number()?),
            b"pixel_pitch_m" => once(&mut pitch, s.numbers::<2>()?),
            b"resolution_px" => {
                s.expect(b'[')?;
                let width = s.u32()?;
                s.expect(b',')?;
                let height = s.u32()?;
                s.expect(b']')?;
                once(&mut resolution, [width, height])
            }
            b"principal_point_px" => once(&mut principal, s.numbers::<2>()?),
            _ => None,
        })?;
        Some(Camera {
            vehicle: vehicle?,
            stamp_ns: stamp_ns?,
            focal_length_m: focal?,
            pixel_pitch_m: pitch?,
            resolution_px: resolution?,
            principal_point_px: principal?,
        })
    }

    fn mount(&mut self, ids: &mut Ids) -> Option<Mount> {
        let (mut vehicle, mut stamp_ns, mut lever_arm) = (None, None, None);
        self.fields(|s, key| match key {
            b"vehicle" => once(&mut vehicle, s.id(ids)?),
            b"stamp_ns" => once(&mut stamp_ns, s.unsigned()?),
            b"lever_arm_m" => once(&mut lever_arm, s.numbers::<3>()?),
            _ => None,
        })?;
        Some(Mount {
            vehicle: vehicle?,
            stamp_ns: stamp_ns?,
            lever_arm_m: lever_arm.unwrap_or_default(),
        })
    }

    /// Attitude and gimbal lines: an id, a stamp and yaw, pitch, roll.
    fn angles(&mut self, ids: &mut Ids) -> Option<(VehicleId, u64, [f64; 3])> {
        let (mut vehicle, mut stamp_ns, mut yaw, mut pitch, mut roll) =
            (None, None, None, None, None);
        self.fields(|s, key| match key {
            b"vehicle" => once(&mut vehicle, s.id(ids)?),
            b"stamp_ns" => once(&mut stamp_ns, s.unsigned()?),
            b"yaw_rad" => once(&mut yaw, s.number()?),
            b"pitch_rad" => once(&mut pitch, s.number()?),
            b"roll_rad" => once(&mut roll, s.number()?),
            _ => None,
        })?;
        Some((vehicle?, stamp_ns?, [yaw?, pitch?, roll?]))
    }

    fn geo(&mut self, ids: &mut Ids) -> Option<Geo> {
        let (mut vehicle, mut stamp_ns, mut lat, mut lon, mut alt) = (None, None, None, None, None);
        let (mut vel, mut h_acc, mut v_acc) = (None, None, None);
        self.fields(|s, key| match key {
            b"vehicle" => once(&mut vehicle, s.id(ids)?),
            b"stamp_ns" => once(&mut stamp_ns, s.unsigned()?),
            b"lat_deg" => once(&mut lat, s.number()?),
            b"lon_deg" => once(&mut lon, s.number()?),
            b"alt_m" => once(&mut alt, s.number()?),
            b"vel_ned_mps" => {
                let value = if s.null() {
                    None
                } else {
                    Some(s.numbers::<3>()?)
                };
                once(&mut vel, value)
            }
            b"h_acc_m" => {
                let value = if s.null() { None } else { Some(s.number()?) };
                once(&mut h_acc, value)
            }
            b"v_acc_m" => {
                let value = if s.null() { None } else { Some(s.number()?) };
                once(&mut v_acc, value)
            }
            _ => None,
        })?;
        Some(Geo {
            vehicle: vehicle?,
            stamp_ns: stamp_ns?,
            lat_deg: lat?,
            lon_deg: lon?,
            alt_m: alt?,
            vel_ned_mps: vel.flatten(),
            h_acc_m: h_acc.flatten(),
            v_acc_m: v_acc.flatten(),
        })
    }

    fn track(&mut self, ids: &mut Ids) -> Option<Track> {
        let (mut vehicle, mut stamp_ns, mut target, mut pixel) = (None, None, None, None);
        self.fields(|s, key| match key {
            b"vehicle" => once(&mut vehicle, s.id(ids)?),
            b"stamp_ns" => once(&mut stamp_ns, s.unsigned()?),
            b"target" => once(&mut target, s.id(ids)?),
            b"pixel" => once(&mut pixel, s.numbers::<2>()?),
            _ => None,
        })?;
        Some(Track {
            vehicle: vehicle?,
            stamp_ns: stamp_ns?,
            target: target?,
            pixel: pixel?,
        })
    }
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;

    use super::*;
    use crate::jsonl::{parse_line_general, to_line};

    /// What the general path makes of `line`, printed with `{:?}` (which tells every
    /// distinct `f64` apart, `-0.0` from `0.0` included).
    fn general(line: &str) -> Option<String> {
        parse_line_general(line).ok().map(|m| format!("{m:?}"))
    }

    /// The scanner agrees with the general path: when it reads a line, the general path
    /// reads the same message bit for bit; when the general path refuses one, so does the
    /// scanner (which leaves the refusal to it).
    fn agrees(line: &str) -> Result<Option<String>, TestCaseError> {
        let fast = scan_line(line.as_bytes(), &mut Ids::kept()).map(|m| format!("{m:?}"));
        if let Some(fast) = &fast {
            prop_assert_eq!(Some(fast.clone()), general(line), "{}", line);
        }
        Ok(fast)
    }

    fn id() -> impl Strategy<Value = VehicleId> {
        "[a-z0-9_-]{1,32}".prop_map(|s| VehicleId::new(s).expect("valid"))
    }

    /// Any finite `f64`, from its bits, or a value of a log's magnitudes.
    fn float() -> impl Strategy<Value = f64> {
        prop_oneof![
            any::<u64>()
                .prop_map(f64::from_bits)
                .prop_filter("finite", |f| f.is_finite()),
            -1e4..1e4f64,
            -1e-3..1e-3f64,
            Just(0.0),
            Just(-0.0),
        ]
    }

    fn message() -> impl Strategy<Value = Message> {
        let f = float;
        prop_oneof![
            (
                id(),
                any::<u64>(),
                f(),
                [f(), f()],
                any::<[u32; 2]>(),
                [f(), f()]
            )
                .prop_map(
                    |(vehicle, stamp_ns, focal_length_m, pixel_pitch_m, resolution_px, pp)| {
                        Message::Camera(Camera {
                            vehicle,
                            stamp_ns,
                            focal_length_m,
                            pixel_pitch_m,
                            resolution_px,
                            principal_point_px: pp,
                        })
                    }
                ),
            (id(), any::<u64>(), [f(), f(), f()]).prop_map(|(vehicle, stamp_ns, lever_arm_m)| {
                Message::Mount(Mount {
                    vehicle,
                    stamp_ns,
                    lever_arm_m,
                })
            }),
            (id(), any::<u64>(), [f(), f(), f()], any::<bool>()).prop_map(
                |(vehicle, stamp_ns, [yaw_rad, pitch_rad, roll_rad], attitude)| {
                    if attitude {
                        Message::Attitude(Attitude {
                            vehicle,
                            stamp_ns,
                            yaw_rad,
                            pitch_rad,
                            roll_rad,
                        })
                    } else {
                        Message::Gimbal(Gimbal {
                            vehicle,
                            stamp_ns,
                            yaw_rad,
                            pitch_rad,
                            roll_rad,
                        })
                    }
                }
            ),
            (
                id(),
                any::<u64>(),
                [f(), f(), f()],
                proptest::option::of([f(), f(), f()]),
                proptest::option::of(f()),
                proptest::option::of(f()),
            )
                .prop_map(
                    |(
                        vehicle,
                        stamp_ns,
                        [lat_deg, lon_deg, alt_m],
                        vel_ned_mps,
                        h_acc_m,
                        v_acc_m,
                    )| {
                        Message::Geo(Geo {
                            vehicle,
                            stamp_ns,
                            lat_deg,
                            lon_deg,
                            alt_m,
                            vel_ned_mps,
                            h_acc_m,
                            v_acc_m,
                        })
                    }
                ),
            (id(), any::<u64>(), id(), [f(), f()]).prop_map(
                |(vehicle, stamp_ns, target, pixel)| {
                    Message::Track(Track {
                        vehicle,
                        stamp_ns,
                        target,
                        pixel,
                    })
                }
            ),
        ]
    }

    /// JSON number text of every form the grammar allows, and some it does not.
    fn number_text() -> impl Strategy<Value = String> {
        (
            prop_oneof![Just(""), Just("-"), Just("+")],
            prop_oneof!["0", "[1-9][0-9]{0,22}", "0[0-9]{1,3}", ""],
            prop_oneof![Just(String::new()), "\\.[0-9]{0,24}"],
            prop_oneof![Just(String::new()), "[eE][+-]?[0-9]{0,5}"],
        )
            .prop_map(|(sign, int, frac, exp)| format!("{sign}{int}{frac}{exp}"))
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(4096))]

        /// Every line a writer here makes is read by the scanner, as `serde_json` reads it.
        #[test]
        fn written_lines_are_scanned_as_serde_json_reads_them(m in message()) {
            let line = to_line(&m).expect("serialises");
            prop_assert!(agrees(&line)?.is_some(), "not scanned: {}", line);
        }

        /// A number, whatever its form, is the `f64` `serde_json` makes of it, or left
        /// to `serde_json`.
        #[test]
        fn numbers_are_serde_json_numbers_or_left_to_it(text in number_text()) {
            let mut s = Scanner { bytes: text.as_bytes(), at: 0 };
            let fast = s.number().filter(|_| s.at == text.len());
            let general = serde_json::from_str::<f64>(&text).ok();
            if let Some(fast) = fast {
                prop_assert_eq!(Some(fast.to_bits()), general.map(f64::to_bits), "{}", text);
            }
            let line = format!(
                r#"{{"type":"attitude","vehicle":"a","stamp_ns":5,"yaw_rad":{text},"pitch_rad":0,"roll_rad":0}}"#
            );
            agrees(&line)?;
            let stamp = format!(r#"{{"type":"mount","vehicle":"a","stamp_ns":{text}}}"#);
            agrees(&stamp)?;
        }

        /// Lines edited (whitespace, key order, nulls, repeats, unknown keys, escapes,
        /// cut short) are read as `serde_json` reads them or left to it.
        #[test]
        fn edited_lines_agree_or_are_left_to_serde_json(
            m in message(),
            edits in proptest::collection::vec((any::<prop::sample::Index>(), 0..8usize), 1..4),
        ) {
            let mut line = to_line(&m).expect("serialises");
            for (at, edit) in edits {
                let i = at.index(line.len() + 1);
                let i = (0..=i).rev().find(|&i| line.is_char_boundary(i)).unwrap_or(0);
                let insert = [" ", "\t\n", r#""vehicle":"b","#, "null", r"\u0061", ",", "}", "1"][edit];
                line.insert_str(i, insert);
            }
            agrees(&line)?;
            line.truncate(line.len() / 2);
            agrees(&line)?;
        }
    }

    #[test]
    fn canonical_variations_are_scanned_and_others_left() {
        let scanned = |line: &str| agrees(line).expect("agrees").is_some();
        let base =
            r#"{"type":"geo","vehicle":"u","stamp_ns":1,"lat_deg":1.5,"lon_deg":-2,"alt_m":3e2}"#;
        assert!(scanned(base));
        assert!(scanned(&base.replace(':', " : ").replace(',', " ,\t")));
        assert!(scanned(&base.replace('}', r#","h_acc_m":null}"#)));
        assert!(scanned(&base.replace("-2", "-0")));
        // Left to serde_json: another key order, escapes, repeats, unknown keys, extra text.
        assert!(!scanned(r#"{"vehicle":"u","type":"mount","stamp_ns":1}"#));
        assert!(!scanned(&base.replace(r#""u""#, r#""\u0075""#)));
        assert!(!scanned(&base.replace('}', r#","alt_m":1}"#)));
        assert!(!scanned(&base.replace('}', r#","x":1}"#)));
        assert!(!scanned(&format!("{base} x")));
        // A vehicle id the scanner cannot take: the general path names the error.
        assert!(!scanned(&base.replace(r#""u""#, r#""U""#)));
        assert!(parse_line_general(&base.replace(r#""u""#, r#""U""#)).is_err());
    }

    #[test]
    fn ids_are_shared_and_bounded() {
        let mut ids = Ids::kept();
        let a = ids.get(b"uav-1").expect("valid");
        let b = ids.get(b"uav-1").expect("valid");
        assert!(std::ptr::eq(a.as_str(), b.as_str()), "one allocation");
        for i in 0..(Ids::MAX + 10) {
            ids.get(format!("v{i}").as_bytes()).expect("valid");
        }
        assert!(ids.known.len() <= Ids::MAX);
        assert!(ids.get(b"UAV").is_none());
    }
}
