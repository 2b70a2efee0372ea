"""Polygon normals, areas and triangulation (radiosity_usd.geometry)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from radiosity_usd.geometry import (
    face_areas,
    face_normals,
    face_vector_areas,
    is_convex_polygon,
    newell_normal,
    polygon_area,
    triangle_areas,
    triangulate_faces,
    triangulate_polygon,
)

# L-shaped hexagon, counter-clockwise seen from +Z; area 3 (a 2x2 square minus a 1x1 corner)
L_HEXAGON = np.array([[0, 0, 0], [2, 0, 0], [2, 1, 0], [1, 1, 0], [1, 2, 0], [0, 2, 0]], dtype=float)


# ---------------------------------------------------------------- references
def shoelace(uv: np.ndarray) -> float:
    """Signed area of a 2D polygon (counter-clockwise positive)."""
    x, y = uv[:, 0], uv[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def inside_even_odd(uv: np.ndarray, q: np.ndarray) -> bool:
    """Crossing-number point-in-polygon test (strict interior for points off the boundary)."""
    inside = False
    n = len(uv)
    for i in range(n):
        (x1, y1), (x2, y2) = uv[i], uv[(i + 1) % n]
        if (y1 > q[1]) != (y2 > q[1]):
            x = x1 + (q[1] - y1) * (x2 - x1) / (y2 - y1)
            if x > q[0]:
                inside = not inside
    return inside


def random_frame(rng: np.random.Generator) -> np.ndarray:
    """A random rotation (3, 3) from the QR decomposition of a Gaussian matrix."""
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    return q * np.sign(np.diag(r))


def embed(uv: np.ndarray, frame: np.ndarray, offset=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Put 2D points into the plane spanned by frame rows 0 and 1 (normal = frame row 0 x row 1)."""
    return uv[:, :1] * frame[0] + uv[:, 1:2] * frame[1] + np.asarray(offset)


def check_triangulation(uv: np.ndarray, tris: np.ndarray) -> None:
    """n-2 triangles, same winding, areas summing to the polygon's, non-degenerate ones inside it."""
    n = len(uv)
    assert tris.shape == (n - 2, 3) and tris.dtype == np.int32
    assert tris.min() >= 0 and tris.max() < n
    poly_area = shoelace(uv)
    sign = 1.0 if poly_area > 0 else -1.0
    total = 0.0
    scale = np.ptp(uv, axis=0).max()
    for t in tris:
        a = shoelace(uv[t]) * sign
        assert a >= -1e-9 * scale**2, f"triangle {t} is wound against the polygon"
        total += a
        if a > 1e-6 * scale**2:
            assert inside_even_odd(uv, uv[t].mean(axis=0)), f"triangle {t} lies outside the polygon"
    assert total == pytest.approx(abs(poly_area), rel=1e-9, abs=1e-12)


# ---------------------------------------------------------------- normals and areas
def test_newell_normal_and_area_of_unit_square():
    sq = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=float)
    np.testing.assert_allclose(newell_normal(sq), [0, 0, 1])
    np.testing.assert_allclose(newell_normal(sq[::-1]), [0, 0, -1])
    np.testing.assert_allclose(newell_normal(sq, normalize=False), [0, 0, 2])
    assert polygon_area(sq) == pytest.approx(1.0)


def test_area_far_from_origin_keeps_precision():
    sq = np.array([[0, 0, 0], [1e-3, 0, 0], [1e-3, 1e-3, 0], [0, 1e-3, 0]]) + 1e6
    assert polygon_area(sq) == pytest.approx(1e-6, rel=1e-6)


def test_newell_normal_of_tilted_polygon_matches_plane():
    rng = np.random.default_rng(3)
    frame = random_frame(rng)
    poly = embed(L_HEXAGON[:, :2], frame, offset=(5, -2, 7))
    np.testing.assert_allclose(newell_normal(poly), np.cross(frame[0], frame[1]), atol=1e-12)
    assert polygon_area(poly) == pytest.approx(3.0)


def test_degenerate_polygon_has_zero_normal():
    line = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0]], dtype=float)
    np.testing.assert_array_equal(newell_normal(line), [0, 0, 0])
    assert polygon_area(line) == 0.0


def test_face_vector_areas_match_per_polygon_newell():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(40, 3))
    counts = np.array([3, 4, 5, 7, 3, 6])
    verts = np.concatenate([rng.choice(40, size=c, replace=False) for c in counts])  # no repeated vertex
    off = np.concatenate([[0], np.cumsum(counts)])
    va = face_vector_areas(pts, off, verts)
    for f in range(len(counts)):
        np.testing.assert_allclose(va[f], 0.5 * newell_normal(pts[verts[off[f] : off[f + 1]]], normalize=False), atol=1e-12)
    np.testing.assert_allclose(face_areas(pts, off, verts), np.linalg.norm(va, axis=1))
    np.testing.assert_allclose(np.linalg.norm(face_normals(pts, off, verts), axis=1), 1.0)


