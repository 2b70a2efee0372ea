"""The near field of a shooter whose radiosity varies (kernels/shoot.node_near_field).

A wall lit from above is dark at the floor line and bright at the top.  A floor vertex
near the wall that received a node of the wall whole would get the node's mean, far too
bright for a point next to its dark edge.  The shots split such nodes farther out, so
that what a vertex receives is, within NEAR_FIELD_ERROR, what the elements give one by
one; and the elements' field converges to the wall's linear field as they shrink.  The
reference for the field is independent of the solver: the irradiance from a wall of
radiosity B(z) = z, in closed form along the wall and Gauss-Legendre up it.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from radiosity_usd.accel import build_occluders
from radiosity_usd.formfactors import analytic
from radiosity_usd.meshing import build_receiver_mesh
from radiosity_usd.scene import scene_from_polygons
from radiosity_usd.settings import Settings
from radiosity_usd.solve.hybrid import shoot_progressive

RHO = 0.5


def wall_on_floor():
    """A 1 x 1 m floor (z = 0, up) and a 1 x 1 m wall standing on its edge y = 0 (facing +y)."""
    pts = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1]], float)
    faces = [[0, 1, 2, 3], [0, 4, 5, 1]]
    return scene_from_polygons(pts, faces, reflectance=[[RHO] * 3, [0.0] * 3])


def linear_wall_irradiance(x0: float, y0: float, n: int = 400) -> float:
    """(1/pi) x the integral over the wall of B(q) cos(p) cos(q) / r^2 for the floor point
    (x0, y0, 0), normal +z, with B(x, 0, z) = z: (y0 / pi) int int z^2 / r^4 dx dz, the x
    integral in closed form, the z integral by n-point Gauss-Legendre on [0, 1]."""
    t, w = np.polynomial.legendre.leggauss(n)
    z = 0.5 * (t + 1.0)
    c2 = y0 * y0 + z * z
    c = np.sqrt(c2)

    def prim(u):  # antiderivative of 1 / (u^2 + c^2)^2
        return u / (2 * c2 * (u * u + c2)) + np.arctan(u / c) / (2 * c2 * c)

    inner = prim(1.0 - x0) - prim(-x0)
    return float(y0 / math.pi * np.sum(0.5 * w * z * z * inner))


def shoot_linear_wall(max_edge: float):
    """The floor's received radiosity from one shot of the wall with B(z) = z on its
    elements (their means), and the element-by-element sum (every element exact, at its mean)."""
    scene = wall_on_floor()
    settings = Settings(max_edge=max_edge, penumbra="off").resolved(scene)
    mesh = build_receiver_mesh(scene, settings.max_edge, crease_angle_deg=settings.crease_angle,
                               max_subsource_power=settings.max_subsource_power)
    pos = mesh.ref_points[mesh.vertex_point]
    wall = mesh.element_face == 1
    unshot = np.zeros((mesh.n_elements, 3))
    unshot[wall] = pos[mesh.element_vertices[wall], 2].mean(axis=1)[:, None]  # B = z, element means
    p = int(np.nonzero(mesh.patch_face == 1)[0][0])
    rad, _ = shoot_progressive(mesh, build_occluders(scene), settings, unshot=unshot.copy(), schedule=[p],
                               shot_rows_bytes=0)
    floor = np.nonzero((mesh.vertex_face == 0) & mesh.vertex_receiver)[0]
    q, nrm = mesh.vertex_sample[floor], mesh.vertex_normal[floor]
    each = np.zeros(floor.size)
    for e in np.nonzero(wall)[0]:
        tri = pos[mesh.element_vertices[e]]
        each += analytic(q, nrm, tri) * unshot[e, 0]
    return mesh, floor, rad[floor, 1], RHO * each


@pytest.mark.parametrize("max_edge", [0.1, 0.05])
def test_a_varying_shooter_gives_what_its_elements_give_one_by_one(max_edge):
    mesh, floor, got, each = shoot_linear_wall(max_edge)
    y = mesh.vertex_sample[floor, 1]
    near = (y < 0.3) & (each > 1e-3 * each.max())
    assert near.sum() > 20
    rel = np.abs(got[near] - each[near]) / each[near]
    # NEAR_FIELD_ERROR bounds each node's error as a share of that node's radiosity; a vertex
    # at the dark foot of the wall receives less than the nodes' means and sums several of
    # them.  Measured: at most 2.2 % and 1.8 %, 1.25 % and 0.65 % on average (max edge 0.1
    # and 0.05); with the thesis' near field alone (normalised distance 1 for every node)
    # the vertices on the contact line got 4 times what their elements give (300 %), 20 %
    # on average.
    assert rel.max() < 0.03, rel.max()
    assert rel.mean() < 0.015, rel.mean()


def test_linear_wall_reference_is_checked_by_a_brute_force_quadrature():
    """The reference itself, against a 2D midpoint rule away from the wall (smooth there)."""
    x0, y0 = 0.4, 0.3
    k = 800
    xs = (np.arange(k) + 0.5) / k
    X, Z = np.meshgrid(xs, xs)
    r2 = (X - x0) ** 2 + y0 ** 2 + Z ** 2
    brute = float(np.sum(Z * (Z / np.sqrt(r2)) * (y0 / np.sqrt(r2)) / (math.pi * r2)) / k**2)
    assert linear_wall_irradiance(x0, y0) == pytest.approx(brute, rel=1e-5)


def test_the_floor_next_to_a_varying_wall_converges_to_the_linear_field():
    """Halving the elements halves the error next to the wall (first order: the elements are
    uniform at their means), and the error away from it is small."""
    errs = []
    for h in (0.1, 0.05):
        mesh, floor, got, _ = shoot_linear_wall(h)
        s = mesh.vertex_sample[floor]
        exact = RHO * np.array([linear_wall_irradiance(x, y) for x, y in s[:, :2]])
        band = (s[:, 1] < 0.25) & (s[:, 0] > 0.2) & (s[:, 0] < 0.8)
        far = s[:, 1] > 0.5
        assert np.max(np.abs(got[far] - exact[far]) / exact[far]) < 0.01
        errs.append(float(np.mean(np.abs(got[band] - exact[band]))))
    assert errs[1] < 0.6 * errs[0], errs
