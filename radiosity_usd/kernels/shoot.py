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
from .bsp import bsp_occluded
from .formfactor import MAX_POLY, point_polygon_form_factor

#: depth of the per-vertex subsource stack; deeper descents stop refining
STACK = 256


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
    ``max_power`` (luminance W) or is longer than ``max_edge`` (m).  Returns the count."""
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
            if c > 0 and (p > max_power * (1.0 + 1e-9) or node_edge[n] > max_edge * (1.0 + 1e-9)) \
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
          b_plane, b_front, b_back, b_first, b_count, b_tris, t_v0, t_e1, t_e2,
          d_rad, rays):
    """Radiosity received by every vertex from the subsources ``subs[:n_subs]``.

    Writes ``d_rad[v]`` (W m^-2, reflectance applied) and ``rays[v]`` (visibility
    rays cast) for every vertex; non-receivers get zero.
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
                if bsp_occluded(cx, cy, cz, dx, dy, dz, m, 1.0 - m,
                                b_plane, b_front, b_back, b_first, b_count, b_tris, t_v0, t_e1, t_e2):
                    continue
                f = point_polygon_form_factor(node_pts[n], 3, px, py, pz, nx, ny, nz, work)
                a0 += f * node_unshot_[n, 0]
                a1 += f * node_unshot_[n, 1]
                a2 += f * node_unshot_[n, 2]
        d_rad[v, 0] = vrho[v, 0] * a0
        d_rad[v, 1] = vrho[v, 1] * a1
        d_rad[v, 2] = vrho[v, 2] * a2
        rays[v] = nr


@njit
def gather_to_elements(elem_vertices, d_rad, elem_unshot):
    """Add the mean received radiosity of each element's three vertices to its unshot radiosity."""
    for e in range(elem_vertices.shape[0]):
        a = elem_vertices[e, 0]
        b = elem_vertices[e, 1]
        c = elem_vertices[e, 2]
        for ch in range(3):
            elem_unshot[e, ch] += (d_rad[a, ch] + d_rad[b, ch] + d_rad[c, ch]) / 3.0
