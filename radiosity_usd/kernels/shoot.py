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

from ._jit import njit, pjit, prange
from .bsp import bsp_occluded_packed
from .formfactor import MAX_POLY, point_polygon_form_factor
from .hemicube import HC_AMBIGUOUS, HC_INVISIBLE, classify_vertex

#: largest subsource elongation, thesis §3.4 ("aspect ratio between 1/2 and 2"): a
#: triangle's L^2 / 2A (longest edge over the height on it) is (r^2 + 1) / r for the
#: halves of an r:1 rectangle, so rectangles up to 2:1 give 2.5
MAX_ASPECT = 2.5

#: depth of the per-vertex subsource stack; deeper descents stop refining
STACK = 256

#: vertices per work item of shoot_hemicubes (one hemicube at a time over a block)
VERTEX_BLOCK = 64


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


@pjit
def shoot(vpos, vnrm, vrho, vrecv,
          node_pts, node_nrm, node_cen, node_area, node_child_start, node_child_count, node_children, node_unshot_,
          subs, n_subs, near2, eps_len,
          b_plane, b_link, b_tris, b_data,
          d_rad, rays):
    """Radiosity received by every vertex from the subsources ``subs[:n_subs]``.

    Writes ``d_rad[v]`` (W m^-2, reflectance applied) and ``rays[v]`` (visibility
    rays cast) for every vertex; non-receivers get zero.  Every visibility test
    is a ray (``Settings.visibility = "rays"``); :func:`shoot_hemicubes` is the
    same walk with the hemicube pre-test.  The BSP is in the packed layout
    (``BSPTree.packed()``).
    """
    V = vpos.shape[0]
    for v in prange(V):
        d_rad[v, 0] = 0.0
        d_rad[v, 1] = 0.0
        d_rad[v, 2] = 0.0
        rays[v] = 0
        if not vrecv[v]:
            continue
        work = np.empty((MAX_POLY, 3))
        poly = np.empty((3, 3))
        stack = np.empty(STACK, np.int32)
        px, py, pz = vpos[v, 0], vpos[v, 1], vpos[v, 2]
        nx, ny, nz = vnrm[v, 0], vnrm[v, 1], vnrm[v, 2]
        a0 = 0.0
        a1 = 0.0
        a2 = 0.0
        nr = 0
        for si in range(n_subs):
            sp = 0
            stack[sp] = subs[si]
            sp += 1
            while sp > 0:
                sp -= 1
                n = stack[sp]
                cx, cy, cz = node_cen[n, 0], node_cen[n, 1], node_cen[n, 2]
                dx, dy, dz = px - cx, py - cy, pz - cz
                # the vertex must be in front of the subsource's emitting side
                if node_nrm[n, 0] * dx + node_nrm[n, 1] * dy + node_nrm[n, 2] * dz <= eps_len:
                    continue
                # and the subsource must reach above the vertex's tangent plane
                front = False
                for k in range(3):
                    if (nx * (node_pts[n, k, 0] - px) + ny * (node_pts[n, k, 1] - py)
                            + nz * (node_pts[n, k, 2] - pz)) > 0.0:
                        front = True
                        break
                if not front:
                    continue
                d2 = dx * dx + dy * dy + dz * dz
                c = node_child_count[n]
                if c > 0 and d2 < near2 * node_area[n] and sp + c <= STACK:
                    for j in range(c):
                        stack[sp] = node_children[node_child_start[n] + j]
                        sp += 1
                    continue
                dist = math.sqrt(d2)
                m = eps_len / dist
                nr += 1
                if bsp_occluded_packed(cx, cy, cz, dx, dy, dz, m, 1.0 - m,
                                b_plane, b_link, b_tris, b_data):
                    continue
                # a copy, not a view: a view per pair costs an atomic
                # reference count that all threads share
                for q in range(3):
                    poly[q, 0] = node_pts[n, q, 0]
                    poly[q, 1] = node_pts[n, q, 1]
                    poly[q, 2] = node_pts[n, q, 2]
                f = point_polygon_form_factor(poly, 3, px, py, pz, nx, ny, nz, work)
                a0 += f * node_unshot_[n, 0]
                a1 += f * node_unshot_[n, 1]
                a2 += f * node_unshot_[n, 2]
        d_rad[v, 0] = vrho[v, 0] * a0
        d_rad[v, 1] = vrho[v, 1] * a1
        d_rad[v, 2] = vrho[v, 2] * a2
        rays[v] = nr


