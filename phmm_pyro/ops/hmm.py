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

import numpy as np
import torch

from .backend import logaddexp, namespace, scratch
from .hmm_log import log_space_posteriors
from .packing import time_major

__all__ = [
    "Posterior",
    "filter_start",
    "filter_step",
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


def forward_backward(log_init, log_trans, log_factors, lengths=None,
                     backend: str = "auto", posteriors: bool = True, work=None) -> Posterior:
    """Exact smoothed posteriors by a scaled forward-backward recursion.

    Emission factors are rescaled per step by their maximum over states and the forward
    variables normalised per step (Rabiner's scaling), in the dtype of ``log_factors``
    (use float64). The sequences are packed time-major, longest first (as PyTorch's
    ``PackedSequence``): the rows of step t are the sequences still running, so each step
    reads and writes one contiguous block and no work is spent on padding. A left-to-right
    chain (every transition a stay or an advance by one, as in every tHMM) takes O(N) per
    step instead of a matrix product (see :func:`_scaled_recursion`). One scale per step
    loses paths more than ~1e-308 below the step's total, which may matter later: where
    the scales do not certify the result (``_SAFE_GAP``), the sequence is recomputed in log
    space (:func:`~phmm_pyro.ops.hmm_log.log_space_posteriors`), so the result is exact
    whatever the factors' range.

    Parameters
    ----------
    backend : {"auto", "numpy", "torch"}
        Where the time loop runs. The loop issues a few tiny kernels per step, so on CPU
        NumPy's lower per-call overhead makes it several times faster than torch; on CUDA
        the torch loop keeps the data on the device. ``auto`` picks NumPy for CPU tensors.
        Both give the same numbers.
    posteriors : bool
        ``False`` runs the forward pass only (``gamma`` and ``xi`` are then ``None``).
    work : dict, optional
        Keeps the large temporaries and ``gamma`` for the next call (EM's): see ``scratch``.

    Returns
    -------
    Posterior
    """
    # One matrix for all sequences: a BLAS product per step, not a batch of small ones.
    shared = log_trans.dim() == 2
    log_init, log_trans, log_factors, lengths = _prepare(log_init, log_trans, log_factors,
                                                         lengths)
    B, T, N = log_factors.shape
    dtype, device = log_factors.dtype, log_factors.device
    if backend == "auto":
        backend = "numpy" if device.type == "cpu" else "torch"
    if backend not in ("numpy", "torch"):
        raise ValueError(f"backend must be 'auto', 'numpy' or 'torch', got {backend!r}")
    # Packed batches come sorted longest first already: then no gathers in or out.
    presorted = B < 2 or bool((lengths[:-1] >= lengths[1:]).all())
    if presorted:
        order = inverse = slice(None)
    else:
        order = torch.argsort(lengths, descending=True, stable=True)
        inverse = torch.empty_like(order)
        inverse[order] = torch.arange(B, device=device)
    L = log_factors[order]
    A = (log_trans[:1] if shared else log_trans[order]).exp()
    pi = log_init[order].exp()
    lens = lengths[order]
    n_active, b_idx, rows, last_row = time_major(lens, T, work)
    bP = torch.index_select(L.reshape(B * T, N), 0, rows,  # (R, N) log factors, then factors
                            out=None if work is None else scratch(work, "fb.b", (len(rows), N), L))
    m = bP.amax(-1)  # (R,) per-step shift of the emission factors
    m = m.masked_fill_(~torch.isfinite(m), 0.0)
    bP = bP.sub_(m[:, None]).exp_()
    band = _band(A)
    args = (pi, bP, last_row, b_idx, A if band is None else band,
            _excess(A).expand(B).contiguous())
    if backend == "numpy":
        out = _scaled_recursion(*_to_numpy(args), n_active, posteriors, work)
        alpha, beta, c, w, lost = (None if v is None else torch.from_numpy(v).to(device)
                                   for v in out)
    else:
        with single_thread():
            alpha, beta, c, w, lost = _scaled_recursion(*args, n_active, posteriors, work)
    # c >= tiny (floored in the recursion): log c is finite, or NaN from a NaN factor.
    ll = torch.zeros(B, dtype=dtype, device=device).index_add_(0, b_idx, c.log().add_(m))
    gamma = xi = None
    if posteriors:
        gamma = scratch(work, "fb.gamma", (B * T, N), L).zero_()
        gamma[rows] = torch.mul(alpha, beta, out=scratch(work, "fb.ab", alpha.shape, L))
        gamma = gamma.reshape(B, T, N)
        if band is None:  # sum_t alpha_{t-1} w_t^T * A; row (b, t - 1) is padded row - 1
            n0, a_pad = n_active[0], gamma.new_zeros(B * T, N)
            a_pad[rows] = alpha
            xi = torch.zeros(B, N, N, dtype=dtype, device=device).index_add_(
                0, b_idx[n0:], a_pad[rows[n0:] - 1][:, :, None] * w[n0:, None, :]) * A
        else:
            xi = _band_xi(gamma, lens, *band)
    if bool(lost.any()):
        rows = torch.nonzero(lost)[:, 0]
        ll_fb, g, x = log_space_posteriors(log_init[order][rows], log_trans[order][rows],
                                           L[rows], lens[rows], posteriors)
        ll[rows] = ll_fb
        if posteriors:
            gamma[rows], xi[rows] = g, x
    if posteriors:
        # One reduction finds any inf/NaN (they propagate into the sum).
        if not bool(torch.isfinite(gamma.sum() + xi.sum())):
            raise FloatingPointError("forward-backward: non-finite posteriors")
        gamma, xi = gamma[inverse], xi[inverse]
    return Posterior(ll[inverse], gamma, xi)


# The scaled recursion is exact (to rounding) where -sum_t log c_t, over a sequence, stays
# below this many nats. It keeps one scale per step, so a state's forward value below
# ~1e-308 (e^-708) of the step's total is lost (or loses digits, subnormal); that path may
# still dominate later, as on a curvature spike that makes the likeliest state unreachable.
# A lost path's later factors are each at most 1 (emissions are divided by their maximum,
# rows stochastic), the kept paths' product is prod_{s>t} c_s, so the loss relative to the
# result is at most ~N T e^-708 e^gap: below e^-90 with gap < 600 (N T < e^15). A per-step
# threshold misses a collapse spread over many steps (e.g. 1e-20 a step for 40 steps).
_SAFE_GAP = 600.0


def _excess(A):
    """(1 or B,): the log of the largest transition row sum where it is above one (then a
    lost path's factors are bounded by it, not 1), else 0."""
    return torch.log(A.sum(-1).amax(-1)).clamp_min(0.0)


def _to_numpy(args):
    return tuple(_to_numpy(a) if isinstance(a, tuple) else a.cpu().numpy() for a in args)


def _band(A):
    """``(stay, move)``, the diagonal (B, N) and superdiagonal (B, N - 1) of ``A``
    (B, N, N), where every other entry is zero (a left-to-right chain); else ``None``."""
    if bool(torch.triu(A, 2).any() | torch.tril(A, -1).any()):
        return None
    return torch.diagonal(A, 0, -2, -1), torch.diagonal(A, 1, -2, -1)


def _band_xi(gamma, lens, stay, move):
    """Summed xi of a left-to-right chain from its state posteriors alone.

    States never decrease, so a path crosses from state i to i + 1 at most once, exactly
    when it starts at or below i and ends above it: ``xi_{i,i+1} = P(s_last > i) - P(s_0 >
    i)`` (a sum of terms of one sign when the chain starts in state 1). Every step leaves
    its state by a stay or an advance, so ``xi_ii = sum_{t < T-1} gamma_t(i) - xi_{i,i+1}``.
    """
    B, T, N = gamma.shape
    ar = torch.arange(N, device=gamma.device)
    last = gamma[torch.arange(B, device=gamma.device), lens - 1]
    above = last.flip(-1).cumsum(-1).flip(-1)[:, 1:] - \
        gamma[:, 0].flip(-1).cumsum(-1).flip(-1)[:, 1:]  # P(s > i), i < N - 1
    advance = above.clamp_min(0) * (move > 0)
    stays = gamma.sum(1) - last
    stays[:, :-1] -= advance
    xi = gamma.new_zeros(B, N, N)
    xi[:, ar, ar] = stays.clamp_min(0) * (stay > 0)
    xi[:, ar[:-1], ar[1:]] = advance
    return xi


def _scaled_recursion(pi, b, last_row, b_idx, trans, excess, n_active, posteriors=True,
                      work=None):
    """Scaled recursions on the packed emission factors ``b`` (R, N) (divided by their
    per-step maximum), NumPy or torch alike: the rows of step t are ``n_active[t]``
    sequences, longest first. Returns alpha, beta (R, N), c (R,), for a dense chain
    w = b beta / c (else ``None``), and ``lost``. ``last_row`` (B,): each sequence's last row.

    ``trans`` is ``A`` (1 or B, N, N) (one matrix for all: a BLAS product per step) or,
    for a left-to-right chain, its ``(stay, move)`` diagonals. Then each step works on
    one vector of n * N numbers, the running sequences' states side by side: the stay is
    an elementwise product, the advance the same product shifted by one, whose factor
    into each sequence's first state is zero (the matrix product of the dense chain only
    adds zeros to the same numbers). No checks run inside the loop (it is overhead-bound):
    ``excess`` (B,): see :func:`_lost`; the last value returned, ``lost`` (B,) bool, marks
    the sequences the scales do not certify, which get no backward pass and whose
    posteriors the caller recomputes in log space. ``work``: see
    :func:`forward_backward`.
    """
    xp = namespace(b)
    R, N = b.shape
    B = len(last_row)
    off = np.concatenate([[0], np.cumsum(n_active)]).tolist()  # first row of each step
    bf = b.reshape(R * N)
    alpha, c = scratch(work, "fb.alpha", (R * N,), b), scratch(work, "fb.c", (R,), b)  # all set
    tmp, wbuf, ones = _zeros(b, (B * N,)), _zeros(b, (B * N,)), _zeros(b, (N,)) + 1
    mul, add = xp.multiply, xp.add
    tiny = np.finfo(np.float64).tiny
    floor = (lambda v: np.maximum(v, tiny, out=v)) if xp is np else (lambda v: v.clamp_min_(tiny))
    dot = np.dot if xp is np else torch.mv
    if isinstance(trans, tuple):
        stay, move = (_zeros(b, (B, N)) + trans[0]).reshape(B * N), trans[1]
        into, leave = _zeros(b, (B, N)), _zeros(b, (B, N))
        into[:, 1:], leave[:, :-1] = move, move  # a_{i-1,i} on state i, a_{i,i+1} on i
        into, leave = into.reshape(B * N), leave.reshape(B * N)

        def forward(prev, n, out):
            k = n * N
            mul(prev, stay[:k], out=out)
            add(out[1:], mul(prev[:-1], into[1:k], out=tmp[1:k]), out=out[1:])

        def backward(w, n, out):
            k = n * N
            mul(w, stay[:k], out=out)
            add(out[:-1], mul(w[1:], leave[:k - 1], out=tmp[:k - 1]), out=out[:-1])
    else:
        shared = trans.shape[0] == 1
        A = trans
        AT = (np.ascontiguousarray(np.swapaxes(A, -1, -2)) if xp is np
              else A.transpose(-1, -2).contiguous())

        def forward(prev, n, out):
            p = prev.reshape(n, N)
            out.reshape(n, N)[:] = p @ A[0] if shared else xp.matmul(p[:, None], A[:n])[:, 0]

        def backward(w, n, out):
            v = w.reshape(n, N)
            out.reshape(n, N)[:] = v @ AT[0] if shared else xp.matmul(v[:, None], AT[:n])[:, 0]
    with np.errstate(all="ignore"):
        for t, n in enumerate(n_active):
            o, k = off[t], n * N
            a = alpha[o * N:o * N + k]
            if t == 0:
                mul(pi.reshape(B * N), bf[:k], out=a)
            else:
                forward(alpha[off[t - 1] * N:off[t - 1] * N + k], n, a)
                mul(a, bf[o * N:o * N + k], out=a)
            a2, s = a.reshape(n, N), c[o:o + n]
            dot(a2, ones, out=s)
            # c = max(s, tiny): zeros, not 0/0 = NaN, where the mass underflowed (the banded
            # shift would carry a NaN into the next sequence); such a c flags it anyway.
            floor(s)
            xp.divide(a2, s[:, None], out=a2)
        lost = _lost(c, b_idx, excess, xp)
        if not posteriors:
            return alpha.reshape(R, N), None, c, None, lost
        # The sequences the caller recomputes get no backward pass (b / c = 0): an overflow
        # in them cannot reach a neighbour through the shift.
        b_over_c = xp.divide(b, c[:, None], out=scratch(work, "fb.bc", (R, N), b))
        if bool(lost.any()):
            b_over_c[lost[b_idx]] = 0.0
        bc = b_over_c.reshape(R * N)
        beta = scratch(work, "fb.beta", (R, N), b)
        beta[...] = 0.0
        beta[last_row] = 1.0
        beta = beta.reshape(R * N)
        w = None if isinstance(trans, tuple) else _zeros(b, (R * N,))
        for t in range(len(n_active) - 2, -1, -1):
            n = n_active[t + 1]
            o, k = off[t + 1] * N, n * N
            wt = mul(bc[o:o + k], beta[o:o + k], out=wbuf[:k] if w is None else w[o:o + k])
            backward(wt, n, beta[off[t] * N:off[t] * N + k])
    return (alpha.reshape(R, N), beta.reshape(R, N), c,
            None if w is None else w.reshape(R, N), lost)


def _lost(c, b_idx, excess, xp):
    """(B,) bool: the sequences whose summed ``min(log c_t - excess, 0)`` is not above
    ``-_SAFE_GAP`` (NaN included): the caller recomputes them in log space, and they get
    no backward pass here (their backward values could overflow). A factor above one (an
    initial distribution or rows summing to more) cannot hide a loss."""
    B = len(excess)
    over = bool(excess.any())  # rarely: the tHMM's rows are stochastic
    if xp is np:
        log_c = np.minimum(np.log(c) - excess[b_idx] if over else np.log(c), 0.0)
        return ~(np.bincount(b_idx, weights=log_c, minlength=B) > -_SAFE_GAP)
    log_c = torch.clamp_max(c.log() - excess[b_idx] if over else c.log(), 0.0)
    gap = torch.zeros(B, dtype=c.dtype, device=c.device).index_add_(0, b_idx, log_c)
    return ~(gap > -_SAFE_GAP)


def _zeros(like, shape):
    """Zeros in ``like``'s namespace, dtype and device (NumPy: calloc, pages written lazily)."""
    if isinstance(like, np.ndarray):
        return np.zeros(shape, dtype=like.dtype)
    return torch.zeros(shape, dtype=like.dtype, device=like.device)


def posteriors_discrete_hmm(log_init, log_trans, log_factors, lengths=None,
                            posteriors: bool = True) -> Posterior:
    """The same posteriors through ``pyro.distributions.DiscreteHMM`` and autograd.

    Pyro applies one transition before the first observation, so the textbook model is put
    in a time-varying transition tensor whose time-0 rows all equal ``log_init``. The
    emission log-factors enter as ``dist.Unit(log_factor=L)``; ``d logZ / dL = gamma`` and the
    gradient with respect to the (normalised) transition logits is ``xi``. Padded steps get
    zero log-factors (the stochastic matrix then sums them out) and are masked afterwards.
    Pyro's scan is not exact where the factors span thousands of nats (see the comments in
    the code): every sequence's logZ is checked against :func:`forward_backward`'s exact
    one, which is returned, and the sequences where Pyro's logZ or gradient is wrong get
    that recursion's posteriors. Slower than :func:`forward_backward` on CPU (log-space
    parallel scan, O(T N^3) work but logarithmic depth in T); the ``pyro`` E-step backend.
    ``posteriors=False`` returns the (exact) log-likelihood only, no autograd.
    """
    import pyro.distributions as dist

    log_init, log_trans, log_factors, lengths = _prepare(log_init, log_trans, log_factors,
                                                         lengths)
    exact = forward_backward(log_init, log_trans, log_factors, lengths,
                             posteriors=False).log_likelihood
    B, T, N = log_factors.shape
    steps = torch.arange(T, device=log_factors.device)
    mask = (steps[None, :] < lengths[:, None]).to(log_factors.dtype)  # (B, T)
    with torch.set_grad_enabled(posteriors):
        L = (log_factors.detach() * mask[..., None]).requires_grad_(posteriors)
        trans = log_trans.detach()[:, None].expand(B, T, N, N).clone()
        trans[:, 0] = log_init.detach()[:, None, :].expand(B, N, N)
        hmm = dist.DiscreteHMM(torch.zeros(B, N, dtype=L.dtype, device=L.device),
                               trans.requires_grad_(posteriors), dist.Unit(log_factor=L))
        logz = hmm.log_prob(torch.empty(B, T, 0, dtype=L.dtype, device=L.device))
        if not posteriors:
            return Posterior(exact, None, None)
        # Differentiate with respect to the logits DiscreteHMM actually uses (it renormalises
        # every row; the gradient through that log-softmax would not be xi).
        norm_trans = hmm.transition_logits
        ok = torch.isfinite(logz)
        if ok.any():
            gamma, xi_t = torch.autograd.grad(logz[ok].sum(), (L, norm_trans))
        else:
            gamma, xi_t = torch.zeros_like(L), torch.zeros_like(norm_trans)
    gamma = (gamma * mask[..., None]).detach()
    xi = (xi_t[:, 1:] * mask[:, 1:, None, None]).sum(1).detach()
    # The scan's log-matmul-exp shifts rows and columns separately, so a product whose
    # maxima sit at different inner states underflows: on a curvature spike logZ came out
    # -inf or hundreds of nats low (its gradient then the posterior of the paths it kept).
    # Its safe_log also clamps the backward at finfo.eps, so the gradient alone can lose
    # mass (posteriors not summing to one: seen on 1 of 6 navigation demos).
    bad = ((gamma.sum(-1) - 1).abs() > 1e-9) & (mask > 0) & torch.isfinite(logz)[:, None]
    bad = bad.any(-1) | ((xi.sum((-1, -2)) - (lengths - 1)).abs() > 1e-9 * lengths) & \
        torch.isfinite(logz) | ~torch.isclose(logz.detach(), exact, rtol=1e-10, atol=1e-8)
    if bool(bad.any()):
        rows = torch.nonzero(bad)[:, 0]
        ref = forward_backward(log_init[rows], log_trans[rows], log_factors[rows],
                               lengths[rows])
        gamma[rows], xi[rows] = ref.gamma, ref.xi
    return Posterior(exact, gamma, xi)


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
    with single_thread():
        for t in range(1, T):
            scores = delta[:, :, None] + log_trans  # (B, i, j)
            val, arg = scores.max(1)
            new = val + log_factors[:, t]
            running = (t < lengths)[:, None]
            delta = torch.where(running, new, delta)
            back[:, t] = torch.where(running, arg, torch.zeros_like(arg))
    log_prob, last = delta.max(-1)
    paths = torch.full((B, T), -1, dtype=torch.long, device=device)
    state = last
    idx = torch.arange(B, device=device)
    for t in range(T - 1, -1, -1):
        here = t <= lengths - 1
        paths[:, t] = torch.where(here, state, paths[:, t])
        prev = back[idx, t, state]
        state = torch.where(here & (t > 0), prev, state)
    return paths, log_prob


# The single filter step -----------------------------------------------------------------------


def filter_start(log_factor):
    """``log alpha_1``: the left-to-right chain starts in state 1, (..., N)."""
    xp = namespace(log_factor)
    first = xp.zeros_like(log_factor)
    first[..., 1:] = -np.inf
    return log_factor + first


def filter_step(log_alpha, log_stay, log_move, log_factor):
    """One step of the log-space forward recursion of a left-to-right chain.

    ``log alpha_t(i) = log_factor_t(i) + log(alpha_{t-1}(i) a_ii + alpha_{t-1}(i-1)
    a_{i-1,i})``: the forward variable of the banded chain without its zeros (O(N) per
    step, not O(N^2)). NumPy or torch (differentiable), any leading batch dimensions:
    :meth:`TimeBasedHMMDistribution.filter
    <phmm_pyro.distributions.TimeBasedHMMDistribution.filter>` runs it over sequences, the
    online recognizer over (primitive, duration hypothesis) at each sample.

    Parameters
    ----------
    log_alpha : (..., N)
        The previous step's log forward variable (normalised or not).
    log_stay : (..., N)
        ``log a_ii`` (the last state's stay is ``log a_NN``: its exit is no transition).
    log_move : (..., N - 1)
        ``log a_{i,i+1}``.
    log_factor : (..., N)
        This step's emission log-likelihoods (and any per-state factor).
    """
    out = log_alpha + log_stay
    if isinstance(out, np.ndarray):  # in place: the online per-sample path
        out[..., 1:] = logaddexp(out[..., 1:], log_alpha[..., :-1] + log_move)
        out += log_factor
        return out
    # torch: no in-place write over a tensor autograd still needs
    out = torch.cat([out[..., :1], logaddexp(out[..., 1:], log_alpha[..., :-1] + log_move)],
                    -1)
    return out + log_factor
