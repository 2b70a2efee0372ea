"""The exact visible part of a subsource (radiosity_usd/kernels/shadow_clip.py) against brute force.

The reference integrates the point-to-area kernel cos cos' / (pi r^2) over the
source triangle with a midpoint rule (a folded N x N grid) and decides every
sample's visibility with its own segment test against every occluder triangle
(plane crossing, then edge signs: numpy, no BSP).  Its error is the rule's,
about the shadow edges' length / N; the clip has none.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from exact_reference import visible_form_factors
from radiosity_usd.accel import ConvexParts, build_bsp
from radiosity_usd.kernels.formfactor import point_polygon_form_factor
from radiosity_usd.kernels.shadow_clip import MAX_CANDIDATES, make_work, source_hidden, visible_form_factor

#: the parts arguments of visible_form_factor_among for a scene with none
NO_PARTS = ConvexParts.empty().arrays()


def brute_visible(S, p, n, tris, N=400):
    """(visible, unoccluded) form factor from point p (normal n) to triangle S."""
    g = (np.arange(N) + 0.5) / N
    u, v = [a.ravel() for a in np.meshgrid(g, g)]
    fold = u + v > 1
    u = np.where(fold, 1 - u, u)
    v = np.where(fold, 1 - v, v)
    q = S[0] + u[:, None] * (S[1] - S[0]) + v[:, None] * (S[2] - S[0])
    ns = np.cross(S[1] - S[0], S[2] - S[0])
    area = 0.5 * np.linalg.norm(ns)
    ns = ns / np.linalg.norm(ns)
    d = p - q
    r2 = (d * d).sum(1)
    r = np.sqrt(r2)
    k = np.clip(np.abs(d @ ns) / r, 0, None) * np.clip(-(d @ n) / r, 0, None) / (math.pi * r2) * area / q.shape[0]
    blocked = np.zeros(q.shape[0], bool)
    for a, b, c in tris:
        m = np.cross(b - a, c - a)
        den = d @ m
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((a - q) @ m) / den
            x = q + t[:, None] * d
            s1 = np.cross(b - a, x - a) @ m
            s2 = np.cross(c - b, x - b) @ m
            s3 = np.cross(a - c, x - c) @ m
        inside = (s1 >= 0) & (s2 >= 0) & (s3 >= 0)
        blocked |= inside & (t > 1e-9) & (t < 1 - 1e-9) & (den != 0)
    return float(k[~blocked].sum()), float(k.sum())


def clip(S, p, n, tris):
    V = np.concatenate([np.asarray(t, float) for t in tris]) if tris else np.zeros((0, 3))
    idx = np.arange(V.shape[0], dtype=np.int32).reshape(-1, 3)
    packed = build_bsp(V, idx).packed() if len(tris) else build_bsp(np.zeros((3, 3)), np.zeros((0, 3), np.int32)).packed()
    S = np.ascontiguousarray(S, dtype=float)
    return visible_form_factor(S, unoccluded(S, p, n), *p, *n, 1e-9, *packed, make_work())


def unoccluded(S, p, n):
    return point_polygon_form_factor(np.ascontiguousarray(S, dtype=float), 3, *p, *n, np.empty((8, 3)))


def test_random_occluders_match_brute_force():
    rng = np.random.default_rng(7)
    shadowed = 0
    for trial in range(24):
        S = np.array([[0, 0, 0], [1, 0, 0], [0.2, 0.9, 0]], float) + rng.normal(0, 0.05, (3, 3))
        if np.cross(S[1] - S[0], S[2] - S[0])[2] < 0:
            S = S[[0, 2, 1]]
        p = np.array([rng.uniform(-0.5, 1.5), rng.uniform(-0.5, 1.5), rng.uniform(0.5, 1.5)])
        n = rng.normal(0, 0.3, 3)
        n[2] = -1
        n /= np.linalg.norm(n)
        tris = []
        for _ in range(int(rng.integers(1, 10))):
            lam = rng.uniform(0.1, 0.9)
            c = (1 - lam) * S.mean(0) + lam * p + rng.normal(0, 0.2, 3)
            tris.append(c + rng.normal(0, rng.uniform(0.05, 0.3), (3, 3)))
        f, _ = clip(S, p, n, tris)
        fb, fu = brute_visible(S, p, n, tris)
        # the rule errs by up to 7e-4 of fu here at N = 400 (3e-6 at N = 1600)
        assert abs(f - fb) <= 2e-3 * fu, (trial, f, fb, fu)
        assert abs(unoccluded(S, p, n) - fu) <= 5e-4 * fu  # the rule itself is that good
        shadowed += fb < 0.9 * fu
    assert shadowed >= 8  # the cases really are shadowed


def test_a_square_blocker_of_two_triangles_matches_the_closed_form():
    # the §3.3 scene: the blocker's diagonal is a shared edge, its two halves' shadows meet on it
    src = np.array([[-0.5, -0.5, 0], [0.5, -0.5, 0], [0.5, 0.5, 0], [-0.5, 0.5, 0.0]])
    blk = np.array([[-0.25, 0.25, 0.25], [0.25, 0.25, 0.25], [0.25, -0.25, 0.25], [-0.25, -0.25, 0.25]])
    n = np.array([0.0, 0.0, -1.0])
    halves = [blk[[0, 1, 2]], blk[[0, 2, 3]]]
    rng = np.random.default_rng(3)
    for p in np.concatenate([rng.uniform([-0.8, -0.8, 0.6], [0.8, 0.8, 1.4], (20, 3)),
                             [[-0.1875, -0.5625, 1.0], [0.0, 0.0, 1.0]]]):
        # the source cut into small triangles, as subsources are
        total = 0.0
        for i in range(4):
            for j in range(4):
                x0, y0 = -0.5 + 0.25 * i, -0.5 + 0.25 * j
                a, b, c, d = ([x0, y0, 0], [x0 + 0.25, y0, 0], [x0 + 0.25, y0 + 0.25, 0], [x0, y0 + 0.25, 0])
                total += clip(np.array([a, b, c]), p, n, halves)[0] + clip(np.array([a, c, d]), p, n, halves)[0]
        exact = visible_form_factors(p[None], n[None], src, blk)[0]
        assert total == pytest.approx(exact, rel=1e-9, abs=1e-12), p


def test_unblocked_fully_blocked_and_out_of_the_way():
    S = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.0]])
    p = np.array([0.3, 0.3, 1.0])
    n = np.array([0.0, 0.0, -1.0])
    f0 = unoccluded(S, p, n)
    assert clip(S, p, n, [])[0] == f0
    # a triangle far larger than the shadow pyramid, between: nothing visible
    big = np.array([[-5, -5, 0.5], [5, -5, 0.5], [0, 5, 0.5]])
    assert clip(S, p, n, [big])[0] == pytest.approx(0.0, abs=1e-15)
    # behind the vertex, beyond the source, beside the pyramid, or in the source's plane: no shadow
    for t in ([[-5, -5, 1.5], [5, -5, 1.5], [0, 5, 1.5]], [[-5, -5, -0.5], [5, -5, -0.5], [0, 5, -0.5]],
              [[3, 3, 0.5], [4, 3, 0.5], [3, 4, 0.5]], [[-5, -5, 0], [5, -5, 0], [0, 5, 0]]):
        assert clip(S, p, n, [np.array(t, float)])[0] == pytest.approx(f0, rel=1e-12)
    # a wall through p is seen edge-on and hides nothing; one just beside p hides half the source
    wall = np.array([[0.3, -5, 1.2], [0.3, 5, 1.2], [0.3, 0, -1.0]])
    assert clip(S, p, n, [wall])[0] == pytest.approx(f0, rel=1e-12)
    wall[:, 0] = 0.32
    f, _ = clip(S, p, n, [wall])
    fb, _ = brute_visible(S, p, n, [wall])
    assert 0 < f < f0 and f == pytest.approx(fb, abs=2e-3 * f0)



def hidden(S, p, tris):
    """radiosity_usd.kernels.shadow_clip.source_hidden on a BSP tree of ``tris``."""
    V = np.concatenate([np.asarray(t, float) for t in tris]) if tris else np.zeros((0, 3))
    idx = np.arange(V.shape[0], dtype=np.int32).reshape(-1, 3)
    packed = build_bsp(V, idx).packed() if len(tris) else build_bsp(np.zeros((3, 3)), np.zeros((0, 3), np.int32)).packed()
    return source_hidden(np.ascontiguousarray(S, dtype=float), *p, 1e-9, *packed, np.empty(128, np.int64),
                         np.empty(MAX_CANDIDATES, np.int32), np.empty((6, 3)), np.empty((5, 4)), np.empty((16, 3)),
                         np.empty((16, 3)), np.empty((16, 2)))


def test_a_source_is_hidden_exactly_where_a_blocker_takes_some_of_its_form_factor():
    """source_hidden against the independent exact visible form factor (tests/exact_reference.py,
    one convex blocker): small triangles near the edges of the shaft point-source, inside,
    outside and straddling, where rays to the source's centre and corners all pass."""
    rng = np.random.default_rng(11)
    S = np.array([[0, 0, 0], [1, 0, 0], [0.2, 0.9, 0]], float)
    n = np.array([0.0, 0.0, -1.0])
    seen = {0: 0, 1: 0}
    for trial in range(400):
        p = np.array([rng.uniform(-0.3, 1.3), rng.uniform(-0.3, 1.2), rng.uniform(0.6, 1.4)])
        # a point near the source's edge, inside or out, and a blocker around the segment to it
        i = int(rng.integers(3))
        a, b = S[i], S[(i + 1) % 3]
        out = np.cross(b - a, [0.0, 0.0, 1.0])
        q = a + rng.uniform(-0.05, 1.05) * (b - a) + rng.uniform(-0.06, 0.04) * out / np.linalg.norm(out)
        lam = rng.uniform(0.15, 0.85)
        c = (1 - lam) * q + lam * p
        size = rng.uniform(0.002, 0.02)
        blk = c + size * rng.normal(0, 1, (3, 3)) * [1, 1, 0.2]
        if not np.all((blk[:, 2] > 1e-3) & (blk[:, 2] < p[2] - 1e-3)):
            continue
        exact = visible_form_factors(p[None], n[None], S, blk)[0]
        full = unoccluded(S, p, n)
        truth = int(exact < full * (1 - 1e-9))
        if abs(exact - full) < 1e-7 * full and truth:
            continue  # a sliver of the clip's own tolerance: either answer is right
        assert hidden(S, p, [blk]) == truth, (trial, exact, full)
        seen[truth] += 1
    assert min(seen.values()) >= 100, seen  # both answers are tested


