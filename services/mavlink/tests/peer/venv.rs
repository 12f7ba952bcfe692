//! The interpreter that runs the pymavlink peer, for every test that drives it: this
//! crate's tlog test and the e2e crate's multi-process tests include this file with
//! `#[path]` (the two crates share no test-helper crate).

use std::path::{Path, PathBuf};
use std::process::Command;

/// `.venv/bin/python` under `workspace` if it imports pymavlink; `None` lets the test
/// skip. `.ci/run` sets `BORESIGHT_REQUIRE_PEER`: there a missing peer fails the test
/// instead.
pub fn python(workspace: &Path) -> Option<PathBuf> {
    let python = workspace.join(".venv/bin/python");
    let ok = python.exists()
        && Command::new(&python)
            .args(["-c", "import pymavlink"])
            .status()
            .is_ok_and(|s| s.success());
    assert!(
        ok || std::env::var_os("BORESIGHT_REQUIRE_PEER").is_none(),
        "BORESIGHT_REQUIRE_PEER is set but {} has no .venv with pymavlink",
        workspace.display()
    );
    ok.then_some(python)
}
