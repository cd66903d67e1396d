"""EM-MAP for batches of time-based HMMs: ``e_step`` -> sufficient statistics,
``m_step(stats, prior)`` -> parameters, and the loop :func:`run_em`.

Training is EM to a MAP estimate: a Dirichlet prior on the allowed transitions (forbidden ones
stay exactly 0) and an inverse-Wishart-type prior on each covariance,
``Sigma = (Psi + S) / (n + nu)`` with ``Psi = covariance_prior * diag(Var[o])``. The log
posterior is recorded every iteration and never decreases.

Every E-step and M-step is one tensor program over all sequences of all models being fitted.
Two E-step backends compute the same posteriors (docs/design.md section 5):

- ``numpy``: the scaled forward-backward recursion of :func:`phmm_pyro.ops.forward_backward`
  (a Python loop over time with NumPy's low per-call overhead: the fast CPU path);
- ``pyro``: the gradient of ``pyro.distributions.DiscreteHMM.log_prob`` (a parallel scan,
  logarithmic depth in T) with respect to the emission log-factors and the transition
  logits, :func:`phmm_pyro.ops.posteriors_discrete_hmm`; ragged batches are masked.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch

from ..ops import forward_backward, posteriors_discrete_hmm, safe_cholesky
from ..ops.backend import scratch
from ..ops.chain import stay_to_transition
from ..ops.packing import chunks
from ..ops.thmm import (
    DTYPE,
    THMMParams,
    emission_weights,
    hmm_factors,
    left_to_right_mask,
    quadratic_features,
)

__all__ = ["BACKENDS", "EMResult", "Prior", "SufficientStats", "default_backend", "e_step",
           "initial_params", "log_prior", "m_step", "run_em"]

BACKENDS = ("numpy", "pyro")


def default_backend(device) -> str:
    """The default E-step backend on ``device``: ``numpy`` on CPU (the faster there, measured
    in ``benchmarks/bench_em.py``); on an accelerator ``pyro``'s parallel scan, whose
    logarithmic depth in T suits a GPU and whose data stay on the device (not yet timed on
    a GPU: run ``bench_em.py device=cuda`` to check)."""
    return "numpy" if torch.device(device).type == "cpu" else "pyro"


def _check_backend(backend):
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")


class Prior(NamedTuple):
    """Hyper-parameters of the MAP prior of G models (the EM's ``prior`` argument).

    ``transition``: Dirichlet concentration on each allowed transition (and the last state's
    exit); ``weight``: Dirichlet concentration on mixture weights; ``psi`` (G, D, D) and
    ``nu``: the covariance prior ``-0.5 (nu log|S| + tr(Psi S^-1))``; ``shift`` (G, D): the
    data mean per model, about which statistics are accumulated.
    """

    transition: float  # Dirichlet concentration on allowed transitions
    weight: float  # Dirichlet concentration on mixture weights
    psi: torch.Tensor  # (G, D, D) inverse-Wishart scale per model
    nu: float  # covariance pseudo-count
    shift: torch.Tensor  # (G, D) data mean per model: statistics are accumulated about it


def log_prior(params: THMMParams, prior: Prior, mask: torch.Tensor, end_state: bool):
    """Log prior density (up to a constant) of each model, shape (G,).

    ``mask`` is :func:`~phmm_pyro.ops.thmm.left_to_right_mask`; parameters are in their
    constrained space (no Jacobians), which is what EM-MAP maximises.
    """
    a = params.trans
    logs = torch.where(mask, torch.log(a.clamp_min(1e-300)), torch.zeros_like(a))
    lp = (prior.transition - 1) * logs.sum((-1, -2))
    if end_state:
        lp = lp + (prior.transition - 1) * torch.log1p(-a[:, -1, -1]).clamp_min(-1e300)
    lp = lp + (prior.weight - 1) * torch.log(params.weights.clamp_min(1e-300)).sum((-1, -2))
    chol = safe_cholesky(params.covs)
    logdet = 2 * torch.log(torch.diagonal(chol, dim1=-2, dim2=-1)).sum(-1)  # (G,N,K)
    prec = torch.cholesky_inverse(chol)
    tr = torch.einsum("gde,gnked->gnk", prior.psi, prec)
    lp = lp - 0.5 * (prior.nu * logdet + tr).sum((-1, -2))
    return lp


class SufficientStats(NamedTuple):
    """What :func:`e_step` returns: per-model expected counts and moments (about
    ``prior.shift``), and the log-likelihood of every sequence."""

    log_lik: torch.Tensor  # (G,)
    n_seq: torch.Tensor  # (G,)
    xi: torch.Tensor  # (G, N, N)
    n: torch.Tensor  # (G, N, K)
    sx: torch.Tensor  # (G, N, K, D)
    sxx: torch.Tensor  # (G, N, K, D, D)
    seq_log_lik: torch.Tensor  # (B,) in packed order


def e_step(params, packed, n_groups, end_state, max_elements=2_000_000, need_stats=True,
           shift=None, phi_cache=None, backend: str = "numpy", work=None) -> SufficientStats:
    """Posteriors of every packed sequence under its model, summed into statistics.

    Parameters
    ----------
    params : THMMParams with leading dimension G (``n_groups`` models)
    packed : :class:`~phmm_pyro.ops.packing.Packed`; ``packed.group`` picks each
        sequence's model
    end_state : bool
    max_elements : int
        Padded samples per chunk (sequences are processed in length buckets).
    need_stats : bool
        ``False``: log-likelihoods only (forward pass; the statistics are zero).
    shift : (G, D), optional
        Centre of the moments (default: the mean of each model's state means).
    phi_cache : dict, optional
        Keeps the data's quadratic features across iterations (``{"budget": n}``).
    backend : {"numpy", "pyro"}
        See the module docstring; both give the same statistics.
    work : dict, optional
        Keeps the large temporaries' buffers across iterations (see
        :func:`~phmm_pyro.ops.backend.scratch`; ``run_em`` passes one).
    """
    _check_backend(backend)
    G = n_groups
    N, K, D = params.means.shape[-3:]
    dev = packed.x.device
    if shift is None:
        shift = params.means.mean((1, 2))
    W = emission_weights(params, shift)  # (G, NK, Q)
    Q = W.shape[-1]
    S = torch.zeros(G, N * K, Q, dtype=DTYPE, device=dev)
    ll_g = torch.zeros(G, dtype=DTYPE, device=dev)
    xi_g = torch.zeros(G, N, N, dtype=DTYPE, device=dev)
    seq_ll = torch.zeros(len(packed.lengths), dtype=DTYPE, device=dev)
    nseq_g = torch.bincount(packed.group, minlength=G).to(DTYPE)
    for i, (s, e) in enumerate(chunks(packed.lengths, max_elements)):
        lens = packed.lengths[s:e]
        T = int(lens[0])
        g = packed.group[s:e]
        x = packed.x[s:e, :T]
        if phi_cache is not None and i in phi_cache:
            phi = phi_cache[i]
        else:
            phi = quadratic_features(x - shift[g][:, None, :])  # (b, T, Q)
            if phi_cache is not None and phi_cache.get("budget", 0) >= phi.numel():
                phi_cache["budget"] -= phi.numel()
                phi_cache[i] = phi
        comp = _bmm(phi, W[g].transpose(1, 2), scratch(work, "em.comp", (e - s, T, N * K), phi))
        comp = comp.reshape(e - s, T, N, K)
        log_init, log_trans, log_factors, offset, comp = hmm_factors(
            params.index(g), x, lens, end_state, comp_lp=comp, work=work)
        if G == 1:
            log_trans = log_trans[0]  # one matrix for all: BLAS products in the recursion
        if backend == "pyro" and need_stats:
            post = posteriors_discrete_hmm(log_init, log_trans, log_factors, lens)
        elif backend == "pyro":
            post = posteriors_discrete_hmm(log_init, log_trans, log_factors, lens,
                                           posteriors=False)
        else:
            post = forward_backward(log_init, log_trans, log_factors, lens,
                                    posteriors=need_stats, work=work)
        ll = post.log_likelihood + offset
        seq_ll[s:e] = ll
        ll_g.index_add_(0, g, ll)
        if not need_stats:
            continue
        xi_g.index_add_(0, g, post.xi)
        # Responsibilities of the components within each state (zero past the end via gamma).
        r = post.gamma[..., None] if K == 1 else post.gamma[..., None] * torch.softmax(comp, -1)
        # Counts, sums and scatter about the shift in one product: r^T [1, x, x x^T].
        S.index_add_(0, g, _bmm(r.reshape(e - s, T, N * K).transpose(1, 2), phi))
    S = S.reshape(G, N, K, Q)
    return SufficientStats(ll_g, nseq_g, xi_g, S[..., 0], S[..., 1:1 + D],
                  S[..., 1 + D:].reshape(G, N, K, D, D), seq_ll)


def _bmm(a, b, out=None):
    """Batched matrix product; on the CPU NumPy's, which is faster than torch's for these
    shapes (thin matrices, T x (1 + D + D^2) by (1 + D + D^2) x N K: 1.0 vs 2.4 ms for
    175 navigation demos). ``out``: a tensor to write the product into."""
    if a.device.type != "cpu":
        return torch.bmm(a, b, out=out)
    return torch.from_numpy(np.matmul(a.numpy(), b.numpy(),
                                      out=None if out is None else out.numpy()))


def m_step(params, stats, prior, mask=None, end_state=True) -> THMMParams:
    """MAP parameters from :func:`e_step`'s statistics under ``prior``.

    ``params`` (the current ones) fill in what the data leave undetermined (a state with
    no samples keeps its mean, a row with no counts and no prior mass its transitions).
    ``mask`` defaults to the left-to-right mask.
    """
    if mask is None:
        mask = left_to_right_mask(params.n_states, params.trans.device)
    N = params.n_states
    a = prior.transition - 1
    xi = torch.where(mask, stats.xi + a, torch.zeros_like(stats.xi))
    total = xi.sum(-1, keepdim=True)
    # A row with no counts and no prior mass (MLE, unvisited state) keeps its old values.
    trans = torch.where(total > 0, xi / total.clamp_min(1e-300), params.trans)
    if end_state:
        # The last state's row: stay vs exit (exactly one exit per sequence).
        stays = xi[:, N - 1, N - 1]
        row = stays + stats.n_seq + a
        trans[:, N - 1, N - 1] = torch.where(row > 0, stays / row.clamp_min(1e-300),
                                             params.trans[:, N - 1, N - 1])
    w = stats.n + (prior.weight - 1)
    weights = w / w.sum(-1, keepdim=True).clamp_min(1e-300)
    n = stats.n[..., None]
    empty = n < 1e-10
    shift = prior.shift[:, None, None, :]
    centred = stats.sx / n.clamp_min(1e-300)  # mean about the shift
    means = torch.where(empty, params.means, centred + shift)
    outer = centred[..., :, None] * centred[..., None, :]
    scatter = stats.sxx - n[..., None] * outer
    covs = (prior.psi[:, None, None] + scatter) / (stats.n[..., None, None] + prior.nu)
    covs = 0.5 * (covs + covs.transpose(-1, -2))
    return THMMParams(trans, weights, means, covs)


def initial_params(packed, n_groups, N, K, prior, end_state, mask):
    """Equal time segments per demo (k-bins), and equal sub-segments per component."""
    B, T, D = packed.x.shape
    dev = packed.x.device
    steps = torch.arange(T, device=dev)
    active = steps[None, :] < packed.lengths[:, None]
    pos = steps[None, :] * (N * K) // packed.lengths[:, None]  # (B, T) in [0, N*K)
    pos = pos.clamp_max(N * K - 1)
    r = torch.nn.functional.one_hot(pos, N * K).to(DTYPE) * active[..., None]
    r = r.reshape(B, T, N, K)
    G = n_groups
    xc = packed.x - prior.shift[packed.group][:, None, :]
    n = torch.zeros(G, N, K, dtype=DTYPE, device=dev).index_add_(0, packed.group, r.sum(1))
    sx = torch.zeros(G, N, K, D, dtype=DTYPE, device=dev).index_add_(
        0, packed.group, torch.einsum("btnk,btd->bnkd", r, xc))
    sxx = torch.zeros(G, N, K, D, D, dtype=DTYPE, device=dev).index_add_(
        0, packed.group, torch.einsum("btnk,btd,bte->bnkde", r, xc, xc))
    # Transitions from the segment lengths: stay = 1 - 1 / (mean samples per state).
    per_state = n.sum(-1) / torch.bincount(packed.group, minlength=G).to(DTYPE)[:, None]
    stay = (1 - 1 / per_state.clamp_min(1.0 + 1e-6)).clamp(1e-6, 1 - 1e-6)
    trans = stay_to_transition(stay, end_state)
    params0 = THMMParams(trans, torch.full((G, N, K), 1.0 / K, dtype=DTYPE, device=dev),
                         torch.zeros(G, N, K, D, dtype=DTYPE, device=dev),
                         torch.eye(D, dtype=DTYPE, device=dev).expand(G, N, K, D, D))
    stats = SufficientStats(None, None, None, n, sx, sxx, None)
    m = m_step(params0, stats._replace(xi=torch.zeros(G, N, N, dtype=DTYPE, device=dev),
                                        n_seq=torch.zeros(G, dtype=DTYPE, device=dev)),
                prior, mask, end_state)
    return THMMParams(trans, m.weights, m.means, m.covs)


class EMResult(NamedTuple):
    params: THMMParams
    history: list  # per group: list of log posteriors, one per iteration
    converged: list
    n_iter: int


def run_em(packed, n_groups, n_states, n_components, prior, end_state=True, max_iter=100,
           tol=1e-4, init_params=None, max_elements=2_000_000, verbose=False,
           backend: str = "numpy") -> EMResult:
    """Batched EM-MAP for ``n_groups`` tHMMs at once (one tensor program per step).

    Convergence per model: relative improvement of the log posterior per sample below
    ``tol``; iteration stops when every model has converged (converged models keep being
    updated, which can only increase their posterior).
    """
    _check_backend(backend)
    N, K = n_states, n_components
    dev = packed.x.device
    mask = left_to_right_mask(N, dev)
    params = init_params if init_params is not None else initial_params(
        packed, n_groups, N, K, prior, end_state, mask)
    n_samples = torch.zeros(n_groups, dtype=DTYPE, device=dev).index_add_(
        0, packed.group, packed.lengths.to(DTYPE))
    history = [[] for _ in range(n_groups)]
    converged = [False] * n_groups
    # The data do not change across iterations: keep their quadratic features (up to a
    # memory budget of 32M numbers, 256 MB; beyond it they are recomputed per chunk).
    phi_cache = {"budget": 32_000_000}
    # ... and the buffers of the E-step's large temporaries (fresh memory every iteration
    # cost a page fault per 4 kB: a third of the iteration on navigation).
    work = {}
    it = 0
    bar = None
    if verbose:  # a progress bar on stderr (tqdm comes with Pyro)
        from tqdm.auto import tqdm

        bar = tqdm(total=max_iter, desc=f"EM ({n_groups} tHMMs)", unit="it", leave=False)
    for it in range(1, max_iter + 1):
        stats = e_step(params, packed, n_groups, end_state, max_elements, shift=prior.shift,
                        phi_cache=phi_cache, backend=backend, work=work)
        if not torch.isfinite(stats.seq_log_lik).all():
            bad = int(torch.nonzero(~torch.isfinite(stats.seq_log_lik))[0])
            raise FloatingPointError(
                f"sequence {int(packed.order[bad])} has zero likelihood under the current "
                "model (non-finite log-likelihood) at EM iteration "
                f"{it}; check its values and length")
        log_post = stats.log_lik + log_prior(params, prior, mask, end_state)
        for g in range(n_groups):
            history[g].append(float(log_post[g]))
            if len(history[g]) > 1:
                gain = (history[g][-1] - history[g][-2]) / float(n_samples[g])
                converged[g] = converged[g] or abs(gain) < tol
        if bar is not None:
            bar.update(1)
            bar.set_postfix(log_posterior=f"{float(log_post.sum()):.4g}",
                            converged=f"{sum(converged)}/{n_groups}")
        if all(converged):
            break
        params = m_step(params, stats, prior, mask, end_state)
    else:
        # The last M-step was not followed by an evaluation; keep the evaluated parameters
        # consistent with the history by scoring once more (the log-likelihoods only).
        stats = e_step(params, packed, n_groups, end_state, max_elements, shift=prior.shift,
                        phi_cache=phi_cache, backend=backend, need_stats=False, work=work)
        log_post = stats.log_lik + log_prior(params, prior, mask, end_state)
        for g in range(n_groups):
            history[g].append(float(log_post[g]))
    if bar is not None:
        bar.close()
    return EMResult(params, history, converged, it)

