//! The rosbag2 MCAP reader and its topic mapping.
//!
//! A bag is read twice, streaming both times: a first pass reads only the channels and
//! PX4's GPS topic (`SensorGps`), to learn which vehicles log what (a gimbal with no kind
//! configured is refused before anything is handed over) and to fit each vehicle's PX4
//! clock; the second pass decodes and maps every wanted topic. PX4 messages carry no
//! header: their `timestamp` (µs on the autopilot's clock) is mapped to GNSS time through
//! `SensorGps.time_utc_usec` against `timestamp` (+ `timestamp_time_relative` where the
//! definition has it), fitted by [`BootClock`]; without a GPS topic the bag's log time
//! (the recorder's UTC system clock) is used, and said. Header stamps (`camera_info`,
//! detections, `fix`) are UTC system time, mapped by [`clock::utc_to_gnss_ns`].
//!
//! MCAP records: <https://mcap.dev/spec> ("Records": Header, Schema, Channel, Message);
//! rosbag2's metadata: <https://github.com/ros2/rosbag2#metadata> (`relative_file_paths`).

use std::collections::{BTreeMap, BTreeSet, HashMap, VecDeque};
use std::io::Read;
use std::path::{Path, PathBuf};

use boresight_schemas::{Attitude, Camera, Geo, Gimbal, GimbalKind, Message, Track, VehicleId};
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
use serde::{Deserialize, Serialize};

use super::cdr::{Item, Program, Value};
use super::msgdef;
use crate::clock::{self, BootClock};
use crate::geoid::GeoidGrid;
use crate::source::{Bad, HorizonSample, OpenError, Record, Summary};
use crate::vehicle::{self, VehicleSettings};

/// The largest MCAP record, and chunk compressed or decompressed, that is read (64 MiB;
/// rosbag2's chunks are about 1 MB). A larger claim ends the file there.
pub const RECORD_LIMIT: usize = 64 << 20;
/// Bytes of schema text kept per file at most (a bag's schemas are a few tens of kB).
const SCHEMA_BYTES_LIMIT: usize = 16 << 20;
/// Schemas and channels per file at most (a bag has tens).
const TABLE_LIMIT: usize = 65_536;
/// Largest read of the file at a time.
const READ_SIZE: usize = 64 << 10;

/// The topics read, relative to each vehicle's namespace (`/<vehicle>/<topic>`): the
/// `[ros2.topics]` table of boresight.toml. PX4's versioned names (`…_v1`) match too.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Topics {
    /// `px4_msgs/msg/VehicleAttitude` → attitude.
    pub vehicle_attitude: String,
    /// `px4_msgs/msg/VehicleGlobalPosition` → geo.
    pub vehicle_global_position: String,
    /// `px4_msgs/msg/GimbalDeviceAttitudeStatus` → gimbal.
    pub gimbal_device_attitude_status: String,
    /// `px4_msgs/msg/SensorGps` → the PX4 clock.
    pub vehicle_gps_position: String,
    /// `sensor_msgs/msg/CameraInfo` → camera.
    pub camera_info: String,
    /// `vision_msgs/msg/Detection2DArray` → track.
    pub detections: String,
    /// `sensor_msgs/msg/NavSatFix` → geo (of a vehicle without the estimator's position,
    /// or a target).
    pub fix: String,
}

impl Default for Topics {
    fn default() -> Self {
        Self {
            vehicle_attitude: "fmu/out/vehicle_attitude".into(),
            vehicle_global_position: "fmu/out/vehicle_global_position".into(),
            gimbal_device_attitude_status: "fmu/out/gimbal_device_attitude_status".into(),
            vehicle_gps_position: "fmu/out/vehicle_gps_position".into(),
            camera_info: "camera/camera_info".into(),
            detections: "tracker/detections".into(),
            fix: "fix".into(),
        }
    }
}

/// What a channel's messages become.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
enum Role {
    Attitude,
    GlobalPosition,
    Gps,
    Gimbal,
    CameraInfo,
    Detections,
    Fix,
}

impl Role {
    /// The message types accepted (PX4 before v1.14 named the GPS type `VehicleGpsPosition`).
    fn types(self) -> &'static [&'static str] {
        match self {
            Self::Attitude => &["px4_msgs/msg/VehicleAttitude"],
            Self::GlobalPosition => &["px4_msgs/msg/VehicleGlobalPosition"],
            Self::Gps => &["px4_msgs/msg/SensorGps", "px4_msgs/msg/VehicleGpsPosition"],
            Self::Gimbal => &["px4_msgs/msg/GimbalDeviceAttitudeStatus"],
            Self::CameraInfo => &["sensor_msgs/msg/CameraInfo"],
            Self::Detections => &["vision_msgs/msg/Detection2DArray"],
            Self::Fix => &["sensor_msgs/msg/NavSatFix"],
        }
    }

    /// The fields read, by path; the mapping refers to them by index.
    fn paths(self) -> &'static [&'static str] {
        match self {
            Self::Attitude => &["timestamp", "timestamp_sample", "q"],
            Self::GlobalPosition => &[
                "timestamp",
                "timestamp_sample",
                "lat",
                "lon",
                "alt",
                "alt_ellipsoid",
                "eph",
                "epv",
                "vel_n",
                "vel_e",
                "vel_d",
            ],
            Self::Gps => &["timestamp", "time_utc_usec", "timestamp_time_relative"],
            Self::Gimbal => &[
                "timestamp",
                "timestamp_sample",
                "q",
                "failure_flags",
                "device_flags",
            ],
            Self::CameraInfo => &[
                "header.stamp.sec",
                "header.stamp.nanosec",
                "width",
                "height",
                "k",
                "K",
                "d",
                "D",
            ],
            Self::Detections => &[
                "header.stamp.sec",
                "header.stamp.nanosec",
                "detections.bbox.center.position.x",
                "detections.bbox.center.position.y",
                "detections.bbox.center.x",
                "detections.bbox.center.y",
                "detections.id",
                "detections.tracking_id",
            ],
            Self::Fix => &[
                "header.stamp.sec",
                "header.stamp.nanosec",
                "status.status",
                "latitude",
                "longitude",
                "altitude",
                "position_covariance",
                "position_covariance_type",
            ],
        }
    }

    fn is_px4(self) -> bool {
        matches!(
            self,
            Self::Attitude | Self::GlobalPosition | Self::Gps | Self::Gimbal
        )
    }
}

/// The vehicle and role of a topic `/<vehicle>/<relative>`.
fn role_of(topics: &Topics, topic: &str) -> Option<(VehicleId, Role)> {
    let rest = topic.strip_prefix('/')?;
    let (ns, rel) = rest.split_once('/')?;
    let vehicle = VehicleId::new(ns).ok()?;
    let table = [
        (&topics.vehicle_attitude, Role::Attitude),
        (&topics.vehicle_global_position, Role::GlobalPosition),
        (&topics.gimbal_device_attitude_status, Role::Gimbal),
        (&topics.vehicle_gps_position, Role::Gps),
        (&topics.camera_info, Role::CameraInfo),
        (&topics.detections, Role::Detections),
        (&topics.fix, Role::Fix),
    ];
    table
        .into_iter()
        .find(|(name, _)| topic_matches(rel, name.trim_matches('/')))
        .map(|(_, role)| (vehicle, role))
}

