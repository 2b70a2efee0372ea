"""Software rasterizer: z-buffered triangles with perspective-correct Gouraud
interpolation of vertex colours, and a depth-tested wireframe overlay.

Conventions: vertices arrive in clip space (row vectors ``[x, y, z, w]`` after
``world @ view @ projection``, OpenGL style: visible where ``-w <= z <= w``).
Triangles are clipped against the near plane ``z >= -w`` before the divide.
Pixel (i, j) has its centre at (i + 0.5, j + 0.5); row 0 is the top.
``depth`` holds 1/w of the nearest surface (larger is nearer, 0 = empty).
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import njit

#: barycentric slack of the coverage test (dimensionless)
EDGE_SLACK = 1e-9


@njit
def _clip_near(c, col, out_c, out_col):
    """Clip the triangle ``c`` (3, 4) against z + w >= 0; returns the vertex count (0, 3 or 4)."""
    n = 0
    for i in range(3):
        j = (i + 1) % 3
        da = c[i, 2] + c[i, 3]
        db = c[j, 2] + c[j, 3]
        if da >= 0.0:
            for k in range(4):
                out_c[n, k] = c[i, k]
            for k in range(3):
                out_col[n, k] = col[i, k]
            n += 1
        if (da >= 0.0) != (db >= 0.0):
            s = da / (da - db)
            for k in range(4):
                out_c[n, k] = c[i, k] + s * (c[j, k] - c[i, k])
            for k in range(3):
                out_col[n, k] = col[i, k] + s * (col[j, k] - col[i, k])
            n += 1
    return n


@njit
def _fill(sx, sy, iw, col, a, b, c, image, depth):
    """Rasterize one screen-space triangle (vertex indices a, b, c into the arrays)."""
    H, W = depth.shape
    x0 = max(int(math.floor(min(sx[a], sx[b], sx[c]))), 0)
    x1 = min(int(math.ceil(max(sx[a], sx[b], sx[c]))), W - 1)
    y0 = max(int(math.floor(min(sy[a], sy[b], sy[c]))), 0)
    y1 = min(int(math.ceil(max(sy[a], sy[b], sy[c]))), H - 1)
    area = (sx[b] - sx[a]) * (sy[c] - sy[a]) - (sx[c] - sx[a]) * (sy[b] - sy[a])
    if area == 0.0 or not math.isfinite(area):
        return
    inv = 1.0 / area
    for y in range(y0, y1 + 1):
        py = y + 0.5
        for x in range(x0, x1 + 1):
            px = x + 0.5
            # barycentric weights (either winding: both sides are drawn)
            w0 = ((sx[b] - px) * (sy[c] - py) - (sx[c] - px) * (sy[b] - py)) * inv
            w1 = ((sx[c] - px) * (sy[a] - py) - (sx[a] - px) * (sy[c] - py)) * inv
            w2 = 1.0 - w0 - w1
            # a little slack so a pixel centre exactly on a shared edge or vertex is
            # covered by at least one of the triangles despite rounding
            if w0 < -EDGE_SLACK or w1 < -EDGE_SLACK or w2 < -EDGE_SLACK:
                continue
            q = w0 * iw[a] + w1 * iw[b] + w2 * iw[c]  # 1/w, linear in screen space
            if q <= depth[y, x]:
                continue
            depth[y, x] = q
            # perspective-correct weights; colour as c_a + t_b (c_b - c_a) + t_c (c_c - c_a)
            tb = w1 * iw[b] / q
            tc = w2 * iw[c] / q
            for k in range(3):
                image[y, x, k] = col[a, k] + tb * (col[b, k] - col[a, k]) + tc * (col[c, k] - col[a, k])


@njit
def rasterize(clip, tris, colors, cull, image, depth):
    """Draw triangles ``tris`` (T, 3) of clip-space vertices ``clip`` (N, 4) with vertex
    ``colors`` (N, 3) into ``image`` (H, W, 3) and ``depth`` (H, W); returns triangles drawn.

    ``cull[t]`` drops triangle t when it is seen from its back (its right-hand-rule
    normal points away from the camera): single-sided surfaces, as viewers draw them."""
    H, W = depth.shape
    c = np.empty((3, 4))
    col = np.empty((3, 3))
    cc = np.empty((4, 4))
    ccol = np.empty((4, 3))
    sx = np.empty(4)
    sy = np.empty(4)
    iw = np.empty(4)
    drawn = 0
    for t in range(tris.shape[0]):
        for i in range(3):
            v = tris[t, i]
            for k in range(4):
                c[i, k] = clip[v, k]
            for k in range(3):
                col[i, k] = colors[v, k]
        n = _clip_near(c, col, cc, ccol)
        if n < 3:
            continue
        ok = True
        for i in range(n):
            w = cc[i, 3]
            if w <= 0.0:
                ok = False
                break
            iw[i] = 1.0 / w
            sx[i] = (cc[i, 0] * iw[i] + 1.0) * 0.5 * W
            sy[i] = (1.0 - cc[i, 1] * iw[i]) * 0.5 * H
        if not ok:
            continue
        if cull[t]:
            # counter-clockwise in NDC (front) is clockwise on screen, whose y points down
            a2 = (sx[1] - sx[0]) * (sy[2] - sy[0]) - (sx[2] - sx[0]) * (sy[1] - sy[0])
            if a2 >= 0.0:
                continue
        _fill(sx, sy, iw, ccol, 0, 1, 2, image, depth)
        if n == 4:
            _fill(sx, sy, iw, ccol, 0, 2, 3, image, depth)
        drawn += 1
    return drawn


@njit
def draw_wireframe(clip, tris, cull, color, bias, image, depth):
    """Overlay every triangle edge as a 1-pixel line, kept where it is not behind
    the surface by more than ``bias`` (relative, in 1/w); triangles culled by
    :func:`rasterize` (``cull`` and seen from behind) draw no edges."""
    H, W = depth.shape
    for t in range(tris.shape[0]):
        if cull[t]:
            ok = True
            sx = np.empty(3)
            sy = np.empty(3)
            for i in range(3):
                w = clip[tris[t, i], 3]
                if w <= 1e-12:
                    ok = False
                    break
                sx[i] = clip[tris[t, i], 0] / w
                sy[i] = -clip[tris[t, i], 1] / w
            if ok and (sx[1] - sx[0]) * (sy[2] - sy[0]) - (sx[2] - sx[0]) * (sy[1] - sy[0]) >= 0.0:
                continue
        for e in range(3):
            a = tris[t, e]
            b = tris[t, (e + 1) % 3]
            wa = clip[a, 3]
            wb = clip[b, 3]
            if wa <= 1e-12 or wb <= 1e-12 or clip[a, 2] + wa < 0.0 or clip[b, 2] + wb < 0.0:
                continue
            ax = (clip[a, 0] / wa + 1.0) * 0.5 * W
            ay = (1.0 - clip[a, 1] / wa) * 0.5 * H
            bx = (clip[b, 0] / wb + 1.0) * 0.5 * W
            by = (1.0 - clip[b, 1] / wb) * 0.5 * H
            steps = int(max(abs(bx - ax), abs(by - ay))) + 1
            if steps > 4 * (W + H):
                continue
            for s in range(steps + 1):
                u = s / steps
                x = int(ax + u * (bx - ax))
                y = int(ay + u * (by - ay))
                if x < 0 or y < 0 or x >= W or y >= H:
                    continue
                q = (1.0 - u) / wa + u / wb  # 1/w is linear in screen space
                if q >= depth[y, x] * (1.0 - bias):
                    for k in range(3):
                        image[y, x, k] = color[k]
