"""The left-to-right chain: stay probabilities <-> transition matrix, and state durations.

A left-to-right tHMM (docs/design.md section 5) is fixed by its stay probabilities
``a_ii``: from state i the chain stays with ``a_ii`` or moves to i + 1 with ``1 - a_ii``;
the last state's ``1 - a_NN`` is its exit after the final sample (with an end state) or 0
(absorbing). A state's duration is geometric: ``1 / (1 - a_ii)`` samples on average.
Torch or NumPy in, the same out (:func:`~phmm_pyro.ops.backend.namespace`).
"""

from __future__ import annotations

import numpy as np
import torch

from .backend import namespace

__all__ = ["expected_state_durations", "expected_steps", "remaining_steps",
           "stay_from_durations", "stay_of", "stay_to_transition"]

#: Stay probabilities are clipped below ``1 - STAY_EPS`` where a duration is taken.
STAY_EPS = 1e-12


def stay_of(trans):
    """The stay probabilities ``a_ii``, (..., N), of transition matrices (..., N, N)."""
    if isinstance(trans, torch.Tensor):
        return torch.diagonal(trans, dim1=-2, dim2=-1)
    return np.diagonal(trans, axis1=-2, axis2=-1).copy()


def stay_to_transition(stay, end_state: bool = True):
    """Left-to-right transition matrices (..., N, N) from stay probabilities (..., N).

    ``A[i, i] = a_ii``, ``A[i, i+1] = 1 - a_ii``; the last row holds ``a_NN`` alone (its
    exit is not a transition), or 1 without ``end_state`` (absorbing).
    Differentiable (torch), with no gradient through the forbidden (zero) entries.
    """
    xp = namespace(stay)
    if not end_state:
        last = xp.zeros_like(stay)
        last[..., -1] = 1.0
        stay = xp.where(last > 0, last, stay)
    if xp is torch:
        # Placed on the two diagonals (no products with masks): the forbidden entries do not
        # depend on ``stay``, so the -inf of their logs sends no NaN back through autograd.
        return torch.diag_embed(stay) + torch.diag_embed(1.0 - stay[..., :-1], offset=1)
    N = stay.shape[-1]
    i = np.arange(N)
    out = np.zeros((*stay.shape, N), dtype=stay.dtype)
    out[..., i, i] = stay
    out[..., i[:-1], i[:-1] + 1] = 1.0 - stay[..., :-1]
    return out


def expected_state_durations(stay):
    """Expected samples spent in each state, ``1 / (1 - a_ii)``, (..., N)."""
    xp = namespace(stay)
    return 1.0 / (1.0 - xp.minimum(stay, xp.full_like(stay, 1.0 - STAY_EPS)))


def stay_from_durations(durations):
    """The stay probabilities ``a_ii = 1 - 1 / d_i`` whose expected state durations are
    ``durations`` (..., N) samples (each > 1): the inverse of :func:`expected_state_durations`."""
    return 1.0 - 1.0 / durations


def expected_steps(stay, end_state: bool = True):
    """Expected length (samples) of a left-to-right path: ``sum_i 1 / (1 - a_ii)``, the last
    state's exit included with ``end_state``; without it the absorbing last state counts one
    sample. Shape (...)."""
    if end_state:
        return expected_state_durations(stay).sum(-1)
    return expected_state_durations(stay[..., :-1]).sum(-1) + 1.0


def remaining_steps(stay):
    """Expected samples left after the current one, given the current state, (..., N):
    the rest of the current state's stay plus every later state's duration."""
    xp = namespace(stay)
    d = expected_state_durations(stay)
    if xp is torch:
        after = torch.flip(torch.cumsum(torch.flip(d, (-1,)), -1), (-1,)) - d
    else:
        after = np.cumsum(d[..., ::-1], -1)[..., ::-1] - d
    return (d - 1.0) + after
