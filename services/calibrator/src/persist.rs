//! Crash-safe persistence of the calibrator's state: write a temporary file, flush it to
//! disk, rename it over the old one, flush the directory. A reader sees the old state or
//! the new one, never half of either.

use std::collections::{BTreeMap, BTreeSet};
use std::fs::{self, File};
use std::io::Write;
use std::path::{Path, PathBuf};

use std::time::{Duration, Instant};

use anyhow::Context;
use boresight_engine::online::{PERSISTED_VERSION, PersistedState};
use boresight_schemas::{StateWriteError, StateWriteErrorKind, VehicleId};

/// A failing state file is warned about at its first failure (and whenever the reason
/// changes), then at most this often, with the number of failures since: a read-only or
/// full disk fails every persist period, and a warning at each would bury the log.
pub const WARN_EVERY: Duration = Duration::from_secs(30);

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
    health: BTreeMap<PathBuf, FileHealth>,
}

/// How writing one state file has gone.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct FileHealth {
    /// Writes of this file that failed since start.
    pub failures: u64,
    /// The latest failure, while the file still fails (`None` after a write that worked).
    pub error: Option<StateWriteError>,
}

/// What the writer thread remembers of a failing file, to rate-limit its warnings.
struct Failing {
    text: String,
    warned_at: Instant,
    since_warned: u64,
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

