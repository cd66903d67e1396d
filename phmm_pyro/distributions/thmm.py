"""The tHMM as a ``pyro.distributions`` distribution over whole observation sequences."""

from __future__ import annotations

import torch
from pyro.distributions import TorchDistribution, constraints

from ..ops.thmm import THMMParams, hmm_factors

__all__ = ["TimeBasedHMMDistribution"]


class TimeBasedHMMDistribution(TorchDistribution):
    """A tHMM as a Pyro distribution over whole observation sequences.

    ``value`` has shape ``batch_shape + (T, D)`` with ``D = 1 + F`` (time or phase first).
    The likelihood is computed by ``pyro.distributions.DiscreteHMM`` in the textbook
    convention (time-0 transition rows = the initial distribution) with the state emissions
    and the end factors as per-state log-factors, so ``pyro.sample("obs", d, obs=x)`` scores
    exactly the tHMM of :class:`TimeBasedHMM`.

    Parameters
    ----------
    params : THMMParams without batch dimensions (one model)
    end_state : bool
    """

    arg_constraints = {}
    support = constraints.real_vector

    def __init__(self, params: THMMParams, end_state: bool = True, validate_args=None):
        if params.trans.dim() != 2:
            raise ValueError("TimeBasedHMMDistribution takes the parameters of one model "
                             f"(trans of shape (N, N)), got {tuple(params.trans.shape)}")
        self.params = params
        self.end_state = end_state
        D = params.means.shape[-1]
        super().__init__(torch.Size(), torch.Size((0, D)), validate_args=validate_args)

    def log_prob(self, value):
        import pyro.distributions as dist

        if value.dim() < 2 or value.shape[-1] != self.params.means.shape[-1]:
            raise ValueError(f"expected value of shape (..., T, {self.params.means.shape[-1]}), "
                             f"got {tuple(value.shape)}")
        batch = value.shape[:-2]
        x = value.reshape(-1, *value.shape[-2:]).to(self.params.means.dtype)
        B, T, _ = x.shape
        p = THMMParams(*(q.expand(B, *q.shape) for q in self.params))
        lengths = torch.full((B,), T, dtype=torch.long, device=x.device)
        log_init, log_trans, log_factors, offset, _ = hmm_factors(p, x, lengths, self.end_state)
        N = log_init.shape[-1]
        trans = log_trans[:, None].expand(B, T, N, N).clone()
        trans[:, 0] = log_init[:, None, :].expand(B, N, N)
        hmm = dist.DiscreteHMM(torch.zeros(B, N, dtype=x.dtype, device=x.device), trans,
                               dist.Unit(log_factor=log_factors))
        lp = hmm.log_prob(torch.empty(B, T, 0, dtype=x.dtype, device=x.device)) + offset
        return lp.reshape(batch)

    def sample(self, sample_shape=()):
        raise NotImplementedError("use TimeBasedHMM.generate for motion generation")

