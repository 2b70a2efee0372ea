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


def wall_mesh(max_edge: float):
    """The wall on the floor, resolved settings (no penumbra treatment), its receiver mesh,
    the mesh's vertex points and which elements are the wall's."""
    scene = wall_on_floor()
    settings = Settings(max_edge=max_edge, penumbra="off").resolved(scene)
    mesh = build_receiver_mesh(scene, settings.max_edge, crease_angle_deg=settings.crease_angle,
                               max_subsource_power=settings.max_subsource_power)
    return scene, settings, mesh, mesh.ref_points[mesh.vertex_point], mesh.element_face == 1


def shoot_linear_wall(max_edge: float):
    """The floor's received radiosity from one shot of the wall with B(z) = z on its
    elements (their means), and the element-by-element sum (every element exact, at its mean)."""
    scene, settings, mesh, pos, wall = wall_mesh(max_edge)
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


# ---------------------------------------------------------------- a leaf's linear field


def _midpoint(tri, u, p, n, k):
    """The form factor from p (normal n) to triangle ``tri`` weighted by the linear field
    with corner values ``u``: the midpoint rule on the k^2 triangles of a barycentric grid."""
    i, j = np.meshgrid(np.arange(k), np.arange(k), indexing="ij")
    bc = []
    for a, b in (((i + 1 / 3) / k, (j + 1 / 3) / k), ((i + 2 / 3) / k, (j + 2 / 3) / k)):
        ok = a + b < 1
        bc.append(np.stack([1 - a[ok] - b[ok], a[ok], b[ok]], axis=1))
    bc = np.concatenate(bc)
    m = np.cross(tri[1] - tri[0], tri[2] - tri[0])
    area = 0.5 * np.linalg.norm(m)
    m /= 2 * area
    d = bc @ tri - p
    r2 = np.sum(d * d, axis=1)
    kern = np.clip(d @ n, 0, None) * np.clip(-(d @ m), 0, None) / (math.pi * r2 * r2) * area / len(bc)
    return float(np.sum(kern * (bc @ u))), float(np.sum(kern))


@pytest.mark.parametrize("where", ["beside", "above", "far", "grazing"])
def test_linear_leaf_weights_against_a_quadrature(where):
    """kernels/shoot.linear_leaf_weights: what a leaf with a linear field brings, against a
    midpoint rule (two resolutions agreeing), and its weights sum to Baum's form factor."""
    from radiosity_usd.kernels.shoot import linear_leaf_weights

    tri = np.array([[0.0, 0.0, 2.5], [0.15, 0.0, 2.5], [0.0, 0.0, 2.35]])  # a wall leaf facing +y
    u = np.array([0.2, 1.0, 0.1])
    p, n = {"beside": ([0.05, 0.03, 2.49], [0.0, 0.0, -1.0]),  # on the ceiling by the wall
            "above": ([0.06, 0.05, 2.44], [0.0, -1.0, 0.0]),  # facing the leaf, close
            "far": ([0.05, 0.4, 2.4], [0.0, -1.0, 0.0]),
            "grazing": ([0.3, 0.01, 2.5 - 1e-3], [0.0, 0.0, -1.0])}[where]
    p, n = np.array(p), np.array(n)
    ref, f_ref = _midpoint(tri, u, p, n, 1600)
    ref2, _ = _midpoint(tri, u, p, n, 800)
    assert ref == pytest.approx(ref2, rel=2e-4)  # the quadrature has converged
    area = 0.5 * 0.15 * 0.15
    g = np.zeros(3)
    poly, work = np.zeros((3, 3)), np.zeros((8, 3))
    f = linear_leaf_weights(tri[None], 0, area, 1e4, *p, *n, poly, work, g)  # cut to the deepest level
    assert f == pytest.approx(analytic(p[None], n[None], tri)[0], rel=1e-12)
    assert f == pytest.approx(f_ref, rel=1e-3)
    assert g.sum() == pytest.approx(f, rel=1e-12)
    uniform = f * u.mean()
    # measured: 0.02 to 0.1 % off; uniform at the mean 0.6 to 16 % off
    assert abs(g @ u - ref) < 0.002 * ref
    assert abs(uniform - ref) > 5 * abs(g @ u - ref)
    # no cut (lin2 = 0): the leaf whole, uniform at its mean
    linear_leaf_weights(tri[None], 0, area, 0.0, *p, *n, poly, work, g)
    assert np.allclose(g, f / 3, rtol=1e-12)


