"""The one place where numba compilation options live.

Every kernel in ``radiosity_usd.kernels`` is compiled with :func:`njit` (serial)
or :func:`pjit` (may use ``prange``).  ``cache=True`` writes the compiled code
next to the sources (``__pycache__``) so the second start of the CLI does not
recompile.  ``fastmath`` stays off: ``inf`` is used as a "no hit" sentinel and
results must not depend on reassociation.
"""

from __future__ import annotations

import numba

_OPTIONS = dict(cache=True, fastmath=False, error_model="numpy", nogil=True)


def njit(*args, **kwargs):
    """``numba.njit`` with the project's options (serial kernels)."""
    opts = dict(_OPTIONS)
    opts.update(kwargs)
    if args and callable(args[0]):
        return numba.njit(**opts)(args[0])
    return numba.njit(*args, **opts)


def pjit(*args, **kwargs):
    """``numba.njit(parallel=True)`` with the project's options."""
    opts = dict(_OPTIONS, parallel=True)
    opts.update(kwargs)
    if args and callable(args[0]):
        return numba.njit(**opts)(args[0])
    return numba.njit(*args, **opts)


prange = numba.prange


def set_threads(n: int) -> int:
    """Run parallel kernels on ``n`` threads (at most numba's maximum); returns the number set."""
    n = max(1, min(int(n), numba.config.NUMBA_NUM_THREADS))
    numba.set_num_threads(n)
    return n
