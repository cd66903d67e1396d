"""The library's own error types: what a user did wrong, as opposed to a bug.

The command line reports these (and only these) as one ``error:`` line; anything else is an
unexpected error and keeps its traceback. Each subclasses ``ValueError`` too, so callers
that caught ``ValueError`` before keep working.

::

    PhmmError
    |-- DataError        a demonstration file or set is malformed or cannot be trained on
    |-- QueryError       a sentence, environment or trajectory given to a trained system
    |-- ModelFileError   a model file is truncated, corrupted, edited or of another version
    `-- ConfigError      a configuration is inconsistent or names something unsupported
"""

from __future__ import annotations

__all__ = ["ConfigError", "DataError", "ModelFileError", "PhmmError", "QueryError"]


class PhmmError(ValueError):
    """Base of the library's own errors (a ``ValueError``)."""


class DataError(PhmmError):
    """Demonstrations the library cannot read or learn from.

    :class:`~phmm_pyro.data.DemonstrationFormatError` is the one raised by the data layer,
    with the problem code and the demonstration at fault."""


class QueryError(PhmmError):
    """A query a trained system refuses (sentence, environment values, trajectory)."""


class ModelFileError(PhmmError):
    """A model file that cannot be loaded."""


class ConfigError(PhmmError):
    """A configuration that cannot be run."""
