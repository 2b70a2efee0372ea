"""Two-level shooting (radiosity_usd/solve/twolevel.py) and power-centred visibility rays."""

from __future__ import annotations

import math

import numpy as np
import pytest

from radiosity_usd.kernels.shoot import node_ray_origins
from radiosity_usd.meshing import LUMINANCE, build_nested_meshes, build_receiver_mesh
from radiosity_usd.scene import scene_from_polygons
from radiosity_usd.accel import build_occluders
from radiosity_usd.settings import Settings, two_level
from radiosity_usd.solve import solve
from radiosity_usd.solve.hybrid import shoot_progressive
from radiosity_usd.solve.twolevel import (coarse_corner_unshot, coarse_elements, interpolate, interpolation,
                                          light_schedule, transfer_unshot)
from test_solver import blocker_room, box_scene


def nested(scene, coarse_edge, max_edge):
    coarse, fine, parent = build_nested_meshes(scene, coarse_edge, max_edge)
    return coarse, fine, coarse_elements(fine, coarse, parent)


def _barycentric(tri, p):
    """(n, 3) barycentric coordinates of points p (n, 3) in triangles tri (n, 3, 3),
    unclamped, and the points' distances from the triangles' planes."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    n = np.cross(b - a, c - a)
    nn = np.einsum("ij,ij->i", n, n)
    l0 = np.einsum("ij,ij->i", np.cross(c - b, p - b), n) / nn
    l1 = np.einsum("ij,ij->i", np.cross(a - c, p - c), n) / nn
    return np.stack([l0, l1, 1 - l0 - l1], axis=1), np.abs(np.einsum("ij,ij->i", p - a, n)) / np.sqrt(nn)


def test_every_fine_element_lies_inside_its_coarse_element():
    coarse, fine, cmap = nested(blocker_room(), 0.5, 0.12)
    assert fine.n_elements > 8 * coarse.n_elements
    assert np.array_equal(fine.element_face, coarse.element_face[cmap])
    assert np.array_equal(fine.element_side, coarse.element_side[cmap])
    # the fine areas add up to each coarse element's area
    area = np.bincount(cmap, weights=fine.element_area, minlength=coarse.n_elements)
    assert np.allclose(area, coarse.element_area, rtol=1e-12)
    # every fine corner has barycentric coordinates in [0, 1] in its coarse triangle
    tri = coarse.ref_points[coarse.vertex_point[coarse.element_vertices[cmap]]]
    for k in range(3):
        lam, off_plane = _barycentric(tri, fine.ref_points[fine.vertex_point[fine.element_vertices[:, k]]])
        assert lam.min() > -1e-9
        # and lies on its plane
        assert off_plane.max() < 1e-12


def test_interpolation_reproduces_linear_fields_and_is_continuous():
    coarse, fine, cmap = nested(blocker_room(), 0.5, 0.1)
    idx, w = interpolation(fine, coarse, cmap)
    rng = np.random.default_rng(3)
    g = rng.normal(size=(3, 3))
    cp = coarse.ref_points[coarse.vertex_point]
    fp = fine.ref_points[fine.vertex_point]
    got = interpolate(idx, w, cp @ g + 0.7)
    assert np.max(np.abs(got - (fp @ g + 0.7))) < 1e-12
    # a non-linear field: a fine vertex shared by elements of two coarse elements
    # gets the same value from either
    f = np.sin(3 * cp).sum(axis=1)[:, None] * np.ones(3)
    tri = coarse.ref_points[coarse.vertex_point[coarse.element_vertices[cmap]]]
    for k in range(3):
        v = fine.element_vertices[:, k]
        lam, _ = _barycentric(tri, fp[v])
        each = np.einsum("vk,vkc->vc", lam, f[coarse.element_vertices[cmap]])
        assert np.max(np.abs(each - interpolate(idx, w, f)[v])) < 1e-9


def test_unshot_transfer_keeps_each_coarse_element_power():
    coarse, fine, cmap = nested(blocker_room(), 0.5, 0.12)
    rng = np.random.default_rng(5)
    u = rng.uniform(0, 2, size=(fine.n_elements, 3))
    uc = transfer_unshot(fine, coarse, cmap, u)
    for ch in range(3):
        want = np.bincount(cmap, weights=fine.element_area * u[:, ch], minlength=coarse.n_elements)
        assert np.allclose(coarse.element_area * uc[:, ch], want, rtol=1e-12)
    # a uniform field stays uniform
    assert np.allclose(transfer_unshot(fine, coarse, cmap, np.ones((fine.n_elements, 3))), 1.0)


def test_two_level_is_only_used_when_the_coarse_mesh_is_coarser():
    scene = blocker_room()
    s = Settings().resolved(scene)
    assert s.indirect_max_edge == pytest.approx(scene.scene_diagonal() / 32)
    assert not two_level(s)  # the default bake is one-level
    assert two_level(Settings(max_edge=s.max_edge / 2).resolved(scene))
    assert not two_level(Settings(max_edge=s.max_edge / 2, indirect_max_edge=s.max_edge / 2).resolved(scene))
    assert not two_level(Settings(max_edge=s.max_edge / 2, subdivision="adaptive").resolved(scene))


def test_furnace_box_two_level_gives_pi_le_over_one_minus_rho():
    rho, le = 0.5, 1.0
    sol = solve(box_scene((1.0, 1.0, 1.0), rho, le), Settings(max_edge=0.1, indirect_max_edge=0.4, tolerance=1e-5))
    assert sol.stats["two_level"] and sol.stats["coarse_vertices"] * 8 < sol.mesh.n_vertices
    b = sol.radiosity[sol.mesh.vertex_receiver]
    assert np.max(np.abs(b / (math.pi * le / (1 - rho)) - 1)) < 5e-3
    assert sol.stats["residual"] < 1e-5


def test_without_reflection_two_level_is_the_one_level_answer():
    # black receivers: all the light is direct, received on the fine mesh in both
    scene = blocker_room()
    scene.face_reflectance[:] = 0.0
    one = solve(scene, Settings(max_edge=0.15, indirect_max_edge=0.15))
    two = solve(scene, Settings(max_edge=0.15, indirect_max_edge=0.6))
    assert "two_level" not in one.stats and two.stats["two_level"]
    assert two.stats["coarse_shots"] == 0
    assert one.mesh.n_vertices == two.mesh.n_vertices
    # the same points (nested refinement may order them differently)
    ka = np.lexsort(np.c_[one.mesh.vertex_sample, one.mesh.vertex_normal].T)
    kb = np.lexsort(np.c_[two.mesh.vertex_sample, two.mesh.vertex_normal].T)
    assert np.allclose(one.mesh.vertex_sample[ka], two.mesh.vertex_sample[kb], atol=1e-12)
    assert np.allclose(one.radiosity[ka], two.radiosity[kb], rtol=1e-12, atol=1e-12)
    assert one.radiosity.max() > 1.0


def _vertex_areas(mesh):
    va = np.zeros(mesh.n_vertices)
    np.add.at(va, mesh.element_vertices.ravel(), np.repeat(mesh.element_area / 3, 3))
    return va


def test_two_level_stays_close_to_the_one_level_bake_of_the_same_mesh():
    scene = blocker_room()
    coarse, fine, parent = build_nested_meshes(scene, 0.4, 0.1)
    bsp = build_occluders(scene)
    settings = Settings(max_edge=0.1, indirect_max_edge=0.4, tolerance=1e-6).resolved(scene)
    ref, _ = shoot_progressive(fine, bsp, settings)
    sol = solve(scene, settings)
    assert sol.mesh.n_vertices == fine.n_vertices
    assert np.array_equal(sol.mesh.vertex_sample, fine.vertex_sample)
    va = _vertex_areas(fine)
    lum_ref = ref @ LUMINANCE
    err = np.sum(va * np.abs(sol.radiosity @ LUMINANCE - lum_ref)) / np.sum(va * lum_ref)
    # the bounced light is a third of the total here; its interpolation costs well under 1 %
    indirect = ref - fine.vertex_emission
    assert err < 0.01
    assert sol.stats["coarse_shots"] > 10 * sol.stats["direct_shots"]
    assert np.sum(va * (indirect @ LUMINANCE)) > 0.05 * np.sum(va * lum_ref)


def test_light_schedule_lists_the_emitting_patches_brightest_first():
    scene = blocker_room()
    mesh = build_receiver_mesh(scene, 0.5)
    sched = light_schedule(mesh)
    assert sched.tolist() == [int(np.nonzero(mesh.patch_face == 1)[0][0])]


def test_ray_origins_are_the_power_centroids():
    mesh = build_receiver_mesh(blocker_room(), 0.3)
    rng = np.random.default_rng(1)
    u = rng.uniform(0, 1, size=(mesh.n_elements, 3))
    u[rng.uniform(size=mesh.n_elements) < 0.3] = 0.0
    leaf = mesh.node_child_count == 0
    cen = np.empty((mesh.n_elements, 3))
    cen[mesh.node_leaf_start[leaf]] = mesh.node_centroid[leaf]
    out = np.zeros_like(mesh.node_centroid)
    N = mesh.node_area.shape[0]
    node_ray_origins(0, N, mesh.node_leaf_start, mesh.node_leaf_stop, mesh.element_area, u, cen, LUMINANCE,
                     mesh.node_centroid, out)
    for n in range(N):
        e = np.arange(mesh.node_leaf_start[n], mesh.node_leaf_stop[n])
        wt = mesh.element_area[e] * (u[e] @ LUMINANCE)
        want = (wt @ cen[e]) / wt.sum() if wt.sum() > 0 else mesh.node_centroid[n]
        assert np.allclose(out[n], want, atol=1e-12)
        # on the node's plane
        assert abs((out[n] - mesh.node_centroid[n]) @ mesh.node_normal[n]) < 1e-12


def half_covered_floor():
    """A lit 2 x 2 m floor with a 1 m wide block standing on its left half: the
    floor under the block is dark, and a wall beside it receives the floor's light."""
    pts = [[0, 0, 0], [2, 0, 0], [2, 2, 0], [0, 2, 0]]  # floor, up
    faces = [[0, 1, 2, 3]]
    # block 0..1 x 0..2 x 0..0.3 (top and the side facing +x)
    b = len(pts)
    pts += [[0, 0, 0.3], [1, 0, 0.3], [1, 2, 0.3], [0, 2, 0.3], [1, 0, 0], [1, 2, 0]]
    faces += [[b, b + 1, b + 2, b + 3], [b + 1, b + 4, b + 5, b + 2]]
    # light above, facing down
    e = len(pts)
    pts += [[0.5, 0.5, 3], [1.5, 0.5, 3], [1.5, 1.5, 3], [0.5, 1.5, 3]]
    faces += [[e, e + 3, e + 2, e + 1]]
    # a receiving wall at x = 2, facing -x, from z = 0.05 up
    w = len(pts)
    pts += [[2.0, 0, 0.05], [2.0, 2, 0.05], [2.0, 2, 2.0], [2.0, 0, 2.0]]
    faces += [[w, w + 3, w + 2, w + 1]]
    rho = [[0.8] * 3, [0.0] * 3, [0.0] * 3, [0.0] * 3, [0.5] * 3]
    le = [[0] * 3, [0] * 3, [0] * 3, [5.0] * 3, [0] * 3]
    return scene_from_polygons(np.array(pts, float), faces, reflectance=rho, emission=le)