@pjit
def shoot_hemicubes(vpos, vnrm, vrecv,
                    node_pts, node_nrm, node_cen, node_area, node_child_start, node_child_count, node_children,
                    node_unshot_, subs, s0, s1, near2, eps_len,
                    b_plane, b_link, b_tris, b_data,
                    hc_ids, hc_tri, hc_cz, hc_cf, hc_frames, hc_res, vf_start, vf_stop, vf_faces,
                    vis_radius, inv_radius, acc, rays, pretest_counts):
    """What every vertex receives from the subsources ``subs[s0:s1]``, whose
    hemicubes are ``hc_*[si - s0]`` (``Settings.visibility = "hemicube+rays"``;
    buffers of :func:`radiosity_usd.kernels.hemicube.render_item_buffers`).

    Adds to ``acc[v]`` (W m^-2 before reflectance), ``rays[v]`` and
    ``pretest_counts[v]`` (pre-test answers: ambiguous, invisible, visible).
    Calling it for consecutive ranges of ``subs`` performs the same
    floating-point additions, in the same order, as :func:`shoot`, so equal
    visibility gives bit-identical results.
    """
    V = vpos.shape[0]
    n_blocks = (V + VERTEX_BLOCK - 1) // VERTEX_BLOCK
    for blk in prange(n_blocks):
        work = np.empty((MAX_POLY, 3))
        poly = np.empty((3, 3))
        stack = np.empty(STACK, np.int32)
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
                sp = 0
                stack[sp] = root
                sp += 1
                while sp > 0:
                    sp -= 1
                    n = stack[sp]
                    cx, cy, cz = node_cen[n, 0], node_cen[n, 1], node_cen[n, 2]
                    dx, dy, dz = px - cx, py - cy, pz - cz
                    if node_nrm[n, 0] * dx + node_nrm[n, 1] * dy + node_nrm[n, 2] * dz <= eps_len:
                        continue
                    front = False
                    for k in range(3):
                        if (nx * (node_pts[n, k, 0] - px) + ny * (node_pts[n, k, 1] - py)
                                + nz * (node_pts[n, k, 2] - pz)) > 0.0:
                            front = True
                            break
                    if not front:
                        continue
                    d2 = dx * dx + dy * dy + dz * dz
                    c = node_child_count[n]
                    if c > 0 and d2 < near2 * node_area[n] and sp + c <= STACK:
                        for j in range(c):
                            stack[sp] = node_children[node_child_start[n] + j]
                            sp += 1
                        continue
                    dist = math.sqrt(d2)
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
                            continue
                    elif visible == HC_INVISIBLE:
                        continue
                    for q in range(3):
                        poly[q, 0] = node_pts[n, q, 0]
                        poly[q, 1] = node_pts[n, q, 1]
                        poly[q, 2] = node_pts[n, q, 2]
                    f = point_polygon_form_factor(poly, 3, px, py, pz, nx, ny, nz, work)
                    a0 += f * node_unshot_[n, 0]
                    a1 += f * node_unshot_[n, 1]
                    a2 += f * node_unshot_[n, 2]
                acc[v, 0] = a0
                acc[v, 1] = a1
                acc[v, 2] = a2
                rays[v] += nr
                pretest_counts[v, 0] += c0
                pretest_counts[v, 1] += c1
                pretest_counts[v, 2] += c2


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
        cx, cy, cz = node_cen[n, 0], node_cen[n, 1], node_cen[n, 2]
        dx, dy, dz = px - cx, py - cy, pz - cz
        if node_nrm[n, 0] * dx + node_nrm[n, 1] * dy + node_nrm[n, 2] * dz <= eps_len:
            continue
        front = False
        for k in range(3):
            if (vnrm[v, 0] * (node_pts[n, k, 0] - px) + vnrm[v, 1] * (node_pts[n, k, 1] - py)
                    + vnrm[v, 2] * (node_pts[n, k, 2] - pz)) > 0.0:
                front = True
                break
        if not front:
            continue
        d2 = dx * dx + dy * dy + dz * dz
        if node_child_count[n] > 0 and d2 < near2 * node_area[n]:
            continue
        m = eps_len / math.sqrt(d2)
        pretest[v] = classify_vertex(0, hc_ids, hc_tri, hc_cz, hc_cf, hc_frames, cx, cy, cz, dx, dy, dz, m, 1.0 - m,
                                     hc_res, vf_start, vf_stop, vf_faces, v, vis_radius, inv_radius,
                                     b_data)
        occ = bsp_occluded_packed(cx, cy, cz, dx, dy, dz, m, 1.0 - m,
                           b_plane, b_link, b_tris, b_data)
        ray_visible[v] = 0 if occ else 1
