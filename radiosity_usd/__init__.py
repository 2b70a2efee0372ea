"""radiosity_usd: bake diffuse global illumination (progressive radiosity) into USD.

Python entry point::

    from radiosity_usd import bake, Settings
    result = bake("scene.usda", "scene_baked.usda", Settings(tolerance=1e-3))
"""

from .errors import OutputError, RadiosityError, SceneError, SchemaError, SolverError
from .settings import Settings  # standard library only: ``import radiosity_usd`` stays light
from .version import __version__


def bake(*args, **kwargs):
    """See :func:`radiosity_usd.api.bake`."""
    from .api import bake as _bake

    return _bake(*args, **kwargs)


__all__ = ["bake", "Settings", "RadiosityError", "SceneError", "SchemaError", "SolverError", "OutputError", "__version__"]
