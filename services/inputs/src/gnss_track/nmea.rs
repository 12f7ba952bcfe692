//! NMEA 0183 sentences (NMEA 0183 v4.11; the sentences as gpsd's "NMEA Revealed"
//! documents them, <https://gpsd.gitlab.io/gpsd/NMEA.html>): `GGA` fixes become geo
//! messages, dated by `RMC`.
//!
//! | NMEA | log format v1 |
//! |---|---|
//! | `GGA` 2-5: `ddmm.mmmm,N/S,dddmm.mmmm,E/W` | `lat_deg`, `lon_deg` (degrees + minutes / 60) |
//! | `GGA` 9 altitude ("Antenna Altitude above/below mean-sea-level (geoid)") + 11 geoid separation ("Geoidal separation, the difference between the WGS-84 earth ellipsoid and mean-sea-level (geoid), '-' means mean-sea-level below ellipsoid") | `alt_m` = altitude + separation; empty separation: altitude + EGM96 |
//! | `RMC` 9 date `ddmmyy` (yy < 80: 20yy) with `GGA` 1 `hhmmss.ss` (UTC, fractions kept) | `stamp_ns` = GNSS time of it |
//! | `GGA` 6 fix quality 0 (invalid), 6-8 (dead reckoning, manual, simulation) | refused (`no_fix`, `not_a_gnss_fix`) |
//! | `GGA` 8 HDOP | not mapped: a dilution, not metres |
//!
//! Each line is one sentence: `$`, a talker (any: `GP`, `GN`, `GL`, `GA`, `BD`, …) and a
//! sentence type, comma-separated fields, `*hh` (the XOR of the bytes between `$` and `*`),
//! at most 82 characters with the `<CR><LF>` (NMEA 0183 §5.3). A line longer, with bytes
//! outside printable ASCII, without `*hh` (NMEA 0183 v2.30 and later make the checksum
//! mandatory for every sentence; a missing one is most often a cut line) or with a wrong
//! one is refused (`too_long`, `not_ascii`, `no_checksum`, `checksum`). Other sentences
//! (`GSV`, `VTG`, proprietary `$P…`) are counted in `ignored`.
//!
//! GGA has the time of day only: the date is the last `RMC` with status `A`'s. A GGA
//! before the first such RMC waits for it, at most [`MAX_PENDING`] sentences or
//! [`MAX_PENDING_SPAN_NS`] of time of day, then is refused (`no_date`). Between RMCs a
//! time of day more than 12 h behind the previous fix's is the next day (UTC midnight),
//! more than 12 h ahead the previous day (a GGA just before midnight written after an
//! RMC just after it).
//!
//! The parser is this module's own: the `nmea` crate parses GGA's altitude and geoid
//! separation as `f32` and folds the errors this reader names apart (checksum, length,
//! fix quality) into its own, and GGA and RMC are two fixed field lists.

use std::collections::VecDeque;
use std::fs::File;
use std::io::{BufRead, BufReader};
use std::path::Path;

use super::{Fix, NS, Stamper, count_ignored, decimal, fraction_ns, geo_of};
use crate::clock::days_from_civil;
use crate::source::{Bad, OpenError, Record, Summary};
use crate::vehicle::ReadOptions;

/// Longest sentence, bytes, with `$` and `<CR><LF>` (NMEA 0183 §5.3).
pub const MAX_SENTENCE_BYTES: usize = 82;

/// GGA sentences held at most while waiting for the first RMC's date.
pub const MAX_PENDING: usize = 64;

/// Longest span of time of day the held GGA sentences cover, ns.
pub const MAX_PENDING_SPAN_NS: i128 = 2 * NS;

const DAY_NS: i128 = 86_400 * NS;
const HALF_DAY_NS: i128 = DAY_NS / 2;

/// The line is kept up to this many bytes; a longer one is refused without keeping more.
const LINE_KEEP: usize = 128;

/// Most fields read from a sentence (GGA has 15, RMC 13 with the address).
const MAX_FIELDS: usize = 24;

/// Whether `head` (the file's first bytes) is NMEA 0183 text: a line starting with `$`
/// and a five-character address followed by `,`, with nothing but printable ASCII and
/// line ends before it (a logger started mid-sentence leaves a partial first line).
pub fn is_nmea(head: &[u8]) -> bool {
    let mut at = 0;
    for line in head.split(|&b| b == b'\n') {
        let is_sentence = line.first() == Some(&b'$')
            && line.get(1..6).is_some_and(|a| {
                a.iter()
                    .all(|b| b.is_ascii_uppercase() || b.is_ascii_digit())
            })
            && line.get(6) == Some(&b',');
        if is_sentence {
            return true;
        }
        let printable = line
            .iter()
            .all(|&b| (0x20..0x7f).contains(&b) || b == b'\r' || b == b'\t');
        if !printable || at > 512 {
            return false;
        }
        at += line.len() + 1;
    }
    false
}

