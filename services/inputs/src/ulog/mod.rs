//! PX4 ULog (`.ulg`) → log format v1, every stamp in GNSS time.
//!
//! Follows the PX4 "ULog File Format" spec
//! (<https://docs.px4.io/main/en/dev_log/ulog_file_format.html>): the 16-byte header
//! (magic `ULog` 01 12 35, version, timestamp), then `message_header_s` messages. Of the
//! definitions section it reads Flag bits 'B' (unknown `incompat_flags` refuse the file, as
//! the spec's "Requirements for Parsers" demand; appended data is read at its
//! `appended_offsets`, the message it cuts discarded) and Format 'F' (nested types, fixed
//! arrays, `_padding*` fields skipped, a trailing padding field absent from the data);
//! Info 'I'/'M' and Parameter 'P'/'Q' are counted and skipped. Of the data section Add
//! logged 'A' (`multi_id`, `msg_id`), Data 'D', Dropout 'O' (counted and summed); Logging
//! 'L'/'C', Sync 'S', Remove 'R' and unknown types are skipped, as the spec asks.
//!
//! Every field is found **by name** in the file's own format definitions, so logs of
//! different PX4 versions read alike; fields a version lacks are optional where the mapping
//! allows, and fields it adds are ignored.
//!
//! | ULog topic.field | log format v1 | how |
//! |---|---|---|
//! | `vehicle_attitude.q` (Hamilton w,x,y,z, FRD → NED), instance 0 | `attitude` | [`vehicle::attitude_angles`] |
//! | `vehicle_global_position.lat`/`lon` (deg), instance 0 | `geo.lat_deg`/`lon_deg` | as is |
//! | `vehicle_global_position.alt_ellipsoid` where logged, else `alt` (AMSL) | `geo.alt_m` (ellipsoid) | else [`vehicle::amsl_to_ellipsoid_m`] (EGM96) |
//! | `vehicle_global_position.eph`/`epv` | `geo.h_acc_m`/`v_acc_m` | as is |
//! | `vehicle_global_position.vel_n`/`vel_e`/`vel_d` where logged | `geo.vel_ned_mps` | as is |
//! | `gimbal_device_attitude_status.q`, instance `gimbal_instance` | `gimbal` | [`vehicle::joint_gimbal_angles`] for a `joint_angles` gimbal |
//! | the same with `device_flags`, a `horizon_stabilised` gimbal | the reference vehicle's `gimbal` | a [`HorizonSample`] (the same angles, the yaw frame by [`YawFrame::resolve`]) for [`crate::horizon::References`] |
//! | `vehicle_gps_position` or `sensor_gps` `time_utc_usec` against `timestamp`, instance `gps_instance` | the clock | [`clock::utc_to_gnss_ns`] into a [`BootClock`] |
//!
//! A sample's time is its `timestamp_sample` where the topic has one, else its
//! `timestamp` (boot µs), mapped to GNSS time by the GPS clock fit or by
//! [`ReadOptions::clock_offset_ns`] when given. A `vehicle_global_position` sample whose
//! `lat_lon_valid` or `alt_valid` is false is refused (`geo_not_valid`), a gimbal sample
//! with a fault in `failure_flags` (the bridge's `GIMBAL_FAULT_BITS`) too
//! (`gimbal_failure`).
//!
//! The clock needs the GPS topic before the first sample it maps, so [`open`] makes a
//! first pass over the file decoding only the GPS topic (its knots are kept once per
//! second of boot time, at most [`MAX_CLOCK_KNOTS`]: memory bounded whatever the file's
//! size), then streams the second.
//!
//! Own reader rather than the `yule_log` crate: `yule_log` allocates arrays by the length
//! a format definition claims (`Vec::with_capacity(array_size)`) before checking it
//! against the message, and builds an owned value tree per message; here a field is an
//! offset into the one reused 64 KiB buffer (a `msg_size` is a u16), read with `get`.
//!
//! # Examples
//!
//! ```no_run
//! use std::path::Path;
//! use boresight_inputs::source::Record;
//! use boresight_inputs::ulog;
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
//! let mut reader = ulog::open(Path::new("flight.ulg"), &options)?;
//! for record in &mut reader {
//!     match record {
//!         Record::Message(message) => println!("{message:?}"),
//!         // A horizon-stabilised gimbal's sample (not with joint angles):
//!         // `boresight_inputs::horizon::References` makes its reference vehicle.
//!         Record::Horizon(sample) => println!("{sample:?}"),
//!         Record::Bad(bad) => eprintln!("byte {}: {} ({})", bad.offset, bad.reason, bad.detail),
//!     }
//! }
//! for note in &reader.summary().notes {
//!     eprintln!("flight.ulg: {note}");
//! }
//! # Ok::<(), boresight_inputs::source::OpenError>(())
//! ```

