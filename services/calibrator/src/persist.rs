//! Crash-safe persistence of the calibrator's state: write a temporary file, flush it to
//! disk, rename it over the old one, flush the directory. A reader sees the old state or
//! the new one, never half of either.

use std::collections::{BTreeMap, BTreeSet};
use std::fs::{self, File};
use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::Context;
use boresight_engine::online::{PERSISTED_VERSION, PersistedState};
use boresight_schemas::VehicleId;

/// The state file of `vehicle` in `dir`.
pub fn state_path(dir: &Path, vehicle: &VehicleId) -> PathBuf {
    dir.join(format!("{vehicle}.calibration.json"))
}

/// Writes `state` atomically.
pub fn save(path: &Path, state: &PersistedState) -> anyhow::Result<()> {
    let dir = path.parent().unwrap_or(Path::new("."));
    fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let tmp = path.with_extension("json.tmp");
    let bytes = serde_json::to_vec(state)?;
    let mut file = File::create(&tmp).with_context(|| format!("cannot write {}", tmp.display()))?;
    file.write_all(&bytes)?;
    file.sync_all()?;
    drop(file);
    fs::rename(&tmp, path).with_context(|| format!("cannot rename onto {}", path.display()))?;
    // The rename itself must reach the disk too.
    File::open(dir)?.sync_all()?;
    Ok(())
}

/// Writes `state` to the temporary file beside `path`, not yet flushed: a host flushes
/// a round of them with one `syncfs` (see [`write_round`]).
fn write_unsynced(path: &Path, state: &PersistedState) -> anyhow::Result<PathBuf> {
    let dir = path.parent().unwrap_or(Path::new("."));
    fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let tmp = path.with_extension("json.tmp");
    let bytes = serde_json::to_vec(state)?;
    let mut file = File::create(&tmp).with_context(|| format!("cannot write {}", tmp.display()))?;
    file.write_all(&bytes)
        .with_context(|| format!("cannot write {}", tmp.display()))?;
    Ok(tmp)
}

/// Flushes the written temporary files: the file systems of their directories at once
/// (`syncfs`: one disk flush for a round of hundreds, where a flush per file was a
/// tenth of a large host's CPU), or, where that fails, file by file.
fn flush_written(written: &[(PathBuf, PathBuf)], dirs: &BTreeSet<PathBuf>) -> std::io::Result<()> {
    let whole = dirs
        .iter()
        .try_for_each(|dir| File::open(dir).and_then(|d| Ok(rustix::fs::syncfs(&d)?)));
    if whole.is_ok() {
        return Ok(());
    }
    for (tmp, _) in written {
        File::open(tmp)?.sync_all()?;
    }
    Ok(())
}

/// Persists many vehicles' states off the event loop: the loop hands over the newest
/// state of each vehicle, a thread writes them in rounds (each file written, flushed
/// and renamed; each directory flushed once a round). A state handed over while the
/// previous one of the same vehicle waits replaces it: when the disk is slower than the
/// solves, the newest state wins and the loop never waits for the disk.
pub struct Persister {
    shared: std::sync::Arc<Shared>,
    thread: Option<std::thread::JoinHandle<()>>,
}

#[derive(Default)]
struct Shared {
    queue: std::sync::Mutex<Queue>,
    wake: std::sync::Condvar,
}

#[derive(Default)]
struct Queue {
    pending: std::collections::BTreeMap<PathBuf, PersistedState>,
    closing: bool,
    failures: u64,
}

impl Persister {
    /// Starts the writer thread.
    pub fn start() -> anyhow::Result<Self> {
        let shared = std::sync::Arc::new(Shared::default());
        let thread = {
            let shared = shared.clone();
            std::thread::Builder::new()
                .name("persist".into())
                .spawn(move || write_rounds(&shared))
                .context("cannot start the persistence thread")?
        };
        Ok(Self {
            shared,
            thread: Some(thread),
        })
    }

    /// Queues the newest state of the vehicle whose file is `path`.
    pub fn save(&self, path: PathBuf, state: PersistedState) {
        if let Ok(mut q) = self.shared.queue.lock() {
            q.pending.insert(path, state);
            self.shared.wake.notify_one();
        }
    }

    /// Writes that failed so far.
    pub fn failures(&self) -> u64 {
        self.shared.queue.lock().map_or(0, |q| q.failures)
    }

    /// Writes everything queued, then stops the thread.
    pub fn finish(mut self) -> u64 {
        self.close()
    }

    fn close(&mut self) -> u64 {
        if let Ok(mut q) = self.shared.queue.lock() {
            q.closing = true;
            self.shared.wake.notify_one();
        }
        if let Some(t) = self.thread.take()
            && t.join().is_err()
        {
            tracing::warn!("the persistence thread panicked");
        }
        self.failures()
    }
}

impl Drop for Persister {
    fn drop(&mut self) {
        self.close();
    }
}

fn write_rounds(shared: &Shared) {
    let mut last_error: std::collections::BTreeMap<PathBuf, String> = Default::default();
    loop {
        let (round, closing) = {
            let Ok(mut q) = shared.queue.lock() else {
                return;
            };
            while q.pending.is_empty() && !q.closing {
                q = match shared.wake.wait(q) {
                    Ok(q) => q,
                    Err(_) => return,
                };
            }
            (std::mem::take(&mut q.pending), q.closing)
        };
        let failed = write_round(&round, &mut last_error);
        if failed > 0
            && let Ok(mut q) = shared.queue.lock()
        {
            q.failures += failed;
        }
        if closing {
            let Ok(q) = shared.queue.lock() else { return };
            if q.pending.is_empty() {
                return;
            }
        }
    }
}

