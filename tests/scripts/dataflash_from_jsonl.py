#!/usr/bin/env python3
"""Writes an ArduPilot DataFlash log (.bin) of one vehicle from a log format v1 JSONL file,
then reads it back with pymavlink's DFReader and asserts it holds what was written.

The format is implemented here from ArduPilot's LogStructure.h (no boresight code): every
message is 0xA3 0x95, the id, then the payload laid out by its FMT (FMT itself first), with
FMTU/MULT/UNIT giving units and multipliers. Written, as current ArduPilot writes them:

  ATT  QffffffB        TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw,AEKF (deg)
  POS  QLLfff          TimeUS,Lat,Lng,Alt (AMSL),RelHomeAlt,RelOriginAlt
  GPS  QBBIHBcLLeffffB TimeUS,I,Status,GMS,GWk,... two instances, plus one record without a fix
  GPA  QBCCCCfBIHfHHfq TimeUS,I,VDop,HAcc,VAcc,...
  MNT  QBfffffffff     TimeUS,I,DRoll,Roll,DPitch,Pitch,DYawB,YawB,DYawE,YawE,Dist

MNT is composed from the JSONL's joint gimbal angles and attitude as ArduPilot composes it
for a gimbal whose pod is aligned with the body: R_cam_ned = R_cam_pod . R_body_ned (the
attitude slerped at the gimbal stamp); Roll, Pitch, YawE are its 3-2-1 angles and
YawB = wrap_180(YawE - vehicle yaw) (AP_Mount_Backend::write_log).

With --mnt-horizon the JSONL's gimbal angles are a horizon-stabilised gimbal's (3-2-1 of
R_cam_G, G level + the vehicle's heading: tests/scripts/horizon_from_jsonl.py): Roll, Pitch
and YawB are written as they are and YawE = wrap_180(YawB + vehicle yaw).

usage: dataflash_from_jsonl.py IN.jsonl VEHICLE OUT.bin --undulations N.json [--no-pos]
                               [--mnt-horizon]
  N.json: {"<geo stamp_ns>": EGM96 undulation in m} for the vehicle's geo fixes (the AMSL
  heights ArduPilot logs are the ellipsoidal heights minus it).
Prints a JSON summary of what DFReader read back.
"""

import argparse
import json
import math
import struct
import sys

HEAD = b"\xa3\x95"
GPS_EPOCH_UNIX_S = 315_964_800
WEEK_MS = 604_800_000

# ArduPilot's format characters: struct code and size.
STRUCT = {
    "b": "b", "B": "B", "h": "h", "H": "H", "i": "i", "I": "I", "f": "f", "d": "d",
    "n": "4s", "N": "16s", "Z": "64s", "c": "h", "C": "H", "e": "i", "E": "I",
    "L": "i", "M": "B", "q": "q", "Q": "Q", "a": "64s",
}

# id: (name, format, columns, units, multipliers)
TYPES = {
    128: ("FMT", "BBnNZ", "Type,Length,Name,Format,Columns", None, None),
    100: ("UNIT", "QbZ", "TimeUS,Id,Label", "s--", "F--"),
    101: ("MULT", "Qbd", "TimeUS,Id,Mult", "s--", "F--"),
    102: ("FMTU", "QBNN", "TimeUS,FmtType,UnitIds,MultIds", "s---", "F---"),
    10: ("ATT", "QffffffB", "TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw,AEKF",
         "sddddhh-", "F000000-"),
    11: ("POS", "QLLfff", "TimeUS,Lat,Lng,Alt,RelHomeAlt,RelOriginAlt", "sDUmmm", "FGG000"),
    12: ("GPS", "QBBIHBcLLeffffB",
         "TimeUS,I,Status,GMS,GWk,NSats,HDop,Lat,Lng,Alt,Spd,GCrs,VZ,Yaw,U",
         "s#-s-S-DUmnhnh-", "F--C-0BGGB000--"),
    13: ("GPA", "QBCCCCfBIHfHHfq",
         "TimeUS,I,VDop,HAcc,VAcc,SAcc,YAcc,VV,SMS,Delta,Und,RFU,RFD,lag,C",
         "s#mmmnd-ssm--ss", "F-BBBB0-CC0--0F"),
    14: ("MNT", "QBfffffffff", "TimeUS,I,DRoll,Roll,DPitch,Pitch,DYawB,YawB,DYawE,YawE,Dist",
         "s#ddddddddm", "F---------0"),
}
UNITS = {"-": "", "#": "instance", "d": "deg", "h": "degheading", "D": "deglatitude",
         "U": "deglongitude", "m": "m", "n": "m/s", "s": "s", "S": "satellites"}
