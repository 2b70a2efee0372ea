"""radiosity_usd: bake diffuse global illumination (progressive radiosity) into USD.

Python entry point::

    from radiosity_usd import bake, Settings
    result = bake("scene.usda", "scene_baked.usda", Settings(tolerance=1e-3))
"""

__version__ = "0.1.0"

from .errors import OutputError, RadiosityError, SceneError, SchemaError, SolverError  # noqa: E402
from .solver import Settings  # noqa: E402


def bake(*args, **kwargs):
    """See :func:`radiosity_usd.api.bake`."""
    from .api import bake as _bake

    return _bake(*args, **kwargs)


__all__ = ["bake", "Settings", "RadiosityError", "SceneError", "SchemaError", "SolverError", "OutputError", "__version__"]
