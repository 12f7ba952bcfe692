//! The inputs of `calibrate`, `convert` and `replay`: one or more files, each `[ID=]PATH`,
//! of any format [`crate::input`] or [`boresight_inputs`] reads, merged into one stream in
//! GNSS-time order ([`boresight_inputs::merge`]) and read once.
//!
//! - The format is found from the content (magic bytes, first line); `--format ID=FORMAT`
//!   overrides it for one input.
//! - An input's id is its `ID=` prefix, else its file stem. A single-vehicle format (ULog,
//!   DataFlash, GPX, NMEA) takes its vehicle id from it; formats that name their vehicles
//!   (log format v1, recordings, tlogs, bags) keep theirs, and the id only names the input
//!   for `--clock-offset`.
//! - `ID=PATH` is taken only when ID is a valid vehicle id and PATH names an existing file
//!   or directory; otherwise the whole argument is the path.
//! - `--clock-offset ID=SECONDS` gives GNSS time minus the input's own clock by hand (a
//!   file whose clock cannot be mapped, a tracker log on a companion computer's clock).
//! - What a file does not carry about a vehicle comes from `[vehicles.<id>]` of
//!   boresight.toml: its camera and lever arm as messages valid from the start, which a
//!   file's own later messages supersede.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use boresight_inputs::merge::{DEFAULT_WINDOW_NS, Merge};
use boresight_inputs::source::{Bad, Record, Summary};
use boresight_schemas::jsonl::LogReader;
use boresight_schemas::{Message, VehicleId};

use crate::config::Config;
use crate::input::{InputKind, MAX_REPORTED};

/// The input arguments every reading subcommand shares.
#[derive(clap::Args, Clone, Debug)]
pub struct InputArgs {
    /// The input files, each `[ID=]PATH`: log format v1 (JSON Lines), an MCAP recording,
    /// a MAVLink .tlog, a PX4 ULog, an ArduPilot DataFlash log, a ROS 2 bag (its .mcap or
    /// its directory), a GPX track or NMEA 0183 sentences (docs/INPUTS.md). ID names a
    /// single-vehicle file's vehicle (default: the file stem).
    #[arg(required = true, value_name = "[ID=]PATH")]
    pub inputs: Vec<String>,
    /// The format of one input, where detection from its content is not wanted:
    /// `ID=FORMAT` (jsonl, mcap, tlog, ulog, dataflash, ros2, gpx, nmea).
    #[arg(long = "format", value_name = "ID=FORMAT")]
    pub formats: Vec<String>,
    /// GNSS time minus one input's own clock, seconds: `ID=SECONDS`.
    #[arg(
        long = "clock-offset",
        value_name = "ID=SECONDS",
        allow_hyphen_values = true
    )]
    pub clock_offsets: Vec<String>,
    /// MAVLink bridge configuration (TOML, docs/MAVLINK.md), needed for a .tlog.
    #[arg(long)]
    pub mavlink_config: Option<PathBuf>,
}

/// One input file.
#[derive(Clone, Debug, PartialEq)]
pub struct Input {
    /// Its id: the `ID=` prefix, else the file stem.
    pub id: String,
    /// The file (or a bag's directory).
    pub path: PathBuf,
    /// What it is.
    pub kind: InputKind,
    /// GNSS minus its own clock, ns, when given by hand.
    pub clock_offset_ns: Option<i128>,
}

/// Every input of one command, checked.
#[derive(Clone, Debug)]
pub struct Inputs {
    /// In the order given.
    pub inputs: Vec<Input>,
    mavlink_config: Option<PathBuf>,
}

/// Splits `ID=PATH` when ID is a vehicle id and PATH exists; else the argument is a path.
pub fn split_input(arg: &str) -> (Option<String>, PathBuf) {
    if let Some((id, path)) = arg.split_once('=')
        && VehicleId::new(id).is_ok()
        && Path::new(path).exists()
    {
        return (Some(id.to_string()), PathBuf::from(path));
    }
    (None, PathBuf::from(arg))
}

/// The file stem, as an input's default id (a bag directory: its name).
fn stem_of(path: &Path) -> String {
    path.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| path.display().to_string())
}

fn pairs<'a>(flag: &str, items: &'a [String]) -> anyhow::Result<BTreeMap<&'a str, &'a str>> {
    let mut out = BTreeMap::new();
    for item in items {
        let (id, value) = item
            .split_once('=')
            .with_context(|| format!("{flag} {item:?}: give ID=VALUE"))?;
        if out.insert(id, value).is_some() {
            bail!("{flag} names {id} twice");
        }
    }
    Ok(out)
}

