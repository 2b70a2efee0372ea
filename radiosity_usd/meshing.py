"""Receiver meshing: conforming longest-edge bisection, vertex splitting, subsource trees.

Every scene triangle is refined by longest-edge bisection (Rivara) until no
edge is longer than the face's maximum edge length.  A round marks the longest
edge of every triangle that is too long, closes the marking (a triangle with
any marked edge also marks its longest edge), then splits each marked triangle
at the midpoint of its longest edge and, in the same round, its two halves at
their marked edges.  Because an edge is split exactly when it is marked, on
both of its sides, the result has no T-junctions ("shared edges split
identically on both sides"), and every new point is the exact midpoint of two
existing points, so it lies on the original surface.  Bisection of the longest
edge never lets the smallest angle fall below half the smallest input angle.
(The adaptive solver may instead put a new point where a shadow boundary
crosses the edge, :meth:`Forest.refine_marked`'s ``split_at``: still on the
edge, so on the surface and conforming, but without that angle bound.)

Each split is recorded as a binary tree (a node per triangle ever made); the
leaves are the *elements*.  Nodes are numbered in depth-first pre-order, face
by face, so the subtree of a node and its leaves are contiguous ranges: the
solver shoots subtrees ("subsources", thesis §3.4) and sums element values over
leaf ranges.

Radiosity is stored at *vertices*: a refined point shared by elements of the
same side of faces that meet smoothly (same material, dihedral angle below the
crease angle) is one vertex; across creases, material boundaries and between
the two sides of a double-sided face it is split, so each vertex has one
normal, one reflectance and one value.  The split copies sit at the same
position, so the output stays crack-free.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from .contacts import cut_contacts
from .errors import SolverError
from .scene import FACE_KIND_OCCLUDER, FACE_KIND_SURFACE, LUMINANCE, Scene

#: relative tolerance of length comparisons in the refinement (rounding-level)
LENGTH_TOL = 1e-9



@dataclass
class ReceiverMesh:
    """The refined scene: points, split vertices, elements and the subsource tree.

    Lengths are metres (world), areas m^2, emission is radiosity E = pi L_e (W m^-2).
    """

    # refined points, shared topology (before vertex splitting)
    ref_points: np.ndarray  # (Q, 3) world metres
    ref_local: np.ndarray  # (Q, 3) local stage units of the owning prim
    ref_parents: np.ndarray  # (Q, 2) int32, the ends of the edge a new point split; -1 for scene points
    # vertices
    vertex_point: np.ndarray  # (V,) int32 refined point
    vertex_sample: np.ndarray  # (V, 3) where the vertex's radiosity is evaluated (see sample_positions)
    vertex_normal: np.ndarray  # (V, 3) unit
    vertex_reflectance: np.ndarray  # (V, 3)
    vertex_emission: np.ndarray  # (V, 3) W m^-2
    vertex_receiver: np.ndarray  # (V,) bool: takes light (a surface's, not under a block)
    vertex_face: np.ndarray  # (V,) int32 a face the vertex lies on
    vertex_side: np.ndarray  # (V,) int8, 0 front, 1 back of a double-sided face
    # elements (tree leaves, in pre-order)
    element_vertices: np.ndarray  # (E, 3) int32 vertices, wound as the face (back: reversed)
    element_face: np.ndarray  # (E,) int32
    element_side: np.ndarray  # (E,) int8
    element_area: np.ndarray  # (E,) m^2
    element_emission: np.ndarray  # (E, 3) W m^-2
    # subsource tree
    node_points: np.ndarray  # (N, 3, 3) world metres
    node_normal: np.ndarray  # (N, 3) unit, the emitting side
    node_centroid: np.ndarray  # (N, 3)
    node_area: np.ndarray  # (N,)
    node_edge: np.ndarray  # (N,) longest edge
    node_child_start: np.ndarray  # (N,) int32 into node_children
    node_child_count: np.ndarray  # (N,) int32
    node_children: np.ndarray  # (C,) int32
    node_leaf_start: np.ndarray  # (N,) int32
    node_leaf_stop: np.ndarray  # (N,) int32
    # patches: one per face side, the unit progressive refinement shoots
    patch_face: np.ndarray  # (S,) int32
    patch_side: np.ndarray  # (S,) int8
    patch_node_start: np.ndarray  # (S,) int32 (roots of the patch are the nodes at depth 0 in the range)
    patch_node_stop: np.ndarray
    patch_leaf_start: np.ndarray
    patch_leaf_stop: np.ndarray
    patch_roots: list  # per patch, int32 array of root nodes
    element_raw: np.ndarray | None = None  # (E,) int64 forest node of each element (see Forest)
    element_hidden: np.ndarray | None = None  # (E,) bool: under a surface standing on the face (contacts)
    vertex_hidden: np.ndarray | None = None  # (V,) bool: a vertex of hidden elements (written, not lit)

    @property
    def n_vertices(self) -> int:
        return int(self.vertex_point.shape[0])

    @property
    def n_elements(self) -> int:
        return int(self.element_vertices.shape[0])

    @property
    def element_patch(self) -> np.ndarray:
        out = np.empty(self.n_elements, np.int32)
        for p in range(self.patch_face.shape[0]):
            out[self.patch_leaf_start[p] : self.patch_leaf_stop[p]] = p
        return out


def default_max_edge(scene: Scene) -> float:
    """Default maximum element edge (metres): 1/32 of the scene's bounding-box diagonal."""
    d = scene.scene_diagonal()
    return d / 32.0 if d > 0 else 1.0