mod wire;

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufReader, Read};
use std::path::{Path, PathBuf};

use boresight_schemas::{Attitude, Geo, Gimbal, Message, VehicleId};

use crate::clock::{self, BootClock};
use crate::geoid::GeoidGrid;
use crate::source::{Bad, HorizonSample, OpenError, Record, Summary};
use crate::vehicle::{self, GimbalKind, ReadOptions, YawFrame};
use wire::{Field, Formats, LayoutError, Next, Prim, Stream};

pub use wire::MAGIC;

/// Most clock knots kept (one per second of boot time with a GPS time: 12 days).
pub const MAX_CLOCK_KNOTS: u64 = 1 << 20;

/// The bits of `failure_flags` that make a gimbal's reported attitude suspect (encoder,
/// motor, power, software, communication fault, calibration running), exactly the
/// MAVLink bridge's: at a limit or without a manager the attitude is still true.
pub const GIMBAL_FAULT_BITS: u64 = 0x1F8;

const ATTITUDE: &str = "vehicle_attitude";
const GLOBAL_POSITION: &str = "vehicle_global_position";
const GIMBAL: &str = "gimbal_device_attitude_status";
/// PX4 renamed its raw GPS topic: older logs have `vehicle_gps_position` only, newer ones
/// `sensor_gps` (and `vehicle_gps_position` as the blended one, preferred when present).
const GPS_TOPICS: [&str; 2] = ["vehicle_gps_position", "sensor_gps"];

/// Longest topic name kept for the summary's counts.
const MAX_NAME: usize = 64;

/// Whether `head` (the file's first bytes, at least 7) starts with the ULog magic.
pub fn is_ulog(head: &[u8]) -> bool {
    head.starts_with(&MAGIC)
}

/// Opens a ULog: reads the GPS topic for the clock (unless
/// [`ReadOptions::clock_offset_ns`] gives it), checks the settings the file needs, and
/// returns the streaming reader of its messages.
pub fn open(path: &Path, options: &ReadOptions) -> Result<UlogReader<BufReader<File>>, OpenError> {
    let file = || {
        File::open(path)
            .map(|f| BufReader::with_capacity(1 << 16, f))
            .map_err(|e| OpenError::io(path, e))
    };
    UlogReader::new(path, file()?, file()?, options)
}

/// The streaming reader: an iterator of [`Record`]s in file order. Its [`Summary`] is
/// complete once the iterator has returned `None`.
#[derive(Debug)]
pub struct UlogReader<R> {
    stream: Stream<R>,
    state: State,
}

/// Everything but the stream, so that a message body borrowed from the stream's buffer
/// can be mapped by `&mut State`.
#[derive(Debug)]
struct State {
    path: PathBuf,
    vehicle: VehicleId,
    gimbal_instance: u8,
    /// The yaw setting of a horizon-stabilised gimbal; `None` for joint angles.
    horizon: Option<YawFrame>,
    formats: Formats,
    subs: Subscriptions,
    clock: BootClock,
    dropouts: u64,
    dropout_ms: u64,
    /// Skipped messages by `msg_type`.
    kinds: [u64; 256],
    /// Topics whose unusable definition was already noted (bit per [`Role`] kind).
    noted: u8,
    /// `alt` is AMSL where `alt_ellipsoid` is not logged: EGM96 through this grid.
    geoid: GeoidGrid,
    summary: Summary,
    done: bool,
}

#[derive(Debug)]
struct Sub {
    name: Box<str>,
    multi_id: u8,
    role: Role,
    count: u64,
}

/// The subscriptions by `msg_id`. PX4's logger numbers its subscriptions from 0 without
/// gaps: those sit in `dense` at their own index. Any other numbering goes to `sparse`, so
/// memory follows the subscriptions there are, not the largest `msg_id` (a table indexed
/// by it would hold 65 536 slots for one subscription numbered 65 535), and no insertion
/// shifts the others.
#[derive(Debug, Default)]
struct Subscriptions {
    dense: Vec<Sub>,
    sparse: BTreeMap<u16, Sub>,
}

impl Subscriptions {
    fn get(&self, msg_id: u16) -> Option<&Sub> {
        match self.dense.get(usize::from(msg_id)) {
            Some(sub) => Some(sub),
            None => self.sparse.get(&msg_id),
        }
    }

    fn get_mut(&mut self, msg_id: u16) -> Option<&mut Sub> {
        match self.dense.get_mut(usize::from(msg_id)) {
            Some(sub) => Some(sub),
            None => self.sparse.get_mut(&msg_id),
        }
    }

