"""Generation from a tHMM's parameters: the features' mean and covariance over time by
Gaussian mixture regression on the time input (docs/design.md section 5; Lee & Ott 2011).
The estimator's :meth:`~phmm_pyro.models.thmm.TimeBasedHMM.generate` and the PHMM call it."""

from __future__ import annotations

import math

import numpy as np
import torch

from ..ops import forward_backward, gaussian_condition, gmr
from ..ops.chain import expected_state_durations, stay_of, stay_to_transition
from ..ops.thmm import DTYPE, THMMParams

__all__ = ["features_over_time"]


def features_over_time(p: THMMParams, duration: float, dt: float, time_axis: str,
                       end_state: bool, weighting: str = "gmr"):
    """Mean and covariance of the features over ``duration`` seconds sampled every ``dt``.

    Parameters
    ----------
    p : THMMParams
        One tHMM's parameters (no batch dimension): tensors, or NumPy arrays (``gmr``
        weighting only).
    time_axis : {"absolute", "phase"}
    end_state : bool
        Whether the last state's exit is part of the chain (the ``forward`` weighting).
    weighting : {"gmr", "forward"}
        ``gmr``: h_i(t) ~ w_i N(t | mu_i^t, S_i^tt) with w_i the state's expected share
        of the motion; ``forward``: h from the forward variable of the chain driven by
        the time emissions only.

    Returns
    -------
    t : ndarray (M,)  seconds, at the sample period ``dt``
    mean : ndarray (M, F)
    cov : ndarray (M, F, F)
    """
    duration = float(duration)
    if not np.isfinite(duration) or duration <= 0:
        raise ValueError(f"duration must be a positive finite number, got {duration!r}")
    M = max(int(round(duration / dt)) + 1, 2)
    t = np.linspace(0.0, duration, M)
    tau = t / duration if time_axis == "phase" else t
    N, K, D = p.means.shape
    out = list(range(1, D))
    numpy = isinstance(p.means, np.ndarray)
    if weighting == "gmr" and (numpy or p.means.device.type == "cpu"):
        # NumPy: a few small arrays, where torch's per-op cost would dominate.
        q = p if numpy else [a.detach().numpy() for a in p]
        share = expected_state_durations(stay_of(q[0]))
        w = ((share / share.sum())[:, None] * q[1]).reshape(-1)
        res = gmr(w, q[2].reshape(N * K, D), q[3].reshape(N * K, D, D), [0], out,
                  tau[:, None])
        return t, res.mean, res.cov
    share = expected_state_durations(stay_of(p.trans))
    share = share / share.sum()
    w = (share[:, None] * p.weights).reshape(-1)
    means = p.means.reshape(N * K, D)
    covs = p.covs.reshape(N * K, D, D)
    x_in = torch.as_tensor(tau, dtype=DTYPE, device=means.device)[:, None]
    if weighting == "gmr":
        res = gmr(w, means, covs, [0], out, x_in)
        return t, res.mean.cpu().numpy(), res.cov.cpu().numpy()
    if weighting != "forward":
        raise ValueError(f"weighting must be 'gmr' or 'forward', got {weighting!r}")
    _, _, logm = gaussian_condition(means, covs, [0], out, x_in, with_cov=False)
    # Forward variable of the chain over states with time-only emissions.
    comp = (torch.log(p.weights.reshape(N * K)) + logm).reshape(M, N, K)
    log_state = torch.logsumexp(comp, -1)  # (M, N)
    log_init = torch.full((N,), -math.inf, dtype=DTYPE, device=means.device)
    log_init[0] = 0.0
    A = stay_to_transition(stay_of(p.trans), end_state=False) if end_state else p.trans
    post = forward_backward(log_init, torch.log(A), log_state[None])
    # h_ik(t) = P(state i at t) w_ik N_ik(t) / sum_k' w_ik' N_ik'(t): GMR with the
    # component prior weights P(state i at t) w_ik / p_i(t).
    with torch.no_grad():
        log_h_state = torch.log(post.gamma[0])
    log_w = (log_h_state - log_state)[:, :, None] + torch.log(p.weights)[None]
    res = gmr(log_w.reshape(M, N * K), means, covs, [0], out, x_in, log_weights=True)
    mean, cov = res.mean, res.cov
    return t, mean.cpu().numpy(), cov.cpu().numpy()
