#!/usr/bin/env python3
"""An independent Foxglove WebSocket client (the `websockets` package), as the Foxglove
app connects: it negotiates the SDK's subprotocol, reads `serverInfo` and the channel
advertisements, subscribes to one vehicle's channels and decodes `messageData`
(foxglove/ws-protocol docs/spec.md: opcode 0x01, u32 subscription id, u64 log time,
payload, little-endian). It also sends malformed frames and checks the server refuses
them with an error status and goes on serving.

The transform is checked against the calibration's angles, converted here without
boresight's code: MODEL.md's R_pod_body = Rx(roll) Ry(pitch) Rz(yaw) (frame rotations,
body FRD), and REP-103's tf of the pod mount in base_link, C R_pod_bodyᵀ C with
C = diag(1, -1, -1).

Prints one JSON object on stdout; exits 1 when a check fails.
"""

import argparse
import asyncio
import json
import math
import struct
import sys
import time

import websockets

STREAMS = ["geo", "target_fix", "calibration", "status", "tf", "diagnostic"]
SCHEMAS = {
    "geo": "foxglove.LocationFix",
    "target_fix": "foxglove.LocationFix",
    "calibration": "boresight.Calibration",
    "status": "boresight.Status",
    "tf": "foxglove.FrameTransform",
    "diagnostic": "boresight.Diagnostic",
}


def matmul(a, b):
    return [[sum(a[i][k] * b[k][j] for k in range(3)) for j in range(3)] for i in range(3)]


def transpose(a):
    return [[a[j][i] for j in range(3)] for i in range(3)]


def pod_from_body(yaw, pitch, roll):
    """R_pod_body = Rx(roll) Ry(pitch) Rz(yaw), each a frame (passive) rotation."""
    cy, sy = math.cos(yaw), math.sin(yaw)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cr, sr = math.cos(roll), math.sin(roll)
    rz = [[cy, sy, 0.0], [-sy, cy, 0.0], [0.0, 0.0, 1.0]]
    ry = [[cp, 0.0, -sp], [0.0, 1.0, 0.0], [sp, 0.0, cp]]
    rx = [[1.0, 0.0, 0.0], [0.0, cr, sr], [0.0, -sr, cr]]
    return matmul(rx, matmul(ry, rz))


def quat_to_matrix(x, y, z, w):
    """The rotation matrix (active: child coordinates to parent) of a unit quaternion."""
    n = math.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / n, y / n, z / n, w / n
    return [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]


def angle_between(a, b):
    """The angle of the rotation a bᵀ, radians."""
    m = matmul(a, transpose(b))
    c = max(-1.0, min(1.0, (m[0][0] + m[1][1] + m[2][2] - 1.0) / 2.0))
    return math.acos(c)


