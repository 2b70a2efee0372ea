"""BSP ray queries against brute force (thesis §4.2).

Two layers of reference:

* ``brute_closest_hit`` runs the kernels' own Möller–Trumbore test on every
  triangle: with the same arithmetic the BSP traversal must give *exactly* the
  same answers -- rays along edges, through shared edges and inside planes
  included -- except for hits on triangles the ray grazes (|sin| < GRAZING),
  which are ill-conditioned (checks the traversal).
* ``tests/naive.py`` is an independent algorithm (plane hit + sub-area
  barycentrics): the kernels must find every hit it finds with triangles
  shrunk by AMBIGUITY and only hits it finds with them widened, and the same
  nearest t (1e-9 relative) and triangle (or a tie) where that is clear-cut
  (checks the ray test).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from naive import naive_closest_hit, naive_occluded, naive_ray_triangles
from radiosity_usd.accel import BOX_MARGIN_REL, MAX_DEPTH, SPLIT_COSTS, BSPTree, build_bsp
from radiosity_usd.kernels.bsp import (
    STACK_SIZE,
    brute_closest_hit,
    brute_closest_hit_batch,
    bsp_occluded_segments,
    bsp_blocker_packed,
    bsp_occluded_segments_packed,
    ray_triangle,
    ray_triangle_packed,
)

EPS = 1e-9  # segment end margin of occluded()
REL = 1e-9  # agreement of t with the naive reference
AMBIGUITY = 1e-7  # edge-tolerance change that may flip an answer legitimately
GRAZING = 1e-6  # |sine| of ray-to-plane angles below which a hit is ill-conditioned


# ---------------------------------------------------------------- scenes


def random_soup(n_tri, rng, size=None, grid=None):
    """``n_tri`` random triangles in the unit cube, each within a cube of side
    ``size`` (default ``n_tri ** -1/3``); ``grid`` snaps vertices to multiples
    of ``1/grid`` (shared edges, coplanar and axis-aligned triangles)."""
    size = n_tri ** (-1.0 / 3.0) if size is None else size
    centre = rng.random((n_tri, 1, 3))
    V = centre + size * (rng.random((n_tri, 3, 3)) - 0.5)
    if grid:
        V = np.round(V * grid) / grid
    return V.reshape(-1, 3), np.arange(3 * n_tri, dtype=np.int32).reshape(-1, 3)


def _grid_box(lo, hi, cells, flip=False):
    """Triangulated surface of the axis-aligned box [lo, hi], each face a
    ``cells x cells`` grid of quads split along a diagonal (shared edges)."""
    lo = np.asarray(lo, float)
    hi = np.asarray(hi, float)
    s = np.linspace(0.0, 1.0, cells + 1)
    pts, tris = [], []
    base = 0
    for axis in range(3):
        a, b = (axis + 1) % 3, (axis + 2) % 3
        for side in (0, 1):
            P = np.empty((cells + 1, cells + 1, 3))
            P[..., axis] = hi[axis] if side else lo[axis]
            P[..., a] = lo[a] + (hi[a] - lo[a]) * s[:, None]
            P[..., b] = lo[b] + (hi[b] - lo[b]) * s[None, :]
            i, j = np.meshgrid(np.arange(cells), np.arange(cells), indexing="ij")
            q00 = base + i * (cells + 1) + j
            q10, q01, q11 = q00 + cells + 1, q00 + 1, q00 + cells + 2
            outward = side == 1
            if outward != flip:
                t = np.stack([np.stack([q00, q10, q11], -1), np.stack([q00, q11, q01], -1)], -2)
            else:
                t = np.stack([np.stack([q00, q11, q10], -1), np.stack([q00, q01, q11], -1)], -2)
            pts.append(P.reshape(-1, 3))
            tris.append(t.reshape(-1, 3))
            base += (cells + 1) ** 2
    return np.concatenate(pts), np.concatenate(tris)


def box_room(n_target, rng, grid=None):
    """A room with meshed walls and furniture boxes standing on the floor or
    on each other (shared planes, touching faces, coplanar triangles), about
    ``n_target`` triangles.  The room is 10 x 8 x 3 m for up to 150 boxes and
    grows with their number beyond.  ``grid`` snaps box corners to multiples
    of ``1/grid`` metres."""
    m = max(1, int(round(np.sqrt(0.3 * n_target / 12))))
    n_boxes = max(1, (n_target - 12 * m * m) // 48)
    grow = max(1.0, np.sqrt(n_boxes / 150))
    room = np.array([10.0 * grow, 8.0 * grow, 3.0])
    parts = [_grid_box([0, 0, 0], room, m, flip=True)]
    tops = []
    for _ in range(n_boxes):
        ext = rng.uniform(0.2, 1.5, 3) * np.array([1, 1, 0.6])
        lo = rng.uniform(0, 1, 3) * (room - ext)
        lo[2] = 0.0
        if tops and rng.random() < 0.3:  # stack on an earlier box
            tlo, thi = tops[rng.integers(len(tops))]
            lo[:2] = tlo[:2]
            lo[2] = thi[2]
            ext[:2] = np.minimum(ext[:2], thi[:2] - tlo[:2])
        hi = lo + ext
        if grid:
            lo, hi = np.round(lo * grid) / grid, np.round(hi * grid) / grid
            hi = np.maximum(hi, lo + 1.0 / grid)
        tops.append((lo, hi))
        parts.append(_grid_box(lo, hi, 2))
    pts, tris, base = [], [], 0
    for p, t in parts:
        pts.append(p)
        tris.append(t + base)
        base += p.shape[0]
    return np.concatenate(pts), np.concatenate(tris).astype(np.int32)


def segments(vertices, triangles, n, rng, snap=None):
    """Random segments whose endpoints are mixed from: uniform points in the
    bounding box, vertices, edge midpoints and centroids of the triangles
    (so rays run along edges, through shared edges and in planes)."""
    lo = vertices.min(axis=0) - 0.1
    hi = vertices.max(axis=0) + 0.1
    V = vertices[triangles]
    pool = [rng.uniform(lo, hi, (n, 3))]
    if len(triangles):
        k = rng.integers(len(triangles), size=(3, n))
        pool.append(V[k[0], rng.integers(3, size=n)])
        pool.append(0.5 * (V[k[1], 0] + V[k[1], rng.integers(1, 3, size=n)]))
        pool.append(V[k[2]].mean(axis=1))
    pool = np.stack(pool)
    ends = pool[rng.integers(len(pool), size=(2, n)), np.arange(n)]
    if snap:
        ends = np.round(ends * snap) / snap
    return ends[0], ends[1]


# ---------------------------------------------------------------- checks


def check_against_brute(tree, vertices, triangles, o, q):
    """BSP == brute force with the same ray test, exactly, except where the
    brute force's answer comes from a grazing (ill-conditioned) triangle."""
    d = q - o
    arrays = (tree.node_tris, tree.v0, tree.e1, tree.e2)
    occ = tree.occluded(o, q, EPS)
    t_b, k_b = brute_closest_hit_batch(o, d, EPS, 1.0 - EPS, *arrays)
    t, k = tree.closest_hit(o, d)
    t_c, k_c = brute_closest_hit_batch(o, d, 0.0, np.inf, *arrays)
    for r in np.flatnonzero((occ != (k_b >= 0)) | (t != t_c)):
        # the same queries over the triangles the ray does not graze
        keep = np.intersect1d(tree.node_tris, np.flatnonzero(~_grazing(vertices, triangles, d[r])))
        keep = keep.astype(np.int32)
        _, kb = brute_closest_hit(*o[r], *d[r], EPS, 1.0 - EPS, keep, tree.v0, tree.e1, tree.e2)
        assert occ[r] or kb < 0, f"ray {r}: missed a hit on triangle {kb}"
        tc, _ = brute_closest_hit(*o[r], *d[r], 0.0, np.inf, keep, tree.v0, tree.e1, tree.e2)
        assert t[r] <= tc, f"ray {r}: missed the hit at t = {tc}"
    tie = (k != k_c) & (t == t_c)
    for r in np.flatnonzero(tie):  # exact ties: the BSP's triangle has the same t
        assert ray_triangle(*o[r], *d[r], tree.v0, tree.e1, tree.e2, k[r]) == t[r]
    return occ, t, k


