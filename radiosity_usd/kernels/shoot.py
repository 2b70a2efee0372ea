"""Kernels of one progressive-refinement shot (thesis §2.1 and ch. 4).

A shot sends the unshot radiosity of one patch (a face side) to every
receiving vertex.  The patch is cut into subsources (nodes of its bisection
tree, thesis §3.4); for each vertex and subsource the visibility is one ray
from the subsource's centroid to the vertex through the BSP tree (§4.2), and
the form factor is Baum's analytic formula (Eq. 3, §4.3).  A subsource that is
closer to the vertex than ``near`` times the square root of its area is
replaced by its children for that vertex (the normalised-distance guideline of
§3.4, applied per receiver).
"""

from __future__ import annotations

import math

import numpy as np
from numba import carray

from ._jit import njit, pjit, prange
from .order import even_first, spread, spread_count
from .bsp import _stack_f64, _stack_i32, _stack_i64, bsp_blocker_packed, bsp_occluded_packed, ray_triangle_packed
from .formfactor import MAX_POLY, load_triangle, point_polygon_form_factor
from .hemicube import HC_AMBIGUOUS, HC_INVISIBLE, classify_vertex
from .shadow_clip import (MAX_CANDIDATES, NEAR_REL, cull_hidden, region_occluders, source_hidden, stack_work,
                          visible_form_factor_among)

#: largest subsource elongation, thesis §3.4 ("aspect ratio between 1/2 and 2"): a
#: triangle's L^2 / 2A (longest edge over the height on it) is (r^2 + 1) / r for the
#: halves of an r:1 rectangle, so rectangles up to 2:1 give 2.5
MAX_ASPECT = 2.5

#: depth of the per-vertex subsource stack; deeper descents stop refining
STACK = 256

#: slots of the per-thread scratch (stack frame, no heap) of the hot kernels: Baum's
#: polygon work array, and a vertex's leaf subsources before they spill to the heap
WORK_SLOTS = MAX_POLY * 3
LEAF_SLOTS = 1024

#: vertices per work item of shoot_hemicubes (one hemicube at a time over a block)
VERTEX_BLOCK = 64


#: occluders one vertex's shared walk over all its leaf subsources may list
#: (clip_penumbrae); more: each leaf walks for itself
REGION_CANDIDATES = 2048


@njit
def node_unshot(node_start, node_stop, leaf_start, leaf_stop, elem_area, elem_unshot, node_area, out):
    """Area-weighted mean unshot radiosity (W m^-2, RGB) of nodes [node_start, node_stop)."""
    for n in range(node_start, node_stop):
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        for e in range(leaf_start[n], leaf_stop[n]):
            a = elem_area[e]
            s0 += a * elem_unshot[e, 0]
            s1 += a * elem_unshot[e, 1]
            s2 += a * elem_unshot[e, 2]
        A = node_area[n]
        if A > 0.0:
            out[n, 0] = s0 / A
            out[n, 1] = s1 / A
            out[n, 2] = s2 / A
        else:
            out[n, 0] = 0.0
            out[n, 1] = 0.0
            out[n, 2] = 0.0


#: the relative error a subsource received whole may bring from its radiosity's variation
#: (:func:`node_near_field`)
NEAR_FIELD_ERROR = 0.01

#: the largest normalised distance :func:`node_near_field` asks for (its cost grows with
#: its square)
NEAR_FIELD_MAX = 8.0

#: the normalised distance within which a leaf whose radiosity varies by more than
#: NEAR_FIELD_ERROR is received with its linear field at least (:func:`leaf_linear_field`)
NEAR_FIELD_CONTACT = 2.0


@njit
def _near_radius(s, error, min_near, max_near):
    """The normalised distance within which a shooter whose radiosity spreads by ``s``
    (max - min over mean) misstates what a vertex gets by more than ``error``:
    (s / (pi error))^(1/3), at least ``min_near`` where s is above ``error``, at most
    ``max_near`` (:func:`node_near_field`, :func:`leaf_linear_field`)."""
    r = (s / (math.pi * error)) ** (1.0 / 3.0)
    if s > error:
        r = max(r, min_near)
    return min(r, max_near)


@njit
def node_near_field(node_start, node_stop, leaf_start, leaf_stop, elem_unshot, node_unshot_, lum, near2, error,
                    min_near, max_near, out):
    """``out[n]``: the squared normalised distance within which a vertex splits node n
    (of [node_start, node_stop)) into its children (:func:`receiver_test`): ``near2``
    (the setting, thesis §3.4), or farther where the node's radiosity varies.

    A node received whole counts as uniform at its mean, but a shooter's radiosity
    is not: a wall lit by a ceiling light is dark at the ceiling line and bright
    below.  A vertex at normalised distance r (distance / sqrt(area)) receives about
    1 / (pi r^2) of the node's radiosity, and the mean misstates the part it sees
    by about s / r of it, where s = (max - min) / mean over the node's elements
    (luminance): an error of s / (pi r^3) of the node's radiosity.  So the node is
    split within r = (s / (pi error))^(1/3), at most ``max_near``, and within
    ``min_near`` at least where s is above ``error`` (a vertex touching the node's
    plane by its edge sees mostly the field at its foot: :func:`leaf_linear_field`).
    Leaves keep ``near2``: they have no children."""
    for n in range(node_start, node_stop):
        r2 = near2
        m = lum[0] * node_unshot_[n, 0] + lum[1] * node_unshot_[n, 1] + lum[2] * node_unshot_[n, 2]
        if m > 0.0 and leaf_stop[n] - leaf_start[n] > 1:
            lo = np.inf
            hi = -np.inf
            for e in range(leaf_start[n], leaf_stop[n]):
                y = lum[0] * elem_unshot[e, 0] + lum[1] * elem_unshot[e, 1] + lum[2] * elem_unshot[e, 2]
                lo = min(lo, y)
                hi = max(hi, y)
            r = _near_radius((hi - lo) / m, error, min_near, max_near)
            r2 = max(r2, r * r)
        out[n] = r2


#: deepest level of a leaf's virtual subdivision into quarters (:func:`linear_leaf_weights`):
#: the piece nearest a touching vertex is 1/64 of the leaf's edge
LINEAR_DEPTH = 6

#: sub-triangles a :func:`linear_leaf_weights` walk holds at once (3 per level and one)
LINEAR_STACK = 3 * LINEAR_DEPTH + 4
LINEAR_SLOTS = LINEAR_STACK * 9

#: the quarters of a triangle (A, B, C) as rows of (A, B, C, ab, bc, ca)
QUARTERS = np.array([[0, 3, 5], [3, 1, 4], [5, 4, 2], [3, 4, 5]], np.int64)


@njit
def leaf_linear_field(node_start, node_stop, node_child_count, node_leaf_start, node_unshot_, corner_unshot, lum,
                      error, min_near, max_near, out):
    """``out[n]``: the squared normalised distance within which a vertex receives leaf n
    (of [node_start, node_stop)) with its linear field (:func:`linear_leaf_weights`)
    instead of uniform at its mean; 0 where its corners agree (and for inner nodes).

    A leaf is one element, its radiosity linear between its corners' values (the
    mesh's interpolant), and received whole it counts as uniform at their mean.  The
    error of that is the node's (:func:`node_near_field`), s / (pi r^3) of what the
    vertex gets, with s = (max - min) / mean over the three corners (luminance): so
    the linear field is taken within r = (s / (pi error))^(1/3), at most ``max_near``.

    That estimate is for a vertex that sees the leaf from in front.  A vertex touching
    the leaf's plane by its edge (a floor beside a wall, a ceiling's corner) sees, from
    the leaf, mostly the field right at its foot, which differs from the mean by up to
    s / 2 wherever it is: so where s is above ``error`` the leaf is taken linear within
    ``min_near`` at least."""
    for n in range(node_start, node_stop):
        r2 = 0.0
        if node_child_count[n] == 0:
            e = node_leaf_start[n]
            m = lum[0] * node_unshot_[n, 0] + lum[1] * node_unshot_[n, 1] + lum[2] * node_unshot_[n, 2]
            if m > 0.0:
                lo = np.inf
                hi = -np.inf
                for k in range(3):
                    y = (lum[0] * corner_unshot[e, k, 0] + lum[1] * corner_unshot[e, k, 1]
                         + lum[2] * corner_unshot[e, k, 2])
                    lo = min(lo, y)
                    hi = max(hi, y)
                if hi > lo:
                    r = _near_radius((hi - lo) / m, error, min_near, max_near)
                    r2 = r * r
        out[n] = r2


