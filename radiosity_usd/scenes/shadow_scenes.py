"""The two scenes of thesis §5.6 (Fig. 5.5): an area light above a box, and above a chair.

Both are Z-up, metres, in a small open room (floor and walls split into input
quads, as a modeller would leave them), with one emitting quad facing down.
Input polygon counts follow the thesis: about 90 for the box scene, about 43
for the chair.  They exercise shadow boundaries: the box casts a soft shadow
with a clear umbra, the chair's thin legs cast long penumbrae.
"""

from __future__ import annotations

import math
import pathlib

import numpy as np

from .samples import _define_mesh, _export, _finish, _new_stage, _preview_material

PathLike = "str | os.PathLike[str]"


def _quad_grid(x0, x1, y0, y1, nx, ny, z, *, up=True):
    """nx * ny quads in the plane z, facing +z (up) or -z."""
    xs = np.linspace(x0, x1, nx + 1)
    ys = np.linspace(y0, y1, ny + 1)
    quads = []
    for j in range(ny):
        for i in range(nx):
            q = [(xs[i], ys[j], z), (xs[i + 1], ys[j], z), (xs[i + 1], ys[j + 1], z), (xs[i], ys[j + 1], z)]
            quads.append(q if up else q[::-1])
    return quads


def _wall_grid(axis, value, a0, a1, z0, z1, na, nz, *, inward_positive):
    """Quads of a vertical wall at x = value (axis 0) or y = value (axis 1)."""
    out = []
    av = np.linspace(a0, a1, na + 1)
    zv = np.linspace(z0, z1, nz + 1)
    for k in range(nz):
        for i in range(na):
            if axis == 0:
                q = [(value, av[i], zv[k]), (value, av[i + 1], zv[k]), (value, av[i + 1], zv[k + 1]), (value, av[i], zv[k + 1])]
                # normal of this order is +x
                out.append(q if inward_positive else q[::-1])
            else:
                q = [(av[i], value, zv[k]), (av[i], value, zv[k + 1]), (av[i + 1], value, zv[k + 1]), (av[i + 1], value, zv[k])]
                # normal of this order is +y
                out.append(q if inward_positive else q[::-1])
    return out


def _box_faces(lo, hi, *, bottom=False):
    """Outward quads of an axis-aligned box (without the bottom unless asked)."""
    x0, y0, z0 = lo
    x1, y1, z1 = hi
    faces = [
        [(x0, y0, z1), (x1, y0, z1), (x1, y1, z1), (x0, y1, z1)],  # top, +z
        [(x0, y0, z0), (x1, y0, z0), (x1, y0, z1), (x0, y0, z1)],  # -y
        [(x1, y1, z0), (x0, y1, z0), (x0, y1, z1), (x1, y1, z1)],  # +y
        [(x0, y1, z0), (x0, y0, z0), (x0, y0, z1), (x0, y1, z1)],  # -x
        [(x1, y0, z0), (x1, y1, z0), (x1, y1, z1), (x1, y0, z1)],  # +x
    ]
    if bottom:
        faces.append([(x0, y0, z0), (x0, y1, z0), (x1, y1, z0), (x1, y0, z0)])
    return faces


def _mesh_from_quads(stage, path, quads, material):
    pts = np.array([p for q in quads for p in q], float)
    idx = np.arange(len(pts)).reshape(-1, 4)
    # share coincident points so the mesh's faces are connected
    uniq, inv = np.unique(np.round(pts, 9), axis=0, return_inverse=True)
    return _define_mesh(stage, path, uniq, [4] * len(quads), inv.reshape(-1)[idx.ravel()], material)


