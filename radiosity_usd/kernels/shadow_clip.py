"""Exact visible part of a subsource seen from a receiving vertex (thesis ch. 5, per point).

From a point p, an occluder hides the part of a subsource triangle S that its
central projection onto S's plane covers.  :func:`visible_form_factor` finds
every scene triangle that meets the tetrahedron (p, S) by walking the BSP tree
(:func:`tetra_occluders`), clips each to the tetrahedron, projects it from p
onto S's plane and subtracts it from the visible fragments of S (convex
polygons, cut along the projected triangle's edges), then sums Baum's formula
(Eq. 3) over what is left.  No sampling: the answer is exact up to rounding,
and only the dropped slivers (below ``SLIVER_REL`` of S's area) and the
margins at both ends (occluders within ``NEAR_REL`` of the height of p over
S's plane from p or from that plane are ignored, as a ray ignores hits within
``eps_len`` of its ends) differ from the true visible part.

The solver uses it where one ray per subsource is not enough: at the vertices
of a shot's penumbrae (:func:`radiosity_usd.kernels.shoot.clip_penumbrae`).
"""

from __future__ import annotations

import math

import numpy as np

from numba import carray

from ._jit import njit
from .bsp import SLAB_REL_TOL, _stack_f64, _stack_i32, _stack_i64
from .formfactor import point_polygon_form_factor

#: candidate occluders one tetrahedron may collect; more: the caller falls back
MAX_CANDIDATES = 512

#: visible fragments of one subsource, and vertices per fragment
MAX_FRAGMENTS = 256
FRAGMENT_VERTICES = 24

#: distances to a shadow edge below this share of the subsource's size count as on it
LINE_REL = 1e-10

#: the tetrahedron vertex-subsource is cut short by this share of its height at
#: both ends: occluders nearer than that to the vertex or to the subsource's
#: plane do not count (a ray ignores hits within eps_len of its ends)
NEAR_REL = 1e-6

#: fragments and projected occluders below this share of the subsource's area are dropped
SLIVER_REL = 1e-12


@njit
def _clip_keep_inside(poly, n, a, b, c, w, out):
    """Sutherland-Hodgman: keep the part of ``poly[:n]`` with ``a x + b y + c z < w``
    (``w`` already lowered by the tolerance: a polygon lying in the plane is dropped)."""
    m = 0
    for i in range(n):
        j = (i + 1) % n
        da = a * poly[i, 0] + b * poly[i, 1] + c * poly[i, 2] - w
        db = a * poly[j, 0] + b * poly[j, 1] + c * poly[j, 2] - w
        if da < 0.0:
            out[m, 0] = poly[i, 0]
            out[m, 1] = poly[i, 1]
            out[m, 2] = poly[i, 2]
            m += 1
        if (da < 0.0) != (db < 0.0):
            s = da / (da - db)
            out[m, 0] = poly[i, 0] + s * (poly[j, 0] - poly[i, 0])
            out[m, 1] = poly[i, 1] + s * (poly[j, 1] - poly[i, 1])
            out[m, 2] = poly[i, 2] + s * (poly[j, 2] - poly[i, 2])
            m += 1
    return m


@njit
def _apart(planes, b_data, t):
    """Whether triangle ``t`` (a row of ``tri_data``) has all its corners
    outside one of the tetrahedron's five ``planes``: then it misses it."""
    x0 = b_data[t, 0]
    y0 = b_data[t, 1]
    z0 = b_data[t, 2]
    for pl in range(5):
        a = planes[pl, 0]
        b = planes[pl, 1]
        c = planes[pl, 2]
        lim = planes[pl, 3]
        d0 = a * x0 + b * y0 + c * z0
        if (d0 >= lim and d0 + a * b_data[t, 3] + b * b_data[t, 4] + c * b_data[t, 5] >= lim
                and d0 + a * b_data[t, 6] + b * b_data[t, 7] + c * b_data[t, 8] >= lim):
            return True
    return False


