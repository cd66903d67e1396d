"""Compatibility shim: the dependency models now live in
:mod:`phmm_pyro.parametrisation.dependency`. Every name this module exported is re-exported
here until its importers (and the Hydra configs' ``_target_``) move."""

from .parametrisation.dependency import (
    DEPENDENCY_MODELS,
    GMMDependency,
    LinearDependency,
    NoDependency,
    make_dependency,
    theta_names,
)

__all__ = ["DEPENDENCY_MODELS", "GMMDependency", "LinearDependency", "NoDependency",
           "make_dependency", "theta_names"]
