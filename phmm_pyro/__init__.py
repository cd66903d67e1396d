"""phmm-pyro: language-parameterised motion primitives with parametric time-based HMMs.

Implements and extends Medina, Shelley, Lee, Takano & Hirche, "Towards Interactive Physical
Robotic Assistance: Parameterizing Motion Primitives Through Natural Language".

The top-level names are imported on first use (PEP 562), so ``import phmm_pyro.cli`` and the
console commands start without loading torch and Pyro.
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

_LAZY = {
    "GenerationResult": ".system", "ModelFileError": ".io.errors", "MotionLanguageSystem": ".system",
    "ParametricHMM": ".phmm",
    "THMMParams": ".models", "TimeBasedHMM": ".models", "TimeBasedHMMDistribution": ".models",
    "fit_thmms": ".models",
}

__all__ = ["GenerationResult", "ModelFileError", "MotionLanguageSystem", "ParametricHMM",
           "TimeBasedHMM", "TimeBasedHMMDistribution", "THMMParams", "fit_thmms"]


def __getattr__(name: str):
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name], __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'phmm_pyro' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__))