@njit
def linear_leaf_weights(node_pts, n, area, lin2, px, py, pz, nx, ny, nz, poly, work, g):
    """``g[k]``: the form factor from vertex p (unit normal n) to leaf ``n`` weighted by
    the linear function that is 1 at its corner k and 0 at the others, so that the
    leaf's linear field with corner values u_k brings sum_k g[k] u_k (and sum_k g[k]
    is the leaf's form factor).  Returns that sum.

    The leaf is cut into quarters (its edges' midpoints) wherever a piece is nearer p
    than ``sqrt(lin2)`` times its own size, that distance shrinking by 2^(1/3) a level
    (its corners' spread halves: :func:`leaf_linear_field`), down to ``LINEAR_DEPTH``
    levels; each piece is received exactly (Baum) at the field's value at its
    centroid, which is the field's mean over it.  The cut depends on the geometry and
    ``lin2`` alone, so every shot of a patch reaches p through the same weights."""
    g[0] = 0.0
    g[1] = 0.0
    g[2] = 0.0
    bary = carray(_stack_f64(LINEAR_SLOTS), (LINEAR_STACK, 3, 3))
    level = carray(_stack_i32(LINEAR_STACK), LINEAR_STACK)
    par = carray(_stack_f64(18), (6, 3))
    for i in range(3):
        for k in range(3):
            bary[0, i, k] = 1.0 if i == k else 0.0
    level[0] = 0
    sp = 1
    total = 0.0
    shrink = 2.0 ** (-2.0 / 3.0)
    while sp > 0:
        sp -= 1
        L = level[sp]
        c0 = (bary[sp, 0, 0] + bary[sp, 1, 0] + bary[sp, 2, 0]) / 3.0
        c1 = (bary[sp, 0, 1] + bary[sp, 1, 1] + bary[sp, 2, 1]) / 3.0
        c2 = 1.0 - c0 - c1
        for i in range(3):
            for d in range(3):
                poly[i, d] = (bary[sp, i, 0] * node_pts[n, 0, d] + bary[sp, i, 1] * node_pts[n, 1, d]
                              + bary[sp, i, 2] * node_pts[n, 2, d])
        dx = px - (poly[0, 0] + poly[1, 0] + poly[2, 0]) / 3.0
        dy = py - (poly[0, 1] + poly[1, 1] + poly[2, 1]) / 3.0
        dz = pz - (poly[0, 2] + poly[1, 2] + poly[2, 2]) / 3.0
        if L < LINEAR_DEPTH and dx * dx + dy * dy + dz * dz < lin2 * shrink**L * area * 0.25**L:
            # quarters of (A, B, C) with midpoints ab, bc, ca: (A, ab, ca), (ab, B, bc),
            # (ca, bc, C), (ab, bc, ca), wound as the leaf
            for k in range(3):
                par[0, k] = bary[sp, 0, k]
                par[1, k] = bary[sp, 1, k]
                par[2, k] = bary[sp, 2, k]
                par[3, k] = 0.5 * (par[0, k] + par[1, k])  # ab
                par[4, k] = 0.5 * (par[1, k] + par[2, k])  # bc
                par[5, k] = 0.5 * (par[2, k] + par[0, k])  # ca
            for q in range(4):
                for i in range(3):
                    src = QUARTERS[q, i]
                    for k in range(3):
                        bary[sp + q, i, k] = par[src, k]
                level[sp + q] = L + 1
            sp += 4
            continue
        f = point_polygon_form_factor(poly, 3, px, py, pz, nx, ny, nz, work)
        total += f
        g[0] += f * c0
        g[1] += f * c1
        g[2] += f * c2
    return total


@njit
def linear_near(node_pts, n, node_area, node_child_count, lin2, px, py, pz):
    """Whether vertex p receives node ``n`` with its linear field: a leaf, and p nearer
    its centroid than ``sqrt(lin2[n])`` times the square root of its area
    (:func:`leaf_linear_field`)."""
    if node_child_count[n] != 0 or lin2[n] <= 0.0:
        return False
    dx = px - (node_pts[n, 0, 0] + node_pts[n, 1, 0] + node_pts[n, 2, 0]) / 3.0
    dy = py - (node_pts[n, 0, 1] + node_pts[n, 1, 1] + node_pts[n, 2, 1]) / 3.0
    dz = pz - (node_pts[n, 0, 2] + node_pts[n, 1, 2] + node_pts[n, 2, 2]) / 3.0
    return dx * dx + dy * dy + dz * dz < lin2[n] * node_area[n]


@njit
def received(node_pts, n, node_area, node_child_count, node_leaf_start, lin2, node_unshot_, corner_unshot,
             px, py, pz, nx, ny, nz, poly, work, g):
    """What vertex p gets from node ``n`` seen whole, before reflectance: its form
    factor times its mean unshot radiosity, or for a leaf near p (:func:`linear_near`)
    its linear field between its corners' unshot radiosity (:func:`linear_leaf_weights`)."""
    if linear_near(node_pts, n, node_area, node_child_count, lin2, px, py, pz):
        linear_leaf_weights(node_pts, n, node_area[n], lin2[n], px, py, pz, nx, ny, nz, poly, work, g)
        e = node_leaf_start[n]
        return (g[0] * corner_unshot[e, 0, 0] + g[1] * corner_unshot[e, 1, 0] + g[2] * corner_unshot[e, 2, 0],
                g[0] * corner_unshot[e, 0, 1] + g[1] * corner_unshot[e, 1, 1] + g[2] * corner_unshot[e, 2, 1],
                g[0] * corner_unshot[e, 0, 2] + g[1] * corner_unshot[e, 1, 2] + g[2] * corner_unshot[e, 2, 2])
    f = subsource_form_factor(node_pts, n, px, py, pz, nx, ny, nz, poly, work)
    return f * node_unshot_[n, 0], f * node_unshot_[n, 1], f * node_unshot_[n, 2]


@njit
def node_ray_origins(node_start, node_stop, leaf_start, leaf_stop, elem_area, elem_unshot, elem_centroid, lum,
                     node_cen, out):
    """Where the visibility rays of nodes [node_start, node_stop) start: the centroid
    of their unshot power (element centroids weighted by area x luminance of the
    unshot radiosity), or the node's centroid when it has none.

    A subsource is seen whole or not at all, by one ray.  From the area centroid,
    that ray is blocked as often as not when the subsource lies half under an
    object standing on it, and then the lit half's light is lost, while the hidden
    half, dark, brought nothing: a bias, low, that grows with the subsource.  From
    the power centroid the ray leaves from the part that carries the light.  The
    point is a convex combination of points of the node's triangle, so it lies on it."""
    for n in range(node_start, node_stop):
        w = 0.0
        x = 0.0
        y = 0.0
        z = 0.0
        for e in range(leaf_start[n], leaf_stop[n]):
            we = elem_area[e] * (lum[0] * elem_unshot[e, 0] + lum[1] * elem_unshot[e, 1] + lum[2] * elem_unshot[e, 2])
            if we > 0.0:
                w += we
                x += we * elem_centroid[e, 0]
                y += we * elem_centroid[e, 1]
                z += we * elem_centroid[e, 2]
        if w > 0.0:
            out[n, 0] = x / w
            out[n, 1] = y / w
            out[n, 2] = z / w
        else:
            out[n, 0] = node_cen[n, 0]
            out[n, 1] = node_cen[n, 1]
            out[n, 2] = node_cen[n, 2]


@njit
def select_subsources(roots, node_area, node_edge, node_unshot_, node_child_start, node_child_count, node_children,
                      lum, max_power, max_edge, out):
    """Cut the patch's trees into subsources: descend while a node emits more than
    ``max_power`` (luminance W), is longer than ``max_edge`` (m), or is more
    elongated than ``MAX_ASPECT`` (thesis §3.4: aspect ratio between 1/2 and 2,
    measured on triangles as L^2 / 2A, see MAX_ASPECT).  Returns the count."""
    stack = np.empty(4096, np.int32)
    k = 0
    for r in range(roots.shape[0]):
        sp = 0
        stack[sp] = roots[r]
        sp += 1
        while sp > 0:
            sp -= 1
            n = stack[sp]
            p = node_area[n] * (lum[0] * node_unshot_[n, 0] + lum[1] * node_unshot_[n, 1] + lum[2] * node_unshot_[n, 2])
            c = node_child_count[n]
            # compare with a rounding-level tolerance so rigid motions give the same cut
            L = node_edge[n]
            thin = L * L > MAX_ASPECT * (1.0 + 1e-9) * 2.0 * node_area[n]
            if c > 0 and (p > max_power * (1.0 + 1e-9) or L > max_edge * (1.0 + 1e-9) or thin) \
                    and sp + c <= stack.shape[0]:
                for j in range(c - 1, -1, -1):
                    stack[sp] = node_children[node_child_start[n] + j]
                    sp += 1
            else:
                if p > 0.0:
                    out[k] = n
                    k += 1
    return k


@njit
def receiver_test(n, px, py, pz, nx, ny, nz, node_pts, node_nrm, node_cen, node_area, node_child_count, near2,
                  eps_len):
    """What vertex p (unit normal n) does with subsource node ``n``: -1 nothing (p is
    behind its emitting side, or it lies wholly below p's tangent plane); 1 split
    it into its children for p (p is nearer than the normalised distance
    sqrt(near2[n]), thesis §3.4, per node: :func:`node_near_field`); 0 receive
    from it whole."""
    dx, dy, dz = px - node_cen[n, 0], py - node_cen[n, 1], pz - node_cen[n, 2]
    # the vertex must be in front of the subsource's emitting side
    if node_nrm[n, 0] * dx + node_nrm[n, 1] * dy + node_nrm[n, 2] * dz <= eps_len:
        return -1
    # and the subsource must reach above the vertex's tangent plane
    front = False
    for k in range(3):
        if (nx * (node_pts[n, k, 0] - px) + ny * (node_pts[n, k, 1] - py)
                + nz * (node_pts[n, k, 2] - pz)) > 0.0:
            front = True
            break
    if not front:
        return -1
    if node_child_count[n] > 0 and dx * dx + dy * dy + dz * dz < near2[n] * node_area[n]:
        return 1
    return 0


