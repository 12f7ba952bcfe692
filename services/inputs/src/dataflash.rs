//! ArduPilot DataFlash logs (`.bin`), mapped to log format v1 in GNSS time.
//!
//! # The format
//!
//! A DataFlash log is a sequence of messages, each `0xA3 0x95`, a message id byte, then a
//! payload laid out by the `FMT` message that defined the id. `FMT` (id 128, 89 bytes)
//! defines itself: `Type` (B), `Length` (B, the whole message with its 3 header bytes),
//! `Name` (char\[4\]), `Format` (char\[16\]), `Columns` (char\[64\], comma-separated). The
//! format characters are ArduPilot's (`b B h H i I f d n N Z c C e E L M q Q a`, all
//! little-endian; `c C e E` are integers ×100, `L` latitude/longitude ×10⁷). `FMTU` gives
//! each column a unit id and a multiplier id, `MULT` the multiplier of an id: "this
//! multiplier information applies to the raw value present in the log; any adjustment
//! implied by the format field is ignored" — so a column with a multiplier is raw ×
//! multiplier, one without (old logs, `-`/`?` ids) raw × the format's implied scale.
//!
//! Sources read (ArduPilot/ardupilot on GitHub, read only):
//! - `libraries/AP_Logger/LogStructure.h` @ 001064f4c5d2b5a96d3f2620b4db5098315dcc30
//!   (format characters, `FMT`/`FMTU`/`MULT`, the multiplier rule quoted above);
//! - `libraries/AP_AHRS/LogStructure.h` @ 02b93d5f9790841ea12f441ea6d3b956d984933f
//!   (`ATT` `QffffffB` Roll/Pitch/Yaw in degrees; `POS` `QLLfff` Lat/Lng ×10⁷, Alt AMSL m);
//! - `libraries/AP_GPS/LogStructure.h` @ 07799e6272d085798a8ad6895f0fb5e7a98f5d40
//!   (`GPS` I, Status, GMS = ms of the GPS week, GWk = weeks since 1980-01-06, Lat, Lng,
//!   Alt; `GPA` I, HAcc, VAcc);
//! - `libraries/AP_Mount/LogStructure.h` @ 0e858aa8f0b7d063ce4b175fb22f0e1abfe814a1
//!   (`MNT` `QBfffffffff` TimeUS, I, DRoll, Roll, DPitch, Pitch, DYawB, YawB, DYawE, YawE,
//!   Dist; older firmware names the desired columns DesRoll…, the actual ones alike);
//! - `libraries/AP_Mount/AP_Mount_Backend.cpp` @ 00e29216519072b119c2214516d8e5aa6aabf90e,
//!   `write_log`, and `AP_Mount.cpp`'s `get_attitude_euler`: Roll, Pitch and YawB are
//!   `Quaternion::to_euler` (3-2-1) of the backend's attitude quaternion, whose roll and
//!   pitch are against the horizon and whose yaw is against the vehicle's heading, and
//!   `YawE = wrap_180(YawB + degrees(ahrs yaw))`. So (YawE, Pitch, Roll) are the 3-2-1
//!   angles of `R_cam_ned`.
//!
//! Every column is read by its name in the file's own `FMT`, so logs of other firmware
//! versions (centidegree `ATT`, `GPS`/`GPS2` before the instance column) read alike.
//!
//! The crate `ardupilot-binlog` 0.2.0 was evaluated and not used: an `FMT` whose `Length`
//! is below 3 underflows `Length − 3` (a panic in debug, a near-`usize::MAX` allocation in
//! release), it allocates a `Vec` and a `String` per message, and it skips bad bytes
//! silently, without the byte offsets a [`Bad`] needs.
//!
//! # Mapping
//!
//! | DataFlash | log format v1 |
//! |---|---|
//! | `ATT` Roll, Pitch, Yaw (deg) | `attitude` (rad, yaw wrapped to (−π, π]) |
//! | `POS` Lat, Lng (deg), Alt (m AMSL) | `geo` (ellipsoidal height through EGM96) |
//! | `GPS` (instance `gps_instance`), only when the file has no `POS` | `geo`, `h_acc_m`/`v_acc_m` from `GPA` of the same instance and `TimeUS` |
//! | `MNT` (instance `gimbal_instance`) Roll, Pitch, YawE (deg), a `joint_angles` gimbal | `gimbal`: `R_cam_pod = R_cam_ned · R_body_nedᵀ`, `ATT` slerped at the `MNT` stamp |
//! | `MNT` YawB, Pitch, Roll, a `horizon_stabilised` gimbal with `yaw_frame = "vehicle"` | the reference vehicle's `gimbal` (a [`HorizonSample`]: `R_cam_G`, G level + the heading) |
//! | `MNT` YawE, Pitch, Roll, `yaw_frame = "earth"` | the same, G level + north |
//! | `GPS` GWk, GMS against TimeUS | the clock ([`BootClock`]) |
//!
//! The joint-angle recovery assumes what ArduPilot itself assumes when it composes `MNT`
//! for a gimbal that reports joint angles: the pod base aligned with the body, so that
//! `R_cam_ned = R_cam_pod · R_body_ned`. A horizon-stabilised gimbal needs no recovery:
//! `MNT`'s angles are already against its frame G, so its samples go to
//! [`crate::horizon::References`] as they are. `MNT` carries no device flags, so its yaw
//! frame must be configured (`vehicle` or `earth`): `from_flags` is refused at opening.
//!
//! # Clock
//!
//! `TimeUS` is the autopilot's boot clock. A first pass over the file fits a
//! [`BootClock`] to every `GPS` record of the configured instance with a 3D fix (Status
//! ≥ 3) and a week (GWk ≠ 0): boot µs `TimeUS` against [`gps_week_to_gnss_ns`]`(GWk,
//! GMS)`. ArduPilot stamps `GPS` when it logs it, which lags the fix by the receiver's
//! latency: give `--clock-offset` where that matters. [`ReadOptions::clock_offset_ns`]
//! replaces the fit.
//!
//! # Order
//!
//! Records come in file order, except that a `gimbal` waits (at most
//! [`MAX_PENDING_GIMBALS`] of them) for the first `ATT` at or after its stamp.
//!
//! # Examples
//!
//! ```no_run
//! use boresight_inputs::dataflash;
//! use boresight_inputs::source::Record;
//! use boresight_inputs::vehicle::{GimbalKind, ReadOptions, VehicleSettings};
//! use boresight_schemas::VehicleId;
//!
//! let options = ReadOptions {
//!     vehicle: VehicleId::new("uav-1").unwrap(),
//!     settings: VehicleSettings {
//!         gimbal: Some(GimbalKind::JointAngles),
//!         ..VehicleSettings::default()
//!     },
//!     clock_offset_ns: None,
//! };
//! let mut reader = dataflash::open(std::path::Path::new("flight.bin"), &options)?;
//! for record in reader.by_ref() {
//!     if let Record::Message(message) = record {
//!         println!("{}", message.stamp_ns());
//!     }
//! }
//! println!("{:?}", reader.summary());
//! # Ok::<(), boresight_inputs::source::OpenError>(())
//! ```

use std::collections::VecDeque;
use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

use boresight_engine::rotation::{from_euler_321, to_euler_321, wrap_pi};
use boresight_schemas::{Attitude, Geo, Gimbal, GimbalYaw, Message, VehicleId};
use nalgebra::UnitQuaternion;

use crate::clock::{BootClock, gps_week_to_gnss_ns};
use crate::geoid::GeoidGrid;
use crate::source::{Bad, HorizonSample, OpenError, Record, Summary};
use crate::vehicle::{GimbalKind, ReadOptions};

/// The two bytes every message starts with.
pub const HEAD: [u8; 2] = [0xA3, 0x95];
/// The id of `FMT`.
pub const FMT_ID: u8 = 128;
/// `FMT`'s own length, header included.
const FMT_LEN: usize = 89;
/// Largest number of gimbal records waiting for the `ATT` after them.
pub const MAX_PENDING_GIMBALS: usize = 64;
/// Largest gap between the two `ATT` records a gimbal is interpolated between.
pub const MAX_ATTITUDE_GAP_US: u64 = 500_000;
/// `ATT` records kept for gimbals logged after a later `ATT`.
const ATT_HISTORY: usize = 16;
/// Names of redefined types counted one by one in `ignored`.
const MAX_RETIRED_NAMES: usize = 256;
/// The read window: far more than the longest message (255 bytes).
const WINDOW: usize = 64 * 1024;

