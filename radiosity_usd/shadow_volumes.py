"""Shadow volumes and shadow BSP trees (thesis ch. 5).

* **Shadow volumes** (§5.2).  For a convex occluder polygon P and a convex area
  source S not cut by P's plane, the penumbra volume is P's back half-space
  (away from S) intersected with the half-spaces of the *separating* planes
  through an edge of P and a vertex of S or an edge of S and a vertex of P, S
  entirely on their positive side; the umbra volume is P's back half-space
  intersected with the light-source vertex planes that have all of S on P's
  side.  If P's plane cuts S, P only gets penumbra volumes, one per piece.
* **Shadow BSP trees** (§5.3, Fig. 5.2): unions of volumes as BSP trees with
  *in*/*out* leaves (Chin & Feiner 1992), and the front-to-back fragmentation
  of the scene's polygons, Chin–Feiner's (§5.4) or the thesis' area-driven
  traversal (§5.5): :func:`shadow_fragments`.

The adaptive receiver mesh (:mod:`radiosity_usd.solve.adaptive`) classifies
vertices with these volumes.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from .errors import SolverError
from .geometry import newell_normal
from .kernels.shadow import LEAF_IN, LEAF_OUT, LIT, PENUMBRA, UMBRA, classify_points_tree, classify_points_volumes, plane_hull
from .meshing import LUMINANCE
from .scene import FACE_KIND_LIGHT, Scene

# ----------------------------------------------------------------------------- geometry


def polygon_plane(poly):
    """``[nx, ny, nz, w]`` of a planar polygon (Newell normal, right-hand winding)."""
    n = newell_normal(np.asarray(poly, float))
    return np.array([n[0], n[1], n[2], float(n @ poly.mean(axis=0))])


def is_convex(poly, eps=1e-12):
    """True for a planar, strictly convex polygon (no reflex corner)."""
    p = np.asarray(poly, float)
    if p.shape[0] == 3:
        return True
    n = newell_normal(p)
    e = np.roll(p, -1, axis=0) - p
    c = np.cross(e, np.roll(e, -1, axis=0)) @ n
    scale = np.max(np.linalg.norm(e, axis=1)) ** 2
    return bool(np.all(c > -eps * scale))


def convex_hull_polygon(poly):
    """Convex hull of a planar polygon, as a polygon in the same plane and winding."""
    p = np.asarray(poly, float)
    n = newell_normal(p)
    a = np.cross(n, [1.0, 0.0, 0.0])
    if np.linalg.norm(a) < 0.5:
        a = np.cross(n, [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    uv = np.stack([p @ a, p @ b], axis=1)
    order = np.lexsort((uv[:, 1], uv[:, 0]))

    def cross(o, x, y):
        return (uv[x, 0] - uv[o, 0]) * (uv[y, 1] - uv[o, 1]) - (uv[x, 1] - uv[o, 1]) * (uv[y, 0] - uv[o, 0])

    lower, upper = [], []
    for i in order:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], i) <= 0:
            lower.pop()
        lower.append(i)
    for i in order[::-1]:
        while len(upper) >= 2 and cross(upper[-2], upper[-1], i) <= 0:
            upper.pop()
        upper.append(i)
    hull = lower[:-1] + upper[:-1]  # counter-clockwise about n
    return p[hull]


def split_polygon(poly, plane, eps):
    """(front, back) parts of a convex polygon cut by ``n . x = w`` (either may be None)."""
    d = poly @ plane[:3] - plane[3]
    if np.all(d >= -eps):
        return poly, None
    if np.all(d <= eps):
        return None, poly
    f, b = [], []
    n = poly.shape[0]
    for i in range(n):
        j = (i + 1) % n
        pi, di, dj = poly[i], d[i], d[j]
        if di >= -eps:
            f.append(pi)
        if di <= eps:
            b.append(pi)
        if (di > eps and dj < -eps) or (di < -eps and dj > eps):
            x = pi + (di / (di - dj)) * (poly[j] - pi)
            f.append(x)
            b.append(x)
    f = np.array(f) if len(f) >= 3 else None
    b = np.array(b) if len(b) >= 3 else None
    return f, b


def _dedupe(planes, tol=1e-9):
    """The planes (n, 4) without repeats (within ``tol``, relative for the offset), first kept."""
    planes = np.asarray(planes, float).reshape(-1, 4)
    keep = []
    for i in range(planes.shape[0]):
        if keep:
            q = planes[keep]
            if np.any(np.all(np.abs(planes[i] - q) <= (tol * (1.0 + np.abs(q[:, 3])))[:, None], axis=1)):
                continue
        keep.append(i)
    return planes[keep]


def _planes3(a, b, c):
    """Planes through the point triples (a, b, c) (rows), unit normal (b - a) x (c - a);
    degenerate triples are left out (order kept)."""
    n = np.cross(b - a, c - a)
    ln = np.sqrt(np.einsum("ij,ij->i", n, n))
    ok = ln > 0
    n = n[ok] / ln[ok, None]
    return np.column_stack([n, np.einsum("ij,ij->i", n, a[ok])])


def shadow_volumes(occluder, source, eps):
    """Penumbra and umbra volumes of a convex occluder w.r.t. a convex source (§5.2).

    Returns ``(penumbra, umbra)``: lists of volumes, each an (m, 4) array of
    planes with the inside ``n . x < w``.  Empty lists when the source lies in
    the occluder's plane.  If the occluder's plane cuts the source, one
    penumbra volume per piece and no umbra.
    """
    occ = np.asarray(occluder, float)
    src = np.asarray(source, float)
    po = polygon_plane(occ)
    ds = src @ po[:3] - po[3]
    if np.all(np.abs(ds) <= eps):
        return [], []
    if ds.max() > eps and ds.min() < -eps:
        pieces = split_polygon(src, po, eps)
        pen = []
        for piece in pieces:
            if piece is not None:
                p, _ = shadow_volumes(occ, piece, eps)
                pen += p
        return pen, []
    if ds.max() <= eps:
        po = -po  # the source on the positive side: the inside is behind the occluder
    cen = occ.mean(axis=0)
    m, k = occ.shape[0], src.shape[0]
    # light-source vertex planes: an occluder edge and a source vertex, turned so that
    # the occluder's centre is inside; a separating plane (all of the source on its
    # outer side) bounds the penumbra, one with the source inside bounds the umbra
    pl = _planes3(np.repeat(occ, k, axis=0), np.repeat(np.roll(occ, -1, axis=0), k, axis=0), np.tile(src, (m, 1)))
    dc = pl[:, :3] @ cen - pl[:, 3]
    pl = np.where((dc > 0)[:, None], -pl, pl)[np.abs(dc) > eps]
    d = pl[:, :3] @ src.T - pl[:, 3:]
    pen_v = pl[d.min(axis=1) >= -eps]
    umb_v = pl[d.max(axis=1) <= eps]
    # light-source edge planes: a source edge and an occluder vertex, with the whole
    # occluder on the inner side; those with the source outside bound the penumbra
    pl = _planes3(np.repeat(src, m, axis=0), np.repeat(np.roll(src, -1, axis=0), m, axis=0), np.tile(occ, (k, 1)))
    do = pl[:, :3] @ occ.T - pl[:, 3:]
    hi, lo = do.max(axis=1) > eps, do.min(axis=1) < -eps
    use = ~(hi & lo) & (hi | lo)  # not straddling, not lying in the plane
    pl = np.where(hi[:, None], -pl, pl)[use]
    d = pl[:, :3] @ src.T - pl[:, 3:]
    pen_e = pl[d.min(axis=1) >= -eps]
    return [_dedupe(np.concatenate([po[None], pen_v, pen_e]))], [_dedupe(np.concatenate([po[None], umb_v]))]


def volume_vertices(planes, box_lo, box_hi, eps):
    """Corners of the convex volume (inside ``n . x <= w``) clipped to a box; (k, 3)."""
    box = np.array([[1, 0, 0, box_hi[0]], [-1, 0, 0, -box_lo[0]], [0, 1, 0, box_hi[1]],
                    [0, -1, 0, -box_lo[1]], [0, 0, 1, box_hi[2]], [0, 0, -1, -box_lo[2]]], float)
    P = np.concatenate([np.asarray(planes, float).reshape(-1, 4), box])
    n = P.shape[0]
    i, j, k = np.array([(a, b, c) for a in range(n) for b in range(a + 1, n) for c in range(b + 1, n)]).T
    A = np.stack([P[i, :3], P[j, :3], P[k, :3]], axis=1)
    det = np.linalg.det(A)
    ok = np.abs(det) > 1e-12
    if not ok.any():
        return np.zeros((0, 3))
    x = np.linalg.solve(A[ok], np.stack([P[i, 3], P[j, 3], P[k, 3]], axis=1)[ok][..., None])[..., 0]
    inside = np.all(x @ P[:, :3].T - P[:, 3] <= eps, axis=1)
    return x[inside]


def _solid(verts, eps):
    """A point set spanning a volume (not flat) larger than the tolerance."""
    if verts is None or verts.shape[0] < 4:
        return False
    c = verts - verts.mean(axis=0)
    sv = np.linalg.svd(c, compute_uv=False)
    return bool(sv[2] > 10.0 * eps)


def _split_points(verts, plane, eps):
    """The convex hull of ``verts`` cut by a plane: (front, back) point sets or None."""
    d = verts @ plane[:3] - plane[3]
    if d.min() >= -eps:
        return verts, None
    if d.max() <= eps:
        return None, verts
    f = d > eps
    b = d < -eps
    on = ~f & ~b
    pf, pb = verts[f], verts[b]
    df, db = d[f], d[b]
    t = df[:, None] / (df[:, None] - db[None, :])
    x = pf[:, None, :] + t[..., None] * (pb[None, :, :] - pf[:, None, :])
    x = x.reshape(-1, 3)
    # The two parts' corners: the corners on each side, and those of the cut
    # face, which lies in the plane: the 2D hull of the edge crossings and the
    # corners on the plane (the crossings of non-edges fall inside it).  A 3D
    # hull (scipy's qhull, 1.5 ms a call) was 85 % of the area-driven traversal.
    cut = np.ascontiguousarray(np.concatenate([verts[on], x]))
    c = cut[plane_hull(cut, float(plane[0]), float(plane[1]), float(plane[2]), eps)]
    front = np.concatenate([pf, c])
    back = np.concatenate([pb, c])
    return (front if _solid(front, eps) else None), (back if _solid(back, eps) else None)


# ----------------------------------------------------------------------------- shadow BSP trees


class ShadowBSP:
    """A union of convex volumes as a BSP tree with *in*/*out* leaves (Fig. 5.2).

    Nodes hold a plane ``[nx, ny, nz, w]``; ``n . x >= w`` is the front.  A
    child ``>= 0`` is a node index, ``LEAF_OUT`` / ``LEAF_IN`` a leaf.  A volume
    is inserted by filtering it down the tree (its corners clipped to the scene
    box decide the sides it reaches) and hanging the chain of its planes,
    ending in an *in* leaf, at every *out* leaf it reaches.
    """

    def __init__(self, box_lo, box_hi, eps):
        self.box_lo = np.asarray(box_lo, float)
        self.box_hi = np.asarray(box_hi, float)
        self.eps = float(eps)
        self.plane: list = []
        self.front: list = []
        self.back: list = []
        self.root = LEAF_OUT
        self.volumes = 0

    @property
    def n_nodes(self):
        return len(self.plane)

    def copy(self):
        t = ShadowBSP(self.box_lo, self.box_hi, self.eps)
        t.plane = list(self.plane)
        t.front = list(self.front)
        t.back = list(self.back)
        t.root = self.root
        t.volumes = self.volumes
        return t

    def insert(self, planes, verts=None):
        """Add one convex volume (planes, inside ``n . x < w``); returns False if it is empty.

        The volume is filtered down the tree as a convex point set (its corners
        in the scene box), split at every node plane it straddles, so it only
        reaches the cells it overlaps; at an *out* leaf the chain of its planes
        is hung, ending in an *in* leaf."""
        planes = np.asarray(planes, float).reshape(-1, 4)
        if verts is None:
            verts = volume_vertices(planes, self.box_lo, self.box_hi, self.eps)
        if verts.shape[0] > 4:
            # corners where more than three planes meet come once per triple: one each
            # (the splits below keep corners as they are, so repeats would multiply)
            _, keep = np.unique(np.round(verts / (10.0 * self.eps)), axis=0, return_index=True)
            verts = verts[np.sort(keep)]
        if not _solid(verts, self.eps):
            return False
        self.volumes += 1
        if self.root == LEAF_IN:
            return True
        if self.root == LEAF_OUT:
            self.root = self._chain(planes, verts)
            return True
        stack = [(self.root, verts)]
        while stack:
            n, vs = stack.pop()
            pl = self.plane[n]
            f, b = _split_points(vs, pl, self.eps)
            for part, kids in ((f, self.front), (b, self.back)):
                if part is None:
                    continue
                c = kids[n]
                if c >= 0:
                    stack.append((c, part))
                elif c == LEAF_OUT:
                    kids[n] = self._chain(planes, part)
        return True

    def _chain(self, planes, verts):
        keep = list(planes)
        first = len(self.plane)
        m = len(keep)
        for i, q in enumerate(keep):
            self.plane.append(q)
            self.front.append(LEAF_OUT)
            self.back.append(first + i + 1 if i + 1 < m else LEAF_IN)
        return first

    def arrays(self):
        """Flattened ``(plane (N, 4), front (N,), back (N,))``, root at node 0."""
        if self.root < 0:
            # a leaf root: one node whose both sides are that leaf
            return (np.zeros((1, 4)), np.array([self.root], np.int32), np.array([self.root], np.int32))
        assert self.root == 0
        return (np.ascontiguousarray(np.array(self.plane, float).reshape(-1, 4)),
                np.array(self.front, np.int32), np.array(self.back, np.int32))

    def contains(self, points):
        """(n,) bool: the points in an *in* leaf."""
        pts = np.ascontiguousarray(np.asarray(points, float).reshape(-1, 3))
        out = np.zeros(pts.shape[0], np.bool_)
        classify_points_tree(pts, *self.arrays(), out)
        return out

    def filter_polygon(self, poly):
        """Fragments of a convex polygon cut by the tree: list of (polygon, inside)."""
        out = []
        stack = [(self.root, poly)]
        while stack:
            n, p = stack.pop()
            if n < 0:
                out.append((p, n == LEAF_IN))
                continue
            f, b = split_polygon(p, self.plane[n], self.eps)
            if f is not None:
                stack.append((self.front[n], f))
            if b is not None:
                stack.append((self.back[n], b))
        return out


def _emit(out, plane):
    out.plane.append(plane)
    out.front.append(LEAF_OUT)
    out.back.append(LEAF_OUT)
    return len(out.plane) - 1


def _put(out, root_slot, slot, value):
    node, side = slot
    if node is None:
        root_slot[0] = value
    elif side == 0:
        out.front[node] = value
    else:
        out.back[node] = value


def _restrict_into(out, tree, n, verts, root_slot, slot):
    """Copy ``tree``'s subtree ``n`` restricted to the cell ``verts`` into ``out`` at ``slot``."""
    stack = [(n, verts, slot)]
    while stack:
        n, vs, sl = stack.pop()
        while n >= 0:
            f, b = _split_points(vs, tree.plane[n], tree.eps)
            if f is None and b is None:  # pragma: no cover - a cell is never empty
                n = LEAF_OUT
            elif b is None:
                n = tree.front[n]
            elif f is None:
                n = tree.back[n]
            else:
                break
        if n < 0:
            _put(out, root_slot, sl, n)
            continue
        k = _emit(out, tree.plane[n])
        _put(out, root_slot, sl, k)
        stack.append((tree.back[n], b, (k, 1)))
        stack.append((tree.front[n], f, (k, 0)))


def merge_shadow_trees(a: ShadowBSP, b: ShadowBSP, op: str) -> ShadowBSP:
    """The union (``op="union"``) or intersection (``"intersection"``) of two
    shadow BSP trees as a new tree, by merging them (Naylor, Amanatides and
    Thibault 1990, as the thesis' §5.5 does after a fork): ``a``'s nodes are
    followed down, each with the convex cell it bounds (a point set, from the
    scene box), and where ``a`` reaches a leaf that does not decide the answer
    (*out* for a union, *in* for an intersection) the part of ``b`` inside
    that cell is copied there, without the nodes whose plane misses the cell.
    Nodes of ``a`` whose plane misses their cell are dropped too."""
    if op not in ("union", "intersection"):
        raise ValueError(f"merge_shadow_trees: op must be union or intersection, got {op!r}")
    decides, passes = (LEAF_IN, LEAF_OUT) if op == "union" else (LEAF_OUT, LEAF_IN)
    out = ShadowBSP(a.box_lo, a.box_hi, a.eps)
    out.volumes = a.volumes + b.volumes
    root_slot = [LEAF_OUT]
    box = volume_vertices(np.zeros((0, 4)), a.box_lo, a.box_hi, a.eps)  # the scene box's corners
    stack = [(a.root, b.root, box, (None, 0))]
    while stack:
        na, nb, vs, sl = stack.pop()
        if na == decides or nb == decides:
            _put(out, root_slot, sl, decides)
            continue
        if na == passes:
            if nb == passes:
                _put(out, root_slot, sl, passes)
            else:
                _restrict_into(out, b, nb, vs, root_slot, sl)
            continue
        if nb == passes:
            _restrict_into(out, a, na, vs, root_slot, sl)
            continue
        f, bk = _split_points(vs, a.plane[na], a.eps)
        if bk is None:
            stack.append((a.front[na], nb, vs, sl))
        elif f is None:
            stack.append((a.back[na], nb, vs, sl))
        else:
            k = _emit(out, a.plane[na])
            _put(out, root_slot, sl, k)
            stack.append((a.back[na], nb, bk, (k, 1)))
            stack.append((a.front[na], nb, f, (k, 0)))
    out.root = root_slot[0]
    if out.root >= 0:
        assert out.root == 0
    return out


# ----------------------------------------------------------------------------- scene polygons


def occluder_polygons(scene: Scene):
    """Convex polygons that block light: every non-light face (a non-convex face
    is taken as its triangles).  Returns (list of (k, 3) arrays, face of each)."""
    polys, faces = [], []
    off = scene.face_offsets
    for f in range(scene.n_faces):
        if scene.face_kind[f] == FACE_KIND_LIGHT:
            continue
        p = scene.points[scene.face_vertices[off[f]:off[f + 1]]]
        if is_convex(p):
            polys.append(p)
            faces.append(f)
        else:
            for t in np.nonzero(scene.triangle_face == f)[0]:
                polys.append(scene.points[scene.triangles[t]])
                faces.append(f)
    return polys, np.array(faces, np.int32)


def face_polygon(scene: Scene, f: int):
    off = scene.face_offsets
    return scene.points[scene.face_vertices[off[f]:off[f + 1]]]


@dataclass
class VolumeSet:
    """Flat penumbra/umbra volume lists (planes ``(K, 4)``, per-volume start and count)."""

    pen_planes: np.ndarray
    pen_start: np.ndarray
    pen_count: np.ndarray
    umb_planes: np.ndarray
    umb_start: np.ndarray
    umb_count: np.ndarray

    @staticmethod
    def build(pen: list, umb: list) -> "VolumeSet":
        def flat(vs):
            if not vs:
                return np.zeros((0, 4)), np.zeros(0, np.int64), np.zeros(0, np.int64)
            cnt = np.array([v.shape[0] for v in vs], np.int64)
            st = np.concatenate([[0], np.cumsum(cnt)[:-1]])
            return np.ascontiguousarray(np.concatenate(vs)), st, cnt
        return VolumeSet(*flat(pen), *flat(umb))

    @property
    def n_penumbra(self):
        return int(self.pen_start.shape[0])

    @property
    def n_umbra(self):
        return int(self.umb_start.shape[0])


def source_volumes(polys, poly_face, source, source_face, eps) -> VolumeSet:
    """Shadow volumes of every occluder polygon (except the source's own face) w.r.t. ``source``."""
    pen, umb = [], []
    for p, f in zip(polys, poly_face):
        if f == source_face:
            continue
        a, b = shadow_volumes(p, source, eps)
        pen += a
        umb += b
    return VolumeSet.build(pen, umb)


def classify(points, vols, eps, shots=None):
    """Classes (``LIT``/``PENUMBRA``/``UMBRA``) of points against volume sets.

    ``vols``: one :class:`VolumeSet` (returns (n,) int8) or a list of them
    (returns (n, len) int8, one column per set).
    """
    single = isinstance(vols, VolumeSet)
    vl = [vols] if single else list(vols)
    pts = np.ascontiguousarray(np.asarray(points, float).reshape(-1, 3))
    out = np.zeros((pts.shape[0], max(1, len(vl))), np.int8)
    if vl:
        cat = _concat_sets(vl)
        classify_points_volumes(pts, *cat, eps, out)
    return out[:, 0] if single else out[:, :len(vl)]


def _concat_sets(vl):
    def part(planes, start, count, k):
        return planes, start, count, np.full(start.shape[0], k, np.int64)
    pp, ps, pc, pk, up, us, uc, uk = [], [], [], [], [], [], [], []
    po = uo = 0
    for k, v in enumerate(vl):
        pp.append(v.pen_planes)
        ps.append(v.pen_start + po)
        pc.append(v.pen_count)
        pk.append(np.full(v.pen_start.shape[0], k, np.int64))
        po += v.pen_planes.shape[0]
        up.append(v.umb_planes)
        us.append(v.umb_start + uo)
        uc.append(v.umb_count)
        uk.append(np.full(v.umb_start.shape[0], k, np.int64))
        uo += v.umb_planes.shape[0]
    c = np.concatenate
    return (np.ascontiguousarray(c(pp)), c(ps), c(pc), c(pk), np.ascontiguousarray(c(up)), c(us), c(uc), c(uk))


# ----------------------------------------------------------------------------- Chin–Feiner / area-driven


class _PolyNode:
    __slots__ = ("plane", "polys", "front", "back")

    def __init__(self, plane, polys):
        self.plane = plane
        self.polys = polys  # list of (id, polygon)
        self.front = None
        self.back = None


def build_polygon_bsp(polys, eps, candidates=8, rng=None):
    """Autopartition BSP of convex polygons (splitter: fewest splits among a few candidates).

    ``polys``: list of (id, polygon).  Returns (root, number of fragments)."""
    rng = np.random.default_rng(0) if rng is None else rng

    def build(items):
        if not items:
            return None
        cand = list(range(min(candidates, len(items))))
        best, best_cost = 0, None
        for ci in cand:
            pl = polygon_plane(items[ci][1])
            splits = 0
            for _, q in items:
                d = q @ pl[:3] - pl[3]
                if d.max() > eps and d.min() < -eps:
                    splits += 1
            if best_cost is None or splits < best_cost:
                best, best_cost = ci, splits
        pl = polygon_plane(items[best][1])
        node = _PolyNode(pl, [])
        fr, bk = [], []
        for pid, q in items:
            d = q @ pl[:3] - pl[3]
            if np.all(np.abs(d) <= eps):
                node.polys.append((pid, q))
                continue
            f, b = split_polygon(q, pl, eps)
            if f is not None:
                fr.append((pid, f))
            if b is not None:
                bk.append((pid, b))
        node.front = build(fr)
        node.back = build(bk)
        return node

    return build(list(polys))


def _count_nodes(node):
    if node is None:
        return 0, 0
    a, fa = _count_nodes(node.front)
    b, fb = _count_nodes(node.back)
    return 1 + a + b, len(node.polys) + fa + fb


def shadow_fragments(scene: Scene, method: str = "area_driven", *, source_face: int | None = None,
                     return_fragments: bool = False):
    """Fragment the scene's polygons along the shadows of one area source (§5.3-5.5).

    ``method``: ``"chin_feiner"`` splits the source up front by every polygon
    plane that cuts it and runs the front-to-back traversal once per piece,
    each with empty shadow trees (§5.4); ``"area_driven"`` traverses with the
    whole source and splits it only at a node whose plane cuts it, forking with
    copies of the trees and merging them back (§5.5).  Every receiving
    polygon is filtered by the penumbra and umbra trees into lit, penumbra and
    umbra fragments; later pieces refine the fragments made by earlier ones.

    Returns a dict: input polygons, output polygons (fragments), source pieces
    (up-front), forks, fragments per class, tree nodes, seconds.
    """
    if method not in ("chin_feiner", "area_driven"):
        raise SolverError(f"shadow_fragments: method must be chin_feiner or area_driven, got {method!r}")
    t0 = time.perf_counter()
    diag = scene.scene_diagonal() or 1.0
    eps = 1e-9 * diag
    lo = scene.points.min(axis=0) - 0.01 * diag
    hi = scene.points.max(axis=0) + 0.01 * diag
    if source_face is None:
        e = scene.face_emission @ LUMINANCE
        source_face = int(np.argmax(e))
    src = convex_hull_polygon(face_polygon(scene, source_face))
    polys, pf = occluder_polygons(scene)
    items = [(i, p) for i, (p, f) in enumerate(zip(polys, pf)) if f != source_face]
    n_input = len({int(pf[i]) for i, _ in items})
    root = build_polygon_bsp(items, eps)
    # fragments per BSP polygon piece: list of convex polygons (with the latest class)
    frags: dict = {}
    counters = dict(forks=0, filtered=0)

    def process(pid, poly, piece, state):
        key = id(poly)
        cur = frags.get(key)
        if cur is None:
            cur = [(poly, None)]
        pl = polygon_plane(poly)
        ds = piece @ pl[:3] - pl[3]
        if ds.max() > eps:  # the polygon faces (part of) the source: it receives, so it is fragmented
            new = []
            for fp, was in cur:
                for q, in_pen in state["pen"].filter_polygon(fp):
                    if not in_pen:
                        new.append((q, _combine(was, LIT)))
                        continue
                    for r, in_umb in state["umb"].filter_polygon(q):
                        new.append((r, _combine(was, UMBRA if in_umb else PENUMBRA)))
            counters["filtered"] += 1
            cur = new
        frags[key] = cur
        pen, umb = shadow_volumes(poly, piece, eps)
        for v in pen:
            state["pen"].insert(v)
        for v in umb:
            state["umb"].insert(v)

    def shoot(piece, node, state):
        if node is None:
            return
        d = piece @ node.plane[:3] - node.plane[3]
        if d.min() >= -eps or d.max() <= eps:
            # the source on one side (or in the plane): that side's subtree is nearer
            if d.min() >= -eps:
                near, far = node.front, node.back
            else:
                near, far = node.back, node.front
            shoot(piece, near, state)
            for pid, poly in node.polys:
                process(pid, poly, piece, state)
            shoot(piece, far, state)
            return
        # the node's plane cuts the source: fork (area-driven only; Chin-Feiner pre-split)
        counters["forks"] += 1
        sp, sn = split_polygon(piece, node.plane, eps)
        # the second branch works on copies; the first on the trees themselves, which the
        # merge below replaces
        st2 = dict(pen=state["pen"].copy(), umb=state["umb"].copy())
        st1 = dict(pen=state["pen"], umb=state["umb"])
        shoot(sp, node, st1)
        shoot(sn, node, st2)
        # merge the branches' trees (§5.5): a point is in the penumbra (or umbra) of the
        # whole piece if it is in the penumbra of either half, and in its umbra if it is in
        # the umbrae of both halves (penumbra trees hold the umbrae too)
        state["pen"] = merge_shadow_trees(st1["pen"], st2["pen"], "union")
        state["umb"] = merge_shadow_trees(st1["umb"], st2["umb"], "intersection")

    if method == "chin_feiner":
        pieces = [src]
        planes = _dedupe([polygon_plane(p) for _, p in items])
        for pl in planes:
            nxt = []
            for s in pieces:
                f, b = split_polygon(s, pl, eps)
                if f is not None and b is not None:
                    nxt += [f, b]
                else:
                    nxt.append(s)
            pieces = nxt
    else:
        pieces = [src]
    nodes_max = 0
    for piece in pieces:
        state = dict(pen=ShadowBSP(lo, hi, eps), umb=ShadowBSP(lo, hi, eps))
        shoot(piece, root, state)
        nodes_max = max(nodes_max, state["pen"].n_nodes + state["umb"].n_nodes)
    cls = [LIT if c is None else c for v in frags.values() for _, c in v]
    n_bsp, n_bsp_polys = _count_nodes(root)
    return dict(method=method, input_polygons=n_input, bsp_fragments=n_bsp_polys, output_polygons=len(cls),
                source_pieces=len(pieces), forks=counters["forks"], lit=cls.count(LIT),
                penumbra=cls.count(PENUMBRA), umbra=cls.count(UMBRA), shadow_tree_nodes=nodes_max,
                time_s=time.perf_counter() - t0,
                **({"fragments": [(q, LIT if c is None else c) for v in frags.values() for q, c in v]}
                   if return_fragments else {}))


def _combine(was, now):
    """Class of a fragment over several source pieces: lit (umbra) only if lit (umbra) for all."""
    if was is None or was == now:
        return now
    return PENUMBRA


# ----------------------------------------------------------------------------- adaptive solver
