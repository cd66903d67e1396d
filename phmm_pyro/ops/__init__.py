"""Pure array maths, each computation written once (docs/design.md, "One core").

- :mod:`.gaussian`: Gaussian log-density, quadratic-feature weights, conditioning, GMR;
- :mod:`.hmm`: forward-backward (scaled, falling back on :mod:`.hmm_log`'s exact log-space
  recursion), the single filter step, Viterbi; :mod:`.partition`: the differentiable
  log-likelihood (``log_partition``);
- :mod:`.chain`: stay probabilities <-> left-to-right transitions, state durations;
- :mod:`.kinematics`: path length, arc length, speed;
- :mod:`.backend`: the array namespace and the log-space reductions;
- :mod:`.thmm`: the tHMM's parameters, emissions and factors; :mod:`.packing`: batches.
"""

from .backend import exp_floor, logaddexp, logsumexp, namespace
from .chain import (
    expected_state_durations,
    expected_steps,
    remaining_steps,
    stay_of,
    stay_to_transition,
)
from .gaussian import (
    GMRResult,
    gaussian_condition,
    gaussian_weights,
    gmr,
    mvn_log_prob,
    quadratic_features,
    safe_cholesky,
)
from .hmm import (
    Posterior,
    filter_start,
    filter_step,
    forward_backward,
    posteriors_discrete_hmm,
    single_thread,
    viterbi,
)
from .kinematics import arc_length, path_length, segment_lengths, step_speed
from .partition import log_partition

__all__ = [
    "GMRResult", "Posterior", "arc_length", "exp_floor", "expected_state_durations",
    "expected_steps", "filter_start", "filter_step", "forward_backward", "gaussian_condition",
    "gaussian_weights", "gmr", "log_partition", "logaddexp", "logsumexp", "mvn_log_prob", "namespace",
    "path_length", "posteriors_discrete_hmm", "quadratic_features", "remaining_steps",
    "safe_cholesky", "segment_lengths", "single_thread", "stay_of", "stay_to_transition",
    "step_speed", "viterbi",
]
