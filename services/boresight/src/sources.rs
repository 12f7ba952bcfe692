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
//! - A log format v1 file made of stretches each in stamp order (per-vehicle logs joined
//!   with `cat`) is read as that many inputs side by side, one reader per stretch, and
//!   merged like several files ([`jsonl_runs`]): one reading, in stamp order, memory
//!   bounded by the number of stretches, not by their lengths.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use boresight_inputs::horizon::References;
use boresight_inputs::merge::{DEFAULT_WINDOW_NS, Merge};
use boresight_inputs::source::{Bad, Record, Summary};
use boresight_schemas::jsonl::{LogReader, MAX_LINE_BYTES};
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

/// Most stretches one log format v1 file is read as, side by side (each a reader thread
/// with its buffers, ~1 MB). A file with more is read in file order, as one stream.
pub const MAX_RUNS: usize = 256;

/// Where one stretch of a log format v1 file in stamp order starts.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Run {
    /// Byte offset of its first line.
    pub offset: u64,
    /// Line number (1-based) of its first line.
    pub first_line: u64,
    /// Every stamp the scan read in it is at or after the one before: the merge holds
    /// nothing back for it (a window of 0).
    pub in_order: bool,
}

/// The `stamp_ns` of one log format v1 line, read without parsing the line: the digits
/// after its `"stamp_ns"` key (every writer puts it among the first keys). `None` when
/// the key is not there as plain text (the parser then judges the line).
pub fn line_stamp_ns(line: &[u8]) -> Option<u64> {
    const KEY: &[u8] = b"\"stamp_ns\"";
    static FINDER: std::sync::LazyLock<memchr::memmem::Finder<'static>> =
        std::sync::LazyLock::new(|| memchr::memmem::Finder::new(KEY));
    // The first occurrence followed by a colon is the key (`"stamp_ns"` is also a valid
    // vehicle id, so it may come first as a value).
    for found in FINDER.find_iter(line) {
        let after_key = line[found + KEY.len()..].trim_ascii_start();
        let Some(value_text) = after_key.strip_prefix(b":") else {
            continue;
        };
        let mut digits = value_text.trim_ascii_start();
        let before = digits.len();
        let mut value: u64 = 0;
        // A stamp has 19 digits: two steps of eight, then one by one.
        while let Some(eight) = boresight_schemas::ascii::eight_digits(Some(digits)) {
            value = value.checked_mul(100_000_000)?.checked_add(eight)?;
            digits = &digits[8..];
        }
        while let [digit @ b'0'..=b'9', rest @ ..] = digits {
            value = value
                .checked_mul(10)?
                .checked_add(u64::from(digit - b'0'))?;
            digits = rest;
        }
        return (digits.len() < before).then_some(value);
    }
    None
}

/// What the stretch scan makes of one line.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Scanned {
    /// Its stamp, as [`line_stamp_ns`] reads it.
    Stamped(u64),
    /// A line the parser may still read whose stamp the scan cannot: its stretch is not
    /// known to be in order.
    Unordered,
    /// Blank, or longer than the reader reads (`None`): no message either way.
    Ignored,
}

impl Scanned {
    fn of(line: Option<&[u8]>) -> Self {
        let Some(line) = line else {
            return Self::Ignored;
        };
        match line_stamp_ns(line) {
            Some(stamp) => Self::Stamped(stamp),
            None if line.iter().all(u8::is_ascii_whitespace) => Self::Ignored,
            None => Self::Unordered,
        }
    }
}

/// The stretches of a log format v1 file in stamp order: a new one starts at each line
/// stamped more than `window_ns` before the newest stamp of the stretch before it
/// (disorder within the window is the merge's reorder window's). One interleaved log is
/// one stretch; `cat uav-*.jsonl` is one per file. A scan of the bytes for the stamps
/// (no parsing), in the read buffer itself: only a line cut by the buffer's end is
/// copied. A line longer than the reader's limit is skipped as the reader skips it.
///
/// A large file is scanned as two halves side by side: the second half from a fresh
/// start, then its first lines again with the state the first half ended in, until the
/// two agree (the same newest and last stamp: every later decision is then the same),
/// which is within the first stamped lines for a file in stamp order or one cut at a
/// stretch. The result is the one a single pass gives.
pub fn jsonl_runs(path: &Path, window_ns: u64) -> anyhow::Result<Vec<Run>> {
    runs_of(path, window_ns, SPLIT_SCAN_BYTES)
}