def face_max_edges(
    scene: Scene, max_edge: float, *, max_subsource_power: float = 0.05, min_area: float | None = None
) -> np.ndarray:
    """Per-face maximum edge: ``max_edge``, smaller on emitters so that one element
    emits at most ``max_subsource_power`` of the total emitted power (thesis §3.4 iii)."""
    F = scene.n_faces
    h = np.full(F, float(max_edge))
    if F == 0:
        return h
    area = face_areas(scene)
    e_lum = math.pi * (scene.face_emission @ LUMINANCE)
    sides = np.where(scene.face_double_sided, 2.0, 1.0)
    power = e_lum * area * sides
    total = power.sum()
    if total > 0 and max_subsource_power > 0:
        emit = e_lum > 0
        a_max = max_subsource_power * total / e_lum[emit]
        # an element with longest edge h has area <= sqrt(3)/4 h^2
        h[emit] = np.minimum(h[emit], np.maximum(np.sqrt(4.0 * a_max / math.sqrt(3.0)), MIN_EMITTER_EDGE * max_edge))
    # per-prim limits (RadiosityAPI): a shorter maximum edge, and no element smaller
    # than the minimum area (an element with longest edge h has area >= h^2 / 4 for
    # the bisection's right triangles, so h stays >= 2 sqrt(A_min)); NaN = not set
    per_face = getattr(scene, "face_max_edge", None)
    if per_face is not None:
        h = np.fmin(h, per_face)
    face_min = getattr(scene, "face_min_area", None)
    if face_min is None:
        face_min = np.full(F, np.nan)
    if min_area is not None:
        face_min = np.where(np.isnan(face_min), float(min_area), face_min)
    h = np.fmax(h, 2.0 * np.sqrt(face_min))
    return h


#: emitters are refined at most to this fraction of the maximum edge
MIN_EMITTER_EDGE = 1.0 / 16.0

#: refuse to mesh more elements than this (about 1 GB of solver state)
MAX_ELEMENTS = 20_000_000


def estimate_elements(scene: Scene, h_face: np.ndarray) -> int:
    """Upper-bound estimate of the element count: area / (area of a triangle with edge h / 2)."""
    area = face_areas(scene)
    sides = np.where(scene.face_double_sided, 2.0, 1.0)
    return int(np.sum(sides * (area / (math.sqrt(3.0) / 4.0 * (h_face / 2.0) ** 2) + 2.0 * np.diff(scene.face_offsets))))


def face_areas(scene: Scene) -> np.ndarray:
    t = scene.triangles
    p = scene.points
    a = 0.5 * np.linalg.norm(np.cross(p[t[:, 1]] - p[t[:, 0]], p[t[:, 2]] - p[t[:, 0]]), axis=1)
    return np.bincount(scene.triangle_face, weights=a, minlength=scene.n_faces)


def face_normals(scene: Scene) -> np.ndarray:
    """Unit Newell normal of every face (front side); zero for degenerate faces."""
    F = scene.n_faces
    if F == 0:
        return np.zeros((0, 3))
    off = scene.face_offsets
    K = int(off[-1])
    nxt = np.arange(1, K + 1)
    nxt[off[1:] - 1] = off[:-1]
    p = scene.points[scene.face_vertices]
    q = scene.points[scene.face_vertices[nxt]]
    terms = np.stack(
        [
            (p[:, 1] - q[:, 1]) * (p[:, 2] + q[:, 2]),
            (p[:, 2] - q[:, 2]) * (p[:, 0] + q[:, 0]),
            (p[:, 0] - q[:, 0]) * (p[:, 1] + q[:, 1]),
        ],
        axis=1,
    )
    n = np.add.reduceat(terms, off[:-1], axis=0)
    ln = np.linalg.norm(n, axis=1)
    return np.where(ln[:, None] > 0, n / np.where(ln > 0, ln, 1.0)[:, None], 0.0)


