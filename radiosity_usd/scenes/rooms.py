"""Furnished rooms for the visibility benchmarks (thesis §4.4, issue 3).

Same conventions as :mod:`radiosity_usd.scenes.samples` (Z up, metres,
``UsdPreviewSurface`` materials whose ``diffuseColor`` is rho and
``emissiveColor`` the radiance L_e in W sr^-1 m^-2, fronts by the right-hand
rule, one file per call, provenance in ``customLayerData``).  The rooms are
closed boxes with inward-facing walls, a ceiling tiled into quads of which some
are emissive (the area lights, facing down), and furniture made of boxes:
boxes standing on the floor have no bottom face and table legs no top face,
so no two faces ever overlap in a plane.

* :func:`thesis_room`: the room of thesis §4.4 / Fig. 4.5: 97 input polygons
  (the thesis: 96), four ceiling lights, a table and two chairs; meshed with
  ``--max-edge 0.34`` it has about 4400 vertices (the thesis: 4311).
* :func:`furniture_room`: a larger room, 16 x 12 x 3.5 m, eight lights and 48
  pieces of furniture (boxes and tables); about 100k vertices at
  ``--max-edge 0.17``.
"""

from __future__ import annotations

import os
import pathlib

import numpy as np

from .samples import PROVENANCE_KEY, _define_mesh, _export, _new_stage, _preview_material, _to_vt

__all__ = ["thesis_room", "furniture_room", "scale_room", "THESIS_ROOM_MAX_EDGE", "FURNITURE_ROOM_MAX_EDGE"]

PathLike = str | os.PathLike

#: max edge (m) that meshes the thesis room to about 4300 vertices
THESIS_ROOM_MAX_EDGE = 0.34

#: max edge (m) that meshes the furniture room to about 100k vertices
FURNITURE_ROOM_MAX_EDGE = 0.17

# the six faces of an axis-aligned box, outward, as corner bit patterns
# (bit 0 -> x, bit 1 -> y, bit 2 -> z; 0 = lo, 1 = hi)
_BOX_FACES = {
    "bottom": (0, 2, 3, 1),
    "top": (4, 5, 7, 6),
    "xlo": (0, 4, 6, 2),
    "xhi": (1, 3, 7, 5),
    "ylo": (0, 1, 5, 4),
    "yhi": (2, 6, 7, 3),
}


def _box(lo, hi, *, faces=("bottom", "top", "xlo", "xhi", "ylo", "yhi"), inward=False):
    """Quads ``(k, 4, 3)`` of an axis-aligned box, outward (or inward) facing."""
    lo = np.asarray(lo, float)
    hi = np.asarray(hi, float)
    corners = np.array([[hi[a] if (k >> a) & 1 else lo[a] for a in range(3)] for k in range(8)])
    quads = [corners[list(_BOX_FACES[f])] for f in faces]
    out = np.array(quads)
    return out[:, ::-1] if inward else out


def _grid(x0, x1, y0, y1, z, nx, ny, *, down):
    """``nx x ny`` quads tiling the rectangle at height z, facing down or up, row-major."""
    xs = np.linspace(x0, x1, nx + 1)
    ys = np.linspace(y0, y1, ny + 1)
    tiles = []
    for j in range(ny):
        for i in range(nx):
            q = np.array([[xs[i], ys[j], z], [xs[i + 1], ys[j], z], [xs[i + 1], ys[j + 1], z], [xs[i], ys[j + 1], z]])
            tiles.append(q[::-1] if down else q)
    return tiles


def _table(x, y, w, d, h, *, top=0.05, leg=0.06):
    """A table: a slab (6 faces) on four legs (4 sides each)."""
    quads = list(_box((x, y, h - top), (x + w, y + d, h)))
    for lx, ly in ((x, y), (x + w - leg, y), (x, y + d - leg), (x + w - leg, y + d - leg)):
        quads += list(_box((lx, ly, 0.0), (lx + leg, ly + leg, h - top), faces=("xlo", "xhi", "ylo", "yhi")))
    return quads


def _chair(x, y, s, *, seat_h=0.45, back_h=0.45, slab=0.05, leg=0.04):
    """A chair: a seat slab (6), a back slab standing on it (5), four legs (4 each)."""
    quads = list(_box((x, y, seat_h - slab), (x + s, y + s, seat_h)))
    quads += list(_box((x, y + s - slab, seat_h), (x + s, y + s, seat_h + back_h),
                       faces=("top", "xlo", "xhi", "ylo", "yhi")))
    for lx, ly in ((x, y), (x + s - leg, y), (x, y + s - leg), (x + s - leg, y + s - leg)):
        quads += list(_box((lx, ly, 0.0), (lx + leg, ly + leg, seat_h - slab), faces=("xlo", "xhi", "ylo", "yhi")))
    return quads


