#!/usr/bin/env python3
"""Independent check of xface-core's GeoJSON export (GET /v1/export/geojson).

    python3 deploy/check_geojson.py FILE_OR_URL --scenario SCENARIO.toml [--seed N] [--token T]

It shares no code with the Rust side. It parses the export with the PyPI `geojson` package
(`is_valid`), checks the RFC 7946 rules itself (longitude/latitude ranges, closed rings with
at least four positions, outer rings counter-clockwise and holes clockwise, no `crs` member),
checks every feature has a `layer` property, and checks that every Point with a `cell`
property (survivors, pending detections, agents) lies where the scenario's `[geo]` puts that
cell's centre (pyproj's geodesic, within 0.5 m): the azimuthal-equidistant rule of docs/file-formats.md,
a geodesic from the origin (centre of cell (0, 0)) with the planar bearing and distance of
x * cell_m east and y * cell_m south, turned clockwise by rotation_deg. For areas with a
`cells` property (sectors, scanned ground, the search area) it also compares the ellipsoidal
area (pyproj) with cells * cell_m^2.

`--seed` is accepted for the same command line as xface-core; it matters only for a scenario
whose width, height or cell_m are ranges, which this script cannot resolve by itself (the
draw is the Rust generator's): then the export's own `mission` feature supplies the values,
and they are checked to lie within the ranges.

Exit status: 0 with a one-line summary when everything holds; 1 with one line per problem
(at most 25) when the export breaks a rule; 2 when the input cannot be read.
Needs Python 3.11+ (tomllib) and the PyPI packages geojson and pyproj.
"""

import argparse
import json
import math
import sys
import tomllib
import urllib.request
from collections import Counter

try:
    import geojson
    import pyproj
except ImportError as e:  # pragma: no cover - a setup problem, said plainly
    print(f"check_geojson: missing Python package ({e}); pip install geojson pyproj",
          file=sys.stderr)
    sys.exit(2)

GEOD = pyproj.Geod(ellps="WGS84")
CELL_TOL_M = 0.5
AREA_REL_TOL = 0.005
MAX_REPORTED = 25


class Problems:
    def __init__(self):
        self.items = []

    def add(self, where, what):
        self.items.append(f"{where}: {what}")


def read_input(src, token):
    if src.startswith(("http://", "https://")):
        req = urllib.request.Request(src)
        if token:
            req.add_header("Authorization", f"Bearer {token}")
        with urllib.request.urlopen(req, timeout=30) as resp:  # noqa: S310 - user's URL
            return resp.read().decode("utf-8")
    with open(src, encoding="utf-8") as fh:
        return fh.read()


def fixed(scenario, key, default, mission, seed):
    """A scenario number: fixed as written, or from the export when written as a range."""
    v = scenario.get(key, default)
    if isinstance(v, list):
        got = (mission or {}).get(key)
        if got is None:
            raise SystemExit(f"check_geojson: {key} is a range {v} in the scenario and the "
                             f"export has no mission feature to say what seed {seed} drew")
        if not (v[0] <= got <= v[1]):
            raise SystemExit(f"check_geojson: the export's {key} = {got} is outside the "
                             f"scenario's range {v}")
        return got
    return v


def cell_centre(geo, cell_m, x, y):
    lat0, lon0 = geo["origin"]
    rot = math.radians(geo.get("rotation_deg", 0.0))
    e, n = x * cell_m, -y * cell_m
    s, c = math.sin(rot), math.cos(rot)
    e, n = e * c + n * s, -e * s + n * c
    dist = math.hypot(e, n)
    if dist == 0.0:
        return lat0, lon0
    lon, lat, _ = GEOD.fwd(lon0, lat0, math.degrees(math.atan2(e, n)), dist)
    return lat, (lon + 180.0) % 360.0 - 180.0


def planar_area(ring):
    """Shoelace in (lon, lat): positive for counter-clockwise."""
    return sum(a[0] * b[1] - b[0] * a[1] for a, b in zip(ring, ring[1:])) / 2.0


def check_position(p, where, probs):
    if not isinstance(p, list) or len(p) not in (2, 3) or \
            not all(isinstance(v, (int, float)) and math.isfinite(v) for v in p):
        probs.add(where, f"bad position {p!r}")
        return False
    lon, lat = p[0], p[1]
    if not (-180.0 <= lon <= 180.0) or not (-90.0 <= lat <= 90.0):
        probs.add(where, f"position {p!r} out of range (RFC 7946 is [lon, lat])")
        return False
    return True


def check_polygon(rings, where, probs):
    """Checks one Polygon's rings; returns its ellipsoidal area in m^2 (None if broken)."""
    if not rings:
        probs.add(where, "polygon without rings")
        return None
    total = 0.0
    for k, ring in enumerate(rings):
        w = f"{where} ring {k}"
        if len(ring) < 4:
            probs.add(w, f"{len(ring)} positions, a linear ring needs at least 4")
            return None
        if not all(check_position(p, w, probs) for p in ring):
            return None
        if ring[0] != ring[-1]:
            probs.add(w, "not closed (first position != last)")
            return None
        a = planar_area(ring)
        if k == 0 and a <= 0:
            probs.add(w, "outer ring is not counter-clockwise (RFC 7946 3.1.6)")
        if k > 0 and a >= 0:
            probs.add(w, "hole is not clockwise (RFC 7946 3.1.6)")
        lons, lats = [p[0] for p in ring], [p[1] for p in ring]
        geod_area, _ = GEOD.polygon_area_perimeter(lons, lats)
        total += geod_area if k == 0 else -abs(geod_area)
    return total


