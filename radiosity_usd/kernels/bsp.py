"""Ray queries against a flattened BSP tree (thesis §4.2, Fig. 4.3).

The tree is built in :mod:`radiosity_usd.accel` and handed to these kernels as
flat arrays (pbrt style: built with pointers, flattened, walked with a small
explicit stack):

* ``node_plane (N, 4) float64`` -- ``[nx, ny, nz, w]``, unit normal, plane
  ``n . x = w``; the front child holds what lies on ``n . x > w``.  A row of
  zeros marks a *bucket* leaf whose triangles are not coplanar (depth cap,
  ``leaf_size``, or triangles too thin to define a plane); the traversal below
  then simply tests them over the whole interval, with no special case.
* ``node_front, node_back (N,) int32`` -- child indices, ``-1`` for none.
* ``node_first, node_count (N,) int32`` -- the node's range in ``node_tris``.
* ``node_tris (K,) int32`` -- original triangle ids (a triangle cut by planes
  is listed at every node holding a piece of it; pieces are never stored).
* ``v0, e1, e2 (T, 3) float64`` -- triangle corner and edges ``v1 - v0``,
  ``v2 - v0``.

Rays are ``o + t d`` with ``d`` not normalised.  ``bsp_occluded`` and
``bsp_closest_hit`` allocate nothing on the heap: their stack lives in the
function's frame (``alloca``), so they are safe to call millions of times from
``prange`` loops.
"""

from __future__ import annotations

import numpy as np
from numba import carray, types
from numba.core import cgutils
from numba.extending import intrinsic

from ._jit import njit, pjit, prange

#: Entries of the traversal stack.  ``closest_hit`` pushes at most two entries
#: per tree level, so trees of depth <= STACK_SIZE // 2 never overflow; the
#: builder caps the depth at that (``accel.MAX_DEPTH``).  A deeper tree still
#: gives correct answers: the kernels fall back to testing every listed triangle.
STACK_SIZE = 128

#: Inclusive-edge slack of the Möller–Trumbore barycentric test
#: (dimensionless): a ray through the shared edge of two triangles hits at
#: least one of them despite rounding.
BARY_EPS = 1e-12

#: Rays making an angle with a triangle's plane whose sine is below this
#: (relative to ``|e1| |e2|``, so a little more for obtuse triangles) miss it:
#: such hits are ill-conditioned and a zero-thickness triangle seen that edge-on
#: blocks nothing.  Keeps the barycentric error below ~1e-8.
PARALLEL_SIN = 1e-8

#: Half-width of the slab around a node plane that counts as "on the plane"
#: while classifying a ray segment, relative to the magnitude of the numbers
#: involved (``|w| + |o|_1 + |t| |d|_1``).  Both children are visited over the
#: slab, so triangles touching the plane are never skipped; it must exceed the
#: builder's coplanarity tolerance (``accel.COPLANAR_REL_TOL``) and rounding.
SLAB_REL_TOL = 1e-9


def _stack_slots(dtype):
    """An intrinsic ``f(n)``: pointer to ``n`` (a literal) ``dtype`` slots in the
    caller's stack frame (freed when the caller returns: never return a view of it)."""

    @intrinsic
    def stack_slots(typingctx, n):
        if not isinstance(n, types.IntegerLiteral):
            return None

        def codegen(context, builder, signature, args):
            return cgutils.alloca_once(builder, context.get_value_type(dtype), size=n.literal_value)

        return types.CPointer(dtype)(n), codegen

    return stack_slots


_stack_f64 = _stack_slots(types.float64)
_stack_i64 = _stack_slots(types.int64)
_stack_i32 = _stack_slots(types.int32)


