//! Support for the end-to-end tests: the workspace's binaries, built once, run as real
//! processes with a timeout.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

/// The workspace root.
pub fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Path of a workspace binary, built on first use (cargo does not build other packages'
/// binaries for a test, so the tests ask for them).
pub fn bin(name: &str) -> PathBuf {
    static BUILT: OnceLock<()> = OnceLock::new();
    BUILT.get_or_init(|| {
        let status = Command::new(env!("CARGO"))
            .args([
                "build",
                "--quiet",
                "--bins",
                "-p",
                "boresight",
                "-p",
                "swarm-sim",
            ])
            .current_dir(workspace())
            .status()
            .expect("cargo runs");
        assert!(status.success(), "building the workspace binaries failed");
    });
    let exe = std::env::current_exe().expect("test executable path");
    // target/<profile>/deps/<test> → target/<profile>/<name>
    let dir = exe.parent().and_then(Path::parent).expect("target dir");
    dir.join(name)
}

/// Runs a command to completion, killing it after `timeout`.
pub fn run(mut command: Command, timeout: Duration) -> Output {
    let mut child = command
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("process starts");
    let start = Instant::now();
    loop {
        if child.try_wait().expect("wait").is_some() {
            return child.wait_with_output().expect("output");
        }
        if start.elapsed() > timeout {
            let _ = child.kill();
            let out = child.wait_with_output().expect("output");
            panic!(
                "timed out after {timeout:?}: {command:?}\nstderr: {}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Runs `swarm-sim run SCENARIO --seed SEED --out DIR` and returns DIR's log path.
pub fn simulate(scenario: &Path, seed: u64, out: &Path) -> PathBuf {
    let mut c = Command::new(bin("swarm-sim"));
    c.arg("run")
        .arg(scenario)
        .args(["--seed", &seed.to_string()])
        .arg("--out")
        .arg(out);
    let o = run(c, Duration::from_secs(120));
    assert!(
        o.status.success(),
        "swarm-sim failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    out.join("log.jsonl")
}

/// Runs `boresight ARGS...`.
pub fn boresight(args: &[&std::ffi::OsStr]) -> Output {
    let mut c = Command::new(bin("boresight"));
    c.args(args);
    run(c, Duration::from_secs(120))
}
