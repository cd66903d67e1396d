"""Dependency models f(theta): how the words and the environment change a tHMM's parameters.

- :class:`GMMDependency` (``gmm``, the paper; ``gmm_groups``: one component per training
  primitive): a Gaussian mixture over ``[f, theta]``, then GMR on theta;
- :class:`LinearDependency` (``linear``): ridge regression (the linear PHMM);
- :class:`NoDependency` (``none``): ``f = 0``, the plain tHMM (the lower bound);
- :mod:`.speed`: the pooled speed model of the ``effects`` parametrisation.
"""

from __future__ import annotations

from collections.abc import Sequence

from .base import DependencyModel
from .gmm import GMMDependency
from .linear import LinearDependency, NoDependency
from .speed import pooled_speed, within_primitive_slopes

__all__ = ["DEPENDENCY_MODELS", "DependencyModel", "GMMDependency", "LinearDependency",
           "NoDependency", "make_dependency", "pooled_speed", "theta_names",
           "within_primitive_slopes"]

DEPENDENCY_MODELS = {"gmm": GMMDependency, "linear": LinearDependency, "none": NoDependency}


def make_dependency(kind: str = "gmm", **kwargs):
    """A dependency model by name: ``gmm``, ``linear``, ``none``, or ``gmm_groups`` (the GMM
    with one component per training primitive, ``init="groups", max_iter=0``)."""
    if kind == "gmm_groups":
        return GMMDependency(**{"init": "groups", "max_iter": 0, **kwargs})
    if kind not in DEPENDENCY_MODELS:
        raise ValueError(f"unknown dependency model {kind!r}; expected one of "
                         f"{sorted([*DEPENDENCY_MODELS, 'gmm_groups'])}")
    return DEPENDENCY_MODELS[kind](**kwargs)


def theta_names(vocabulary_words: Sequence[str], env_names: Sequence[str]) -> list[str]:
    """Names of theta's components: ``word:<w>`` then ``env:<name>``."""
    return [f"word:{w}" for w in vocabulary_words] + [f"env:{e}" for e in env_names]