/// `rel` is `name` or PX4's versioned `name_vN`.
fn topic_matches(rel: &str, name: &str) -> bool {
    match rel.strip_prefix(name) {
        Some("") => true,
        Some(v) => v
            .strip_prefix("_v")
            .is_some_and(|n| !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit())),
        None => false,
    }
}

/// Whether `path` is a ROS 2 bag: a directory with `metadata.yaml`, or an MCAP file whose
/// header's profile is `ros2`.
pub fn is_ros2_bag(path: &Path) -> bool {
    if path.is_dir() {
        return path.join("metadata.yaml").is_file();
    }
    matches!(mcap_profile(path), Ok(Some(p)) if p == "ros2")
}

/// The profile of an MCAP file's header record; `None` for a file that is not MCAP.
fn mcap_profile(path: &Path) -> std::io::Result<Option<String>> {
    let mut head = Vec::with_capacity(4096);
    std::fs::File::open(path)?
        .take(4096)
        .read_to_end(&mut head)?;
    let Some(rest) = head.strip_prefix(mcap::MAGIC) else {
        return Ok(None);
    };
    // Header record: opcode 0x01, u64 length, then the profile string.
    let mut f = Fields(rest);
    if f.u8() != Some(mcap::records::op::HEADER) {
        return Ok(None);
    }
    let _len = f.u64();
    Ok(f.str().map(str::to_string))
}

/// The `.mcap` files of a bag: the file itself, or the directory's files in the order its
/// `metadata.yaml` lists them (`relative_file_paths`), else in name order.
fn bag_files(path: &Path) -> Result<Vec<PathBuf>, OpenError> {
    if !path.is_dir() {
        return Ok(vec![path.to_path_buf()]);
    }
    let not_bag = |why: String| OpenError::NotThisFormat {
        path: path.to_path_buf(),
        format: "ROS 2 bag",
        why,
    };
    let meta_path = path.join("metadata.yaml");
    let meta = std::fs::read_to_string(&meta_path).map_err(|e| OpenError::io(&meta_path, e))?;
    if let Some(id) = yaml_scalar(&meta, "storage_identifier")
        && id != "mcap"
    {
        {
            return Err(not_bag(format!(
                "its storage is {id}, not mcap: convert it with `ros2 bag convert` to the \
                 mcap storage"
            )));
        }
    }
    let mut files: Vec<PathBuf> = yaml_list(&meta, "relative_file_paths")
        .into_iter()
        .map(|f| path.join(f))
        .collect();
    if files.is_empty() {
        let entries = std::fs::read_dir(path).map_err(|e| OpenError::io(path, e))?;
        files = entries
            .filter_map(Result::ok)
            .map(|e| e.path())
            .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
            .collect();
        files.sort_by_key(|p| {
            let name = p.file_stem().and_then(|s| s.to_str()).unwrap_or("");
            let digits: String = name
                .chars()
                .rev()
                .take_while(char::is_ascii_digit)
                .collect();
            let n: u64 = digits
                .chars()
                .rev()
                .collect::<String>()
                .parse()
                .unwrap_or(0);
            (
                name.trim_end_matches(|c: char| c.is_ascii_digit())
                    .to_string(),
                n,
            )
        });
    }
    if files.is_empty() {
        return Err(not_bag("its metadata.yaml names no .mcap file".into()));
    }
    Ok(files)
}

/// The value of `key: value` anywhere in the YAML text (rosbag2's metadata is flat enough).
fn yaml_scalar<'a>(text: &'a str, key: &str) -> Option<&'a str> {
    text.lines().find_map(|l| {
        let v = l.trim().strip_prefix(key)?.strip_prefix(':')?;
        Some(v.trim().trim_matches(|c| c == '"' || c == '\''))
    })
}

/// The items of `key:` followed by `- item` lines.
fn yaml_list(text: &str, key: &str) -> Vec<String> {
    let mut lines = text
        .lines()
        .skip_while(|l| l.trim().strip_prefix(key).is_none_or(|r| r.trim() != ":"));
    if lines.next().is_none() {
        return Vec::new();
    }
    lines
        .map(str::trim)
        .take_while(|l| l.starts_with("- "))
        .map(|l| {
            l[2..]
                .trim()
                .trim_matches(|c| c == '"' || c == '\'')
                .to_string()
        })
        .collect()
}

/// The unread rest of a record's body; every length checked against it.
struct Fields<'a>(&'a [u8]);

impl<'a> Fields<'a> {
    fn take(&mut self, n: usize) -> Option<&'a [u8]> {
        let (a, b) = (self.0.get(..n)?, self.0.get(n..)?);
        self.0 = b;
        Some(a)
    }
    fn u8(&mut self) -> Option<u8> {
        self.take(1)?.first().copied()
    }
    fn u16(&mut self) -> Option<u16> {
        let b = self.take(2)?;
        Some(u16::from_le_bytes([*b.first()?, *b.get(1)?]))
    }
    fn u32(&mut self) -> Option<u32> {
        let b: [u8; 4] = self.take(4)?.try_into().ok()?;
        Some(u32::from_le_bytes(b))
    }
    fn u64(&mut self) -> Option<u64> {
        let b: [u8; 8] = self.take(8)?.try_into().ok()?;
        Some(u64::from_le_bytes(b))
    }
    fn bytes(&mut self) -> Option<&'a [u8]> {
        let n = self.u32()? as usize;
        self.take(n)
    }
    fn str(&mut self) -> Option<&'a str> {
        std::str::from_utf8(self.bytes()?).ok()
    }
}

/// One record of interest.
enum Ev<'a> {
    Header {
        profile: &'a str,
    },
    Schema {
        id: u16,
        name: &'a str,
        encoding: &'a str,
        data: &'a [u8],
    },
    Channel {
        id: u16,
        schema_id: u16,
        topic: &'a str,
        encoding: &'a str,
    },
    Message {
        channel: u16,
        log_time: u64,
        data: &'a [u8],
    },
}