def test_a_source_is_not_hidden_by_its_own_plane_the_receiver_or_what_lies_beyond():
    S = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.0]])
    p = np.array([0.3, 0.3, 1.0])
    assert hidden(S, p, []) == 0
    for t in ([[-5, -5, 1.0], [5, -5, 1.0], [0, 5, 1.0]],  # the receiver's own plane, through p
              [[-5, -5, 0], [5, -5, 0], [0, 5, 0]],  # the source's plane
              [[-5, -5, 1.5], [5, -5, 1.5], [0, 5, 1.5]],  # behind p
              [[3, 3, 0.5], [4, 3, 0.5], [3, 4, 0.5]]):  # beside the shaft
        assert hidden(S, p, [np.array(t, float)]) == 0, t
    assert hidden(S, p, [np.array([[-5, -5, 0.5], [5, -5, 0.5], [0, 5, 0.5]])]) == 1  # umbra
    assert hidden(S, p, [np.array([[0.9, 0.05, 0.02], [0.95, 0.05, 0.02], [0.9, 0.07, 0.02]])]) == 1

def test_many_overlapping_occluders_stay_exact():
    # a stack of slats whose shadows overlap: many fragments
    S = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.0]])
    p = np.array([0.35, 0.3, 1.2])
    n = np.array([0.0, 0.0, -1.0])
    tris = []
    for i in range(12):
        z = 0.2 + 0.06 * i
        x = -0.2 + 0.11 * i
        tris.append(np.array([[x, -1, z], [x + 0.04, -1, z], [x + 0.02, 2, z + 0.01]]))
        tris.append(np.array([[-1, x, z + 0.02], [2, x + 0.05, z + 0.02], [-1, x + 0.03, z + 0.03]]))
    f, hits = clip(S, p, n, tris)
    fb, fu = brute_visible(S, p, n, tris, N=600)
    assert hits >= 10 and 0.1 * fu < fb < 0.9 * fu
    assert f == pytest.approx(fb, abs=2e-3 * fu)


