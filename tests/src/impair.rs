//! A TCP relay inside a network namespace that impairs what it forwards the way TCP
//! delivers a lossy, jittery path: every chunk is held for a random delay, a fraction of
//! them stalls for a retransmission timeout more, and nothing overtakes what was sent
//! before it (TCP hands bytes over in order: reordering and loss on the wire reach the
//! application as head-of-line stalls, never as reordered or missing bytes).
//!
//! This stands in for `tc qdisc … netem` on kernels built without `sch_netem` (the
//! Firecracker kernel these tests run on answers "Specified qdisc kind is unknown").
//! zenoh's links here are TCP, so what an application above it can see of netem's
//! 10 % loss and 200 ± 100 ms delay with reordering is exactly this: delays of 100 to
//! 300 ms, retransmission stalls on one chunk in ten, and the blocking behind them.

use std::io::{Read, Write};
use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream};
use std::os::fd::AsFd;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// How a path is impaired while the relay is switched on.
#[derive(Clone, Copy, Debug)]
pub struct Impairment {
    /// Mean one-way delay, s.
    pub delay_s: f64,
    /// Half-width of the uniform jitter around it, s.
    pub jitter_s: f64,
    /// Fraction of chunks lost on the wire and retransmitted.
    pub loss: f64,
    /// What a retransmission costs on top: Linux's minimum RTO (200 ms) plus the RTT.
    pub retransmit_s: f64,
}

/// What the relay did while impairing.
#[derive(Debug, Default)]
pub struct RelayStats {
    /// Chunks forwarded while impaired.
    pub impaired_chunks: AtomicU64,
    /// Of those, chunks that stalled for a retransmission.
    pub retransmitted_chunks: AtomicU64,
    /// Largest hold of a chunk, µs.
    pub max_hold_us: AtomicU64,
    /// Connections accepted.
    pub connections: AtomicU64,
}

/// A running relay; stops (and closes every connection) when dropped.
pub struct Relay {
    /// Impair while true; forward at once while false.
    pub on: Arc<AtomicBool>,
    /// Counts.
    pub stats: Arc<RelayStats>,
    stop: Arc<AtomicBool>,
}

