"""Exact reference for the sharp-penumbra scene (issue 5), independent of the package.

The emitter, blocker and receiver are parallel squares (z = 0, z = zb, z = zr).
Seen from a receiver point p, the blocker projects onto the emitter plane as
the square scaled by zr / (zr - zb) about p; the visible part of the emitter is
the emitter minus that square, so F_visible = F(emitter) - F(emitter n shadow)
(form factors of disjoint pieces add).  Both are convex polygons, clipped
exactly (axis-aligned rectangles), and F is Baum's contour integral, written
here in plain numpy over many points at once.  Exact radiosity: rho pi L_e F.
"""

from __future__ import annotations

import math

import numpy as np


def baum_rectangles(p, lo, hi, z0, normal):
    """Form factor from points p (n, 3) with one unit normal to the axis-aligned
    rectangles [lo, hi] (n, 2) in the plane z = z0; zero where empty."""
    p = np.asarray(p, float)
    n = p.shape[0]
    corners = np.stack([
        np.stack([lo[:, 0], lo[:, 1]], 1), np.stack([hi[:, 0], lo[:, 1]], 1),
        np.stack([hi[:, 0], hi[:, 1]], 1), np.stack([lo[:, 0], hi[:, 1]], 1)], axis=1)  # (n, 4, 2)
    R = np.concatenate([corners - p[:, None, :2], np.full((n, 4, 1), z0) - p[:, None, 2:3]], axis=2)
    total = np.zeros(n)
    for g in range(4):
        a, b = R[:, g], R[:, (g + 1) % 4]
        c = np.cross(a, b)
        cn = np.linalg.norm(c, axis=1)
        gamma = np.arctan2(cn, np.einsum("ij,ij->i", a, b))
        with np.errstate(invalid="ignore", divide="ignore"):
            total += np.where(cn > 0, gamma * (c @ np.asarray(normal, float)) / np.where(cn > 0, cn, 1), 0.0)
    empty = np.any(hi <= lo, axis=1)
    return np.where(empty, 0.0, np.abs(total) / (2 * math.pi))


def exact_radiosity(p, *, e, b, zb, zr, rho, radiosity_emitter, emitter_centre=(0.0, 0.0)):
    """Radiosity (scalar) at receiver points p (n, 3) (facing -z) of the sharp-penumbra scene.

    e, b: half sizes of emitter and blocker (the blocker centred on the z axis,
    the emitter on ``emitter_centre``)."""
    p = np.asarray(p, float)
    n = p.shape[0]
    down = (0.0, 0.0, -1.0)
    ec = np.asarray(emitter_centre, float)
    f_e = baum_rectangles(p, np.broadcast_to(ec - e, (n, 2)), np.broadcast_to(ec + e, (n, 2)), 0.0, down)
    s = zr / (zr - zb)
    c = p[:, :2] * (1.0 - s)  # the blocker's centre (origin) projected from p onto z = 0
    lo = np.maximum(c - b * s, ec - e)
    hi = np.minimum(c + b * s, ec + e)
    f_s = baum_rectangles(p, lo, np.maximum(hi, lo), 0.0, down)
    return rho * radiosity_emitter * (f_e - f_s)


def interpolate_on_triangles(tri_pts, tri_vals, q):
    """Linear interpolation at points q (m, 2) over triangles (T, 3, 2) with vertex
    values (T, 3); every q must lie in some triangle.  Returns (m,)."""
    from scipy.spatial import cKDTree

    cen = tri_pts.mean(axis=1)
    tree = cKDTree(cen)
    out = np.full(q.shape[0], np.nan)
    todo = np.arange(q.shape[0])
    for k in (8, 32, 128, tri_pts.shape[0]):
        if todo.size == 0:
            break
        k = min(k, tri_pts.shape[0])
        _, idx = tree.query(q[todo], k=k)
        idx = idx.reshape(todo.size, -1)
        A = tri_pts[idx]  # (m, k, 3, 2)
        v0 = A[..., 1, :] - A[..., 0, :]
        v1 = A[..., 2, :] - A[..., 0, :]
        w = q[todo][:, None, :] - A[..., 0, :]
        det = v0[..., 0] * v1[..., 1] - v0[..., 1] * v1[..., 0]
        l1 = (w[..., 0] * v1[..., 1] - w[..., 1] * v1[..., 0]) / det
        l2 = (v0[..., 0] * w[..., 1] - v0[..., 1] * w[..., 0]) / det
        l0 = 1 - l1 - l2
        tol = -1e-12
        inside = (l0 >= tol) & (l1 >= tol) & (l2 >= tol)
        hit = inside.any(axis=1)
        j = np.argmax(inside, axis=1)
        r = np.arange(todo.size)
        t = idx[r, j]
        vals = tri_vals[t]
        val = l0[r, j] * vals[:, 0] + l1[r, j] * vals[:, 1] + l2[r, j] * vals[:, 2]
        out[todo[hit]] = val[hit]
        todo = todo[~hit]
    if todo.size:
        raise AssertionError(f"{todo.size} points lie in no triangle")
    return out
