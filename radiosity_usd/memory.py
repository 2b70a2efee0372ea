"""How much memory a bake may still take: the environment's cap, the cgroup's limit
and the kernel's MemAvailable.  Standard library only."""

from __future__ import annotations

import os

from .errors import SolverError

#: the bake may plan to use at most this share of the available memory
USABLE_SHARE = 0.8
#: environment variable capping the memory a bake may plan to use (bytes; "2G", "500M" too)
MEMORY_LIMIT_ENV = "RADIOSITY_USD_MEMORY_LIMIT"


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


def shot_rows_budget(limit: int, available: int | None = None) -> int:
    """Bytes the recorded shots (radiosity_usd.solve.hybrid.ShotRows) may keep: ``limit``, less when
    memory is short: at most half of ``USABLE_SHARE`` of ``available`` (default
    :func:`available_memory` now), as a recording briefly holds twice its rows.  The
    recordings are a cache: a shot that finds none casts its rays (the answer differs
    by the visibility sampling only, docs/scale.md)."""
    if available is None:
        available = available_memory()
    if available is None:
        return limit
    return int(max(0, min(limit, 0.5 * USABLE_SHARE * available)))