/// Whether a file starts like a DataFlash log: the head, then `FMT` defining `FMT`
/// (type 128, length 89).
pub fn is_dataflash(head: &[u8]) -> bool {
    head.get(..5) == Some(&[HEAD[0], HEAD[1], FMT_ID, FMT_ID, FMT_LEN as u8][..])
}

/// Size in bytes of a format character, `None` for one ArduPilot does not define.
fn field_size(c: u8) -> Option<usize> {
    Some(match c {
        b'b' | b'B' | b'M' => 1,
        b'h' | b'H' | b'c' | b'C' => 2,
        b'i' | b'I' | b'e' | b'E' | b'f' | b'L' | b'n' => 4,
        b'q' | b'Q' | b'd' => 8,
        b'N' => 16,
        b'Z' | b'a' => 64,
        _ => return None,
    })
}

/// The scale a format character implies when no multiplier is given.
fn implied_scale(c: u8) -> f64 {
    match c {
        b'c' | b'C' | b'e' | b'E' => 0.01,
        b'L' => 1e-7,
        _ => 1.0,
    }
}

/// The raw number in a column's bytes (`None` for strings and arrays or short bytes).
fn raw_number(c: u8, b: &[u8]) -> Option<f64> {
    fn arr<const N: usize>(b: &[u8]) -> Option<[u8; N]> {
        b.get(..N)?.try_into().ok()
    }
    Some(match c {
        b'b' => f64::from(*b.first()? as i8),
        b'B' | b'M' => f64::from(*b.first()?),
        b'h' | b'c' => f64::from(i16::from_le_bytes(arr(b)?)),
        b'H' | b'C' => f64::from(u16::from_le_bytes(arr(b)?)),
        b'i' | b'e' | b'L' => f64::from(i32::from_le_bytes(arr(b)?)),
        b'I' | b'E' => f64::from(u32::from_le_bytes(arr(b)?)),
        b'f' => f64::from(f32::from_le_bytes(arr(b)?)),
        b'd' => f64::from_le_bytes(arr(b)?),
        b'q' => i64::from_le_bytes(arr(b)?) as f64,
        b'Q' => u64::from_le_bytes(arr(b)?) as f64,
        _ => return None,
    })
}

/// The raw integer in a column's bytes (`None` for floats, strings, arrays).
fn raw_integer(c: u8, b: &[u8]) -> Option<i128> {
    fn arr<const N: usize>(b: &[u8]) -> Option<[u8; N]> {
        b.get(..N)?.try_into().ok()
    }
    Some(match c {
        b'b' => i128::from(*b.first()? as i8),
        b'B' | b'M' => i128::from(*b.first()?),
        b'h' | b'c' => i128::from(i16::from_le_bytes(arr(b)?)),
        b'H' | b'C' => i128::from(u16::from_le_bytes(arr(b)?)),
        b'i' | b'e' | b'L' => i128::from(i32::from_le_bytes(arr(b)?)),
        b'I' | b'E' => i128::from(u32::from_le_bytes(arr(b)?)),
        b'q' => i128::from(i64::from_le_bytes(arr(b)?)),
        b'Q' => i128::from(u64::from_le_bytes(arr(b)?)),
        _ => return None,
    })
}

/// A nul-padded text column.
fn text(b: &[u8]) -> &[u8] {
    let end = b.iter().position(|&c| c == 0).unwrap_or(b.len());
    b.get(..end).unwrap_or(b)
}

/// What the reader does with a message type, from its name.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Role {
    Fmt,
    Fmtu,
    Mult,
    Att,
    Pos,
    /// `GPS` (instance from its `I` column) or `GPS2` (instance 1, older logs).
    Gps(u8),
    /// `GPA` or `GPA2`, as `GPS`.
    Gpa(u8),
    Mnt,
    Other,
}

impl Role {
    fn of(name: &[u8]) -> Self {
        match name {
            b"FMT" => Self::Fmt,
            b"FMTU" => Self::Fmtu,
            b"MULT" => Self::Mult,
            b"ATT" => Self::Att,
            b"POS" => Self::Pos,
            b"GPS" => Self::Gps(0),
            b"GPS2" => Self::Gps(1),
            b"GPA" => Self::Gpa(0),
            b"GPA2" => Self::Gpa(1),
            b"MNT" => Self::Mnt,
            _ => Self::Other,
        }
    }

    /// The columns the reader needs, in the order of [`Def::cols`].
    fn columns(self) -> &'static [&'static [u8]] {
        match self {
            Self::Fmt => &[],
            Self::Fmtu => &[b"FmtType", b"MultIds"],
            Self::Mult => &[b"Id", b"Mult"],
            Self::Att => &[b"TimeUS", b"Roll", b"Pitch", b"Yaw"],
            Self::Pos => &[b"TimeUS", b"Lat", b"Lng", b"Alt"],
            Self::Gps(_) => &[
                b"TimeUS", b"I", b"Status", b"GWk", b"GMS", b"Lat", b"Lng", b"Alt",
            ],
            Self::Gpa(_) => &[b"TimeUS", b"I", b"HAcc", b"VAcc"],
            Self::Mnt => &[b"TimeUS", b"I", b"Roll", b"Pitch", b"YawE", b"YawB"],
            Self::Other => &[],
        }
    }
}

/// One column of a type: its format character, byte offset in the payload, scale.
#[derive(Clone, Copy, Debug)]
struct Col {
    c: u8,
    offset: usize,
    scale: f64,
}

/// A message type as its `FMT` defined it.
#[derive(Clone, Debug)]
struct Def {
    name: String,
    /// Whole message length, header included (≤ 255 by construction).
    len: usize,
    format: Vec<u8>,
    offsets: Vec<usize>,
    role: Role,
    /// The needed columns ([`Role::columns`]), `None` where the file lacks one.
    cols: [Option<Col>; 8],
    /// `FMTU`'s multiplier ids, one per column, once given.
    mult_ids: Option<Vec<u8>>,
    seen: u64,
}

impl Def {
    fn bootstrap() -> Self {
        Self {
            name: "FMT".into(),
            len: FMT_LEN,
            format: b"BBnNZ".to_vec(),
            offsets: vec![0, 1, 2, 6, 22],
            role: Role::Fmt,
            cols: [None; 8],
            mult_ids: None,
            seen: 0,
        }
    }

    /// A column by its place in [`Role::columns`]: its value scaled, from a payload.
    fn value(&self, slot: usize, payload: &[u8]) -> Option<f64> {
        let col = self.cols.get(slot).copied().flatten()?;
        let raw = raw_number(col.c, payload.get(col.offset..)?)?;
        Some(raw * col.scale)
    }

    /// A column's raw integer (ids, counts, weeks, ms: never scaled).
    fn integer(&self, slot: usize, payload: &[u8]) -> Option<i128> {
        let col = self.cols.get(slot).copied().flatten()?;
        raw_integer(col.c, payload.get(col.offset..)?)
    }

    /// A column's bytes (text columns).
    fn bytes<'p>(&self, slot: usize, payload: &'p [u8]) -> Option<&'p [u8]> {
        let col = self.cols.get(slot).copied().flatten()?;
        payload.get(col.offset..col.offset + field_size(col.c)?)
    }
}

