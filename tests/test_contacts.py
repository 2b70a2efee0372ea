"""Contact lines (radiosity_usd/contacts.py): the receiver mesh gets edges where a block
stands on a floor or against a wall, the part under it is hidden, and the mesh stays
conforming with every input vertex kept.  The checks are geometric and independent of
the cut's own bookkeeping: areas, point-on-segment tests, edge incidences."""

from __future__ import annotations

import numpy as np
import pytest

from radiosity_usd.contacts import cut_contacts
from radiosity_usd.meshing import build_receiver_mesh
from radiosity_usd.scene import scene_from_polygons
from radiosity_usd.scenes.shadow_scenes import _box_faces


def _grid(x0, x1, y0, y1, z, n, up=True):
    """An n x n grid of quads on z = const, facing +z (or -z)."""
    xs, ys = np.linspace(x0, x1, n + 1), np.linspace(y0, y1, n + 1)
    pts = np.array([[x, y, z] for y in ys for x in xs], float)
    faces = []
    for j in range(n):
        for i in range(n):
            a, b, c, d = j * (n + 1) + i, j * (n + 1) + i + 1, (j + 1) * (n + 1) + i + 1, (j + 1) * (n + 1) + i
            faces.append([a, b, c, d] if up else [a, d, c, b])
    return pts, faces


def _box(lo, hi, bottom=True):
    """An axis-aligned box, faces outward (top, -y, +y, -x, +x, bottom), each face with
    its own four points."""
    return _box_faces(lo, hi, bottom=bottom)


def _scene(parts):
    pts, faces = [], []
    for quad_pts, quad_faces in parts:
        base = sum(len(p) for p in pts)
        pts.append(np.asarray(quad_pts, float))
        faces += [[base + i for i in f] for f in quad_faces]
    return scene_from_polygons(np.concatenate(pts), faces)


def _quads(quads):
    pts = np.array([p for q in quads for p in q], float)
    return pts, [[4 * k, 4 * k + 1, 4 * k + 2, 4 * k + 3] for k in range(len(quads))]


def _areas(points, tris):
    p = points[tris]
    return 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)


def _on_segment(p, a, b, tol=1e-9):
    d = b - a
    t = (p - a) @ d / (d @ d)
    return (t > tol) & (t < 1 - tol) & (np.linalg.norm(a + t[:, None] * d - p, axis=1) < tol)


def _check_conforming(points, tris, faces_of, face_set):
    """No point lies inside an edge of a triangle of ``face_set`` (no T-junction), and
    every edge inside that set of faces is shared by exactly two of its triangles."""
    sel = np.isin(faces_of, face_set)
    t = tris[sel]
    used = np.unique(t)
    for a, b in ((0, 1), (1, 2), (2, 0)):
        for k in range(t.shape[0]):
            pa, pb = points[t[k, a]], points[t[k, b]]
            hit = _on_segment(points[used], pa, pb)
            assert not hit.any(), f"a point lies inside edge {t[k, a]}-{t[k, b]}"
    e = np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
    _, count = np.unique(e, axis=0, return_counts=True)
    assert count.max() <= 2


@pytest.mark.parametrize("n", [1, 4, 7])
@pytest.mark.parametrize("bottom", [True, False])
def test_block_on_floor_cuts_its_footprint(n, bottom):
    """A 0.8 x 0.6 block on a 3 x 3 floor of n x n quads, placed off the grid lines."""
    lo, hi = (1.1, 1.3, 0.0), (1.9, 1.9, 0.5)
    scene = _scene([_grid(0, 3, 0, 3, 0.0, n), _quads(_box(lo, hi, bottom))])
    floor = np.arange(n * n)
    cut = cut_contacts(scene, scene.points, scene.local_points, scene.triangles, scene.triangle_face)
    P, T, tf = cut.points, cut.triangles, cut.triangle_face
    # the input's points are kept, with their ids, and the floor's area is unchanged
    assert np.array_equal(P[: scene.points.shape[0]], scene.points)
    on_floor = np.isin(tf, floor)
    assert np.isclose(_areas(P, T[on_floor]).sum(), 9.0, rtol=1e-12)
    floor_pts = np.unique(scene.triangles[np.isin(scene.triangle_face, floor)])
    assert np.isin(floor_pts, np.unique(T[on_floor])).all()
    # the footprint is a union of floor triangles: every floor triangle is inside or outside
    c = P[T[on_floor]].mean(axis=1)
    inside = (c[:, 0] > lo[0]) & (c[:, 0] < hi[0]) & (c[:, 1] > lo[1]) & (c[:, 1] < hi[1])
    a = _areas(P, T[on_floor])
    assert np.isclose(a[inside].sum(), 0.8 * 0.6, rtol=1e-9)
    for k in np.nonzero(on_floor)[0]:
        q = P[T[k]]
        strictly = (q[:, 0] > lo[0] + 1e-9) & (q[:, 0] < hi[0] - 1e-9) & (q[:, 1] > lo[1] + 1e-9) & (q[:, 1] < hi[1] - 1e-9)
        outside = (q[:, 0] < lo[0] - 1e-9) | (q[:, 0] > hi[0] + 1e-9) | (q[:, 1] < lo[1] - 1e-9) | (q[:, 1] > hi[1] + 1e-9)
        assert not (strictly.any() and outside.any()), "a floor triangle straddles the footprint"
    # hidden exactly under the block
    assert np.array_equal(cut.triangle_hidden[on_floor], inside)
    assert not cut.triangle_hidden[~on_floor].any() or bottom is False
    _check_conforming(P, T, tf, floor)


