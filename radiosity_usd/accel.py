"""BSP tree over the scene's triangles for ray visibility (thesis §4.2).

``build_bsp`` builds an autopartition (every splitting plane is spanned by a
scene triangle, Paterson & Yao's randomised choice among a few candidates),
then flattens it into the arrays that :mod:`radiosity_usd.kernels.bsp` walks.
The tree answers the two questions an integrator asks (pbrt's ``Intersect`` /
``IntersectP``): :meth:`BSPTree.closest_hit` and :meth:`BSPTree.occluded`.

Triangles coplanar with a node's plane are stored at the node.  A large
coplanar set (a meshed wall: more than :data:`COPLANAR_MAX`) would make every
ray crossing the plane test all of it, so it is handed down instead, alone in
a subtree (behind a node repeating the plane when both sides are occupied),
and sorted there by in-plane splits: planes through an edge of one of its
triangles, perpendicular to it (a 2D autopartition).

The build is level-synchronous: a work list holds all nodes of one tree level
and every step (sampling candidates, classifying every triangle reference
against every candidate plane, choosing, routing to the children) is one
vectorised numpy operation over the whole level, so the Python overhead is per
level, not per node.  No recursion.

Lengths are in the units of ``vertices`` (metres in a Scene).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .scene import FACE_KIND_LIGHT, Scene
from .kernels.bsp import (
    STACK_SIZE,
    bsp_closest_hit_batch,
    bsp_occluded_batch,
    pack_triangles,
    subtree_bounds,
)

#: Deepest tree the builder makes (nodes on the longest root-to-leaf path).
#: The kernels' fixed stack holds two entries per level, so this is
#: ``STACK_SIZE // 2``; nodes at this depth become buckets that list their
#: remaining triangles.
MAX_DEPTH = STACK_SIZE // 2

#: Vertices within ``COPLANAR_REL_TOL * (bounding-box diagonal)`` of a plane
#: count as lying on it: a triangle with all three vertices on the plane is
#: stored at the node; otherwise it goes to the side(s) its other vertices are on.
COPLANAR_REL_TOL = 1e-10

#: Floor of the coplanarity tolerance relative to the largest coordinate
#: magnitude, so that scenes far from the origin stay above float rounding.
COPLANAR_FLOAT_FLOOR = 1e3 * np.finfo(np.float64).eps

#: Triangles with ``|e1 x e2| <= DEGENERATE_REL_TOL * diagonal**2`` (twice the
#: area) are dropped: they cannot occlude.
DEGENERATE_REL_TOL = 1e-20

#: Coplanar triangles kept at a node; a larger set (a meshed wall) is handed
#: down to a child and sorted there by in-plane splits along its edges.
COPLANAR_MAX = 4

# References classified per numpy call in the build (bounds its memory).
_CHUNK = 1 << 16

# Kinds of triangle references during the build (see build_bsp).
_FULL, _IN_PLANE, _THIN = 0, 1, 2

#: Weight of a split triangle against the front/back imbalance in the choice
#: of the splitting plane by ``split_cost="balance"``:
#: cost = SPLIT_WEIGHT * n_split + |n_front - n_back|.
SPLIT_WEIGHT = 8

#: Node boxes are widened by this much of the scene's extent (bounding-box
#: diagonal plus largest coordinate magnitude) on every side, far above the
#: rounding of a box test and the inclusive edges of the triangle test
#: (``kernels.bsp.BARY_EPS``), so a box never cuts off a hit.
BOX_MARGIN_REL = 1e-9

#: Split-plane criteria of :func:`build_bsp`: ``sah`` (default) weighs each
#: side's triangles by the surface area of their bounding box, the chance that
#: a ray meets them (MacDonald & Booth's surface-area heuristic, as Ize et al.
#: 2008 use it for general BSP trees); ``balance`` is the classic autopartition
#: rule (few splits, equal halves).
SPLIT_COSTS = ("sah", "balance")

#: Cost of entering a child against testing one triangle, in the surface-area
#: heuristic (relative to the node's box area).
SAH_TRAVERSAL = 1.0

#: Nodes with more triangle references than this choose by the balance rule
#: even with ``split_cost="sah"``: the heuristic's box areas per candidate cost
#: (references x candidates) memory and time, and near the root of a large
#: scene (the corpus' 708k-triangle chess set) balance and few splits matter
#: more than the areas.
SAH_MAX_REFERENCES = 4096


@dataclass
class BSPTree:
    """A flattened BSP tree (see :mod:`radiosity_usd.kernels.bsp` for the layout).

    Root is node 0; an empty tree has ``n_nodes == 0`` and reports no hit.
    """

    node_plane: np.ndarray
    """(N, 4) float64 ``[nx, ny, nz, w]``: unit normal, plane ``n . x = w``
    (all zeros for a bucket leaf)."""
    node_front: np.ndarray
    """(N,) int32 front child (``n . x > w``), -1 for none."""
    node_back: np.ndarray
    """(N,) int32 back child, -1 for none."""
    node_first: np.ndarray
    """(N,) int32 first index of the node's triangles in ``node_tris``."""
    node_count: np.ndarray
    """(N,) int32 number of the node's triangles."""
    node_tris: np.ndarray
    """(K,) int32 original triangle ids, grouped by node."""
    v0: np.ndarray
    """(T, 3) float64 first corner of every input triangle."""
    e1: np.ndarray
    """(T, 3) float64 ``v1 - v0``."""
    e2: np.ndarray
    """(T, 3) float64 ``v2 - v0``."""
    depth: int
    """Nodes on the longest root-to-leaf path (0 for an empty tree)."""
    tolerance: float = 0.0
    """The coplanarity tolerance used, in length units."""
    node_box: np.ndarray = None
    """(N, 6) float64 ``[lo xyz, hi xyz]``: bounding box of the triangles in
    the node's subtree, widened by :data:`BOX_MARGIN_REL`; the packed layout's
    traversal clips the segment to it."""
    parts: "ConvexParts" = None
    """The triangles that bound convex solids (:func:`closed_convex_parts`)."""
    _stats: dict = field(default_factory=dict, repr=False)

    @property
    def n_nodes(self) -> int:
        return int(self.node_plane.shape[0])

    @property
    def n_references(self) -> int:
        return int(self.node_tris.shape[0])

    def arrays(self) -> tuple:
        """The tree arrays in the order the kernels take them (after the ray)."""
        return (self.node_plane, self.node_front, self.node_back, self.node_first,
                self.node_count, self.node_tris, self.v0, self.e1, self.e2)

    def packed(self) -> tuple:
        """The solver's layout ``(node_plane, node_link, node_tris, tri_data)``
        (see :func:`radiosity_usd.kernels.bsp.bsp_occluded_packed`; its
        ``node_plane`` is ``(N, 10)``: the plane, then ``node_box``); made once."""
        p = self._stats.get("_packed")
        if p is None:
            link = np.ascontiguousarray(np.stack([self.node_front, self.node_back, self.node_first,
                                                  self.node_count], axis=1).astype(np.int32))
            if link.shape[0] == 0:
                link = np.zeros((0, 4), np.int32)
            box = self.node_box if self.node_box is not None else _unbounded(self.n_nodes)
            plane = np.ascontiguousarray(np.concatenate([self.node_plane, box], axis=1))
            p = (plane, link, self.node_tris, pack_triangles(self.v0, self.e1, self.e2))
            self._stats["_packed"] = p
        return p

    def stats(self) -> dict:
        """Size and build statistics (plain Python numbers)."""
        leaves = (self.node_front < 0) & (self.node_back < 0)
        buckets = ~self.node_plane.any(axis=1) if self.n_nodes else np.zeros(0, bool)
        n_used = int(np.unique(self.node_tris).size)
        out = dict(
            n_triangles=int(self.v0.shape[0]),
            n_occluders=n_used,
            n_nodes=self.n_nodes,
            n_leaves=int(leaves.sum()),
            n_buckets=int(buckets.sum()),
            n_references=self.n_references,
            references_per_occluder=self.n_references / n_used if n_used else 0.0,
            depth=int(self.depth),
            max_node_triangles=int(self.node_count.max()) if self.n_nodes else 0,
            tolerance=float(self.tolerance),
        )
        out.update({k: v for k, v in self._stats.items() if not k.startswith("_")})
        return out

    def occluded(self, origins, targets, eps: float = 1e-9) -> np.ndarray:
        """Is each segment ``origins[r] -> targets[r]`` blocked?

        origins, targets : (..., 3) float64, length units.
        eps : relative margin excluded at both ends: hits count for
            ``t in (eps, 1 - eps)`` with ``d = target - origin``.
        Returns (...,) bool.  Rays with NaN are reported unblocked.
        """
        o, shape = _rays(origins, "origins")
        q, shape_q = _rays(targets, "targets")
        if shape != shape_q:
            raise ValueError(f"origins {shape} and targets {shape_q} differ in shape")
        out = bsp_occluded_batch(o, q, float(eps), *self.arrays())
        return out.reshape(shape)

    def closest_hit(self, origins, directions, t_max: float = np.inf):
        """Nearest hit of each ray ``o + t d`` with ``0 < t < t_max``.

        origins, directions : (..., 3) float64 (``d`` need not be unit length).
        Returns ``t (...,) float64`` (``inf`` on a miss) and
        ``tri (...,) int32`` (original triangle id, ``-1`` on a miss).
        """
        o, shape = _rays(origins, "origins")
        d, shape_d = _rays(directions, "directions")
        if shape != shape_d:
            raise ValueError(f"origins {shape} and directions {shape_d} differ in shape")
        t, tri = bsp_closest_hit_batch(o, d, float(t_max), *self.arrays())
        return t.reshape(shape), tri.reshape(shape)