    /// Adds `sub` as `msg_id`, handing back the subscription it replaces.
    fn insert(&mut self, msg_id: u16, sub: Sub) -> Option<Sub> {
        if let Some(old) = self.get_mut(msg_id) {
            return Some(std::mem::replace(old, sub));
        }
        if usize::from(msg_id) == self.dense.len() {
            self.dense.push(sub);
        } else {
            self.sparse.insert(msg_id, sub);
        }
        None
    }

    fn iter(&self) -> impl Iterator<Item = &Sub> {
        self.dense.iter().chain(self.sparse.values())
    }
}

#[derive(Debug)]
enum Role {
    Ignored,
    Attitude(AttitudeLayout),
    Geo(GeoLayout),
    Gimbal(GimbalLayout),
}

/// The sample time of a topic: `timestamp_sample` where it is a `uint64_t`, else
/// `timestamp`.
#[derive(Clone, Copy, Debug)]
struct StampLayout {
    timestamp: Field,
    sample: Option<Field>,
}

#[derive(Debug)]
struct AttitudeLayout {
    stamp: StampLayout,
    q: Field,
}

#[derive(Debug)]
struct GeoLayout {
    stamp: StampLayout,
    lat: Field,
    lon: Field,
    alt: Field,
    alt_ellipsoid: Option<Field>,
    eph: Option<Field>,
    epv: Option<Field>,
    vel: Option<[Field; 3]>,
    valid: Vec<Field>,
}

#[derive(Debug)]
struct GimbalLayout {
    stamp: StampLayout,
    q: Field,
    failure_flags: Option<Field>,
    device_flags: Option<Field>,
}

#[derive(Debug)]
struct GpsLayout {
    timestamp: Field,
    utc: Field,
}

/// A required field (`Err` with the sentence why the topic cannot be used).
fn required(formats: &Formats, topic: &str, name: &str) -> Result<Field, String> {
    match formats.field(topic, name) {
        Ok(f) => Ok(f),
        Err(LayoutError::Absent) => Err(format!("{topic} has no field {name}")),
        Err(LayoutError::Bad(why)) => Err(format!("{topic}: {why}")),
    }
}

fn optional(formats: &Formats, topic: &str, name: &str) -> Option<Field> {
    formats.field(topic, name).ok()
}

fn stamp_layout(formats: &Formats, topic: &str) -> Result<StampLayout, String> {
    let timestamp = required(formats, topic, "timestamp")?;
    if timestamp.prim != Prim::U64 || timestamp.len != 1 {
        return Err(format!(
            "{topic}.timestamp is not a uint64_t (the only type PX4 logs; others are not read)"
        ));
    }
    let sample =
        optional(formats, topic, "timestamp_sample").filter(|f| f.prim == Prim::U64 && f.len == 1);
    Ok(StampLayout { timestamp, sample })
}

fn quaternion(formats: &Formats, topic: &str) -> Result<Field, String> {
    let q = required(formats, topic, "q")?;
    if q.len != 4 {
        return Err(format!("{topic}.q is not an array of 4"));
    }
    Ok(q)
}

fn gps_layout(formats: &Formats, topic: &str) -> Result<GpsLayout, String> {
    Ok(GpsLayout {
        timestamp: stamp_layout(formats, topic)?.timestamp,
        utc: required(formats, topic, "time_utc_usec")?,
    })
}

/// The 'B' message's appended-data offsets, or why the file must be refused.
fn flag_bits(body: &[u8]) -> Result<Vec<u64>, String> {
    let incompat = body.get(8..16).unwrap_or(&[]);
    for (i, &byte) in incompat.iter().enumerate() {
        let known = if i == 0 { 0x01 } else { 0x00 };
        if byte & !known != 0 {
            return Err(format!(
                "incompatible flag bits set (incompat_flags[{i}] = {byte:#04x}): a newer ULog \
                 this reader does not know, which the spec forbids reading"
            ));
        }
    }
    if incompat.first().is_some_and(|b| b & 1 != 0) {
        let offsets = (0..3)
            .filter_map(|i| {
                let at = 16 + 8 * i;
                body.get(at..at + 8)
                    .and_then(|b| b.try_into().ok())
                    .map(u64::from_le_bytes)
            })
            .filter(|&o| o != 0)
            .collect();
        return Ok(offsets);
    }
    Ok(Vec::new())
}

/// An 'A' message: (multi_id, msg_id, message name).
fn add_logged(body: &[u8]) -> Option<(u8, u16, &str)> {
    let multi_id = *body.first()?;
    let msg_id = u16::from_le_bytes(body.get(1..3)?.try_into().ok()?);
    let name = std::str::from_utf8(body.get(3..)?).ok()?;
    Some((multi_id, msg_id, name))
}