@njit
def _walk_occluders(pts, n_pts, big, planes, filtered, b_plane, b_link, b_tris, b_data, stack, cand):
    """The BSP walk of :func:`region_occluders` and :func:`tetra_occluders`:
    the triangles stored in the nodes that the convex hull of ``pts[:n_pts]``
    reaches (whose subtree box meets the points' box, and whose plane has
    points within ``SLAB_REL_TOL (|w| + big)`` of it or on both sides), in walk
    order; when ``filtered``, without repeats and not those wholly outside one of
    the five ``planes`` (:func:`_apart`); else with a triangle held by several
    nodes once per node (the caller removes the repeats).  A node's own triangles lie in its
    plane, so they are listed only where the hull meets the plane (as a ray
    tests them only where it crosses it).  Returns the count, or -1 when
    ``cand`` or ``stack`` is too small."""
    if b_plane.shape[0] == 0:
        return 0
    lox = np.inf
    loy = np.inf
    loz = np.inf
    hix = -np.inf
    hiy = -np.inf
    hiz = -np.inf
    for q in range(n_pts):
        lox = min(lox, pts[q, 0])
        loy = min(loy, pts[q, 1])
        loz = min(loz, pts[q, 2])
        hix = max(hix, pts[q, 0])
        hiy = max(hiy, pts[q, 1])
        hiz = max(hiz, pts[q, 2])
    n_c = 0
    sp = 0
    node = 0
    while True:
        # a subtree whose box (packed layout, kernels.bsp) misses the points'
        # box holds nothing that can meet their hull
        if node >= 0 and (b_plane[node, 4] > hix or b_plane[node, 7] < lox or b_plane[node, 5] > hiy
                          or b_plane[node, 8] < loy or b_plane[node, 6] > hiz or b_plane[node, 9] < loz):
            node = -1
        if node < 0:
            if sp == 0:
                return n_c
            sp -= 1
            node = stack[sp]
            continue
        nx = b_plane[node, 0]
        ny = b_plane[node, 1]
        nz = b_plane[node, 2]
        w = b_plane[node, 3]
        slack = SLAB_REL_TOL * (abs(w) + big)
        n_pos = 0
        n_neg = 0
        for q in range(n_pts):
            d = nx * pts[q, 0] + ny * pts[q, 1] + nz * pts[q, 2] - w
            if d > slack:
                n_pos += 1
            elif d < -slack:
                n_neg += 1
        front = b_link[node, 0]
        back = b_link[node, 1]
        if n_pos == n_pts:
            node = front
            continue
        if n_neg == n_pts:
            node = back
            continue
        first = b_link[node, 2]
        for j in range(first, first + b_link[node, 3]):
            t = b_tris[j]
            if filtered and _apart(planes, b_data, t):
                continue
            seen = False
            if filtered:
                for i in range(n_c):
                    if cand[i] == t:
                        seen = True
                        break
            if not seen:
                if n_c == cand.shape[0]:
                    return -1
                cand[n_c] = t
                n_c += 1
        if back >= 0:
            if sp == stack.shape[0]:
                return -1
            stack[sp] = back
            sp += 1
        node = front


@njit
def region_occluders(pts, n_pts, b_plane, b_link, b_tris, b_data, stack, cand):
    """Scene triangles stored in the BSP nodes that the convex hull of
    ``pts[:n_pts]`` reaches (the walk of :func:`tetra_occluders` with a point
    set for the tetrahedron's six corners, and no per-triangle test), into
    ``cand`` without repeats, in increasing id (sorted: the lists run to
    hundreds, where a search for repeats as they come costs their square).  Returns their count, or -1 when
    ``cand`` or ``stack`` is too small.  A hull that holds several tetrahedra
    (a vertex and all the leaf subsources of one shot) reaches every node each
    of them reaches, with the same or a wider slack, so its list holds each
    one's :func:`tetra_occluders` list: one walk serves them all."""
    big = 0.0
    for q in range(n_pts):
        big = max(big, abs(pts[q, 0]) + abs(pts[q, 1]) + abs(pts[q, 2]))
    n_c = _walk_occluders(pts, n_pts, big, pts, False, b_plane, b_link, b_tris, b_data, stack, cand)
    if n_c <= 1:
        return n_c
    # a triangle cut by node planes is listed once per node holding it: sort, keep one
    cand[:n_c].sort()
    m = 1
    for i in range(1, n_c):
        if cand[i] != cand[m - 1]:
            cand[m] = cand[i]
            m += 1
    return m


