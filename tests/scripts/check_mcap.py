#!/usr/bin/env python3
"""Checks a `boresight record` MCAP file with the independent Python `mcap` reader.

Against what the simulator flew (its log.jsonl and truth.json), not against boresight's
own reader: schemas and their encodings, channels, the summary's counts, every own-stream
message of the recorded vehicles value for value, every ground unit's fix, the
FrameTransform against the true installation error, and the target fixes the test sent.

usage: check_mcap.py REC.mcap LOG.jsonl TRUTH.json --own uav-1,uav-2 \
           [--target-fix BY:OBJECT:N] [--transform-tolerance-deg 0.15]
Prints one JSON object (what was checked, counts); exits 1 with the reason on failure.
"""

import argparse
import collections
import json
import math
import sys

from mcap.reader import make_reader

EXPECTED_SCHEMAS = {
    "foxglove.LocationFix",
    "foxglove.FrameTransform",
    "boresight.Calibration",
    "boresight.Status",
    "boresight.Message",
}


def fail(reason):
    print(json.dumps({"ok": False, "reason": reason}))
    sys.exit(1)


def check(cond, reason):
    if not cond:
        fail(reason)


def qmul(a, b):
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def axis_quat(axis, angle):
    h = angle / 2.0
    v = [0.0, 0.0, 0.0]
    v[axis] = math.sin(h)
    return (math.cos(h), v[0], v[1], v[2])


def body_from_pod(mount_deg):
    """R_body_pod for a 3-2-1 installation error (yaw about z, pitch about y, roll about
    x; MODEL.md): the pod frame's orientation in the body frame, as w, x, y, z."""
    yaw, pitch, roll = (math.radians(a) for a in mount_deg)
    return qmul(qmul(axis_quat(2, yaw), axis_quat(1, pitch)), axis_quat(0, roll))


