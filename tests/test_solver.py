"""The progressive solver against analytic answers and an independent dense solve."""

from __future__ import annotations

import math

import numpy as np
import pytest

from naive import naive_occluded
from radiosity_usd.formfactors import analytic
from radiosity_usd.scene import scene_from_polygons
from radiosity_usd.settings import Settings
from radiosity_usd.solve import solve

BOX = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], float)
INWARD = [[0, 1, 2, 3], [4, 7, 6, 5], [0, 4, 5, 1], [1, 5, 6, 2], [2, 6, 7, 3], [3, 7, 4, 0]]


def box_scene(size=(1.0, 1.0, 1.0), rho=0.5, le=1.0, **kw):
    return scene_from_polygons(BOX * np.asarray(size), INWARD, reflectance=rho, emission=le, **kw)


@pytest.mark.parametrize("size", [(1.0, 1.0, 1.0), (2.0, 0.7, 1.3)])
def test_furnace_box_gives_pi_le_over_one_minus_rho(size):
    rho, le = 0.5, 1.0
    sol = solve(box_scene(size, rho, le), Settings(max_edge=0.2, tolerance=1e-5))
    expected = math.pi * le / (1 - rho)
    b = sol.radiosity[sol.mesh.vertex_receiver]
    assert b.shape[0] == sol.mesh.n_vertices > 100
    assert np.max(np.abs(b / expected - 1)) < 5e-3
    assert sol.stats["residual"] < 1e-5


def parallel_squares(distance=1.0):
    pts = np.array(
        [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, distance], [1, 0, distance], [1, 1, distance], [0, 1, distance]],
        float,
    )
    faces = [[0, 1, 2, 3], [4, 7, 6, 5]]  # receiver faces up, emitter faces down
    # emitter E = pi * L_e = 1, black; receiver rho = 0.5
    return scene_from_polygons(
        pts, faces, reflectance=[[0.5] * 3, [0.0] * 3], emission=[[0.0] * 3, [1 / math.pi] * 3]
    )


def test_parallel_squares_point_and_area_averaged_form_factor():
    sol = solve(parallel_squares(), Settings(max_edge=0.05, tolerance=1e-9))
    m = sol.mesh
    recv = (m.vertex_face == 0) & m.vertex_receiver
    pos = m.ref_points[m.vertex_point]
    f_vertex = sol.radiosity[:, 1] / 0.5  # B = rho * F * E with E = 1
    centre = np.nonzero(recv & np.all(np.abs(pos[:, :2] - 0.5) < 1e-12, axis=1))[0]
    assert centre.size == 1
    x = 0.5
    closed = 4 * (2 * x / math.sqrt(1 + x * x) * math.atan(x / math.sqrt(1 + x * x))) / (2 * math.pi)
    assert f_vertex[centre[0]] == pytest.approx(closed, rel=1e-9)
    # area average of the linear interpolant over the receiver = Howell's 0.19982
    el = m.element_face == 0
    avg = np.sum(m.element_area[el] * f_vertex[m.element_vertices[el]].mean(axis=1)) / m.element_area[el].sum()
    assert avg == pytest.approx(0.19982, rel=1e-2)


def blocker_room():
    """A floor, an emitter above it and a blocker between them, plus a tilted wall."""
    pts = np.array(
        [
            [0, 0, 0], [2, 0, 0], [2, 2, 0], [0, 2, 0],  # floor, faces up
            [0.7, 0.7, 1.5], [1.3, 0.7, 1.5], [1.3, 1.3, 1.5], [0.7, 1.3, 1.5],  # emitter, faces down
            [0.6, 0.8, 0.7], [1.2, 0.8, 0.7], [1.2, 1.4, 0.8], [0.6, 1.4, 0.8],  # blocker
            [0, 0, 0], [0, 2, 0], [0.2, 2, 1.5], [0.2, 0, 1.5],  # wall leaning in, faces +x
        ],
        float,
    )
    faces = [[0, 1, 2, 3], [4, 7, 6, 5], [8, 11, 10, 9], [12, 13, 14, 15]]
    rho = [[0.6, 0.5, 0.4], [0.3, 0.3, 0.3], [0.8, 0.2, 0.2], [0.5, 0.7, 0.5]]
    le = [[0, 0, 0], [3.0, 2.5, 2.0], [0, 0, 0], [0, 0, 0]]
    return scene_from_polygons(pts, faces, reflectance=rho, emission=le, double_sided=[False, False, True, False])