fn parse_event(opcode: u8, body: &[u8]) -> Result<Option<Ev<'_>>, &'static str> {
    use mcap::records::op;
    let mut f = Fields(body);
    Ok(Some(match opcode {
        op::HEADER => Ev::Header {
            profile: f.str().ok_or("header")?,
        },
        op::SCHEMA => Ev::Schema {
            id: f.u16().ok_or("schema")?,
            name: f.str().ok_or("schema name")?,
            encoding: f.str().ok_or("schema encoding")?,
            data: f.bytes().ok_or("schema data")?,
        },
        op::CHANNEL => Ev::Channel {
            id: f.u16().ok_or("channel")?,
            schema_id: f.u16().ok_or("channel")?,
            topic: f.str().ok_or("channel topic")?,
            encoding: f.str().ok_or("channel message encoding")?,
        },
        op::MESSAGE => {
            let channel = f.u16().ok_or("message")?;
            let _sequence = f.u32().ok_or("message")?;
            let log_time = f.u64().ok_or("message")?;
            let _publish_time = f.u64().ok_or("message")?;
            Ev::Message {
                channel,
                log_time,
                data: f.0,
            }
        }
        _ => return Ok(None),
    }))
}

/// One MCAP file, streamed record by record.
struct McapFile {
    name: String,
    source: std::io::BufReader<std::fs::File>,
    reader: LinearReader,
    read_bytes: u64,
    read_size: usize,
    saw_footer: bool,
}

/// What one step of a file gave.
enum Step {
    Went,
    End,
    Cut(String),
}

impl McapFile {
    fn open(path: &Path) -> Result<Self, OpenError> {
        let file = std::fs::File::open(path).map_err(|e| OpenError::io(path, e))?;
        let mut source = std::io::BufReader::new(file);
        let mut head = [0u8; 8];
        let got = read_full(&mut source, &mut head).map_err(|e| OpenError::io(path, e))?;
        if got < 8 || head[..] != *mcap::MAGIC {
            return Err(OpenError::NotThisFormat {
                path: path.to_path_buf(),
                format: "ROS 2 bag (MCAP)",
                why: "it does not start with the MCAP magic".into(),
            });
        }
        let options = LinearReaderOptions::default()
            .with_skip_start_magic(true)
            .with_prevalidate_chunk_crcs(true)
            .with_record_length_limit(RECORD_LIMIT);
        Ok(Self {
            name: path
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default(),
            source,
            reader: LinearReader::new_with_options(options),
            read_bytes: 8,
            read_size: 4 << 10,
            saw_footer: false,
        })
    }

    /// Runs the reader to its next record and hands it to `handle` (with the byte offset
    /// the reader has reached).
    fn step(&mut self, handle: &mut dyn FnMut(Ev<'_>, u64)) -> Step {
        let result =
            std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| self.step_inner(handle)));
        result.unwrap_or_else(|_| Step::Cut("corrupt MCAP data: the reader gave up".into()))
    }

    fn step_inner(&mut self, handle: &mut dyn FnMut(Ev<'_>, u64)) -> Step {
        let at = self.read_bytes;
        match self.reader.next_event() {
            None => Step::End,
            Some(Err(mcap::McapError::UnexpectedEof)) => Step::Cut(if self.saw_footer {
                format!("the file ends at byte {at} after its footer, without the end magic")
            } else {
                format!("the file ends at byte {at} before its footer (the recording was cut)")
            }),
            Some(Err(e)) => Step::Cut(format!("{e} (at or before byte {at})")),
            Some(Ok(LinearReadEvent::ReadRequest(_))) => {
                let buf = self.reader.insert(self.read_size);
                self.read_size = (self.read_size * 2).min(READ_SIZE);
                let n = loop {
                    match self.source.read(buf) {
                        Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                        Ok(n) => break n,
                        Err(e) => {
                            self.reader.notify_read(0);
                            return Step::Cut(format!("read error at byte {at}: {e}"));
                        }
                    }
                };
                self.reader.notify_read(n);
                self.read_bytes += n as u64;
                Step::Went
            }
            Some(Ok(LinearReadEvent::Record { opcode, data })) => {
                if opcode == mcap::records::op::FOOTER {
                    self.saw_footer = true;
                }
                match parse_event(opcode, data) {
                    Ok(Some(ev)) => handle(ev, at),
                    Ok(None) => {}
                    Err(field) => {
                        return Step::Cut(format!(
                            "a record (opcode {opcode:#04x}) whose {field} runs past its end \
                             (at or before byte {at})"
                        ));
                    }
                }
                Step::Went
            }
        }
    }
}

