"""Polygon helpers on plain numpy arrays: Newell normals, areas, triangulation.

Shapes and units:

* ``points`` : ``(n, 3) float64`` positions (any length unit; areas come out in
  that unit squared);
* polygons of a mesh are in CSR form: ``face_offsets`` ``(F + 1,) int`` and
  ``face_vertices`` ``(face_offsets[-1],) int`` indices into ``points``;
* triangles are ``(T, 3) int32``, wound like the polygon they come from (their
  right-hand normals agree with the polygon's Newell normal).

Triangulation: triangles and convex polygons are fanned (vectorised over all
faces of a mesh); a quad with one reflex corner is fanned from that corner; any
other non-convex polygon is ear-clipped in the plane it projects onto best
(the axis plane most perpendicular to its Newell normal), which handles
collinear and repeated vertices.  Every polygon of ``n`` vertices gives exactly
``n - 2`` triangles whose areas sum to the polygon's area (some may have zero
area when the polygon has collinear vertices).
"""

from __future__ import annotations

import numpy as np

#: A corner is reflex when sin(turning angle) < -COLLINEAR_TOL (a scale-free
#: measure); corners within the tolerance count as straight (collinear).
COLLINEAR_TOL = 1e-9


# --------------------------------------------------------------- single polygons
def newell_vectors(polygons: np.ndarray) -> np.ndarray:
    """(f, 3) raw Newell vectors (twice the area vectors, right-hand rule) of (f, k, 3)
    polygons of k corners each; robust for slightly non-planar polygons."""
    f = np.asarray(polygons, dtype=np.float64)
    return np.cross(f, np.roll(f, -1, axis=1)).sum(axis=1)


def newell_normal(points: np.ndarray, *, normalize: bool = True) -> np.ndarray:
    """Newell's normal of a polygon (Newell 1972; Sutherland et al. 1974).

    points : (n, 3) float64, vertices in order.
    Returns (3,) float64: the unit normal (right-hand rule) or, with
    ``normalize=False``, the raw Newell vector whose length is twice the
    polygon's area.  A degenerate polygon gives the zero vector.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must have shape (n, 3), got {p.shape}")
    if p.shape[0] < 3:
        return np.zeros(3)
    # relative to the centroid, so far-from-origin polygons keep their precision
    q = p - p.mean(axis=0)
    n = np.cross(q, np.roll(q, -1, axis=0)).sum(axis=0)
    if not normalize:
        return n
    length = float(np.linalg.norm(n))
    return n / length if length > 0.0 else np.zeros(3)


def polygon_area(points: np.ndarray) -> float:
    """Area of a planar polygon (the length of its vector area for a non-planar one)."""
    return 0.5 * float(np.linalg.norm(newell_normal(points, normalize=False)))


def is_convex_polygon(points: np.ndarray) -> bool:
    """True when no corner turns against the polygon's Newell normal (collinear corners allowed)."""
    p = np.asarray(points, dtype=np.float64)
    n = newell_normal(p, normalize=False)
    if p.shape[0] <= 3:
        return True
    return not bool(np.any(_reflex_corners(p[None, :, :], n[None, :])[0]))


