"""The likelihood temperature of one PHMM's environment posterior for one feature,
calibrated on the demos given (coverage of central intervals of the grid posterior).

What ``phmm-train`` stores and ``describe(uncertainty=True)`` uses is calibrated differently:
on demos held out of the dependency fit, every feature unknown, one temperature per feature,
for the Laplace approximation (:func:`phmm_pyro.system.uncertainty.calibrate_env_posterior`,
:mod:`phmm_pyro.infer.env_posterior`); this grid version stays for the NUTS tests."""

from __future__ import annotations

import numpy as np

__all__ = ["calibrate_temperature", "env_grid_log_likelihood"]


def env_grid_log_likelihood(phmm, sequence, theta_words, grid) -> np.ndarray:
    """``log p(sequence | [theta_words, env])`` for every row of ``grid`` (Q, P), one
    batched pass (no gradients: the tHMM's fast scoring)."""
    grid = np.atleast_2d(np.asarray(grid, dtype=np.float64))
    words = np.asarray(theta_words, dtype=np.float64)
    th = np.concatenate([np.broadcast_to(words, (len(grid), len(words))), grid], 1)
    return phmm.thmm.score_under(sequence, phmm.parameters(th).params)


def calibrate_temperature(phmm, sequences, theta_words, env_true, env_low, env_high,
                          level: float = 0.9, n_grid: int = 81,
                          temperatures=None) -> float:
    """The smallest likelihood temperature whose central ``level`` intervals (one
    environment feature, uniform prior on [env_low, env_high], posterior on a grid) cover
    the true value of at least ``level`` of the given (training) demonstrations."""
    low, high = float(np.ravel(env_low)[0]), float(np.ravel(env_high)[0])
    grid = np.linspace(low, high, n_grid)
    lls = np.stack([env_grid_log_likelihood(phmm, s, w, grid[:, None])
                    for s, w in zip(sequences, theta_words, strict=True)])
    truth = np.ravel(np.asarray(env_true, dtype=np.float64))
    temps = np.logspace(0, 4, 41) if temperatures is None else np.asarray(temperatures)
    a = (1 - level) / 2
    for tau in temps:
        lp = lls / tau
        post = np.exp(lp - lp.max(1, keepdims=True))
        cdf = np.cumsum(post, 1) / post.sum(1, keepdims=True)
        lo = grid[np.argmax(cdf >= a, 1)]
        hi = grid[np.argmax(cdf >= 1 - a, 1)]
        if np.mean((truth >= lo) & (truth <= hi)) >= level:
            return float(tau)
    return float(temps[-1])
