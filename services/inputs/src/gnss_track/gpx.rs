//! GPX 1.1 (<https://www.topografix.com/GPX/1/1/>, schema gpx.xsd; GPX 1.0's `trkpt` is
//! read alike): every track point `trkpt` (`wptType`) becomes one geo message.
//!
//! | GPX | log format v1 |
//! |---|---|
//! | `trkpt@lat`, `trkpt@lon` (decimal degrees, WGS84) | `lat_deg`, `lon_deg` |
//! | `ele` ("Elevation (in meters) of the point", above mean sea level) + `geoidheight` ("Height (in meters) of geoid (mean sea level) above WGS84 earth ellipsoid. As defined in NMEA GGA message.") | `alt_m` = `ele` + `geoidheight`, else `ele` + EGM96 |
//! | `time` (xsd:dateTime, "in Univeral Coordinated Time (UTC), not local time"; `Z`, an offset, or none = UTC; fractions kept to the ns) | `stamp_ns` = GNSS time of it |
//! | `fix` = `none` | refused (`no_fix`) |
//! | `hdop`, `vdop`, `pdop` | not mapped: dilutions, not metres |
//!
//! `wpt` (waypoints) and `rtept` (route points) are the same XML type but not the logger's
//! fixes (marked or planned points): they are counted in `ignored`, not handed over.
//!
//! The XML is cut into tokens by [`super::xml`], a tokenizer of XML's markup that reads
//! into one fixed buffer and hands each token out as a slice of it (`quick-xml`'s general
//! event reader alone was slower than the 1 M points/s this reader is held to; the `gpx`
//! crate builds the whole document in memory). A token longer than [`MAX_TOKEN_BYTES`] —
//! a run of binary junk without a `<`, a tag that never closes — stops reading there
//! ([`Summary::stopped_early`]) instead of growing a buffer. End tags are not matched
//! against their start tags (a stack of open names would grow with hostile nesting); a
//! depth counter takes its place.

use std::fs::File;
use std::io::{BufRead, BufReader};
use std::path::Path;

use super::xml::{Token, Tokenizer, XmlError, attributes, find, local_name, trim};
use super::{Fix, NS, Stamper, count_ignored, decimal, decimal_bytes, fraction_ns, geo_of};
use crate::clock::unix_s_of;
use crate::source::{Bad, OpenError, Record, Summary};
use crate::vehicle::ReadOptions;

pub use super::xml::MAX_TOKEN_BYTES;

/// Longest text kept for one field of a point (`ele`, `time`, …), bytes.
const MAX_FIELD_BYTES: usize = 128;

/// Whether `head` (the file's first bytes) starts an XML document with a `<gpx` root:
/// after an optional byte-order mark and white space, a `<`, and `<gpx` (or a prefixed
/// `:gpx`) within the head.
pub fn is_gpx(head: &[u8]) -> bool {
    let head = head.strip_prefix(b"\xef\xbb\xbf").unwrap_or(head);
    let start = head.iter().position(|b| !b.is_ascii_whitespace());
    if start.and_then(|i| head.get(i)) != Some(&b'<') {
        return false;
    }
    head.windows(5).any(|w| {
        (w.starts_with(b"<gpx") || w.starts_with(b":gpx"))
            && matches!(w.get(4), Some(b' ' | b'\t' | b'\r' | b'\n' | b'>'))
    })
}

/// Opens a GPX file for reading; [`OpenError::NotThisFormat`] unless [`is_gpx`] holds for
/// its first KiB.
pub fn open_gpx(path: &Path, options: &ReadOptions) -> Result<GpxReader, OpenError> {
    let file = File::open(path).map_err(|e| OpenError::io(path, e))?;
    let mut read = BufReader::with_capacity(64 * 1024, file);
    let head = read.fill_buf().map_err(|e| OpenError::io(path, e))?;
    let head = head.get(..head.len().min(1024)).unwrap_or(head);
    if !is_gpx(head) {
        return Err(OpenError::NotThisFormat {
            path: path.to_path_buf(),
            format: "GPX",
            why: "no XML document with a <gpx> root element at its start".to_string(),
        });
    }
    Ok(GpxReader::from_reader(read, options))
}

/// The fields of a point read by name (children of the point element).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Field {
    Ele = 0,
    Time = 1,
    GeoidHeight = 2,
    Fix = 3,
}