@njit
def subsource_form_factor(node_pts, n, px, py, pz, nx, ny, nz, poly, work):
    """Baum's form factor from vertex p (unit normal n) to subsource node ``n``.

    The triangle is copied into ``poly`` (3, 3) (:func:`load_triangle`)."""
    load_triangle(node_pts, n, poly)
    return point_polygon_form_factor(poly, 3, px, py, pz, nx, ny, nz, work)


@pjit
def shoot(vpos, vnrm, vrho, vrecv,
          node_pts, node_nrm, node_cen, node_area, node_child_start, node_child_count, node_children, node_unshot_,
          node_leaf_start, corner_unshot, subs, n_subs, near2, lin2, eps_len,
          b_plane, b_link, b_tris, b_data,
          d_rad, rays, mixed):
    """Radiosity received by every vertex from the subsources ``subs[:n_subs]``.

    Writes ``d_rad[v]`` (W m^-2, reflectance applied), ``rays[v]`` (visibility
    rays cast) and ``mixed[v]`` (1 where some subsources are visible and some
    blocked: a penumbra, for :func:`refine_penumbrae`) for every vertex;
    non-receivers get zero.  Every visibility test
    is a ray (``Settings.visibility = "rays"``); :func:`shoot_hemicubes` is the
    same walk with the hemicube pre-test.  The BSP is in the packed layout
    (``BSPTree.packed()``).
    """
    V = vpos.shape[0]
    for iv in prange(spread_count(V)):
        v = spread(iv, V)  # blocks of vertices, even ones first (kernels/order.py)
        if v < 0:
            continue
        d_rad[v, 0] = 0.0
        d_rad[v, 1] = 0.0
        d_rad[v, 2] = 0.0
        rays[v] = 0
        mixed[v] = 0
        if not vrecv[v]:
            continue
        # scratch in the thread's stack frame: a heap array per vertex costs more than its walk
        work = carray(_stack_f64(WORK_SLOTS), (MAX_POLY, 3))
        poly = carray(_stack_f64(9), (3, 3))
        stack = carray(_stack_i32(STACK), STACK)
        g = carray(_stack_f64(3), 3)
        px, py, pz = vpos[v, 0], vpos[v, 1], vpos[v, 2]
        nx, ny, nz = vnrm[v, 0], vnrm[v, 1], vnrm[v, 2]
        a0 = 0.0
        a1 = 0.0
        a2 = 0.0
        nr = 0
        n_blocked = 0
        last = -1  # shadow cache (_cached_blocker)
        for si in range(n_subs):
            sp = 0
            stack[sp] = subs[si]
            sp += 1
            while sp > 0:
                sp -= 1
                n = stack[sp]
                act = receiver_test(n, px, py, pz, nx, ny, nz, node_pts, node_nrm, node_cen, node_area,
                                    node_child_count, near2, eps_len)
                if act < 0:
                    continue
                c = node_child_count[n]
                if act > 0 and sp + c <= STACK:
                    for j in range(c):
                        stack[sp] = node_children[node_child_start[n] + j]
                        sp += 1
                    continue
                cx, cy, cz = node_cen[n, 0], node_cen[n, 1], node_cen[n, 2]
                dx, dy, dz = px - cx, py - cy, pz - cz
                dist = math.sqrt(dx * dx + dy * dy + dz * dz)
                m = eps_len / dist
                nr += 1
                hit = _cached_blocker(cx, cy, cz, dx, dy, dz, m, 1.0 - m, last, b_plane, b_link, b_tris, b_data)
                if hit >= 0:
                    last = hit
                    n_blocked += 1
                    continue
                r0, r1, r2 = received(node_pts, n, node_area, node_child_count, node_leaf_start, lin2, node_unshot_,
                                      corner_unshot, px, py, pz, nx, ny, nz, poly, work, g)
                a0 += r0
                a1 += r1
                a2 += r2
        d_rad[v, 0] = vrho[v, 0] * a0
        d_rad[v, 1] = vrho[v, 1] * a1
        d_rad[v, 2] = vrho[v, 2] * a2
        rays[v] = nr
        if 0 < n_blocked < nr:
            mixed[v] = 1


#: a recorded row's visibility points per node: its descendants this many levels down
#: (:func:`vis_points`)
VIS_DEPTH = 2

#: at most this many visibility points per node (bits of ``row_vis``)
MAX_VIS = 8


@njit
def vis_points(n, node_child_start, node_child_count, node_children, out):
    """The nodes whose centroids are node ``n``'s visibility points in a recorded
    row: its descendants ``VIS_DEPTH`` levels down (a leaf stands for itself; a
    level that would give more than ``MAX_VIS`` is not taken), in a fixed order.
    Written to ``out`` (MAX_VIS,); returns the count."""
    out[0] = n
    m = 1
    tmp = carray(_stack_i32(MAX_VIS), MAX_VIS)  # stack frame: called per vertex and node
    for _ in range(VIS_DEPTH):
        k = 0
        for i in range(m):
            c = node_child_count[out[i]]
            k += c if c > 0 else 1
        if k > MAX_VIS or k == m:
            break
        k = 0
        for i in range(m):
            q = out[i]
            c = node_child_count[q]
            if c == 0:
                tmp[k] = q
                k += 1
            else:
                for j in range(c):
                    tmp[k] = node_children[node_child_start[q] + j]
                    k += 1
        for i in range(k):
            out[i] = tmp[i]
        m = k
    return m


@pjit
def row_lengths(vpos, vnrm, vrecv, node_pts, node_nrm, node_cen, node_area, node_child_start, node_child_count,
                node_children, subs, n_subs, near2, lin2, eps_len, out):
    """``out[v]``: vertex v's row length in :func:`record_rows`: one entry for every node
    it receives from whole in the walk of :func:`shoot` (:func:`_vertex_leaves`), three
    for a leaf it receives with its linear field (:func:`linear_near`); no rays."""
    for iv in prange(spread_count(vpos.shape[0])):
        v = spread(iv, vpos.shape[0])  # blocks of vertices, even ones first (kernels/order.py)
        if v < 0:
            continue
        out[v] = 0
        if not vrecv[v]:
            continue
        stack = carray(_stack_i32(STACK), STACK)
        leaves, k = _vertex_leaves(subs, n_subs, node_pts, node_nrm, node_cen, node_area, node_child_start,
                                   node_child_count, node_children, vpos[v, 0], vpos[v, 1], vpos[v, 2],
                                   vnrm[v, 0], vnrm[v, 1], vnrm[v, 2], near2, eps_len, stack,
                                   carray(_stack_i32(LEAF_SLOTS), LEAF_SLOTS))
        m = k
        for li in range(k):
            if linear_near(node_pts, leaves[li], node_area, node_child_count, lin2, vpos[v, 0], vpos[v, 1],
                           vpos[v, 2]):
                m += 2
        out[v] = m


@njit
def _record_vertex(px, py, pz, nx, ny, nz, node_pts, node_nrm, node_cen, node_area, node_child_start,
                   node_child_count, node_children, subs, n_subs, near2, lin2, eps_len, b_plane, b_link, b_tris,
                   b_data, row_node, row_ff, row_vis, j, end, keep_all):
    """Vertex p's recorded row (:func:`record_rows`) written from entry ``j`` on, before
    ``end``; with ``keep_all`` False only the entries with a visible point.  A leaf
    received with its linear field (:func:`linear_near`) takes three entries, one a
    corner k: node ``-(3 n + k) - 1``, its weight of :func:`linear_leaf_weights`.
    Returns (the next entry, or -1 when the row does not fit before ``end``; the rays
    cast)."""
    g = carray(_stack_f64(3), 3)
    work = carray(_stack_f64(WORK_SLOTS), (MAX_POLY, 3))
    poly = carray(_stack_f64(9), (3, 3))
    stack = carray(_stack_i32(STACK), STACK)
    pts = carray(_stack_i32(MAX_VIS), MAX_VIS)
    leaves, k = _vertex_leaves(subs, n_subs, node_pts, node_nrm, node_cen, node_area, node_child_start,
                               node_child_count, node_children, px, py, pz, nx, ny, nz, near2, eps_len, stack,
                               carray(_stack_i32(LEAF_SLOTS), LEAF_SLOTS))
    nr = 0
    last = -1  # shadow cache (_cached_blocker)
    for li in range(k):
        n = leaves[li]
        m = vis_points(n, node_child_start, node_child_count, node_children, pts)
        bits = 0
        for i in range(m):
            q = pts[i]
            nr += 1
            hit = _segment_blocker(node_cen[q, 0], node_cen[q, 1], node_cen[q, 2], px, py, pz, eps_len, last,
                                   b_plane, b_link, b_tris, b_data)
            if hit >= 0:
                last = hit
            else:
                bits |= 1 << i
        if not (bits or keep_all):
            continue
        if linear_near(node_pts, n, node_area, node_child_count, lin2, px, py, pz):
            if j + 3 > end:
                return -1, nr
            if bits:
                linear_leaf_weights(node_pts, n, node_area[n], lin2[n], px, py, pz, nx, ny, nz, poly, work, g)
            for c in range(3):
                row_node[j] = -(3 * n + c) - 1
                row_vis[j] = bits
                row_ff[j] = g[c] if bits else 0.0
                j += 1
            continue
        if j >= end:
            return -1, nr
        row_node[j] = n
        row_vis[j] = bits
        row_ff[j] = subsource_form_factor(node_pts, n, px, py, pz, nx, ny, nz, poly, work) if bits else 0.0
        j += 1
    return j, nr


