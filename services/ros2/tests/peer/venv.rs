//! The interpreter that runs the independent ROS 2 side (eclipse-zenoh, rosbags, xxhash).

use std::path::{Path, PathBuf};
use std::process::Command;

/// `.venv/bin/python` under `workspace` if it imports the peer's packages; `None` lets
/// the test skip. `.ci/run` sets `BORESIGHT_REQUIRE_PEER`: there a missing peer fails
/// the test instead.
pub fn python(workspace: &Path) -> Option<PathBuf> {
    let python = workspace.join(".venv/bin/python");
    let ok = python.exists()
        && Command::new(&python)
            .args(["-c", "import zenoh, zenoh.ext, rosbags, xxhash"])
            .status()
            .is_ok_and(|s| s.success());
    assert!(
        ok || std::env::var_os("BORESIGHT_REQUIRE_PEER").is_none(),
        "BORESIGHT_REQUIRE_PEER is set but {} has no .venv with eclipse-zenoh, rosbags and xxhash",
        workspace.display()
    );
    ok.then_some(python)
}