def close(a, b):
    """Equal, numbers to the last bits: boresight parses the log with serde_json, whose
    float parsing may land one ulp from Python's exact one."""
    if isinstance(a, bool) or isinstance(b, bool):
        return a is b
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        if isinstance(a, int) and isinstance(b, int):
            return a == b
        return math.isclose(a, b, rel_tol=1e-14, abs_tol=1e-300)
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(close(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(close(x, y) for x, y in zip(a, b))
    return a == b


def sort_key(m):
    def rounded(v):
        if isinstance(v, float):
            return float(f"{v:.10g}")
        if isinstance(v, list):
            return [rounded(x) for x in v]
        if isinstance(v, dict):
            return {k: rounded(x) for k, x in v.items()}
        return v

    return (m["stamp_ns"], json.dumps(rounded(m), sort_keys=True))


def angle_deg(a, b):
    dot = abs(sum(x * y for x, y in zip(a, b)))
    return math.degrees(2.0 * math.acos(min(1.0, dot)))


def main():
    p = argparse.ArgumentParser()
    p.add_argument("mcap")
    p.add_argument("log")
    p.add_argument("truth")
    p.add_argument("--own", required=True)
    p.add_argument("--target-fix", default=None)
    p.add_argument("--transform-tolerance-deg", type=float, default=0.15)
    args = p.parse_args()
    own = [v for v in args.own.split(",") if v]

    flown = collections.defaultdict(list)  # (vehicle, type) -> [line dict]; read with .get
    with open(args.log) as f:
        for line in f:
            if line.strip():
                m = json.loads(line)
                flown[(m["vehicle"], m["type"])].append(m)
    truth = json.load(open(args.truth))["vehicles"]

    by_topic = collections.defaultdict(list)  # topic -> [(log_time, publish_time, dict)]
    channel_of = {}
    with open(args.mcap, "rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        check(header.profile == "boresight", f"profile {header.profile!r}")
        summary = reader.get_summary()
        check(summary is not None, "no summary section: the file was not finished")
        check(summary.statistics is not None, "no statistics in the summary")
        check(len(summary.chunk_indexes) > 0, "no chunk index")
        schemas = {s.id: s for s in summary.schemas.values()}
        names = {s.name for s in schemas.values()}
        check(EXPECTED_SCHEMAS <= names, f"schemas {sorted(names)}")
        for s in schemas.values():
            check(s.encoding == "jsonschema", f"{s.name}: encoding {s.encoding}")
            doc = json.loads(s.data)
            check(doc.get("title") == s.name, f"{s.name}: title {doc.get('title')}")
        for c in summary.channels.values():
            check(c.message_encoding == "json", f"{c.topic}: encoding {c.message_encoding}")
            channel_of[c.topic] = (schemas[c.schema_id].name, c.metadata)
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            by_topic[channel.topic].append(
                (message.log_time, message.publish_time, json.loads(message.data))
            )
        stats = summary.statistics
        read = sum(len(v) for v in by_topic.values())
        check(stats.message_count == read, f"statistics {stats.message_count} vs read {read}")
        for cid, n in stats.channel_message_counts.items():
            topic = summary.channels[cid].topic
            check(len(by_topic[topic]) == n, f"{topic}: {len(by_topic[topic])} vs {n}")

    def schema_of(topic):
        check(topic in channel_of, f"no channel {topic}")
        return channel_of[topic][0]

    report = {"ok": True, "messages": read, "channels": len(channel_of), "own": {}, "ground": {}}

    def same_messages(topic, vehicle, kind):
        check(schema_of(topic) == "boresight.Message", f"{topic}: {schema_of(topic)}")
        meta = channel_of[topic][1]
        check(meta.get("vehicle") == vehicle and meta.get("kind") == kind, f"{topic}: {meta}")
        got = by_topic[topic]
        for _, publish, m in got:
            check(publish == m["stamp_ns"], f"{topic}: publish_time {publish} vs stamp")
        want = sorted(flown[(vehicle, kind)], key=sort_key)
        have = sorted((m for _, _, m in got), key=sort_key)
        check(len(have) == len(want), f"{topic}: {len(have)} recorded vs {len(want)} flown")
        for h, w in zip(have, want):
            check(close(h, w), f"{topic}: recorded {h} vs flown {w}")
        return len(got)

    # Every own-stream message of the recorded vehicles, value for value.
    for v in own:
        counts = {}
        for kind in ("camera", "mount", "attitude", "gimbal", "geo", "track"):
            if flown[(v, kind)]:
                counts[kind] = same_messages(f"/{v}/message/{kind}", v, kind)
        report["own"][v] = counts

    # Ground units: every fix flown reached zenoh and the recording, as a boresight.Message
    # and as a LocationFix with the same position and time.
    tracking = {v for (v, k) in flown if k == "track"}
    ground = sorted({v for (v, k) in list(flown) if k == "geo" and v not in own and v not in tracking})
    for g in ground:
        n = same_messages(f"/{g}/message/geo", g, "geo")
        topic = f"/{g}/geo"
        check(schema_of(topic) == "foxglove.LocationFix", f"{topic}: {schema_of(topic)}")
        fixes = by_topic[topic]
        check(len(fixes) == n, f"{topic}: {len(fixes)} LocationFix vs {n} flown")
        flown_at = {m["stamp_ns"]: m for m in flown[(g, "geo")]}
        for _, _, fx in fixes:
            t = fx["timestamp"]["sec"] * 1_000_000_000 + fx["timestamp"]["nsec"]
            check(t in flown_at, f"{topic}: a fix at {t} that was not flown")
            m = flown_at[t]
            check(
                close(fx["latitude"], m["lat_deg"])
                and close(fx["longitude"], m["lon_deg"])
                and close(fx["altitude"], m["alt_m"]),
                f"{topic}: fix at {t} differs from the flown one",
            )
            check(fx["frame_id"] == g and len(fx["position_covariance"]) == 9, f"{topic}: {fx}")
            if "h_acc_m" in m and "v_acc_m" in m:
                check(fx["position_covariance_type"] == 2, f"{topic}: covariance type")
                check(abs(fx["position_covariance"][0] - m["h_acc_m"] ** 2) < 1e-12, f"{topic}: east variance")
                check(abs(fx["position_covariance"][8] - m["v_acc_m"] ** 2) < 1e-12, f"{topic}: up variance")
        report["ground"][g] = n

    # Calibrations: FrameTransform and boresight.Calibration in step; the last transform
    # is the true installation error within tolerance; the UAVs' shared geo is what flew.
    report["calibrations"] = {}
    for v in own:
        cal_topic, tf_topic = f"/{v}/calibration", f"/{v}/calibration/transform"
        check(schema_of(cal_topic) == "boresight.Calibration", cal_topic)
        check(schema_of(tf_topic) == "foxglove.FrameTransform", tf_topic)
        cals, tfs = by_topic[cal_topic], by_topic[tf_topic]
        check(len(cals) > 0 and len(cals) == len(tfs), f"{v}: {len(cals)} calibrations, {len(tfs)} transforms")
        for (_, _, c), (_, _, t) in zip(cals, tfs):
            check(t["parent_frame_id"] == f"{v}/body" and t["child_frame_id"] == f"{v}/pod", f"{tf_topic}: {t}")
            w, x, y, z = c["pod_from_body_wxyz"]
            r = t["rotation"]
            # The pod's pose in the body frame is the inverse of R_pod_body.
            check(
                max(abs(r["w"] - w), abs(r["x"] + x), abs(r["y"] + y), abs(r["z"] + z)) < 1e-12,
                f"{tf_topic}: rotation is not the inverse of pod_from_body",
            )
            tt = t["timestamp"]["sec"] * 1_000_000_000 + t["timestamp"]["nsec"]
            check(tt == c["stamp_ns"], f"{tf_topic}: time {tt} vs {c['stamp_ns']}")
            check(len(c["sigma_rad"]) == 3 and isinstance(c["converged"], bool), f"{cal_topic}: {c}")
        last_cal, last_tf = cals[-1][2], tfs[-1][2]["rotation"]
        q = (last_tf["w"], last_tf["x"], last_tf["y"], last_tf["z"])
        err = angle_deg(q, body_from_pod(truth[v]["mount_deg"]))
        check(
            err < args.transform_tolerance_deg,
            f"{v}: last transform {err:.3f} deg from the true installation error",
        )
        check(last_cal["converged"], f"{v}: last calibration not converged")
        sigma_deg = [math.degrees(s) for s in last_cal["sigma_rad"]]
        st = by_topic[f"/{v}/status"]
        check(schema_of(f"/{v}/status") == "boresight.Status" and len(st) > 0, f"{v}: no status")
        check(all(s["vehicle"] == v for _, _, s in st), f"{v}: status of another vehicle")
        shared = by_topic.get(f"/{v}/geo", [])
        flown_at = {m["stamp_ns"]: m for m in flown[(v, "geo")]}
        for _, _, fx in shared:
            t = fx["timestamp"]["sec"] * 1_000_000_000 + fx["timestamp"]["nsec"]
            check(
                t in flown_at and close(fx["latitude"], flown_at[t]["lat_deg"]),
                f"/{v}/geo: fix at {t} not flown",
            )
        report["calibrations"][v] = {
            "count": len(cals),
            "truth_error_deg": round(err, 4),
            "sigma_deg": [round(s, 4) for s in sigma_deg],
            "status": len(st),
            "shared_geo": len(shared),
        }

    if args.target_fix:
        by, obj, n = args.target_fix.split(":")
        topic = f"/{by}/target_fix"
        check(schema_of(topic) == "foxglove.LocationFix", topic)
        fixes = by_topic[topic]
        check(len(fixes) == int(n), f"{topic}: {len(fixes)} vs {n}")
        check(all(fx["frame_id"] == obj for _, _, fx in fixes), f"{topic}: frame ids")
        report["target_fixes"] = [
            [fx["latitude"], fx["longitude"], fx["altitude"]] for _, _, fx in fixes
        ]

    print(json.dumps(report))


if __name__ == "__main__":
    main()