def visible_pairs(scene, m, eps):
    """Every (element, its leaf node, receiving vertex) with the vertex in front of the
    leaf and the leaf's centre seen from the vertex's sample point (a naive ray test)."""
    pos = m.vertex_sample
    for e, node in enumerate(np.nonzero(m.node_child_count == 0)[0]):
        c = m.node_centroid[node]
        for v in np.nonzero(m.vertex_receiver)[0]:
            d = pos[v] - c
            if m.node_normal[node] @ d <= eps:
                continue
            dist = np.linalg.norm(d)
            if not naive_occluded(scene.points, scene.triangles, c, d, eps / dist, 1 - eps / dist):
                yield e, node, v


def test_converged_solution_equals_dense_solve_with_the_same_form_factors(monkeypatch):
    from radiosity_usd.solve import hybrid

    # every leaf uniform at its mean (the thesis' model; the linear fields: the next test)
    monkeypatch.setattr(hybrid, "leaf_linear_field", lambda *a: a[-1].fill(0.0))
    scene = blocker_room()
    # subsources = elements: no power or length grouping; one centre ray per pair, as K below
    # (penumbra "off"; the exact penumbra clip is checked in tests/test_shadow_clip.py)
    settings = Settings(max_edge=0.6, tolerance=1e-13, max_subsource_edge=1e-9, penumbra="off")
    sol = solve(scene, settings)
    m = sol.mesh
    V, E = m.n_vertices, m.n_elements
    assert 40 < V < 400 and E < 600
    pos = m.vertex_sample
    K = np.zeros((V, E))
    for e, node, v in visible_pairs(scene, m, sol.settings.ray_epsilon):
        K[v, e] = analytic(pos[v][None], m.vertex_normal[v][None], m.node_points[node])[0]
    P = np.zeros((E, V))
    for e in range(E):
        P[e, m.element_vertices[e]] += 1 / 3
    for ch in range(3):
        rho = m.vertex_reflectance[:, ch]
        A = np.eye(V) - rho[:, None] * (K @ P)
        rhs = rho * (K @ m.element_emission[:, ch])
        R = np.linalg.solve(A, rhs)
        B = m.vertex_emission[:, ch] + R
        got = sol.radiosity[:, ch]
        scale = np.abs(B).max()
        assert np.max(np.abs(got - B)) <= 1e-6 * scale
        assert np.count_nonzero(R > 1e-3 * scale) > V // 3  # the scene is really lit