@pjit
def record_rows(vpos, vnrm, vrecv, node_pts, node_nrm, node_cen, node_area, node_child_start, node_child_count,
                node_children, subs, n_subs, near2, lin2, eps_len, b_plane, b_link, b_tris, b_data,
                row_start, row_node, row_ff, row_vis, rays):
    """Record a shot of ``subs[:n_subs]`` for :func:`shoot_rows`: the walk of
    :func:`shoot` (:func:`_vertex_leaves`, on the nodes' area centroids ``node_cen``),
    and for every node a vertex receives from whole, its unoccluded form factor
    (``row_ff``) and which of its visibility points (:func:`vis_points`) the vertex
    sees, one ray each (bit i of ``row_vis``).  Vertex v's row starts at
    ``row_start[v]`` (:func:`row_lengths`); ``rays[v]``: the rays cast."""
    for iv in prange(spread_count(vpos.shape[0])):
        v = spread(iv, vpos.shape[0])  # blocks of vertices, even ones first (kernels/order.py)
        if v < 0:
            continue
        rays[v] = 0
        if not vrecv[v]:
            continue
        _, nr = _record_vertex(vpos[v, 0], vpos[v, 1], vpos[v, 2], vnrm[v, 0], vnrm[v, 1], vnrm[v, 2],
                               node_pts, node_nrm, node_cen, node_area, node_child_start, node_child_count,
                               node_children, subs, n_subs, near2, lin2, eps_len, b_plane, b_link, b_tris, b_data,
                               row_node, row_ff, row_vis, row_start[v], row_start[v + 1], True)
        rays[v] = nr


@pjit
def record_blocks(vpos, vnrm, vrecv, node_pts, node_nrm, node_cen, node_area, node_child_start, node_child_count,
                  node_children, subs, n_subs, near2, lin2, eps_len, b_plane, b_link, b_tris, b_data,
                  blocks, block, cap, slab_node, slab_ff, slab_vis, row_len, fill, rays):
    """:func:`record_rows` in one walk, without the rows' lengths beforehand: block
    ``blocks[i]`` (vertices ``[b * block, b * block + block)``) writes its vertices'
    entries with a visible point, in vertex order, into ``slab[i * cap:(i + 1) * cap]``.
    ``row_len[v]``: vertex v's entries; ``fill[i]``: the block's entries, or -1 when
    they did not fit (its rows are then incomplete: record it again with more room);
    ``rays[v]``: the rays cast.  The blocks are taken in :func:`even_first` order."""
    V = vpos.shape[0]
    n_blocks = blocks.shape[0]
    for it in prange(n_blocks):
        bi = even_first(it, n_blocks)  # both threads get every region (kernels/order.py)
        b = blocks[bi]
        j0 = bi * cap
        j = j0
        ok = True
        for v in range(b * block, min(V, b * block + block)):
            rays[v] = 0
            row_len[v] = 0
            if not ok or not vrecv[v]:
                continue
            jn, nr = _record_vertex(vpos[v, 0], vpos[v, 1], vpos[v, 2], vnrm[v, 0], vnrm[v, 1], vnrm[v, 2],
                                    node_pts, node_nrm, node_cen, node_area, node_child_start, node_child_count,
                                    node_children, subs, n_subs, near2, lin2, eps_len, b_plane, b_link, b_tris, b_data,
                                    slab_node, slab_ff, slab_vis, j, j0 + cap, False)
            rays[v] = nr
            if jn < 0:
                ok = False
                continue
            row_len[v] = jn - j
            j = jn
        fill[bi] = j - j0 if ok else -1


@pjit
def gather_blocks(blocks, block, cap, fill, slab_node, slab_ff, slab_vis, row_start, row_node, row_ff, row_vis):
    """Copy the complete blocks of :func:`record_blocks` (``fill[i] >= 0``) from their
    slab slices to their rows ``row_start[b * block]:`` (``row_start``: the cumulative
    row lengths)."""
    for bi in prange(blocks.shape[0]):
        n = fill[bi]
        if n < 0:
            continue
        src = bi * cap
        dst = row_start[blocks[bi] * block]
        for i in range(n):
            row_node[dst + i] = slab_node[src + i]
            row_ff[dst + i] = slab_ff[src + i]
            row_vis[dst + i] = slab_vis[src + i]


@njit
def vis_weights(node_start, node_stop, node_area, node_unshot_, node_child_start, node_child_count, node_children,
                lum, out):
    """``out[n, i]``: the share of node n's unshot power (luminance) that its
    visibility point i (:func:`vis_points`) carries, for the nodes
    [node_start, node_stop); area shares where the node sends nothing."""
    pts = np.empty(MAX_VIS, np.int32)
    for n in range(node_start, node_stop):
        m = vis_points(n, node_child_start, node_child_count, node_children, pts)
        tot = 0.0
        tot_a = 0.0
        for i in range(m):
            q = pts[i]
            w = node_area[q] * (lum[0] * node_unshot_[q, 0] + lum[1] * node_unshot_[q, 1]
                                + lum[2] * node_unshot_[q, 2])
            out[n, i] = w
            tot += w
            tot_a += node_area[q]
        for i in range(m):
            if tot > 0.0:
                out[n, i] /= tot
            else:
                out[n, i] = node_area[pts[i]] / tot_a if tot_a > 0.0 else 0.0


@pjit
def shoot_rows(row_start, row_node, row_ff, row_vis, weights, node_unshot_, node_leaf_start, corner_unshot, vrho,
               vrecv, d_rad, rays, mixed):
    """A shot repeated from its recorded rows (:func:`record_rows`), no rays: every
    vertex receives, from every node of its row, the node's form factor times its
    present unshot radiosity times the share of its unshot power on the visibility
    points the vertex sees (``weights``, :func:`vis_weights`); from a leaf's corner entry
    (:func:`_record_vertex`), its weight times that corner's unshot radiosity.  Vertex v's row is
    ``row_start[v]:row_start[v + 1]``; writes ``d_rad`` (reflectance applied) and zero
    ``rays`` and ``mixed``."""
    for iv in prange(spread_count(vrho.shape[0])):
        v = spread(iv, vrho.shape[0])  # blocks of vertices, even ones first (kernels/order.py)
        if v < 0:
            continue
        a0 = 0.0
        a1 = 0.0
        a2 = 0.0
        if vrecv[v]:
            for j in range(row_start[v], row_start[v + 1]):
                n = row_node[j]
                corner = -1
                if n < 0:  # a leaf's corner entry (_record_vertex)
                    c = -n - 1
                    n = c // 3
                    corner = c - 3 * n
                b = row_vis[j]
                s = 0.0
                i = 0
                while b:
                    if b & 1:
                        s += weights[n, i]
                    b >>= 1
                    i += 1
                f = row_ff[j] * s
                if corner >= 0:
                    e = node_leaf_start[n]
                    a0 += f * corner_unshot[e, corner, 0]
                    a1 += f * corner_unshot[e, corner, 1]
                    a2 += f * corner_unshot[e, corner, 2]
                else:
                    a0 += f * node_unshot_[n, 0]
                    a1 += f * node_unshot_[n, 1]
                    a2 += f * node_unshot_[n, 2]
        d_rad[v, 0] = vrho[v, 0] * a0
        d_rad[v, 1] = vrho[v, 1] * a1
        d_rad[v, 2] = vrho[v, 2] * a2
        rays[v] = 0
        mixed[v] = 0