def _grazing(vertices, triangles, d):
    """Triangles the ray meets at a grazing angle (|sin| < GRAZING): there the
    hit is ill-conditioned and either answer is right up to rounding."""
    V = vertices[triangles]
    n = np.cross(V[:, 1] - V[:, 0], V[:, 2] - V[:, 0])
    with np.errstate(invalid="ignore", divide="ignore"):
        sin = np.abs(n @ d) / (np.sqrt(np.einsum("tc,tc->t", n, n)) * np.sqrt(d @ d))
    return ~(sin >= GRAZING)


def check_against_naive(vertices, triangles, o, q, occ, t, k, v0, e1, e2):
    """The kernels' answers bracketed by the independent naive reference.

    Per ray, a *certain* hit is one the naive test finds even with triangles
    shrunk by AMBIGUITY (and not grazing, not at the segment's ends); a
    *possible* hit one it finds with triangles widened by AMBIGUITY, or any
    hit the kernel reports on a grazing triangle.  The kernel must report
    every certain hit and only possible ones.
    """
    for r in range(o.shape[0]):
        d = q[r] - o[r]
        wide = naive_ray_triangles(vertices, triangles, o[r], d, AMBIGUITY)
        thin = naive_ray_triangles(vertices, triangles, o[r], d, -AMBIGUITY)
        graze = _grazing(vertices, triangles, d)
        grazed = np.flatnonzero(graze).astype(np.int32)  # whatever the kernel makes of them
        possible = np.where(graze, np.inf, wide)
        certain = np.where(graze, np.inf, thin)
        # occluded: t in (EPS, 1 - EPS)
        if np.any((certain > EPS + AMBIGUITY) & (certain < 1 - EPS - AMBIGUITY)):
            assert occ[r], f"ray {r}: a certain hit was missed"
        if not np.any((possible > EPS - AMBIGUITY) & (possible < 1 - EPS + AMBIGUITY)):
            _, kg = brute_closest_hit(*o[r], *d, EPS - AMBIGUITY, 1 - EPS + AMBIGUITY, grazed, v0, e1, e2)
            assert not occ[r] or kg >= 0, f"ray {r}: occluded without any possible hit"
        # closest hit: t in (0, inf), bracketed by the nearest possible and certain hits
        tg, _ = brute_closest_hit(*o[r], *d, -AMBIGUITY, np.inf, grazed, v0, e1, e2)
        lo = min(tg, np.min(possible[possible > -AMBIGUITY], initial=np.inf))
        hi = np.min(certain[certain > AMBIGUITY], initial=np.inf)
        if np.isfinite(hi):
            assert t[r] <= hi * (1 + REL), f"ray {r}: t {t[r]} beyond the certain hit at {hi}"
        if np.isfinite(t[r]):
            assert t[r] >= lo * (1 - REL) - AMBIGUITY, f"ray {r}: t {t[r]} before any possible hit"
            # the reported triangle itself is hit there (ties may pick either)
            assert graze[k[r]] or abs(wide[k[r]] - t[r]) <= REL * t[r] + AMBIGUITY, f"ray {r}"
        else:
            assert not np.isfinite(hi), f"ray {r}: missed a certain hit at {hi}"
        # and where the naive answer is clear-cut, the same nearest t and triangle
        tn, kn = naive_closest_hit(vertices, triangles, o[r], d)
        if kn >= 0 and not graze[kn] and hi == lo:
            assert abs(t[r] - tn) <= REL * tn


