#!/usr/bin/env python3
"""Writes one vehicle's geo messages of a log-format-v1 JSONL file as a GPX 1.1 track,
with gpxpy (an independent writer: it shares no code with boresight's reader), then
reads the file back with gpxpy.parse and checks every point.

The GPX a GNSS logger writes carries UTC and heights above mean sea level; this script
turns the log's GNSS stamps into UTC (GNSS - leap seconds) and its ellipsoidal heights
into `ele` = height - N, where N is `geoidheight` on even points (a receiver's own geoid,
--geoid-m + 0.75 m, so a reader that ignored it would be off by 0.75 m) and --geoid-m on
odd points, which carry no geoidheight (the reader must then apply EGM96; --geoid-m is
EGM96 at the track's origin, given by the caller).

usage: gpx_from_jsonl.py IN.jsonl OUT.gpx --vehicle ugv-1 --geoid-m -31.2 [--leap-s 18]
Prints one JSON line: {"points": n, "with_geoidheight": k}.
"""

import argparse
import datetime
import json

import gpxpy
import gpxpy.gpx

LAT_LON_DECIMALS = 9  # 0.1 mm: far below GNSS noise; loggers write 6-8
ELE_DECIMALS = 3  # mm
RECEIVER_GEOID_OFFSET_M = 0.75


def utc_of(stamp_ns, leap_s):
    utc_ns = stamp_ns - leap_s * 1_000_000_000
    s, ns = divmod(utc_ns, 1_000_000_000)
    epoch = datetime.datetime(1970, 1, 1, tzinfo=datetime.timezone.utc)
    # gpxpy writes microseconds: the stamp is rounded to them.
    return epoch + datetime.timedelta(seconds=s, microseconds=round(ns / 1000))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("jsonl")
    ap.add_argument("out")
    ap.add_argument("--vehicle", required=True)
    ap.add_argument("--geoid-m", type=float, required=True)
    ap.add_argument("--leap-s", type=int, default=18)
    a = ap.parse_args()

    fixes = []
    with open(a.jsonl) as f:
        for line in f:
            m = json.loads(line)
            if m.get("type") == "geo" and m.get("vehicle") == a.vehicle:
                fixes.append(m)
    assert fixes, f"no geo of {a.vehicle} in {a.jsonl}"

    gpx = gpxpy.gpx.GPX()
    gpx.creator = "gpx_from_jsonl.py"
    # A waypoint (a marked point, not a fix) that the reader must not take for the track.
    first = fixes[0]
    gpx.waypoints.append(
        gpxpy.gpx.GPXWaypoint(
            latitude=first["lat_deg"], longitude=first["lon_deg"], elevation=0.0, name="start"
        )
    )
    track = gpxpy.gpx.GPXTrack(name=a.vehicle)
    gpx.tracks.append(track)
    segment = gpxpy.gpx.GPXTrackSegment()
    track.segments.append(segment)
    written = []
    for i, m in enumerate(fixes):
        lat = round(m["lat_deg"], LAT_LON_DECIMALS)
        lon = round(m["lon_deg"], LAT_LON_DECIMALS)
        geoid = a.geoid_m + RECEIVER_GEOID_OFFSET_M if i % 2 == 0 else None
        ele = round(m["alt_m"] - (geoid if geoid is not None else a.geoid_m), ELE_DECIMALS)
        time = utc_of(m["stamp_ns"], a.leap_s)
        point = gpxpy.gpx.GPXTrackPoint(latitude=lat, longitude=lon, elevation=ele, time=time)
        if geoid is not None:
            point.geoid_height = round(geoid, ELE_DECIMALS)
        if i % 3 == 0:
            point.horizontal_dilution = 0.8  # a DOP, which the reader must not take for metres
        segment.points.append(point)
        written.append((lat, lon, ele, time, point.geoid_height))

    xml = gpx.to_xml(version="1.1")
    with open(a.out, "w") as f:
        f.write(xml)

    # The independent reader: gpxpy's parser reads back what was written.
    with open(a.out) as f:
        back = gpxpy.parse(f)
    assert back.version == "1.1", back.version
    points = back.tracks[0].segments[0].points
    assert len(points) == len(written), (len(points), len(written))
    for p, (lat, lon, ele, time, geoid) in zip(points, written):
        assert p.latitude == lat and p.longitude == lon, (p.latitude, lat, p.longitude, lon)
        assert p.elevation == ele, (p.elevation, ele)
        assert p.time == time, (p.time, time)
        assert p.geoid_height == geoid, (p.geoid_height, geoid)
    assert len(back.waypoints) == 1
    print(json.dumps({"points": len(points), "with_geoidheight": sum(1 for w in written if w[4] is not None)}))


if __name__ == "__main__":
    main()