def triangulate_polygon(points: np.ndarray) -> np.ndarray:
    """Triangulate one simple polygon.

    points : (n, 3) float64, vertices in order (planar or nearly so).
    Returns (n - 2, 3) int32 local vertex indices, wound like the polygon.
    Convex polygons are fanned from vertex 0; others are ear-clipped in the
    polygon's best projection plane.  Fewer than 3 vertices give (0, 3).
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must have shape (n, 3), got {p.shape}")
    n = p.shape[0]
    if n < 3:
        return np.zeros((0, 3), dtype=np.int32)
    if n == 3:
        return np.array([[0, 1, 2]], dtype=np.int32)
    normal = newell_normal(p, normalize=False)
    reflex = _reflex_corners(p[None, :, :], normal[None, :])[0]
    if not reflex.any():
        return _fan(n, 0)
    if n == 4 and reflex.sum() == 1:
        # a dart: the diagonal from the reflex corner lies inside
        return _fan(n, int(np.argmax(reflex)))
    return _ear_clip(p, normal)


def _fan(n: int, root: int) -> np.ndarray:
    j = np.arange(n - 2)
    return ((np.stack([np.zeros_like(j), j + 1, j + 2], axis=1) + root) % n).astype(np.int32)


def _project_ccw(p: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """2D coordinates in the axis plane most perpendicular to ``normal``, counter-clockwise."""
    k = int(np.argmax(np.abs(normal)))
    i, j = (k + 1) % 3, (k + 2) % 3  # (e_i x e_j) = e_k
    uv = p[:, [i, j]] - p[:, [i, j]].mean(axis=0)
    if normal[k] < 0.0:
        uv[:, 0] = -uv[:, 0]
    return uv


def _ear_clip(p: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """Ear clipping (Meisters 1975) in 2D; O(n^2) with numpy point-in-triangle tests."""
    n = p.shape[0]
    if not np.any(normal):
        return _fan(n, 0)  # fully degenerate (all collinear): every fan has zero area
    uv = _project_ccw(p, normal)
    scale = float(np.ptp(uv, axis=0).max()) or 1.0
    eps_area = COLLINEAR_TOL * scale * scale
    eps_len2 = (COLLINEAR_TOL * scale) ** 2
    rem = list(range(n))
    tris: list[tuple[int, int, int]] = []
    start = 0
    while len(rem) > 3:
        m = len(rem)
        r = np.asarray(rem)
        a_all = uv[np.roll(r, 1)]
        b_all = uv[r]
        c_all = uv[np.roll(r, -1)]
        cross = _cross2(b_all - a_all, c_all - b_all)
        chosen = -1
        # 1) a strictly convex corner whose triangle holds no other remaining vertex
        for step in range(m):
            t = (start + step) % m
            if cross[t] > eps_area and _is_ear(uv, r, t, eps_area, eps_len2):
                chosen = t
                break
        if chosen < 0:
            # 2) a straight or zero-angle corner: clipping it removes no area
            flat = np.flatnonzero(np.abs(cross) <= eps_area)
            if flat.size:
                chosen = int(flat[0])
        if chosen < 0:
            # 3) numerically hopeless (self-intersecting input): the most convex corner
            chosen = int(np.argmax(cross))
        tris.append((int(r[(chosen - 1) % m]), int(r[chosen]), int(r[(chosen + 1) % m])))
        del rem[chosen]
        start = max(chosen - 1, 0)
    tris.append((rem[0], rem[1], rem[2]))
    return np.asarray(tris, dtype=np.int32)


def _cross2(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _is_ear(uv: np.ndarray, r: np.ndarray, t: int, eps_area: float, eps_len2: float) -> bool:
    """No remaining vertex (other than copies of the corners) inside or on triangle (t-1, t, t+1)."""
    m = r.shape[0]
    a, b, c = uv[r[(t - 1) % m]], uv[r[t]], uv[r[(t + 1) % m]]
    others = np.ones(m, dtype=bool)
    others[[(t - 1) % m, t, (t + 1) % m]] = False
    q = uv[r[others]]
    if q.shape[0] == 0:
        return True
    # vertices coinciding with a corner (a polygon touching itself) do not block the ear
    near = np.zeros(q.shape[0], dtype=bool)
    for corner in (a, b, c):
        near |= ((q - corner) ** 2).sum(axis=1) <= eps_len2
    q = q[~near]
    if q.shape[0] == 0:
        return True
    d1 = _cross2(b - a, q - a)
    d2 = _cross2(c - b, q - b)
    d3 = _cross2(a - c, q - c)
    inside = (d1 >= -eps_area) & (d2 >= -eps_area) & (d3 >= -eps_area)
    return not bool(inside.any())


def _reflex_corners(p: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """(G, k) bool: corners of G k-gons ``p`` (G, k, 3) that turn against ``normal`` (G, 3)."""
    e_in = p - np.roll(p, 1, axis=1)
    e_out = np.roll(p, -1, axis=1) - p
    turn = np.einsum("gkc,gc->gk", np.cross(e_in, e_out), normal)
    scale = np.linalg.norm(e_in, axis=2) * np.linalg.norm(e_out, axis=2) * np.linalg.norm(normal, axis=1)[:, None]
    return turn < -COLLINEAR_TOL * scale


# ------------------------------------------------------------------ whole meshes
def face_vector_areas(points: np.ndarray, face_offsets: np.ndarray, face_vertices: np.ndarray) -> np.ndarray:
    """(F, 3) float64 vector area (unit normal times area) of every CSR polygon."""
    p = np.asarray(points, dtype=np.float64)
    off = np.asarray(face_offsets, dtype=np.int64)
    fv = np.asarray(face_vertices, dtype=np.int64)
    counts = np.diff(off)
    F = counts.shape[0]
    out = np.zeros((F, 3))
    if fv.size == 0:
        return out
    face_of = np.repeat(np.arange(F), counts)
    pos = np.arange(fv.shape[0])
    nxt = np.where(pos + 1 == off[face_of + 1], off[face_of], pos + 1)
    first = p[fv[off[face_of]]]
    # relative to each face's first vertex, for precision far from the origin
    c = np.cross(p[fv] - first, p[fv[nxt]] - first)
    for axis in range(3):
        out[:, axis] = np.bincount(face_of, weights=c[:, axis], minlength=F)
    return 0.5 * out


def face_areas(points: np.ndarray, face_offsets: np.ndarray, face_vertices: np.ndarray) -> np.ndarray:
    """(F,) float64 area of every CSR polygon."""
    return np.linalg.norm(face_vector_areas(points, face_offsets, face_vertices), axis=1)


def face_normals(points: np.ndarray, face_offsets: np.ndarray, face_vertices: np.ndarray) -> np.ndarray:
    """(F, 3) float64 unit Newell normals (zero rows for degenerate faces)."""
    va = face_vector_areas(points, face_offsets, face_vertices)
    length = np.linalg.norm(va, axis=1, keepdims=True)
    return np.divide(va, length, out=np.zeros_like(va), where=length > 0)


def triangle_areas(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(T,) float64 area of every triangle."""
    p = np.asarray(points, dtype=np.float64)
    t = np.asarray(triangles)
    a, b, c = p[t[:, 0]], p[t[:, 1]], p[t[:, 2]]
    return 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)


