"""Reader and triangulation speed on a 100k-quad grid, as JSON (seconds, best of 3).

    python benchmarks/reader.py
"""

from __future__ import annotations

import json
import logging
import time

import numpy as np
from pxr import Usd, UsdGeom, Vt

from radiosity_usd.geometry import triangulate_faces
from radiosity_usd.io.usd_reader import read_stage


def grid(n=317):
    x, y = np.meshgrid(np.arange(n + 1, dtype=float), np.arange(n + 1, dtype=float))
    pts = np.column_stack([x.ravel(), y.ravel(), 0.01 * np.random.default_rng(1).normal(size=x.size)])
    i = (np.arange(n)[:, None] * (n + 1) + np.arange(n)[None, :]).ravel()
    verts = np.stack([i, i + 1, i + n + 2, i + n + 1], axis=1).ravel()
    return pts, np.arange(0, verts.size + 1, 4), verts


def best(f, k=3):
    out = []
    for _ in range(k):
        t0 = time.perf_counter()
        f()
        out.append(time.perf_counter() - t0)
    return min(out)


def main():
    logging.getLogger("radiosity_usd").setLevel(logging.ERROR)  # the noisy grid is non-planar on purpose
    pts, off, verts = grid()
    stage = Usd.Stage.CreateInMemory()
    mesh = UsdGeom.Mesh.Define(stage, "/Grid")
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts.astype(np.float32)))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.diff(off).astype(np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(verts.astype(np.int32)))
    print(json.dumps({
        "quads": int(off.size - 1),
        "triangulate_s": best(lambda: triangulate_faces(pts, off, verts)),
        "read_stage_s": best(lambda: read_stage(stage)),
    }))


if __name__ == "__main__":
    main()
