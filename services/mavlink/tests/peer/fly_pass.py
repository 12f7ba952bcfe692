#!/usr/bin/env python3
"""An independent MAVLink peer: flies a simulated calibration pass from a known truth.

It shares no code with boresight: its own rotation, quaternion and WGS84 arithmetic, and
pymavlink for the wire. System 1 is the UAV (autopilot, three gimbal devices that report
the same camera in the three ways GIMBAL_DEVICE_ATTITUDE_STATUS allows, a tracker);
system 2 is a ground vehicle driving past, the cooperative target.

  fly_pass.py --tlog OUT.tlog --truth OUT.json      write a telemetry log (+ the truth)
  fly_pass.py --udp PORT [--speed X] [--duration S] [--linger S] [--received OUT.jsonl]
      fly live to 127.0.0.1:PORT (a bridge listening with udpin), starting now
  fly_pass.py --tcp-listen PORT ...                 the same as a TCP server (one client)
  fly_pass.py --serial-pty ...                      the same over a pseudo-terminal (a serial
      line: the path of its far end is printed; the clocks start when the bridge first sends)
  fly_pass.py ... --sign-key HEX                    live, MAVLink 2 signed both ways (pymavlink's
      signing): every frame sent is signed, only signed frames from the bridge are taken

Live, every clock (boot times, SYSTEM_TIME, GPS time, receipt) is the wall clock from the
start; with --speed X the motion runs X times faster than the clocks (velocities scaled
to match), so a 150 s pass takes 150/X s. After --duration the target parks where it is
(truth "linger") and the UAV flies on for --linger seconds, still sending and tracking.
Everything received back is decoded and written to --received (JSON lines, flushed per
message); each GIMBAL_MANAGER_SET_PITCHYAW is judged with this script's own forward model
at the true state when it arrives: how far the commanded optical axis is from the parked
target, and how far the first command that gimbal received would be by then.

Conventions are those of boresight's MODEL.md: R_child_parent = Rx(roll) Ry(pitch)
Rz(yaw) (frame rotations), a MAVLink quaternion is R_parent_child.
"""

import argparse
import json
import math
import os
import random
import select
import socket
import struct
import sys
import threading
import time
import tty

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mav  # noqa: E402

# ---------------------------------------------------------------- the truth
T0_S = 1_780_000_000.0  # UTC of the pass start
DURATION_S = 150.0
UAV_BOOT_BEFORE_S = 200.0  # the UAV autopilot booted this long before T0
TARGET_BOOT_BEFORE_S = 1000.0  # the target's autopilot, on its own clock
LAT0_DEG, LON0_DEG = 31.46, 104.68  # the target's start
TARGET_H_M = 480.0  # ellipsoidal height of the target antenna
# The receivers' geoid (what their MSL altitudes are against): EGM96 near the start,
# −42.03 m, rising 2 cm per km northwards. A bridge that adds back a different geoid to a
# system without GPS_RAW_INT puts that system's height off by the difference.
GEOID_N0_M = -42.03
GEOID_SLOPE_PER_M = 2e-5
MOUNT_ERROR_DEG = (2.0, -1.5, 0.8)  # R_pod_body yaw, pitch, roll (the unknown)
EARTH_REF_ERROR_DEG = (1.2, 0.4, -0.3)  # earth-frame gimbal: its reference error
VEHICLE_REF_ERROR_DEG = (-0.9, 0.25, 0.35)  # vehicle-frame gimbal: its reference error
LEVER_ARM_BODY_M = (0.6, 0.1, 0.35)
CAMERA = {
    "focal_length_m": 0.025,
    "pixel_pitch_m": [2.9e-6, 2.9e-6],
    "resolution_px": [1920, 1080],
    "principal_point_px": [959.5, 539.5],
}
TRACK_LATENCY_S = 0.05  # exposure to status, as the tracker's integrator documents it
UAV, TARGET = 1, 2
AUTOPILOT, GIMBAL_JOINT, GIMBAL_EARTH, GIMBAL_VEHICLE, TRACKER = 1, 154, 155, 156, 100

# Noise (1σ) and link behaviour.
ATT_NOISE_DEG = 0.01
ENC_NOISE_DEG = 0.01
PIXEL_NOISE_PX = 0.3
GNSS_NOISE_H_M, GNSS_NOISE_V_M = 0.05, 0.08
LINK_LATENCY_S = (0.005, 0.025)  # uniform, telemetry
TRACK_JITTER_S = 0.004  # uniform on top of TRACK_LATENCY_S