@njit
def ray_triangle(ox, oy, oz, dx, dy, dz, v0, e1, e2, k):
    """Möller & Trumbore (1997) ray/triangle test against triangle ``k``.

    Returns the ray parameter ``t >= 0`` of the hit (``o + t d``), or ``inf``
    on a miss, when the ray is parallel to the triangle's plane (within
    :data:`PARALLEL_SIN`) or when the hit lies behind the origin.  Two-sided; edges are inclusive
    (barycentrics may undershoot by :data:`BARY_EPS`).  NaN input is a miss.
    """
    ax, ay, az = e1[k, 0], e1[k, 1], e1[k, 2]
    bx, by, bz = e2[k, 0], e2[k, 1], e2[k, 2]
    # p = d x e2 ; det = e1 . p  (MT eq. 4)
    px = dy * bz - dz * by
    py = dz * bx - dx * bz
    pz = dx * by - dy * bx
    det = ax * px + ay * py + az * pz
    # |det| = |d| |e1 x e2| sin(angle of d to the plane) <= |d| |e1| |e2|:
    # grazing rays are misses, so ill-conditioned hits cannot land off the triangle.
    scale2 = (ax * ax + ay * ay + az * az) * (bx * bx + by * by + bz * bz) * (dx * dx + dy * dy + dz * dz)
    if not (det * det > PARALLEL_SIN * PARALLEL_SIN * scale2):
        return np.inf
    inv = 1.0 / det
    # s = o - v0 ; u = (s . p) / det
    sx = ox - v0[k, 0]
    sy = oy - v0[k, 1]
    sz = oz - v0[k, 2]
    u = (sx * px + sy * py + sz * pz) * inv
    if not (u >= -BARY_EPS and u <= 1.0 + BARY_EPS):
        return np.inf
    # q = s x e1 ; v = (d . q) / det
    qx = sy * az - sz * ay
    qy = sz * ax - sx * az
    qz = sx * ay - sy * ax
    v = (dx * qx + dy * qy + dz * qz) * inv
    if not (v >= -BARY_EPS and u + v <= 1.0 + BARY_EPS):
        return np.inf
    # t = (e2 . q) / det
    t = (bx * qx + by * qy + bz * qz) * inv
    if not (t >= 0.0):
        return np.inf
    return t


@njit
def brute_closest_hit(ox, oy, oz, dx, dy, dz, t_min, t_max, node_tris, v0, e1, e2):
    """Nearest hit with ``t_min < t < t_max`` among all triangles listed in
    ``node_tris``, by testing every entry: ``(t, tri)`` or ``(inf, -1)``.

    The reference the BSP traversal must reproduce exactly (same arithmetic),
    and the kernels' fallback should a tree be deeper than the stack.
    """
    best = t_max
    best_tri = -1
    for j in range(node_tris.shape[0]):
        k = node_tris[j]
        t = ray_triangle(ox, oy, oz, dx, dy, dz, v0, e1, e2, k)
        if t > t_min and t < best:
            best = t
            best_tri = k
    if best_tri < 0:
        return np.inf, -1
    return best, best_tri


@njit
def _split_segment(ox, oy, oz, dx, dy, dz, ta, tb, node_plane, node):
    """Classify the segment ``[ta, tb]`` against the plane of ``node`` (Fig. 4.3).

    Returns ``(front_first, near_lo, near_hi, far_lo, far_hi, tri_lo, tri_hi)``:
    the near child (front if ``front_first``) is reached over
    ``[near_lo, near_hi]``, the far child over ``[far_lo, far_hi]`` and the
    node's own (coplanar) triangles over ``[tri_lo, tri_hi]``; an empty
    interval (``lo > hi``) means "not reached".  The intervals overlap by a
    slab of :data:`SLAB_REL_TOL` around the plane.
    """
    nx = node_plane[node, 0]
    ny = node_plane[node, 1]
    nz = node_plane[node, 2]
    w = node_plane[node, 3]
    denom = nx * dx + ny * dy + nz * dz
    dist = nx * ox + ny * oy + nz * oz - w  # d(t) = dist + t denom
    scale = abs(w) + abs(ox) + abs(oy) + abs(oz)
    dlen = abs(dx) + abs(dy) + abs(dz)
    # Both ends beyond the slab on one side: only that child (no division).
    da = dist + ta * denom
    sa = SLAB_REL_TOL * (scale + abs(ta) * dlen)
    if tb < np.inf:
        db = dist + tb * denom
        sb = SLAB_REL_TOL * (scale + abs(tb) * dlen)
        if da > sa and db > sb:
            return (True, ta, tb, 1.0, 0.0, 1.0, 0.0)
        if da < -sa and db < -sb:
            return (False, ta, tb, 1.0, 0.0, 1.0, 0.0)
    else:
        if da > sa and denom >= 0.0:
            return (True, ta, tb, 1.0, 0.0, 1.0, 0.0)
        if da < -sa and denom <= 0.0:
            return (False, ta, tb, 1.0, 0.0, 1.0, 0.0)
    # Crossing (or touching) the plane: split the interval at t_plane +- slab.
    if denom != 0.0:
        t_plane = -dist / denom
        dt = SLAB_REL_TOL * (scale + abs(t_plane) * dlen) / abs(denom)
        lo = t_plane - dt
        hi = t_plane + dt
        if abs(lo) < np.inf and abs(hi) < np.inf:
            # d grows with t when denom > 0: the back side comes first.
            front_first = denom < 0.0
            return (front_first, ta, min(tb, hi), max(ta, lo), tb, max(ta, lo), min(tb, hi))
    # Parallel to the plane (or numerically so): one side, or inside the slab.
    slack = SLAB_REL_TOL * scale
    if dist > slack:
        return (True, ta, tb, 1.0, 0.0, 1.0, 0.0)
    if dist < -slack:
        return (False, ta, tb, 1.0, 0.0, 1.0, 0.0)
    return (True, ta, tb, ta, tb, ta, tb)