impl Drop for Relay {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

/// A small deterministic generator (xorshift64*): the relay needs uniform draws, not
/// cryptographic ones, and the same seed replays the same impairment.
struct Draws(u64);

impl Draws {
    fn uniform(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// Starts a relay in network namespace `netns` (as `ip netns` names it) listening on
/// `listen` and forwarding every connection to `upstream`, impairing with `how` while
/// [`Relay::on`] is set. Panics if the namespace cannot be entered or the port bound.
pub fn start(netns: &str, listen: SocketAddr, upstream: SocketAddr, how: Impairment) -> Relay {
    let on = Arc::new(AtomicBool::new(false));
    let stop = Arc::new(AtomicBool::new(false));
    let stats = Arc::new(RelayStats::default());
    let (ready_tx, ready_rx) = mpsc::channel();
    let ns_path = format!("/run/netns/{netns}");
    {
        let (on, stop, stats) = (on.clone(), stop.clone(), stats.clone());
        std::thread::Builder::new()
            .name("relay".into())
            .spawn(move || {
                // setns moves only this thread (and the threads it starts) into the
                // namespace; the test's other threads stay where they are.
                let entered = std::fs::File::open(&ns_path).and_then(|f| {
                    rustix::thread::move_into_link_name_space(
                        f.as_fd(),
                        Some(rustix::thread::LinkNameSpaceType::Network),
                    )
                    .map_err(std::io::Error::from)
                });
                let listener = entered.and_then(|()| TcpListener::bind(listen));
                let listener = match listener {
                    Ok(l) => l,
                    Err(e) => {
                        ready_tx.send(Err(e.to_string())).ok();
                        return;
                    }
                };
                listener.set_nonblocking(true).ok();
                ready_tx.send(Ok(())).ok();
                let mut seed = 0x9E37_79B9_7F4A_7C15u64;
                while !stop.load(Ordering::Relaxed) {
                    match listener.accept() {
                        Ok((client, _)) => {
                            stats.connections.fetch_add(1, Ordering::Relaxed);
                            client.set_nonblocking(false).ok();
                            let Ok(server) = TcpStream::connect(upstream) else {
                                continue;
                            };
                            for (from, to) in [
                                (client.try_clone(), server.try_clone()),
                                (server.try_clone(), client.try_clone()),
                            ] {
                                let (Ok(from), Ok(to)) = (from, to) else {
                                    continue;
                                };
                                seed = seed.wrapping_add(0x9E37_79B9_7F4A_7C15);
                                pump(
                                    from,
                                    to,
                                    how,
                                    Draws(seed | 1),
                                    on.clone(),
                                    stop.clone(),
                                    stats.clone(),
                                );
                            }
                        }
                        Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                            std::thread::sleep(Duration::from_millis(20));
                        }
                        Err(_) => std::thread::sleep(Duration::from_millis(20)),
                    }
                }
            })
            .expect("relay thread starts");
    }
    match ready_rx.recv_timeout(Duration::from_secs(10)) {
        Ok(Ok(())) => {}
        Ok(Err(e)) => panic!("relay in {netns} on {listen}: {e}"),
        Err(_) => panic!("relay in {netns} did not start"),
    }
    Relay { on, stats, stop }
}

/// Forwards one direction: a reader stamps each chunk with its release time, a writer
/// sends it then. A release is never before the previous one: in-order delivery.
fn pump(
    mut from: TcpStream,
    mut to: TcpStream,
    how: Impairment,
    mut draws: Draws,
    on: Arc<AtomicBool>,
    stop: Arc<AtomicBool>,
    stats: Arc<RelayStats>,
) {
    let (tx, rx) = mpsc::channel::<(Instant, Vec<u8>)>();
    let reader_stop = stop.clone();
    std::thread::spawn(move || {
        from.set_read_timeout(Some(Duration::from_millis(100))).ok();
        let mut buf = vec![0u8; 16 * 1024];
        let mut last_release = Instant::now();
        while !reader_stop.load(Ordering::Relaxed) {
            match from.read(&mut buf) {
                Ok(0) => break,
                Ok(n) => {
                    let now = Instant::now();
                    let hold_s = if on.load(Ordering::Relaxed) {
                        let mut s = how.delay_s + how.jitter_s * (2.0 * draws.uniform() - 1.0);
                        stats.impaired_chunks.fetch_add(1, Ordering::Relaxed);
                        if draws.uniform() < how.loss {
                            s += how.retransmit_s;
                            stats.retransmitted_chunks.fetch_add(1, Ordering::Relaxed);
                        }
                        s.max(0.0)
                    } else {
                        0.0
                    };
                    let release = (now + Duration::from_secs_f64(hold_s)).max(last_release);
                    last_release = release;
                    stats.max_hold_us.fetch_max(
                        u64::try_from((release - now).as_micros()).unwrap_or(u64::MAX),
                        Ordering::Relaxed,
                    );
                    if tx.send((release, buf[..n].to_vec())).is_err() {
                        break;
                    }
                }
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) => {}
                Err(_) => break,
            }
        }
        from.shutdown(Shutdown::Read).ok();
    });
    std::thread::spawn(move || {
        while !stop.load(Ordering::Relaxed) {
            match rx.recv_timeout(Duration::from_millis(100)) {
                Ok((release, bytes)) => {
                    if let Some(wait) = release.checked_duration_since(Instant::now()) {
                        std::thread::sleep(wait);
                    }
                    if to.write_all(&bytes).is_err() {
                        break;
                    }
                }
                Err(mpsc::RecvTimeoutError::Timeout) => {}
                Err(mpsc::RecvTimeoutError::Disconnected) => break,
            }
        }
        to.shutdown(Shutdown::Write).ok();
    });
}
