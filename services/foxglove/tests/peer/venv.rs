//! The interpreter that runs the independent Foxglove client (`websockets`).

use std::path::{Path, PathBuf};
use std::process::Command;

/// `.venv/bin/python` under `workspace` if it imports `websockets`; `None` lets the test
/// skip. `.ci/run` sets `BORESIGHT_REQUIRE_PEER`: there a missing client fails the test
/// instead.
pub fn python(workspace: &Path) -> Option<PathBuf> {
    let python = workspace.join(".venv/bin/python");
    let ok = python.exists()
        && Command::new(&python)
            .args(["-c", "import websockets"])
            .status()
            .is_ok_and(|s| s.success());
    assert!(
        ok || std::env::var_os("BORESIGHT_REQUIRE_PEER").is_none(),
        "BORESIGHT_REQUIRE_PEER is set but {} has no .venv with websockets",
        workspace.display()
    );
    ok.then_some(python)
}
