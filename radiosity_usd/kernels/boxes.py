"""Box-overlap queries for the contact cut (:mod:`radiosity_usd.contacts`).

A bounding-volume hierarchy over the receiving faces' boxes, walked once per polygon
edge: every (face, edge) pair whose boxes overlap is tested against the face's plane
in the walk, so only the pairs that can be contact segments come out.  A box query
has no size to tune: large faces (a floor of one quad) and long edges cost their
overlaps, not the scene's extent.  The output is the same for any thread count: each
edge's pairs go to its own slots, in the walk's order.
"""

from __future__ import annotations

import numpy as np

from ._jit import njit, pjit, prange

#: faces per leaf of the hierarchy
LEAF_SIZE = 4


@njit
def build_box_tree(lo, hi):
    """A hierarchy over boxes ``lo``/``hi`` (N, 3): median splits of the centres
    along their widest axis.  Returns (order, node_lo, node_hi, node_first,
    node_count, node_left); a leaf has count > 0 and holds order[first:first+count],
    an inner node's children are left and left + 1."""
    n = lo.shape[0]
    order = np.arange(n)
    cap = max(1, 2 * n)
    node_lo = np.empty((cap, 3))
    node_hi = np.empty((cap, 3))
    node_first = np.zeros(cap, np.int64)
    node_count = np.zeros(cap, np.int64)
    node_left = np.full(cap, -1, np.int64)
    cent = 0.5 * (lo + hi)
    stack = np.empty((cap, 3), np.int64)  # node, start, end
    stack[0, 0], stack[0, 1], stack[0, 2] = 0, 0, n
    top = 1
    used = 1
    while top > 0:
        top -= 1
        node, s, e = stack[top, 0], stack[top, 1], stack[top, 2]
        for k in range(3):
            node_lo[node, k] = np.inf
            node_hi[node, k] = -np.inf
        clo = np.full(3, np.inf)
        chi = np.full(3, -np.inf)
        for q in range(s, e):
            i = order[q]
            for k in range(3):
                node_lo[node, k] = min(node_lo[node, k], lo[i, k])
                node_hi[node, k] = max(node_hi[node, k], hi[i, k])
                clo[k] = min(clo[k], cent[i, k])
                chi[k] = max(chi[k], cent[i, k])
        if e - s <= LEAF_SIZE:
            node_first[node] = s
            node_count[node] = e - s
            continue
        ax = 0
        for k in range(1, 3):
            if chi[k] - clo[k] > chi[ax] - clo[ax]:
                ax = k
        seg = order[s:e].copy()
        srt = np.argsort(cent[seg, ax], kind="mergesort")
        order[s:e] = seg[srt]
        m = (s + e) // 2
        left = used
        used += 2
        node_left[node] = left
        stack[top, 0], stack[top, 1], stack[top, 2] = left, s, m
        stack[top + 1, 0], stack[top + 1, 1], stack[top + 1, 2] = left + 1, m, e
        top += 2
    return order, node_lo[:used], node_hi[:used], node_first[:used], node_count[:used], node_left[:used]


@njit
def _edge_pairs(a, b, face_lo, face_hi, faces, normal, offset, face_tol, order, node_lo, node_hi, node_first,
                node_count, node_left, tol, out_face, out_kind, base, count_only):
    """The walk for one edge (ends a, b): the faces whose box overlaps the edge's and
    whose plane holds both ends (kind 0) or separates them strictly (kind 1)."""
    elo = np.minimum(a, b) - tol
    ehi = np.maximum(a, b) + tol
    stack = np.empty(128, np.int64)
    stack[0] = 0
    top = 1
    found = 0
    while top > 0:
        top -= 1
        nd = stack[top]
        if (node_lo[nd, 0] > ehi[0] or node_lo[nd, 1] > ehi[1] or node_lo[nd, 2] > ehi[2]
                or node_hi[nd, 0] < elo[0] or node_hi[nd, 1] < elo[1] or node_hi[nd, 2] < elo[2]):
            continue
        if node_count[nd] == 0:
            if top + 2 > stack.size:
                grown = np.empty(stack.size * 2, np.int64)
                grown[:top] = stack[:top]
                stack = grown
            stack[top] = node_left[nd] + 1
            stack[top + 1] = node_left[nd]
            top += 2
            continue
        for q in range(node_first[nd], node_first[nd] + node_count[nd]):
            i = order[q]
            f = faces[i]
            if (face_lo[i, 0] > ehi[0] or face_lo[i, 1] > ehi[1] or face_lo[i, 2] > ehi[2]
                    or face_hi[i, 0] < elo[0] or face_hi[i, 1] < elo[1] or face_hi[i, 2] < elo[2]):
                continue
            da = normal[i, 0] * a[0] + normal[i, 1] * a[1] + normal[i, 2] * a[2] - offset[i]
            db = normal[i, 0] * b[0] + normal[i, 1] * b[1] + normal[i, 2] * b[2] - offset[i]
            kind = -1
            ft = face_tol[i]
            if abs(da) < ft and abs(db) < ft:
                kind = 0
            elif (da > ft and db < -ft) or (da < -ft and db > ft):
                kind = 1
            if kind < 0:
                continue
            if not count_only:
                out_face[base + found] = f
                out_kind[base + found] = kind
            found += 1
    return found


