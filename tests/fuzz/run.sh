#!/usr/bin/env bash
# Runs every fuzz target for RUNS executions (default 10^7, the bar of docs/RELIABILITY.md)
# and prints one Markdown table row per target: executions, seconds, corpus size, crashes.
# Needs the nightly toolchain and cargo-fuzz (`cargo install cargo-fuzz`). Not part of CI.
# SANITIZER (default address) is cargo-fuzz's --sanitizer: `none` runs 4-5x faster; the
# readers have no unsafe code, and panics, timeouts and the RSS limit are caught either way.
#   [SANITIZER=none] tests/fuzz/run.sh [RUNS] [TARGET...]
set -euo pipefail
cd "$(dirname "$0")"
runs=${1:-10000000}
sanitizer=${SANITIZER:-address}
shift || true
targets=("$@")
if [ ${#targets[@]} -eq 0 ]; then
    mapfile -t targets < <(cargo +nightly fuzz list)
fi
mkdir -p logs
echo "| target | executions | seconds | corpus | crashes |"
echo "|---|---|---|---|---|"
for t in "${targets[@]}"; do
    mkdir -p "corpus/$t"
    status=0
    cargo +nightly fuzz run --sanitizer "$sanitizer" "$t" -- -runs="$runs" -max_len=4096 -rss_limit_mb=2048 \
        -timeout=10 -print_final_stats=1 > "logs/$t.log" 2>&1 || status=$?
    done_line=$(grep -E '^Done [0-9]+ runs in [0-9]+ second' "logs/$t.log" | tail -1 || true)
    executions=$(echo "$done_line" | awk '{print $2}')
    seconds=$(echo "$done_line" | awk '{print $5}')
    corpus=$(find "corpus/$t" -type f | wc -l)
    crashes=$(find "artifacts/$t" -type f 2>/dev/null | wc -l)
    echo "| \`$t\` | ${executions:-failed (exit $status)} | ${seconds:--} | $corpus | $crashes |"
done
