"""Two-level bakes and power-centred rays against one-level bakes (issue 10).

    .venv/bin/python benchmarks/two_level.py [--scene samples/cornell_box.usda] [--max-edge 0.015]
        [--coarse 0.03,0.06] [--points 200000] [--json out.json]

The reference is a one-level bake of the output mesh (``--max-edge``) with
subsources half the default edge (2 x max edge), power-centred rays and every
shot's rays cast anew (no recorded shots, solver.ShotRows).  Every
bake is compared with it at ``--points`` surface points, drawn area-weighted on
the reference's receiving elements (front sides), where each bake's vertex
luminance is interpolated linearly on its own mesh: L1 and signed error as a
share of the reference's integral.  Rows:

* ``one-level`` on the output mesh with the default subsources: as a bake does
  (recorded shots), every shot cast anew, and rays from the area centroid (the
  code before both);
* ``one-level coarse``: the default bake of each coarse edge;
* ``two-level``: ``solve`` with ``indirect_max_edge`` = each coarse edge (its
  output mesh has the same max edge as the reference's; the nested refinement
  puts its points elsewhere, hence the comparison at surface points), with and
  without recorded shots.

Seconds are wall seconds of meshing and shooting in the same run (BSP and
reading excluded); compare them as ratios.  Prints JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from exact_penumbra import interpolate_on_triangles  # noqa: E402 (tests/: independent helper)
from radiosity_usd.solve import hybrid as solver  # noqa: E402
from radiosity_usd.io.usd_reader import read_stage  # noqa: E402
from radiosity_usd.meshing import LUMINANCE, build_receiver_mesh  # noqa: E402
from radiosity_usd.accel import build_occluders, occluder_faces  # noqa: E402
from radiosity_usd.settings import Settings
from radiosity_usd.solve import solve
from radiosity_usd.solve.hybrid import shoot_progressive
from radiosity_usd.surface_values import apply_textures  # noqa: E402


def _frame(p):
    n = np.cross(p[1] - p[0], p[2] - p[0])
    n /= np.linalg.norm(n)
    u = (p[1] - p[0]) / np.linalg.norm(p[1] - p[0])
    return u, np.cross(n, u)


def front_triangles(mesh, radiosity):
    """(face, corner points, corner luminance) of the receiving front-side elements."""
    sel = (mesh.element_side == 0) & mesh.vertex_receiver[mesh.element_vertices[:, 0]]
    ev = mesh.element_vertices[sel]
    return mesh.element_face[sel], mesh.ref_points[mesh.vertex_point[ev]], (radiosity @ LUMINANCE)[ev]


def sample_points(face, pts, n, seed=0):
    rng = np.random.default_rng(seed)
    area = 0.5 * np.linalg.norm(np.cross(pts[:, 1] - pts[:, 0], pts[:, 2] - pts[:, 0]), axis=1)
    i = rng.choice(area.size, n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    flip = r1 + r2 > 1
    r1[flip], r2[flip] = 1 - r1[flip], 1 - r2[flip]
    p = pts[i]
    x = p[:, 0] + r1[:, None] * (p[:, 1] - p[:, 0]) + r2[:, None] * (p[:, 2] - p[:, 0])
    return face[i], x + (p.mean(axis=1) - x) * 1e-7  # just inside the element


def values_at(tris, sface, sx):
    face, pts, val = tris
    out = np.full(sx.shape[0], np.nan)
    for f in np.unique(sface):
        q = np.nonzero(sface == f)[0]
        e = np.nonzero(face == f)[0]
        u, v = _frame(pts[e[0]])
        t2 = np.stack([pts[e] @ u, pts[e] @ v], axis=-1)
        out[q] = interpolate_on_triangles(t2, val[e], np.stack([sx[q] @ u, sx[q] @ v], axis=1))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="samples/cornell_box.usda")
    ap.add_argument("--max-edge", type=float, default=0.015)
    ap.add_argument("--coarse", default="0.03,0.06", help="coarse max edges (m), comma separated")
    ap.add_argument("--points", type=int, default=200_000)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    coarse_edges = [float(x) for x in args.coarse.split(",")]
    scene = read_stage(args.scene)
    hf = args.max_edge
    bsp = build_occluders(scene)
    faces = occluder_faces(scene)

    def one_level(h, origin="power", rows=None, **kw):
        s = Settings(max_edge=h, indirect_max_edge=h, **kw).resolved(scene)
        t = time.perf_counter()
        mesh = build_receiver_mesh(scene, h, crease_angle_deg=s.crease_angle, max_subsource_power=s.max_subsource_power)
        apply_textures(scene, mesh)
        b, st = shoot_progressive(mesh, bsp, s, occluder_face=faces, ray_origin=origin, shot_rows_bytes=rows)
        return mesh, b, st, time.perf_counter() - t

    # every shot of the reference casts its rays (no recorded shots)
    mesh, ref, st, t = one_level(hf, rows=0, max_subsource_edge=2 * hf)
    ref_tris = front_triangles(mesh, ref)
    sface, sx = sample_points(ref_tris[0], ref_tris[1], args.points)
    rv = values_at(ref_tris, sface, sx)
    total = float(rv.sum())
    rows = [dict(bake="reference: one-level, subsources 2 x max edge", max_edge=hf, vertices=mesh.n_vertices,
                 shots=st["shots"], rays=st["rays"], seconds=round(t, 2))]

    def row(name, mesh, b, st, t, **extra):
        got = values_at(front_triangles(mesh, b), sface, sx)
        rows.append(dict(bake=name, vertices=mesh.n_vertices, shots=st["shots"], rays=st["rays"], seconds=round(t, 2),
                         l1_percent=round(100 * float(np.abs(got - rv).sum()) / total, 4),
                         signed_percent=round(100 * float((got - rv).sum()) / total, 4), **extra))

    row("one-level, rays from the power centroid", *one_level(hf), max_edge=hf)
    t_one = rows[1]["seconds"]
    row("one-level, every shot cast anew", *one_level(hf, rows=0), max_edge=hf)
    row("one-level, rays from the area centroid, every shot cast anew", *one_level(hf, "centroid", rows=0),
        max_edge=hf)
    for hc in coarse_edges:
        row(f"one-level coarse {hc} m (a default bake of that edge)", *one_level(hc), max_edge=hc)
        for cast, name in ((False, ""), (True, ", every shot cast anew")):
            saved = solver.SHOT_ROWS_BYTES
            solver.SHOT_ROWS_BYTES = 0 if cast else saved
            try:
                t0 = time.perf_counter()
                sol = solve(scene, Settings(max_edge=hf, indirect_max_edge=hc))
            finally:
                solver.SHOT_ROWS_BYTES = saved
            t = time.perf_counter() - t0 - sol.stats["time_bsp_s"]
            row(f"two-level, indirect {hc} m{name}", sol.mesh, sol.radiosity, sol.stats, t, max_edge=hf,
                coarse_vertices=sol.stats["coarse_vertices"], direct_shots=sol.stats["direct_shots"],
                seconds_direct=round(sol.stats["time_direct_s"], 2),
                seconds_coarse=round(sol.stats["time_coarse_s"], 2), speedup_vs_one_level=round(t_one / t, 2))
    report = dict(scene=args.scene, max_edge=hf, coarse=coarse_edges, points=args.points, rows=rows)
    text = json.dumps(report, indent=1)
    print(text)
    if args.json:
        args.json.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
