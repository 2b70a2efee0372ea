"""USD input and output (the only package that imports ``pxr``).

Importing it registers the radiosity_usd schemas (``RadiositySettings``,
``RadiosityAPI``) with USD, before any stage is opened by this package.
"""

from .schema_registry import register as _register_schemas

_register_schemas()
