"""Kernels for values defined on the input surfaces: locating a point in its face's
triangulation, and bilinear texture look-ups (UsdUVTexture conventions).
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import njit, pjit, prange


@njit
def triangle_corners(face_offsets, face_vertices, triangles, triangle_face):
    """(T, 3) int64: the face-corner index (into ``face_vertices``) of each triangle vertex.

    A point that occurs twice in one face (a degenerate polygon) maps to its first corner.
    """
    T = triangles.shape[0]
    out = np.empty((T, 3), np.int64)
    for t in range(T):
        f = triangle_face[t]
        for k in range(3):
            p = triangles[t, k]
            c = face_offsets[f]
            for j in range(face_offsets[f], face_offsets[f + 1]):
                if face_vertices[j] == p:
                    c = j
                    break
            out[t, k] = c
    return out


@pjit
def locate(points, triangles, face_tri_start, face_tri_order, pos, face, out_tri, out_bary):
    """For each query ``i``: the triangle of face ``face[i]`` that holds ``pos[i]``
    (the one it is most inside of) and its barycentric coordinates there.

    Barycentrics are of the point's projection onto the triangle's plane, clamped
    to be non-negative and renormalised (points on a shared edge may round
    outside by an ulp).  ``out_tri[i] = -1`` when the face has no triangle.
    """
    n = pos.shape[0]
    for i in prange(n):
        f = face[i]
        best = -1
        best_score = -math.inf
        bu = 0.0
        bv = 0.0
        bw = 0.0
        for k in range(face_tri_start[f], face_tri_start[f + 1]):
            t = face_tri_order[k]
            a = triangles[t, 0]
            b = triangles[t, 1]
            c = triangles[t, 2]
            e1x = points[b, 0] - points[a, 0]
            e1y = points[b, 1] - points[a, 1]
            e1z = points[b, 2] - points[a, 2]
            e2x = points[c, 0] - points[a, 0]
            e2y = points[c, 1] - points[a, 1]
            e2z = points[c, 2] - points[a, 2]
            dx = pos[i, 0] - points[a, 0]
            dy = pos[i, 1] - points[a, 1]
            dz = pos[i, 2] - points[a, 2]
            d00 = e1x * e1x + e1y * e1y + e1z * e1z
            d01 = e1x * e2x + e1y * e2y + e1z * e2z
            d11 = e2x * e2x + e2y * e2y + e2z * e2z
            d20 = dx * e1x + dy * e1y + dz * e1z
            d21 = dx * e2x + dy * e2y + dz * e2z
            den = d00 * d11 - d01 * d01
            if not den > 0.0:
                continue
            v = (d11 * d20 - d01 * d21) / den
            w = (d00 * d21 - d01 * d20) / den
            u = 1.0 - v - w
            score = min(u, min(v, w))
            if score > best_score:
                best_score = score
                best = t
                bu = u
                bv = v
                bw = w
        out_tri[i] = best
        if best >= 0:
            bu = max(bu, 0.0)
            bv = max(bv, 0.0)
            bw = max(bw, 0.0)
            s = bu + bv + bw
            if s > 0.0:
                bu /= s
                bv /= s
                bw /= s
            else:
                bu = 1.0
        out_bary[i, 0] = bu
        out_bary[i, 1] = bv
        out_bary[i, 2] = bw


@njit
def _wrap(i, n, mode):
    """Texel index ``i`` wrapped into [0, n) (-1: outside, for mode 3 "black")."""
    if mode == 0:  # repeat
        return i % n
    if mode == 1:  # mirror
        m = i % (2 * n)
        return m if m < n else 2 * n - 1 - m
    if mode == 2:  # clamp
        return min(max(i, 0), n - 1)
    return i if 0 <= i < n else -1


@pjit
def sample_bilinear(image, st, wrap_s, wrap_t, out):
    """Bilinear look-up of ``image`` (H, W, C; row 0 at the top) at ``st`` (n, 2),
    ``st = (0, 0)`` the lower-left corner, texel centres at half-integers."""
    H = image.shape[0]
    W = image.shape[1]
    C = image.shape[2]
    for i in prange(st.shape[0]):
        x = st[i, 0] * W - 0.5
        y = (1.0 - st[i, 1]) * H - 0.5
        if not (math.isfinite(x) and math.isfinite(y)):
            for c in range(C):
                out[i, c] = 0.0
            continue
        x0 = math.floor(x)
        y0 = math.floor(y)
        fx = x - x0
        fy = y - y0
        ix0 = int(x0)
        iy0 = int(y0)
        for c in range(C):
            out[i, c] = 0.0
        for dy in range(2):
            wy = fy if dy == 1 else 1.0 - fy
            r = _wrap(iy0 + dy, H, wrap_t)
            if r < 0 or wy == 0.0:
                continue
            for dx in range(2):
                wx = fx if dx == 1 else 1.0 - fx
                q = _wrap(ix0 + dx, W, wrap_s)
                if q < 0 or wx == 0.0:
                    continue
                for c in range(C):
                    out[i, c] += wx * wy * image[r, q, c]
