"""Adaptive subdivision along shadow boundaries (issue 5): error against vertices, and thesis Fig. 5.4.

    .venv/bin/python benchmarks/adaptive.py                 # both parts, JSON on stdout
    .venv/bin/python benchmarks/adaptive.py --part error    # only the error sweep (about 1 min)
    .venv/bin/python benchmarks/adaptive.py --part fig54    # only the Chin-Feiner / area-driven table
    .venv/bin/python benchmarks/adaptive.py --chart docs/images/adaptive_error.png

*error*: the sharp-penumbra scene (samples/sharp_penumbra.usda: a 0.4 m emitter
facing up at z = 0, a black 0.5 m blocker at 1.35 m, a 3 m receiver of 2 x 2
quads at 1.5 m; penumbra about 0.044 m wide).  Random points on the receiver,
the baked vertex values interpolated linearly over the output triangles,
against the exact answer there (the emitter clipped by the projected blocker,
Baum's formula: tests/exact_penumbra.py).  L1 relative error = sum |diff| /
sum exact, against the receiver's vertex count, for uniform meshes (bisection
levels) and adaptive meshes (refinement tolerances), these with their new
points on the light's shadow boundaries (the default) and at edge midpoints.

*fig54*: for samples/box_under_light.usda and samples/chair_under_light.usda,
input polygons, output polygons (shadow fragments), source pieces and seconds
of :func:`radiosity_usd.solve.adaptive.shadow_fragments`, Chin-Feiner (source split
up front) against the area-driven traversal.  The chair takes minutes.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from exact_penumbra import exact_radiosity, interpolate_on_triangles  # noqa: E402

from radiosity_usd.io.usd_reader import read_stage  # noqa: E402
from radiosity_usd.meshing import LUMINANCE  # noqa: E402
from radiosity_usd.settings import Settings  # noqa: E402
from radiosity_usd.solve import solve
from radiosity_usd.shadow_volumes import shadow_fragments  # noqa: E402
from radiosity_usd.solve.adaptive import AdaptiveOptions, solve_adaptive

UNIFORM_EDGES = (0.2, 0.1, 0.0707, 0.05, 0.0354, 0.025)
ADAPTIVE_TOLERANCES = (1e-5, 3e-6, 1e-6, 7e-7, 5e-7, 3e-7, 1e-7, 3e-8)


def _receiver_error(scene, sol, n=100_000, seed=0):
    m = sol.mesh
    rf = [f for f in range(scene.n_faces) if scene.meshes[scene.face_mesh[f]].prim_path.endswith("Receiver")]
    sel = np.isin(m.element_face, rf)
    P = m.ref_points[m.vertex_point[m.element_vertices[sel]]]
    vals = (sol.radiosity @ LUMINANCE)[m.element_vertices[sel]]
    lo, hi = P.reshape(-1, 3).min(axis=0), P.reshape(-1, 3).max(axis=0)
    q = np.random.default_rng(seed).uniform(lo[:2], hi[:2], (n, 2))
    got = interpolate_on_triangles(P[..., :2], vals, q)
    pts = scene.points
    # the geometry as read (float32 in the file): half sizes and heights from the scene
    def half(name):
        f = [f for f in range(scene.n_faces) if scene.meshes[scene.face_mesh[f]].prim_path.endswith(name)][0]
        v = pts[scene.face_vertices[scene.face_offsets[f]:scene.face_offsets[f + 1]]]
        return float(v[:, 0].max()), float(v[0, 2])
    e, _ = half("Emitter")
    b, zb = half("Blocker")
    zr = float(P[0, 0, 2])
    rho = float(scene.face_reflectance[rf[0]] @ LUMINANCE)
    big_e = float(np.pi * scene.face_emission[scene.face_emission.sum(axis=1).argmax()] @ LUMINANCE)
    ex = exact_radiosity(np.column_stack([q, np.full(n, zr)]), e=e, b=b, zb=zb, zr=zr, rho=rho, radiosity_emitter=big_e)
    nv = int(np.unique(m.vertex_point[m.element_vertices[sel]]).size)
    return float(np.abs(got - ex).sum() / ex.sum()), nv


def error_sweep(uniform_edges=UNIFORM_EDGES, tolerances=ADAPTIVE_TOLERANCES):
    scene = read_stage(ROOT / "samples" / "sharp_penumbra.usda")
    solve(scene, Settings(max_edge=0.5, subdivision="adaptive", tolerance=0.5))  # compile outside the timings
    rows = []
    for h in uniform_edges:
        t = time.perf_counter()
        sol = solve(scene, Settings(max_edge=h))
        dt = time.perf_counter() - t
        err, nv = _receiver_error(scene, sol)
        rows.append(dict(method="uniform", max_edge=h, receiver_vertices=nv, l1=err, seconds=dt))
        print(json.dumps(rows[-1]), file=sys.stderr)
    # "adaptive": the default, new points on the light's shadow boundaries where they cross an
    # edge; "adaptive_midpoints": every split at the edge's midpoint (boundary_split=None)
    for method, split in (("adaptive", AdaptiveOptions.boundary_split), ("adaptive_midpoints", None)):
        for tol in tolerances:
            t = time.perf_counter()
            sol = solve_adaptive(scene, Settings(max_edge=0.5),
                                 options=AdaptiveOptions(tolerance=tol, boundary_split=split))
            dt = time.perf_counter() - t
            err, nv = _receiver_error(scene, sol)
            rows.append(dict(method=method, tolerance=tol, max_edge=0.5, receiver_vertices=nv, l1=err, seconds=dt,
                             refinement_rounds=sol.stats["refinement_rounds"]))
            print(json.dumps(rows[-1]), file=sys.stderr)
    target = 1e-3

    def fewest(method):
        return min((r["receiver_vertices"] for r in rows if r["method"] == method and r["l1"] <= target), default=None)

    summary = dict(target_l1=target, uniform_vertices=fewest("uniform"), adaptive_vertices=fewest("adaptive"),
                   adaptive_midpoints_vertices=fewest("adaptive_midpoints"))
    for key, name in (("ratio", "adaptive_vertices"), ("ratio_midpoints", "adaptive_midpoints_vertices")):
        if summary["uniform_vertices"] and summary[name]:
            summary[key] = summary["uniform_vertices"] / summary[name]
    return rows, summary


def fig54(names=("box_under_light", "chair_under_light")):
    rows = []
    # the first traversal of a process loads the kernels: once, untimed, on the small scene
    shadow_fragments(read_stage(ROOT / "samples" / f"{names[0]}.usda"), "area_driven")
    for name in names:
        scene = read_stage(ROOT / "samples" / f"{name}.usda")
        for method in ("chin_feiner", "area_driven"):
            r = shadow_fragments(scene, method)
            r["scene"] = name
            rows.append(r)
            print(json.dumps(r), file=sys.stderr)
    return rows


def chart(rows, path):
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:  # optional
        print("matplotlib is not installed: no chart", file=sys.stderr)
        return
    fig, ax = plt.subplots(figsize=(6, 4))
    for method, style in (("uniform", "o-"), ("adaptive", "s-"), ("adaptive_midpoints", "^--")):
        r = sorted((x for x in rows if x["method"] == method), key=lambda x: x["receiver_vertices"])
        ax.loglog([x["receiver_vertices"] for x in r], [x["l1"] for x in r], style, label=method)
    ax.axhline(1e-3, color="grey", lw=0.8, ls="--", label="0.1 % L1")
    ax.set_xlabel("receiver vertices")
    ax.set_ylabel("L1 relative error between vertices")
    ax.set_title("sharp penumbra (0.044 m): error against vertices")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=".png", dir=out.parent)
    os.close(fd)
    fig.savefig(tmp, dpi=120)
    os.chmod(tmp, 0o644)
    os.replace(tmp, out)
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--part", choices=("all", "error", "fig54"), default="all")
    p.add_argument("--chart", help="PNG of the error sweep (log-log), e.g. docs/images/adaptive_error.png")
    args = p.parse_args(argv)
    out = {}
    if args.part in ("all", "error"):
        rows, summary = error_sweep()
        out["error"] = dict(rows=rows, summary=summary)
        if args.chart:
            chart(rows, args.chart)
    if args.part in ("all", "fig54"):
        out["fig54"] = fig54()
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