fn read_full(source: &mut impl Read, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut got = 0;
    while got < buf.len() {
        match source.read(&mut buf[got..]) {
            Ok(0) => break,
            Ok(n) => got += n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(got)
}

/// A channel as the file declared it.
enum Chan {
    /// Not read: its topic, and messages seen.
    Ignored { topic: String, count: u64 },
    /// Decoded and mapped.
    Mapped(Box<Mapped>),
}

struct Mapped {
    vehicle: VehicleId,
    role: Role,
    topic: String,
    program: Program,
}

struct SchemaInfo {
    name: String,
    /// The text, for the types a role reads; `None` for others or other encodings.
    data: Option<Vec<u8>>,
    encoding: String,
}

/// What one file's tables hold.
#[derive(Default)]
struct Tables {
    schemas: HashMap<u16, SchemaInfo>,
    channels: HashMap<u16, Chan>,
    schema_bytes: usize,
}

/// The two passes.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Pass {
    Survey,
    Map,
}

/// Everything but the file being read.
struct State {
    pass: Pass,
    topics: Topics,
    clock_offset_ns: Option<i128>,
    files: usize,
    file_name: String,
    tables: Tables,
    /// Per vehicle, the roles its channels have.
    inventory: BTreeMap<VehicleId, BTreeSet<Role>>,
    settings: BTreeMap<VehicleId, VehicleSettings>,
    clocks: BTreeMap<VehicleId, BootClock>,
    gps_pairs: BTreeMap<VehicleId, u64>,
    /// Last camera emitted per vehicle (fx, fy, cx, cy, w, h).
    cameras: BTreeMap<VehicleId, [f64; 6]>,
    distortion_noted: BTreeSet<VehicleId>,
    log_time_noted: BTreeSet<VehicleId>,
    profile: Option<String>,
    /// AMSL heights of px4_msgs without `alt_ellipsoid`: EGM96 through this grid.
    geoid: GeoidGrid,
    summary: Summary,
    out: VecDeque<Record>,
    items: Vec<Item>,
}

fn item(items: &[Item], slot: u16) -> Option<Value> {
    items.iter().find(|i| i.slot == slot).map(|i| i.value)
}

fn floats<const N: usize>(items: &[Item], slot: u16) -> Option<[f64; N]> {
    let mut out = [f64::NAN; N];
    let mut n = 0;
    for i in items.iter().filter(|i| i.slot == slot) {
        *out.get_mut(i.index as usize)? = i.value.f64()?;
        n += 1;
    }
    (n == N).then_some(out)
}

impl State {
    fn bad(&mut self, offset: u64, reason: &'static str, detail: String) {
        let detail = if self.files > 1 {
            format!("in {}: {detail}", self.file_name)
        } else {
            detail
        };
        let bad = Bad {
            offset,
            line: None,
            reason,
            detail,
        };
        self.summary.count_bad(&bad);
        if self.pass == Pass::Map {
            self.out.push_back(Record::Bad(bad));
        }
    }

    fn emit(&mut self, offset: u64, topic: &str, message: Message) {
        match message.validate() {
            Ok(()) => {
                self.summary.count_message(&message);
                self.out.push_back(Record::Message(message));
            }
            Err(e) => self.bad(offset, "invalid", format!("{topic}: {e}")),
        }
    }

    /// A horizon-stabilised gimbal's sample, checked as the gimbal message it becomes.
    fn emit_horizon(&mut self, offset: u64, topic: &str, sample: HorizonSample) {
        let message = Message::Gimbal(sample.gimbal);
        match (message.validate(), message) {
            (Ok(()), Message::Gimbal(gimbal)) => {
                let record = Record::Horizon(HorizonSample { gimbal, ..sample });
                self.summary.count(&record);
                self.out.push_back(record);
            }
            (Err(e), _) => self.bad(offset, "invalid", format!("{topic}: {e}")),
            (Ok(()), _) => {}
        }
    }

    /// Counts a file's ignored channels into the summary and forgets its tables.
    fn end_file(&mut self) {
        let tables = std::mem::take(&mut self.tables);
        if self.pass != Pass::Map {
            return;
        }
        for chan in tables.channels.into_values() {
            if let Chan::Ignored { topic, count } = chan
                && count > 0
            {
                *self.summary.ignored.entry(topic).or_default() += count;
            }
        }
    }

    fn handle(&mut self, ev: Ev<'_>, offset: u64) {
        match ev {
            Ev::Header { profile } => {
                self.profile = Some(profile.chars().take(64).collect());
            }
            Ev::Schema {
                id,
                name,
                encoding,
                data,
            } => {
                if self.tables.schemas.len() >= TABLE_LIMIT {
                    return;
                }
                let full = msgdef::normalise(name).unwrap_or_default();
                let wanted = [
                    Role::Attitude,
                    Role::GlobalPosition,
                    Role::Gps,
                    Role::Gimbal,
                    Role::CameraInfo,
                    Role::Detections,
                    Role::Fix,
                ]
                .iter()
                .any(|r| r.types().contains(&full.as_str()));
                let keep = wanted
                    && encoding == "ros2msg"
                    && self.tables.schema_bytes + data.len() <= SCHEMA_BYTES_LIMIT;
                if keep {
                    self.tables.schema_bytes += data.len();
                }
                self.tables.schemas.insert(
                    id,
                    SchemaInfo {
                        name: full,
                        data: keep.then(|| data.to_vec()),
                        encoding: encoding.chars().take(32).collect(),
                    },
                );
            }
            Ev::Channel {
                id,
                schema_id,
                topic,
                encoding,
            } => {
                if self.tables.channels.len() >= TABLE_LIMIT {
                    return;
                }
                let chan = self.channel(schema_id, topic, encoding);
                self.tables.channels.insert(id, chan);
            }
            Ev::Message {
                channel,
                log_time,
                data,
            } => self.message(channel, log_time, data, offset),
        }
    }

    fn channel(&mut self, schema_id: u16, topic: &str, encoding: &str) -> Chan {
        let ignored = || Chan::Ignored {
            topic: topic.to_string(),
            count: 0,
        };
        let Some((vehicle, role)) = role_of(&self.topics, topic) else {
            return ignored();
        };
        let survey = self.pass == Pass::Survey;
        let Some(schema) = self.tables.schemas.get(&schema_id) else {
            if survey {
                self.note(format!(
                    "channel {topic} names a schema the file does not hold: not read"
                ));
            }
            return ignored();
        };
        if !role.types().contains(&schema.name.as_str()) {
            if survey {
                self.note(format!(
                    "{topic} has type {}, not {}: not read",
                    schema.name,
                    role.types().join(" or ")
                ));
            }
            return ignored();
        }
        if encoding != "cdr" || schema.encoding != "ros2msg" {
            if survey {
                self.note(format!(
                    "{topic} is in {encoding} with a {} schema, not cdr with ros2msg: not read",
                    schema.encoding
                ));
            }
            return ignored();
        }
        let Some(text) = schema.data.as_deref() else {
            return ignored();
        };
        let program = msgdef::parse(&schema.name, text)
            .map_err(|e| e.to_string())
            .and_then(|defs| Program::compile(&defs, role.paths()).map_err(|e| e.to_string()));
        let program = match program {
            Ok(p) => p,
            Err(e) => {
                if survey {
                    self.note(format!(
                        "the schema of {topic} cannot be used ({e}): not read"
                    ));
                }
                return ignored();
            }
        };
        if let Some(missing) = missing_fields(role, &program) {
            if survey {
                self.note(format!(
                    "{topic}'s definition has no {missing}: not read (a message type this \
                     reader does not know)"
                ));
            }
            return ignored();
        }
        self.inventory
            .entry(vehicle.clone())
            .or_default()
            .insert(role);
        Chan::Mapped(Box::new(Mapped {
            vehicle,
            role,
            topic: topic.to_string(),
            program,
        }))
    }

    fn note(&mut self, note: String) {
        if !self.summary.notes.contains(&note) {
            self.summary.notes.push(note);
        }
    }

    fn message(&mut self, channel: u16, log_time: u64, data: &[u8], offset: u64) {
        let Some(chan) = self.tables.channels.get_mut(&channel) else {
            if self.pass == Pass::Map {
                self.bad(
                    offset,
                    "unknown_channel",
                    format!("a message on channel {channel}, never declared"),
                );
            }
            return;
        };
        let mapped = match chan {
            Chan::Ignored { count, .. } => {
                *count += 1;
                return;
            }
            Chan::Mapped(m) => m,
        };
        let role = mapped.role;
        if self.pass == Pass::Survey && role != Role::Gps {
            return;
        }
        let mut items = std::mem::take(&mut self.items);
        let decoded = mapped.program.decode(data, &mut items);
        let (vehicle, topic) = (mapped.vehicle.clone(), mapped.topic.clone());
        match decoded {
            Err(e) => self.bad(
                offset,
                e.reason,
                format!(
                    "{topic}: at byte {} of a {}-byte message",
                    e.offset,
                    data.len()
                ),
            ),
            Ok(()) => {
                let ctx = Msg {
                    vehicle: &vehicle,
                    topic: &topic,
                    log_time,
                    data,
                    offset,
                    items: &items,
                };
                match role {
                    Role::Gps => self.gps(&ctx),
                    Role::Attitude => self.attitude(&ctx),
                    Role::GlobalPosition => self.global_position(&ctx),
                    Role::Gimbal => self.gimbal(&ctx),
                    Role::CameraInfo => self.camera_info(&ctx),
                    Role::Detections => self.detections(&ctx),
                    Role::Fix => self.fix(&ctx),
                }
            }
        }
        self.items = items;
    }
}

/// The fields a role cannot do without, when the definition lacks one.
fn missing_fields(role: Role, p: &Program) -> Option<&'static str> {
    let need: &[(usize, &'static str)] = match role {
        Role::Attitude => &[(0, "timestamp"), (2, "q")],
        Role::GlobalPosition => &[(0, "timestamp"), (2, "lat"), (3, "lon"), (4, "alt")],
        Role::Gps => &[(0, "timestamp"), (1, "time_utc_usec")],
        Role::Gimbal => &[(0, "timestamp"), (2, "q")],
        Role::CameraInfo => &[(0, "header.stamp"), (2, "width"), (3, "height")],
        Role::Detections => &[(0, "header.stamp")],
        Role::Fix => &[
            (0, "header.stamp"),
            (3, "latitude"),
            (4, "longitude"),
            (5, "altitude"),
        ],
    };
    if let Some(&(_, name)) = need.iter().find(|(slot, _)| !p.has(*slot)) {
        return Some(name);
    }
    match role {
        Role::CameraInfo if !p.has(4) && !p.has(5) => Some("k"),
        Role::Detections if !(p.has(2) && p.has(3) || p.has(4) && p.has(5)) => {
            Some("bbox.center position")
        }
        Role::Detections if !p.has(6) && !p.has(7) => Some("id"),
        _ => None,
    }
}

/// One decoded message and where it came from.
struct Msg<'a> {
    vehicle: &'a VehicleId,
    topic: &'a str,
    log_time: u64,
    data: &'a [u8],
    offset: u64,
    items: &'a [Item],
}