class Forest:
    """The bisection forest under construction: refined points, every node ever
    made (triangle, parent, face; raw ids in creation order) and the current
    leaves.  :func:`_refine` drives it to a uniform maximum edge;
    :meth:`refine_marked` splits chosen leaves once, conformingly (adaptive
    subdivision, :mod:`radiosity_usd.solve.adaptive`)."""

    def __init__(self, points, local, tris, tri_face):
        self.pts = points.copy()
        self.loc = local.copy()
        self.parents = np.full((points.shape[0], 2), -1, np.int32)
        self._tri = [tris.astype(np.int64)]
        self._parent = [np.full(tris.shape[0], -1, np.int64)]
        self._face = [tri_face.astype(np.int64)]
        self.n_nodes = tris.shape[0]
        self.cur = tris.astype(np.int64)
        self.cur_node = np.arange(tris.shape[0], dtype=np.int64)
        self.cur_face = tri_face.astype(np.int64)
        #: nodes hidden under a surface standing on their face (:mod:`radiosity_usd.contacts`);
        #: their descendants inherit it
        self.hidden_nodes = np.zeros(0, np.int64)

    @property
    def node_tri(self):
        if len(self._tri) > 1:
            self._tri = [np.concatenate(self._tri)]
        return self._tri[0]

    @property
    def node_parent(self):
        if len(self._parent) > 1:
            self._parent = [np.concatenate(self._parent)]
        return self._parent[0]

    @property
    def node_face(self):
        if len(self._face) > 1:
            self._face = [np.concatenate(self._face)]
        return self._face[0]

    def _edges(self):
        cur, pts = self.cur, self.pts
        rows = np.arange(cur.shape[0])
        a, b, c = cur[:, 0], cur[:, 1], cur[:, 2]
        L = np.stack(
            [
                np.linalg.norm(pts[b] - pts[a], axis=1),
                np.linalg.norm(pts[c] - pts[b], axis=1),
                np.linalg.norm(pts[a] - pts[c], axis=1),
            ],
            axis=1,
        )
        # longest edge, ties (within LENGTH_TOL) broken by the local edge order, so that
        # a rigid motion or change of units, which only perturbs lengths by rounding,
        # picks the same edges
        top = L.max(axis=1)
        lmax = np.argmax(L >= (top * (1.0 - LENGTH_TOL))[:, None], axis=1)
        return rows, top, lmax

    def longest_edge(self):
        """(leaf rows,) longest-edge length and the (a, b) point ids of that edge."""
        rows, top, lmax = self._edges()
        a = self.cur[rows, lmax]
        b = self.cur[rows, (lmax + 1) % 3]
        return top, a, b

    def apply_cut(self, cut) -> None:
        """Split the leaves that :func:`radiosity_usd.contacts.cut_contacts` cut (``cut``
        was made from ``cur`` / ``cur_face`` over ``pts``): each such leaf gets its pieces
        as children."""
        n_new = cut.points.shape[0] - self.pts.shape[0]
        if n_new < 0:
            raise SolverError("a contact cut must keep the forest's points")
        src = np.asarray(cut.triangle_source, np.int64)
        counts = np.bincount(src, minlength=self.cur.shape[0])
        same = counts[src] == 1
        same &= np.all(cut.triangles == self.cur[src], axis=1)
        self.pts, self.loc = cut.points, cut.local
        self.parents = np.concatenate([self.parents, np.full((n_new, 2), -1, np.int32)])
        new = np.nonzero(~same)[0]
        node = np.where(same, self.cur_node[src], -1)
        ids = self.n_nodes + np.arange(new.size)
        node[new] = ids
        self._tri.append(cut.triangles[new].astype(np.int64))
        self._parent.append(self.cur_node[src[new]])
        self._face.append(self.cur_face[src[new]])
        self.n_nodes += new.size
        self.cur = cut.triangles.astype(np.int64)
        self.cur_face = self.cur_face[src]
        self.cur_node = node
        self.hidden_nodes = np.union1d(self.hidden_nodes, node[cut.triangle_hidden])

    def refine_marked(self, need, split_at=None):
        """Split every leaf row with ``need`` at its longest edge, with conforming closure.
        ``split_at(pa, pb)``, if given, returns for every edge to split (its end points,
        ``(E, 3)`` each) the parameter t of the new point ``pa + t (pb - pa)``; else the
        new points are midpoints.  Returns the number of new points."""
        rows, top, lmax = self._edges()
        if not np.any(need):
            return 0
        return self._round(rows, lmax, need, split_at)

    def _round(self, rows, lmax, need, split_at=None):
        cur = self.cur
        pts = self.pts
        a, b, c = cur[:, 0], cur[:, 1], cur[:, 2]
        ea = np.stack([a, b, c], axis=1)
        eb = np.stack([b, c, a], axis=1)
        keys = (np.minimum(ea, eb) << 32) | np.maximum(ea, eb)
        longest = keys[rows, lmax]
        marked = np.unique(longest[need])
        # closure: a triangle with a marked edge must split its longest edge too
        while True:
            has = np.isin(keys, marked).any(axis=1)
            extra = longest[has]
            extra = extra[~np.isin(extra, marked)]
            if extra.size == 0:
                break
            marked = np.union1d(marked, extra)
        # one new point per marked edge: its midpoint, or where split_at puts it
        # (the edge key orders its ends, so both triangles of an edge get the same point)
        ma = (marked >> 32).astype(np.int64)
        mb = (marked & 0xFFFFFFFF).astype(np.int64)
        base = pts.shape[0]
        new_pts = 0.5 * (pts[ma] + pts[mb])
        new_loc = 0.5 * (self.loc[ma] + self.loc[mb])
        if split_at is not None:
            t = np.asarray(split_at(pts[ma], pts[mb]), float)
            off = t != 0.5
            if off.any():
                to = t[off][:, None]
                new_pts[off] = pts[ma[off]] + to * (pts[mb[off]] - pts[ma[off]])
                new_loc[off] = self.loc[ma[off]] + to * (self.loc[mb[off]] - self.loc[ma[off]])
        self.pts = np.concatenate([pts, new_pts])
        self.loc = np.concatenate([self.loc, new_loc])
        self.parents = np.concatenate([self.parents, np.stack([ma, mb], axis=1).astype(np.int32)])
        pos = np.searchsorted(marked, keys)
        posc = np.minimum(pos, marked.size - 1)
        found = marked[posc] == keys
        mid = np.where(found, base + posc, -1)
        split = found.any(axis=1)

        # rotate each split triangle so that its longest edge is (va, vb)
        s = np.nonzero(split)[0]
        r = lmax[s]
        va = cur[s, r]
        vb = cur[s, (r + 1) % 3]
        vc = cur[s, (r + 2) % 3]
        m = mid[s, r]
        m2 = mid[s, (r + 1) % 3]  # on (vb, vc), belongs to the second half
        m3 = mid[s, (r + 2) % 3]  # on (vc, va), belongs to the first half
        parent_nodes = self.cur_node[s]
        faces_s = self.cur_face[s]
        ns = s.size
        n_nodes = self.n_nodes
        # first bisection: halves T1 = (va, m, vc), T2 = (m, vb, vc), both new nodes
        t1_id = n_nodes + np.arange(ns)
        t2_id = n_nodes + ns + np.arange(ns)
        n_nodes += 2 * ns
        new_tri = [np.stack([va, m, vc], 1), np.stack([m, vb, vc], 1)]
        new_parent = [parent_nodes, parent_nodes]
        new_face = [faces_s, faces_s]
        leaves_tri = []
        leaves_node = []
        leaves_face = []
        # halves that split again at their other marked edge
        k1 = m3 >= 0
        k2 = m2 >= 0
        for keep, tid, tri_a, tri_b in (
            (k1, t1_id, np.stack([va, m, m3], 1), np.stack([m3, m, vc], 1)),
            (k2, t2_id, np.stack([m, vb, m2], 1), np.stack([m, m2, vc], 1)),
        ):
            nk = int(keep.sum())
            ida = n_nodes + np.arange(nk)
            idb = n_nodes + nk + np.arange(nk)
            n_nodes += 2 * nk
            new_tri += [tri_a[keep], tri_b[keep]]
            new_parent += [tid[keep], tid[keep]]
            new_face += [faces_s[keep], faces_s[keep]]
            leaves_tri += [tri_a[keep], tri_b[keep]]
            leaves_node += [ida, idb]
            leaves_face += [faces_s[keep], faces_s[keep]]
        # halves that stay whole this round are leaves
        leaves_tri += [np.stack([va, m, vc], 1)[~k1], np.stack([m, vb, vc], 1)[~k2]]
        leaves_node += [t1_id[~k1], t2_id[~k2]]
        leaves_face += [faces_s[~k1], faces_s[~k2]]
        # node arrays must follow id order: T1 block, T2 block, then (T1a, T1b), (T2a, T2b)
        self._tri += new_tri
        self._parent += new_parent
        self._face += new_face
        self.n_nodes = n_nodes
        keep_rows = ~split
        self.cur = np.concatenate([cur[keep_rows]] + leaves_tri)
        self.cur_node = np.concatenate([self.cur_node[keep_rows]] + leaves_node)
        self.cur_face = np.concatenate([self.cur_face[keep_rows]] + leaves_face)
        return int(marked.size)


