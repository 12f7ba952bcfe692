#!/usr/bin/env python3
"""Writes a log-format-v1 JSONL flight as a ROS 2 bag (rosbag2, MCAP storage, CDR), with
the `rosbags` library's own writer and CDR serializer, then reads it back with rosbags'
reader and checks it.

    ros2bag_from_jsonl.py IN.jsonl OUT_BAG_DIR --vehicle uav-1 [--undulation N]
        [--detections-topic TOPIC]

Topics, under each vehicle's namespace (as PX4's uXRCE-DDS bridge and a companion
computer publish them):
  /<uav>/fmu/out/vehicle_attitude               px4_msgs/msg/VehicleAttitude
  /<uav>/fmu/out/vehicle_global_position        px4_msgs/msg/VehicleGlobalPosition
  /<uav>/fmu/out/gimbal_device_attitude_status  px4_msgs/msg/GimbalDeviceAttitudeStatus
  /<uav>/fmu/out/vehicle_gps_position           px4_msgs/msg/SensorGps (the clock)
  /<uav>/camera/camera_info                     sensor_msgs/msg/CameraInfo
  /<uav>/tracker/detections                     vision_msgs/msg/Detection2DArray (4.x;
                                                --detections-topic names another)
  /<other>/fix                                  sensor_msgs/msg/NavSatFix

The px4_msgs definitions follow PX4's msg/*.msg (VehicleAttitude and GimbalDeviceAttitudeStatus as of
v1.15, VehicleGlobalPosition as of v1.13 with its velocities, SensorGps as of main in 2025),
registered from their text; rosbags ships sensor_msgs but not vision_msgs, whose 4.x
definitions (ROS 2 Humble) are registered from text too. PX4's `timestamp` is a boot clock
in µs: boot = GNSS - T0, and SensorGps carries `time_utc_usec` = UTC of the same instant.
Header stamps and log times are UTC (GNSS - 18 s, the leap seconds since 2017).
"""

import argparse
import json
import math
import sys
from pathlib import Path

from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

LEAP_NS = 18 * 1_000_000_000

PX4 = {
    # PX4 v1.15 msg/VehicleAttitude.msg
    "px4_msgs/msg/VehicleAttitude": """
uint64 timestamp
uint64 timestamp_sample
float32[4] q
float32[4] delta_q_reset
uint8 quat_reset_counter
""",
    # px4_msgs' msg/VehicleGlobalPosition.msg of PX4 v1.13 (with the velocities, without
    # timestamp_sample: the reader falls back to timestamp)
    "px4_msgs/msg/VehicleGlobalPosition": """
uint64 timestamp
float64 lat
float64 lon
float32 alt
float32 alt_ellipsoid
float32 delta_alt
uint8 lat_lon_reset_counter
uint8 alt_reset_counter
float32 vel_n
float32 vel_e
float32 vel_d
float32 yaw
float32 eph
float32 epv
float32 terrain_alt
bool terrain_alt_valid
bool dead_reckoning
""",
    # PX4 v1.15 msg/GimbalDeviceAttitudeStatus.msg
    "px4_msgs/msg/GimbalDeviceAttitudeStatus": """
uint64 timestamp
uint8 target_system
uint8 target_component
uint16 device_flags
uint16 DEVICE_FLAGS_RETRACT = 1
uint16 DEVICE_FLAGS_NEUTRAL = 2
uint16 DEVICE_FLAGS_ROLL_LOCK = 4
uint16 DEVICE_FLAGS_PITCH_LOCK = 8
uint16 DEVICE_FLAGS_YAW_LOCK = 16
uint16 DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME = 32
uint16 DEVICE_FLAGS_YAW_IN_EARTH_FRAME = 64
float32[4] q
float32 angular_velocity_x
float32 angular_velocity_y
float32 angular_velocity_z
uint32 failure_flags
float32 delta_yaw
float32 delta_yaw_velocity
uint8 gimbal_device_id
bool received_from_mavlink
""",
    # PX4 main (2025) msg/SensorGps.msg
    "px4_msgs/msg/SensorGps": """
uint64 timestamp
uint64 timestamp_sample
uint32 device_id
float64 latitude_deg
float64 longitude_deg
float64 altitude_msl_m
float64 altitude_ellipsoid_m
float32 s_variance_m_s
float32 c_variance_rad
uint8 fix_type
float32 eph
float32 epv
float32 hdop
float32 vdop
int32 noise_per_ms
uint16 automatic_gain_control
uint8 jamming_state
int32 jamming_indicator
uint8 spoofing_state
uint8 authentication_state
float32 vel_m_s
float32 vel_n_m_s
float32 vel_e_m_s
float32 vel_d_m_s
float32 cog_rad
bool vel_ned_valid
int32 timestamp_time_relative
uint64 time_utc_usec
uint8 satellites_used
uint32 system_error
float32 heading
float32 heading_offset
float32 heading_accuracy
float32 rtcm_injection_rate
uint8 selected_rtcm_instance
bool rtcm_crc_failed
uint8 RTCM_MSG_USED_UNKNOWN = 0
uint8 rtcm_msg_used
float32 antenna_offset_x
float32 antenna_offset_y
float32 antenna_offset_z
""",
}