@njit
def bsp_occluded(ox, oy, oz, dx, dy, dz, t_min, t_max,
                 node_plane, node_front, node_back, node_first, node_count, node_tris,
                 v0, e1, e2):
    """True iff some triangle is hit at ``t_min < t < t_max`` (any-hit query).

    Walks only the children the segment reaches (the thesis' direction pruning)
    and returns at the first hit found.  No heap allocation.
    """
    if node_plane.shape[0] == 0 or not (t_min < t_max):
        return False
    stack_node = carray(_stack_i64(STACK_SIZE), STACK_SIZE)
    stack_lo = carray(_stack_f64(STACK_SIZE), STACK_SIZE)
    stack_hi = carray(_stack_f64(STACK_SIZE), STACK_SIZE)
    sp = 0
    node = 0
    ta = t_min
    tb = t_max
    while True:
        if node >= 0:
            front_first, n_lo, n_hi, f_lo, f_hi, c_lo, c_hi = _split_segment(
                ox, oy, oz, dx, dy, dz, ta, tb, node_plane, node)
            # the node's own triangles, if the segment reaches their plane
            if c_lo <= c_hi:
                first = node_first[node]
                for j in range(first, first + node_count[node]):
                    t = ray_triangle(ox, oy, oz, dx, dy, dz, v0, e1, e2, node_tris[j])
                    if t > t_min and t < t_max:
                        return True
            if front_first:
                near = node_front[node]
                far = node_back[node]
            else:
                near = node_back[node]
                far = node_front[node]
            if far >= 0 and f_lo <= f_hi:
                if sp >= STACK_SIZE:
                    t, k = brute_closest_hit(ox, oy, oz, dx, dy, dz, t_min, t_max, node_tris, v0, e1, e2)
                    return k >= 0
                stack_node[sp] = far
                stack_lo[sp] = f_lo
                stack_hi[sp] = f_hi
                sp += 1
            if near >= 0 and n_lo <= n_hi:
                node = near
                ta = n_lo
                tb = n_hi
                continue
        if sp == 0:
            return False
        sp -= 1
        node = stack_node[sp]
        ta = stack_lo[sp]
        tb = stack_hi[sp]


@njit
def bsp_closest_hit(ox, oy, oz, dx, dy, dz, t_min, t_max,
                    node_plane, node_front, node_back, node_first, node_count, node_tris,
                    v0, e1, e2):
    """Nearest hit with ``t_min < t < t_max``: ``(t, tri)``, or ``(inf, -1)``.

    Front-to-back traversal (thesis §4.2): near child, then the node's own
    triangles at the plane crossing, then the far child.  Every pending entry
    carries a lower bound of the ``t`` it can contribute; entries starting
    beyond the best hit so far are dropped, so the walk ends as soon as the
    first hit is confirmed nearest.  A hit is accepted wherever it lies (it is
    a real hit); the intervals only prune.  No heap allocation.
    """
    if node_plane.shape[0] == 0 or not (t_min < t_max):
        return np.inf, -1
    # entries: node >= 0 -> subtree; node < 0 -> triangles of node -(node + 1)
    stack_node = carray(_stack_i64(STACK_SIZE), STACK_SIZE)
    stack_lo = carray(_stack_f64(STACK_SIZE), STACK_SIZE)
    stack_hi = carray(_stack_f64(STACK_SIZE), STACK_SIZE)
    sp = 0
    best = t_max
    best_tri = -1
    node = 0
    ta = t_min
    tb = t_max
    while True:
        if ta <= best:
            if node < 0:
                # coplanar triangles of a node, reached at the plane crossing
                owner = -node - 1
                first = node_first[owner]
                for j in range(first, first + node_count[owner]):
                    k = node_tris[j]
                    t = ray_triangle(ox, oy, oz, dx, dy, dz, v0, e1, e2, k)
                    if t > t_min and t < best:
                        best = t
                        best_tri = k
            else:
                front_first, n_lo, n_hi, f_lo, f_hi, c_lo, c_hi = _split_segment(
                    ox, oy, oz, dx, dy, dz, ta, tb, node_plane, node)
                if front_first:
                    near = node_front[node]
                    far = node_back[node]
                else:
                    near = node_back[node]
                    far = node_front[node]
                descend = near >= 0 and n_lo <= n_hi
                if sp + 2 > STACK_SIZE:
                    return brute_closest_hit(ox, oy, oz, dx, dy, dz, t_min, t_max, node_tris, v0, e1, e2)
                # pushed in reverse order of visit: far child, then own triangles
                if far >= 0 and f_lo <= f_hi:
                    stack_node[sp] = far
                    stack_lo[sp] = f_lo
                    stack_hi[sp] = f_hi
                    sp += 1
                if c_lo <= c_hi and node_count[node] > 0:
                    if descend:
                        stack_node[sp] = -node - 1
                        stack_lo[sp] = c_lo
                        stack_hi[sp] = c_hi
                        sp += 1
                    else:
                        first = node_first[node]
                        for j in range(first, first + node_count[node]):
                            k = node_tris[j]
                            t = ray_triangle(ox, oy, oz, dx, dy, dz, v0, e1, e2, k)
                            if t > t_min and t < best:
                                best = t
                                best_tri = k
                if descend:
                    node = near
                    ta = n_lo
                    tb = n_hi
                    continue
        if sp == 0:
            break
        sp -= 1
        node = stack_node[sp]
        ta = stack_lo[sp]
        tb = stack_hi[sp]
    if best_tri < 0:
        return np.inf, -1
    return best, best_tri