# WGS84
A_M = 6378137.0
F = 1 / 298.257223563
E2 = F * (2 - F)


# ---------------------------------------------------------------- arithmetic
def rz(a):
    c, s = math.cos(a), math.sin(a)
    return [[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]]


def ry(a):
    c, s = math.cos(a), math.sin(a)
    return [[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]]


def rx(a):
    c, s = math.cos(a), math.sin(a)
    return [[1.0, 0.0, 0.0], [0.0, c, s], [0.0, -s, c]]


def mm(a, b):
    return [[sum(a[i][k] * b[k][j] for k in range(3)) for j in range(3)] for i in range(3)]


def mv(a, v):
    return [sum(a[i][k] * v[k] for k in range(3)) for i in range(3)]


def tr(a):
    return [[a[j][i] for j in range(3)] for i in range(3)]


def euler(yaw, pitch, roll):
    """R_child_parent of 3-2-1 angles (radians)."""
    return mm(rx(roll), mm(ry(pitch), rz(yaw)))


def euler_deg(angles):
    return euler(*[math.radians(a) for a in angles])


def to_euler(r):
    return (math.atan2(r[0][1], r[0][0]), -math.asin(max(-1.0, min(1.0, r[0][2]))),
            math.atan2(r[1][2], r[2][2]))


def quat_of(parent_from_child):
    """Hamilton quaternion [w, x, y, z] of an active rotation matrix (Shepperd)."""
    m = parent_from_child
    t = m[0][0] + m[1][1] + m[2][2]
    if t > 0:
        s = math.sqrt(t + 1.0) * 2
        q = [0.25 * s, (m[2][1] - m[1][2]) / s, (m[0][2] - m[2][0]) / s, (m[1][0] - m[0][1]) / s]
    elif m[0][0] > m[1][1] and m[0][0] > m[2][2]:
        s = math.sqrt(1.0 + m[0][0] - m[1][1] - m[2][2]) * 2
        q = [(m[2][1] - m[1][2]) / s, 0.25 * s, (m[0][1] + m[1][0]) / s, (m[0][2] + m[2][0]) / s]
    elif m[1][1] > m[2][2]:
        s = math.sqrt(1.0 + m[1][1] - m[0][0] - m[2][2]) * 2
        q = [(m[0][2] - m[2][0]) / s, (m[0][1] + m[1][0]) / s, 0.25 * s, (m[1][2] + m[2][1]) / s]
    else:
        s = math.sqrt(1.0 + m[2][2] - m[0][0] - m[1][1]) * 2
        q = [(m[1][0] - m[0][1]) / s, (m[0][2] + m[2][0]) / s, (m[1][2] + m[2][1]) / s, 0.25 * s]
    if q[0] < 0:
        q = [-c for c in q]
    return q


def ecef(lat, lon, h):
    n = A_M / math.sqrt(1 - E2 * math.sin(lat) ** 2)
    return [(n + h) * math.cos(lat) * math.cos(lon), (n + h) * math.cos(lat) * math.sin(lon),
            (n * (1 - E2) + h) * math.sin(lat)]


def ned_from_ecef(lat, lon):
    sl, cl, so, co = math.sin(lat), math.cos(lat), math.sin(lon), math.cos(lon)
    return [[-sl * co, -sl * so, cl], [-so, co, 0.0], [-cl * co, -cl * so, -sl]]


def local_to_geodetic(n_m, e_m, h_m):
    """Truth positions are defined by this map (its approximation does not matter: the
    line of sight below is computed exactly from the geodetic coordinates it gives)."""
    lat0 = math.radians(LAT0_DEG)
    m_rad = A_M * (1 - E2) / (1 - E2 * math.sin(lat0) ** 2) ** 1.5
    n_rad = A_M / math.sqrt(1 - E2 * math.sin(lat0) ** 2)
    return (lat0 + n_m / m_rad, math.radians(LON0_DEG) + e_m / (n_rad * math.cos(lat0)), h_m)


def geoid_n(north_m):
    return GEOID_N0_M + GEOID_SLOPE_PER_M * north_m


# ---------------------------------------------------------------- the flight
W = 2 * math.pi / 300.0  # figure-eight angular rate