def _unbounded(n):
    box = np.empty((n, 6))
    box[:, :3] = -np.inf
    box[:, 3:] = np.inf
    return box


def _box_areas(mask, lo, hi, starts):
    """Surface area of the bounding box of each node's references (rows from
    ``starts``) selected by ``mask (R, K)``, per candidate column: ``(m, K)``;
    0 where none is selected.  ``mask=None``: all references, ``(m,)``."""
    ext = []
    with np.errstate(invalid="ignore"):
        for a in range(3):
            if mask is None:
                a_lo = np.minimum.reduceat(lo[:, a], starts)
                a_hi = np.maximum.reduceat(hi[:, a], starts)
            else:
                a_lo = np.minimum.reduceat(np.where(mask, lo[:, a, None], np.inf), starts, axis=0)
                a_hi = np.maximum.reduceat(np.where(mask, hi[:, a, None], -np.inf), starts, axis=0)
            ext.append(np.where(a_hi >= a_lo, a_hi - a_lo, 0.0))
    return 2.0 * (ext[0] * ext[1] + ext[1] * ext[2] + ext[2] * ext[0])


def _rays(a, name):
    a = np.asarray(a, dtype=np.float64)
    if a.ndim == 0 or a.shape[-1] != 3:
        raise ValueError(f"{name} must have shape (..., 3), got {a.shape}")
    shape = a.shape[:-1]
    return np.ascontiguousarray(a.reshape(-1, 3)), shape


