#!/usr/bin/env bash
# Soak run (outside CI): a generated swarm flies one simulated hour at
# high speed through `boresight demo` (the simulator, a calibrator per UAV on the fleet
# services, zenoh, and the web view, which a poller asks every 2 s), while this script
# samples the process every 10 s: RSS, open file descriptors, threads, CPU. At the end it
# compares the second tenth of the samples (after start-up and warm-up) with the last
# tenth: a leak shows as growth.
#
#   tests/scripts/soak.sh [UAVS] [SIMULATED_S] [SPEED] [OUT_DIR]
#
# Defaults: 48 UAVs, 3600 s, 10× (about 6 min). Needs release binaries
# (`cargo build --release -p boresight`); BORESIGHT_BIN overrides the binary.
set -euo pipefail
uavs=${1:-48}
sim_s=${2:-3600}
speed=${3:-10}
out=${4:-$(mktemp -d /tmp/boresight-soak.XXXXXX)}
here=$(cd "$(dirname "$0")/../.." && pwd)
bin=${BORESIGHT_BIN:-$here/target/release/boresight}
mkdir -p "$out"
[ -x "$bin" ] || { echo "no binary at $bin: cargo build --release -p boresight" >&2; exit 2; }

"$bin" demo --uavs "$uavs" --duration-s "$sim_s" --speed "$speed" --view 127.0.0.1:0 --json \
  >"$out/summary.json" 2>"$out/demo.log" &
pid=$!
poller=""
cleanup() {
  [ -n "$poller" ] && kill "$poller" 2>/dev/null || true
  kill "$pid" 2>/dev/null || true
}
trap cleanup EXIT

# The view's address, from the demo's log (bounded wait).
url=""
for _ in $(seq 1 300); do
  url=$(grep -o 'view: http://[0-9.:]*/' "$out/demo.log" 2>/dev/null | head -1 | cut -d' ' -f2 || true)
  [ -n "$url" ] && break
  kill -0 "$pid" 2>/dev/null || { echo "the demo exited early:" >&2; tail -20 "$out/demo.log" >&2; exit 1; }
  sleep 0.2
done
[ -n "$url" ] || { echo "no view address in the demo's log" >&2; exit 1; }
( while kill -0 "$pid" 2>/dev/null; do
    curl -s -m 5 -o /dev/null -w '%{http_code}\n' "${url}api/fleet" >>"$out/poll.txt" || echo fail >>"$out/poll.txt"
    sleep 2
  done ) &
poller=$!

ticks=$(getconf CLK_TCK)
echo "t_s,rss_kb,fds,threads,cpu_s,anon_kb,shmem_kb,shm_mapped_kb" >"$out/samples.csv"
# Shared memory mapped (iceoryx2's segments, under /dev/shm): RSS in shared memory can
# grow only up to this, as the segments' pages are first written.
shm_mapped_kb() {
  python3 -c 'import sys
t = 0
for line in open(f"/proc/{sys.argv[1]}/maps"):
    f = line.split()
    if len(f) >= 6 and f[5].startswith("/dev/shm/"):
        a, b = f[0].split("-")
        t += int(b, 16) - int(a, 16)
print(t // 1024)' "$1" 2>/dev/null || echo ""
}
t0=$(date +%s)
while kill -0 "$pid" 2>/dev/null; do
  if [ -r "/proc/$pid/status" ]; then
    rss=$(awk '/^VmRSS/ {print $2}' "/proc/$pid/status" 2>/dev/null || echo "")
    thr=$(awk '/^Threads/ {print $2}' "/proc/$pid/status" 2>/dev/null || echo "")
    fds=$(ls "/proc/$pid/fd" 2>/dev/null | wc -l)
    cpu=$(awk -v t="$ticks" '{sub(/.*\) /, ""); split($0, f, " "); printf "%.2f", (f[12] + f[13]) / t}' "/proc/$pid/stat" 2>/dev/null || echo "")
    anon=$(awk '/^RssAnon/ {print $2}' "/proc/$pid/status" 2>/dev/null || echo "")
    shmem=$(awk '/^RssShmem/ {print $2}' "/proc/$pid/status" 2>/dev/null || echo "")
    mapped=$(shm_mapped_kb "$pid")
    [ -n "$rss" ] && echo "$(( $(date +%s) - t0 )),$rss,$fds,$thr,$cpu,$anon,$shmem,$mapped" >>"$out/samples.csv"
  fi
  sleep 10
done
wait "$pid" && rc=0 || rc=$?
kill "$poller" 2>/dev/null || true
poller=""

python3 - "$out" "$rc" "$(python3 -c "print($sim_s / $speed)")" <<'EOF'
import csv, json, statistics, sys
out, rc, flight_s = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
# While it flies (the shutdown's last sample, its ports closed, says nothing of a leak).
rows = [r for r in csv.DictReader(open(f"{out}/samples.csv")) if float(r["t_s"]) <= flight_s - 5]
n = max(1, len(rows) // 10)
def med(part, key):
    return statistics.median(float(r[key]) for r in part)
first, last = rows[n:2 * n] or rows[:n], rows[-n:]
print(f"samples: {len(rows)} over {rows[-1]['t_s']} s; demo exit {rc}")
for key, unit in (("rss_kb", "kB"), ("anon_kb", "kB"), ("shmem_kb", "kB"), ("shm_mapped_kb", "kB"), ("fds", ""), ("threads", "")):
    a, b = med(first, key), med(last, key)
    mx = max(float(r[key]) for r in rows)
    print(f"{key}: 10-20 % of the run {a:.0f}{unit}, last 10 % {b:.0f}{unit}, max {mx:.0f}{unit}, growth {100 * (b - a) / max(a, 1):+.1f} %")
# A leak grows to the end; warm-up (per-vehicle histories and the view's rings filling,
# code and shared-memory pages first touched) is over by half-way.
half = rows[len(rows) // 2:len(rows) // 2 + n]
for key in ("rss_kb", "anon_kb"):
    a, b = med(half, key), med(last, key)
    print(f"{key}, second half of the run: {a:.0f} kB -> {b:.0f} kB, growth {100 * (b - a) / max(a, 1):+.1f} %")
step = max(1, len(rows) // 10)
for key in ("rss_kb", "anon_kb", "shmem_kb"):
    print(f"{key} over time (s: MB): " + ", ".join(f"{r['t_s']}: {float(r[key]) / 1e3:.0f}" for r in rows[::step]))
polls = [l.strip() for l in open(f"{out}/poll.txt")]
print(f"view polls: {len(polls)}, HTTP 200: {polls.count('200')}")
try:
    s = json.load(open(f"{out}/summary.json"))
    conv = sum(1 for v in s if v.get("converged"))
    worst = max(v["error_deg"] for v in s)
    print(f"calibrators: {len(s)}, converged {conv}, worst error {worst:.3f} deg")
except Exception as e:  # the summary is only written at a clean end
    print(f"no summary: {e}")
print(f"files: {out}")
EOF
exit "$rc"
