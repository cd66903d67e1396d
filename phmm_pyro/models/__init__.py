"""Models: the time-based HMM estimator (and, re-exported, its parameters and distribution)."""

from ..distributions.thmm import TimeBasedHMMDistribution
from ..ops.thmm import THMMParams, hmm_factors, left_to_right_mask
from .thmm import HYPERPARAMETERS, ConvergenceWarning, TimeBasedHMM, fit_thmms

__all__ = ["HYPERPARAMETERS", "ConvergenceWarning", "THMMParams", "TimeBasedHMM",
           "TimeBasedHMMDistribution", "fit_thmms", "hmm_factors", "left_to_right_mask"]
