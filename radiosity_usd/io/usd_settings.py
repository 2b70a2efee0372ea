"""Bake settings from a stage's ``RadiositySettings`` prim, merged with overrides.

Two steps, kept apart so the CLI can record where every value came from:

* :func:`read_stage_settings` returns the *authored* values of the stage's
  ``RadiositySettings`` prim (schema fallbacks are not included), keyed by the
  snake_case names of :class:`radiosity_usd.settings.Settings` fields;
* :func:`resolve_settings` starts from the schema fallbacks, lays the stage
  values over them, then the command-line overrides (``None`` = not given), and
  validates the result.

Keys (the snake_case of the schema's camelCase attribute names, see
:data:`SETTINGS_ATTRIBUTES`): ``method``, ``tolerance``, ``max_shots``,
``max_edge``, ``max_subsource_power``, ``max_subsource_edge``, ``indirect_max_edge``,
``near_distance``, ``penumbra``, ``penumbra_tolerance``, ``crease_angle``, ``ray_epsilon``, ``bsp_seed``,
``visibility``, ``subdivision``, ``hemicube_resolution``, ``hemicube_visible_radius``,
``area_threshold``, ``form_factor_threshold`` and ``flatten``.  Units are the
solver's: lengths in metres, areas in square metres (whatever the stage's
``metersPerUnit``), angles in degrees.  ``None`` means "derive from the scene"
(``max_edge``, ``max_subsource_edge``, ``indirect_max_edge``, ``ray_epsilon``) or "not used"
(``area_threshold``, ``form_factor_threshold``).

Which prim: the one at the path in the root layer's
``customLayerData["radiosity_usd:settingsPrim"]`` when that is authored, else
the only ``RadiositySettings`` prim on the stage (none: no stage settings;
several: :class:`SchemaError` naming them).

Every error is a one-line :class:`~radiosity_usd.errors.SchemaError` naming
the prim and the attribute (or the override).
"""

from __future__ import annotations

import logging
import re

from pxr import Sdf, Usd

from ..errors import SchemaError
from ..settings import check_value
from .schema_registry import SETTINGS_TYPE, register
from .usd_reader import _open_stage

logger = logging.getLogger("radiosity_usd")

#: root-layer customLayerData key naming the RadiositySettings prim to use
SETTINGS_PRIM_KEY = "radiosity_usd:settingsPrim"

#: keys that are output options (for the writer), not solver settings
OUTPUT_KEYS = ("flatten",)

def _snake(name: str) -> str:
    return re.sub(r"(?<!^)(?=[A-Z])", "_", name).lower()


def _definition():
    register()
    d = Usd.SchemaRegistry().FindConcretePrimDefinition(SETTINGS_TYPE)
    if d is None:
        raise SchemaError(f"the {SETTINGS_TYPE} schema is not registered; reinstall radiosity_usd")
    return d


def settings_attributes() -> dict[str, str]:
    """``{schema attribute: settings key}`` of every RadiositySettings attribute."""
    return {name: _snake(name) for name in _definition().GetPropertyNames()}


def settings_defaults() -> dict:
    """``{settings key: schema fallback}``; ``None`` where the schema has no fallback."""
    d = _definition()
    out = {}
    for name in d.GetPropertyNames():
        value = d.GetAttributeDefinition(name).GetFallbackValue()
        out[_snake(name)] = str(value) if d.GetAttributeDefinition(name).GetTypeName() == Sdf.ValueTypeNames.Token else value
    return out


def allowed_tokens(key: str) -> tuple[str, ...]:
    """The schema's ``allowedTokens`` of a token setting (``method``, ``visibility``, ...)."""
    d = _definition()
    for name in d.GetPropertyNames():
        if _snake(name) == key:
            return tuple(str(t) for t in (d.GetAttributeDefinition(name).GetMetadata("allowedTokens") or ()))
    raise KeyError(key)


#: ``{schema attribute: settings key}``, e.g. ``"maxShots": "max_shots"``
SETTINGS_ATTRIBUTES: dict[str, str] = settings_attributes()
_ATTRIBUTE_OF = {v: k for k, v in SETTINGS_ATTRIBUTES.items()}


class StageSettings(dict):
    """The authored settings of one RadiositySettings prim (a dict of settings keys).

    ``prim_path`` is the prim's path (``None`` when the stage has none) and
    ``warnings`` lists one-line notes (authored attributes the schema does not
    know, such as misspelt names)."""

    def __init__(self, values=(), *, prim_path: str | None = None, warnings: list[str] | None = None):
        super().__init__(values)
        self.prim_path = prim_path
        self.warnings = list(warnings or [])