fn clip(name: &str) -> Box<str> {
    match name.char_indices().nth(MAX_NAME) {
        Some((i, _)) => name[..i].into(),
        None => name.into(),
    }
}

/// What the first pass learns: the GPS clock pairs and which topics the file logs.
#[derive(Debug, Default)]
struct Prescan {
    /// By [`GPS_TOPICS`] index: the clock fit, its pairs, knots.
    gps: [(BootClock, u64, u64); 2],
    /// (topic, multi_id) of the topics this reader maps, as subscribed.
    present: Vec<(&'static str, u8)>,
}

impl Prescan {
    fn instances(&self, topic: &str) -> Vec<u8> {
        let mut ids: Vec<u8> = self
            .present
            .iter()
            .filter(|(t, _)| *t == topic)
            .map(|&(_, m)| m)
            .collect();
        ids.sort_unstable();
        ids.dedup();
        ids
    }

    fn has(&self, topic: &str, instance: u8) -> bool {
        self.present.contains(&(topic_name(topic), instance))
    }
}

fn topic_name(name: &str) -> &'static str {
    [
        ATTITUDE,
        GLOBAL_POSITION,
        GIMBAL,
        GPS_TOPICS[0],
        GPS_TOPICS[1],
    ]
    .into_iter()
    .find(|t| *t == name)
    .unwrap_or("")
}

fn not_ulog(path: &Path, why: String) -> OpenError {
    OpenError::NotThisFormat {
        path: path.to_path_buf(),
        format: "ULog",
        why,
    }
}

fn prescan<R: Read>(path: &Path, reader: R, options: &ReadOptions) -> Result<Prescan, OpenError> {
    let (mut stream, _) = Stream::new(reader).map_err(|why| not_ulog(path, why))?;
    let mut formats = Formats::default();
    let mut gps: HashMap<u16, (usize, GpsLayout)> = HashMap::new();
    let mut out = Prescan::default();
    let gps_instance = options.settings.gps_instance;
    loop {
        let mut appended = None;
        match stream.next() {
            Next::Message { offset, kind, body } => match kind {
                b'B' if offset == wire::HEADER_LEN as u64 => {
                    appended = Some(flag_bits(body).map_err(|why| not_ulog(path, why))?);
                }
                b'F' => {
                    let _ = formats.add(body);
                }
                b'A' => {
                    let Some((multi_id, msg_id, name)) = add_logged(body) else {
                        continue;
                    };
                    gps.remove(&msg_id);
                    let topic = topic_name(name);
                    if topic.is_empty() {
                        continue;
                    }
                    if !out.present.contains(&(topic, multi_id)) {
                        out.present.push((topic, multi_id));
                    }
                    if let Some(which) = GPS_TOPICS.iter().position(|t| *t == topic)
                        && multi_id == gps_instance
                        && let Ok(layout) = gps_layout(&formats, topic)
                    {
                        gps.insert(msg_id, (which, layout));
                    }
                }
                b'D' => {
                    let Some(msg_id) = body.get(..2).and_then(|b| b.try_into().ok()) else {
                        continue;
                    };
                    let Some((which, layout)) = gps.get(&u16::from_le_bytes(msg_id)) else {
                        continue;
                    };
                    let data = body.get(2..).unwrap_or(&[]);
                    let (Some(boot_us), Some(utc_us)) =
                        (layout.timestamp.u64_at(data, 0), layout.utc.u64_at(data, 0))
                    else {
                        continue;
                    };
                    // A receiver without a time fix reports 0.
                    if utc_us == 0 {
                        continue;
                    }
                    let Some(fit) = out.gps.get_mut(*which) else {
                        continue;
                    };
                    fit.1 += 1;
                    let gnss = clock::utc_to_gnss_ns(i128::from(utc_us) * 1000);
                    if let (Some(boot_ns), Some(gnss)) = (boot_us.checked_mul(1000), gnss)
                        && fit.2 < MAX_CLOCK_KNOTS
                        && fit.0.add(boot_ns, gnss)
                    {
                        fit.2 += 1;
                    }
                }
                _ => {}
            },
            Next::Cut { .. } => {}
            Next::End(_) => break,
        }
        if let Some(offsets) = appended {
            stream.set_appended(offsets);
        }
    }
    Ok(out)
}