def run_scene(vertices, triangles, seed, n_rays=64, snap=None, candidates=8, leaf_size=1):
    rng = np.random.default_rng(seed)
    tree = build_bsp(vertices, triangles, seed=seed, candidates=candidates, leaf_size=leaf_size)
    o, q = segments(vertices, triangles, n_rays, rng, snap)
    occ, t, k = check_against_brute(tree, vertices, triangles, o, q)
    check_against_naive(vertices, triangles, o, q, occ, t, k, tree.v0, tree.e1, tree.e2)
    return tree


SETTINGS = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])


# ---------------------------------------------------------------- properties


@SETTINGS
@given(n_tri=st.integers(1, 60), seed=st.integers(0, 2**32 - 1),
       grid=st.sampled_from([None, 2, 4, 8]), size=st.sampled_from([None, 0.3, 1.0]),
       leaf_size=st.sampled_from([1, 4]))
def test_random_soup_matches_references(n_tri, seed, grid, size, leaf_size):
    V, T = random_soup(n_tri, np.random.default_rng(seed), size, grid)
    run_scene(V, T, seed, snap=grid, leaf_size=leaf_size)


@SETTINGS
@given(n_target=st.integers(100, 700), seed=st.integers(0, 2**32 - 1),
       grid=st.sampled_from([None, 4]), candidates=st.sampled_from([1, 8]))