impl Msg<'_> {
    fn get(&self, slot: u16) -> Option<Value> {
        item(self.items, slot)
    }
    fn f64(&self, slot: u16) -> Option<f64> {
        self.get(slot).and_then(Value::f64)
    }
    /// A header stamp (slots 0, 1) as UTC ns.
    fn header_utc_ns(&self) -> Option<i128> {
        let sec = self.get(0)?.i64()?;
        let nsec = self.get(1)?.u64()?;
        Some(i128::from(sec) * 1_000_000_000 + i128::from(nsec))
    }
}

impl State {
    fn gps(&mut self, m: &Msg) {
        if self.pass != Pass::Survey {
            return;
        }
        let (Some(ts), Some(utc)) = (m.get(0).and_then(Value::u64), m.get(1).and_then(Value::u64))
        else {
            return;
        };
        if utc == 0 {
            // No time from the receiver yet (cold start).
            return;
        }
        let rel = m.get(2).and_then(Value::i64).unwrap_or(0);
        let boot_us = i128::from(ts) + i128::from(rel);
        let (Ok(boot_ns), Some(gnss)) = (
            u64::try_from(boot_us * 1000),
            clock::utc_to_gnss_ns(i128::from(utc) * 1000),
        ) else {
            return;
        };
        let clock = self.clocks.entry(m.vehicle.clone()).or_default();
        clock.add(boot_ns, gnss);
        *self.gps_pairs.entry(m.vehicle.clone()).or_default() += 1;
    }

    /// GNSS time of a PX4 `timestamp` (µs on the autopilot's clock).
    fn px4_stamp(&mut self, m: &Msg, timestamp_us: Option<u64>) -> Option<u64> {
        let boot_ns = timestamp_us?.checked_mul(1000)?;
        if let Some(offset) = self.clock_offset_ns {
            return u64::try_from(i128::from(boot_ns) + offset).ok();
        }
        if let Some(clock) = self.clocks.get(m.vehicle).filter(|c| !c.is_empty()) {
            return clock.to_gnss_ns(boot_ns);
        }
        if self.log_time_noted.insert(m.vehicle.clone()) {
            self.note(format!(
                "{} has no {} with a UTC time: its PX4 messages are stamped with the bag's log \
                 time (the recorder's clock, late by the transport's latency); add the GPS \
                 topic to the uXRCE-DDS bridge's topics, or give --clock-offset",
                m.vehicle, self.topics.vehicle_gps_position
            ));
        }
        clock::utc_to_gnss_ns(i128::from(m.log_time))
    }

    /// `timestamp_sample` where the definition has it (and it is set), else `timestamp`.
    fn sample_time(m: &Msg) -> Option<u64> {
        m.get(1)
            .and_then(Value::u64)
            .filter(|&t| t > 0)
            .or_else(|| m.get(0).and_then(Value::u64))
    }

    fn attitude(&mut self, m: &Msg) {
        let Some(q) = floats::<4>(m.items, 2) else {
            return self.bad(
                m.offset,
                "bad_field",
                format!("{}: q is not 4 floats", m.topic),
            );
        };
        let Some(stamp_ns) = self.px4_stamp(m, Self::sample_time(m)) else {
            return self.bad(m.offset, "no_clock", format!("{}: no time", m.topic));
        };
        match vehicle::attitude_angles(q.map(|v| v as f32)) {
            Ok([yaw_rad, pitch_rad, roll_rad]) => self.emit(
                m.offset,
                m.topic,
                Message::Attitude(Attitude {
                    vehicle: m.vehicle.clone(),
                    stamp_ns,
                    yaw_rad,
                    pitch_rad,
                    roll_rad,
                }),
            ),
            Err(reason) => self.bad(m.offset, reason, format!("{}: q = {q:?}", m.topic)),
        }
    }

    fn global_position(&mut self, m: &Msg) {
        let (Some(lat_deg), Some(lon_deg), Some(amsl)) = (m.f64(2), m.f64(3), m.f64(4)) else {
            return self.bad(
                m.offset,
                "bad_field",
                format!("{}: no lat/lon/alt", m.topic),
            );
        };
        let Some(stamp_ns) = self.px4_stamp(m, Self::sample_time(m)) else {
            return self.bad(m.offset, "no_clock", format!("{}: no time", m.topic));
        };
        // The estimator's own ellipsoidal height where the definition has it, else EGM96.
        let alt_m = m
            .f64(5)
            .filter(|h| h.is_finite())
            .unwrap_or_else(|| self.geoid.amsl_to_ellipsoid_m(lat_deg, lon_deg, amsl));
        let acc = |v: Option<f64>| v.filter(|a| a.is_finite() && *a >= 0.0);
        let vel = match (m.f64(8), m.f64(9), m.f64(10)) {
            (Some(n), Some(e), Some(d)) if n.is_finite() && e.is_finite() && d.is_finite() => {
                Some([n, e, d])
            }
            _ => None,
        };
        self.emit(
            m.offset,
            m.topic,
            Message::Geo(Geo {
                vehicle: m.vehicle.clone(),
                stamp_ns,
                lat_deg,
                lon_deg,
                alt_m,
                vel_ned_mps: vel,
                h_acc_m: acc(m.f64(6)),
                v_acc_m: acc(m.f64(7)),
            }),
        );
    }

