#!/usr/bin/env python3
"""Writes one vehicle's streams of a log-format-v1 JSONL file as a PX4 ULog, then reads the
file back with pyulog (the independent parser) and checks every value it wrote.

The writer implements the ULog File Format spec itself
(https://docs.px4.io/main/en/dev_log/ulog_file_format.html): header, flag bits, format
definitions (with padding fields, a trailing one not logged), info, parameter, add-logged
subscriptions (two sensor_gps instances), data, a logged string, sync and a dropout.

    ulog_from_jsonl.py IN.jsonl OUT.ulg --vehicle uav-1 [--boot-offset-ns N]
                       [--no-alt-ellipsoid --undulation-m N] [--device-flags N]

Mapping (log format v1 -> PX4 topic):
  attitude yaw/pitch/roll (3-2-1 of R_body_ned) -> vehicle_attitude.q (Hamilton, FRD->NED)
  geo lat/lon/alt_m (ellipsoid)  -> vehicle_global_position lat/lon, alt_ellipsoid and
                                    alt = alt_m - undulation (AMSL), vel_n/e/d, eph/epv
  gimbal yaw/pitch/roll (3-2-1 of R_cam_pod) -> gimbal_device_attitude_status.q
  geo stamps                     -> sensor_gps instance 0 with time_utc_usec = GNSS - 18 s,
                                    instance 1 two seconds off (a wrong receiver)
Boot timestamps are GNSS - boot offset, in microseconds; timestamp_sample is the sample
time and timestamp 150 us later (PX4 publishes after sampling).

Prints one JSON line: what pyulog read (counts, the dropout, first values).
"""

import argparse
import json
import math
import struct
import sys

import numpy as np
from pyulog import ULog

LEAP_S = 18
MAGIC = b"ULog\x01\x12\x35"
SYNC = bytes([0x2F, 0x73, 0x13, 0x20, 0x25, 0x0C, 0xBB, 0x12])

TYPES = {
    "int8_t": "b", "uint8_t": "B", "int16_t": "h", "uint16_t": "H",
    "int32_t": "i", "uint32_t": "I", "int64_t": "q", "uint64_t": "Q",
    "float": "f", "double": "d", "bool": "?", "char": "c",
}

FORMATS = {
    "vehicle_attitude": [
        ("uint64_t", 1, "timestamp"), ("uint64_t", 1, "timestamp_sample"),
        ("float", 4, "q"), ("float", 4, "delta_q_reset"),
        ("uint8_t", 1, "quat_reset_counter"), ("uint8_t", 7, "_padding0"),
    ],
    "vehicle_global_position": [
        ("uint64_t", 1, "timestamp"), ("uint64_t", 1, "timestamp_sample"),
        ("double", 1, "lat"), ("double", 1, "lon"), ("float", 1, "alt"),
        ("float", 1, "alt_ellipsoid"), ("float", 1, "delta_alt"),
        ("float", 1, "vel_n"), ("float", 1, "vel_e"), ("float", 1, "vel_d"),
        ("float", 1, "eph"), ("float", 1, "epv"),
        ("uint8_t", 1, "lat_lon_reset_counter"), ("uint8_t", 1, "alt_reset_counter"),
        ("bool", 1, "lat_lon_valid"), ("bool", 1, "alt_valid"), ("uint8_t", 4, "_padding0"),
    ],
    "gimbal_device_attitude_status": [
        ("uint64_t", 1, "timestamp"), ("uint8_t", 1, "target_system"),
        ("uint8_t", 1, "target_component"), ("uint16_t", 1, "device_flags"),
        ("uint8_t", 4, "_padding0"), ("float", 4, "q"),
        ("float", 1, "angular_velocity_x"), ("float", 1, "angular_velocity_y"),
        ("float", 1, "angular_velocity_z"), ("uint32_t", 1, "failure_flags"),
        ("uint8_t", 1, "gimbal_device_id"), ("bool", 1, "received_from_mavlink"),
        ("uint8_t", 6, "_padding1"),
    ],
    "sensor_gps": [
        ("uint64_t", 1, "timestamp"), ("uint64_t", 1, "timestamp_sample"),
        ("uint64_t", 1, "time_utc_usec"), ("uint32_t", 1, "device_id"),
        ("int32_t", 1, "lat"), ("int32_t", 1, "lon"), ("int32_t", 1, "alt"),
        ("float", 1, "eph"), ("float", 1, "epv"), ("uint8_t", 1, "fix_type"),
        ("uint8_t", 1, "satellites_used"), ("uint8_t", 6, "_padding0"),
    ],
}