#: a part's points may lie this share of its size (plus the coordinates' magnitude)
#: off the planes of its triangles and holes and still count as convex and planar
CONVEX_REL_TOL = 1e-9

#: parts with more than this many (triangles x points) are not tested for convexity
CONVEX_MAX_WORK = 1 << 20

#: at most this many candidate parts are tested (those of most triangles first): the
#: test is a few numpy calls per part, about 0.25 ms, and a scene of many small
#: objects would otherwise spend seconds on it
CONVEX_MAX_PARTS = 4096


@dataclass
class ConvexParts:
    """Triangles that bound convex solids (:func:`closed_convex_parts`), in the
    layout :func:`radiosity_usd.kernels.shadow_clip.cull_hidden` takes."""

    part: np.ndarray
    """(T,) int32 the part of every triangle, -1 for none."""
    plane: np.ndarray
    """(T, 4) float64 ``[nx, ny, nz, w]``: the triangle's unit plane ``n . x = w`` with
    its normal out of its part (zeros off parts)."""
    hole_start: np.ndarray
    """(n_parts + 1,) int64: the part's holes are rows ``hole_start[c]:hole_start[c + 1]``
    of ``hole_plane``."""
    hole_plane: np.ndarray
    """(H, 4) float64: the plane of every hole (a planar loop of open edges), normal out
    of the part."""

    @classmethod
    def empty(cls) -> "ConvexParts":
        """No parts: what the kernels take to skip nothing."""
        return cls(np.zeros(0, np.int32), np.zeros((0, 4)), np.zeros(1, np.int64), np.zeros((0, 4)))

    @property
    def n_parts(self) -> int:
        return int(self.hole_start.shape[0]) - 1

    def arrays(self) -> tuple:
        return self.part, self.plane, self.hole_start, self.hole_plane


def _loops(a, b):
    """The closed loops of directed edges ``a[i] -> b[i]`` (each point leaving and
    entered exactly once), as lists of points; None when they are not such loops."""
    if np.unique(a).size != a.size or np.unique(b).size != b.size or set(a.tolist()) != set(b.tolist()):
        return None
    nxt = dict(zip(a.tolist(), b.tolist()))
    loops = []
    while nxt:
        start, cur = next(iter(nxt.items()))
        loop = [start]
        del nxt[start]
        while cur != start:
            loop.append(cur)
            cur = nxt.pop(cur)
        loops.append(loop)
    return loops