    /// How writing the state file `path` has gone so far.
    pub fn health(&self, path: &Path) -> FileHealth {
        self.shared
            .queue
            .lock()
            .ok()
            .and_then(|q| q.health.get(path).cloned())
            .unwrap_or_default()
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
    let mut failing: BTreeMap<PathBuf, Failing> = BTreeMap::new();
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
        let outcome = write_round(&round, &mut failing);
        if let Ok(mut q) = shared.queue.lock() {
            for (path, result) in outcome {
                let health = q.health.entry(path).or_default();
                match result {
                    Ok(()) => health.error = None,
                    Err(error) => {
                        health.failures += 1;
                        health.error = Some(error);
                        q.failures += 1;
                    }
                }
            }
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
/// too). A crash at any point leaves every state file whole, old or new; a failed step
/// leaves the old file in place. Returns how each file went.
fn write_round(
    round: &BTreeMap<PathBuf, PersistedState>,
    failing: &mut BTreeMap<PathBuf, Failing>,
) -> Vec<(PathBuf, Result<(), StateWriteError>)> {
    let mut outcome = Vec::with_capacity(round.len());
    let mut fail = |path: &Path, e: anyhow::Error| {
        let error = describe(path, &e);
        warn_limited(failing, path, &error, Instant::now());
        outcome.push((path.to_path_buf(), Err(error)));
    };
    let mut written = Vec::with_capacity(round.len());
    let mut dirs = BTreeSet::new();
    for (path, state) in round {
        match write_unsynced(path, state) {
            Ok(tmp) => {
                dirs.insert(path.parent().unwrap_or(Path::new(".")).to_path_buf());
                written.push((tmp, path.clone()));
            }
            Err(e) => {
                // A partial temporary (disk full mid-write) is not left behind to fill
                // the disk further; the state file itself was never touched.
                let _ = fs::remove_file(path.with_extension("json.tmp"));
                fail(path, e);
            }
        }
    }
    if let Err(e) = flush_written(&written, &dirs) {
        for (tmp, path) in &written {
            let _ = fs::remove_file(tmp);
            fail(
                path,
                anyhow::Error::new(std::io::Error::new(e.kind(), e.to_string()))
                    .context("cannot flush the state files"),
            );
        }
        return outcome;
    }
    let mut renamed = Vec::new();
    for (tmp, path) in &written {
        match fs::rename(tmp, path) {
            Ok(()) => renamed.push(path),
            Err(e) => fail(
                path,
                anyhow::Error::new(e).context(format!("cannot rename onto {}", path.display())),
            ),
        }
    }
    for dir in dirs {
        if let Err(e) = File::open(&dir).and_then(|d| d.sync_all()) {
            tracing::warn!(dir = %dir.display(), "cannot flush the state directory: {e}");
        }
    }
    for path in renamed {
        if let Some(f) = failing.remove(path) {
            tracing::info!(path = %path.display(), failures_since_warned = f.since_warned, "persisting works again");
        }
        outcome.push((path.clone(), Ok(())));
    }
    outcome
}

/// A failure as the status reports it: the state file, the kind of the underlying I/O
/// error (the first in the chain), the whole chain as text.
fn describe(path: &Path, e: &anyhow::Error) -> StateWriteError {
    let kind = e
        .chain()
        .find_map(|c| c.downcast_ref::<std::io::Error>())
        .map_or(StateWriteErrorKind::Other, StateWriteErrorKind::of);
    StateWriteError {
        path: path.display().to_string(),
        kind,
        message: format!("{e:#}"),
    }
}

/// Warns about a failed write of `path`: at its first failure, when the reason changes,
/// and otherwise at most every [`WARN_EVERY`], with the failures since the last warning.
fn warn_limited(
    failing: &mut BTreeMap<PathBuf, Failing>,
    path: &Path,
    error: &StateWriteError,
    now: Instant,
) {
    let warn = |since: u64| {
        tracing::warn!(path = %path.display(), kind = error.kind.key(), failures_since_last_warning = since,
            "cannot persist the calibration (it goes on; a restart would lose what this file misses): {}", error.message);
    };
    match failing.get_mut(path) {
        Some(f) if f.text == error.message && now.duration_since(f.warned_at) < WARN_EVERY => {
            f.since_warned += 1;
        }
        Some(f) => {
            f.since_warned += 1;
            warn(f.since_warned);
            f.text.clone_from(&error.message);
            f.warned_at = now;
            f.since_warned = 0;
        }
        None => {
            warn(1);
            failing.insert(
                path.to_path_buf(),
                Failing {
                    text: error.message.clone(),
                    warned_at: now,
                    since_warned: 0,
                },
            );
        }
    }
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
            new.rejected
                .insert(boresight_schemas::fate::FrameReject::Outlier, k);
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

    #[test]
    fn failed_writes_are_counted_with_their_path_until_a_write_works() {
        let dir = std::env::temp_dir().join(format!("bs-persist-fail-{}", std::process::id()));
        fs::create_dir_all(&dir).unwrap();
        // A state directory that is a regular file: every write fails, as root too.
        let blocked = dir.join("blocked");
        fs::write(&blocked, b"not a directory").unwrap();
        let v = VehicleId::new("uav-1").unwrap();
        let path = state_path(&blocked, &v);
        let state = OnlineCalibrator::new(v.clone(), OnlineConfig::default(), Prior::default())
            .snapshot(None);
        let persister = Persister::start().unwrap();
        let wait_for = |wanted: u64| {
            let start = Instant::now();
            while persister.health(&path).failures < wanted {
                assert!(
                    start.elapsed() < Duration::from_secs(10),
                    "no failure counted"
                );
                std::thread::sleep(Duration::from_millis(5));
            }
        };
        for k in 1..=3 {
            persister.save(path.clone(), state.clone());
            wait_for(k);
        }
        let health = persister.health(&path);
        assert_eq!(health.failures, 3);
        let error = health.error.expect("the last failure is kept");
        assert_eq!(error.path, path.display().to_string());
        assert!(error.message.contains("blocked"), "{}", error.message);
        assert_eq!(persister.failures(), 3);
        // The directory comes back: the next write works and clears the error, the
        // count stays.
        fs::remove_file(&blocked).unwrap();
        persister.save(path.clone(), state.clone());
        let start = Instant::now();
        while persister.health(&path).error.is_some() {
            assert!(start.elapsed() < Duration::from_secs(10), "never recovered");
            std::thread::sleep(Duration::from_millis(5));
        }
        assert_eq!(persister.health(&path).failures, 3);
        assert_eq!(persister.finish(), 3);
        assert_eq!(load(&path, &v).unwrap(), Some(state));
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn warnings_of_a_failing_file_are_rate_limited() {
        let path = Path::new("/state/uav-1.calibration.json");
        let error = StateWriteError {
            path: path.display().to_string(),
            kind: StateWriteErrorKind::ReadOnly,
            message: "cannot write: Read-only file system (os error 30)".into(),
        };
        let mut failing = BTreeMap::new();
        let t0 = Instant::now();
        warn_limited(&mut failing, path, &error, t0);
        // Every persist period (0.5 s) for 29 s: no second warning, all counted.
        for k in 1..=58 {
            warn_limited(
                &mut failing,
                path,
                &error,
                t0 + Duration::from_millis(500 * k),
            );
        }
        assert_eq!(failing[path].since_warned, 58);
        assert_eq!(failing[path].warned_at, t0);
        // Past WARN_EVERY: warned again (with the count), counting restarts.
        warn_limited(&mut failing, path, &error, t0 + WARN_EVERY);
        assert_eq!(failing[path].since_warned, 0);
        assert_eq!(failing[path].warned_at, t0 + WARN_EVERY);
        // A new reason is warned about at once.
        let full = StateWriteError {
            kind: StateWriteErrorKind::NoSpace,
            message: "No space left on device (os error 28)".into(),
            ..error
        };
        let t1 = t0 + WARN_EVERY + Duration::from_secs(1);
        warn_limited(&mut failing, path, &full, t1);
        assert_eq!(failing[path].warned_at, t1);
        assert_eq!(failing[path].text, full.message);
    }

    #[test]
    fn io_error_kinds_map_to_what_a_user_can_act_on() {
        use std::io::{Error, ErrorKind};
        let e = anyhow::Error::new(Error::from(ErrorKind::StorageFull)).context("cannot write x");
        assert_eq!(
            describe(Path::new("x"), &e).kind,
            StateWriteErrorKind::NoSpace
        );
        let e = anyhow::Error::new(Error::from_raw_os_error(30)).context("cannot write x");
        assert_eq!(
            describe(Path::new("x"), &e).kind,
            StateWriteErrorKind::ReadOnly
        );
        let e = anyhow::anyhow!("no io error at all");
        assert_eq!(
            describe(Path::new("x"), &e).kind,
            StateWriteErrorKind::Other
        );
    }
}
