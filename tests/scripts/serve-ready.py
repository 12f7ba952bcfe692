#!/usr/bin/env python3
"""How long `boresight serve` takes to be ready: from the process's start to its log line
"calibrator host running" (zenoh session open, every vehicle's publishers, queryables and
liveliness token declared, the iceoryx2 receiver started), for N vehicles on one host.
A recorded run, not a test (docs/PERFORMANCE.md, target: 1 s for one vehicle, 10 s for
1 000).

    tests/scripts/serve-ready.py BORESIGHT_BINARY N [RUNS] [vehicle|fleet]

INPUTS is `[serve] inputs`: each vehicle's own iceoryx2 services (`vehicle`, the default)
or the fleet services (`fleet`, the shape of a host of many vehicles).

Loopback only: the session listens on 127.0.0.1 port 0 with multicast scouting off, under
a root of its own; every process started is stopped (SIGINT, then SIGKILL after 10 s).
"""
import os
import signal
import subprocess
import sys
import tempfile
import time


def one_run(binary: str, n: int, inputs: str) -> float:
    with tempfile.TemporaryDirectory() as d:
        vehicles = ", ".join(f'"uav-{k}"' for k in range(1, n + 1))
        config = os.path.join(d, "boresight.toml")
        with open(config, "w") as f:
            f.write(
                f'[serve]\ninputs = "{inputs}"\n'
                f'root = "bs-ready-{os.getpid()}-{time.monotonic_ns()}"\n'
                f'vehicles = [{vehicles}]\nstate_dir = "{d}/state"\n'
                '[zenoh]\nmode = "peer"\nlisten = ["tcp/127.0.0.1:0"]\n'
                "multicast_scouting = false\ngossip_scouting = false\n"
            )
        env = dict(os.environ, RUST_LOG="info", NO_COLOR="1")
        start = time.monotonic()
        p = subprocess.Popen(
            [binary, "serve", "--config", config, "--insecure"],
            stderr=subprocess.PIPE,
            stdout=subprocess.DEVNULL,
            env=env,
            text=True,
        )
        try:
            deadline = start + 120
            assert p.stderr is not None
            last = ""
            for line in p.stderr:
                if "calibrator host running" in line:
                    return time.monotonic() - start
                last = line.strip()
                if time.monotonic() > deadline:
                    break
            raise SystemExit(
                f"serve with {n} vehicles ({inputs}): not running after "
                f"{time.monotonic() - start:.1f} s; its last line: {last}"
            )
        finally:
            p.send_signal(signal.SIGINT)
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def main() -> None:
    if len(sys.argv) < 3:
        raise SystemExit(__doc__)
    binary, n = sys.argv[1], int(sys.argv[2])
    runs = int(sys.argv[3]) if len(sys.argv) > 3 else 3
    inputs = sys.argv[4] if len(sys.argv) > 4 else "vehicle"
    times = [one_run(binary, n, inputs) for _ in range(runs)]
    print(f"{n} vehicles ({inputs}): ready in " + ", ".join(f"{t:.3f}" for t in times) + " s")


if __name__ == "__main__":
    main()