def test_one_walk_for_all_leaves_lists_every_leafs_occluders():
    """clip_penumbrae walks the BSP once per vertex, over the hull of the
    vertex and the box of all its leaf subsources (shoot._leaves_occluders);
    filtered by each leaf's planes that list must hold every occluder the
    leaf's own walk finds, and give the same visible form factor."""
    from radiosity_usd.kernels.shadow_clip import tetra_occluders, visible_form_factor_among
    from radiosity_usd.kernels.shoot import REGION_CANDIDATES, _leaves_occluders

    rng = np.random.default_rng(3)
    # a 1 x 1 source at z = 0 cut into 2 x 2 x 2 leaf triangles, a soup of occluders above it
    g = np.linspace(0.0, 1.0, 3)
    leaves = []
    for i in range(2):
        for j in range(2):
            a, b, c, d = ([g[i], g[j], 0], [g[i + 1], g[j], 0], [g[i + 1], g[j + 1], 0], [g[i], g[j + 1], 0])
            leaves += [[a, b, c], [a, c, d]]
    node_pts = np.ascontiguousarray(leaves, dtype=float)
    tris = [rng.uniform([-0.5, -0.5, 0.1], [1.5, 1.5, 1.4]) + rng.normal(0, 0.15, (3, 3)) for _ in range(60)]
    V = np.concatenate(tris)
    packed = build_bsp(V, np.arange(V.shape[0], dtype=np.int32).reshape(-1, 3)).packed()
    n = np.array([0.0, 0.0, -1.0])
    checked = 0
    for trial in range(20):
        p = rng.uniform([-0.3, -0.3, 1.5], [1.3, 1.3, 2.0])
        f_leaf = np.array([unoccluded(s, p, n) for s in node_pts])
        pre = np.empty(REGION_CANDIDATES, np.int32)
        work = make_work()
        n_pre = _leaves_occluders(np.arange(8, dtype=np.int32), 8, f_leaf, node_pts, *p, *packed,
                                  np.empty((16, 3)), work[0], pre)
        assert n_pre >= 0
        for s, f in zip(node_pts, f_leaf):
            S = np.ascontiguousarray(s)
            own, _ = visible_form_factor(S, f, *p, *n, 1e-9, *packed, make_work())
            shared, hits = visible_form_factor_among(S, f, *p, *n, 1e-9, *packed, make_work(), pre, n_pre, *NO_PARTS)
            assert shared == pytest.approx(own, rel=1e-12, abs=1e-15)
            # the leaf's own walk: a subset of the shared list
            w = make_work()
            visible_form_factor(S, f, *p, *n, 1e-9, *packed, w)  # leaves the leaf's planes in w[3]
            cand = np.empty(512, np.int32)
            k = tetra_occluders(*p, S, w[3], *packed, np.empty(128, np.int64), cand, np.empty((6, 3)))
            assert set(cand[:k]) <= set(pre[:n_pre])
            checked += hits > 0
    assert checked > 20  # most leaves had occluders to clip


def test_stack_work_is_make_work_in_the_stack_frame():
    """kernels/shoot.clip_penumbrae takes the clip's scratch from stack_work: the same
    buffers, in number, shape and dtype, as make_work's heap set."""
    from numba import njit

    from radiosity_usd.kernels.shadow_clip import stack_work

    @njit
    def copies():
        w = stack_work()
        return (w[0].copy(), w[1].copy(), w[2].copy(), w[3].copy(), w[4].copy(), w[5].copy(), w[6].copy(),
                w[7].copy(), w[8].copy(), w[9].copy(), w[10].copy(), w[11].copy(), w[12].copy(), w[13].copy(),
                w[14].copy(), len(w))

    *stacked, n = copies()
    heap = make_work()
    assert n == len(heap) == len(stacked)
    for i, (a, b) in enumerate(zip(stacked, heap)):
        assert (a.shape, a.dtype) == (b.shape, b.dtype), f"buffer {i}"
