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
from .bsp import ray_triangle_packed

#: row bands per hemicube face (parallel work items: 5 x HC_TASKS)
HC_TASKS = 8

#: pre-test answers
HC_VISIBLE = 1
HC_INVISIBLE = 0
HC_AMBIGUOUS = -1

#: the pre-test's candidate list of a pixel is complete for a vertex when its
#: next entry lies this much beyond the vertex (relative to its depth): more
#: than the rounding of the depths compared
OCCLUDER_MARGIN = 1e-6

#: triangles in a pixel's conservative-coverage list (render_item_buffers)
PRETEST_CANDIDATES = 4

#: a candidate's hit proves "invisible" only if the ray meets its plane at an
#: angle whose sine is at least this: the BSP walk finds every such hit
#: (tests/test_bsp.py checks down to 1e-6); grazing hits are left to the ray
PRETEST_MIN_SIN = 1e-4


@njit
def _blocks(cx, cy, cz, dx, dy, dz, t_lo, t_hi, tri_data, k):
    """Does triangle ``k`` block the segment, by the ray's own test, at a
    non-grazing angle (see PRETEST_MIN_SIN)?"""
    t = ray_triangle_packed(cx, cy, cz, dx, dy, dz, tri_data, k)
    if not (t > t_lo and t < t_hi):
        return False
    ax, ay, az = tri_data[k, 3], tri_data[k, 4], tri_data[k, 5]
    bx, by, bz = tri_data[k, 6], tri_data[k, 7], tri_data[k, 8]
    nx = ay * bz - az * by
    ny = az * bx - ax * bz
    nz = ax * by - ay * bx
    dn = nx * dx + ny * dy + nz * dz
    return dn * dn >= PRETEST_MIN_SIN * PRETEST_MIN_SIN * (nx * nx + ny * ny + nz * nz) * (dx * dx + dy * dy + dz * dz)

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
                 cons_z, cons_f, face, tri, want_tri):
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
        # (a pixel's slack: the conservative coverage below must see
        # triangles that only touch the band or the face's border)
        if xmax < -1.0 - h or xmin > 1.0 + h or ymax < y_lo - h or ymin > y_hi + h:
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
                    if want_tri:
                        tri[face, i, j] = t
        # conservative coverage: every pixel whose square meets the polygon
        zmin = np.inf
        for k in range(n_out):
            zmin = min(zmin, pz[k])
        # one pixel more on every side: a direction on a pixel's (or the
        # face's) border may be assigned to either side by rounding
        j0 = max(0, int(math.floor((xmin + 1.0) / h)) - 1)
        j1 = min(R - 1, int(math.floor((xmax + 1.0) / h)) + 1)
        i0 = max(row0, int(math.floor((ymin + 1.0) / h)) - 1)
        i1 = min(row1 - 1, int(math.floor((ymax + 1.0) / h)) + 1)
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
                    if e + half * (abs(a) + abs(b)) * (1.0 + 1e-6) < 0.0:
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
                # keep the nearest entries, sorted by lb: distinct faces
                # (render_hemicubes) or triangles (render_item_buffers)
                key = t if want_tri else fid
                K = cons_z.shape[3]
                if not want_tri:
                    pos = -1
                    for q in range(K):
                        if cons_f[face, i, j, q] == key:
                            pos = q
                            break
                    if pos >= 0:
                        if not (lb < cons_z[face, i, j, pos]):
                            continue
                        for q in range(pos, K - 1):
                            cons_z[face, i, j, q] = cons_z[face, i, j, q + 1]
                            cons_f[face, i, j, q] = cons_f[face, i, j, q + 1]
                        cons_z[face, i, j, K - 1] = np.inf
                        cons_f[face, i, j, K - 1] = -1
                if lb < cons_z[face, i, j, K - 1]:
                    q = K - 1
                    while q > 0 and lb < cons_z[face, i, j, q - 1]:
                        cons_z[face, i, j, q] = cons_z[face, i, j, q - 1]
                        cons_f[face, i, j, q] = cons_f[face, i, j, q - 1]
                        q -= 1
                    cons_z[face, i, j, q] = lb
                    cons_f[face, i, j, q] = key


