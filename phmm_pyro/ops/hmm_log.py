"""Exact log-space HMM recursions: the reference the scaled recursion of :mod:`.hmm` falls
back on, and a differentiable log-partition for higher-order derivatives.

Same conventions and shapes as :mod:`phmm_pyro.ops.hmm` (textbook model, B sequences, T
steps, N states, ``lengths`` real steps per sequence). Slower than the scaled recursion (a
log-sum-exp over N x N terms per step instead of a few products), exact whatever the range
of the factors: the forward variable of each state keeps its own log scale, so a path whose
weight falls below ~1e-308 of the others' (lost to underflow in any linear-space recursion
with one scale per step) is kept and may become the dominant one later.
"""

from __future__ import annotations

import math

import torch

__all__ = ["NEG", "log_space_log_partition", "log_space_posteriors"]

#: A finite stand-in for ``-inf`` in :func:`log_space_log_partition`: log-sum-exp of
#: ``-inf`` terms only has a NaN gradient, of these a finite one (and exp(NEG - m) is 0).
NEG = -1e300


def log_space_posteriors(log_init, log_trans, L, lens, posteriors=True):
    """Textbook log-space forward-backward (slower, exact): the fallback for the sequences
    the scaled recursion cannot certify. ``log_init`` (B, N), ``log_trans`` (B, N, N), ``L``
    (B, T, N), ``lens`` (B,). Returns log Z (B,), gamma (B, T, N) and summed xi (B, N, N)
    (both ``None`` without ``posteriors``); a sequence impossible under its model gets
    ``-inf`` and zero posteriors."""
    B, T, N = L.shape
    la, active = _log_forward(log_init, log_trans, L, lens)
    logz = _finite_or_minus_inf(torch.logsumexp(la[torch.arange(B), lens - 1], -1))
    if not posteriors:
        return logz, None, None
    lb = torch.zeros_like(L)
    for t in range(T - 2, -1, -1):
        prev = torch.logsumexp(log_trans + (L[:, t + 1] + lb[:, t + 1])[:, None, :], -1)
        lb[:, t] = torch.where(active[:, t + 1, None], prev, lb[:, t + 1])
    possible = torch.isfinite(logz)
    logz_safe = torch.where(possible, logz, torch.zeros_like(logz))
    gamma = torch.exp(la + lb - logz_safe[:, None, None]) * (active & possible[:, None])[..., None]
    lxi = (la[:, :-1, :, None] + log_trans[:, None] + (L[:, 1:] + lb[:, 1:])[:, :, None, :]
           - logz_safe[:, None, None, None])
    xi = (torch.exp(lxi) * (active[:, 1:] & possible[:, None])[..., None, None]).sum(1)
    return logz, gamma, xi


def log_space_log_partition(log_init, log_trans, L, lens):
    """``log Z`` (B,) by the log-space forward recursion in torch, differentiable to any
    order (the second derivatives of :func:`~phmm_pyro.ops.partition.log_partition`).

    ``-inf`` entries are clamped to :data:`NEG` on the way, so no gradient is NaN (a state
    unreachable at a step has a zero gradient); a sequence impossible under its model gives
    ``-inf``. Shapes as :func:`log_space_posteriors`.
    """
    la, _ = _log_forward(log_init, log_trans, L, lens)
    return _finite_or_minus_inf(torch.logsumexp(la[torch.arange(L.shape[0]), lens - 1], -1))


def _log_forward(log_init, log_trans, L, lens):
    """The log-space forward table ``log alpha`` (B, T, N) (past a sequence's length its
    last value) and the (B, T) mask of real steps. ``-inf`` entries are held at :data:`NEG`,
    so that no gradient is NaN (a state unreachable at a step has a zero gradient)."""
    T = L.shape[1]
    active = torch.arange(T, device=L.device)[None, :] < lens[:, None]
    trans = log_trans.clamp_min(NEG)
    rows = [(log_init + L[:, 0]).clamp_min(NEG)]
    for t in range(1, T):
        nxt = (torch.logsumexp(rows[-1][:, :, None] + trans, 1) + L[:, t]).clamp_min(NEG)
        rows.append(torch.where(active[:, t, None], nxt, rows[-1]))
    return torch.stack(rows, 1), active


def _finite_or_minus_inf(logz):
    """``-inf`` for the sequences whose log Z is the :data:`NEG` stand-in (impossible)."""
    return torch.where(logz > 0.5 * NEG, logz, torch.full_like(logz, -math.inf))