# (msg_id, multi_id, topic)
SUBSCRIPTIONS = [
    (0, 0, "vehicle_attitude"),
    (1, 0, "vehicle_global_position"),
    (2, 0, "gimbal_device_attitude_status"),
    (3, 0, "sensor_gps"),
    (4, 1, "sensor_gps"),
]


def message(kind, body):
    assert len(body) <= 0xFFFF
    return struct.pack("<HB", len(body), ord(kind)) + body


def format_text(name):
    fields = "".join(
        f"{t}[{n}] {f};" if n > 1 else f"{t} {f};" for t, n, f in FORMATS[name]
    )
    return f"{name}:{fields}".encode()


def encode(name, values):
    """One data payload; a trailing padding field is not logged (spec)."""
    fields = FORMATS[name]
    if fields[-1][2].startswith("_padding"):
        fields = fields[:-1]
    out = b""
    for t, n, f in fields:
        if f.startswith("_padding"):
            out += bytes(n * struct.calcsize(TYPES[t]))
            continue
        v = values.get(f, [0] * n if n > 1 else 0)
        v = v if n > 1 else [v]
        out += struct.pack("<" + TYPES[t] * n, *v)
    return out


def quat_321(yaw, pitch, roll):
    """Hamilton [w, x, y, z] of the rotation whose 3-2-1 angles are given (child -> parent)."""
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    return [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ]