MULTS = {"-": 0.0, "?": 1.0, "0": 1e0, "B": 1e-2, "C": 1e-3, "F": 1e-6, "G": 1e-7}


def struct_of(fmt):
    return "<" + "".join(STRUCT[c] for c in fmt)


def message(type_id, *values):
    name, fmt, *_ = TYPES[type_id]
    return HEAD + bytes([type_id]) + struct.pack(struct_of(fmt), *values)


def fmt_message(type_id):
    name, fmt, cols, *_ = TYPES[type_id]
    length = 3 + struct.calcsize(struct_of(fmt))
    return message(128, type_id, length, name.encode(), fmt.encode(), cols.encode())


# --- rotations, MODEL.md's conventions: R_child_parent = Rx(roll) Ry(pitch) Rz(yaw) ---

def matmul(a, b):
    return [[sum(a[i][k] * b[k][j] for k in range(3)) for j in range(3)] for i in range(3)]


def transpose(a):
    return [[a[j][i] for j in range(3)] for i in range(3)]


def euler_to_matrix(yaw, pitch, roll):
    cy, sy, cp, sp, cr, sr = (math.cos(yaw), math.sin(yaw), math.cos(pitch),
                              math.sin(pitch), math.cos(roll), math.sin(roll))
    rz = [[cy, sy, 0], [-sy, cy, 0], [0, 0, 1]]
    ry = [[cp, 0, -sp], [0, 1, 0], [sp, 0, cp]]
    rx = [[1, 0, 0], [0, cr, sr], [0, -sr, cr]]
    return matmul(rx, matmul(ry, rz))


def matrix_to_euler(m):
    return (math.atan2(m[0][1], m[0][0]), -math.asin(max(-1.0, min(1.0, m[0][2]))),
            math.atan2(m[1][2], m[2][2]))


def matrix_to_quat(m):
    # Quaternion (w, x, y, z) of a rotation matrix (Shepperd's method).
    t = m[0][0] + m[1][1] + m[2][2]
    if t > 0:
        s = math.sqrt(t + 1.0) * 2
        return ((s / 4), (m[2][1] - m[1][2]) / s, (m[0][2] - m[2][0]) / s, (m[1][0] - m[0][1]) / s)
    if m[0][0] > m[1][1] and m[0][0] > m[2][2]:
        s = math.sqrt(1.0 + m[0][0] - m[1][1] - m[2][2]) * 2
        return ((m[2][1] - m[1][2]) / s, s / 4, (m[0][1] + m[1][0]) / s, (m[0][2] + m[2][0]) / s)
    if m[1][1] > m[2][2]:
        s = math.sqrt(1.0 + m[1][1] - m[0][0] - m[2][2]) * 2
        return ((m[0][2] - m[2][0]) / s, (m[0][1] + m[1][0]) / s, s / 4, (m[1][2] + m[2][1]) / s)
    s = math.sqrt(1.0 + m[2][2] - m[0][0] - m[1][1]) * 2
    return ((m[1][0] - m[0][1]) / s, (m[0][2] + m[2][0]) / s, (m[1][2] + m[2][1]) / s, s / 4)


def quat_to_matrix(q):
    w, x, y, z = q
    return [[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]]


def slerp(q0, q1, f):
    dot = sum(a * b for a, b in zip(q0, q1))
    if dot < 0:
        q1, dot = tuple(-c for c in q1), -dot
    if dot > 1 - 1e-12:
        return q0
    theta = math.acos(min(1.0, dot))
    s0, s1 = math.sin((1 - f) * theta) / math.sin(theta), math.sin(f * theta) / math.sin(theta)
    return tuple(s0 * a + s1 * b for a, b in zip(q0, q1))