def test_block_against_a_wall_hides_the_wall_behind_it():
    """A block standing on the floor, its back face flush with a wall: both get cut."""
    floor = _grid(0, 3, 0, 3, 0.0, 3)
    wall = ([(0, 3, 0), (3, 3, 0), (3, 3, 2), (0, 3, 2)], [[0, 1, 2, 3]])  # faces -y
    lo, hi = (1.1, 2.5, 0.0), (1.9, 3.0, 0.5)
    scene = _scene([floor, wall, _quads(_box(lo, hi))])
    cut = cut_contacts(scene, scene.points, scene.local_points, scene.triangles, scene.triangle_face)
    P, T, tf = cut.points, cut.triangles, cut.triangle_face
    a = _areas(P, T)
    w = tf == 9
    assert np.isclose(a[w].sum(), 6.0, rtol=1e-12)
    assert np.isclose(a[w & cut.triangle_hidden].sum(), 0.8 * 0.5, rtol=1e-9)
    f = tf < 9
    assert np.isclose(a[f & cut.triangle_hidden].sum(), 0.8 * 0.5, rtol=1e-9)
    _check_conforming(P, T, tf, np.arange(9))


def test_standing_on_the_back_or_across_nothing_cuts_nothing():
    """A block under the floor (behind it) and a floor without contacts stay as they were."""
    scene = _scene([_grid(0, 3, 0, 3, 0.0, 2), _quads(_box((1.1, 1.3, -0.5), (1.9, 1.9, 0.0)))])
    cut = cut_contacts(scene, scene.points, scene.local_points, scene.triangles, scene.triangle_face)
    on_floor = cut.triangle_face < 4
    assert np.array_equal(cut.triangles[on_floor], scene.triangles[scene.triangle_face < 4])
    assert not cut.triangle_hidden.any()


def test_the_mesh_splits_vertices_on_the_line_and_the_hidden_part_reflects_nothing():
    scene = _scene([_grid(0, 3, 0, 3, 0.0, 1), _quads(_box((1.1, 1.3, 0.0), (1.9, 1.9, 0.5)))])
    mesh = build_receiver_mesh(scene, 0.25)
    hid = mesh.element_hidden
    assert hid.any() and mesh.element_face[hid].max() == 0
    hv = np.unique(mesh.element_vertices[hid])
    lv = np.unique(mesh.element_vertices[~hid & (mesh.element_face == 0)])
    assert np.intersect1d(hv, lv).size == 0
    # the two copies of a point on the line sit at the same place (crack-free)
    pos_h = mesh.ref_points[mesh.vertex_point[hv]]
    pos_l = mesh.ref_points[mesh.vertex_point[lv]]
    d = np.linalg.norm(pos_h[:, None] - pos_l[None], axis=2).min(axis=1)
    assert (d == 0).sum() >= 4
    assert np.all(mesh.vertex_reflectance[hv] == 0) and np.all(mesh.vertex_reflectance[lv] > 0)
    # the lit copy is sampled outside the footprint, the hidden one inside
    s = mesh.vertex_sample[lv[np.isin(mesh.vertex_point[lv], mesh.vertex_point[hv])]]
    assert np.all((s[:, 0] < 1.1) | (s[:, 0] > 1.9) | (s[:, 1] < 1.3) | (s[:, 1] > 1.9))


