"""Brute-force references for the tests (plain numpy, no numba).

Deliberately a different algorithm from the kernels' Möller–Trumbore test:
intersect the ray with each triangle's plane, then decide inside/outside by
the barycentric coordinates obtained from signed sub-triangle areas (the
edge-sign test), all triangles of the scene at once for one ray.
"""

from __future__ import annotations

import numpy as np

#: Inclusive-edge slack (barycentric units), the same rule the kernels use.
EDGE_TOL = 1e-12


def _cross(a, b):
    """Row-wise cross product (``np.cross`` is slow on small arrays)."""
    return np.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
                     a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                     a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], axis=-1)


def naive_ray_triangles(vertices, triangles, o, d, edge_tol=EDGE_TOL):
    """Ray parameter ``t`` of ``o + t d`` on every triangle (``(T,)``, ``inf`` on a miss).

    Misses: zero-area triangles, rays parallel to the plane (``n . d == 0``),
    hits with a barycentric coordinate below ``-edge_tol``.  ``t`` may be
    negative (the line, not the ray); callers filter.  A positive ``edge_tol``
    widens the triangles, a negative one shrinks them.
    """
    V = np.asarray(vertices, dtype=np.float64)[np.asarray(triangles, dtype=np.int64)]
    o = np.asarray(o, dtype=np.float64)
    d = np.asarray(d, dtype=np.float64)
    a, b, c = V[:, 0], V[:, 1], V[:, 2]
    n = _cross(b - a, c - a)  # twice the area times the unit normal
    nn = np.einsum("tc,tc->t", n, n)
    denom = n @ d
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.einsum("tc,tc->t", n, a - o) / denom
        p = o + t[:, None] * d
        # barycentrics: signed areas of the sub-triangles opposite each corner
        la = np.einsum("tc,tc->t", _cross(c - b, p - b), n) / nn
        lb = np.einsum("tc,tc->t", _cross(a - c, p - c), n) / nn
        lc = np.einsum("tc,tc->t", _cross(b - a, p - a), n) / nn
        inside = (la >= -edge_tol) & (lb >= -edge_tol) & (lc >= -edge_tol)
        hit = (nn > 0) & (denom != 0) & np.isfinite(t) & inside
    return np.where(hit, t, np.inf)


def naive_closest_hit(vertices, triangles, o, d, t_min=0.0, t_max=np.inf, edge_tol=EDGE_TOL):
    """Nearest hit with ``t_min < t < t_max``: ``(t, tri)``, or ``(inf, -1)``.

    Ties go to the lowest triangle index.
    """
    if len(triangles) == 0:
        return np.inf, -1
    t = naive_ray_triangles(vertices, triangles, o, d, edge_tol)
    t = np.where((t > t_min) & (t < t_max), t, np.inf)
    k = int(np.argmin(t))
    if not np.isfinite(t[k]):
        return np.inf, -1
    return float(t[k]), k


def naive_occluded(vertices, triangles, o, d, t_min, t_max, edge_tol=EDGE_TOL):
    """True iff some triangle is hit at ``t_min < t < t_max``."""
    return naive_closest_hit(vertices, triangles, o, d, t_min, t_max, edge_tol)[1] >= 0