def _room(stage, size, tiles, lights, *, wall_rho, floor_rho, ceiling_rho, light_le):
    """Floor, four walls, and a ceiling of ``tiles = (nx, ny)`` quads; ``lights``
    are the (i, j) tiles that emit (radiance ``light_le``, black)."""
    X, Y, Z = size
    walls = _box((0, 0, 0), (X, Y, Z), faces=("xlo", "xhi", "ylo", "yhi"), inward=True)
    floor = _box((0, 0, 0), (X, Y, Z), faces=("bottom",), inward=True)
    m_wall = _preview_material(stage, "/World/Materials/Wall", diffuse=(wall_rho,) * 3, emissive=None)
    m_floor = _preview_material(stage, "/World/Materials/Floor", diffuse=(floor_rho,) * 3, emissive=None)
    m_ceil = _preview_material(stage, "/World/Materials/Ceiling", diffuse=(ceiling_rho,) * 3, emissive=None)
    m_light = _preview_material(stage, "/World/Materials/Light", diffuse=(0.0,) * 3, emissive=(light_le,) * 3)
    nx, ny = tiles
    grid = _grid(0, X, 0, Y, Z, nx, ny, down=True)
    lit = {j * nx + i for i, j in lights}
    _mesh(stage, "/World/Room/Walls", walls, m_wall)
    _mesh(stage, "/World/Room/Floor", floor, m_floor)
    _mesh(stage, "/World/Room/Ceiling", [q for k, q in enumerate(grid) if k not in lit], m_ceil)
    _mesh(stage, "/World/Room/Lights", [q for k, q in enumerate(grid) if k in lit], m_light)
    return 4 + 1 + len(grid)


def _mesh(stage, path, quads, material):
    quads = np.asarray(quads, float).reshape(-1, 4, 3)
    pts = quads.reshape(-1, 3)
    idx = np.arange(pts.shape[0])
    _define_mesh(stage, path, pts, [4] * quads.shape[0], idx, material)
    return quads.shape[0]


def _furnish(stage, rng, mats, nx, ny, *, digits):
    """One piece of furniture per 2 x 2 m cell of an ``nx x ny`` grid under
    /World/Furniture: a table on every fourth cell, else a box of random height
    (w, d in [0.6, 1.3] m, placed at random in the cell).  Returns the polygons."""
    n = 0
    k = 0
    for j in range(ny):
        for i in range(nx):
            x0, y0 = i * 2.0 + 0.3, j * 2.0 + 0.3
            w, d = rng.uniform(0.6, 1.3, size=2)
            ox, oy = rng.uniform(0.0, 1.4 - np.array([w, d]), size=2)
            if (i + j) % 4 == 0:
                quads = _table(x0 + ox, y0 + oy, w, d, 0.75)
                name = f"Table{k:0{digits}d}"
            else:
                h = rng.uniform(0.4, 2.0)
                quads = _box((x0 + ox, y0 + oy, 0.0), (x0 + ox + w, y0 + oy + d, h),
                             faces=("top", "xlo", "xhi", "ylo", "yhi"))
                name = f"Box{k:0{digits}d}"
            n += _mesh(stage, f"/World/Furniture/{name}", quads, mats[k % 3])
            k += 1
    return n


def _finish(stage, builder, params, doc):
    stage.GetRootLayer().documentation = doc
    info = {"builder": f"radiosity_usd.scenes.rooms.{builder}",
            "parameters": {k: _to_vt(v) for k, v in params.items() if v is not None}}
    stage.GetRootLayer().customLayerData = {PROVENANCE_KEY: info}


def thesis_room(path: PathLike, *, light_le: float = 3.0) -> pathlib.Path:
    """The room of thesis §4.4: 6 x 4 x 3 m, 97 polygons, four ceiling lights.

    A ceiling of 4 x 4 tiles whose four inner ones are the lights (radiance
    ``light_le`` W sr^-1 m^-2, facing down), a table with four legs and two
    chairs.  With ``--max-edge`` :data:`THESIS_ROOM_MAX_EDGE` it meshes to
    about 4300 vertices, the thesis' 4311.
    """
    stage, world = _new_stage("Z", 1.0, None, "/World")
    from pxr import UsdGeom

    UsdGeom.Xform.Define(stage, "/World/Room")
    UsdGeom.Xform.Define(stage, "/World/Furniture")
    n = _room(stage, (6.0, 4.0, 3.0), (4, 4), [(1, 1), (2, 1), (1, 2), (2, 2)],
              wall_rho=0.6, floor_rho=0.35, ceiling_rho=0.75, light_le=light_le)
    m_wood = _preview_material(stage, "/World/Materials/Wood", diffuse=(0.55, 0.4, 0.25), emissive=None)
    n += _mesh(stage, "/World/Furniture/Table", _table(2.2, 1.4, 1.6, 0.9, 0.75), m_wood)
    n += _mesh(stage, "/World/Furniture/ChairA", _chair(2.5, 0.8, 0.45), m_wood)
    n += _mesh(stage, "/World/Furniture/ChairB", _chair(3.3, 0.8, 0.45), m_wood)
    _finish(stage, "thesis_room", {"light_le": float(light_le), "polygons": n,
                                   "max_edge_for_4300_vertices": THESIS_ROOM_MAX_EDGE},
            f"Thesis room (Wong 1996, §4.4): 6 x 4 x 3 m, {n} polygons, four emissive ceiling tiles "
            f"(L_e = {light_le} W/sr/m^2), a table and two chairs. Bake with --max-edge {THESIS_ROOM_MAX_EDGE} "
            "for about 4300 vertices.")
    return _export(stage, path)


