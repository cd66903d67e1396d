"""Moved to :mod:`phmm_pyro.io.files`; this name stays for existing imports."""

from .io.files import atomic_write

__all__ = ["atomic_write"]