def _refine_forest(points, local, tris, tri_face, h_face) -> Forest:
    """Conforming longest-edge bisection until every edge is at most its face's ``h_face``."""
    return refine_to(Forest(points, local, tris, tri_face), h_face)


def refine_to(fo: Forest, h_face) -> Forest:
    """Refine ``fo`` in place until every leaf edge is at most its face's ``h_face``."""
    for _round in range(64):
        if fo.cur.shape[0] == 0:
            break
        rows, top, lmax = fo._edges()
        need = top > h_face[fo.cur_face] * (1.0 + LENGTH_TOL)
        if not need.any():
            break
        fo._round(rows, lmax, need)
    else:  # pragma: no cover - 64 rounds halve edges 2^32 times
        raise RuntimeError("mesh refinement did not terminate")
    return fo


def _refine(points, local, tris, tri_face, h_face):
    """Conforming longest-edge bisection.  Returns refined points and the node tree."""
    fo = _refine_forest(points, local, tris, tri_face, h_face)
    return fo.pts, fo.loc, fo.parents, fo.node_tri, fo.node_parent, fo.node_face


def _preorder(node_parent: np.ndarray, node_face: np.ndarray):
    """Depth-first pre-order of the forest, roots sorted by face (stable), children
    in increasing id: ``(pre, counts, starts, child_sorted, size)`` with ``pre`` the
    nodes in that order, the children of node n at
    ``child_sorted[starts[n]:starts[n] + counts[n]]`` and ``size`` the nodes in
    every subtree (forest ids).  Vectorised one tree level at a time: subtree
    sizes bottom-up, then every node's place top-down (its parent's place, plus
    one, plus the sizes of the siblings before it)."""
    N = node_parent.shape[0]
    is_child = node_parent >= 0
    child_ids = np.nonzero(is_child)[0]
    order = np.argsort(node_parent[child_ids], kind="stable")
    child_sorted = child_ids[order]
    counts = np.bincount(node_parent[child_ids], minlength=N)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    roots = np.nonzero(~is_child)[0]
    roots = roots[np.argsort(node_face[roots], kind="stable")]
    # the levels: each the children of the one before, grouped by parent in its order
    levels = [roots]
    while True:
        cur = levels[-1]
        c = counts[cur]
        total = int(c.sum())
        if total == 0:
            break
        first = np.repeat(starts[cur] - (np.cumsum(c) - c), c) + np.arange(total)
        levels.append(child_sorted[first])
    if sum(lv.size for lv in levels) != N:
        raise SolverError("the bisection forest has a cycle")  # pragma: no cover
    size = np.ones(N, np.int64)
    for lv in levels[:0:-1]:
        size += np.bincount(node_parent[lv], weights=size[lv], minlength=N).astype(np.int64)
    place = np.empty(N, np.int64)
    place[roots] = np.cumsum(size[roots]) - size[roots]
    for lv in levels[1:]:
        par = node_parent[lv]
        # a level lists siblings together, in increasing id: sizes of those before
        before = np.cumsum(size[lv]) - size[lv]
        group_first = np.r_[True, par[1:] != par[:-1]]
        base = np.maximum.accumulate(np.where(group_first, before, 0))
        place[lv] = place[par] + 1 + before - base
    pre = np.empty(N, np.int64)
    pre[place] = np.arange(N)
    return pre, counts, starts, child_sorted, size