def test_is_convex_polygon():
    assert is_convex_polygon(np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=float))
    assert not is_convex_polygon(L_HEXAGON)
    # collinear midpoints do not make a square concave
    sq8 = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [2, 1, 0], [2, 2, 0], [1, 2, 0], [0, 2, 0], [0, 1, 0]], dtype=float)
    assert is_convex_polygon(sq8)


# ---------------------------------------------------------------- single polygons
def test_l_hexagon_ear_clipped_inside_with_exact_area():
    tris = triangulate_polygon(L_HEXAGON)
    check_triangulation(L_HEXAGON[:, :2], tris)
    # starting at vertex 2, a fan would cut across the notch: the ear clipper must not fan
    rolled = np.roll(L_HEXAGON, -2, axis=0)
    tris = triangulate_polygon(rolled)
    check_triangulation(rolled[:, :2], tris)
    tris = triangulate_polygon(L_HEXAGON)
    check_triangulation(L_HEXAGON[:, :2], tris)
    assert triangle_areas(L_HEXAGON, tris).sum() == pytest.approx(3.0)


def test_l_hexagon_clockwise_keeps_winding():
    cw = L_HEXAGON[::-1].copy()
    tris = triangulate_polygon(cw)
    check_triangulation(cw[:, :2], tris)
    n_poly = newell_normal(cw)
    for t in tris:
        a, b, c = cw[t]
        assert np.dot(np.cross(b - a, c - a), n_poly) >= 0


@pytest.mark.parametrize("axes", [(0, 1), (1, 0), (0, 2), (2, 0), (1, 2), (2, 1)])
def test_l_hexagon_in_every_axis_plane(axes):
    """The projection plane is chosen from the normal, whichever axis and sign it has."""
    p = np.zeros((6, 3))
    p[:, axes[0]] = L_HEXAGON[:, 0]
    p[:, axes[1]] = L_HEXAGON[:, 1]
    p[:, 3 - axes[0] - axes[1]] = 4.0
    tris = triangulate_polygon(p)
    check_triangulation(L_HEXAGON[:, :2], tris)
    assert triangle_areas(p, tris).sum() == pytest.approx(3.0)


def test_comb_polygon():
    # a comb with 4 notches cut from the top edge of a 9 x 3 rectangle: defeats any fan
    uv = [[0, 0], [9, 0], [9, 3]]
    for i in reversed(range(4)):
        x = 2 * i + 1
        uv += [[x + 1, 3], [x + 1, 1], [x, 1], [x, 3]]
    uv += [[0, 3]]
    uv = np.array(uv, dtype=float)
    assert shoelace(uv) > 0
    tris = triangulate_polygon(np.column_stack([uv, np.zeros(len(uv))]))
    check_triangulation(uv, tris)
    assert shoelace(uv) == pytest.approx(27 - 4 * 2)


def test_collinear_vertices_on_convex_and_concave_polygons():
    sq8 = np.array([[0, 0], [1, 0], [2, 0], [2, 1], [2, 2], [1, 2], [0, 2], [0, 1]], dtype=float)
    tris = triangulate_polygon(np.column_stack([sq8, np.zeros(8)]))
    check_triangulation(sq8, tris)
    # L with extra collinear points on the long edges and at the notch
    l_col = np.array([[0, 0], [1, 0], [2, 0], [2, 0.5], [2, 1], [1.5, 1], [1, 1], [1, 1.5], [1, 2], [0, 2], [0, 1]], dtype=float)
    tris = triangulate_polygon(np.column_stack([l_col, np.zeros(len(l_col))]))
    check_triangulation(l_col, tris)


def test_repeated_vertex_and_fully_degenerate_polygons_do_not_fail():
    rep = np.array([[0, 0], [2, 0], [2, 0], [2, 1], [1, 1], [1, 2], [0, 2]], dtype=float)
    tris = triangulate_polygon(np.column_stack([rep, np.zeros(len(rep))]))
    check_triangulation(rep, tris)
    line = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0], [1.5, 0, 0]], dtype=float)
    tris = triangulate_polygon(line)
    assert tris.shape == (3, 3)
    assert triangle_areas(line, tris).sum() == 0.0


def test_dart_quad_uses_the_inner_diagonal():
    dart = np.array([[0, 0, 0], [2, 1, 0], [0, 2, 0], [0.5, 1, 0]], dtype=float)  # vertex 3 is reflex
    tris = triangulate_polygon(dart)
    check_triangulation(dart[:, :2], tris)
    assert {3} <= set(tris[0]) and {3} <= set(tris[1])  # the diagonal starts at the reflex corner