@pjit
def shoot_hemicubes(vpos, vnrm, vrecv,
                    node_pts, node_nrm, node_cen, node_area, node_child_start, node_child_count, node_children,
                    node_unshot_, node_leaf_start, corner_unshot, subs, s0, s1, near2, lin2, eps_len,
                    b_plane, b_link, b_tris, b_data,
                    hc_ids, hc_tri, hc_cz, hc_cf, hc_frames, hc_res, vf_start, vf_stop, vf_faces,
                    vis_radius, inv_radius, acc, rays, pretest_counts, decided):
    """What every vertex receives from the subsources ``subs[s0:s1]``, whose
    hemicubes are ``hc_*[si - s0]`` (``Settings.visibility = "hemicube+rays"``;
    buffers of :func:`radiosity_usd.kernels.hemicube.render_item_buffers`).

    Adds to ``acc[v]`` (W m^-2 before reflectance), ``rays[v]``,
    ``pretest_counts[v]`` (pre-test answers: ambiguous, invisible, visible) and
    ``decided[v]`` (subsources found visible, blocked: both > 0 is a penumbra).
    Calling it for consecutive ranges of ``subs`` performs the same
    floating-point additions, in the same order, as :func:`shoot`, so equal
    visibility gives bit-identical results.
    """
    V = vpos.shape[0]
    n_blocks = (V + VERTEX_BLOCK - 1) // VERTEX_BLOCK
    for bi in prange(n_blocks):
        blk = even_first(bi, n_blocks)  # both threads get every region (kernels/order.py)
        work = np.empty((MAX_POLY, 3))
        poly = np.empty((3, 3))
        stack = np.empty(STACK, np.int32)
        g = np.empty(3)
        v_lo = blk * VERTEX_BLOCK
        v_hi = min(V, v_lo + VERTEX_BLOCK)
        # hemicube by hemicube over a block of vertices: the look-ups of one
        # hemicube stay in cache; each vertex still sums its subsources in
        # order, so the additions are those of shoot()
        for si in range(s0, s1):
            h = si - s0
            root = subs[si]
            for v in range(v_lo, v_hi):
                if not vrecv[v]:
                    continue
                px, py, pz = vpos[v, 0], vpos[v, 1], vpos[v, 2]
                nx, ny, nz = vnrm[v, 0], vnrm[v, 1], vnrm[v, 2]
                a0 = acc[v, 0]
                a1 = acc[v, 1]
                a2 = acc[v, 2]
                nr = 0
                c0 = 0
                c1 = 0
                c2 = 0
                n_vis = 0
                n_blk = 0
                sp = 0
                stack[sp] = root
                sp += 1
                while sp > 0:
                    sp -= 1
                    n = stack[sp]
                    act = receiver_test(n, px, py, pz, nx, ny, nz, node_pts, node_nrm, node_cen, node_area,
                                        node_child_count, near2, eps_len)
                    if act < 0:
                        continue
                    c = node_child_count[n]
                    if act > 0 and sp + c <= STACK:
                        for j in range(c):
                            stack[sp] = node_children[node_child_start[n] + j]
                            sp += 1
                        continue
                    cx, cy, cz = node_cen[n, 0], node_cen[n, 1], node_cen[n, 2]
                    dx, dy, dz = px - cx, py - cy, pz - cz
                    dist = math.sqrt(dx * dx + dy * dy + dz * dz)
                    m = eps_len / dist
                    visible = HC_AMBIGUOUS
                    if n == root:
                        visible = classify_vertex(h, hc_ids, hc_tri, hc_cz, hc_cf, hc_frames, cx, cy, cz, dx, dy, dz,
                                                  m, 1.0 - m, hc_res, vf_start, vf_stop, vf_faces, v, vis_radius,
                                                  inv_radius, b_data)
                        if visible == HC_AMBIGUOUS:
                            c0 += 1
                        elif visible == HC_INVISIBLE:
                            c1 += 1
                        else:
                            c2 += 1
                    if visible == HC_AMBIGUOUS:
                        nr += 1
                        if bsp_occluded_packed(cx, cy, cz, dx, dy, dz, m, 1.0 - m,
                                               b_plane, b_link, b_tris, b_data):
                            n_blk += 1
                            continue
                    elif visible == HC_INVISIBLE:
                        n_blk += 1
                        continue
                    n_vis += 1
                    r0, r1, r2 = received(node_pts, n, node_area, node_child_count, node_leaf_start, lin2,
                                          node_unshot_, corner_unshot, px, py, pz, nx, ny, nz, poly, work, g)
                    a0 += r0
                    a1 += r1
                    a2 += r2
                acc[v, 0] = a0
                acc[v, 1] = a1
                acc[v, 2] = a2
                rays[v] += nr
                pretest_counts[v, 0] += c0
                pretest_counts[v, 1] += c1
                pretest_counts[v, 2] += c2
                decided[v, 0] += n_vis
                decided[v, 1] += n_blk


@njit
def count_front(vpos, vrecv, node_nrm, node_cen, subs, n_subs, eps_len):
    """Receiving vertices in front of each subsource's plane, summed over
    ``subs[:n_subs]``: the number of (subsource, vertex) tests of a shot."""
    total = 0
    for si in range(n_subs):
        n = subs[si]
        for v in range(vpos.shape[0]):
            if vrecv[v] and (node_nrm[n, 0] * (vpos[v, 0] - node_cen[n, 0]) + node_nrm[n, 1] * (vpos[v, 1] - node_cen[n, 1])
                             + node_nrm[n, 2] * (vpos[v, 2] - node_cen[n, 2])) > eps_len:
                total += 1
    return total


@njit
def gather_to_corners(elem_vertices, d_rad, elem_unshot, corner_unshot):
    """:func:`gather_to_elements`, and each element's corners' received radiosity added to
    their unshot radiosity ``corner_unshot`` (E, 3, 3): the element's linear field, whose
    mean is its unshot radiosity."""
    gather_to_elements(elem_vertices, d_rad, elem_unshot)
    for e in range(elem_vertices.shape[0]):
        for k in range(3):
            v = elem_vertices[e, k]
            for ch in range(3):
                corner_unshot[e, k, ch] += d_rad[v, ch]


@njit
def gather_to_elements(elem_vertices, d_rad, elem_unshot):
    """Add the mean received radiosity of each element's three vertices to its unshot radiosity."""
    for e in range(elem_vertices.shape[0]):
        a = elem_vertices[e, 0]
        b = elem_vertices[e, 1]
        c = elem_vertices[e, 2]
        for ch in range(3):
            elem_unshot[e, ch] += (d_rad[a, ch] + d_rad[b, ch] + d_rad[c, ch]) / 3.0


@pjit
def pretest_and_rays(vpos, vnrm, vrecv, node_pts, node_nrm, node_cen, node_area, node_child_count, root,
                     near2, eps_len, b_plane, b_link, b_tris, b_data,
                     hc_ids, hc_tri, hc_cz, hc_cf, hc_frames, hc_res, vf_start, vf_stop, vf_faces,
                     vis_radius, inv_radius, pretest, ray_visible):
    """Diagnostics of the pre-test: for every vertex whose visibility the shot
    decides at subsource ``root`` itself (receiver, in front of it, the node
    above its tangent plane and not descended into), ``pretest[v]`` is the
    pre-test's answer (hemicube 0 of the ``hc_*`` buffers, centred at
    ``root``) and ``ray_visible[v]`` the ray's (1 visible, 0 not); other
    vertices get ``-2`` in both."""
    for v in prange(vpos.shape[0]):
        pretest[v] = -2
        ray_visible[v] = -2
        if not vrecv[v]:
            continue
        px, py, pz = vpos[v, 0], vpos[v, 1], vpos[v, 2]
        n = root
        if receiver_test(n, px, py, pz, vnrm[v, 0], vnrm[v, 1], vnrm[v, 2], node_pts, node_nrm, node_cen, node_area,
                         node_child_count, near2, eps_len) != 0:
            continue
        cx, cy, cz = node_cen[n, 0], node_cen[n, 1], node_cen[n, 2]
        dx, dy, dz = px - cx, py - cy, pz - cz
        m = eps_len / math.sqrt(dx * dx + dy * dy + dz * dz)
        pretest[v] = classify_vertex(0, hc_ids, hc_tri, hc_cz, hc_cf, hc_frames, cx, cy, cz, dx, dy, dz, m, 1.0 - m,
                                     hc_res, vf_start, vf_stop, vf_faces, v, vis_radius, inv_radius,
                                     b_data)
        occ = bsp_occluded_packed(cx, cy, cz, dx, dy, dz, m, 1.0 - m,
                           b_plane, b_link, b_tris, b_data)
        ray_visible[v] = 0 if occ else 1


#: a leaf subsource is on a shadow's edge when a leaf of the other visibility has its
#: centre within this many times the sum of their reaches (centroid to farthest corner):
#: 1 would take only the leaves it touches, but an edge can cross a row of leaves
#: between their centres
PENUMBRA_REACH = 2.0

#: a penumbra triangle whose form factor is above this many times the cut threshold
#: is cut into four even when its seven samples agree: a shadow's corner can lie
#: between them
PENUMBRA_FORCE = 8.0

#: a penumbra triangle whose samples agree with one straight shadow edge takes that
#: edge's answer when its form factor is at most this many times the cut threshold
#: (above, it is cut: a shadow's corner can hide between seven samples)
PENUMBRA_LINE = 1.0

#: deepest level a penumbra subsource is cut to (4^8 pieces at most)
PENUMBRA_MAX_DEPTH = 8

#: bisection steps that place a straight shadow edge on a penumbra triangle's edge (1/64 of it)
PENUMBRA_BISECT = 6

#: so that a ray from a corner does not graze geometry the source touches
CORNER_INSET = 0.01


@njit
def _segment_visible(qx, qy, qz, px, py, pz, eps_len, b_plane, b_link, b_tris, b_data):
    """Whether the segment from source point q to vertex p is unblocked (margins eps_len at both ends)."""
    return _segment_blocker(qx, qy, qz, px, py, pz, eps_len, -1, b_plane, b_link, b_tris, b_data) < 0


@njit
def _segment_blocker(qx, qy, qz, px, py, pz, eps_len, last, b_plane, b_link, b_tris, b_data):
    """A triangle that blocks the segment from source point q to vertex p (margins
    eps_len at both ends), ``last`` tried first (:func:`_cached_blocker`); -1 if none."""
    dx, dy, dz = px - qx, py - qy, pz - qz
    dist = math.sqrt(dx * dx + dy * dy + dz * dz)
    if dist <= 2.0 * eps_len:
        return -1
    m = eps_len / dist
    return _cached_blocker(qx, qy, qz, dx, dy, dz, m, 1.0 - m, last, b_plane, b_link, b_tris, b_data)


@njit
def _cached_blocker(ox, oy, oz, dx, dy, dz, t_min, t_max, last, b_plane, b_link, b_tris, b_data):
    """:func:`~radiosity_usd.kernels.bsp.bsp_blocker_packed` with a shadow cache: the
    triangle ``last`` (the previous blocker of the same receiver, or -1) is tried
    first, by the same test the walk applies, and is the answer when it blocks.
    Neighbouring rays from one vertex are mostly blocked by the same triangle, and a
    blocked ray then costs one test instead of a walk."""
    if last >= 0:
        t = ray_triangle_packed(ox, oy, oz, dx, dy, dz, b_data, last)
        if t > t_min and t < t_max:
            return last
    return bsp_blocker_packed(ox, oy, oz, dx, dy, dz, t_min, t_max, b_plane, b_link, b_tris, b_data)