def uav_state(t):
    """Local NED position (m), velocity (m/s) and attitude (rad) of the UAV at t."""
    n = 2200.0 + 1400.0 * math.sin(W * t)
    e = 900.0 * math.sin(2 * W * t)
    h = TARGET_H_M + 650.0 + 120.0 * math.sin(1.5 * W * t)
    vn, ve = 1400.0 * W * math.cos(W * t), 1800.0 * W * math.cos(2 * W * t)
    vu = 180.0 * W * math.cos(1.5 * W * t)
    an, ae = -1400.0 * W * W * math.sin(W * t), -3600.0 * W * W * math.sin(2 * W * t)
    speed = math.hypot(vn, ve)
    yaw = math.atan2(ve, vn) + math.radians(1.5) * math.sin(0.3 * t)  # + sideslip
    turn_rate = (vn * ae - ve * an) / (speed * speed)
    roll = math.atan(speed * turn_rate / 9.80665) + math.radians(3.0) * math.sin(0.7 * t)
    pitch = math.atan2(vu, speed) + math.radians(2.0) + math.radians(2.0) * math.sin(0.5 * t)
    return (n, e, h), (vn, ve, -vu), (yaw, pitch, roll)


def target_state(t):
    return (1.0 * t, 3.0 * t, TARGET_H_M), (1.0, 3.0, 0.0)


def line_of_sight_ned(uav_local, target_local):
    la, lo, h = local_to_geodetic(*uav_local)
    lt, lot, ht = local_to_geodetic(*target_local)
    a, b = ecef(la, lo, h), ecef(lt, lot, ht)
    return mv(ned_from_ecef(la, lo), [b[i] - a[i] for i in range(3)])


def unit(v):
    n = math.sqrt(sum(c * c for c in v))
    return [c / n for c in v]


# ---------------------------------------------------------------- packets
class Sender:
    """One pymavlink encoder per (system, component): each keeps its own sequence."""

    def __init__(self):
        self.links = {}

    def pack(self, sysid, compid, msg):
        link = self.links.get((sysid, compid))
        if link is None:
            link = mav.MAVLink(None, srcSystem=sysid, srcComponent=compid)
            self.links[(sysid, compid)] = link
        return msg.pack(link)


# MAVLink 2 signing timestamps count 10 µs since 2015-01-01 00:00 UTC.
SIGNING_EPOCH_S = 1420070400


def signing_now():
    return int((time.time() - SIGNING_EPOCH_S) * 100000)


class Resigner:
    """Signs each frame as it goes out (a link's signing timestamps must grow in the order
    frames are sent, so the pass is signed here rather than when simulated). Frames pymavlink
    cannot parse, the injected faults, go out as they are."""

    def __init__(self, key):
        self.key = key
        self.parser = mav.MAVLink(None)
        self.parser.robust_parsing = True
        self.links = {}

    def sign(self, frame):
        try:
            msgs = [m for m in (self.parser.parse_buffer(frame) or []) if m.get_type() != "BAD_DATA"]
        except Exception:
            return frame
        if len(msgs) != 1:
            return frame
        m = msgs[0]
        key = (m.get_srcSystem(), m.get_srcComponent())
        link = self.links.get(key)
        if link is None:
            link = mav.MAVLink(None, srcSystem=key[0], srcComponent=key[1])
            link.signing.secret_key = self.key
            link.signing.sign_outgoing = True
            link.signing.link_id = 1
            link.signing.timestamp = signing_now()
            self.links[key] = link
        link.seq = m.get_seq()
        return m.pack(link)


def boot_ms(t, before_s):
    return int(math.floor((t + before_s) * 1000.0))


