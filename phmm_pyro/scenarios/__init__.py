"""Scenarios: where the demonstrations come from, and what else is known about them.

A :class:`Scenario` is what the ``data`` config group selects (docs/design.md section 3).
Every scenario loads a :class:`~phmm_pyro.data.DemonstrationSet`; the generic code (training,
cross-validation, generation, description) needs nothing else. A scenario with a generator
behind it adds what only it can know: ground-truth metrics, its paper figures, how to draw
its environment, which environment values count as "seen".

- :class:`FileScenario`: the user's own CSV/Parquet file (no ground truth);
- :class:`LasaScenario`: the LASA handwriting set (no ground truth);
- :class:`NavigationScenario` (:mod:`phmm_pyro.scenarios.navigation`, imported on first
  use): the embedded synthetic navigation data with its ground truth and Figs. 5-8;
- :class:`Reach3DScenario` (:mod:`phmm_pyro.scenarios.reach3d`): a 3-D reaching task.
"""

from __future__ import annotations

import importlib

from .base import (
    SCENARIO_NAMES,
    FileScenario,
    LasaScenario,
    Scenario,
    scenario_from_config,
    scenario_name,
)

__all__ = ["SCENARIO_NAMES", "FileScenario", "LasaScenario", "NavigationScenario",
           "Reach3DScenario", "Scenario", "scenario_from_config", "scenario_name"]

_LAZY = {"NavigationScenario": ".navigation", "Reach3DScenario": ".reach3d"}


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name], __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