@njit
def tetra_occluders(px, py, pz, s, planes, b_plane, b_link, b_tris, b_data, stack, cand, pts):
    """Scene triangles (rows of the packed BSP's ``tri_data``) that may meet
    the tetrahedron (p, s[0], s[1], s[2]) cut short by ``NEAR_REL`` of its
    height at both ends (``planes`` (5, 4), inside ``a x + b y + c z < w``), into
    ``cand`` without repeats: those stored in the BSP nodes it reaches (whose
    subtree box meets its box) and not wholly outside one of its planes.
    Returns their count, or -1 when ``cand`` or ``stack`` is too small.
    Cutting the ends keeps the receiver's plane and the source's plane, which
    the whole tetrahedron touches, from sending the walk down both sides."""
    # the six corners of the cut tetrahedron, into pts (6, 3)
    big = abs(px) + abs(py) + abs(pz)
    for q in range(3):
        big = max(big, abs(s[q, 0]) + abs(s[q, 1]) + abs(s[q, 2]))
        pts[q, 0] = px + NEAR_REL * (s[q, 0] - px)
        pts[q, 1] = py + NEAR_REL * (s[q, 1] - py)
        pts[q, 2] = pz + NEAR_REL * (s[q, 2] - pz)
        pts[3 + q, 0] = s[q, 0] + NEAR_REL * (px - s[q, 0])
        pts[3 + q, 1] = s[q, 1] + NEAR_REL * (py - s[q, 1])
        pts[3 + q, 2] = s[q, 2] + NEAR_REL * (pz - s[q, 2])
    return _walk_occluders(pts, 6, big, planes, True, b_plane, b_link, b_tris, b_data, stack, cand)


#: a point counts as in front of (behind) a part's plane when farther than this share
#: of the magnitude of the numbers involved from it (``|w| + |p|_1``)
SIDE_REL = 1e-9


@njit
def cull_hidden(cand, n_c, px, py, pz, part, part_plane, hole_start, hole_plane, outside):
    """Drop from ``cand[:n_c]`` (occluder triangles) those hidden from p behind
    others of the list: the triangles of a convex part
    (:func:`radiosity_usd.accel.closed_convex_parts`) that face away from p,
    when p is outside the part's solid (in front of one of its triangles in the
    list) and behind or on the planes of all its holes.  Every segment from p
    that meets such a solid enters it through a triangle facing p, which the
    list holds wherever the segment lies in the region the list was made for
    (it holds every triangle meeting the region), so the shadow of the list is
    unchanged.  ``outside`` (int32, at least ``n_c``) is scratch.  Returns the
    new count; the order of what is kept is kept."""
    if part.shape[0] == 0 or n_c <= 0:
        return n_c
    mag = abs(px) + abs(py) + abs(pz)
    n_out = 0
    for ci in range(n_c):
        t = cand[ci]
        c = part[t]
        if c < 0:
            continue
        d = part_plane[t, 0] * px + part_plane[t, 1] * py + part_plane[t, 2] * pz - part_plane[t, 3]
        if d <= SIDE_REL * (abs(part_plane[t, 3]) + mag):
            continue
        seen = False
        for i in range(n_out):
            if outside[i] == c:
                seen = True
                break
        if seen:
            continue
        ok = True
        for h in range(hole_start[c], hole_start[c + 1]):
            dh = hole_plane[h, 0] * px + hole_plane[h, 1] * py + hole_plane[h, 2] * pz - hole_plane[h, 3]
            if dh > SIDE_REL * (abs(hole_plane[h, 3]) + mag):
                ok = False
                break
        if ok and n_out < outside.shape[0]:
            outside[n_out] = c
            n_out += 1
    if n_out == 0:
        return n_c
    m = 0
    for ci in range(n_c):
        t = cand[ci]
        c = part[t]
        keep = True
        if c >= 0:
            d = part_plane[t, 0] * px + part_plane[t, 1] * py + part_plane[t, 2] * pz - part_plane[t, 3]
            if d < -SIDE_REL * (abs(part_plane[t, 3]) + mag):
                for i in range(n_out):
                    if outside[i] == c:
                        keep = False
                        break
        if keep:
            cand[m] = t
            m += 1
    return m