def simulate(seed, faults, t0_s=T0_S, speed=1.0, duration_s=DURATION_S, linger_s=0.0,
             timesync_requests=False):
    """Packets of a pass: physics at simulation time t, every clock at t0 + t / speed.
    After duration_s the target parks and the UAV flies on for linger_s more seconds. Live, the
    UAV's autopilot also asks for TIMESYNC once a second, as PX4 asks an onboard computer."""
    rng = random.Random(seed)
    sender = Sender()
    enc = mav.MAVLink(None)  # message constructors only
    packets = []  # (receipt_s, bytes)
    counts = {"nan_attitude": 0, "bad_latitude": 0, "crc_corrupted": 0,
              "unknown_message": 0, "garbage_runs": 0, "tracks": 0}

    def wall(t_s):
        return t0_s + t_s / speed

    def send(t_s, sysid, compid, msg, latency=None):
        lat = rng.uniform(*LINK_LATENCY_S) if latency is None else latency
        packets.append([wall(t_s) + lat, sender.pack(sysid, compid, msg)])

    def boot(t_s, before_s):
        return int(math.floor((t_s / speed + before_s) * 1000.0))

    mount = euler_deg(MOUNT_ERROR_DEG)
    e_earth = euler_deg(EARTH_REF_ERROR_DEG)
    e_vehicle = euler_deg(VEHICLE_REF_ERROR_DEG)
    noisy = lambda deg: math.radians(rng.gauss(0.0, deg))  # noqa: E731

    steps = int(round((duration_s + linger_s) * 1000))
    for ms in range(0, steps, 10):  # a 100 Hz master clock
        t = ms / 1000.0  # clocks
        parked = t > duration_s  # the target stops after the pass; the UAV flies on
        faults_now = faults and not parked
        uav_local, uav_vel, (yaw, pitch, roll) = uav_state(t)
        tgt_local, tgt_vel = target_state(min(t, duration_s))
        uav_vel = [v * speed for v in uav_vel]
        tgt_vel = [(0.0 if parked else v * speed) for v in tgt_vel]
        body_from_ned = euler(yaw, pitch, roll)
        # The gimbal servo keeps the target near the image centre, with a small lag.
        l_ned = line_of_sight_ned(uav_local, tgt_local)
        l_body = mv(body_from_ned, l_ned)
        l_body = unit([l_body[i] - LEVER_ARM_BODY_M[i] for i in range(3)])
        p_pod = mv(mount, l_body)
        g_yaw = math.atan2(p_pod[1], p_pod[0]) + math.radians(0.4) * math.sin(1.3 * t)
        g_pitch = (math.atan2(-p_pod[2], math.hypot(p_pod[0], p_pod[1]))
                   + math.radians(0.3) * math.cos(1.1 * t))
        cam_from_pod = euler(g_yaw, g_pitch, 0.0)
        cam_from_ned = mm(cam_from_pod, mm(mount, body_from_ned))
        bms = boot(t, UAV_BOOT_BEFORE_S)

        if ms % 20 == 0:  # attitude at 50 Hz, both messages as PX4 sends them
            y, p, r = yaw + noisy(ATT_NOISE_DEG), pitch + noisy(ATT_NOISE_DEG), roll + noisy(ATT_NOISE_DEG)
            q = quat_of(tr(euler(y, p, r)))
            if faults_now and ms % 7000 == 3000:
                q = [float("nan")] * 4
                counts["nan_attitude"] += 1
            send(t, UAV, AUTOPILOT, enc.attitude_quaternion_encode(bms, *q, 0.0, 0.0, 0.0))
            send(t, UAV, AUTOPILOT, enc.attitude_encode(bms, r, p, y, 0.0, 0.0, 0.0))
            # Three gimbal devices report the same camera, one in each way.
            enc_noise = euler(noisy(ENC_NOISE_DEG), noisy(ENC_NOISE_DEG), noisy(ENC_NOISE_DEG))
            cam_from_pod_meas = mm(enc_noise, cam_from_pod)
            send(t, UAV, GIMBAL_JOINT, enc.gimbal_device_attitude_status_encode(
                0, 0, bms, 0, quat_of(tr(cam_from_pod_meas)), 0.0, 0.0, 0.0, 0,
                float("nan"), float("nan"), 0))
            # Earth frame: R_G_ned = E_earth, so R_cam_G = R_cam_ned · E_earthᵀ.
            cam_from_g = mm(enc_noise, mm(cam_from_ned, tr(e_earth)))
            flags = mav.GIMBAL_DEVICE_FLAGS_ROLL_LOCK | mav.GIMBAL_DEVICE_FLAGS_PITCH_LOCK | \
                mav.GIMBAL_DEVICE_FLAGS_YAW_LOCK | mav.GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME
            send(t, UAV, GIMBAL_EARTH, enc.gimbal_device_attitude_status_encode(
                0, 0, bms, flags, quat_of(tr(cam_from_g)), 0.0, 0.0, 0.0, 0, yaw, 0.0, 0))
            # Vehicle frame: R_G_ned = E_vehicle · Rz(vehicle yaw).
            cam_from_g = mm(enc_noise, mm(cam_from_ned, tr(mm(e_vehicle, rz(yaw)))))
            flags = mav.GIMBAL_DEVICE_FLAGS_ROLL_LOCK | mav.GIMBAL_DEVICE_FLAGS_PITCH_LOCK | \
                mav.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME
            send(t, UAV, GIMBAL_VEHICLE, enc.gimbal_device_attitude_status_encode(
                0, 0, bms, flags, quat_of(tr(cam_from_g)), 0.0, 0.0, 0.0, 0, yaw, 0.0, 0))

        if ms % 200 == 0:  # GNSS at 5 Hz, own and target
            for sysid, local, vel, before, with_raw in (
                    (UAV, uav_local, uav_vel, UAV_BOOT_BEFORE_S, True),
                    (TARGET, tgt_local, tgt_vel, TARGET_BOOT_BEFORE_S, False)):
                n_m = local[0] + rng.gauss(0, GNSS_NOISE_H_M)
                e_m = local[1] + rng.gauss(0, GNSS_NOISE_H_M)
                h_m = local[2] + rng.gauss(0, GNSS_NOISE_V_M)
                la, lo, h = local_to_geodetic(n_m, e_m, h_m)
                msl_mm = int(round((h - geoid_n(local[0])) * 1000))
                lat_e7, lon_e7 = int(round(math.degrees(la) * 1e7)), int(round(math.degrees(lo) * 1e7))
                if faults_now and sysid == TARGET and ms % 15000 == 7400:
                    lat_e7 = 950_000_000  # 95°: must be dropped, never forwarded
                    counts["bad_latitude"] += 1
                bt = boot(t, before)
                send(t, sysid, AUTOPILOT, enc.global_position_int_encode(
                    bt, lat_e7, lon_e7, msl_mm, 0, *[int(round(v * 100)) for v in vel], 65535))
                if with_raw:
                    send(t, sysid, AUTOPILOT, enc.gps_raw_int_encode(
                        int(wall(t) * 1e6), 6, lat_e7, lon_e7, msl_mm, 80, 120, 0, 0, 18,
                        int(round(h * 1000)), 50, 80, 50, 0, 0))

        if timesync_requests and ms % 1000 == 500:
            # ts1: the autopilot's boot clock, ns, at the moment it is sent (no latency
            # drawn, so the random stream is that of a tlog run).
            boot_ns = int(round((t / speed + UAV_BOOT_BEFORE_S) * 1e9))
            send(t, UAV, AUTOPILOT, enc.timesync_encode(0, boot_ns), latency=0.0)

        if ms % 1000 == 0:
            send(t, UAV, AUTOPILOT, enc.system_time_encode(int(round(wall(t) * 1e6)), bms))
            for sysid in (UAV, TARGET):
                send(t, sysid, AUTOPILOT, enc.heartbeat_encode(1, 8, 0, 0, 4, 3))

        if ms % 30 == 0:  # 33 Hz tracker frames, exposed at t
            u = CAMERA["principal_point_px"][0]
            v = CAMERA["principal_point_px"][1]
            # The true ray from the pod centre (= the optical centre), into the camera.
            ray_cam = mv(cam_from_pod, p_pod)
            scale = CAMERA["focal_length_m"] / CAMERA["pixel_pitch_m"][0]
            u += scale * ray_cam[1] / ray_cam[0] + rng.gauss(0, PIXEL_NOISE_PX)
            v += scale * ray_cam[2] / ray_cam[0] + rng.gauss(0, PIXEL_NOISE_PX)
            w, hgt = CAMERA["resolution_px"]
            x, y = (u + 0.5) / w, (v + 0.5) / hgt
            status = mav.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE
            send(t, UAV, TRACKER, enc.camera_tracking_image_status_encode(
                status, mav.CAMERA_TRACKING_MODE_POINT, mav.CAMERA_TRACKING_TARGET_DATA_IN_STATUS,
                x, y, 0.01, float("nan"), float("nan"), float("nan"), float("nan"), 0),
                latency=TRACK_LATENCY_S + rng.uniform(0, TRACK_JITTER_S))
            counts["tracks"] += 1

    packets.sort(key=lambda p: p[0])
    if faults:
        inject_faults(packets, rng, counts)
    return packets, counts