async def run(args):
    out = {"checks": {}, "errors": []}
    deadline = time.monotonic() + args.timeout_s
    async with websockets.connect(
        args.url, subprotocols=["foxglove.sdk.v1"], max_size=64 * 1024 * 1024
    ) as ws:
        out["subprotocol"] = ws.subprotocol
        channels = {}  # topic -> advertised channel
        sub_of = {}  # subscription id -> stream
        latest = {}  # stream -> decoded JSON
        counts = {s: 0 for s in STREAMS}
        status_errors = []
        server_info = None
        sent_garbage = False
        wanted = {f"/{args.vehicle}/{s}": s for s in STREAMS}
        next_sub = 1
        while time.monotonic() < deadline:
            try:
                raw = await asyncio.wait_for(ws.recv(), max(0.01, deadline - time.monotonic()))
            except asyncio.TimeoutError:
                break
            if isinstance(raw, str):
                msg = json.loads(raw)
                op = msg.get("op")
                if op == "serverInfo":
                    server_info = msg
                elif op == "advertise":
                    new = []
                    for ch in msg["channels"]:
                        channels[ch["topic"]] = ch
                        if ch["topic"] in wanted:
                            new.append({"id": next_sub, "channelId": ch["id"]})
                            sub_of[next_sub] = wanted[ch["topic"]]
                            next_sub += 1
                    if new:
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
                elif op == "status":
                    status_errors.append(msg)
                continue
            if len(raw) < 1:
                continue
            if raw[0] == 0x01:
                if len(raw) < 13:
                    out["errors"].append("short messageData")
                    continue
                sub_id, log_time_ns = struct.unpack_from("<IQ", raw, 1)
                stream = sub_of.get(sub_id)
                if stream is None:
                    out["errors"].append(f"data for unknown subscription {sub_id}")
                    continue
                latest[stream] = json.loads(raw[13:].decode("utf-8"))
                latest[stream + "_log_time_ns"] = log_time_ns
                counts[stream] += 1
            # Once every stream has come twice, send malformed frames; the server must
            # answer with an error status and keep sending.
            if all(counts[s] >= 2 for s in args.streams):
                if not sent_garbage:
                    sent_garbage = True
                    counts_at_garbage = dict(counts)
                    await ws.send("{ this is not json")
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": "nope"}))
                    await ws.send(b"\x07\xff\xff")
                elif status_errors and all(counts[s] > counts_at_garbage[s] for s in args.streams):
                    break

    out["server_name"] = server_info and server_info.get("name")
    out["counts"] = counts
    out["advertised"] = {
        t: {"encoding": c["encoding"], "schemaName": c["schemaName"], "schemaEncoding": c.get("schemaEncoding")}
        for t, c in channels.items()
    }
    out["latest"] = {k: v for k, v in latest.items()}
    out["status_errors"] = [s.get("level") for s in status_errors]

    checks = out["checks"]
    checks["subprotocol"] = out["subprotocol"] == "foxglove.sdk.v1"
    checks["every_stream_advertised"] = all(
        f"/{args.vehicle}/{s}" in channels
        and channels[f"/{args.vehicle}/{s}"]["schemaName"] == SCHEMAS[s]
        and channels[f"/{args.vehicle}/{s}"]["encoding"] == "json"
        for s in STREAMS
    )
    checks["every_stream_received"] = all(counts[s] > 0 for s in args.streams)
    checks["garbage_refused_with_error_status"] = sent_garbage and any(
        s.get("level") == 2 for s in status_errors
    )
    if "tf" in latest:
        t = latest["tf"]
        r = t["rotation"]
        got = quat_to_matrix(r["x"], r["y"], r["z"], r["w"])
        c = [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]
        yaw, pitch, roll = (math.radians(a) for a in args.angles_deg)
        want = matmul(c, matmul(transpose(pod_from_body(yaw, pitch, roll)), c))
        err = angle_between(got, want)
        out["tf_error_rad"] = err
        checks["tf_rotation"] = err < 1e-6
        lx, ly, lz = args.lever_arm_frd_m
        tr = t["translation"]
        out["tf_translation_error_m"] = math.dist((tr["x"], tr["y"], tr["z"]), (lx, -ly, -lz))
        checks["tf_translation"] = out["tf_translation_error_m"] < 1e-9
        checks["tf_frames"] = (
            t["parent_frame_id"] == f"{args.vehicle}/base_link"
            and t["child_frame_id"] == f"{args.vehicle}/pod_mount"
        )
    else:
        checks["tf_rotation"] = False
    ok = all(checks.values()) and not out["errors"]
    print(json.dumps(out))
    return 0 if ok else 1


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--url", required=True)
    p.add_argument("--vehicle", required=True)
    p.add_argument("--angles-deg", type=float, nargs=3, required=True, metavar=("YAW", "PITCH", "ROLL"))
    p.add_argument("--lever-arm-frd-m", type=float, nargs=3, default=[0.0, 0.0, 0.0])
    p.add_argument("--timeout-s", type=float, default=20.0)
    p.add_argument(
        "--streams",
        type=lambda s: s.split(","),
        default=STREAMS,
        help="the streams that must arrive (comma separated; every one by default)",
    )
    args = p.parse_args()
    sys.exit(asyncio.run(run(args)))


if __name__ == "__main__":
    main()