impl InputArgs {
    /// Checks the arguments and finds each input's format.
    pub fn open(&self) -> anyhow::Result<Inputs> {
        let formats = pairs("--format", &self.formats)?;
        let offsets = pairs("--clock-offset", &self.clock_offsets)?;
        let mut inputs: Vec<Input> = Vec::new();
        for arg in &self.inputs {
            let (id, path) = split_input(arg);
            let id = id.unwrap_or_else(|| stem_of(&path));
            if !path.exists() {
                bail!("cannot open {}: no such file or directory", path.display());
            }
            if inputs.iter().any(|i| i.id == id) {
                bail!("two inputs are named {id}: give one of them an id of its own (ID=PATH)");
            }
            let kind = match formats.get(id.as_str()) {
                Some(name) => InputKind::from_name(name).with_context(|| {
                    format!(
                        "--format {id}={name}: not a format (jsonl, mcap, tlog, ulog, \
                         dataflash, ros2, gpx, nmea)"
                    )
                })?,
                None => crate::input::detect(&path)?,
            };
            if kind.is_single_vehicle() && VehicleId::new(id.as_str()).is_err() {
                bail!(
                    "{}: a {} file holds one vehicle, and {id:?} is not a vehicle id \
                     ([a-z0-9_-], at most 32): name it with ID=PATH",
                    path.display(),
                    kind.name()
                );
            }
            let clock_offset_ns = match offsets.get(id.as_str()) {
                Some(s) => {
                    let seconds: f64 = s
                        .parse()
                        .ok()
                        .filter(|v: &f64| v.is_finite())
                        .with_context(|| {
                            format!("--clock-offset {id}={s}: give seconds, e.g. 0.08 or -18")
                        })?;
                    Some((seconds * 1e9).round() as i128)
                }
                None => None,
            };
            inputs.push(Input {
                id,
                path,
                kind,
                clock_offset_ns,
            });
        }
        for id in formats.keys().chain(offsets.keys()) {
            if !inputs.iter().any(|i| i.id == *id) {
                let known: Vec<&str> = inputs.iter().map(|i| i.id.as_str()).collect();
                bail!(
                    "no input is named {id} (the inputs are {})",
                    known.join(", ")
                );
            }
        }
        Ok(Inputs {
            inputs,
            mavlink_config: self.mavlink_config.clone(),
        })
    }
}

/// What reading the inputs gave, besides the messages.
#[derive(Debug, Default)]
pub struct Read {
    /// Good messages handed over.
    pub messages: u64,
    /// Records that did not parse or validate, over all inputs.
    pub bad: usize,
    /// Lines for stderr: bad records (the first [`MAX_REPORTED`] one by one), what each
    /// file lacks, how its clock was mapped.
    pub report: Vec<String>,
}

/// Bad records of all inputs, counted, the first [`MAX_REPORTED`] described.
#[derive(Default)]
struct BadRecords {
    count: usize,
    report: Vec<String>,
}

impl BadRecords {
    fn add(&mut self, input: &Input, bad: &Bad) {
        self.count += 1;
        if self.count <= MAX_REPORTED {
            let place = match bad.line {
                Some(line) => format!("line {line}"),
                None => format!("byte {}", bad.offset),
            };
            self.report
                .push(format!("{}:{place}: {}", input.path.display(), bad.detail));
        }
    }

    fn into_report(mut self) -> Vec<String> {
        if self.count > MAX_REPORTED {
            self.report.push(format!(
                "… and {} more bad records",
                self.count - MAX_REPORTED
            ));
        }
        self.report
    }
}

type Source<'a> = Box<dyn Iterator<Item = Record> + Send + 'a>;

/// A message with its stamp moved by a hand-given clock offset (stamp 0, "from the
/// start", stays 0).
fn shifted(mut message: Message, offset_ns: Option<i128>) -> Message {
    let Some(offset) = offset_ns else {
        return message;
    };
    let stamp = message.stamp_ns();
    if stamp == 0 {
        return message;
    }
    let moved = u64::try_from((i128::from(stamp) + offset).max(0)).unwrap_or(u64::MAX);
    match &mut message {
        Message::Camera(m) => m.stamp_ns = moved,
        Message::Mount(m) => m.stamp_ns = moved,
        Message::Attitude(m) => m.stamp_ns = moved,
        Message::Gimbal(m) => m.stamp_ns = moved,
        Message::Geo(m) => m.stamp_ns = moved,
        Message::Track(m) => m.stamp_ns = moved,
    }
    message
}

