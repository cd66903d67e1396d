"""The model file's error type: :class:`phmm_pyro.errors.ModelFileError` (the library's error
hierarchy), under the name the model file's readers import."""

from __future__ import annotations

from ..errors import ModelFileError

__all__ = ["ModelFileError"]
