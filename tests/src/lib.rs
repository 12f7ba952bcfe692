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

/// A child process killed (SIGKILL) when dropped, with its stderr captured to a file.
pub struct Child {
    /// The process.
    pub process: std::process::Child,
    /// Where its stderr goes.
    pub log: PathBuf,
}

impl Child {
    /// Spawns `command` with stderr to `log`.
    pub fn spawn(mut command: Command, log: PathBuf) -> Self {
        let file = std::fs::File::create(&log).expect("log file");
        let process = command
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(file)
            .spawn()
            .expect("process starts");
        Self { process, log }
    }

    /// Its stderr so far.
    pub fn log_text(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    /// SIGKILL, no cleanup: what a crash or a power cut does.
    pub fn kill_hard(&mut self) {
        let _ = self.process.kill();
        let _ = self.process.wait();
    }

    /// SIGTERM, then wait (bounded) for a clean exit; true if it exited 0.
    pub fn terminate(&mut self, timeout: Duration) -> bool {
        let pid = self.process.id().to_string();
        let _ = Command::new("kill").args(["-TERM", &pid]).status();
        let start = Instant::now();
        while start.elapsed() < timeout {
            if let Ok(Some(status)) = self.process.try_wait() {
                return status.success();
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        self.kill_hard();
        false
    }
}

impl Drop for Child {
    fn drop(&mut self) {
        self.kill_hard();
    }
}

/// A namespace no other test (or run) shares: zenoh keys and iceoryx2 services.
pub fn unique_root(tag: &str) -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.subsec_nanos());
    format!("bstest-{tag}-{}-{nanos}", std::process::id())
}

/// A boresight config file: namespace `root`, state in `state_dir`, zenoh on loopback
/// only (multicast off), connecting to `seed`.
pub fn write_config(path: &Path, root: &str, state_dir: &Path, seed: &[String]) {
    let seed: Vec<String> = seed.iter().map(|s| format!("{s:?}")).collect();
    let text = format!(
        "[serve]\nroot = {root:?}\nstate_dir = {:?}\n\n[zenoh]\nmode = \"peer\"\nlisten = [\"tcp/127.0.0.1:0\"]\nconnect = [{}]\nmulticast_scouting = false\ngossip_scouting = true\n",
        state_dir.display().to_string(),
        seed.join(", ")
    );
    std::fs::write(path, text).expect("config written");
}

/// Polls `check` every 100 ms until it returns Some, or panics after `timeout`.
pub fn wait_for<T>(what: &str, timeout: Duration, mut check: impl FnMut() -> Option<T>) -> T {
    let start = Instant::now();
    loop {
        if let Some(v) = check() {
            return v;
        }
        assert!(
            start.elapsed() < timeout,
            "timed out after {timeout:?} waiting for {what}"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// The test's own zenoh session on 127.0.0.1 (multicast off) and the locators it listens
/// on: the seed every process of the test connects to.
pub fn seed_session() -> (zenoh::Session, Vec<String>) {
    use zenoh::Wait;
    let settings = boresight_transport::zconfig::ZenohSettings::loopback(vec![]);
    let session = zenoh::open(settings.to_zenoh().expect("loopback config"))
        .wait()
        .expect("zenoh session");
    let seed: Vec<String> = session
        .info()
        .locators()
        .wait()
        .iter()
        .map(ToString::to_string)
        .collect();
    assert!(
        !seed.is_empty() && seed.iter().all(|l| l.contains("127.0.0.1")),
        "{seed:?}"
    );
    (session, seed)
}
