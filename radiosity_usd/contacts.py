"""Contact lines: the receiver mesh gets edges where a surface stands on another.

Where a block stands on a floor, its side faces meet the floor along their bottom
edges, inside the floor's faces.  Radiosity jumps there (a D0 discontinuity, Baum,
Mann, Smith & Winget 1991): the floor under the block is dark, the floor beside it
is lit.  A floor element that straddles the line is interpolated across the jump
and, when it shoots, shoots as if half dark, so the block's own bottom edge, which
sees mostly that element, comes out far too dark.

:func:`cut_contacts` cuts the elements of every receiving face along the *contact
segments* on it, once the mesh is refined to its maximum edge
(:func:`radiosity_usd.meshing.meshed_forest`; an element's pieces become its children in
the bisection forest, so the subsource trees keep their shape and a shot costs what it
did):

* a contact segment is a polygon edge of another face ``B`` (a surface or an
  occluder, not coplanar with the receiving face ``A``) whose two ends lie in
  ``A``'s plane, with ``B`` standing on ``A``'s front (some vertex of ``B`` in
  front of the plane; either side when ``A`` is double-sided);
* each element of ``A`` that a segment crosses is re-triangulated (constrained
  Delaunay of the element's edges and the pieces of the segments inside it,
  shapely/GEOS) so that the segments are edges; a point a segment puts on an
  element edge is one point for both elements of that edge (the elements of a
  neighbouring face get it too), so the result is conforming, and every input
  vertex stays a vertex.  The pieces can be thin (a line passing near a corner);
  bisection's angle bound holds only away from the lines;
* the triangles are then told apart by the segments' faces: a triangle with an
  edge on a segment lies behind ``B`` (``B``'s front normal points away from it)
  or in front of it.  Regions of coplanar triangles joined by edges that are not
  on segments share their status; a region with only "behind" evidence is
  *hidden* (under the block).  Hidden triangles take no light and shoot none
  (zero reflectance and emission in the mesh), and their vertices on the line are
  split from the lit ones, so each side interpolates its own limit.

Lengths are those of ``scene.points`` (metres).  New points get local (stage-unit)
coordinates by barycentric interpolation in the input triangle they lie in, so they
are exact under the prim's affine transform.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .geometry import face_normals
from .scene import FACE_KIND_OCCLUDER, FACE_KIND_SURFACE, Scene

#: distance tolerance, relative to the scene's bounding-box diagonal: a point this
#: close to a plane lies in it, this close to a vertex or an edge lies on it
CONTACT_TOL = 1e-7
#: |cos| of the angle between two faces' normals above which they count as coplanar
COPLANAR_COS = 1.0 - 1e-6


@dataclass
class ContactCut:
    """The scene's triangulation cut along contact lines.  ``points`` / ``local``
    start with the scene's own points (same ids); new points follow."""

    points: np.ndarray  # (P', 3) world metres
    local: np.ndarray  # (P', 3) stage units of the owning prim
    triangles: np.ndarray  # (T', 3) int64 into points, wound like their face
    triangle_face: np.ndarray  # (T',) int64
    triangle_hidden: np.ndarray  # (T',) bool: under a surface standing on the face
    triangle_source: np.ndarray  # (T',) int64 the input triangle each lies in


def _cross(a, b):
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _frame(n):
    """Two unit vectors spanning the plane of unit normal ``n`` (right-handed with it)."""
    a = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = _cross(n, a)
    e1 /= math.sqrt(float(e1 @ e1))
    return e1, _cross(n, e1)


def _face_edges(scene: Scene):
    """Every polygon edge: (face, a, b)."""
    off = scene.face_offsets.astype(np.int64)
    fv = scene.face_vertices.astype(np.int64)
    counts = np.diff(off)
    face = np.repeat(np.arange(scene.n_faces), counts)
    nxt = np.arange(fv.size) + 1
    last = off[1:] - 1
    nxt[last[counts > 0]] = off[:-1][counts > 0]
    return face, fv, fv[nxt]


def _edge_codes(tris):
    """(T, 3) int64 key of every triangle edge, the same for both of its triangles."""
    b = np.roll(tris, -1, axis=1)
    return np.minimum(tris, b) * (1 << 32) + np.maximum(tris, b)


def _none():
    z = np.zeros(0, np.int64)
    return z, np.zeros((0, 3)), np.zeros((0, 3)), z, np.zeros((0, 2), np.int64)


