"""MAP of the unknown environment features of one motion under a PHMM by bounded L-BFGS
with autograd gradients (scipy's ``L-BFGS-B``, ``jac`` from torch), started from the best of
the given start and a coarse grid over the box, so the result does not depend on the start
(a deterministic optimiser: no learning rate, no step count)."""

from __future__ import annotations

import itertools

import numpy as np
import torch
from scipy.optimize import minimize

__all__ = ["env_log_likelihood_and_grad", "env_map", "grid_points", "score_env"]


def env_log_likelihood_and_grad(phmm, sequence, theta_words, env_fixed):
    """``f(env) -> (log p(sequence | [theta_words, env]), d/d env)`` (float, (U,) array)
    for the unknown features (the NaN entries of ``env_fixed``), autograd's gradient through
    the PHMM (:meth:`~phmm_pyro.models.phmm.ParametricHMM.distribution`)."""
    dev = phmm.device
    fixed = torch.as_tensor(np.asarray(env_fixed, dtype=np.float64), device=dev)
    unknown = torch.isnan(fixed)
    words = torch.as_tensor(np.asarray(theta_words, dtype=np.float64), device=dev)
    x = phmm.thmm.transform(sequence)

    def f(e):
        env = torch.tensor(np.asarray(e, dtype=np.float64), dtype=torch.float64, device=dev,
                           requires_grad=True)
        theta = torch.cat([words, fixed.masked_scatter(unknown, env)])[None]
        ll = phmm.distribution(theta, duration=x.shape[0]).log_prob(x)[0]
        (grad,) = torch.autograd.grad(ll, env)
        return float(ll.detach()), grad.detach().cpu().numpy()

    return f


def score_env(phmm, sequence, theta_words, env_fixed, points) -> np.ndarray:
    """``log p(sequence | [theta_words, env])`` (Q,) with the unknown features (the NaN
    entries of ``env_fixed``) at each row of ``points`` (Q, U): one batched pass of the
    tHMM's fast scoring (no gradients)."""
    fixed = np.asarray(env_fixed, dtype=np.float64)
    unknown = np.isnan(fixed)
    pts = np.asarray(points, dtype=np.float64).reshape(-1, int(unknown.sum()))
    env = np.broadcast_to(fixed, (len(pts), len(fixed))).copy()
    env[:, unknown] = pts
    words = np.broadcast_to(np.asarray(theta_words, dtype=np.float64),
                            (len(pts), len(theta_words)))
    return phmm.thmm.score_under(sequence, phmm.parameters(np.concatenate([words, env], 1)
                                                         ).params)


def grid_points(low, high, n) -> np.ndarray:
    """The points (n^U, U) of an n-per-feature grid over the box [low, high]."""
    axes = [np.linspace(lo, hi, n) for lo, hi in zip(np.ravel(low), np.ravel(high),
                                                     strict=True)]
    return np.array(list(itertools.product(*axes)), dtype=np.float64).reshape(-1, len(axes))


def _grid_start(phmm, sequence, theta_words, env_fixed, low, high, n_grid):
    """The best point (U,) of an ``n_grid``-per-feature grid over the box and its
    log-likelihood; at most 4096 points in all."""
    U = len(np.ravel(low))
    n = max(2, min(int(n_grid), int(4096 ** (1.0 / max(U, 1)))))
    pts = grid_points(low, high, n)
    ll = score_env(phmm, sequence, theta_words, env_fixed, pts)
    k = int(np.argmax(ll))
    return pts[k], float(ll[k])


# What L-BFGS-B sees where the log-likelihood or its slope is not finite: a huge value
# before any good point, else a wall of this curvature around the last good point.
_REJECT = 1e300
_WALL = 1e8


def env_map(phmm, sequence, theta_words, env_fixed, low, high, init,
            max_iter: int = 100, n_grid: int = 9) -> tuple[np.ndarray, float]:
    """The env values (U,) in the box [low, high] that maximise
    ``log p(sequence | lambda([theta_words, env]))``.

    ``env_fixed`` (n_env,): known values, NaN where unknown (U of them). L-BFGS-B (autograd
    gradients, :func:`env_log_likelihood_and_grad`) starts from the better of ``init`` and
    the best point of an ``n_grid``-per-feature grid over the box (``n_grid=0``: from
    ``init`` alone): any start inside the box reaches the same maximum. Returns
    ``(env, log-likelihood)``; never worse than the start.
    """
    low = np.ravel(np.asarray(low, dtype=np.float64))
    high = np.ravel(np.asarray(high, dtype=np.float64))
    if not (np.isfinite(low).all() and np.isfinite(high).all() and (high > low).all()):
        raise ValueError(f"env_map needs a finite box with high > low, got [{low}, {high}]")
    f = env_log_likelihood_and_grad(phmm, sequence, theta_words, env_fixed)

    last = []  # the last point with a finite value and slope, and its negative value

    def negative(e):
        # Where the motion has zero likelihood (ll = -inf, its gradient NaN), or the slope is
        # not finite, a steep quadratic wall around the last good point sends L-BFGS-B's
        # line search back towards it instead of on to NaN.
        ll, g = f(e) if np.isfinite(e).all() else (np.nan, None)
        if np.isfinite(ll) and np.isfinite(g).all():
            last[:] = [np.array(e, dtype=np.float64), -float(ll)]
            return -ll, -g
        if not last or not np.isfinite(e).all():
            return _REJECT, np.zeros_like(e)
        d = e - last[0]
        return last[1] + _WALL * float(d @ d), 2.0 * _WALL * d

    start = np.clip(np.ravel(np.asarray(init, dtype=np.float64)), low, high)
    f0 = negative(start)[0]
    if n_grid:
        g_start, g_ll = _grid_start(phmm, sequence, theta_words, env_fixed, low, high, n_grid)
        if np.isfinite(g_ll) and -g_ll < f0:
            start, f0 = g_start, negative(g_start)[0]
    if f0 >= _REJECT:  # zero likelihood at the start and on the whole grid: nothing to climb
        ll0, _ = f(start)
        return start, float(ll0)
    res = minimize(negative, start, jac=True, method="L-BFGS-B",
                   bounds=list(zip(low, high, strict=True)),
                   options={"maxiter": int(max_iter), "ftol": 1e-12, "gtol": 1e-8})
    if not np.isfinite(res.fun) or res.fun > f0:
        return start, -f0
    return np.asarray(res.x, dtype=np.float64), -float(res.fun)
