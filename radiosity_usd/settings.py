"""Bake settings: one dataclass, one validation, one table of what each method uses.

:class:`Settings` is shared by the stage (``RadiositySettings``), the command
line and the Python API.  :func:`check_value` is the only place a setting's
bounds are checked; :meth:`Settings.resolved` derives the scene-dependent
defaults, checks every value and every combination once (:func:`check_combination`),
and marks the result so that later calls return it unchanged.  This module imports
only the standard library and :mod:`radiosity_usd.errors`.
"""

from __future__ import annotations

import math
import operator
from dataclasses import asdict, dataclass, fields

from .errors import SolverError

#: values of ``Settings.visibility``
VISIBILITY_METHODS = ("rays", "hemicube+rays", "auto")

#: values of ``Settings.subdivision``
SUBDIVISION_METHODS = ("uniform", "adaptive")

#: values of ``Settings.penumbra``
PENUMBRA_METHODS = ("exact", "sampled", "off")

#: values of ``Settings.method``: the whole-solver form-factor methods (radiosity_usd/solve/methods.py)
SOLVER_METHODS = ("hybrid", "hemicube", "wallace")

#: token settings and their values
TOKENS = {"method": SOLVER_METHODS, "visibility": VISIBILITY_METHODS, "subdivision": SUBDIVISION_METHODS,
          "penumbra": PENUMBRA_METHODS}

#: a two-level bake needs a coarse mesh at least this many times coarser (in edge length)
TWO_LEVEL_RATIO = 2.0

_INTEGERS = ("max_shots", "bsp_seed", "hemicube_resolution", "hemicube_visible_radius")
_LENGTHS = ("max_edge", "max_subsource_edge", "indirect_max_edge", "ray_epsilon")


class SettingValueError(ValueError):
    """A bad value: ``str(e)`` is what it must be (``"in (0, 1)"``)."""


def _check(key: str, value):
    if key in TOKENS:
        if not isinstance(value, str) or str(value) not in TOKENS[key]:
            raise SettingValueError(f"one of {', '.join(TOKENS[key])}")
        return str(value)
    if key == "flatten":
        if not isinstance(value, bool):
            raise SettingValueError("a bool")
        return value
    if key in _INTEGERS:
        if isinstance(value, bool):
            raise SettingValueError("an integer")
        try:
            v = operator.index(value)
        except TypeError:
            raise SettingValueError("an integer") from None
        if key == "hemicube_resolution" and not (8 <= v <= 8192 and v % 2 == 0):
            raise SettingValueError("an even integer in [8, 8192]")
        if key == "hemicube_visible_radius":
            if not -1 <= v <= 4:
                raise SettingValueError("an integer in [-1, 4]")
        elif v < 0:
            raise SettingValueError("an integer >= 0")
        return v
    if isinstance(value, bool):
        raise SettingValueError("a number")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise SettingValueError("a number") from None
    if not math.isfinite(v):
        raise SettingValueError("finite")
    if key in ("tolerance", "penumbra_tolerance") and not 0 < v < 1:
        raise SettingValueError("in (0, 1)")
    if key in ("max_subsource_power", "form_factor_threshold") and not 0 < v <= 1:
        raise SettingValueError("in (0, 1]")
    if key == "crease_angle" and not 0 <= v <= 180:
        raise SettingValueError("an angle in [0, 180] degrees")
    if key in _LENGTHS and not v > 0:
        raise SettingValueError("a positive length in metres")
    if key == "area_threshold" and not v > 0:
        raise SettingValueError("a positive area in square metres")
    if key == "near_distance" and not v > 0:
        raise SettingValueError("a positive normalised distance")
    return v


def check_value(key: str, value, where: str, error=SolverError):
    """``value`` converted to the type of setting ``key`` (or the output option
    ``flatten``); ``error(f"{where} must be ..., got ...")`` when it is bad."""
    try:
        return _check(key, value)
    except SettingValueError as e:
        raise error(f"{where} must be {e}, got {value!r}") from None