def test_converged_linear_leaves_equal_a_dense_solve_with_the_same_weights(monkeypatch):
    """The elements' linear fields (kernels/shoot.linear_leaf_weights): with every leaf
    taken linear within 2 normalised distances, the progressive solver's answer is the
    dense solve of R = rho W (E + C R), W the per-corner weights (the same kernel's, itself
    checked against a quadrature in tests/test_near_field.py) and C each corner's vertex:
    the corners' bookkeeping, the recorded rows and the gathering add up."""
    from radiosity_usd.kernels.shoot import linear_leaf_weights
    from radiosity_usd.solve import hybrid

    lin = 4.0

    def every_leaf(ns, ne, child_count, leaf_start, node_u, corners, lum, error, min_near, max_near, out):
        out[ns:ne] = np.where(child_count[ns:ne] == 0, lin, 0.0)

    monkeypatch.setattr(hybrid, "leaf_linear_field", every_leaf)
    scene = blocker_room()
    settings = Settings(max_edge=0.6, tolerance=1e-13, max_subsource_edge=1e-9, penumbra="off")
    sol = solve(scene, settings)
    assert sol.stats["repeated_shots"] > 0  # recorded rows were repeated
    m = sol.mesh
    V, E = m.n_vertices, m.n_elements
    pos = m.vertex_sample
    W = np.zeros((V, E, 3))
    g = np.zeros(3)
    poly, work = np.zeros((3, 3)), np.zeros((8, 3))
    n_linear = 0
    for e, node, v in visible_pairs(scene, m, sol.settings.ray_epsilon):
        d = pos[v] - m.node_centroid[node]
        if d @ d < lin * m.node_area[node]:
            linear_leaf_weights(m.node_points, node, m.node_area[node], lin, *pos[v], *m.vertex_normal[v],
                                poly, work, g)
            W[v, e] = g
            n_linear += g.sum() > 0
        else:
            W[v, e] = analytic(pos[v][None], m.vertex_normal[v][None], m.node_points[node])[0] / 3
    assert n_linear > 50
    C = np.zeros((E, 3, V))
    C[np.arange(E)[:, None], np.arange(3)[None, :], m.element_vertices] = 1.0
    K = W.reshape(V, 3 * E) @ C.reshape(3 * E, V)
    for ch in range(3):
        rho = m.vertex_reflectance[:, ch]
        A = np.eye(V) - rho[:, None] * K
        rhs = rho * (W.sum(axis=2) @ m.element_emission[:, ch])
        R = np.linalg.solve(A, rhs)
        B = m.vertex_emission[:, ch] + R
        scale = np.abs(B).max()
        assert np.max(np.abs(sol.radiosity[:, ch] - B)) <= 1e-6 * scale


def test_no_shot_makes_radiosity_negative_and_energy_is_bounded():
    scene = blocker_room()
    sol = solve(scene, Settings(max_edge=0.3, tolerance=1e-6))
    assert np.all(np.isfinite(sol.radiosity)) and np.all(sol.radiosity >= 0)
    # reflected power cannot exceed emitted * rho_max / (1 - rho_max)
    m = sol.mesh
    refl = sol.radiosity - m.vertex_emission
    power = np.sum(m.element_area[:, None] * refl[m.element_vertices].mean(axis=1), axis=0)
    emitted = np.sum(m.element_area[:, None] * m.element_emission, axis=0)
    rmax = scene.face_reflectance.max(axis=0)
    assert np.all(power <= emitted * rmax / (1 - rmax) + 1e-12)


def test_shadow_of_blocker_is_dark_and_open_floor_is_lit():
    scene = blocker_room()
    sol = solve(scene, Settings(max_edge=0.1, tolerance=1e-3))
    m = sol.mesh
    pos = m.ref_points[m.vertex_point]
    floor = (m.vertex_face == 0) & m.vertex_receiver
    under = floor & (np.abs(pos[:, 0] - 0.95) < 0.05) & (np.abs(pos[:, 1] - 1.1) < 0.05)
    open_ = floor & (np.abs(pos[:, 0] - 1.8) < 0.1) & (np.abs(pos[:, 1] - 1.0) < 0.1)
    assert under.any() and open_.any()
    assert sol.radiosity[under, 1].max() < 0.5 * sol.radiosity[open_, 1].min()


def test_vertex_on_floor_of_closed_box_is_not_shadowed_by_the_wall_it_touches():
    # only the ceiling emits; every floor vertex, including those on the wall edges, is lit
    scene = box_scene(rho=0.0, le=0.0)
    scene.face_emission[1] = 1.0
    scene.face_reflectance[:] = 0.0
    scene.face_reflectance[0] = 0.5
    sol = solve(scene, Settings(max_edge=0.125, tolerance=1e-9))
    m = sol.mesh
    floor = (m.vertex_face == 0) & m.vertex_receiver
    pos = m.vertex_sample[floor]
    b = sol.radiosity[floor, 0]
    # the unoccluded analytic value at each floor vertex
    ceiling = BOX[[4, 7, 6, 5]]
    f = analytic(pos, np.tile([0.0, 0.0, 1.0], (pos.shape[0], 1)), ceiling)
    np.testing.assert_allclose(b, 0.5 * math.pi * f, rtol=1e-9)


