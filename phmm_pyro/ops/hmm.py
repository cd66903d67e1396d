"""HMM inference on tensors: forward-backward, Viterbi, and the same through Pyro's DiscreteHMM.

Conventions (textbook, not Pyro's): ``log_init[i] = log P(s_0 = i)``, ``log_trans[i, j] =
log P(s_t = j | s_{t-1} = i)``, ``log_factors[b, t, i]`` = log-likelihood of observation ``t``
of sequence ``b`` in state ``i`` (any extra per-state factor, such as an end factor, can be
added to it). Sequences are padded to a common length; ``lengths[b]`` says how many steps of
sequence ``b`` are real. Everything here is float64-safe and batched: the only Python loop is
over time, each step operating on all sequences at once.

Shapes: B sequences, T steps, N states. ``log_init`` (N,) or (B, N); ``log_trans`` (N, N) or
(B, N, N); ``log_factors`` (B, T, N); ``lengths`` (B,) integers in [1, T].
"""

from __future__ import annotations

import contextlib
from typing import NamedTuple

import torch

__all__ = [
    "Posterior",
    "forward_backward",
    "posteriors_discrete_hmm",
    "viterbi",
    "single_thread",
]


class Posterior(NamedTuple):
    """Smoothed posteriors of an HMM.

    Attributes
    ----------
    log_likelihood : Tensor (B,)
        ``log p(x_{0:T_b})``; ``-inf`` where a sequence is impossible under the model.
    gamma : Tensor (B, T, N)
        ``P(s_t = i | x)``, zero past each sequence's end.
    xi : Tensor (B, N, N)
        ``sum_t P(s_{t-1} = i, s_t = j | x)`` over the real steps ``1 <= t < T_b``.
    """

    log_likelihood: torch.Tensor
    gamma: torch.Tensor
    xi: torch.Tensor


@contextlib.contextmanager
def single_thread():
    """Run a block with one intra-op thread.

    The time recursions issue thousands of tiny kernels; on CPU, intra-op threading only adds
    synchronisation to each (measured: 56 ms with one thread vs 124 ms with two for 175
    sequences x 475 steps x 8 states). Large vectorised work outside keeps all threads.
    """
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(n)


def _prepare(log_init, log_trans, log_factors, lengths):
    if log_factors.dim() != 3:
        raise ValueError(f"expected log_factors of shape (B, T, N), got {tuple(log_factors.shape)}")
    B, T, N = log_factors.shape
    if log_init.shape not in ((N,), (B, N)):
        raise ValueError(f"expected log_init of shape ({N},) or ({B}, {N}), got "
                         f"{tuple(log_init.shape)}")
    if log_trans.shape not in ((N, N), (B, N, N)):
        raise ValueError(f"expected log_trans of shape ({N}, {N}) or ({B}, {N}, {N}), got "
                         f"{tuple(log_trans.shape)}")
    if lengths is None:
        lengths = torch.full((B,), T, dtype=torch.long, device=log_factors.device)
    lengths = torch.as_tensor(lengths, device=log_factors.device).long()
    if lengths.shape != (B,):
        raise ValueError(f"expected lengths of shape ({B},), got {tuple(lengths.shape)}")
    if B and (int(lengths.min()) < 1 or int(lengths.max()) > T):
        raise ValueError(f"lengths must lie in [1, {T}], got {lengths.min()}..{lengths.max()}")
    log_init = log_init.expand(B, N)
    log_trans = log_trans.expand(B, N, N)
    return log_init, log_trans, log_factors, lengths


def forward_backward(log_init, log_trans, log_factors, lengths=None) -> Posterior:
    """Exact smoothed posteriors by a scaled forward-backward recursion.

    Emission factors are rescaled per step by their maximum over states and the forward
    variables normalised per step (Rabiner's scaling), in the dtype of ``log_factors``
    (use float64). Sequences are processed longest first so that each time step touches only
    the sequences still running: no masking work, no wasted steps past a sequence's end.

    Returns
    -------
    Posterior
    """
    log_init, log_trans, log_factors, lengths = _prepare(log_init, log_trans, log_factors,
                                                         lengths)
    B, T, N = log_factors.shape
    dtype, device = log_factors.dtype, log_factors.device
    order = torch.argsort(lengths, descending=True, stable=True)
    inverse = torch.empty_like(order)
    inverse[order] = torch.arange(B, device=device)
    L = log_factors[order]
    A = log_trans[order].exp()
    pi = log_init[order].exp()
    lens = lengths[order]
    steps = torch.arange(T, device=device)
    active = steps[None, :] < lens[:, None]  # (B, T)
    n_active = active.sum(0).tolist()  # sequences still running at each step (a prefix)

    m = L.max(-1, keepdim=True).values
    m = torch.where(torch.isfinite(m), m, torch.zeros_like(m))
    b = torch.exp(L - m)
    alpha = torch.zeros_like(b)
    c = torch.ones(B, T, dtype=dtype, device=device)

    def normalise(a):
        s = a.sum(-1)
        # An impossible prefix (all factors zero) keeps alpha = 0 and records c = 0.
        return a / torch.where(s > 0, s, torch.ones_like(s))[:, None], s

    with single_thread():
        alpha[:, 0], c[:, 0] = normalise(pi * b[:, 0])
        for t in range(1, T):
            n = n_active[t]
            if n == 0:
                break
            a = torch.bmm(alpha[:n, t - 1, None, :], A[:n])[:, 0] * b[:n, t]
            alpha[:n, t], c[:n, t] = normalise(a)
        beta = torch.zeros_like(b)
        beta[torch.arange(B, device=device), lens - 1] = 1.0
        w = torch.zeros_like(b)  # w_t = b_t beta_t / c_t
        for t in range(T - 2, -1, -1):
            n = n_active[t + 1]
            if n == 0:
                continue
            ct = c[:n, t + 1, None]
            wt = b[:n, t + 1] * beta[:n, t + 1] / torch.where(ct > 0, ct, torch.ones_like(ct))
            w[:n, t + 1] = wt
            beta[:n, t] = torch.bmm(A[:n], wt[:, :, None])[:, :, 0]

    gamma = alpha * beta
    xi = torch.einsum("bti,btj->bij", alpha[:, :-1], w[:, 1:]) * A
    impossible = ((c <= 0) & active).any(-1)
    log_c = torch.where(active, c.clamp_min(torch.finfo(dtype).tiny).log(), torch.zeros_like(c))
    ll = log_c.sum(-1) + (m[..., 0] * active).sum(-1)
    ll = torch.where(impossible, torch.full_like(ll, -float("inf")), ll)
    return Posterior(ll[inverse], gamma[inverse], xi[inverse])