def _inside_an_incident_element(mesh):
    """Whether every vertex's sample point lies in one of its own elements (barycentric
    coordinates in that element's plane all >= 0)."""
    pts = mesh.ref_points[mesh.vertex_point]
    ok = np.zeros(mesh.n_vertices, bool)
    for k in range(3):
        v = mesh.element_vertices[:, k]
        tri = pts[mesh.element_vertices]
        a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
        q = mesh.vertex_sample[v]
        n = np.cross(b - a, c - a)
        nn = np.einsum("ij,ij->i", n, n)
        lam = [np.einsum("ij,ij->i", np.cross(y - x, q - x), n) / nn for x, y in ((b, c), (c, a), (a, b))]
        np.logical_or.at(ok, v, (lam[0] >= 0) & (lam[1] >= 0) & (lam[2] >= 0))
    return ok


@pytest.mark.parametrize("lo, hi, h", [((1.1, 1.3), (1.9, 1.9), 0.25), ((0.44, 0.51), (1.57, 1.12), 0.4),
                                       ((1.38, 1.35), (2.48, 2.25), 0.4), ((1.02, 1.14), (1.53, 2.32), 1.0),
                                       ((0.9, 0.65), (1.33, 1.53), 0.4), ((1.05, 0.95), (1.95, 1.85), 1.0)])
def test_every_vertex_is_sampled_inside_its_own_elements(lo, hi, h):
    """A lit copy at a block's corner has three quarters of the floor around it: it is
    sampled outside the block, inside one of its elements (meshing.sample_positions).
    The mean direction to its elements' centroids, used before, pointed under the block
    at one corner or more in the first five cases (a furniture room's box corner was
    sampled in the dark, the box's corner vertex beside it came out 37 % too dark), and
    vanished in the fifth (sampled on the corner itself); the sixth failed with the
    directions weighted by the corners' angles."""
    scene = _scene([_grid(0, 3, 0, 3, 0.0, 3), _quads(_box((*lo, 0.0), (*hi, 0.5)))])
    mesh = build_receiver_mesh(scene, h)
    ok = _inside_an_incident_element(mesh)
    assert ok.all(), np.nonzero(~ok)[0]
    lit = ~mesh.vertex_hidden & (mesh.vertex_face < 9)  # the floor's lit vertices
    s = mesh.vertex_sample[lit]
    out = (s[:, 0] < lo[0]) | (s[:, 0] > hi[0]) | (s[:, 1] < lo[1]) | (s[:, 1] > hi[1])
    assert out.all()


@pytest.mark.parametrize("n", [1, 5])
def test_a_leg_through_the_floor_cuts_both_along_the_intersection(n):
    """A 0.3 x 0.2 leg from 0.2 m under a floor of n x n quads to 0.5 m above it: the floor
    is hidden inside the leg, the leg below the floor, and both are cut along the line."""
    lo, hi = (1.15, 1.35, -0.2), (1.45, 1.55, 0.5)
    scene = _scene([_grid(0, 3, 0, 3, 0.0, n), _quads(_box(lo, hi, bottom=False))])
    cut = cut_contacts(scene, scene.points, scene.local_points, scene.triangles, scene.triangle_face)
    P, T, tf = cut.points, cut.triangles, cut.triangle_face
    a = _areas(P, T)
    floor = tf < n * n
    assert np.isclose(a[floor].sum(), 9.0, rtol=1e-12)
    assert np.isclose(a[floor & cut.triangle_hidden].sum(), 0.3 * 0.2, rtol=1e-9)
    sides = (tf > n * n) & (tf <= n * n + 4)  # the leg's four sides (its top is n * n)
    assert np.isclose(a[sides].sum(), 2 * (0.3 + 0.2) * 0.7, rtol=1e-12)
    assert np.isclose(a[sides & cut.triangle_hidden].sum(), 2 * (0.3 + 0.2) * 0.2, rtol=1e-9)
    below = P[T[sides]].mean(axis=1)[:, 2] < 0
    assert np.array_equal(cut.triangle_hidden[sides], below)
    _check_conforming(P, T, tf, np.arange(n * n))
    _check_conforming(P, T, tf, np.arange(n * n + 1, n * n + 5))


def test_a_wall_through_the_ceiling_hides_the_parts_outside_the_room():
    """A wall (facing +x) standing at x = 0.5 in a 3 m room reaches 0.3 m above the
    ceiling, which reaches 0.5 m past the wall: each is hidden beyond the other."""
    ceiling = _grid(0, 3, 0, 3, 2.0, 3, up=False)
    wall = ([(0.5, 3, 0), (0.5, 0, 0), (0.5, 0, 2.3), (0.5, 3, 2.3)], [[0, 3, 2, 1]])
    scene = _scene([ceiling, wall])
    cut = cut_contacts(scene, scene.points, scene.local_points, scene.triangles, scene.triangle_face)
    P, T, tf = cut.points, cut.triangles, cut.triangle_face
    a = _areas(P, T)
    assert np.isclose(a[(tf < 9) & cut.triangle_hidden].sum(), 0.5 * 3, rtol=1e-9)
    assert np.isclose(a[(tf == 9) & cut.triangle_hidden].sum(), 0.3 * 3, rtol=1e-9)
    _check_conforming(P, T, tf, np.arange(9))


