//! Reading a recorded flight, whichever form it has: a log format v1 JSON Lines file, an
//! MCAP recording of `boresight record` (its `boresight.Message` channels), or a MAVLink
//! telemetry log (`.tlog`) mapped through the bridge. `calibrate`, `convert` and `replay`
//! share this one path. [`stream`] hands a log's messages over one at a time without
//! holding them (a JSON Lines log; a recording or a tlog is read whole first); [`load`]
//! collects them. Bad records are counted; at most [`MAX_REPORTED`] are reported one by
//! one, the rest in one summary line.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufReader, Read};
use std::path::Path;

use anyhow::Context;
use boresight_mavlink::{BridgeConfig, bridge_records, read_tlog};
use boresight_schemas::Message;
use boresight_schemas::jsonl::LogReader;

/// What the file was.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum InputKind {
    /// Log format v1, JSON Lines.
    Jsonl,
    /// A MAVLink telemetry log (8-byte big-endian µs timestamp before each packet).
    Tlog,
    /// An MCAP recording (`boresight record`, `convert --to mcap`).
    Mcap,
    /// A PX4 ULog.
    Ulog,
    /// An ArduPilot DataFlash log.
    DataFlash,
    /// A ROS 2 bag (rosbag2 MCAP, or its directory).
    Ros2Bag,
    /// A GPX 1.1 track.
    Gpx,
    /// NMEA 0183 sentences.
    Nmea,
}

impl InputKind {
    /// Every kind, in `--format`'s order.
    pub const ALL: [InputKind; 8] = [
        Self::Jsonl,
        Self::Mcap,
        Self::Tlog,
        Self::Ulog,
        Self::DataFlash,
        Self::Ros2Bag,
        Self::Gpx,
        Self::Nmea,
    ];

    /// The name `--format` takes.
    pub fn name(self) -> &'static str {
        match self {
            Self::Jsonl => "jsonl",
            Self::Mcap => "mcap",
            Self::Tlog => "tlog",
            Self::Ulog => "ulog",
            Self::DataFlash => "dataflash",
            Self::Ros2Bag => "ros2",
            Self::Gpx => "gpx",
            Self::Nmea => "nmea",
        }
    }

    /// A `--format` name.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.name() == name)
    }

    /// Whether the file holds one vehicle, named by the caller (`ID=PATH` or the stem).
    pub fn is_single_vehicle(self) -> bool {
        matches!(self, Self::Ulog | Self::DataFlash | Self::Gpx | Self::Nmea)
    }
}

/// A recorded flight in log format v1, with what was unusable in it.
#[derive(Debug, Default)]
pub struct Loaded {
    /// Usable messages in file order.
    pub messages: Vec<Message>,
    /// Records (lines, or MAVLink frames and fields) that did not parse or validate.
    pub bad: usize,
    /// One human-readable line per bad line, or per refusal reason of a tlog.
    pub report: Vec<String>,
}

/// Most bad lines reported one by one on stderr; the rest are summed up in one line.
pub const MAX_REPORTED: usize = 20;

/// Bad lines of a log, counted, the first [`MAX_REPORTED`] of them described.
#[derive(Debug, Default)]
struct BadLines {
    count: usize,
    report: Vec<String>,
}

impl BadLines {
    fn add(&mut self, describe: impl FnOnce() -> String) {
        self.count += 1;
        if self.count <= MAX_REPORTED {
            self.report.push(describe());
        }
    }

    /// The report, with the summary of those not described.
    fn into_report(mut self) -> Vec<String> {
        if self.count > MAX_REPORTED {
            self.report.push(format!(
                "… and {} more bad lines",
                self.count - MAX_REPORTED
            ));
        }
        self.report
    }
}

/// What streaming an input gave, besides its messages.
#[derive(Debug)]
pub struct Streamed {
    /// What the file was.
    pub kind: InputKind,
    /// Records that did not parse or validate (as [`Loaded::bad`]).
    pub bad: usize,
    /// Human-readable lines for stderr (as [`Loaded::report`]).
    pub report: Vec<String>,
    /// Good messages handed over.
    pub messages: u64,
}

