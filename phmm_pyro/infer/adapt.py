"""One-step adaptation: ``lambda_d`` for every demo from the trained model (Herzog & Krueger).

For each demo d, ``n_iter`` EM iterations on demo d alone starting from ``lambda_bar`` (the
state alignment stays that of the trained model), all demos in one batched E-step. The
M-step is the MLE (``relevance=0``) or a MAP estimate centred on ``lambda_bar`` with a
relevance weight r (GMM-UBM style), never the training prior, whose pseudo-counts would
shorten the adapted durations.
"""

from __future__ import annotations

import numpy as np
import torch

from ..ops.packing import pack
from ..ops.thmm import THMMParams, left_to_right_mask
from .em import Prior, e_step, m_step

__all__ = ["adapt_to_demos"]


def adapt_to_demos(thmm, sequences, n_iter: int = 1, relevance: float = 0.0) -> THMMParams:
    """``lambda_d`` for every demo of a fitted tHMM estimator; parameters with a leading
    dimension D (one model per demo, in input order), on the tHMM's device."""
    thmm.check_fitted()
    arrays, _ = thmm.prepare(sequences)
    D = len(arrays)
    dev = thmm.params_.means.device
    packed = pack(arrays, np.arange(D), dev)
    bar = thmm.params_
    params = THMMParams(*(p.expand(D, *p.shape).clone() for p in bar))
    Dm = bar.means.shape[-1]
    shift = bar.means.mean((0, 1)).expand(D, Dm)
    # MLE (no pseudo-counts): concentrations 1, a negligible covariance floor to stay PD.
    var = torch.diagonal(bar.covs, dim1=-2, dim2=-1).mean((0, 1))
    prior = Prior(1.0, 1.0, torch.diag_embed(1e-9 * var).expand(D, Dm, Dm), 0.0, shift)
    mask = left_to_right_mask(bar.n_states, dev)
    for _ in range(n_iter):
        stats = e_step(params, packed, D, thmm.end_state, thmm.max_elements, shift=shift)
        new = m_step(params, stats, prior, mask, thmm.end_state)
        if relevance > 0:
            # MAP centred on lambda_bar for the output densities: weight n / (n + r) per state
            # (a state that got a sample or two keeps ~lambda_bar instead of a degenerate
            # covariance). Transitions stay MLE, which reproduces each demo's duration.
            a = stats.n.sum(-1) / (stats.n.sum(-1) + relevance)  # (D, N)
            new = THMMParams(
                new.trans, new.weights,
                a[..., None, None] * new.means + (1 - a[..., None, None]) * bar.means,
                a[..., None, None, None] * new.covs + (1 - a[..., None, None, None]) * bar.covs)
        params = new
    # Statistics were accumulated by group = demo index: already in input order.
    return THMMParams(*(p.clone() for p in params))
