"""Raw decoded parameters -> valid, bounded tHMM parameters (one place for validity).

Stay probabilities in ``(eps, 1 - eps)`` with each state's expected duration within a factor
``duration_bound`` of the range seen over the primitive's demo models; covariances
symmetrised with eigenvalues floored at ``eig_floor`` times the trained covariance's
smallest. Torch end to end (autograd flows through the bounds where they are not active),
every tensor created on the device of its inputs.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from ..ops.chain import stay_from_durations, stay_to_transition
from ..ops.thmm import THMMParams
from .layouts import EPS

__all__ = ["Projected", "project"]


class Projected(NamedTuple):
    """:func:`project`'s output: ``params`` (leading dimension Q) and two (Q,) bool tensors,
    ``duration_clipped`` (a state's duration hit the bound) and ``covariance_floored``."""

    params: THMMParams
    duration_clipped: torch.Tensor
    covariance_floored: torch.Tensor


def project(log_dur, means, covs, bar: THMMParams, duration_range, duration_bound: float,
            eig_floor, end_state: bool = True) -> Projected:
    """Valid parameters from raw ``log_dur`` (Q, N), ``means`` (Q, N, K, D) and ``covs``
    (Q, N, K, D, D); ``duration_range`` = (lo (N,), hi (N,)) in samples, ``bar`` the trained
    model (its weights are kept). ``eig_floor``: a float, the fraction of each trained
    covariance's smallest eigenvalue below which eigenvalues are raised, or the floors
    themselves as an (N, K, 1) tensor (precomputed: they depend on the fit only)."""
    lo, hi = duration_range
    dur = torch.exp(log_dur)
    bounded = torch.minimum(torch.maximum(dur, lo / duration_bound),
                            hi * duration_bound).clamp_min(1.0 + EPS)
    clipped = (bounded != dur).any(-1)
    stay = stay_from_durations(bounded)  # (Q, N)
    Q = stay.shape[0]
    trans = stay_to_transition(stay, end_state)  # absorbing last state without end_state
    covs = 0.5 * (covs + covs.transpose(-1, -2))
    floor = eig_floor if isinstance(eig_floor, torch.Tensor) else \
        eig_floor * torch.linalg.eigvalsh(bar.covs)[..., :1]  # (N, K, 1)
    with torch.no_grad():
        low = torch.linalg.eigvalsh(covs)[..., 0] < floor[..., 0]  # (Q, N, K)
    floored = low.flatten(1).any(-1)
    if bool(low.any()):
        # Only the matrices below the floor are rebuilt: eigh's gradient is ill-conditioned
        # for near-equal eigenvalues, and the others are already valid.
        evals, evecs = torch.linalg.eigh(covs)
        evals = torch.maximum(evals, floor.expand_as(evals))
        fixed = evecs @ torch.diag_embed(evals) @ evecs.transpose(-1, -2)
        fixed = 0.5 * (fixed + fixed.transpose(-1, -2))
        covs = torch.where(low[..., None, None], fixed, covs)
    weights = bar.weights.expand(Q, *bar.weights.shape[-2:])
    return Projected(THMMParams(trans, weights, means, covs), clipped, floored)