def test_box_room_matches_references(n_target, seed, grid, candidates):
    V, T = box_room(n_target, np.random.default_rng(seed), grid)
    run_scene(V, T, seed, snap=grid, candidates=candidates)


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), axis=st.integers(0, 2))
def test_rays_in_axis_planes_of_a_box_room(seed, axis):
    """Segments lying in the planes of the room's faces: they graze edges and
    run inside planes that carry triangles and node splits."""
    rng = np.random.default_rng(seed)
    V, T = box_room(300, rng, grid=4)
    tree = build_bsp(V, T, seed=seed)
    o, q = segments(V, T, 64, rng, snap=4)
    q[:, axis] = o[:, axis]  # both ends in one axis-aligned plane
    occ, t, k = check_against_brute(tree, V, T, o, q)
    check_against_naive(V, T, o, q, occ, t, k, tree.v0, tree.e1, tree.e2)


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1))
def test_rotated_box_room_matches_references(seed):
    """Same room, rotated: planes are no longer exact in floating point."""
    rng = np.random.default_rng(seed)
    V, T = box_room(300, rng)
    q_, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    V = V @ q_.T + rng.normal(size=3)
    run_scene(V, T, seed)


# ---------------------------------------------------------------- cases


def test_ray_triangle_basic():
    v0 = np.array([[0.0, 0.0, 0.0]])
    e1 = np.array([[1.0, 0.0, 0.0]])
    e2 = np.array([[0.0, 1.0, 0.0]])
    assert ray_triangle(0.2, 0.2, 1.0, 0.0, 0.0, -2.0, v0, e1, e2, 0) == 0.5
    assert ray_triangle(0.2, 0.2, -1.0, 0.0, 0.0, 2.0, v0, e1, e2, 0) == 0.5  # two-sided
    assert ray_triangle(0.6, 0.6, 1.0, 0.0, 0.0, -1.0, v0, e1, e2, 0) == np.inf
    assert ray_triangle(0.5, 0.5, 1.0, 0.0, 0.0, -1.0, v0, e1, e2, 0) == 1.0  # on the edge
    assert ray_triangle(0.0, 0.0, 1.0, 0.0, 0.0, -1.0, v0, e1, e2, 0) == 1.0  # on a corner
    assert ray_triangle(0.2, 0.2, 1.0, 0.0, 0.0, 1.0, v0, e1, e2, 0) == np.inf  # behind
    assert ray_triangle(-1.0, 0.2, 0.0, 1.0, 0.0, 0.0, v0, e1, e2, 0) == np.inf  # in plane
    assert ray_triangle(np.nan, 0.2, 1.0, 0.0, 0.0, -1.0, v0, e1, e2, 0) == np.inf