def _ranges(first, n):
    """The indices first[i], ..., first[i] + n[i] - 1 of every i, concatenated."""
    n = np.asarray(n, np.int64)
    return np.repeat(np.asarray(first, np.int64) - np.cumsum(n) + n, n) + np.arange(int(n.sum()))


def _face_rows(scene, faces):
    """(pair index, vertex id) of every vertex of ``faces`` (CSR rows expanded), with
    each face's first row and row count."""
    off = scene.face_offsets.astype(np.int64)
    cnt = off[faces + 1] - off[faces]
    row = np.repeat(np.arange(faces.size), cnt)
    return row, scene.face_vertices.astype(np.int64)[_ranges(off[faces], cnt)], np.cumsum(cnt) - cnt, cnt


def _side_extremes(scene, faces, n, d):
    """(max, min) over each polygon ``faces[k]`` of its vertices' heights above the plane
    n[k] . x = d[k]."""
    row, vid, first, cnt = _face_rows(scene, faces)
    h = np.einsum("ij,ij->i", scene.points[vid], n[row]) - d[row]
    hmax = np.full(faces.size, -np.inf)
    hmin = np.full(faces.size, np.inf)
    some = cnt > 0
    if h.size:
        hmax[some] = np.maximum.reduceat(h, first[some])
        hmin[some] = np.minimum.reduceat(h, first[some])
    return hmax, hmin


def _face_planes(scene, fn, tol):
    """Every face's plane offset (fn . x = d through its first vertex) and tolerance: a
    point lies in the plane within ``tol`` plus the face's own thickness (a face the
    reader split into planar triangles has its vertices off its Newell plane)."""
    off = scene.face_offsets.astype(np.int64)
    fv = scene.face_vertices.astype(np.int64)
    plane_d = np.einsum("ij,ij->i", fn, scene.points[fv[np.minimum(off[:-1], fv.size - 1)]])
    hmax, hmin = _side_extremes(scene, np.arange(scene.n_faces), fn, plane_d)
    return plane_d, tol + np.maximum(np.maximum(hmax, -hmin), 0.0)


def _contact_pairs(scene, tri_face, fn, plane_d, ftol, tol):
    """(face B, end p0, end p1, receiving face A, end ids) of every contact segment: an
    edge of B lying in A's plane with B in front of A (its ends' point ids), or the
    section of B where it passes through A's plane, and of A through B's (ids -1)."""
    from .kernels.boxes import face_edge_pairs, plane_spans

    P = scene.points
    eface, ea, eb = _face_edges(scene)
    kinds = scene.face_kind
    keep = (kinds[eface] == FACE_KIND_SURFACE) | (kinds[eface] == FACE_KIND_OCCLUDER)
    eface, ea, eb = eface[keep], ea[keep], eb[keep]
    recv_faces = np.unique(tri_face[kinds[tri_face] == FACE_KIND_SURFACE])
    if eface.size == 0 or recv_faces.size == 0:
        return _none()
    off = scene.face_offsets.astype(np.int64)
    fv = scene.face_vertices.astype(np.int64)
    _row, vid, first, _cnt = _face_rows(scene, recv_faces)
    lo = np.minimum.reduceat(P[vid], first, axis=0)
    hi = np.maximum.reduceat(P[vid], first, axis=0)
    # candidates: (A, edge) with overlapping boxes, the edge in A's plane or through it
    # each undirected edge is walked once, then paired with each face it belongs to
    code = np.minimum(ea, eb) * (1 << 32) + np.maximum(ea, eb)
    uniq, first_of, group = np.unique(code, return_index=True, return_inverse=True)
    A, G, kind = face_edge_pairs(lo, hi, recv_faces, fn[recv_faces], plane_d[recv_faces], ftol[recv_faces],
                                 P[ea[first_of]], P[eb[first_of]], tol)
    member = np.argsort(group, kind="stable")
    g_start = np.searchsorted(group[member], np.arange(uniq.size + 1))
    n = g_start[G + 1] - g_start[G]
    rep = np.repeat(np.arange(G.size), n)
    E = member[_ranges(g_start[G], n)]
    A, kind = A[rep], kind[rep]
    mine = eface[E] != A
    A, E, kind = A[mine], E[mine], kind[mine]
    srt = np.lexsort((E, A))
    A, E, kind = A[srt], E[srt], kind[srt]
    B = eface[E]
    cross = kind == 1
    ok = (kind == 0) & (np.abs(np.einsum("ij,ij->i", fn[B], fn[A])) < COPLANAR_COS)
    cA, cB = A[cross], B[cross]
    A, E, B = A[ok], E[ok], B[ok]
    # B stands on A's front (either side of a double-sided A)
    hmax, hmin = _side_extremes(scene, B, fn[A], plane_d[A])
    front = (hmax > ftol[A]) | (scene.face_double_sided[A] & (hmin < -ftol[A]))
    out_B, out_A = [B[front]], [A[front]]
    out_p0, out_p1 = [P[ea[E[front]]]], [P[eb[E[front]]]]
    out_ids = [np.stack([ea[E[front]], eb[E[front]]], 1)]
    # intersections: B passes through A's plane; A gets B's section, and B (when it
    # receives) gets A's, so that both are cut along the line where they cross.  Only
    # pairs that straddle each other's planes and whose sections overlap on the line
    # the planes share, by more than a point, cross (a's section with b's plane, b's
    # with a's; neighbours in a curved mesh meet at a shared vertex).
    if cA.size:
        pr = np.unique(np.stack([cA, cB], 1), axis=0)
        a, b = pr[:, 0], pr[:, 1]
        amax, amin = _side_extremes(scene, a, fn[b], plane_d[b])
        sel = (amax > ftol[b]) & (amin < -ftol[b])  # b only touches a's plane from one side, or a ends on b's
        a, b = a[sel], b[sel]
        u = np.cross(fn[a], fn[b])
        u /= np.maximum(np.linalg.norm(u, axis=1), 1e-300)[:, None]
        lo_a, hi_a = plane_spans(off, fv, P, a, fn[b], plane_d[b], u, ftol[b])
        lo_b, hi_b = plane_spans(off, fv, P, b, fn[a], plane_d[a], u, ftol[a])
        meet = np.minimum(hi_a, hi_b) - np.maximum(lo_a, lo_b) > tol  # not at one point (a shared vertex)
        pairs = set(zip(a[meet].tolist(), b[meet].tolist()))
        for x, y in list(pairs):
            if kinds[y] == FACE_KIND_SURFACE and kinds[x] in (FACE_KIND_SURFACE, FACE_KIND_OCCLUDER):
                pairs.add((y, x))
        for x, y in sorted(pairs):
            for q0, q1 in _sections(P[fv[off[y]:off[y + 1]]], fn[x], float(plane_d[x]), fn[y], float(ftol[x])):
                out_A.append(np.array([x]))
                out_B.append(np.array([y]))
                out_p0.append(q0[None])
                out_p1.append(q1[None])
                out_ids.append(np.full((1, 2), -1, np.int64))
    return (np.concatenate(out_B), np.concatenate(out_p0), np.concatenate(out_p1), np.concatenate(out_A),
            np.concatenate(out_ids))


