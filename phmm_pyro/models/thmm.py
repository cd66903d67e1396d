"""The time-based left-to-right HMM (tHMM): a Pyro distribution and an EM-MAP estimator.

Model (DESIGN.md section 5; Lee & Ott 2011). N states, each a mixture of K Gaussians over the
observation ``o_t = [tau_t, features_t]`` where ``tau`` is time in seconds (``absolute``) or
phase ``t / T_d`` (``phase``). Left-to-right: only ``a_ii`` and ``a_i,i+1`` are allowed; the
chain starts in state 1 and must end in state N, whose duration is modelled by an exit
probability ``1 - a_NN`` taken after the final sample. Pyro's ``DiscreteHMM`` renormalises
every transition row, so the exit is never written into the matrix: the matrix handed to the
inference has an absorbing last row, and the stay/exit factors of state N enter as per-state
log-factors instead (exactly: every valid path enters state N once, so a factor ``a_NN`` on
each of its steps, divided once by ``a_NN``, gives ``a_NN^(d-1)``; the exit ``1 - a_NN`` is a
factor on the final step, which also masks the other states there).

Training is EM to a MAP estimate: a Dirichlet prior on the allowed transitions (forbidden ones
stay exactly 0) and an inverse-Wishart-type prior on each covariance,
``Sigma = (Psi + S) / (n + nu)`` with ``Psi = covariance_prior * diag(Var[o])``. The log
posterior is recorded every iteration and never decreases.

Every E-step and M-step is one tensor program over all sequences of all primitives being
fitted; the only Python loop is the time recursion of :func:`phmm_pyro.ops.forward_backward`.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from typing import NamedTuple

import numpy as np
import torch
from pyro.distributions import TorchDistribution, constraints

from ..ops import (
    GMRConditioner,
    forward_backward,
    posteriors_discrete_hmm,
    safe_cholesky,
    viterbi,
)

__all__ = [
    "ConvergenceWarning",
    "THMMParams",
    "TimeBasedHMM",
    "TimeBasedHMMDistribution",
    "fit_thmms",
    "hmm_factors",
    "left_to_right_mask",
]

TIME_AXES = ("absolute", "phase")


class ConvergenceWarning(UserWarning):
    """EM stopped at ``max_iter`` before reaching ``tol``."""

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


def quadratic_features(x: torch.Tensor) -> torch.Tensor:
    """``[1, x, vec(x x^T)]`` of shape (..., 1 + D + D^2).

    Every Gaussian log-density is linear in these features, so the emissions of all states
    of all models are one batched matrix product, and the M-step's sufficient statistics
    (counts, sums, scatter) are one more.
    """
    ones = torch.ones(*x.shape[:-1], 1, dtype=x.dtype, device=x.device)
    return torch.cat([ones, x, (x[..., :, None] * x[..., None, :]).flatten(-2)], -1)


def emission_weights(params: THMMParams, shift: torch.Tensor) -> torch.Tensor:
    """Weights W with ``log w_ik + log N(x | mu_ik, S_ik) = quadratic_features(x - shift) . W``.

    ``params`` has leading dimension G, ``shift`` (G, D); returns (G, N*K, 1 + D + D^2).
    Centring by ``shift`` (any point near the data) keeps the expansion well conditioned.
    """
    G, N, K, D = params.means.shape
    chol = safe_cholesky(params.covs, "tHMM state covariance")
    prec = torch.cholesky_inverse(chol)  # (G,N,K,D,D)
    logdet = 2 * torch.log(torch.diagonal(chol, dim1=-2, dim2=-1)).sum(-1)
    mu = params.means - shift[:, None, None, :]
    pmu = (prec @ mu[..., None])[..., 0]
    const = (torch.log(params.weights) - 0.5 * (logdet + D * math.log(2 * math.pi))
             - 0.5 * (mu * pmu).sum(-1))
    W = torch.cat([const[..., None], pmu, -0.5 * prec.flatten(-2)], -1)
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


def hmm_factors(params: THMMParams, x, lengths, end_state: bool = True, comp_lp=None):
    """Inputs of the textbook HMM recursion for a batch of tHMMs and sequences.

    Parameters
    ----------
    params : THMMParams with leading dimension B (one model per sequence)
    x : (B, T, D) padded observations
    lengths : (B,) real lengths
    end_state : bool
        Model the last state's exit and require ending in it (see module docstring).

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
    log_factors = torch.where(active[..., None], log_factors, torch.zeros_like(log_factors))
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
        extra = torch.zeros(B, T, N, dtype=x.dtype, device=x.device)
        extra[:, :, N - 1] = log_stay[:, None] * active
        last = (lengths - 1).clamp_min(0)
        end = torch.full((B, N), -math.inf, dtype=x.dtype, device=x.device)
        end[:, N - 1] = torch.log1p(-stay)
        extra[torch.arange(B, device=x.device), last] += end
        log_factors = log_factors + extra
        offset = offset - log_stay
    log_trans = torch.log(trans)
    return log_init, log_trans, log_factors, offset, comp_lp


