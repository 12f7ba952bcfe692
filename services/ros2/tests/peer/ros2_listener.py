"""An independent ROS 2 side for boresight's rmw_zenoh publisher.

Joins late, as a tf2 static listener does: an AdvancedSubscriber on the key a ROS 2
subscription would build from its own type hash (rosbags' RIHS01 of
tf2_msgs/msg/TFMessage), with history from late-detected publishers. Reads the graph's
liveliness tokens, decodes the attachment with zenoh-ext's deserializer, recomputes the
GID with xxhash, deserialises the CDR with rosbags' Jazzy typestore and converts the
quaternion back to pod_from_body (FRD) with its own arithmetic. Prints one JSON object.
Nothing here comes from boresight's code.
"""

import argparse
import json
import math
import sys
import time

import xxhash
import zenoh
import zenoh.ext as zext
from rosbags.typesys import Stores, get_typestore


def recv(sub, deadline):
    while time.monotonic() < deadline:
        s = sub.try_recv()
        if s is not None:
            return s
        time.sleep(0.01)
    return None


def quat_to_matrix(x, y, z, w):
    return [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]


def matmul(a, b):
    return [[sum(a[i][k] * b[k][j] for k in range(3)) for j in range(3)] for i in range(3)]


def transpose(a):
    return [[a[j][i] for j in range(3)] for i in range(3)]


def angle_between(a, b):
    """Angle of the rotation a^T b, robust near zero."""
    m = matmul(transpose(a), b)
    vee = [m[2][1] - m[1][2], m[0][2] - m[2][0], m[1][0] - m[0][1]]
    s = math.sqrt(sum(v * v for v in vee)) / 2
    c = (m[0][0] + m[1][1] + m[2][2] - 1) / 2
    return math.atan2(s, c)


def gid_of(token):
    h = xxhash.xxh3_128_intdigest(token.encode())
    low, high = h & ((1 << 64) - 1), h >> 64
    return low.to_bytes(8, "little") + high.to_bytes(8, "little")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", required=True)
    ap.add_argument("--domain", type=int, default=0)
    ap.add_argument("--pod-from-body-wxyz", required=True, help="the input, comma separated")
    ap.add_argument("--timeout-s", type=float, default=10.0)
    args = ap.parse_args()
    deadline = time.monotonic() + args.timeout_s

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([args.connect]))
    conf.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    conf.insert_json5("scouting/multicast/enabled", "false")
    out = {}
    store = get_typestore(Stores.ROS2_JAZZY)
    tf_hash = store.hash_rihs01("tf2_msgs/msg/TFMessage")
    diag_hash = store.hash_rihs01("diagnostic_msgs/msg/DiagnosticArray")
    out["tf_hash"] = tf_hash
    out["diag_hash"] = diag_hash
    tf_key = f"{args.domain}/tf_static/tf2_msgs::msg::dds_::TFMessage_/{tf_hash}"
    diag_key = f"{args.domain}/diagnostics/diagnostic_msgs::msg::dds_::DiagnosticArray_/{diag_hash}"

    with zenoh.open(conf) as session:
        diag_sub = session.declare_subscriber(diag_key)
        sub = zext.declare_advanced_subscriber(
            session,
            tf_key,
            history=zext.HistoryConfig(detect_late_publishers=True, max_samples=1),
            recovery=zext.RecoveryConfig(heartbeat=True),
        )
        sample = recv(sub, deadline)
        if sample is None:
            out["error"] = f"no /tf_static sample on {tf_key}"
            print(json.dumps(out))
            return 1
        out["key"] = str(sample.key_expr)
        att = sample.attachment
        raw = att.to_bytes() if att is not None else b""
        out["attachment_len"] = len(raw)
        seq, ts, gid = zext.z_deserialize(tuple[zext.Int64, zext.Int64, bytes], att)
        out["seq"] = seq
        out["source_timestamp_ns"] = ts
        out["received_wall_ns"] = time.time_ns()
        out["gid_hex"] = gid.hex()

        tokens = []
        for reply in session.liveliness().get(f"@ros2_lv/{args.domain}/**", timeout=3.0):
            if reply.ok is not None:
                tokens.append(str(reply.ok.key_expr))
        out["tokens"] = sorted(tokens)
        tf_tokens = [t for t in tokens if "/MP/" in t and "/%tf_static/" in t]
        out["gid_matches_token"] = len(tf_tokens) == 1 and gid_of(tf_tokens[0]).hex() == gid.hex()

        msg = store.deserialize_cdr(sample.payload.to_bytes(), "tf2_msgs/msg/TFMessage")
        wxyz = [float(v) for v in args.pod_from_body_wxyz.split(",")]
        truth = quat_to_matrix(wxyz[1], wxyz[2], wxyz[3], wxyz[0])
        c = [[1, 0, 0], [0, -1, 0], [0, 0, -1]]
        transforms = []
        for t in msg.transforms:
            q = t.transform.rotation
            base_from_pod_flu = quat_to_matrix(q.x, q.y, q.z, q.w)
            body_from_pod_frd = matmul(matmul(c, base_from_pod_flu), c)
            pod_from_body = transpose(body_from_pod_frd)
            # MODEL.md's 3-2-1 angles of R_pod_body.
            yaw = math.atan2(pod_from_body[0][1], pod_from_body[0][0])
            pitch = -math.asin(pod_from_body[0][2])
            roll = math.atan2(pod_from_body[1][2], pod_from_body[2][2])
            tr = t.transform.translation
            transforms.append({
                "frame_id": t.header.frame_id,
                "child_frame_id": t.child_frame_id,
                "stamp": [t.header.stamp.sec, t.header.stamp.nanosec],
                "translation_flu_m": [tr.x, tr.y, tr.z],
                "rotation_xyzw": [q.x, q.y, q.z, q.w],
                "error_rad": angle_between(truth, pod_from_body),
                "yaw_pitch_roll_deg": [math.degrees(yaw), math.degrees(pitch), math.degrees(roll)],
            })
        out["transforms"] = transforms

        d = recv(diag_sub, deadline)
        if d is not None:
            arr = store.deserialize_cdr(d.payload.to_bytes(), "diagnostic_msgs/msg/DiagnosticArray")
            out["diagnostics"] = [
                {
                    "level": int(s.level),
                    "name": s.name,
                    "message": s.message,
                    "hardware_id": s.hardware_id,
                    "values": {kv.key: kv.value for kv in s.values},
                }
                for s in arr.status
            ]
            out["diag_key"] = str(d.key_expr)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