@njit
def _split_by_line(src, n, ax, ay, ex, ey, keep_left, out):
    """The part of convex polygon ``src[:n]`` (2D) left (``keep_left``) or right
    of the line through a with direction e; returns its vertex count."""
    m = 0
    for i in range(n):
        j = (i + 1) % n
        di = ex * (src[i, 1] - ay) - ey * (src[i, 0] - ax)
        dj = ex * (src[j, 1] - ay) - ey * (src[j, 0] - ax)
        if not keep_left:
            di = -di
            dj = -dj
        if di >= 0.0:
            out[m, 0] = src[i, 0]
            out[m, 1] = src[i, 1]
            m += 1
        if (di >= 0.0) != (dj >= 0.0):
            t = di / (di - dj)
            out[m, 0] = src[i, 0] + t * (src[j, 0] - src[i, 0])
            out[m, 1] = src[i, 1] + t * (src[j, 1] - src[i, 1])
            m += 1
    return m


@njit
def _area2(poly, n):
    """Twice the signed area of 2D polygon ``poly[:n]`` (counter-clockwise positive)."""
    a = 0.0
    for i in range(n):
        j = (i + 1) % n
        a += poly[i, 0] * poly[j, 1] - poly[j, 0] * poly[i, 1]
    return a


@njit
def _source_frame(s, px, py, pz, planes):
    """The frame of source triangle ``s`` (3, 3) seen from p, and the tetrahedron
    (p, s) cut short by ``NEAR_REL`` of its height at both ends, into ``planes``
    (5, 4), inside ``a x + b y + c z < w``: three sides through p, then S's plane
    raised and p's height lowered.  Returns the in-plane unit axes u, v (u along
    the first edge), the unit normal h towards p, h . s[0], p's height over S's
    plane (``-1`` for a degenerate S, planes unset) and p's coordinates u, v in
    the frame (origin s[0])."""
    # the source's frame: origin s0, in-plane axes u, v (S counter-clockwise), winding normal m
    ux = s[1, 0] - s[0, 0]
    uy = s[1, 1] - s[0, 1]
    uz = s[1, 2] - s[0, 2]
    wx = s[2, 0] - s[0, 0]
    wy = s[2, 1] - s[0, 1]
    wz = s[2, 2] - s[0, 2]
    mx = uy * wz - uz * wy
    my = uz * wx - ux * wz
    mz = ux * wy - uy * wx
    ml = math.sqrt(mx * mx + my * my + mz * mz)
    ul = math.sqrt(ux * ux + uy * uy + uz * uz)
    if ml <= 0.0 or ul <= 0.0:
        return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0
    mx /= ml
    my /= ml
    mz /= ml
    ux /= ul
    uy /= ul
    uz /= ul
    vx = my * uz - mz * uy
    vy = mz * ux - mx * uz
    vz = mx * uy - my * ux
    # heights over S's plane, measured towards p
    hp = mx * (px - s[0, 0]) + my * (py - s[0, 1]) + mz * (pz - s[0, 2])
    sgn = 1.0
    if hp < 0.0:
        sgn = -1.0
        hp = -hp
    for i in range(3):
        a0 = s[i, 0] - px
        a1 = s[i, 1] - py
        a2 = s[i, 2] - pz
        j = (i + 1) % 3
        b0 = s[j, 0] - px
        b1 = s[j, 1] - py
        b2 = s[j, 2] - pz
        c0 = a1 * b2 - a2 * b1
        c1 = a2 * b0 - a0 * b2
        c2 = a0 * b1 - a1 * b0
        o = (i + 2) % 3
        if c0 * (s[o, 0] - px) + c1 * (s[o, 1] - py) + c2 * (s[o, 2] - pz) > 0.0:
            c0 = -c0
            c1 = -c1
            c2 = -c2
        planes[i, 0] = c0
        planes[i, 1] = c1
        planes[i, 2] = c2
        planes[i, 3] = c0 * px + c1 * py + c2 * pz
    hx = sgn * mx
    hy = sgn * my
    hz = sgn * mz
    h0 = hx * s[0, 0] + hy * s[0, 1] + hz * s[0, 2]
    planes[3, 0] = -hx
    planes[3, 1] = -hy
    planes[3, 2] = -hz
    planes[3, 3] = -(h0 + NEAR_REL * hp)
    planes[4, 0] = hx
    planes[4, 1] = hy
    planes[4, 2] = hz
    planes[4, 3] = h0 + hp - NEAR_REL * hp
    # p in the frame, for the projection x = p + t (q - p), t = hp / (hp - h(q))
    rx = px - s[0, 0]
    ry = py - s[0, 1]
    rz = pz - s[0, 2]
    return ux, uy, uz, vx, vy, vz, hx, hy, hz, h0, hp, rx * ux + ry * uy + rz * uz, rx * vx + ry * vy + rz * vz


