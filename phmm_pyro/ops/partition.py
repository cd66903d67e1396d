"""``log Z`` of a batch of HMMs as a differentiable torch function, exact whatever the range
of the factors: the likelihood of :meth:`TimeBasedHMMDistribution.log_prob
<phmm_pyro.distributions.TimeBasedHMMDistribution.log_prob>`.

Pyro's ``DiscreteHMM`` multiplies the step matrices in pairs (a parallel scan) by a
log-matmul-exp that shifts rows and columns separately: a product whose maxima sit at
different inner states underflows, so on a curvature spike (emissions spread over thousands
of nats) it gave ``-inf`` or a likelihood hundreds of nats too low, and its ``safe_log``
clamps the backward at 1/eps (the gradient, the posteriors, lost mass). Here:

- small problems (``B T N^3`` up to :data:`EXACT_SCAN_BUDGET`, e.g. one sequence of a few
  hundred steps) take the same scan with each entry its own log-sum-exp over the inner
  state (the log-space recursion's per-entry scale: no path is lost), any order
  differentiable;
- larger ones take :func:`~phmm_pyro.ops.hmm.forward_backward`'s value (the scaled
  recursion, each sequence it cannot certify recomputed in log space: equal to
  :meth:`TimeBasedHMM.score <phmm_pyro.models.TimeBasedHMM.score>` bit for bit, and a
  loop over time costs less than the N^3 scan for a batch) and, when a gradient is wanted,
  a matmul scan with an exact log, each sequence's value checked against that one; where
  it departs, the differentiable log-space recursion
  (:func:`~phmm_pyro.ops.hmm_log.log_space_log_partition`). Where the value agrees to
  1e-10, the paths the scan lost weigh less than that, and so does their share of the
  gradient.
"""

from __future__ import annotations

import torch

from .hmm import forward_backward
from .hmm_log import NEG, log_space_log_partition

__all__ = ["EXACT_SCAN_BUDGET", "log_partition"]


def log_partition(log_init, log_trans, log_factors, lengths=None):
    """``log Z`` (B,) of the textbook HMMs ``(log_init, log_trans, log_factors)``, exact and
    differentiable (to any order) with respect to all three.

    Shapes as :func:`~phmm_pyro.ops.hmm.forward_backward`: ``log_init`` (N,) or (B, N),
    ``log_trans`` (N, N) or (B, N, N), ``log_factors`` (B, T, N), ``lengths`` (B,) real
    steps (default T; factors past them are ignored). ``-inf`` where a sequence is
    impossible (its gradient is then zero). Without a gradient to track (no input requires
    one, or grad mode is off) only the exact recursion runs.
    """
    if log_factors.dim() != 3:
        raise ValueError(f"expected log_factors of shape (B, T, N), got "
                         f"{tuple(log_factors.shape)}")
    B, T, N = log_factors.shape
    if lengths is None:
        lengths = torch.full((B,), T, dtype=torch.long, device=log_factors.device)
    lengths = torch.as_tensor(lengths, device=log_factors.device).long()
    if B * T * N ** 3 <= EXACT_SCAN_BUDGET:
        return _exact_scan(log_init.expand(B, N), log_trans.expand(B, N, N), log_factors,
                           lengths)
    exact = forward_backward(log_init.detach(), log_trans.detach(), log_factors.detach(),
                             lengths, posteriors=False).log_likelihood
    inputs = (log_init, log_trans, log_factors)
    if not (torch.is_grad_enabled() and any(x.requires_grad for x in inputs)):
        return exact
    log_init, log_trans = log_init.expand(B, N), log_trans.expand(B, N, N)
    scanned = _scan(log_init, log_trans, log_factors, lengths)
    bad = ~torch.isclose(scanned.detach(), exact, rtol=1e-10, atol=1e-8)
    if bool(bad.any()):
        rows = torch.nonzero(bad)[:, 0]
        scanned = scanned.index_put((rows,), log_space_log_partition(
            log_init[rows], log_trans[rows], log_factors[rows], lengths[rows]))
    return scanned + (exact - scanned).detach()


#: Up to this many terms (B T N^3), ``log_partition`` is the exact scan (one sequence of a
#: few hundred steps: a scan of log2 T levels beats a time loop of T steps).
EXACT_SCAN_BUDGET = 150_000


def _exact_scan(log_init, log_trans, L, lengths):
    """``log Z`` (B,) by the pairwise product of the step matrices in log space, each entry a
    log-sum-exp over the inner state with its own shift: no path is lost (the per-entry
    scale of the log-space recursion), differentiable to any order. ``-inf`` entries are
    held at :data:`~phmm_pyro.ops.hmm_log.NEG` so that no gradient is NaN."""
    def exact(x, y):
        return torch.logsumexp(x[..., :, :, None] + y[..., None, :, :], -2).clamp_min(NEG)

    logz = _pairwise_scan((log_init + L[:, 0]).clamp_min(NEG),
                          _steps(log_trans, L, lengths, NEG).clamp_min(NEG), exact)
    return torch.where(logz > 0.5 * NEG, logz, torch.full_like(logz, -torch.inf))


def _steps(log_trans, L, lengths, off):
    """The step matrices ``log_trans + L_t`` (B, T - 1, N, N), t >= 1; past ``lengths`` the
    identity (``off`` off the diagonal)."""
    B, T, N = L.shape
    eye = torch.eye(N, dtype=torch.bool, device=L.device)
    identity = torch.zeros(N, N, dtype=L.dtype, device=L.device).masked_fill(~eye, off)
    active = (torch.arange(1, T, device=L.device)[None, :] < lengths[:, None])[..., None, None]
    return torch.where(active, log_trans[:, None] + L[:, 1:, None, :], identity)


def _scan(log_init, log_trans, L, lengths):
    """``log Z`` (B,) by the pairwise product of the step matrices ``log_trans + L_t``
    (steps past ``lengths`` are the identity), each product a shifted matmul."""
    return _pairwise_scan(log_init + L[:, 0], _steps(log_trans, L, lengths, -torch.inf),
                          _log_matmul_exp)


def _pairwise_scan(first, M, combine):
    """``logsumexp(first @ M_1 @ ... @ M_{T-1})`` (B,) in the log semiring: ``first``
    (B, N), the step matrices ``M`` (B, T - 1, N, N) multiplied in pairs (log2 T levels) by
    ``combine(x, y)`` (log of the product of exp(x) and exp(y))."""
    B, N = first.shape
    if M.shape[1] == 0:
        return torch.logsumexp(first, -1)
    while M.shape[1] > 1:
        S = M.shape[1]
        even = S // 2 * 2
        xy = combine(M[:, 0:even:2], M[:, 1:even:2])
        M = torch.cat([xy, M[:, even:]], 1) if S > even else xy
    return torch.logsumexp((first[:, :, None] + M[:, 0]).reshape(B, N * N), -1)


def _log_matmul_exp(x, y):
    """``log(exp(x) @ exp(y))`` with rows of ``x`` and columns of ``y`` shifted by their
    maxima (a constant shift: the gradient is exact); an entry that is zero gives ``-inf``
    with a zero gradient, a positive one its exact log (no clamp)."""
    finfo = torch.finfo(x.dtype)
    xs = x.detach().amax(-1, keepdim=True).clamp_(min=finfo.min)
    ys = y.detach().amax(-2, keepdim=True).clamp_(min=finfo.min)
    v = torch.matmul((x - xs).exp(), (y - ys).exp())
    pos = v > 0
    lv = torch.where(pos, torch.log(torch.where(pos, v, torch.ones_like(v))),
                     torch.full_like(v, -torch.inf))
    return lv + xs + ys