@pytest.mark.parametrize("origin", ["power", "centroid"])
def test_large_subsources_of_a_half_covered_floor(origin):
    """What the wall gets from the floor's shot with one subsource per floor
    triangle, against subsources as small as the elements (the light's shot
    before it is the same).  One floor triangle has its centroid under the
    block: from the area centroid its ray is blocked and its lit part's light is
    lost; from the power centroid it is kept.  The near fields of the varying floor
    (kernels/shoot.node_near_field) now split that triangle for the wall's nearby
    vertices, so the area centroid loses little too."""
    scene = half_covered_floor()
    mesh = build_receiver_mesh(scene, 0.1)
    bsp = build_occluders(scene)
    fine = Settings(max_edge=0.1, max_subsource_edge=1e-9, tolerance=1e-9, penumbra="off").resolved(scene)
    light = int(np.nonzero(mesh.patch_face == 3)[0][0])
    floor = int(np.nonzero(mesh.patch_face == 0)[0][0])
    lit = mesh.element_emission.copy()
    shoot_progressive(mesh, bsp, fine, unshot=lit, schedule=[light])
    wall = mesh.vertex_face == 4
    got = {}
    for sub in (1e-9, 10.0):
        s = Settings(max_edge=0.1, max_subsource_edge=sub, max_subsource_power=1.0, tolerance=1e-9,
                     penumbra="off").resolved(scene)
        b, st = shoot_progressive(mesh, bsp, s, unshot=lit.copy(), schedule=[floor], ray_origin=origin)
        assert st["shots"] == 1
        if sub == 10.0:
            assert st["subsources"] == 2
        got[sub] = float(np.sum(b[wall] @ LUMINANCE))
    assert got[1e-9] > 0
    rel = got[10.0] / got[1e-9] - 1.0
    # measured: -1.1 % from the power centroid; from the area centroid -21.5 % before the
    # near field followed the radiosity's variation (kernels/shoot.node_near_field), -0.8 %
    # since: the half-lit node varies, so the wall's vertices near it split it
    assert abs(rel) < 0.03


