"""Receiver meshing: conforming (no T-junctions), bounded edges and angles, points on the surface."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings, strategies as st

from radiosity_usd.meshing import build_receiver_mesh
from radiosity_usd.scene import scene_from_polygons


def _grid_with_uneven_cells(xs, ys, z_bend):
    """Quads over an uneven grid, the second half folded up by z_bend (a crease)."""
    pts = []
    for y in ys:
        for x in xs:
            pts.append((x, y, z_bend * max(0.0, x - xs[len(xs) // 2])))
    nx = len(xs)
    faces = []
    for j in range(len(ys) - 1):
        for i in range(nx - 1):
            a = j * nx + i
            faces.append([a, a + 1, a + nx + 1, a + nx])
    return np.array(pts, float), faces


def _point_segment_interior(p, a, b, tol):
    ab = b - a
    t = np.dot(p - a, ab) / np.dot(ab, ab)
    if t <= 1e-9 or t >= 1 - 1e-9:
        return False
    return np.linalg.norm(a + t * ab - p) < tol


@settings(max_examples=8, deadline=None)
@given(
    xs=st.lists(st.floats(0.05, 1.0), min_size=3, max_size=5),
    ys=st.lists(st.floats(0.05, 1.0), min_size=2, max_size=4),
    bend=st.sampled_from([0.0, 1.5]),
    h=st.floats(0.2, 0.6),
)
def test_refined_mesh_is_conforming_bounded_and_on_the_surface(xs, ys, bend, h):
    xs = np.cumsum([0.0] + xs)
    ys = np.cumsum([0.0] + ys)
    pts, faces = _grid_with_uneven_cells(xs, ys, bend)
    scene = scene_from_polygons(pts, faces)
    m = build_receiver_mesh(scene, h)
    P = m.ref_points
    tri = m.vertex_point[m.element_vertices]
    # every edge no longer than h
    e = np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]])
    assert np.linalg.norm(P[e[:, 0]] - P[e[:, 1]], axis=1).max() <= h * (1 + 1e-9)
    # conforming: interior edges shared by exactly two elements, boundary by one
    key = np.sort(e, axis=1)
    _, counts = np.unique(key, axis=0, return_counts=True)
    assert counts.max() <= 2
    # no T-junction: no refined point lies inside another element's edge (naive check)
    used = np.unique(tri)
    uniq = np.unique(key, axis=0)
    scale = np.ptp(P, axis=0).max()
    for a, b in uniq:
        for p in used:
            if p != a and p != b:
                assert not _point_segment_interior(P[p], P[a], P[b], 1e-9 * scale)
    # the elements tile each face exactly: areas add up
    face_area = np.bincount(m.element_face, weights=m.element_area, minlength=scene.n_faces)
    t = scene.triangles
    a_in = 0.5 * np.linalg.norm(np.cross(pts[t[:, 1]] - pts[t[:, 0]], pts[t[:, 2]] - pts[t[:, 0]]), axis=1)
    np.testing.assert_allclose(face_area, np.bincount(scene.triangle_face, weights=a_in), rtol=1e-12)
    # new points lie on their face's plane
    for el in range(m.n_elements):
        f = m.element_face[el]
        q = pts[faces[f]]
        n = np.cross(q[1] - q[0], q[2] - q[0])
        n /= np.linalg.norm(n)
        assert np.all(np.abs((P[tri[el]] - q[0]) @ n) < 1e-12 * scale)
    # vertices are split across the crease but not inside flat regions
    if bend == 0.0:
        assert m.n_vertices == used.size


def test_min_angle_is_at_least_half_the_input_min_angle():
    pts = np.array([[0, 0, 0], [3, 0, 0], [0.4, 1.0, 0]], float)
    m = build_receiver_mesh(scene_from_polygons(pts, [[0, 1, 2]]), 0.1)
    P = m.ref_points[m.vertex_point[m.element_vertices]]

    def angles(a, b, c):
        u, v = b - a, c - a
        return np.degrees(np.arccos(np.einsum("ij,ij->i", u, v) / np.linalg.norm(u, axis=1) / np.linalg.norm(v, axis=1)))

    amin = min(angles(P[:, 0], P[:, 1], P[:, 2]).min(), angles(P[:, 1], P[:, 2], P[:, 0]).min(), angles(P[:, 2], P[:, 0], P[:, 1]).min())
    a_in = angles(pts[[0, 1, 2]], pts[[1, 2, 0]], pts[[2, 0, 1]]).min()
    assert amin >= a_in / 2 - 1e-9


@settings(max_examples=6, deadline=None)
@given(seed=st.integers(0, 10_000), rounds=st.integers(1, 5))
def test_marked_refinement_stays_conforming(seed, rounds):
    """Forest.refine_marked (adaptive subdivision): random marks, conforming closure."""
    from radiosity_usd.meshing import Forest, assemble_mesh

    pts, faces = _grid_with_uneven_cells(np.array([0.0, 0.3, 1.0, 1.4]), np.array([0.0, 0.5, 0.9]), 0.0)
    scene = scene_from_polygons(pts, faces)
    fo = Forest(scene.points, scene.local_points, scene.triangles, scene.triangle_face)
    rng = np.random.default_rng(seed)
    for _ in range(rounds):
        fo.refine_marked(rng.random(fo.cur.shape[0]) < 0.3)
    m = assemble_mesh(scene, fo)
    P = m.ref_points
    tri = m.vertex_point[m.element_vertices]
    e = np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]])
    key, counts = np.unique(np.sort(e, axis=1), axis=0, return_counts=True)
    assert counts.max() <= 2
    X = P[np.unique(tri)]
    A, D = P[key[:, 0]], P[key[:, 1]] - P[key[:, 0]]
    t = ((X[:, None, :] - A[None]) * D[None]).sum(axis=2) / (D * D).sum(axis=1)[None]
    off = np.linalg.norm(A[None] + t[..., None] * D[None] - X[:, None], axis=2)
    assert not np.any((t > 1e-9) & (t < 1 - 1e-9) & (off < 1e-12))  # no T-junction
    t = scene.triangles
    a_in = 0.5 * np.linalg.norm(np.cross(pts[t[:, 1]] - pts[t[:, 0]], pts[t[:, 2]] - pts[t[:, 0]]), axis=1)
    np.testing.assert_allclose(m.element_area.sum(), a_in.sum(), rtol=1e-12)
    # every new point is the midpoint of its two parents
    new = np.nonzero(m.ref_parents[:, 0] >= 0)[0]
    np.testing.assert_array_equal(P[new], 0.5 * (P[m.ref_parents[new, 0]] + P[m.ref_parents[new, 1]]))
    assert np.all(m.element_raw >= 0) and np.unique(m.element_raw).size == m.n_elements
