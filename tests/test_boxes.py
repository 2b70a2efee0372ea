"""The box-overlap queries of the contact cut (radiosity_usd/kernels/boxes.py) against
naive all-pairs loops written here."""

from __future__ import annotations

import numpy as np
import pytest

from radiosity_usd.kernels.boxes import build_box_tree, face_edge_pairs, plane_spans


def _naive_pairs(lo, hi, faces, normal, offset, ftol, a, b, tol):
    out = []
    for j in range(a.shape[0]):
        elo, ehi = np.minimum(a[j], b[j]) - tol, np.maximum(a[j], b[j]) + tol
        for i in range(lo.shape[0]):
            if np.any(lo[i] > ehi) or np.any(hi[i] < elo):
                continue
            da, db = normal[i] @ a[j] - offset[i], normal[i] @ b[j] - offset[i]
            if abs(da) < ftol[i] and abs(db) < ftol[i]:
                out.append((faces[i], j, 0))
            elif (da > ftol[i] and db < -ftol[i]) or (da < -ftol[i] and db > ftol[i]):
                out.append((faces[i], j, 1))
    return sorted(out)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_face_edge_pairs_are_the_naive_all_pairs_test(seed):
    """Random boxes (some large, some flat) and edges, a third of the edges put in a
    face's plane: the tree walk finds exactly the pairs a loop over all pairs finds."""
    rng = np.random.default_rng(seed)
    n, m, tol = 300, 400, 1e-6
    c = rng.uniform(0, 10, (n, 3))
    size = rng.uniform(0.05, 1.0, (n, 3)) * np.where(rng.random((n, 1)) < 0.1, 8.0, 1.0)
    size[rng.random(n) < 0.3, 2] = 0.0  # flat boxes (a floor's faces)
    lo, hi = c - size, c + size
    normal = rng.normal(size=(n, 3))
    normal /= np.linalg.norm(normal, axis=1)[:, None]
    offset = np.einsum("ij,ij->i", normal, c)
    ftol = tol + rng.uniform(0, 1e-4, n) * (rng.random(n) < 0.2)
    faces = rng.permutation(n) + 5
    a = rng.uniform(0, 10, (m, 3))
    b = a + rng.normal(scale=0.7, size=(m, 3))
    # a third of the edges lie in the plane of a face near them
    k = rng.integers(0, n, m // 3)
    for j, i in enumerate(k):
        t1 = np.cross(normal[i], [1.0, 0.0, 0.0])
        t1 /= np.linalg.norm(t1)
        a[j] = c[i] + rng.uniform(-0.5, 0.5) * t1
        b[j] = a[j] + rng.uniform(0.1, 1.0) * np.cross(normal[i], t1)
    pf, pe, pk = face_edge_pairs(lo, hi, faces, normal, offset, ftol, a, b, tol)
    got = sorted(zip(pf.tolist(), pe.tolist(), pk.tolist()))
    want = _naive_pairs(lo, hi, faces, normal, offset, ftol, a, b, tol)
    assert len(want) > 100 and sum(1 for w in want if w[2] == 0) > 50
    assert got == [(int(f), int(j), int(q)) for f, j, q in want]
    assert np.all(np.diff(pe) >= 0)  # edges in order


def test_the_tree_holds_every_box_once_inside_its_leaves_boxes():
    rng = np.random.default_rng(3)
    lo = rng.uniform(0, 1, (257, 3))
    hi = lo + rng.uniform(0, 0.2, (257, 3))
    order, nlo, nhi, first, count, left = build_box_tree(lo, hi)
    assert np.array_equal(np.sort(order), np.arange(257))
    leaves = np.nonzero(count > 0)[0]
    assert count[leaves].sum() == 257
    for nd in leaves:
        ids = order[first[nd]:first[nd] + count[nd]]
        assert np.all(lo[ids] >= nlo[nd]) and np.all(hi[ids] <= nhi[nd])
    for nd in np.nonzero(count == 0)[0]:
        for ch in (left[nd], left[nd] + 1):
            assert np.all(nlo[ch] >= nlo[nd]) and np.all(nhi[ch] <= nhi[nd])


def test_plane_spans_of_polygons_are_their_crossings_with_the_plane():
    """A square across the plane z = 0.3 spans its two crossing points along x; one
    touching it at a vertex spans that point; one above it spans nothing."""
    pts = np.array([[0, 0, 0], [1, 0, 0], [1, 0, 1], [0, 0, 1],  # x-z square
                    [2, 0, 0.3], [3, 0, 1], [2.5, 0, 2],  # touches z = 0.3 at x = 2
                    [5, 0, 1], [6, 0, 1], [6, 0, 2]], float)  # above
    off = np.array([0, 4, 7, 10])
    fv = np.arange(10)
    face = np.array([0, 1, 2])
    n = np.tile([0.0, 0.0, 1.0], (3, 1))
    u = np.tile([1.0, 0.0, 0.0], (3, 1))
    lo, hi = plane_spans(off, fv, pts, face, n, np.full(3, 0.3), u, np.full(3, 1e-9))
    assert np.allclose([lo[0], hi[0]], [0.0, 1.0])
    assert np.allclose([lo[1], hi[1]], [2.0, 2.0])
    assert lo[2] > hi[2]