@njit
def _render_task(task, centres, normals, R, near, t_v0, t_e1, t_e2, t_face, ids, depth, cons_z, cons_f, tri, want_tri):
    """One work item of :func:`render_hemicubes`: a row band of one face."""
    band = (R + HC_TASKS - 1) // HC_TASKS
    half = R // 2
    band_s = (R - half + HC_TASKS - 1) // HC_TASKS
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
                if want_tri:
                    tri[k, face, i, j] = -1
                depth[k, face, i, j] = np.inf
                for q in range(cons_z.shape[4]):
                    cons_z[k, face, i, j, q] = np.inf
                    cons_f[k, face, i, j, q] = -1
    if row0 >= row1:
        return
    frame = hemicube_frame(normals[k, 0], normals[k, 1], normals[k, 2])
    ax = face_axes(frame, face)
    _render_band(centres[k, 0], centres[k, 1], centres[k, 2], ax, row0, row1, R, t_v0, t_e1, t_e2, t_face,
                 near, ids[k], depth[k], cons_z[k], cons_f[k], face, tri[k], want_tri)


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
    for task in prange(centres.shape[0] * 5 * HC_TASKS):
        _render_task(task, centres, normals, resolution, near, t_v0, t_e1, t_e2, t_face, ids, depth, cons_z, cons_f,
                     ids, False)


@pjit
def render_item_buffers(centres, normals, resolution, near, t_v0, t_e1, t_e2, t_face, ids, tri, depth, cons_z,
                        cons_f):
    """:func:`render_hemicubes` for the pre-test: also writes ``tri (K, 5, R, R)
    int32``, the index (row of ``t_v0``) of the nearest triangle at each pixel
    centre (``-1`` for none), and the conservative coverage ``cons_z, cons_f
    (K, 5, R, R, C)`` lists *triangles* (indices, not faces): the ``C``
    triangles with the smallest lower bound of depth among those whose
    projection meets the pixel's square, nearest first.  These are the
    candidate occluders of :func:`classify_vertex`."""
    for task in prange(centres.shape[0] * 5 * HC_TASKS):
        _render_task(task, centres, normals, resolution, near, t_v0, t_e1, t_e2, t_face, ids, depth, cons_z, cons_f,
                     tri, True)


@njit
def project_direction(frames, h, dx, dy, dz, resolution):
    """Hemicube face and pixel ``(face, i, j, x, y, z)`` of direction ``d`` (any
    length, ``d . n > 0``) in hemicube ``h`` (``frames (K, 3, 3)``, each a
    :func:`hemicube_frame`); ``x, y`` are the face coordinates in [-1, 1],
    ``z`` the camera depth of the point ``c + d`` (as in the z-buffer)."""
    au = frames[h, 0, 0] * dx + frames[h, 0, 1] * dy + frames[h, 0, 2] * dz
    av = frames[h, 1, 0] * dx + frames[h, 1, 1] * dy + frames[h, 1, 2] * dz
    an = frames[h, 2, 0] * dx + frames[h, 2, 1] * dy + frames[h, 2, 2] * dz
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


