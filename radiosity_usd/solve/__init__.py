"""Solving: one progressive loop (:mod:`.loop`), its shot strategies and receiver meshes.

:func:`solve` picks the strategy from the resolved settings: the hybrid
(:mod:`.hybrid`) on a uniform mesh, on two levels (:mod:`.twolevel`) or on an
adaptive mesh (:mod:`.adaptive`), or the hemicube and wallace methods
(:mod:`.methods`).
"""

from __future__ import annotations

from ..settings import Settings, two_level
from .adaptive import solve_adaptive
from .hybrid import solve_uniform
from .loop import Solution
from .methods import SOLVERS
from .twolevel import solve_two_level


def solve(scene, settings: Settings | None = None, *, progress=None, observer=None) -> Solution:
    """Mesh the scene and shoot until the unshot power is below the tolerance.

    ``progress(shot, residual)`` is called after every shot when given;
    ``observer(shot, residual, mesh, radiosity)`` too, with the current (V, 3)
    vertex radiosity (a fresh array), e.g. to write snapshots.
    """
    settings = (settings or Settings()).resolved(scene)
    if settings.method != "hybrid":
        run = SOLVERS[settings.method]
    elif settings.subdivision == "adaptive":
        run = solve_adaptive
    elif two_level(settings):
        run = solve_two_level
    else:
        run = solve_uniform
    solution = run(scene, settings, progress=progress, observer=observer)
    # the output records what the contact lines did (radiosity_usd/contacts.py)
    hidden = solution.mesh.element_hidden
    solution.stats["hidden_elements"] = 0 if hidden is None else int(hidden.sum())
    return solution


__all__ = ["Settings", "Solution", "solve"]