def test_exact_penumbrae_make_the_lights_cut_nearly_irrelevant():
    """Why a two-level bake's lights' shots may take the coarse subsources: with exact
    penumbrae the blocker room's direct light barely moves from 1,024 subsources to 16,
    nor to 2: the rays to the light's corners find the penumbra vertices whose
    subsource centres agree (with 2 subsources and centre rays alone, L1 4.4e-3)."""
    from radiosity_usd.solve.twolevel import LIGHT_SUBSOURCES, coarse_subsource_edge, direct_shots

    scene = blocker_room()
    mesh = build_receiver_mesh(scene, 0.05)
    bsp = build_occluders(scene)
    va = _vertex_areas(mesh)

    def direct(sub, n=1):
        s = Settings(max_edge=0.05, max_subsource_edge=sub, max_subsource_power=1.0).resolved(scene)
        b, st = shoot_progressive(mesh, bsp, s, unshot=mesh.element_emission.copy(), schedule=light_schedule(mesh),
                                  min_subsources=n)
        return b @ LUMINANCE, st["subsources"]

    fine, k_fine = direct(0.02)
    two, k_two = direct(4.0)
    cut, k_cut = direct(4.0, LIGHT_SUBSOURCES)
    assert k_fine == 1024 and k_two == 2 and LIGHT_SUBSOURCES <= k_cut <= 2 * LIGHT_SUBSOURCES

    def l1(x):
        return np.sum(va * np.abs(x - fine)) / np.sum(va * fine)

    # measured: 2 subsources 2e-16, 16 subsources 3.3e-6
    assert l1(two) < 2e-5
    assert l1(cut) < 2e-5
    # without the exact clip the cut matters, and direct_shots keeps the fine one
    off = Settings(max_edge=0.05, penumbra="off").resolved(scene)
    assert direct_shots(off) == (off, 1)
    exact = Settings(max_edge=0.05).resolved(scene)
    dset, n = direct_shots(exact)
    assert n == LIGHT_SUBSOURCES
    assert dset.max_subsource_edge == coarse_subsource_edge(exact) > exact.max_subsource_edge