def test_naive_reference_basic():
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 2], [1, 0, 2], [0, 1, 2.0]])
    T = np.array([[0, 1, 2], [3, 4, 5]])
    o, d = np.array([0.2, 0.2, -1.0]), np.array([0.0, 0.0, 1.0])
    assert naive_closest_hit(V, T, o, d) == (1.0, 0)
    assert naive_closest_hit(V, T, o, d, 1.5) == (3.0, 1)
    assert naive_closest_hit(V, T, o, -d) == (np.inf, -1)
    assert naive_occluded(V, T, o, 3 * d, 1e-9, 1 - 1e-9)
    assert not naive_occluded(V, T, o, d, 1e-9, 1 - 1e-9)  # ends on the triangle
    assert naive_closest_hit(V, T, np.array([0.5, 0.5, -1.0]), d)[1] == 0  # on an edge


def test_empty_tree_reports_no_hit():
    o = np.zeros((3, 3))
    q = np.ones((3, 3))
    for V, T in [(np.zeros((0, 3)), np.zeros((0, 3), np.int32)),
                 (np.array([[0, 0, 0], [1, 1, 1], [2, 2, 2.0]]), np.array([[0, 1, 2], [0, 0, 1]], np.int32))]:
        tree = build_bsp(V, T)
        assert tree.n_nodes == 0 and tree.n_references == 0
        assert not tree.occluded(o, q).any()
        t, k = tree.closest_hit(o, q - o)
        assert np.all(t == np.inf) and np.all(k == -1)
        assert tree.stats()["n_nodes"] == 0


def test_segment_ending_on_a_shared_edge_is_not_occluded():
    """Two triangles share the edge x = y in z = 0; a segment ending exactly on
    it is hit at t = 1, outside (eps, 1 - eps)."""
    V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0.0]])
    T = np.array([[0, 1, 2], [0, 2, 3]], np.int32)
    tree = build_bsp(V, T)
    o = np.array([[0.3, 0.3, 1.0], [0.7, 0.7, -2.0], [-0.5, -0.5, 0.5]])
    q = np.array([[0.3, 0.3, 0.0], [0.7, 0.7, 0.0], [0.25, 0.25, 0.0]])
    assert not tree.occluded(o, q).any()
    beyond = o + 2.0 * (q - o)  # the same rays continued through the edge
    assert tree.occluded(o, beyond).all()
    t, k = tree.closest_hit(o, q - o)
    assert np.allclose(t, 1.0, rtol=1e-12) and np.all(k >= 0)


def test_segment_in_the_plane_of_touching_faces():
    """A unit cube on the floor z = 0: a segment along the floor through the
    cube's bottom edges is blocked by the side faces (inclusive edges)."""
    V, T = _grid_box([0, 0, 0], [1, 1, 1], 1)
    floor_V = np.array([[-2, -2, 0], [3, -2, 0], [3, 3, 0], [-2, 3, 0.0]])
    V = np.concatenate([V, floor_V])
    T = np.concatenate([T, np.array([[0, 1, 2], [0, 2, 3]]) + len(V) - 4]).astype(np.int32)
    for seed in range(5):
        tree = build_bsp(V, T, seed=seed)
        o = np.array([[-1.0, 0.5, 0.0], [0.5, -1.0, 0.0], [-1.0, 0.5, 1.0]])
        q = np.array([[2.0, 0.5, 0.0], [0.5, 2.0, 0.0], [2.0, 0.5, 1.0]])
        assert tree.occluded(o, q).all()
        t, _ = tree.closest_hit(o, q - o)
        assert np.allclose(t, 1.0 / 3.0)


