"""theta -> lambda(theta), torch end to end (or NumPy for a NumPy theta on the CPU,
:mod:`.arrays`): what f is (layouts), what the dependency model
sees of theta (design), the dependency models f(theta), and the projection onto valid
parameters. Nothing here knows about estimators; :mod:`phmm_pyro.models.phmm` composes it."""

from .design import THETA_WORDS, ThetaDesign
from .effects import EffectsLayout, profile_speed
from .layouts import (
    ADAPTABLE,
    PARAMETRISATIONS,
    SIGNED_FLOOR,
    RelativeLayout,
    StateLayout,
    log_duration,
    make_layout,
)
from .projection import Projected, project

__all__ = ["ADAPTABLE", "PARAMETRISATIONS", "SIGNED_FLOOR", "THETA_WORDS", "EffectsLayout",
           "Projected", "RelativeLayout", "StateLayout", "ThetaDesign", "log_duration",
           "make_layout", "profile_speed", "project"]
