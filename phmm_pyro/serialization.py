"""Moved to :mod:`phmm_pyro.io.components`; this name stays for existing imports."""

from .io.components import *  # noqa: F403
from .io.components import __all__  # noqa: F401