    fn gimbal(&mut self, m: &Msg) {
        // At a limit or without a manager the attitude is still true; an encoder, motor,
        // power, software or link fault or a running calibration makes it suspect (the
        // bridge's rule for GIMBAL_DEVICE_ATTITUDE_STATUS).
        const FAULT_BITS: u64 = 0x1F8;
        if m.get(3).and_then(Value::u64).unwrap_or(0) & FAULT_BITS != 0 {
            return self.bad(
                m.offset,
                "gimbal_failure",
                format!("{}: failure_flags", m.topic),
            );
        }
        let Some(q) = floats::<4>(m.items, 2) else {
            return self.bad(
                m.offset,
                "bad_field",
                format!("{}: q is not 4 floats", m.topic),
            );
        };
        let Some(stamp_ns) = self.px4_stamp(m, Self::sample_time(m)) else {
            return self.bad(m.offset, "no_clock", format!("{}: no time", m.topic));
        };
        let horizon = match self.settings.get(m.vehicle).and_then(|s| s.gimbal.as_ref()) {
            Some(GimbalKind::HorizonStabilised { yaw_frame, .. }) => Some(*yaw_frame),
            _ => None,
        };
        let yaw = match horizon {
            None => None,
            Some(frame) => match (frame.forced(), m.get(4).and_then(Value::u64)) {
                (Some(forced), _) => Some(forced),
                (None, Some(flags)) => Some(frame.resolve(u16::try_from(flags).unwrap_or(0))),
                (None, None) => {
                    return self.bad(
                        m.offset,
                        "gimbal_no_device_flags",
                        format!(
                            "{}: no device_flags, which say the yaw frame of a gimbal with \
                             yaw_frame = \"from_flags\": set yaw_frame = \"vehicle\" or \
                             \"earth\" in [vehicles.{}] gimbal",
                            m.topic, m.vehicle
                        ),
                    );
                }
            },
        };
        match vehicle::joint_gimbal_angles(q.map(|v| v as f32)) {
            Ok([yaw_rad, pitch_rad, roll_rad]) => {
                let gimbal = Gimbal {
                    vehicle: m.vehicle.clone(),
                    stamp_ns,
                    yaw_rad,
                    pitch_rad,
                    roll_rad,
                };
                match yaw {
                    None => self.emit(m.offset, m.topic, Message::Gimbal(gimbal)),
                    Some(yaw) => {
                        self.emit_horizon(m.offset, m.topic, HorizonSample { gimbal, yaw })
                    }
                }
            }
            Err(reason) => self.bad(m.offset, reason, format!("{}: q = {q:?}", m.topic)),
        }
    }

    fn camera_info(&mut self, m: &Msg) {
        let k = floats::<9>(m.items, 4).or_else(|| floats::<9>(m.items, 5));
        let (Some(k), Some(w), Some(h)) = (
            k,
            m.get(2).and_then(Value::u64),
            m.get(3).and_then(Value::u64),
        ) else {
            return self.bad(m.offset, "bad_field", format!("{}: no K or size", m.topic));
        };
        let (Ok(w), Ok(h)) = (u32::try_from(w), u32::try_from(h)) else {
            return self.bad(m.offset, "bad_field", format!("{}: size past u32", m.topic));
        };
        let [fx, _, cx, _, fy, cy, ..] = k;
        let key = [fx, fy, cx, cy, f64::from(w), f64::from(h)];
        let distorted = m
            .items
            .iter()
            .filter(|i| i.slot == 6 || i.slot == 7)
            .any(|i| i.value.f64().is_some_and(|v| v != 0.0));
        if distorted && self.distortion_noted.insert(m.vehicle.clone()) {
            self.note(format!(
                "{} has a non-zero distortion D: ignored (the tracker's pixels are taken as \
                 undistorted)",
                m.topic
            ));
        }
        let previous = self.cameras.get(m.vehicle).copied();
        if previous == Some(key) {
            return;
        }
        // The first camera applies from the start, a change from its header stamp.
        let stamp_ns = if previous.is_none() {
            0
        } else {
            match m.header_utc_ns().and_then(clock::utc_to_gnss_ns) {
                Some(s) => s,
                None => {
                    return self.bad(m.offset, "bad_stamp", format!("{}: header stamp", m.topic));
                }
            }
        };
        let settings = self.settings.get(m.vehicle).cloned().unwrap_or_default();
        let Some(camera) = camera_of(m.vehicle, stamp_ns, &settings, k, [w, h]) else {
            return self.bad(m.offset, "bad_camera", format!("{}: K = {k:?}", m.topic));
        };
        self.cameras.insert(m.vehicle.clone(), key);
        self.emit(m.offset, m.topic, Message::Camera(camera));
    }

    fn detections(&mut self, m: &Msg) {
        let Some(stamp_ns) = m
            .header_utc_ns()
            .filter(|&t| t > 0)
            .and_then(clock::utc_to_gnss_ns)
        else {
            return self.bad(
                m.offset,
                "bad_stamp",
                format!("{}: no header stamp", m.topic),
            );
        };
        let count = m
            .items
            .iter()
            .filter(|i| i.slot >= 2)
            .map(|i| i.elem + 1)
            .max()
            .unwrap_or(0);
        for elem in 0..count {
            let get = |slot: u16| {
                m.items
                    .iter()
                    .find(|i| i.slot == slot && i.elem == elem)
                    .map(|i| i.value)
            };
            let x = get(2).or_else(|| get(4)).and_then(Value::f64);
            let y = get(3).or_else(|| get(5)).and_then(Value::f64);
            let id = get(6)
                .and_then(|v| v.str(m.data))
                .filter(|s| !s.is_empty())
                .or_else(|| get(7).and_then(|v| v.str(m.data)));
            let (Some(x), Some(y)) = (x, y) else { continue };
            let Some(target) = id.and_then(|s| VehicleId::new(s).ok()) else {
                self.bad(
                    m.offset,
                    "bad_target_id",
                    format!(
                        "{}: detection {elem}'s id {:?} is not a vehicle id",
                        m.topic,
                        id.unwrap_or("")
                    ),
                );
                continue;
            };
            self.emit(
                m.offset,
                m.topic,
                Message::Track(Track {
                    vehicle: m.vehicle.clone(),
                    stamp_ns,
                    target,
                    pixel: [x, y],
                }),
            );
        }
    }