def test_small_inputs():
    assert triangulate_polygon(np.zeros((2, 3))).shape == (0, 3)
    np.testing.assert_array_equal(triangulate_polygon(np.eye(3)), [[0, 1, 2]])


@st.composite
def star_polygons(draw):
    """Random simple polygons, star-shaped about the origin: angular gaps below pi, random radii."""
    n = draw(st.integers(min_value=4, max_value=24))
    gaps = np.array(draw(st.lists(st.floats(0.5, 1.0), min_size=n, max_size=n)))  # max gap < 40% of the turn
    angles = np.cumsum(gaps) / gaps.sum() * 2 * math.pi
    radii = np.array(draw(st.lists(st.floats(0.05, 1.0), min_size=n, max_size=n)))
    return np.column_stack([radii * np.cos(angles), radii * np.sin(angles)])


@settings(max_examples=150, deadline=None)
@given(uv=star_polygons(), seed=st.integers(0, 2**31 - 1), reverse=st.booleans())
def test_random_star_polygons_in_random_planes(uv, seed, reverse):
    if reverse:
        uv = uv[::-1].copy()
    frame = random_frame(np.random.default_rng(seed))
    p = embed(uv, frame, offset=(3.0, -1.0, 2.0))
    tris = triangulate_polygon(p)
    check_triangulation(uv, tris)
    assert triangle_areas(p, tris).sum() == pytest.approx(abs(shoelace(uv)), rel=1e-9)


# ---------------------------------------------------------------- whole meshes
def test_triangulate_faces_mixed_mesh():
    pts = np.array(
        [
            [0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0],  # 0-3 square
            [2, 0, 0], [4, 1, 0], [2, 2, 0], [2.5, 1, 0],  # 4-7 dart, 7 reflex
        ]
        + L_HEXAGON.tolist(),  # 8-13
        dtype=float,
    )
    faces = [[0, 1, 2], [0, 1, 2, 3], [4, 5, 6, 7], [0, 1], [8, 9, 10, 11, 12, 13], [0, 1, 2, 3][::-1]]
    counts = np.array([len(f) for f in faces])
    off = np.concatenate([[0], np.cumsum(counts)])
    verts = np.concatenate(faces)
    tris, tri_face = triangulate_faces(pts, off, verts)
    assert tris.dtype == np.int32 and tri_face.dtype == np.int32
    np.testing.assert_array_equal(tri_face, [0, 1, 1, 2, 2, 4, 4, 4, 4, 5, 5])
    areas = np.bincount(tri_face, weights=triangle_areas(pts, tris), minlength=len(faces))
    np.testing.assert_allclose(areas, [0.5, 1.0, 1.5, 0.0, 3.0, 1.0])
    np.testing.assert_allclose(areas, face_areas(pts, off, verts), atol=1e-12)
    # each triangle is wound like its face
    fn = face_normals(pts, off, verts)
    a, b, c = pts[tris[:, 0]], pts[tris[:, 1]], pts[tris[:, 2]]
    assert np.all(np.einsum("ij,ij->i", np.cross(b - a, c - a), fn[tri_face]) > 0)
    # the dart's two triangles lie inside it
    dart_uv = pts[[4, 5, 6, 7], :2]
    for t in tris[tri_face == 2]:
        assert inside_even_odd(dart_uv, pts[t, :2].mean(axis=0))


def test_triangulate_faces_empty():
    tris, tri_face = triangulate_faces(np.zeros((0, 3)), np.zeros(1, dtype=np.int32), np.zeros(0, dtype=np.int32))
    assert tris.shape == (0, 3) and tri_face.shape == (0,)


def test_100k_quads_triangulate():
    """Correctness on a large input (its speed is measured by benchmarks/reader.py)."""
    rng = np.random.default_rng(1)
    n = 317  # 100,489 quads
    x, y = np.meshgrid(np.arange(n + 1, dtype=float), np.arange(n + 1, dtype=float))
    pts = np.column_stack([x.ravel(), y.ravel(), 0.01 * rng.normal(size=x.size)])
    i = (np.arange(n)[:, None] * (n + 1) + np.arange(n)[None, :]).ravel()
    verts = np.stack([i, i + 1, i + n + 2, i + n + 1], axis=1).ravel()
    off = np.arange(0, verts.size + 1, 4)
    tris, tri_face = triangulate_faces(pts, off, verts)
    assert tris.shape == (2 * n * n, 3)
    assert triangle_areas(pts, tris).sum() == pytest.approx(n * n, rel=1e-3)
