"""The model file's error type: :class:`phmm_pyro.errors.ModelFileError` (the library's error
hierarchy), under the name the model file's readers import; and
:class:`~phmm_pyro.io.files.OutputPathError`, an output the library refuses to write
(checked before any work; defined with the writers, in the bottom layer)."""

from __future__ import annotations

from ..errors import ModelFileError
from .files import OutputPathError

__all__ = ["ModelFileError", "OutputPathError"]