/// Writes one round: every file to its temporary, all flushed together, then each
/// renamed into place and each directory flushed (the renames must reach the disk
/// too). A crash at any point leaves every state file whole, old or new. Returns the
/// number of states not persisted.
fn write_round(
    round: &BTreeMap<PathBuf, PersistedState>,
    last_error: &mut BTreeMap<PathBuf, String>,
) -> u64 {
    let mut failed = 0;
    let mut report = |path: &Path, e: anyhow::Error, failed: &mut u64| {
        *failed += 1;
        // Say it once per path and reason, not at every round.
        let text = format!("{e:#}");
        if last_error.get(path) != Some(&text) {
            tracing::warn!(path = %path.display(), "cannot persist the calibration: {text}");
            last_error.insert(path.to_path_buf(), text);
        }
    };
    let mut written = Vec::with_capacity(round.len());
    let mut dirs = BTreeSet::new();
    for (path, state) in round {
        match write_unsynced(path, state) {
            Ok(tmp) => {
                dirs.insert(path.parent().unwrap_or(Path::new(".")).to_path_buf());
                written.push((tmp, path.clone()));
            }
            Err(e) => report(path, e, &mut failed),
        }
    }
    if let Err(e) = flush_written(&written, &dirs) {
        for (_, path) in &written {
            report(
                path,
                anyhow::anyhow!("cannot flush the state files: {e}"),
                &mut failed,
            );
        }
        return failed;
    }
    let mut recovered = Vec::new();
    for (tmp, path) in &written {
        match fs::rename(tmp, path) {
            Ok(()) => recovered.push(path),
            Err(e) => report(
                path,
                anyhow::Error::new(e).context(format!("cannot rename onto {}", path.display())),
                &mut failed,
            ),
        }
    }
    for dir in dirs {
        if let Err(e) = File::open(&dir).and_then(|d| d.sync_all()) {
            tracing::warn!(dir = %dir.display(), "cannot flush the state directory: {e}");
        }
    }
    for path in recovered {
        if last_error.remove(path).is_some() {
            tracing::info!(path = %path.display(), "persisting works again");
        }
    }
    failed
}

/// Reads a state written by [`save`]; `Ok(None)` when there is none.
pub fn load(path: &Path, vehicle: &VehicleId) -> anyhow::Result<Option<PersistedState>> {
    let bytes = match fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(e).with_context(|| format!("cannot read {}", path.display())),
    };
    let state: PersistedState = serde_json::from_slice(&bytes)
        .with_context(|| format!("{} is not a calibrator state", path.display()))?;
    anyhow::ensure!(
        state.version == PERSISTED_VERSION,
        "{} has state version {} (this build reads {PERSISTED_VERSION})",
        path.display(),
        state.version
    );
    anyhow::ensure!(
        &state.vehicle == vehicle,
        "{} belongs to {}, not {vehicle}",
        path.display(),
        state.vehicle
    );
    Ok(Some(state))
}

#[cfg(test)]
mod tests {
    use super::*;
    use boresight_engine::online::{OnlineCalibrator, OnlineConfig};
    use boresight_engine::wahba::Prior;

    #[test]
    fn round_trips_and_refuses_other_vehicles() {
        let dir = std::env::temp_dir().join(format!("bs-persist-{}", std::process::id()));
        let v = VehicleId::new("uav-1").unwrap();
        let path = state_path(&dir, &v);
        assert!(load(&path, &v).unwrap().is_none());
        let state = OnlineCalibrator::new(v.clone(), OnlineConfig::default(), Prior::default())
            .snapshot(None);
        save(&path, &state).unwrap();
        assert_eq!(load(&path, &v).unwrap(), Some(state));
        assert!(!path.with_extension("json.tmp").exists());
        let other = VehicleId::new("uav-2").unwrap();
        assert!(
            load(&path, &other)
                .unwrap_err()
                .to_string()
                .contains("belongs to uav-1")
        );
        fs::write(&path, b"{ half a file").unwrap();
        assert!(load(&path, &v).is_err());
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_persister_writes_the_newest_state_of_each_vehicle() {
        let dir = std::env::temp_dir().join(format!("bs-persister-{}", std::process::id()));
        let persister = Persister::start().unwrap();
        let mut wanted = Vec::new();
        for k in 0..20 {
            let v = VehicleId::new(format!("uav-{k}")).unwrap();
            let old = OnlineCalibrator::new(v.clone(), OnlineConfig::default(), Prior::default())
                .snapshot(None);
            let mut new = old.clone();
            new.rejected.insert("outlier".into(), k);
            persister.save(state_path(&dir, &v), old);
            persister.save(state_path(&dir, &v), new.clone());
            wanted.push((v, new));
        }
        assert_eq!(persister.finish(), 0);
        for (v, state) in wanted {
            assert_eq!(load(&state_path(&dir, &v), &v).unwrap(), Some(state));
        }
        fs::remove_dir_all(&dir).unwrap();
    }
}
