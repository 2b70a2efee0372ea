"""Software hemicube item buffer and the visibility pre-test of thesis §4.1.

A hemicube sits at a subsource's centroid ``c`` with its top face looking
along the subsource normal ``n``.  The frame is ``(u, v, n)`` (:func:`hemicube_frame`);
the five faces are

* face 0, top: forward ``n``, right ``u``, up ``v``, the full ``R x R`` image;
* faces 1..4, sides: forward ``+u, -u, +v, -v``, up ``n``; only the upper half
  of each image (``y >= 0``, rows ``R/2 .. R-1``) lies above the subsource's
  plane and is rendered.

Pixel ``(i, j)`` of a face is the direction ``x r + y w + f`` with
``x = -1 + (j + 0.5) 2 / R``, ``y = -1 + (i + 0.5) 2 / R`` (``r, w, f``: the
face's right, up and forward axes).  Each pixel stores the scene *face* id of
the nearest triangle crossing that ray beyond the near plane (``z >= near``
along the face's forward axis), or ``-1``; the z-buffer holds the camera depth
``z`` of that hit.  Triangles are clipped against the near plane (Sutherland &
Hodgman), projected, and filled at pixel centres; the depth of a pixel is the
exact ray/plane intersection, so no perspective interpolation is involved.
Triangles whose plane passes through ``c`` (the subsource's own face, which a
ray from ``c`` never hits beyond its start) are skipped.

The image is rendered in ``HC_TASKS`` row bands per face, one ``prange``
iteration each; every band loops over the triangles in index order with a
strict depth test, so the result does not depend on the thread count.

:func:`classify_vertex` is the §4.1 pre-test of one receiving vertex.
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import njit, pjit, prange

#: row bands per hemicube face (parallel work items: 5 x HC_TASKS)
HC_TASKS = 8

#: pre-test answers
HC_VISIBLE = 1
HC_INVISIBLE = 0
HC_AMBIGUOUS = -1

#: an occluder seen in a pixel must lie this much nearer than the vertex
#: (relative to the vertex's distance) to count as one
OCCLUDER_MARGIN = 1e-3

#: a triangle whose plane passes within this distance (relative to its size)
#: of the hemicube centre is seen edge-on and not rendered
EDGE_ON_REL = 1e-9


@njit
def hemicube_frame(nx, ny, nz):
    """Orthonormal ``(u, v, n)`` as a (3, 3) array of rows; ``u`` is ``n x a`` for
    the coordinate axis ``a`` least aligned with ``n`` (deterministic)."""
    ax = abs(nx)
    ay = abs(ny)
    az = abs(nz)
    if ax <= ay and ax <= az:
        a0, a1, a2 = 1.0, 0.0, 0.0
    elif ay <= az:
        a0, a1, a2 = 0.0, 1.0, 0.0
    else:
        a0, a1, a2 = 0.0, 0.0, 1.0
    ux = ny * a2 - nz * a1
    uy = nz * a0 - nx * a2
    uz = nx * a1 - ny * a0
    ln = math.sqrt(ux * ux + uy * uy + uz * uz)
    ux /= ln
    uy /= ln
    uz /= ln
    vx = ny * uz - nz * uy
    vy = nz * ux - nx * uz
    vz = nx * uy - ny * ux
    fr = np.empty((3, 3))
    fr[0, 0], fr[0, 1], fr[0, 2] = ux, uy, uz
    fr[1, 0], fr[1, 1], fr[1, 2] = vx, vy, vz
    fr[2, 0], fr[2, 1], fr[2, 2] = nx, ny, nz
    return fr


@njit
def face_axes(frame, face):
    """(3, 3) rows ``right, up, forward`` of hemicube face ``face`` (0 top, 1..4 sides)."""
    ax = np.empty((3, 3))
    if face == 0:
        for k in range(3):
            ax[0, k] = frame[0, k]
            ax[1, k] = frame[1, k]
            ax[2, k] = frame[2, k]
        return ax
    # sides: forward +u, -u, +v, -v; up n; right = up x forward
    s = 1.0 if (face == 1 or face == 3) else -1.0
    a = 0 if face <= 2 else 1
    for k in range(3):
        ax[2, k] = s * frame[a, k]
        ax[1, k] = frame[2, k]
    ax[0, 0] = ax[1, 1] * ax[2, 2] - ax[1, 2] * ax[2, 1]
    ax[0, 1] = ax[1, 2] * ax[2, 0] - ax[1, 0] * ax[2, 2]
    ax[0, 2] = ax[1, 0] * ax[2, 1] - ax[1, 1] * ax[2, 0]
    return ax


@njit
def _render_band(cx, cy, cz, ax, row0, row1, col_res, t_v0, t_e1, t_e2, t_face, near, ids, depth,
                 cons_z, cons_f, face):
    """Rasterise every triangle into rows [row0, row1) of one face: the item
    buffer at pixel centres, and the conservative coverage (see
    :func:`render_hemicube`)."""
    R = col_res
    h = 2.0 / R
    # clip buffers: camera-space polygon, at most 4 corners after one plane
    px = np.empty(4)
    py = np.empty(4)
    pz = np.empty(4)
    sx = np.empty(4)
    sy = np.empty(4)
    cxv = np.empty(3)
    cyv = np.empty(3)
    czv = np.empty(3)
    y_lo = -1.0 + row0 * h
    y_hi = -1.0 + row1 * h
    for t in range(t_v0.shape[0]):
        # corners in camera coordinates (x right, y up, z forward)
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
        # plane of the triangle in camera space: N . p = D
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
        # Sutherland-Hodgman against z >= near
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
        if xmax < -1.0 or xmin > 1.0 or ymax < y_lo or ymin > y_hi:
            continue
        area = 0.0
        for k in range(n_out):
            k2 = (k + 1) % n_out
            area += sx[k] * sy[k2] - sx[k2] * sy[k]
        if area == 0.0:
            continue
        sgn = 1.0 if area > 0.0 else -1.0
        # pixel ranges whose centres may fall inside
        j0 = max(0, int(math.floor((xmin + 1.0) / h - 0.5)))
        j1 = min(R - 1, int(math.ceil((xmax + 1.0) / h - 0.5)))
        i0 = max(row0, int(math.floor((ymin + 1.0) / h - 0.5)))
        i1 = min(row1 - 1, int(math.ceil((ymax + 1.0) / h - 0.5)))
        fid = t_face[t]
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
                if z >= near and z < depth[face, i, j]:
                    depth[face, i, j] = z
                    ids[face, i, j] = fid
        # conservative coverage: every pixel whose square meets the polygon
        zmin = np.inf
        for k in range(n_out):
            zmin = min(zmin, pz[k])
        j0 = max(0, int(math.floor((xmin + 1.0) / h)))
        j1 = min(R - 1, int(math.floor((xmax + 1.0) / h)))
        i0 = max(row0, int(math.floor((ymin + 1.0) / h)))
        i1 = min(row1 - 1, int(math.floor((ymax + 1.0) / h)))
        half = 0.5 * h
        for i in range(i0, i1 + 1):
            yc = -1.0 + (i + 0.5) * h
            for j in range(j0, j1 + 1):
                xc = -1.0 + (j + 0.5) * h
                meets = True
                for k in range(n_out):
                    k2 = (k + 1) % n_out
                    a = sx[k2] - sx[k]
                    b = sy[k2] - sy[k]
                    e = (a * (yc - sy[k]) - b * (xc - sx[k])) * sgn
                    # the largest value of the edge function over the square
                    if e + half * (abs(a) + abs(b)) * (1.0 + 1e-9) < 0.0:
                        meets = False
                        break
                if not meets:
                    continue
                # a lower bound of the depth of the triangle inside the pixel:
                # its nearest corner, or (1/z is affine on its plane) the
                # plane's depth at the nearest pixel corner when all four hit it
                lb = zmin
                zc = np.inf
                ok = True
                for q in range(4):
                    xq = xc - half if q & 1 else xc + half
                    yq = yc - half if q & 2 else yc + half
                    den = Nx * xq + Ny * yq + Nz
                    zq = D / den if den != 0.0 else -1.0
                    if not (zq > 0.0):
                        ok = False
                        break
                    zc = min(zc, zq)
                if ok:
                    lb = max(lb, zc * (1.0 - 1e-9))
                # keep the two nearest distinct faces
                f1 = cons_f[face, i, j, 0]
                if fid == f1:
                    if lb < cons_z[face, i, j, 0]:
                        cons_z[face, i, j, 0] = lb
                elif lb < cons_z[face, i, j, 0]:
                    cons_z[face, i, j, 1] = cons_z[face, i, j, 0]
                    cons_f[face, i, j, 1] = f1
                    cons_z[face, i, j, 0] = lb
                    cons_f[face, i, j, 0] = fid
                elif fid == cons_f[face, i, j, 1]:
                    if lb < cons_z[face, i, j, 1]:
                        cons_z[face, i, j, 1] = lb
                elif lb < cons_z[face, i, j, 1]:
                    cons_z[face, i, j, 1] = lb
                    cons_f[face, i, j, 1] = fid


@pjit
def render_hemicubes(centres, normals, resolution, near, t_v0, t_e1, t_e2, t_face, ids, depth, cons_z, cons_f):
    """Render the item buffers of ``K`` hemicubes, hemicube ``k`` at
    ``centres[k]`` looking along unit ``normals[k]``, in one parallel region.

    ``ids (K, 5, R, R) int32`` and ``depth (K, 5, R, R) float64`` are
    overwritten (``-1`` / ``inf`` where nothing is seen; the lower halves of
    the side faces stay empty).  ``cons_z (K, 5, R, R, 2)``, ``cons_f (K, 5,
    R, R, 2) int32``: the conservative coverage, the two faces with the
    smallest lower bound of depth among the triangles whose projection meets
    the pixel's square (conservative rasterisation), nearest first (``inf`` /
    ``-1`` if none).  ``t_v0, t_e1, t_e2`` are the triangles (corner and
    edges, as in the BSP arrays), ``t_face`` their face ids.  ``R`` even.
    """
    R = resolution
    K = centres.shape[0]
    band = (R + HC_TASKS - 1) // HC_TASKS
    half = R // 2
    band_s = (R - half + HC_TASKS - 1) // HC_TASKS
    for task in prange(K * 5 * HC_TASKS):
        k = task // (5 * HC_TASKS)
        face = (task // HC_TASKS) % 5
        b = task % HC_TASKS
        # each task clears the rows it renders (and, on a side face, the
        # matching rows of the lower half, which stay empty): no two tasks
        # write the same pixel
        row0 = b * band
        row1 = min(R, row0 + band)
        l0 = 0
        l1 = 0
        if face > 0:
            row0 = half + b * band_s
            row1 = min(R, row0 + band_s)
            l0 = b * band_s
            l1 = min(half, l0 + band_s)
        for rng_ in range(2):
            c0 = row0 if rng_ == 0 else l0
            c1 = row1 if rng_ == 0 else l1
            for i in range(c0, c1):
                for j in range(R):
                    ids[k, face, i, j] = -1
                    depth[k, face, i, j] = np.inf
                    for q in range(2):
                        cons_z[k, face, i, j, q] = np.inf
                        cons_f[k, face, i, j, q] = -1
        if row0 >= row1:
            continue
        frame = hemicube_frame(normals[k, 0], normals[k, 1], normals[k, 2])
        ax = face_axes(frame, face)
        _render_band(centres[k, 0], centres[k, 1], centres[k, 2], ax, row0, row1, R, t_v0, t_e1, t_e2, t_face,
                     near, ids[k], depth[k], cons_z[k], cons_f[k], face)


@njit
def project_direction(frame, dx, dy, dz, resolution):
    """Hemicube face and pixel ``(face, i, j, x, y, z)`` of direction ``d`` (any
    length, ``d . n > 0``); ``x, y`` are the face coordinates in [-1, 1], ``z``
    the camera depth of the point ``c + d`` (as in the z-buffer)."""
    au = frame[0, 0] * dx + frame[0, 1] * dy + frame[0, 2] * dz
    av = frame[1, 0] * dx + frame[1, 1] * dy + frame[1, 2] * dz
    an = frame[2, 0] * dx + frame[2, 1] * dy + frame[2, 2] * dz
    bu = abs(au)
    bv = abs(av)
    if an >= bu and an >= bv:
        face = 0
        z = an
        x = au / an
        y = av / an
    elif bu >= bv:
        face = 1 if au > 0.0 else 2
        z = bu
        # right = up x forward = n x (+-u) = +-v
        x = (av if au > 0.0 else -av) / bu
        y = an / bu
    else:
        face = 3 if av > 0.0 else 4
        z = bv
        # n x (+-v) = -+u
        x = (-au if av > 0.0 else au) / bv
        y = an / bv
    R = resolution
    j = int(math.floor((x + 1.0) * 0.5 * R))
    i = int(math.floor((y + 1.0) * 0.5 * R))
    j = min(max(j, 0), R - 1)
    i = min(max(i, 0), R - 1)
    return face, i, j, x, y, z


@njit
def classify_vertex(ids, depth, cons_z, cons_f, frame, dx, dy, dz, resolution, vf_start, vf_stop, vf_faces,
                    pf_start, pf_stop, pf_faces, v, vis_radius, inv_radius):
    """§4.1 pre-test of vertex ``v`` seen along ``d`` from the hemicube centre.

    The vertex's own polygons are ``vf_faces[vf_start[v]:vf_stop[v]]`` (the
    faces of its elements, on which its sample point lies); its point's
    polygons ``pf_faces[pf_start[v]:pf_stop[v]]`` are every face touching the
    point (also across creases and meshes).  ``HC_VISIBLE`` if every pixel
    within ``vis_radius`` (Chebyshev) of the vertex's pixel holds an own
    polygon (resolution-dependent: an occluder may slip between pixel
    centres); with ``vis_radius < 0`` (the default rule) instead when the
    conservative coverage of the vertex's pixel shows no face but its own
    reaching nearer than the vertex: exact, since an occluder of the segment
    meets the pixel's square nearer than the vertex; ``HC_INVISIBLE`` if every pixel
    within ``inv_radius`` holds one and the same other polygon, nearer than
    the vertex by ``OCCLUDER_MARGIN`` of its distance; else ``HC_AMBIGUOUS``
    (a ray decides).  The "invisible" answer is exact for convex planar
    faces: a convex polygon covering the pixel centres around the vertex's
    pixel covers their hull, which holds the vertex's direction, and its depth
    there (``1/z`` is affine on a plane) is at most the largest of theirs.  A neighbourhood reaching past the face's rendered window is
    ambiguous.  The thesis' rule is ``vis_radius = 0, inv_radius = 1``
    without the depth condition.
    """
    face, i, j, x, y, zv = project_direction(frame, dx, dy, dz, resolution)
    g0 = pf_start[v]
    g1 = pf_stop[v]
    R = resolution
    f0 = vf_start[v]
    f1 = vf_stop[v]
    margin = OCCLUDER_MARGIN * math.sqrt(dx * dx + dy * dy + dz * dz)
    blocker = -1
    if vis_radius < 0:
        # exact: no face but the vertex's own may reach nearer than the vertex
        z1 = cons_z[face, i, j, 0]
        if z1 >= zv + margin:
            return HC_VISIBLE
        f_1 = cons_f[face, i, j, 0]
        own1 = False
        for q in range(f0, f1):
            if vf_faces[q] == f_1:
                own1 = True
        if own1:
            z2 = cons_z[face, i, j, 1]
            if z2 >= zv + margin:
                return HC_VISIBLE
    r = max(vis_radius, inv_radius)
    i_lo = R // 2 if face > 0 else 0
    if i - r < i_lo or i + r > R - 1 or j - r < 0 or j + r > R - 1:
        return HC_AMBIGUOUS
    all_vis = vis_radius >= 0
    any_inv = False
    for di in range(-r, r + 1):
        for dj in range(-r, r + 1):
            pid = ids[face, i + di, j + dj]
            own = False
            for q in range(f0, f1):
                if vf_faces[q] == pid:
                    own = True
                    break
            near_own = own
            if not near_own:
                for q in range(g0, g1):
                    if pf_faces[q] == pid:
                        near_own = True
                        break
            ci = abs(di)
            cj = abs(dj)
            cheb = ci if ci > cj else cj
            if all_vis and cheb <= vis_radius and not own:
                all_vis = False
            if cheb <= inv_radius and not any_inv:
                # one other face, nearer than the vertex, at every pixel
                if blocker < 0:
                    blocker = pid
                if near_own or pid < 0 or pid != blocker or not (depth[face, i + di, j + dj] < zv - margin):
                    any_inv = True
    if all_vis:
        return HC_VISIBLE
    if not any_inv:
        return HC_INVISIBLE
    return HC_AMBIGUOUS