def _sections(poly, n, d, n_poly, tol):
    """The segments where polygon ``poly`` (its normal ``n_poly``) crosses the plane
    n . x = d: its points on the plane, sorted along the line, paired in turn."""
    h = poly @ n - d
    k = poly.shape[0]
    if not (h.max() > tol and h.min() < -tol):
        return []
    pts = []
    for i in range(k):
        j = (i + 1) % k
        if abs(h[i]) <= tol:
            pts.append(poly[i])
        elif abs(h[j]) > tol and (h[i] > 0) != (h[j] > 0):
            pts.append(poly[i] + (h[i] / (h[i] - h[j])) * (poly[j] - poly[i]))
    if len(pts) < 2:
        return []
    u = np.cross(n, n_poly)
    pts = np.array(pts)
    pts = pts[np.argsort(pts @ u, kind="stable")]
    return [(pts[i], pts[i + 1]) for i in range(0, len(pts) - 1, 2)
            if np.linalg.norm(pts[i + 1] - pts[i]) > tol]


class _Points:
    """The growing point set; one id per edge point (keyed by edge and parameter)."""

    def __init__(self, points, local, tol):
        self.base = points
        self.base_loc = local
        self.P0 = points.shape[0]
        self.new: list[np.ndarray] = []
        self.new_loc: list[np.ndarray] = []
        self.tol = tol
        self.on_edge: dict[tuple[int, int], list[tuple[float, int]]] = {}
        self.inside: dict[int, list[int]] = {}

    def _add(self, p, q):
        self.new.append(np.asarray(p, float))
        self.new_loc.append(np.asarray(q, float))
        return self.P0 + len(self.new) - 1

    def xyz(self, i):
        return self.base[i] if i < self.P0 else self.new[i - self.P0]

    def lxyz(self, i):
        return self.base_loc[i] if i < self.P0 else self.new_loc[i - self.P0]

    def edge_point(self, a, b, t):
        """The point at parameter t of edge a -> b: one id per place on the edge."""
        lo, hi = (a, b) if a < b else (b, a)
        if a > b:
            t = 1.0 - t
        pa, pb = self.xyz(lo), self.xyz(hi)
        length = float(np.linalg.norm(pb - pa)) or 1.0
        lst = self.on_edge.setdefault((lo, hi), [])
        for tt, i in lst:
            if abs(tt - t) * length <= self.tol:
                return i
        i = self._add(pa + t * (pb - pa), self.lxyz(lo) + t * (self.lxyz(hi) - self.lxyz(lo)))
        lst.append((t, i))
        return i

    def free_point(self, t, tri, bary):
        """The point inside triangle ``t`` (corners ``tri``) at barycentric ``bary``:
        one id per place (a block's corner ends two of its faces' segments)."""
        p = bary @ np.stack([self.xyz(int(v)) for v in tri])
        for i in self.inside.get(t, []):
            if np.linalg.norm(self.xyz(i) - p) <= self.tol:
                return i
        i = self._add(p, bary @ np.stack([self.lxyz(int(v)) for v in tri]))
        self.inside.setdefault(t, []).append(i)
        return i

    def crossing_point(self, tri, bary):
        """A new point inside triangle ``tri`` where two pieces cross (made once)."""
        return self._add(bary @ np.stack([self.xyz(int(v)) for v in tri]),
                         bary @ np.stack([self.lxyz(int(v)) for v in tri]))

    def arrays(self):
        if not self.new:
            return self.base, self.base_loc
        return np.concatenate([self.base, np.stack(self.new)]), np.concatenate([self.base_loc, np.stack(self.new_loc)])