def _room(stage, *, size, floor_tiles, wall_tiles, wall_height):
    mats = {
        "floor": _preview_material(stage, "/World/Materials/Floor", diffuse=(0.6, 0.6, 0.6), emissive=None),
        "wall": _preview_material(stage, "/World/Materials/Wall", diffuse=(0.7, 0.7, 0.65), emissive=None),
    }
    s = size / 2
    _mesh_from_quads(stage, "/World/Floor", _quad_grid(-s, s, -s, s, floor_tiles[0], floor_tiles[1], 0.0), mats["floor"])
    walls = (
        _wall_grid(0, -s, -s, s, 0, wall_height, wall_tiles[0], wall_tiles[1], inward_positive=True)
        + _wall_grid(0, s, -s, s, 0, wall_height, wall_tiles[0], wall_tiles[1], inward_positive=False)
        + _wall_grid(1, -s, -s, s, 0, wall_height, wall_tiles[0], wall_tiles[1], inward_positive=True)
        + _wall_grid(1, s, -s, s, 0, wall_height, wall_tiles[0], wall_tiles[1], inward_positive=False)
    )
    _mesh_from_quads(stage, "/World/Walls", walls, mats["wall"])


def _light(stage, *, half, height, le):
    mat = _preview_material(stage, "/World/Materials/Light", diffuse=(0.0, 0.0, 0.0), emissive=(le, le, le))
    quad = _quad_grid(-half, half, -half, half, 1, 1, height, up=False)
    _mesh_from_quads(stage, "/World/Light", quad, mat)


def box_under_light(path, *, light_size=0.6, light_height=2.0, light_le=5.0) -> pathlib.Path:
    """Thesis §5.6 scene 1: an area light directly above a box (90 input polygons).

    A 4 m room (floor 6 x 6 quads, four 3 x 4-quad walls 2.5 m high, no ceiling),
    a 0.8 x 0.8 x 0.6 m box on the floor (5 faces), and a ``light_size`` square
    light at ``light_height`` facing down with radiance ``light_le``.
    """
    stage, root = _new_stage("Z", 1.0, None, "/World")
    _room(stage, size=4.0, floor_tiles=(6, 6), wall_tiles=(3, 4), wall_height=2.5)
    box_mat = _preview_material(stage, "/World/Materials/Box", diffuse=(0.7, 0.45, 0.3), emissive=None)
    _mesh_from_quads(stage, "/World/Box", _box_faces((-0.4, -0.4, 0.0), (0.4, 0.4, 0.6)), box_mat)
    _light(stage, half=light_size / 2, height=light_height, le=light_le)
    _finish(stage, root, "box_under_light", dict(light_size=light_size, light_height=light_height, light_le=light_le),
            None, "Thesis §5.6: an area light above a box (about 90 input polygons).")
    return _export(stage, path)


def chair_under_light(path, *, light_size=0.6, light_height=2.0, light_le=5.0) -> pathlib.Path:
    """Thesis §5.6 scene 2: an area light above a chair (43 input polygons).

    Floor 3 x 2 quads (no walls), a chair of four legs (4 sides each), a seat
    and a backrest (boxes, 6 faces each) and two back posts (4 sides each),
    and a ``light_size`` square light at ``light_height`` facing down.
    """
    stage, root = _new_stage("Z", 1.0, None, "/World")
    floor_mat = _preview_material(stage, "/World/Materials/Floor", diffuse=(0.6, 0.6, 0.6), emissive=None)
    _mesh_from_quads(stage, "/World/Floor", _quad_grid(-2.0, 2.0, -1.5, 1.5, 3, 2, 0.0), floor_mat)
    wood = _preview_material(stage, "/World/Materials/Wood", diffuse=(0.55, 0.35, 0.2), emissive=None)
    leg, seat_h, s, slab = 0.05, 0.45, 0.45, 0.05
    faces = []
    for x in (-s / 2, s / 2 - leg):
        for y in (-s / 2, s / 2 - leg):
            faces += _box_faces((x, y, 0.0), (x + leg, y + leg, seat_h - slab))[1:]  # 4 sides
    faces += _box_faces((-s / 2, -s / 2, seat_h - slab), (s / 2, s / 2, seat_h), bottom=True)  # seat
    faces += _box_faces((-s / 2, s / 2 - slab, seat_h + 0.2), (s / 2, s / 2, seat_h + 0.45), bottom=True)  # backrest
    for x in (-s / 2, s / 2 - leg):
        faces += _box_faces((x, s / 2 - leg, seat_h), (x + leg, s / 2, seat_h + 0.2))[1:]  # posts
    _mesh_from_quads(stage, "/World/Chair", faces, wood)
    _light(stage, half=light_size / 2, height=light_height, le=light_le)
    _finish(stage, root, "chair_under_light", dict(light_size=light_size, light_height=light_height, light_le=light_le),
            None, "Thesis §5.6: an area light above a chair (about 43 input polygons).")
    return _export(stage, path)