def build_receiver_mesh(
    scene: Scene,
    max_edge: float | None = None,
    *,
    crease_angle_deg: float = 20.0,
    max_subsource_power: float = 0.05,
    min_area: float | None = None,
) -> ReceiverMesh:
    """Mesh every face of the scene (receivers and emitters) for the solver."""
    if max_edge is None:
        max_edge = default_max_edge(scene)
    h_face = _checked_face_edges(scene, max_edge, max_subsource_power, min_area)
    return assemble_mesh(scene, meshed_forest(scene, h_face), crease_angle_deg)


def _checked_face_edges(scene, max_edge, max_subsource_power, min_area):
    if not (max_edge > 0 and math.isfinite(max_edge)):
        raise ValueError(f"max_edge must be a positive length in metres, got {max_edge}")
    h_face = face_max_edges(scene, max_edge, max_subsource_power=max_subsource_power, min_area=min_area)
    est = estimate_elements(scene, h_face)
    if est > MAX_ELEMENTS:
        raise SolverError(
            f"meshing to a maximum edge of {max_edge:.4g} m would make about {est:,} elements "
            f"(limit {MAX_ELEMENTS:,}); raise --max-edge"
        )
    return h_face


def build_nested_meshes(
    scene: Scene,
    coarse_edge: float,
    max_edge: float,
    *,
    crease_angle_deg: float = 20.0,
    max_subsource_power: float = 0.05,
    min_area: float | None = None,
):
    """Two meshes of the scene from one bisection forest: ``coarse`` (edges at most
    ``coarse_edge``), then ``fine``, the same forest refined on to ``max_edge``.
    Every fine element lies inside one coarse element of its face and side (its
    forest ancestor).  Returns ``(coarse, fine, node_parent)``, the forest's parent
    of every node (raw ids, as in ``element_raw``; -1 at the roots)."""
    h_fine = _checked_face_edges(scene, max_edge, max_subsource_power, min_area)
    h_coarse = np.maximum(_checked_face_edges(scene, coarse_edge, max_subsource_power, min_area), h_fine)
    fo = meshed_forest(scene, h_coarse)
    coarse = assemble_mesh(scene, fo, crease_angle_deg)
    refine_to(fo, h_fine)
    fine = assemble_mesh(scene, fo, crease_angle_deg)
    return coarse, fine, fo.node_parent


def meshed_forest(scene: Scene, h_face: np.ndarray) -> Forest:
    """The bisection forest of every meshed face, refined to the per-face maximum edge."""
    meshed = scene.face_kind[scene.triangle_face] != FACE_KIND_OCCLUDER
    fo = _refine_forest(scene.points, scene.local_points, scene.triangles[meshed], scene.triangle_face[meshed], h_face)
    # contact lines cut the refined elements they cross (their pieces become children)
    fo.apply_cut(cut_contacts(scene, fo.pts, fo.loc, fo.cur, fo.cur_face))
    return fo


