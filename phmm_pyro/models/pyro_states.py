"""The tHMM's latent states as enumerated Pyro sites, for ``pyro.infer.infer_discrete``.

:func:`thmm_states_model` unrolls one sequence's chain as the sites ``state_0 ..
state_{T-1}`` (``infer={"enumerate": "parallel"}``, in ``pyro.markov``), each with its
emission factor from :func:`~phmm_pyro.ops.thmm.hmm_factors` (the chain, its start in
state 1 and, with an end state, the last state's exit after the final sample).
``infer_discrete(model, first_available_dim=-1, temperature=0)`` gives the Viterbi path,
``temperature=1`` a draw from the posterior over paths (forward filtering, backward
sampling): :func:`infer_states`.
"""

from __future__ import annotations

import pyro
import pyro.distributions as dist
import torch
from pyro.ops.indexing import Vindex

from ..ops.thmm import THMMParams, hmm_factors

__all__ = ["infer_states", "thmm_states_model"]


def thmm_states_model(params: THMMParams, x: torch.Tensor, end_state: bool = True):
    """One sequence ``x`` (T, D) (the model's time axis) under ``params`` (no batch), its
    states as the enumerated sites ``state_t``. Returns the list of state values."""
    lengths = torch.tensor([x.shape[0]], device=x.device)
    p1 = THMMParams(*(q[None] for q in params))
    log_init, log_trans, log_factors, offset = hmm_factors(p1, x[None], lengths,
                                                           end_state)[:4]
    log_init, log_trans, log_factors = log_init[0], log_trans[0], log_factors[0]
    pyro.factor("offset", offset[0])
    states = []
    z = None
    for t in pyro.markov(range(x.shape[0])):
        logits = log_init if z is None else Vindex(log_trans)[z]
        z = pyro.sample(f"state_{t}", dist.Categorical(logits=logits),
                        infer={"enumerate": "parallel"})
        pyro.factor(f"emission_{t}", Vindex(log_factors)[t, z])
        states.append(z)
    return states


def infer_states(params: THMMParams, x: torch.Tensor, end_state: bool = True,
                 temperature: int = 0) -> torch.Tensor:
    """The states of ``x`` (T,) by ``pyro.infer.infer_discrete`` on
    :func:`thmm_states_model`: the most likely path (``temperature=0``) or a posterior
    draw (``temperature=1``; seed with ``pyro.set_rng_seed``)."""
    from pyro.infer import infer_discrete

    if temperature not in (0, 1):
        raise ValueError(f"temperature must be 0 or 1, got {temperature!r}")
    model = infer_discrete(thmm_states_model, first_available_dim=-1,
                           temperature=temperature)
    with torch.no_grad():
        return torch.stack(model(params, x, end_state))
