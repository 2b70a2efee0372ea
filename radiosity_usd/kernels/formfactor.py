"""Baum's analytic point-to-polygon form factor (thesis Eq. 3).

    F(dA_j -> A_i) = 1/(2 pi) * sum over edges g of  N_j . Gamma_g

with ``Gamma_g`` of magnitude ``gamma_g`` (the angle the edge subtends at the
point) and direction ``R_g x R_{g+1}`` (Baum, Rushmeier & Winget 1989; Siegel &
Howell).  The formula is the projected solid angle of the polygon divided by
pi, so it is exact only for the part of the polygon above the receiver's
tangent plane: the polygon is first clipped to ``N_j . (x - p) >= 0``.
The value is independent of the polygon's winding (we take the magnitude).
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import njit, pjit, prange

#: Largest polygon (after clipping) the kernels accept: a triangle or convex
#: quad clipped by one plane has at most 5 vertices.
MAX_POLY = 8


@njit
def clip_polygon_to_halfspace(poly, n_in, px, py, pz, nx, ny, nz, out):
    """Sutherland-Hodgman clip of ``poly[:n_in]`` to ``n . (x - p) >= 0``.

    ``out`` must have room for ``n_in + 1`` rows; returns the vertex count kept.
    """
    n_out = 0
    for i in range(n_in):
        j = (i + 1) % n_in
        ax, ay, az = poly[i, 0], poly[i, 1], poly[i, 2]
        bx, by, bz = poly[j, 0], poly[j, 1], poly[j, 2]
        da = nx * (ax - px) + ny * (ay - py) + nz * (az - pz)
        db = nx * (bx - px) + ny * (by - py) + nz * (bz - pz)
        if da >= 0.0:
            out[n_out, 0] = ax
            out[n_out, 1] = ay
            out[n_out, 2] = az
            n_out += 1
        if (da >= 0.0) != (db >= 0.0):
            s = da / (da - db)
            out[n_out, 0] = ax + s * (bx - ax)
            out[n_out, 1] = ay + s * (by - ay)
            out[n_out, 2] = az + s * (bz - az)
            n_out += 1
    return n_out


@njit
def load_triangle(pts, n, out):
    """Copy triangle ``pts[n]`` ((T, 3, 3) corners) into ``out`` (3, 3).  Kernels pass
    the copy on rather than the view ``pts[n]``: a view per call costs an atomic
    reference count that all threads share."""
    for q in range(3):
        out[q, 0] = pts[n, q, 0]
        out[q, 1] = pts[n, q, 1]
        out[q, 2] = pts[n, q, 2]


@njit
def baum_unclipped(poly, n, px, py, pz, nx, ny, nz):
    """Eq. 3 for a polygon lying entirely on the front side of the receiver."""
    total = 0.0
    for g in range(n):
        h = (g + 1) % n
        ax = poly[g, 0] - px
        ay = poly[g, 1] - py
        az = poly[g, 2] - pz
        bx = poly[h, 0] - px
        by = poly[h, 1] - py
        bz = poly[h, 2] - pz
        cx = ay * bz - az * by
        cy = az * bx - ax * bz
        cz = ax * by - ay * bx
        cn = math.sqrt(cx * cx + cy * cy + cz * cz)
        if cn <= 0.0:
            continue
        # gamma: the angle between R_g and R_{g+1}, computed robustly with atan2
        gamma = math.atan2(cn, ax * bx + ay * by + az * bz)
        total += gamma * (nx * cx + ny * cy + nz * cz) / cn
    return abs(total) / (2.0 * math.pi)


@njit
def point_polygon_form_factor(poly, n, px, py, pz, nx, ny, nz, work):
    """Form factor from a point (p, unit normal N) to polygon ``poly[:n]``.

    ``work`` is a scratch array of shape (>= n + 1, 3).  Parts of the polygon
    behind the receiver's tangent plane are clipped away first.
    """
    inside = 0
    for i in range(n):
        d = nx * (poly[i, 0] - px) + ny * (poly[i, 1] - py) + nz * (poly[i, 2] - pz)
        if d >= 0.0:
            inside += 1
    if inside == 0:
        return 0.0
    if inside == n:
        return baum_unclipped(poly, n, px, py, pz, nx, ny, nz)
    m = clip_polygon_to_halfspace(poly, n, px, py, pz, nx, ny, nz, work)
    if m < 3:
        return 0.0
    return baum_unclipped(work, m, px, py, pz, nx, ny, nz)


@pjit
def point_polygon_form_factors(points, normals, poly, n):
    """Vectorised form factors from many points (k, 3) with unit normals to one polygon."""
    k = points.shape[0]
    out = np.empty(k)
    for i in prange(k):
        work = np.empty((MAX_POLY, 3))
        out[i] = point_polygon_form_factor(
            poly, n, points[i, 0], points[i, 1], points[i, 2], normals[i, 0], normals[i, 1], normals[i, 2], work
        )
    return out
