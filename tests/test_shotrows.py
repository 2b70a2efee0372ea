"""Recorded, repeated shots (solver.ShotRows, kernels/shoot.record_rows and
shoot_rows) and the whole-light clip of exact penumbrae (solver.CLIP_WHOLE_LIGHTS)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from naive import naive_occluded
from radiosity_usd.solve import hybrid as solver
from radiosity_usd.kernels.shoot import MAX_VIS, record_rows, row_lengths, select_subsources, vis_points, vis_weights
from radiosity_usd.meshing import LUMINANCE, build_receiver_mesh
from radiosity_usd.accel import build_occluders
from radiosity_usd.settings import Settings
from radiosity_usd.solve import solve
from test_solver import blocker_room, box_scene


def _mesh(scene, max_edge):
    settings = Settings(max_edge=max_edge).resolved(scene)
    mesh = build_receiver_mesh(scene, settings.max_edge, crease_angle_deg=settings.crease_angle,
                               max_subsource_power=settings.max_subsource_power)
    return mesh, settings


def _children(mesh, n):
    s = mesh.node_child_start[n]
    return [int(c) for c in mesh.node_children[s:s + mesh.node_child_count[n]]]


def _points_py(mesh, n):
    """vis_points, again: the descendants two levels down (at most MAX_VIS)."""
    pts = [n]
    for _ in range(2):
        nxt = []
        for q in pts:
            nxt += _children(mesh, q) or [q]
        if len(nxt) > MAX_VIS or len(nxt) == len(pts):
            break
        pts = nxt
    return pts


def _record_floor(scene, max_edge, sub_edge):
    """The rows of the floor's (patch 0) cut by edge, as the solver records them."""
    mesh, settings = _mesh(scene, max_edge)
    bsp = build_occluders(scene)
    p = 0
    subs = np.empty(mesh.node_area.shape[0], np.int32)
    ones = np.ones((mesh.node_area.shape[0], 3))
    k = select_subsources(mesh.patch_roots[p], mesh.node_area, mesh.node_edge, ones, mesh.node_child_start,
                          mesh.node_child_count, mesh.node_children, LUMINANCE, np.inf, sub_edge, subs)
    V = mesh.n_vertices
    near2 = np.full(mesh.node_area.shape[0], settings.near_distance ** 2)  # every node's near field
    lens = np.zeros(V, np.int64)
    args = (mesh.vertex_sample, mesh.vertex_normal, mesh.vertex_receiver, mesh.node_points, mesh.node_normal,
            mesh.node_centroid, mesh.node_area, mesh.node_child_start, mesh.node_child_count, mesh.node_children,
            subs, k, near2, np.zeros_like(near2), settings.ray_epsilon)
    row_lengths(*args, lens)
    start = np.zeros(V + 1, np.int64)
    np.cumsum(lens, out=start[1:])
    node = np.empty(start[-1], np.int32)
    ff = np.empty(start[-1])
    vis = np.empty(start[-1], np.uint8)
    rays = np.zeros(V, np.int64)
    record_rows(*args, *bsp.packed(), start, node, ff, vis, rays)
    return mesh, settings, bsp, subs[:k], start, node, ff, vis, rays


def test_recorded_rows_see_what_a_naive_ray_test_sees():
    scene = blocker_room()
    # the tilted wall receives the floor's light past the blocker: visible and hidden points
    mesh, settings, bsp, subs, start, node, ff, vis, rays = _record_floor(scene, 0.25, 0.5)
    T = bsp.v0.shape[0]
    verts = np.concatenate([bsp.v0, bsp.v0 + bsp.e1, bsp.v0 + bsp.e2])
    tris = np.stack([np.arange(T), T + np.arange(T), 2 * T + np.arange(T)], axis=1)
    eps = settings.ray_epsilon
    seen = hidden = wrong = 0
    n_rays = 0
    for v in range(mesh.n_vertices):
        p = mesh.vertex_sample[v]
        for j in range(start[v], start[v + 1]):
            pts = _points_py(mesh, int(node[j]))
            for i, q in enumerate(pts):
                o = mesh.node_centroid[q]
                d = p - o
                m = eps / np.linalg.norm(d)
                blocked = naive_occluded(verts, tris, o, d, m, 1 - m)
                bit = bool(vis[j] >> i & 1)
                wrong += bit == blocked
                seen += bit
                hidden += not bit
            n_rays += len(pts)
            assert (ff[j] > 0) == (vis[j] != 0)
    assert n_rays == rays.sum()
    assert seen > 1000 and hidden > 1000
    assert wrong == 0