@dataclass
class Settings:
    """Solver settings.  Lengths in metres; ``None`` means "derive from the scene"."""

    max_edge: float | None = None
    """Longest element edge (m); default: scene diagonal / 32."""
    tolerance: float = 1e-3
    """Stop when the unshot power is below this fraction of the emitted power."""
    max_shots: int = 100_000
    max_subsource_power: float = 0.05
    """Largest share of the total emitted power one subsource may carry (thesis §3.4 iii)."""
    max_subsource_edge: float | None = None
    """Longest subsource edge (m); default: 4 x max_edge.  The shots of a two-level
    bake's coarse mesh scale it by indirect_max_edge / max_edge."""
    indirect_max_edge: float | None = None
    """Two-level bake (radiosity_usd/solve/twolevel.py, uniform hybrid only): light that has
    bounced at least once is received on a mesh of this max edge (m) and interpolated
    to the output vertices, when it is at least TWO_LEVEL_RATIO x max_edge; smaller
    values receive everything on the output mesh.  Default: scene diagonal / 32
    (the default max_edge), so a default bake is one-level."""
    near_distance: float = 1.0
    """Normalised distance (distance / sqrt(area)) below which a subsource is split
    further for that receiver (thesis §3.4 ii uses 0.3 for the hemicube).  The least
    one: a node whose radiosity varies is split farther out, up to NEAR_FIELD_MAX
    (kernels/shoot.node_near_field, NEAR_FIELD_ERROR), and a leaf whose radiosity
    varies is received with its linear field (kernels/shoot.leaf_linear_field)."""
    penumbra: str = "exact"
    """What a vertex in the penumbra of a light's shot gets (``PENUMBRA_METHODS``).
    A vertex is in a penumbra when some of the shot's subsources are visible
    from it and some blocked (one ray each) or, with ``"exact"``, when some of the
    light's own corners are and some are not; it and two rings of its mesh
    neighbours are then redone: ``"exact"`` (default) each subsource's visible part found by
    clipping the occluders between it and the vertex
    (radiosity_usd/kernels/shadow_clip.py), Baum's formula on it; ``"sampled"``
    each subsource on the shadow's edge tested at points and cut into pieces;
    ``"off"`` one ray per subsource, whole or nothing.  The shots of patches that
    do not emit (reflectors: many, dim, with soft shadows) always take one ray
    per subsource.  docs/speed_accuracy.md has the error and the cost of each."""
    penumbra_tolerance: float = 0.005
    """The error a penumbra vertex may keep per shot, as a share of what it
    receives.  ``"exact"``: the subsources that would bring least, together at
    most this share, keep one ray; ``"sampled"``: a piece on a shadow's edge is
    cut into four while its form factor is above this share (thesis §3.4:
    subsources small where a shadow edge crosses them)."""
    crease_angle: float = 20.0
    """Degrees; vertices are split where faces meet at a larger angle."""
    ray_epsilon: float | None = None
    """Ray end-point margin (m); default: 1e-8 x scene diagonal."""
    bsp_seed: int = 0
    area_threshold: float | None = None
    """Smallest element area (m^2) the mesher may make (thesis §6.4); per-prim
    ``radiosity:minElementArea`` takes precedence; None: no bound."""
    form_factor_threshold: float | None = None
    """Thesis §6.4, adaptive subdivision only: a receiving element whose form
    factor from the shooting patch (unoccluded, the patch's area weighed by
    reciprocity) exceeds this is split until it no longer does or
    ``area_threshold`` stops it, in (0, 1]; None: no form-factor refinement."""
    visibility: str = "rays"
    """How a subsource/vertex pair's visibility is decided (thesis ch. 4):
    ``"rays"`` one BSP ray per pair; ``"hemicube+rays"`` the §4.1 item-buffer
    pre-test at each subsource, a ray only where it is ambiguous; ``"auto"``
    per shot, whichever :func:`radiosity_usd.solve.hybrid.visibility_cost` predicts
    cheaper.  The shots a patch repeats come from its recorded rows in every mode,
    and with the default exact pre-test rule the three give the same radiosity
    (tests/test_hemicube.py)."""
    hemicube_resolution: int = 128
    """Pixels along a hemicube face's edge (even, >= 8)."""
    hemicube_visible_radius: int = -1
    """Pre-test rule for "visible": -1 (default) the exact test (every triangle
    that meets the vertex's pixel nearer than the vertex misses the segment;
    docs/visibility.md); r >= 0 the item-buffer rule, the vertex's polygon in
    every pixel within Chebyshev radius r (0: the thesis' single pixel; 1:
    with its 8 neighbours), which is resolution-dependent (see issue 3)."""
    subdivision: str = "uniform"
    """Receiver meshing (``SUBDIVISION_METHODS``): ``"uniform"`` every element edge
    <= max_edge, meshed once; ``"adaptive"`` max_edge is the coarse start, refined
    at every shot along shadow boundaries and radiosity gradients (radiosity_usd/solve/adaptive.py)."""
    method: str = "hybrid"
    """Whole-solver method (``SOLVER_METHODS``): ``"hybrid"`` the thesis' ch. 4 solver;
    ``"hemicube"`` Cohen & Greenberg element radiosity; ``"wallace"`` ray-traced disks
    (radiosity_usd/solve/methods.py)."""

    def resolved(self, scene) -> "Settings":
        """A copy with the scene-dependent defaults filled in (``scene.scene_diagonal()``),
        every value checked and every combination checked (:func:`check_combination`).
        Resolved settings resolve to themselves."""
        if getattr(self, "_resolved", False):
            return self
        s = Settings(**asdict(self))
        diag = scene.scene_diagonal() or 1.0
        if s.max_edge is None:
            s.max_edge = diag / 32.0
        if s.max_subsource_edge is None:
            s.max_subsource_edge = 4.0 * s.max_edge
        if s.indirect_max_edge is None:
            s.indirect_max_edge = diag / 32.0
        if s.ray_epsilon is None:
            s.ray_epsilon = 1e-8 * diag
        for f in fields(s):
            v = getattr(s, f.name)
            if v is not None:
                setattr(s, f.name, check_value(f.name, v, f"setting {f.name}"))
        check_combination(self)
        object.__setattr__(s, "_resolved", True)
        return s