impl Field {
    fn of(name: &[u8]) -> Option<Self> {
        match name {
            b"ele" => Some(Self::Ele),
            b"time" => Some(Self::Time),
            b"geoidheight" => Some(Self::GeoidHeight),
            b"fix" => Some(Self::Fix),
            _ => None,
        }
    }
}

/// A point's lat/lon, or the reason and detail they were refused.
type Coords = Result<(f64, f64), (&'static str, String)>;

/// The track point being read.
#[derive(Debug, Default)]
struct Point {
    offset: u64,
    depth: u64,
    coords: Option<Coords>,
}

/// What the reader holds between tokens (apart from the tokenizer and its buffer).
struct State {
    options: ReadOptions,
    summary: Summary,
    depth: u64,
    root_seen: bool,
    point: Option<Point>,
    /// The field being read, and its depth.
    field: Option<(Field, u64)>,
    /// The fields' text as read (every piece UTF-8, so the whole is too).
    values: [Vec<u8>; 4],
    present: [bool; 4],
    /// A field's text that could not be kept (not UTF-8, an entity, too long).
    field_bad: Option<&'static str>,
    points: u64,
    dops_seen: bool,
    done: bool,
    stamper: Stamper,
    geoid: crate::geoid::GeoidGrid,
}

/// A streaming GPX reader: an iterator of [`Record`]s (geo messages of the vehicle, bad
/// points) in file order, then [`GpxReader::summary`].
pub struct GpxReader<R: BufRead = BufReader<File>> {
    xml: Tokenizer<R>,
    state: State,
}

impl<R: BufRead> GpxReader<R> {
    /// Reads GPX from `read` (no format check: [`open_gpx`] makes it).
    pub fn from_reader(read: R, options: &ReadOptions) -> Self {
        let summary = Summary {
            clock: Some(match options.clock_offset_ns {
                Some(offset) => format!(
                    "GPX <time> (UTC) plus the given offset of {} s",
                    offset as f64 / NS as f64
                ),
                None => "GPX <time> (UTC) to GNSS time by the leap-second table".to_string(),
            }),
            ..Summary::default()
        };
        Self {
            xml: Tokenizer::new(read),
            state: State {
                options: options.clone(),
                summary,
                depth: 0,
                root_seen: false,
                point: None,
                field: None,
                values: Default::default(),
                present: [false; 4],
                field_bad: None,
                points: 0,
                dops_seen: false,
                done: false,
                stamper: Stamper::default(),
                geoid: crate::geoid::GeoidGrid::new(),
            },
        }
    }

    /// What was read (complete once the iterator has returned `None`).
    pub fn summary(&self) -> &Summary {
        &self.state.summary
    }
}

impl<R: BufRead> Iterator for GpxReader<R> {
    type Item = Record;

    fn next(&mut self) -> Option<Record> {
        loop {
            if self.state.done {
                return None;
            }
            let at = self.xml.position();
            let record = match self.xml.next_token() {
                Err(XmlError::Truncated) => self.state.eof(at),
                Err(e) => Some(
                    self.state
                        .stop(at, "xml", format!("not well-formed XML: {e}")),
                ),
                Ok(None) => self.state.eof(at),
                Ok(Some((
                    at,
                    Token::Start {
                        name,
                        attributes,
                        empty,
                    },
                ))) => {
                    self.state.depth += 1;
                    let started = self.state.start(local_name(name), attributes, at);
                    if empty {
                        let ended = self.state.end();
                        self.state.depth -= 1;
                        started.or(ended)
                    } else {
                        started
                    }
                }
                Ok(Some((_, Token::End))) => {
                    let ended = self.state.end();
                    self.state.depth = self.state.depth.saturating_sub(1);
                    ended
                }
                // Text is looked at only inside a field: the white space between elements
                // costs nothing.
                Ok(Some((_, Token::Text(text)))) if self.state.field.is_some() => {
                    let text = trim(text);
                    if find(text, 0, [b'&'; 3]).is_some() {
                        self.state.field_bad = Some("an entity reference");
                    } else if !text.is_empty() {
                        self.state.text(text);
                    }
                    None
                }
                Ok(Some((_, Token::CData(text)))) if self.state.field.is_some() => {
                    self.state.text(trim(text));
                    None
                }
                Ok(Some((_, Token::Text(_) | Token::CData(_) | Token::Skipped))) => None,
            };
            if let Some(record) = record {
                self.state.summary.count(&record);
                return Some(record);
            }
        }
    }
}

impl State {
    /// An element `name` (its local name) opens at depth `self.depth`; `attributes` as
    /// its tag has them.
    fn start(&mut self, name: &[u8], attributes: &[u8], at: u64) -> Option<Record> {
        if !self.root_seen {
            self.root_seen = true;
            if name != b"gpx" {
                return Some(self.stop(
                    at,
                    "not_gpx",
                    format!(
                        "the root element is <{}>, not <gpx>",
                        String::from_utf8_lossy(name.get(..name.len().min(40)).unwrap_or(name))
                    ),
                ));
            }
            return None;
        }
        if let Some(point) = &self.point {
            if self.depth == point.depth + 1 {
                if let Some(field) = Field::of(name) {
                    self.field = Some((field, self.depth));
                    self.values[field as usize].clear();
                    self.present[field as usize] = true;
                } else if matches!(name, b"hdop" | b"vdop" | b"pdop") {
                    self.dops_seen = true;
                }
            }
            return None;
        }
        match name {
            b"trkpt" => {
                self.points += 1;
                self.present = [false; 4];
                self.field_bad = None;
                self.point = Some(Point {
                    offset: at,
                    depth: self.depth,
                    coords: Some(coords(attributes)),
                });
            }
            b"wpt" | b"rtept" => count_ignored(
                &mut self.summary,
                if name == b"wpt" { "wpt" } else { "rtept" },
            ),
            _ => {}
        }
        None
    }

    /// The element at `self.depth` closes.
    fn end(&mut self) -> Option<Record> {
        if let Some((_, depth)) = self.field
            && depth == self.depth
        {
            self.field = None;
            return None;
        }
        let point = self.point.as_ref()?;
        if point.depth != self.depth {
            return None;
        }
        let point = self.point.take()?;
        Some(self.finish(point))
    }

    /// Text inside the current element, as the file has it.
    fn text(&mut self, text: &[u8]) {
        let Some((field, _)) = self.field else {
            return;
        };
        let value = &mut self.values[field as usize];
        // ASCII (every number and time) needs no decoding to be UTF-8.
        if !text.is_ascii() && std::str::from_utf8(text).is_err() {
            self.field_bad = Some("text that is not UTF-8");
        } else if value.len() + text.len() <= MAX_FIELD_BYTES {
            value.extend_from_slice(text);
        } else {
            self.field_bad = Some("text longer than 128 bytes");
        }
    }

    /// The end of the input.
    fn eof(&mut self, at: u64) -> Option<Record> {
        self.done = true;
        let open = self.point.take();
        if self.depth > 0 {
            self.summary.stopped_early = Some(format!(
                "at byte {at}: the file ends inside {} open element(s) (truncated)",
                self.depth
            ));
        }
        self.notes();
        open.map(|p| {
            Record::Bad(Bad {
                offset: p.offset,
                line: None,
                reason: "truncated",
                detail: "the file ends inside this <trkpt>".to_string(),
            })
        })
    }

    /// Stops reading at `offset` for `reason`.
    fn stop(&mut self, offset: u64, reason: &'static str, detail: String) -> Record {
        self.done = true;
        self.summary.stopped_early = Some(format!("at byte {offset}: {detail}"));
        self.notes();
        Record::Bad(Bad {
            offset,
            line: None,
            reason,
            detail,
        })
    }

    fn notes(&mut self) {
        if self.points == 0 {
            let also = if self.summary.ignored.is_empty() {
                String::new()
            } else {
                " (its waypoints and route points are marked or planned points, not fixes)"
                    .to_string()
            };
            self.summary.notes.push(format!(
                "has no track point <trkpt>{also}: the target's track needs the logger's \
                 recorded track (a <trk> of <trkpt> with <time> and <ele>)"
            ));
        }
        if self.dops_seen {
            self.summary.notes.push(
                "its hdop/vdop/pdop are dilutions of precision, not metres: the fixes carry \
                 no accuracy and the calibration's default_position_sigma_m applies"
                    .to_string(),
            );
        }
    }

    /// The point closes: its record.
    fn finish(&mut self, point: Point) -> Record {
        let bad = |reason: &'static str, detail: String| {
            Record::Bad(Bad {
                offset: point.offset,
                line: None,
                reason,
                detail,
            })
        };
        if let Some(why) = self.field_bad {
            return bad("bad_field", format!("a field of this <trkpt> has {why}"));
        }
        let (lat_deg, lon_deg) = match point.coords {
            Some(Ok(c)) => c,
            Some(Err((reason, detail))) => return bad(reason, detail),
            None => return bad("no_position", "no lat/lon".to_string()),
        };
        let value = |f: Field| self.present[f as usize].then(|| trim_str(&self.values[f as usize]));
        let show = String::from_utf8_lossy;
        if value(Field::Fix) == Some(&b"none"[..]) {
            return bad("no_fix", "<fix>none</fix>".to_string());
        }
        let Some(time) = value(Field::Time) else {
            return bad("no_time", "this <trkpt> has no <time>".to_string());
        };
        let Some(utc_ns) = date_time_of(time) else {
            return bad(
                "bad_time",
                format!("<time>{}</time> is not an xsd:dateTime", show(time)),
            );
        };
        let Some(ele) = value(Field::Ele) else {
            return bad("no_ele", "this <trkpt> has no <ele>".to_string());
        };
        let Some(amsl_m) = decimal_bytes(ele) else {
            return bad(
                "bad_ele",
                format!("<ele>{}</ele> is not a number", show(ele)),
            );
        };
        let geoid_m = match value(Field::GeoidHeight) {
            None => None,
            Some(text) => match decimal_bytes(text) {
                Some(n) => Some(n),
                None => {
                    return bad(
                        "bad_geoidheight",
                        format!("<geoidheight>{}</geoidheight> is not a number", show(text)),
                    );
                }
            },
        };
        let fix = Fix {
            utc_ns,
            lat_deg,
            lon_deg,
            amsl_m,
            geoid_m,
        };
        match geo_of(
            fix,
            &self.options.vehicle,
            &self.options,
            &mut self.stamper,
            &mut self.geoid,
            point.offset,
            None,
        ) {
            Ok(m) => Record::Message(m),
            Err(b) => Record::Bad(b),
        }
    }
}