impl<R: Read> UlogReader<R> {
    /// A reader of the ULog that `prescan` and `main` both read from its start (two
    /// handles on the same bytes: the first pass fits the clock, the second streams).
    /// `path` names the file in errors.
    pub fn new(
        path: &Path,
        prescan_reader: R,
        main: R,
        options: &ReadOptions,
    ) -> Result<Self, OpenError> {
        let mut scan = prescan(path, prescan_reader, options)?;
        let (stream, header) = Stream::new(main).map_err(|why| not_ulog(path, why))?;
        let vehicle = &options.vehicle;
        let settings = &options.settings;
        let mut summary = Summary::default();
        if header.version > 1 {
            summary.notes.push(format!(
                "ULog version {} (this reader knows 1): read as version 1, as the spec asks",
                header.version
            ));
        }

        // The clock: by hand, else the GPS topic the log has (the blended one first).
        let clock = if let Some(offset) = options.clock_offset_ns {
            summary.clock = Some(format!(
                "given by hand: GNSS = boot clock + {:.6} s",
                offset as f64 * 1e-9
            ));
            BootClock::constant(offset)
        } else {
            let gps = std::mem::take(&mut scan.gps);
            let chosen = (0..2).find(|&i| gps.get(i).is_some_and(|g| g.2 > 0));
            let Some((which, (fit, pairs, knots))) =
                chosen.and_then(|i| gps.into_iter().nth(i).map(|g| (i, g)))
            else {
                let instance = settings.gps_instance;
                let logged: Vec<String> = GPS_TOPICS
                    .iter()
                    .flat_map(|t| {
                        scan.instances(t)
                            .into_iter()
                            .map(move |m| format!("{t} instance {m}"))
                    })
                    .collect();
                let why = if logged.is_empty() {
                    "it logs neither vehicle_gps_position nor sensor_gps: add one to the logger's topics".to_string()
                } else {
                    format!(
                        "no time_utc_usec in vehicle_gps_position or sensor_gps instance {instance} \
                         (logged: {}; `gps_instance` in [vehicles.{vehicle}] picks another)",
                        logged.join(", ")
                    )
                };
                return Err(OpenError::NoClock {
                    path: path.to_path_buf(),
                    why,
                });
            };
            let name = GPS_TOPICS.get(which).copied().unwrap_or("GPS");
            summary.clock = Some(format!(
                "{name} instance {} time_utc_usec against timestamp: {pairs} pairs, {knots} knots, {} refused as glitches",
                settings.gps_instance,
                fit.refused()
            ));
            if knots >= MAX_CLOCK_KNOTS {
                summary.notes.push(format!(
                    "{name}: the clock fit keeps {MAX_CLOCK_KNOTS} knots (one per second); the last offset holds after them"
                ));
            }
            fit
        };

        // The gimbal: its kind must be configured when the log has it.
        let gimbal_instance = settings.gimbal_instance;
        let mut horizon = None;
        if scan.has(GIMBAL, gimbal_instance) {
            if let GimbalKind::HorizonStabilised { yaw_frame, .. } =
                settings.gimbal_kind(path, vehicle)?
            {
                horizon = Some(*yaw_frame);
            }
        } else {
            let others = scan.instances(GIMBAL);
            summary.notes.push(if others.is_empty() {
                format!(
                    "it has no {GIMBAL}: add it to the logger's topics, or give the gimbal angles in another file"
                )
            } else {
                format!(
                    "it has {GIMBAL} only as instance(s) {others:?}, not instance {gimbal_instance}: \
                     set `gimbal_instance` in [vehicles.{vehicle}]"
                )
            });
        }
        if !scan.has(ATTITUDE, 0) {
            summary.notes.push(format!(
                "it has no {ATTITUDE} (instance 0): add it to the logger's topics, or give the attitude in another file"
            ));
        }
        if !scan.has(GLOBAL_POSITION, 0) {
            summary.notes.push(format!(
                "it has no {GLOBAL_POSITION} (instance 0): add it to the logger's topics, or give the vehicle's positions in another file"
            ));
        }
        if settings.camera(vehicle).is_none() {
            summary.notes.push(format!(
                "a ULog carries no camera: give focal_length_m, pixel_pitch_m and resolution_px in [vehicles.{vehicle}], or a file with the camera"
            ));
        }
        if settings.lever_arm_m.is_none() {
            summary.notes.push(format!(
                "a ULog carries no lever arm: give lever_arm_m in [vehicles.{vehicle}], or a file with the mount"
            ));
        }

        Ok(Self {
            stream,
            state: State {
                path: path.to_path_buf(),
                vehicle: vehicle.clone(),
                gimbal_instance,
                horizon,
                formats: Formats::default(),
                subs: Subscriptions::default(),
                clock,
                dropouts: 0,
                dropout_ms: 0,
                kinds: [0; 256],
                noted: 0,
                geoid: GeoidGrid::new(),
                summary,
                done: false,
            },
        })
    }

    /// What was read, skipped and lacking (complete once the iterator has ended).
    pub fn summary(&self) -> &Summary {
        &self.state.summary
    }