@njit
def _project_occluder(k, b_data, planes, px, py, pz, pu, pv, ux, uy, uz, vx, vy, vz, hx, hy, hz, h0, hp,
                      poly_a, poly_b, cut):
    """Occluder triangle ``k`` (a row of ``tri_data``) clipped to the cut
    tetrahedron's ``planes`` (:func:`_source_frame`) and projected from p onto
    S's plane, in S's frame (p at ``pu, pv``), into ``cut``; its vertex count
    (below 3: nothing of it is inside)."""
    for q in range(3):
        poly_a[0, q] = b_data[k, q]
        poly_a[1, q] = b_data[k, q] + b_data[k, 3 + q]
        poly_a[2, q] = b_data[k, q] + b_data[k, 6 + q]
    m = 3
    src = poly_a
    dst = poly_b
    for pl in range(5):
        m = _clip_keep_inside(src, m, planes[pl, 0], planes[pl, 1], planes[pl, 2], planes[pl, 3], dst)
        src, dst = dst, src
        if m < 3:
            return m
    for q in range(m):
        qx = src[q, 0] - px
        qy = src[q, 1] - py
        qz = src[q, 2] - pz
        hq = hx * src[q, 0] + hy * src[q, 1] + hz * src[q, 2] - h0
        t = hp / (hp - hq)
        cut[q, 0] = pu + t * (qx * ux + qy * uy + qz * uz)
        cut[q, 1] = pv + t * (qx * vx + qy * vy + qz * vz)
    return m


@njit
def source_hidden(s, px, py, pz, eps_len, b_plane, b_link, b_tris, b_data, stack, cand, pts, planes, poly_a, poly_b,
                  cut):
    """Whether some scene triangle hides part of triangle ``s`` (3, 3) from p:
    1 if one does, 0 if none does, -1 when ``cand`` or ``stack`` was too small.

    The shadow volume of an occluder O with respect to a source S (thesis ch. 5:
    its penumbra volume, which holds its umbra) is the set of points from which
    O meets the tetrahedron (p, S).  So whether p lies in any occluder's volume
    is found from p's side, without building the volumes: the occluders of
    :func:`visible_form_factor_among` (the BSP walk of the tetrahedron cut short
    at both ends, each candidate clipped to it and projected onto S), stopping at
    the first whose projection is larger than the clip's sliver (below that, the
    clip drops it too).  Buffers: ``stack`` (128,) int64, ``cand`` (n,) int32,
    ``pts`` (6, 3), ``planes`` (5, 4), ``poly_a``, ``poly_b`` (16, 3), ``cut`` (16, 2)."""
    ux, uy, uz, vx, vy, vz, hx, hy, hz, h0, hp, pu, pv = _source_frame(s, px, py, pz, planes)
    if hp <= eps_len:
        return 0  # degenerate, or p in S's plane: nothing lies between
    n_c = tetra_occluders(px, py, pz, s, planes, b_plane, b_link, b_tris, b_data, stack, cand, pts)
    if n_c <= 0:
        return -1 if n_c < 0 else 0
    du1 = (s[1, 0] - s[0, 0]) * ux + (s[1, 1] - s[0, 1]) * uy + (s[1, 2] - s[0, 2]) * uz
    dv1 = (s[1, 0] - s[0, 0]) * vx + (s[1, 1] - s[0, 1]) * vy + (s[1, 2] - s[0, 2]) * vz
    du2 = (s[2, 0] - s[0, 0]) * ux + (s[2, 1] - s[0, 1]) * uy + (s[2, 2] - s[0, 2]) * uz
    dv2 = (s[2, 0] - s[0, 0]) * vx + (s[2, 1] - s[0, 1]) * vy + (s[2, 2] - s[0, 2]) * vz
    sliver = SLIVER_REL * 0.5 * abs(du1 * dv2 - du2 * dv1)
    for ci in range(n_c):
        m = _project_occluder(cand[ci], b_data, planes, px, py, pz, pu, pv, ux, uy, uz, vx, vy, vz, hx, hy, hz, h0,
                              hp, poly_a, poly_b, cut)
        if m >= 3 and abs(_area2(cut, m)) > 2.0 * sliver:
            return 1
    return 0


