#!/usr/bin/env python3
"""A ground station written with MAVSDK (the `mavsdk` package, which bundles the MAVSDK
C++ library), independent of boresight.

It connects as a ground station on --connect (a MAVSDK URL, e.g. udpout://127.0.0.1:PORT),
waits for system --system to show component --component, and prints "ready". Its
MAVLink-direct plugin subscribes to STATUSTEXT (every chunk recorded with its fields, as
MAVSDK decoded them); once a sentence containing --until has arrived, the param plugin is
pointed at the component with `select_component(component, ProtocolVersion.V1)` (by
default MAVSDK's param client talks to the autopilot, component 1: a read before it is
recorded, and fails here) and reads
BS_YAW, BS_PITCH, BS_ROLL (get_param_float) and BS_STATE, BS_NOBS (get_param_int: MAVSDK
decodes the integer from the float field itself). Everything goes as JSON to --out; the
test judges it.
"""

import argparse
import json
import sys
import threading
import time

from mavsdk import ComponentType, Configuration, ConnectionResult, Mavsdk
from mavsdk.plugins.mavlink_direct import MavlinkDirect
from mavsdk.plugins.param import Param, ParamError, ProtocolVersion


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--connect", required=True)
    p.add_argument("--system", type=int, default=1)
    p.add_argument("--component", type=int, default=191)
    p.add_argument("--until", default="converged", help="a STATUSTEXT sentence to wait for")
    p.add_argument("--timeout", type=float, default=30.0)
    p.add_argument("--out", required=True)
    a = p.parse_args()

    drone = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    result = drone.add_any_connection(a.connect)
    if result != ConnectionResult.SUCCESS:
        sys.exit(f"connection {a.connect}: {result!r}")

    deadline = time.monotonic() + a.timeout
    system = None
    while time.monotonic() < deadline and system is None:
        for s in drone.get_systems():
            if s.get_system_id() == a.system and a.component in s.component_ids():
                system = s
        time.sleep(0.1)
    if system is None:
        sys.exit(f"no system {a.system} with component {a.component}")

    lock = threading.Lock()
    chunks = []

    def on_statustext(message, _user_data):
        if message.component_id != a.component:
            return
        fields = json.loads(message.fields_json)
        with lock:
            chunks.append(
                {
                    "system_id": message.system_id,
                    "component_id": message.component_id,
                    "severity": fields.get("severity"),
                    "text": fields.get("text"),
                    "id": fields.get("id"),
                    "chunk_seq": fields.get("chunk_seq"),
                }
            )

    direct = MavlinkDirect(system)
    direct.subscribe_message("STATUSTEXT", on_statustext)
    print("ready", flush=True)

    def sentences():
        with lock:
            by_id = {}
            out = []
            for c in chunks:
                if not c["id"]:
                    out.append(c["text"])
                else:
                    by_id.setdefault(c["id"], []).append(c)
            for parts in by_id.values():
                parts.sort(key=lambda c: c["chunk_seq"])
                out.append("".join(c["text"] for c in parts))
            return out

    while time.monotonic() < deadline and not any(a.until in s for s in sentences()):
        time.sleep(0.1)

    param = Param(system)
    out = {"chunks": None, "sentences": None, "params": {}, "errors": {}}
    # Before select_component the plugin asks the autopilot (component 1), which this
    # system does not have: the read must fail.
    try:
        out["before_select"] = param.get_param_float("BS_YAW")
    except ParamError as e:
        out["before_select"] = e.result.name
    # MAVSDK's ParamImpl::select_component stores the component and then returns
    # Result::Unknown whatever happens, so the wrapper raises ParamError(UNKNOWN) on
    # success: that one result is taken as "selected".
    try:
        out["select_component"] = param.select_component(a.component, ProtocolVersion.V1).name
    except ParamError as e:
        out["select_component"] = e.result.name
    for name in ["BS_YAW", "BS_PITCH", "BS_ROLL"]:
        try:
            out["params"][name] = param.get_param_float(name)
        except Exception as e:
            out["errors"][name] = repr(e)
    for name in ["BS_STATE", "BS_NOBS"]:
        try:
            out["params"][name] = param.get_param_int(name)
        except Exception as e:
            out["errors"][name] = repr(e)
    with lock:
        out["chunks"] = list(chunks)
    out["sentences"] = sentences()
    with open(a.out, "w") as f:
        json.dump(out, f)
    print("done", flush=True)
    drone.destroy()


if __name__ == "__main__":
    main()
