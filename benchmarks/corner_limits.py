"""How the reference behaves as a sample point approaches its vertex: Radiance and the bake
at points along the vertex's sample direction, at distances from 1e-6 m to a few mm.

    python benchmarks/corner_limits.py [--scene cornell_premeshed] [--class contact]
        [--worst 2] [--repeats 8192] [--distances 1e-6,1e-5,...]

For the ``--worst`` vertices of ``--class`` (the default bake against the stored values,
as ``benchmarks/accuracy.py --stored`` finds them), each is approached from its sample
point's direction (``ReceiverMesh.vertex_sample`` minus the vertex: the bisector of the
wedge its elements fill) at each of ``--distances``.  At every point: Radiance's radiosity
(``benchmarks/radiance_reference.py``, ``--repeats`` paths, with its standard error) and the
bake's, interpolated on the element of the vertex's face that holds the point.  A reference
that is right should change smoothly with the distance; the bake's is linear in it.  Needs
``pip install '.[reference]'``.  Prints JSON.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import tempfile

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import accuracy  # noqa: E402
import radiance_reference  # noqa: E402

from radiosity_usd.io.usd_reader import read_stage  # noqa: E402
from radiosity_usd.scene import LUMINANCE  # noqa: E402
from radiosity_usd.settings import Settings  # noqa: E402
from radiosity_usd.solve import solve  # noqa: E402

DISTANCES = (1e-6, 3e-6, 1e-5, 3e-5, 1e-4, 3e-4, 1e-3, 3e-3)


def interpolate(mesh, radiosity, vertex, point) -> float:
    """The bake's luminance at ``point``, on an element of ``vertex``'s face and side that holds it."""
    b = radiosity @ LUMINANCE
    pos = mesh.ref_points[mesh.vertex_point]
    sel = (mesh.element_face == mesh.vertex_face[vertex]) & (mesh.element_side == mesh.vertex_side[vertex])
    if mesh.element_hidden is not None:
        sel &= ~mesh.element_hidden
    for e in np.flatnonzero(sel):
        vs = mesh.element_vertices[e]
        a, p1, p2 = pos[vs]
        m = np.array([p1 - a, p2 - a]).T
        w, *_ = np.linalg.lstsq(m, point - a, rcond=None)
        bary = np.array([1.0 - w.sum(), w[0], w[1]])
        if bary.min() >= -1e-9 and np.linalg.norm(m @ w - (point - a)) <= 1e-9:
            return float(bary @ b[vs])
    return float("nan")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scene", default="cornell_premeshed")
    ap.add_argument("--class", dest="cls", default="contact")
    ap.add_argument("--worst", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=8192)
    ap.add_argument("--distances", default=",".join(f"{d:g}" for d in DISTANCES))
    args = ap.parse_args(argv)
    distances = np.array([float(x) for x in args.distances.split(",")])
    with tempfile.TemporaryDirectory() as tmp:
        scene = read_stage(str(accuracy.scene_file(args.scene, pathlib.Path(tmp))))
    sol = solve(scene, Settings())
    mesh = sol.mesh
    ref = np.load(accuracy.STORE / f"{args.scene}.npz")
    v = accuracy.stored_vertices(mesh, ref["points"], ref["faces"])
    lit, rel = accuracy.errors(sol.radiosity[v], ref["radiosity"], 0.05)
    cls = accuracy.vertex_classes(scene, mesh.ref_points[mesh.vertex_point[v]], mesh.vertex_face[v].astype(np.int64))
    idx = np.flatnonzero(lit)
    idx = idx[cls[idx] == args.cls]
    order = np.argsort(-rel[np.searchsorted(np.flatnonzero(lit), idx)])[:args.worst]
    out = {"scene": args.scene, "class": args.cls, "repeats": args.repeats, "vertices": []}
    for i in idx[order]:
        j = int(v[i])
        corner = mesh.ref_points[mesh.vertex_point[j]]
        u = mesh.vertex_sample[j] - corner
        if not np.linalg.norm(u) > 0:
            continue
        u /= np.linalg.norm(u)
        pts = corner + distances[:, None] * u
        nrm = np.tile(mesh.vertex_normal[j], (len(distances), 1))
        e, se = radiance_reference.irradiance(scene, pts, nrm, repeats=args.repeats)
        rho = mesh.vertex_reflectance[j]
        out["vertices"].append({
            "prim": scene.meshes[scene.face_mesh[mesh.vertex_face[j]]].prim_path,
            "point": corner.round(6).tolist(), "normal": mesh.vertex_normal[j].round(6).tolist(),
            "sample_distance": float(np.linalg.norm(mesh.vertex_sample[j] - corner)),
            "stored_reference": float(ref["radiosity"][i] @ LUMINANCE),
            "bake_at_vertex": float(sol.radiosity[j] @ LUMINANCE),
            "rows": [{"distance": float(d), "radiance": float((rho * x) @ LUMINANCE),
                      "radiance_se": float((rho * s) @ LUMINANCE), "bake": interpolate(mesh, sol.radiosity, j, p)}
                     for d, x, s, p in zip(distances, e, se, pts)]})
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