@njit
def visible_form_factor(s, full, px, py, pz, nx, ny, nz, eps_len, b_plane, b_link, b_tris, b_data, work):
    """:func:`visible_form_factor_among` with the occluders found by this
    tetrahedron's own walk (:func:`tetra_occluders`)."""
    return visible_form_factor_among(s, full, px, py, pz, nx, ny, nz, eps_len, b_plane, b_link, b_tris, b_data,
                                     work, work[1], -1, np.zeros(0, np.int32), np.zeros((0, 4)), np.zeros(1, np.int64),
                                     np.zeros((0, 4)))


@njit
def visible_form_factor_among(s, full, px, py, pz, nx, ny, nz, eps_len, b_plane, b_link, b_tris, b_data, work,
                              pre, n_pre, part, part_plane, hole_start, hole_plane):
    """Form factor from vertex p (unit normal n) to the part of triangle ``s``
    (3, 3) that no scene triangle hides from p, and the number of occluders
    clipped; the form factor is -1 when a fixed buffer was too small (the
    caller then keeps its estimate).  ``full`` is the caller's form factor of
    all of ``s`` (:func:`point_polygon_form_factor`), returned as it is when
    nothing hides ``s``.  ``work`` is a :func:`make_work` tuple.  With
    ``n_pre >= 0``, the occluders are those of ``pre[:n_pre]`` (a
    :func:`region_occluders` list of a hull holding the tetrahedron) that are
    not wholly outside one of its planes, in that order; otherwise its own
    :func:`tetra_occluders` walk finds them, less those :func:`cull_hidden`
    finds hidden (``part, part_plane, hole_start, hole_plane``:
    :class:`radiosity_usd.accel.ConvexParts`, empty arrays for none).

    Occluders count between ``NEAR_REL`` of p's height over S's plane above
    that plane and below p, so S's own mesh and the receiver's own faces do not
    hide S, as a ray ignores hits within ``eps_len`` of its ends."""
    stack, cand, pts, planes, poly_a, poly_b, frag, frag_n, nfrag, nfrag_n, cut, cut2, cut3, poly3, ff_work = work
    ux, uy, uz, vx, vy, vz, hx, hy, hz, h0, hp, pu, pv = _source_frame(s, px, py, pz, planes)
    if hp < 0.0:
        return 0.0, 0
    if full <= 0.0 or hp <= eps_len:
        return full, 0
    if n_pre >= 0:
        n_c = 0
        for i in range(n_pre):
            t = pre[i]
            if not _apart(planes, b_data, t):
                if n_c == cand.shape[0]:
                    n_c = -1
                    break
                cand[n_c] = t
                n_c += 1
    else:
        n_c = tetra_occluders(px, py, pz, s, planes, b_plane, b_link, b_tris, b_data, stack, cand, pts)
        n_c = cull_hidden(cand, n_c, px, py, pz, part, part_plane, hole_start, hole_plane, stack)
    if n_c < 0:
        return -1.0, 0
    if n_c == 0:
        return full, 0
    # S in its own frame, the one visible fragment to start with
    frag_n[0] = 3
    for q in range(3):
        dx = s[q, 0] - s[0, 0]
        dy = s[q, 1] - s[0, 1]
        dz = s[q, 2] - s[0, 2]
        frag[0, q, 0] = dx * ux + dy * uy + dz * uz
        frag[0, q, 1] = dx * vx + dy * vy + dz * vz
    area_s = 0.5 * _area2(frag[0], 3)
    sliver = SLIVER_REL * area_s
    # lengths below this are rounding (the subsource's size times LINE_REL)
    lin_tol = LINE_REL * math.sqrt(area_s)
    nf = 1
    n_hit = 0
    for ci in range(n_c):
        if nf == 0:
            break
        n_hit += 1
        m = _project_occluder(cand[ci], b_data, planes, px, py, pz, pu, pv, ux, uy, uz, vx, vy, vz, hx, hy, hz, h0,
                              hp, poly_a, poly_b, cut)
        if m < 3:
            continue
        a2 = _area2(cut, m)
        if abs(a2) <= 2.0 * sliver:
            continue
        if a2 < 0.0:
            for q in range(m // 2):
                for c in range(2):
                    tmp = cut[q, c]
                    cut[q, c] = cut[m - 1 - q, c]
                    cut[m - 1 - q, c] = tmp
        # bounding box of the shadow, for a quick reject
        lo0 = cut[0, 0]
        hi0 = cut[0, 0]
        lo1 = cut[0, 1]
        hi1 = cut[0, 1]
        for q in range(1, m):
            lo0 = min(lo0, cut[q, 0])
            hi0 = max(hi0, cut[q, 0])
            lo1 = min(lo1, cut[q, 1])
            hi1 = max(hi1, cut[q, 1])
        # subtract the shadow from every fragment: what lies right of an edge is kept
        # (visible), what is left of all edges is hidden
        nn = 0
        for f in range(nf):
            fn = frag_n[f]
            flo0 = frag[f, 0, 0]
            fhi0 = flo0
            flo1 = frag[f, 0, 1]
            fhi1 = flo1
            for q in range(1, fn):
                flo0 = min(flo0, frag[f, q, 0])
                fhi0 = max(fhi0, frag[f, q, 0])
                flo1 = min(flo1, frag[f, q, 1])
                fhi1 = max(fhi1, frag[f, q, 1])
            if fhi0 <= lo0 or flo0 >= hi0 or fhi1 <= lo1 or flo1 >= hi1:
                if nn == frag.shape[0]:
                    return -1.0, n_hit
                for q in range(fn):
                    nfrag[nn, q, 0] = frag[f, q, 0]
                    nfrag[nn, q, 1] = frag[f, q, 1]
                nfrag_n[nn] = fn
                nn += 1
                continue
            for q in range(fn):
                cut2[q, 0] = frag[f, q, 0]
                cut2[q, 1] = frag[f, q, 1]
            rest = cut2
            rest_n = fn
            spare = cut3
            for e in range(m):
                g = (e + 1) % m
                ax = cut[e, 0]
                ay = cut[e, 1]
                ex = cut[g, 0] - ax
                ey = cut[g, 1] - ay
                el = math.sqrt(ex * ex + ey * ey)
                if el <= lin_tol:
                    continue
                # which side of the edge the fragment is on, within rounding
                d_lo = np.inf
                d_hi = -np.inf
                for q in range(rest_n):
                    dq = (ex * (rest[q, 1] - ay) - ey * (rest[q, 0] - ax)) / el
                    d_lo = min(d_lo, dq)
                    d_hi = max(d_hi, dq)
                if d_lo >= -lin_tol:
                    continue  # wholly on the shadow's side of this edge
                if nn == frag.shape[0] or rest_n + 1 >= FRAGMENT_VERTICES:
                    return -1.0, n_hit
                if d_hi <= lin_tol:
                    # wholly outside the shadow: visible as it is
                    for q in range(rest_n):
                        nfrag[nn, q, 0] = rest[q, 0]
                        nfrag[nn, q, 1] = rest[q, 1]
                    nfrag_n[nn] = rest_n
                    nn += 1
                    rest_n = 0
                    break
                k_out = _split_by_line(rest, rest_n, ax, ay, ex, ey, False, nfrag[nn])
                if k_out >= 3 and abs(_area2(nfrag[nn], k_out)) > 2.0 * sliver:
                    nfrag_n[nn] = k_out
                    nn += 1
                k_in = _split_by_line(rest, rest_n, ax, ay, ex, ey, True, spare)
                if k_in < 3 or abs(_area2(spare, k_in)) <= 2.0 * sliver:
                    rest_n = 0
                    break
                rest, spare = spare, rest
                rest_n = k_in
        nf = nn
        frag, nfrag = nfrag, frag
        frag_n, nfrag_n = nfrag_n, frag_n
    total = 0.0
    for f in range(nf):
        fn = frag_n[f]
        for q in range(fn):
            a = frag[f, q, 0]
            b = frag[f, q, 1]
            poly3[q, 0] = s[0, 0] + a * ux + b * vx
            poly3[q, 1] = s[0, 1] + a * uy + b * vy
            poly3[q, 2] = s[0, 2] + a * uz + b * vz
        total += point_polygon_form_factor(poly3, fn, px, py, pz, nx, ny, nz, ff_work)
    return min(total, full), n_hit


@njit
def make_work(fragments=MAX_FRAGMENTS):
    """Scratch buffers of :func:`visible_form_factor` (one set per thread) for up to
    ``fragments`` visible fragments (the two fragment buffers are 98 kB each at
    MAX_FRAGMENTS: a kernel that may not clip asks for 1).  :func:`stack_work` is
    the same tuple in a kernel's stack frame (tests/test_shadow_clip.py checks that
    the two agree)."""
    return (np.empty(128, np.int64), np.empty(MAX_CANDIDATES, np.int32), np.empty((6, 3)), np.empty((5, 4)),
            np.empty((16, 3)), np.empty((16, 3)),
            np.empty((fragments, FRAGMENT_VERTICES, 2)), np.empty(fragments, np.int32),
            np.empty((fragments, FRAGMENT_VERTICES, 2)), np.empty(fragments, np.int32),
            np.empty((16, 2)), np.empty((FRAGMENT_VERTICES, 2)), np.empty((FRAGMENT_VERTICES, 2)),
            np.empty((FRAGMENT_VERTICES, 3)),
            np.empty((FRAGMENT_VERTICES + 1, 3)))


#: slot counts of :func:`stack_work` (the stack intrinsics take literals)
FRAGMENT_SLOTS = MAX_FRAGMENTS * FRAGMENT_VERTICES * 2
FV2_SLOTS = FRAGMENT_VERTICES * 2
FV3_SLOTS = FRAGMENT_VERTICES * 3
FV3P_SLOTS = FV3_SLOTS + 3


@njit(inline="always")
def stack_work():
    """:func:`make_work`'s tuple (``MAX_FRAGMENTS`` fragments, about 220 kB) in the
    caller's stack frame: a kernel that clips per vertex calls it in its loop body,
    where a heap set per vertex would cost more than many clips.  Inlined into the
    caller (numba IR), so the slots are the caller's; they are freed when it returns,
    so never return them."""
    return (carray(_stack_i64(128), 128), carray(_stack_i32(MAX_CANDIDATES), MAX_CANDIDATES),
            carray(_stack_f64(18), (6, 3)), carray(_stack_f64(20), (5, 4)),
            carray(_stack_f64(48), (16, 3)), carray(_stack_f64(48), (16, 3)),
            carray(_stack_f64(FRAGMENT_SLOTS), (MAX_FRAGMENTS, FRAGMENT_VERTICES, 2)),
            carray(_stack_i32(MAX_FRAGMENTS), MAX_FRAGMENTS),
            carray(_stack_f64(FRAGMENT_SLOTS), (MAX_FRAGMENTS, FRAGMENT_VERTICES, 2)),
            carray(_stack_i32(MAX_FRAGMENTS), MAX_FRAGMENTS),
            carray(_stack_f64(32), (16, 2)), carray(_stack_f64(FV2_SLOTS), (FRAGMENT_VERTICES, 2)),
            carray(_stack_f64(FV2_SLOTS), (FRAGMENT_VERTICES, 2)),
            carray(_stack_f64(FV3_SLOTS), (FRAGMENT_VERTICES, 3)),
            carray(_stack_f64(FV3P_SLOTS), (FRAGMENT_VERTICES + 1, 3)))
