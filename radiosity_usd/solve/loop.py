"""The progressive refinement loop (Cohen, Chen, Wallace & Greenberg 1988; thesis ch. 2).

Every method (hybrid, hemicube, wallace) and every receiver mesh (uniform,
two-level, adaptive) runs through :func:`progressive`.  What varies is a
:class:`Shots` strategy: what has still to be shot, who shoots next, how one
shot's form factors and visibility are found and, for the adaptive mesh, how
the receivers are refined while it shoots.  The loop owns the stopping rule
(``tolerance``, ``max_shots``), the shot count, progress and observers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..errors import SolverError
from ..meshing import ReceiverMesh
from ..settings import Settings


@dataclass
class Solution:
    mesh: ReceiverMesh
    radiosity: np.ndarray  # (V, 3) W m^-2, B = E + R at every vertex
    settings: Settings
    stats: dict = field(default_factory=dict)

    @property
    def radiance(self) -> np.ndarray:
        """Outgoing radiance L = B / pi (W sr^-1 m^-2) at every vertex."""
        return self.radiosity / math.pi


class Shots:
    """A shooting strategy: the state :func:`progressive` advances.

    ``residual()`` is the unshot power as a share of the emitted power (asked once after
    every shot, and once before the first; ``next`` may use what it computed);
    ``next(remaining)`` names what shoots next (at most ``remaining`` shots), or
    None when nothing is left to shoot (a fixed schedule has ended);
    ``shoot(what)`` shoots it and returns how many shots it counts;
    ``radiosity()`` is the current (V, 3) vertex radiosity on ``mesh`` (for observers).
    """

    mesh: ReceiverMesh

    def residual(self) -> float:  # pragma: no cover - interface
        raise NotImplementedError

    def next(self, remaining: int):  # pragma: no cover - interface
        raise NotImplementedError

    def shoot(self, what) -> int:  # pragma: no cover - interface
        raise NotImplementedError

    def radiosity(self) -> np.ndarray:  # pragma: no cover - interface
        raise NotImplementedError


def progressive(shots: Shots, tolerance: float, max_shots: int, *, progress=None, observer=None,
                first_shot: int = 0) -> dict:
    """Shoot until the residual is below ``tolerance``, ``max_shots`` are spent or the
    strategy has nothing left; returns ``{"shots", "residual", "converged"}``.

    ``progress(shot, residual)`` and ``observer(shot, residual, mesh, radiosity)`` are
    called after every shot, numbered from ``first_shot``.
    """
    n = 0
    converged = True
    residual = shots.residual()
    while True:
        if residual < tolerance:
            break
        if n >= max_shots:
            converged = False
            break
        what = shots.next(max_shots - n)
        if what is None:
            break
        n += shots.shoot(what)
        residual = shots.residual()
        if progress is not None:
            progress(first_shot + n, residual)
        if observer is not None:
            observer(first_shot + n, residual, shots.mesh, shots.radiosity())
    return dict(shots=n, residual=residual, converged=converged)


def check_radiosity(values: np.ndarray) -> None:
    """Refuse a solution with negative or non-finite values."""
    if not np.all(np.isfinite(values)) or np.any(values < 0):
        raise SolverError("the solution contains negative or non-finite radiosity; please report this scene")
