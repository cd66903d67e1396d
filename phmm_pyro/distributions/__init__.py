"""Distributions of the model zoo, in the style of ``pyro.distributions``."""

from .thmm import TimeBasedHMMDistribution

__all__ = ["TimeBasedHMMDistribution"]