/// Hands every usable message of `path` to `sink`, in file order (a JSON Lines log, read
/// line by line through one buffer, held nowhere) or as [`load`] orders them (an MCAP
/// recording by stamp, a tlog as the bridge maps it; these are read whole first). Shows a
/// progress bar on a terminal.
pub fn stream(
    path: &Path,
    mavlink_config: Option<&Path>,
    mut sink: impl FnMut(&Message),
) -> anyhow::Result<Streamed> {
    let kind = detect(path)?;
    if kind != InputKind::Jsonl {
        let (kind, loaded) = load(path, mavlink_config)?;
        let bar = crate::progress::bar(loaded.messages.len() as u64, "calibrating", false);
        for (i, message) in loaded.messages.iter().enumerate() {
            sink(message);
            if i % 65_536 == 0 {
                bar.set_position(i as u64);
            }
        }
        bar.finish_and_clear();
        return Ok(Streamed {
            kind,
            bad: loaded.bad,
            report: loaded.report,
            messages: loaded.messages.len() as u64,
        });
    }
    let file = File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    let size = file.metadata().map(|m| m.len()).unwrap_or(0);
    // Reading and parsing on one thread, the sink on this one: parsing is about half of
    // a calibration's work. Batches keep the channel's cost per message small.
    const BATCH: usize = 1024;
    let (batches, received) = std::sync::mpsc::sync_channel::<Vec<Message>>(8);
    let (spent, recycled) = std::sync::mpsc::channel::<Vec<Message>>();
    let mut messages = 0u64;
    let bad = std::thread::scope(|scope| {
        let reader = scope.spawn(move || {
            let bar = crate::progress::bar(size, "reading", true);
            let mut reader = LogReader::new(BufReader::with_capacity(1 << 18, file));
            let mut bad = BadLines::default();
            let mut batch = Vec::with_capacity(BATCH);
            while let Some(item) = reader.next() {
                match item {
                    Ok((_, message)) => batch.push(message),
                    Err(rejected) => bad.add(|| format!("{}:{rejected}", path.display())),
                }
                if batch.len() == BATCH {
                    // A spent batch is emptied here, not by the sink's thread: the drops
                    // touch the shared ids' counts this thread's clones touched.
                    let next = recycled
                        .try_recv()
                        .map(|mut spent| {
                            spent.clear();
                            spent
                        })
                        .unwrap_or_else(|_| Vec::with_capacity(BATCH));
                    if batches.send(std::mem::replace(&mut batch, next)).is_err() {
                        break;
                    }
                }
                if reader.lines_read() % 65_536 == 0 {
                    bar.set_position(reader.bytes_read());
                }
            }
            if !batch.is_empty() {
                let _ = batches.send(batch);
            }
            bar.finish_and_clear();
            bad
        });
        for batch in received {
            for message in &batch {
                sink(message);
            }
            messages += batch.len() as u64;
            let _ = spent.send(batch);
        }
        reader.join()
    })
    .map_err(|_| anyhow::anyhow!("the reader of {} failed", path.display()))?;
    Ok(Streamed {
        kind,
        bad: bad.count,
        report: bad.into_report(),
        messages,
    })
}

/// Reads a `BridgeConfig` (TOML, docs/MAVLINK.md "Configuration").
pub fn load_bridge_config(path: &Path) -> anyhow::Result<BridgeConfig> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read MAVLink config {}", path.display()))?;
    let config: BridgeConfig = toml::from_str(&text)
        .with_context(|| format!("invalid MAVLink config {}", path.display()))?;
    config
        .validate()
        .with_context(|| format!("invalid MAVLink config {}", path.display()))?;
    Ok(config)
}

/// Finds a file's format from its content, whatever its name: a directory is a ROS 2
/// bag; then magic bytes (MCAP — a ROS 2 bag when its header's profile is `ros2`, else a
/// boresight recording —, ULog, DataFlash); then `.tlog` by extension; then text: XML with
/// a `<gpx` element, NMEA (a first line `$` + talker and sentence), else JSON Lines. A
/// file whose first byte is not JSON and whose ninth byte is a MAVLink start marker (0xFD
/// or 0xFE, after the 8-byte timestamp) is a tlog.
pub fn detect(path: &Path) -> anyhow::Result<InputKind> {
    if path.is_dir() {
        return Ok(InputKind::Ros2Bag);
    }
    let mut head = [0u8; 1024];
    let mut file = File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    let mut got = 0;
    while got < head.len() {
        match file.read(&mut head[got..]) {
            Ok(0) => break,
            Ok(n) => got += n,
            Err(e) => return Err(e).with_context(|| format!("cannot read {}", path.display())),
        }
    }
    let head = &head[..got];
    if head.starts_with(b"\x89MCAP0\r\n") {
        return Ok(if mcap_profile(head) == Some(&b"ros2"[..]) {
            InputKind::Ros2Bag
        } else {
            InputKind::Mcap
        });
    }
    if head.starts_with(b"ULog\x01\x12\x35") {
        return Ok(InputKind::Ulog);
    }
    if head.starts_with(&[0xA3, 0x95, 0x80]) {
        return Ok(InputKind::DataFlash);
    }
    match path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
        .as_deref()
    {
        Some("tlog") => return Ok(InputKind::Tlog),
        Some("jsonl" | "json") => return Ok(InputKind::Jsonl),
        _ => {}
    }
    let text = head.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(head);
    let first = text.iter().position(|b| !b.is_ascii_whitespace());
    let rest = first.map_or(&text[..0], |i| &text[i..]);
    if rest.starts_with(b"<") && rest.windows(4).any(|w| w == b"<gpx") {
        return Ok(InputKind::Gpx);
    }
    if rest.first() == Some(&b'$')
        && rest.len() >= 7
        && rest[1..6].iter().all(u8::is_ascii_alphanumeric)
        && rest[6] == b','
    {
        return Ok(InputKind::Nmea);
    }
    let looks_json = rest.first().is_none_or(|&b| b == b'{');
    Ok(
        if !looks_json && head.len() >= 9 && matches!(head[8], 0xFD | 0xFE) {
            InputKind::Tlog
        } else {
            InputKind::Jsonl
        },
    )
}

