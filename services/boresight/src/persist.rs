//! Crash-safe persistence of the calibrator's state: write a temporary file, flush it to
//! disk, rename it over the old one, flush the directory. A reader sees the old state or
//! the new one, never half of either.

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
}