impl Inputs {
    /// The inputs' paths, for messages ("a.jsonl, b.ulg").
    pub fn describe(&self) -> String {
        let paths: Vec<String> = self
            .inputs
            .iter()
            .map(|i| i.path.display().to_string())
            .collect();
        paths.join(", ")
    }

    /// The one input's path, when there is one (the report's title).
    pub fn first_path(&self) -> &Path {
        &self.inputs[0].path
    }

    /// Whether this is one log format v1 file: read by [`crate::input::stream`]'s
    /// threaded reader, in file order (the engine sorts each stream).
    fn single_jsonl(&self) -> bool {
        self.inputs.len() == 1
            && self.inputs[0].kind == InputKind::Jsonl
            && self.inputs[0].clock_offset_ns.is_none()
    }

    /// The messages `[vehicles.<id>]` gives for the vehicles it names: camera and lever
    /// arm, valid from the start.
    fn configured(config: &Config) -> Vec<Record> {
        let mut out = Vec::new();
        for (vehicle, settings) in &config.vehicles {
            if let Some(camera) = settings.camera(vehicle) {
                out.push(Record::Message(Message::Camera(camera)));
            }
            if let Some(mount) = settings.mount(vehicle) {
                out.push(Record::Message(Message::Mount(mount)));
            }
        }
        out
    }

    /// One input as records in its own order (a recording or a tlog is read whole and
    /// sorted; the other formats stream).
    fn open_source<'a>(
        &'a self,
        input: &'a Input,
        config: &'a Config,
        summaries: &'a std::sync::Mutex<Vec<(usize, Summary)>>,
        index: usize,
        loaded_bad: &std::sync::atomic::AtomicUsize,
    ) -> anyhow::Result<Source<'a>> {
        let offset = input.clock_offset_ns;
        let whole = |loaded: crate::input::Loaded| -> Source<'a> {
            // A file read whole has counted and described its bad records already.
            loaded_bad.fetch_add(loaded.bad, std::sync::atomic::Ordering::Relaxed);
            let notes = loaded.report;
            if !notes.is_empty() {
                let summary = Summary {
                    notes,
                    ..Summary::default()
                };
                summaries
                    .lock()
                    .unwrap_or_else(|e| e.into_inner())
                    .push((index, summary));
            }
            Box::new(
                loaded
                    .messages
                    .into_iter()
                    .map(move |m| Record::Message(shifted(m, offset))),
            )
        };
        Ok(match input.kind {
            InputKind::Jsonl => {
                let file = std::fs::File::open(&input.path)
                    .with_context(|| format!("cannot open {}", input.path.display()))?;
                let reader = LogReader::new(std::io::BufReader::with_capacity(1 << 18, file));
                Box::new(reader.map(move |item| match item {
                    Ok((_, message)) => Record::Message(shifted(message, offset)),
                    Err(rejected) => Record::Bad(Bad {
                        offset: 0,
                        line: Some(rejected.line as u64),
                        reason: "bad_line",
                        detail: rejected.error.to_string(),
                    }),
                }))
            }
            InputKind::Mcap => whole(crate::input::load_mcap(&input.path)?),
            InputKind::Tlog => whole(crate::input::load_as(
                InputKind::Tlog,
                &input.path,
                self.mavlink_config.as_deref(),
            )?),
            other => crate::formats::open(other, input, config, summaries, index)?,
        })
    }

    /// Hands every usable message of every input to `sink`, merged in GNSS-time order
    /// (one log format v1 file alone: in file order, as [`crate::input::stream`] reads
    /// it). Bad records, what each file lacks and how its clock was mapped are in the
    /// returned [`Read`]; reading is never stopped by them.
    pub fn stream(&self, config: &Config, mut sink: impl FnMut(&Message)) -> anyhow::Result<Read> {
        if self.single_jsonl() && config.vehicles.is_empty() {
            let read =
                crate::input::stream(&self.inputs[0].path, self.mavlink_config.as_deref(), sink)?;
            return Ok(Read {
                messages: read.messages,
                bad: read.bad,
                report: read.report,
            });
        }
        let summaries = std::sync::Mutex::new(Vec::new());
        let loaded_bad = std::sync::atomic::AtomicUsize::new(0);
        let mut sources: Vec<Source<'_>> = vec![Box::new(Self::configured(config).into_iter())];
        for (i, input) in self.inputs.iter().enumerate() {
            sources.push(self.open_source(input, config, &summaries, i, &loaded_bad)?);
        }
        let mut bad = BadRecords::default();
        let mut messages = 0u64;
        let late = std::thread::scope(|scope| {
            // Each input is read on a thread of its own, in batches; the merge and the
            // sink run here.
            let threaded: Vec<Source<'_>> = sources
                .into_iter()
                .map(|source| threaded(scope, source))
                .collect();
            let mut merge = Merge::new(threaded, DEFAULT_WINDOW_NS);
            for (i, record) in &mut merge {
                match record {
                    Record::Message(m) => {
                        messages += 1;
                        sink(&m);
                    }
                    Record::Bad(b) => {
                        if let Some(input) = i.checked_sub(1).and_then(|k| self.inputs.get(k)) {
                            bad.add(input, &b);
                        }
                    }
                }
            }
            merge.late()
        });
        let bad_count = bad.count + loaded_bad.into_inner();
        let mut report = bad.into_report();
        let mut summaries = summaries.into_inner().unwrap_or_else(|e| e.into_inner());
        summaries.sort_by_key(|(i, _)| *i);
        for (i, summary) in summaries {
            let path = self.inputs[i].path.display();
            for note in &summary.notes {
                report.push(format!("{path}: {note}"));
            }
            if let Some(why) = &summary.stopped_early {
                report.push(format!(
                    "{path}: reading stopped early: {why}; what came before is used"
                ));
            }
            if let Some(clock) = &summary.clock {
                report.push(format!("{path}: clock: {clock}"));
            }
        }
        if late > 0 {
            report.push(format!(
                "{late} messages came more than {} s out of stamp order in their file and were \
                 passed on as they came (the calibration sorts each stream)",
                DEFAULT_WINDOW_NS / 1_000_000_000
            ));
        }
        Ok(Read {
            messages,
            bad: bad_count,
            report,
        })
    }

    /// Every usable message, sorted by stamp, with what [`Self::stream`] reports.
    pub fn load(&self, config: &Config) -> anyhow::Result<(Vec<Message>, Read)> {
        let mut messages = Vec::new();
        let read = self.stream(config, |m| messages.push(m.clone()))?;
        messages.sort_by_key(Message::stamp_ns);
        Ok((messages, read))
    }
}