@pjit
def bsp_occluded_batch(origins, targets, eps,
                       node_plane, node_front, node_back, node_first, node_count, node_tris,
                       v0, e1, e2):
    """``(R,) bool``: is the segment ``origins[r] -> targets[r]`` blocked at
    ``t in (eps, 1 - eps)`` (``d = target - origin``)?  One ray per iteration,
    so results do not depend on the thread count."""
    n = origins.shape[0]
    out = np.zeros(n, dtype=np.bool_)
    for r in prange(n):
        ox = origins[r, 0]
        oy = origins[r, 1]
        oz = origins[r, 2]
        out[r] = bsp_occluded(ox, oy, oz,
                              targets[r, 0] - ox, targets[r, 1] - oy, targets[r, 2] - oz,
                              eps, 1.0 - eps,
                              node_plane, node_front, node_back, node_first, node_count, node_tris,
                              v0, e1, e2)
    return out


@pjit
def bsp_closest_hit_batch(origins, directions, t_max,
                          node_plane, node_front, node_back, node_first, node_count, node_tris,
                          v0, e1, e2):
    """``(t (R,), tri (R,) int32)``: nearest hit of ``o + t d`` with
    ``0 < t < t_max`` per ray, ``(inf, -1)`` when none."""
    n = origins.shape[0]
    t_out = np.empty(n, dtype=np.float64)
    tri_out = np.empty(n, dtype=np.int32)
    for r in prange(n):
        t, k = bsp_closest_hit(origins[r, 0], origins[r, 1], origins[r, 2],
                               directions[r, 0], directions[r, 1], directions[r, 2],
                               0.0, t_max,
                               node_plane, node_front, node_back, node_first, node_count, node_tris,
                               v0, e1, e2)
        t_out[r] = t
        tri_out[r] = k
    return t_out, tri_out


@pjit
def brute_closest_hit_batch(origins, directions, t_min, t_max, node_tris, v0, e1, e2):
    """Batched :func:`brute_closest_hit` (reference for tests and benchmarks)."""
    n = origins.shape[0]
    t_out = np.empty(n, dtype=np.float64)
    tri_out = np.empty(n, dtype=np.int32)
    for r in prange(n):
        t, k = brute_closest_hit(origins[r, 0], origins[r, 1], origins[r, 2],
                                 directions[r, 0], directions[r, 1], directions[r, 2],
                                 t_min, t_max, node_tris, v0, e1, e2)
        t_out[r] = t
        tri_out[r] = k
    return t_out, tri_out


