"""Pure tensor maths: HMM inference and Gaussian (mixture) conditioning. No model objects."""

from .gaussian import (
    GMRConditioner,
    GMRResult,
    gaussian_condition,
    gmr,
    mvn_log_prob,
    safe_cholesky,
)
from .hmm import Posterior, forward_backward, posteriors_discrete_hmm, single_thread, viterbi

__all__ = [
    "GMRConditioner", "GMRResult", "gaussian_condition", "gmr", "mvn_log_prob", "safe_cholesky", "Posterior",
    "forward_backward", "posteriors_discrete_hmm", "single_thread", "viterbi",
]
