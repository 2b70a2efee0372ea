"""Benchmark: bake the bundled Cornell box; print JSON.

    .venv/bin/python benchmarks/bake.py [--repeat N] [--max-edge M]

Reports vertices, shots, rays, the bake time including numba compilation (a
fresh, empty NUMBA_CACHE_DIR for this process, so the first bake compiles for
real) and excluding it (best of the following runs), rays per second of the
shooting stage, and the mean / max relative difference of the furnace box
from its analytic answer B = pi L_e / (1 - rho).  The machine is shared and
noisy: compare numbers measured in the same run.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=2, help="warm bakes after the first (default 2)")
    ap.add_argument("--max-edge", type=float, default=None, help="metres (default: the bake default)")
    args = ap.parse_args()
    if "NUMBA_CACHE_DIR" not in os.environ:
        # must happen before numba is imported
        os.environ["NUMBA_CACHE_DIR"] = tempfile.mkdtemp(prefix="radiosity_bench_numba_")
    import numpy as np

    import numba

    from radiosity_usd import Settings, bake

    out_dir = Path(tempfile.mkdtemp(prefix="radiosity_bench_"))
    sample = ROOT / "samples" / "cornell_box.usda"
    settings = Settings(max_edge=args.max_edge)
    t = time.perf_counter()
    first = bake(sample, out_dir / "cold.usda", settings)
    cold = time.perf_counter() - t
    warm = []
    last = first
    for i in range(args.repeat):
        t = time.perf_counter()
        last = bake(sample, out_dir / f"warm{i}.usda", settings)
        warm.append(time.perf_counter() - t)
    s = last.stats
    furnace = bake(ROOT / "samples" / "furnace_box.usda", out_dir / "furnace.usda", Settings(tolerance=1e-5))
    b = furnace.solution.radiosity[furnace.solution.mesh.vertex_receiver]
    rho, le = 0.5, 1.0
    exact = np.pi * le / (1 - rho)
    rel = np.abs(b / exact - 1.0)
    report = {
        "benchmark": "bake",
        "scene": "samples/cornell_box.usda",
        "threads": numba.get_num_threads(),
        "vertices": s["vertices"],
        "elements": s["elements"],
        "shots": s["shots"],
        "rays": s["rays"],
        "residual": s["residual"],
        "max_edge_m": last.solution.settings.max_edge,
        "time_bake_including_jit_s": round(cold, 3),
        "time_bake_excluding_jit_s": round(min(warm), 3) if warm else None,
        "time_shoot_s": round(s["time_shoot_s"], 3),
        "rays_per_second": round(s["rays"] / s["time_shoot_s"]) if s["time_shoot_s"] > 0 else None,
        "furnace_vertices": furnace.stats["vertices"],
        "furnace_mean_relative_difference": float(rel.mean()),
        "furnace_max_relative_difference": float(rel.max()),
    }
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