def inject_faults(packets, rng, counts):
    """Corrupt a few frames the ways links do; the reader must count and skip them."""
    if len(packets) < 40000:
        return  # a short live flight: no link faults (they need the full pass's indices)
    for i in rng.sample(range(1000, len(packets) - 1000, 97), 5):
        frame = bytearray(packets[i][1])
        frame[10 + rng.randrange(frame[1])] ^= 0x5A  # a payload byte: checksum fails
        packets[i][1] = bytes(frame)
        counts["crc_corrupted"] += 1
    for i in (2000, 9000, 21000):
        # A well-formed frame of a message id the common dialect lacks (60000).
        payload = bytes(rng.randrange(256) for _ in range(12))
        frame = bytes([0xFD, len(payload), 0, 0, 0, UAV, 42, 0x60, 0xEA, 0x00]) + payload + b"\x00\x00"
        packets.insert(i, [packets[i][0], frame])
        counts["unknown_message"] += 1
    for i in (5000, 15000, 30000):
        # Line noise between records (no timestamp, no frame), starting with a 0xFD.
        packets[i][1] = packets[i][1] + bytes([0xFD]) + bytes(rng.randrange(256) for _ in range(36))
        counts["garbage_runs"] += 1


def linger_truth(duration_s):
    """Where the target parks after the pass: the point a bridge is asked to aim at (the
    ground target's antenna, ellipsoidal height)."""
    tgt_local, _ = target_state(duration_s)
    lt, lot, ht = local_to_geodetic(*tgt_local)
    return {"target_lat_deg": math.degrees(lt), "target_lon_deg": math.degrees(lot), "target_alt_m": ht}