@pjit
def face_edge_pairs(face_lo, face_hi, faces, normal, offset, face_tol, edge_a, edge_b, tol):
    """Every (face, edge) pair with overlapping boxes (widened by ``tol``) whose face
    plane (``normal`` . x = ``offset``) holds the edge (kind 0: both ends within the
    face's ``face_tol``) or cuts it strictly (kind 1); the edge's own faces among them.  ``faces`` are the face ids of the boxes.
    Returns (pair_face, pair_edge, pair_kind), edges in order."""
    order, node_lo, node_hi, node_first, node_count, node_left = build_box_tree(face_lo, face_hi)
    m = edge_a.shape[0]
    counts = np.zeros(m, np.int64)
    dummy_i = np.zeros(0, np.int64)
    dummy_k = np.zeros(0, np.int8)
    if faces.shape[0] == 0:
        return dummy_i, dummy_i, dummy_k
    for j in prange(m):
        counts[j] = _edge_pairs(edge_a[j], edge_b[j], face_lo, face_hi, faces, normal, offset, face_tol, order,
                                node_lo, node_hi, node_first, node_count, node_left, tol, dummy_i, dummy_k, 0, True)
    start = np.zeros(m + 1, np.int64)
    for j in range(m):
        start[j + 1] = start[j] + counts[j]
    pf = np.empty(start[m], np.int64)
    pk = np.empty(start[m], np.int8)
    pe = np.empty(start[m], np.int64)
    for j in prange(m):
        _edge_pairs(edge_a[j], edge_b[j], face_lo, face_hi, faces, normal, offset, face_tol, order, node_lo,
                    node_hi, node_first, node_count, node_left, tol, pf, pk, start[j], False)
        for q in range(start[j], start[j + 1]):
            pe[q] = j
    return pf, pe, pk


@pjit
def plane_spans(face_off, face_vert, points, face, normal, offset, direction, tol):
    """For every pair k: the span, along ``direction[k]``, of the points where polygon
    ``face[k]`` meets the plane ``normal[k]`` . x = ``offset[k]`` (its vertices within
    ``tol[k]`` of it and its edges' strict crossings).  (lo, hi); lo > hi when it has none."""
    m = face.shape[0]
    lo = np.full(m, np.inf)
    hi = np.full(m, -np.inf)
    for k in prange(m):
        f = face[k]
        s, e = face_off[f], face_off[f + 1]
        for q in range(s, e):
            r = q + 1 if q + 1 < e else s
            pa = points[face_vert[q]]
            pb = points[face_vert[r]]
            ha = normal[k, 0] * pa[0] + normal[k, 1] * pa[1] + normal[k, 2] * pa[2] - offset[k]
            hb = normal[k, 0] * pb[0] + normal[k, 1] * pb[1] + normal[k, 2] * pb[2] - offset[k]
            t = np.inf
            if abs(ha) <= tol[k]:
                t = direction[k, 0] * pa[0] + direction[k, 1] * pa[1] + direction[k, 2] * pa[2]
            elif abs(hb) > tol[k] and (ha > 0) != (hb > 0):
                w = ha / (ha - hb)
                t = 0.0
                for c in range(3):
                    t += direction[k, c] * (pa[c] + w * (pb[c] - pa[c]))
            if t != np.inf:
                lo[k] = min(lo[k], t)
                hi[k] = max(hi[k], t)
    return lo, hi