# The Pyro distribution ---------------------------------------------------------------------------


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


# Data packing ------------------------------------------------------------------------------------


def _check_sequences(sequences, n_states, where="sequences"):
    if isinstance(sequences, np.ndarray | torch.Tensor) and np.ndim(sequences) == 2:
        sequences = [sequences]
    if not isinstance(sequences, Sequence) or len(sequences) == 0:
        raise ValueError(f"{where}: expected a non-empty list of (T, 1+F) arrays")
    out = []
    width = None
    for i, s in enumerate(sequences):
        a = np.asarray(s.detach().cpu() if isinstance(s, torch.Tensor) else s, dtype=np.float64)
        if a.ndim != 2 or a.shape[1] < 2:
            raise ValueError(f"{where}[{i}]: expected shape (T, 1+F) with time first and "
                             f"F >= 1, got {a.shape}")
        if width is None:
            width = a.shape[1]
        elif a.shape[1] != width:
            raise ValueError(f"{where}[{i}]: has {a.shape[1]} columns, the first had {width}")
        if not np.isfinite(a).all():
            raise ValueError(f"{where}[{i}]: contains NaN or inf")
        if a.shape[0] < n_states:
            raise ValueError(f"{where}[{i}]: has {a.shape[0]} samples, fewer than "
                             f"n_states={n_states}; a left-to-right model cannot reach its "
                             "last state")
        if (np.diff(a[:, 0]) <= 0).any():
            raise ValueError(f"{where}[{i}]: time (column 0) must be strictly increasing")
        out.append(a)
    return out


def _time_input(a: np.ndarray, time_axis: str) -> np.ndarray:
    a = a.copy()
    a[:, 0] = a[:, 0] - a[0, 0]
    if time_axis == "phase":
        a[:, 0] = a[:, 0] / a[-1, 0]
    return a


class _Packed(NamedTuple):
    x: torch.Tensor  # (B, T, D) sorted longest first, padded with zeros
    lengths: torch.Tensor  # (B,)
    group: torch.Tensor  # (B,) model index of each sequence
    order: np.ndarray  # position in the input of each packed sequence


def _pack(arrays, groups, device) -> _Packed:
    lengths = np.array([a.shape[0] for a in arrays])
    order = np.argsort(-lengths, kind="stable")
    T = int(lengths.max())
    D = arrays[0].shape[1]
    x = np.zeros((len(arrays), T, D))
    for j, i in enumerate(order):
        x[j, : lengths[i]] = arrays[i]
    return _Packed(
        torch.as_tensor(x, dtype=DTYPE, device=device),
        torch.as_tensor(lengths[order], device=device),
        torch.as_tensor(np.asarray(groups)[order], device=device),
        order,
    )