def judge(msg, t, duration_s):
    """Where the parked target lands for a GIMBAL_MANAGER_SET_PITCHYAW acted on at
    simulation time t, by this script's forward model: the angle between the commanded
    optical axis and the line of sight from the pod centre, and the pixel it is seen at."""
    uav_local, _, (yaw, pitch, roll) = uav_state(t)
    tgt_local, _ = target_state(min(t, duration_s))
    body_from_ned = euler(yaw, pitch, roll)
    l_body = mv(body_from_ned, line_of_sight_ned(uav_local, tgt_local))
    l_body = [l_body[i] - LEVER_ARM_BODY_M[i] for i in range(3)]
    commanded = euler(msg.yaw, msg.pitch, 0.0)
    mount = euler_deg(MOUNT_ERROR_DEG)
    if msg.gimbal_device_id in (0, GIMBAL_JOINT):  # R_cam_pod: joint angles
        cam_from_body = mm(commanded, mount)
    elif msg.gimbal_device_id == GIMBAL_EARTH:  # R_cam_G, G = E_earth · ned
        cam_from_body = mm(commanded, mm(euler_deg(EARTH_REF_ERROR_DEG), tr(body_from_ned)))
    elif msg.gimbal_device_id == GIMBAL_VEHICLE:  # G = E_vehicle · Rz(yaw) · ned
        cam_from_body = mm(commanded, mm(mm(euler_deg(VEHICLE_REF_ERROR_DEG), rz(yaw)), tr(body_from_ned)))
    else:
        return {}
    ray_cam = mv(cam_from_body, l_body)
    off = math.degrees(math.acos(max(-1.0, min(1.0, unit(ray_cam)[0]))))
    scale = CAMERA["focal_length_m"] / CAMERA["pixel_pitch_m"][0]
    pixel = [CAMERA["principal_point_px"][0] + scale * ray_cam[1] / ray_cam[0],
             CAMERA["principal_point_px"][1] + scale * ray_cam[2] / ray_cam[0]] if ray_cam[0] > 0 else None
    return {"off_axis_deg": off, "pixel": pixel}


def truth(counts, seed, t0_s=T0_S, duration_s=DURATION_S):
    return {
        "seed": seed,
        "t0_utc_s": t0_s,
        "duration_s": duration_s,
        "linger": linger_truth(duration_s),
        "uav": {"system_id": UAV, "vehicle": "uav-1"},
        "target": {"system_id": TARGET, "vehicle": "ugv-1"},
        "gimbals": {"joint_angles": GIMBAL_JOINT, "earth_frame": GIMBAL_EARTH,
                    "vehicle_frame": GIMBAL_VEHICLE},
        "tracker_component": TRACKER,
        "track_latency_s": TRACK_LATENCY_S,
        "camera": CAMERA,
        "lever_arm_body_m": list(LEVER_ARM_BODY_M),
        "mount_error_deg": list(MOUNT_ERROR_DEG),
        "earth_reference_error_deg": list(EARTH_REF_ERROR_DEG),
        "vehicle_reference_error_deg": list(VEHICLE_REF_ERROR_DEG),
        "geoid_undulation_m": GEOID_N0_M,
        "faults": counts,
    }