def test_deeper_tree_than_the_stack_falls_back_to_brute_force():
    """A hand-made chain of parallel planes deeper than the stack: the kernels
    detect the overflow and still answer correctly."""
    n = STACK_SIZE + 10
    z = np.arange(n, dtype=float)
    # nodes 0..n-1: planes z = i chained through their front children, each
    # holding the unit triangle at z = i; nodes n..2n-1: empty back leaves
    plane = np.zeros((2 * n, 4))
    plane[:n, 2] = 1.0
    plane[:n, 3] = z
    tree = BSPTree(
        node_plane=plane,
        node_front=np.concatenate([np.arange(1, n), [-1], np.full(n, -1)]).astype(np.int32),
        node_back=np.concatenate([np.arange(n, 2 * n), np.full(n, -1)]).astype(np.int32),
        node_first=np.concatenate([np.arange(n), np.full(n, n)]).astype(np.int32),
        node_count=np.concatenate([np.ones(n), np.zeros(n)]).astype(np.int32),
        node_tris=np.arange(n, dtype=np.int32),
        v0=np.column_stack([np.zeros(n), np.zeros(n), z]),
        e1=np.tile([1.0, 0.0, 0.0], (n, 1)),
        e2=np.tile([0.0, 1.0, 0.0], (n, 1)),
        depth=n + 1,
    )
    # a ray going down from above the top plane visits the chain far-side first
    o = np.array([[0.2, 0.2, n + 0.5], [0.2, 0.2, -0.5], [0.2, 0.2, n - 0.5]])
    q = np.array([[0.2, 0.2, -1.0], [0.2, 0.2, 0.5], [0.2, 0.2, n - 0.7]])
    assert list(tree.occluded(o, q)) == [True, True, False]
    t, k = tree.closest_hit(o, q - o)
    assert list(k) == [n - 1, 0, n - 1]
    assert np.allclose(t, [(n + 0.5 - (n - 1)) / (n + 1.5), 0.5, 2.5])


def test_build_is_deterministic_and_seeded():
    V, T = box_room(500, np.random.default_rng(3))
    a, b, c = build_bsp(V, T, seed=7), build_bsp(V, T, seed=7), build_bsp(V, T, seed=8)
    for x, y in zip(a.arrays(), b.arrays()):
        assert np.array_equal(x, y)
    assert not all(np.array_equal(x, y) for x, y in zip(a.arrays(), c.arrays()))


@pytest.mark.parametrize("split_cost", SPLIT_COSTS)
def test_tree_invariants(split_cost):
    V, T = box_room(2000, np.random.default_rng(5))
    V = np.concatenate([V, V[:3]])
    T = np.concatenate([T, [[len(V) - 3, len(V) - 3, len(V) - 2]]]).astype(np.int32)  # zero area
    tree = build_bsp(V, T, split_cost=split_cost)
    s = tree.stats()
    assert s["split_cost"] == split_cost
    assert s["n_dropped"] == 1 and len(T) - 1 not in tree.node_tris
    assert set(np.unique(tree.node_tris)) == set(range(len(T) - 1))
    assert 1 <= tree.depth <= MAX_DEPTH
    assert tree.node_plane.shape == (tree.n_nodes, 4)
    normals = tree.node_plane[:, :3]
    norms = np.linalg.norm(normals, axis=1)
    assert np.allclose(norms[norms > 0], 1.0)
    kids = np.concatenate([tree.node_front, tree.node_back])
    kids = kids[kids >= 0]
    assert len(np.unique(kids)) == len(kids) == tree.n_nodes - 1 and 0 not in kids
    assert tree.node_count.sum() == tree.n_references
    assert tree.node_tris.dtype == np.int32 and tree.node_front.dtype == np.int32
    # stored triangles lie in their node's plane (unless the node is a bucket)
    W = V[T[tree.node_tris]]
    owner = np.repeat(np.arange(tree.n_nodes), tree.node_count)
    P = tree.node_plane[owner]
    dist = np.einsum("rvc,rc->rv", W, P[:, :3]) - P[:, 3:]
    assert np.all(np.abs(dist[P[:, :3].any(axis=1)]) <= tree.tolerance)