@njit
def bsp_occluded_counted(ox, oy, oz, dx, dy, dz, t_min, t_max,
                         node_plane, node_front, node_back, node_first, node_count, node_tris,
                         v0, e1, e2):
    """:func:`bsp_occluded` that also counts its ray/triangle tests:
    ``(occluded, tests)``.  A statistics variant (the benchmark's), the same walk."""
    if node_plane.shape[0] == 0 or not (t_min < t_max):
        return False, 0
    stack_node = carray(_stack_i64(STACK_SIZE), STACK_SIZE)
    stack_lo = carray(_stack_f64(STACK_SIZE), STACK_SIZE)
    stack_hi = carray(_stack_f64(STACK_SIZE), STACK_SIZE)
    sp = 0
    node = 0
    ta = t_min
    tb = t_max
    tests = 0
    while True:
        if node >= 0:
            front_first, n_lo, n_hi, f_lo, f_hi, c_lo, c_hi = _split_segment(
                ox, oy, oz, dx, dy, dz, ta, tb, node_plane, node)
            if c_lo <= c_hi:
                first = node_first[node]
                for j in range(first, first + node_count[node]):
                    tests += 1
                    t = ray_triangle(ox, oy, oz, dx, dy, dz, v0, e1, e2, node_tris[j])
                    if t > t_min and t < t_max:
                        return True, tests
            if front_first:
                near = node_front[node]
                far = node_back[node]
            else:
                near = node_back[node]
                far = node_front[node]
            if far >= 0 and f_lo <= f_hi:
                if sp >= STACK_SIZE:
                    return brute_closest_hit(ox, oy, oz, dx, dy, dz, t_min, t_max, node_tris, v0, e1, e2)[1] >= 0, \
                        tests + node_tris.shape[0]
                stack_node[sp] = far
                stack_lo[sp] = f_lo
                stack_hi[sp] = f_hi
                sp += 1
            if near >= 0 and n_lo <= n_hi:
                node = near
                ta = n_lo
                tb = n_hi
                continue
        if sp == 0:
            return False, tests
        sp -= 1
        node = stack_node[sp]
        ta = stack_lo[sp]
        tb = stack_hi[sp]


@njit
def bsp_occluded_unpruned_counted(ox, oy, oz, dx, dy, dz, t_min, t_max,
                                  node_plane, node_front, node_back, node_first, node_count, node_tris,
                                  v0, e1, e2):
    """The ordinary front-to-back BSP walk of thesis §4.2 *without* direction
    pruning (Fig. 4.3): guided by the ray's origin only, it visits the near
    child, the node's triangles and the far child of every node, until a
    hit inside the segment.  (Stopping at the first surface met beyond the
    segment, the thesis' "first intersection at the vertex", needs a strict
    front-to-back order, which a tree that lists a cut triangle at every node
    it reaches does not give.)  ``(occluded, tests)``; for the statistics only."""
    if node_plane.shape[0] == 0 or not (t_min < t_max):
        return False, 0
    stack_node = carray(_stack_i64(STACK_SIZE), STACK_SIZE)
    sp = 0
    tests = 0
    # entries: node >= 0 -> subtree; node < 0 -> triangles of node -(node + 1)
    stack_node[sp] = 0
    sp += 1
    while sp > 0:
        sp -= 1
        node = stack_node[sp]
        if node < 0:
            owner = -node - 1
            first = node_first[owner]
            for j in range(first, first + node_count[owner]):
                tests += 1
                t = ray_triangle(ox, oy, oz, dx, dy, dz, v0, e1, e2, node_tris[j])
                if t > t_min and t < t_max:
                    return True, tests
            continue
        side = (node_plane[node, 0] * ox + node_plane[node, 1] * oy + node_plane[node, 2] * oz
                - node_plane[node, 3])
        if side >= 0.0:
            near = node_front[node]
            far = node_back[node]
        else:
            near = node_back[node]
            far = node_front[node]
        if sp + 3 > STACK_SIZE:
            return brute_closest_hit(ox, oy, oz, dx, dy, dz, t_min, t_max, node_tris, v0, e1, e2)[1] >= 0, \
                tests + node_tris.shape[0]
        # pushed in reverse order of visit
        if far >= 0:
            stack_node[sp] = far
            sp += 1
        if node_count[node] > 0:
            stack_node[sp] = -node - 1
            sp += 1
        if near >= 0:
            stack_node[sp] = near
            sp += 1
    return False, tests


