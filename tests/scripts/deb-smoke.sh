#!/usr/bin/env bash
# The Debian package end to end, as root on a throwaway machine (CI):
#   1. `cargo deb` packages an already built binary (PROFILE dev: the test build's, so CI
#      builds nothing twice; release: the shipped one, with the size check);
#   2. `dpkg -i` installs it: the binary, /etc/boresight, the units, the system user;
#   3. `systemd-analyze verify` checks the installed units (an instance of each template);
#   4. a replay -> serve smoke flies from the installed paths as the package's user, in the
#      unit's working directory, and the calibration it persists in /var/lib/boresight
#      equals offline `calibrate` of the same log (0.02° per axis, as tests/tests/security.rs);
#   5. `dpkg --purge` removes it again.
# Every check that fails exits non-zero with what it saw.
#   tests/scripts/deb-smoke.sh [dev|release]
set -euo pipefail
cd "$(dirname "$0")/../.."
profile=${1:-dev}
case "$profile" in
    dev) bin_dir=target/debug ;;
    release) bin_dir=target/release ;;
    *) echo "deb-smoke: PROFILE is dev or release, not $profile" >&2; exit 2 ;;
esac
[ "$(id -u)" = 0 ] || { echo "deb-smoke: needs root (dpkg -i)" >&2; exit 2; }
for tool in cargo-deb systemd-analyze dpkg python3; do
    command -v "$tool" >/dev/null || { echo "deb-smoke: $tool is not installed" >&2; exit 2; }
done
[ -x "$bin_dir/boresight" ] && [ -x "$bin_dir/swarm-sim" ] ||
    { echo "deb-smoke: build boresight and swarm-sim in $bin_dir first" >&2; exit 2; }

work=$(mktemp -d /tmp/deb-smoke.XXXXXX)
chmod 755 "$work"
cleanup() {
    dpkg --purge boresight >/dev/null 2>&1 || true
    rm -rf "$work"
}
trap cleanup EXIT
fail() { echo "deb-smoke: FAILED: $*" >&2; exit 1; }

# 1. The package (and its debug symbols).
cargo deb -p boresight --profile "$profile" --no-build --output "$work/deb" >"$work/cargo-deb.log" 2>&1 ||
    { cat "$work/cargo-deb.log"; fail "cargo deb"; }
deb=$(ls "$work"/deb/boresight_*.deb)
ddeb=$(ls "$work"/deb/boresight-dbgsym_*.ddeb 2>/dev/null || true)
[ -n "$ddeb" ] || fail "no -dbgsym package beside $deb"
echo "deb-smoke: $(basename "$deb") $(du -h "$deb" | cut -f1), $(basename "$ddeb") $(du -h "$ddeb" | cut -f1)"
if [ "$profile" = release ]; then
    installed_size=$(dpkg-deb -f "$deb" Installed-Size) # KiB
    echo "deb-smoke: installed size $((installed_size / 1024)) MiB"
    [ "$installed_size" -le $((40 * 1024)) ] || fail "the release package installs $installed_size KiB (> 40 MiB)"
fi

# 2. Installed.
dpkg -i "$deb" >"$work/dpkg.log" 2>&1 || { cat "$work/dpkg.log"; fail "dpkg -i"; }
for f in /usr/bin/boresight /etc/boresight/boresight.toml /usr/share/doc/boresight/DEPLOY.md \
    /lib/systemd/system/boresight-serve@.service /lib/systemd/system/boresight-mavlink@.service \
    /lib/systemd/system/boresight-router.service /lib/systemd/system/boresight-view.service \
    /usr/lib/tmpfiles.d/boresight.conf; do
    [ -e "$f" ] || fail "$f is not installed"
done
grep -qx "/etc/boresight/boresight.toml" "/var/lib/dpkg/info/boresight.conffiles" ||
    fail "/etc/boresight/boresight.toml is not a conffile"
getent passwd boresight >/dev/null || fail "no system user boresight"
[ "$(stat -c %U /var/lib/boresight)" = boresight ] || fail "/var/lib/boresight is not the user's"
/usr/bin/boresight --version >/dev/null || fail "the installed binary does not run"
dpkg -i "$ddeb" >>"$work/dpkg.log" 2>&1 || { cat "$work/dpkg.log"; fail "dpkg -i $ddeb"; }
build_id=$(readelf -n /usr/bin/boresight | awk '/Build ID/ {print $3}')
[ -n "$build_id" ] && [ -e "/usr/lib/debug/.build-id/${build_id:0:2}/${build_id:2}.debug" ] ||
    fail "no debug symbols for build id $build_id under /usr/lib/debug/.build-id"

