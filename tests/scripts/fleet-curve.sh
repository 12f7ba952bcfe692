#!/usr/bin/env bash
# The fleet-scale curve of docs/PERFORMANCE.md: `boresight demo --uavs N` (simulator,
# iceoryx2 fleet services, zenoh, one calibrator host, all in one process) for several N,
# each flown in real time; prints one Markdown row per N from the demo's own figures
# (process CPU and peak RSS from the kernel's accounting) and its summary.
#   tests/scripts/fleet-curve.sh [DURATION_S] [N ...]    (default: 120 s; 10 100 300 1000 3000)
set -euo pipefail
cd "$(dirname "$0")/../.."
duration="${1:-120}"
shift || true
sizes=("${@:-10 100 300 1000 3000}")
cargo build --release --quiet -p boresight --features demo
bin=target/release/boresight
out="$(mktemp -d)"
echo "| UAVs | flight | wall (flight) | wall (process) | CPU per vehicle-second | RSS per vehicle | converged | error median / worst |"
echo "|---|---|---|---|---|---|---|---|"
for n in ${sizes[*]}; do
    start=$(date +%s.%N)
    "$bin" demo --uavs "$n" --duration-s "$duration" --json >"$out/$n.json" 2>"$out/$n.err" || true
    end=$(date +%s.%N)
    run=$(grep '^run:' "$out/$n.err" || echo "run: failed")
    python3 - "$n" "$out/$n.json" "$run" "$start" "$end" <<'PY'
import json, re, sys
n, path, run, start, end = sys.argv[1], sys.argv[2], sys.argv[3], float(sys.argv[4]), float(sys.argv[5])
m = re.search(r"([\d.]+) s of flight in ([\d.]+) s .*= ([\d.]+) ms per vehicle-second, peak RSS (\d+) MB \(([\d.]+) MB per vehicle\)", run)
try:
    rows = json.load(open(path))
except Exception:
    rows = []
errs = sorted(r["error_deg"] if r["error_deg"] is not None else float("inf") for r in rows)
conv = sum(1 for r in rows if r["converged"])
if m and errs:
    print(f"| {n} | {float(m[1]):.0f} s | {float(m[2]):.1f} s | {end-start:.0f} s | {m[3]} ms | {m[5]} MB | {conv}/{len(rows)} | {errs[len(errs)//2]:.3f}° / {errs[-1]:.3f}° |")
else:
    print(f"| {n} | failed: {run} |")
PY
done
rm -rf "$out"
