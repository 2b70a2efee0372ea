"""Convex parts (radiosity_usd.accel.closed_convex_parts) and the shadow clip that
skips their hidden faces (radiosity_usd.kernels.shadow_clip.cull_hidden).

The clip's answers are checked against the independent one-convex-blocker
reference of tests/exact_reference.py: seen from a point, a convex solid blocks
what the convex hull of its corners' central projections blocks, so the
reference gets that silhouette as one planar blocker polygon."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from exact_reference import visible_form_factors
from radiosity_usd.accel import ConvexParts, build_bsp, closed_convex_parts
from radiosity_usd.kernels.formfactor import point_polygon_form_factor
from radiosity_usd.kernels.shadow_clip import make_work, visible_form_factor_among

# the corner indices of a box's faces (corner k has bit a set for the high end of axis a),
# counter-clockwise seen from outside
FACES = {"bottom": (0, 2, 3, 1), "top": (4, 5, 7, 6), "xlo": (0, 4, 6, 2), "xhi": (1, 3, 7, 5),
         "ylo": (0, 1, 5, 4), "yhi": (2, 6, 7, 3)}


def box(lo, hi, faces=tuple(FACES), inward=False):
    """(points (8, 3), triangles (2 per face, 3)) of an axis-aligned box."""
    pts = np.array([[hi[a] if (k >> a) & 1 else lo[a] for a in range(3)] for k in range(8)], float)
    tris = []
    for f in faces:
        a, b, c, d = FACES[f]
        tris += [(a, b, c), (a, c, d)]
    tris = np.array(tris, np.int64)
    return pts, (tris[:, ::-1] if inward else tris)


def merge(*meshes):
    pts, tris, off = [], [], 0
    for p, t in meshes:
        pts.append(p)
        tris.append(t + off)
        off += p.shape[0]
    return np.concatenate(pts), np.concatenate(tris)


def test_a_closed_box_is_one_part_with_outward_planes_whatever_its_winding():
    for inward in (False, True):
        pts, tris = box((0, 0, 0), (1, 2, 3), inward=inward)
        parts = closed_convex_parts(pts, tris)
        assert parts.n_parts == 1 and np.all(parts.part == 0)
        centre = np.array([0.5, 1.0, 1.5])
        # every plane has the centre behind it and the triangle's corners on it
        assert np.all(parts.plane[:, :3] @ centre - parts.plane[:, 3] < -0.4)
        for t in range(tris.shape[0]):
            assert np.allclose(pts[tris[t]] @ parts.plane[t, :3], parts.plane[t, 3])
        assert parts.hole_plane.shape == (0, 4)


def test_an_open_box_has_its_opening_as_a_hole():
    pts, tris = box((0, 0, 0.5), (1, 1, 2), faces=("top", "xlo", "xhi", "ylo", "yhi"))
    parts = closed_convex_parts(pts, tris)
    assert parts.n_parts == 1 and np.all(parts.part == 0)
    assert list(parts.hole_start) == [0, 1]
    assert np.allclose(parts.hole_plane[0], [0, 0, -1, -0.5])
    # a leg: open at both ends
    pts, tris = box((0, 0, 0), (0.1, 0.1, 0.7), faces=("xlo", "xhi", "ylo", "yhi"))
    parts = closed_convex_parts(pts, tris)
    assert parts.n_parts == 1
    assert sorted(map(tuple, np.round(parts.hole_plane, 12))) == [(0, 0, -1, 0), (0, 0, 1, 0.7)]


def test_corners_are_welded_by_position_across_meshes():
    # each face with its own corners, as a face-varying export writes them
    pts, tris = box((0, 0, 0), (1, 1, 1))
    parts = closed_convex_parts(pts[tris.reshape(-1)], np.arange(tris.size).reshape(-1, 3))
    assert parts.n_parts == 1 and np.all(parts.part == 0)


def test_non_convex_flat_and_non_manifold_sets_are_in_no_part():
    # an L-shaped closed solid: two boxes' union
    L = np.array([[0, 0], [2, 0], [2, 1], [1, 1], [1, 2], [0, 2]], float)
    n = L.shape[0]
    pts = np.concatenate([np.c_[L, np.zeros(n)], np.c_[L, np.ones(n)]])
    tris = [(0, 5 - i, 4 - i) for i in range(0, 4)]  # bottom fan, facing -z
    tris += [(n, n + i + 1, n + i + 2) for i in range(0, 4)]  # top fan, facing +z
    for i in range(n):
        j = (i + 1) % n
        tris += [(i, j, n + j), (i, n + j, n + i)]
    tris = np.array(tris, np.int64)
    # the fans of a non-convex polygon overlap: check the set is still closed and
    # consistently wound, so that only convexity can reject it
    bottom = [(0, 1, 2), (0, 2, 3), (0, 3, 4), (0, 4, 5)]
    tris[:4] = [t[::-1] for t in bottom]
    parts = closed_convex_parts(pts, tris)
    assert parts.n_parts == 0 and np.all(parts.part == -1)
    # a flat grid of quads
    g = np.array([[i, j, 0.0] for j in range(3) for i in range(3)])
    quads = [(j * 3 + i, j * 3 + i + 1, j * 3 + i + 4, j * 3 + i + 3) for j in range(2) for i in range(2)]
    tris = np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))], np.int64)
    assert closed_convex_parts(g, tris).n_parts == 0
    # two closed boxes sharing an edge: it is used four times
    pts, tris = merge(box((0, 0, 0), (1, 1, 1)), box((1, 1, 0), (2, 2, 1)))
    parts = closed_convex_parts(pts, tris)
    assert parts.n_parts == 0
    # but apart they are two parts
    pts, tris = merge(box((0, 0, 0), (1, 1, 1)), box((1.5, 1.5, 0), (2, 2, 1)))
    parts = closed_convex_parts(pts, tris)
    assert parts.n_parts == 2 and sorted(set(parts.part.tolist())) == [0, 1]


def silhouette_blocker(p, corners, z):
    """The convex blocker polygon in the plane at height z (below every corner, p
    above them) that hides from p what the convex solid with these corners hides:
    the convex hull of the corners' central projections from p onto that plane."""
    t = (z - p[2]) / (corners[:, 2] - p[2])
    q = p + t[:, None] * (corners - p)
    hull = ConvexHull(q[:, :2])
    return np.c_[q[hull.vertices, :2], np.full(hull.vertices.size, z)]