def assemble_mesh(scene: Scene, fo: Forest, crease_angle_deg: float = 20.0) -> ReceiverMesh:
    """The solver's :class:`ReceiverMesh` of a bisection forest (pre-order trees,
    patches, back-side copies, split vertices).  ``element_raw`` maps every
    element to its forest node."""
    F = scene.n_faces
    pts, loc, parents = fo.pts, fo.loc, fo.parents
    node_tri, node_parent, node_face = fo.node_tri, fo.node_parent, fo.node_face
    pre, counts, starts, child_sorted, forest_size = _preorder(node_parent, node_face)
    N = pre.shape[0]
    new_id = np.empty(N, np.int64)
    new_id[pre] = np.arange(N)
    tri = node_tri[pre]
    face = node_face[pre]
    child_count = counts[pre]
    # children, in pre-order numbering, grouped by parent in pre-order
    child_start = np.zeros(N, np.int64)
    if N:
        child_start[1:] = np.cumsum(child_count)[:-1]
    children = new_id[child_sorted[np.repeat(starts[pre] - child_start, child_count)
                                   + np.arange(int(child_count.sum()))]]
    is_leaf = child_count == 0
    leaf_rank = np.cumsum(is_leaf) - is_leaf  # leaves before each node in pre-order
    size = forest_size[pre]  # subtree sizes in pre-order
    leaf_cum = np.concatenate([[0], np.cumsum(is_leaf)])
    leaf_start = leaf_rank
    leaf_stop = leaf_cum[np.arange(N) + size]

    # patches: per face, the front side; then back sides of double-sided faces
    face_first = np.full(F, -1, np.int64)
    face_last = np.full(F, -1, np.int64)
    if N:
        order_faces = face  # non-decreasing by construction
        ff = np.searchsorted(order_faces, np.arange(F), side="left")
        fl = np.searchsorted(order_faces, np.arange(F), side="right")
        face_first, face_last = ff, fl

    node_parts = [(tri, face, child_start, child_count, leaf_start, leaf_stop, np.zeros(N, np.int8), size, pre)]
    patch_face, patch_side, p_ns, p_ne, p_ls, p_le = [], [], [], [], [], []
    n_leaves = int(is_leaf.sum())
    for f in range(F):
        if face_first[f] < face_last[f]:
            patch_face.append(f)
            patch_side.append(0)
            p_ns.append(face_first[f])
            p_ne.append(face_last[f])
            p_ls.append(leaf_start[face_first[f]])
            p_le.append(leaf_start[face_last[f]] if face_last[f] < N else n_leaves)
    # back sides: copy the face's node range with reversed winding
    n_tot = N
    c_tot = children.shape[0]
    l_tot = n_leaves
    extra_children = []
    for f in np.nonzero(scene.face_double_sided)[0]:
        a0, a1 = face_first[f], face_last[f]
        if a0 >= a1:
            continue
        shift_n = n_tot - a0
        cs = child_start[a0:a1]
        c0 = cs.min() if a1 > a0 else 0
        c1 = (child_start[a0:a1] + child_count[a0:a1]).max()
        l0 = leaf_start[a0]
        l1 = leaf_start[a1] if a1 < N else n_leaves
        shift_l = l_tot - l0
        node_parts.append(
            (
                tri[a0:a1][:, ::-1].copy(),
                face[a0:a1],
                cs - c0 + c_tot,
                child_count[a0:a1],
                leaf_start[a0:a1] + shift_l,
                leaf_stop[a0:a1] + shift_l,
                np.ones(a1 - a0, np.int8),
                size[a0:a1],
                pre[a0:a1],
            )
        )
        extra_children.append(children[c0:c1] + shift_n)
        patch_face.append(int(f))
        patch_side.append(1)
        p_ns.append(n_tot)
        p_ne.append(n_tot + (a1 - a0))
        p_ls.append(l_tot)
        p_le.append(l_tot + (l1 - l0))
        n_tot += a1 - a0
        c_tot += c1 - c0
        l_tot += l1 - l0
    tri = np.concatenate([p[0] for p in node_parts])
    face = np.concatenate([p[1] for p in node_parts])
    child_start = np.concatenate([p[2] for p in node_parts])
    child_count = np.concatenate([p[3] for p in node_parts])
    leaf_start = np.concatenate([p[4] for p in node_parts])
    leaf_stop = np.concatenate([p[5] for p in node_parts])
    node_side = np.concatenate([p[6] for p in node_parts])
    subtree = np.concatenate([p[7] for p in node_parts])
    node_raw = np.concatenate([p[8] for p in node_parts])
    children = np.concatenate([children] + extra_children) if extra_children else children

    node_points = pts[tri]  # (N, 3, 3)
    cr = np.cross(node_points[:, 1] - node_points[:, 0], node_points[:, 2] - node_points[:, 0])
    cn = np.linalg.norm(cr, axis=1)
    node_area = 0.5 * cn
    fn = face_normals(scene)
    node_fallback = np.where(node_side[:, None] == 1, -fn[face], fn[face])
    node_normal = np.where(cn[:, None] > 0, cr / np.where(cn > 0, cn, 1.0)[:, None], node_fallback)
    node_centroid = node_points.mean(axis=1)
    node_edge = np.max(
        np.stack(
            [
                np.linalg.norm(node_points[:, 1] - node_points[:, 0], axis=1),
                np.linalg.norm(node_points[:, 2] - node_points[:, 1], axis=1),
                np.linalg.norm(node_points[:, 0] - node_points[:, 2], axis=1),
            ],
            axis=1,
        ),
        axis=1,
    )

    leaf_nodes = np.nonzero(child_count == 0)[0]  # already in leaf order (pre-order, then copies)
    elem_tri = tri[leaf_nodes]
    elem_face = face[leaf_nodes]
    elem_side = node_side[leaf_nodes]
    elem_area = node_area[leaf_nodes]
    E = elem_tri.shape[0]
    elem_hidden = _element_hidden(fo, node_raw[leaf_nodes], node_parent)

    # ------------------------------------------------------------- vertex splitting
    vid = _split_vertices(scene, elem_tri, elem_face, elem_side, fn, crease_angle_deg, elem_hidden)
    V = int(vid.max()) + 1 if E else 0
    element_vertices = vid.reshape(E, 3).astype(np.int32)
    corner_point = elem_tri.reshape(-1)
    vertex_point = np.zeros(V, np.int64)
    vertex_point[vid] = corner_point
    corner_face = np.repeat(elem_face, 3)
    corner_side = np.repeat(elem_side, 3)
    vertex_face = np.zeros(V, np.int64)
    vertex_face[vid] = corner_face
    vertex_side = np.zeros(V, np.int8)
    vertex_side[vid] = corner_side
    sign = np.where(corner_side == 1, -1.0, 1.0)
    w = np.repeat(elem_area, 3) + 1e-300
    nsum = np.zeros((V, 3))
    np.add.at(nsum, vid, fn[corner_face] * (sign * w)[:, None])
    nlen = np.linalg.norm(nsum, axis=1)
    fallback = fn[vertex_face] * np.where(vertex_side == 1, -1.0, 1.0)[:, None]
    vertex_normal = np.where(nlen[:, None] > 0, nsum / np.where(nlen > 0, nlen, 1.0)[:, None], fallback)
    emission_face = math.pi * scene.face_emission
    vertex_pos = pts[vertex_point]
    vertex_sample = sample_positions(vertex_pos, element_vertices, pts[elem_tri].mean(axis=1))
    # the hidden part of a face takes no light and shoots none
    vertex_hidden = np.zeros(V, bool)
    vertex_hidden[vid] = np.repeat(elem_hidden, 3)
    vertex_reflectance = scene.face_reflectance[vertex_face]
    vertex_emission = emission_face[vertex_face]
    element_emission = emission_face[elem_face]
    if elem_hidden.any():
        vertex_reflectance = np.where(vertex_hidden[:, None], 0.0, vertex_reflectance)
        vertex_emission = np.where(vertex_hidden[:, None], 0.0, vertex_emission)
        element_emission = np.where(elem_hidden[:, None], 0.0, element_emission)
    return ReceiverMesh(
        ref_points=pts,
        ref_local=loc,
        ref_parents=parents,
        vertex_point=vertex_point.astype(np.int32),
        vertex_sample=vertex_sample,
        vertex_normal=np.ascontiguousarray(vertex_normal),
        vertex_reflectance=np.ascontiguousarray(vertex_reflectance),
        vertex_emission=np.ascontiguousarray(vertex_emission),
        vertex_receiver=(scene.face_kind[vertex_face] == FACE_KIND_SURFACE) & ~vertex_hidden,
        vertex_face=vertex_face.astype(np.int32),
        vertex_side=vertex_side,
        element_vertices=element_vertices,
        element_face=elem_face.astype(np.int32),
        element_side=elem_side,
        element_area=elem_area,
        element_emission=np.ascontiguousarray(element_emission),
        node_points=np.ascontiguousarray(node_points),
        node_normal=np.ascontiguousarray(node_normal),
        node_centroid=np.ascontiguousarray(node_centroid),
        node_area=node_area,
        node_edge=node_edge,
        node_child_start=child_start.astype(np.int32),
        node_child_count=child_count.astype(np.int32),
        node_children=children.astype(np.int32),
        node_leaf_start=leaf_start.astype(np.int32),
        node_leaf_stop=leaf_stop.astype(np.int32),
        patch_face=np.array(patch_face, np.int32),
        patch_side=np.array(patch_side, np.int8),
        patch_node_start=np.array(p_ns, np.int32),
        patch_node_stop=np.array(p_ne, np.int32),
        patch_leaf_start=np.array(p_ls, np.int32),
        patch_leaf_stop=np.array(p_le, np.int32),
        patch_roots=_roots_in_ranges(np.array(p_ns, np.int64), np.array(p_ne, np.int64), subtree),
        element_raw=node_raw[leaf_nodes].astype(np.int64),
        element_hidden=elem_hidden,
        vertex_hidden=vertex_hidden,
    )