def closed_convex_parts(vertices, triangles) -> ConvexParts:
    """Which triangles bound a convex solid, with their planes out of it.

    A part is a set of triangles connected through shared edges (corners welded
    by exact position) that is consistently wound (every shared edge used
    exactly twice, once in each direction) and convex: every point of the part
    lies behind every triangle's plane (or in front of every one: then the
    normals are flipped to point out).  Its open edges (used once) must form
    planar loops, its holes, whose planes also have every point of the part
    behind them: a box without a bottom, sitting on a floor, is a part with one
    hole.  Triangles of open, non-manifold, non-convex or flat sets, of sets
    with fewer than four triangles and degenerate triangles are in no part; of
    the candidate sets only the ``CONVEX_MAX_PARTS`` with most triangles are tested.

    Seen from a point outside a part's solid and behind (or on) the planes of
    all its holes, a triangle of the part facing away from the point is hidden
    behind those facing it: every segment from the point that meets the solid
    enters it through a triangle facing the point (it cannot enter through a
    hole).  So a shadow clip may skip those triangles
    (:func:`radiosity_usd.kernels.shadow_clip.cull_hidden`)."""
    vertices = np.asarray(vertices, np.float64)
    triangles = np.asarray(triangles, np.int64)
    T = int(triangles.shape[0])
    part = np.full(T, -1, np.int32)
    plane = np.zeros((T, 4))
    hole_start = [0]
    holes = []
    if T == 0:
        return ConvexParts.empty()
    corners = vertices[triangles]  # (T, 3, 3)
    finite = np.isfinite(corners).all(axis=(1, 2))
    _, weld = np.unique(np.where(finite[:, None, None], corners, 0.0).reshape(-1, 3), axis=0,
                        return_inverse=True)
    weld = weld.reshape(T, 3).astype(np.int64)
    n_pts = int(weld.max()) + 1
    cross = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    with np.errstate(invalid="ignore"):
        length = np.linalg.norm(cross, axis=1)
        size = np.abs(corners).max(axis=(1, 2))
        ok = (finite & (length > 1e-12 * size * size)
              & (weld[:, 0] != weld[:, 1]) & (weld[:, 1] != weld[:, 2]) & (weld[:, 0] != weld[:, 2]))
    # directed edges a -> b of every triangle, grouped by the undirected edge
    a = weld.reshape(-1)
    b = weld[:, [1, 2, 0]].reshape(-1)
    tri = np.repeat(np.arange(T), 3)
    key = np.minimum(a, b) * n_pts + np.maximum(a, b)
    order = np.argsort(key, kind="stable")
    key_s = key[order]
    first = np.r_[True, key_s[1:] != key_s[:-1]]
    group = np.cumsum(first) - 1
    count = np.bincount(group)
    n_fwd = np.bincount(group, weights=(a < b)[order])
    shared = (count == 2) & (n_fwd == 1)
    open_edge = count == 1
    bad = ~ok
    bad[tri[order][~(shared | open_edge)[group]]] = True
    # triangles joined through their shared edges
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    start = np.nonzero(first)[0][shared]
    t1 = tri[order][start]
    t2 = tri[order][start + 1]
    n_comp, comp = connected_components(coo_matrix((np.ones(t1.size), (t1, t2)), shape=(T, T)), directed=False)
    comp_bad = np.zeros(n_comp, bool)
    comp_bad[comp[bad]] = True
    # the open edges of every component
    o_idx = order[open_edge[group]]
    o_comp = comp[tri[o_idx]]
    unit = cross / np.where(length > 0, length, 1.0)[:, None]
    w = np.einsum("ij,ij->i", unit, corners[:, 0])
    by_comp = np.argsort(comp, kind="stable")
    bounds = np.searchsorted(comp[by_comp], np.arange(n_comp + 1))
    o_by = np.argsort(o_comp, kind="stable")
    o_bounds = np.searchsorted(o_comp[o_by], np.arange(n_comp + 1))
    pos = np.zeros((n_pts, 3))
    pos[weld.reshape(-1)] = corners.reshape(-1, 3)
    next_id = 0
    sizes = np.diff(bounds)
    todo = np.nonzero(~comp_bad & (sizes >= 4))[0]  # a solid has at least four faces
    if todo.size > CONVEX_MAX_PARTS:
        todo = np.sort(todo[np.argsort(-sizes[todo], kind="stable")[:CONVEX_MAX_PARTS]])
    for c in todo.tolist():
        ts = by_comp[bounds[c]:bounds[c + 1]]
        ids = np.unique(weld[ts])
        if ts.size * ids.size > CONVEX_MAX_WORK:
            continue
        pts = pos[ids]
        tol = CONVEX_REL_TOL * float(np.abs(pts).max() + np.ptp(pts, axis=0).max())
        d = pts @ unit[ts].T - w[ts][None, :]  # (points, triangles)
        if np.all(d <= tol) and np.any(d < -tol):
            sign = 1.0
        elif np.all(d >= -tol) and np.any(d > tol):
            sign = -1.0
        else:
            continue  # not convex, or flat
        edges = o_idx[o_by[o_bounds[c]:o_bounds[c + 1]]]
        loops = _loops(a[edges], b[edges]) if edges.size else []
        if loops is None:
            continue
        part_holes = []
        for loop in loops:
            q = pos[np.asarray(loop)]
            # Newell's normal of the loop
            nrm = np.sum(np.cross(q, np.roll(q, -1, axis=0)), axis=0)
            nl = float(np.linalg.norm(nrm))
            if nl <= 0.0:
                part_holes = None
                break
            nrm /= nl
            wh = float(nrm @ q.mean(axis=0))
            if np.any(np.abs(q @ nrm - wh) > tol):
                part_holes = None  # not planar
                break
            dh = pts @ nrm - wh
            if np.all(dh <= tol):
                part_holes.append([*nrm, wh])
            elif np.all(dh >= -tol):
                part_holes.append([*(-nrm), -wh])
            else:
                part_holes = None
                break
        if part_holes is None:
            continue
        part[ts] = next_id
        plane[ts, :3] = sign * unit[ts]
        plane[ts, 3] = sign * w[ts]
        holes += part_holes
        hole_start.append(len(holes))
        next_id += 1
    return ConvexParts(part, plane, np.asarray(hole_start, np.int64),
                       np.asarray(holes, np.float64).reshape(-1, 4))