def wall_irradiance(x0: float, y0: float, k: int, panels: int = 80, m: int = 16) -> float:
    """:func:`linear_wall_irradiance` for B(x, 0, z) = z^k (k = 0, 1), down to the floor's
    contact line: composite Gauss-Legendre up the wall on panels graded towards z = 0
    (a floor point a hair from the wall sees the wall mostly within a few hairs of its foot)."""
    t, w = np.polynomial.legendre.leggauss(m)
    edges = np.concatenate([[0.0], np.geomspace(max(y0, 1e-12) * 1e-3, 1.0, panels)])
    total = 0.0
    for a, b in zip(edges[:-1], edges[1:]):
        z = a + (b - a) * 0.5 * (t + 1.0)
        c2 = y0 * y0 + z * z
        c = np.sqrt(c2)

        def prim(u):
            return u / (2 * c2 * (u * u + c2)) + np.arctan(u / c) / (2 * c2 * c)

        total += float(np.sum(0.5 * (b - a) * w * z ** (k + 1) * (prim(1.0 - x0) - prim(-x0))))
    return y0 / math.pi * total


def test_graded_wall_reference_agrees_with_the_plain_one():
    for x0, y0 in ((0.4, 0.3), (0.1, 0.05)):
        assert wall_irradiance(x0, y0, 1) == pytest.approx(linear_wall_irradiance(x0, y0), rel=1e-9)
    # a floor point a hair from a uniform wall, at its middle: the half-plane's 1/2, less
    # what the wall's finite width and height leave out
    assert 0.45 < wall_irradiance(0.5, 1e-6, 0) < 0.5


def shoot_wall_corners(max_edge: float, linear: bool):
    """One shot of the wall with B(z) = 1 - z to the floor, given at its elements' corners
    (``linear``: their linear field is then B itself) or uniform at their means; the
    floor's receiving vertices' sample points and received radiosity."""
    scene, settings, mesh, pos, wall = wall_mesh(max_edge)
    b = 1.0 - pos[mesh.element_vertices[wall], 2]
    if not linear:
        b = np.repeat(b.mean(axis=1, keepdims=True), 3, axis=1)
    corners = np.zeros((mesh.n_elements, 3, 3))
    corners[wall] = b[:, :, None]
    p = int(np.nonzero(mesh.patch_face == 1)[0][0])
    rad, _ = shoot_progressive(mesh, build_occluders(scene), settings, corner_unshot=corners, schedule=[p],
                               shot_rows_bytes=0)
    floor = np.nonzero((mesh.vertex_face == 0) & mesh.vertex_receiver)[0]
    return mesh.vertex_sample[floor], rad[floor, 1]


@pytest.mark.parametrize("max_edge", [0.1, 0.05])
def test_a_linear_shooter_gives_its_field_on_the_contact_line(max_edge):
    """The wall's field B = 1 - z is linear, so its elements' linear fields are B itself:
    the floor's vertices on the contact line, which see mostly the wall at their foot, get
    the closed form within the near-field tolerance; the elements' uniform means, and
    the nodes' near field without its contact distance (NEAR_FIELD_CONTACT), were
    several times that off.  The error halves with the max edge."""
    s, got = shoot_wall_corners(max_edge, True)
    _, got_u = shoot_wall_corners(max_edge, False)
    exact = RHO * np.array([wall_irradiance(x, y, 0) - wall_irradiance(x, y, 1) for x, y in s[:, :2]])
    line = (s[:, 1] < 1e-3) & (s[:, 0] > 0.01) & (s[:, 0] < 0.99)
    assert line.sum() >= 1 / max_edge
    rel = np.abs(got[line] - exact[line]) / exact[line]
    rel_u = np.abs(got_u[line] - exact[line]) / exact[line]
    # measured: mean 0.49 % and 0.25 % (max 0.97 % and 0.49 %) at max edges 0.1 and 0.05;
    # uniform means 2.8 % and 1.4 %; without NEAR_FIELD_CONTACT the linear field 1.1 %
    # and 1.6 % (max 3.6 %: the nodes' means)
    assert rel.mean() < 0.06 * max_edge, rel.mean()
    assert rel.max() < 0.12 * max_edge, rel.max()
    assert rel_u.mean() > 3 * rel.mean()
    off = s[:, 1] > 0.05
    assert np.max(np.abs(got[off] - exact[off]) / exact[off]) < 0.02