    /// The file this reader reads.
    pub fn path(&self) -> &Path {
        &self.state.path
    }
}

impl<R: Read> Iterator for UlogReader<R> {
    type Item = Record;

    fn next(&mut self) -> Option<Record> {
        if self.state.done {
            return None;
        }
        loop {
            let mut appended = None;
            let record = match self.stream.next() {
                Next::Message { offset, kind, body } => match kind {
                    b'D' => self.state.data(offset, body),
                    b'A' => self.state.add(offset, body),
                    b'F' => self.state.format(offset, body),
                    b'O' => {
                        self.state.dropout(body);
                        None
                    }
                    b'B' if offset == wire::HEADER_LEN as u64 => {
                        // Checked by the first pass: the same bytes cannot fail here.
                        appended = flag_bits(body).ok();
                        None
                    }
                    _ => {
                        if let Some(n) = self.state.kinds.get_mut(usize::from(kind)) {
                            *n += 1;
                        }
                        None
                    }
                },
                Next::Cut {
                    offset,
                    appended_at,
                } => Some(Err(bad(
                    offset,
                    "cut_message",
                    format!(
                        "a message cut off where appended data begins (byte {appended_at}): discarded, as the spec asks"
                    ),
                ))),
                Next::End(why) => {
                    self.state.finish(why);
                    return None;
                }
            };
            if let Some(offsets) = appended {
                self.stream.set_appended(offsets);
            }
            match record {
                Some(Ok(record)) => {
                    self.state.summary.count(&record);
                    return Some(record);
                }
                Some(Err(bad)) => {
                    self.state.summary.count_bad(&bad);
                    return Some(Record::Bad(bad));
                }
                None => {}
            }
        }
    }
}

type Mapped = Option<Result<Record, Bad>>;

fn bad(offset: u64, reason: &'static str, detail: String) -> Bad {
    Bad {
        offset,
        line: None,
        reason,
        detail,
    }
}

impl State {
    fn format(&mut self, offset: u64, body: &[u8]) -> Mapped {
        self.formats
            .add(body)
            .err()
            .map(|why| Err(bad(offset, "bad_format", why)))
    }

    fn dropout(&mut self, body: &[u8]) {
        if let Some(ms) = body.get(..2).and_then(|b| b.try_into().ok()) {
            self.dropouts += 1;
            self.dropout_ms += u64::from(u16::from_le_bytes(ms));
        }
    }

    /// Notes once per topic that its definition cannot be used.
    fn unusable(&mut self, bit: u8, why: String) {
        if self.noted & bit == 0 {
            self.noted |= bit;
            self.summary
                .notes
                .push(format!("{why}: its messages are not used"));
        }
    }

    fn add(&mut self, offset: u64, body: &[u8]) -> Mapped {
        let Some((multi_id, msg_id, name)) = add_logged(body) else {
            return Some(Err(bad(
                offset,
                "bad_subscription",
                format!("an 'A' message of {} bytes, not a subscription", body.len()),
            )));
        };
        let f = &self.formats;
        let role = match name {
            ATTITUDE if multi_id == 0 => stamp_layout(f, name).and_then(|stamp| {
                Ok(Role::Attitude(AttitudeLayout {
                    stamp,
                    q: quaternion(f, name)?,
                }))
            }),
            GLOBAL_POSITION if multi_id == 0 => stamp_layout(f, name).and_then(|stamp| {
                let vel = match (
                    optional(f, name, "vel_n"),
                    optional(f, name, "vel_e"),
                    optional(f, name, "vel_d"),
                ) {
                    (Some(n), Some(e), Some(d)) => Some([n, e, d]),
                    _ => None,
                };
                Ok(Role::Geo(GeoLayout {
                    stamp,
                    lat: required(f, name, "lat")?,
                    lon: required(f, name, "lon")?,
                    alt: required(f, name, "alt")?,
                    alt_ellipsoid: optional(f, name, "alt_ellipsoid"),
                    eph: optional(f, name, "eph"),
                    epv: optional(f, name, "epv"),
                    vel,
                    valid: ["lat_lon_valid", "alt_valid"]
                        .into_iter()
                        .filter_map(|v| optional(f, name, v))
                        .collect(),
                }))
            }),
            GIMBAL if multi_id == self.gimbal_instance => stamp_layout(f, name).and_then(|stamp| {
                let device_flags = optional(f, name, "device_flags");
                if self.horizon == Some(YawFrame::FromFlags) && device_flags.is_none() {
                    return Err(format!(
                        "{name} has no device_flags, which say the yaw frame of a gimbal with \
                         yaw_frame = \"from_flags\": set yaw_frame = \"vehicle\" or \"earth\" in \
                         [vehicles.{}] gimbal",
                        self.vehicle
                    ));
                }
                Ok(Role::Gimbal(GimbalLayout {
                    stamp,
                    q: quaternion(f, name)?,
                    failure_flags: optional(f, name, "failure_flags"),
                    device_flags,
                }))
            }),
            _ => Ok(Role::Ignored),
        };
        let role = match role {
            Ok(role) => role,
            Err(why) => {
                let bit = match name {
                    ATTITUDE => 1,
                    GLOBAL_POSITION => 2,
                    _ => 4,
                };
                self.unusable(bit, why);
                Role::Ignored
            }
        };
        if let Role::Geo(g) = &role
            && g.alt_ellipsoid.is_none()
            && self.noted & 8 == 0
        {
            self.noted |= 8;
            self.summary.notes.push(format!(
                "{GLOBAL_POSITION} has no alt_ellipsoid: heights above the ellipsoid are its alt (AMSL) plus the EGM96 undulation"
            ));
        }
        let previous = self.subs.insert(
            msg_id,
            Sub {
                name: clip(name),
                multi_id,
                role,
                count: 0,
            },
        )?;
        self.fold(&previous);
        Some(Err(bad(
            offset,
            "duplicate_msg_id",
            format!(
                "msg_id {msg_id} subscribed again (was {}, now {}): the spec forbids reusing it",
                previous.name,
                clip(name)
            ),
        )))
    }