def posteriors_discrete_hmm(log_init, log_trans, log_factors, lengths=None) -> Posterior:
    """The same posteriors through ``pyro.distributions.DiscreteHMM`` and autograd.

    Pyro applies one transition before the first observation, so the textbook model is put
    in a time-varying transition tensor whose time-0 rows all equal ``log_init``. The
    emission log-factors enter as ``dist.Unit(log_factor=L)``; ``d logZ / dL = gamma`` and the
    gradient with respect to the (normalised) transition logits is ``xi``. Padded steps get
    zero log-factors (the stochastic matrix then sums them out) and are masked afterwards.
    Slower than :func:`forward_backward` (log-space parallel scan, O(T N^3)); kept as an
    independent reference and for use inside Pyro models.
    """
    import pyro.distributions as dist

    log_init, log_trans, log_factors, lengths = _prepare(log_init, log_trans, log_factors,
                                                         lengths)
    B, T, N = log_factors.shape
    steps = torch.arange(T, device=log_factors.device)
    mask = (steps[None, :] < lengths[:, None]).to(log_factors.dtype)  # (B, T)
    with torch.enable_grad():
        L = (log_factors.detach() * mask[..., None]).requires_grad_(True)
        trans = log_trans.detach()[:, None].expand(B, T, N, N).clone()
        trans[:, 0] = log_init.detach()[:, None, :].expand(B, N, N)
        trans = trans.requires_grad_(True)
        hmm = dist.DiscreteHMM(
            torch.zeros(B, N, dtype=L.dtype, device=L.device), trans,
            dist.Unit(log_factor=L),
        )
        logz = hmm.log_prob(torch.empty(B, T, 0, dtype=L.dtype, device=L.device))
        # Differentiate with respect to the logits DiscreteHMM actually uses (it renormalises
        # every row; the gradient through that log-softmax would not be xi).
        norm_trans = hmm.transition_logits
        ok = torch.isfinite(logz)
        if ok.any():
            gamma, xi_t = torch.autograd.grad(logz[ok].sum(), (L, norm_trans))
        else:
            gamma, xi_t = torch.zeros_like(L), torch.zeros_like(norm_trans)
    gamma = gamma * mask[..., None]
    xi = (xi_t[:, 1:] * mask[:, 1:, None, None]).sum(1)
    return Posterior(logz.detach(), gamma.detach(), xi.detach())


def viterbi(log_init, log_trans, log_factors, lengths=None):
    """Most probable state paths (max-product in log space).

    Returns
    -------
    paths : LongTensor (B, T)
        State index per step; ``-1`` past each sequence's end.
    log_prob : Tensor (B,)
        Log joint probability of each path with its observations (``-inf`` if impossible).
    """
    log_init, log_trans, log_factors, lengths = _prepare(log_init, log_trans, log_factors,
                                                         lengths)
    B, T, N = log_factors.shape
    device = log_factors.device
    delta = log_init + log_factors[:, 0]
    back = torch.zeros(B, T, N, dtype=torch.long, device=device)
    best = delta.clone()
    with single_thread():
        for t in range(1, T):
            scores = delta[:, :, None] + log_trans  # (B, i, j)
            val, arg = scores.max(1)
            new = val + log_factors[:, t]
            running = (t < lengths)[:, None]
            delta = torch.where(running, new, delta)
            back[:, t] = torch.where(running, arg, torch.zeros_like(arg))
        best = delta
    log_prob, last = best.max(-1)
    paths = torch.full((B, T), -1, dtype=torch.long, device=device)
    state = last
    idx = torch.arange(B, device=device)
    for t in range(T - 1, -1, -1):
        here = t <= lengths - 1
        paths[:, t] = torch.where(here, state, paths[:, t])
        prev = back[idx, t, state]
        state = torch.where(here & (t > 0), prev, state)
    return paths, log_prob