/// Decoded `FMT` payload, checked.
fn parse_fmt(payload: &[u8]) -> Result<(u8, Def), (&'static str, String)> {
    let (Some(&ty), Some(&len)) = (payload.first(), payload.get(1)) else {
        return Err(("fmt_short", "FMT payload shorter than 2 bytes".into()));
    };
    let name = text(payload.get(2..6).unwrap_or_default());
    let format = text(payload.get(6..22).unwrap_or_default()).to_vec();
    let columns = text(payload.get(22..86).unwrap_or_default());
    let name_str = String::from_utf8_lossy(name).into_owned();
    if name.is_empty() || !name.iter().all(|c| c.is_ascii_graphic()) {
        return Err((
            "fmt_name",
            format!("type {ty}: name {name:?} is not printable"),
        ));
    }
    let mut offsets = Vec::with_capacity(format.len());
    let mut size = 3usize;
    for &c in &format {
        let Some(s) = field_size(c) else {
            return Err((
                "fmt_format",
                format!(
                    "{name_str} (type {ty}): unknown format character {:?}",
                    c as char
                ),
            ));
        };
        offsets.push(size - 3);
        size += s;
    }
    if size > 255 || size != usize::from(len) {
        return Err((
            "fmt_length",
            format!(
                "{name_str} (type {ty}): Length {len} but its format {:?} needs {size} bytes",
                String::from_utf8_lossy(&format)
            ),
        ));
    }
    let labels: Vec<Vec<u8>> = if columns.is_empty() {
        Vec::new()
    } else {
        columns.split(|&c| c == b',').map(<[u8]>::to_vec).collect()
    };
    if labels.len() != format.len() {
        return Err((
            "fmt_columns",
            format!(
                "{name_str} (type {ty}): {} columns for {} format characters",
                labels.len(),
                format.len()
            ),
        ));
    }
    if ty == FMT_ID && (format != b"BBnNZ" || name != b"FMT") {
        return Err((
            "fmt_redefines_fmt",
            "an FMT redefines type 128 (FMT itself) otherwise".into(),
        ));
    }
    let role = Role::of(name);
    let mut def = Def {
        name: name_str,
        len: size,
        format,
        offsets,
        role,
        cols: [None; 8],
        mult_ids: None,
        seen: 0,
    };
    for (slot, wanted) in role.columns().iter().enumerate() {
        if let Some(i) = labels.iter().position(|l| l.as_slice() == *wanted)
            && let (Some(&c), Some(&offset)) = (def.format.get(i), def.offsets.get(i))
            && let Some(cell) = def.cols.get_mut(slot)
        {
            *cell = Some(Col {
                c,
                offset,
                scale: implied_scale(c),
            });
        }
    }
    Ok((ty, def))
}

/// A fixed window over the input: no allocation after creation, whatever the file says.
struct Window<R> {
    inner: R,
    buf: Box<[u8]>,
    start: usize,
    end: usize,
    /// File offset of `buf[0]`.
    base: u64,
    eof: bool,
    error: Option<String>,
}

impl<R: Read> Window<R> {
    fn new(inner: R) -> Self {
        Self {
            inner,
            buf: vec![0; WINDOW].into_boxed_slice(),
            start: 0,
            end: 0,
            base: 0,
            eof: false,
            error: None,
        }
    }

    fn offset(&self) -> u64 {
        self.base + self.start as u64
    }

    fn avail(&self) -> &[u8] {
        self.buf.get(self.start..self.end).unwrap_or_default()
    }

    fn advance(&mut self, n: usize) {
        self.start = (self.start + n).min(self.end);
    }

    /// Makes at least `n` (≤ the window) bytes available unless the input ends first.
    fn ensure(&mut self, n: usize) -> usize {
        while self.end - self.start < n && !self.eof {
            if self.buf.len() - self.start < n {
                self.buf.copy_within(self.start..self.end, 0);
                self.base += self.start as u64;
                self.end -= self.start;
                self.start = 0;
            }
            let Some(spare) = self.buf.get_mut(self.end..) else {
                self.eof = true;
                break;
            };
            match self.inner.read(spare) {
                Ok(0) => self.eof = true,
                Ok(k) => self.end += k,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => {
                    self.error = Some(e.to_string());
                    self.eof = true;
                }
            }
        }
        self.end - self.start
    }
}

/// One step of the parser.
enum Step {
    /// A message of type `id` at `offset`; its payload is [`Parser::payload`].
    Message {
        id: u8,
        offset: u64,
    },
    Bad(Bad),
    End,
}

/// The message layer: heads, `FMT`, `FMTU`, `MULT`; hands over the other messages.
struct Parser<R> {
    win: Window<R>,
    defs: Vec<Option<Def>>,
    /// `MULT`: multiplier of each id character.
    mults: Vec<(u8, f64)>,
    /// Bytes of the last message handed over, to skip before the next step.
    last_len: usize,
    stopped_early: Option<String>,
    /// Messages read of types later redefined, by name (folded into `ignored`; at most
    /// [`MAX_RETIRED_NAMES`] names, the rest under one key).
    retired: std::collections::BTreeMap<String, u64>,
}

impl<R: Read> Parser<R> {
    fn new(inner: R) -> Self {
        let mut defs: Vec<Option<Def>> = (0..256).map(|_| None).collect();
        if let Some(slot) = defs.get_mut(usize::from(FMT_ID)) {
            *slot = Some(Def::bootstrap());
        }
        Self {
            win: Window::new(inner),
            defs,
            mults: Vec::new(),
            last_len: 0,
            stopped_early: None,
            retired: std::collections::BTreeMap::new(),
        }
    }

    fn def(&self, id: u8) -> Option<&Def> {
        self.defs.get(usize::from(id))?.as_ref()
    }

    /// The payload of the message last handed over.
    fn payload(&self) -> &[u8] {
        self.win.avail().get(3..self.last_len).unwrap_or_default()
    }

    fn bad(offset: u64, reason: &'static str, detail: String) -> Step {
        Step::Bad(Bad {
            offset,
            line: None,
            reason,
            detail,
        })
    }

    fn next_step(&mut self) -> Step {
        self.win.advance(std::mem::take(&mut self.last_len));
        loop {
            if self.stopped_early.is_some() {
                return Step::End;
            }
            let have = self.win.ensure(3);
            let offset = self.win.offset();
            if have == 0 {
                if let Some(e) = self.win.error.take() {
                    self.stopped_early = Some(format!("read error at byte {offset}: {e}"));
                }
                return Step::End;
            }
            let avail = self.win.avail();
            if avail.get(..2) != Some(&HEAD[..]) {
                // Garbage: skip to the next head byte, one record for the whole run.
                let mut skipped = 0u64;
                loop {
                    let a = self.win.avail();
                    let from = usize::from(skipped == 0);
                    match a.iter().skip(from).position(|&b| b == HEAD[0]) {
                        Some(i) => {
                            self.win.advance(i + from);
                            skipped += (i + from) as u64;
                            if self.win.ensure(2) < 2 || self.win.avail().get(1) == Some(&HEAD[1]) {
                                break;
                            }
                            self.win.advance(1);
                            skipped += 1;
                        }
                        None => {
                            let n = a.len();
                            self.win.advance(n);
                            skipped += n as u64;
                            if self.win.ensure(1) == 0 {
                                break;
                            }
                        }
                    }
                }
                return Self::bad(
                    offset,
                    "no_head",
                    format!("{skipped} bytes without the 0xA3 0x95 message head skipped"),
                );
            }
            if have < 3 {
                self.stopped_early = Some(format!(
                    "truncated at byte {offset}: a message head without its id"
                ));
                return Step::End;
            }
            let id = avail.get(2).copied().unwrap_or_default();
            let Some(def) = self.def(id) else {
                self.win.advance(1);
                return Self::bad(
                    offset,
                    "unknown_type",
                    format!("message type {id} has no FMT before it"),
                );
            };
            let len = def.len;
            if self.win.ensure(len) < len {
                let left = self.win.end - self.win.start;
                let name = self.def(id).map(|d| d.name.clone()).unwrap_or_default();
                self.stopped_early = Some(format!(
                    "truncated at byte {offset}: {name} needs {len} bytes, {left} remain"
                ));
                return Step::End;
            }
            self.last_len = len;
            if let Some(Some(d)) = self.defs.get_mut(usize::from(id)) {
                d.seen += 1;
            }
            match self.def(id).map(|d| d.role) {
                Some(Role::Fmt) => {
                    if let Some(bad) = self.on_fmt(offset) {
                        return bad;
                    }
                }
                Some(Role::Fmtu) => self.on_fmtu(id),
                Some(Role::Mult) => self.on_mult(id),
                _ => return Step::Message { id, offset },
            }
            self.win.advance(std::mem::take(&mut self.last_len));
        }
    }

    fn on_fmt(&mut self, offset: u64) -> Option<Step> {
        match parse_fmt(self.payload()) {
            Ok((ty, def)) => {
                let slot = self.defs.get_mut(usize::from(ty))?;
                if let Some(old) = slot.take()
                    && old.seen > 0
                    && old.role == Role::Other
                {
                    let key = if self.retired.len() < MAX_RETIRED_NAMES
                        || self.retired.contains_key(&old.name)
                    {
                        old.name
                    } else {
                        "(more redefined types)".to_string()
                    };
                    *self.retired.entry(key).or_default() += old.seen;
                }
                *slot = Some(def);
                None
            }
            Err((reason, detail)) => {
                // The message is consumed (its own length is FMT's, 89): the type it
                // meant to define stays undefined, and its messages become unknown_type.
                self.win.advance(std::mem::take(&mut self.last_len));
                Some(Self::bad(offset, reason, detail))
            }
        }
    }