def test_vis_weights_are_the_power_shares_of_the_visibility_points():
    mesh, _ = _mesh(blocker_room(), 0.2)
    rng = np.random.default_rng(3)
    N = mesh.node_area.shape[0]
    u = rng.uniform(0.0, 2.0, (N, 3))
    u[rng.uniform(size=N) < 0.2] = 0.0  # some dark nodes
    w = np.full((N, MAX_VIS), np.nan)
    vis_weights(0, N, mesh.node_area, u, mesh.node_child_start, mesh.node_child_count, mesh.node_children,
                LUMINANCE, w)
    out = np.empty(MAX_VIS, np.int32)
    n_split = 0
    for n in range(N):
        pts = _points_py(mesh, n)
        assert vis_points(n, mesh.node_child_start, mesh.node_child_count, mesh.node_children, out) == len(pts)
        assert list(out[:len(pts)]) == pts
        power = mesh.node_area[pts] * (u[pts] @ LUMINANCE)
        share = power / power.sum() if power.sum() > 0 else mesh.node_area[pts] / mesh.node_area[pts].sum()
        assert np.allclose(w[n, :len(pts)], share, rtol=1e-12, atol=1e-15)
        n_split += len(pts) > 1
    assert n_split > N // 4


def _without_rows(monkeypatch):
    monkeypatch.setattr(solver, "SHOT_ROWS_BYTES", 0)


@pytest.mark.parametrize("size", [(1.0, 1.0, 1.0), (2.0, 0.7, 1.3)])
def test_repeated_shots_keep_the_furnace_answer(size):
    # every patch emits: only without a penumbra treatment are their shots recorded
    rho, le = 0.5, 1.0
    sol = solve(box_scene(size, rho, le), Settings(max_edge=0.2, tolerance=1e-5, penumbra="off"))
    assert sol.stats["repeated_shots"] > 0.5 * sol.stats["shots"]
    b = sol.radiosity[sol.mesh.vertex_receiver]
    assert np.max(np.abs(b / (math.pi * le / (1 - rho)) - 1)) < 5e-3


def _l1(a, b, mesh):
    va = np.zeros(mesh.n_vertices)
    np.add.at(va, mesh.element_vertices.ravel(), np.repeat(mesh.element_area / 3, 3))
    la, lb = a @ LUMINANCE, b @ LUMINANCE
    return np.sum(va * np.abs(la - lb)) / np.sum(va * lb), np.sum(va * (la - lb)) / np.sum(va * lb)


def test_repeated_shots_are_as_accurate_as_casting_every_shot(monkeypatch):
    # against a bake whose subsources are the elements: the recorded shots' visibility on
    # four points per subsource is no worse than one ray from its power centroid
    scene = blocker_room()
    fast = solve(scene, Settings(max_edge=0.1, max_subsource_edge=0.4, tolerance=1e-5))
    ref = None
    with monkeypatch.context() as m:
        _without_rows(m)
        slow = solve(scene, Settings(max_edge=0.1, max_subsource_edge=0.4, tolerance=1e-5))
        ref = solve(scene, Settings(max_edge=0.1, max_subsource_edge=0.05, tolerance=1e-5))
    assert slow.stats["repeated_shots"] == 0 < fast.stats["repeated_shots"]
    assert np.array_equal(fast.mesh.vertex_sample, ref.mesh.vertex_sample)
    e_fast, s_fast = _l1(fast.radiosity, ref.radiosity, ref.mesh)
    e_slow, s_slow = _l1(slow.radiosity, ref.radiosity, ref.mesh)
    # measured: L1 2.00e-4 against 2.05e-4, signed -3.9e-5 both; 7.6e-6 between them
    assert e_fast < 1.1 * e_slow
    assert abs(s_fast) < 1.1 * abs(s_slow)
    assert _l1(fast.radiosity, slow.radiosity, ref.mesh)[0] < 1e-4