def triangulate_faces(
    points: np.ndarray, face_offsets: np.ndarray, face_vertices: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Triangulate every CSR polygon of a mesh.

    Returns ``triangles`` (T, 3) int32 indices into ``points`` and
    ``triangle_face`` (T,) int32, with ``T = sum(max(count - 2, 0))``; the
    triangles of face ``f`` are contiguous and in face order.  Faces with fewer
    than 3 vertices give no triangles.
    """
    p = np.asarray(points, dtype=np.float64)
    off = np.asarray(face_offsets, dtype=np.int64)
    fv = np.asarray(face_vertices, dtype=np.int64)
    counts = np.diff(off)
    F = counts.shape[0]
    nt = np.maximum(counts - 2, 0)
    tri_off = np.zeros(F + 1, dtype=np.int64)
    np.cumsum(nt, out=tri_off[1:])
    T = int(tri_off[-1])
    if T == 0:
        return np.zeros((0, 3), dtype=np.int32), np.zeros(0, dtype=np.int32)

    # fan root per face: 0, or the reflex corner of a dart quad; other non-convex faces are ear-clipped
    root = np.zeros(F, dtype=np.int64)
    ear_faces: list[np.ndarray] = []
    for k in np.unique(counts[counts >= 4]):
        faces = np.flatnonzero(counts == k)
        idx = off[faces][:, None] + np.arange(k)[None, :]
        poly = p[fv[idx]]  # (G, k, 3)
        first = poly[:, :1, :]
        q = poly - first
        normal = np.cross(q, np.roll(q, -1, axis=1)).sum(axis=1)
        reflex = _reflex_corners(poly, normal)
        n_reflex = reflex.sum(axis=1)
        if k == 4:
            dart = n_reflex == 1
            root[faces[dart]] = np.argmax(reflex[dart], axis=1)
            ear_faces.append(faces[n_reflex > 1])
        else:
            ear_faces.append(faces[n_reflex > 0])

    tri_face = np.repeat(np.arange(F), nt)
    j = np.arange(T) - tri_off[tri_face]
    k = counts[tri_face]
    base = off[tri_face]
    r = root[tri_face]
    tris = np.stack(
        [fv[base + r % k], fv[base + (r + j + 1) % k], fv[base + (r + j + 2) % k]],
        axis=1,
    )
    # non-convex n-gons (rare): one Python-level ear clip each
    for faces in ear_faces:
        for f in faces:
            verts = fv[off[f] : off[f + 1]]
            local = triangulate_polygon(p[verts])
            tris[tri_off[f] : tri_off[f + 1]] = verts[local]
    return np.ascontiguousarray(tris, dtype=np.int32), tri_face.astype(np.int32)


def face_quality(
    points: np.ndarray, face_offsets: np.ndarray, face_vertices: np.ndarray,
    triangles: np.ndarray, triangle_face: np.ndarray, *, rel_tol: float = 1e-12,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per face: (zero_area, non_planar, self_intersecting) boolean masks.

    * zero_area: its triangles' total area is at most ``rel_tol`` times the
      square of the face's largest extent (collapsed or collinear points);
    * non_planar: a vertex lies farther than 1e-6 of the face's extent from the
      plane through its centroid with the Newell normal (the triangulation
      splits it into planar triangles);
    * self_intersecting: the triangles cover more area than the polygon
      encloses (a bow-tie, or a polygon folding over itself).
    """
    p = np.asarray(points, np.float64)
    off = np.asarray(face_offsets, np.int64)
    fv = np.asarray(face_vertices, np.int64)
    F = off.shape[0] - 1
    counts = np.diff(off)
    face_of = np.repeat(np.arange(F), counts)
    q = p[fv]
    lo = np.full((F, 3), np.inf)
    hi = np.full((F, 3), -np.inf)
    np.minimum.at(lo, face_of, q)
    np.maximum.at(hi, face_of, q)
    extent = np.max(hi - lo, axis=1) if F else np.zeros(0)
    tri_area = np.zeros(F)
    if len(triangles):
        np.add.at(tri_area, np.asarray(triangle_face, np.int64), triangle_areas(p, np.asarray(triangles)))
    zero = tri_area <= rel_tol * extent * extent
    vec = face_vector_areas(p, off, fv)
    enclosed = np.linalg.norm(vec, axis=1)
    self_int = (~zero) & (tri_area > enclosed * (1.0 + 1e-6) + rel_tol * extent * extent)
    centroid = np.zeros((F, 3))
    np.add.at(centroid, face_of, q)
    centroid /= np.maximum(counts, 1)[:, None]
    normal = vec / np.where(enclosed > 0, enclosed, 1.0)[:, None]
    dist = np.abs(np.einsum("ij,ij->i", q - centroid[face_of], normal[face_of]))
    worst = np.zeros(F)
    np.maximum.at(worst, face_of, dist)
    non_planar = (~zero) & (enclosed > 0) & (counts > 3) & (worst > 1e-6 * extent)
    # a non-planar face's triangles always cover more than its projected (Newell) area
    self_int &= ~non_planar
    return zero, non_planar, self_int
