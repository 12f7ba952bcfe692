#!/usr/bin/env python3
"""Writes one vehicle's geo messages of a log-format-v1 JSONL file as NMEA 0183 sentences,
composed with pynmea2 (an independent writer: its sentence classes render the fields and
the `*hh` checksum; it shares no code with boresight's reader), then parses every line
back with pynmea2.parse(check=True) and checks it.

Every fix is a GGA (UTC time of day, ddmm.mmmmmm, altitude above mean sea level, geoid
separation); an RMC (status A, the date) follows the GGA of every --rmc-every-th epoch
from the third on, so the first two GGA wait for a date and, over a UTC midnight, the
time of day wraps with no new RMC. Even epochs carry the separation (a receiver's own
geoid: --geoid-m + 0.75 m), odd ones leave it empty (the reader must use EGM96;
--geoid-m is EGM96 at the track's origin, given by the caller). Talkers alternate GP and
GN; a GSV follows each RMC; one GGA with fix quality 0 (no fix yet) comes first.

usage: nmea_from_jsonl.py IN.jsonl OUT.nmea --vehicle ugv-1 --geoid-m -31.2
           [--leap-s 18] [--rmc-every 10] [--minute-decimals 6]
Prints one JSON line: {"gga": n, "rmc": k, "max_line": bytes}.
"""

import argparse
import datetime
import json

import pynmea2

RECEIVER_GEOID_OFFSET_M = 0.75
MAX_SENTENCE = 82  # NMEA 0183: with "$" and <CR><LF>


def utc_of(stamp_ns, leap_s):
    utc_ns = stamp_ns - leap_s * 1_000_000_000
    s, ns = divmod(utc_ns, 1_000_000_000)
    epoch = datetime.datetime(1970, 1, 1, tzinfo=datetime.timezone.utc)
    # hhmmss.sss: the stamp is rounded to the millisecond.
    return epoch + datetime.timedelta(seconds=s, milliseconds=round(ns / 1_000_000))


def ddmm(value, degree_digits, decimals):
    """|value| as degrees and minutes with `decimals` decimals of the minute, rounded once
    (in integer units, so 59.9999995' carries into the degree)."""
    scale = 10**decimals
    units = round(abs(value) * 60 * scale)
    degrees, rest = divmod(units, 60 * scale)
    minutes, fraction = divmod(rest, scale)
    text = f"{degrees:0{degree_digits}d}{minutes:02d}"
    return text + (f".{fraction:0{decimals}d}" if decimals else "")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("jsonl")
    ap.add_argument("out")
    ap.add_argument("--vehicle", required=True)
    ap.add_argument("--geoid-m", type=float, required=True)
    ap.add_argument("--leap-s", type=int, default=18)
    ap.add_argument("--rmc-every", type=int, default=10)
    ap.add_argument("--minute-decimals", type=int, default=6)
    a = ap.parse_args()

    fixes = []
    with open(a.jsonl) as f:
        for line in f:
            m = json.loads(line)
            if m.get("type") == "geo" and m.get("vehicle") == a.vehicle:
                fixes.append(m)
    assert len(fixes) > 3, f"too few geo of {a.vehicle} in {a.jsonl}"

    d = a.minute_decimals
    lines = []  # (sentence text, what it must parse back to)
    t0 = utc_of(fixes[0]["stamp_ns"], a.leap_s) - datetime.timedelta(seconds=1)
    nofix = pynmea2.GGA("GP", "GGA", (t0.strftime("%H%M%S.%f")[:10], "", "", "", "", "0", "00", "99.9", "", "M", "", "M", "", ""))
    lines.append((str(nofix), None))
    gga_count = rmc_count = 0
    for i, m in enumerate(fixes):
        time = utc_of(m["stamp_ns"], a.leap_s)
        hms = time.strftime("%H%M%S.%f")[:10]
        lat, lon = m["lat_deg"], m["lon_deg"]
        lat_t, lat_h = ddmm(lat, 2, d), "N" if lat >= 0 else "S"
        lon_t, lon_h = ddmm(lon, 3, d), "E" if lon >= 0 else "W"
        sep = a.geoid_m + RECEIVER_GEOID_OFFSET_M if i % 2 == 0 else None
        alt = m["alt_m"] - (sep if sep is not None else a.geoid_m)
        fields = (hms, lat_t, lat_h, lon_t, lon_h, "1", "12", "0.8", f"{alt:.3f}", "M",
                  "" if sep is None else f"{sep:.3f}", "M", "", "")
        gga = pynmea2.GGA("GP" if i % 2 == 0 else "GN", "GGA", fields)
        lines.append((str(gga), ("GGA", time, lat, lon, fields)))
        gga_count += 1
        if i % a.rmc_every == 2:
            vel = m.get("vel_ned_mps") or [0.0, 0.0, 0.0]
            knots = (vel[0] ** 2 + vel[1] ** 2) ** 0.5 * 3600 / 1852
            import math

            course = math.degrees(math.atan2(vel[1], vel[0])) % 360
            rmc = pynmea2.RMC("GN", "RMC", (hms, "A", lat_t, lat_h, lon_t, lon_h, f"{knots:.3f}", f"{course:.2f}", time.strftime("%d%m%y"), "", "", "A"))
            lines.append((str(rmc), ("RMC", time)))
            lines.append((str(pynmea2.GSV("GP", "GSV", ("1", "1", "01", "12", "45", "083", "46"))), None))
            rmc_count += 1

    max_line = 0
    with open(a.out, "w", newline="") as f:
        for text, _ in lines:
            f.write(text + "\r\n")
            max_line = max(max_line, len(text) + 2)
    assert max_line <= MAX_SENTENCE, f"a sentence of {max_line} bytes: use fewer decimals"

    # The independent reader: pynmea2 parses every line back, checksum verified.
    with open(a.out, newline="") as f:
        back = [line.rstrip("\r\n") for line in f]
    assert len(back) == len(lines)
    for line, (_, want) in zip(back, lines):
        msg = pynmea2.parse(line, check=True)
        if want is None:
            continue
        if want[0] == "GGA":
            _, time, lat, lon, fields = want
            assert msg.sentence_type == "GGA"
            assert msg.timestamp == time.time().replace(tzinfo=datetime.timezone.utc), (msg.timestamp, time)
            # ddmm with d decimals of the minute: within half a unit of the last digit.
            tol = 0.5 * 10**-d / 60 + 1e-12
            assert abs(msg.latitude - lat) <= tol and abs(msg.longitude - lon) <= tol, (msg.latitude, lat, msg.longitude, lon)
            assert msg.altitude == float(fields[8]) and msg.gps_qual == 1
            assert msg.geo_sep == fields[10]
        else:
            _, time = want
            assert msg.status == "A" and msg.datetime == time, (msg.datetime, time)
    print(json.dumps({"gga": gga_count, "rmc": rmc_count, "max_line": max_line}))


if __name__ == "__main__":
    main()