def _element_hidden(fo, elem_raw, node_parent) -> np.ndarray:
    """Elements that are, or descend from, a node in ``fo.hidden_nodes``."""
    ids = fo.hidden_nodes
    if ids.size == 0:
        return np.zeros(elem_raw.shape[0], bool)
    flag = np.zeros(node_parent.shape[0], bool)
    flag[ids] = True
    r = np.asarray(elem_raw, np.int64).copy()
    out = flag[r]
    while True:
        p = node_parent[r]
        up = p >= 0
        if not up.any():
            break
        r[up] = p[up]
        out[up] |= flag[r[up]]
    return out


#: how far (relative to the shortest incident element edge) a boundary vertex's
#: sample point is moved into its elements
SAMPLE_NUDGE = 1e-4

#: a vertex whose elements' wedge falls short of a full turn by less than about this
#: many radians is inside its face (:func:`sample_positions`)
SAMPLE_FULL_TURN = 0.05


def sample_positions(vertex_pos: np.ndarray, element_vertices: np.ndarray, element_centroid: np.ndarray) -> np.ndarray:
    """Points at which vertex radiosity is evaluated.

    Radiosity on a face is continuous up to its boundary, but at a point exactly
    on the boundary the form factor jumps: a wall meeting the floor is seen
    edge-on (F = 0) from the floor's edge vertices, although from any point just
    inside the floor it fills a quarter of the hemisphere.  The value the
    interpolation needs is the limit from inside, so a vertex whose incident
    elements do not go round it (boundary, corner) is sampled a tiny distance into
    them: ``SAMPLE_NUDGE`` times its shortest incident edge, along the bisector of
    the wedge they fill.  That is the mean direction over the wedge: the sum over the
    vertex's corners of the integral of the unit direction over each corner's angle,
    n x (u_a - u_b) for its edges u_a to u_b (counterclockwise about the element's
    normal n), of length 2 sin(angle / 2) for the whole wedge, 0 for a full turn.  (The
    mean direction to the elements' centroids was used before: at a lit copy on a
    block's corner, three quarters of the floor around it, it could point under the
    block or vanish.)  Vertices the elements go round (the wedge's vector shorter than
    ``SAMPLE_FULL_TURN``, a turn short of 360 degrees by about that many radians) stay
    where they are.  Rays then end inside the face, not on an edge shared with a
    neighbouring surface.
    """
    V = vertex_pos.shape[0]
    if V == 0:
        return vertex_pos.copy()
    corner_v = element_vertices.reshape(-1)
    corner_c = np.repeat(element_centroid, 3, axis=0)
    dist = np.linalg.norm(corner_c - vertex_pos[corner_v], axis=1)
    min_d = np.full(V, np.inf)
    np.minimum.at(min_d, corner_v, dist)
    tri = vertex_pos[element_vertices]  # (E, 3, 3)
    ea = np.roll(tri, -1, axis=1) - tri  # corner k to corner k + 1
    eb = np.roll(tri, 1, axis=1) - tri  # corner k to corner k - 1
    la = np.linalg.norm(ea, axis=2, keepdims=True)
    lb = np.linalg.norm(eb, axis=2, keepdims=True)
    nrm = np.cross(ea, eb)
    ln = np.linalg.norm(nrm, axis=2, keepdims=True)
    ok = (la > 0) & (lb > 0) & (ln > 0)
    one = np.where(ok, 1.0, 0.0)
    wedge = one * np.cross(nrm / np.where(ok, ln, 1.0), ea / np.where(ok, la, 1.0) - eb / np.where(ok, lb, 1.0))
    w = np.zeros((V, 3))
    np.add.at(w, corner_v, wedge.reshape(-1, 3))
    wl = np.linalg.norm(w, axis=1)
    out = vertex_pos.copy()
    b = np.nonzero((wl > SAMPLE_FULL_TURN) & np.isfinite(min_d))[0]
    # the shortest incident edge is at least 1.5x the shortest centroid distance
    step = SAMPLE_NUDGE * 1.5 * min_d[b]
    out[b] += w[b] / wl[b, None] * step[:, None]
    return out