/// [`jsonl_runs`], a file of `split_from` bytes or more scanned as two halves.
fn runs_of(path: &Path, window_ns: u64, split_from: u64) -> anyhow::Result<Vec<Run>> {
    let len = std::fs::metadata(path)
        .with_context(|| format!("cannot read {}", path.display()))?
        .len();
    let Some(mid) = (len >= split_from)
        .then(|| line_start_after(path, len / 2))
        .transpose()?
        .flatten()
    else {
        return Ok(RunScan::over(path, 0, len, window_ns)?.runs());
    };
    let (first, second) = std::thread::scope(|scope| {
        let second = scope.spawn(|| RunScan::over(path, mid, len, window_ns));
        let first = RunScan::over(path, 0, mid, window_ns);
        let second = second
            .join()
            .unwrap_or_else(|panic| std::panic::resume_unwind(panic));
        (first, second)
    });
    let (mut carried, second) = (first?, second?);
    // The second half's first lines again, carried on from the first half and from a
    // fresh start side by side, until their states agree.
    let mut fresh = RunScan::new(mid, window_ns);
    let lines_before = carried.lines;
    let mut agreed = false;
    scan_lines(path, mid, len, |line, at| {
        let scanned = Scanned::of(line);
        carried.line(scanned, at);
        fresh.line(scanned, at);
        agreed = matches!(scanned, Scanned::Stamped(_))
            && carried.newest == fresh.newest
            && carried.last == fresh.last;
        match agreed {
            true => std::ops::ControlFlow::Break(()),
            false => std::ops::ControlFlow::Continue(()),
        }
    })?;
    if !agreed {
        return Ok(carried.runs());
    }
    // From here on the second half's own scan decided as the carried one would: its
    // current stretch's later disorder and its later stretches are the file's. (A file
    // changed between the readings may not agree with itself: then one pass decides.)
    let k = fresh.stretches.len() - 1;
    let later_disorder = second
        .stretches
        .get(k)
        .zip(fresh.stretches.get(k))
        .and_then(|(whole, begun)| whole.disorder.checked_sub(begun.disorder));
    let (Some(later_disorder), Some(later)) = (later_disorder, second.stretches.get(k + 1..))
    else {
        return runs_of(path, window_ns, u64::MAX);
    };
    if let Some(current) = carried.stretches.last_mut() {
        current.disorder += later_disorder;
    }
    carried.stretches.extend(later.iter().map(|s| Stretch {
        first_line: s.first_line + lines_before,
        ..*s
    }));
    Ok(carried.runs())
}

/// Files from this size are scanned as two halves side by side.
const SPLIT_SCAN_BYTES: u64 = 8 << 20;

/// A stretch as the scan counts it: its disorder is how many of its stamps came before
/// the one before them, and of its lines the scan could not order.
#[derive(Clone, Copy, Debug)]
struct Stretch {
    offset: u64,
    first_line: u64,
    disorder: u64,
}

/// The stretch rule's state over the lines scanned so far.
struct RunScan {
    window_ns: u64,
    stretches: Vec<Stretch>,
    lines: u64,
    newest: u64,
    last: u64,
}

impl RunScan {
    /// A scan whose first line is at byte `offset`.
    fn new(offset: u64, window_ns: u64) -> Self {
        Self {
            window_ns,
            stretches: vec![Stretch {
                offset,
                first_line: 1,
                disorder: 0,
            }],
            lines: 0,
            newest: 0,
            last: 0,
        }
    }