def sharp_penumbra(path, *, emitter_size=0.4, blocker_size=0.5, blocker_height=1.35, receiver_height=1.5,
                   receiver_size=3.0, receiver_divisions=2, receiver_reflectance=0.5, emission=1.0 / math.pi
                   ) -> pathlib.Path:
    """A sharp penumbra for the adaptive-subdivision error test (issue 5).

    A square emitter (``emitter_size``, radiance ``emission``, black) at z = 0
    facing up, a black double-sided square blocker (``blocker_size``) at
    ``blocker_height`` and a square receiver (``receiver_size``, reflectance
    ``receiver_reflectance``, ``receiver_divisions`` x ``receiver_divisions``
    coarse quads) facing down at ``receiver_height``.  With the defaults the
    penumbra on the receiver is about 0.044 m wide.  Nothing the receiver
    reflects comes back (the emitter and blocker are black and the receiver is
    flat), so the exact radiosity there is ``rho pi L_e F_visible``, with the
    visible part of the emitter the emitter minus the blocker projected from the
    receiving point.
    """
    n = int(receiver_divisions)
    if n < 1 or n != receiver_divisions:
        raise ValueError(f"sharp_penumbra: receiver_divisions must be an integer >= 1, got {receiver_divisions}")
    if not (0 < blocker_height < receiver_height):
        raise ValueError("sharp_penumbra: need 0 < blocker_height < receiver_height")
    stage, root = _new_stage("Z", 1.0, None, "/World")
    m_e = _preview_material(stage, "/World/Materials/Emitter", diffuse=(0.0, 0.0, 0.0),
                            emissive=(emission, emission, emission))
    m_b = _preview_material(stage, "/World/Materials/Blocker", diffuse=(0.0, 0.0, 0.0), emissive=None)
    rr = float(receiver_reflectance)
    m_r = _preview_material(stage, "/World/Materials/Receiver", diffuse=(rr, rr, rr), emissive=None)
    e, b, r = emitter_size / 2, blocker_size / 2, receiver_size / 2
    _mesh_from_quads(stage, "/World/Emitter", _quad_grid(-e, e, -e, e, 1, 1, 0.0, up=True), m_e)
    blocker = _quad_grid(-b, b, -b, b, 1, 1, float(blocker_height), up=False)
    pts = np.array(blocker[0], float)
    _define_mesh(stage, "/World/Blocker", pts, [4], [0, 1, 2, 3], m_b, double_sided=True)
    _mesh_from_quads(stage, "/World/Receiver", _quad_grid(-r, r, -r, r, n, n, float(receiver_height), up=False), m_r)
    _finish(stage, root, "sharp_penumbra",
            dict(emitter_size=emitter_size, blocker_size=blocker_size, blocker_height=blocker_height,
                 receiver_height=receiver_height, receiver_size=receiver_size, receiver_divisions=n,
                 receiver_reflectance=rr, emission=emission),
            None, "Issue 5: a 0.4 m emitter, a black 0.5 m blocker at 1.35 m and a 3 m receiver at 1.5 m "
                  "(a penumbra about 0.044 m wide).")
    return _export(stage, path)