def build_bsp(vertices, triangles, *, seed: int = 0, candidates: int = 32,
              leaf_size: int = 1, max_depth: int = MAX_DEPTH, split_cost: str = "sah") -> BSPTree:
    """Build a BSP tree whose planes are spanned by the scene's triangles.

    vertices : (P, 3) float64, length units.
    triangles : (T, 3) int32 vertex indices; triangle ids in the tree are rows
        of this array.  Zero-area (and non-finite) triangles are dropped.
    seed : seeds ``numpy.random.default_rng``; the tree is a deterministic
        function of the input and the seed.
    candidates : triangles sampled per node as plane candidates; the one of
        least ``split_cost`` is used.
    split_cost : ``"sah"``: ``SAH_TRAVERSAL (A_f + A_b) + A_f n_f + A_b n_b +
        A n_on`` (``A`` the bounding-box area of the node's triangles, ``A_f``,
        ``A_b`` of those in front and behind, ``n_on`` the ones on the plane);
        ``"balance"``: ``SPLIT_WEIGHT * n_split + |n_front - n_back|``.  In-plane
        splits of a handed-down coplanar set, and nodes with more than
        ``SAH_MAX_REFERENCES`` references, always use ``balance``.
    leaf_size : nodes with at most this many triangles (and more than one)
        become bucket leaves instead of being split further.
    max_depth : depth cap (at most :data:`MAX_DEPTH`, the kernels' stack).
    """
    t_start = time.perf_counter()
    vertices = np.ascontiguousarray(vertices, dtype=np.float64)
    triangles = np.ascontiguousarray(triangles, dtype=np.int64)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise ValueError(f"vertices must have shape (P, 3), got {vertices.shape}")
    if triangles.ndim != 2 or triangles.shape[1] != 3:
        raise ValueError(f"triangles must have shape (T, 3), got {triangles.shape}")
    if triangles.size and (triangles.min() < 0 or triangles.max() >= vertices.shape[0]):
        raise ValueError("triangle vertex index out of range")
    if split_cost not in SPLIT_COSTS:
        raise ValueError(f"split_cost must be one of {SPLIT_COSTS}, got {split_cost!r}")
    candidates = max(int(candidates), 1)
    max_depth = int(min(max(max_depth, 1), MAX_DEPTH))
    rng = np.random.default_rng(seed)

    # Triangle corners, edges, planes (one row per input triangle).
    V = vertices[triangles]  # (T, 3, 3)
    n_tri = V.shape[0]
    v0 = np.ascontiguousarray(V[:, 0])
    e1 = np.ascontiguousarray(V[:, 1] - V[:, 0])
    e2 = np.ascontiguousarray(V[:, 2] - V[:, 0])
    finite = np.isfinite(V).all(axis=(1, 2))
    if finite.any():
        pts = V[finite].reshape(-1, 3)
        diag = float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0)))
        magnitude = float(np.abs(pts).max())
    else:
        diag = magnitude = 0.0
    tol = max(COPLANAR_REL_TOL * diag, COPLANAR_FLOAT_FLOOR * magnitude)
    with np.errstate(invalid="ignore", over="ignore"):
        cross = np.cross(e1, e2)
        area2 = np.linalg.norm(cross, axis=1)
        valid = finite & (area2 > DEGENERATE_REL_TOL * diag * diag)
    normal = np.zeros((n_tri, 3))
    normal[valid] = cross[valid] / area2[valid, None]
    Vz = np.where(valid[:, None, None], V, 0.0)  # no NaN from dropped triangles
    offset = np.einsum("tc,tc->t", normal, Vz.mean(axis=1))
    # Only triangles lying within the tolerance of their own plane may span a
    # node plane (thin slivers do not define one; they still occlude).
    own = np.abs(np.einsum("tvc,tc->tv", Vz, normal) - offset[:, None]).max(axis=1, initial=0.0)
    eligible = valid & (own <= 0.25 * tol)

    # Bounding boxes of the triangles (surface-area heuristic, node bounds).
    tri_lo = Vz.min(axis=1)
    tri_hi = Vz.max(axis=1)

    # Edges (start corner, vector) for the in-plane splits of large coplanar sets.
    edge_vec = np.stack([Vz[:, 1] - Vz[:, 0], Vz[:, 2] - Vz[:, 1], Vz[:, 0] - Vz[:, 2]], axis=1)

    # Output, per node in creation (breadth-first) order.
    planes, fronts, backs, level_start = [], [], [], []
    stored_node, stored_tri = [], []
    n_nodes = 0
    depth = 0

    # Work list: the current level's references (triangle, local node, kind),
    # sorted by node.  Kind FULL may span a node plane; IN_PLANE lies on a
    # plane that bounds its whole subtree (part of a large coplanar set handed
    # down), so it only offers in-plane edge splits; THIN offers nothing.
    ref_tri = np.flatnonzero(valid)
    ref_node = np.zeros(ref_tri.size, dtype=np.int64)
    ref_kind = np.where(eligible[ref_tri], _FULL, _THIN).astype(np.int8)
    level_nodes = 1 if ref_tri.size else 0
    # Nodes whose plane is imposed by their parent: the parent's own plane
    # again, to separate a handed-down coplanar set (front) from the rest.
    forced = np.zeros(level_nodes, dtype=bool)
    forced_plane = np.zeros((level_nodes, 4))
    level = 0
    while level_nodes:
        gid0 = n_nodes
        m = level_nodes
        level_start.append(gid0)
        n_nodes += m
        depth = level + 1
        rows = np.arange(m)
        counts = np.bincount(ref_node, minlength=m)
        starts = np.cumsum(counts) - counts
        full = np.flatnonzero(ref_kind == _FULL)
        inpl = np.flatnonzero(ref_kind == _IN_PLANE)
        n_full = np.bincount(ref_node[full], minlength=m)
        n_inpl = np.bincount(ref_node[inpl], minlength=m)
        # Plane of a triangle (thesis §4.2); once only handed-down coplanar
        # triangles are left, an in-plane split along an edge of one of them,
        # or (few left, or no useful split) their own plane, storing them all.
        by_tri = ~forced & (n_full > 0)
        in_plane = ~forced & (n_full == 0) & (n_inpl > 0)
        by_edge = in_plane & (counts > COPLANAR_MAX)
        bucket = (~(by_tri | in_plane | forced) | ((counts > 1) & (counts <= leaf_size) & by_tri)
                  | (level + 1 >= max_depth))

        # Sample the candidate planes of every node (with replacement); column
        # k is the plane of the first sampled triangle (an in-plane leaf's plane).
        k = candidates
        u = rng.random((m, k))
        pool = np.where(n_full > 0, n_full, n_inpl)
        pool_start = np.where(n_full > 0, np.cumsum(n_full) - n_full, np.cumsum(n_inpl) - n_inpl)
        pick = np.minimum((u * pool[:, None]).astype(np.int64), np.maximum(pool - 1, 0)[:, None])
        slot = pool_start[:, None] + pick
        cand_full = ref_tri[full[np.minimum(slot, full.size - 1)]] if full.size else np.zeros_like(slot)
        cand_inpl = ref_tri[inpl[np.minimum(slot, inpl.size - 1)]] if inpl.size else np.zeros_like(slot)
        cand_tri = np.where((n_full > 0)[:, None], cand_full, cand_inpl)
        cand_tri = np.concatenate([cand_tri, cand_tri[:, :1]], axis=1)  # (m, k + 1)
        cn = normal[cand_tri]  # (m, k + 1, 3)
        cw = offset[cand_tri]  # (m, k + 1)
        # in-plane split: the plane through a random edge, perpendicular to the triangle
        edge = rng.integers(0, 3, size=(m, k))
        en = np.cross(edge_vec[cand_tri[:, :k], edge], cn[:, :k])
        en_len = np.linalg.norm(en, axis=2, keepdims=True)
        en = np.divide(en, en_len, out=np.zeros_like(en), where=en_len > 0)
        ew = np.einsum("mkc,mkc->mk", en, Vz[cand_tri[:, :k], edge])
        cn[:, :k] = np.where(by_edge[:, None, None], en, cn[:, :k])
        cw[:, :k] = np.where(by_edge[:, None], ew, cw[:, :k])
        cn = np.where(forced[:, None, None], forced_plane[:, None, :3], cn)
        cw = np.where(forced[:, None], forced_plane[:, None, 3], cw)

        # Side of every reference against each of its node's candidates: some
        # vertex beyond +tol (pos), some beyond -tol (neg); in chunks of refs.
        pos = np.empty((ref_tri.size, k + 1), dtype=bool)
        neg = np.empty((ref_tri.size, k + 1), dtype=bool)
        for c0 in range(0, ref_tri.size, _CHUNK):
            c = slice(c0, c0 + _CHUNK)
            D = np.einsum("rvc,rkc->rkv", Vz[ref_tri[c]], cn[ref_node[c]]) - cw[ref_node[c]][:, :, None]
            pos[c] = (D > tol).any(axis=2)
            neg[c] = (D < -tol).any(axis=2)
        n_front = np.add.reduceat(pos.astype(np.int64), starts, axis=0)
        n_back = np.add.reduceat(neg.astype(np.int64), starts, axis=0)
        n_split = np.add.reduceat((pos & neg).astype(np.int64), starts, axis=0)
        cost = (SPLIT_WEIGHT * n_split + np.abs(n_front - n_back)).astype(np.float64)
        sah_node = by_tri & (counts <= SAH_MAX_REFERENCES)
        if split_cost == "sah" and sah_node.any():
            # the nodes' references are contiguous (sorted by node): take those of the SAH nodes
            nodes = np.flatnonzero(sah_node)
            refs = np.flatnonzero(sah_node[ref_node])
            sub_starts = np.cumsum(counts[nodes]) - counts[nodes]
            lo, hi = tri_lo[ref_tri[refs]], tri_hi[ref_tri[refs]]
            area_f = _box_areas(pos[refs], lo, hi, sub_starts)
            area_b = _box_areas(neg[refs], lo, hi, sub_starts)
            area = _box_areas(None, lo, hi, sub_starts)[:, None]
            nf, nb, ns = n_front[nodes], n_back[nodes], n_split[nodes]
            n_on = counts[nodes, None] - (nf + nb - ns)
            cost[nodes] = (SAH_TRAVERSAL * (area_f + area_b) + area_f * nf + area_b * nb
                           + area * n_on) / np.maximum(area, np.finfo(np.float64).tiny)
        # an edge split must pay: cost below the node's triangle count
        cost[:, :k][by_edge[:, None] & (cost[:, :k] >= counts[:, None])] = np.inf
        best = np.argmin(cost[:, :k], axis=1)  # first minimum: deterministic
        best[(in_plane & ~np.isfinite(cost[rows, best])) | (in_plane & ~by_edge)] = k
        best[forced] = 0

        node_plane = np.zeros((m, 4))
        node_plane[:, :3] = cn[rows, best]
        node_plane[:, 3] = cw[rows, best]
        node_plane[bucket] = 0.0
        planes.append(node_plane)

        # Route each reference by the chosen plane: store, front, back (or both).
        sel = best[ref_node]
        r_all = np.arange(ref_tri.size)
        r_front = pos[r_all, sel] & ~bucket[ref_node]
        r_back = neg[r_all, sel] & ~bucket[ref_node]
        r_store = ~r_front & ~r_back
        # A large coplanar set is not stored but handed down, marked IN_PLANE,
        # so that in-plane splits sort it (meshed walls): into an empty child
        # directly, else to a back child that repeats this plane and puts the
        # set alone in its front child.
        n_store = np.bincount(ref_node[r_store], minlength=m)
        nf_best = n_front[rows, best]
        nb_best = n_back[rows, best]
        hand_down = by_tri & ~bucket & (n_store > COPLANAR_MAX)
        to_front = hand_down & (nf_best == 0) & (nb_best > 0)
        to_back = hand_down & ~to_front
        moved = r_store & (hand_down[ref_node] | forced[ref_node])
        r_front |= moved & (to_front | forced)[ref_node]
        r_back |= moved & to_back[ref_node]
        r_store &= ~moved
        kind = np.where(moved & eligible[ref_tri], _IN_PLANE, ref_kind).astype(np.int8)
        stored_node.append(gid0 + ref_node[r_store])
        stored_tri.append(ref_tri[r_store])

        # Children of this level, numbered in (node, front before back) order.
        has_front = np.bincount(ref_node[r_front], minlength=m) > 0
        has_back = np.bincount(ref_node[r_back], minlength=m) > 0
        child_key = np.stack([has_front, has_back], axis=1).ravel()  # slot 2*node + side
        child_rank = np.cumsum(child_key) - 1
        next_gid0 = n_nodes
        fronts.append(np.where(has_front, next_gid0 + child_rank[0::2], -1))
        backs.append(np.where(has_back, next_gid0 + child_rank[1::2], -1))
        child_forced = np.zeros((m, 2), dtype=bool)
        child_forced[:, 1] = to_back & (nb_best > 0)
        child_plane = np.repeat(node_plane, 2, axis=0)
        forced = child_forced.ravel()[child_key]
        forced_plane = child_plane[child_key]

        key = np.concatenate([2 * ref_node[r_front], 2 * ref_node[r_back] + 1])
        order = np.argsort(key, kind="stable")
        ref_tri = np.concatenate([ref_tri[r_front], ref_tri[r_back]])[order]
        ref_kind = np.concatenate([kind[r_front], kind[r_back]])[order]
        ref_node = child_rank[key[order]]
        level_nodes = int(child_key.sum())
        level += 1

    if n_nodes:
        # Renumber the nodes depth-first (pre-order, front child right after
        # its parent) so that a walk touches neighbouring memory.
        front = np.concatenate(fronts)
        back = np.concatenate(backs)
        bounds = level_start + [n_nodes]
        size = np.ones(n_nodes, dtype=np.int64)
        for lo, hi in zip(bounds[-2::-1], bounds[:0:-1]):  # deepest level first
            f, b = front[lo:hi], back[lo:hi]
            size[lo:hi] += np.where(f >= 0, size[f], 0) + np.where(b >= 0, size[b], 0)
        pre = np.zeros(n_nodes, dtype=np.int64)
        for lo, hi in zip(bounds[:-1], bounds[1:]):
            f, b = front[lo:hi], back[lo:hi]
            pre[f[f >= 0]] = pre[lo:hi][f >= 0] + 1
            pre[b[b >= 0]] = (pre[lo:hi] + 1 + np.where(f >= 0, size[f], 0))[b >= 0]
        node_plane = np.empty((n_nodes, 4))
        node_plane[pre] = np.concatenate(planes)
        node_front = np.empty(n_nodes, dtype=np.int32)
        node_front[pre] = np.where(front >= 0, pre[front], -1)
        node_back = np.empty(n_nodes, dtype=np.int32)
        node_back[pre] = np.where(back >= 0, pre[back], -1)
        s_node = pre[np.concatenate(stored_node)]
        s_tri = np.concatenate(stored_tri)
        order = np.argsort(s_node, kind="stable")
        node_tris = s_tri[order].astype(np.int32)
        node_count = np.bincount(s_node, minlength=n_nodes).astype(np.int32)
        node_first = (np.cumsum(node_count) - node_count).astype(np.int32)
        node_box = subtree_bounds(node_front, node_back, node_first, node_count, node_tris,
                                  tri_lo, tri_hi, BOX_MARGIN_REL * (diag + magnitude))
    else:
        node_plane = np.zeros((0, 4))
        node_front = node_back = node_first = node_count = np.zeros(0, np.int32)
        node_tris = np.zeros(0, np.int32)
        node_box = np.zeros((0, 6))

    return BSPTree(
        node_plane=node_plane,
        node_front=node_front,
        node_back=node_back,
        node_first=node_first,
        node_count=node_count,
        node_tris=node_tris,
        v0=v0, e1=e1, e2=e2,
        depth=int(depth),
        tolerance=float(tol),
        node_box=node_box,
        parts=closed_convex_parts(vertices, triangles),
        _stats=dict(build_seconds=time.perf_counter() - t_start, seed=int(seed),
                    candidates=candidates, leaf_size=int(leaf_size), split_cost=split_cost,
                    n_dropped=int(n_tri - valid.sum())),
    )


