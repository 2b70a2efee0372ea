"""Kernels of the whole-solver form-factor methods other than the hybrid (thesis ch. 3).

* Cohen & Greenberg's hemicube (1985; progressive shooting, Cohen et al.
  1988): a hemicube at a shooting element's centre, an item buffer of the
  receiving elements, the delta form factors of the pixels showing an element
  summed into ``F(shooter -> element)``; radiosity lives on elements.
* Wallace, Elmquist & Haines (1989): ray-traced vertex radiosity, the source
  cut into disks, each disk one visibility ray and thesis Eq. 4.

Every output element of a parallel kernel is written by exactly one
``prange`` iteration, with a serial inner loop in a fixed order, so results do
not depend on the thread count.  The hemicube's gathering kernels are serial:
they are small, and a parallel launch costs more than they do.  Arrays in, arrays out; lengths in metres, radiosity in W m^-2.
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import njit, pjit, prange
from .order import spread, spread_count
from .bsp import bsp_occluded
from .ff_methods import wallace_disk
from .hemicube import EDGE_ON_REL, face_axes, hemicube_frame


@njit
def hemicube_delta_form_factors(resolution):
    """(5, R, R) delta form factors of a hemicube's pixels (Cohen & Greenberg 1985).

    Face 0 (top, ``z = 1``): ``dF = dA / (pi (x^2 + y^2 + 1)^2)``; faces 1..4
    (sides, ``y`` the height above the base plane): ``dF = y dA / (pi (x^2 + y^2 + 1)^2)``
    on the upper half (rows ``R/2 .. R-1``), 0 on the lower half, which lies
    below the shooter's plane.  Pixel centres as in
    :mod:`radiosity_usd.kernels.hemicube`; ``dA = (2 / R)^2``.  The sum is
    ``1 + O(R^-2)`` (1.0021 at R = 16).
    """
    R = resolution
    h = 2.0 / R
    da = h * h
    out = np.zeros((5, R, R))
    for face in range(5):
        for i in range(R):
            y = -1.0 + (i + 0.5) * h
            if face > 0 and y <= 0.0:
                continue
            for j in range(R):
                x = -1.0 + (j + 0.5) * h
                q = x * x + y * y + 1.0
                w = 1.0 if face == 0 else y
                out[face, i, j] = w * da / (math.pi * q * q)
    return out


@njit
def _render_face(cx, cy, cz, ax, R, row0, near, t_v0, t_e1, t_e2, ids, depth):
    """Item buffer of one hemicube face, rows [row0, R): the nearest triangle index at each pixel centre.

    ``ax`` (3, 3) rows right, up, forward (:func:`radiosity_usd.kernels.hemicube.face_axes`);
    pixel ``(i, j)`` is the direction ``x right + y up + forward`` with
    ``x = -1 + (j + 0.5) 2 / R``, ``y = -1 + (i + 0.5) 2 / R``.  Triangles are
    clipped to ``z >= near`` (Sutherland & Hodgman) and filled at pixel
    centres in index order with a strict depth test; the depth of a pixel is the
    exact ray / plane intersection.  Triangles whose plane passes through the
    eye (the shooter's own face) are skipped.
    """
    h = 2.0 / R
    px = np.empty(4)
    py = np.empty(4)
    pz = np.empty(4)
    sx = np.empty(4)
    sy = np.empty(4)
    cxv = np.empty(3)
    cyv = np.empty(3)
    czv = np.empty(3)
    y_lo = -1.0 + row0 * h
    for t in range(t_v0.shape[0]):
        for k in range(3):
            wx = t_v0[t, 0] - cx
            wy = t_v0[t, 1] - cy
            wz = t_v0[t, 2] - cz
            if k == 1:
                wx += t_e1[t, 0]
                wy += t_e1[t, 1]
                wz += t_e1[t, 2]
            elif k == 2:
                wx += t_e2[t, 0]
                wy += t_e2[t, 1]
                wz += t_e2[t, 2]
            cxv[k] = ax[0, 0] * wx + ax[0, 1] * wy + ax[0, 2] * wz
            cyv[k] = ax[1, 0] * wx + ax[1, 1] * wy + ax[1, 2] * wz
            czv[k] = ax[2, 0] * wx + ax[2, 1] * wy + ax[2, 2] * wz
        if czv[0] < near and czv[1] < near and czv[2] < near:
            continue
        # cheap frustum rejection: all corners beyond one side plane |x| <= z, y <= z, y >= y_lo z
        if (cxv[0] > czv[0] and cxv[1] > czv[1] and cxv[2] > czv[2]) or \
                (-cxv[0] > czv[0] and -cxv[1] > czv[1] and -cxv[2] > czv[2]) or \
                (cyv[0] > czv[0] and cyv[1] > czv[1] and cyv[2] > czv[2]) or \
                (cyv[0] < y_lo * czv[0] and cyv[1] < y_lo * czv[1] and cyv[2] < y_lo * czv[2]):
            continue
        e1x = cxv[1] - cxv[0]
        e1y = cyv[1] - cyv[0]
        e1z = czv[1] - czv[0]
        e2x = cxv[2] - cxv[0]
        e2y = cyv[2] - cyv[0]
        e2z = czv[2] - czv[0]
        Nx = e1y * e2z - e1z * e2y
        Ny = e1z * e2x - e1x * e2z
        Nz = e1x * e2y - e1y * e2x
        Nl = math.sqrt(Nx * Nx + Ny * Ny + Nz * Nz)
        if not (Nl > 0.0):
            continue
        D = Nx * cxv[0] + Ny * cyv[0] + Nz * czv[0]
        size = abs(cxv[0]) + abs(cyv[0]) + abs(czv[0]) + math.sqrt(Nl)
        if abs(D) <= EDGE_ON_REL * Nl * size:
            continue  # plane through the eye: seen edge-on
        n_out = 0
        for k in range(3):
            k2 = (k + 1) % 3
            za = czv[k]
            zb = czv[k2]
            if za >= near:
                px[n_out] = cxv[k]
                py[n_out] = cyv[k]
                pz[n_out] = za
                n_out += 1
            if (za >= near) != (zb >= near):
                s = (near - za) / (zb - za)
                px[n_out] = cxv[k] + s * (cxv[k2] - cxv[k])
                py[n_out] = cyv[k] + s * (cyv[k2] - cyv[k])
                pz[n_out] = near
                n_out += 1
        if n_out < 3:
            continue
        xmin = np.inf
        xmax = -np.inf
        ymin = np.inf
        ymax = -np.inf
        for k in range(n_out):
            sx[k] = px[k] / pz[k]
            sy[k] = py[k] / pz[k]
            xmin = min(xmin, sx[k])
            xmax = max(xmax, sx[k])
            ymin = min(ymin, sy[k])
            ymax = max(ymax, sy[k])
        if xmax < -1.0 or xmin > 1.0 or ymax < y_lo or ymin > 1.0:
            continue
        area = 0.0
        for k in range(n_out):
            k2 = (k + 1) % n_out
            area += sx[k] * sy[k2] - sx[k2] * sy[k]
        if area == 0.0:
            continue
        sgn = 1.0 if area > 0.0 else -1.0
        j0 = max(0, int(math.floor((xmin + 1.0) / h - 0.5)))
        j1 = min(R - 1, int(math.ceil((xmax + 1.0) / h - 0.5)))
        i0 = max(row0, int(math.floor((ymin + 1.0) / h - 0.5)))
        i1 = min(R - 1, int(math.ceil((ymax + 1.0) / h - 0.5)))
        for i in range(i0, i1 + 1):
            yc = -1.0 + (i + 0.5) * h
            for j in range(j0, j1 + 1):
                xc = -1.0 + (j + 0.5) * h
                inside = True
                for k in range(n_out):
                    k2 = (k + 1) % n_out
                    e = (sx[k2] - sx[k]) * (yc - sy[k]) - (sy[k2] - sy[k]) * (xc - sx[k])
                    if e * sgn < 0.0:
                        inside = False
                        break
                if not inside:
                    continue
                den = Nx * xc + Ny * yc + Nz
                if den == 0.0:
                    continue
                z = D / den
                if z >= near and z < depth[i, j]:
                    depth[i, j] = z
                    ids[i, j] = t


@pjit
def render_item_buffers(centres, normals, resolution, near, t_v0, t_e1, t_e2, ids, depth):
    """Item buffers of K hemicubes (Cohen & Greenberg 1985): hemicube k at ``centres[k]``, top face
    along unit ``normals[k]``, frame :func:`radiosity_usd.kernels.hemicube.hemicube_frame`.

    ``ids (K, 5, R, R) int32`` (triangle index or -1) and ``depth (K, 5, R, R)``
    are overwritten; the lower halves of the side faces (below the shooter's
    plane) stay empty.  One ``prange`` task per (hemicube, face), each writing
    only its own face: the result does not depend on the thread count.
    """
    R = resolution
    K = centres.shape[0]
    for task in prange(K * 5):
        k = task // 5
        face = task % 5
        for i in range(R):
            for j in range(R):
                ids[k, face, i, j] = -1
                depth[k, face, i, j] = np.inf
        frame = hemicube_frame(normals[k, 0], normals[k, 1], normals[k, 2])
        ax = face_axes(frame, face)
        row0 = 0 if face == 0 else R // 2
        _render_face(centres[k, 0], centres[k, 1], centres[k, 2], ax, R, row0, near, t_v0, t_e1, t_e2,
                     ids[k, face], depth[k, face])


@njit
def hemicube_slot_form_factors(ids, dff, n_slots, out):
    """``out[k, s] = sum of dff over the pixels of hemicube k showing slot s``.

    ids : (K, 5, R, R) int32 item buffers (-1 = nothing; ids >= n_slots ignored);
    dff : (5, R, R) :func:`hemicube_delta_form_factors`; out : (K, n_slots), overwritten.
    """
    K = ids.shape[0]
    R = ids.shape[2]
    for k in range(K):
        for s in range(n_slots):
            out[k, s] = 0.0
        for f in range(5):
            for i in range(R):
                for j in range(R):
                    s = ids[k, f, i, j]
                    if s >= 0 and s < n_slots:
                        out[k, s] += dff[f, i, j]


@njit
def hemicube_receive(F, shooter_centre, shooter_area, shooter_unshot, slot_front, slot_back, slot_point,
                     slot_normal, elem_area, elem_rho, elem_recv, d_rad):
    """Radiosity every element gains from K shooting elements (progressive shooting, Cohen et al. 1988).

    F : (K, S) ``F(shooter k -> slot s)`` (:func:`hemicube_slot_form_factors`);
    shooter_centre (K, 3), shooter_area (K,), shooter_unshot (K, 3);
    slot_front / slot_back : (S,) int32 the element on the slot triangle's front
    / back side (-1: none, e.g. the back of a one-sided face, which absorbs);
    slot_point, slot_normal : (S, 3) a corner and the front unit normal;
    elem_area (E,), elem_rho (E, 3), elem_recv (E,) bool.  Writes
    ``d_rad[e] = rho_e sum_k U_k F_ke A_k / A_e`` (reciprocity) for every
    element (0 where nothing arrives).
    """
    K = F.shape[0]
    S = F.shape[1]
    E = d_rad.shape[0]
    for e in range(E):
        d_rad[e, 0] = 0.0
        d_rad[e, 1] = 0.0
        d_rad[e, 2] = 0.0
    for s in range(S):
        f0 = slot_front[s]
        f1 = slot_back[s]
        a0 = 0.0
        a1 = 0.0
        a2 = 0.0
        b0 = 0.0
        b1 = 0.0
        b2 = 0.0
        for k in range(K):
            f = F[k, s]
            if f <= 0.0:
                continue
            side = ((shooter_centre[k, 0] - slot_point[s, 0]) * slot_normal[s, 0]
                    + (shooter_centre[k, 1] - slot_point[s, 1]) * slot_normal[s, 1]
                    + (shooter_centre[k, 2] - slot_point[s, 2]) * slot_normal[s, 2])
            w = f * shooter_area[k]
            if side > 0.0:
                a0 += w * shooter_unshot[k, 0]
                a1 += w * shooter_unshot[k, 1]
                a2 += w * shooter_unshot[k, 2]
            else:
                b0 += w * shooter_unshot[k, 0]
                b1 += w * shooter_unshot[k, 1]
                b2 += w * shooter_unshot[k, 2]
        # each element belongs to exactly one slot side: no two iterations write it
        if f0 >= 0 and elem_recv[f0]:
            inv = 1.0 / elem_area[f0]
            d_rad[f0, 0] = elem_rho[f0, 0] * a0 * inv
            d_rad[f0, 1] = elem_rho[f0, 1] * a1 * inv
            d_rad[f0, 2] = elem_rho[f0, 2] * a2 * inv
        if f1 >= 0 and elem_recv[f1]:
            inv = 1.0 / elem_area[f1]
            d_rad[f1, 0] = elem_rho[f1, 0] * b0 * inv
            d_rad[f1, 1] = elem_rho[f1, 1] * b1 * inv
            d_rad[f1, 2] = elem_rho[f1, 2] * b2 * inv


@pjit
def wallace_shoot(vpos, vnrm, vrho, vrecv, disk_centre, disk_normal, disk_area, disk_unshot, eps_len,
                  b_plane, b_front, b_back, b_first, b_count, b_tris, t_v0, t_e1, t_e2,
                  d_rad, f_total, rays):
    """Radiosity every vertex receives from a source cut into disks (Wallace et al. 1989, thesis Eq. 4/5).

    disk_centre, disk_normal : (m, 3); disk_area (m,) m^2; disk_unshot (m, 3)
    W m^-2.  Per vertex and disk: the vertex must be in front of the disk and
    the disk in front of the vertex; one BSP ray from the disk centre to the
    vertex (``bsp_occluded``, end margins ``eps_len``); then Eq. 4,
    ``F_k = A_k cos(theta_k) cos(theta_j) / (pi r^2 + A_k)``.  The sum over
    visible disks is the point form factor to the source; where it would exceed
    1 (never with Eq. 4 on a planar source in practice, but guaranteed here)
    every term is scaled down so that it is 1.  Writes ``d_rad[v]``
    (reflectance applied), ``f_total[v]`` (the form factor, clamped) and
    ``rays[v]``.
    """
    V = vpos.shape[0]
    m = disk_centre.shape[0]
    for iv in prange(spread_count(V)):
        v = spread(iv, V)  # blocks of vertices, even ones first (kernels/order.py)
        if v < 0:
            continue
        d_rad[v, 0] = 0.0
        d_rad[v, 1] = 0.0
        d_rad[v, 2] = 0.0
        f_total[v] = 0.0
        rays[v] = 0
        if not vrecv[v]:
            continue
        px, py, pz = vpos[v, 0], vpos[v, 1], vpos[v, 2]
        nx, ny, nz = vnrm[v, 0], vnrm[v, 1], vnrm[v, 2]
        a0 = 0.0
        a1 = 0.0
        a2 = 0.0
        ft = 0.0
        nr = 0
        for d in range(m):
            cx, cy, cz = disk_centre[d, 0], disk_centre[d, 1], disk_centre[d, 2]
            dx, dy, dz = px - cx, py - cy, pz - cz
            up = disk_normal[d, 0] * dx + disk_normal[d, 1] * dy + disk_normal[d, 2] * dz
            if up <= eps_len:
                continue
            r2 = dx * dx + dy * dy + dz * dz
            r = math.sqrt(r2)
            cos_j = -(nx * dx + ny * dy + nz * dz) / r
            if cos_j <= 0.0:
                continue
            cos_k = min(up / r, 1.0)
            cos_j = min(cos_j, 1.0)
            mm = eps_len / r
            nr += 1
            if bsp_occluded(cx, cy, cz, dx, dy, dz, mm, 1.0 - mm,
                            b_plane, b_front, b_back, b_first, b_count, b_tris, t_v0, t_e1, t_e2):
                continue
            f = wallace_disk(cos_k, cos_j, r2, disk_area[d])
            ft += f
            a0 += f * disk_unshot[d, 0]
            a1 += f * disk_unshot[d, 1]
            a2 += f * disk_unshot[d, 2]
        scale = 1.0 / ft if ft > 1.0 else 1.0
        d_rad[v, 0] = vrho[v, 0] * a0 * scale
        d_rad[v, 1] = vrho[v, 1] * a1 * scale
        d_rad[v, 2] = vrho[v, 2] * a2 * scale
        f_total[v] = ft * scale
        rays[v] = nr


@njit
def element_to_vertex(elem_vertices, elem_area, elem_value, n_vertices, out):
    """Area-weighted mean of the values of the elements around each vertex: ``out (V, 3)``."""
    w = np.zeros(n_vertices)
    for v in range(n_vertices):
        out[v, 0] = 0.0
        out[v, 1] = 0.0
        out[v, 2] = 0.0
    for e in range(elem_vertices.shape[0]):
        a = elem_area[e]
        for c in range(3):
            v = elem_vertices[e, c]
            w[v] += a
            out[v, 0] += a * elem_value[e, 0]
            out[v, 1] += a * elem_value[e, 1]
            out[v, 2] += a * elem_value[e, 2]
    for v in range(n_vertices):
        if w[v] > 0.0:
            out[v, 0] /= w[v]
            out[v, 1] /= w[v]
            out[v, 2] /= w[v]
