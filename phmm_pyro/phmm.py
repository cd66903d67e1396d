"""Compatibility shim: the PHMM now lives in :mod:`phmm_pyro.models.phmm` (estimator),
:mod:`phmm_pyro.models.phmm_fit` (library-level fitting), :mod:`phmm_pyro.infer.adapt`
(one-step adaptation) and :mod:`phmm_pyro.parametrisation` (theta -> lambda). Every name
this module exported is re-exported here until its importers move."""

from .infer.adapt import adapt_to_demos
from .models.phmm import F_BOUND, SPEED_MODELS, Parameterisation, ParametricHMM
from .models.phmm_fit import fit_dependency, fit_pooled_speed
from .parametrisation import (
    ADAPTABLE,
    PARAMETRISATIONS,
    SIGNED_FLOOR,
    THETA_WORDS,
    ThetaDesign,
    make_layout,
)

__all__ = ["ADAPTABLE", "F_BOUND", "PARAMETRISATIONS", "SIGNED_FLOOR", "SPEED_MODELS",
           "THETA_WORDS", "ParametricHMM", "Parameterisation", "ThetaDesign",
           "adapt_to_demos", "fit_dependency", "fit_pooled_speed", "make_layout"]