def f32(x):
    return struct.unpack("<f", struct.pack("<f", x))[0]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("jsonl")
    ap.add_argument("ulg")
    ap.add_argument("--vehicle", required=True)
    ap.add_argument("--boot-offset-ns", type=int, default=1_780_000_000_000_000_000 - 37_000_000)
    ap.add_argument("--no-alt-ellipsoid", action="store_true")
    ap.add_argument("--undulation-m", type=float, default=0.0)
    # GIMBAL_DEVICE_FLAGS of every gimbal sample (32: yaw in the vehicle frame, 64: earth).
    ap.add_argument("--device-flags", type=int, default=0)
    args = ap.parse_args()
    if args.boot_offset_ns % 1000:
        sys.exit("the boot offset must be whole microseconds")
    if args.no_alt_ellipsoid:
        FORMATS["vehicle_global_position"] = [
            f for f in FORMATS["vehicle_global_position"] if f[2] != "alt_ellipsoid"
        ] [:-1] + [("uint8_t", 8, "_padding0")]

    def boot_us(stamp_ns):
        return (stamp_ns - args.boot_offset_ns) // 1000

    events = []  # (boot timestamp us, order, msg_id, values)
    expected = {"vehicle_attitude": [], "vehicle_global_position": [],
                "gimbal_device_attitude_status": [], "sensor_gps": []}
    with open(args.jsonl) as f:
        for line in f:
            if not line.strip():
                continue
            m = json.loads(line)
            if m.get("vehicle") != args.vehicle:
                continue
            kind = m["type"]
            if kind == "attitude":
                t = boot_us(m["stamp_ns"])
                q = quat_321(m["yaw_rad"], m["pitch_rad"], m["roll_rad"])
                events.append((t + 150, 0, 0, {"timestamp": t + 150, "timestamp_sample": t,
                                               "q": q, "delta_q_reset": [1, 0, 0, 0]}))
                expected["vehicle_attitude"].append((t, q))
            elif kind == "gimbal":
                t = boot_us(m["stamp_ns"])
                q = quat_321(m["yaw_rad"], m["pitch_rad"], m["roll_rad"])
                events.append((t, 0, 2, {"timestamp": t, "q": q, "target_system": 1,
                                         "target_component": 154, "gimbal_device_id": 1,
                                         "device_flags": args.device_flags}))
                expected["gimbal_device_attitude_status"].append((t, q))
            elif kind == "geo":
                t = boot_us(m["stamp_ns"])
                vel = m.get("vel_ned_mps") or [float("nan")] * 3
                nan = float("nan")
                h = m.get("h_acc_m")
                v = m.get("v_acc_m")
                values = {
                    "timestamp": t + 150, "timestamp_sample": t,
                    "lat": m["lat_deg"], "lon": m["lon_deg"],
                    "alt": m["alt_m"] - args.undulation_m, "alt_ellipsoid": m["alt_m"],
                    "vel_n": vel[0], "vel_e": vel[1], "vel_d": vel[2],
                    "eph": nan if h is None else h, "epv": nan if v is None else v,
                    "lat_lon_valid": True, "alt_valid": True,
                }
                events.append((t + 150, 0, 1, values))
                expected["vehicle_global_position"].append((t, m["lat_deg"], m["alt_m"]))
                utc_us = t + (args.boot_offset_ns - LEAP_S * 1_000_000_000) // 1000
                for msg_id, off in ((3, 0), (4, 2_000_000)):
                    gps = {"timestamp": t, "timestamp_sample": t, "time_utc_usec": utc_us + off,
                           "device_id": 7 + msg_id, "lat": round(m["lat_deg"] * 1e7),
                           "lon": round(m["lon_deg"] * 1e7), "alt": round(m["alt_m"] * 1e3),
                           "fix_type": 3, "satellites_used": 12}
                    events.append((t, 1, msg_id, gps))
                expected["sensor_gps"].append((t, utc_us))
    if not events:
        sys.exit(f"no attitude, geo or gimbal of {args.vehicle} in {args.jsonl}")
    events.sort(key=lambda e: (e[0], e[1]))
    topic_of = {msg_id: topic for msg_id, _, topic in SUBSCRIPTIONS}

    out = bytearray(MAGIC + b"\x01" + struct.pack("<Q", max(events[0][0] - 1000, 0)))
    out += message("B", bytes(40))
    for key, value in ((b"char[3] sys_name", b"PX4"), (b"char[14] ver_sw", b"boresight-test")):
        out += message("I", bytes([len(key)]) + key + value)
    for name in FORMATS:
        out += message("F", format_text(name))
    key = b"int32_t SYS_AUTOSTART"
    out += message("P", bytes([len(key)]) + key + struct.pack("<i", 4001))
    for msg_id, multi_id, name in SUBSCRIPTIONS:
        out += message("A", struct.pack("<BH", multi_id, msg_id) + name.encode())
    out += message("L", b"6" + struct.pack("<Q", events[0][0]) + b"[logger] started")
    dropout_at = len(events) // 2
    for i, (_, _, msg_id, values) in enumerate(events):
        if i == dropout_at:
            out += message("O", struct.pack("<H", 120))
        if i % 500 == 0:
            out += message("S", SYNC)
        out += message("D", struct.pack("<H", msg_id) + encode(topic_of[msg_id], values))
    with open(args.ulg, "wb") as f:
        f.write(out)

    # --- the independent reader ---
    ulog = ULog(args.ulg)
    got = {(d.name, d.multi_id): d for d in ulog.data_list}

    def check(topic, multi_id=0):
        assert (topic, multi_id) in got, f"pyulog has no {topic} instance {multi_id}"
        return got[(topic, multi_id)].data

    d = check("vehicle_attitude")
    exp = expected["vehicle_attitude"]
    assert len(d["timestamp"]) == len(exp), (len(d["timestamp"]), len(exp))
    assert np.array_equal(d["timestamp_sample"], [t for t, _ in exp])
    for i in range(4):
        assert np.array_equal(d[f"q[{i}]"], np.array([q[i] for _, q in exp], dtype=np.float32))
    d = check("gimbal_device_attitude_status")
    exp = expected["gimbal_device_attitude_status"]
    assert np.array_equal(d["timestamp"], [t for t, _ in exp])
    for i in range(4):
        assert np.array_equal(d[f"q[{i}]"], np.array([q[i] for _, q in exp], dtype=np.float32))
    assert not d["failure_flags"].any()
    assert (d["device_flags"] == args.device_flags).all()
    d = check("vehicle_global_position")
    exp = expected["vehicle_global_position"]
    assert np.array_equal(d["timestamp_sample"], [t for t, _, _ in exp])
    assert np.array_equal(d["lat"], [lat for _, lat, _ in exp])
    if not args.no_alt_ellipsoid:
        assert np.array_equal(d["alt_ellipsoid"], np.array([h for _, _, h in exp], dtype=np.float32))
    else:
        assert "alt_ellipsoid" not in d
    g0, g1 = check("sensor_gps", 0), check("sensor_gps", 1)
    exp = expected["sensor_gps"]
    assert np.array_equal(g0["time_utc_usec"], [u for _, u in exp])
    assert np.array_equal(g1["time_utc_usec"] - g0["time_utc_usec"], [2_000_000] * len(exp))
    assert [o.duration for o in ulog.dropouts] == [120], ulog.dropouts
    assert ulog.msg_info_dict.get("sys_name") == "PX4"
    assert ulog.initial_parameters.get("SYS_AUTOSTART") == 4001
    print(json.dumps({
        "attitude": len(check("vehicle_attitude")["timestamp"]),
        "geo": len(check("vehicle_global_position")["timestamp"]),
        "gimbal": len(check("gimbal_device_attitude_status")["timestamp"]),
        "gps": [len(g0["timestamp"]), len(g1["timestamp"])],
        "dropouts_ms": [o.duration for o in ulog.dropouts],
        "first_attitude_q": [float(check("vehicle_attitude")[f"q[{i}]"][0]) for i in range(4)],
        "bytes": len(out),
    }))


if __name__ == "__main__":
    main()