def hemicube_item_buffer(centre, normal, resolution, near, tree: BSPTree, triangle_face):
    """The hemicube of one point: ``(ids, tri, depth, cons_z, cons_f)``.

    centre : (3,) the eye (a subsource's centroid), length units.
    normal : (3,) unit, the top face's view direction.
    resolution : even pixel count along a face's edge; near : near-plane depth.
    tree, triangle_face : the occluders (the BSP's triangles) and their face ids.
    See :func:`radiosity_usd.kernels.hemicube.render_item_buffers` for the
    arrays; each has a leading hemicube axis of length 1 (the layout
    :func:`radiosity_usd.kernels.hemicube.classify_vertex` reads).
    """
    from .kernels.hemicube import PRETEST_CANDIDATES, render_item_buffers

    R = int(resolution)
    if R < 2 or R % 2:
        raise ValueError(f"resolution must be even, got {resolution}")
    ids = np.empty((1, 5, R, R), np.int32)
    tri = np.empty((1, 5, R, R), np.int32)
    depth = np.empty((1, 5, R, R))
    cons_z = np.empty((1, 5, R, R, PRETEST_CANDIDATES))
    cons_f = np.empty((1, 5, R, R, PRETEST_CANDIDATES), np.int32)
    c = np.ascontiguousarray(np.asarray(centre, np.float64).reshape(1, 3))
    n = np.ascontiguousarray(np.asarray(normal, np.float64).reshape(1, 3))
    render_item_buffers(c, n, R, float(near), tree.v0, tree.e1, tree.e2,
                        np.ascontiguousarray(triangle_face, dtype=np.int32), ids, tri, depth, cons_z, cons_f)
    return ids, tri, depth, cons_z, cons_f


def _occluding(scene: Scene) -> np.ndarray:
    """(T,) bool: the triangles that occlude.  Lights do not; and in a scene that emits
    nothing no ray is ever cast, so none do (a 708k-triangle corpus scene without
    emitters spent 474 of its 487 s building a tree it never used)."""
    if not np.any(scene.face_emission > 0):
        return np.zeros(scene.triangles.shape[0], bool)
    return scene.face_kind[scene.triangle_face] != FACE_KIND_LIGHT


def build_occluders(scene: Scene, seed: int = 0, split_cost: str = "sah") -> BSPTree:
    """BSP tree of every surface and occluder-only triangle (lights do not occlude)."""
    surf = _occluding(scene)
    return build_bsp(scene.points, np.ascontiguousarray(scene.triangles[surf]), seed=seed, split_cost=split_cost)


def occluder_faces(scene: Scene) -> np.ndarray:
    """(T,) int32 scene face of every occluder triangle (rows of :func:`build_occluders`)."""
    return np.ascontiguousarray(scene.triangle_face[_occluding(scene)], dtype=np.int32)
