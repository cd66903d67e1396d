"""The model file's error type: :class:`phmm_pyro.errors.ModelFileError` (the library's error
hierarchy), under the name the model file's readers import; and :class:`OutputPathError`,
an output the library refuses to write (checked before any work)."""

from __future__ import annotations

from ..errors import ModelFileError, PhmmError

__all__ = ["ModelFileError", "OutputPathError"]


class OutputPathError(PhmmError):
    """An output path that cannot be written as asked: a directory, a missing or read-only
    parent, a read-only file, a run directory another training is writing into."""