def _bary2(p, a, b, c):
    m = np.array([[b[0] - a[0], c[0] - a[0]], [b[1] - a[1], c[1] - a[1]]])
    det = m[0, 0] * m[1, 1] - m[0, 1] * m[1, 0]
    if det == 0:
        return None
    r = p - a
    v = (r[0] * m[1, 1] - m[0, 1] * r[1]) / det
    w = (m[0, 0] * r[1] - r[0] * m[1, 0]) / det
    return np.array([1.0 - v - w, v, w])


def _seg_param(p, s0, s1):
    """(parameter along s0->s1, distance) of 2D point p's projection."""
    dx, dy = float(s1[0] - s0[0]), float(s1[1] - s0[1])
    rx, ry = float(p[0] - s0[0]), float(p[1] - s0[1])
    ll = dx * dx + dy * dy
    u = (rx * dx + ry * dy) / ll if ll > 0 else 0.0
    uc = min(max(u, 0.0), 1.0)
    return u, math.hypot(rx - uc * dx, ry - uc * dy)


def _pair_keys(face_a, code_a, face_b, code_b):
    """Dense int64 keys of (face, edge code) pairs, comparable across the two sets."""
    _, inv = np.unique(np.concatenate([code_a, code_b]), return_inverse=True)
    nc = int(inv.max()) + 1 if inv.size else 1
    key = np.concatenate([face_a, face_b]).astype(np.int64) * nc + inv
    return key[:code_a.size], key[code_a.size:]


def _along_own_edges(scene, points, tris, tri_face, A, B, ids, tol):
    """The segments that are edges of their receiving face's own polygon (same point
    ids), and the element edges along them: (mask over segments, element edge codes,
    their B).  The element edges along a polygon edge are the face's boundary edges
    whose ends both lie on it."""
    no = np.zeros(A.size, bool), np.zeros(0, np.int64), np.zeros(0, np.int64)
    seg = np.nonzero(ids[:, 0] >= 0)[0]
    if seg.size == 0:
        return no
    pface, pa, pb = _face_edges(scene)
    pcode = np.minimum(pa, pb) * (1 << 32) + np.maximum(pa, pb)
    lo, hi = np.minimum(ids[seg, 0], ids[seg, 1]), np.maximum(ids[seg, 0], ids[seg, 1])
    kp, kq = _pair_keys(pface, pcode, A[seg], lo * (1 << 32) + hi)
    seg = seg[np.isin(kq, kp)]
    own = np.zeros(A.size, bool)
    own[seg] = True
    if seg.size == 0:
        return no
    # boundary element edges of the faces concerned: those of one triangle of the face
    sel = np.nonzero(np.isin(tri_face, A[seg]))[0]
    ec = _edge_codes(tris[sel]).reshape(-1)
    ef = np.repeat(tri_face[sel], 3)
    key, _ = _pair_keys(ef, ec, np.zeros(0, np.int64), np.zeros(0, np.int64))
    _, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
    bnd = cnt[inv] == 1
    ec, ef = ec[bnd], ef[bnd]
    o = np.argsort(ef, kind="stable")
    ec, ef = ec[o], ef[o]
    first = np.searchsorted(ef, A[seg], side="left")
    n = np.searchsorted(ef, A[seg], side="right") - first
    k = np.repeat(seg, n)
    e = _ranges(first, n)
    e_lo, e_hi = ec[e] >> 32, ec[e] & 0xFFFFFFFF
    p0, p1 = points[ids[k, 0]], points[ids[k, 1]]
    d = p1 - p0
    ll = np.maximum(np.einsum("ij,ij->i", d, d), 1e-300)
    on = np.ones(k.size, bool)
    for q in (points[e_lo], points[e_hi]):
        t = np.einsum("ij,ij->i", q - p0, d) / ll
        r = q - p0 - t[:, None] * d
        on &= (np.einsum("ij,ij->i", r, r) <= tol * tol) & (t * np.sqrt(ll) >= -tol) & ((1 - t) * np.sqrt(ll) >= -tol)
    return own, ec[e[on]], B[k[on]]