@pjit
def bsp_occlusion_stats_batch(origins, targets, eps_len,
                              node_plane, node_front, node_back, node_first, node_count, node_tris,
                              v0, e1, e2):
    """Per segment ``origins[r] -> targets[r]`` (hits at distances above
    ``eps_len`` from both ends, as in the solver): ``(occluded, tests with
    pruning, occluded without pruning, tests without pruning)``."""
    n = origins.shape[0]
    occ = np.zeros(n, np.bool_)
    occ_u = np.zeros(n, np.bool_)
    tests = np.zeros(n, np.int64)
    tests_u = np.zeros(n, np.int64)
    for r in prange(n):
        ox = origins[r, 0]
        oy = origins[r, 1]
        oz = origins[r, 2]
        dx = targets[r, 0] - ox
        dy = targets[r, 1] - oy
        dz = targets[r, 2] - oz
        m = eps_len / np.sqrt(dx * dx + dy * dy + dz * dz)
        a, k = bsp_occluded_counted(ox, oy, oz, dx, dy, dz, m, 1.0 - m, node_plane, node_front, node_back,
                                    node_first, node_count, node_tris, v0, e1, e2)
        b, ku = bsp_occluded_unpruned_counted(ox, oy, oz, dx, dy, dz, m, 1.0 - m, node_plane, node_front,
                                              node_back, node_first, node_count, node_tris, v0, e1, e2)
        occ[r] = a
        tests[r] = k
        occ_u[r] = b
        tests_u[r] = ku
    return occ, tests, occ_u, tests_u


@pjit
def bsp_occluded_segments(origins, targets, eps_len,
                          node_plane, node_front, node_back, node_first, node_count, node_tris,
                          v0, e1, e2):
    """``(R,) bool``, the solver's query on a batch: segment ``origins[r] ->
    targets[r]`` blocked at distances above ``eps_len`` from both ends."""
    n = origins.shape[0]
    out = np.zeros(n, np.bool_)
    for r in prange(n):
        ox = origins[r, 0]
        oy = origins[r, 1]
        oz = origins[r, 2]
        dx = targets[r, 0] - ox
        dy = targets[r, 1] - oy
        dz = targets[r, 2] - oz
        m = eps_len / np.sqrt(dx * dx + dy * dy + dz * dz)
        out[r] = bsp_occluded(ox, oy, oz, dx, dy, dz, m, 1.0 - m,
                              node_plane, node_front, node_back, node_first, node_count, node_tris, v0, e1, e2)
    return out


# ---------------------------------------------------------------------------
# The solver's packed layout (issue 3: ray throughput).  Same tree, same
# arithmetic, fewer memory streams:
#
# * ``node_plane (N, 10) float64`` -- the plane as above, then the bounding
#   box ``[lo xyz, hi xyz]`` of the triangles in the node's subtree (widened
#   by ``accel.BOX_MARGIN_REL``; ``-inf, inf`` for none known).  The walk
#   clips the segment to the box before it classifies it against the plane:
#   an autopartition's cells are unbounded, and without the box a segment
#   walks every subtree whose half-space it crosses however far its
#   triangles lie (built with the surface-area heuristic, the boxes halve the
#   time per ray; benchmarks/visibility.py);
# * ``node_link (N, 4) int32`` -- ``[front, back, first, count]`` in one row;
# * ``tri_data (T, 10) float64`` -- per triangle ``v0, e1, e2`` and
#   ``|e1|^2 |e2|^2`` (the part of ray_triangle's parallelism scale that does
#   not depend on the ray, rounded exactly as ray_triangle rounds it), so a
#   triangle test reads one contiguous row;
# * ``node_tris`` as above (rows of ``tri_data``).
#
# :func:`ray_triangle_packed` returns bit-identical ``t`` to
# :func:`ray_triangle`, and a box only removes parts of the segment where the
# subtree has no triangle, so :func:`bsp_occluded_packed` answers exactly as
# :func:`bsp_occluded` and as brute force (tests/test_bsp.py checks both).
# ---------------------------------------------------------------------------


@njit
def subtree_bounds(node_front, node_back, node_first, node_count, node_tris, tri_lo, tri_hi, margin):
    """``(N, 6)`` boxes ``[lo, hi]`` of the triangles in each node's subtree,
    widened by ``margin``.  Nodes are in pre-order (children after their
    parent), so one backward pass suffices."""
    n = node_front.shape[0]
    box = np.empty((n, 6))
    for i in range(n - 1, -1, -1):
        for a in range(3):
            box[i, a] = np.inf
            box[i, 3 + a] = -np.inf
        for j in range(node_first[i], node_first[i] + node_count[i]):
            k = node_tris[j]
            for a in range(3):
                box[i, a] = min(box[i, a], tri_lo[k, a])
                box[i, 3 + a] = max(box[i, 3 + a], tri_hi[k, a])
        for c in (node_front[i], node_back[i]):
            if c >= 0:
                for a in range(6):
                    if a < 3:
                        box[i, a] = min(box[i, a], box[c, a])
                    else:
                        box[i, a] = max(box[i, a], box[c, a])
    for i in range(n):
        for a in range(3):
            box[i, a] -= margin
            box[i, 3 + a] += margin
    return box