/// The profile string of an MCAP header record (opcode 0x01 right after the magic).
fn mcap_profile(head: &[u8]) -> Option<&[u8]> {
    let record = head.get(8..)?;
    if *record.first()? != 0x01 {
        return None;
    }
    let len = u32::from_le_bytes(record.get(9..13)?.try_into().ok()?) as usize;
    record.get(13..13 + len)
}

/// Reads `path` as log format v1. A tlog needs the bridge configuration (which system is
/// which vehicle, the camera, what each gimbal's quaternion means).
pub fn load(path: &Path, mavlink_config: Option<&Path>) -> anyhow::Result<(InputKind, Loaded)> {
    let kind = detect(path)?;
    Ok((kind, load_as(kind, path, mavlink_config)?))
}

/// Reads `path` as a file of `kind` (log format v1, a recording or a tlog; the outside
/// formats stream through [`crate::sources`]).
pub fn load_as(
    kind: InputKind,
    path: &Path,
    mavlink_config: Option<&Path>,
) -> anyhow::Result<Loaded> {
    let loaded = match kind {
        InputKind::Jsonl => load_jsonl(path)?,
        InputKind::Mcap => load_mcap(path)?,
        InputKind::Tlog => {
            let config_path = mavlink_config.with_context(|| {
                format!(
                    "{} is a MAVLink telemetry log: give --mavlink-config FILE (which system is \
                     which vehicle, the camera, the gimbal kinds; docs/MAVLINK.md)",
                    path.display()
                )
            })?;
            load_tlog(path, load_bridge_config(config_path)?)?
        }
        other => anyhow::bail!(
            "{}: a {} file is read through the inputs of calibrate, convert and replay",
            path.display(),
            other.name()
        ),
    };
    Ok(loaded)
}

/// Reads a log format v1 file whole (bad lines counted, the first [`MAX_REPORTED`]
/// described).
pub fn load_jsonl(path: &Path) -> anyhow::Result<Loaded> {
    let file = File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    let mut bad = BadLines::default();
    let mut messages = Vec::new();
    for item in LogReader::new(BufReader::new(file)) {
        match item {
            Ok((_, message)) => messages.push(message),
            Err(rejected) => bad.add(|| format!("{}:{rejected}", path.display())),
        }
    }
    Ok(Loaded {
        bad: bad.count,
        report: bad.into_report(),
        messages,
    })
}

/// Reads the boresight messages of an MCAP recording, sorted by stamp (a recording is in
/// the order messages arrived from several transports; a log is in time order). A file
/// cut short (a recorder that was killed) is read to its last whole chunk, and said so.
pub fn load_mcap(path: &Path) -> anyhow::Result<Loaded> {
    let recording = boresight_record::read_file(path)
        .with_context(|| format!("cannot read the recording {}", path.display()))?;
    let mut report: Vec<String> = recording
        .rejected
        .iter()
        .map(|(reason, n)| format!("{}: {n} messages refused ({reason})", path.display()))
        .collect();
    if let Some(why) = &recording.cut_short {
        report.push(format!(
            "{}: the recording ends early ({why}); read up to there",
            path.display()
        ));
    } else if !recording.finished {
        report.push(format!(
            "{}: the recording has no summary (not finished)",
            path.display()
        ));
    }
    let mut messages = recording.messages;
    messages.sort_by_key(Message::stamp_ns);
    Ok(Loaded {
        bad: recording.rejected.values().sum(),
        report,
        messages,
    })
}

