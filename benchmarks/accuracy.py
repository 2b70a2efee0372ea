"""The default bake's error on reference scenes, against Radiance (an independent renderer).

    python benchmarks/accuracy.py [--scenes a,b] [--repeats N] [--store] [--json OUT]

For every scene of ``benchmarks/reference_scenes.py`` (and the bundled
``samples/furniture_room.usda``): bake it with the default settings, take the output
vertices that are input vertices (every input vertex is one), and compare their radiosity
with Radiance's (``benchmarks/radiance_reference.py``) at the same points: the point where
the solver evaluates each vertex (``ReceiverMesh.vertex_sample``: the vertex itself, or a
hair inside its face at an edge, the limit from inside), looking along its normal.

Error per vertex: |B - B_ref| / B_ref in luminance, over the vertices whose reference is
at least ``--floor`` of the scene's mean (darker ones are reported apart) and that are
not within ``LIGHT_CLEARANCE`` of the scene's diagonal of a light (:func:`near_lights`:
the reference is wrong there; their count is reported).  The
reference's own spread (standard error of its mean over ``--repeats`` paths) is printed
beside it.  ``--store`` writes the reference values to ``tests/data/references/`` so that
tests can compare without Radiance; ``--stored`` compares with those instead of running it.

Every compared vertex is put in one class (its input vertex's position decides):
``contact`` on the inside of another surface (a block's bottom edge on the floor),
``edge`` on the border of a surface at an angle to its own (a room's corners and edges),
``interior`` the rest.  Prints JSON.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import tempfile
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from radiosity_usd.io.usd_reader import read_stage  # noqa: E402
from radiosity_usd.scene import LUMINANCE  # noqa: E402
from radiosity_usd.settings import Settings  # noqa: E402
from radiosity_usd.solve import solve  # noqa: E402
from scale import setting_overrides  # noqa: E402

STORE = ROOT / "tests" / "data" / "references"


def scene_file(name: str, directory: pathlib.Path) -> pathlib.Path:
    if name == "furniture_room":
        return ROOT / "samples" / "furniture_room.usda"
    import reference_scenes

    return reference_scenes.SCENES[name](directory / f"{name}.usda")


def input_vertices(scene, mesh) -> np.ndarray:
    """The receiving output vertices that stand on an input vertex of their face."""
    ref = mesh.ref_points[mesh.vertex_point]
    face = mesh.vertex_face.astype(np.int64)
    keep = np.zeros(mesh.n_vertices, bool)
    for f in np.unique(face[mesh.vertex_receiver]):
        corners = scene.points[scene.face_vertices[scene.face_offsets[f]:scene.face_offsets[f + 1]]]
        on = np.nonzero((face == f) & mesh.vertex_receiver)[0]
        d = np.linalg.norm(ref[on][:, None, :] - corners[None], axis=2).min(axis=1)
        keep[on[d < 1e-9 * max(1.0, float(np.abs(corners).max()))]] = True
    return np.nonzero(keep)[0]


def vertex_classes(scene, points, faces) -> np.ndarray:
    """``contact`` / ``edge`` / ``interior`` (module doc) of input vertices at ``points`` on ``faces``."""
    from radiosity_usd.geometry import face_normals

    normals = face_normals(scene.points, scene.face_offsets, scene.face_vertices)
    out = np.full(len(points), "interior", dtype=object)
    scale = float(np.ptp(scene.points, axis=0).max()) or 1.0
    tol = 1e-7 * scale
    for f in range(scene.n_faces):
        corners = scene.points[scene.face_vertices[scene.face_offsets[f]:scene.face_offsets[f + 1]]]
        n = normals[f]
        d = np.abs((points - corners[0]) @ n)
        other = (faces != f) & (d < tol) & (np.abs(normals[faces] @ n) < 1 - 1e-6)
        if not other.any():
            continue
        # inside the (convex) polygon, on its border, or outside: by the edges' inward distances
        k = np.nonzero(other)[0]
        inside = np.full(k.size, np.inf)
        for a, b in zip(corners, np.roll(corners, -1, axis=0)):
            inward = np.cross(n, b - a)
            inward /= np.linalg.norm(inward)
            inside = np.minimum(inside, (points[k] - a) @ inward)
        contact = inside > tol
        border = np.abs(inside) <= tol
        out[k[contact]] = "contact"
        out[k[border & (out[k] != "contact")]] = "edge"
    return out


#: a point nearer an emitter than this share of the scene's diagonal is not compared
#: (:func:`near_lights`)
LIGHT_CLEARANCE = 1e-3


def _segment_distance(p, a, b):
    d = b - a
    t = np.clip((p - a) @ d / max(float(d @ d), 1e-300), 0.0, 1.0)
    return np.linalg.norm(a + t[:, None] * d - p, axis=1)


def _triangle_distance(points, a, b, c):
    n = np.cross(b - a, c - a)
    nn = float(n @ n)
    if nn <= 0:
        return np.full(len(points), np.inf)
    h = (points - a) @ n / nn
    q = points - h[:, None] * n  # the points' feet on the triangle's plane
    lam = [np.cross(y - x, q - x) @ n / nn for x, y in ((b, c), (c, a), (a, b))]
    inside = (lam[0] >= 0) & (lam[1] >= 0) & (lam[2] >= 0)
    edges = np.minimum(np.minimum(_segment_distance(points, a, b), _segment_distance(points, b, c)),
                       _segment_distance(points, c, a))
    return np.where(inside, np.abs(h) * np.sqrt(nn), edges)


def near_lights(scene, points, clearance=LIGHT_CLEARANCE) -> np.ndarray:
    """Which ``points`` lie within ``clearance`` x the scene's diagonal both of an emitting
    triangle and of a surface at an angle to it: where a wall meets a light flush with the
    ceiling, the wall's top and the ceiling beside it.  Radiance's reference is wrong
    there: from a point 2.5e-5 m below the edge of such a light, on the wall, the light's
    analytic form factor is 0.5 (irradiance 4.71 W m^-2 in the furniture room) and rtrace
    gives 0.245 +- 0.005 with 8,192 paths (10.5 +- 6.9 at 1e-4 m, 4.5 +- 0.28 at 1e-2 m):
    its light samples miss the part of the light right at the point, and its standard
    error does not show it; the ceiling beside the wall sees that wall's top.  The error
    there says nothing of the solver.  Points by a light with only its own plane around
    (a ceiling round a light in a hole) are kept: they do not see it."""
    points = np.asarray(points, np.float64)
    tol = clearance * (scene.scene_diagonal() or 1.0)
    tri = scene.points[scene.triangles]  # (T, 3, 3)
    tn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    tn /= np.maximum(np.linalg.norm(tn, axis=1, keepdims=True), 1e-300)
    light = scene.face_emission[scene.triangle_face].max(axis=1) > 0
    near = np.zeros(len(points), bool)
    for t in np.nonzero(light)[0]:
        by = _triangle_distance(points, *tri[t]) < tol
        if not by.any():
            continue
        k = np.nonzero(by)[0]
        angled = np.nonzero(np.abs(tn @ tn[t]) < 1 - 1e-6)[0]
        for u in angled:
            k = k[_triangle_distance(points[k], *tri[u]) >= tol]
            if k.size == 0:
                break
        near |= by
        near[k] = False  # by the light, but with no surface at an angle to it near
    return near


def errors(b, b_ref, floor, keep=None):
    """``(lit, rel)``: which points are compared (reference at least ``floor`` of the
    mean, and ``keep`` where given) and their relative errors (luminance)."""
    lb, lr = b @ LUMINANCE, b_ref @ LUMINANCE
    lit = lr >= floor * lr.mean()
    if keep is not None:
        lit &= keep
    rel = np.abs(lb - lr)[lit] / lr[lit]
    return lit, rel


def stored_vertices(mesh, points, faces) -> np.ndarray:
    """The output vertex of each stored point: on the same face, the nearest sample point.
    A mesh of other settings samples an edge vertex at a different hair inside its face
    (``sample_positions``), so the match is by distance (at most 1e-4 of the scene).
    Vertices of the hidden part of a face (under a block, ``ReceiverMesh.element_hidden``)
    are candidates only when no lit one is that near (a point under a block): a stored
    point on a contact line is the lit side's, found on a coplanar face beside it when its
    own face is now under the block."""
    scale = float(np.ptp(mesh.vertex_sample, axis=0).max()) or 1.0
    out = np.empty(len(points), np.int64)
    hidden = getattr(mesh, "vertex_hidden", None)
    hidden = np.zeros(mesh.n_vertices, bool) if hidden is None else hidden
    lit = ~hidden
    for i, (q, f) in enumerate(zip(points, faces)):
        face = (mesh.vertex_face == f) & (mesh.vertex_receiver | hidden)
        # a point on a contact line was a vertex of the face that is now under the block;
        # its lit copy is a vertex of a coplanar neighbour (same normal) of the same mesh
        n_f = mesh.vertex_normal[np.nonzero(face)[0][0]] if face.any() else np.zeros(3)
        beside = (mesh.vertex_normal @ n_f > 1 - 1e-9) & lit & mesh.vertex_receiver
        j, d = -1, np.inf
        for on in (np.nonzero(face & lit)[0], np.nonzero(beside)[0], np.nonzero(face)[0]):
            if on.size:
                dist = np.linalg.norm(mesh.vertex_sample[on] - q, axis=1)
                k = int(np.argmin(dist))
                j, d = int(on[k]), float(dist[k])
                if d <= 1e-4 * scale:
                    break
        if d > 1e-4 * scale:
            raise SystemExit(f"stored point {i} has no output vertex of face {int(f)} within 1e-4 of the scene")
        out[i] = j
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenes", default="box_on_floor,cornell_premeshed,furniture_room")
    p.add_argument("--repeats", type=int, default=4096)
    p.add_argument("--max-points", type=int, default=400, help="a seeded random subset of the input vertices")
    p.add_argument("--floor", type=float, default=0.05)
    p.add_argument("--store", action="store_true")
    p.add_argument("--stored", action="store_true", help="compare with tests/data/references/ (no renderer)")
    p.add_argument("--json", default=None)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a bake setting (Settings field), repeatable; default settings otherwise")
    args = p.parse_args(argv)
    settings = Settings(**setting_overrides(args.set))
    if not args.stored:
        import radiance_reference as rr
    out = {"floor": args.floor, "settings": setting_overrides(args.set), "scenes": {}}
    with tempfile.TemporaryDirectory() as d:
        for name in args.scenes.split(","):
            path = scene_file(name, pathlib.Path(d))
            scene = read_stage(path)
            t0 = time.perf_counter()
            sol = solve(scene, settings)
            t_bake = time.perf_counter() - t0
            m = sol.mesh
            if args.stored:
                ref = np.load(STORE / f"{name}.npz")
                v = stored_vertices(m, ref["points"], ref["faces"])
                n_input = int(input_vertices(scene, m).size)
                b_ref, se, t_ref = ref["radiosity"], ref["standard_error"], 0.0
                repeats, out["rtrace"] = int(ref["repeats"]), [str(x) for x in ref["rtrace"]]
            else:
                v = input_vertices(scene, m)
                n_input = int(v.size)
                if v.size > args.max_points:
                    v = np.sort(np.random.default_rng(20261218).choice(v, args.max_points, replace=False))
                t1 = time.perf_counter()
                b_ref, se = rr.radiosity(scene, m.vertex_sample[v], m.vertex_normal[v], m.vertex_face[v],
                                         repeats=args.repeats)
                t_ref = time.perf_counter() - t1
                repeats, out["rtrace"] = args.repeats, list(rr.RTRACE_PARAMS)
            near = near_lights(scene, m.vertex_sample[v])
            lit, rel = errors(sol.radiosity[v], b_ref, args.floor, keep=~near)
            spread = (se @ LUMINANCE)[lit] / (b_ref @ LUMINANCE)[lit]
            out["scenes"][name] = {
                "input_vertices": n_input, "sampled": int(v.size), "reference_paths_per_point": repeats,
                "compared": int(lit.sum()), "near_lights": int(near.sum()), "output_vertices": int(m.n_vertices),
                "shots": int(sol.stats["shots"]), "bake_s": round(t_bake, 2), "reference_s": round(t_ref, 1),
                "mean_error": float(rel.mean()), "p95_error": float(np.percentile(rel, 95)),
                "max_error": float(rel.max()), "reference_spread_mean": float(spread.mean()),
                "reference_spread_p95": float(np.percentile(spread, 95)),
                "signed_mean": float(np.mean(((sol.radiosity[v] - b_ref) @ LUMINANCE)[lit] / (b_ref @ LUMINANCE)[lit])),
                "classes": {},
            }
            cls = vertex_classes(scene, m.ref_points[m.vertex_point[v]], m.vertex_face[v].astype(np.int64))[lit]
            for c in ("contact", "edge", "interior"):
                sel = cls == c
                if sel.any():
                    out["scenes"][name]["classes"][c] = {"vertices": int(sel.sum()), "mean_error": float(rel[sel].mean()),
                                                         "p95_error": float(np.percentile(rel[sel], 95))}
            print(json.dumps({name: out["scenes"][name]}), file=sys.stderr, flush=True)
            if args.store and not args.stored:
                STORE.mkdir(parents=True, exist_ok=True)
                np.savez_compressed(STORE / f"{name}.npz", points=m.vertex_sample[v], normals=m.vertex_normal[v],
                                    faces=m.vertex_face[v], radiosity=b_ref, standard_error=se,
                                    repeats=args.repeats, rtrace=np.array(rr.RTRACE_PARAMS))
    text = json.dumps(out, indent=1)
    print(text)
    if args.json:
        pathlib.Path(args.json).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
