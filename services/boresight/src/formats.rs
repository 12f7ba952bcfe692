//! The readers of outside formats ([`boresight_inputs`]), opened for one input with the
//! settings of its vehicle, their summaries kept for the caller's report.

use std::sync::Mutex;

use anyhow::{Context, bail};
use boresight_inputs::source::{Record, Summary};
use boresight_inputs::vehicle::ReadOptions;
use boresight_schemas::VehicleId;

use crate::config::Config;
use crate::input::InputKind;
use crate::sources::Input;

/// A reader's records; at its end, its summary goes to `summaries` under `index`.
struct Summarised<'a, R> {
    reader: R,
    summary: fn(&R) -> &Summary,
    summaries: &'a Mutex<Vec<(usize, Summary)>>,
    index: usize,
    done: bool,
}

impl<R: Iterator<Item = Record>> Iterator for Summarised<'_, R> {
    type Item = Record;

    fn next(&mut self) -> Option<Record> {
        if self.done {
            return None;
        }
        let next = self.reader.next();
        if next.is_none() {
            self.done = true;
            let summary = (self.summary)(&self.reader).clone();
            self.summaries
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .push((self.index, summary));
        }
        next
    }
}

/// The reader options of a single-vehicle input: its vehicle, that vehicle's
/// `[vehicles.<id>]` settings, its hand-given clock offset.
fn read_options(input: &Input, config: &Config) -> anyhow::Result<ReadOptions> {
    let vehicle = VehicleId::new(input.id.as_str())
        .with_context(|| format!("{}: name its vehicle with ID=PATH", input.path.display()))?;
    Ok(ReadOptions {
        settings: config.vehicles.get(&vehicle).cloned().unwrap_or_default(),
        vehicle,
        clock_offset_ns: input.clock_offset_ns,
    })
}

/// Opens `input` of an outside format.
pub fn open<'a>(
    kind: InputKind,
    input: &'a Input,
    config: &'a Config,
    summaries: &'a Mutex<Vec<(usize, Summary)>>,
    index: usize,
) -> anyhow::Result<Box<dyn Iterator<Item = Record> + Send + 'a>> {
    fn summarised<'a, R: Iterator<Item = Record> + Send + 'a>(
        reader: R,
        summary: fn(&R) -> &Summary,
        summaries: &'a Mutex<Vec<(usize, Summary)>>,
        index: usize,
    ) -> Box<dyn Iterator<Item = Record> + Send + 'a> {
        Box::new(Summarised {
            reader,
            summary,
            summaries,
            index,
            done: false,
        })
    }
    Ok(match kind {
        InputKind::Ulog => {
            let reader = boresight_inputs::ulog::open(&input.path, &read_options(input, config)?)?;
            summarised(reader, |r| r.summary(), summaries, index)
        }
        InputKind::Gpx => {
            let reader =
                boresight_inputs::gnss_track::open_gpx(&input.path, &read_options(input, config)?)?;
            summarised(reader, |r| r.summary(), summaries, index)
        }
        InputKind::Nmea => {
            let reader = boresight_inputs::gnss_track::open_nmea(
                &input.path,
                &read_options(input, config)?,
            )?;
            summarised(reader, |r| r.summary(), summaries, index)
        }
        InputKind::DataFlash => {
            let reader =
                boresight_inputs::dataflash::open(&input.path, &read_options(input, config)?)?;
            summarised(reader, |r| r.summary(), summaries, index)
        }
        InputKind::Ros2Bag => {
            let settings = |v: &VehicleId| config.vehicles.get(v).cloned().unwrap_or_default();
            let reader = boresight_inputs::ros2::open_bag(
                &input.path,
                &settings,
                &config.ros2.topics,
                input.clock_offset_ns,
            )?;
            summarised(reader, |r| r.summary(), summaries, index)
        }
        other => bail!(
            "{}: the {} reader is not in this build",
            input.path.display(),
            other.name()
        ),
    })
}
