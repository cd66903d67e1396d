"""Moved to :mod:`phmm_pyro.system.library`; this name stays for existing imports."""

from .system.library import *  # noqa: F403
from .system.library import __all__  # noqa: F401
