#!/usr/bin/env python3
"""A ground station written with pymavlink, independent of boresight.

It talks to boresight's MAVLink component (system --system, component --component) over
--connect (a pymavlink URL, e.g. udpout:127.0.0.1:PORT), as QGroundControl would:

1. sends its own HEARTBEAT (MAV_TYPE_GCS, 255/190) twice a second until the
   component's HEARTBEAT arrives, then prints "ready" on stdout;
2. collects STATUSTEXT from the component, reassembling MAVLink 2 chunks by `id` and
   `chunk_seq` from the raw payload bytes (a chunk may end inside a UTF-8 character), until
   --sentences sentences have arrived;
3. runs the parameter protocol: PARAM_REQUEST_LIST (re-requesting missing indices, as
   the protocol asks of a GCS), PARAM_REQUEST_READ by id and by index, PARAM_SET,
   and requests the component must refuse or ignore: an index out of range, an unknown
   id, a request for another component, a frame of noise;
4. counts the NAMED_VALUE_FLOAT it heard all along;

and writes everything as JSON to --out. It judges nothing: the test does.
"""

import argparse
import json
import os
import struct
import sys
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

GCS_SYSTEM, GCS_COMPONENT = 255, 190


def payload(msg):
    """The MAVLink 2 payload of a received message, with the trailing zeros MAVLink 2
    truncates put back (so fixed offsets hold)."""
    buf = msg.get_msgbuf()
    if buf[0] != 0xFD:
        raise ValueError("not a MAVLink 2 frame")
    length = buf[1]
    return bytes(buf[10 : 10 + length]) + bytes(300)


def param_record(msg):
    """PARAM_VALUE as the wire has it: the float field's raw bytes kept, so the test can
    decode a bytewise-encoded integer itself."""
    p = payload(msg)
    value_bytes = p[0:4]
    count, index = struct.unpack("<HH", p[4:8])
    param_id = p[8:24].split(b"\0", 1)[0].decode("ascii")
    param_type = p[24]
    return {
        "id": param_id,
        "value_le_hex": value_bytes.hex(),
        "as_float": struct.unpack("<f", value_bytes)[0],
        "as_int32": struct.unpack("<i", value_bytes)[0],
        "count": count,
        "index": index,
        "type": param_type,
    }