    /// Adds a subscription's skipped-message count to the summary.
    fn fold(&mut self, sub: &Sub) {
        if sub.count > 0 && matches!(sub.role, Role::Ignored) {
            let key = if sub.multi_id == 0 {
                sub.name.to_string()
            } else {
                format!("{} (instance {})", sub.name, sub.multi_id)
            };
            *self.summary.ignored.entry(key).or_default() += sub.count;
        }
    }

    fn gnss(&self, offset: u64, stamp: StampLayout, data: &[u8]) -> Result<u64, Bad> {
        let boot_us = stamp
            .sample
            .and_then(|f| f.u64_at(data, 0))
            .or_else(|| stamp.timestamp.u64_at(data, 0))
            .ok_or_else(|| {
                bad(
                    offset,
                    "short_data",
                    "the message ends before its timestamp".into(),
                )
            })?;
        let boot_ns = boot_us.checked_mul(1000).ok_or_else(|| {
            bad(
                offset,
                "bad_timestamp",
                format!("timestamp {boot_us} µs is past any clock"),
            )
        })?;
        self.clock.to_gnss_ns(boot_ns).ok_or_else(|| {
            bad(
                offset,
                "before_epoch",
                format!("boot time {boot_us} µs maps before the Unix epoch"),
            )
        })
    }

