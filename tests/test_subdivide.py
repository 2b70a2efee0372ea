"""Adaptive subdivision along shadow boundaries (issue 5, thesis ch. 5).

References are independent: shadow classes against rays to many source points
traced with tests/naive.py (all triangles, no BSP); radiosity against the exact
clipping of the emitter by the projected blocker with Baum's formula in
tests/exact_penumbra.py; meshes against brute-force geometric checks.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from exact_penumbra import exact_radiosity, interpolate_on_triangles
from naive import naive_occluded
from radiosity_usd.kernels.shadow import LIT, PENUMBRA, UMBRA
from radiosity_usd.errors import SolverError
from radiosity_usd.meshing import LUMINANCE
from radiosity_usd.scene import scene_from_polygons
from radiosity_usd.settings import Settings
from radiosity_usd.solve import solve
from radiosity_usd.shadow_volumes import ShadowBSP, VolumeSet, classify, merge_shadow_trees, shadow_fragments, shadow_volumes
from radiosity_usd.solve.adaptive import AdaptiveOptions, solve_adaptive

# ------------------------------------------------------------------ helpers


def _square(cx, cy, z, half, up):
    q = [(cx - half, cy - half, z), (cx + half, cy - half, z), (cx + half, cy + half, z), (cx - half, cy + half, z)]
    return q if up else q[::-1]


def _sharp_scene(*, emitters=((0.0, 0.0, 1.0),), e=0.2, b=0.25, zb=1.35, zr=1.5, n=2, rho=0.5, extra=()):
    """The issue's sharp-penumbra scene (emitters (cx, cy, radiosity)), one mesh."""
    polys, refl, emis = [], [], []
    for cx, cy, big_e in emitters:
        polys.append(_square(cx, cy, 0.0, e, True))
        refl.append(0.0)
        emis.append(big_e / math.pi)
    polys.append(_square(0.0, 0.0, zb, b, False))
    refl.append(0.0)
    emis.append(0.0)
    g = np.linspace(-1.5, 1.5, n + 1)
    for j in range(n):
        for i in range(n):
            polys.append([(g[i], g[j], zr), (g[i], g[j + 1], zr), (g[i + 1], g[j + 1], zr), (g[i + 1], g[j], zr)])
            refl.append(rho)
            emis.append(0.0)
    for q in extra:
        polys.append(q)
        refl.append(0.0)
        emis.append(0.0)
    pts = np.array([p for q in polys for p in q], float)
    uniq, inv = np.unique(np.round(pts, 12), axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    faces, k = [], 0
    for q in polys:
        faces.append(list(inv[k:k + len(q)]))
        k += len(q)
    r = np.array(refl)[:, None] * np.ones(3)
    em = np.array(emis)[:, None] * np.ones(3)
    return scene_from_polygons(uniq, faces, reflectance=r, emission=em)


def _receiver(sol, scene, zr=1.5):
    m = sol.mesh
    z = m.ref_points[m.vertex_point][:, 2]
    el = np.all(np.abs(z[m.element_vertices] - zr) < 1e-12, axis=1) & (m.vertex_reflectance[m.element_vertices[:, 0], 0] > 0)
    return el


def _l1(sol, scene, exact, n=40000, seed=3):
    m = sol.mesh
    el = _receiver(sol, scene)
    P = m.ref_points[m.vertex_point[m.element_vertices[el]]]
    vals = (sol.radiosity @ LUMINANCE)[m.element_vertices[el]]
    q = np.random.default_rng(seed).uniform(-1.5, 1.5, (n, 2))
    got = interpolate_on_triangles(P[..., :2], vals, q)
    ex = exact(np.column_stack([q, np.full(n, 1.5)]))
    return float(np.abs(got - ex).sum() / ex.sum()), int(np.unique(m.vertex_point[m.element_vertices[el]]).size)


def _exact_one(p):
    return exact_radiosity(p, e=0.2, b=0.25, zb=1.35, zr=1.5, rho=0.5, radiosity_emitter=1.0)


@pytest.fixture(scope="module")
def adaptive_sharp():
    scene = _sharp_scene()
    sol = solve(scene, Settings(max_edge=0.5, subdivision="adaptive"))
    return scene, sol


# ------------------------------------------------------------------ shadow volumes


def _sample_source(src, m):
    u, v = np.meshgrid((np.arange(m) + 0.5) / m, (np.arange(m) + 0.5) / m)
    u, v = u.ravel(), v.ravel()
    a, b, c, d = src
    return ((1 - u) * (1 - v))[:, None] * a + (u * (1 - v))[:, None] * b + (u * v)[:, None] * c + ((1 - u) * v)[:, None] * d


@pytest.mark.parametrize("seed", range(2))
def test_shadow_volumes_classify_like_brute_force_rays(seed):
    rng = np.random.default_rng(seed)
    # a tilted source quad near z = 0 and two random convex occluders above it
    src = np.array(_square(0, 0, 0, 0.3, True), float)
    tilt = rng.normal(0, 0.15, 2)
    src[:, 2] += src[:, 0] * tilt[0] + src[:, 1] * tilt[1]
    occs = []
    for _ in range(2):
        c = rng.uniform(-0.3, 0.3, 3) + (0, 0, 1.0)
        k = rng.integers(3, 5)
        ang = np.sort(rng.uniform(0, 2 * np.pi, k))
        r = rng.uniform(0.15, 0.4)
        t1, t2 = rng.normal(0, 0.3, 2)
        p = np.stack([c[0] + r * np.cos(ang), c[1] + r * np.sin(ang), np.zeros(k)], axis=1)
        p[:, 2] = c[2] + (p[:, 0] - c[0]) * t1 + (p[:, 1] - c[1]) * t2
        occs.append(p)
    pen, umb = [], []
    for o in occs:
        a, b = shadow_volumes(o, src, 1e-12)
        pen += a
        umb += b
    vols = VolumeSet.build(pen, umb)
    x = np.column_stack([rng.uniform(-1.2, 1.2, 150), rng.uniform(-1.2, 1.2, 150), rng.uniform(1.3, 2.5, 150)])
    cls = classify(x, vols, 1e-12)
    S = _sample_source(src, 12)
    verts_all, tri_all = [], []
    base = 0
    for o in occs:
        verts_all.append(o)
        tri_all += [[base, base + k, base + k + 1] for k in range(1, len(o) - 1)]
        base += len(o)
    V = np.concatenate(verts_all)
    T = np.array(tri_all)
    frac = np.empty(x.shape[0])
    for i, p in enumerate(x):
        frac[i] = np.mean([naive_occluded(V, T, s, p - s, 1e-9, 1 - 1e-9) for s in S])
    assert np.all(frac[cls == LIT] == 0.0)  # lit: every ray reaches the point
    assert np.all(frac[cls == UMBRA] == 1.0)  # umbra: every ray is blocked
    assert np.all(cls[(frac > 0) & (frac < 1)] == PENUMBRA)  # partly hidden is penumbra
    assert (cls == PENUMBRA).any() and (cls == LIT).any()
    # the shadow BSP trees (union of the volumes) agree with the flat lists
    lo, hi = np.full(3, -5.0), np.full(3, 5.0)
    tp, tu = ShadowBSP(lo, hi, 1e-12), ShadowBSP(lo, hi, 1e-12)
    for v in pen:
        tp.insert(v)
    for v in umb:
        tu.insert(v)
    np.testing.assert_array_equal(tp.contains(x), cls != LIT)
    np.testing.assert_array_equal(tu.contains(x), cls == UMBRA)


@pytest.mark.parametrize("seed", range(2))
def test_boundary_splits_land_on_the_volume_facet_nearest_the_midpoint(seed):
    # the kernel that puts the adaptive solver's new points on shadow boundaries, against
    # sampling each edge: where some volume's membership changes along the edge, the split
    # must be the change nearest the midpoint (within one sample step); else the midpoint
    from radiosity_usd.kernels.shadow import edge_boundary_splits

    rng = np.random.default_rng(seed)
    src = np.array(_square(0, 0, 0, 0.3, True), float)
    pen, umb = [], []
    for _ in range(3):
        c = rng.uniform(-0.3, 0.3, 3) + (0, 0, 1.0)
        ang = np.sort(rng.uniform(0, 2 * np.pi, 4))
        r = rng.uniform(0.15, 0.4)
        o = np.stack([c[0] + r * np.cos(ang), c[1] + r * np.sin(ang), np.full(4, c[2])], axis=1)
        a, b = shadow_volumes(o, src, 1e-12)
        pen += a
        umb += b
    vols = pen + umb
    planes = np.ascontiguousarray(np.concatenate(vols))
    count = np.array([v.shape[0] for v in vols], np.int64)
    start = np.concatenate([[0], np.cumsum(count)[:-1]]).astype(np.int64)
    n = 400
    pa = np.column_stack([rng.uniform(-1.5, 1.5, (n, 2)), rng.uniform(1.3, 2.5, n)])
    pb = pa + rng.normal(0, 0.4, (n, 3))
    t_lo = 0.25
    got = np.full(n, 0.5)
    edge_boundary_splits(pa, pb, planes, start, count, t_lo, 1e-12, got)
    ts = np.linspace(t_lo, 1 - t_lo, 2001)
    step = ts[1] - ts[0]
    X = pa[:, None] + ts[None, :, None] * (pb - pa)[:, None]  # (n, S, 3)
    nearest = np.full(n, np.inf)
    for v in vols:
        inside = np.all(np.einsum("nsk,pk->nsp", X, v[:, :3]) - v[:, 3] < 0, axis=2)  # (n, S)
        change = inside[:, 1:] != inside[:, :-1]
        tc = np.where(change, 0.5 * (ts[1:] + ts[:-1])[None], np.inf)
        d = np.abs(tc - 0.5).min(axis=1)
        nearest = np.minimum(nearest, d)
    crossed = np.isfinite(nearest)
    assert crossed.sum() > 40 and (~crossed).sum() > 40
    np.testing.assert_allclose(np.abs(got[crossed] - 0.5), nearest[crossed], atol=step)
    assert np.all(got[~crossed] == 0.5)


def _random_shadow_trees(seed, half, n=4, lo=-3.0, hi=3.0):
    """Penumbra and umbra trees of n random occluders w.r.t. one half (0, 1) of a tilted source."""
    rng = np.random.default_rng(seed)
    src = np.array(_square(0, 0, 0, 0.3, True), float)
    src[:, 2] += src[:, 0] * rng.normal(0, 0.2)
    m01, m32 = 0.5 * (src[0] + src[1]), 0.5 * (src[3] + src[2])
    src = np.array([src[0], m01, m32, src[3]]) if half == 0 else np.array([m01, src[1], src[2], m32])
    tp, tu = ShadowBSP(np.full(3, lo), np.full(3, hi), 1e-12), ShadowBSP(np.full(3, lo), np.full(3, hi), 1e-12)
    for _ in range(n):
        c = rng.uniform(-0.4, 0.4, 3) + (0, 0, 1.0)
        ang = np.sort(rng.uniform(0, 2 * np.pi, 4))
        r = rng.uniform(0.15, 0.4)
        o = np.stack([c[0] + r * np.cos(ang), c[1] + r * np.sin(ang), np.full(4, c[2])], axis=1)
        a, b = shadow_volumes(o, src, 1e-12)
        for v in a:
            tp.insert(v)
        for v in b:
            tu.insert(v)
    return tp, tu


def test_merged_shadow_trees_are_the_union_and_intersection():
    # Thibault-Naylor merging (area-driven traversal, §5.5) against the two trees' own answers;
    # the trees of the same occluders w.r.t. the two halves of a source, as after a fork
    a_pen, a_umb = _random_shadow_trees(1, 0)
    b_pen, b_umb = _random_shadow_trees(1, 1)
    x = np.random.default_rng(0).uniform(-2.5, 2.5, (100_000, 3))
    x[:, 2] = np.random.default_rng(1).uniform(1.0, 2.9, x.shape[0])
    both = []
    for a, b in ((a_pen, b_pen), (a_umb, b_umb), (a_pen, b_umb)):
        ia, ib = a.contains(x), b.contains(x)
        u = merge_shadow_trees(a, b, "union")
        i = merge_shadow_trees(a, b, "intersection")
        np.testing.assert_array_equal(u.contains(x), ia | ib)
        np.testing.assert_array_equal(i.contains(x), ia & ib)
        assert (ia != ib).any()
        both.append(int((ia & ib).sum()))
    assert min(both[:2]) > 100, both
    # merging with an empty tree gives the same set
    empty = ShadowBSP(a_pen.box_lo, a_pen.box_hi, 1e-12)
    np.testing.assert_array_equal(merge_shadow_trees(empty, a_pen, "union").contains(x), a_pen.contains(x))
    assert not merge_shadow_trees(empty, a_pen, "intersection").contains(x).any()
    with pytest.raises(ValueError):
        merge_shadow_trees(a_pen, b_pen, "difference")


# ------------------------------------------------------------------ the adaptive solver


def test_adaptive_mesh_reaches_the_error_with_few_vertices(adaptive_sharp):
    scene, sol = adaptive_sharp
    err, nv = _l1(sol, scene, _exact_one)
    # issue 5: 0.1 % L1 between vertices; the uniform bisection mesh that reaches it
    # has 16,641 receiver vertices (test_uniform_mesh_needs_ten_times_more_vertices);
    # the default tolerance (3e-7) goes further, to about 0.055 %
    assert err < 0.7e-3
    assert nv * 5 <= 16641


def _shadow_lines(b=0.25, e=0.2, zb=1.35, zr=1.5):
    """Half sizes of the outer penumbra and umbra squares on the receiver."""
    return (b * zr + e * (zr - zb)) / zb, (b * zr - e * (zr - zb)) / zb


def test_boundary_splits_put_vertices_on_the_shadow_lines(adaptive_sharp):
    # with boundary splits (the default), refinement puts vertices exactly on the sides of
    # the penumbra's outer square and the umbra's square, where the gradient jumps; the
    # midpoints of the bisection (dyadic fractions of the 3 m receiver) never land there
    scene, sol = adaptive_sharp

    def on_lines(s):
        v = np.unique(s.mesh.element_vertices[_receiver(s, scene)])
        p = s.mesh.ref_points[s.mesh.vertex_point[v]]
        n = 0
        for a in _shadow_lines():
            for k in (0, 1):
                n += np.count_nonzero((np.abs(np.abs(p[:, k]) - a) < 1e-9) & (np.abs(p[:, 1 - k]) <= a))
        return n

    assert on_lines(sol) > 100
    for bad in (0.0, 0.6, -0.1):
        with pytest.raises(SolverError, match="boundary_split"):
            solve_adaptive(scene, Settings(max_edge=0.5), options=AdaptiveOptions(boundary_split=bad))
    mid = solve_adaptive(scene, Settings(max_edge=0.5), options=AdaptiveOptions(boundary_split=None))
    assert on_lines(mid) == 0
    # and the same error costs more vertices with midpoints only
    err, nv = _l1(sol, scene, _exact_one)
    err_m, nv_m = _l1(mid, scene, _exact_one)
    assert err < err_m and nv < nv_m


def test_lit_vertices_are_exact_and_the_umbra_is_dark(adaptive_sharp):
    scene, sol = adaptive_sharp
    m = sol.mesh
    el = _receiver(sol, scene)
    v = np.unique(m.element_vertices[el])
    p = m.vertex_sample[v]
    ex = _exact_one(p)
    got = sol.radiosity[v] @ LUMINANCE
    r = np.abs(p[:, :2]).max(axis=1)
    # geometric classes: lit beyond the penumbra, umbra inside (with a margin)
    lit = r > 0.3 + 1e-6
    umbra = r < 0.2555 - 1e-6
    assert lit.sum() > 50 and umbra.sum() > 5
    np.testing.assert_allclose(got[lit], ex[lit], rtol=1e-9)
    assert np.all(got[umbra] == 0.0)
    # penumbra vertices: the sampled visible fraction, within a few per cent of the source
    pen = ~lit & ~umbra
    assert np.max(np.abs(got[pen] - ex[pen])) < 0.02 * ex.max()


def test_adaptive_mesh_is_conforming_and_on_the_surface(adaptive_sharp):
    scene, sol = adaptive_sharp
    m = sol.mesh
    P = m.ref_points
    tri = m.vertex_point[m.element_vertices]
    assert sol.stats["refinement_rounds"] > 3
    for side in (0, 1):
        sel = m.element_side == side
        if not sel.any():
            continue
        e = np.concatenate([tri[sel][:, [0, 1]], tri[sel][:, [1, 2]], tri[sel][:, [2, 0]]])
        key, counts = np.unique(np.sort(e, axis=1), axis=0, return_counts=True)
        assert counts.max() <= 2
        # edges used once lie on an input face's boundary
        b = key[counts == 1]
        a, c = P[b[:, 0]], P[b[:, 1]]
        on_boundary = np.zeros(b.shape[0], bool)
        for f in range(scene.n_faces):
            q = scene.points[scene.face_vertices[scene.face_offsets[f]:scene.face_offsets[f + 1]]]
            for i in range(len(q)):
                s0, s1 = q[i], q[(i + 1) % len(q)]
                d = s1 - s0
                def dist(x):
                    t = np.clip((x - s0) @ d / (d @ d), 0, 1)
                    return np.linalg.norm(s0 + t[:, None] * d - x, axis=1)
                on_boundary |= (dist(a) < 1e-12) & (dist(c) < 1e-12)
        assert on_boundary.all()
    # no T-junction: no used point lies inside an element edge (brute force)
    used = np.unique(tri)
    e = np.unique(np.sort(np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]]), axis=1), axis=0)
    A, B = P[e[:, 0]], P[e[:, 1]]
    D = B - A
    for chunk in np.array_split(used, max(1, used.size // 200)):
        X = P[chunk]
        t = np.einsum("pk,ek->pe", X, D) - np.einsum("ek,ek->e", A, D)[None]
        t = t / np.einsum("ek,ek->e", D, D)[None]
        inner = (t > 1e-9) & (t < 1 - 1e-9)
        proj = A[None] + t[..., None] * D[None]
        close = np.linalg.norm(proj - X[:, None], axis=2) < 1e-10
        assert not np.any(inner & close)
    # total area per face preserved, every point on its face's plane
    fa = np.bincount(m.element_face[m.element_side == 0], weights=m.element_area[m.element_side == 0],
                     minlength=scene.n_faces)
    t = scene.triangles
    a_in = 0.5 * np.linalg.norm(np.cross(scene.points[t[:, 1]] - scene.points[t[:, 0]],
                                         scene.points[t[:, 2]] - scene.points[t[:, 0]]), axis=1)
    np.testing.assert_allclose(fa, np.bincount(scene.triangle_face, weights=a_in), rtol=1e-9)
    for f in range(scene.n_faces):
        q = scene.points[scene.face_vertices[scene.face_offsets[f]:scene.face_offsets[f + 1]]]
        nrm = np.cross(q[1] - q[0], q[2] - q[0])
        nrm /= np.linalg.norm(nrm)
        pts = P[tri[m.element_face == f]].reshape(-1, 3)
        assert np.all(np.abs((pts - q[0]) @ nrm) < 1e-12)
    # boundary splits leave up to 3/4 of an edge on one side, so the bisection's bound (half
    # the input's smallest angle, here 22.5 degrees) no longer holds; measured: 20.2 degrees
    T = P[tri]
    cosines = [np.einsum("ij,ij->i", T[:, (k + 1) % 3] - T[:, k], T[:, (k + 2) % 3] - T[:, k])
               / np.linalg.norm(T[:, (k + 1) % 3] - T[:, k], axis=1) / np.linalg.norm(T[:, (k + 2) % 3] - T[:, k], axis=1)
               for k in range(3)]
    assert np.degrees(np.arccos(np.clip(np.max(cosines), -1, 1))) > 15.0


def _parallel_rect_ff(a, b, c):
    """Exact F between two directly opposed a x b rectangles at distance c (Howell, C-11)."""
    X, Y = a / c, b / c
    x1, y1 = math.sqrt(1 + X * X), math.sqrt(1 + Y * Y)
    return 2 / (math.pi * X * Y) * (math.log(math.sqrt((1 + X * X) * (1 + Y * Y) / (1 + X * X + Y * Y)))
                                    + X * y1 * math.atan(X / y1) + Y * x1 * math.atan(Y / x1)
                                    - X * math.atan(X) - Y * math.atan(Y))


def test_power_is_unchanged_by_refinement_without_shadows():
    # a 1 x 1 emitter facing a 1 x 1 receiver (rho 0.5) 0.5 above: no occluder
    pts = np.array(_square(0, 0, 0, 0.5, True) + _square(0, 0, 0.5, 0.5, False), float)
    scene = scene_from_polygons(pts, [[0, 1, 2, 3], [4, 5, 6, 7]], reflectance=[[0] * 3, [0.5] * 3],
                                emission=[[1 / math.pi] * 3, [0] * 3])
    f12 = _parallel_rect_ff(1.0, 1.0, 0.5)
    out = {}
    for mode in ("uniform", "adaptive"):
        sol = solve(scene, Settings(max_edge=0.25, subdivision=mode))
        m = sol.mesh
        assert sol.stats["emitted_power_w"] == pytest.approx(1.0 * LUMINANCE.sum(), rel=1e-12)
        rec = m.element_face == 1
        b = (sol.radiosity @ LUMINANCE)[m.element_vertices[rec]].mean(axis=1)
        out[mode] = (float((b * m.element_area[rec]).sum()) / 0.5, m.n_vertices)
    assert out["adaptive"][1] > out["uniform"][1]  # it did refine (by the gradient)
    # the coarse uniform mesh loses power to linear interpolation only (concave
    # radiosity); refinement brings the received power to the analytic value
    assert out["uniform"][0] == pytest.approx(f12, rel=3e-2)
    assert out["adaptive"][0] == pytest.approx(f12, rel=1e-3), out


def test_new_vertices_replay_earlier_shots_exactly():
    # two emitters: the brighter shoots first; vertices made in the second shot's
    # refinement must hold the first shot's light exactly (lit by both: analytic)
    scene = _sharp_scene(emitters=((0.0, 0.0, 1.0), (0.9, 0.0, 0.8)))
    sol = solve(scene, Settings(max_edge=0.5, subdivision="adaptive"))
    assert sol.stats["replayed_vertices"] > 0
    m = sol.mesh
    el = _receiver(sol, scene)
    v = np.unique(m.element_vertices[el])
    p = m.vertex_sample[v]
    ex1 = _exact_one(p)
    ex2 = exact_radiosity(p, e=0.2, b=0.25, zb=1.35, zr=1.5, rho=0.5, radiosity_emitter=0.8,
                          emitter_centre=(0.9, 0.0))
    # fully lit by both: outside both penumbrae (the second emitter's shadow spans
    # x in [-1.05, 0.0] by geometry; keep a margin) 
    s = 1.5 / 0.15
    lit1 = np.abs(p[:, :2]).max(axis=1) > 0.3 + 1e-6
    c2 = np.array([0.9, 0.0]) * (1 - s)
    lo2, hi2 = c2 - 0.25 * s + 0.0, c2 + 0.25 * s
    # a point is fully lit by emitter 2 iff the projected blocker misses it
    cc = p[:, :2] * (1 - s)
    lit2 = np.any((cc - 0.25 * s > np.array([1.1, 0.2])) | (cc + 0.25 * s < np.array([0.7, -0.2])), axis=1)
    both = lit1 & lit2
    assert both.sum() > 50
    got = sol.radiosity[v] @ LUMINANCE
    np.testing.assert_allclose(got[both], ex1[both] + ex2[both], rtol=1e-9)
    del lo2, hi2


def test_chin_feiner_and_area_driven_fragment_along_true_shadows():
    # a vertical fin whose plane (x = 0.05) cuts the source: Chin-Feiner splits the
    # source up front into two pieces, the area-driven traversal forks instead
    fin = [(0.05, -0.1, 0.6), (0.05, 0.1, 0.6), (0.05, 0.1, 0.9), (0.05, -0.1, 0.9)]
    scene = _sharp_scene(extra=(fin,))
    src = np.array(_square(0, 0, 0, 0.2, True), float)
    S = _sample_source(src, 10)
    T = scene.triangles[scene.face_emission[scene.triangle_face, 0] == 0]
    res = {}
    for method in ("chin_feiner", "area_driven"):
        r = shadow_fragments(scene, method, return_fragments=True)
        res[method] = r
        frags = r["fragments"]
        rng = np.random.default_rng(0)
        for poly, cls in frags[:: max(1, len(frags) // 30)]:
            c = poly.mean(axis=0)
            n = np.cross(poly[1] - poly[0], poly[2] - poly[0])
            if np.any((S - c) @ n <= 0):
                continue
            frac = np.mean([naive_occluded(scene.points, T, s, c - s, 1e-9, 1 - 1e-9) for s in S])
            if cls == LIT:
                assert frac == 0.0
            elif cls == UMBRA:
                assert frac == 1.0
        del rng
    assert res["chin_feiner"]["source_pieces"] == 2 and res["area_driven"]["source_pieces"] == 1
    assert res["area_driven"]["forks"] >= 1
    assert res["chin_feiner"]["output_polygons"] >= res["area_driven"]["output_polygons"]


def test_uniform_mesh_needs_ten_times_more_vertices():
    scene = _sharp_scene()
    # issue 5's target: the adaptive mesh reaches 0.1 % L1 with 10x fewer vertices than the
    # uniform one.  The bisection levels around 0.1 %, both solvers with exact penumbrae (the
    # default): 8,321 receiver vertices miss it, 16,641 reach it.  Adaptive at tolerance 7e-7,
    # with boundary splits (the default): about 1,300 vertices
    sol = solve_adaptive(scene, Settings(max_edge=0.5), options=AdaptiveOptions(tolerance=7e-7))
    err_a, nv_a = _l1(sol, scene, _exact_one)
    e1, n1 = _l1(solve(scene, Settings(max_edge=0.05)), scene, _exact_one)
    e2, n2 = _l1(solve(scene, Settings(max_edge=0.0354)), scene, _exact_one)
    assert e1 > 1e-3 and e2 < 1e-3
    assert err_a < 1e-3 and n2 >= 10 * nv_a, (err_a, nv_a, n2)


def test_adaptive_vertices_are_exact_in_the_penumbra(adaptive_sharp):
    # the light's shot clips each subsource exactly at penumbra vertices (penumbra "exact", the
    # default): the baked vertex values equal the closed form (tests/exact_penumbra.py) to rounding,
    # where the 89-sample fraction (penumbra "sampled") is visibly off
    scene, sol = adaptive_sharp

    def vertex_errors(s):
        v = np.unique(s.mesh.element_vertices[_receiver(s, scene)])
        ex = _exact_one(s.mesh.vertex_sample[v])
        got = s.radiosity[v] @ LUMINANCE
        lit = ex > 1e-3 * ex.max()
        return np.abs(got[lit] / ex[lit] - 1), ex

    err, ex = vertex_errors(sol)
    assert np.count_nonzero((ex > 0.02 * ex.max()) & (ex < 0.98 * ex.max())) > 50  # many penumbra vertices
    assert err.max() < 1e-6, err.max()
    sampled = solve(scene, Settings(max_edge=0.5, subdivision="adaptive", penumbra="sampled"))
    assert vertex_errors(sampled)[0].max() > 1e-3


def test_plane_hull_matches_qhull_on_random_planar_sets():
    """The cut face of a split volume is the 2D hull of its points in the
    cutting plane (kernels/shadow.plane_hull): the same corners as scipy's
    qhull on the in-plane coordinates, with repeats and collinear points."""
    from scipy.spatial import ConvexHull

    from radiosity_usd.kernels.shadow import plane_hull

    rng = np.random.default_rng(4)
    for trial in range(100):
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        u = np.cross(n, [1.0, 0.0, 0.0])
        u /= np.linalg.norm(u)
        v = np.cross(n, u)
        p2 = rng.normal(size=(int(rng.integers(3, 60)), 2))
        if trial % 3 == 0:
            p2 = np.concatenate([p2, p2[:5], 0.5 * (p2[:2] + p2[1:3])])  # repeats, points inside
        pts = np.ascontiguousarray(p2[:, :1] * u + p2[:, 1:] * v + 2.0 * n)
        got = plane_hull(pts, *n, 1e-12)
        want = ConvexHull(p2).vertices
        assert sorted(map(tuple, np.round(p2[got], 9))) == sorted(map(tuple, np.round(p2[want], 9)))
    # a square with points on its edges: only the four corners
    sq = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0.5, 0, 0], [1, 0.5, 0], [0.3, 0.4, 0]], float)
    assert sorted(plane_hull(sq, 0.0, 0.0, 1.0, 1e-9)) == [0, 1, 2, 3]


def _square_ff_quadrature(c, n, half, z, m=120):
    """Unoccluded form factor from points c (K, 3) with unit normals n (K, 3) to
    the square |x|, |y| <= half at height z facing +z (midpoint rule, m x m)."""
    g = (np.arange(m) + 0.5) / m * 2 * half - half
    qx, qy = [a.ravel() for a in np.meshgrid(g, g)]
    q = np.stack([qx, qy, np.full(qx.size, z)], axis=1)
    d = c[:, None, :] - q[None]  # source to point
    r2 = (d * d).sum(axis=2)
    cos_s = np.clip(d[..., 2], 0, None) / np.sqrt(r2)
    cos_r = np.clip(-(d * n[:, None, :]).sum(axis=2), 0, None) / np.sqrt(r2)
    return (cos_s * cos_r / (np.pi * r2)).sum(axis=1) * (2 * half) ** 2 / q.shape[0]


def test_form_factor_threshold_refines_until_every_element_is_below_it():
    """Thesis §6.4: with formFactorThreshold t (the gradient test switched off),
    receiving elements are split until their form factor from the source
    patch, F(S -> e) = F(c_e -> S) a_e / A_S, is at most t: checked against an
    independent quadrature of the point-to-square kernel.  Elements far from
    the source stay coarse."""
    from radiosity_usd.solve.adaptive import AdaptiveOptions, solve_adaptive

    half, zr, t = 0.1, 0.3, 0.01
    pts = np.array(_square(0, 0, 0, half, True) + _square(0, 0, zr, 1.0, False), float)
    scene = scene_from_polygons(pts, [[0, 1, 2, 3], [4, 5, 6, 7]], reflectance=[[0] * 3, [0.5] * 3],
                                emission=[[1 / math.pi] * 3, [0] * 3])
    off = AdaptiveOptions(tolerance=1e6)  # no gradient refinement
    base = dict(max_edge=0.5, subdivision="adaptive", max_shots=2)
    plain = solve_adaptive(scene, Settings(**base), options=off)
    sol = solve_adaptive(scene, Settings(form_factor_threshold=t, **base), options=off)
    m = sol.mesh
    rec = np.flatnonzero(m.element_face == 1)
    P = m.ref_points[m.vertex_point[m.element_vertices[rec]]]
    c = P.mean(axis=1)
    n = np.tile([0.0, 0.0, -1.0], (rec.size, 1))
    f = _square_ff_quadrature(c, n, half, 0.0) * m.element_area[rec] / (2 * half) ** 2
    big = m.element_area[rec] >= 2 * sol.stats["min_element_area"]
    assert f[big].max() <= t * (1 + 1e-3), f.max()
    assert f.max() > 0.3 * t  # split just until below t: bisection halves an element's share
    plain_areas = plain.mesh.element_area[plain.mesh.element_face == 1]
    assert m.n_elements > plain.mesh.n_elements
    assert m.element_area[rec].min() <= plain_areas.min() / 8  # three or more bisections under the source
    # far from the source the coarse elements stay
    far = np.linalg.norm(c[:, :2], axis=1) > 0.9
    assert m.element_area[rec][far].max() == pytest.approx(plain_areas.max(), rel=1e-12)
    with pytest.raises(Exception, match="form_factor_threshold"):
        solve(scene, Settings(form_factor_threshold=1.5, **base))


def test_boundary_splits_stay_conforming_on_the_chair():
    # the chair's tilted and non-axis-aligned faces, three shots (the light's boundary splits
    # first): no point inside another element's edge of its face, areas kept, every point on
    # its face's plane, and the smallest angle no worse than half the input's away from
    # contact lines
    from pathlib import Path

    from radiosity_usd.io.usd_reader import read_stage

    scene = read_stage(Path(__file__).resolve().parents[1] / "samples" / "chair_under_light.usda")
    sol = solve(scene, Settings(subdivision="adaptive", max_shots=3))
    m = sol.mesh
    P = m.ref_points
    tri = m.vertex_point[m.element_vertices]
    assert sol.stats["refinement_rounds"] > 0
    for f in np.unique(m.element_face):
        t = tri[m.element_face == f]
        e = np.unique(np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1), axis=0)
        A, D = P[e[:, 0]], P[e[:, 1]] - P[e[:, 0]]
        X = P[np.unique(t)]
        s = (X @ D.T - np.einsum("ek,ek->e", A, D)[None]) / np.einsum("ek,ek->e", D, D)[None]
        near = np.linalg.norm(A[None] + s[..., None] * D[None] - X[:, None], axis=2) < 1e-10
        assert not np.any((s > 1e-9) & (s < 1 - 1e-9) & near), f
        q = scene.points[scene.face_vertices[scene.face_offsets[f]:scene.face_offsets[f + 1]]]
        nrm = np.cross(q[1] - q[0], q[2] - q[0])
        nrm /= np.linalg.norm(nrm)
        assert np.all(np.abs((P[t].reshape(-1, 3) - q[0]) @ nrm) < 1e-12)
    side0 = m.element_side == 0
    fa = np.bincount(m.element_face[side0], weights=m.element_area[side0], minlength=scene.n_faces)
    t = scene.triangles
    a_in = 0.5 * np.linalg.norm(np.cross(scene.points[t[:, 1]] - scene.points[t[:, 0]],
                                         scene.points[t[:, 2]] - scene.points[t[:, 0]]), axis=1)
    ref = np.bincount(scene.triangle_face, weights=a_in, minlength=scene.n_faces)
    meshed = fa > 0
    np.testing.assert_allclose(fa[meshed], ref[meshed], rtol=1e-9)

    def smallest_angle(T):
        c = [np.einsum("ij,ij->i", T[:, (k + 1) % 3] - T[:, k], T[:, (k + 2) % 3] - T[:, k])
             / np.linalg.norm(T[:, (k + 1) % 3] - T[:, k], axis=1) / np.linalg.norm(T[:, (k + 2) % 3] - T[:, k], axis=1)
             for k in range(3)]
        return np.degrees(np.arccos(np.clip(np.max(c), -1, 1)))

    # away from contact lines (the chair's legs on the floor): the elements a contact line
    # cut have a corner the cut made (not an input point, not a split edge's point) and may
    # be thinner (radiosity_usd/contacts.py)
    made_by_cut = (m.ref_parents[:, 0] < 0) & (np.arange(P.shape[0]) >= scene.points.shape[0])
    assert made_by_cut.any()
    away = ~made_by_cut[tri].any(axis=1)
    assert smallest_angle(P[tri[away]]) >= 0.5 * smallest_angle(scene.points[t])
    assert smallest_angle(P[tri]) > 0.5
