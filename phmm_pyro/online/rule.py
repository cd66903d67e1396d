"""When the motion's evidence has turned against the primitive the sentence names."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..ops.backend import exp_floor

__all__ = ["DisagreementRule"]

@dataclass(frozen=True)
class DisagreementRule:
    """When the motion's evidence has turned against the named primitive.

    The flag is raised once the *tempered* posterior of the primitive the sentence names
    has stayed below ``threshold`` for at least ``hold`` seconds without interruption;
    with ``latch`` it then stays raised until :meth:`OnlineRecognizer.reset`.

    Tempered: the HMM treats successive samples as independent given the state, but
    smoothed features are correlated over a fraction of a second, so its posterior is
    overconfident (on the navigation data the true primitive's posterior fell below 1e-20
    on most demos before their paths parted from the others). The rule uses
    ``softmax(beta * log p(samples so far | primitive))`` with ``beta = dt_0 /
    correlation_time`` (dt_0 the training sample period): roughly one independent
    observation per ``correlation_time`` seconds, whatever the sample rate.

    In that log-likelihood the recognizer's position channel is weighted by
    ``position_weight`` (0.1): positions stay correlated over most of a motion, so counted
    like the features (weight 1) a motion slightly off its primitive's mean path raised
    false alarms on 14 % of matching pairs (navigation, held-out demos).
    """

    threshold: float = 0.005
    hold: float = 0.1
    correlation_time: float = 0.4
    latch: bool = True
    position_weight: float = 0.1

    def __post_init__(self):
        if not 0 < self.threshold < 1:
            raise ValueError(f"threshold must be in (0, 1), got {self.threshold}")
        if self.hold < 0:
            raise ValueError(f"hold must be >= 0 seconds, got {self.hold}")
        if not self.correlation_time > 0:
            raise ValueError(f"correlation_time must be > 0 s, got {self.correlation_time}")
        if not (math.isfinite(self.position_weight) and self.position_weight >= 0):
            raise ValueError(f"position_weight must be >= 0, got {self.position_weight}")

    def tempered(self, log_likelihood, dt0: float) -> np.ndarray:
        """Tempered posteriors (..., P) from log-likelihoods (..., P) of the primitives."""
        z = np.asarray(log_likelihood, dtype=np.float64) * (dt0 / self.correlation_time)
        if z.ndim == 1:  # one set of primitives (the per-sample call): the same reductions
            z = exp_floor(z - z.max())
            return z / z.sum()
        z = exp_floor(z - z.max(-1, keepdims=True))
        return z / z.sum(-1, keepdims=True)

    def first_alarm(self, t, probability) -> float | None:
        """Time at which the rule first fires over a recorded series of the named
        primitive's tempered posterior (``t`` and ``probability`` of shape (T,); see
        :meth:`tempered`), or ``None``. The same rule as the streaming flag, for
        evaluating many sentences on one run."""
        t = np.asarray(t, dtype=np.float64)
        below = np.asarray(probability, dtype=np.float64) < self.threshold
        since = None
        for tk, b in zip(t, below, strict=True):
            if b:
                since = tk if since is None else since
                if tk - since >= self.hold:
                    return float(tk)
            else:
                since = None
        return None