@njit
def _inset_visible(qx, qy, qz, gx, gy, gz, px, py, pz, eps_len, b_plane, b_link, b_tris, b_data):
    """Visibility of vertex p from source point q moved CORNER_INSET of the way to g."""
    t = CORNER_INSET
    return _segment_visible(qx + t * (gx - qx), qy + t * (gy - qy), qz + t * (gz - qz), px, py, pz, eps_len,
                            b_plane, b_link, b_tris, b_data)


@njit
def _edge_crossing(o, i, g, vis_o, bisect, px, py, pz, eps_len, b_plane, b_link, b_tris, b_data):
    """Where the visibility changes along the (inset) edge from corner o to corner i,
    as a parameter in [0, 1], by ``bisect`` bisection steps."""
    lo = 0.0
    hi = 1.0
    for _ in range(bisect):
        t = 0.5 * (lo + hi)
        qx = o[0] + t * (i[0] - o[0])
        qy = o[1] + t * (i[1] - o[1])
        qz = o[2] + t * (i[2] - o[2])
        if _inset_visible(qx, qy, qz, g[0], g[1], g[2], px, py, pz, eps_len, b_plane, b_link, b_tris, b_data) == vis_o:
            lo = t
        else:
            hi = t
    return 0.5 * (lo + hi)


@njit
def _side(x1, x2, q, nrm):
    """Which side of the line x1 -> x2 (in the plane of normal ``nrm``) point q is on."""
    ex, ey, ez = x2[0] - x1[0], x2[1] - x1[1], x2[2] - x1[2]
    qx, qy, qz = q[0] - x1[0], q[1] - x1[1], q[2] - x1[2]
    cx = ey * qz - ez * qy
    cy = ez * qx - ex * qz
    cz = ex * qy - ey * qx
    return cx * nrm[0] + cy * nrm[1] + cz * nrm[2] > 0.0


#: the sample indices (centroid 0, corners 1..3, edge midpoints 4..6) of each quarter's corners
_QUARTERS = np.array([[1, 4, 6], [4, 2, 5], [6, 5, 3], [4, 5, 6]], np.int64)


@njit
def _push_quarters(smp, svis, level, tstack, tlevel, tvis, sp):
    """Push the four quarters of a triangle (three corners and the middle one),
    from its samples ``smp`` (centroid, corners 0..2, midpoints of edges 01, 12,
    20) with their visibilities ``svis`` (-1 not sampled), which become the
    quarters' known corner visibilities."""
    for k in range(4):
        for q in range(3):
            s_ = _QUARTERS[k, q]
            for c in range(3):
                tstack[sp, q, c] = smp[s_, c]
            tvis[sp, q] = svis[s_]
        tlevel[sp] = level
        sp += 1
    return sp


@njit
def penumbra_form_factor(tri, f_force, f_split, max_depth, bisect, px, py, pz, nx, ny, nz, eps_len,
                         b_plane, b_link, b_tris, b_data, tstack, tlevel, tvis, poly, work):
    """Form factor from vertex p to the visible part of triangle ``tri`` (3, 3).

    A triangle whose form factor is above ``f_force`` is cut into four at its
    edge midpoints (a shadow's corner can hide between its samples).  Below,
    seven samples decide: its centroid and its corners and edge midpoints, each
    moved CORNER_INSET towards the centroid.  All visible: the whole form
    factor; none: nothing.  Otherwise, if one corner disagrees with the other
    two, a straight shadow edge is assumed (the shadow of a polygon's edge is
    straight): its crossings of the two edges from that corner are found by
    ``bisect`` bisection steps each, and when the line through them puts every
    sample on the side its ray found and the form factor is at most
    PENUMBRA_LINE x ``f_split``, Baum's form factor of the visible side (a
    triangle or a quadrilateral) is taken.  Else the triangle is cut into four,
    while its form factor is above ``f_split`` and it is less than ``max_depth``
    levels down; a last triangle takes the line's answer if there is one, or the
    visible share of its samples.  Baum's formula is
    additive over the pieces, so a fully visible source gives its exact form
    factor.  A quarter reuses its parent's samples at its corners.  ``tstack``
    (>= 3 max_depth + 1, 3, 3), ``tlevel`` and ``tvis`` (same length, 3; int8)
    are scratch.
    Returns (form factor, rays cast)."""
    total = 0.0
    nr = 0
    for q in range(3):
        for c in range(3):
            tstack[0, q, c] = tri[q, c]
        tvis[0, q] = -1
    tlevel[0] = 0
    sp = 1
    g = np.empty(3)
    nrm = np.empty(3)
    smp = np.empty((7, 3))  # centroid, corners 0..2, midpoints of edges 01, 12, 20
    vis = np.empty(7, np.bool_)
    svis = np.empty(7, np.int8)
    x1 = np.empty(3)
    x2 = np.empty(3)
    while sp > 0:
        sp -= 1
        lev = tlevel[sp]
        t_ = tstack[sp]
        ax, ay, az = t_[0, 0], t_[0, 1], t_[0, 2]
        bx, by, bz = t_[1, 0], t_[1, 1], t_[1, 2]
        cx, cy, cz = t_[2, 0], t_[2, 1], t_[2, 2]
        # no part above the vertex's tangent plane: nothing to see
        if (nx * (ax - px) + ny * (ay - py) + nz * (az - pz) <= 0.0 and nx * (bx - px) + ny * (by - py)
                + nz * (bz - pz) <= 0.0 and nx * (cx - px) + ny * (cy - py) + nz * (cz - pz) <= 0.0):
            continue
        g[0], g[1], g[2] = (ax + bx + cx) / 3.0, (ay + by + cy) / 3.0, (az + bz + cz) / 3.0
        for c in range(3):
            smp[0, c] = g[c]
            for q in range(3):
                smp[1 + q, c] = t_[q, c]
                smp[4 + q, c] = 0.5 * (t_[q, c] + t_[(q + 1) % 3, c])
        f = point_polygon_form_factor(t_, 3, px, py, pz, nx, ny, nz, work)
        if f > f_force and lev < max_depth:
            svis[:] = -1
            for q in range(3):
                svis[1 + q] = tvis[sp, q]
            sp = _push_quarters(smp, svis, lev + 1, tstack, tlevel, tvis, sp)
            continue
        n_vis = 0
        for q in range(7):
            if q == 0:
                vis[q] = _segment_visible(g[0], g[1], g[2], px, py, pz, eps_len, b_plane, b_link, b_tris, b_data)
                nr += 1
            elif q <= 3 and tvis[sp, q - 1] >= 0:
                vis[q] = tvis[sp, q - 1] == 1
            else:
                vis[q] = _inset_visible(smp[q, 0], smp[q, 1], smp[q, 2], g[0], g[1], g[2], px, py, pz, eps_len,
                                        b_plane, b_link, b_tris, b_data)
                nr += 1
            if vis[q]:
                n_vis += 1
        can_split = f > f_split and lev < max_depth
        if n_vis == 0:
            continue
        if n_vis == 7:
            total += f
            continue
        # a straight shadow edge, if one corner o disagrees with the other two
        o = -1
        if vis[1] != vis[2] and vis[1] != vis[3]:
            o = 0
        elif vis[2] != vis[1] and vis[2] != vis[3]:
            o = 1
        elif vis[3] != vis[1] and vis[3] != vis[2]:
            o = 2
        f_line = -1.0
        if o >= 0:
            i = (o + 1) % 3
            j = (o + 2) % 3
            vo = vis[1 + o]
            s_i = _edge_crossing(t_[o], t_[i], g, vo, bisect, px, py, pz, eps_len, b_plane, b_link, b_tris, b_data)
            s_j = _edge_crossing(t_[o], t_[j], g, vo, bisect, px, py, pz, eps_len, b_plane, b_link, b_tris, b_data)
            nr += 2 * bisect
            for c in range(3):
                x1[c] = t_[o, c] + s_i * (t_[i, c] - t_[o, c])
                x2[c] = t_[o, c] + s_j * (t_[j, c] - t_[o, c])
            ex, ey, ez = bx - ax, by - ay, bz - az
            fx, fy, fz = cx - ax, cy - ay, cz - az
            nrm[0] = ey * fz - ez * fy
            nrm[1] = ez * fx - ex * fz
            nrm[2] = ex * fy - ey * fx
            side_o = _side(x1, x2, t_[o], nrm)
            consistent = True
            for q in (0, 4, 5, 6):
                # on o's side of the line the samples must see what o sees
                if (_side(x1, x2, smp[q], nrm) == side_o) != (vis[q] == vo):
                    consistent = False
                    break
            if (consistent and f <= PENUMBRA_LINE * f_split) or not can_split:
                if vo:  # the corner's side: triangle o, x1, x2
                    for c in range(3):
                        poly[0, c] = t_[o, c]
                        poly[1, c] = x1[c]
                        poly[2, c] = x2[c]
                    f_line = point_polygon_form_factor(poly, 3, px, py, pz, nx, ny, nz, work)
                else:  # the far side: quadrilateral x1, i, j, x2
                    for c in range(3):
                        poly[0, c] = x1[c]
                        poly[1, c] = t_[i, c]
                        poly[2, c] = t_[j, c]
                        poly[3, c] = x2[c]
                    f_line = point_polygon_form_factor(poly, 4, px, py, pz, nx, ny, nz, work)
        if f_line >= 0.0:
            total += f_line
            continue
        if not can_split:
            total += f * (n_vis / 7.0)
            continue
        for q in range(7):
            svis[q] = 1 if vis[q] else 0
        sp = _push_quarters(smp, svis, lev + 1, tstack, tlevel, tvis, sp)
    return total, nr


