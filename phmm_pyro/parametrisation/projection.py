"""Raw decoded parameters -> valid, bounded tHMM parameters (one place for validity).

Stay probabilities in ``(eps, 1 - eps)`` with each state's expected duration within a factor
``duration_bound`` of the range seen over the primitive's demo models; covariances
symmetrised with eigenvalues floored at ``eig_floor`` times the trained covariance's
smallest. Torch end to end (autograd flows through the bounds where they are not active),
every tensor created on the device of its inputs; or NumPy, for queries that need no
gradient (:mod:`phmm_pyro.parametrisation.arrays`).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch

from ..ops.chain import stay_from_durations, stay_to_transition
from ..ops.thmm import THMMParams
from .arrays import clamp_min, expand, namespace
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
    themselves as an (N, K, 1) array (precomputed: they depend on the fit only). Torch or
    NumPy (every argument in the namespace of ``log_dur``; :mod:`.arrays`)."""
    xp = namespace(log_dur)
    lo, hi = duration_range
    dur = xp.exp(log_dur)
    bounded = clamp_min(xp.minimum(xp.maximum(dur, lo / duration_bound), hi * duration_bound),
                        1.0 + EPS)
    clipped = (bounded != dur).any(-1)
    stay = stay_from_durations(bounded)  # (Q, N)
    Q = stay.shape[0]
    trans = stay_to_transition(stay, end_state)  # absorbing last state without end_state
    covs = 0.5 * (covs + covs.swapaxes(-1, -2))
    floor = eig_floor if not isinstance(eig_floor, float | int) else \
        eig_floor * xp.linalg.eigvalsh(bar.covs)[..., :1]  # (N, K, 1)
    if xp is torch:
        with torch.no_grad():
            low = torch.linalg.eigvalsh(covs)[..., 0] < floor[..., 0]  # (Q, N, K)
    else:  # no gradient: one decomposition for the test and the fix
        evals, evecs = np.linalg.eigh(covs)
        low = evals[..., 0] < floor[..., 0]
    floored = low.reshape(Q, -1).any(-1)
    if bool(low.any()):
        # Only the matrices below the floor are rebuilt: eigh's gradient is ill-conditioned
        # for near-equal eigenvalues, and the others are already valid.
        if xp is torch:
            evals, evecs = torch.linalg.eigh(covs)
        evals = xp.maximum(evals, expand(floor, *evals.shape))
        fixed = (evecs * evals[..., None, :]) @ evecs.swapaxes(-1, -2)
        fixed = 0.5 * (fixed + fixed.swapaxes(-1, -2))
        covs = xp.where(low[..., None, None], fixed, covs)
    weights = expand(bar.weights, Q, *bar.weights.shape[-2:])
    return Projected(THMMParams(trans, weights, means, covs), clipped, floored)
