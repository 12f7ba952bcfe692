#!/usr/bin/env python3
"""Where a `.ci/run` log's time went: its stages (the `ci: ... took N s` lines) and each
test binary's wall time (cargo's `Running ...` and `finished in N s` lines), longest first.

    .ci/run 2>&1 | tee ci.log; tests/scripts/ci-breakdown.py ci.log
"""
import re
import sys


def main(path):
    stages, binaries = [], []
    current = None
    with open(path, encoding="utf-8", errors="replace") as log:
        for line in log:
            m = re.match(r"ci: (.+) took (\d+) s", line)
            if m:
                stages.append((m.group(1), int(m.group(2))))
            m = re.match(r"\s+Running (?:unittests )?(\S+) \(target/\S+/deps/([^)]+)\)", line)
            if m:
                # `unittests src/lib.rs` says nothing alone: the deps name carries the crate.
                crate = m.group(2).rsplit("-", 1)[0]
                current = f"{crate}: {m.group(1)}"
                continue
            m = re.match(r"\s*Doc-tests (\S+)", line)
            if m:
                current = "doc-tests " + m.group(1)
                continue
            m = re.search(r"test result: \w+\..* finished in ([\d.]+)s", line)
            if m and current:
                binaries.append((current, float(m.group(1))))
                current = None
    for name, s in stages:
        print(f"| {name} | {s} s |")
    total = sum(s for _, s in binaries)
    print(f"\n{len(binaries)} test binaries, {total:.0f} s in all; the longest:")
    for name, s in sorted(binaries, key=lambda b: -b[1])[:25]:
        print(f"| `{name}` | {s:.0f} s |")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "/dev/stdin")