@njit
def _leaf_subsources(n0, node_pts, node_nrm, node_cen, node_area, node_child_start, node_child_count, node_children,
                     px, py, pz, nx, ny, nz, near2, eps_len, stack, out, k):
    """Append to ``out[k:]`` the nodes under subsource ``n0`` that vertex p
    receives from, after the per-receiver descent of :func:`shoot`; returns
    ``out`` (a larger copy when it filled up) and the new count."""
    sp = 0
    stack[sp] = n0
    sp += 1
    while sp > 0:
        sp -= 1
        n = stack[sp]
        act = receiver_test(n, px, py, pz, nx, ny, nz, node_pts, node_nrm, node_cen, node_area, node_child_count,
                            near2, eps_len)
        if act < 0:
            continue
        c = node_child_count[n]
        if act > 0 and sp + c <= stack.shape[0]:
            for j in range(c):
                stack[sp] = node_children[node_child_start[n] + j]
                sp += 1
            continue
        if k == out.shape[0]:
            grown = np.empty(2 * out.shape[0], np.int32)
            grown[:k] = out
            out = grown
        out[k] = n
        k += 1
    return out, k


@njit
def _vertex_leaves(subs, n_subs, node_pts, node_nrm, node_cen, node_area, node_child_start, node_child_count,
                   node_children, px, py, pz, nx, ny, nz, near2, eps_len, stack, buf):
    """The leaf subsources of a shot's ``subs[:n_subs]`` for vertex p (:func:`_leaf_subsources`
    of each) and their count: in ``buf`` (the caller's scratch) while they fit, else in
    a heap array (an empty ``buf``: always)."""
    leaves = buf if buf.shape[0] >= max(64, 4 * n_subs) else np.empty(max(64, 4 * n_subs), np.int32)
    k = 0
    for si in range(n_subs):
        leaves, k = _leaf_subsources(subs[si], node_pts, node_nrm, node_cen, node_area, node_child_start,
                                     node_child_count, node_children, px, py, pz, nx, ny, nz, near2, eps_len,
                                     stack, leaves, k)
    return leaves, k


@pjit
def refine_penumbrae(vpos, vnrm, vrho, vrecv,
                     node_pts, node_nrm, node_cen, node_area, node_child_start, node_child_count, node_children,
                     node_unshot_, subs, n_subs, near2, eps_len, tolerance, max_depth, bisect, reach_factor,
                     b_plane, b_link, b_tris, b_data, lum, received,
                     flagged, d_rad, rays):
    """Redo the shot for the ``flagged`` vertices: 1, a penumbra (some subsources
    visible, some blocked); 2, some of the light hidden although the subsources'
    centres agree (:func:`flag_hidden_sources`).  The subsources of :func:`shoot`'s
    walk near one of the other visibility lie on the shadow's edge (all of them
    for a vertex flagged 2 or more); each of those gets its visible part from
    :func:`penumbra_form_factor` instead of one ray, cut while a piece would
    bring more than ``tolerance`` of what the vertex receives (``received``,
    reflectance applied, from the shots before, plus this shot's one-ray
    estimate; weighed by the ``lum`` luminance), at most ``max_depth`` levels.
    The error of a piece is at most what it brings, so a bright, near subsource
    is cut finely and a dim or far one costs a few rays.  The rest count whole
    or not at all, as in :func:`shoot`.  Overwrites
    ``d_rad[v]`` (reflectance applied) and adds to ``rays[v]`` for those
    vertices only; the others keep one ray per subsource, exact where a vertex
    sees all or none of every subsource."""
    V = vpos.shape[0]
    for iv in prange(spread_count(V)):
        v = spread(iv, V)  # blocks of vertices, even ones first (kernels/order.py)
        if v < 0:
            continue
        if not flagged[v] or not vrecv[v]:
            continue
        work = np.empty((MAX_POLY, 3))
        poly = np.empty((4, 3))
        tri = np.empty((3, 3))
        tstack = np.empty((3 * max_depth + 2, 3, 3))
        tlevel = np.empty(3 * max_depth + 2, np.int32)
        tvis = np.empty((3 * max_depth + 2, 3), np.int8)
        stack = np.empty(STACK, np.int32)
        px, py, pz = vpos[v, 0], vpos[v, 1], vpos[v, 2]
        nx, ny, nz = vnrm[v, 0], vnrm[v, 1], vnrm[v, 2]
        # the shot's leaf subsources for this vertex, and its unoccluded form factor from them
        leaves, k = _vertex_leaves(subs, n_subs, node_pts, node_nrm, node_cen, node_area, node_child_start,
                                   node_child_count, node_children, px, py, pz, nx, ny, nz, near2, eps_len, stack,
                                   np.empty(0, np.int32))
        # each leaf's centre ray (as in shoot), form factor, centroid and reach
        vis_c = np.empty(k, np.bool_)
        f_leaf = np.empty(k)
        reach = np.empty(k)
        f_all = 0.0
        nr = 0
        for i in range(k):
            n = leaves[i]
            cx, cy, cz = node_cen[n, 0], node_cen[n, 1], node_cen[n, 2]
            vis_c[i] = _segment_visible(cx, cy, cz, px, py, pz, eps_len, b_plane, b_link, b_tris, b_data)
            nr += 1
            f_leaf[i] = subsource_form_factor(node_pts, n, px, py, pz, nx, ny, nz, tri, work)
            f_all += f_leaf[i]
            r2 = 0.0
            for q in range(3):
                ex = node_pts[n, q, 0] - cx
                ey = node_pts[n, q, 1] - cy
                ez = node_pts[n, q, 2] - cz
                r2 = max(r2, ex * ex + ey * ey + ez * ez)
            reach[i] = math.sqrt(r2)
        # what the vertex receives (before reflectance, luminance): earlier shots plus this one's estimate
        j_ref = 0.0
        for i in range(k):
            if vis_c[i]:
                n = leaves[i]
                j_ref += f_leaf[i] * (lum[0] * node_unshot_[n, 0] + lum[1] * node_unshot_[n, 1]
                                      + lum[2] * node_unshot_[n, 2])
        rho_lum = lum[0] * vrho[v, 0] + lum[1] * vrho[v, 1] + lum[2] * vrho[v, 2]
        if rho_lum > 0.0:
            j_ref += (lum[0] * received[v, 0] + lum[1] * received[v, 1] + lum[2] * received[v, 2]) / rho_lum
        if j_ref <= 0.0:
            j_ref = f_all * (lum[0] * node_unshot_[leaves[0], 0] + lum[1] * node_unshot_[leaves[0], 1]
                             + lum[2] * node_unshot_[leaves[0], 2]) if k > 0 else 0.0
        a0 = 0.0
        a1 = 0.0
        a2 = 0.0
        for i in range(k):
            n = leaves[i]
            # a leaf on the shadow's edge has a leaf of the other visibility near it
            edge = flagged[v] >= 2
            for j in range(k if not edge else 0):
                if vis_c[j] != vis_c[i]:
                    m = leaves[j]
                    ex = node_cen[m, 0] - node_cen[n, 0]
                    ey = node_cen[m, 1] - node_cen[n, 1]
                    ez = node_cen[m, 2] - node_cen[n, 2]
                    rr = reach_factor * (reach[i] + reach[j])
                    if ex * ex + ey * ey + ez * ez <= rr * rr:
                        edge = True
                        break
            if not edge:
                f = f_leaf[i] if vis_c[i] else 0.0
            else:
                load_triangle(node_pts, n, tri)
                u = lum[0] * node_unshot_[n, 0] + lum[1] * node_unshot_[n, 1] + lum[2] * node_unshot_[n, 2]
                f_cut = tolerance * j_ref / u if u > 0.0 else 1e300
                f, r = penumbra_form_factor(tri, PENUMBRA_FORCE * f_cut, f_cut, max_depth, bisect, px, py, pz, nx, ny, nz, eps_len,
                                            b_plane, b_link, b_tris, b_data, tstack, tlevel, tvis, poly, work)
                nr += r
            a0 += f * node_unshot_[n, 0]
            a1 += f * node_unshot_[n, 1]
            a2 += f * node_unshot_[n, 2]
        d_rad[v, 0] = vrho[v, 0] * a0
        d_rad[v, 1] = vrho[v, 1] * a1
        d_rad[v, 2] = vrho[v, 2] * a2
        rays[v] += nr


