"""Kernels of the shadow-boundary subdivision (thesis ch. 5): shadow-volume tests and sampled shots.

Shadow volumes are convex polyhedra given as lists of planes ``[nx, ny, nz, w]``
(unit normal), the inside being ``n . x < w`` for every plane.  A list of
volumes is a flat ``(K, 4)`` plane array with ``start``/``count`` per volume.

A shadow BSP tree (:class:`radiosity_usd.solve.adaptive.ShadowBSP`) is flattened to
``plane (N, 4)``, ``front (N,)``, ``back (N,)``: a child ``>= 0`` is a node,
``LEAF_OUT`` / ``LEAF_IN`` are the thesis' *out* and *in* leaves (Fig. 5.2);
``n . x >= w`` goes to the front child.
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import njit, pjit, prange
from .order import spread, spread_count
from .bsp import bsp_occluded_packed
from .formfactor import MAX_POLY, load_triangle, point_polygon_form_factor
from .hemicube import hemicube_frame
from .shadow_clip import _clip_keep_inside
from .shadow_clip import MAX_FRAGMENTS
from .shadow_clip import make_work as make_clip_work
from .shadow_clip import visible_form_factor

#: leaf codes of a flattened shadow BSP tree
LEAF_OUT = -1
LEAF_IN = -2

#: receiver classes
LIT = 0
PENUMBRA = 1
UMBRA = 2


@njit
def _inside(px, py, pz, planes, s, c, eps):
    for j in range(s, s + c):
        if planes[j, 0] * px + planes[j, 1] * py + planes[j, 2] * pz - planes[j, 3] >= -eps:
            return False
    return True


@pjit
def classify_points_volumes(points, pen_planes, pen_start, pen_count, pen_shot, umb_planes, umb_start, umb_count,
                            umb_shot, eps, out):
    """``out[i, k]``: ``UMBRA`` if point i is strictly inside some umbra volume of
    shot k, else ``PENUMBRA`` if inside some penumbra volume of shot k, else
    ``LIT``.  ``*_shot`` give the shot (column) of every volume."""
    n = points.shape[0]
    for i in prange(n):
        px, py, pz = points[i, 0], points[i, 1], points[i, 2]
        for k in range(out.shape[1]):
            out[i, k] = LIT
        for v in range(pen_start.shape[0]):
            k = pen_shot[v]
            if out[i, k] == LIT and _inside(px, py, pz, pen_planes, pen_start[v], pen_count[v], eps):
                out[i, k] = PENUMBRA
        for v in range(umb_start.shape[0]):
            k = umb_shot[v]
            if out[i, k] != UMBRA and _inside(px, py, pz, umb_planes, umb_start[v], umb_count[v], eps):
                out[i, k] = UMBRA


@pjit
def classify_points_tree(points, plane, front, back, out):
    """``out[i] = True`` iff point i falls into an *in* leaf of the shadow BSP tree."""
    n = points.shape[0]
    for i in prange(n):
        if plane.shape[0] == 0:
            out[i] = False
            continue
        node = 0
        while node >= 0:
            d = plane[node, 0] * points[i, 0] + plane[node, 1] * points[i, 1] + plane[node, 2] * points[i, 2] - plane[node, 3]
            node = front[node] if d >= 0.0 else back[node]
        out[i] = node == LEAF_IN


@njit
def _poly_area(poly, n):
    sx = 0.0
    sy = 0.0
    sz = 0.0
    for i in range(1, n - 1):
        ux = poly[i, 0] - poly[0, 0]
        uy = poly[i, 1] - poly[0, 1]
        uz = poly[i, 2] - poly[0, 2]
        vx = poly[i + 1, 0] - poly[0, 0]
        vy = poly[i + 1, 1] - poly[0, 1]
        vz = poly[i + 1, 2] - poly[0, 2]
        sx += uy * vz - uz * vy
        sy += uz * vx - ux * vz
        sz += ux * vy - uy * vx
    return 0.5 * math.sqrt(sx * sx + sy * sy + sz * sz)


@pjit
def triangles_meet_volumes(tris, planes, start, count, min_area, eps, out):
    """``out[e] = True`` iff triangle e (``tris (E, 3, 3)``) overlaps the open
    interior of some volume in more than ``min_area`` (the triangle clipped by
    the volume's planes moved inwards by ``eps``)."""
    E = tris.shape[0]
    for e in prange(E):
        a = np.empty((3 + 64, 3))
        b = np.empty((3 + 64, 3))
        hit = False
        for v in range(start.shape[0]):
            for k in range(3):
                a[k, 0] = tris[e, k, 0]
                a[k, 1] = tris[e, k, 1]
                a[k, 2] = tris[e, k, 2]
            n = 3
            for j in range(start[v], start[v] + count[v]):
                if n + 1 > a.shape[0]:
                    break
                n = _clip_keep_inside(a, n, planes[j, 0], planes[j, 1], planes[j, 2], planes[j, 3] - eps, b)
                for k in range(n):
                    a[k, 0] = b[k, 0]
                    a[k, 1] = b[k, 1]
                    a[k, 2] = b[k, 2]
                if n < 3:
                    break
            if n >= 3 and _poly_area(a, n) > min_area:
                hit = True
                break
        out[e] = hit


@pjit
def shoot_sampled(vpos, vnrm, vrho, vrecv, vclass, sub_shot, sub_pts, sub_nrm, sub_u, samples, eps_len,
                  b_plane, b_link, b_tris, b_data, exact, d_rad, rays):
    """Radiosity received by every vertex from the triangle subsources ``sub_pts (k, 3, 3)``.

    ``vclass[v, sub_shot[s]]`` is the vertex's class with respect to the patch
    that shot subsource s (thesis §5.3; several shots can be replayed at once): ``LIT`` vertices get Baum's analytic form factor,
    ``UMBRA`` vertices nothing, ``PENUMBRA`` vertices the form factor times
    the fraction of the subsource's sample points that a BSP ray reaches
    (§5.5; ``samples (M, 3)`` are barycentric coordinates of those points), or,
    when ``exact``, the form factor of the subsource's visible part
    (:func:`radiosity_usd.kernels.shadow_clip.visible_form_factor`; the samples
    where its buffers overflow).  The BSP is in the packed layout
    (``BSPTree.packed()``).
    Writes ``d_rad[v]`` (reflectance applied) and ``rays[v]``.
    """
    V = vpos.shape[0]
    K = sub_pts.shape[0]
    M = samples.shape[0]
    for iv in prange(spread_count(V)):
        v = spread(iv, V)  # blocks of vertices, even ones first (kernels/order.py)
        if v < 0:
            continue
        d_rad[v, 0] = 0.0
        d_rad[v, 1] = 0.0
        d_rad[v, 2] = 0.0
        rays[v] = 0
        if not vrecv[v] or (vrho[v, 0] == 0.0 and vrho[v, 1] == 0.0 and vrho[v, 2] == 0.0):
            continue  # black vertices receive nothing: no rays
        work = np.empty((MAX_POLY, 3))
        clip_work = make_clip_work(MAX_FRAGMENTS if exact else 1)
        tri = np.empty((3, 3))
        px, py, pz = vpos[v, 0], vpos[v, 1], vpos[v, 2]
        nx, ny, nz = vnrm[v, 0], vnrm[v, 1], vnrm[v, 2]
        a0 = 0.0
        a1 = 0.0
        a2 = 0.0
        nr = 0
        for s in range(K):
            cls = vclass[v, sub_shot[s]]
            if cls == UMBRA:
                continue
            cx = (sub_pts[s, 0, 0] + sub_pts[s, 1, 0] + sub_pts[s, 2, 0]) / 3.0
            cy = (sub_pts[s, 0, 1] + sub_pts[s, 1, 1] + sub_pts[s, 2, 1]) / 3.0
            cz = (sub_pts[s, 0, 2] + sub_pts[s, 1, 2] + sub_pts[s, 2, 2]) / 3.0
            if sub_nrm[s, 0] * (px - cx) + sub_nrm[s, 1] * (py - cy) + sub_nrm[s, 2] * (pz - cz) <= eps_len:
                continue
            front = False
            for k in range(3):
                if (nx * (sub_pts[s, k, 0] - px) + ny * (sub_pts[s, k, 1] - py) + nz * (sub_pts[s, k, 2] - pz)) > 0.0:
                    front = True
                    break
            if not front:
                continue
            f = point_polygon_form_factor(sub_pts[s], 3, px, py, pz, nx, ny, nz, work)
            if f <= 0.0:
                continue
            if cls == PENUMBRA and exact:
                load_triangle(sub_pts, s, tri)
                fv, _ = visible_form_factor(tri, f, px, py, pz, nx, ny, nz, eps_len, b_plane, b_link, b_tris,
                                            b_data, clip_work)
                if fv >= 0.0:
                    f = fv
                    cls = LIT
            if cls == PENUMBRA:
                seen = 0
                for j in range(M):
                    ox = samples[j, 0] * sub_pts[s, 0, 0] + samples[j, 1] * sub_pts[s, 1, 0] + samples[j, 2] * sub_pts[s, 2, 0]
                    oy = samples[j, 0] * sub_pts[s, 0, 1] + samples[j, 1] * sub_pts[s, 1, 1] + samples[j, 2] * sub_pts[s, 2, 1]
                    oz = samples[j, 0] * sub_pts[s, 0, 2] + samples[j, 1] * sub_pts[s, 1, 2] + samples[j, 2] * sub_pts[s, 2, 2]
                    dx, dy, dz = px - ox, py - oy, pz - oz
                    dist = math.sqrt(dx * dx + dy * dy + dz * dz)
                    if dist <= 2.0 * eps_len:
                        continue
                    m = eps_len / dist
                    nr += 1
                    if not bsp_occluded_packed(ox, oy, oz, dx, dy, dz, m, 1.0 - m, b_plane, b_link, b_tris, b_data):
                        seen += 1
                f = f * seen / M
            a0 += f * sub_u[s, 0]
            a1 += f * sub_u[s, 1]
            a2 += f * sub_u[s, 2]
        d_rad[v, 0] = vrho[v, 0] * a0
        d_rad[v, 1] = vrho[v, 1] * a1
        d_rad[v, 2] = vrho[v, 2] * a2
        rays[v] = nr


@njit
def plane_hull(pts, nx, ny, nz, eps):
    """Indices of the convex hull's corners (counter-clockwise about n) of
    points ``pts (m, 3)`` lying in one plane of unit normal n, by Andrew's
    monotone chain in the plane's coordinates; points within ``eps`` (a length)
    of the line through their neighbours are dropped, and so are repeats."""
    m = pts.shape[0]
    out = np.empty(0, np.int64)
    if m == 0:
        return out
    # an in-plane basis (u, v)
    fr = hemicube_frame(nx, ny, nz)
    ux, uy, uz = fr[0, 0], fr[0, 1], fr[0, 2]
    vx, vy, vz = fr[1, 0], fr[1, 1], fr[1, 2]
    x = np.empty(m)
    y = np.empty(m)
    for i in range(m):
        x[i] = pts[i, 0] * ux + pts[i, 1] * uy + pts[i, 2] * uz
        y[i] = pts[i, 0] * vx + pts[i, 1] * vy + pts[i, 2] * vz
    idx = np.argsort(y, kind="mergesort")
    idx = idx[np.argsort(x[idx], kind="mergesort")]
    hull = np.empty(2 * m + 1, np.int64)
    k = 0
    for half in range(2):
        start = k
        for jj in range(m):
            i = idx[jj] if half == 0 else idx[m - 1 - jj]
            while k >= start + 2:
                a = hull[k - 2]
                b = hull[k - 1]
                ex = x[b] - x[a]
                ey = y[b] - y[a]
                el = math.sqrt(ex * ex + ey * ey)
                # the signed distance of point i from the line a-b (left is positive)
                if el <= eps:
                    k -= 1  # b repeats a
                    continue
                d = (ex * (y[i] - y[a]) - ey * (x[i] - x[a])) / el
                if d <= eps:
                    k -= 1
                else:
                    break
            hull[k] = i
            k += 1
        k -= 1  # the last point of each half starts the other
    if k < 1:
        k = 1
    # drop a last corner that repeats the first (all points within eps)
    out = hull[:k].copy()
    if k == 2:
        dx = x[out[1]] - x[out[0]]
        dy = y[out[1]] - y[out[0]]
        if math.sqrt(dx * dx + dy * dy) <= eps:
            out = out[:1].copy()
    return out


@pjit
def patch_form_factors(pts, nrm, sub_pts, sub_nrm, out):
    """``out[i]``: the unoccluded form factor from point ``pts[i]`` (unit normal
    ``nrm[i]``) to the union of the triangles ``sub_pts (k, 3, 3)`` (unit
    normals ``sub_nrm``; a triangle the point is behind counts 0), by Baum's
    formula per triangle (the parts behind the point's tangent plane clipped)."""
    n = pts.shape[0]
    k = sub_pts.shape[0]
    for i in prange(n):
        work = np.empty((MAX_POLY, 3))
        f = 0.0
        for s in range(k):
            cx = (sub_pts[s, 0, 0] + sub_pts[s, 1, 0] + sub_pts[s, 2, 0]) / 3.0
            cy = (sub_pts[s, 0, 1] + sub_pts[s, 1, 1] + sub_pts[s, 2, 1]) / 3.0
            cz = (sub_pts[s, 0, 2] + sub_pts[s, 1, 2] + sub_pts[s, 2, 2]) / 3.0
            if sub_nrm[s, 0] * (pts[i, 0] - cx) + sub_nrm[s, 1] * (pts[i, 1] - cy) + sub_nrm[s, 2] * (pts[i, 2] - cz) <= 0.0:
                continue
            f += point_polygon_form_factor(sub_pts[s], 3, pts[i, 0], pts[i, 1], pts[i, 2],
                                           nrm[i, 0], nrm[i, 1], nrm[i, 2], work)
        out[i] = f


@pjit
def edge_boundary_splits(pa, pb, planes, start, count, t_lo, eps, out):
    """Where to split the edges ``pa[e] - pb[e]`` so that the new point lies on a
    shadow boundary: ``out[e]`` is the parameter t (point ``pa + t (pb - pa)``)
    of the edge's crossing with a facet of some volume (a point of a volume's
    plane that the volume's other planes keep, within ``eps``) nearest to the
    midpoint, among crossings with ``t_lo <= t <= 1 - t_lo``; 0.5 (the
    midpoint) where there is none.  The edge must cross the plane strictly (its
    ends more than ``eps`` on either side)."""
    E = pa.shape[0]
    for e in prange(E):
        best = 0.5
        gap = math.inf
        ax, ay, az = pa[e, 0], pa[e, 1], pa[e, 2]
        dx, dy, dz = pb[e, 0] - ax, pb[e, 1] - ay, pb[e, 2] - az
        for v in range(start.shape[0]):
            s, c = start[v], count[v]
            for j in range(s, s + c):
                da = planes[j, 0] * ax + planes[j, 1] * ay + planes[j, 2] * az - planes[j, 3]
                db = da + planes[j, 0] * dx + planes[j, 1] * dy + planes[j, 2] * dz
                if not ((da < -eps and db > eps) or (da > eps and db < -eps)):
                    continue
                t = da / (da - db)
                if t < t_lo or t > 1.0 - t_lo or abs(t - 0.5) >= gap:
                    continue
                x, y, z = ax + t * dx, ay + t * dy, az + t * dz
                on = True
                for k in range(s, s + c):
                    if k != j and planes[k, 0] * x + planes[k, 1] * y + planes[k, 2] * z - planes[k, 3] > eps:
                        on = False
                        break
                if on:
                    best = t
                    gap = abs(t - 0.5)
        out[e] = best
