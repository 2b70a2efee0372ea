"""Cost against input tessellation (issue 22): the same scene with its surfaces given as
1 x 1 up to 256 x 256 quads, baked with default settings; shots, time and peak memory.

    python benchmarks/tessellation.py [--scenes cornell,room] [--n 1,2,4,...,256]
        [--max-seconds 120] [--json OUT]

* ``cornell``: a 1 m box open at the front; floor, back, left and right walls and ceiling
  as n x n quads sharing their points; two blocks standing on the floor, their faces
  max(1, 3 n / 8) quads a side; a 0.25 m light 1 mm under the ceiling's centre (the ceiling
  uncut above it, so the light does not depend on n).
* ``room``: a 10 x 8 x 3 m room; floor and ceiling n x n quads, walls n x max(1, 3 n / 10);
  40 boxes standing on the floor, their faces max(1, n / 32) quads a side; three 1 m
  lights 1 mm under the ceiling.

The light and the geometry are the same at every n; only the input tessellation differs.
Each point bakes in a child process (``benchmarks/scale.py``'s, killed after
``--max-seconds``); a point that does not finish reports the shots it made and its
residual, and the bake's own up-front estimate.  The summary gives each finished series'
spread (max / min) of shots and time, which issue 22 asks to keep within 2.  Prints JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import tempfile
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import scale  # noqa: E402
from reference_scenes import GREEN, RED, WHITE, _add, box_faces, grid_quads  # noqa: E402

from radiosity_usd.scenes.samples import _export, _new_stage, _preview_material  # noqa: E402

SIZES = (1, 2, 4, 8, 16, 32, 64, 128, 256)
#: the light's distance under the ceiling (m)
LIGHT_DROP = 1e-3


def _light(stage, name, x0, x1, y0, y1, z, le):
    """Light ``name``: a quad facing down, black, of radiance ``le``, with its own material."""
    m = _preview_material(stage, f"/World/Materials/{name}", diffuse=(0, 0, 0), emissive=(le,) * 3)
    _add(stage, f"/World/{name}", [(np.array([(x0, y0, z), (x0, y1, z), (x1, y1, z), (x1, y0, z)], float),
                                    [[0, 1, 2, 3]])], m)


def cornell(path, n: int, *, light_le: float = 8.0) -> pathlib.Path:
    stage, _ = _new_stage("Z", 1.0, None, "/World")
    white = _preview_material(stage, "/World/Materials/White", diffuse=WHITE, emissive=None)
    red = _preview_material(stage, "/World/Materials/Red", diffuse=RED, emissive=None)
    green = _preview_material(stage, "/World/Materials/Green", diffuse=GREEN, emissive=None)
    room = box_faces((0, 0, 0), (1, 1, 1), n, inward=True, skip=("ylo",))
    _add(stage, "/World/Room/Floor", [room["bottom"]], white)
    _add(stage, "/World/Room/Back", [room["yhi"]], white)
    _add(stage, "/World/Room/Left", [room["xlo"]], red)
    _add(stage, "/World/Room/Right", [room["xhi"]], green)
    _add(stage, "/World/Room/Ceiling", [room["top"]], white)
    _light(stage, "Light", 0.375, 0.625, 0.375, 0.625, 1.0 - LIGHT_DROP, light_le)
    k = max(1, (3 * n) // 8)
    _add(stage, "/World/ShortBlock", list(box_faces((0.18, 0.22, 0.0), (0.48, 0.52, 0.3), k).values()), white)
    _add(stage, "/World/TallBlock", list(box_faces((0.56, 0.5, 0.0), (0.86, 0.8, 0.6), k).values()), white)
    stage.GetRootLayer().documentation = f"benchmarks/tessellation.py cornell(n={n})"
    return _export(stage, path)


def room(path, n: int, *, light_le: float = 3.0, seed: int = 5) -> pathlib.Path:
    X, Y, Z = 10.0, 8.0, 3.0
    stage, _ = _new_stage("Z", 1.0, None, "/World")
    wall = _preview_material(stage, "/World/Materials/Wall", diffuse=(0.6,) * 3, emissive=None)
    floor = _preview_material(stage, "/World/Materials/Floor", diffuse=(0.4,) * 3, emissive=None)
    boxm = _preview_material(stage, "/World/Materials/Box", diffuse=(0.7, 0.5, 0.3), emissive=None)
    faces = box_faces((0, 0, 0), (X, Y, Z), 1, inward=True)
    nz = max(1, (3 * n) // 10)
    parts = {}
    for key, (pts, quad) in faces.items():
        c = np.asarray(pts)[np.asarray(quad[0])]
        vertical_first = abs((c[1] - c[0])[2]) > 0  # a wall whose first edge goes up
        nu, nv = (n, n) if key in ("bottom", "top") else ((nz, n) if vertical_first else (n, nz))
        parts[key] = grid_quads(c, nu, nv)
    _add(stage, "/World/Room/Floor", [parts["bottom"]], floor)
    _add(stage, "/World/Room/Ceiling", [parts["top"]], wall)
    _add(stage, "/World/Room/Walls", [parts[k] for k in ("xlo", "xhi", "ylo", "yhi")], wall)
    for i, x in enumerate((2.0, 5.0, 8.0)):
        _light(stage, f"Light{i}", x - 0.5, x + 0.5, 3.5, 4.5, Z - LIGHT_DROP, light_le)
    rng = np.random.default_rng(seed)
    k = max(1, n // 32)
    for b in range(40):
        i, j = b % 8, b // 8
        x0, y0 = 0.4 + i * 1.2 + rng.uniform(0, 0.3), 0.4 + j * 1.5 + rng.uniform(0, 0.4)
        w, d, h = rng.uniform(0.4, 0.8), rng.uniform(0.4, 0.9), rng.uniform(0.3, 1.2)
        _add(stage, f"/World/Boxes/Box{b:02d}",
             list(box_faces((x0, y0, 0.0), (x0 + w, y0 + d, h), k, skip=("bottom",)).values()), boxm)
    stage.GetRootLayer().documentation = f"benchmarks/tessellation.py room(n={n})"
    return _export(stage, path)


SCENES = {"cornell": cornell, "room": room}


def _spread(rows, key):
    vals = [r[key] for r in rows if r.get("finished") and r.get(key)]
    return round(max(vals) / min(vals), 3) if len(vals) >= 2 else None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", default="cornell,room")
    ap.add_argument("--n", default=",".join(map(str, SIZES)))
    ap.add_argument("--max-seconds", type=float, default=120.0)
    ap.add_argument("--json", type=pathlib.Path)
    args = ap.parse_args(argv)
    sizes = [int(x) for x in args.n.split(",")]
    report = {"benchmark": "tessellation", "started_utc": time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime()),
              "max_seconds": args.max_seconds, "machine": {"cpus": os.cpu_count(), "loadavg_at_start": os.getloadavg()}, "scenes": {}}
    with tempfile.TemporaryDirectory(prefix="radiosity_usd-tess-") as tmp:
        for name in args.scenes.split(","):
            rows = []
            for n in sizes:
                path = SCENES[name](pathlib.Path(tmp) / f"{name}_{n}.usda", n)
                row = scale.run_point(path, pathlib.Path(tmp) / f"{name}_{n}_baked.usda", {},
                                      max_seconds=args.max_seconds)
                keep = {k: row.get(k) for k in ("finished", "status", "wall_s", "time_total_s", "input_polygons",
                                                 "vertices", "shots", "residual", "rays", "peak_rss_bytes",
                                                 "stage_s", "error")}
                est = row.get("estimate") or {}
                keep.update(n=n, estimate_s=est.get("seconds"), estimate_shots=est.get("shots"))
                rows.append(keep)
                print(json.dumps({"scene": name, **keep}), file=sys.stderr)
            report["scenes"][name] = {"rows": rows, "shots_spread": _spread(rows, "shots"),
                                      "time_spread": _spread(rows, "time_total_s"),
                                      "finished": [r["n"] for r in rows if r["finished"]]}
    text = json.dumps(report, indent=1)
    if args.json:
        args.json.write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
