//! Writing a run: `log.jsonl` (log format v1) and `truth.json`.

use std::io::Write;
use std::path::Path;

use boresight_schemas::jsonl;

use crate::SimError;
use crate::sim::SimOutput;

/// The log as one string, one message per line, newline-terminated.
pub fn log_text(output: &SimOutput) -> Result<String, SimError> {
    let mut text = String::new();
    for m in &output.messages {
        text.push_str(&jsonl::to_line(m)?);
        text.push('\n');
    }
    Ok(text)
}

/// `truth.json` as a string.
pub fn truth_text(output: &SimOutput) -> Result<String, SimError> {
    let mut s = serde_json::to_string_pretty(&output.truth)?;
    s.push('\n');
    Ok(s)
}

fn write(path: &Path, text: &str) -> Result<(), SimError> {
    let io = |source| SimError::Io {
        path: path.display().to_string(),
        source,
    };
    let mut f = std::fs::File::create(path).map_err(io)?;
    f.write_all(text.as_bytes()).map_err(io)
}

/// Writes `dir/log.jsonl` and `dir/truth.json`, creating `dir`.
pub fn write_run(output: &SimOutput, dir: &Path) -> Result<(), SimError> {
    std::fs::create_dir_all(dir).map_err(|source| SimError::Io {
        path: dir.display().to_string(),
        source,
    })?;
    write(&dir.join("log.jsonl"), &log_text(output)?)?;
    write(&dir.join("truth.json"), &truth_text(output)?)
}