def test_recorded_rows_stay_within_their_budget(monkeypatch):
    scene = blocker_room()
    full = solve(scene, Settings(max_edge=0.1, tolerance=1e-4))
    peak = full.stats["shot_rows_peak_bytes"]
    assert peak > 0
    monkeypatch.setattr(solver, "SHOT_ROWS_BYTES", peak // 3)
    part = solve(scene, Settings(max_edge=0.1, tolerance=1e-4))
    assert 0 < part.stats["shot_rows_peak_bytes"] <= peak // 3
    assert part.stats["repeated_shots"] < full.stats["repeated_shots"]
    assert _l1(part.radiosity, full.radiosity, full.mesh)[0] < 3e-3


def test_a_uniform_light_clipped_whole_gives_the_subsources_answer(monkeypatch):
    # the light's shot only: the exact penumbra clip of the whole light against the clip of
    # each of its subsources (those that would bring least keep a ray: penumbra_tolerance)
    scene = blocker_room()
    settings = Settings(max_edge=0.05, max_subsource_edge=0.1, max_shots=1)
    whole = solve(scene, settings)
    monkeypatch.setattr(solver, "CLIP_WHOLE_LIGHTS", False)
    pieces = solve(scene, settings)
    assert whole.stats["penumbra_vertex_shots"] == pieces.stats["penumbra_vertex_shots"] > 100
    assert whole.stats["penumbra_clips"] < 0.5 * pieces.stats["penumbra_clips"]
    # here no piece is dim enough to keep a ray: both are exact (measured 1e-16 apart)
    err, _ = _l1(whole.radiosity, pieces.radiosity, whole.mesh)
    assert err < 1e-9
    lw, lp = whole.radiosity @ LUMINANCE, pieces.radiosity @ LUMINANCE
    assert np.max(np.abs(lw - lp)) < 1e-9 * lp.max()


def test_one_walk_recordings_are_the_rows_of_two_walks(monkeypatch):
    """ShotRows records in one walk (kernels/shoot.record_blocks: blocks of vertices into
    slices, a block that overflows again with more room); with the slices too large for
    the budget it counts the rows' lengths first (row_lengths, record_rows, store).  Both
    give the same rows, bit for bit, and cast the same rays."""
    from radiosity_usd.kernels import shoot as kshoot

    scene = blocker_room()
    mesh, settings = _mesh(scene, 0.25)
    packed = build_occluders(scene).packed()
    near2 = np.full(mesh.node_area.shape[0], settings.near_distance ** 2)  # every node's near field
    # every leaf received with its linear field within 2 x its size: rows with corner entries
    lin2 = np.where(mesh.node_child_count == 0, 4.0, 0.0)
    V = mesh.n_vertices
    ones = np.ones((mesh.node_area.shape[0], 3))
    geo = np.empty(mesh.node_area.shape[0], np.int32)
    calls = []
    real = solver.record_blocks
    monkeypatch.setattr(solver, "record_blocks", lambda *a: (calls.append(a[-6].size), real(*a)))
    room = solver.RECORD_ROOM
    n_patches = n_corner = 0
    for p in range(len(mesh.patch_roots)):
        k = select_subsources(mesh.patch_roots[p], mesh.node_area, mesh.node_edge, ones, mesh.node_child_start,
                              mesh.node_child_count, mesh.node_children, LUMINANCE, np.inf,
                              settings.max_subsource_edge, geo)
        subs = geo[:k].copy()
        got = []
        for r, budget in ((room, 1 << 30), (-10**9, 1 << 30), (room, None)):
            monkeypatch.setattr(solver, "RECORD_ROOM", r)
            calls.clear()
            if budget is None:  # room for the full rows, not for the slices: the two-walk path
                lens = np.zeros(V, np.int64)
                kshoot.row_lengths(mesh.vertex_sample, mesh.vertex_normal, mesh.vertex_receiver, mesh.node_points,
                                   mesh.node_normal, mesh.node_centroid, mesh.node_area, mesh.node_child_start,
                                   mesh.node_child_count, mesh.node_children, subs, k, near2, lin2,
                                   settings.ray_epsilon, lens)
                budget = 13 * int(lens.sum()) + 8 * (V + 1) + 1000
                assert budget < 13 * V * max(1, k + room)  # the slices do not fit
            cache = solver.ShotRows(budget)
            rays = np.zeros(V, np.int64)
            e = cache.record(p, mesh, subs, settings, near2, lin2, packed, rays)
            assert e is not None
            got.append((e, rays.copy(), cache.rays, len(calls)))
        (a, ra, na, ca), (b, rb, nb, cb), (c, rc, nc, cc) = got
        for x, y in ((a, b), (a, c)):
            for u, w in zip(x, y):
                assert u.dtype == w.dtype and np.array_equal(u, w)
        assert np.array_equal(ra, rb) and np.array_equal(ra, rc) and na == nb == nc
        assert ca == 1 and cb > 1 and cc == 0  # one walk; retried blocks; lengths first
        n_patches += a[1].size > 0
        n_corner += int(np.count_nonzero(a[1] < 0))
    assert n_patches >= 3
    assert n_corner > 0  # leaves' corner entries were recorded


@pytest.mark.parametrize("n", [0, 1, 63, 64, 65, 129, 1000])
def test_spread_visits_every_vertex_once(n):
    """kernels/order.spread: the per-vertex loops' order covers every vertex once, and
    each half of the iterations reaches across the whole range of vertices."""
    from radiosity_usd.kernels.order import SPREAD_BLOCK, spread, spread_count

    order = [spread(i, n) for i in range(spread_count(n))]
    seen = [v for v in order if v >= 0]
    assert sorted(seen) == list(range(n))
    assert spread_count(n) - len(seen) < SPREAD_BLOCK
    if n > 2 * SPREAD_BLOCK:
        first = [v for v in order[:len(order) // 2] if v >= 0]
        assert min(first) < SPREAD_BLOCK and max(first) >= n - 2 * SPREAD_BLOCK