@pytest.mark.parametrize("faces, culls", [
    (tuple(FACES), True),
    (("top", "xlo", "xhi", "ylo", "yhi"), True),  # open towards the source, away from p
    (("bottom", "xlo", "xhi", "ylo", "yhi"), False),  # open towards p: its inside shows
])
def test_skipping_hidden_faces_keeps_the_exact_shadow(faces, culls):
    # source square at z = 0 facing up, receivers above facing down, a box between
    src = np.array([[-0.5, -0.5, 0], [0.5, -0.5, 0], [0.5, 0.5, 0], [-0.5, 0.5, 0.0]])
    lo, hi = np.array([-0.2, -0.15, 0.3]), np.array([0.25, 0.2, 0.55])
    pts, tris = box(lo, hi, faces=faces)
    parts = closed_convex_parts(pts, tris)
    assert parts.n_parts == 1
    packed = build_bsp(pts, tris).packed()
    corners = pts  # the box's eight corners
    halves = [np.ascontiguousarray(src[[0, 1, 2]]), np.ascontiguousarray(src[[0, 2, 3]])]
    n = np.array([0.0, 0.0, -1.0])
    no_parts = ConvexParts.empty().arrays()
    rng = np.random.default_rng(11)
    fewer = 0
    shadowed = 0
    for p in rng.uniform([-0.7, -0.7, 0.8], [0.7, 0.7, 1.6], (40, 3)):
        total = {}
        clips = {}
        for name, arrays in (("all", no_parts), ("culled", parts.arrays())):
            f_sum, c_sum = 0.0, 0
            for S in halves:
                f = point_polygon_form_factor(S, 3, *p, *n, np.empty((8, 3)))
                fv, c = visible_form_factor_among(S, f, *p, *n, 1e-9, *packed, make_work(), np.zeros(0, np.int32),
                                                  -1, *arrays)
                assert fv >= 0.0
                f_sum += fv
                c_sum += c
            total[name], clips[name] = f_sum, c_sum
        # an open box blocks what the closed one does: a segment through its opening
        # leaves through a wall or its bottom on its way to the source
        exact = visible_form_factors(p[None], n[None], src, silhouette_blocker(p, corners, 0.5 * lo[2]))[0]
        assert total["culled"] == pytest.approx(exact, rel=1e-9, abs=1e-12), p
        assert total["all"] == pytest.approx(exact, rel=1e-9, abs=1e-12), p
        fewer += clips["culled"] < clips["all"]
        shadowed += exact < 0.95 * point_polygon_form_factor(np.ascontiguousarray(src), 4, *p, *n, np.empty((8, 3)))
    assert shadowed >= 20
    assert fewer >= 20 if culls else fewer == 0


def test_a_bake_skipping_hidden_faces_gives_the_same_light(monkeypatch):
    # the lights' shot of a furnished sample, exact penumbrae, with and without the skip
    from radiosity_usd.solve import hybrid as solver
    from radiosity_usd.io.usd_reader import read_stage
    from radiosity_usd.meshing import LUMINANCE
    from radiosity_usd.settings import Settings
    from radiosity_usd.solve import solve

    scene = read_stage(str(__import__("pathlib").Path(__file__).parents[1] / "samples" / "chair_under_light.usda"))
    settings = Settings(max_edge=0.05, max_shots=1, penumbra="exact")
    culled = solve(scene, settings)
    monkeypatch.setattr(solver, "CULL_HIDDEN", False)
    every = solve(scene, settings)
    assert culled.stats["penumbra_vertex_shots"] == every.stats["penumbra_vertex_shots"] > 100
    assert culled.stats["penumbra_clips"] < 0.9 * every.stats["penumbra_clips"]  # measured 0.86
    lc, le = culled.radiosity @ LUMINANCE, every.radiosity @ LUMINANCE
    assert np.max(np.abs(lc - le)) < 1e-9 * le.max()


def test_only_the_largest_candidate_parts_are_tested(monkeypatch):
    from radiosity_usd import accel

    pts, tris = merge(box((0, 0, 0), (1, 1, 1), faces=("top", "xlo", "xhi", "ylo", "yhi")),
                      box((3, 0, 0), (4, 1, 1)), box((6, 0, 0), (7, 1, 1), faces=("top", "xlo", "xhi", "ylo", "yhi")))
    assert closed_convex_parts(pts, tris).n_parts == 3
    monkeypatch.setattr(accel, "CONVEX_MAX_PARTS", 1)
    parts = closed_convex_parts(pts, tris)
    # the closed box (12 triangles) beats the open ones (10)
    assert parts.n_parts == 1 and np.all(parts.part[10:22] == 0) and np.all(parts.part[:10] == -1)
