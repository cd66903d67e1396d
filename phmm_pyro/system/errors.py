"""The refusals of generation (the query side of the library's error hierarchy)."""

from __future__ import annotations

from ..errors import QueryError

__all__ = ["AmbiguousQueryError", "GenerationError"]


class GenerationError(QueryError):
    """A query the system refuses to turn into a motion (it cannot be honoured safely)."""


class AmbiguousQueryError(GenerationError):
    """A sentence that names no primitive (stop-words only), or an ambiguous query under
    ``strict``."""