def test_wrapper_shapes_and_nan_rays():
    V, T = random_soup(50, np.random.default_rng(0))
    tree = build_bsp(V, T)
    o = np.random.default_rng(1).random((4, 5, 3))
    q = np.random.default_rng(2).random((4, 5, 3))
    assert tree.occluded(o, q).shape == (4, 5)
    t, k = tree.closest_hit(o, q - o, t_max=1.0)
    assert t.shape == k.shape == (4, 5) and k.dtype == np.int32
    o[0, 0] = np.nan
    assert not tree.occluded(o, q)[0, 0]
    assert tree.closest_hit(o, q - o)[1][0, 0] == -1
    with pytest.raises(ValueError):
        tree.occluded(o[..., :2], q[..., :2])


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), n_target=st.integers(100, 600), grid=st.sampled_from([None, 4]),
       split_cost=st.sampled_from(SPLIT_COSTS), axis=st.sampled_from([None, 0, 1, 2]))
def test_packed_layout_answers_exactly_like_the_unpacked_walk_and_brute_force(seed, n_target, grid,
                                                                              split_cost, axis):
    """The solver's packed kernel (issue 3) runs the same walk with the same
    triangle arithmetic, clipped to the subtree boxes: the same answers as the
    unpacked kernel bit for bit, ray_triangle_packed the same t, and brute
    force's answer wherever that is not decided by a grazing triangle.  With
    ``axis``, every segment lies in an axis-aligned plane (a zero direction
    component; on a snapped grid, in the planes of box faces)."""
    rng = np.random.default_rng(seed)
    V, T = box_room(n_target, rng, grid)
    tree = build_bsp(V, T, seed=seed, split_cost=split_cost)
    o, q = segments(V, T, 256, rng, snap=grid)
    if axis is not None:
        q[:, axis] = o[:, axis]
    eps_len = 1e-9 * float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
    packed = tree.packed()
    a = bsp_occluded_segments_packed(o, q, eps_len, *packed)
    assert np.array_equal(a, bsp_occluded_segments(o, q, eps_len, *tree.arrays()))
    d = q - o
    tri_data = packed[3]
    for r in range(0, o.shape[0], 7):
        for k in range(0, tree.v0.shape[0], 5):
            t1 = ray_triangle(*o[r], *d[r], tree.v0, tree.e1, tree.e2, k)
            t2 = ray_triangle_packed(*o[r], *d[r], tri_data, k)
            assert t1 == t2 or (np.isnan(t1) and np.isnan(t2))
    with np.errstate(divide="ignore"):  # zero-length segments: an empty interval
        m = eps_len / np.linalg.norm(d, axis=1)
    for r in range(o.shape[0]):
        keep = np.flatnonzero(~_grazing(V, T, d[r])).astype(np.int32)
        _, kb = brute_closest_hit(*o[r], *d[r], m[r], 1.0 - m[r], keep, tree.v0, tree.e1, tree.e2)
        if kb >= 0:
            assert a[r], f"ray {r}: missed the hit on triangle {kb}"
        _, ka = brute_closest_hit(*o[r], *d[r], m[r], 1.0 - m[r], tree.node_tris, tree.v0, tree.e1, tree.e2)
        if a[r]:
            assert ka >= 0, f"ray {r}: reported a hit brute force does not find"