# ------------------------------------------------------------------ reading
def find_settings_prim(stage: Usd.Stage) -> Usd.Prim | None:
    """The RadiositySettings prim the bake uses, or None when the stage has none."""
    register()
    layer = stage.GetRootLayer()
    chosen = layer.customLayerData.get(SETTINGS_PRIM_KEY)
    if chosen is not None:
        where = f"{layer.identifier}: customLayerData {SETTINGS_PRIM_KEY}"
        if not isinstance(chosen, str) or not Sdf.Path.IsValidPathString(chosen) or not Sdf.Path(chosen).IsAbsolutePath():
            raise SchemaError(f"{where} must be an absolute prim path string, got {chosen!r}")
        prim = stage.GetPrimAtPath(chosen)
        if not prim or not prim.IsActive():
            raise SchemaError(f"{where} names {chosen}, which is not an active prim on the stage")
        if not prim.IsA(SETTINGS_TYPE):
            raise SchemaError(f"{where} names {chosen}, a {prim.GetTypeName() or 'typeless'} prim, not a {SETTINGS_TYPE}")
        return prim
    found = [p for p in stage.Traverse() if p.IsA(SETTINGS_TYPE)]
    if len(found) > 1:
        paths = ", ".join(str(p.GetPath()) for p in found)
        raise SchemaError(
            f"{layer.identifier}: {len(found)} {SETTINGS_TYPE} prims ({paths}); choose one with "
            f'customLayerData {{ string "{SETTINGS_PRIM_KEY}" = "<path>" }} on the root layer'
        )
    return found[0] if found else None


def read_stage_settings(stage, time: float | None = None) -> StageSettings:
    """Authored values of the stage's RadiositySettings prim, by settings key, validated.

    ``stage`` is a ``Usd.Stage`` or a USD file path (opened like
    :func:`~radiosity_usd.io.usd_reader.read_stage` does, so callers outside
    ``io`` need not import pxr).

    ``time`` is the time code to read animated values at; ``None`` reads the
    default value, or the earliest time sample of an attribute that has samples
    but no default.  An empty result (``prim_path`` None) when the stage has no
    RadiositySettings prim.
    """
    register()
    stage = _open_stage(stage)
    prim = find_settings_prim(stage)
    if prim is None:
        return StageSettings()
    path = str(prim.GetPath())
    values = {}
    for attr in prim.GetAttributes():
        name = attr.GetName()
        if name not in SETTINGS_ATTRIBUTES or not attr.HasAuthoredValue():
            continue
        if time is not None:
            value = attr.Get(Usd.TimeCode(time))
        elif attr.GetNumTimeSamples() and attr.GetResolveInfo(Usd.TimeCode.Default()).GetSource() != Usd.ResolveInfoSourceDefault:
            value = attr.Get(Usd.TimeCode(attr.GetTimeSamples()[0]))
        else:
            value = attr.Get()
        if value is None:  # authored as a value block
            continue
        key = SETTINGS_ATTRIBUTES[name]
        values[key] = check_setting(key, value, f"{path}: {name}")
    warnings = []
    unknown = sorted(a.GetName() for a in prim.GetAuthoredAttributes() if a.GetName() not in SETTINGS_ATTRIBUTES)
    if unknown:
        line = f"{path}: {', '.join(unknown)} not {SETTINGS_TYPE} attribute(s); ignored (misspelt?)"
        warnings.append(line)
        logger.warning(line)
    return StageSettings(values, prim_path=path, warnings=warnings)


# ------------------------------------------------------------------ resolving
def resolve_settings(stage_values: dict, overrides: dict) -> dict:
    """Defaults, then ``stage_values``, then ``overrides`` (``None`` = not given), validated.

    Returns a dict with every settings key (``None`` where the value is derived
    from the scene or unused).  Raises :class:`SchemaError` for an unknown key
    or a bad value, naming the prim and attribute (or the override) it came from.
    """
    out = settings_defaults()
    prim_path = getattr(stage_values, "prim_path", None) or "stage settings"
    for key, value in (stage_values or {}).items():
        if key not in out:
            raise SchemaError(f"{prim_path}: unknown setting {key!r} (known: {', '.join(sorted(out))})")
        if value is not None:
            out[key] = check_setting(key, value, f"{prim_path}: {_ATTRIBUTE_OF[key]}")
    for key, value in (overrides or {}).items():
        if key not in out:
            raise SchemaError(f"override {key!r}: unknown setting (known: {', '.join(sorted(out))})")
        if value is not None:
            out[key] = check_setting(key, value, f"override {key}")
    return out


def check_setting(key: str, value, where: str):
    """``value`` converted to the type of setting ``key``; SchemaError naming ``where`` if it is bad
    (the bounds are :func:`radiosity_usd.settings.check_value`'s)."""
    if key not in _ATTRIBUTE_OF:
        raise SchemaError(f"{where}: unknown setting {key!r} (known: {', '.join(sorted(_ATTRIBUTE_OF))})")
    return check_value(key, value, where, SchemaError)
