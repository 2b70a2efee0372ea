"""Exact point-to-polygon form factors with one convex blocker, in plain numpy (no numba, no package code).

Used by ``tests/test_methods.py`` and ``benchmarks/speed_accuracy.py`` as the
reference of the blocker scene (thesis §3.3, ``samples/emitter_blocker.usda``).

* :func:`polygon_form_factor`: Lambert's contour integral for a differential
  area at ``p`` with normal ``n`` and a planar polygon,
  ``F = |sum_i gamma_i n . (R_i x R_{i+1}) / |R_i x R_{i+1}|| / (2 pi)``
  (``R_i`` the vertices relative to ``p``, ``gamma_i`` the angle between
  consecutive ones), the polygon first clipped to the receiver's front
  half-space ``n . (x - p) >= 0`` (Sutherland & Hodgman) so that a source
  reaching behind the receiver counts only its visible part.
* :func:`visible_form_factors`: the visible part of the source seen from each
  point, by exact polygon clipping: the blocker's shadow (its central
  projection from the point onto the source plane) is clipped to the source
  polygon, and because the contour integral is additive over regions,
  ``F(visible) = F(source) - F(source ∩ shadow)``.  Valid for one convex
  blocker lying strictly between the point and the source plane (every
  vertex), which is the §3.3 set-up; other points are unblocked or, behind
  the source, get 0.
"""

from __future__ import annotations

import math

import numpy as np


def clip_polygon_halfspace(poly: np.ndarray, normal: np.ndarray, offset: float) -> np.ndarray:
    """The part of a planar polygon (m, 3) with ``normal . x >= offset`` (Sutherland & Hodgman)."""
    out = []
    m = poly.shape[0]
    for i in range(m):
        a, b = poly[i], poly[(i + 1) % m]
        da, db = normal @ a - offset, normal @ b - offset
        if da >= 0:
            out.append(a)
        if (da >= 0) != (db >= 0):
            out.append(a + (b - a) * (da / (da - db)))
    return np.array(out).reshape(-1, 3)


def polygon_form_factor(p: np.ndarray, n: np.ndarray, poly: np.ndarray) -> float:
    """F(dA at p, unit normal n -> planar polygon (m, 3)), either winding."""
    vis = clip_polygon_halfspace(np.asarray(poly, float), np.asarray(n, float), float(np.dot(n, p)))
    if vis.shape[0] < 3:
        return 0.0
    r = vis - p
    total = 0.0
    for i in range(r.shape[0]):
        a, b = r[i], r[(i + 1) % r.shape[0]]
        c = np.cross(a, b)
        lc = math.sqrt(float(c @ c))
        if lc == 0.0:
            continue
        cosg = float(a @ b) / math.sqrt(float(a @ a) * float(b @ b))
        total += math.acos(max(-1.0, min(1.0, cosg))) * float(n @ c) / lc
    return abs(total) / (2.0 * math.pi)


def clip_convex_2d(subject: np.ndarray, clipper: np.ndarray) -> np.ndarray:
    """``subject ∩ clipper`` of two convex 2-D polygons (k, 2), any winding (Sutherland & Hodgman)."""
    ccw = 0.5 * np.sum(clipper[:, 0] * np.roll(clipper[:, 1], -1) - np.roll(clipper[:, 0], -1) * clipper[:, 1]) > 0
    out = np.asarray(subject, float)
    k = clipper.shape[0]
    for i in range(k):
        a, b = clipper[i], clipper[(i + 1) % k]
        e = b - a
        if not ccw:
            e = -e
        if out.shape[0] == 0:
            break
        d = e[0] * (out[:, 1] - a[1]) - e[1] * (out[:, 0] - a[0])  # >= 0 inside
        nxt = []
        for j in range(out.shape[0]):
            q, r = out[j], out[(j + 1) % out.shape[0]]
            dq, dr = d[j], d[(j + 1) % out.shape[0]]
            if dq >= 0:
                nxt.append(q)
            if (dq >= 0) != (dr >= 0):
                nxt.append(q + (r - q) * (dq / (dq - dr)))
        out = np.array(nxt).reshape(-1, 2)
    return out


def visible_form_factors(points: np.ndarray, normals: np.ndarray, source: np.ndarray, blocker: np.ndarray) -> np.ndarray:
    """(k,) exact F(dA_j -> visible part of a convex planar ``source``) behind one convex ``blocker``.

    points, normals : (k, 3); source, blocker : (m, 3) planar convex polygons.
    The source emits to the side of its winding normal; points on the other
    side get 0.
    """
    src = np.asarray(source, float)
    blk = np.asarray(blocker, float)
    c = src.mean(axis=0)
    nrm = np.cross(src[1] - src[0], src[2] - src[0])
    nrm /= np.linalg.norm(nrm)
    u = (src[1] - src[0]) / np.linalg.norm(src[1] - src[0])
    v = np.cross(nrm, u)
    src2 = np.stack([(src - c) @ u, (src - c) @ v], axis=1)
    hb = (blk - c) @ nrm
    out = np.empty(points.shape[0])
    for i, (p, n) in enumerate(zip(np.asarray(points, float), np.asarray(normals, float))):
        hp = float((p - c) @ nrm)
        if hp <= 0.0:
            out[i] = 0.0
            continue
        full = polygon_form_factor(p, n, src)
        if not np.all((hb > 0.0) & (hb < hp)):
            out[i] = full
            continue
        # the blocker's shadow: each vertex projected from p onto the source plane
        t = hp / (hp - hb)
        q = p + t[:, None] * (blk - p)
        shadow2 = np.stack([(q - c) @ u, (q - c) @ v], axis=1)
        inter = clip_convex_2d(shadow2, src2)
        if inter.shape[0] < 3:
            out[i] = full
            continue
        inter3 = c + inter[:, :1] * u + inter[:, 1:] * v
        out[i] = max(0.0, full - polygon_form_factor(p, n, inter3))
    return out