    fn on_fmtu(&mut self, id: u8) {
        let Some(def) = self.def(id) else { return };
        let payload = self.payload();
        let (Some(ty), Some(ids)) = (def.integer(0, payload), def.bytes(1, payload)) else {
            return;
        };
        let ids = text(ids).to_vec();
        if let Ok(ty) = u8::try_from(ty) {
            if let Some(Some(target)) = self.defs.get_mut(usize::from(ty)) {
                target.mult_ids = Some(ids);
            }
            self.rescale(ty);
        }
    }

    fn on_mult(&mut self, id: u8) {
        let Some(def) = self.def(id) else { return };
        let payload = self.payload();
        let (Some(key), Some(mult)) = (def.integer(0, payload), def.value(1, payload)) else {
            return;
        };
        let Ok(key) = u8::try_from(key) else { return };
        if !mult.is_finite() || self.mults.len() >= 256 {
            return;
        }
        self.mults.retain(|&(k, _)| k != key);
        self.mults.push((key, mult));
        for ty in 0..=255u8 {
            if self.def(ty).is_some_and(|d| d.mult_ids.is_some()) {
                self.rescale(ty);
            }
        }
    }

    /// Applies `FMTU`/`MULT` to the needed columns of a type.
    fn rescale(&mut self, ty: u8) {
        let mults = &self.mults;
        let Some(Some(def)) = self.defs.get_mut(usize::from(ty)) else {
            return;
        };
        let Some(ids) = def.mult_ids.as_ref() else {
            return;
        };
        for col in def.cols.iter_mut().flatten() {
            let index = def.offsets.iter().position(|&o| o == col.offset);
            let id = index.and_then(|i| ids.get(i)).copied();
            col.scale = match id {
                Some(b'-' | b'?') | None => implied_scale(col.c),
                Some(k) => mults
                    .iter()
                    .find(|m| m.0 == k)
                    .map_or(implied_scale(col.c), |m| m.1),
            };
        }
    }
}

/// The needed columns of one message, out of the read window.
enum Extracted {
    Skip,
    Att(Option<u64>, Option<[f64; 3]>),
    Pos(Option<u64>, Option<[f64; 3]>),
    Gps {
        instance: i128,
        status: i128,
        t: Option<u64>,
        values: Option<[f64; 3]>,
    },
    Gpa {
        instance: i128,
        t: Option<u64>,
        acc: [Option<f64>; 2],
    },
    Mnt {
        instance: i128,
        t: Option<u64>,
        values: Option<[f64; 3]>,
        yaw_b: Option<f64>,
    },
}

/// What the first pass learnt.
#[derive(Debug, Default)]
struct Scan {
    clock: BootClock,
    fixes: u64,
    has_pos: bool,
    has_att: bool,
    has_mnt: bool,
    /// GPS instances with a fix other than the configured one.
    other_fix_instances: Vec<u8>,
    gps_records: u64,
}

fn scan<R: Read>(inner: R, options: &ReadOptions) -> Scan {
    let mut parser = Parser::new(inner);
    let mut scan = Scan::default();
    let gps_instance = options.settings.gps_instance;
    let gimbal_instance = options.settings.gimbal_instance;
    loop {
        match parser.next_step() {
            Step::End => break,
            Step::Bad(_) => {}
            Step::Message { id, .. } => {
                let Some(def) = parser.def(id) else { continue };
                let p = parser.payload();
                match def.role {
                    Role::Att => scan.has_att = true,
                    Role::Pos => scan.has_pos = true,
                    Role::Mnt => {
                        let i = def.integer(1, p).unwrap_or(0);
                        scan.has_mnt |= i == i128::from(gimbal_instance);
                    }
                    Role::Gps(default) => {
                        scan.gps_records += 1;
                        let instance = def.integer(1, p).unwrap_or(i128::from(default));
                        let fix = gps_fix(def, p);
                        if let Some((boot_us, gnss)) = fix {
                            if instance == i128::from(gps_instance) {
                                scan.fixes += 1;
                                scan.clock.add(boot_us.saturating_mul(1000), gnss);
                            } else if let Ok(i) = u8::try_from(instance)
                                && !scan.other_fix_instances.contains(&i)
                                && scan.other_fix_instances.len() < 16
                            {
                                scan.other_fix_instances.push(i);
                            }
                        }
                    }
                    _ => {}
                }
            }
        }
    }
    scan
}

/// (boot µs, GNSS ns) of a `GPS` record with a 3D fix and a week.
fn gps_fix(def: &Def, p: &[u8]) -> Option<(u64, u64)> {
    let boot_us = u64::try_from(def.integer(0, p)?).ok()?;
    let status = def.integer(2, p)?;
    let week = u32::try_from(def.integer(3, p)?).ok()?;
    let ms = u32::try_from(def.integer(4, p)?).ok()?;
    if status < 3 || week == 0 {
        return None;
    }
    Some((boot_us, gps_week_to_gnss_ns(week, ms)?))
}

/// Opens a DataFlash log: a first pass fits the clock and checks what the file holds
/// against the vehicle's settings, the second pass is the returned iterator.
pub fn open(path: &Path, options: &ReadOptions) -> Result<DataFlashReader<File>, OpenError> {
    let file = File::open(path).map_err(|e| OpenError::io(path, e))?;
    DataFlashReader::new(file, path, options)
}

/// The streaming reader of one DataFlash log: an iterator of [`Record`]s.
pub struct DataFlashReader<R> {
    parser: Parser<R>,
    vehicle: VehicleId,
    clock: BootClock,
    use_pos: bool,
    read_gimbal: bool,
    /// The yaw frame of a horizon-stabilised gimbal; `None` for joint angles.
    horizon: Option<GimbalYaw>,
    gps_instance: u8,
    gimbal_instance: u8,
    out: VecDeque<Record>,
    /// Recent `ATT`: (boot µs, `R_body_ned` as a quaternion).
    attitudes: VecDeque<(u64, UnitQuaternion<f64>)>,
    /// Gimbals waiting for a later `ATT`: (offset, boot µs, R_cam_ned angles in rad).
    pending: VecDeque<(u64, u64, [f64; 3])>,
    /// A `GPS` geo waiting for the `GPA` of its instance and `TimeUS`: (offset, boot µs,
    /// geo).
    pending_geo: Option<(u64, u64, Geo)>,
    /// `POS` and `GPS` heights are AMSL: EGM96 through this file's own grid.
    geoid: GeoidGrid,
    summary: Summary,
    done: bool,
}

impl<R: Read + Seek> DataFlashReader<R> {
    /// A reader over any seekable input (`path` names it in errors).
    pub fn new(mut inner: R, path: &Path, options: &ReadOptions) -> Result<Self, OpenError> {
        let io = |e| OpenError::io(path, e);
        let mut head = [0u8; 5];
        let n = read_up_to(&mut inner, &mut head).map_err(io)?;
        // Detection wants the FMT of FMT ([`is_dataflash`]); a file asked for as DataFlash
        // needs only the head, as FMT's own layout is known.
        if head.get(..2) != Some(&HEAD[..]) {
            return Err(OpenError::NotThisFormat {
                path: path.to_path_buf(),
                format: "DataFlash",
                why: format!(
                    "it does not start with the message head 0xA3 0x95 (found {:02x?})",
                    head.get(..n).unwrap_or_default()
                ),
            });
        }
        inner.seek(SeekFrom::Start(0)).map_err(io)?;
        let scan = scan(&mut inner, options);
        inner.seek(SeekFrom::Start(0)).map_err(io)?;
        Self::from_scan(inner, path.to_path_buf(), options, scan)
    }

