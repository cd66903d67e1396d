"""Models: the time-based HMM (a Pyro distribution plus its estimator)."""

from .thmm import (
    ConvergenceWarning,
    THMMParams,
    TimeBasedHMM,
    TimeBasedHMMDistribution,
    fit_thmms,
    hmm_factors,
    left_to_right_mask,
)

__all__ = ["ConvergenceWarning", "THMMParams", "TimeBasedHMM", "TimeBasedHMMDistribution", "fit_thmms",
           "hmm_factors", "left_to_right_mask"]