def _roots_in_ranges(starts: np.ndarray, stops: np.ndarray, subtree: np.ndarray) -> list[np.ndarray]:
    """The roots of the pre-ordered forest in each range [start, stop) of whole trees
    (each root's subtree follows it): in pre-order a node is a root when no earlier
    node's subtree reaches it."""
    n = subtree.shape[0]
    if n == 0:
        return [np.zeros(0, np.int32) for _ in starts]
    ends = np.arange(n) + subtree.astype(np.int64)
    reach = np.maximum.accumulate(ends)
    is_root = np.ones(n, bool)
    is_root[1:] = np.arange(1, n) >= reach[:-1]
    roots = np.nonzero(is_root)[0].astype(np.int32)
    a, b = np.searchsorted(roots, starts), np.searchsorted(roots, stops)
    return [roots[i:j] for i, j in zip(a.tolist(), b.tolist())]


def _split_vertices(scene, elem_tri, elem_face, elem_side, fn, crease_angle_deg, elem_hidden=None):
    """Vertex id of each element corner: corners at the same refined point, on
    elements that share an edge, the same side, and faces that meet smoothly,
    are one vertex.  Hidden and lit elements (contact lines) never share one."""
    E = elem_tri.shape[0]
    if E == 0:
        return np.zeros(0, np.int64)
    a, b, c = elem_tri[:, 0], elem_tri[:, 1], elem_tri[:, 2]
    ea = np.concatenate([a, b, c])
    eb = np.concatenate([b, c, a])
    ca = np.concatenate([np.arange(E) * 3, np.arange(E) * 3 + 1, np.arange(E) * 3 + 2])  # corner of ea
    cb = np.concatenate([np.arange(E) * 3 + 1, np.arange(E) * 3 + 2, np.arange(E) * 3])  # corner of eb
    el = np.concatenate([np.arange(E)] * 3)
    lo = np.minimum(ea, eb)
    hi = np.maximum(ea, eb)
    c_lo = np.where(ea <= eb, ca, cb)
    c_hi = np.where(ea <= eb, cb, ca)
    side = elem_side[el].astype(np.int64)
    order = np.lexsort((el, hi, lo, side))
    lo, hi, c_lo, c_hi, el, side = lo[order], hi[order], c_lo[order], c_hi[order], el[order], side[order]
    same = (lo[1:] == lo[:-1]) & (hi[1:] == hi[:-1]) & (side[1:] == side[:-1])
    i = np.nonzero(same)[0]
    j = i + 1
    f1 = elem_face[el[i]]
    f2 = elem_face[el[j]]
    cos_crease = math.cos(math.radians(crease_angle_deg))
    smooth = (
        (f1 == f2)
        | (
            (scene.face_mesh[f1] == scene.face_mesh[f2])
            & (scene.face_kind[f1] == scene.face_kind[f2])
            & np.all(scene.face_reflectance[f1] == scene.face_reflectance[f2], axis=1)
            & np.all(scene.face_emission[f1] == scene.face_emission[f2], axis=1)
            & (scene.face_double_sided[f1] == scene.face_double_sided[f2])
            & (np.einsum("ij,ij->i", fn[f1], fn[f2]) >= cos_crease)
        )
    )
    if elem_hidden is not None:
        smooth &= elem_hidden[el[i]] == elem_hidden[el[j]]
    i, j = i[smooth], j[smooth]
    rows = np.concatenate([c_lo[i], c_hi[i]])
    cols = np.concatenate([c_lo[j], c_hi[j]])
    n = 3 * E
    g = coo_matrix((np.ones(rows.size, np.int8), (rows, cols)), shape=(n, n))
    _, labels = connected_components(g, directed=False)
    # number vertices in order of their first corner, for determinism and locality
    _, first = np.unique(labels, return_index=True)
    order_labels = np.argsort(first)
    remap = np.empty(first.size, np.int64)
    remap[order_labels] = np.arange(first.size)
    return remap[labels]