/// The `lat` and `lon` attributes of a point.
fn coords(raw: &[u8]) -> Coords {
    let (mut lat, mut lon) = (None, None);
    for attribute in attributes(raw) {
        let (name, value) = attribute.map_err(|e| ("bad_attribute", e.to_string()))?;
        let slot = match local_name(name) {
            b"lat" => &mut lat,
            b"lon" => &mut lon,
            _ => continue,
        };
        if slot.is_some() {
            return Err(("bad_attribute", "a repeated lat or lon".to_string()));
        }
        // A value that starts and ends with a visible ASCII character has nothing to
        // trim, and one that is not UTF-8 is not a decimal either way.
        let parsed = if starts_and_ends_visible(value) {
            decimal_bytes(value)
        } else {
            decimal(std::str::from_utf8(value).unwrap_or("").trim())
        };
        *slot = Some(parsed.ok_or_else(|| {
            let text = std::str::from_utf8(value).unwrap_or("");
            (
                "bad_position",
                format!(
                    "lat/lon {:?} is not a number",
                    text.get(..text.len().min(40)).unwrap_or("")
                ),
            )
        })?);
    }
    match (lat, lon) {
        (Some(lat), Some(lon)) => Ok((lat, lon)),
        _ => Err(("no_position", "this <trkpt> lacks lat or lon".to_string())),
    }
}

