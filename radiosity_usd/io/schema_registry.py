"""Registration of the codeless radiosity_usd schemas with USD's plugin system.

The schemas (``RadiositySettings``, ``RadiosityAPI``) are described by the
generated ``plugInfo.json`` and ``generatedSchema.usda`` in
``radiosity_usd/schemas/``.  USD builds its schema registry once, when it is
first asked for it (typically when the first stage is opened), so
:func:`register` must run before that: ``radiosity_usd.io`` calls it when it is
imported.  Calling it again is harmless.
"""

from __future__ import annotations

from pathlib import Path

from pxr import Plug, Usd

from ..errors import SchemaError

#: folder holding the generated plugInfo.json and generatedSchema.usda
SCHEMA_DIR = Path(__file__).resolve().parent.parent / "schemas"

#: the plugin's name (``libraryName`` in schemas/schema.usda)
PLUGIN_NAME = "radiosityUsd"

SETTINGS_TYPE = "RadiositySettings"
API_SCHEMA = "RadiosityAPI"

_registered = False


def register() -> None:
    """Register the schema plugin (idempotent); raise SchemaError when it cannot be."""
    global _registered
    if _registered:
        return
    registry = Plug.Registry()
    if registry.GetPluginWithName(PLUGIN_NAME) is None:
        if not (SCHEMA_DIR / "plugInfo.json").is_file():
            raise SchemaError(f"{SCHEMA_DIR / 'plugInfo.json'}: schema plugin file missing; reinstall radiosity_usd")
        registry.RegisterPlugins(str(SCHEMA_DIR))
        if registry.GetPluginWithName(PLUGIN_NAME) is None:
            raise SchemaError(f"{SCHEMA_DIR / 'plugInfo.json'}: USD did not register the {PLUGIN_NAME} plugin")
    _registered = True


def is_registered() -> bool:
    """True when USD's schema registry knows both radiosity_usd schemas."""
    reg = Usd.SchemaRegistry()
    return (
        reg.FindConcretePrimDefinition(SETTINGS_TYPE) is not None
        and reg.FindAppliedAPIPrimDefinition(API_SCHEMA) is not None
    )