/// Opens an NMEA 0183 file for reading; [`OpenError::NotThisFormat`] unless [`is_nmea`]
/// holds for its first KiB.
pub fn open_nmea(path: &Path, options: &ReadOptions) -> Result<NmeaReader, OpenError> {
    let file = File::open(path).map_err(|e| OpenError::io(path, e))?;
    let mut read = BufReader::with_capacity(64 * 1024, file);
    let head = read.fill_buf().map_err(|e| OpenError::io(path, e))?;
    let head = head.get(..head.len().min(1024)).unwrap_or(head);
    if !is_nmea(head) {
        return Err(OpenError::NotThisFormat {
            path: path.to_path_buf(),
            format: "NMEA 0183",
            why: "no line starting with `$` and a sentence address at its start".to_string(),
        });
    }
    Ok(NmeaReader::from_reader(read, options))
}

/// A GGA fix waiting for its date.
#[derive(Clone, Debug)]
struct Pending {
    tod_ns: i128,
    fix: Fix,
    offset: u64,
    line: u64,
}

/// A streaming NMEA 0183 reader: an iterator of [`Record`]s (geo messages of the vehicle,
/// bad sentences) in file order, then [`NmeaReader::summary`].
pub struct NmeaReader<R: BufRead = BufReader<File>> {
    read: R,
    options: ReadOptions,
    summary: Summary,
    line: Vec<u8>,
    /// Byte offset of the next line.
    offset: u64,
    line_no: u64,
    /// (days since the Unix epoch, time of day ns) of the newest dated sentence.
    anchor: Option<(i64, i128)>,
    pending: VecDeque<Pending>,
    out: VecDeque<Record>,
    gga_seen: bool,
    done: bool,
    stamper: Stamper,
    geoid: crate::geoid::GeoidGrid,
}