@njit
def _clip_to_box(o, inv, zero, lo, hi, ta, tb):
    """``[ta, tb]`` clipped to the slab ``lo <= o + t d <= hi`` of one axis
    (``inv = 1 / d``; ``zero``: ``d == 0``).  NaN leaves the interval alone."""
    if zero:
        if o < lo or o > hi:
            return 1.0, 0.0
        return ta, tb
    t0 = (lo - o) * inv
    t1 = (hi - o) * inv
    if inv < 0.0:
        t0, t1 = t1, t0
    if t0 > ta:
        ta = t0
    if t1 < tb:
        tb = t1
    return ta, tb


def pack_triangles(v0, e1, e2):
    """``tri_data (T, 10)`` of the packed layout from corner and edge arrays."""
    v0 = np.asarray(v0, np.float64)
    e1 = np.asarray(e1, np.float64)
    e2 = np.asarray(e2, np.float64)
    out = np.empty((v0.shape[0], 10))
    out[:, 0:3] = v0
    out[:, 3:6] = e1
    out[:, 6:9] = e2
    a = (e1[:, 0] * e1[:, 0] + e1[:, 1] * e1[:, 1]) + e1[:, 2] * e1[:, 2]
    b = (e2[:, 0] * e2[:, 0] + e2[:, 1] * e2[:, 1]) + e2[:, 2] * e2[:, 2]
    out[:, 9] = a * b
    return out


@njit
def ray_triangle_packed(ox, oy, oz, dx, dy, dz, tri_data, k):
    """:func:`ray_triangle` on row ``k`` of ``tri_data`` (same operations, same result)."""
    ax = tri_data[k, 3]
    ay = tri_data[k, 4]
    az = tri_data[k, 5]
    bx = tri_data[k, 6]
    by = tri_data[k, 7]
    bz = tri_data[k, 8]
    px = dy * bz - dz * by
    py = dz * bx - dx * bz
    pz = dx * by - dy * bx
    det = ax * px + ay * py + az * pz
    scale2 = tri_data[k, 9] * (dx * dx + dy * dy + dz * dz)
    if not (det * det > PARALLEL_SIN * PARALLEL_SIN * scale2):
        return np.inf
    inv = 1.0 / det
    sx = ox - tri_data[k, 0]
    sy = oy - tri_data[k, 1]
    sz = oz - tri_data[k, 2]
    u = (sx * px + sy * py + sz * pz) * inv
    if not (u >= -BARY_EPS and u <= 1.0 + BARY_EPS):
        return np.inf
    qx = sy * az - sz * ay
    qy = sz * ax - sx * az
    qz = sx * ay - sy * ax
    v = (dx * qx + dy * qy + dz * qz) * inv
    if not (v >= -BARY_EPS and u + v <= 1.0 + BARY_EPS):
        return np.inf
    t = (bx * qx + by * qy + bz * qz) * inv
    if not (t >= 0.0):
        return np.inf
    return t


@njit
def bsp_occluded_packed(ox, oy, oz, dx, dy, dz, t_min, t_max, node_plane, node_link, node_tris, tri_data):
    """:func:`bsp_occluded` on the packed layout: the same walk (direction
    pruning, any-hit), with the per-ray parts of the slab tolerance hoisted and
    the segment clipped to each node's subtree box first."""
    return bsp_blocker_packed(ox, oy, oz, dx, dy, dz, t_min, t_max, node_plane, node_link, node_tris, tri_data) >= 0