/// What the MAVLink config lacks for the messages the bridge dropped, each with the lines
/// to add (docs/MAVLINK.md, "Configuration").
fn config_gaps(path: &Path, stats: &boresight_mavlink::bridge::BridgeStats) -> Vec<String> {
    let mut gaps = Vec::new();
    for (system_id, n) in &stats.unmapped_systems {
        gaps.push(format!(
            "{}: {n} messages of MAVLink system {system_id} dropped (unmapped_system): it is \
             not in the MAVLink config; to use it add\n  [[systems]]\n  system_id = \
             {system_id}\n  vehicle = \"uav-{system_id}\"   # its boresight vehicle id",
            path.display()
        ));
    }
    for ((system_id, component_id, what), n) in &stats.unconfigured_components {
        let lines = match *what {
            "gimbal" => format!(
                "  [[systems.gimbals]]   # under system_id = {system_id}\n  component_id = \
                 {component_id}\n  kind = {{ type = \"joint_angles\" }}   # or \
                 horizon_stabilised: docs/MAVLINK.md"
            ),
            _ => format!(
                "  tracker = {{ component_id = {component_id}, target = \"ID\" }}   # in \
                 system_id = {system_id}'s table, with its camera = {{ ... }}"
            ),
        };
        gaps.push(format!(
            "{}: {n} {what} messages of system {system_id} component {component_id} dropped \
             ({what}_unconfigured); to use them add\n{lines}",
            path.display()
        ));
    }
    gaps
}

/// Reads a tlog and maps it with the bridge. Refused frames (checksum, garbage, unknown
/// ids, truncation) and fields the bridge refused (`invalid_*`: NaN, out of range) are the
/// bad records; other bridge drops (a duplicate attitude source, unconfigured systems) are
/// policy, reported but not counted as bad.
pub fn load_tlog(path: &Path, config: BridgeConfig) -> anyhow::Result<Loaded> {
    let (records, tlog_stats) = read_tlog(path)?;
    let (messages, stats) = bridge_records(config, &records).context("MAVLink config")?;
    let mut report = Vec::new();
    let mut bad = 0;
    for (reason, n) in &tlog_stats.refused {
        report.push(format!("{}: {n} frames refused ({reason})", path.display()));
        bad += *n as usize;
    }
    let mut policy: BTreeMap<&str, u64> = BTreeMap::new();
    for (reason, n) in &stats.dropped {
        if reason.starts_with("invalid_") {
            report.push(format!(
                "{}: {n} messages refused ({reason})",
                path.display()
            ));
            bad += *n as usize;
        } else {
            policy.insert(reason, *n);
        }
    }
    if !policy.is_empty() {
        let list: Vec<String> = policy.iter().map(|(k, v)| format!("{v} {k}")).collect();
        report.push(format!(
            "{}: bridge dropped {} (by design)",
            path.display(),
            list.join(", ")
        ));
    }
    report.extend(config_gaps(path, &stats));
    Ok(Loaded {
        messages,
        bad,
        report,
    })
}

#[cfg(test)]
mod config_gap_tests {
    use super::*;

    /// The lines suggested for a config gap are lines the MAVLink config takes.
    #[test]
    fn the_suggested_config_lines_parse() {
        let mut stats = boresight_mavlink::bridge::BridgeStats::default();
        stats.unmapped_systems.insert(7, 42);
        stats.unconfigured_components.insert((1, 154, "gimbal"), 22);
        let gaps = config_gaps(Path::new("flight.tlog"), &stats);
        assert_eq!(gaps.len(), 2, "{gaps:?}");
        assert!(
            gaps[0].contains("42 messages of MAVLink system 7"),
            "{}",
            gaps[0]
        );
        assert!(gaps[1].contains("system 1 component 154"), "{}", gaps[1]);
        let lines = |gap: &str| -> String {
            gap.lines()
                .skip(1)
                .map(|l| format!("{}\n", l.trim_start()))
                .collect()
        };
        let system: BridgeConfig = toml::from_str(&lines(&gaps[0])).expect("[[systems]] parses");
        assert_eq!(system.systems[0].system_id, 7);
        let gimbal = format!(
            "[[systems]]\nsystem_id = 1\nvehicle = \"uav-1\"\n{}",
            lines(&gaps[1])
        );
        let gimbal: BridgeConfig = toml::from_str(&gimbal).expect("[[systems.gimbals]] parses");
        assert_eq!(gimbal.systems[0].gimbals[0].component_id, 154);
    }
}
