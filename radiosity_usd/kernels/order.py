"""The order in which the per-vertex ``prange`` loops visit the vertices.

A numba ``prange`` hands each thread one contiguous range of iterations, and in mesh
order the costly vertices cluster: those near the shooting patch descend into its
subsources, a penumbra is a region.  In mesh order one thread can get the expensive
half while the other waits.  The loops therefore take blocks of vertices, the
even-numbered blocks first, so that each thread gets blocks from every region.  Each
vertex is still done once, by one thread, so no result depends on the order.
"""

from __future__ import annotations

from ._jit import njit

#: vertices per block of the order the per-vertex loops take (:func:`spread`)
SPREAD_BLOCK = 64


@njit(inline="always")
def even_first(i, n):
    """Item ``i`` of the order 0, 2, 4, ..., 1, 3, 5, ... over ``n`` items."""
    half = (n + 1) // 2
    return 2 * i if i < half else 2 * (i - half) + 1


@njit(inline="always")
def spread_count(n):
    """The iterations of a loop over ``n`` vertices in :func:`spread`'s order."""
    return (n + SPREAD_BLOCK - 1) // SPREAD_BLOCK * SPREAD_BLOCK


@njit(inline="always")
def spread(i, n):
    """Vertex of iteration ``i`` of a ``prange`` over ``spread_count(n)``, or -1 (past the
    last): blocks of ``SPREAD_BLOCK`` vertices, in :func:`even_first` order."""
    nb = (n + SPREAD_BLOCK - 1) // SPREAD_BLOCK
    v = even_first(i // SPREAD_BLOCK, nb) * SPREAD_BLOCK + i % SPREAD_BLOCK
    return v if v < n else -1