    /// The scan of bytes `from..to` of `path`, from a fresh start.
    fn over(path: &Path, from: u64, to: u64, window_ns: u64) -> anyhow::Result<Self> {
        let mut scan = Self::new(from, window_ns);
        scan_lines(path, from, to, |line, at| {
            scan.line(Scanned::of(line), at);
            std::ops::ControlFlow::Continue(())
        })?;
        Ok(scan)
    }

    /// One line starting at byte `start`.
    fn line(&mut self, scanned: Scanned, start: u64) {
        self.lines += 1;
        let stamp = match scanned {
            Scanned::Stamped(stamp) => stamp,
            Scanned::Unordered => {
                if let Some(current) = self.stretches.last_mut() {
                    current.disorder += 1;
                }
                return;
            }
            Scanned::Ignored => return,
        };
        if stamp.saturating_add(self.window_ns) < self.newest {
            self.stretches.push(Stretch {
                offset: start,
                first_line: self.lines,
                disorder: 0,
            });
            self.newest = stamp;
        } else {
            self.newest = self.newest.max(stamp);
            if stamp < self.last
                && let Some(current) = self.stretches.last_mut()
            {
                current.disorder += 1;
            }
        }
        self.last = stamp;
    }

    fn runs(&self) -> Vec<Run> {
        self.stretches
            .iter()
            .map(|s| Run {
                offset: s.offset,
                first_line: s.first_line,
                in_order: s.disorder == 0,
            })
            .collect()
    }
}

/// The byte after the first newline at or after `from`, if there is one before the end.
fn line_start_after(path: &Path, from: u64) -> anyhow::Result<Option<u64>> {
    let mut found = None;
    scan_lines(path, from, u64::MAX, |_, at| match at {
        // The first "line" is the tail of the one `from` falls in.
        _ if at == from => std::ops::ControlFlow::Continue(()),
        at => {
            found = Some(at);
            std::ops::ControlFlow::Break(())
        }
    })?;
    Ok(found)
}

/// Calls `on_line` with each line (its newline included, if it has one; `None` when
/// longer than the reader's limit) of bytes `from..to` and the offset of its first byte,
/// until it breaks.
fn scan_lines(
    path: &Path,
    from: u64,
    to: u64,
    mut on_line: impl FnMut(Option<&[u8]>, u64) -> std::ops::ControlFlow<()>,
) -> anyhow::Result<()> {
    use std::io::{BufRead, Read, Seek};
    use std::ops::ControlFlow;
    let mut file =
        std::fs::File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    file.seek(std::io::SeekFrom::Start(from))
        .with_context(|| format!("cannot read {}", path.display()))?;
    let mut reader = std::io::BufReader::with_capacity(1 << 20, file.take(to - from));
    let fits = |content_len: usize| content_len <= MAX_LINE_BYTES;
    // A line cut by the end of the buffer: where it starts, how long it is so far, and
    // its bytes while it fits the limit.
    let mut cut: Vec<u8> = Vec::new();
    let (mut cut_start, mut cut_len) = (0u64, 0usize);
    let mut offset = from;
    loop {
        let buf = reader
            .fill_buf()
            .with_context(|| format!("cannot read {}", path.display()))?;
        if buf.is_empty() {
            if cut_len > 0 {
                let _ = on_line(fits(cut_len).then_some(&cut[..]), cut_start);
            }
            return Ok(());
        }
        let mut from = 0;
        while let Some(nl) = memchr::memchr(b'\n', &buf[from..]) {
            let line = &buf[from..=from + nl];
            let flow = if cut_len == 0 {
                on_line(fits(nl).then_some(line), offset + from as u64)
            } else {
                cut_len += line.len();
                if fits(cut_len - 1) {
                    cut.extend_from_slice(line);
                }
                let flow = on_line(fits(cut_len - 1).then_some(&cut[..]), cut_start);
                cut.clear();
                cut_len = 0;
                flow
            };
            if flow == ControlFlow::Break(()) {
                return Ok(());
            }
            from += nl + 1;
        }
        let rest = &buf[from..];
        if !rest.is_empty() {
            if cut_len == 0 {
                cut_start = offset + from as u64;
            }
            cut_len += rest.len();
            if fits(cut_len) {
                cut.extend_from_slice(rest);
            }
        }
        let n = buf.len();
        offset += n as u64;
        reader.consume(n);
    }
}