def test_subsources_respect_the_aspect_and_power_guidelines():
    # a 1:3 emitter: the cut must hold no subsource more elongated than a 2:1 rectangle's
    # halves (L^2 / 2A <= 2.5) nor carrying more than 5 % of the emitted power (thesis §3.4)
    from radiosity_usd.kernels.shoot import node_unshot, select_subsources
    from radiosity_usd.meshing import LUMINANCE, build_receiver_mesh

    pts = np.array([[0, 0, 1], [3, 0, 1], [3, 1, 1], [0, 1, 1], [-1, -1, 0], [4, -1, 0], [4, 2, 0], [-1, 2, 0]], float)
    scene = scene_from_polygons(pts, [[0, 3, 2, 1], [4, 5, 6, 7]], reflectance=[[0.0] * 3, [0.5] * 3],
                                emission=[[1.0] * 3, [0.0] * 3])
    m = build_receiver_mesh(scene, 0.05)
    U = m.element_emission.copy()
    nu = np.zeros((m.node_area.shape[0], 3))
    p = int(np.nonzero(m.patch_face == 0)[0][0])
    node_unshot(int(m.patch_node_start[p]), int(m.patch_node_stop[p]), m.node_leaf_start, m.node_leaf_stop,
                m.element_area, U, m.node_area, nu)
    emitted = float(np.sum(m.element_area * (U @ LUMINANCE)))
    out = np.empty(m.node_area.shape[0], np.int32)
    k = select_subsources(m.patch_roots[p], m.node_area, m.node_edge, nu, m.node_child_start, m.node_child_count,
                          m.node_children, LUMINANCE, 0.05 * emitted, 1e9, out)
    cut = out[:k]
    assert k >= 20
    assert np.isclose(m.node_area[cut].sum(), 3.0)  # the cut tiles the source
    # every subsource is within the guidelines, or an element that cannot be split further
    # (longest-edge bisection keeps a thin triangle's shape: elements of thin inputs stay thin)
    aspect = m.node_edge[cut] ** 2 / (2 * m.node_area[cut])
    inner = m.node_child_count[cut] > 0
    assert inner.any() and np.all(aspect[inner] <= 2.5 + 1e-9)
    assert np.max(m.node_area[cut] * (nu[cut] @ LUMINANCE)) <= 0.05 * emitted * (1 + 1e-9)


def test_patch_roots_are_the_nodes_no_node_of_the_patch_has_as_a_child():
    """meshing._roots_in_ranges finds the roots from the subtree sizes; here they are
    found from the child lists instead, on a mesh whose faces are cut by contact lines
    (a block on a floor, the block's pieces are children of its elements)."""
    from radiosity_usd.meshing import build_receiver_mesh
    from radiosity_usd.scenes.shadow_scenes import _box_faces

    quads = [[(0, 0, 0), (1.3, 0, 0), (1.3, 1.1, 0), (0, 1.1, 0)]] + _box_faces((0.3, 0.4, 0.0), (0.7, 0.9, 0.4))
    scene = scene_from_polygons(np.array([p for q in quads for p in q], float),
                                [[4 * k, 4 * k + 1, 4 * k + 2, 4 * k + 3] for k in range(len(quads))])
    m = build_receiver_mesh(scene, 0.15)
    assert m.element_hidden.any()
    for p in range(len(m.patch_roots)):
        s, e = int(m.patch_node_start[p]), int(m.patch_node_stop[p])
        kids = set()
        for n in range(s, e):
            c0 = int(m.node_child_start[n])
            kids.update(m.node_children[c0:c0 + int(m.node_child_count[n])].tolist())
        assert m.patch_roots[p].tolist() == [n for n in range(s, e) if n not in kids]
