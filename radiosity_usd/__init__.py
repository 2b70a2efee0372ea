"""radiosity_usd: bake diffuse global illumination (progressive radiosity) into USD.

Python entry point::

    from radiosity_usd import bake, Settings
    result = bake("scene.usda", "scene_baked.usda", Settings(tolerance=1e-3))
"""

__version__ = "0.1.0"

from .errors import OutputError, RadiosityError, SceneError, SchemaError, SolverError  # noqa: E402


def __getattr__(name):
    # Settings lives with the numba solver; importing it lazily keeps
    # ``import radiosity_usd`` (and the CLI's start before its signal guard) light.
    if name == "Settings":
        from .solver import Settings

        return Settings
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def bake(*args, **kwargs):
    """See :func:`radiosity_usd.api.bake`."""
    from .api import bake as _bake

    return _bake(*args, **kwargs)


__all__ = ["bake", "Settings", "RadiosityError", "SceneError", "SchemaError", "SolverError", "OutputError", "__version__"]