def furniture_room(path: PathLike, *, light_le: float = 3.0, seed: int = 7) -> pathlib.Path:
    """A large furnished room: 16 x 12 x 3.5 m, 8 x 6 ceiling tiles of which 8
    are lights, 36 boxes (cupboards, crates) and 12 tables on a jittered grid.

    ``seed`` seeds ``numpy.random.default_rng`` for the furniture sizes; the
    file is a deterministic function of the arguments.  With ``--max-edge``
    :data:`FURNITURE_ROOM_MAX_EDGE` it meshes to about 100k vertices.
    """
    stage, world = _new_stage("Z", 1.0, None, "/World")
    from pxr import UsdGeom

    UsdGeom.Xform.Define(stage, "/World/Room")
    UsdGeom.Xform.Define(stage, "/World/Furniture")
    X, Y, Z = 16.0, 12.0, 3.5
    lights = [(1, 1), (3, 1), (5, 1), (7, 1), (1, 4), (3, 4), (5, 4), (7, 4)]
    n = _room(stage, (X, Y, Z), (8, 6), lights, wall_rho=0.6, floor_rho=0.3, ceiling_rho=0.75, light_le=light_le)
    rng = np.random.default_rng(seed)
    mats = [_preview_material(stage, f"/World/Materials/Furniture{k}", diffuse=rho, emissive=None)
            for k, rho in enumerate(((0.55, 0.4, 0.25), (0.3, 0.35, 0.5), (0.6, 0.6, 0.55)))]
    # an 8 x 6 grid of 2 x 2 m cells; each cell holds one piece
    n += _furnish(stage, rng, mats, 8, 6, digits=2)
    _finish(stage, "furniture_room", {"light_le": float(light_le), "seed": int(seed), "polygons": n,
                                      "max_edge_for_100k_vertices": FURNITURE_ROOM_MAX_EDGE},
            f"Furniture room: 16 x 12 x 3.5 m, {n} polygons, 8 emissive ceiling tiles (L_e = {light_le} W/sr/m^2), "
            f"48 pieces of furniture. Bake with --max-edge {FURNITURE_ROOM_MAX_EDGE} for about 100k vertices.")
    return _export(stage, path)


def scale_room(path: PathLike, *, cells: tuple[int, int] = (12, 8), lights: int = 8, light_le: float = 3.0,
               seed: int = 11) -> pathlib.Path:
    """A furnished room for the scale benchmark (issue 10): ``2 nx x 2 ny x 3.5`` m for
    ``cells = (nx, ny)``, one piece of furniture per 2 x 2 m cell (a table on every
    fourth cell, else a box of random height), and a ceiling of ``nx x ny`` tiles of
    which ``lights`` (spread over two rows) emit ``light_le`` W sr^-1 m^-2.

    The input is small (a few hundred to a few thousand polygons); the benchmark
    sets the output size with ``--max-edge``.  Deterministic in its arguments.
    """
    nx, ny = (int(c) for c in cells)
    if nx < 2 or ny < 2 or not (1 <= lights <= nx * ny):
        raise ValueError(f"scale_room: need cells >= (2, 2) and 1 <= lights <= nx * ny, got {cells}, {lights}")
    stage, world = _new_stage("Z", 1.0, None, "/World")
    from pxr import UsdGeom

    UsdGeom.Xform.Define(stage, "/World/Room")
    UsdGeom.Xform.Define(stage, "/World/Furniture")
    X, Y, Z = 2.0 * nx, 2.0 * ny, 3.5
    rows = (ny // 4, ny - 1 - ny // 4) if ny >= 4 else (0, ny - 1)
    per_row = [lights - lights // 2, lights // 2]
    tiles = []
    for r, count in zip(rows, per_row):
        for q in range(count):
            tiles.append((int((q + 0.5) * nx / count), r))
    tiles = list(dict.fromkeys(tiles))
    n = _room(stage, (X, Y, Z), (nx, ny), tiles, wall_rho=0.6, floor_rho=0.3, ceiling_rho=0.75, light_le=light_le)
    rng = np.random.default_rng(seed)
    mats = [_preview_material(stage, f"/World/Materials/Furniture{k}", diffuse=rho, emissive=None)
            for k, rho in enumerate(((0.55, 0.4, 0.25), (0.3, 0.35, 0.5), (0.6, 0.6, 0.55)))]
    n += _furnish(stage, rng, mats, nx, ny, digits=3)
    k = nx * ny
    _finish(stage, "scale_room", {"nx": nx, "ny": ny, "lights": len(tiles), "light_le": float(light_le),
                                  "seed": int(seed), "polygons": n},
            f"Scale room (issue 10): {X:g} x {Y:g} x {Z:g} m, {n} polygons, {len(tiles)} emissive ceiling tiles "
            f"(L_e = {light_le} W/sr/m^2), {k} pieces of furniture. The benchmark sets the size with --max-edge.")
    return _export(stage, path)