    fn from_scan(
        inner: R,
        path: PathBuf,
        options: &ReadOptions,
        scan: Scan,
    ) -> Result<Self, OpenError> {
        let settings = &options.settings;
        let mut summary = Summary::default();
        let clock = if let Some(offset) = options.clock_offset_ns {
            summary.clock = Some(format!(
                "TimeUS + {offset} ns given by hand (--clock-offset)"
            ));
            BootClock::constant(offset)
        } else if scan.clock.is_empty() {
            let mut why = format!(
                "no GPS record of instance {} with a 3D fix and a GPS week ({} GPS records)",
                settings.gps_instance, scan.gps_records
            );
            if !scan.other_fix_instances.is_empty() {
                why.push_str(&format!(
                    "; instances {:?} have fixes: set gps_instance in [vehicles.{}]",
                    scan.other_fix_instances, options.vehicle
                ));
            }
            return Err(OpenError::NoClock { path, why });
        } else {
            summary.clock = Some(format!(
                "GPS GWk/GMS against TimeUS, instance {}, {} fixes{}",
                settings.gps_instance,
                scan.fixes,
                if scan.clock.refused() > 0 {
                    format!(", {} refused as glitches", scan.clock.refused())
                } else {
                    String::new()
                }
            ));
            scan.clock
        };
        let mut horizon = None;
        let read_gimbal = if scan.has_mnt {
            match settings.gimbal_kind(&path, &options.vehicle)? {
                GimbalKind::JointAngles => true,
                GimbalKind::HorizonStabilised { yaw_frame, .. } => {
                    let Some(yaw) = yaw_frame.forced() else {
                        return Err(OpenError::Settings {
                            path,
                            why: format!(
                                "MNT carries no gimbal device flags, so {0}'s horizon-stabilised \
                                 gimbal cannot take its yaw frame from them: set `yaw_frame = \
                                 \"vehicle\"` (MNT YawB, against the heading) or `yaw_frame = \
                                 \"earth\"` (YawE, against north) in [vehicles.{0}] gimbal",
                                options.vehicle
                            ),
                        });
                    };
                    horizon = Some(yaw);
                    true
                }
            }
        } else {
            summary.notes.push(format!(
                "has no MNT of mount instance {}: enable the mount's logging (LOG_BITMASK, \
                 MNT{}_TYPE), or give the gimbal angles in another file",
                settings.gimbal_instance,
                settings.gimbal_instance + 1
            ));
            false
        };
        if !scan.has_att {
            summary.notes.push(
                "has no ATT: enable attitude logging (LOG_BITMASK), or give the attitude in \
                 another file"
                    .into(),
            );
        }
        if !scan.has_pos && scan.fixes == 0 {
            summary.notes.push(format!(
                "has no POS and no GPS fix of instance {}: give the vehicle's position in \
                 another file",
                settings.gps_instance
            ));
        }
        let mut out = VecDeque::new();
        match settings.camera(&options.vehicle) {
            Some(camera) => out.push_back(Record::Message(Message::Camera(camera))),
            None => summary.notes.push(format!(
                "carries no camera intrinsics: set focal_length_m, pixel_pitch_m and \
                 resolution_px in [vehicles.{}], or give a camera message in another file",
                options.vehicle
            )),
        }
        match settings.mount(&options.vehicle) {
            Some(mount) => out.push_back(Record::Message(Message::Mount(mount))),
            None => summary.notes.push(format!(
                "carries no lever arm: set lever_arm_m in [vehicles.{}] or give a mount in another file (else zero is used)",
                options.vehicle
            )),
        }
        Ok(Self {
            parser: Parser::new(inner),
            vehicle: options.vehicle.clone(),
            clock,
            use_pos: scan.has_pos,
            read_gimbal,
            horizon,
            gps_instance: settings.gps_instance,
            gimbal_instance: settings.gimbal_instance,
            out,
            attitudes: VecDeque::with_capacity(ATT_HISTORY),
            pending: VecDeque::with_capacity(MAX_PENDING_GIMBALS),
            pending_geo: None,
            geoid: GeoidGrid::new(),
            summary,
            done: false,
        })
    }
}

