"""Up-front memory estimate of a bake, and the check that stops a bake too large for
the machine before it starts (instead of being killed half-way).

The model is fitted to peak resident memory measured on the bundled rooms and the
Cornell box (``benchmarks/memory_model.py`` re-measures it): the solver's state
grows with the number of elements, and :func:`radiosity_usd.meshing.estimate_elements`
predicts that number from the scene's areas and the element size before any
meshing is done.  Measured: within about 10 % on 28k to 180k elements.
"""

from __future__ import annotations

import math
import os

from .errors import SolverError
from .meshing import estimate_elements, face_max_edges

#: resident bytes per element the mesher's upper-bound estimate predicts (fitted)
BYTES_PER_ESTIMATED_ELEMENT = 1300
#: resident bytes a bake needs whatever its size (kernels loaded from the cache, buffers)
FIXED_BYTES = 20 << 20
#: the bake may plan to use at most this share of the available memory
USABLE_SHARE = 0.8
#: environment variable capping the memory a bake may plan to use (bytes; "2G", "500M" too)
MEMORY_LIMIT_ENV = "RADIOSITY_USD_MEMORY_LIMIT"


def estimate_bake_memory(scene, settings) -> dict:
    """{"elements": predicted upper bound, "bytes": extra resident memory} for ``settings``
    (resolved :class:`~radiosity_usd.solver.Settings`)."""
    h = face_max_edges(scene, settings.max_edge, max_subsource_power=settings.max_subsource_power,
                       min_area=settings.area_threshold)
    elements = estimate_elements(scene, h)
    return {"elements": int(elements), "bytes": int(FIXED_BYTES + BYTES_PER_ESTIMATED_ELEMENT * elements)}


def _parse_bytes(text: str) -> int:
    t = text.strip().upper().removesuffix("B")
    scale = {"K": 1 << 10, "M": 1 << 20, "G": 1 << 30, "T": 1 << 40}
    if t and t[-1] in scale:
        return int(float(t[:-1]) * scale[t[-1]])
    return int(float(t))


def available_memory() -> int | None:
    """Bytes a new allocation can get: the smallest of ``RADIOSITY_USD_MEMORY_LIMIT``, the
    cgroup's remaining limit and the kernel's MemAvailable; None if none is known."""
    found = []
    env = os.environ.get(MEMORY_LIMIT_ENV)
    if env:
        try:
            found.append(_parse_bytes(env))
        except ValueError:
            raise SolverError(f"{MEMORY_LIMIT_ENV}={env!r}: expected a number of bytes such as 2G or 500M") from None
    try:
        with open("/sys/fs/cgroup/memory.max") as f:
            limit = f.read().strip()
        if limit != "max":
            with open("/sys/fs/cgroup/memory.current") as f:
                found.append(int(limit) - int(f.read().strip()))
    except (OSError, ValueError):
        pass
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    found.append(int(line.split()[1]) * 1024)
                    break
    except (OSError, ValueError, IndexError):
        pass
    return min(found) if found else None


def check_memory(scene, settings, *, where: str = "") -> dict:
    """Raise SolverError when the estimate exceeds the usable memory; returns the estimate
    with ``available`` (bytes or None) added."""
    est = estimate_bake_memory(scene, settings)
    avail = available_memory()
    est["available"] = avail
    if avail is not None and est["bytes"] > USABLE_SHARE * avail:
        factor = math.sqrt(est["bytes"] / max(USABLE_SHARE * avail - FIXED_BYTES, 1.0))
        prefix = f"{where}: " if where else ""
        raise SolverError(
            f"{prefix}the bake would need about {est['bytes'] / 2**30:.2f} GiB ({est['elements']:,} elements) "
            f"but only {avail / 2**30:.2f} GiB are available; raise --max-edge to about "
            f"{settings.max_edge * factor:.3g} m (elements grow as 1 / max_edge^2), or set "
            "radiosity:maxEdgeLength on the largest prims"
        )
    return est