@njit
def bsp_blocker_packed(ox, oy, oz, dx, dy, dz, t_min, t_max, node_plane, node_link, node_tris, tri_data):
    """The walk of :func:`bsp_occluded_packed`: the row of ``tri_data`` of the first
    triangle found that the ray hits at ``t_min < t < t_max``, or -1 if none does."""
    if node_plane.shape[0] == 0 or not (t_min < t_max):
        return -1
    stack_node = carray(_stack_i64(STACK_SIZE), STACK_SIZE)
    stack_lo = carray(_stack_f64(STACK_SIZE), STACK_SIZE)
    stack_hi = carray(_stack_f64(STACK_SIZE), STACK_SIZE)
    o1 = abs(ox) + abs(oy) + abs(oz)
    dlen = abs(dx) + abs(dy) + abs(dz)
    zx = dx == 0.0
    zy = dy == 0.0
    zz = dz == 0.0
    ix = 1.0 / dx if not zx else 0.0
    iy = 1.0 / dy if not zy else 0.0
    iz = 1.0 / dz if not zz else 0.0
    sp = 0
    node = 0
    ta = t_min
    tb = t_max
    while True:
        if node >= 0:
            ta, tb = _clip_to_box(ox, ix, zx, node_plane[node, 4], node_plane[node, 7], ta, tb)
            ta, tb = _clip_to_box(oy, iy, zy, node_plane[node, 5], node_plane[node, 8], ta, tb)
            ta, tb = _clip_to_box(oz, iz, zz, node_plane[node, 6], node_plane[node, 9], ta, tb)
            if ta > tb:
                node = -1
                continue
        if node >= 0:
            nx = node_plane[node, 0]
            ny = node_plane[node, 1]
            nz = node_plane[node, 2]
            w = node_plane[node, 3]
            front = node_link[node, 0]
            back = node_link[node, 1]
            count = node_link[node, 3]
            denom = nx * dx + ny * dy + nz * dz
            dist = nx * ox + ny * oy + nz * oz - w
            scale = abs(w) + o1
            da = dist + ta * denom
            sa = SLAB_REL_TOL * (scale + abs(ta) * dlen)
            db = dist + tb * denom
            sb = SLAB_REL_TOL * (scale + abs(tb) * dlen)
            # which child first, and the intervals (see _split_segment)
            own = False
            near = -1
            far = -1
            n_lo = ta
            n_hi = tb
            f_lo = 1.0
            f_hi = 0.0
            crossing = True
            if tb < np.inf:
                if da > sa and db > sb:
                    near = front
                    crossing = False
                elif da < -sa and db < -sb:
                    near = back
                    crossing = False
            elif da > sa and denom >= 0.0:
                near = front
                crossing = False
            elif da < -sa and denom <= 0.0:
                near = back
                crossing = False
            if crossing:
                parallel = True
                if denom != 0.0:
                    t_plane = -dist / denom
                    dt = SLAB_REL_TOL * (scale + abs(t_plane) * dlen) / abs(denom)
                    lo = t_plane - dt
                    hi = t_plane + dt
                    if abs(lo) < np.inf and abs(hi) < np.inf:
                        parallel = False
                        # d grows with t when denom > 0: the back side comes first
                        if denom < 0.0:
                            near = front
                            far = back
                        else:
                            near = back
                            far = front
                        n_hi = min(tb, hi)
                        f_lo = max(ta, lo)
                        f_hi = tb
                        own = f_lo <= n_hi
                if parallel:
                    slack = SLAB_REL_TOL * scale
                    if dist > slack:
                        near = front
                    elif dist < -slack:
                        near = back
                    else:
                        near = front
                        far = back
                        f_lo = ta
                        f_hi = tb
                        own = True
            if own and count > 0:
                first = node_link[node, 2]
                for j in range(first, first + count):
                    t = ray_triangle_packed(ox, oy, oz, dx, dy, dz, tri_data, node_tris[j])
                    if t > t_min and t < t_max:
                        return node_tris[j]
            if far >= 0 and f_lo <= f_hi:
                if sp >= STACK_SIZE:
                    for j in range(node_tris.shape[0]):
                        t = ray_triangle_packed(ox, oy, oz, dx, dy, dz, tri_data, node_tris[j])
                        if t > t_min and t < t_max:
                            return node_tris[j]
                    return -1
                stack_node[sp] = far
                stack_lo[sp] = f_lo
                stack_hi[sp] = f_hi
                sp += 1
            if near >= 0 and n_lo <= n_hi:
                node = near
                ta = n_lo
                tb = n_hi
                continue
        if sp == 0:
            return -1
        sp -= 1
        node = stack_node[sp]
        ta = stack_lo[sp]
        tb = stack_hi[sp]


@pjit
def bsp_occluded_segments_packed(origins, targets, eps_len, node_plane, node_link, node_tris, tri_data):
    """:func:`bsp_occluded_segments` on the packed layout."""
    n = origins.shape[0]
    out = np.zeros(n, np.bool_)
    for r in prange(n):
        ox = origins[r, 0]
        oy = origins[r, 1]
        oz = origins[r, 2]
        dx = targets[r, 0] - ox
        dy = targets[r, 1] - oy
        dz = targets[r, 2] - oz
        m = eps_len / np.sqrt(dx * dx + dy * dy + dz * dz)
        out[r] = bsp_occluded_packed(ox, oy, oz, dx, dy, dz, m, 1.0 - m, node_plane, node_link, node_tris, tri_data)
    return out