def test_a_scene_that_emits_nothing_builds_no_occluder_tree():
    scene = blocker_room()
    assert build_occluders(scene).v0.shape[0] > 0
    scene.face_emission[:] = 0.0
    assert build_occluders(scene).v0.shape[0] == 0
    sol = solve(scene, Settings(max_edge=0.3))
    assert sol.stats["occluder_triangles"] == 0 and sol.stats["shots"] == 0
    assert np.all(sol.radiosity == 0.0)


def test_coarse_corners_carry_a_linear_field_exactly_and_keep_the_power():
    """Fine vertices holding a linear field g(x) (positive): the fine elements' unshot is
    the field at their centroids, summed into the coarse elements (transfer_unshot), and
    the coarse corners get g at the corners themselves, so their mean is the transferred
    value to rounding; where the field would make a corner negative, the corner is 0
    and the mean still the transferred value."""
    coarse, fine, cmap = nested(blocker_room(), 0.5, 0.12)
    g = np.array([[0.3, -0.2, 0.1], [0.5, 0.4, -0.3], [0.1, 0.2, 0.6]])
    fp = fine.ref_points[fine.vertex_point]
    field = 2.0 + fp @ g  # (V_f, 3) positive over the room
    assert field.min() > 0
    unshot_f = field[fine.element_vertices].mean(axis=1)  # a linear field's element mean
    unshot_c = transfer_unshot(fine, coarse, cmap, unshot_f)
    corner = coarse_corner_unshot(fine, coarse, cmap, field, unshot_c)
    cp = coarse.ref_points[coarse.vertex_point[coarse.element_vertices]]
    assert np.allclose(corner, 2.0 + cp @ g, rtol=1e-9, atol=1e-12)
    assert np.allclose(corner.mean(axis=1), unshot_c, rtol=1e-12, atol=1e-14)
    # a field of large slope: corners clamped at 0, mean kept
    steep = np.maximum(field - 2.3, 0.0) * 5
    unshot_f = steep[fine.element_vertices].mean(axis=1)
    unshot_c = transfer_unshot(fine, coarse, cmap, unshot_f)
    corner = coarse_corner_unshot(fine, coarse, cmap, steep, unshot_c)
    assert corner.min() >= -1e-15
    assert np.allclose(corner.mean(axis=1), unshot_c, rtol=1e-12, atol=1e-14)
    assert np.any(np.ptp(corner, axis=1) > 0.1)  # still a field, not the mean