/// Whether `b` is non-empty and its first and last bytes are visible ASCII characters:
/// then neither end is white space of any kind (Unicode's white space outside ASCII is
/// multi-byte, made of bytes ≥ 0x80).
fn starts_and_ends_visible(b: &[u8]) -> bool {
    matches!((b.first(), b.last()), (Some(f), Some(l)) if f.is_ascii_graphic() && l.is_ascii_graphic())
}

/// `b` (UTF-8) without leading and trailing white space as [`str::trim`] takes it off.
fn trim_str(b: &[u8]) -> &[u8] {
    if starts_and_ends_visible(b) {
        return b;
    }
    match std::str::from_utf8(b) {
        Ok(text) => text.trim().as_bytes(),
        Err(_) => b,
    }
}

/// Days in `month` (1–12) of `year` in the proleptic Gregorian calendar.
fn days_in_month(year: i64, month: u32) -> u32 {
    match month {
        2 if year % 4 == 0 && (year % 100 != 0 || year % 400 == 0) => 29,
        2 => 28,
        4 | 6 | 9 | 11 => 30,
        _ => 31,
    }
}

/// UTC ns since the Unix epoch of an xsd:dateTime `YYYY-MM-DDThh:mm:ss[.s…][Z|±hh:mm]`
/// (no zone: UTC, as GPX requires). Fractions are kept to the nanosecond; second 60 (a
/// leap second) is taken as the next minute's 0.
pub fn parse_date_time(text: &str) -> Option<i128> {
    date_time_of(text.as_bytes())
}