def two_level(settings: Settings) -> bool:
    """Whether these resolved settings bake in two levels (radiosity_usd/solve/twolevel.py)."""
    return (settings.method == "hybrid" and settings.subdivision == "uniform"
            and settings.indirect_max_edge >= TWO_LEVEL_RATIO * settings.max_edge)


#: the settings every method and mesh mode uses
_COMMON = frozenset({"method", "subdivision", "tolerance", "max_shots", "max_edge", "max_subsource_power",
                     "crease_angle", "area_threshold", "ray_epsilon"})


def used_settings(settings: Settings) -> frozenset:
    """The settings a bake with ``settings`` uses: the README's table of settings.

    * hybrid, uniform: the subsource cut (edge, near distance), the visibility mode
      (the hemicube's resolution and radius with ``hemicube+rays`` and ``auto``), the
      penumbra treatment (its tolerance unless ``off``), the two-level edge, the BSP seed;
    * hybrid, adaptive: the subsource edge, the penumbra treatment (``exact`` or
      ``sampled``, no tolerance: sample points), the form-factor threshold, the BSP seed;
    * hemicube: the hemicube's resolution (one hemicube per shooting element);
    * wallace: the subsource edge (disks by the §3.4 guidelines), the BSP seed.
    """
    used = set(_COMMON)
    if settings.method == "hybrid":
        used |= {"max_subsource_edge", "bsp_seed", "penumbra"}
        if settings.subdivision == "uniform":
            used |= {"near_distance", "visibility", "indirect_max_edge"}
            if settings.visibility != "rays":
                used |= {"hemicube_resolution", "hemicube_visible_radius"}
            if settings.penumbra != "off":
                used.add("penumbra_tolerance")
        else:
            used.add("form_factor_threshold")
    elif settings.method == "hemicube":
        used.add("hemicube_resolution")
    elif settings.method == "wallace":
        used |= {"max_subsource_edge", "bsp_seed"}
    return frozenset(used)


#: combinations refused although each setting is used: (test, the one-line reason)
_REFUSED = (
    (lambda s: s.method != "hybrid" and s.subdivision == "adaptive",
     "setting subdivision='adaptive' needs method 'hybrid' (the hemicube and wallace methods mesh uniformly)"),
    (lambda s: s.method == "hybrid" and s.subdivision == "adaptive" and s.penumbra == "off",
     "setting penumbra='off' is not available with subdivision 'adaptive' (its penumbra vertices are "
     "always sampled or clipped: use 'sampled' or 'exact')"),
)


def check_combination(settings: Settings) -> None:
    """Refuse, in one line naming the setting and the method, a setting given a
    value other than its default that the method or mesh mode does not use, and
    the combinations of ``_REFUSED``."""
    for test, reason in _REFUSED:
        if test(settings):
            raise SolverError(reason)
    used = used_settings(settings)
    default = Settings()
    mode = f"method '{settings.method}'" + (f" with subdivision '{settings.subdivision}'"
                                             if settings.method == "hybrid" else "")
    for f in fields(settings):
        v = getattr(settings, f.name)
        if f.name not in used and v is not None and v != getattr(default, f.name):
            raise SolverError(f"setting {f.name}={v!r} is not used by {mode}; remove it "
                              f"(README: table of settings)")


def unused_settings(settings: Settings) -> list[str]:
    """The settings recorded with a bake that it did not use (their defaults), sorted."""
    used = used_settings(settings)
    return sorted(f.name for f in fields(settings) if f.name not in used and getattr(settings, f.name) is not None)
