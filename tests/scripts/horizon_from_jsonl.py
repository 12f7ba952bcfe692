#!/usr/bin/env python3
"""Rewrites one vehicle's gimbal stream of a log-format-v1 JSONL file as a horizon-stabilised
gimbal on the same camera would report it (gimbal protocol v2), for the file readers' tests.

The logged gimbal gives the camera against the pod (joint angles, R_cam_pod). With the pod's
true installation error R_pod_body and the logged attitude R_body_ned (slerped at each
gimbal stamp), the camera's attitude is

    R_cam_ned = R_cam_pod . R_pod_body . R_body_ned            (MODEL.md)

A horizon-stabilised gimbal reports it against its own frame G: level, turned to the
vehicle's heading (--yaw-frame vehicle) or to north (earth), off its nominal by the
reference error E (its yaw zero and the level bias of its IMU):

    R_Gnom_ned = Rz(heading) or I,   R_cam_G = R_cam_ned . R_Gnom_ned^T . E^T

Every gimbal line of the vehicle is replaced by the 3-2-1 angles of R_cam_G (lines outside
the attitude's span are dropped); every other line is copied. Calibrating the gimbal's
reference vehicle must then give E. Rotation arithmetic is numpy's, written here.

usage: horizon_from_jsonl.py IN.jsonl OUT.jsonl --vehicle V --pod-deg Y P R
                             --error-deg Y P R --yaw-frame vehicle|earth
Prints one JSON line: lines rewritten and dropped.
"""

import argparse
import bisect
import json
import math

import numpy as np


def rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])


def ry(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])


def rx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, s], [0.0, -s, c]])


def from_321(yaw, pitch, roll):
    """R_child_parent of 3-2-1 angles (frame rotations, MODEL.md)."""
    return rx(roll) @ ry(pitch) @ rz(yaw)


def to_321(r):
    return (
        math.atan2(r[0, 1], r[0, 0]),
        -math.asin(max(-1.0, min(1.0, r[0, 2]))),
        math.atan2(r[1, 2], r[2, 2]),
    )


def log_so3(r):
    """Rotation vector of r (angle < pi)."""
    angle = math.acos(max(-1.0, min(1.0, (np.trace(r) - 1.0) / 2.0)))
    if angle < 1e-12:
        return np.zeros(3)
    w = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    return w * angle / (2.0 * math.sin(angle))


def exp_so3(v):
    angle = float(np.linalg.norm(v))
    if angle < 1e-12:
        return np.eye(3)
    k = v / angle
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(angle) * kx + (1.0 - math.cos(angle)) * kx @ kx


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("jsonl")
    ap.add_argument("out")
    ap.add_argument("--vehicle", required=True)
    ap.add_argument("--pod-deg", type=float, nargs=3, required=True)
    ap.add_argument("--error-deg", type=float, nargs=3, required=True)
    ap.add_argument("--yaw-frame", choices=["vehicle", "earth"], required=True)
    args = ap.parse_args()

    lines = [json.loads(l) for l in open(args.jsonl) if l.strip()]
    att = sorted(
        (m["stamp_ns"], from_321(m["yaw_rad"], m["pitch_rad"], m["roll_rad"]))
        for m in lines
        if m.get("vehicle") == args.vehicle and m["type"] == "attitude"
    )
    stamps = [t for t, _ in att]
    pod_from_body = from_321(*(math.radians(d) for d in args.pod_deg))
    error = from_321(*(math.radians(d) for d in args.error_deg))

    def body_from_ned(t):
        i = bisect.bisect_right(stamps, t)
        if i == 0 or i == len(stamps) and stamps[-1] != t:
            return None
        if stamps[i - 1] == t:
            return att[i - 1][1]
        (t0, r0), (t1, r1) = att[i - 1], att[i]
        # R(t) = R0 moved along the relative rotation to R1 (in the child frame).
        step = log_so3(r1 @ r0.T)
        return exp_so3(step * (t - t0) / (t1 - t0)) @ r0

    rewritten = dropped = 0
    with open(args.out, "w") as out:
        for m in lines:
            if m.get("vehicle") == args.vehicle and m["type"] == "gimbal":
                body = body_from_ned(m["stamp_ns"])
                if body is None:
                    dropped += 1
                    continue
                cam_pod = from_321(m["yaw_rad"], m["pitch_rad"], m["roll_rad"])
                cam_ned = cam_pod @ pod_from_body @ body
                heading = to_321(body)[0]
                nominal = rz(heading) if args.yaw_frame == "vehicle" else np.eye(3)
                cam_g = cam_ned @ nominal.T @ error.T
                m["yaw_rad"], m["pitch_rad"], m["roll_rad"] = to_321(cam_g)
                rewritten += 1
            out.write(json.dumps(m) + "\n")
    if rewritten == 0:
        raise SystemExit(f"no gimbal of {args.vehicle} within its attitude in {args.jsonl}")
    print(json.dumps({"rewritten": rewritten, "dropped": dropped}))


if __name__ == "__main__":
    main()