@njit
def _leaves_occluders(leaves, k, f_leaf, node_pts, px, py, pz, b_plane, b_link, b_tris, b_data, hull, stack,
                      pre):
    """One BSP walk for all of a vertex's leaf subsources (those with a form
    factor): the occluders in the hull of p and the box of their corners, cut
    short at both ends as each tetrahedron is (``shadow_clip.NEAR_REL``), into
    ``pre``; their count, or -1 when ``pre`` is too small (each leaf then walks
    for itself)."""
    lo0 = np.inf
    lo1 = np.inf
    lo2 = np.inf
    hi0 = -np.inf
    hi1 = -np.inf
    hi2 = -np.inf
    for i in range(k):
        if f_leaf[i] <= 0.0:
            continue
        n = leaves[i]
        for q in range(3):
            lo0 = min(lo0, node_pts[n, q, 0])
            lo1 = min(lo1, node_pts[n, q, 1])
            lo2 = min(lo2, node_pts[n, q, 2])
            hi0 = max(hi0, node_pts[n, q, 0])
            hi1 = max(hi1, node_pts[n, q, 1])
            hi2 = max(hi2, node_pts[n, q, 2])
    # the box's distinct corners (a flat box, a light's, has four), each cut short at both ends
    m = 0
    for c in range(8):
        if (c & 1 and hi0 == lo0) or (c & 2 and hi1 == lo1) or (c & 4 and hi2 == lo2):
            continue
        cx = hi0 if c & 1 else lo0
        cy = hi1 if c & 2 else lo1
        cz = hi2 if c & 4 else lo2
        hull[m, 0] = px + NEAR_REL * (cx - px)
        hull[m, 1] = py + NEAR_REL * (cy - py)
        hull[m, 2] = pz + NEAR_REL * (cz - pz)
        hull[m + 1, 0] = cx + NEAR_REL * (px - cx)
        hull[m + 1, 1] = cy + NEAR_REL * (py - cy)
        hull[m + 1, 2] = cz + NEAR_REL * (pz - cz)
        m += 2
    return region_occluders(hull, m, b_plane, b_link, b_tris, b_data, stack, pre)


@pjit
def clip_penumbrae(vpos, vnrm, vrho, vrecv,
                   node_pts, node_nrm, node_cen, node_area, node_child_start, node_child_count, node_children,
                   node_unshot_, subs, n_subs, near2, eps_len, tolerance,
                   b_plane, b_link, b_tris, b_data, part, part_plane, hole_start, hole_plane, lum, received,
                   flagged, d_rad, rays, clips, fallbacks):
    """Redo the shot for the ``flagged`` vertices (1, a penumbra: some
    subsources visible, some blocked; 2, some of the light hidden although the
    subsources' centres agree: :func:`flag_hidden_sources`) with the visible part
    of each leaf subsource of :func:`shoot`'s walk for the vertex
    (:func:`radiosity_usd.kernels.shadow_clip.visible_form_factor_among`: the
    occluders in the tetrahedron vertex-subsource, projected onto the
    subsource and subtracted, Baum's formula on the rest).  The occluders of
    convex parts that face away from the vertex are skipped where the parts'
    faces towards it hide them (``part, part_plane, hole_start, hole_plane``:
    :class:`radiosity_usd.accel.ConvexParts`, empty arrays for none;
    :func:`radiosity_usd.kernels.shadow_clip.cull_hidden`).

    The leaves that would bring least, together at most ``tolerance`` of what
    the vertex receives (``received`` from the shots before plus this shot's
    one-ray estimate ``d_rad``, both with reflectance applied; weighed by the
    ``lum`` luminance), keep one ray at their centre, as in :func:`shoot`: the
    error of a leaf is at most what it brings.  So a light's shot is clipped
    wherever it matters and the many dim leaves of a reflector's shot cost a
    ray each.  Overwrites ``d_rad[v]`` for the flagged vertices; adds the rays
    to ``rays[v]``, the occluders clipped to ``clips[v]`` and the leaves whose
    buffers overflowed (which keep their ray) to ``fallbacks[v]``."""
    V = vpos.shape[0]
    for iv in prange(spread_count(V)):
        v = spread(iv, V)  # blocks of vertices, even ones first (kernels/order.py)
        if v < 0:
            continue
        if not flagged[v] or not vrecv[v]:
            continue
        rho_lum = lum[0] * vrho[v, 0] + lum[1] * vrho[v, 1] + lum[2] * vrho[v, 2]
        if rho_lum <= 0.0:
            continue  # black: receives nothing whatever it sees
        # scratch in the thread's stack frame (about 220 kB), not on the heap per vertex
        work = stack_work()
        pre = carray(_stack_i32(REGION_CANDIDATES), REGION_CANDIDATES)
        outside = carray(_stack_i32(REGION_CANDIDATES), REGION_CANDIDATES)
        hull = carray(_stack_f64(48), (16, 3))
        tri = carray(_stack_f64(9), (3, 3))
        ff_work = carray(_stack_f64(WORK_SLOTS), (MAX_POLY, 3))
        stack = carray(_stack_i32(STACK), STACK)
        px, py, pz = vpos[v, 0], vpos[v, 1], vpos[v, 2]
        nx, ny, nz = vnrm[v, 0], vnrm[v, 1], vnrm[v, 2]
        leaves, k = _vertex_leaves(subs, n_subs, node_pts, node_nrm, node_cen, node_area, node_child_start,
                                   node_child_count, node_children, px, py, pz, nx, ny, nz, near2, eps_len, stack,
                                   carray(_stack_i32(LEAF_SLOTS), LEAF_SLOTS))
        # each leaf's unoccluded form factor and what it would bring (luminance)
        f_leaf = np.empty(k)
        bring = np.empty(k)
        for i in range(k):
            f_leaf[i] = subsource_form_factor(node_pts, leaves[i], px, py, pz, nx, ny, nz, tri, ff_work)
            n = leaves[i]
            bring[i] = f_leaf[i] * (lum[0] * node_unshot_[n, 0] + lum[1] * node_unshot_[n, 1]
                                    + lum[2] * node_unshot_[n, 2])
        j_ref = (lum[0] * (received[v, 0] + d_rad[v, 0]) + lum[1] * (received[v, 1] + d_rad[v, 1])
                 + lum[2] * (received[v, 2] + d_rad[v, 2])) / rho_lum
        budget = tolerance * j_ref
        order = np.argsort(bring)
        n_pre = -2  # the vertex's shared occluder list: not made yet
        a0 = 0.0
        a1 = 0.0
        a2 = 0.0
        nc = 0
        nf = 0
        nr = 0
        spent = 0.0
        for oi in range(k):
            i = order[oi]
            n = leaves[i]
            f = f_leaf[i]
            if f <= 0.0:
                continue
            ray = spent + bring[i] <= budget
            if ray:
                spent += bring[i]
            else:
                if n_pre == -2:
                    n_pre = _leaves_occluders(leaves, k, f_leaf, node_pts, px, py, pz, b_plane, b_link, b_tris,
                                              b_data, hull, work[0], pre)
                    n_pre = cull_hidden(pre, n_pre, px, py, pz, part, part_plane, hole_start, hole_plane, outside)
                load_triangle(node_pts, n, tri)
                fv, c = visible_form_factor_among(tri, f, px, py, pz, nx, ny, nz, eps_len, b_plane, b_link, b_tris,
                                                  b_data, work, pre, n_pre, part, part_plane, hole_start, hole_plane)
                nc += c
                if fv < 0.0:
                    nf += 1  # a buffer overflowed: one ray
                    ray = True
                else:
                    f = fv
            if ray:
                nr += 1
                if not _segment_visible(node_cen[n, 0], node_cen[n, 1], node_cen[n, 2], px, py, pz, eps_len,
                                        b_plane, b_link, b_tris, b_data):
                    f = 0.0
            a0 += f * node_unshot_[n, 0]
            a1 += f * node_unshot_[n, 1]
            a2 += f * node_unshot_[n, 2]
        d_rad[v, 0] = vrho[v, 0] * a0
        d_rad[v, 1] = vrho[v, 1] * a1
        d_rad[v, 2] = vrho[v, 2] * a2
        rays[v] += nr
        clips[v] += nc
        fallbacks[v] += nf


@pjit
def flag_hidden_sources(vpos, vnrm, vrecv, tris, eps_len, b_plane, b_link, b_tris, b_data, mixed, mark):
    """Mark with ``mark`` the receiving vertices not yet marked (``mixed[v] == 0``) from which
    some scene triangle hides part of one of a light's triangles ``tris`` (r, 3, 3):
    the vertices in the penumbra or umbra volume of some occluder (thesis ch. 5),
    found from the vertex's side (:func:`radiosity_usd.kernels.shadow_clip.source_hidden`),
    whatever the rays to the subsources' centres said.  A vertex not marked sees all
    of the light.  Triangles wholly behind the vertex's plane are not tested; a
    vertex whose candidate buffer overflows is marked."""
    V = vpos.shape[0]
    for it in prange(spread_count(V)):
        v = spread(it, V)
        if v < 0 or not vrecv[v] or mixed[v] != 0:
            continue
        stack = carray(_stack_i64(128), 128)
        cand = carray(_stack_i32(MAX_CANDIDATES), MAX_CANDIDATES)
        pts = carray(_stack_f64(18), (6, 3))
        planes = carray(_stack_f64(20), (5, 4))
        poly_a = carray(_stack_f64(48), (16, 3))
        poly_b = carray(_stack_f64(48), (16, 3))
        cut = carray(_stack_f64(32), (16, 2))
        px, py, pz = vpos[v, 0], vpos[v, 1], vpos[v, 2]
        for r in range(tris.shape[0]):
            front = False
            for q in range(3):
                if (vnrm[v, 0] * (tris[r, q, 0] - px) + vnrm[v, 1] * (tris[r, q, 1] - py)
                        + vnrm[v, 2] * (tris[r, q, 2] - pz)) > eps_len:
                    front = True
            if not front:
                continue
            if source_hidden(tris[r], px, py, pz, eps_len, b_plane, b_link, b_tris, b_data, stack, cand, pts, planes,
                             poly_a, poly_b, cut) != 0:
                mixed[v] = mark
                break