/// [`parse_date_time`] of the bytes of a field (`None` unless they are one).
fn date_time_of(b: &[u8]) -> Option<i128> {
    let num = |range: std::ops::Range<usize>| -> Option<u32> {
        let digits = b.get(range)?;
        if !digits.iter().all(u8::is_ascii_digit) {
            return None;
        }
        Some(
            digits
                .iter()
                .fold(0u32, |n, d| n * 10 + u32::from(d - b'0')),
        )
    };
    let sep = |i: usize, c: u8| b.get(i) == Some(&c);
    if !(sep(4, b'-') && sep(7, b'-') && sep(10, b'T') && sep(13, b':') && sep(16, b':')) {
        return None;
    }
    let (year, month, day) = (num(0..4)?, num(5..7)?, num(8..10)?);
    let (hour, minute, second) = (num(11..13)?, num(14..16)?, num(17..19)?);
    if !(1..=12).contains(&month) || hour > 23 || minute > 59 || second > 60 {
        return None;
    }
    let year = i64::from(year);
    if day == 0 || day > days_in_month(year, month) {
        return None;
    }
    let mut rest = b.get(19..)?;
    let mut fraction = 0;
    if let Some(after) = rest.strip_prefix(b".") {
        let n = after.iter().take_while(|c| c.is_ascii_digit()).count();
        if n == 0 || n > 30 {
            return None;
        }
        fraction = fraction_ns(after.get(..n)?)?;
        rest = after.get(n..)?;
    }
    let zone_s: i64 = match rest {
        b"" | b"Z" => 0,
        [sign @ (b'+' | b'-'), h1, h2, b':', m1, m2] => {
            let digit = |c: &u8| c.is_ascii_digit().then(|| i64::from(c - b'0'));
            let (h, m) = (digit(h1)? * 10 + digit(h2)?, digit(m1)? * 10 + digit(m2)?);
            if h > 14 || m > 59 {
                return None;
            }
            let s = h * 3600 + m * 60;
            if *sign == b'+' { s } else { -s }
        }
        _ => return None,
    };
    let unix_s = unix_s_of(year, month, day, hour, minute, second) - zone_s;
    Some(i128::from(unix_s) * NS + fraction)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vehicle::{VehicleSettings, egm96_undulation_m};
    use boresight_schemas::{Message, VehicleId};

    fn options() -> ReadOptions {
        ReadOptions {
            vehicle: VehicleId::new("ugv-1").unwrap(),
            settings: VehicleSettings::default(),
            clock_offset_ns: None,
        }
    }

    fn read(text: &[u8]) -> (Vec<Record>, Summary) {
        let mut reader = GpxReader::from_reader(text, &options());
        let records: Vec<_> = reader.by_ref().collect();
        (records, reader.summary().clone())
    }

    fn geo(record: &Record) -> &boresight_schemas::Geo {
        match record {
            Record::Message(Message::Geo(g)) => g,
            other => panic!("not a geo: {other:?}"),
        }
    }

    fn bad(record: &Record) -> &Bad {
        match record {
            Record::Bad(b) => b,
            other => panic!("not bad: {other:?}"),
        }
    }

    const HEAD: &str = "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n<gpx version=\"1.1\" \
        creator=\"test\" xmlns=\"http://www.topografix.com/GPX/1/1\"><trk><trkseg>\n";
    const TAIL: &str = "</trkseg></trk></gpx>\n";

    fn doc(points: &str) -> Vec<u8> {
        format!("{HEAD}{points}{TAIL}").into_bytes()
    }

    #[test]
    fn a_point_with_and_one_without_geoidheight() {
        let text = doc("<trkpt lat=\"31.46\" lon=\"104.68\"><ele>520.25</ele>\
             <time>2026-05-28T20:26:40.125Z</time><geoidheight>-31.5</geoidheight>\
             <hdop>0.8</hdop></trkpt>\n\
             <trkpt lon=\"104.681\" lat=\"-31.461\"><time>2026-05-28T22:26:41+02:00</time>\
             <ele>500</ele><extensions><ele>1</ele></extensions></trkpt>\n");
        let (records, summary) = read(&text);
        assert_eq!(records.len(), 2, "{records:?}");
        let a = geo(&records[0]);
        assert_eq!((a.lat_deg, a.lon_deg), (31.46, 104.68));
        assert_eq!(a.alt_m, 520.25 - 31.5);
        let utc = i128::from(unix_s_of(2026, 5, 28, 20, 26, 40)) * NS + 125_000_000;
        assert_eq!(a.stamp_ns, (utc + 18 * NS) as u64);
        assert_eq!((a.h_acc_m, a.v_acc_m, a.vel_ned_mps), (None, None, None));
        let b = geo(&records[1]);
        assert_eq!((b.lat_deg, b.lon_deg), (-31.461, 104.681));
        // EGM96 through the reader's grid: within its bound of the exact series.
        let n = egm96_undulation_m(-31.461, 104.681);
        assert!((b.alt_m - 500.0 - n).abs() < crate::geoid::MAX_ERROR_M);
        assert_eq!(
            b.stamp_ns,
            (utc - NS / 8 + 19 * NS) as u64,
            "+02:00 taken off"
        );
        assert_eq!(summary.messages.get("geo"), Some(&2));
        assert!(summary.stopped_early.is_none());
        assert!(
            summary.notes.iter().any(|n| n.contains("hdop")),
            "{summary:?}"
        );
    }

    #[test]
    fn the_given_clock_offset_replaces_the_leap_seconds() {
        let text =
            doc("<trkpt lat=\"1\" lon=\"2\"><ele>3</ele><time>2026-01-01T00:00:00Z</time></trkpt>");
        let mut opts = options();
        opts.clock_offset_ns = Some(5 * NS);
        let records: Vec<_> = GpxReader::from_reader(&text[..], &opts).collect();
        let utc = i128::from(unix_s_of(2026, 1, 1, 0, 0, 0)) * NS;
        assert_eq!(geo(&records[0]).stamp_ns, (utc + 5 * NS) as u64);
    }

    #[test]
    fn points_without_time_or_ele_and_bad_values_are_bad_with_reasons() {
        let text = doc("<trkpt lat=\"1\" lon=\"2\"><ele>3</ele></trkpt>\
             <trkpt lat=\"1\" lon=\"2\"><time>2026-01-01T00:00:00Z</time></trkpt>\
             <trkpt lat=\"1\" lon=\"2\"/>\
             <trkpt lat=\"x\" lon=\"2\"><ele>3</ele><time>2026-01-01T00:00:00Z</time></trkpt>\
             <trkpt lat=\"1\"><ele>3</ele><time>2026-01-01T00:00:00Z</time></trkpt>\
             <trkpt lat=\"1\" lon=\"2\"><ele>3</ele><time>2026-02-30T00:00:00Z</time></trkpt>\
             <trkpt lat=\"1\" lon=\"2\"><ele>3 m</ele><time>2026-01-01T00:00:00Z</time></trkpt>\
             <trkpt lat=\"91\" lon=\"2\"><ele>3</ele><time>2026-01-01T00:00:00Z</time></trkpt>\
             <trkpt lat=\"1\" lon=\"2\"><ele>3</ele><time>2026-01-01T00:00:00Z</time><fix>none</fix></trkpt>\
             <trkpt lat=\"1\" lon=\"2\"><ele>&amp;</ele><time>2026-01-01T00:00:00Z</time></trkpt>\
             <trkpt lat=\"1\" lon=\"2\"><ele>3</ele><time>2026-01-01T00:00:00Z</time><geoidheight>n</geoidheight></trkpt>\
             <trkpt lat=\"1\" lon=\"2\" lat=\"3\"><ele>3</ele><time>2026-01-01T00:00:00Z</time></trkpt>\
             <wpt lat=\"1\" lon=\"2\"><ele>3</ele><time>2026-01-01T00:00:00Z</time></wpt>");
        let (records, summary) = read(&text);
        let reasons: Vec<_> = records.iter().map(|r| bad(r).reason).collect();
        assert_eq!(
            reasons,
            [
                "no_time",
                "no_ele",
                "no_time",
                "bad_position",
                "no_position",
                "bad_time",
                "bad_ele",
                "invalid_fix",
                "no_fix",
                "bad_field",
                "bad_geoidheight",
                "bad_attribute"
            ]
        );
        // Offsets point at each point's `<`.
        for r in &records {
            let at = bad(r).offset as usize;
            assert!(text[at..].starts_with(b"<trkpt"), "{r:?}");
        }
        assert_eq!(summary.bad.values().sum::<u64>(), 12);
        assert_eq!(summary.ignored.get("wpt"), Some(&1));
    }

    /// A field's text in pieces (text, CDATA, a comment between) is joined; its ends are
    /// trimmed as `str::trim` does (Unicode white space, vertical tab); an attribute's
    /// value alike; non-UTF-8 and over-long text is refused.
    #[test]
    fn field_text_in_pieces_and_white_space_of_any_kind() {
        let points = "<trkpt lat=\" 1.5\t\" lon=\"\u{a0}2\u{2003}\"><ele> <![CDATA[52]]>0<!-- -->.5 </ele>\
             <time>\u{a0}2026-01-01T00:00:00Z\u{2003}</time>\
             <geoidheight>\u{b}<![CDATA[ -3 ]]></geoidheight></trkpt>\
             <trkpt lat=\"1\" lon=\"2\"><ele>3</ele><time>2026-01-01T00:00:00Z</time>\
             <fix>\u{2003}none</fix></trkpt>\
             <trkpt lat=\"1\" lon=\"2\"><ele>3</ele><time>2026-01-01T00:00:00ZZ</time></trkpt>";
        let mut text = doc(points);
        let not_utf8 =
            b"<trkpt lat=\"1\" lon=\"2\"><ele>3\xff</ele><time>2026-01-01T00:00:00Z</time></trkpt>";
        let long = format!(
            "<trkpt lat=\"1\" lon=\"2\"><ele>{}</ele><time>2026-01-01T00:00:00Z</time></trkpt>",
            "1".repeat(MAX_FIELD_BYTES + 1)
        );
        let bad_lat =
            b"<trkpt lat=\"1\xff\" lon=\"2\"><ele>3</ele><time>2026-01-01T00:00:00Z</time></trkpt>";
        let tail = text.split_off(text.len() - TAIL.len());
        text.extend_from_slice(not_utf8);
        text.extend_from_slice(long.as_bytes());
        text.extend_from_slice(bad_lat);
        text.extend_from_slice(&tail);
        let (records, _) = read(&text);
        assert_eq!(records.len(), 6, "{records:?}");
        let a = geo(&records[0]);
        assert_eq!((a.lat_deg, a.lon_deg, a.alt_m), (1.5, 2.0, 520.5 - 3.0));
        let utc = i128::from(unix_s_of(2026, 1, 1, 0, 0, 0)) * NS;
        assert_eq!(a.stamp_ns, (utc + 18 * NS) as u64);
        assert_eq!(bad(&records[1]).reason, "no_fix");
        let time = bad(&records[2]);
        assert_eq!(time.reason, "bad_time");
        assert!(
            time.detail.contains("<time>2026-01-01T00:00:00ZZ</time>"),
            "{time:?}"
        );
        for (r, why) in records[3..5].iter().zip(["not UTF-8", "longer than 128"]) {
            assert_eq!(bad(r).reason, "bad_field");
            assert!(bad(r).detail.contains(why), "{r:?}");
        }
        let lat = bad(&records[5]);
        assert_eq!(lat.reason, "bad_position");
        assert!(lat.detail.contains("lat/lon \"\""), "{lat:?}");
    }

    #[test]
    fn a_truncated_file_keeps_what_came_before() {
        let full = doc(
            "<trkpt lat=\"1\" lon=\"2\"><ele>3</ele><time>2026-01-01T00:00:00Z</time></trkpt>\
             <trkpt lat=\"1\" lon=\"2\"><ele>3</ele><time>2026-01-01T00:00:01Z</time></trkpt>",
        );
        let cut = full.len() - TAIL.len() - 30;
        let (records, summary) = read(&full[..cut]);
        assert!(matches!(records[0], Record::Message(_)));
        assert_eq!(bad(&records[1]).reason, "truncated");
        assert!(summary.stopped_early.unwrap().contains("truncated"));
        // Every prefix: never a panic, the first point whenever it is complete.
        for n in 0..full.len() {
            let (records, _) = read(&full[..n]);
            assert!(records.len() <= 3);
        }
    }

    #[test]
    fn binary_junk_and_endless_tokens_stop_with_an_offset_and_bounded_memory() {
        let mut text =
            doc("<trkpt lat=\"1\" lon=\"2\"><ele>3</ele><time>2026-01-01T00:00:00Z</time></trkpt>");
        text.truncate(text.len() - TAIL.len());
        let junk_at = text.len();
        text.extend((0..300_000u32).map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8 | 1));
        let (records, summary) = read(&text);
        assert!(matches!(records[0], Record::Message(_)));
        let stop = bad(records.last().unwrap());
        assert!(stop.offset as usize >= junk_at, "{stop:?}");
        assert!(summary.stopped_early.is_some());

        // A text run of 1 MB without a `<`: refused at the token limit.
        let mut text = doc("");
        text.truncate(text.len() - TAIL.len());
        text.extend(std::iter::repeat_n(b'x', 1_000_000));
        let mut reader = GpxReader::from_reader(&text[..], &options());
        let records: Vec<_> = reader.by_ref().collect();
        assert_eq!(bad(&records[0]).reason, "xml");
        assert!(reader.xml.buffer_bytes() <= 2 * MAX_TOKEN_BYTES);

        // Deep nesting keeps only a counter.
        let mut text = doc("");
        text.truncate(text.len() - TAIL.len());
        text.extend(b"<a>".repeat(200_000));
        let (records, summary) = read(&text);
        assert!(records.is_empty());
        assert!(summary.stopped_early.unwrap().contains("200003 open"));
    }

    #[test]
    fn another_root_or_no_track_is_said() {
        let (records, summary) = read(b"<?xml version=\"1.0\"?><kml><trkpt/></kml>");
        assert_eq!(bad(&records[0]).reason, "not_gpx");
        assert!(summary.stopped_early.is_some());
        let (records, summary) = read(
            b"<gpx><rte><rtept lat=\"1\" lon=\"2\"><time>2026-01-01T00:00:00Z</time></rtept></rte></gpx>",
        );
        assert!(records.is_empty());
        assert!(summary.notes[0].contains("no track point"), "{summary:?}");
    }

    #[test]
    fn detection() {
        assert!(is_gpx(HEAD.as_bytes()));
        assert!(is_gpx(b"\xef\xbb\xbf  <gpx:gpx xmlns:gpx=\"x\">"));
        assert!(is_gpx(b"<gpx>"));
        assert!(!is_gpx(b"<?xml version=\"1.0\"?><kml>"));
        assert!(!is_gpx(b"$GPGGA,<gpx>"));
        assert!(!is_gpx(b"<gpxfoo>"));
        assert!(!is_gpx(b""));
    }

    #[test]
    fn days_in_a_month_are_the_civil_calendars() {
        for year in 0..=9999 {
            for month in 1..=12 {
                let next = if month == 12 {
                    (year + 1, 1)
                } else {
                    (year, month + 1)
                };
                let civil = crate::clock::days_from_civil(next.0, next.1, 1)
                    - crate::clock::days_from_civil(year, month, 1);
                assert_eq!(
                    i64::from(days_in_month(year, month)),
                    civil,
                    "{year}-{month}"
                );
            }
        }
    }

    #[test]
    fn date_times() {
        let base = i128::from(unix_s_of(2026, 12, 31, 23, 59, 59)) * NS;
        assert_eq!(parse_date_time("2026-12-31T23:59:59Z"), Some(base));
        assert_eq!(parse_date_time("2026-12-31T23:59:59"), Some(base));
        assert_eq!(
            parse_date_time("2026-12-31T23:59:59.000000001Z"),
            Some(base + 1)
        );
        assert_eq!(
            parse_date_time("2027-01-01T00:59:59.5+01:00"),
            Some(base + NS / 2)
        );
        assert_eq!(parse_date_time("2026-12-31T18:29:59-05:30"), Some(base));
        assert_eq!(
            parse_date_time("2024-02-29T00:00:00Z"),
            Some(i128::from(unix_s_of(2024, 2, 29, 0, 0, 0)) * NS)
        );
        for bad in [
            "2025-02-29T00:00:00Z",
            "2026-13-01T00:00:00Z",
            "2026-01-01T24:00:00Z",
            "2026-01-01 00:00:00Z",
            "2026-01-01T00:00:00.Z",
            "2026-01-01T00:00:00+1:00",
            "2026-01-01T00:00:00z",
            "2026-1-01T00:00:00Z",
            "",
            "2026-01-01T00:00:00Zjunk",
        ] {
            assert_eq!(parse_date_time(bad), None, "{bad}");
        }
    }
}