class Receiver:
    """Decodes what the bridge sends back and writes it to a JSON-lines file."""

    def __init__(self, path, duration_s, speed, sign_key=None):
        self.out = open(path, "w") if path else None
        self.parser = mav.MAVLink(None)
        self.parser.robust_parsing = True
        if sign_key is not None:
            # Only frames signed with the link key are taken: pymavlink refuses the rest.
            self.parser.signing.secret_key = sign_key
            self.parser.signing.allow_unsigned_callback = lambda _mav, _msg_id: False
        self.duration_s = duration_s
        self.speed = speed
        self.first_command = {}  # gimbal device id → the first command it received
        self.lock = threading.Lock()
        # Set once the clocks have started: then TIMESYNC requests are answered.
        self.t0 = None
        self.transmit = None
        self.sender = Sender()
        self.enc = mav.MAVLink(None)

    def timesync(self, m, rx_s):
        """Answers the bridge's TIMESYNC requests from both autopilots on their own boot
        clocks, as PX4 and ArduPilot do; judges the bridge's answers to the UAV's requests:
        tc1 (the bridge's UTC) against the midpoint of the round trip on this clock."""
        if self.t0 is None:
            return None
        if m.tc1 == 0:
            if self.transmit is not None:
                for sysid, before in ((UAV, UAV_BOOT_BEFORE_S), (TARGET, TARGET_BOOT_BEFORE_S)):
                    boot_ns = int(round((time.time() - self.t0 + before) * 1e9))
                    # pymavlink's dialect predates TIMESYNC's target fields: broadcast.
                    self.transmit(self.sender.pack(sysid, AUTOPILOT,
                                                   self.enc.timesync_encode(boot_ns, m.ts1)))
            return None
        sent_s = self.t0 + m.ts1 / 1e9 - UAV_BOOT_BEFORE_S
        return {"rtt_s": rx_s - sent_s, "offset_error_s": m.tc1 / 1e9 - (sent_s + rx_s) / 2}

    def feed(self, data):
        rx_s = time.time()
        try:
            msgs = self.parser.parse_buffer(data) or []
        except Exception as e:  # a bad frame must not stop the peer
            msgs = []
            print(f"peer: undecodable bytes from the bridge: {e}", file=sys.stderr)
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                continue
            # NaN ("ignore this field") is not JSON: written as null.
            fields = {k: (None if isinstance(v, float) and math.isnan(v) else v)
                      for k, v in m.to_dict().items() if k != "mavpackettype"}
            rec = {"type": m.get_type(), "system": m.get_srcSystem(), "component": m.get_srcComponent(),
                   "signed": m.get_signed(), "fields": fields}
            if m.get_type() == "GIMBAL_MANAGER_SET_PITCHYAW" and self.t0 is not None:
                t = (rx_s - self.t0) * self.speed
                rec["judged"] = judge(m, t, self.duration_s)
                first = self.first_command.setdefault(m.gimbal_device_id, m)
                # Had the gimbal kept its first command, this is where the target would be.
                rec["judged"]["first_command_off_axis_deg"] = \
                    judge(first, t, self.duration_s).get("off_axis_deg")
            if m.get_type() == "TIMESYNC":
                judged = self.timesync(m, rx_s)
                if judged is not None:
                    rec["judged"] = judged
            if self.out:
                with self.lock:
                    self.out.write(json.dumps(rec) + "\n")
                    self.out.flush()


