"""Reference scenes shaped like users' files, for accuracy against an independent renderer.

* :func:`cornell_premeshed`: a Cornell-like box whose walls come as n x n quad grids
  (shared points, as modellers export them), two blocks of 3 x 3 quads a face standing
  on the floor (their bottom faces lie on it), the light in a hole of the ceiling grid.
* :func:`box_on_floor`: a closed room whose floor is one uncut quad, a box of one quad a
  face resting on it, one light tile flush with a gridded ceiling.

Lights are emissive quads with black reflectance (they do not reflect), so the Radiance
reference (``benchmarks/radiance_reference.py``) describes them exactly.  Z up, metres.
"""

from __future__ import annotations

import pathlib

import numpy as np

from radiosity_usd.scenes.samples import _define_mesh, _export, _new_stage, _preview_material

WHITE, RED, GREEN = (0.73, 0.73, 0.73), (0.63, 0.065, 0.05), (0.14, 0.45, 0.09)


def grid_quads(corners, n: int, m: int | None = None):
    """``(points, faces)`` of the quad ``corners`` (4, 3, wound as it faces) cut into n x m
    quads (n along its first edge; m = n unless given) that share their points, wound
    like the quad."""
    m = n if m is None else m
    c = np.asarray(corners, float)
    u, v = np.linspace(0.0, 1.0, n + 1), np.linspace(0.0, 1.0, m + 1)
    pts = np.array([c[0] + (c[1] - c[0]) * s + (c[3] - c[0]) * t for t in v for s in u])
    faces = [[j * (n + 1) + i, j * (n + 1) + i + 1, (j + 1) * (n + 1) + i + 1, (j + 1) * (n + 1) + i]
             for j in range(m) for i in range(n)]
    return pts, faces


def _merge(parts):
    pts, faces, off = [], [], 0
    for p, f in parts:
        pts.append(p)
        faces.extend([[k + off for k in face] for face in f])
        off += len(p)
    return np.concatenate(pts), faces


def _add(stage, path, parts, material):
    pts, faces = _merge(parts)
    _define_mesh(stage, path, pts, [len(f) for f in faces], [k for f in faces for k in f], material)


def box_faces(lo, hi, n: int, *, inward=False, skip=()):
    """Grids of the six faces of an axis-aligned box (outward unless ``inward``)."""
    (x0, y0, z0), (x1, y1, z1) = lo, hi
    quads = {
        "bottom": [(x0, y0, z0), (x0, y1, z0), (x1, y1, z0), (x1, y0, z0)],
        "top": [(x0, y0, z1), (x1, y0, z1), (x1, y1, z1), (x0, y1, z1)],
        "ylo": [(x0, y0, z0), (x1, y0, z0), (x1, y0, z1), (x0, y0, z1)],
        "yhi": [(x0, y1, z0), (x0, y1, z1), (x1, y1, z1), (x1, y1, z0)],
        "xlo": [(x0, y0, z0), (x0, y0, z1), (x0, y1, z1), (x0, y1, z0)],
        "xhi": [(x1, y0, z0), (x1, y1, z0), (x1, y1, z1), (x1, y0, z1)],
    }
    out = {}
    for k, q in quads.items():
        if k in skip:
            continue
        q = np.array(q, float)
        out[k] = grid_quads(q[::-1] if inward else q, n)
    return out


def _ceiling_with_hole(x0, x1, y0, y1, z, n, hole):
    """The ceiling (facing down) as n x n cells without the cells in ``hole`` (i, j), and
    the quads of those cells (facing down): the light's place."""
    xs, ys = np.linspace(x0, x1, n + 1), np.linspace(y0, y1, n + 1)
    pts = np.array([(x, y, z) for y in ys for x in xs])
    faces, holes = [], []
    for j in range(n):
        for i in range(n):
            f = [j * (n + 1) + i, (j + 1) * (n + 1) + i, (j + 1) * (n + 1) + i + 1, j * (n + 1) + i + 1]  # down
            (holes if (i, j) in hole else faces).append(f)
    return (pts, faces), pts[np.array(holes)]