class Gcs:
    def __init__(self, args):
        self.args = args
        self.conn = mavutil.mavlink_connection(
            args.connect,
            source_system=GCS_SYSTEM,
            source_component=GCS_COMPONENT,
            dialect="common",
        )
        self.named = []
        self.chunks = {}  # id -> {seq: bytes}
        self.sentences = []
        self.param_errors = []
        self.last_heartbeat = 0.0

    def ours(self, msg):
        return (
            msg.get_srcSystem() == self.args.system
            and msg.get_srcComponent() == self.args.component
        )

    def heartbeat(self):
        now = time.monotonic()
        if now - self.last_heartbeat >= 0.5:
            self.last_heartbeat = now
            self.conn.mav.heartbeat_send(
                mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0
            )

    def pump(self, seconds, want=None):
        """Reads for up to `seconds`; returns the messages of type `want` (list of types)
        from the component, handling STATUSTEXT and NAMED_VALUE_FLOAT on the way."""
        got = []
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.heartbeat()
            msg = self.conn.recv_match(blocking=True, timeout=0.05)
            if msg is None or msg.get_type() == "BAD_DATA" or not self.ours(msg):
                continue
            kind = msg.get_type()
            if kind == "STATUSTEXT":
                self.statustext(msg)
            elif kind == "NAMED_VALUE_FLOAT":
                self.named.append({"name": msg.name, "value": msg.value, "t": time.monotonic()})
            elif kind == "PARAM_ERROR":
                self.param_errors.append({"id": msg.param_id, "index": msg.param_index, "error": msg.error})
            if want is not None and kind in want:
                got.append(msg)
        return got

    def statustext(self, msg):
        p = payload(msg)
        severity = p[0]
        text = p[1:51]
        text_id, seq = struct.unpack("<HB", p[51:54])
        if text_id == 0:
            self.sentences.append(
                {"severity": severity, "id": 0, "chunks": 1, "text": text.split(b"\0", 1)[0].decode("utf-8")}
            )
            return
        parts = self.chunks.setdefault(text_id, {})
        parts[seq] = text
        # A chunk holding a NUL is the last one (the message definition).
        last = [s for s, t in parts.items() if b"\0" in t]
        if last and all(s in parts for s in range(last[0] + 1)):
            joined = b"".join(parts[s] for s in range(last[0] + 1)).split(b"\0", 1)[0]
            self.sentences.append(
                {"severity": severity, "id": text_id, "chunks": last[0] + 1, "text": joined.decode("utf-8")}
            )
            del self.chunks[text_id]

    def wait_ready(self):
        deadline = time.monotonic() + self.args.timeout
        while time.monotonic() < deadline:
            if self.pump(0.2, want=["HEARTBEAT"]):
                print("ready", flush=True)
                return
        sys.exit("no HEARTBEAT from the component")

    def param_list(self):
        target = (self.args.system, self.args.component)
        self.conn.mav.param_request_list_send(*target)
        values = {}
        deadline = time.monotonic() + 10
        count = None
        while time.monotonic() < deadline:
            for msg in self.pump(0.5, want=["PARAM_VALUE"]):
                r = param_record(msg)
                values[r["index"]] = r
                count = r["count"]
            if count is not None and len(values) >= count:
                break
            # Missing indices are asked one by one, as the protocol asks of a GCS.
            if count is not None:
                for i in range(count):
                    if i not in values:
                        self.conn.mav.param_request_read_send(*target, b"", i)
        return [values[i] for i in sorted(values)]

    def ask(self, send, seconds=1.5):
        send()
        return [param_record(m) for m in self.pump(seconds, want=["PARAM_VALUE"])]

    def run(self):
        a = self.args
        target = (a.system, a.component)
        self.wait_ready()
        deadline = time.monotonic() + a.timeout
        while len(self.sentences) < a.sentences and time.monotonic() < deadline:
            self.pump(0.2)
        out = {"sentences": list(self.sentences)}
        out["list"] = self.param_list()
        out["read_by_id"] = self.ask(lambda: self.conn.mav.param_request_read_send(*target, b"BS_PITCH", -1))
        out["read_by_index"] = self.ask(lambda: self.conn.mav.param_request_read_send(*target, b"", 7))
        out["set"] = self.ask(
            lambda: self.conn.mav.param_set_send(*target, b"BS_YAW", 10.0, mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
        )
        out["out_of_range"] = self.ask(lambda: self.conn.mav.param_request_read_send(*target, b"", 99))
        out["unknown_id"] = self.ask(lambda: self.conn.mav.param_request_read_send(*target, b"BS_NOPE", -1))
        out["other_component"] = self.ask(
            lambda: self.conn.mav.param_request_read_send(a.system, a.component + 1, b"BS_YAW", -1)
        )
        # Noise, then a truncated PARAM_REQUEST_READ: the component must go on serving.
        self.conn.write(bytes(range(256)) + b"\xfd\x14\x00\x00\x07\xff\xbe\x14\x00\x00\x01")
        out["after_noise"] = self.ask(lambda: self.conn.mav.param_request_read_send(*target, b"BS_ROLL", -1))
        out["broadcast"] = self.ask(lambda: self.conn.mav.param_request_read_send(0, 0, b"BS_STATE", -1))
        self.pump(2.5)
        out["param_errors"] = self.param_errors
        out["named"] = self.named
        out["sentences"] = self.sentences
        with open(a.out, "w") as f:
            json.dump(out, f)
        print("done", flush=True)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--connect", required=True)
    p.add_argument("--system", type=int, default=1)
    p.add_argument("--component", type=int, default=191)
    p.add_argument("--sentences", type=int, default=1, help="STATUSTEXT sentences to wait for")
    p.add_argument("--timeout", type=float, default=30.0)
    p.add_argument("--out", required=True)
    Gcs(p.parse_args()).run()


if __name__ == "__main__":
    main()
