"""Measure peak resident memory of bakes against the up-front estimate of
radiosity_usd/budget.py, one child process per point.

    python benchmarks/memory_model.py [--quick]

Prints JSON per point (scene, max edge, estimated and actual elements,
estimated and measured extra bytes, relative error) and a summary line.  The bakes
stop after 3 shots, before any shot is recorded, so they measure the meshes' part of
the estimate (``mesh_bytes``); benchmarks/scale.py measures the whole of it.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CHILD = r"""
import json, resource, sys
from radiosity_usd.budget import estimate_bake_memory
from radiosity_usd.io.usd_reader import read_stage
from radiosity_usd.settings import Settings
from radiosity_usd.solve import solve
scene = read_stage(sys.argv[1])
settings = Settings(max_edge=float(sys.argv[2]), max_shots=3)
est = estimate_bake_memory(scene, settings.resolved(scene))
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
sol = solve(scene, settings)
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
assert sol.stats["recorded_shots"] == 0
print(json.dumps({"estimated_elements": est["elements"], "elements": sol.mesh.n_elements,
                  "vertices": sol.mesh.n_vertices, "estimated_bytes": est["mesh_bytes"], "measured_bytes": peak - base}))
"""

POINTS = [
    ("samples/cornell_box.usda", 0.02),
    ("samples/thesis_room.usda", 0.1),
    ("samples/furniture_room.usda", 0.34),
    ("samples/furniture_room.usda", 0.17),
]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="only the two smaller points")
    args = ap.parse_args(argv)
    errors = []
    for scene, h in POINTS[:2] if args.quick else POINTS:
        out = subprocess.run([sys.executable, "-c", CHILD, scene, str(h)], capture_output=True, text=True,
                             cwd=ROOT, check=True).stdout.strip().splitlines()[-1]
        row = {"scene": scene, "max_edge_m": h, **json.loads(out)}
        row["relative_error"] = round(row["estimated_bytes"] / row["measured_bytes"] - 1.0, 3)
        errors.append(row["relative_error"])
        print(json.dumps(row), flush=True)
    print(json.dumps({"summary": "estimate vs measured peak extra RSS", "max_abs_relative_error": max(map(abs, errors))}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
