"""The model file's error type."""

from __future__ import annotations

__all__ = ["ModelFileError"]


class ModelFileError(ValueError):
    """A model file is truncated, corrupted, of another version, or inconsistent."""