def send_live(packets, transmit, receiver_loop):
    threading.Thread(target=receiver_loop, daemon=True).start()
    for receipt_s, frame in packets:
        delay = receipt_s - time.time()
        if delay > 0:
            time.sleep(delay)
        if not transmit(frame):
            print("peer: the bridge went away", file=sys.stderr)
            return


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tlog", help="write a telemetry log here")
    ap.add_argument("--truth", help="write the scenario's truth (JSON) here")
    ap.add_argument("--udp", type=int, help="fly live to 127.0.0.1:PORT (UDP)")
    ap.add_argument("--tcp-listen", type=int, help="fly live to the one client of a TCP server on 127.0.0.1:PORT")
    ap.add_argument("--serial-pty", action="store_true", help="fly live over a pseudo-terminal (serial line)")
    ap.add_argument("--speed", type=float, default=1.0, help="live: motion runs this much faster than the clocks")
    ap.add_argument("--duration", type=float, default=DURATION_S, help="live: seconds of the pass (simulation time)")
    ap.add_argument("--linger", type=float, default=0.0, help="live: seconds to fly on after the pass, the target parked")
    ap.add_argument("--received", help="live: write decoded messages from the bridge here (JSON lines)")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--no-faults", action="store_true", help="no corrupt frames or bad fields")
    ap.add_argument("--sign-key", help="live: MAVLink 2 signing key (64 hex digits): sign what is "
                    "sent, take only signed frames back")
    args = ap.parse_args()
    live = args.udp is not None or args.tcp_listen is not None or args.serial_pty
    if not (args.tlog or live):
        ap.error("give --tlog, --udp, --tcp-listen or --serial-pty")
    if args.tlog and live:
        ap.error("a tlog is written on the fixed T0 clock; fly live in a separate run")
    if live:
        server = None
        if args.tcp_listen is not None:
            server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            server.bind(("127.0.0.1", args.tcp_listen))
            server.listen(1)
            server.settimeout(60)
            # Port 0: the system picks one; the caller reads it here.
            print(f"listening on tcp 127.0.0.1:{server.getsockname()[1]}", file=sys.stderr, flush=True)
            conn, _ = server.accept()
        sign_key = bytes.fromhex(args.sign_key) if args.sign_key else None
        receiver = Receiver(args.received, args.duration, args.speed, sign_key)
        pty_master = None
        if args.serial_pty:
            pty_master, pty_slave = os.openpty()
            # Raw from the start, like a UART: no echo or line editing before the bridge
            # opens it (it sets its own termios then). The slave stays open here so the
            # master never sees a hangup between the bridge's reopenings.
            tty.setraw(pty_slave)
            print(f"serial pty {os.ttyname(pty_slave)}", file=sys.stderr, flush=True)
            # A serial line has no connection: the bridge is there when it first sends
            # (its heartbeat).
            ready, _, _ = select.select([pty_master], [], [], 60)
            if not ready:
                sys.exit("peer: nothing from the bridge on the serial line in 60 s")
            receiver.feed(os.read(pty_master, 65536))
        # Clocks start when sending does: after simulating (~1 s per 100 s of frames).
        t0 = time.time() + 0.5 + 0.012 * (args.duration + args.linger * args.speed)
        # Frames with a sim duration_s = args.duration; the whole linger on the clocks.
        packets, counts = simulate(args.seed, not args.no_faults, t0, args.speed, args.duration,
                                   args.linger * args.speed, timesync_requests=True)
        # Simulating takes a while: start the clocks when sending starts.
        shift = time.time() + 0.2 - t0
        if shift > 0:
            packets, counts = simulate(args.seed, not args.no_faults, t0 + shift, args.speed,
                                       args.duration, args.linger * args.speed,
                                       timesync_requests=True)
            t0 += shift
        if args.truth:
            with open(args.truth, "w") as f:
                json.dump(truth(counts, args.seed, t0, args.duration), f, indent=1)
        def pump(read, until_closed):
            """Feeds what the link gives to the receiver. A pty or UDP socket errs until
            the bridge is there (retry); a TCP connection that errs or ends is over."""
            while True:
                try:
                    data = read()
                except OSError:  # pty: EIO while nobody holds the line open
                    if until_closed:
                        return
                    time.sleep(0.05)
                    continue
                if until_closed and not data:
                    return
                receiver.feed(data)

        if pty_master is not None:
            def transmit(frame):
                try:
                    while frame:
                        frame = frame[os.write(pty_master, frame):]
                    return True
                except OSError:
                    return False

            def receive():
                pump(lambda: os.read(pty_master, 65536), until_closed=False)
        elif server is None:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

            def transmit(frame):
                sock.sendto(frame, ("127.0.0.1", args.udp))
                return True

            def receive():
                pump(lambda: sock.recvfrom(65536)[0], until_closed=False)
        else:
            def transmit(frame):
                try:
                    conn.sendall(frame)
                    return True
                except OSError:
                    return False

            def receive():
                pump(lambda: conn.recv(65536), until_closed=True)
        # The receiver answers TIMESYNC from its own thread: one frame at a time on the link.
        link_lock = threading.Lock()
        unlocked = transmit
        resigner = Resigner(sign_key) if sign_key is not None else None

        def transmit(frame):
            with link_lock:
                return unlocked(resigner.sign(frame) if resigner else frame)

        receiver.t0, receiver.transmit = t0, transmit
        send_live(packets, transmit, receive)
    else:
        packets, counts = simulate(args.seed, not args.no_faults)
        if args.truth:
            with open(args.truth, "w") as f:
                json.dump(truth(counts, args.seed), f, indent=1)
        with open(args.tlog, "wb") as f:
            for receipt_s, frame in packets:
                f.write(struct.pack(">Q", int(round(receipt_s * 1e6))) + frame)
    print(f"{len(packets)} packets, faults {counts}", file=sys.stderr)


if __name__ == "__main__":
    main()
