"""The refusals of generation (the query side of the library's error hierarchy).

``QueryTypeError`` and ``QueryKeyError`` are :class:`~phmm_pyro.errors.QueryError` s that
are also a ``TypeError`` / ``KeyError``: a query of the wrong type, or naming a primitive or
theta component the system lacks, raised where those built-in types were raised before (so
callers that caught them keep working) while the command line reports them as user errors.
"""

from __future__ import annotations

from ..errors import QueryError

__all__ = ["AmbiguousQueryError", "GenerationError", "QueryKeyError", "QueryTypeError"]


class GenerationError(QueryError):
    """A query the system refuses to turn into a motion (it cannot be honoured safely)."""


class AmbiguousQueryError(GenerationError):
    """A sentence that names no primitive (stop-words only), or an ambiguous query under
    ``strict``."""


class QueryTypeError(QueryError, TypeError):
    """A query value of the wrong type (an environment value that is not a number, ...)."""


class QueryKeyError(QueryError, KeyError):
    """A query naming a primitive or a theta component the system does not have."""

    def __str__(self) -> str:  # the message, not KeyError's repr of it
        return str(self.args[0]) if self.args else ""