# 3. The units, as installed (their ExecStart paths exist now).
verify_out=$(systemd-analyze verify --man=no \
    /lib/systemd/system/boresight-serve@uav-1.service \
    /lib/systemd/system/boresight-mavlink@uav-1.service \
    /lib/systemd/system/boresight-router.service \
    /lib/systemd/system/boresight-view.service 2>&1) || true
if echo "$verify_out" | grep -i boresight; then
    fail "systemd-analyze verify found the above in the units"
fi
echo "deb-smoke: systemd-analyze verify: no finding in the four units"

# 4. replay -> serve from the installed paths, as the unit runs it.
"$bin_dir/swarm-sim" run tests/scenarios/steady-orbit.toml --seed 12 --out "$work/sim" >/dev/null
chmod -R a+rX "$work/sim"
offline=$(/usr/bin/boresight calibrate "$work/sim/log.jsonl" --vehicle uav-1 --json)
port=$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
root="bsdeb-$$-$RANDOM"
cat >/etc/boresight/uav-1.toml <<EOF
[serve]
root = "$root"
vehicles = ["uav-1"]

[zenoh]
mode = "peer"
listen = ["tcp/127.0.0.1:$port"]
multicast_scouting = false
EOF
sed -e "s|listen = .*|listen = [\"tcp/127.0.0.1:0\"]\nconnect = [\"tcp/127.0.0.1:$port\"]|" \
    -e '/^vehicles = /d' /etc/boresight/uav-1.toml >"$work/replay.toml"
chmod 644 "$work/replay.toml"
state=/var/lib/boresight/boresight-state/uav-1.calibration.json
# In a mount namespace of its own, with /tmp/iceoryx2 a fresh directory of the package's
# user (what the package's tmpfiles.d entry makes at boot): this machine's earlier
# processes, run as root, left theirs 0750 root, which locks other users out.
fly() {
    set -euo pipefail
    mkdir -p /tmp/iceoryx2
    mount -t tmpfs -o "mode=0770,uid=$(id -u boresight),gid=$(id -g boresight)" tmpfs /tmp/iceoryx2
    (cd /var/lib/boresight && exec setpriv --reuid=boresight --regid=boresight --init-groups -- /usr/bin/boresight serve \
        --config /etc/boresight/uav-1.toml) >"$work/serve.log" 2>&1 &
    local serve=$!
    trap 'kill $serve 2>/dev/null || true' EXIT
    for _ in $(seq 300); do
        grep -q "calibrator host running" "$work/serve.log" 2>/dev/null && break
        kill -0 "$serve" 2>/dev/null || { cat "$work/serve.log"; fail "serve exited"; }
        sleep 0.1
    done
    grep -q "calibrator host running" "$work/serve.log" ||
        { cat "$work/serve.log"; fail "serve not running after 30 s"; }
    (cd "$work" && exec timeout 300 setpriv --reuid=boresight --regid=boresight --init-groups -- /usr/bin/boresight replay \
        "$work/sim/log.jsonl" --vehicle uav-1 --speed 4 --wait-s 30 --config "$work/replay.toml") \
        >"$work/replay.log" 2>&1 || { cat "$work/replay.log"; fail "replay"; }
    # The state is rewritten at most every persist_period_s (5 s): wait for the last frames'.
    sleep 7
    kill -TERM "$serve"
    wait "$serve" || { cat "$work/serve.log"; fail "serve did not exit cleanly on SIGTERM"; }
    trap - EXIT
}
export work
export -f fly fail
unshare --mount --propagation private -- bash -c fly || exit 1
[ -f "$state" ] || { cat "$work/serve.log"; fail "no state in $state"; }
[ "$(stat -c %U "$state")" = boresight ] || fail "$state is not the user's"
python3 - "$state" <<EOF || fail "the persisted calibration differs from offline"
import json, math, sys
live = json.load(open(sys.argv[1]))["calibration"]
offline = json.loads('''$offline''')["optimal"]
worst = 0.0
for axis in ("yaw", "pitch", "roll"):
    l, o = math.degrees(live[axis + "_rad"]), offline[axis + "_deg"]
    print(f"deb-smoke: uav-1 {axis}: installed serve {l:.4}°, offline {o:.4}°")
    worst = max(worst, abs(l - o))
sys.exit(0 if worst <= 0.02 else 1)
EOF
rm -f /etc/boresight/uav-1.toml

# 5. Removed.
dpkg --purge boresight >>"$work/dpkg.log" 2>&1 || { cat "$work/dpkg.log"; fail "dpkg --purge"; }
[ ! -e /usr/bin/boresight ] && [ ! -e /var/lib/boresight ] || fail "purge left files behind"
echo "deb-smoke: passed ($profile)"
