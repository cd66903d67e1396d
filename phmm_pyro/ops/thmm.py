"""Pure tensor maths of the time-based HMM: parameters, Gaussian-mixture emissions, factors.

Nothing here knows about estimators or configs. The tHMM (docs/design.md section 5) has N
left-to-right states, each a mixture of K Gaussians over ``o_t = [tau_t, features_t]``; the
chain starts in state 1 and must end in state N, whose duration is modelled by an exit
probability ``1 - a_NN`` taken after the final sample. Pyro's ``DiscreteHMM`` renormalises
every transition row, so the exit is never written into the matrix: the matrix handed to the
inference has an absorbing last row, and the stay/exit factors of state N enter as per-state
log-factors instead (exactly: every valid path enters state N once, so a factor ``a_NN`` on
each of its steps, divided once by ``a_NN``, gives ``a_NN^(d-1)``; the exit ``1 - a_NN`` is a
factor on the final step, which also masks the other states there).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch

from .backend import scratch
from .gaussian import gaussian_weights, quadratic_features

__all__ = ["DTYPE", "THMMParams", "component_log_prob", "emission_weights", "hmm_factors",
           "left_to_right_mask", "quadratic_features"]

DTYPE = torch.float64

class THMMParams(NamedTuple):
    """Parameters of one or many tHMMs (leading batch dimensions ``...``).

    Attributes
    ----------
    trans : (..., N, N)
        Transition probabilities. For a model with an end state, ``trans[..., N-1, N-1]`` is
        the last state's stay probability and its exit is ``1 - trans[..., N-1, N-1]``.
    weights : (..., N, K)
        Mixture weights within each state.
    means : (..., N, K, D)
    covs : (..., N, K, D, D)
    """

    trans: torch.Tensor
    weights: torch.Tensor
    means: torch.Tensor
    covs: torch.Tensor

    @property
    def n_states(self) -> int:
        return self.trans.shape[-1]

    def index(self, idx) -> THMMParams:
        """Select along the leading batch dimension."""
        return THMMParams(*(p[idx] for p in self))

    def to(self, *args, **kwargs) -> THMMParams:
        return THMMParams(*(p.to(*args, **kwargs) for p in self))

    def numpy(self) -> dict:
        return {k: v.detach().cpu().numpy() for k, v in self._asdict().items()}


def left_to_right_mask(n_states: int, device=None) -> torch.Tensor:
    """Boolean (N, N) mask of the allowed transitions: stay, or advance by one."""
    i = torch.arange(n_states, device=device)
    return (i[None, :] == i[:, None]) | (i[None, :] == i[:, None] + 1)


# Emissions and factors -----------------------------------------------------------------------


def emission_weights(params: THMMParams, shift: torch.Tensor) -> torch.Tensor:
    """Weights W with ``log w_ik + log N(x | mu_ik, S_ik) = quadratic_features(x - shift) . W``.

    ``params`` has leading dimension G, ``shift`` (G, D); returns (G, N*K, 1 + D + D^2)
    (:func:`~phmm_pyro.ops.gaussian.gaussian_weights` plus the log mixture weight).
    """
    G, N, K, D = params.means.shape
    W = gaussian_weights(params.means, params.covs, shift[:, None, None, :],
                         "tHMM state covariance")
    W = torch.cat([W[..., :1] + torch.log(params.weights)[..., None], W[..., 1:]], -1)
    return W.reshape(G, N * K, -1)


def component_log_prob(params: THMMParams, x: torch.Tensor, shift=None) -> torch.Tensor:
    """``log w_ik + log N(x_t | mu_ik, S_ik)`` for each sequence, step, state, component.

    ``params`` has a leading batch dimension B matching ``x`` of shape (B, T, D); returns
    (B, T, N, K). ``shift`` (B, D) defaults to the mean of each model's state means.
    """
    B, N, K, D = params.means.shape
    if shift is None:
        shift = params.means.mean((1, 2))
    W = emission_weights(params, shift)  # (B, NK, Q)
    phi = quadratic_features(x - shift[:, None, :])  # (B, T, Q)
    return torch.bmm(phi, W.transpose(1, 2)).reshape(*x.shape[:2], N, K)


def hmm_factors(params: THMMParams, x, lengths, end_state: bool = True, comp_lp=None,
                terminal: bool = True, work=None):
    """Inputs of the textbook HMM recursion for a batch of tHMMs and sequences.

    Parameters
    ----------
    params : THMMParams with leading dimension B (one model per sequence)
    x : (B, T, D) padded observations
    lengths : (B,) real lengths
    end_state : bool
        Model the last state's exit and require ending in it (see module docstring).
    terminal : bool
        ``False`` leaves out the exit factor of the final step (the sequence is a prefix
        that may go on): used for filtering.
    work : dict, optional
        ``log_factors`` goes into a reused buffer (see :func:`~phmm_pyro.ops.backend.scratch`).

    Returns
    -------
    log_init (B, N), log_trans (B, N, N) (stochastic), log_factors (B, T, N), offset (B,)
        ``log p(x) = logZ(log_init, log_trans, log_factors) + offset``.
    comp_lp : (B, T, N, K) component log-probabilities (for the M-step).
    """
    B, T, _ = x.shape
    N = params.n_states
    if comp_lp is None:
        comp_lp = component_log_prob(params, x)
    log_factors = comp_lp[..., 0] if comp_lp.shape[-1] == 1 else torch.logsumexp(comp_lp, -1)
    steps = torch.arange(T, device=x.device)
    active = steps[None, :] < lengths[:, None]
    # A fresh tensor (zero past each end): the end-state factors are added in place.
    out = None if work is None else scratch(work, "thmm.factors", log_factors.shape, x)
    log_factors = torch.where(active[..., None], log_factors, log_factors.new_zeros(()), out=out)
    trans = params.trans
    log_init = torch.full((B, N), -math.inf, dtype=x.dtype, device=x.device)
    log_init[:, 0] = 0.0
    offset = torch.zeros(B, dtype=x.dtype, device=x.device)
    if end_state:
        stay = trans[:, N - 1, N - 1]
        trans = trans.clone()
        trans[:, N - 1, :] = 0.0
        trans[:, N - 1, N - 1] = 1.0
        log_stay = torch.log(stay)
        log_factors[:, :, N - 1] += log_stay[:, None] * active
        if terminal:
            last = (lengths - 1).clamp_min(0)
            end = torch.full((B, N), -math.inf, dtype=x.dtype, device=x.device)
            end[:, N - 1] = torch.log1p(-stay)
            log_factors[torch.arange(B, device=x.device), last] += end
        offset = offset - log_stay
    log_trans = torch.log(trans)
    return log_init, log_trans, log_factors, offset, comp_lp