def cornell_premeshed(path, *, n: int = 8, light_le: float = 8.0) -> pathlib.Path:
    """The pre-meshed Cornell box (module doc): 1 m box open at the front (y = 0)."""
    stage, _ = _new_stage("Z", 1.0, None, "/World")
    white = _preview_material(stage, "/World/Materials/White", diffuse=WHITE, emissive=None)
    red = _preview_material(stage, "/World/Materials/Red", diffuse=RED, emissive=None)
    green = _preview_material(stage, "/World/Materials/Green", diffuse=GREEN, emissive=None)
    light = _preview_material(stage, "/World/Materials/Light", diffuse=(0, 0, 0), emissive=(light_le,) * 3)
    room = box_faces((0, 0, 0), (1, 1, 1), n, inward=True, skip=("ylo", "top"))
    _add(stage, "/World/Room/Floor", [room["bottom"]], white)
    _add(stage, "/World/Room/Back", [room["yhi"]], white)
    _add(stage, "/World/Room/Left", [room["xlo"]], red)
    _add(stage, "/World/Room/Right", [room["xhi"]], green)
    c = n // 2
    ceiling, hole = _ceiling_with_hole(0, 1, 0, 1, 1, n, {(c - 1, c - 1), (c, c - 1), (c - 1, c), (c, c)})
    _add(stage, "/World/Room/Ceiling", [ceiling], white)
    lo, hi = hole.reshape(-1, 3).min(axis=0), hole.reshape(-1, 3).max(axis=0)
    lq = np.array([(lo[0], lo[1], 1), (lo[0], hi[1], 1), (hi[0], hi[1], 1), (hi[0], lo[1], 1)])  # facing down
    _add(stage, "/World/Light", [(lq, [[0, 1, 2, 3]])], light)
    short = box_faces((0.18, 0.22, 0.0), (0.48, 0.52, 0.3), 3)
    tall = box_faces((0.56, 0.5, 0.0), (0.86, 0.8, 0.6), 3)
    _add(stage, "/World/ShortBlock", list(short.values()), white)
    _add(stage, "/World/TallBlock", list(tall.values()), white)
    stage.GetRootLayer().documentation = f"reference scene cornell_premeshed(n={n}, light_le={light_le})"
    return _export(stage, path)


def box_on_floor(path, *, light_le: float = 8.0) -> pathlib.Path:
    """The box resting on an uncut floor (module doc): a 3 x 3 x 2.5 m closed room."""
    stage, _ = _new_stage("Z", 1.0, None, "/World")
    wall = _preview_material(stage, "/World/Materials/Wall", diffuse=(0.6, 0.6, 0.6), emissive=None)
    floor = _preview_material(stage, "/World/Materials/Floor", diffuse=(0.4, 0.4, 0.4), emissive=None)
    boxm = _preview_material(stage, "/World/Materials/Box", diffuse=(0.7, 0.5, 0.3), emissive=None)
    light = _preview_material(stage, "/World/Materials/Light", diffuse=(0, 0, 0), emissive=(light_le,) * 3)
    room = box_faces((0, 0, 0), (3, 3, 2.5), 1, inward=True, skip=("top",))
    _add(stage, "/World/Room/Floor", [room["bottom"]], floor)
    _add(stage, "/World/Room/Walls", [room[k] for k in ("xlo", "xhi", "ylo", "yhi")], wall)
    ceiling, hole = _ceiling_with_hole(0, 3, 0, 3, 2.5, 5, {(2, 2)})
    _add(stage, "/World/Room/Ceiling", [ceiling], wall)
    _add(stage, "/World/Light", [(hole.reshape(-1, 3), [[0, 1, 2, 3]])], light)
    _add(stage, "/World/Box", list(box_faces((1.1, 1.3, 0.0), (1.9, 2.1, 0.8), 1).values()), boxm)
    stage.GetRootLayer().documentation = f"reference scene box_on_floor(light_le={light_le})"
    return _export(stage, path)


#: name -> builder of every reference scene
SCENES = {"cornell_premeshed": cornell_premeshed, "box_on_floor": box_on_floor}