def _frames(n):
    """:func:`_frame` of every row of ``n``."""
    a = np.where((np.abs(n[:, 0]) < 0.9)[:, None], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    e1 = np.cross(n, a)
    e1 /= np.linalg.norm(e1, axis=1)[:, None]
    return e1, np.cross(n, e1)


def _meets_face(scene, fn, A, p0, p1, tol):
    """Whether segment p0 -> p1, seen in face A's plane, runs through one of A's
    triangles or along one of its edges (within ``tol``) over more than ``tol`` of its
    length; a segment that only touches A at a point (a neighbour's edge leaving A's
    corner) cuts nothing."""
    tf = scene.triangle_face.astype(np.int64)
    o = np.argsort(tf, kind="stable")
    first = np.searchsorted(tf[o], A, side="left")
    n = np.searchsorted(tf[o], A, side="right") - first
    k = np.repeat(np.arange(A.size), n)
    t = o[_ranges(first, n)]
    e1, e2 = _frames(fn[A])
    e1, e2 = e1[k], e2[k]

    def to2(x):
        return np.stack([np.einsum("ij,ij->i", x, e1), np.einsum("ij,ij->i", x, e2)], 1)

    q0, q1 = to2(p0[k]), to2(p1[k])
    c = [to2(scene.points[scene.triangles[t, j]]) for j in range(3)]
    area = (c[1][:, 0] - c[0][:, 0]) * (c[2][:, 1] - c[0][:, 1]) - (c[2][:, 0] - c[0][:, 0]) * (c[1][:, 1] - c[0][:, 1])
    sgn = np.where(area < 0, -1.0, 1.0)
    d = q1 - q0
    length = np.linalg.norm(d, axis=1)
    lo, hi = np.zeros(k.size), np.ones(k.size)
    along = np.zeros(k.size, bool)
    for j in range(3):
        a, b = c[j], c[(j + 1) % 3]
        ab = b - a
        lab = np.maximum(np.linalg.norm(ab, axis=1), 1e-300)
        m = sgn[:, None] * np.stack([-ab[:, 1], ab[:, 0]], 1) / lab[:, None]  # inward unit normal
        # inside the triangle itself: m . (q0 + t d - a) >= 0
        f0 = np.einsum("ij,ij->i", m, q0 - a)
        fd = np.einsum("ij,ij->i", m, d)
        with np.errstate(divide="ignore", invalid="ignore"):
            r = -f0 / fd
        lo = np.where(fd > 0, np.maximum(lo, r), lo)
        hi = np.where(fd < 0, np.minimum(hi, r), hi)
        hi = np.where((fd == 0) & (f0 < 0), -1.0, hi)
        # or along this edge: both ends within tol of its line, overlapping it by > tol
        u = ab / lab[:, None]
        s0, s1 = np.einsum("ij,ij->i", q0 - a, u), np.einsum("ij,ij->i", q1 - a, u)
        near = (np.abs(f0) <= tol) & (np.abs(f0 + fd) <= tol)
        along |= near & (np.minimum(np.maximum(s0, s1), lab) - np.maximum(np.minimum(s0, s1), 0.0) > tol)
    hit = ((hi - lo) * length > tol) | along
    out = np.zeros(A.size, bool)
    out[k[hit]] = True
    return out


def cut_contacts(scene: Scene, points: np.ndarray, local: np.ndarray, tris: np.ndarray,
                 tri_face: np.ndarray) -> ContactCut:
    """The triangulation ``tris`` (of faces ``tri_face``, over ``points`` / ``local``, which
    start with the scene's points) cut along the scene's contact lines (module doc).
    Triangles that no line crosses are kept as they are; ``triangle_source`` says which
    input triangle every output triangle lies in."""
    tris = np.asarray(tris, np.int64)
    tri_face = np.asarray(tri_face, np.int64)
    diag = scene.scene_diagonal() or 1.0
    tol = CONTACT_TOL * diag
    fn = face_normals(scene.points, scene.face_offsets, scene.face_vertices)
    plane_d, ftol = _face_planes(scene, fn, tol)
    B, sa, sb, A, ids = _contact_pairs(scene, tri_face, fn, plane_d, ftol, tol)
    src = np.arange(tris.shape[0])
    if A.size == 0:
        return ContactCut(points, local, tris, tri_face, np.zeros(tris.shape[0], bool), src)
    # a segment on an edge of A's own polygon (a neighbour of A standing on its front)
    # cuts nothing: it only tells the element edges along it which side B is on
    own, own_code, own_B = _along_own_edges(scene, points, tris, tri_face, A, B, ids, tol)
    todo = np.nonzero(~own)[0]
    todo = todo[_meets_face(scene, fn, A[todo], sa[todo], sb[todo], tol)]
    pts = _Points(points, local, tol)
    # triangles of each receiving face, and their boxes
    order = np.argsort(tri_face, kind="stable")
    start = np.searchsorted(tri_face[order], np.arange(scene.n_faces + 1))
    corners = points[tris]
    t_lo = corners.min(axis=1) - tol
    t_hi = corners.max(axis=1) + tol
    # per triangle: interior pieces (a, b, B); per edge key: pieces along it
    inner: dict[int, list[tuple[int, int, int]]] = {}
    along: dict[tuple[int, int], list[int]] = {}
    frames = {}
    for k in todo:
        f = int(A[k])
        if f not in frames:
            o = scene.points[scene.face_vertices[scene.face_offsets[f]]]
            frames[f] = (o, *_frame(fn[f]))
        o, e1, e2 = frames[f]

        cache: dict[int, np.ndarray] = {}

        def to2(i, o=o, e1=e1, e2=e2, cache=cache):
            c = cache.get(i)
            if c is None:
                r = pts.xyz(i) - o
                c = cache[i] = np.array([r @ e1, r @ e2])
            return c

        def to2c(x, o=o, e1=e1, e2=e2):
            r = x - o
            return np.array([r @ e1, r @ e2])

        s0, s1 = to2c(sa[k]), to2c(sb[k])
        ft = order[start[f]:start[f + 1]]
        p0, p1 = sa[k], sb[k]
        ft = ft[np.all(t_lo[ft] <= np.maximum(p0, p1), axis=1) & np.all(t_hi[ft] >= np.minimum(p0, p1), axis=1)]
        if ft.size == 0:
            continue
        corner2 = {int(t): [to2(int(v)) for v in tris[t]] for t in ft}
        on: list[tuple[float, int]] = []
        # vertices of A's triangles on the segment (its own ends among them when shared)
        verts = set(tris[ft].reshape(-1).tolist())
        for t in ft.tolist():
            verts.update(pts.inside.get(t, ()))
        verts = sorted(verts)
        for v in verts:
            u, dist = _seg_param(to2(int(v)), s0, s1)
            if dist <= tol and -1e-12 <= u <= 1 + 1e-12:
                on.append((u, int(v)))
        # the segment's ends: on a vertex (done), on an edge, inside a triangle, or off the face
        for u_end, p2 in ((0.0, s0), (1.0, s1)):
            if any(abs(u - u_end) * np.linalg.norm(s1 - s0) <= tol for u, _ in on):
                continue
            placed = False
            for t in ft:
                tri = tris[t]
                c2 = corner2[int(t)]
                for j in range(3):
                    a, b = int(tri[j]), int(tri[(j + 1) % 3])
                    te, dist = _seg_param(p2, c2[j], c2[(j + 1) % 3])
                    if dist <= tol and 0 < te < 1:
                        on.append((u_end, pts.edge_point(a, b, te)))
                        placed = True
                        break
                if placed:
                    break
                w = _bary2(p2, *c2)
                if w is not None and w.min() > 0:
                    on.append((u_end, pts.free_point(int(t), tri, w)))
                    placed = True
                    break
        # proper crossings with the triangles' edges
        seen = set()
        for t in ft:
            tri = tris[t]
            for j in range(3):
                a, b = int(tri[j]), int(tri[(j + 1) % 3])
                key = (min(a, b), max(a, b))
                if key in seen:
                    continue
                seen.add(key)
                pa, pb = to2(key[0]), to2(key[1])
                d_s = s1 - s0
                d_e = pb - pa
                den = d_s[0] * d_e[1] - d_s[1] * d_e[0]
                if abs(den) <= 1e-12 * np.linalg.norm(d_s) * np.linalg.norm(d_e):
                    continue  # parallel (collinear overlaps come from the vertices on the segment)
                r = pa - s0
                u = (r[0] * d_e[1] - r[1] * d_e[0]) / den
                te = (r[0] * d_s[1] - r[1] * d_s[0]) / den
                le = np.linalg.norm(d_e)
                ls = np.linalg.norm(d_s)
                if te * le > tol and (1 - te) * le > tol and u * ls > tol and (1 - u) * ls > tol:
                    on.append((u, pts.edge_point(key[0], key[1], te)))
        on.sort()
        ids = []
        for _u, i in on:
            if not ids or ids[-1] != i:
                ids.append(i)
        # pieces: consecutive points; each inside one triangle of A, or along an edge
        for i, j in zip(ids[:-1], ids[1:]):
            mid = 0.5 * (to2(i) + to2(j))
            for t in ft:
                tri = tris[t]
                c2 = corner2[int(t)]
                w = _bary2(mid, *c2)
                if w is None or w.min() < -1e-9:
                    continue
                edge_dist = min(_seg_param(mid, c2[q], c2[(q + 1) % 3])[1] for q in range(3))
                if edge_dist <= tol:
                    along.setdefault((min(i, j), max(i, j)), []).append(int(B[k]))
                else:
                    inner.setdefault(int(t), []).append((i, j, int(B[k])))
                    along.setdefault((min(i, j), max(i, j)), []).append(int(B[k]))
                break
    # re-triangulate every triangle with points on its edges or pieces inside
    affected = set(inner)
    if pts.on_edge:
        ekeys = np.array(list(pts.on_edge), np.int64)
        ecode = ekeys[:, 0] * (1 << 32) + ekeys[:, 1]
        affected |= set(np.nonzero(np.isin(_edge_codes(tris), ecode).any(axis=1))[0].tolist())
    new_tris, new_face, drop = [], [], []
    for t in sorted(affected):
        sub = _retriangulate(pts, tris[t], fn[tri_face[t]], inner.get(t, []), tol)
        if sub is None:  # the points on its edges at least, or a neighbour is not conforming
            sub = _retriangulate(pts, tris[t], fn[tri_face[t]], [], tol)
        if sub is None:
            continue
        drop.append(t)
        new_tris.append(sub)
        new_face.append(np.full(sub.shape[0], tri_face[t]))
    keep = np.ones(tris.shape[0], bool)
    keep[drop] = False
    out_tris = np.concatenate([tris[keep]] + new_tris) if new_tris else tris
    out_face = np.concatenate([tri_face[keep]] + new_face) if new_face else tri_face
    out_src = np.concatenate([src[keep]] + [np.full(len(x), t) for t, x in zip(drop, new_tris)]) if new_tris else src
    points, local = pts.arrays()
    acode = np.array([(lo << 32) + hi for (lo, hi), bs in along.items() for _ in bs], np.int64)
    aB = np.array([b for bs in along.values() for b in bs], np.int64)
    hidden = _hidden(scene, points, out_tris, out_face, fn, ftol,
                     np.concatenate([own_code, acode]), np.concatenate([own_B, aB]))
    return ContactCut(points, local, out_tris, out_face, hidden, out_src)


def _retriangulate(pts, tri, n, pieces, tol):
    """Constrained triangulation of triangle ``tri`` with the points on its edges and
    the ``pieces`` inside it, wound like ``tri``; None when it cannot be made exact."""
    import shapely

    e1, e2 = _frame(n)
    o = pts.xyz(int(tri[0]))
    known: dict[int, tuple[float, float]] = {}

    def to2(i):
        c = known.get(i)
        if c is None:
            r = pts.xyz(i) - o
            c = known[i] = (float(r @ e1), float(r @ e2))
        return c

    ring = []
    for j in range(3):
        a, b = int(tri[j]), int(tri[(j + 1) % 3])
        ring.append(a)
        lst = pts.on_edge.get((min(a, b), max(a, b)), [])
        mids = sorted(lst) if a < b else sorted(((1 - tt, i) for tt, i in lst))
        ring += [i for _tt, i in mids]
    coord = {}
    for i in ring + [p for pc in pieces for p in pc[:2]]:
        coord.setdefault(to2(i), i)
    outline = shapely.Polygon([to2(i) for i in ring])
    area0 = abs(outline.area)
    parts = None
    if not pieces:  # only points on its edges: the outline is the one polygon
        try:
            parts = [shapely.get_parts(shapely.constrained_delaunay_triangles(outline))]
        except shapely.errors.GEOSException:  # a degenerate ring; noding cleans it
            parts = None
    if parts is None:
        lines = [(to2(ring[q]), to2(ring[(q + 1) % len(ring)])) for q in range(len(ring))]
        lines += [(to2(a), to2(b)) for a, b, _B in pieces]
        noded = shapely.union_all(shapely.MultiLineString(lines))
        polys = shapely.get_parts(shapely.polygonize(shapely.get_parts(noded)))
        parts = [shapely.get_parts(shapely.constrained_delaunay_triangles(poly)) for poly in polys]
    out = []
    total = 0.0
    for tris2 in parts:
        for tr in tris2:
            c = list(tr.exterior.coords)[:3]
            ids = []
            for xy in c:
                i = coord.get(xy)
                if i is None:  # a crossing of two pieces, inside the triangle
                    w = _bary2(np.array(xy), *[np.array(to2(int(v))) for v in tri])
                    if w is None or w.min() <= 0:
                        return None
                    i = pts.crossing_point(tri, w)
                    coord[xy] = i
                ids.append(i)
            ar = (c[1][0] - c[0][0]) * (c[2][1] - c[0][1]) - (c[2][0] - c[0][0]) * (c[1][1] - c[0][1])
            if ar < 0:
                ids = [ids[0], ids[2], ids[1]]
            total += abs(ar) * 0.5
            out.append(ids)
    if not out or abs(total - area0) > 1e-9 * max(area0, tol * tol):
        return None
    return np.array(out, np.int64)


def _hidden(scene, points, tris, tri_face, fn, ftol, acode, aB):
    """Triangles under a surface standing on their face (module doc); ``acode`` are the
    element edges on contact segments, ``aB`` the segments' faces B.  A triangle whose
    centre lies within B's plane tolerance ``ftol`` (a nearly coplanar neighbour) is
    evidence of neither side."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    T = tris.shape[0]
    if T == 0 or acode.size == 0:
        return np.zeros(T, bool)
    code = _edge_codes(tris).reshape(-1)
    lo, hi = code >> 32, code & 0xFFFFFFFF
    tri_of = np.repeat(np.arange(T), 3)
    on_seg = np.isin(code, acode)
    # evidence: which side of each segment's face a triangle with an edge on it lies
    cen = points[tris].mean(axis=1)
    o = np.argsort(acode, kind="stable")
    acode, aB = acode[o], aB[o]
    idx = np.nonzero(on_seg)[0]
    first = np.searchsorted(acode, code[idx], side="left")
    n = np.searchsorted(acode, code[idx], side="right") - first
    e = np.repeat(idx, n)
    Bf = aB[_ranges(first, n)]
    t = tri_of[e]
    mid = 0.5 * (points[lo[e]] + points[hi[e]])
    side = np.einsum("ij,ij->i", cen[t] - mid, fn[Bf])
    two = scene.face_double_sided[Bf]
    front = np.bincount(t, weights=(two | (side > ftol[Bf])), minlength=T)
    behind = np.bincount(t, weights=(~two & (side < -ftol[Bf])), minlength=T)
    # regions: coplanar triangles joined by edges not on a segment
    srt = np.argsort(code, kind="stable")
    c_s = code[srt]
    same = np.nonzero(c_s[1:] == c_s[:-1])[0]
    i, j = tri_of[srt[same]], tri_of[srt[same + 1]]
    cop = np.einsum("ij,ij->i", fn[tri_face[i]], fn[tri_face[j]]) >= COPLANAR_COS
    joined = cop & ~on_seg[srt[same]]
    i, j = i[joined], j[joined]
    g = coo_matrix((np.ones(i.size, np.int8), (i, j)), shape=(T, T))
    _, label = connected_components(g, directed=False)
    nb = np.bincount(label, weights=behind, minlength=label.max() + 1)
    nf = np.bincount(label, weights=front, minlength=label.max() + 1)
    hid = (nb > 0) & (nf == 0)
    return hid[label] & ~scene.face_double_sided[tri_face] & (scene.face_kind[tri_face] == FACE_KIND_SURFACE)