def check_geometry(g, where, probs):
    """Returns the area in m^2 for Polygon/MultiPolygon, else None."""
    if g is None:
        return None
    if "crs" in g:
        probs.add(where, "geometry has a crs member (RFC 7946 removed it)")
    t, coords = g.get("type"), g.get("coordinates")
    if t == "Point":
        check_position(coords, where, probs)
    elif t in ("MultiPoint", "LineString"):
        if t == "LineString" and len(coords) < 2:
            probs.add(where, "LineString with fewer than 2 positions")
        for p in coords:
            check_position(p, where, probs)
    elif t == "MultiLineString":
        for line in coords:
            for p in line:
                check_position(p, where, probs)
    elif t == "Polygon":
        return check_polygon(coords, where, probs)
    elif t == "MultiPolygon":
        areas = [check_polygon(poly, f"{where} polygon {i}", probs)
                 for i, poly in enumerate(coords)]
        return None if any(a is None for a in areas) else sum(areas)
    elif t == "GeometryCollection":
        for i, sub in enumerate(g.get("geometries", [])):
            check_geometry(sub, f"{where} geometry {i}", probs)
    else:
        probs.add(where, f"unknown geometry type {t!r}")
    return None


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("source", help="GeoJSON file or http(s) URL of /v1/export/geojson")
    ap.add_argument("--scenario", required=True, help="the scenario TOML the core runs")
    ap.add_argument("--seed", type=int, default=0, help="the core's --seed (see above)")
    ap.add_argument("--token", help="bearer token, for a core run with --protect-reads")
    args = ap.parse_args(argv)

    try:
        text = read_input(args.source, args.token)
        with open(args.scenario, "rb") as fh:
            scenario = tomllib.load(fh)
    except (OSError, ValueError) as e:
        print(f"check_geojson: cannot read input: {e}", file=sys.stderr)
        return 2
    geo = scenario.get("geo")
    if not geo or "origin" not in geo:
        print(f"check_geojson: {args.scenario} has no [geo] origin: there is nothing to "
              f"place cells with", file=sys.stderr)
        return 2
    try:
        raw = json.loads(text)
    except ValueError as e:
        print(f"check_geojson: {args.source} is not JSON: {e}")
        return 1

    probs = Problems()
    obj = geojson.loads(text)
    if not obj.is_valid:
        for err in obj.errors() if isinstance(obj.errors(), list) else [obj.errors()]:
            probs.add("geojson package", f"not valid: {err}")
    if raw.get("type") != "FeatureCollection":
        probs.add("top level", f"type is {raw.get('type')!r}, not FeatureCollection")
    if "crs" in raw:
        probs.add("top level", "crs member present (RFC 7946 removed it)")
    features = raw.get("features", [])
    mission = next((f.get("properties") for f in features
                    if (f.get("properties") or {}).get("layer") == "mission"), None)
    cell_m = float(fixed(scenario, "cell_m", 20.0, mission, args.seed))
    width = int(fixed(scenario, "width", 0, mission, args.seed))
    height = int(fixed(scenario, "height", 0, mission, args.seed))
    if mission:
        for key, want in (("cell_m", cell_m), ("width", width), ("height", height)):
            if mission.get(key) != want:
                probs.add("mission feature", f"{key} = {mission.get(key)}, scenario says {want}")

    layers = Counter()
    placed, worst_m, areas = 0, 0.0, 0
    for i, f in enumerate(features):
        props = f.get("properties") or {}
        layer = props.get("layer")
        where = f"feature {i} ({layer or 'no layer'})"
        if f.get("type") != "Feature":
            probs.add(where, f"type is {f.get('type')!r}")
        if not isinstance(layer, str) or not layer:
            probs.add(where, "no layer property")
        layers[layer] += 1
        if "crs" in f:
            probs.add(where, "crs member present")
        g = f.get("geometry")
        area = check_geometry(g, where, probs)
        cell = props.get("cell")
        if g and g.get("type") == "Point" and cell is not None:
            if not (isinstance(cell, list) and len(cell) == 2 and
                    all(isinstance(v, int) for v in cell)):
                probs.add(where, f"cell {cell!r} is not [x, y]")
            elif not (0 <= cell[0] < width and 0 <= cell[1] < height):
                probs.add(where, f"cell {cell} is off the {width} x {height} grid")
            else:
                lat, lon = cell_centre(geo, cell_m, cell[0], cell[1])
                plon, plat = g["coordinates"][0], g["coordinates"][1]
                _, _, d = GEOD.inv(lon, lat, plon, plat)
                worst_m = max(worst_m, d)
                placed += 1
                if d > CELL_TOL_M:
                    probs.add(where, f"cell {cell} is {d:.2f} m from where [geo] puts it "
                                     f"({lat:.7f}, {lon:.7f})")
        if area is not None and isinstance(props.get("cells"), int):
            want = props["cells"] * cell_m * cell_m
            areas += 1
            if abs(area - want) > AREA_REL_TOL * want + 1.0:
                probs.add(where, f"area {area:.0f} m^2, but {props['cells']} cells of "
                                 f"{cell_m} m make {want:.0f} m^2")

    if probs.items:
        for line in probs.items[:MAX_REPORTED]:
            print(f"FAIL {line}")
        more = len(probs.items) - MAX_REPORTED
        if more > 0:
            print(f"FAIL ... and {more} more")
        print(f"check_geojson: {args.source}: {len(probs.items)} problem(s)")
        return 1
    summary = ", ".join(f"{n} {k}" for k, n in sorted(layers.items(), key=lambda kv: str(kv[0])))
    print(f"ok: {args.source}: {len(features)} features ({summary}); {placed} cell points "
          f"within {worst_m:.3f} m of [geo]; {areas} areas match their cell counts")
    return 0


if __name__ == "__main__":
    sys.exit(main())