# inlined (numba IR) into the receive loops: 1.45 times faster look-ups than a call
@njit(inline="always")
def classify_vertex(h, ids, tri, cons_z, cons_f, frames, cx, cy, cz, dx, dy, dz, t_lo, t_hi, resolution,
                    vf_start, vf_stop, vf_faces, v, vis_radius, inv_radius, tri_data):
    """§4.1 pre-test of vertex ``v`` at ``c + d`` seen from hemicube ``h``
    (centre ``c``, ``frames[h]`` its :func:`hemicube_frame`), for the segment
    ``c + t d``, ``t_lo < t < t_hi`` that the ray would test.

    ``ids, tri, cons_z, cons_f`` are the buffers of :func:`render_item_buffers`
    with the leading hemicube axis (indexed here, never sliced: a view per
    look-up costs an atomic reference count shared by all threads).  The
    vertex's own polygons are ``vf_faces[vf_start[v]:vf_stop[v]]`` (the faces
    of its elements).

    Every answer is one the ray would give: the tests use the ray's own
    Möller–Trumbore test (:func:`radiosity_usd.kernels.bsp.ray_triangle_packed`
    on ``tri_data``, the BSP's packed triangles) on the ray's segment:

    * with ``vis_radius < 0`` (the default rule), the candidates of the
      vertex's pixel, the triangles whose projection meets its square nearest
      first, are tested in order: one that blocks the segment gives
      ``HC_INVISIBLE`` (a real hit, so the ray finds one too; hit at a
      grazing angle, below ``PRETEST_MIN_SIN``, ``HC_AMBIGUOUS``); reaching an
      entry beyond the vertex (by ``OCCLUDER_MARGIN`` of its depth), or
      the end of a list that is not full, gives ``HC_VISIBLE``: a triangle
      blocking the segment meets the pixel's square nearer than the vertex,
      so it would have been listed before that entry.  A full list of
      misses falls through to the next rule.
    * with ``vis_radius = r >= 0``, the thesis' item-buffer rule: an own
      polygon in every pixel within Chebyshev radius ``r`` gives
      ``HC_VISIBLE`` (resolution-dependent: an occluder may slip between
      pixel centres; a test shows it).
    * then the nearest triangles at the pixel centres within ``inv_radius``
      of the vertex's pixel (the thesis' 8 neighbours) are tested; a hit
      gives ``HC_INVISIBLE``.  (The thesis calls the vertex invisible when
      no pixel around it holds its polygon; that guess is replaced by this
      check.)
    * ``HC_AMBIGUOUS`` otherwise: a ray decides.
    """
    face, i, j, x, y, zv = project_direction(frames, h, dx, dy, dz, resolution)
    R = resolution
    f0 = vf_start[v]
    f1 = vf_stop[v]
    if vis_radius < 0:
        # exact: every triangle that could block the segment meets the pixel's
        # square nearer than the vertex; test those the list holds
        z_beyond = zv * (1.0 + OCCLUDER_MARGIN)
        for q in range(cons_z.shape[4]):
            if cons_z[h, face, i, j, q] >= z_beyond:
                return HC_VISIBLE  # the rest lie beyond the vertex (or none)
            k = cons_f[h, face, i, j, q]
            t = ray_triangle_packed(cx, cy, cz, dx, dy, dz, tri_data, k)
            if t > t_lo and t < t_hi:
                # a real hit: invisible, unless too grazing to be sure the ray sees it
                if _blocks(cx, cy, cz, dx, dy, dz, t_lo, t_hi, tri_data, k):
                    return HC_INVISIBLE
                return HC_AMBIGUOUS
    else:
        r = vis_radius
        i_lo = R // 2 if face > 0 else 0
        if i - r >= i_lo and i + r <= R - 1 and j - r >= 0 and j + r <= R - 1:
            all_vis = True
            for di in range(-r, r + 1):
                for dj in range(-r, r + 1):
                    pid = ids[h, face, i + di, j + dj]
                    own = False
                    for q in range(f0, f1):
                        if vf_faces[q] == pid:
                            own = True
                            break
                    if not own:
                        all_vis = False
            if all_vis:
                return HC_VISIBLE
    # candidate occluders: the nearest triangles around the vertex's pixel,
    # the pixel itself first; each distinct one tested once
    r = inv_radius
    i_lo = R // 2 if face > 0 else 0
    last = -1
    for ring in range(r + 1):
        for di in range(-ring, ring + 1):
            ii = i + di
            if ii < i_lo or ii > R - 1:
                continue
            for dj in range(-ring, ring + 1):
                if abs(di) != ring and abs(dj) != ring:
                    continue
                jj = j + dj
                if jj < 0 or jj > R - 1:
                    continue
                k = tri[h, face, ii, jj]
                if k < 0 or k == last:
                    continue
                last = k
                if _blocks(cx, cy, cz, dx, dy, dz, t_lo, t_hi, tri_data, k):
                    return HC_INVISIBLE
    return HC_AMBIGUOUS
