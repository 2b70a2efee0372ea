"""Numba kernels for the approximate form-factor estimators of thesis chapter 3.

All kernels return the *point* form factor ``F(dA_j -> A_i)`` from receiving
points to a source (or a set of source disks); the public wrappers in
``radiosity_usd.formfactors`` validate input and document the convention.

* disk sums (Wallace, Eq. 4/5; Wong, Eq. 6): ``sum_k A_k F_{k-j} / dA_j``;
* the hemicube (Cohen & Greenberg 1985, thesis Eq. 2): the receiving patch,
  a small square, is projected onto the five faces of a hemicube over the
  source centre; the delta form factors of the pixels whose centres its image
  covers are summed into ``F(A_i -> A_j)``, turned into ``F(dA_j -> A_i)`` by
  reciprocity.

Every result is clamped to the physical range [0, 1] (a point form factor to
anything is at most 1); the approximations exceed it near the source.
Each output element is written by exactly one ``prange`` iteration with a
serial inner loop, so results do not depend on the thread count.
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import njit, pjit, prange
from .formfactor import point_polygon_form_factor

#: ``formula`` codes of :func:`disk_sum_form_factors`.
WALLACE = 0
WONG = 1

#: ``mode`` codes of the hemicube coverage.
COVER_CENTRE = 0
COVER_AREA = 1

#: Clipped receiving-patch image: a quad cut by 5 planes has at most 9 vertices.
_MAX_CLIP = 24

#: Largest shadow polygon: an occluder of <= 7 vertices clipped by a source of <= 7 edges.
MAX_SHADOW = 16


@njit
def wallace_disk(cos_k, cos_j, r2, area):
    """Eq. 4 as a point form factor: ``A_k cos(theta_k) cos(theta_j) / (pi r^2 + A_k)``."""
    return area * cos_k * cos_j / (math.pi * r2 + area)


@njit
def wong_disk(cos_k, cos_j, r2, area):
    """Eq. 6 as a point form factor (thesis appendix).

    ``A_k cc / (pi r^2 + A_k - 2 pi r R sin) * sqrt(a-)/sqrt(a+)`` with
    ``a+- = r^2 + R^2 +- 2 r R sin(theta_k)``; since ``pi a- = pi r^2 + A_k -
    2 pi r R sin`` this is ``R^2 cc / sqrt(a- a+)``, singular only on the rim.
    """
    rr = area / math.pi
    r = math.sqrt(r2)
    s = math.sqrt(max(0.0, 1.0 - cos_k * cos_k))
    am = r2 + rr - 2.0 * r * math.sqrt(rr) * s
    ap = r2 + rr + 2.0 * r * math.sqrt(rr) * s
    den = math.sqrt(max(am, 0.0) * ap)
    if den <= 0.0:
        return math.inf
    return rr * cos_k * cos_j / den


@pjit
def disk_sum_form_factors(points, normals, centres, disk_normal, areas, visible, formula):
    """``F(dA_j -> A_i)`` of a source made of disks (Eq. 5 with Eq. 4 or Eq. 6 per disk).

    points, normals : (k, 3); centres : (m, 3) disk centres; disk_normal : (3,)
    unit; areas : (m,) disk areas; visible : (k, m) uint8, or shape (0, 0) for
    all visible; formula : WALLACE or WONG.  Returns (k,) in [0, 1].
    """
    k = points.shape[0]
    m = centres.shape[0]
    use_vis = visible.shape[0] == k and visible.shape[1] == m
    out = np.empty(k)
    for i in prange(k):
        total = 0.0
        for d in range(m):
            if use_vis and visible[i, d] == 0:
                continue
            dx = points[i, 0] - centres[d, 0]
            dy = points[i, 1] - centres[d, 1]
            dz = points[i, 2] - centres[d, 2]
            r2 = dx * dx + dy * dy + dz * dz
            if r2 <= 0.0:
                total = math.inf
                continue
            r = math.sqrt(r2)
            # theta_k at the disk (its normal vs the direction to the point), theta_j at the receiver
            cos_k = (dx * disk_normal[0] + dy * disk_normal[1] + dz * disk_normal[2]) / r
            cos_j = -(dx * normals[i, 0] + dy * normals[i, 1] + dz * normals[i, 2]) / r
            if cos_k <= 0.0 or cos_j <= 0.0:
                continue
            cos_k = min(cos_k, 1.0)
            cos_j = min(cos_j, 1.0)
            if formula == WALLACE:
                total += wallace_disk(cos_k, cos_j, r2, areas[d])
            else:
                total += wong_disk(cos_k, cos_j, r2, areas[d])
        if not total >= 0.0:  # NaN guard
            total = 0.0
        out[i] = min(total, 1.0)
    return out


@njit
def _clip_2d_cone(poly, n, axis, sign, out):
    """Sutherland-Hodgman clip of (depth, s, t) rows to ``sign * coord[axis] <= depth``.

    ``axis`` 1 or 2 (s or t); ``sign`` +1 or -1; with ``axis = -1`` the plane
    is ``t >= 0`` (the source plane for the side faces).  Returns the count kept.
    """
    n_out = 0
    for i in range(n):
        j = (i + 1) % n
        if axis < 0:
            da = poly[i, 2]
            db = poly[j, 2]
        else:
            da = poly[i, 0] - sign * poly[i, axis]
            db = poly[j, 0] - sign * poly[j, axis]
        if da >= 0.0:
            out[n_out, 0] = poly[i, 0]
            out[n_out, 1] = poly[i, 1]
            out[n_out, 2] = poly[i, 2]
            n_out += 1
        if (da >= 0.0) != (db >= 0.0):
            s = da / (da - db)
            out[n_out, 0] = poly[i, 0] + s * (poly[j, 0] - poly[i, 0])
            out[n_out, 1] = poly[i, 1] + s * (poly[j, 1] - poly[i, 1])
            out[n_out, 2] = poly[i, 2] + s * (poly[j, 2] - poly[i, 2])
            n_out += 1
    return n_out


@njit
def _inside(poly, n, orient, x, y):
    """Is (x, y) inside the convex 2-D polygon ``poly[:n, 1:3]`` of orientation ``orient``?"""
    for c in range(n):
        e = (c + 1) % n
        ex = orient * (poly[e, 1] - poly[c, 1])
        ey = orient * (poly[e, 2] - poly[c, 2])
        cr = orient * ((poly[e, 1] - poly[c, 1]) * (y - poly[c, 2]) - (poly[e, 2] - poly[c, 2]) * (x - poly[c, 1]))
        if cr < 0.0:
            return False
        # a point exactly on an edge belongs to one side only (a top-left rule), so that
        # neighbouring patches sharing the edge do not both count the pixel
        if cr == 0.0 and not (ey > 0.0 or (ey == 0.0 and ex < 0.0)):
            return False
    return True


@njit
def _clip_2d_axis(src, n, col, bound, upper, dst):
    """Clip 2-D polygon rows (cols 1, 2) to ``coord <= bound`` (upper) or ``>= bound``."""
    n_out = 0
    for i in range(n):
        j = (i + 1) % n
        da = bound - src[i, col] if upper else src[i, col] - bound
        db = bound - src[j, col] if upper else src[j, col] - bound
        if da >= 0.0:
            dst[n_out, 1] = src[i, 1]
            dst[n_out, 2] = src[i, 2]
            n_out += 1
        if (da >= 0.0) != (db >= 0.0):
            s = da / (da - db)
            dst[n_out, 1] = src[i, 1] + s * (src[j, 1] - src[i, 1])
            dst[n_out, 2] = src[i, 2] + s * (src[j, 2] - src[i, 2])
            n_out += 1
    return n_out


@njit
def _pixel_fraction(poly, n, orient, sc, tc, px, c, d):
    """Fraction of the pixel centred at (sc, tc) with side ``px`` covered by the convex polygon."""
    h = 0.5 * px
    inside = 0
    for cs in (-1.0, 1.0):
        for ct in (-1.0, 1.0):
            if _inside(poly, n, orient, sc + cs * h, tc + ct * h):
                inside += 1
    if inside == 4:
        return 1.0
    m = _clip_2d_axis(poly, n, 1, sc + h, True, c)
    m = _clip_2d_axis(c, m, 1, sc - h, False, d) if m >= 3 else 0
    m = _clip_2d_axis(d, m, 2, tc + h, True, c) if m >= 3 else 0
    m = _clip_2d_axis(c, m, 2, tc - h, False, d) if m >= 3 else 0
    if m < 3:
        return 0.0
    area2 = 0.0
    for i in range(m):
        j = (i + 1) % m
        area2 += d[i, 1] * d[j, 2] - d[j, 1] * d[i, 2]
    return min(1.0, abs(area2) / (2.0 * px * px))


@njit
def _face_coverage(quad, face, res, mode, a, b, sa, sb):
    """Sum of delta form factors of one hemicube face's pixels covered by ``quad``.

    quad : (4, 3) receiving patch corners in the source frame (u, v, n);
    face 0 = top (n = 1), 1..4 = sides u = +1, u = -1, v = +1, v = -1;
    mode : COVER_CENTRE (a pixel counts if its centre is covered, the classic
    z-buffer hemicube) or COVER_AREA (each pixel weighted by the covered
    fraction of its square, an anti-aliased hemicube);
    a, b, sa, sb : scratch (_MAX_CLIP, 3).
    """
    # face coordinates: depth along the face axis, (s, t) on the face, t = height on sides
    for c in range(4):
        x, y, z = quad[c, 0], quad[c, 1], quad[c, 2]
        if face == 0:
            a[c, 0], a[c, 1], a[c, 2] = z, x, y
        elif face == 1:
            a[c, 0], a[c, 1], a[c, 2] = x, y, z
        elif face == 2:
            a[c, 0], a[c, 1], a[c, 2] = -x, y, z
        elif face == 3:
            a[c, 0], a[c, 1], a[c, 2] = y, x, z
        else:
            a[c, 0], a[c, 1], a[c, 2] = -y, x, z
    n = 4
    # the face's view frustum: |s| <= depth, |t| <= depth (t >= 0 on the sides)
    n = _clip_2d_cone(a, n, 1, 1.0, b)
    if n < 3:
        return 0.0
    n = _clip_2d_cone(b, n, 1, -1.0, a)
    if n < 3:
        return 0.0
    n = _clip_2d_cone(a, n, 2, 1.0, b)
    if n < 3:
        return 0.0
    if face == 0:
        n = _clip_2d_cone(b, n, 2, -1.0, a)
    else:
        n = _clip_2d_cone(b, n, -1, 1.0, a)
    if n < 3:
        return 0.0
    # central projection onto the face plane depth = 1
    smin, smax, tmin, tmax = 1e300, -1e300, 1e300, -1e300
    for c in range(n):
        d = a[c, 0]
        if d <= 1e-300:
            # the image reaches the hemicube centre: it covers a whole face neighbourhood;
            # nudge to a tiny positive depth (the clip planes keep |s|, |t| <= depth)
            d = 1e-300
        a[c, 1] = a[c, 1] / d
        a[c, 2] = a[c, 2] / d
        smin = min(smin, a[c, 1])
        smax = max(smax, a[c, 1])
        tmin = min(tmin, a[c, 2])
        tmax = max(tmax, a[c, 2])
    px = 2.0 / res
    rows = res if face == 0 else res // 2
    t0 = -1.0 if face == 0 else 0.0
    i0 = max(0, int(math.floor((smin + 1.0) / px - 0.5)))
    i1 = min(res - 1, int(math.ceil((smax + 1.0) / px - 0.5)))
    j0 = max(0, int(math.floor((tmin - t0) / px - 0.5)))
    j1 = min(rows - 1, int(math.ceil((tmax - t0) / px - 0.5)))
    # orientation of the projected convex polygon
    area2 = 0.0
    for c in range(n):
        e = (c + 1) % n
        area2 += a[c, 1] * a[e, 2] - a[e, 1] * a[c, 2]
    if area2 == 0.0:
        return 0.0
    orient = 1.0 if area2 > 0.0 else -1.0
    total = 0.0
    for jj in range(j0, j1 + 1):
        tc = t0 + (jj + 0.5) * px
        for ii in range(i0, i1 + 1):
            sc = -1.0 + (ii + 0.5) * px
            if mode == COVER_CENTRE:
                frac = 1.0 if _inside(a, n, orient, sc, tc) else 0.0
            else:
                frac = _pixel_fraction(a, n, orient, sc, tc, px, sa, sb)
            if frac > 0.0:
                q = sc * sc + tc * tc + 1.0
                # delta form factors (Cohen & Greenberg 1985): top 1/(pi q^2), side t/(pi q^2)
                w = 1.0 if face == 0 else tc
                total += frac * w * px * px / (math.pi * q * q)
    return total


@pjit
def hemicube_form_factors(points, normals, half_sides, centre, frame, res, mode, visible):
    """``F(dA_j -> A_i)`` by a hemicube of ``res`` x ``res`` top pixels over the source centre.

    points, normals : (k, 3); half_sides : (k,) half the side of each receiving
    square patch (area ``(2 h)^2``); centre : (3,); frame : (3, 3) rows u, v, n
    (orthonormal, n the source's emitting normal); res : even int;
    mode : COVER_CENTRE or COVER_AREA (see :func:`_face_coverage`);
    visible : (k,) uint8 (centre-to-point visibility) or shape (0,) for all visible.
    ``source_area`` is applied by the caller: the kernel returns ``F(A_i -> A_j)``
    (the hemicube sum) divided by the receiving area.
    """
    k = points.shape[0]
    use_vis = visible.shape[0] == k
    out = np.empty(k)
    for i in prange(k):
        if use_vis and visible[i] == 0:
            out[i] = 0.0
            continue
        nx, ny, nz = normals[i, 0], normals[i, 1], normals[i, 2]
        # the receiving patch is one-sided: it must face the source centre
        if nx * (centre[0] - points[i, 0]) + ny * (centre[1] - points[i, 1]) + nz * (centre[2] - points[i, 2]) <= 0.0:
            out[i] = 0.0
            continue
        # two tangent axes of the receiving square
        if abs(nx) < 0.9:
            ax, ay, az = 1.0, 0.0, 0.0
        else:
            ax, ay, az = 0.0, 1.0, 0.0
        t1x, t1y, t1z = ny * az - nz * ay, nz * ax - nx * az, nx * ay - ny * ax
        ln = math.sqrt(t1x * t1x + t1y * t1y + t1z * t1z)
        t1x, t1y, t1z = t1x / ln, t1y / ln, t1z / ln
        t2x, t2y, t2z = ny * t1z - nz * t1y, nz * t1x - nx * t1z, nx * t1y - ny * t1x
        h = half_sides[i]
        quad = np.empty((4, 3))
        a = np.empty((_MAX_CLIP, 3))
        b = np.empty((_MAX_CLIP, 3))
        c2 = np.empty((_MAX_CLIP, 3))
        d2 = np.empty((_MAX_CLIP, 3))
        for c in range(4):
            su = -1.0 if c == 0 or c == 3 else 1.0
            sv = -1.0 if c < 2 else 1.0
            wx = points[i, 0] + h * (su * t1x + sv * t2x) - centre[0]
            wy = points[i, 1] + h * (su * t1y + sv * t2y) - centre[1]
            wz = points[i, 2] + h * (su * t1z + sv * t2z) - centre[2]
            for r in range(3):
                quad[c, r] = wx * frame[r, 0] + wy * frame[r, 1] + wz * frame[r, 2]
        f = 0.0
        for face in range(5):
            f += _face_coverage(quad, face, res, mode, a, b, c2, d2)
        out[i] = f / (4.0 * h * h)
    return out


@njit
def _clip_to_edge_2d(src, n, ax, ay, bx, by, orient, dst):
    """Clip 2-D polygon rows (cols 0, 1) to the inner side of edge a -> b of a convex polygon."""
    n_out = 0
    for i in range(n):
        j = (i + 1) % n
        da = orient * ((bx - ax) * (src[i, 1] - ay) - (by - ay) * (src[i, 0] - ax))
        db = orient * ((bx - ax) * (src[j, 1] - ay) - (by - ay) * (src[j, 0] - ax))
        if da >= 0.0:
            dst[n_out, 0] = src[i, 0]
            dst[n_out, 1] = src[i, 1]
            n_out += 1
        if (da >= 0.0) != (db >= 0.0):
            s = da / (da - db)
            dst[n_out, 0] = src[i, 0] + s * (src[j, 0] - src[i, 0])
            dst[n_out, 1] = src[i, 1] + s * (src[j, 1] - src[i, 1])
            n_out += 1
    return n_out


@pjit
def shadowed_form_factors(points, normals, source, obstacle, centre, frame):
    """Exact ``F(dA_j -> visible part of the source)`` behind one convex occluder.

    source : (n, 3) convex planar polygon; obstacle : (m, 3) convex polygon in
    front of the source (``frame[2]`` side); centre, frame : the source's
    centroid and (u, v, n) rows.  For a point farther from the source plane
    than every obstacle vertex, the obstacle's shadow (its central projection
    from the point onto the source plane) is clipped to the source and Baum's
    formula of it is subtracted from the source's: the visible part is
    ``source minus shadow``.  Points not above the whole obstacle are unblocked
    (every ray from them to the source stays below it); points behind the
    source plane get 0.  Returns (k,).
    """
    k = points.shape[0]
    n_src = source.shape[0]
    n_obs = obstacle.shape[0]
    out = np.empty(k)
    # source in 2-D plane coordinates and its orientation
    src2 = np.empty((n_src, 2))
    for v in range(n_src):
        dx = source[v, 0] - centre[0]
        dy = source[v, 1] - centre[1]
        dz = source[v, 2] - centre[2]
        src2[v, 0] = dx * frame[0, 0] + dy * frame[0, 1] + dz * frame[0, 2]
        src2[v, 1] = dx * frame[1, 0] + dy * frame[1, 1] + dz * frame[1, 2]
    area2 = 0.0
    for v in range(n_src):
        w = (v + 1) % n_src
        area2 += src2[v, 0] * src2[w, 1] - src2[w, 0] * src2[v, 1]
    orient = 1.0 if area2 > 0.0 else -1.0
    for i in prange(k):
        work = np.empty((MAX_SHADOW, 3))
        px, py, pz = points[i, 0], points[i, 1], points[i, 2]
        nx, ny, nz = normals[i, 0], normals[i, 1], normals[i, 2]
        full = point_polygon_form_factor(source, n_src, px, py, pz, nx, ny, nz, work)
        hp = (px - centre[0]) * frame[2, 0] + (py - centre[1]) * frame[2, 1] + (pz - centre[2]) * frame[2, 2]
        above = hp > 0.0
        for v in range(n_obs):
            ho = ((obstacle[v, 0] - centre[0]) * frame[2, 0] + (obstacle[v, 1] - centre[1]) * frame[2, 1]
                  + (obstacle[v, 2] - centre[2]) * frame[2, 2])
            if not (0.0 < ho < hp):
                above = False
        if hp <= 0.0:
            out[i] = 0.0
            continue
        if not above:
            out[i] = full
            continue
        a = np.empty((MAX_SHADOW, 2))
        b = np.empty((MAX_SHADOW, 2))
        for v in range(n_obs):
            ho = ((obstacle[v, 0] - centre[0]) * frame[2, 0] + (obstacle[v, 1] - centre[1]) * frame[2, 1]
                  + (obstacle[v, 2] - centre[2]) * frame[2, 2])
            t = hp / (hp - ho)  # ray point -> vertex reaches the source plane at parameter t > 1
            qx = px + t * (obstacle[v, 0] - px) - centre[0]
            qy = py + t * (obstacle[v, 1] - py) - centre[1]
            qz = pz + t * (obstacle[v, 2] - pz) - centre[2]
            a[v, 0] = qx * frame[0, 0] + qy * frame[0, 1] + qz * frame[0, 2]
            a[v, 1] = qx * frame[1, 0] + qy * frame[1, 1] + qz * frame[1, 2]
        m = n_obs
        for e in range(n_src):
            f = (e + 1) % n_src
            # Sutherland-Hodgman: the shadow against each source edge
            m = _clip_to_edge_2d(a, m, src2[e, 0], src2[e, 1], src2[f, 0], src2[f, 1], orient, b)
            for v in range(m):
                a[v, 0] = b[v, 0]
                a[v, 1] = b[v, 1]
            if m < 3:
                break
        shadow = 0.0
        if m >= 3:
            poly = np.empty((m, 3))
            for v in range(m):
                for r in range(3):
                    poly[v, r] = centre[r] + a[v, 0] * frame[0, r] + a[v, 1] * frame[1, r]
            shadow = point_polygon_form_factor(poly, m, px, py, pz, nx, ny, nz, work)
        out[i] = max(0.0, full - shadow)
    return out