    fn fix(&mut self, m: &Msg) {
        // The estimator's position of a vehicle wins over its receiver's.
        if self
            .inventory
            .get(m.vehicle)
            .is_some_and(|r| r.contains(&Role::GlobalPosition))
        {
            *self
                .summary
                .ignored
                .entry(format!("{} (the estimator's position is used)", m.topic))
                .or_default() += 1;
            return;
        }
        if m.get(2).and_then(Value::i64).is_some_and(|s| s < 0) {
            *self
                .summary
                .ignored
                .entry(format!("{} (no fix)", m.topic))
                .or_default() += 1;
            return;
        }
        let (Some(lat_deg), Some(lon_deg), Some(alt_m)) = (m.f64(3), m.f64(4), m.f64(5)) else {
            return self.bad(m.offset, "bad_field", format!("{}: no position", m.topic));
        };
        let Some(stamp_ns) = m
            .header_utc_ns()
            .filter(|&t| t > 0)
            .and_then(clock::utc_to_gnss_ns)
        else {
            return self.bad(
                m.offset,
                "bad_stamp",
                format!("{}: no header stamp", m.topic),
            );
        };
        let (h_acc_m, v_acc_m) = match (m.get(7).and_then(Value::u64), floats::<9>(m.items, 6)) {
            (Some(t), Some(c)) if t > 0 => navsat_accuracy(c),
            _ => (None, None),
        };
        self.emit(
            m.offset,
            m.topic,
            Message::Geo(Geo {
                vehicle: m.vehicle.clone(),
                stamp_ns,
                lat_deg,
                lon_deg,
                alt_m,
                vel_ned_mps: None,
                h_acc_m,
                v_acc_m,
            }),
        );
    }
}

/// 1σ horizontal (RMS of east and north) and vertical accuracies of a NavSatFix position
/// covariance (ENU, m², row-major).
pub fn navsat_accuracy(c: [f64; 9]) -> (Option<f64>, Option<f64>) {
    let ok = |v: f64| (v.is_finite() && v >= 0.0).then(|| v.sqrt());
    (ok((c[0] + c[4]) / 2.0), ok(c[8]))
}

/// The log v1 camera of a CameraInfo's K (`[fx 0 cx; 0 fy cy; 0 0 1]`, pixels): the
/// focal length is the configured one, else `fx` times the configured u pitch, else `fx`
/// times 1 µm; the pitches are then `f / fx` and `f / fy`, so that `f / s_u = fx` and
/// `f / s_v = fy` (all a calibration uses). ROS's image coordinates are OpenCV's, (0,0) the
/// centre of the top-left pixel, as log v1's: `cx`, `cy` are taken as they are.
pub fn camera_of(
    vehicle: &VehicleId,
    stamp_ns: u64,
    settings: &VehicleSettings,
    k: [f64; 9],
    resolution_px: [u32; 2],
) -> Option<Camera> {
    let [fx, _, cx, _, fy, cy, ..] = k;
    if !(fx.is_finite() && fy.is_finite() && fx > 0.0 && fy > 0.0) {
        return None;
    }
    let f = settings
        .focal_length_m
        .or_else(|| settings.pixel_pitch_m.map(|[su, _]| fx * su))
        .unwrap_or(fx * 1e-6);
    Some(Camera {
        vehicle: vehicle.clone(),
        stamp_ns,
        focal_length_m: f,
        pixel_pitch_m: [f / fx, f / fy],
        resolution_px,
        principal_point_px: [cx, cy],
    })
}

/// A ROS 2 bag being read: an iterator of records in file order (files in the bag's
/// order), then [`BagReader::summary`].
pub struct BagReader {
    files: Vec<PathBuf>,
    next_file: usize,
    current: Option<McapFile>,
    state: State,
    done: bool,
}

/// Opens a ROS 2 bag (its `.mcap` file or its directory) and surveys it: which vehicles
/// (namespaces) log which topics, and each vehicle's PX4 clock. `settings` gives each
/// vehicle's `[vehicles.<id>]` table (asked once per vehicle found). `clock_offset_ns`,
/// given by hand, is GNSS time minus the PX4 `timestamp` clock of every vehicle in the bag,
/// used instead of the GPS topic; header stamps stay UTC system time.
///
/// Refused: a file that is not MCAP, a directory whose storage is not mcap, an MCAP file
/// whose profile is not `ros2`, and a vehicle that logs gimbal attitude with no gimbal
/// kind configured.
pub fn open_bag(
    path: &Path,
    settings: &dyn Fn(&VehicleId) -> VehicleSettings,
    topics: &Topics,
    clock_offset_ns: Option<i128>,
) -> Result<BagReader, OpenError> {
    let files = bag_files(path)?;
    let mut state = State {
        pass: Pass::Survey,
        topics: topics.clone(),
        clock_offset_ns,
        files: files.len(),
        file_name: String::new(),
        tables: Tables::default(),
        inventory: BTreeMap::new(),
        settings: BTreeMap::new(),
        clocks: BTreeMap::new(),
        gps_pairs: BTreeMap::new(),
        cameras: BTreeMap::new(),
        distortion_noted: BTreeSet::new(),
        log_time_noted: BTreeSet::new(),
        profile: None,
        geoid: GeoidGrid::new(),
        summary: Summary::default(),
        out: VecDeque::new(),
        items: Vec::new(),
    };
    for (n, file) in files.iter().enumerate() {
        let mut mcap = McapFile::open(file)?;
        state.file_name = mcap.name.clone();
        state.profile = None;
        // A cut or corrupt file ends here too; the mapping pass says where.
        while let Step::Went = mcap.step(&mut |ev, at| state.handle(ev, at)) {
            if n == 0 && state.profile.as_deref().is_some_and(|p| p != "ros2") {
                return Err(OpenError::NotThisFormat {
                    path: path.to_path_buf(),
                    format: "ROS 2 bag",
                    why: format!(
                        "its MCAP profile is {:?}, not \"ros2\"",
                        state.profile.clone().unwrap_or_default()
                    ),
                });
            }
        }
        state.end_file();
    }
    // Settings, and what each vehicle's topics need of them.
    let vehicles: Vec<VehicleId> = state.inventory.keys().cloned().collect();
    for v in &vehicles {
        let s = settings(v);
        let roles = state.inventory.get(v).cloned().unwrap_or_default();
        if roles.contains(&Role::Gimbal) {
            s.gimbal_kind(path, v)?;
        }
        state.settings.insert(v.clone(), s);
    }
    lacks(&mut state);
    let clocks: Vec<String> = state
        .gps_pairs
        .iter()
        .map(|(v, n)| format!("{v}: {n} pairs"))
        .collect();
    state.summary.clock = Some(if clock_offset_ns.is_some() {
        "PX4 timestamp + the offset given by hand; header stamps UTC → GNSS by leap seconds".into()
    } else if clocks.is_empty() {
        "header stamps UTC → GNSS by leap seconds; PX4 messages by the bag's log time (no GPS time)"
            .into()
    } else {
        format!(
            "PX4 timestamp by SensorGps time_utc_usec against timestamp ({}); header stamps \
             UTC → GNSS by leap seconds",
            clocks.join(", ")
        )
    });
    state.pass = Pass::Map;
    state.summary.bad.clear();
    Ok(BagReader {
        files,
        next_file: 0,
        current: None,
        state,
        done: false,
    })
}

