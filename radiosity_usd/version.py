"""The tool version, recorded with every bake and compared by staleness checks."""

__version__ = "0.1.0"