@pytest.mark.parametrize("method", ["hybrid", "hemicube", "wallace"])
def test_every_method_hides_the_footprint_and_says_so(method):
    """The cut is part of the mesh, so every method bakes the hidden part black and the
    solution's stats (recorded in the output) count it; nothing is hidden without contact."""
    from radiosity_usd.settings import Settings
    from radiosity_usd.solve import solve

    light = ([(1.0, 1.0, 2.0), (1.0, 2.0, 2.0), (2.0, 2.0, 2.0), (2.0, 1.0, 2.0)], [[0, 1, 2, 3]])
    for z0, expect in ((0.0, True), (0.1, False)):  # standing on the floor, or floating
        parts = [_grid(0, 3, 0, 3, 0.0, 2), light, _quads(_box((1.1, 1.3, z0), (1.9, 1.9, z0 + 0.5)))]
        pts = np.concatenate([np.asarray(p[0], float) for p in parts])
        faces, base = [], 0
        for p in parts:
            faces += [[base + i for i in f] for f in p[1]]
            base += len(p[0])
        emission = np.zeros((len(faces), 3))
        emission[4] = 10.0
        scene = scene_from_polygons(pts, faces, emission=emission)
        sol = solve(scene, Settings(method=method, max_edge=0.3, tolerance=0.05))
        m = sol.mesh
        assert (sol.stats["hidden_elements"] > 0) == expect
        assert sol.stats["hidden_elements"] == int(m.element_hidden.sum())
        if expect:
            hv = m.vertex_hidden
            floor_lit = ~hv & (m.vertex_face < 4)
            assert hv.any() and np.all(sol.radiosity[hv] == 0)
            assert np.mean(sol.radiosity[floor_lit, 0] > 0) > 0.9


def test_a_box_welded_to_a_floor_that_goes_on_under_it_hides_the_floor_quad_under_it():
    """The box's sides share the floor's points (a modeller's merged mesh) and the floor
    quad under it is still there: its sides' bottom edges are edges of the floor's own
    quads, so nothing is cut, and the quad under the box is hidden, the others are not."""
    fp, ff = _grid(0, 3, 0, 3, 0.0, 3)  # point (i, j) is 4 j + i; quad (1, 1) is face 4
    top = np.array([[1, 1, 0.5], [2, 1, 0.5], [2, 2, 0.5], [1, 2, 0.5]], float)  # 16..19
    sides = [[5, 6, 17, 16], [6, 10, 18, 17], [10, 9, 19, 18], [9, 5, 16, 19], [16, 17, 18, 19]]
    scene = scene_from_polygons(np.concatenate([fp, top]), ff + sides)
    cut = cut_contacts(scene, scene.points, scene.local_points, scene.triangles, scene.triangle_face)
    assert cut.points.shape[0] == scene.points.shape[0]
    assert np.array_equal(np.sort(cut.triangles, axis=1), np.sort(scene.triangles, axis=1))
    floor = cut.triangle_face < 9
    assert np.array_equal(cut.triangle_hidden[floor], cut.triangle_face[floor] == 4)
    assert not cut.triangle_hidden[~floor].any()


def test_a_slightly_non_planar_bowl_is_neither_cut_nor_hidden():
    """A bowl of 10 x 10 quads whose corners are off their quads' planes by up to 1e-5 m
    (as exported curved meshes are): neighbours meet at shared edges and vertices only, so
    the cut adds no point and hides nothing."""
    rng = np.random.default_rng(0)
    xs = np.linspace(-1, 1, 11)
    pts = np.array([[x, y, 0.05 * (x * x + y * y)] for y in xs for x in xs])
    pts[:, 2] += rng.uniform(-1e-5, 1e-5, pts.shape[0])
    faces = [[j * 11 + i, j * 11 + i + 1, (j + 1) * 11 + i + 1, (j + 1) * 11 + i] for j in range(10) for i in range(10)]
    scene = scene_from_polygons(pts, faces)
    cut = cut_contacts(scene, scene.points, scene.local_points, scene.triangles, scene.triangle_face)
    assert cut.points.shape[0] == scene.points.shape[0]
    assert cut.triangles.shape[0] == scene.triangles.shape[0]
    assert not cut.triangle_hidden.any()
