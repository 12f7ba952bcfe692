#!/usr/bin/env bash
# The aarch64 build of the usual companion computers (Jetson, Raspberry Pi CM4/5), on this
# x86_64 machine: cross-compiled with Debian's gcc-aarch64-linux-gnu and Rust's aarch64
# target, run under qemu-user (binfmt_misc is not mounted here, so cargo's runner is set
# explicitly and the smoke starts each process through qemu-aarch64-static itself).
#   1. the schemas, engine and mavlink test suites, every test under qemu;
#   2. the release binary (no demo), and a replay -> serve smoke of both processes under
#      qemu: the persisted calibration equals the host's offline `calibrate` (0.02°);
#   3. the aarch64 .deb (cargo-deb --target), its architecture checked.
# Not part of .ci/run (a cross build of every dependency and emulated tests take longer
# than CI allows): run it by hand and record the result in docs/PERFORMANCE.md.
#   tests/scripts/aarch64.sh [tests|smoke|deb|all]   (default all)
set -euo pipefail
cd "$(dirname "$0")/../.."
what=${1:-all}
target=aarch64-unknown-linux-gnu
sysroot=/usr/aarch64-linux-gnu

for tool in aarch64-linux-gnu-gcc qemu-aarch64-static; do
    command -v "$tool" >/dev/null || {
        echo "aarch64: $tool missing: apt-get install gcc-aarch64-linux-gnu libc6-dev-arm64-cross qemu-user-static" >&2
        exit 2
    }
done
rustup target list --installed | grep -qx "$target" || rustup target add "$target"

export CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_LINKER=aarch64-linux-gnu-gcc
export CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_RUNNER="qemu-aarch64-static -L $sysroot"
export CC_aarch64_unknown_linux_gnu=aarch64-linux-gnu-gcc
export AR_aarch64_unknown_linux_gnu=aarch64-linux-gnu-ar
export CARGO_INCREMENTAL=0

if [ "$what" = tests ] || [ "$what" = all ]; then
    start=$SECONDS
    # qemu-user does not implement the termios2 ioctls the serialport crate configures a
    # line with (ENOSYS, "Function not implemented"): the pseudo-terminal test alone is
    # left to the native build.
    cargo test --locked --target "$target" -p boresight-schemas -p boresight-engine -p boresight-mavlink \
        -- --skip a_serial_line_carries_frames_both_ways_and_is_reopened_after_a_hangup
    echo "aarch64: schemas, engine and mavlink tests passed under qemu in $((SECONDS - start)) s"
fi

bin=target/$target/release/boresight
if [ "$what" = smoke ] || [ "$what" = deb ] || [ "$what" = all ]; then
    start=$SECONDS
    cargo build --locked --release --target "$target" -p boresight
    echo "aarch64: release build in $((SECONDS - start)) s: $(file -b "$bin" | cut -d, -f1-2)"
    file -b "$bin" | grep -q "ARM aarch64" || { echo "aarch64: $bin is not an aarch64 binary" >&2; exit 1; }
fi

if [ "$what" = smoke ] || [ "$what" = all ]; then
    [ -x target/debug/swarm-sim ] && [ -x target/debug/boresight ] ||
        { echo "aarch64: build the host's boresight and swarm-sim (target/debug) first" >&2; exit 2; }
    work=$(mktemp -d /tmp/aarch64-smoke.XXXXXX)
    serve_pid=
    trap '[ -n "$serve_pid" ] && kill "$serve_pid" 2>/dev/null; rm -rf "$work"' EXIT
    emulated() { qemu-aarch64-static -L "$sysroot" "$bin" "$@"; }
    target/debug/swarm-sim run tests/scenarios/steady-orbit.toml --seed 12 --out "$work/sim" >/dev/null 2>&1
    offline=$(target/debug/boresight calibrate "$work/sim/log.jsonl" --vehicle uav-1 --json)
    port=$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
    root="bsarm-$$-$RANDOM"
    printf '[serve]\nroot = "%s"\nstate_dir = "%s"\nvehicles = ["uav-1"]\n\n[zenoh]\nmode = "peer"\nlisten = ["tcp/127.0.0.1:%s"]\nmulticast_scouting = false\n' \
        "$root" "$work/state" "$port" >"$work/serve.toml"
    printf '[serve]\nroot = "%s"\n\n[zenoh]\nmode = "peer"\nlisten = ["tcp/127.0.0.1:0"]\nconnect = ["tcp/127.0.0.1:%s"]\nmulticast_scouting = false\n' \
        "$root" "$port" >"$work/replay.toml"
    # Started directly, not through `emulated`: a backgrounded function is a subshell, and
    # its pid would take the SIGTERM below and leave qemu running.
    qemu-aarch64-static -L "$sysroot" "$bin" serve --config "$work/serve.toml" >"$work/serve.log" 2>&1 &
    serve_pid=$!
    for _ in $(seq 600); do
        grep -q "calibrator host running" "$work/serve.log" && break
        kill -0 "$serve_pid" 2>/dev/null || { cat "$work/serve.log"; exit 1; }
        sleep 0.1
    done
    grep -q "calibrator host running" "$work/serve.log" || { cat "$work/serve.log"; echo "aarch64: serve not up in 60 s" >&2; exit 1; }
    start=$SECONDS
    emulated replay "$work/sim/log.jsonl" --vehicle uav-1 --speed 2 --wait-s 60 \
        --config "$work/replay.toml" >"$work/replay.log" 2>&1 || { cat "$work/replay.log"; exit 1; }
    sleep 7
    kill -TERM "$serve_pid"
    wait "$serve_pid" || { cat "$work/serve.log"; echo "aarch64: serve failed on SIGTERM" >&2; exit 1; }
    serve_pid=
    python3 - "$work/state/uav-1.calibration.json" "$offline" <<'EOF'
import json, math, sys
live = json.load(open(sys.argv[1]))["calibration"]
offline = json.loads(sys.argv[2])["optimal"]
worst = 0.0
for axis in ("yaw", "pitch", "roll"):
    l, o = math.degrees(live[axis + "_rad"]), offline[axis + "_deg"]
    print(f"aarch64: uav-1 {axis}: serve under qemu {l:.4}°, offline (x86_64) {o:.4}°")
    worst = max(worst, abs(l - o))
sys.exit(0 if worst <= 0.02 else 1)
EOF
    echo "aarch64: replay -> serve smoke under qemu passed (flight replayed in $((SECONDS - start)) s)"
fi

if [ "$what" = deb ] || [ "$what" = all ]; then
    command -v cargo-deb >/dev/null || cargo install --locked cargo-deb --version 3.7.0
    out=$(mktemp -d /tmp/aarch64-deb.XXXXXX)
    cargo deb -p boresight --target "$target" --no-build --output "$out"
    deb=$(ls "$out"/boresight_*_arm64.deb)
    [ "$(dpkg-deb -f "$deb" Architecture)" = arm64 ] || { echo "aarch64: $deb is not arm64" >&2; exit 1; }
    echo "aarch64: $(basename "$deb"), $(du -h "$deb" | cut -f1), installed size $(( $(dpkg-deb -f "$deb" Installed-Size) / 1024 )) MiB"
fi