fn read_up_to<R: Read>(r: &mut R, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut n = 0;
    while n < buf.len() {
        match r.read(buf.get_mut(n..).unwrap_or_default()) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(n)
}

impl<R> DataFlashReader<R> {
    /// What was read, skipped and lacking (complete once the iterator has ended).
    pub fn summary(&self) -> &Summary {
        &self.summary
    }
}

fn bad(offset: u64, reason: &'static str, detail: String) -> Record {
    Record::Bad(Bad {
        offset,
        line: None,
        reason,
        detail,
    })
}

impl<R: Read> DataFlashReader<R> {
    fn stamp(&self, boot_us: u64) -> Option<u64> {
        self.clock.to_gnss_ns(boot_us.saturating_mul(1000))
    }

    /// Validates and queues a message.
    fn emit(&mut self, offset: u64, message: Message) {
        match message.validate() {
            Ok(()) => self.out.push_back(Record::Message(message)),
            Err(e) => {
                let reason = match message.kind().as_str() {
                    "attitude" => "invalid_attitude",
                    "gimbal" => "invalid_gimbal",
                    _ => "invalid_geo",
                };
                self.out.push_back(bad(offset, reason, e.to_string()));
            }
        }
    }

    fn flush_geo(&mut self) {
        if let Some((offset, _, geo)) = self.pending_geo.take() {
            self.emit(offset, Message::Geo(geo));
        }
    }

    /// The columns a message of a needed type carries, copied out of the window.
    fn extract(&self, id: u8) -> Extracted {
        let Some(def) = self.parser.def(id) else {
            return Extracted::Skip;
        };
        let p = self.parser.payload();
        let t = def.integer(0, p).and_then(|t| u64::try_from(t).ok());
        let three = |a, b, c| Some([def.value(a, p)?, def.value(b, p)?, def.value(c, p)?]);
        let instance = |default: u8| def.integer(1, p).unwrap_or(i128::from(default));
        match def.role {
            Role::Att => Extracted::Att(t, three(1, 2, 3)),
            Role::Pos if self.use_pos => Extracted::Pos(t, three(1, 2, 3)),
            Role::Gps(d) if !self.use_pos => Extracted::Gps {
                instance: instance(d),
                status: def.integer(2, p).unwrap_or(0),
                t,
                values: three(5, 6, 7),
            },
            Role::Gpa(d) => Extracted::Gpa {
                instance: instance(d),
                t,
                acc: [def.value(2, p), def.value(3, p)],
            },
            Role::Mnt if self.read_gimbal => Extracted::Mnt {
                instance: instance(0),
                t,
                values: three(2, 3, 4),
                yaw_b: def.value(5, p),
            },
            _ => Extracted::Skip,
        }
    }

    fn on_message(&mut self, id: u8, offset: u64) {
        let extracted = self.extract(id);
        // A GPS geo waits for its GPA through the other instances' GPS and GPA records.
        if !matches!(extracted, Extracted::Gpa { .. } | Extracted::Gps { .. }) {
            self.flush_geo();
        }
        match extracted {
            Extracted::Skip => {}
            Extracted::Att(t, values) => {
                let (Some(t), Some([roll, pitch, yaw])) = (t, values) else {
                    self.push_bad(
                        offset,
                        "att_columns",
                        "ATT lacks TimeUS, Roll, Pitch or Yaw".into(),
                    );
                    return;
                };
                self.attitude(offset, t, [roll, pitch, yaw].map(f64::to_radians));
            }
            Extracted::Pos(t, values) => {
                let (Some(t), Some([lat, lon, alt])) = (t, values) else {
                    self.push_bad(
                        offset,
                        "pos_columns",
                        "POS lacks TimeUS, Lat, Lng or Alt".into(),
                    );
                    return;
                };
                self.geo(offset, t, lat, lon, alt, false);
            }
            Extracted::Gps {
                instance,
                status,
                t,
                values,
            } => {
                if instance != i128::from(self.gps_instance) {
                    return;
                }
                let (Some(t), Some([lat, lon, alt])) = (t, values) else {
                    self.push_bad(
                        offset,
                        "gps_columns",
                        "GPS lacks TimeUS, Lat, Lng or Alt".into(),
                    );
                    return;
                };
                if status < 3 {
                    *self
                        .summary
                        .ignored
                        .entry("GPS without a 3D fix".into())
                        .or_default() += 1;
                    return;
                }
                self.geo(offset, t, lat, lon, alt, true);
            }
            Extracted::Gpa {
                instance,
                t,
                acc: [h, v],
            } => {
                if instance == i128::from(self.gps_instance)
                    && let Some((_, pending_t, geo)) = self.pending_geo.as_mut()
                    && t == Some(*pending_t)
                {
                    geo.h_acc_m = h.filter(|v| v.is_finite() && *v >= 0.0);
                    geo.v_acc_m = v.filter(|v| v.is_finite() && *v >= 0.0);
                }
                self.flush_geo();
            }
            Extracted::Mnt {
                instance,
                t,
                values,
                yaw_b,
            } => {
                if instance != i128::from(self.gimbal_instance) {
                    return;
                }
                let (Some(t), Some([roll, pitch, yaw_e])) = (t, values) else {
                    self.push_bad(
                        offset,
                        "mnt_columns",
                        "MNT lacks TimeUS, Roll, Pitch or YawE".into(),
                    );
                    return;
                };
                if let Some(frame) = self.horizon {
                    self.horizon_sample(offset, t, frame, [yaw_e, pitch, roll], yaw_b);
                    return;
                }
                let angles = [yaw_e, pitch, roll].map(f64::to_radians);
                if !angles.iter().all(|v| v.is_finite()) {
                    self.push_bad(offset, "gimbal_not_finite", format!(
                        "MNT Roll {roll} Pitch {pitch} YawE {yaw_e} (the mount reported no attitude)"));
                    return;
                }
                if self.attitudes.back().is_some_and(|&(last, _)| last >= t) {
                    self.gimbal(offset, t, angles);
                } else {
                    if self.pending.len() == MAX_PENDING_GIMBALS
                        && let Some((o, tm, _)) = self.pending.pop_front()
                    {
                        self.push_bad(o, "mnt_not_bracketed_by_att", format!(
                            "no ATT within {MAX_PENDING_GIMBALS} gimbal records after MNT at TimeUS {tm}"));
                    }
                    self.pending.push_back((offset, t, angles));
                }
            }
        }
    }

    /// A horizon-stabilised gimbal's `MNT`: (YawB, Pitch, Roll) are the 3-2-1 angles of
    /// `R_cam_G` with G level + the heading, (YawE, Pitch, Roll) with G level + north.
    fn horizon_sample(
        &mut self,
        offset: u64,
        t: u64,
        yaw: GimbalYaw,
        [yaw_e, pitch, roll]: [f64; 3],
        yaw_b: Option<f64>,
    ) {
        let gimbal_yaw = match yaw {
            GimbalYaw::Earth => yaw_e,
            GimbalYaw::Vehicle => {
                let Some(yaw_b) = yaw_b else {
                    self.push_bad(
                        offset,
                        "mnt_columns",
                        "MNT lacks YawB, which a gimbal with yaw_frame = \"vehicle\" needs".into(),
                    );
                    return;
                };
                yaw_b
            }
        };
        let [yaw_rad, pitch_rad, roll_rad] = [gimbal_yaw, pitch, roll].map(f64::to_radians);
        let Some(stamp_ns) = self.stamp(t) else {
            self.push_bad(offset, "stamp_unmapped", format!("TimeUS {t}"));
            return;
        };
        let gimbal = Gimbal {
            vehicle: self.vehicle.clone(),
            stamp_ns,
            yaw_rad: wrap_pi(yaw_rad),
            pitch_rad,
            roll_rad,
        };
        let message = Message::Gimbal(gimbal);
        match (message.validate(), message) {
            (Ok(()), Message::Gimbal(gimbal)) => self
                .out
                .push_back(Record::Horizon(HorizonSample { gimbal, yaw })),
            (Err(e), _) => self.push_bad(offset, "invalid_gimbal", e.to_string()),
            (Ok(()), _) => {}
        }
    }

    fn push_bad(&mut self, offset: u64, reason: &'static str, detail: String) {
        self.out.push_back(bad(offset, reason, detail));
    }

    fn attitude(&mut self, offset: u64, t: u64, [roll, pitch, yaw]: [f64; 3]) {
        if ![roll, pitch, yaw].iter().all(|v| v.is_finite()) {
            self.push_bad(
                offset,
                "attitude_not_finite",
                format!("ATT Roll {roll} Pitch {pitch} Yaw {yaw} rad"),
            );
            return;
        }
        let Some(stamp_ns) = self.stamp(t) else {
            self.push_bad(offset, "stamp_unmapped", format!("TimeUS {t}"));
            return;
        };
        let yaw = wrap_pi(yaw);
        self.emit(
            offset,
            Message::Attitude(Attitude {
                vehicle: self.vehicle.clone(),
                stamp_ns,
                yaw_rad: yaw,
                pitch_rad: pitch,
                roll_rad: roll,
            }),
        );
        if !self.read_gimbal || self.horizon.is_some() {
            return;
        }
        let q = UnitQuaternion::from_rotation_matrix(&from_euler_321(yaw, pitch, roll));
        if self.attitudes.back().is_some_and(|&(last, _)| t < last) {
            // Time went back (a reboot within one file): the older attitude is stale.
            self.attitudes.clear();
        }
        if self.attitudes.len() == ATT_HISTORY {
            self.attitudes.pop_front();
        }
        self.attitudes.push_back((t, q));
        while self.pending.front().is_some_and(|&(_, tm, _)| tm <= t) {
            if let Some((o, tm, angles)) = self.pending.pop_front() {
                self.gimbal(o, tm, angles);
            }
        }
    }

    fn geo(&mut self, offset: u64, t: u64, lat: f64, lon: f64, alt_amsl: f64, wait_gpa: bool) {
        let Some(stamp_ns) = self.stamp(t) else {
            self.out
                .push_back(bad(offset, "stamp_unmapped", format!("TimeUS {t}")));
            return;
        };
        let usable = alt_amsl.is_finite()
            && (-90.0..=90.0).contains(&lat)
            && (-180.0..=180.0).contains(&lon);
        if !usable {
            self.out.push_back(bad(
                offset,
                "invalid_geo",
                format!("Lat {lat} Lng {lon} Alt {alt_amsl}"),
            ));
            return;
        }
        let geo = Geo {
            vehicle: self.vehicle.clone(),
            stamp_ns,
            lat_deg: lat,
            lon_deg: lon,
            alt_m: self.geoid.amsl_to_ellipsoid_m(lat, lon, alt_amsl),
            vel_ned_mps: None,
            h_acc_m: None,
            v_acc_m: None,
        };
        if wait_gpa {
            self.flush_geo();
            self.pending_geo = Some((offset, t, geo));
        } else {
            self.emit(offset, Message::Geo(geo));
        }
    }

    /// A gimbal record whose stamp an `ATT` at or after it now brackets.
    fn gimbal(&mut self, offset: u64, t: u64, [yaw_e, pitch, roll]: [f64; 3]) {
        let after = self.attitudes.iter().position(|&(ta, _)| ta >= t);
        let pair = match after {
            Some(0) => self
                .attitudes
                .front()
                .filter(|(ta, _)| *ta == t)
                .map(|&(ta, q)| ((ta, q), (ta, q))),
            Some(i) => self
                .attitudes
                .get(i - 1)
                .copied()
                .zip(self.attitudes.get(i).copied()),
            None => None,
        };
        let Some(((t0, q0), (t1, q1))) = pair else {
            self.out.push_back(bad(
                offset,
                "mnt_not_bracketed_by_att",
                format!("no ATT on both sides of MNT at TimeUS {t}"),
            ));
            return;
        };
        if t1 - t0 > MAX_ATTITUDE_GAP_US {
            self.out.push_back(bad(
                offset,
                "att_gap_around_mnt",
                format!("the ATT around MNT at TimeUS {t} are {} µs apart", t1 - t0),
            ));
            return;
        }
        let f = if t1 > t0 {
            (t - t0) as f64 / (t1 - t0) as f64
        } else {
            0.0
        };
        let q = q0.try_slerp(&q1, f, 1e-12).unwrap_or(q0);
        let Some(stamp_ns) = self.stamp(t) else {
            self.out
                .push_back(bad(offset, "stamp_unmapped", format!("TimeUS {t}")));
            return;
        };
        let [yaw, pitch, roll] = joint_angles_from_mnt([yaw_e, pitch, roll], &q);
        self.emit(
            offset,
            Message::Gimbal(Gimbal {
                vehicle: self.vehicle.clone(),
                stamp_ns,
                yaw_rad: yaw,
                pitch_rad: pitch,
                roll_rad: roll,
            }),
        );
    }

    fn finish(&mut self) {
        self.flush_geo();
        while let Some((o, t, _)) = self.pending.pop_front() {
            self.out.push_back(bad(
                o,
                "mnt_not_bracketed_by_att",
                format!("the log ends before an ATT after MNT at TimeUS {t}"),
            ));
        }
        self.summary.stopped_early = self.parser.stopped_early.clone();
        let mut ignored: Vec<(String, u64)> = std::mem::take(&mut self.parser.retired)
            .into_iter()
            .collect();
        for def in self.parser.defs.iter().flatten() {
            if def.role == Role::Other && def.seen > 0 {
                ignored.push((def.name.clone(), def.seen));
            }
        }
        for (name, n) in ignored {
            *self.summary.ignored.entry(name).or_default() += n;
        }
    }
}

/// Joint angles `[yaw, pitch, roll]` (3-2-1 of `R_cam_pod`) from `MNT`'s `[YawE, Pitch,
/// Roll]` (rad, 3-2-1 of `R_cam_ned`) and the attitude `R_body_ned`, with the pod base
/// aligned with the body as ArduPilot takes it: `R_cam_pod = R_cam_ned · R_body_nedᵀ`.
pub fn joint_angles_from_mnt(mnt: [f64; 3], body_ned: &UnitQuaternion<f64>) -> [f64; 3] {
    let [yaw_e, pitch, roll] = mnt;
    let cam_ned = from_euler_321(yaw_e, pitch, roll);
    let cam_pod = cam_ned * body_ned.to_rotation_matrix().inverse();
    let e = to_euler_321(&cam_pod);
    [e.yaw_rad, e.pitch_rad, e.roll_rad]
}

/// The inverse of [`joint_angles_from_mnt`]: `MNT`'s `[YawE, Pitch, Roll]` (rad) of joint
/// angles and an attitude, as ArduPilot composes them.
pub fn mnt_from_joint_angles(joint: [f64; 3], body_ned: &UnitQuaternion<f64>) -> [f64; 3] {
    let [yaw, pitch, roll] = joint;
    let cam_ned = from_euler_321(yaw, pitch, roll) * body_ned.to_rotation_matrix();
    let e = to_euler_321(&cam_ned);
    [e.yaw_rad, e.pitch_rad, e.roll_rad]
}

impl<R: Read> Iterator for DataFlashReader<R> {
    type Item = Record;

    fn next(&mut self) -> Option<Record> {
        loop {
            if let Some(record) = self.out.pop_front() {
                self.summary.count(&record);
                return Some(record);
            }
            if self.done {
                return None;
            }
            match self.parser.next_step() {
                Step::End => {
                    self.done = true;
                    self.finish();
                }
                Step::Bad(b) => self.out.push_back(Record::Bad(b)),
                Step::Message { id, offset } => self.on_message(id, offset),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Cursor;

    fn fmt(out: &mut Vec<u8>, ty: u8, len: u8, name: &str, format: &str, columns: &str) {
        let mut payload = [0u8; 86];
        payload[0] = ty;
        payload[1] = len;
        payload[2..2 + name.len()].copy_from_slice(name.as_bytes());
        payload[6..6 + format.len()].copy_from_slice(format.as_bytes());
        payload[22..22 + columns.len()].copy_from_slice(columns.as_bytes());
        out.extend_from_slice(&[0xA3, 0x95, 128]);
        out.extend_from_slice(&payload);
    }

    fn msg(out: &mut Vec<u8>, ty: u8, payload: &[u8]) {
        out.extend_from_slice(&[0xA3, 0x95, ty]);
        out.extend_from_slice(payload);
    }

    /// GNSS ns of GPS week 2400, 100 s into it: the first fix, at boot 5 s.
    fn gnss0() -> u64 {
        gps_week_to_gnss_ns(2400, 100_000).unwrap()
    }

    fn base() -> Vec<u8> {
        let mut out = Vec::new();
        fmt(
            &mut out,
            128,
            89,
            "FMT",
            "BBnNZ",
            "Type,Length,Name,Format,Columns",
        );
        // Old firmware: centidegree ATT, no FMTU (the format's own ×100 applies).
        fmt(&mut out, 1, 3 + 14, "ATT", "QccC", "TimeUS,Roll,Pitch,Yaw");
        fmt(
            &mut out,
            2,
            3 + 28,
            "GPS",
            "QBBIHLLe",
            "TimeUS,I,Status,GMS,GWk,Lat,Lng,Alt",
        );
        fmt(
            &mut out,
            3,
            3 + 21,
            "MNT",
            "QBfff",
            "TimeUS,I,Roll,Pitch,YawE",
        );
        out
    }

    fn gps(out: &mut Vec<u8>, boot_us: u64, instance: u8, status: u8) {
        let ms = 100_000 + (boot_us - 5_000_000) / 1000;
        let mut p = Vec::new();
        p.extend_from_slice(&boot_us.to_le_bytes());
        p.extend_from_slice(&[instance, status]);
        p.extend_from_slice(&(ms as u32).to_le_bytes());
        p.extend_from_slice(&2400u16.to_le_bytes());
        p.extend_from_slice(&314_600_000i32.to_le_bytes());
        p.extend_from_slice(&1_046_800_000i32.to_le_bytes());
        p.extend_from_slice(&50_000i32.to_le_bytes());
        msg(out, 2, &p);
    }

    fn att(out: &mut Vec<u8>, boot_us: u64, roll_cd: i16, pitch_cd: i16, yaw_cd: u16) {
        let mut p = boot_us.to_le_bytes().to_vec();
        p.extend_from_slice(&roll_cd.to_le_bytes());
        p.extend_from_slice(&pitch_cd.to_le_bytes());
        p.extend_from_slice(&yaw_cd.to_le_bytes());
        msg(out, 1, &p);
    }

    fn options() -> ReadOptions {
        ReadOptions {
            vehicle: VehicleId::new("uav-1").unwrap(),
            settings: crate::vehicle::VehicleSettings {
                gimbal: Some(GimbalKind::JointAngles),
                ..Default::default()
            },
            clock_offset_ns: None,
        }
    }

    fn read_all(bytes: &[u8]) -> Result<(Vec<Record>, Summary), OpenError> {
        let mut r = DataFlashReader::new(Cursor::new(bytes), Path::new("t.bin"), &options())?;
        let records: Vec<Record> = r.by_ref().collect();
        Ok((records, r.summary().clone()))
    }

    fn messages(records: &[Record]) -> Vec<&Message> {
        records
            .iter()
            .filter_map(|r| match r {
                Record::Message(m) => Some(m),
                _ => None,
            })
            .collect()
    }

    fn bads(records: &[Record]) -> Vec<&'static str> {
        records
            .iter()
            .filter_map(|r| match r {
                Record::Bad(b) => Some(b.reason),
                _ => None,
            })
            .collect()
    }

    /// A horizon-stabilised mount's MNT is its frame's angles as logged: (YawB, Pitch,
    /// Roll) against the heading or (YawE, Pitch, Roll) against north, no ATT needed; the
    /// yaw frame must be configured, as MNT has no flags.
    #[test]
    fn a_horizon_stabilised_mount_gives_its_angles_as_logged() {
        use boresight_schemas::{GimbalYaw, YawFrame};
        let mut f = Vec::new();
        fmt(
            &mut f,
            128,
            89,
            "FMT",
            "BBnNZ",
            "Type,Length,Name,Format,Columns",
        );
        fmt(
            &mut f,
            2,
            3 + 28,
            "GPS",
            "QBBIHLLe",
            "TimeUS,I,Status,GMS,GWk,Lat,Lng,Alt",
        );
        fmt(
            &mut f,
            3,
            3 + 25,
            "MNT",
            "QBffff",
            "TimeUS,I,Roll,Pitch,YawB,YawE",
        );
        gps(&mut f, 5_000_000, 0, 3);
        let mut p = 5_500_000u64.to_le_bytes().to_vec();
        p.push(0);
        for v in [2.0f32, -30.0, 15.0, 105.0] {
            p.extend_from_slice(&v.to_le_bytes());
        }
        msg(&mut f, 3, &p);
        gps(&mut f, 6_000_000, 0, 3);
        let read = |yaw_frame| {
            let mut o = options();
            o.settings.gimbal = Some(GimbalKind::HorizonStabilised {
                yaw_frame,
                reference_vehicle: None,
            });
            let mut r = DataFlashReader::new(Cursor::new(&f), Path::new("t.bin"), &o)?;
            let records: Vec<Record> = r.by_ref().collect();
            Ok::<_, OpenError>(records)
        };
        for (frame, yaw, yaw_deg) in [
            (YawFrame::Vehicle, GimbalYaw::Vehicle, 15.0f64),
            (YawFrame::Earth, GimbalYaw::Earth, 105.0),
        ] {
            let records = read(frame).unwrap();
            let samples: Vec<&HorizonSample> = records
                .iter()
                .filter_map(|r| match r {
                    Record::Horizon(h) => Some(h),
                    _ => None,
                })
                .collect();
            assert_eq!(samples.len(), 1, "{records:?}");
            let g = &samples[0].gimbal;
            assert_eq!(samples[0].yaw, yaw);
            assert_eq!(g.stamp_ns, gnss0() + 500_000_000);
            for (got, want) in [
                (g.yaw_rad, yaw_deg),
                (g.pitch_rad, -30.0),
                (g.roll_rad, 2.0),
            ] {
                assert!(
                    (got - want.to_radians()).abs() < 1e-6,
                    "{frame:?}: {got} vs {want}°"
                );
            }
        }
        let err = read(YawFrame::FromFlags).unwrap_err();
        assert!(
            err.to_string()
                .contains("MNT carries no gimbal device flags"),
            "{err}"
        );
    }

    #[test]
    fn the_head_is_detected_and_a_foreign_file_refused() {
        assert!(is_dataflash(&base()));
        assert!(!is_dataflash(b"ULog\x01\x12\x35"));
        assert!(!is_dataflash(&[0xA3, 0x95]));
        assert!(matches!(
            read_all(b"{\"type\":\"geo\"}"),
            Err(OpenError::NotThisFormat { .. })
        ));
    }

    #[test]
    fn no_gps_fix_is_no_clock_and_the_other_instance_is_named() {
        let mut f = base();
        gps(&mut f, 5_000_000, 0, 1);
        gps(&mut f, 6_000_000, 1, 3);
        let err = read_all(&f).err().unwrap();
        assert!(
            matches!(&err, OpenError::NoClock { why, .. } if why.contains("[1]")),
            "{err}"
        );
    }

    #[test]
    fn centidegree_attitude_and_the_gps_clock() {
        let mut f = base();
        gps(&mut f, 5_000_000, 0, 3);
        att(&mut f, 5_500_000, 1000, -500, 27_000);
        gps(&mut f, 6_000_000, 0, 3);
        let (records, summary) = read_all(&f).unwrap();
        assert!(bads(&records).is_empty(), "{records:?}");
        let m = messages(&records);
        let Some(Message::Attitude(a)) = m.iter().find(|m| m.kind().as_str() == "attitude") else {
            panic!("{m:?}")
        };
        assert_eq!(a.stamp_ns, gnss0() + 500_000_000);
        assert!((a.roll_rad - 10f64.to_radians()).abs() < 1e-12);
        assert!((a.pitch_rad + 5f64.to_radians()).abs() < 1e-12);
        // 270° heading is −90° after wrapping.
        assert!((a.yaw_rad + 90f64.to_radians()).abs() < 1e-12);
        assert_eq!(summary.messages["geo"], 2);
        // The file has MNT's FMT but no MNT of instance 0: said once.
        assert!(
            summary.notes.iter().any(|n| n.contains("no MNT")),
            "{summary:?}"
        );
    }

    #[test]
    fn lying_fmt_lengths_are_refused_and_their_messages_unknown() {
        for len in [0u8, 2, 10, 200, 255] {
            let mut f = base();
            gps(&mut f, 5_000_000, 0, 3);
            // POS "QLLf" needs 23 bytes.
            fmt(&mut f, 9, len, "POS", "QLLf", "TimeUS,Lat,Lng,Alt");
            msg(&mut f, 9, &[0u8; 20]);
            gps(&mut f, 6_000_000, 0, 3);
            let (records, _) = read_all(&f).unwrap();
            let b = bads(&records);
            assert_eq!(b.first(), Some(&"fmt_length"), "{len}: {records:?}");
            assert!(b.contains(&"unknown_type"), "{len}: {b:?}");
            // Both fixes still read (the second after the resync).
            assert_eq!(
                messages(&records)
                    .iter()
                    .filter(|m| m.kind().as_str() == "geo")
                    .count(),
                2
            );
        }
        let mut f = base();
        fmt(&mut f, 9, 3 + 4, "XYZ", "f?", "A,B");
        fmt(&mut f, 10, 3 + 4, "XYZ", "f", "A,B");
        fmt(&mut f, 128, 3 + 4, "FMT", "f", "A");
        gps(&mut f, 5_000_000, 0, 3);
        let (records, _) = read_all(&f).unwrap();
        assert_eq!(
            bads(&records),
            ["fmt_format", "fmt_columns", "fmt_redefines_fmt"],
            "{records:?}"
        );
    }

    #[test]
    fn garbage_is_skipped_in_one_record_and_truncation_stops_with_the_offset() {
        let mut f = base();
        gps(&mut f, 5_000_000, 0, 3);
        f.extend_from_slice(&[0xA3, 0x00, 0x11, 0xA3, 0xA3, 0x42]);
        att(&mut f, 5_500_000, 0, 0, 0);
        let cut = f.len();
        att(&mut f, 5_600_000, 0, 0, 0);
        f.truncate(cut + 9);
        let (records, summary) = read_all(&f).unwrap();
        assert_eq!(bads(&records), ["no_head"]);
        let Some(Record::Bad(b)) = records.iter().find(|r| matches!(r, Record::Bad(_))) else {
            unreachable!()
        };
        assert!(b.detail.starts_with("6 bytes"), "{b:?}");
        assert_eq!(summary.messages["attitude"], 1);
        let stopped = summary.stopped_early.unwrap();
        assert!(stopped.contains(&format!("byte {cut}")), "{stopped}");
        // Every record counted once.
        let counted: u64 =
            summary.messages.values().sum::<u64>() + summary.bad.values().sum::<u64>();
        assert_eq!(counted, records.len() as u64);
    }

    #[test]
    fn a_gimbal_waits_for_the_attitude_after_it_and_is_the_joint_angles() {
        let mut f = base();
        gps(&mut f, 5_000_000, 0, 3);
        // Level flight heading 90°, camera 30° right of the nose and 20° down.
        att(&mut f, 5_500_000, 0, 0, 9000);
        let mut p = 5_510_000u64.to_le_bytes().to_vec();
        p.push(0);
        for v in [0f32, -20.0, 120.0] {
            p.extend_from_slice(&v.to_le_bytes());
        }
        msg(&mut f, 3, &p);
        // Not NaN: a NaN MNT (no mount attitude) is refused.
        let mut p = 5_515_000u64.to_le_bytes().to_vec();
        p.push(0);
        for v in [f32::NAN, -20.0, 120.0] {
            p.extend_from_slice(&v.to_le_bytes());
        }
        msg(&mut f, 3, &p);
        att(&mut f, 5_520_000, 0, 0, 9000);
        let (records, _) = read_all(&f).unwrap();
        assert_eq!(bads(&records), ["gimbal_not_finite"]);
        let m = messages(&records);
        let kinds: Vec<&str> = m.iter().map(|m| m.kind().as_str()).collect();
        assert_eq!(kinds, ["geo", "attitude", "attitude", "gimbal"]);
        let Message::Gimbal(g) = m[3] else { panic!() };
        assert!((g.yaw_rad - 30f64.to_radians()).abs() < 1e-6, "{g:?}");
        assert!((g.pitch_rad + 20f64.to_radians()).abs() < 1e-6, "{g:?}");
        assert!(g.roll_rad.abs() < 1e-6, "{g:?}");
        assert_eq!(g.stamp_ns, gnss0() + 510_000_000);
    }

    #[test]
    fn mnt_angles_and_joint_angles_convert_both_ways() {
        let body = UnitQuaternion::from_rotation_matrix(&from_euler_321(2.0, 0.1, -0.3));
        for joint in [[0.5, -0.4, 0.05], [-2.9, 0.7, 0.0], [0.0, 0.0, 0.0]] {
            let mnt = mnt_from_joint_angles(joint, &body);
            let back = joint_angles_from_mnt(mnt, &body);
            for (a, b) in joint.iter().zip(back) {
                assert!(wrap_pi(a - b).abs() < 1e-12, "{joint:?} {back:?}");
            }
            let again = mnt_from_joint_angles(back, &body);
            for (a, b) in mnt.iter().zip(again) {
                assert!(wrap_pi(a - b).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn a_gimbal_stream_without_a_kind_is_refused_at_open() {
        let mut f = base();
        gps(&mut f, 5_000_000, 0, 3);
        let mut p = 5_510_000u64.to_le_bytes().to_vec();
        p.push(0);
        p.extend_from_slice(&[0u8; 12]);
        msg(&mut f, 3, &p);
        let mut o = options();
        o.settings.gimbal = None;
        let err = DataFlashReader::new(Cursor::new(&f[..]), Path::new("t.bin"), &o)
            .err()
            .unwrap();
        assert!(matches!(err, OpenError::Settings { .. }), "{err}");
    }
}