@pytest.mark.parametrize("split_cost", SPLIT_COSTS)
def test_subtree_boxes_are_the_bounds_of_the_subtree_triangles(split_cost):
    """Every node's box is the bounding box of the triangles listed in its
    subtree (found here by a plain recursive walk), widened by the margin."""
    V, T = box_room(800, np.random.default_rng(11))
    V = V + np.array([3.0, -2.0, 7.0])
    tree = build_bsp(V, T, split_cost=split_cost)
    W = V[T]
    diag = float(np.linalg.norm(W.reshape(-1, 3).max(0) - W.reshape(-1, 3).min(0)))
    margin = BOX_MARGIN_REL * (diag + float(np.abs(W).max()))

    def subtree(n):
        if n < 0:
            return []
        first, count = tree.node_first[n], tree.node_count[n]
        return list(tree.node_tris[first:first + count]) + subtree(tree.node_front[n]) + subtree(tree.node_back[n])

    assert tree.node_box.shape == (tree.n_nodes, 6)
    for n in range(tree.n_nodes):
        pts = W[np.array(subtree(n))].reshape(-1, 3)
        assert np.allclose(tree.node_box[n, :3], pts.min(0) - margin, rtol=0, atol=1e-12)
        assert np.allclose(tree.node_box[n, 3:], pts.max(0) + margin, rtol=0, atol=1e-12)
    plane = tree.packed()[0]
    assert plane.shape == (tree.n_nodes, 10)
    assert np.array_equal(plane[:, :4], tree.node_plane) and np.array_equal(plane[:, 4:], tree.node_box)


def test_unknown_split_cost_is_refused():
    V, T = box_room(100, np.random.default_rng(0))
    with pytest.raises(ValueError, match="split_cost"):
        build_bsp(V, T, split_cost="median")


@pytest.mark.parametrize("seed", [3, 17])
def test_blocker_walk_and_the_shadow_cache(seed):
    """bsp_blocker_packed answers like the occlusion walk and names a triangle the
    independent naive test finds on the segment; the shadow cache (kernels/shoot.
    _cached_blocker) returns its cached triangle exactly when that triangle blocks
    (naive test), else the walk's answer."""
    from radiosity_usd.kernels.shoot import _cached_blocker

    rng = np.random.default_rng(seed)
    V, T = box_room(400, rng, None)
    tree = build_bsp(V, T, seed=seed)
    o, q = segments(V, T, 300, rng)
    eps_len = 1e-9 * float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
    packed = tree.packed()
    occ = bsp_occluded_segments_packed(o, q, eps_len, *packed)
    d = q - o
    with np.errstate(divide="ignore"):  # zero-length segments: an empty interval
        m = eps_len / np.linalg.norm(d, axis=1)
    corners = np.stack([tree.v0, tree.v0 + tree.e1, tree.v0 + tree.e2], axis=1).reshape(-1, 3)
    tris = np.arange(corners.shape[0]).reshape(-1, 3)

    def blocks(r, k):
        t = naive_ray_triangles(corners, tris[k:k + 1], o[r], d[r])[0]
        return m[r] < t < 1.0 - m[r]

    n_cached = 0
    for r in range(o.shape[0]):
        k = bsp_blocker_packed(*o[r], *d[r], m[r], 1.0 - m[r], *packed)
        assert (k >= 0) == occ[r]
        if k >= 0 and not _grazing(corners, tris[k:k + 1], d[r]).any():
            assert blocks(r, k), f"ray {r}: triangle {k} does not block it"
        for last in (-1, int(rng.integers(tree.v0.shape[0])), k):
            c = _cached_blocker(*o[r], *d[r], m[r], 1.0 - m[r], last, *packed)
            if last >= 0 and ray_triangle_packed(*o[r], *d[r], packed[3], last) > m[r] and \
                    ray_triangle_packed(*o[r], *d[r], packed[3], last) < 1.0 - m[r]:
                assert c == last
                n_cached += 1
            else:
                assert c == k
    assert n_cached > 0 and occ.any() and not occ.all()
