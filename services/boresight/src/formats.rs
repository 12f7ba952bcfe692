//! The readers of outside formats ([`boresight_inputs`]), opened for one input with the
//! settings of its vehicle, their summaries kept for the caller's report.

use std::sync::Mutex;

use anyhow::bail;
use boresight_inputs::source::{Record, Summary};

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

/// Opens `input` of an outside format.
pub fn open<'a>(
    kind: InputKind,
    input: &'a Input,
    config: &'a Config,
    summaries: &'a Mutex<Vec<(usize, Summary)>>,
    index: usize,
) -> anyhow::Result<Box<dyn Iterator<Item = Record> + Send + 'a>> {
    let _ = (config, summaries, index);
    bail!(
        "{}: the {} reader is not in this build",
        input.path.display(),
        kind.name()
    )
}