/// The notes on what the bag lacks for a calibration.
fn lacks(state: &mut State) {
    let t = state.topics.clone();
    let inventory = state.inventory.clone();
    if inventory.is_empty() {
        state.note(format!(
            "the bag has none of the topics read under a vehicle namespace (/<vehicle>/{}, \
             /<vehicle>/{}, /<vehicle>/{}, …): check the names, or map them in [ros2.topics]",
            t.vehicle_attitude, t.detections, t.fix
        ));
        return;
    }
    for (v, roles) in &inventory {
        let has = |r: Role| roles.contains(&r);
        if has(Role::Detections) {
            for (role, topic, what) in [
                (
                    Role::Attitude,
                    &t.vehicle_attitude,
                    "add it to the uXRCE-DDS bridge's topics, or give the attitude in another file",
                ),
                (
                    Role::Gimbal,
                    &t.gimbal_device_attitude_status,
                    "add it to the uXRCE-DDS bridge's topics, or give the gimbal angles in another file",
                ),
                (
                    Role::CameraInfo,
                    &t.camera_info,
                    "record the camera's camera_info, or give the camera in [vehicles.<id>] of boresight.toml",
                ),
            ] {
                if !has(role) {
                    state.note(format!("/{v}/{topic} is not in the bag: {what}"));
                }
            }
            if !has(Role::GlobalPosition) && !has(Role::Fix) {
                state.note(format!(
                    "/{v}/{} is not in the bag (nor /{v}/{}): add it to the uXRCE-DDS bridge's \
                     topics, or give the position in another file",
                    t.vehicle_global_position, t.fix
                ));
            }
        }
        if !has(Role::Detections) && (has(Role::CameraInfo) || roles.iter().any(|r| r.is_px4())) {
            state.note(format!(
                "/{v}/{} is not in the bag: {v} has no tracks; name its tracker's \
                 vision_msgs/msg/Detection2DArray topic in [ros2.topics] of boresight.toml \
                 (detections = \"…\", under /{v}/), or give the tracks in another file",
                t.detections
            ));
        }
        if roles.iter().any(|r| r.is_px4()) && !has(Role::Gps) {
            state.note(format!(
                "/{v}/{} is not in the bag: {v}'s PX4 messages are stamped with the bag's log \
                 time; add it to the uXRCE-DDS bridge's topics, or give --clock-offset",
                t.vehicle_gps_position
            ));
        }
    }
}

impl BagReader {
    /// What was read, refused, ignored and lacking so far (complete once the iterator has
    /// ended).
    pub fn summary(&self) -> &Summary {
        &self.state.summary
    }

    /// The vehicles (namespaces) whose topics are read.
    pub fn vehicles(&self) -> Vec<VehicleId> {
        self.state.inventory.keys().cloned().collect()
    }
}

impl Iterator for BagReader {
    type Item = Record;

    fn next(&mut self) -> Option<Record> {
        loop {
            if let Some(r) = self.state.out.pop_front() {
                return Some(r);
            }
            if self.done {
                return None;
            }
            let Some(file) = self.current.as_mut() else {
                let Some(path) = self.files.get(self.next_file) else {
                    self.done = true;
                    continue;
                };
                self.next_file += 1;
                match McapFile::open(path) {
                    Ok(f) => {
                        self.state.file_name = f.name.clone();
                        self.current = Some(f);
                    }
                    Err(e) => {
                        self.state.summary.stopped_early = Some(e.to_string());
                        self.done = true;
                    }
                }
                continue;
            };
            let state = &mut self.state;
            match file.step(&mut |ev, at| state.handle(ev, at)) {
                Step::Went => {}
                Step::End => {
                    self.state.end_file();
                    self.current = None;
                }
                Step::Cut(why) => {
                    let why = if self.files.len() > 1 {
                        format!("{}: {why}", file.name)
                    } else {
                        why
                    };
                    self.state.end_file();
                    self.state.summary.stopped_early.get_or_insert(why);
                    self.current = None;
                    // What follows a cut file is still read: the bag's next file is whole.
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn topics_match_under_a_namespace_and_with_versions() {
        let t = Topics::default();
        let (v, r) = role_of(&t, "/uav-1/fmu/out/vehicle_attitude").unwrap();
        assert_eq!((v.as_str(), r), ("uav-1", Role::Attitude));
        assert_eq!(
            role_of(&t, "/uav-1/fmu/out/vehicle_global_position_v1").map(|x| x.1),
            Some(Role::GlobalPosition)
        );
        assert_eq!(role_of(&t, "/ugv-1/fix").map(|x| x.1), Some(Role::Fix));
        assert!(role_of(&t, "/uav-1/fmu/out/vehicle_attitude_vx").is_none());
        assert!(role_of(&t, "/fmu/out/vehicle_attitude").is_none());
        assert!(role_of(&t, "/UAV 1/fix").is_none());
        assert!(role_of(&t, "uav-1/fix").is_none());
        let custom: Topics = toml::from_str("detections = \"yolo/dets\"").unwrap();
        assert_eq!(
            role_of(&custom, "/uav-2/yolo/dets").map(|x| x.1),
            Some(Role::Detections)
        );
        assert!(toml::from_str::<Topics>("detection = \"x\"").is_err());
    }

    #[test]
    fn metadata_lists_the_files_in_order() {
        let meta = "rosbag2_bagfile_information:\n  version: 5\n  storage_identifier: mcap\n  \
                    relative_file_paths:\n    - b_0.mcap\n    - b_1.mcap\n  duration:\n";
        assert_eq!(yaml_scalar(meta, "storage_identifier"), Some("mcap"));
        assert_eq!(
            yaml_list(meta, "relative_file_paths"),
            ["b_0.mcap", "b_1.mcap"]
        );
        assert!(yaml_list("nothing: 1", "relative_file_paths").is_empty());
    }

    #[test]
    fn camera_from_k_keeps_the_ratios() {
        let id = VehicleId::new("uav-1").unwrap();
        let k = [8620.0, 0.0, 959.5, 0.0, 8600.0, 539.5, 0.0, 0.0, 1.0];
        let s = VehicleSettings {
            focal_length_m: Some(0.025),
            ..Default::default()
        };
        let c = camera_of(&id, 0, &s, k, [1920, 1080]).unwrap();
        assert!((c.focal_length_m / c.pixel_pitch_m[0] - 8620.0).abs() < 1e-9);
        assert!((c.focal_length_m / c.pixel_pitch_m[1] - 8600.0).abs() < 1e-9);
        assert_eq!(c.principal_point_px, [959.5, 539.5]);
        let c = camera_of(&id, 0, &VehicleSettings::default(), k, [1920, 1080]).unwrap();
        assert!((c.focal_length_m / c.pixel_pitch_m[0] - 8620.0).abs() < 1e-9);
        assert!(Message::Camera(c).validate().is_ok());
        assert!(camera_of(&id, 0, &s, [0.0; 9], [1, 1]).is_none());
    }

    #[test]
    fn navsat_covariance_to_accuracies() {
        let (h, v) = navsat_accuracy([4.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 9.0]);
        assert!((h.unwrap() - 2.5f64.sqrt()).abs() < 1e-12);
        assert_eq!(v, Some(3.0));
        assert_eq!(navsat_accuracy([-1.0; 9]), (None, None));
    }
}
