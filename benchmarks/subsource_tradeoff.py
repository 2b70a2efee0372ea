"""Speed against accuracy of the subsource settings on the Cornell box; prints JSON.

    .venv/bin/python benchmarks/subsource_tradeoff.py

The reference is the same mesh shot with fine subsources (max subsource edge
0.03 m, near distance 3); each configuration reports its wall time, rays and
the mean / 95th-percentile / max relative difference (summed over RGB) of the
vertex radiosity from that reference.  Slow: the reference takes minutes.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from radiosity_usd.io.usd_reader import read_stage
from radiosity_usd.settings import Settings
from radiosity_usd.solve import solve

ROOT = Path(__file__).resolve().parents[1]

CONFIGS = [
    ("reference", dict(max_subsource_edge=0.03, near_distance=3.0)),
    ("default", dict()),
    ("subsource_edge_8x", dict(max_subsource_edge=0.24)),
    ("no_edge_limit_near2", dict(max_subsource_edge=10.0, near_distance=2.0)),
    ("no_edge_limit", dict(max_subsource_edge=10.0)),
]


def main() -> int:
    scene = read_stage(ROOT / "samples" / "cornell_box.usda")
    solve(scene, Settings(max_edge=0.2, tolerance=0.5))  # compile outside the timings
    ref = None
    rows = []
    for name, kw in CONFIGS:
        t = time.perf_counter()
        sol = solve(scene, Settings(tolerance=1e-3, **kw))
        dt = time.perf_counter() - t
        b = sol.radiosity[sol.mesh.vertex_receiver]
        if ref is None:
            ref = b
        rel = np.abs(b - ref).sum(axis=1) / np.maximum(ref.sum(axis=1), 1e-12)
        rows.append(
            dict(
                config=name,
                settings=kw,
                time_s=round(dt, 3),
                shots=sol.stats["shots"],
                rays=sol.stats["rays"],
                mean_rel_diff=float(rel.mean()),
                p95_rel_diff=float(np.percentile(rel, 95)),
                max_rel_diff=float(rel.max()),
            )
        )
        print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    print(json.dumps({"benchmark": "subsource_tradeoff", "scene": "samples/cornell_box.usda", "rows": rows}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
