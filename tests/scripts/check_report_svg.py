#!/usr/bin/env python3
"""Reads every SVG of a `boresight calibrate --report DIR` with Python's own XML parser
(independent of the Rust writer) and prints, as one JSON object keyed by file name, what
the e2e test checks: each <polyline>'s stroke colour and point count, how many <polygon>s
there are of each fill colour and vertex count, and every <text>'s content (kept small:
the test reads it through a pipe). Exits non-zero, naming the
file, if one does not parse or is not an SVG document."""

import json
import pathlib
import sys
import xml.etree.ElementTree as ET

SVG = "{http://www.w3.org/2000/svg}"


def points(attr):
    return [p for p in (attr or "").split() if p]


def summarise(path):
    root = ET.parse(path).getroot()
    if root.tag != SVG + "svg":
        raise ValueError(f"root element is {root.tag}, not svg")
    out = {"polylines": [], "polygons": {}, "texts": []}
    for el in root.iter():
        tag = el.tag.removeprefix(SVG)
        if tag == "polyline":
            out["polylines"].append(
                {"stroke": el.get("stroke", "").upper(), "points": len(points(el.get("points")))}
            )
        elif tag == "polygon":
            key = f'{el.get("fill", "").upper()} {len(points(el.get("points")))}'
            out["polygons"][key] = out["polygons"].get(key, 0) + 1
        elif tag == "text":
            out["texts"].append("".join(el.itertext()))
    return out


def main():
    directory = pathlib.Path(sys.argv[1])
    result = {}
    for path in sorted(directory.glob("*.svg")):
        try:
            result[path.name] = summarise(path)
        except (ET.ParseError, ValueError) as e:
            print(f"{path}: {e}", file=sys.stderr)
            return 1
    json.dump(result, sys.stdout)
    return 0


if __name__ == "__main__":
    sys.exit(main())