/// Runs `source` on a thread of `scope`, handing its records over in batches.
fn threaded<'scope, 'env>(
    scope: &'scope std::thread::Scope<'scope, 'env>,
    source: Source<'env>,
) -> Source<'env>
where
    'env: 'scope,
{
    const BATCH: usize = 1024;
    let (batches, received) = std::sync::mpsc::sync_channel::<Vec<Record>>(8);
    scope.spawn(move || {
        let mut batch = Vec::with_capacity(BATCH);
        for record in source {
            batch.push(record);
            if batch.len() == BATCH
                && batches
                    .send(std::mem::replace(&mut batch, Vec::with_capacity(BATCH)))
                    .is_err()
            {
                return;
            }
        }
        if !batch.is_empty() {
            let _ = batches.send(batch);
        }
    });
    Box::new(received.into_iter().flatten())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn id_equals_path_only_for_a_vehicle_id_and_an_existing_file() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("flight.ulg");
        std::fs::write(&file, b"x").unwrap();
        let arg = format!("uav-1={}", file.display());
        assert_eq!(split_input(&arg), (Some("uav-1".into()), file.clone()));
        // Not a vehicle id: the whole argument is a path.
        let arg = format!("UAV 1={}", file.display());
        assert_eq!(split_input(&arg), (None, PathBuf::from(&arg)));
        // A file whose name has '=' in it.
        let odd = dir.path().join("a=b.jsonl");
        std::fs::write(&odd, b"").unwrap();
        assert_eq!(split_input(&odd.display().to_string()).0, None);
        assert_eq!(stem_of(&file), "flight");
    }

    #[test]
    fn clock_offsets_move_stamps_and_leave_from_the_start_alone() {
        let m = Message::Attitude(boresight_schemas::Attitude {
            vehicle: VehicleId::new("uav-1").unwrap(),
            stamp_ns: 10_000_000_000,
            yaw_rad: 0.0,
            pitch_rad: 0.0,
            roll_rad: 0.0,
        });
        assert_eq!(
            shifted(m.clone(), Some(-2_500_000_000)).stamp_ns(),
            7_500_000_000
        );
        assert_eq!(shifted(m.clone(), None).stamp_ns(), 10_000_000_000);
        assert_eq!(shifted(m, Some(-20_000_000_000)).stamp_ns(), 0);
    }
}