    fn data(&mut self, offset: u64, body: &[u8]) -> Mapped {
        let Some(msg_id) = body.get(..2).and_then(|b| b.try_into().ok()) else {
            return Some(Err(bad(
                offset,
                "short_data",
                "a 'D' message without msg_id".into(),
            )));
        };
        let msg_id = u16::from_le_bytes(msg_id);
        let data = body.get(2..).unwrap_or(&[]);
        let Some(sub) = self.subs.get_mut(msg_id) else {
            return Some(Err(bad(
                offset,
                "unknown_msg_id",
                format!("data of msg_id {msg_id}, which no 'A' message subscribed"),
            )));
        };
        sub.count += 1;
        let sub = self.subs.get(msg_id)?;
        let short = || {
            bad(
                offset,
                "short_data",
                format!("{} ends before its fields", sub.name),
            )
        };
        let vehicle = self.vehicle.clone();
        let mut horizon = None;
        let message = match &sub.role {
            Role::Ignored => return None,
            Role::Attitude(l) => {
                let Some(q) = quat(l.q, data) else {
                    return Some(Err(short()));
                };
                let stamp_ns = match self.gnss(offset, l.stamp, data) {
                    Ok(s) => s,
                    Err(b) => return Some(Err(b)),
                };
                match vehicle::attitude_angles(q) {
                    Ok([yaw_rad, pitch_rad, roll_rad]) => Message::Attitude(Attitude {
                        vehicle,
                        stamp_ns,
                        yaw_rad,
                        pitch_rad,
                        roll_rad,
                    }),
                    Err(reason) => {
                        return Some(Err(bad(offset, reason, format!("{ATTITUDE}.q = {q:?}"))));
                    }
                }
            }
            Role::Gimbal(l) => {
                let Some(q) = quat(l.q, data) else {
                    return Some(Err(short()));
                };
                if let Some(flags) = l.failure_flags.and_then(|f| f.u64_at(data, 0))
                    && flags & GIMBAL_FAULT_BITS != 0
                {
                    return Some(Err(bad(
                        offset,
                        "gimbal_failure",
                        format!(
                            "{GIMBAL}.failure_flags = {flags:#x}: the reported attitude is suspect"
                        ),
                    )));
                }
                let stamp_ns = match self.gnss(offset, l.stamp, data) {
                    Ok(s) => s,
                    Err(b) => return Some(Err(b)),
                };
                if let Some(frame) = self.horizon {
                    let flags = l.device_flags.and_then(|f| f.u64_at(data, 0)).unwrap_or(0);
                    horizon = Some(frame.resolve(u16::try_from(flags).unwrap_or(0)));
                }
                match vehicle::joint_gimbal_angles(q) {
                    Ok([yaw_rad, pitch_rad, roll_rad]) => Message::Gimbal(Gimbal {
                        vehicle,
                        stamp_ns,
                        yaw_rad,
                        pitch_rad,
                        roll_rad,
                    }),
                    Err(reason) => {
                        return Some(Err(bad(offset, reason, format!("{GIMBAL}.q = {q:?}"))));
                    }
                }
            }
            Role::Geo(l) => {
                let (Some(lat_deg), Some(lon_deg), Some(alt)) = (
                    l.lat.f64_at(data, 0),
                    l.lon.f64_at(data, 0),
                    l.alt.f64_at(data, 0),
                ) else {
                    return Some(Err(short()));
                };
                if l.valid.iter().any(|f| f.u64_at(data, 0) == Some(0)) {
                    return Some(Err(bad(
                        offset,
                        "geo_not_valid",
                        format!("{GLOBAL_POSITION}: lat_lon_valid or alt_valid is false"),
                    )));
                }
                let stamp_ns = match self.gnss(offset, l.stamp, data) {
                    Ok(s) => s,
                    Err(b) => return Some(Err(b)),
                };
                let alt_m = match l.alt_ellipsoid.and_then(|f| f.f64_at(data, 0)) {
                    Some(h) => h,
                    None => self.geoid.amsl_to_ellipsoid_m(lat_deg, lon_deg, alt),
                };
                let accuracy = |f: Option<Field>| {
                    f.and_then(|f| f.f64_at(data, 0))
                        .filter(|a| a.is_finite() && *a >= 0.0)
                };
                let vel_ned_mps = l.vel.and_then(|[n, e, d]| {
                    let v = [n.f64_at(data, 0)?, e.f64_at(data, 0)?, d.f64_at(data, 0)?];
                    v.iter().all(|c| c.is_finite()).then_some(v)
                });
                Message::Geo(Geo {
                    vehicle,
                    stamp_ns,
                    lat_deg,
                    lon_deg,
                    alt_m,
                    vel_ned_mps,
                    h_acc_m: accuracy(l.eph),
                    v_acc_m: accuracy(l.epv),
                })
            }
        };
        Some(match message.validate() {
            Ok(()) => Ok(match (horizon, message) {
                (Some(yaw), Message::Gimbal(gimbal)) => {
                    Record::Horizon(HorizonSample { gimbal, yaw })
                }
                (_, message) => Record::Message(message),
            }),
            Err(e) => Err(bad(offset, "invalid", format!("{}: {e}", sub.name))),
        })
    }

    fn finish(&mut self, why: Option<String>) {
        self.done = true;
        self.summary.stopped_early = why;
        let subs = std::mem::take(&mut self.subs);
        for sub in subs.iter() {
            self.fold(sub);
        }
        for (kind, &n) in self.kinds.iter().enumerate() {
            if n > 0 {
                let kind = u8::try_from(kind).unwrap_or(b'?');
                let name = match kind {
                    b'I' => "'I' info",
                    b'M' => "'M' multi info",
                    b'P' => "'P' parameter",
                    b'Q' => "'Q' default parameter",
                    b'L' => "'L' logged string",
                    b'C' => "'C' tagged logged string",
                    b'S' => "'S' sync",
                    b'R' => "'R' remove logged",
                    b'B' => "'B' flag bits (not first)",
                    _ => "unknown message type",
                };
                *self.summary.ignored.entry(name.to_string()).or_default() += n;
            }
        }
        if self.dropouts > 0 {
            self.summary.notes.push(format!(
                "{} logging dropouts, {} ms lost in total: the logger could not keep up and the streams have gaps there",
                self.dropouts, self.dropout_ms
            ));
        }
    }
}

fn quat(q: Field, data: &[u8]) -> Option<[f32; 4]> {
    Some([
        q.f32_at(data, 0)?,
        q.f32_at(data, 1)?,
        q.f32_at(data, 2)?,
        q.f32_at(data, 3)?,
    ])
}

#[cfg(test)]
mod tests;