def _chunks(lengths: torch.Tensor, max_elements: int):
    """Split a length-sorted batch into contiguous chunks of at most ``max_elements``
    padded samples (bucketing by length bounds both memory and padding waste)."""
    lens = lengths.tolist()
    start = 0
    while start < len(lens):
        T = lens[start]
        n = max(1, max_elements // max(T, 1))
        yield start, min(len(lens), start + n)
        start += n


# EM engine -------------------------------------------------------------------------------------


class _Prior(NamedTuple):
    transition: float  # Dirichlet concentration on allowed transitions
    weight: float  # Dirichlet concentration on mixture weights
    psi: torch.Tensor  # (G, D, D) inverse-Wishart scale per model
    nu: float  # covariance pseudo-count
    shift: torch.Tensor  # (G, D) data mean per model: statistics are accumulated about it


def _log_prior(params: THMMParams, prior: _Prior, mask: torch.Tensor, end_state: bool):
    """Log prior density (up to a constant) of each model, shape (G,)."""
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


class _Stats(NamedTuple):
    log_lik: torch.Tensor  # (G,)
    n_seq: torch.Tensor  # (G,)
    xi: torch.Tensor  # (G, N, N)
    n: torch.Tensor  # (G, N, K)
    sx: torch.Tensor  # (G, N, K, D)
    sxx: torch.Tensor  # (G, N, K, D, D)
    seq_log_lik: torch.Tensor  # (B,) in packed order


def _e_step(params, packed, n_groups, end_state, max_elements, need_stats=True, shift=None,
            phi_cache=None):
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
    for i, (s, e) in enumerate(_chunks(packed.lengths, max_elements)):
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
        comp = torch.bmm(phi, W[g].transpose(1, 2)).reshape(e - s, T, N, K)
        log_init, log_trans, log_factors, offset, comp = hmm_factors(
            params.index(g), x, lens, end_state, comp_lp=comp)
        if G == 1:
            log_trans = log_trans[0]  # one matrix for all: BLAS products in the recursion
        post = forward_backward(log_init, log_trans, log_factors, lens, posteriors=need_stats)
        ll = post.log_likelihood + offset
        seq_ll[s:e] = ll
        if not need_stats:
            continue
        ll_g.index_add_(0, g, ll)
        xi_g.index_add_(0, g, post.xi)
        # Responsibilities of the components within each state (zero past the end via gamma).
        r = post.gamma[..., None] if K == 1 else post.gamma[..., None] * torch.softmax(comp, -1)
        # Counts, sums and scatter about the shift in one product: r^T [1, x, x x^T].
        S.index_add_(0, g, torch.bmm(r.reshape(e - s, T, N * K).transpose(1, 2), phi))
    S = S.reshape(G, N, K, Q)
    return _Stats(ll_g, nseq_g, xi_g, S[..., 0], S[..., 1:1 + D],
                  S[..., 1 + D:].reshape(G, N, K, D, D), seq_ll)


def _m_step(params, stats, prior, mask, end_state):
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


def _initial_params(packed, n_groups, N, K, prior, end_state, mask):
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
    trans = torch.zeros(G, N, N, dtype=DTYPE, device=dev)
    idx = torch.arange(N, device=dev)
    trans[:, idx, idx] = stay
    trans[:, idx[:-1], idx[:-1] + 1] = 1 - stay[:, :-1]
    if not end_state:
        trans[:, N - 1, N - 1] = 1.0
    trans = torch.where(mask, trans, torch.zeros_like(trans))
    params0 = THMMParams(trans, torch.full((G, N, K), 1.0 / K, dtype=DTYPE, device=dev),
                         torch.zeros(G, N, K, D, dtype=DTYPE, device=dev),
                         torch.eye(D, dtype=DTYPE, device=dev).expand(G, N, K, D, D))
    stats = _Stats(None, None, None, n, sx, sxx, None)
    m = _m_step(params0, stats._replace(xi=torch.zeros(G, N, N, dtype=DTYPE, device=dev),
                                        n_seq=torch.zeros(G, dtype=DTYPE, device=dev)),
                prior, mask, end_state)
    return THMMParams(trans, m.weights, m.means, m.covs)


class EMResult(NamedTuple):
    params: THMMParams
    history: list  # per group: list of log posteriors, one per iteration
    converged: list
    n_iter: int


def run_em(packed, n_groups, n_states, n_components, prior, end_state=True, max_iter=100,
           tol=1e-4, init_params=None, max_elements=2_000_000, verbose=False) -> EMResult:
    """Batched EM-MAP for ``n_groups`` tHMMs at once (one tensor program per step).

    Convergence per model: relative improvement of the log posterior per sample below
    ``tol``; iteration stops when every model has converged (converged models keep being
    updated, which can only increase their posterior).
    """
    N, K = n_states, n_components
    dev = packed.x.device
    mask = left_to_right_mask(N, dev)
    params = init_params if init_params is not None else _initial_params(
        packed, n_groups, N, K, prior, end_state, mask)
    n_samples = torch.zeros(n_groups, dtype=DTYPE, device=dev).index_add_(
        0, packed.group, packed.lengths.to(DTYPE))
    history = [[] for _ in range(n_groups)]
    converged = [False] * n_groups
    # The data do not change across iterations: keep their quadratic features (up to a
    # memory budget of 32M numbers, 256 MB; beyond it they are recomputed per chunk).
    phi_cache = {"budget": 32_000_000}
    it = 0
    bar = None
    if verbose:  # a progress bar on stderr (tqdm comes with Pyro)
        from tqdm.auto import tqdm

        bar = tqdm(total=max_iter, desc=f"EM ({n_groups} tHMMs)", unit="it", leave=False)
    for it in range(1, max_iter + 1):
        stats = _e_step(params, packed, n_groups, end_state, max_elements, shift=prior.shift,
                        phi_cache=phi_cache)
        if not torch.isfinite(stats.seq_log_lik).all():
            bad = int(torch.nonzero(~torch.isfinite(stats.seq_log_lik))[0])
            raise FloatingPointError(
                f"sequence {int(packed.order[bad])} has zero likelihood under the current "
                "model (non-finite log-likelihood) at EM iteration "
                f"{it}; check its values and length")
        log_post = stats.log_lik + _log_prior(params, prior, mask, end_state)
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
        params = _m_step(params, stats, prior, mask, end_state)
    else:
        # The last M-step was not followed by an evaluation; keep the evaluated parameters
        # consistent with the history by scoring once more.
        stats = _e_step(params, packed, n_groups, end_state, max_elements, shift=prior.shift,
                        phi_cache=phi_cache)
        log_post = stats.log_lik + _log_prior(params, prior, mask, end_state)
        for g in range(n_groups):
            history[g].append(float(log_post[g]))
    if bar is not None:
        bar.close()
    return EMResult(params, history, converged, it)


# The estimator -------------------------------------------------------------------------------


class TimeBasedHMM:
    """Time-based left-to-right HMM with Gaussian-mixture states, fitted by EM-MAP.

    Follows the scikit-learn / hmmlearn surface: hyper-parameters in ``__init__``, fitted
    state with a trailing underscore, ``fit`` returns ``self``.

    Parameters
    ----------
    n_states : int
        Number of left-to-right states (paper: 8).
    n_components : int
        Gaussians per state (paper: 1).
    time_axis : {"absolute", "phase"}
        Time input: seconds since the start, or phase ``t / T_d`` in [0, 1].
    transition_prior : float
        Dirichlet concentration on each allowed transition (and the last state's exit);
        1 is the MLE, 2 adds one pseudo-count. Pseudo-counts shorten the expected state
        durations (2 shortened them by ~4 % on the navigation data, where the MLE's
        expected duration equals the mean training duration exactly), hence the weak default.
    covariance_prior : float
        Inverse-Wishart scale as a fraction of the data variance per dimension:
        ``Psi = covariance_prior * diag(Var[o])``.
    covariance_weight : float
        Covariance pseudo-count ``nu`` in ``Sigma = (Psi + S) / (n + nu)``.
    weight_prior : float
        Dirichlet concentration on the mixture weights within a state.
    end_state : bool
        Require ending in the last state and model its exit (see module docstring).
    tol : float
        Convergence threshold on the log-posterior gain per sample.
    max_iter : int
    device : str or torch.device, optional
        Defaults to CUDA when available, else CPU.
    max_elements : int
        Padded samples per E-step chunk (bounds memory).
    verbose : bool

    Attributes
    ----------
    params_ : THMMParams
        Fitted parameters (no batch dimension), float64.
    history_ : list of float
        Log posterior at each iteration (non-decreasing).
    converged_, n_iter_
    dt_ : float
        Median sample period of the training data (s); generation samples at this rate.
    durations_ : ndarray
        Durations (s) of the training sequences.
    n_features_in_ : int
        F, the number of features after the time column.
    """

    def __init__(self, n_states: int = 8, n_components: int = 1, time_axis: str = "absolute",
                 transition_prior: float = 1.01, covariance_prior: float = 1e-3,
                 covariance_weight: float = 1.0, weight_prior: float = 1.0,
                 end_state: bool = True, tol: float = 1e-6, max_iter: int = 100,
                 device=None, max_elements: int = 2_000_000, verbose: bool = False):
        self.n_states = n_states
        self.n_components = n_components
        self.time_axis = time_axis
        self.transition_prior = transition_prior
        self.covariance_prior = covariance_prior
        self.covariance_weight = covariance_weight
        self.weight_prior = weight_prior
        self.end_state = end_state
        self.tol = tol
        self.max_iter = max_iter
        self.device = device
        self.max_elements = max_elements
        self.verbose = verbose

    # ------------------------------------------------------------------------------------
    def _check_hyper(self):
        if int(self.n_states) < 1 or int(self.n_components) < 1:
            raise ValueError(f"n_states and n_components must be >= 1, got {self.n_states}, "
                             f"{self.n_components}")
        if self.time_axis not in TIME_AXES:
            raise ValueError(f"time_axis must be one of {TIME_AXES}, got {self.time_axis!r}")
        if self.transition_prior < 1 or self.weight_prior < 1:
            raise ValueError("transition_prior and weight_prior must be >= 1 (Dirichlet "
                             "concentrations; 1 is the MLE)")
        if self.covariance_prior <= 0 or self.covariance_weight < 0:
            raise ValueError("covariance_prior must be > 0 and covariance_weight >= 0")

    def _device(self):
        if self.device is not None:
            return torch.device(self.device)
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")

    def _prepare(self, sequences, where="sequences"):
        arrays = _check_sequences(sequences, self.n_states, where)
        return [_time_input(a, self.time_axis) for a in arrays], arrays

    def _prior_for(self, arrays_by_group, dev):
        psi, shift = [], []
        for arrays in arrays_by_group:
            allx = np.concatenate(arrays)
            mean = allx.mean(0)
            # A floor keeps constant dimensions (a demo at rest) positive definite.
            var = allx.var(0) + 1e-10 * (1.0 + np.abs(allx - mean).max(0) ** 2)
            psi.append(np.diag(self.covariance_prior * var))
            shift.append(mean)
        return _Prior(float(self.transition_prior), float(self.weight_prior),
                      torch.as_tensor(np.stack(psi), dtype=DTYPE, device=dev),
                      float(self.covariance_weight),
                      torch.as_tensor(np.stack(shift), dtype=DTYPE, device=dev))

    def _set_fitted(self, params, history, converged, n_iter, raw):
        self.params_ = params
        self.history_ = history
        self.converged_ = converged
        self.n_iter_ = n_iter
        self.dt_ = float(np.median(np.concatenate([np.diff(a[:, 0]) for a in raw])))
        self.durations_ = np.array([a[-1, 0] - a[0, 0] for a in raw])
        self.n_samples_ = np.array([a.shape[0] for a in raw])
        self.n_features_in_ = raw[0].shape[1] - 1
        if not converged:
            warnings.warn(f"EM did not converge in {n_iter} iterations", ConvergenceWarning,
                          stacklevel=3)
        return self

    def fit(self, sequences):
        """Fit to a list of (T_d, 1+F) arrays whose first column is time in seconds."""
        fit_thmms({_SINGLE: sequences}, template=self, models={_SINGLE: self})
        return self

    def _check_fitted(self):
        if not hasattr(self, "params_"):
            raise RuntimeError("this TimeBasedHMM is not fitted yet; call fit first")

    # Scoring ----------------------------------------------------------------------------
    def score_samples(self, sequences) -> np.ndarray:
        """Log-likelihood of each sequence, shape (n_sequences,); one batched pass."""
        self._check_fitted()
        arrays, _ = self._prepare(sequences)
        if arrays[0].shape[1] != self.params_.means.shape[-1]:
            raise ValueError(f"expected sequences with {self.params_.means.shape[-1]} columns "
                             f"(time + {self.n_features_in_} features), got "
                             f"{arrays[0].shape[1]}")
        dev = self.params_.means.device
        packed = _pack(arrays, np.zeros(len(arrays), dtype=int), dev)
        params = THMMParams(*(p[None] for p in self.params_))
        stats = _e_step(params, packed, 1, self.end_state, self.max_elements, need_stats=False)
        out = np.empty(len(arrays))
        out[packed.order] = stats.seq_log_lik.cpu().numpy()
        return out

    def score_under(self, sequence, params: THMMParams) -> np.ndarray:
        """Log-likelihood of one sequence under Q parameter sets (leading dimension Q), in
        one batched pass: e.g. a PHMM's models for many candidate thetas."""
        self._check_fitted()
        arrays, _ = self._prepare(sequence)
        if len(arrays) != 1:
            raise ValueError("score_under takes one sequence")
        Q = params.trans.shape[0]
        dev = self.params_.means.device
        packed = _pack(arrays * Q, np.arange(Q), dev)
        stats = _e_step(params.to(dev), packed, Q, self.end_state, self.max_elements,
                        need_stats=False)
        out = np.empty(Q)
        out[packed.order] = stats.seq_log_lik.cpu().numpy()
        return out

    def score(self, sequence) -> float:
        """Log-likelihood of one (T, 1+F) sequence (or the sum over a list of them)."""
        return float(self.score_samples(sequence).sum())

    def _one_sequence_factors(self, sequence):
        """HMM recursion inputs for one sequence under the fitted model."""
        x = self.transform(sequence)[None]
        lengths = torch.tensor([x.shape[1]], device=x.device)
        params = THMMParams(*(p[None] for p in self.params_))
        return (*hmm_factors(params, x, lengths, self.end_state)[:4], lengths)

    def predict(self, sequence) -> np.ndarray:
        """Most likely state of each sample of one sequence (Viterbi), shape (T,)."""
        log_init, log_trans, log_factors, _, lengths = self._one_sequence_factors(sequence)
        paths, _ = viterbi(log_init, log_trans, log_factors, lengths)
        return paths[0].cpu().numpy()

    def posterior(self, sequence, method: str = "fast"):
        """Smoothed posteriors of one sequence (``method``: ``fast`` recursion or
        ``discrete_hmm``, through Pyro)."""
        methods = {"fast": forward_backward, "discrete_hmm": posteriors_discrete_hmm}
        if method not in methods:
            raise ValueError(f"method must be one of {sorted(methods)}, got {method!r}")
        log_init, log_trans, log_factors, offset, lengths = self._one_sequence_factors(sequence)
        post = methods[method](log_init, log_trans, log_factors, lengths)
        return post._replace(log_likelihood=post.log_likelihood + offset)

    def transform(self, sequence) -> torch.Tensor:
        """A (T, 1+F) sequence as the model observes it: time replaced by the time axis."""
        self._check_fitted()
        arrays, _ = self._prepare(sequence)
        if len(arrays) != 1:
            raise ValueError("expected one sequence")
        return torch.as_tensor(arrays[0], dtype=DTYPE, device=self.params_.means.device)

    def distribution(self) -> TimeBasedHMMDistribution:
        """The fitted model as a Pyro distribution (observations in the model's time axis)."""
        self._check_fitted()
        return TimeBasedHMMDistribution(self.params_, self.end_state)

    # Generation -------------------------------------------------------------------------
    def expected_duration(self, params: THMMParams | None = None) -> float:
        """Expected duration (s): ``(sum_i 1 / (1 - a_ii) - 1) * dt`` samples of the
        left-to-right chain (the last state's exit included when ``end_state``)."""
        self._check_fitted()
        p = self.params_ if params is None else params
        stay = torch.diagonal(p.trans, dim1=-2, dim2=-1)
        if not self.end_state:
            stay = stay[..., :-1]
        steps = (1.0 / (1.0 - stay)).sum(-1)
        if not self.end_state:
            steps = steps + 1.0
        return float((steps - 1.0) * self.dt_)

    def generate(self, duration: float | None = None, params: THMMParams | None = None,
                 weighting: str = "gmr"):
        """Mean and covariance of the features over time (Gaussian mixture regression).

        Parameters
        ----------
        duration : float, optional
            Seconds; default :meth:`expected_duration`.
        params : THMMParams, optional
            Parameters to generate from (default the fitted ones; a PHMM passes its own).
        weighting : {"gmr", "forward"}
            ``gmr``: h_i(t) ~ w_i N(t | mu_i^t, S_i^tt) with w_i the state's expected share
            of the motion; ``forward``: h from the forward variable of the chain driven by
            the time emissions only.

        Returns
        -------
        t : ndarray (M,)  seconds, at the training sample period
        mean : ndarray (M, F)
        cov : ndarray (M, F, F)
        """
        self._check_fitted()
        p = self.params_ if params is None else params
        if duration is None:
            duration = self.expected_duration(p)
        duration = float(duration)
        if not np.isfinite(duration) or duration <= 0:
            raise ValueError(f"duration must be a positive finite number, got {duration!r}")
        M = max(int(round(duration / self.dt_)) + 1, 2)
        t = np.linspace(0.0, duration, M)
        tau = t / duration if self.time_axis == "phase" else t
        N, K, D = p.means.shape
        stay = torch.diagonal(p.trans)
        share = 1.0 / (1.0 - stay.clamp_max(1 - 1e-12))
        share = share / share.sum()
        w = (share[:, None] * p.weights).reshape(-1)
        means = p.means.reshape(N * K, D)
        covs = p.covs.reshape(N * K, D, D)
        x_in = torch.as_tensor(tau, dtype=DTYPE, device=means.device)[:, None]
        out = list(range(1, D))
        if weighting == "gmr":  # NumPy: a few small arrays, where torch's per-op cost dominates
            gm = GMRConditioner(w.cpu().numpy(), means.cpu().numpy(), covs.cpu().numpy(), [0],
                                out, with_cov=True)
            mean, cov = gm.mean_cov(tau[:, None])
            return t, mean, cov
        if weighting != "forward":
            raise ValueError(f"weighting must be 'gmr' or 'forward', got {weighting!r}")
        from ..ops import gaussian_condition

        cm, cc, logm = gaussian_condition(means, covs, [0], out, x_in)  # (M,NK,O)...
        # Forward variable of the chain over states with time-only emissions.
        comp_w = p.weights.reshape(N * K)
        log_state = torch.logsumexp((torch.log(comp_w) + logm).reshape(M, N, K), -1)
        log_init = torch.full((N,), -math.inf, dtype=DTYPE, device=means.device)
        log_init[0] = 0.0
        A = p.trans.clone()
        if self.end_state:
            A[N - 1] = 0.0
            A[N - 1, N - 1] = 1.0
        post = forward_backward(log_init, torch.log(A), log_state[None])
        h_state = post.gamma[0]  # (M, N)
        hk = (h_state[:, :, None] * torch.softmax(
            (torch.log(comp_w) + logm).reshape(M, N, K), -1)).reshape(M, N * K)
        mean = torch.einsum("mk,mko->mo", hk, cm)
        second = cc[None] + cm[..., :, None] * cm[..., None, :]
        cov = torch.einsum("mk,mkab->mab", hk, second) - mean[..., :, None] * mean[..., None, :]
        return t, mean.cpu().numpy(), cov.cpu().numpy()


def fit_thmms(sequences_by_model: Mapping, template: TimeBasedHMM | None = None,
              models: Mapping | None = None, **hyper) -> dict:
    """Fit one tHMM per key in one batched EM (all sequences of all models at once).

    Parameters
    ----------
    sequences_by_model : mapping name -> list of (T_d, 1+F) arrays
    template : TimeBasedHMM, optional
        Hyper-parameters to use (otherwise ``TimeBasedHMM(**hyper)``).
    models : mapping name -> TimeBasedHMM, optional
        Estimators to fill in (default: new ones, copies of the template).

    Returns
    -------
    dict name -> fitted TimeBasedHMM
    """
    if template is None:
        template = TimeBasedHMM(**hyper)
    elif hyper:
        raise TypeError("pass either a template or hyper-parameters, not both")
    template._check_hyper()
    names = list(sequences_by_model)
    if not names:
        raise ValueError("no models to fit")
    arrays, raws, groups = [], [], []
    by_group = []
    for g, name in enumerate(names):
        where = "sequences" if name == _SINGLE else f"sequences[{name!r}]"
        a, raw = template._prepare(sequences_by_model[name], where=where)
        arrays += a
        raws.append(raw)
        groups += [g] * len(a)
        by_group.append(a)
    widths = {a.shape[1] for a in arrays}
    if len(widths) > 1:
        raise ValueError(f"all models must see the same number of features, got {widths}")
    dev = template._device()
    packed = _pack(arrays, groups, dev)
    prior = template._prior_for(by_group, dev)
    with torch.no_grad():
        res = run_em(packed, len(names), int(template.n_states), int(template.n_components),
                     prior, template.end_state, int(template.max_iter), float(template.tol),
                     max_elements=int(template.max_elements), verbose=template.verbose)
    out = {}
    for g, name in enumerate(names):
        model = (models or {}).get(name)
        if model is None:
            model = TimeBasedHMM(**{k: getattr(template, k) for k in _HYPER})
        model._set_fitted(res.params.index(g), res.history[g], res.converged[g], res.n_iter,
                          raws[g])
        out[name] = model
    return out


_SINGLE = "<one model>"
_HYPER = ("n_states", "n_components", "time_axis", "transition_prior", "covariance_prior",
          "covariance_weight", "weight_prior", "end_state", "tol", "max_iter", "device",
          "max_elements", "verbose")