# vision_msgs 4.x (ROS 2 Humble), as its msg/*.msg declare them.
VISION = {
    "vision_msgs/msg/Point2D": "float64 x\nfloat64 y\n",
    "vision_msgs/msg/Pose2D": "vision_msgs/Point2D position\nfloat64 theta\n",
    "vision_msgs/msg/BoundingBox2D": "vision_msgs/Pose2D center\nfloat64 size_x\nfloat64 size_y\n",
    "vision_msgs/msg/ObjectHypothesis": "string class_id\nfloat64 score\n",
    "vision_msgs/msg/ObjectHypothesisWithPose": (
        "vision_msgs/ObjectHypothesis hypothesis\ngeometry_msgs/PoseWithCovariance pose\n"
    ),
    "vision_msgs/msg/Detection2D": (
        "std_msgs/Header header\nvision_msgs/ObjectHypothesisWithPose[] results\n"
        "vision_msgs/BoundingBox2D bbox\nstring id\n"
    ),
    "vision_msgs/msg/Detection2DArray": (
        "std_msgs/Header header\nvision_msgs/Detection2D[] detections\n"
    ),
}


def quaternion(yaw, pitch, roll):
    """[w, x, y, z] rotating child vectors into the parent frame, for the 3-2-1 angles of
    R_child_parent (ZYX: yaw about z, then pitch about y, then roll about x)."""
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    return [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("jsonl")
    ap.add_argument("out")
    ap.add_argument("--vehicle", required=True, help="the vehicle whose PX4 topics are written")
    ap.add_argument("--undulation", type=float, default=0.0,
                    help="geoid undulation (m): alt AMSL = alt_ellipsoid - N")
    ap.add_argument("--detections-topic", default="tracker/detections",
                    help="the tracker's topic under the vehicle's namespace")
    ap.add_argument("--device-flags", type=int, default=0,
                    help="GIMBAL_DEVICE_FLAGS of every gimbal sample (32 vehicle, 64 earth yaw)")
    args = ap.parse_args()

    store = get_typestore(Stores.ROS2_HUMBLE)
    types = {}
    for name, text in {**PX4, **VISION}.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)

    messages = [json.loads(line) for line in open(args.jsonl) if line.strip()]
    messages.sort(key=lambda m: m["stamp_ns"])
    uav = args.vehicle
    stamps = [m["stamp_ns"] for m in messages if m["stamp_ns"] > 0]
    t0 = min(stamps) - 10_000_000_000  # the autopilot booted 10 s before the first sample
    boot_us = lambda gnss_ns: (gnss_ns - t0) // 1000

    VA = store.types["px4_msgs/msg/VehicleAttitude"]
    VGP = store.types["px4_msgs/msg/VehicleGlobalPosition"]
    GDAS = store.types["px4_msgs/msg/GimbalDeviceAttitudeStatus"]
    GPS = store.types["px4_msgs/msg/SensorGps"]
    Time = store.types["builtin_interfaces/msg/Time"]
    Header = store.types["std_msgs/msg/Header"]
    CameraInfo = store.types["sensor_msgs/msg/CameraInfo"]
    RegionOfInterest = store.types["sensor_msgs/msg/RegionOfInterest"]
    NavSatFix = store.types["sensor_msgs/msg/NavSatFix"]
    NavSatStatus = store.types["sensor_msgs/msg/NavSatStatus"]
    D2A = store.types["vision_msgs/msg/Detection2DArray"]
    D2 = store.types["vision_msgs/msg/Detection2D"]
    BB = store.types["vision_msgs/msg/BoundingBox2D"]
    P2 = store.types["vision_msgs/msg/Pose2D"]
    Pt2 = store.types["vision_msgs/msg/Point2D"]

    import numpy as np

    def header(gnss_ns, frame="camera"):
        utc = gnss_ns - LEAP_NS
        return Header(stamp=Time(sec=utc // 1_000_000_000, nanosec=utc % 1_000_000_000),
                      frame_id=frame)

    def f32(v):
        return np.array(v, dtype=np.float32)

    out = []  # (log time UTC ns, topic, type, message)
    camera = next((m for m in messages if m["type"] == "camera" and m["vehicle"] == uav), None)
    tracks = {}
    for m in messages:
        v, t = m["vehicle"], m["stamp_ns"]
        kind = m["type"]
        if kind == "attitude" and v == uav:
            q = quaternion(m["yaw_rad"], m["pitch_rad"], m["roll_rad"])
            out.append((t, f"/{v}/fmu/out/vehicle_attitude", VA, VA(
                timestamp=boot_us(t) + 300, timestamp_sample=boot_us(t), q=f32(q),
                delta_q_reset=f32([1, 0, 0, 0]), quat_reset_counter=0)))
        elif kind == "gimbal" and v == uav:
            q = quaternion(m["yaw_rad"], m["pitch_rad"], m["roll_rad"])
            out.append((t, f"/{v}/fmu/out/gimbal_device_attitude_status", GDAS, GDAS(
                timestamp=boot_us(t), target_system=0, target_component=0,
                device_flags=args.device_flags,
                q=f32(q), angular_velocity_x=0.0, angular_velocity_y=0.0,
                angular_velocity_z=0.0, failure_flags=0, delta_yaw=float("nan"),
                delta_yaw_velocity=float("nan"), gimbal_device_id=1,
                received_from_mavlink=True)))
        elif kind == "geo" and v == uav:
            h = m["alt_m"]
            vel = m.get("vel_ned_mps") or [float("nan")] * 3
            nan = float("nan")
            out.append((t, f"/{v}/fmu/out/vehicle_global_position", VGP, VGP(
                timestamp=boot_us(t), lat=m["lat_deg"], lon=m["lon_deg"],
                alt=h - args.undulation, alt_ellipsoid=h, delta_alt=0.0,
                lat_lon_reset_counter=0, alt_reset_counter=0, vel_n=vel[0], vel_e=vel[1],
                vel_d=vel[2], yaw=0.0,
                eph=nan if m.get("h_acc_m") is None else m["h_acc_m"],
                epv=nan if m.get("v_acc_m") is None else m["v_acc_m"],
                terrain_alt=0.0, terrain_alt_valid=False, dead_reckoning=False)))
            # The receiver's fix of the same instant: its UTC against the boot clock.
            out.append((t, f"/{v}/fmu/out/vehicle_gps_position", GPS, GPS(
                timestamp=boot_us(t), timestamp_sample=boot_us(t), device_id=1,
                latitude_deg=m["lat_deg"], longitude_deg=m["lon_deg"],
                altitude_msl_m=h - args.undulation, altitude_ellipsoid_m=h,
                s_variance_m_s=0.1, c_variance_rad=0.1, fix_type=3, eph=1.0, epv=1.5,
                hdop=0.8, vdop=1.1, noise_per_ms=0, automatic_gain_control=0,
                jamming_state=0, jamming_indicator=0, spoofing_state=0, authentication_state=0, vel_m_s=0.0,
                vel_n_m_s=0.0, vel_e_m_s=0.0, vel_d_m_s=0.0, cog_rad=0.0, vel_ned_valid=False,
                timestamp_time_relative=0, time_utc_usec=(t - LEAP_NS) // 1000,
                satellites_used=12, system_error=0, heading=float("nan"), heading_offset=float("nan"),
                heading_accuracy=0.0, rtcm_injection_rate=0.0, selected_rtcm_instance=0,
                rtcm_crc_failed=False, rtcm_msg_used=0, antenna_offset_x=0.0,
                antenna_offset_y=0.0, antenna_offset_z=0.0)))
        elif kind == "geo":
            cov = np.zeros(9)
            cov_type = 0
            if m.get("h_acc_m") is not None:
                cov[0] = cov[4] = m["h_acc_m"] ** 2
                cov[8] = (m.get("v_acc_m") or m["h_acc_m"]) ** 2
                cov_type = 2
            out.append((t, f"/{v}/fix", NavSatFix, NavSatFix(
                header=header(t, "gps"), status=NavSatStatus(status=0, service=1),
                latitude=m["lat_deg"], longitude=m["lon_deg"], altitude=m["alt_m"],
                position_covariance=cov, position_covariance_type=cov_type)))
        elif kind == "track" and v == uav:
            tracks.setdefault(t, []).append(m)
    for t, group in tracks.items():
        dets = [D2(header=header(t), results=[], bbox=BB(
            center=P2(position=Pt2(x=m["pixel"][0], y=m["pixel"][1]), theta=0.0),
            size_x=20.0, size_y=12.0), id=m["target"]) for m in group]
        out.append((t, f"/{uav}/{args.detections_topic}", D2A, D2A(header=header(t), detections=dets)))
    if camera is not None:
        fx = camera["focal_length_m"] / camera["pixel_pitch_m"][0]
        fy = camera["focal_length_m"] / camera["pixel_pitch_m"][1]
        cx, cy = camera["principal_point_px"]
        w, h = camera["resolution_px"]
        first = min(tracks) if tracks else min(stamps)
        for k in range(0, 30):
            t = first - 1_000_000_000 + k * 1_000_000_000
            out.append((t, f"/{uav}/camera/camera_info", CameraInfo, CameraInfo(
                header=header(t), height=h, width=w, distortion_model="plumb_bob",
                d=np.zeros(5), k=np.array([fx, 0, cx, 0, fy, cy, 0, 0, 1.0]),
                r=np.eye(3).reshape(9), p=np.array([fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1, 0.0]),
                binning_x=0, binning_y=0,
                roi=RegionOfInterest(x_offset=0, y_offset=0, height=0, width=0,
                                     do_rectify=False))))
    out.sort(key=lambda r: r[0])

    dest = Path(args.out)
    with Writer(dest, version=8, storage_plugin=StoragePlugin.MCAP) as writer:
        conns = {}
        for t, topic, typ, msg in out:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, typ.__msgtype__, typestore=store)
            writer.write(conns[topic], t - LEAP_NS, store.serialize_cdr(msg, typ.__msgtype__))

    # Read it back with rosbags' own reader: every message deserialises and the numbers are
    # the ones written.
    counts = {}
    with Reader(dest) as reader:
        for conn, t, raw in reader.messages():
            msg = store.deserialize_cdr(raw, conn.msgtype)
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
            if conn.msgtype == "vision_msgs/msg/Detection2DArray":
                assert all(d.id for d in msg.detections)
            if conn.msgtype == "px4_msgs/msg/VehicleAttitude":
                assert abs(float(np.linalg.norm(msg.q)) - 1.0) < 1e-6
    written = {}
    for _, topic, _, _ in out:
        written[topic] = written.get(topic, 0) + 1
    assert counts == written, (counts, written)
    print(json.dumps({"topics": counts}, sort_keys=True))


if __name__ == "__main__":
    sys.exit(main())
