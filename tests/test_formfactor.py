"""Baum's point-to-polygon form factor against closed forms (Siegel & Howell)."""

import math

import numpy as np
import pytest

from radiosity_usd.formfactors import analytic


def corner_rectangle_ff(a: float, b: float, c: float) -> float:
    """Differential area to a parallel a x b rectangle at distance c, normal through a corner."""
    x, y = a / c, b / c
    return (
        x / math.sqrt(1 + x * x) * math.atan(y / math.sqrt(1 + x * x))
        + y / math.sqrt(1 + y * y) * math.atan(x / math.sqrt(1 + y * y))
    ) / (2 * math.pi)


def square(z: float, side: float = 1.0, cx: float = 0.0, cy: float = 0.0) -> np.ndarray:
    h = side / 2
    return np.array([[cx - h, cy - h, z], [cx + h, cy - h, z], [cx + h, cy + h, z], [cx - h, cy + h, z]])


def test_centre_of_parallel_unit_square_at_distance_one():
    f = analytic(np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]), square(1.0))[0]
    expected = 4 * corner_rectangle_ff(0.5, 0.5, 1.0)
    assert f == pytest.approx(expected, rel=1e-12)
    assert f == pytest.approx(0.2394, abs=1e-4)


@pytest.mark.parametrize("x,y", [(0.5, 0.5), (0.0, 0.0), (0.3, -0.2), (1.7, 0.9)])
def test_off_centre_points_by_superposition(x, y):
    # a point under (x, y): split the square into four corner rectangles (signed superposition)
    def part(u0, u1, v0, v1):
        s = 0.0
        for u, su in ((u1, 1), (u0, -1)):
            for v, sv in ((v1, 1), (v0, -1)):
                s += su * sv * math.copysign(1, u) * math.copysign(1, v) * corner_rectangle_ff(abs(u), abs(v), 1.0) if u and v else 0.0
        return s

    expected = part(-0.5 - x, 0.5 - x, -0.5 - y, 0.5 - y)
    f = analytic(np.array([[x, y, 0.0]]), np.array([[0.0, 0.0, 1.0]]), square(1.0))[0]
    assert f == pytest.approx(expected, rel=1e-10, abs=1e-14)


def test_winding_does_not_matter_and_back_side_sees_nothing():
    p, n = np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]])
    assert analytic(p, n, square(1.0))[0] == pytest.approx(analytic(p, n, square(1.0)[::-1])[0], rel=1e-14)
    assert analytic(p, -n, square(1.0))[0] == 0.0


def test_polygon_straddling_the_tangent_plane_is_clipped():
    # a vertical unit square standing on the receiver's plane counts like its upper half:
    # perpendicular rectangle from a point on the common edge line (Siegel & Howell):
    # the clipped part of a square from z=-1..1 equals the square from 0..1
    p, n = np.array([[0.0, 0.0, 0.0]]), np.array([[0.0, 0.0, 1.0]])
    tall = np.array([[1.0, -0.5, -1.0], [1.0, 0.5, -1.0], [1.0, 0.5, 1.0], [1.0, -0.5, 1.0]])
    upper = np.array([[1.0, -0.5, 0.0], [1.0, 0.5, 0.0], [1.0, 0.5, 1.0], [1.0, -0.5, 1.0]])
    f_tall = analytic(p, n, tall)[0]
    assert f_tall == pytest.approx(analytic(p, n, upper)[0], rel=1e-12)
    # perpendicular rectangle of width b, height c at distance a (edge through the foot point):
    # F = 1/(2 pi) (atan(1/Y) - Y / sqrt(X^2 + Y^2) atan(1 / sqrt(X^2 + Y^2))) with X = c/b... use
    # brute-force numerical integration as the independent reference
    m = 400
    ys = (np.arange(m) + 0.5) / m - 0.5
    zs = (np.arange(m) + 0.5) / m
    Y, Z = np.meshgrid(ys, zs)
    r2 = 1.0 + Y * Y + Z * Z
    # cos at receiver = z / r, cos at rectangle (normal -x) = 1 / r
    integrand = Z / np.sqrt(r2) * 1.0 / np.sqrt(r2) / (math.pi * r2)
    brute = integrand.sum() / (m * m)
    assert f_tall == pytest.approx(brute, rel=1e-4)


def test_hemisphere_closure_of_a_box():
    # the six faces of a box around a point sum to 1
    p = np.array([[0.1, -0.2, 0.05]])
    n = np.array([[0.0, 0.6, 0.8]])
    c = np.array(
        [[-1, -1, -1], [1, -1, -1], [1, 1, -1], [-1, 1, -1], [-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]], float
    )
    faces = [[0, 1, 2, 3], [4, 5, 6, 7], [0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7]]
    total = sum(analytic(p, n, c[f])[0] for f in faces)
    assert total == pytest.approx(1.0, rel=1e-12)