/// One stretch of a log format v1 file as records, its lines numbered as in the file.
fn jsonl_run<'a>(
    path: &Path,
    run: Run,
    end: Option<u64>,
    offset_ns: Option<i128>,
) -> anyhow::Result<Source<'a>> {
    use std::io::{Read, Seek};
    let mut file =
        std::fs::File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    file.seek(std::io::SeekFrom::Start(run.offset))
        .with_context(|| format!("cannot read {}", path.display()))?;
    let bytes = file.take(end.map_or(u64::MAX, |e| e - run.offset));
    let reader = LogReader::new(std::io::BufReader::with_capacity(1 << 16, bytes));
    let before = run.first_line - 1;
    Ok(Box::new(reader.map(move |item| match item {
        Ok((_, message)) => Record::Message(shifted(message, offset_ns)),
        Err(rejected) => Record::Bad(Bad {
            offset: 0,
            line: Some(rejected.line as u64 + before),
            reason: "bad_line",
            detail: rejected.error.to_string(),
        }),
    })))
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

    /// One input as records in its own order, each source with its reorder window: one
    /// source per stretch of a log format v1 file in stamp order ([`jsonl_runs`]; no
    /// window for a stretch the scan found in order), a recording read whole and sorted
    /// (no window), a tlog read whole in arrival order, and the other formats streamed.
    fn open_sources<'a>(
        &'a self,
        input: &'a Input,
        config: &'a Config,
        summaries: &'a std::sync::Mutex<Vec<(usize, Summary)>>,
        index: usize,
        loaded_bad: &std::sync::atomic::AtomicUsize,
        known_runs: Option<Vec<Run>>,
    ) -> anyhow::Result<Vec<(Source<'a>, u64)>> {
        let offset = input.clock_offset_ns;
        let whole = |loaded: crate::input::Loaded, window_ns: u64| -> Vec<(Source<'a>, u64)> {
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
            vec![(
                Box::new(
                    loaded
                        .messages
                        .into_iter()
                        .map(move |m| Record::Message(shifted(m, offset))),
                ),
                window_ns,
            )]
        };
        Ok(match input.kind {
            InputKind::Jsonl => {
                let mut runs = match known_runs {
                    Some(runs) => runs,
                    None => jsonl_runs(&input.path, DEFAULT_WINDOW_NS)?,
                };
                if runs.len() > MAX_RUNS {
                    summaries.lock().unwrap_or_else(|e| e.into_inner()).push((
                        index,
                        Summary {
                            notes: vec![format!(
                                "has {} stretches in stamp order, more than the {MAX_RUNS} \
                                 read side by side: read in file order (sort it by stamp_ns, \
                                 or give its parts as files of their own)",
                                runs.len()
                            )],
                            ..Summary::default()
                        },
                    ));
                    runs.truncate(1);
                    runs[0].in_order = false;
                }
                let ends: Vec<Option<u64>> = runs
                    .iter()
                    .skip(1)
                    .map(|r| Some(r.offset))
                    .chain([None])
                    .collect();
                runs.iter()
                    .zip(ends)
                    .map(|(run, end)| {
                        let window_ns = if run.in_order { 0 } else { DEFAULT_WINDOW_NS };
                        Ok((jsonl_run(&input.path, *run, end, offset)?, window_ns))
                    })
                    .collect::<anyhow::Result<_>>()?
            }
            // A recording is sorted as it is loaded: nothing to hold back.
            InputKind::Mcap => whole(crate::input::load_mcap(&input.path)?, 0),
            // A tlog's messages come in arrival order, several systems' clocks interleaved.
            InputKind::Tlog => whole(
                crate::input::load_as(
                    InputKind::Tlog,
                    &input.path,
                    self.mavlink_config.as_deref(),
                )?,
                DEFAULT_WINDOW_NS,
            ),
            other => vec![(
                crate::formats::open(other, input, config, summaries, index)?,
                DEFAULT_WINDOW_NS,
            )],
        })
    }

    /// Hands every usable message of every input to `sink`, merged in GNSS-time order
    /// (one log format v1 file alone, in stamp order as one stretch: in file order, as
    /// [`crate::input::stream`] reads it). Bad records, what each file lacks and how its
    /// clock was mapped are in the returned [`Read`]; reading is never stopped by them.
    pub fn stream(&self, config: &Config, mut sink: impl FnMut(&Message)) -> anyhow::Result<Read> {
        // One scan of a lone log format v1 file's stretches, kept for the merge.
        let mut first_runs = match self.single_jsonl() {
            true => Some(jsonl_runs(&self.inputs[0].path, DEFAULT_WINDOW_NS)?),
            false => None,
        };
        if config.vehicles.is_empty() && first_runs.as_ref().is_some_and(|r| r.len() == 1) {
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
        // Each source with the input it reads (none: the configured messages).
        let mut owners: Vec<Option<usize>> = vec![None];
        // The configured messages are valid from the start: in order, nothing held.
        let mut sources: Vec<(Source<'_>, u64)> =
            vec![(Box::new(Self::configured(config).into_iter()), 0)];
        for (i, input) in self.inputs.iter().enumerate() {
            let known_runs = if i == 0 { first_runs.take() } else { None };
            for source in
                self.open_sources(input, config, &summaries, i, &loaded_bad, known_runs)?
            {
                owners.push(Some(i));
                sources.push(source);
            }
        }
        let mut bad = BadRecords::default();
        let mut messages = 0u64;
        let mut references = References::new(&config.vehicles)?;
        let many = sources.len() > 8;
        let late = std::thread::scope(|scope| {
            // Each source is read on a thread of its own, in batches, and the merge runs
            // on another: the sink, here, is the calibration, the longest of the three.
            let threaded: Vec<(Source<'_>, u64)> = sources
                .into_iter()
                .map(|(source, window_ns)| (threaded(scope, source, many), window_ns))
                .collect();
            let (batches, merged) = std::sync::mpsc::sync_channel::<Vec<(usize, Record)>>(4);
            let merging = scope.spawn(move || {
                let mut merge = Merge::with_windows(threaded);
                send_in_batches(&mut merge, &batches);
                merge.late()
            });
            for (i, record) in merged.into_iter().flatten() {
                references.push(record, &mut |record| match record {
                    Record::Message(m) => {
                        messages += 1;
                        sink(&m);
                    }
                    Record::Bad(b) => {
                        if let Some(input) = owners[i].and_then(|k| self.inputs.get(k)) {
                            bad.add(input, &b);
                        }
                    }
                    // `references` turns every sample into its reference vehicle's gimbal.
                    Record::Horizon(_) => {}
                });
            }
            merging
                .join()
                .unwrap_or_else(|panic| std::panic::resume_unwind(panic))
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
        report.extend(references.report());
        if late > 0 {
            report.push(format!(
                "{late} messages came out of stamp order beyond their input's reorder window \
                 ({} s; none for a stretch the scan found in order) and were passed on as they \
                 came (the calibration sorts each stream)",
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

/// Records handed from one thread to the next at a time.
const BATCH: usize = 1024;

/// Sends `items` in batches of [`BATCH`], the last one short; stops early when the
/// receiving end is gone.
fn send_in_batches<T>(
    items: impl Iterator<Item = T>,
    batches: &std::sync::mpsc::SyncSender<Vec<T>>,
) {
    let mut batch = Vec::with_capacity(BATCH);
    for item in items {
        batch.push(item);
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
}

/// Runs `source` on a thread of `scope`, handing its records over in batches.
/// With `many` sources, fewer batches wait per source: memory stays bounded by the number
/// of sources times two batches.
fn threaded<'scope, 'env>(
    scope: &'scope std::thread::Scope<'scope, 'env>,
    source: Source<'env>,
    many: bool,
) -> Source<'env>
where
    'env: 'scope,
{
    let (batches, received) =
        std::sync::mpsc::sync_channel::<Vec<Record>>(if many { 1 } else { 8 });
    scope.spawn(move || {
        if many {
            // Many readers each wanting a core would take turns with the merge and the
            // calibration, which every reader waits for in the end: the readers run
            // below them (10 nice levels, as far as 19 goes) and fill what CPU is left.
            // Best effort: a refusal changes nothing but the speed.
            let tid = Some(rustix::thread::gettid());
            if let Ok(nice) = rustix::process::getpriority_process(tid) {
                let _ = rustix::process::setpriority_process(tid, (nice + 10).min(19));
            }
        }
        send_in_batches(source, &batches)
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
    fn a_stamp_is_read_from_the_line_without_parsing_it() {
        let line =
            br#"{"type":"geo","vehicle":"uav-1","stamp_ns":1780000000000000000,"lat_deg":1}"#;
        assert_eq!(line_stamp_ns(line), Some(1_780_000_000_000_000_000));
        assert_eq!(
            line_stamp_ns(br#"{"stamp_ns" : 7 ,"type":"mount"}"#),
            Some(7)
        );
        assert_eq!(line_stamp_ns(br#"{"stamp_ns":"7"}"#), None);
        assert_eq!(line_stamp_ns(br#"{"stamp_ns":99999999999999999999}"#), None);
        assert_eq!(line_stamp_ns(b"garbage"), None);
        // The id "stamp_ns" before the key.
        assert_eq!(
            line_stamp_ns(br#"{"vehicle":"stamp_ns","stamp_ns":5}"#),
            Some(5)
        );
        // Every digit count, across the eight-digit steps, up to u64's edge and past it.
        assert_eq!(
            line_stamp_ns(br#"{"stamp_ns":18446744073709551615}"#),
            Some(u64::MAX)
        );
        assert_eq!(line_stamp_ns(br#"{"stamp_ns":18446744073709551616}"#), None);
        for count in 1..=19 {
            let digits = &"9876543210123456789"[..count];
            for after in ["", ",", "}", " ,", ".5", "e3"] {
                let line = format!(r#"{{"stamp_ns":{digits}{after}"#);
                assert_eq!(
                    line_stamp_ns(line.as_bytes()),
                    Some(digits.parse().unwrap()),
                    "{line}"
                );
            }
        }
    }

    #[test]
    fn a_line_whose_stamp_the_scan_cannot_read_leaves_its_stretch_a_window() {
        // serde_json reads the escaped key as "stamp_ns"; the scan cannot: the stretch is
        // not known to be in order. A blank line changes nothing.
        let dir = tempfile::tempdir().unwrap();
        let line = |key: &str, t: u64| {
            format!(
                "{{\"type\":\"attitude\",\"vehicle\":\"a\",\"{key}\":{t},\"yaw_rad\":0,\
                 \"pitch_rad\":0,\"roll_rad\":0}}\n"
            )
        };
        let in_order = |text: &str| {
            let path = dir.path().join("t.jsonl");
            std::fs::write(&path, text).unwrap();
            let runs = jsonl_runs(&path, DEFAULT_WINDOW_NS).unwrap();
            assert_eq!(runs.len(), 1);
            runs[0].in_order
        };
        let plain = format!("{}\n{}", line("stamp_ns", 5), line("stamp_ns", 6));
        assert!(in_order(&plain));
        let escaped = format!("{}{}", line("stamp_ns", 5), line("\\u0073tamp_ns", 4));
        assert!(!in_order(&escaped));
    }

    #[test]
    fn a_concatenation_is_found_as_its_stretches_and_an_interleaving_as_one() {
        let dir = tempfile::tempdir().unwrap();
        let s = 1_000_000_000u64;
        let line = |v: &str, t: u64| {
            format!(
                "{{\"type\":\"attitude\",\"vehicle\":\"{v}\",\"stamp_ns\":{t},\
                 \"yaw_rad\":0,\"pitch_rad\":0,\"roll_rad\":0}}\n"
            )
        };
        // Two vehicles' logs one after the other, each with a "from the start" line.
        let mut text = String::new();
        let mut second = 0;
        for v in ["uav-1", "uav-2"] {
            if v == "uav-2" {
                second = text.len() as u64;
            }
            text.push_str(&format!(
                "{{\"type\":\"mount\",\"vehicle\":\"{v}\",\"stamp_ns\":0,\"lever_arm_m\":[0,0,0]}}\n"
            ));
            for k in 1..=100 {
                text.push_str(&line(v, 1_780_000_000 * s + k * s / 10));
            }
        }
        // Disorder within the window, a bad line and a blank one stay in their stretch.
        text.push_str(&line("uav-2", 1_780_000_000 * s + 9 * s));
        text.push_str("not json\n\n");
        let path = dir.path().join("cat.jsonl");
        std::fs::write(&path, &text).unwrap();
        let runs = jsonl_runs(&path, DEFAULT_WINDOW_NS).unwrap();
        assert_eq!(
            runs,
            [
                Run {
                    offset: 0,
                    first_line: 1,
                    in_order: true
                },
                // Its last line is 1 s older than the one before.
                Run {
                    offset: second,
                    first_line: 102,
                    in_order: false
                }
            ]
        );
        // The same lines in stamp order: one stretch.
        let mut sorted: Vec<&str> = text
            .lines()
            .filter(|l| line_stamp_ns(l.as_bytes()).is_some())
            .collect();
        sorted.sort_by_key(|l| line_stamp_ns(l.as_bytes()));
        let path = dir.path().join("sorted.jsonl");
        std::fs::write(&path, sorted.join("\n")).unwrap();
        assert_eq!(jsonl_runs(&path, DEFAULT_WINDOW_NS).unwrap().len(), 1);
    }

    #[test]
    fn stretches_are_found_across_the_scan_buffers_and_past_an_overlong_line() {
        // The scan reads 1 MiB at a time: stretches of a few MiB, whose lines fall across
        // the buffers' ends, one line longer than the limit (counted, not read) and a last
        // line without its newline, against the rule applied to the lines of the whole file.
        let s = 1_000_000_000u64;
        let mut text = Vec::new();
        let mut k = 0u64;
        for stretch in 0..4u64 {
            for i in 0..9_000u64 {
                k += 1;
                let pad = "x".repeat((k * 37 % 200) as usize);
                text.extend_from_slice(
                    format!(
                        "{{\"type\":\"attitude\",\"vehicle\":\"uav-{stretch}\",\"stamp_ns\":{},\"p\":\"{pad}\"}}\n",
                        1_780_000_000 * s + i * s / 10
                    )
                    .as_bytes(),
                );
            }
            if stretch == 1 {
                let long = format!(
                    "{{\"stamp_ns\":1,\"p\":\"{}\"}}\n",
                    "y".repeat(MAX_LINE_BYTES + 10)
                );
                text.extend_from_slice(long.as_bytes());
            }
        }
        text.extend_from_slice(b"{\"stamp_ns\":5}");
        let mut expected = vec![Run {
            offset: 0,
            first_line: 1,
            in_order: true,
        }];
        let (mut offset, mut newest) = (0u64, 0u64);
        let mut stamps_of_runs = vec![Vec::new()];
        for (i, line) in text.split_inclusive(|&b| b == b'\n').enumerate() {
            let content = line.strip_suffix(b"\n").unwrap_or(line);
            if content.len() <= MAX_LINE_BYTES
                && let Some(stamp) = line_stamp_ns(line)
            {
                if stamp + DEFAULT_WINDOW_NS < newest {
                    expected.push(Run {
                        offset,
                        first_line: i as u64 + 1,
                        in_order: true,
                    });
                    newest = stamp;
                    stamps_of_runs.push(Vec::new());
                } else {
                    newest = newest.max(stamp);
                }
                stamps_of_runs.last_mut().unwrap().push(stamp);
            }
            offset += line.len() as u64;
        }
        for (run, stamps) in expected.iter_mut().zip(&stamps_of_runs) {
            run.in_order = stamps.is_sorted();
        }
        assert_eq!(expected.len(), 5, "four stretches and the last line's");
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("big.jsonl");
        std::fs::write(&path, &text).unwrap();
        assert!(text.len() > 4 << 20);
        assert_eq!(jsonl_runs(&path, DEFAULT_WINDOW_NS).unwrap(), expected);
    }

    #[test]
    fn a_scan_in_two_halves_finds_what_one_pass_finds() {
        // Files of stretches of random lengths, with disorder within and beyond the
        // window, lines without stamps, blank lines and overlong lines, cut in two at
        // their middle wherever it falls: the same stretches, first lines and order flags
        // as a single pass.
        let s = 1_000_000_000u64;
        let dir = tempfile::tempdir().unwrap();
        let mut x = 11u64;
        let mut next = |n: u64| {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (x >> 33) % n
        };
        let mut splits_seen = 0;
        for case in 0..120 {
            let mut text = String::new();
            for stretch in 0..1 + next(5) {
                let mut stamp = 1_780_000_000 * s + next(3) * s;
                for _ in 0..1 + next(60) {
                    stamp += next(4) * s / 10;
                    let t = match next(10) {
                        0 => stamp.saturating_sub(next(30) * s / 10),
                        _ => stamp,
                    };
                    match next(25) {
                        0 => text.push('\n'),
                        1 => text.push_str("not json\n"),
                        2 => text.push_str(&format!("{{\"p\":\"{}\"}}\n", "y".repeat(MAX_LINE_BYTES + 1))),
                        _ => text.push_str(&format!(
                            "{{\"type\":\"attitude\",\"vehicle\":\"uav-{stretch}\",\"stamp_ns\":{t}}}\n"
                        )),
                    }
                }
            }
            if case % 7 == 0 {
                text.push_str("{\"stamp_ns\":3}");
            }
            let path = dir.path().join(format!("c{case}.jsonl"));
            std::fs::write(&path, &text).unwrap();
            let one_pass = runs_of(&path, DEFAULT_WINDOW_NS, u64::MAX).unwrap();
            let halves = runs_of(&path, DEFAULT_WINDOW_NS, 0).unwrap();
            assert_eq!(halves, one_pass, "case {case}");
            splits_seen += usize::from(one_pass.len() > 1);
        }
        assert!(splits_seen > 50, "{splits_seen}");
    }

    #[test]
    fn a_concatenated_file_streams_in_stamp_order_with_its_line_numbers() {
        let dir = tempfile::tempdir().unwrap();
        let s = 1_000_000_000u64;
        let mut text = String::new();
        for v in ["uav-1", "uav-2", "uav-3"] {
            for k in 1..=50u64 {
                text.push_str(&format!(
                    "{{\"type\":\"attitude\",\"vehicle\":\"{v}\",\"stamp_ns\":{},\
                     \"yaw_rad\":0,\"pitch_rad\":0,\"roll_rad\":0}}\n",
                    1_780_000_000 * s + k * s
                ));
            }
            text.push_str("{\"type\":\"nonsense\"}\n");
        }
        let path = dir.path().join("all.jsonl");
        std::fs::write(&path, &text).unwrap();
        let args = InputArgs {
            inputs: vec![path.display().to_string()],
            formats: vec![],
            clock_offsets: vec![],
            mavlink_config: None,
        };
        let inputs = args.open().unwrap();
        let mut stamps = Vec::new();
        let read = inputs
            .stream(&Config::default(), |m| stamps.push(m.stamp_ns()))
            .unwrap();
        assert_eq!(stamps.len(), 150);
        assert!(
            stamps.windows(2).all(|w| w[0] <= w[1]),
            "not in stamp order"
        );
        assert_eq!(read.bad, 3);
        // The bad lines are named by their lines in the file, not in their stretch.
        for line in [51, 102, 153] {
            assert!(
                read.report
                    .iter()
                    .any(|r| r.contains(&format!(":line {line}:"))),
                "{:?}",
                read.report
            );
        }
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
