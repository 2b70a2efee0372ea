"""One error hierarchy for the whole package.

Messages name the file or prim and say what to do about it; the CLI prints
``str(error)`` as a single line and exits with a non-zero code.
"""


class RadiosityError(Exception):
    """Base class of every error the package raises on purpose."""


class SceneError(RadiosityError):
    """The input stage cannot be turned into a valid Scene (bad file, geometry, material)."""


class SchemaError(RadiosityError):
    """Settings or schema values are invalid."""


class SolverError(RadiosityError):
    """The solver was given inconsistent input or could not proceed."""


class OutputError(RadiosityError):
    """The output cannot be written (bad path, unwritable directory, validation failure)."""