def wrap_180(deg):
    d = math.fmod(deg + 180.0, 360.0)
    if d < 0:
        d += 360.0
    return d - 180.0


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("jsonl")
    ap.add_argument("vehicle")
    ap.add_argument("out")
    ap.add_argument("--undulations", required=True)
    ap.add_argument("--no-pos", action="store_true")
    ap.add_argument("--mnt-horizon", action="store_true")
    args = ap.parse_args()

    with open(args.undulations) as f:
        undulation = {int(k): v for k, v in json.load(f).items()}
    att, geo, gim = [], [], []
    with open(args.jsonl) as f:
        for line in f:
            if not line.strip():
                continue
            m = json.loads(line)
            if m.get("vehicle") != args.vehicle:
                continue
            {"attitude": att, "geo": geo, "gimbal": gim}.get(m["type"], []).append(m)
    for s in (att, geo, gim):
        s.sort(key=lambda m: m["stamp_ns"])
    first = min(s[0]["stamp_ns"] for s in (att, geo, gim) if s)
    # The autopilot booted 30 s before the first sample, on a whole millisecond of GNSS time.
    boot_ns = (first // 1_000_000) * 1_000_000 - 30_000_000_000

    def us(stamp_ns):
        return (stamp_ns - boot_ns + 500) // 1000

    def week_ms(stamp_ns):
        ms = stamp_ns // 1_000_000 - GPS_EPOCH_UNIX_S * 1000
        return ms // WEEK_MS, ms % WEEK_MS

    rows = []  # (stamp, order, bytes)
    att_q = [(a["stamp_ns"], matrix_to_quat(euler_to_matrix(a["yaw_rad"], a["pitch_rad"], a["roll_rad"])), a)
             for a in att]
    for a in att:
        r, p, y = (math.degrees(a[k]) for k in ("roll_rad", "pitch_rad", "yaw_rad"))
        rows.append((a["stamp_ns"], 0, message(10, us(a["stamp_ns"]), r, r, p, p, y % 360.0, y % 360.0, 3)))
    rows.append((boot_ns + 1_000_000_000, 1, message(12, 1_000_000, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0.0, 0.0, 0.0, 0.0, 0)))
    for g in geo:
        t = g["stamp_ns"]
        amsl = g["alt_m"] - undulation[t]
        wk, ms = week_ms(t)
        lat, lon = round(g["lat_deg"] * 1e7), round(g["lon_deg"] * 1e7)
        if not args.no_pos:
            rows.append((t, 1, message(11, us(t), lat, lon, amsl, 0.0, 0.0)))
        h_acc, v_acc = g.get("h_acc_m"), g.get("v_acc_m")
        # GPS then GPA per instance, as AP_GPS writes them.
        for inst, dlat in ((0, 0), (1, 100_000)):
            rows.append((t, 2 + 2 * inst, message(12, us(t), inst, 3, ms, wk, 12, 90, lat + dlat, lon,
                                              round(amsl * 100), 25.0, 0.0, 0.0, 0.0, 1)))
            rows.append((t, 3 + 2 * inst, message(
                13, us(t), inst, 120,
                round(h_acc * 100) if h_acc is not None else 0,
                round(v_acc * 100) if v_acc is not None else 0,
                30, 0.0, 1, (t - boot_ns) // 1_000_000, 200, 0.0, 0, 0, 0.0, 0)))
    written_mnt = []
    j = 0
    for g in gim:
        t = g["stamp_ns"]
        while j + 1 < len(att_q) and att_q[j + 1][0] < t:
            j += 1
        if not att_q or j + 1 >= len(att_q) or not (att_q[j][0] <= t <= att_q[j + 1][0]):
            continue
        (t0, q0, _), (t1, q1, _) = att_q[j], att_q[j + 1]
        q = slerp(q0, q1, (t - t0) / (t1 - t0) if t1 > t0 else 0.0)
        body_ned = quat_to_matrix(q)
        vehicle_yaw = math.degrees(matrix_to_euler(body_ned)[0])
        if args.mnt_horizon:
            yaw_b, pitch, roll = (math.degrees(g[k]) for k in ("yaw_rad", "pitch_rad", "roll_rad"))
            yaw_e = wrap_180(yaw_b + vehicle_yaw)
        else:
            cam_ned = matmul(euler_to_matrix(g["yaw_rad"], g["pitch_rad"], g["roll_rad"]), body_ned)
            yaw_e, pitch, roll = (math.degrees(v) for v in matrix_to_euler(cam_ned))
            yaw_b = wrap_180(yaw_e - vehicle_yaw)
        rows.append((t, 6, message(14, us(t), 0, roll, roll, pitch, pitch, yaw_b, yaw_b, yaw_e, yaw_e, float("nan"))))
        # A second mount, which the reader must leave alone.
        rows.append((t, 7, message(14, us(t), 1, 0.0, 10.0, 0.0, -20.0, 0.0, 30.0, 0.0, 40.0, float("nan"))))
        written_mnt.append((roll, pitch, yaw_b, yaw_e))
    rows.sort(key=lambda r: (r[0], r[1]))

    with open(args.out, "wb") as out:
        for type_id in [128] + [k for k in TYPES if k != 128]:
            out.write(fmt_message(type_id))
        for i, (k, label) in enumerate(UNITS.items()):
            out.write(message(100, 0, ord(k), label.encode()))
        for k, v in MULTS.items():
            out.write(message(101, 0, ord(k), v))
        for type_id, (_, _, _, units, mults) in TYPES.items():
            if units:
                out.write(message(102, 0, type_id, units.encode(), mults.encode()))
        for _, _, b in rows:
            out.write(b)

    check(args, att, geo, written_mnt, undulation)


def check(args, att, geo, written_mnt, undulation):
    """Reads the file back with pymavlink's DFReader and asserts the values written."""
    from pymavlink import DFReader

    log = DFReader.DFReader_binary(args.out, zero_time_base=True)
    counts = {}
    atts, poss, gps0, mnt0 = [], [], [], []
    while True:
        m = log.recv_msg()
        if m is None:
            break
        t = m.get_type()
        counts[t] = counts.get(t, 0) + 1
        if t == "ATT":
            atts.append((m.Roll, m.Pitch, m.Yaw))
        elif t == "POS":
            poss.append((m.Lat, m.Lng, m.Alt))
        elif t == "GPS" and m.I == 0 and m.Status >= 3:
            gps0.append((m.GWk, m.GMS, m.Lat, m.Lng, m.Alt))
        elif t == "MNT" and m.I == 0:
            mnt0.append((m.Roll, m.Pitch, m.YawB, m.YawE))
    assert counts.get("ATT", 0) == len(att), counts
    assert len(gps0) == len(geo), (len(gps0), len(geo))
    assert len(mnt0) == len(written_mnt), (len(mnt0), len(written_mnt))
    assert counts.get("POS", 0) == (0 if args.no_pos else len(geo))
    for (roll, pitch, yaw), a in zip(atts, att):
        assert abs(roll - math.degrees(a["roll_rad"])) < 1e-4, (roll, a)
        assert abs(pitch - math.degrees(a["pitch_rad"])) < 1e-4, (pitch, a)
        assert abs(wrap_180(yaw - math.degrees(a["yaw_rad"]))) < 1e-4, (yaw, a)
    for (lat, lon, alt), g in zip(poss, geo):
        assert abs(lat - g["lat_deg"]) < 1e-7 and abs(lon - g["lon_deg"]) < 1e-7, (lat, lon, g)
        assert abs(alt - (g["alt_m"] - undulation[g["stamp_ns"]])) < 1e-3, (alt, g)
    for (wk, ms, lat, lon, alt), g in zip(gps0, geo):
        gnss_ms = GPS_EPOCH_UNIX_S * 1000 + wk * WEEK_MS + ms
        assert gnss_ms == g["stamp_ns"] // 1_000_000, (wk, ms, g)
        assert abs(alt - (g["alt_m"] - undulation[g["stamp_ns"]])) < 0.006, (alt, g)
    for got, want in zip(mnt0, written_mnt):
        assert all(abs(g - w) < 1e-4 for g, w in zip(got, want)), (got, want)
    json.dump({"counts": counts, "mnt": len(mnt0), "gps0": len(gps0)}, sys.stdout)
    print()


if __name__ == "__main__":
    main()
