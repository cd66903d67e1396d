"""The state paths :meth:`TimeBasedHMMDistribution.sample
<phmm_pyro.distributions.TimeBasedHMMDistribution.sample>` draws, and their moments.

A path of T samples starts in state 1, moves left to right with the chain's own matrix
``a`` and, with an end state, leaves the last state right after sample T (factor
``1 - a_NN``); without, the last state is absorbing. Everything here is batched over leading
dimensions ``...`` of the parameters.
"""

from __future__ import annotations

import math

import torch
from pyro.distributions import Categorical

from ..ops.gaussian import gmr
from ..ops.thmm import THMMParams

__all__ = ["backward_messages", "emissions_for_paths", "path_moments", "state_marginals"]


def backward_messages(trans, end_state: bool, T: int):
    """``(log_a, betas)``: ``log_a = log(trans)`` (..., N, N), the chain's own
    (sub-stochastic with an end state) matrix, and the backward messages ``log beta_t(i) =
    log P(the path ends as required at T | s_t = i)``, a list of T tensors (..., N),
    t = 1..T. Raises ``ValueError`` when no path of T samples can end in the last state."""
    N = trans.shape[-1]
    batch = trans.shape[:-2]
    dev, dt = trans.device, trans.dtype
    log_a = torch.log(trans)
    if end_state:
        log_end = torch.full((*batch, N), -math.inf, dtype=dt, device=dev)
        log_end[..., N - 1] = torch.log1p(-trans[..., N - 1, N - 1])
    else:
        log_end = torch.zeros(*batch, N, dtype=dt, device=dev)
    betas = [log_end]
    for _ in range(T - 1):
        betas.append(torch.logsumexp(log_a + betas[-1][..., None, :], -1))
    betas.reverse()
    if not torch.isfinite(betas[0][..., 0]).all():
        raise ValueError(f"no left-to-right path of {T} samples ends in the last state")
    return log_a, betas


def state_marginals(trans, end_state: bool, T: int) -> torch.Tensor:
    """``P(s_t = i)`` over the paths, (..., T, N): forward messages from state 1 times the
    backward messages of :func:`backward_messages`, normalised per step."""
    log_a, betas = backward_messages(trans, end_state, T)
    la = torch.full_like(betas[0], -math.inf)
    la[..., 0] = 0.0
    alphas = [la]
    for _ in range(T - 1):
        alphas.append(torch.logsumexp(alphas[-1][..., :, None] + log_a, -2))
    return torch.softmax(torch.stack(alphas, -2) + torch.stack(betas, -2), -1)


def path_moments(params: THMMParams, marginals):
    """Mean (..., T, D) and covariance (..., T, D, D) of ``o_t`` given the state marginals
    ``marginals`` (..., T, N).

    ``o_t`` is a mixture over the N * K components with weight ``P(s_t = i) w_ik``: its
    moments are the GMR of :func:`~phmm_pyro.ops.gaussian.gmr` with no input dimension
    (the responsibilities are then the prior weights), one call per model of the batch.
    """
    N, K, D = params.means.shape[-3:]
    batch = params.means.shape[:-3]
    T = marginals.shape[-2]
    w = (marginals[..., :, :, None] * params.weights[..., None, :, :]).reshape(-1, T, N * K)
    means = params.means.reshape(-1, N * K, D)
    covs = params.covs.reshape(-1, N * K, D, D)
    no_input = means.new_zeros(T, 0)
    res = [gmr(w[b], means[b], covs[b], [], list(range(D)), no_input)
           for b in range(w.shape[0])]
    mean = torch.stack([r.mean for r in res]).reshape(*batch, T, D)
    cov = torch.stack([r.cov for r in res]).reshape(*batch, T, D, D)
    return mean, cov


def emissions_for_paths(params: THMMParams, chol, batch_ndim: int, states):
    """Observations (S + batch + (T, D)) drawn for state paths ``states`` (S + batch + (T,)):
    at each step a component of the state's mixture, then its Gaussian (``chol`` the
    Cholesky factors of ``params.covs``; ``batch_ndim`` the parameters' batch dimensions)."""
    p = params
    shape = states.shape  # S + batch + (T,)
    lead = shape[:-1]
    N, K, D = p.means.shape[-3:]

    def gather(q, tail):
        q = q.expand(*lead, *q.shape[batch_ndim:])
        idx = states.reshape(*states.shape, *([1] * len(tail))).expand(*states.shape, *tail)
        return torch.gather(q, len(lead), idx)

    if K == 1:
        k = torch.zeros_like(states)
    else:
        k = Categorical(probs=gather(p.weights, (K,))).sample()  # S + batch + (T,)
    mu = gather(p.means, (K, D))
    chol = gather(chol, (K, D, D))
    mu = torch.gather(mu, -2, k[..., None, None].expand(*k.shape, 1, D))[..., 0, :]
    chol = torch.gather(chol, -3, k[..., None, None, None].expand(*k.shape, 1, D, D))[
        ..., 0, :, :]
    z = torch.randn(*k.shape, D, dtype=mu.dtype, device=mu.device)
    return mu + (chol @ z[..., None])[..., 0]