/// What one line held.
enum Line {
    Nothing,
    Bad(&'static str, String),
    Gga(i128, Fix),
    Date(i64, i128),
    Ignored(&'static str),
}

impl<R: BufRead> NmeaReader<R> {
    /// Reads NMEA from `read` (no format check: [`open_nmea`] makes it).
    pub fn from_reader(read: R, options: &ReadOptions) -> Self {
        let summary = Summary {
            clock: Some(match options.clock_offset_ns {
                Some(offset) => format!(
                    "RMC date and GGA time of day (UTC) plus the given offset of {} s",
                    offset as f64 / NS as f64
                ),
                None => "RMC date and GGA time of day (UTC) to GNSS time by the leap-second \
                         table"
                    .to_string(),
            }),
            ..Summary::default()
        };
        Self {
            read,
            options: options.clone(),
            summary,
            line: Vec::with_capacity(LINE_KEEP),
            offset: 0,
            line_no: 0,
            anchor: None,
            pending: VecDeque::new(),
            out: VecDeque::new(),
            gga_seen: false,
            done: false,
            stamper: Stamper::default(),
            geoid: crate::geoid::GeoidGrid::new(),
        }
    }

    /// What was read (complete once the iterator has returned `None`).
    pub fn summary(&self) -> &Summary {
        &self.summary
    }

    /// Reads the next line into `self.line` (at most [`LINE_KEEP`] bytes of it kept).
    /// Returns (its offset, its full length without the `\n`, whether it ended with `\n`),
    /// or `None` at the end; an I/O error stops reading.
    fn read_line(&mut self) -> Option<(u64, usize, bool)> {
        self.line.clear();
        let start = self.offset;
        let mut length = 0usize;
        loop {
            let buf = match self.read.fill_buf() {
                Ok(buf) => buf,
                Err(e) => {
                    self.summary.stopped_early =
                        Some(format!("at byte {}: cannot read on: {e}", self.offset));
                    return (length > 0).then_some((start, length, false));
                }
            };
            if buf.is_empty() {
                return (length > 0).then_some((start, length, false));
            }
            let (take, newline) = match buf.iter().position(|&b| b == b'\n') {
                Some(i) => (i, true),
                None => (buf.len(), false),
            };
            let chunk = buf.get(..take).unwrap_or_default();
            let room = LINE_KEEP.saturating_sub(self.line.len());
            self.line
                .extend_from_slice(chunk.get(..room.min(chunk.len())).unwrap_or_default());
            length = length.saturating_add(take);
            let consumed = take + usize::from(newline);
            self.read.consume(consumed);
            self.offset += consumed as u64;
            if newline {
                return Some((start, length, true));
            }
        }
    }

    /// Dates a GGA time of day from the anchor (without moving it).
    fn day_of(anchor: (i64, i128), tod_ns: i128) -> i64 {
        let (day, last) = anchor;
        let diff = tod_ns - last;
        if diff < -HALF_DAY_NS {
            day + 1
        } else if diff > HALF_DAY_NS {
            day - 1
        } else {
            day
        }
    }

    fn emit_fix(&mut self, day: i64, tod_ns: i128, mut fix: Fix, offset: u64, line: u64) {
        fix.utc_ns = i128::from(day) * DAY_NS + tod_ns;
        let record = match geo_of(
            fix,
            &self.options.vehicle,
            &self.options,
            &mut self.stamper,
            &mut self.geoid,
            offset,
            Some(line),
        ) {
            Ok(m) => {
                self.summary.count_message(&m);
                Record::Message(m)
            }
            Err(b) => {
                self.summary.count_bad(&b);
                Record::Bad(b)
            }
        };
        self.out.push_back(record);
    }

    fn bad(&mut self, offset: u64, line: u64, reason: &'static str, detail: String) {
        let bad = Bad {
            offset,
            line: Some(line),
            reason,
            detail,
        };
        self.summary.count_bad(&bad);
        self.out.push_back(Record::Bad(bad));
    }

    fn no_date(&mut self, p: Pending) {
        self.bad(
            p.offset,
            p.line,
            "no_date",
            "a GGA fix with no RMC (status A) to date it".to_string(),
        );
    }

    /// Reads lines until there is something to hand over or the input ends.
    fn fill(&mut self) {
        while self.out.is_empty() && !self.done {
            let Some((offset, length, newline)) = self.read_line() else {
                self.finish();
                return;
            };
            self.line_no += 1;
            let line_no = self.line_no;
            let parsed = parse_line(&self.line, length);
            if !newline && !matches!(parsed, Line::Nothing | Line::Gga(..) | Line::Date(..)) {
                self.summary.stopped_early.get_or_insert_with(|| {
                    format!("at byte {offset}: the last line is cut (no line end)")
                });
            }
            match parsed {
                Line::Nothing => {}
                Line::Bad(reason, detail) => self.bad(offset, line_no, reason, detail),
                Line::Ignored(name) => count_ignored(&mut self.summary, name),
                Line::Date(day, tod_ns) => {
                    self.anchor = Some((day, tod_ns));
                    while let Some(p) = self.pending.pop_front() {
                        let day = Self::day_of((day, tod_ns), p.tod_ns);
                        self.emit_fix(day, p.tod_ns, p.fix, p.offset, p.line);
                    }
                }
                Line::Gga(tod_ns, fix) => {
                    self.gga_seen = true;
                    match self.anchor {
                        Some(anchor) => {
                            let day = Self::day_of(anchor, tod_ns);
                            self.anchor = Some((day, tod_ns));
                            self.emit_fix(day, tod_ns, fix, offset, line_no);
                        }
                        None => self.hold(Pending {
                            tod_ns,
                            fix,
                            offset,
                            line: line_no,
                        }),
                    }
                }
            }
        }
    }

    /// Holds a GGA until the first RMC, refusing the oldest beyond the bounds.
    fn hold(&mut self, p: Pending) {
        let newest = p.tod_ns;
        self.pending.push_back(p);
        while let Some(front) = self.pending.front() {
            let span = (newest - front.tod_ns).rem_euclid(DAY_NS);
            let too_old = span > MAX_PENDING_SPAN_NS && span < HALF_DAY_NS;
            if self.pending.len() <= MAX_PENDING && !too_old {
                break;
            }
            if let Some(front) = self.pending.pop_front() {
                self.no_date(front);
            }
        }
    }

    fn finish(&mut self) {
        self.done = true;
        while let Some(p) = self.pending.pop_front() {
            self.no_date(p);
        }
        if !self.gga_seen {
            self.summary.notes.push(
                "has no GGA sentence (position with its height): the target's track needs \
                 the logger to write GGA"
                    .to_string(),
            );
        } else if self.anchor.is_none() {
            self.summary.notes.push(
                "has no RMC sentence with status A: its GGA fixes carry only the time of day; \
                 the logger must write RMC too, for the date"
                    .to_string(),
            );
        }
        if self.gga_seen {
            self.summary.notes.push(
                "GGA's HDOP is a dilution of precision, not metres: the fixes carry no \
                 accuracy and the calibration's default_position_sigma_m applies"
                    .to_string(),
            );
        }
    }
}

impl<R: BufRead> Iterator for NmeaReader<R> {
    type Item = Record;

    fn next(&mut self) -> Option<Record> {
        if self.out.is_empty() {
            self.fill();
        }
        self.out.pop_front()
    }
}

/// The checksum of a sentence's bytes between `$` and `*`.
pub fn checksum(data: &[u8]) -> u8 {
    data.iter().fold(0, |x, b| x ^ b)
}

fn hex(b: u8) -> Option<u8> {
    match b {
        b'0'..=b'9' => Some(b - b'0'),
        b'A'..=b'F' => Some(b - b'A' + 10),
        b'a'..=b'f' => Some(b - b'a' + 10),
        _ => None,
    }
}

/// Sentence types counted by name in `ignored`; others count as `other`.
const KNOWN: [&str; 14] = [
    "GSV", "GSA", "VTG", "GLL", "ZDA", "GST", "GNS", "TXT", "GBS", "GRS", "DTM", "HDT", "THS",
    "VHW",
];

/// One line (`kept`: its first bytes, `length`: its full length without the `\n`).
fn parse_line(kept: &[u8], length: usize) -> Line {
    let cr = length <= LINE_KEEP && kept.last() == Some(&b'\r');
    let kept = if cr {
        kept.get(..kept.len() - 1).unwrap_or_default()
    } else {
        kept
    };
    let body_len = length - usize::from(cr);
    if body_len <= LINE_KEEP && kept.iter().all(u8::is_ascii_whitespace) {
        return Line::Nothing;
    }
    if body_len + 2 > MAX_SENTENCE_BYTES {
        return Line::Bad(
            "too_long",
            format!("{length} bytes: longer than NMEA 0183's 82 with <CR><LF>"),
        );
    }
    if let Some(i) = kept.iter().position(|&b| !(0x20..0x7f).contains(&b)) {
        return Line::Bad(
            "not_ascii",
            format!(
                "byte {:#04x} at column {}: not printable ASCII",
                kept.get(i).copied().unwrap_or(0),
                i + 1
            ),
        );
    }
    let Some(sentence) = kept.strip_prefix(b"$") else {
        return Line::Bad(
            "not_a_sentence",
            "the line does not start with `$`".to_string(),
        );
    };
    let Some(star) = sentence.iter().rposition(|&b| b == b'*') else {
        return Line::Bad("no_checksum", "no `*hh` checksum".to_string());
    };
    let data = sentence.get(..star).unwrap_or_default();
    let given = match sentence.get(star + 1..) {
        Some(&[h, l]) => hex(h).zip(hex(l)).map(|(h, l)| h << 4 | l),
        _ => None,
    };
    let Some(given) = given else {
        return Line::Bad(
            "no_checksum",
            "the checksum is not two hex digits after `*`".to_string(),
        );
    };
    let computed = checksum(data);
    if given != computed {
        return Line::Bad(
            "checksum",
            format!("checksum {given:02X} given, {computed:02X} computed"),
        );
    }
    let mut fields: [&[u8]; MAX_FIELDS] = [&[]; MAX_FIELDS];
    let mut n = 0;
    for (slot, field) in fields.iter_mut().zip(data.split(|&b| b == b',')) {
        *slot = field;
        n += 1;
    }
    let fields = fields.get(..n).unwrap_or_default();
    let address = fields.first().copied().unwrap_or_default();
    if address.first() == Some(&b'P') {
        return Line::Ignored("proprietary");
    }
    let valid_address = address.len() == 5
        && address
            .iter()
            .all(|b| b.is_ascii_uppercase() || b.is_ascii_digit());
    if !valid_address {
        return Line::Bad(
            "bad_address",
            format!(
                "address {:?} is not a talker and a sentence type",
                String::from_utf8_lossy(address)
            ),
        );
    }
    match address.get(2..) {
        Some(b"GGA") => gga(fields),
        Some(b"RMC") => rmc(fields),
        Some(kind) => Line::Ignored(
            KNOWN
                .iter()
                .find(|k| k.as_bytes() == kind)
                .copied()
                .unwrap_or("other"),
        ),
        None => Line::Ignored("other"),
    }
}

fn text(field: &[u8]) -> &str {
    std::str::from_utf8(field).unwrap_or("")
}

/// `hhmmss[.s…]` → ns of the day.
fn time_of_day_ns(field: &[u8]) -> Option<i128> {
    let two = |i: usize| -> Option<i128> {
        let (a, b) = (*field.get(i)?, *field.get(i + 1)?);
        (a.is_ascii_digit() && b.is_ascii_digit())
            .then(|| i128::from(a - b'0') * 10 + i128::from(b - b'0'))
    };
    let (h, m, s) = (two(0)?, two(2)?, two(4)?);
    if h > 23 || m > 59 || s > 60 {
        return None;
    }
    let fraction = match field.get(6..)? {
        [] => 0,
        [b'.', digits @ ..] if !digits.is_empty() && digits.len() <= 20 => fraction_ns(digits)?,
        _ => return None,
    };
    Some(((h * 60 + m) * 60 + s) * NS + fraction)
}

/// `ddmm.mmmm` (`degree_digits` = 2) or `dddmm.mmmm` (3) and its hemisphere → degrees.
fn angle(value: &[u8], hemisphere: &[u8], positive: u8, negative: u8, max: f64) -> Option<f64> {
    let value = text(value);
    let point = value.find('.').unwrap_or(value.len());
    if point < 3 || !value.bytes().all(|b| b.is_ascii_digit() || b == b'.') {
        return None;
    }
    let degrees: f64 = value.get(..point - 2)?.parse().ok()?;
    let minutes = decimal(value.get(point - 2..)?)?;
    if minutes >= 60.0 {
        return None;
    }
    let magnitude = degrees + minutes / 60.0;
    if magnitude > max {
        return None;
    }
    match hemisphere {
        [h] if *h == positive => Some(magnitude),
        [h] if *h == negative => Some(-magnitude),
        _ => None,
    }
}

fn gga(f: &[&[u8]]) -> Line {
    let field = |i: usize| f.get(i).copied().unwrap_or_default();
    if f.len() < 11 {
        return Line::Bad(
            "short_sentence",
            format!("GGA with {} fields, 14 expected", f.len().saturating_sub(1)),
        );
    }
    match field(6) {
        b"1" | b"2" | b"3" | b"4" | b"5" => {}
        b"" | b"0" => return Line::Bad("no_fix", "GGA fix quality 0 (invalid)".to_string()),
        b"6" | b"7" | b"8" => {
            return Line::Bad(
                "not_a_gnss_fix",
                format!(
                    "GGA fix quality {} (dead reckoning, manual or simulated)",
                    text(field(6))
                ),
            );
        }
        q => {
            return Line::Bad(
                "bad_field",
                format!("GGA fix quality {:?}", String::from_utf8_lossy(q)),
            );
        }
    }
    let Some(tod_ns) = time_of_day_ns(field(1)) else {
        return Line::Bad(
            "bad_time",
            format!("GGA time {:?} is not hhmmss.ss", text(field(1))),
        );
    };
    if field(2).is_empty() || field(4).is_empty() {
        return Line::Bad(
            "no_position",
            "GGA without latitude or longitude".to_string(),
        );
    }
    let (Some(lat_deg), Some(lon_deg)) = (
        angle(field(2), field(3), b'N', b'S', 90.0),
        angle(field(4), field(5), b'E', b'W', 180.0),
    ) else {
        return Line::Bad(
            "bad_position",
            format!(
                "GGA position {},{},{},{} is not ddmm.mmmm,N/S,dddmm.mmmm,E/W",
                text(field(2)),
                text(field(3)),
                text(field(4)),
                text(field(5))
            ),
        );
    };
    if field(9).is_empty() {
        return Line::Bad("no_altitude", "GGA without altitude".to_string());
    }
    let unit_ok = |i: usize| matches!(field(i), b"M" | b"");
    let Some(amsl_m) = decimal(text(field(9))).filter(|_| unit_ok(10)) else {
        return Line::Bad(
            "bad_altitude",
            format!("GGA altitude {:?} {:?}", text(field(9)), text(field(10))),
        );
    };
    let geoid_m = match field(11) {
        b"" => None,
        sep => match decimal(text(sep)).filter(|_| unit_ok(12)) {
            Some(n) => Some(n),
            None => {
                return Line::Bad(
                    "bad_geoid_separation",
                    format!("GGA geoid separation {:?}", text(sep)),
                );
            }
        },
    };
    Line::Gga(
        tod_ns,
        Fix {
            utc_ns: 0,
            lat_deg,
            lon_deg,
            amsl_m,
            geoid_m,
        },
    )
}

fn rmc(f: &[&[u8]]) -> Line {
    let field = |i: usize| f.get(i).copied().unwrap_or_default();
    if f.len() < 10 {
        return Line::Bad(
            "short_sentence",
            format!("RMC with {} fields, 12 expected", f.len().saturating_sub(1)),
        );
    }
    if field(2) != b"A" {
        return Line::Ignored("RMC status V");
    }
    let Some(tod_ns) = time_of_day_ns(field(1)) else {
        return Line::Bad(
            "bad_time",
            format!("RMC time {:?} is not hhmmss.ss", text(field(1))),
        );
    };
    let date = field(9);
    let two = |i: usize| -> Option<u32> {
        let (a, b) = (*date.get(i)?, *date.get(i + 1)?);
        (a.is_ascii_digit() && b.is_ascii_digit())
            .then(|| u32::from(a - b'0') * 10 + u32::from(b - b'0'))
    };
    let parsed = (date.len() == 6)
        .then(|| Some((two(0)?, two(2)?, two(4)?)))
        .flatten();
    let Some((day, month, yy)) = parsed else {
        return Line::Bad(
            "bad_date",
            format!("RMC date {:?} is not ddmmyy", text(date)),
        );
    };
    let year = if yy < 80 {
        2000 + i64::from(yy)
    } else {
        1900 + i64::from(yy)
    };
    if !(1..=12).contains(&month) {
        return Line::Bad("bad_date", format!("RMC date {:?}", text(date)));
    }
    let next = if month == 12 {
        (year + 1, 1)
    } else {
        (year, month + 1)
    };
    let days_in_month = days_from_civil(next.0, next.1, 1) - days_from_civil(year, month, 1);
    if day == 0 || i64::from(day) > days_in_month {
        return Line::Bad("bad_date", format!("RMC date {:?}", text(date)));
    }
    Line::Date(days_from_civil(year, month, day), tod_ns)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::unix_s_of;
    use crate::vehicle::{VehicleSettings, egm96_undulation_m};
    use boresight_schemas::{Geo, Message, VehicleId};

    fn options() -> ReadOptions {
        ReadOptions {
            vehicle: VehicleId::new("ugv-1").unwrap(),
            settings: VehicleSettings::default(),
            clock_offset_ns: None,
        }
    }

    /// A sentence with its checksum and line end.
    fn s(data: &str) -> String {
        format!("${data}*{:02X}\r\n", checksum(data.as_bytes()))
    }

    fn read(text: &[u8]) -> (Vec<Record>, Summary) {
        let mut reader = NmeaReader::from_reader(text, &options());
        let records: Vec<_> = reader.by_ref().collect();
        (records, reader.summary().clone())
    }

    fn geo(record: &Record) -> &Geo {
        match record {
            Record::Message(Message::Geo(g)) => g,
            other => panic!("not a geo: {other:?}"),
        }
    }

    fn reasons(records: &[Record]) -> Vec<&'static str> {
        records
            .iter()
            .map(|r| match r {
                Record::Bad(b) => b.reason,
                _ => "geo",
            })
            .collect()
    }

    fn utc(y: i64, mo: u32, d: u32, h: u32, mi: u32, s: u32) -> i128 {
        i128::from(unix_s_of(y, mo, d, h, mi, s)) * NS
    }

    #[test]
    fn gga_dated_by_rmc_any_talker_with_and_without_separation() {
        let text = [
            s("GPRMC,202640.00,A,3127.60000,N,10440.80000,E,0.0,0.0,280526,,,A"),
            s("GNGGA,202640.25,3127.60000,N,10440.80000,E,1,12,0.8,551.500,M,-31.500,M,,"),
            s("BDGGA,202641.00,3127.60000,S,10440.80000,W,2,12,0.8,500.0,M,,M,,"),
            s("GPGSV,3,1,12,01,40,083,46"),
            s("PUBX,00,1"),
        ]
        .concat();
        let (records, summary) = read(text.as_bytes());
        assert_eq!(reasons(&records), ["geo", "geo"]);
        let a = geo(&records[0]);
        assert_eq!(
            a.stamp_ns,
            (utc(2026, 5, 28, 20, 26, 40) + NS / 4 + 18 * NS) as u64
        );
        assert!((a.lat_deg - (31.0 + 27.6 / 60.0)).abs() < 1e-12);
        assert!((a.lon_deg - (104.0 + 40.8 / 60.0)).abs() < 1e-12);
        assert_eq!(a.alt_m, 551.5 - 31.5);
        let b = geo(&records[1]);
        assert!(b.lat_deg < 0.0 && b.lon_deg < 0.0);
        let n = egm96_undulation_m(b.lat_deg, b.lon_deg);
        assert!((b.alt_m - 500.0 - n).abs() < 1e-9);
        assert_eq!(summary.ignored.get("GSV"), Some(&1));
        assert_eq!(summary.ignored.get("proprietary"), Some(&1));
        assert!(summary.stopped_early.is_none());
    }

    #[test]
    fn gga_before_the_first_rmc_waits_within_bounds() {
        let mut lines = vec![];
        // 70 GGA at 10 Hz before any RMC: beyond 2 s (20) the oldest are refused.
        for k in 0..70u32 {
            let t = format!("2359{:02}.{}", 30 + k / 10, k % 10);
            lines.push(s(&format!(
                "GPGGA,{t},0100.0,N,00200.0,E,1,8,1.0,10.0,M,5.0,M,,"
            )));
        }
        lines.push(s("GPRMC,235937.00,A,0100.0,N,00200.0,E,0,0,311226,,"));
        let (records, _) = read(lines.concat().as_bytes());
        let r = reasons(&records);
        let refused = r.iter().filter(|&&x| x == "no_date").count();
        assert_eq!(r.len(), 70);
        assert!((48..=50).contains(&refused), "{refused}");
        let last = geo(records.last().unwrap());
        assert_eq!(
            last.stamp_ns,
            (utc(2026, 12, 31, 23, 59, 36) + 9 * NS / 10 + 18 * NS) as u64
        );

        // No RMC at all: every GGA is refused and the note says what to log.
        let text = s("GPGGA,000000,0100.0,N,00200.0,E,1,8,1.0,10.0,M,5.0,M,,");
        let (records, summary) = read(text.as_bytes());
        assert_eq!(reasons(&records), ["no_date"]);
        assert!(summary.notes.iter().any(|n| n.contains("RMC")));
    }

    #[test]
    fn midnight_rolls_the_day_over_without_a_new_rmc_and_back() {
        let text = [
            s("GPRMC,235959.50,A,0100.0,N,00200.0,E,0,0,311226,,"),
            s("GPGGA,235959.50,0100.0,N,00200.0,E,1,8,1.0,10.0,M,5.0,M,,"),
            s("GPGGA,000000.00,0100.0,N,00200.0,E,1,8,1.0,10.0,M,5.0,M,,"),
            s("GPGGA,000000.50,0100.0,N,00200.0,E,1,8,1.0,10.0,M,5.0,M,,"),
            // An RMC just after midnight, then a GGA of the epoch before it.
            s("GPRMC,000001.00,A,0100.0,N,00200.0,E,0,0,010127,,"),
            s("GPGGA,235959.90,0100.0,N,00200.0,E,1,8,1.0,10.0,M,5.0,M,,"),
        ]
        .concat();
        let (records, _) = read(text.as_bytes());
        let stamps: Vec<_> = records.iter().map(|r| geo(r).stamp_ns).collect();
        let midnight = utc(2027, 1, 1, 0, 0, 0) + 18 * NS;
        assert_eq!(
            stamps,
            [
                (midnight - NS / 2) as u64,
                midnight as u64,
                (midnight + NS / 2) as u64,
                (midnight - NS / 10) as u64,
            ]
        );
    }

    #[test]
    fn bad_sentences_are_refused_by_name() {
        let good = "GPGGA,000000,0100.0,N,00200.0,E,1,8,1.0,10.0,M,5.0,M,,";
        let mut wrong = s(good);
        wrong.replace_range(wrong.len() - 4..wrong.len() - 2, "00");
        let long = s(&format!(
            "GPGGA,000000.{},0100.0,N,00200.0,E,1,8,1.0,10.0,M,5.0,M,,",
            "0".repeat(30)
        ));
        let text = [
            s("GPRMC,000000,A,0100.0,N,00200.0,E,0,0,010126,,"),
            wrong,
            format!("${good}\r\n"),
            format!("${good}*4\r\n"),
            long,
            "$GPGGA,00\u{e9}000,0100.0,N*00\r\n".to_string(),
            "GPGGA,000000\r\n".to_string(),
            s("GPGGA,000000,0100.0,N,00200.0,E,0,8,1.0,10.0,M,5.0,M,,"),
            s("GPGGA,000000,0100.0,N,00200.0,E,6,8,1.0,10.0,M,5.0,M,,"),
            s("GPGGA,000000,,,,,1,8,1.0,10.0,M,5.0,M,,"),
            s("GPGGA,000000,0160.0,N,00200.0,E,1,8,1.0,10.0,M,5.0,M,,"),
            s("GPGGA,000000,0100.0,X,00200.0,E,1,8,1.0,10.0,M,5.0,M,,"),
            s("GPGGA,000000,0100.0,N,00200.0,E,1,8,1.0,,M,5.0,M,,"),
            s("GPGGA,000000,0100.0,N,00200.0,E,1,8,1.0,10.0,F,5.0,M,,"),
            s("GPGGA,000000,0100.0,N,00200.0,E,1,8,1.0,10.0,M,x,M,,"),
            s("GPGGA,250000,0100.0,N,00200.0,E,1,8,1.0,10.0,M,5.0,M,,"),
            s("GPGGA,000000,0100.0,N"),
            s("GPRMC,000000,A,0100.0,N,00200.0,E,0,0,320126,,"),
            s("gpGGA,000000"),
            s("GPRMC,000000,V,,,,,,,,,"),
            "\r\n".to_string(),
            s(good),
        ]
        .concat();
        let (records, summary) = read(text.as_bytes());
        assert_eq!(
            reasons(&records),
            [
                "checksum",
                "no_checksum",
                "no_checksum",
                "too_long",
                "not_ascii",
                "not_a_sentence",
                "no_fix",
                "not_a_gnss_fix",
                "no_position",
                "bad_position",
                "bad_position",
                "no_altitude",
                "bad_altitude",
                "bad_geoid_separation",
                "bad_time",
                "short_sentence",
                "bad_date",
                "bad_address",
                "geo",
            ]
        );
        let lines: Vec<_> = records
            .iter()
            .map(|r| match r {
                Record::Bad(b) => b.line.unwrap(),
                _ => 0,
            })
            .collect();
        assert_eq!(lines[0], 2);
        assert_eq!(lines[17], 19);
        assert_eq!(summary.ignored.get("RMC status V"), Some(&1));
        // Offsets are each line's first byte.
        if let Record::Bad(b) = &records[1] {
            assert!(
                text.as_bytes()[b.offset as usize..].starts_with(format!("${good}\r").as_bytes())
            );
        }
    }

    #[test]
    fn exactly_82_bytes_pass_and_83_do_not() {
        let base = "GPGGA,000000.0,0100.0000000,N,00200.0000000,E,1,08,1.0,10.000,M,5.000,M,,";
        let rmc = s("GPRMC,000000,A,0100.0,N,00200.0,E,0,0,010126,,");
        let pad = 82 - s(base).len();
        let fits = s(&base.replace("000000.0", &format!("000000.0{}", "0".repeat(pad))));
        assert_eq!(fits.len(), 82);
        let over = s(&base.replace("000000.0", &format!("000000.0{}", "0".repeat(pad + 1))));
        let (records, _) = read(format!("{rmc}{fits}{over}").as_bytes());
        assert_eq!(reasons(&records), ["geo", "too_long"]);
    }

    #[test]
    fn endless_lines_truncation_and_garbage_never_panic_and_stay_bounded() {
        let rmc = s("GPRMC,000000,A,0100.0,N,00200.0,E,0,0,010126,,");
        let gga = s("GPGGA,000000,0100.0,N,00200.0,E,1,8,1.0,10.0,M,5.0,M,,");
        let mut text = rmc.clone().into_bytes();
        text.extend(std::iter::repeat_n(b'$', 1_000_000));
        text.push(b'\n');
        text.extend(gga.as_bytes());
        let mut reader = NmeaReader::from_reader(&text[..], &options());
        let records: Vec<_> = reader.by_ref().collect();
        assert_eq!(reasons(&records), ["too_long", "geo"]);
        assert!(reader.line.capacity() <= 2 * LINE_KEEP);

        let full = format!("{rmc}{gga}");
        for n in 0..full.len() {
            let (records, summary) = read(&full.as_bytes()[..n]);
            if n < full.len() - 2 && n > rmc.len() {
                assert!(summary.stopped_early.is_some(), "{n}");
                assert!(records.iter().all(|r| matches!(r, Record::Bad(_))));
            }
        }
        let junk: Vec<u8> = (0..200_000u32)
            .map(|i| (i.wrapping_mul(2_654_435_761) >> 11) as u8)
            .collect();
        let (records, _) = read(&junk);
        assert!(records.iter().all(|r| matches!(r, Record::Bad(_))));
    }

    #[test]
    fn detection() {
        assert!(is_nmea(b"$GPGGA,000000,"));
        assert!(is_nmea(b"1,E*3F\r\n$GNRMC,1"));
        assert!(!is_nmea(b"\x00\x01\n$GPGGA,"));
        assert!(!is_nmea(b"<?xml version=\"1.0\"?><gpx>"));
        assert!(!is_nmea(b"$gpgga,"));
        assert!(!is_nmea(b""));
    }

    #[test]
    fn fields_parse_exactly() {
        assert_eq!(
            time_of_day_ns(b"235959.123456789"),
            Some(86_399 * NS + 123_456_789)
        );
        assert_eq!(time_of_day_ns(b"000000"), Some(0));
        for bad in [&b"2400000"[..], b"12345", b"120000.", b"126000", b"12000a"] {
            assert_eq!(time_of_day_ns(bad), None, "{bad:?}");
        }
        assert_eq!(
            angle(b"8959.9999", b"N", b'N', b'S', 90.0),
            Some(89.0 + 59.9999 / 60.0)
        );
        assert_eq!(
            angle(b"17959.5", b"W", b'E', b'W', 180.0),
            Some(-(179.0 + 59.5 / 60.0))
        );
        assert_eq!(angle(b"9100.0", b"N", b'N', b'S', 90.0), None);
        assert_eq!(angle(b"59.0", b"N", b'N', b'S', 90.0), None);
        assert_eq!(angle(b"-100.0", b"N", b'N', b'S', 90.0), None);
    }
}
