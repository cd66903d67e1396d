"""Gaussian and Gaussian-mixture maths on tensors: log densities, conditioning, GMR.

Gaussian mixture regression (Calinon; Lee & Ott) conditions a mixture over ``[x_in, x_out]``
on ``x_in``::

    h_k(x_in)  ~ w_k N(x_in | mu_k^in, S_k^in,in)
    mu_k(x_in) = mu_k^out + S_k^out,in (S_k^in,in)^-1 (x_in - mu_k^in)
    S_k^out|in = S_k^out,out - S_k^out,in (S_k^in,in)^-1 S_k^in,out
    E[x_out | x_in]   = sum_k h_k mu_k(x_in)
    Cov[x_out | x_in] = sum_k h_k (S_k^out|in + mu_k mu_k^T) - E E^T

Any split of the dimensions into inputs and outputs is allowed; the same functions serve the
tHMM's generation over time, the dependency model's conditioning on theta and the online
recognizer's remainder. Everything is torch, differentiable and batched on any device; the
one place the Gaussian log-density is written is :func:`mvn_log_prob` and, as the weights of
the quadratic features ``[1, x, vec(x x^T)]`` (for many evaluations of fixed Gaussians),
:func:`gaussian_weights`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import torch

from .backend import namespace

__all__ = [
    "ConditionTables",
    "GMRResult",
    "condition_tables",
    "gaussian_condition",
    "gaussian_weights",
    "gmr",
    "mvn_log_prob",
    "quadratic_features",
    "safe_cholesky",
    "unique_quadratic_weights",
]

_LOG_2PI = math.log(2 * math.pi)


def safe_cholesky(cov, what: str = "covariance"):
    """Cholesky factor of (a batch of) covariances, with a clear error if one is not PD
    (NumPy or torch, as ``cov``)."""
    if isinstance(cov, np.ndarray):
        try:
            return np.linalg.cholesky(cov)
        except np.linalg.LinAlgError:
            raise ValueError(f"{what} is not positive definite") from None
    L, info = torch.linalg.cholesky_ex(cov)
    if bool((info > 0).any()):
        bad = torch.nonzero(info > 0)[0].tolist()
        raise ValueError(f"{what} at index {bad} is not positive definite")
    return L


def _solve_lower(L, B):
    """``L^-1 B`` for lower-triangular L (..., D, D) and B (..., D, n)."""
    if isinstance(L, np.ndarray):
        # one dimension (the tHMM's time input): the division LAPACK's solve would do
        return B / L if L.shape[-1] == 1 else np.linalg.solve(L, B)
    return torch.linalg.solve_triangular(L, B, upper=False)


def _log_diagonal_sum(L):
    """``sum_i log L_ii`` over the last two axes."""
    if isinstance(L, np.ndarray):
        return np.log(np.diagonal(L, axis1=-2, axis2=-1)).sum(-1)
    return torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)


def mvn_log_prob(x, means, covs=None, chol=None, chol_inv=None):
    """Log density of ``x`` under Gaussians; all arguments broadcast (NumPy or torch,
    differentiable in torch).

    Parameters
    ----------
    x : (..., D)
    means : (..., D)
    covs : (..., D, D)
    chol : optional precomputed Cholesky factor of ``covs`` (then ``covs`` may be None).
    chol_inv : optional NumPy ``chol^-1`` with ``chol`` (many evaluations of fixed
        Gaussians: a matrix product instead of a triangular solve).

    Returns
    -------
    array of shape ``broadcast(x, means)[:-1]`` (and the covariances' batch).

    When the covariances' batch is the trailing part of the broadcast batch (``x`` (M, K, D)
    against K Gaussians), the M evaluations are the right-hand sides of one triangular solve
    per Gaussian instead of M * K solves.
    """
    if chol is None:
        chol = safe_cholesky(covs)
    xp = namespace(chol)
    D = x.shape[-1]
    diff = x - means
    cb = tuple(chol.shape[:-2])
    shape = tuple(np.broadcast_shapes(cb, tuple(diff.shape[:-1])))
    diff = np.broadcast_to(diff, (*shape, D)) if xp is np else diff.expand(*shape, D)
    lead = shape[:len(shape) - len(cb)]
    if shape[len(lead):] == cb and len(lead):
        n, c = int(np.prod(lead)), int(np.prod(cb))
        flat = diff.reshape(n, c, D)
        rhs = (flat.transpose(1, 2, 0) if xp is np else flat.permute(1, 2, 0)).reshape(
            *cb, D, n)  # the evaluations as right-hand sides
        z = _solve_lower(chol, rhs) if chol_inv is None else chol_inv @ rhs
        maha = (z * z).sum(-2).reshape(c, n).T.reshape(*lead, *cb)
    else:
        L = np.broadcast_to(chol, (*shape, D, D)) if xp is np else chol.expand(*shape, D, D)
        z = (_solve_lower(L, diff[..., None]) if chol_inv is None else
             np.broadcast_to(chol_inv, L.shape) @ diff[..., None])[..., 0]
        maha = (z * z).sum(-1)
    return -0.5 * (maha + 2 * _log_diagonal_sum(chol) + D * _LOG_2PI)


def quadratic_features(x, unique: bool = False):
    """``[1, x, vec(x x^T)]`` of shape (..., 1 + D + D^2) (NumPy or torch, as ``x``).

    Every Gaussian log-density is linear in these features (:func:`gaussian_weights`), so
    the emissions of all states of all models are one batched matrix product, and the
    M-step's sufficient statistics (counts, sums, scatter) are one more. ``unique``: the
    products ``x_i x_j`` for ``i <= j`` only, (..., 1 + D + D (D + 1) / 2), against weights
    folded by :func:`unique_quadratic_weights` (a shorter product per evaluation).
    """
    xp = namespace(x)
    if unique:
        i, j = _triu(x.shape[-1])
        if xp is np and x.ndim == 1:  # one sample (the online path): no concatenation
            D = x.shape[0]
            out = np.empty(1 + D + len(i))
            out[0] = 1.0
            out[1:1 + D] = x
            np.multiply(x[i], x[j], out=out[1 + D:])
            return out
        outer = x[..., i] * x[..., j]
    else:
        outer = (x[..., :, None] * x[..., None, :]).reshape(*x.shape[:-1], -1)
    return xp.concatenate([xp.ones_like(x[..., :1]), x, outer], axis=-1)


_TRIU = {}


def _triu(D):
    """Row and column indices of the upper triangle (cached: the online path calls it per
    sample)."""
    if D not in _TRIU:
        _TRIU[D] = np.triu_indices(D)
    return _TRIU[D]


def unique_quadratic_weights(W, D: int):
    """Weights on ``quadratic_features(x, unique=True)`` from weights ``W`` (..., 1 + D +
    D^2) on the full features: the symmetric pairs ``(i, j)``, ``(j, i)`` summed."""
    i, j = _triu(D)
    quad = W[..., 1 + D:].reshape(*W.shape[:-1], D, D)
    folded = quad[..., i, j] + quad[..., j, i] * torch.as_tensor(i != j, dtype=W.dtype, device=W.device) \
        if isinstance(W, torch.Tensor) else quad[..., i, j] + quad[..., j, i] * (i != j)
    xp = namespace(W)
    return xp.concatenate([W[..., :1 + D], folded], axis=-1)


def gaussian_weights(means: torch.Tensor, covs: torch.Tensor, shift=None,
                     what: str = "covariance") -> torch.Tensor:
    """Weights W with ``log N(x | mu, S) = quadratic_features(x - shift) . W``.

    ``means`` (..., D), ``covs`` (..., D, D), ``shift`` broadcasting against ``means``
    (default 0); returns (..., 1 + D + D^2). Centring by ``shift`` (any point near the data)
    keeps the expansion well conditioned.
    """
    D = means.shape[-1]
    chol = safe_cholesky(covs, what)
    prec = torch.cholesky_inverse(chol)
    logdet = 2 * torch.log(torch.diagonal(chol, dim1=-2, dim2=-1)).sum(-1)
    mu = means if shift is None else means - shift
    pmu = (prec @ mu[..., None])[..., 0]
    const = -0.5 * (logdet + D * _LOG_2PI) - 0.5 * (mu * pmu).sum(-1)
    return torch.cat([const[..., None], pmu, -0.5 * prec.flatten(-2)], -1)


def _split(idx, D, numpy, like):
    """Indices as a slice where they are contiguous (views, no gathers), else an array."""
    idx = [int(i) for i in idx]
    if idx and idx == list(range(idx[0], idx[0] + len(idx))):
        return slice(idx[0], idx[0] + len(idx))
    return np.asarray(idx, dtype=np.int64) if numpy else \
        torch.as_tensor(idx, dtype=torch.long, device=like.device)


class ConditionTables(NamedTuple):
    """The input-independent parts of conditioning K Gaussians on some dimensions
    (:func:`condition_tables`): reuse them for many queries of one fitted model."""

    mu_i: torch.Tensor  # (K, I)
    mu_o: torch.Tensor  # (K, O)
    gain: torch.Tensor  # (K, O, I): S_oi S_ii^-1
    chol: torch.Tensor  # (K, I, I): Cholesky factor of S_ii
    cond_cov: torch.Tensor | None  # (K, O, O) or None
    # (K, I, I) L^-1, NumPy tables with I > 1 only: a product per query instead of a solve
    chol_inv: np.ndarray | None = None


def condition_tables(means, covs, in_idx, out_idx, with_cov: bool = True) -> ConditionTables:
    """What conditioning Gaussians ``means`` (K, D), ``covs`` (K, D, D) on ``in_idx``
    needs before any input is seen (see :func:`gaussian_condition`)."""
    D = means.shape[-1]
    if set(map(int, in_idx)) & set(map(int, out_idx)):
        raise ValueError(f"input and output dimensions overlap: {in_idx} / {out_idx}")
    numpy = isinstance(means, np.ndarray)
    i, o = _split(in_idx, D, numpy, means), _split(out_idx, D, numpy, means)
    mu_i, mu_o = means[:, i], means[:, o]
    s_ii = covs[:, i][:, :, i]
    s_oi = covs[:, o][:, :, i]
    if numpy and s_ii.shape[-1] == 1:
        # one input (the tHMM's time): the square root and the division LAPACK would do
        if not (s_ii > 0).all():
            raise ValueError("input covariance is not positive definite")
        chol, gain = np.sqrt(s_ii), s_oi / s_ii
    else:
        chol = safe_cholesky(s_ii, "input covariance")
        # gain_k = S_oi S_ii^-1, via the Cholesky factor (torch) or a solve (NumPy).
        gain = (np.linalg.solve(s_ii, s_oi.swapaxes(-1, -2)) if numpy else
                torch.cholesky_solve(s_oi.transpose(-1, -2), chol)).swapaxes(-1, -2)
    cond_cov = None
    if with_cov:
        s_oo = covs[:, o][:, :, o]
        cond_cov = s_oo - gain @ s_oi.swapaxes(-1, -2)
        cond_cov = 0.5 * (cond_cov + cond_cov.swapaxes(-1, -2))
    chol_inv = np.linalg.inv(chol) if numpy and chol.shape[-1] > 1 else None
    return ConditionTables(mu_i, mu_o, gain, chol, cond_cov, chol_inv)


def gaussian_condition(means, covs, in_idx, out_idx, x_in, with_cov: bool = True,
                       tables: ConditionTables | None = None):
    """Condition Gaussians on some of their dimensions.

    Parameters
    ----------
    means : (K, D)
    covs : (K, D, D)
    in_idx, out_idx : sequences of int
        Input and output dimensions (disjoint).
    x_in : (M, I)
        Input values for M queries.
    with_cov : bool
        False: skip the conditional covariances (``cond_cov`` is None), which dominate the
        cost when there are many outputs.
    tables : ConditionTables, optional
        :func:`condition_tables` of the same arguments, precomputed (many queries of one
        fitted model; ``means`` and ``covs`` are then not read).

    Returns
    -------
    cond_mean : (M, K, O)
    cond_cov : (K, O, O) or None
    log_marginal : (M, K)
        ``log N(x_in | mu_k^in, S_k^in,in)``.
    """
    if x_in.shape[-1] != len(in_idx):
        raise ValueError(f"expected x_in with {len(in_idx)} input dimensions, got "
                         f"{x_in.shape[-1]}")
    if tables is None:
        tables = condition_tables(means, covs, in_idx, out_idx, with_cov)
    elif with_cov and tables.cond_cov is None:
        raise ValueError("the precomputed tables have no conditional covariances")
    diff = x_in[:, None, :] - tables.mu_i[None]  # (M, K, I)
    if isinstance(diff, np.ndarray):
        # NumPy: one (M, I) @ (I, O) product per component (its broadcast-and-sum over a
        # short last axis is several times slower).
        cond_mean = tables.mu_o[None] + (diff.transpose(1, 0, 2) @ tables.gain.transpose(
            0, 2, 1)).transpose(1, 0, 2)
    else:
        # torch: broadcast products, not batched matmuls: M * K tiny (O, I) products are
        # dominated by per-matrix overhead.
        cond_mean = tables.mu_o[None] + (tables.gain[None] * diff[:, :, None, :]).sum(-1)
    log_marginal = mvn_log_prob(x_in[:, None, :], tables.mu_i, chol=tables.chol,
                                chol_inv=tables.chol_inv)
    return cond_mean, tables.cond_cov if with_cov else None, log_marginal


class GMRResult(NamedTuple):
    """Output of :func:`gmr`: ``mean`` (M, O), ``cov`` (M, O, O), ``responsibilities``
    (M, K) (the h_k, summing to one over k)."""

    mean: torch.Tensor
    cov: torch.Tensor
    responsibilities: torch.Tensor


def gmr(weights, means, covs, in_idx, out_idx, x_in, with_cov: bool = True,
        log_weights: bool = False, tables: ConditionTables | None = None) -> GMRResult:
    """Gaussian mixture regression: the mixture's conditional mean and covariance.

    Parameters
    ----------
    weights : (K,) or (M, K)
        Mixture weights (need not be normalised; zeros allowed); (M, K): a prior weight of
        each component per query (e.g. the online remainder's propagated state).
    means : (K, D)
    covs : (K, D, D)
    in_idx, out_idx : input and output dimensions
    x_in : (M, I) or (I,)
    with_cov : bool
        False: the mean and responsibilities only (``cov`` is None; much cheaper for many
        outputs).
    log_weights : bool
        ``weights`` are log weights (-inf allowed): for weights far below or above 1.
    tables : ConditionTables, optional
        The components' :func:`condition_tables`, precomputed for many queries.
    """
    xp = namespace(means if tables is None else tables.mu_i)
    squeeze = x_in.ndim == 1
    x_in = x_in.reshape(1, -1) if squeeze else x_in
    cond_mean, cond_cov, log_marg = gaussian_condition(means, covs, in_idx, out_idx, x_in,
                                                       with_cov, tables=tables)
    with np.errstate(divide="ignore"):
        logh = (weights if log_weights else xp.log(weights.clip(min=0))) + log_marg
    # Far outside every component all log_marg are hugely negative; normalise in log space.
    if xp is np:
        # Normalised by the largest term (one exp instead of logsumexp's and another); a
        # query whose terms are all -inf (or any +inf) has no finite maximum: nan, refused.
        top = np.maximum.reduce(logh, axis=-1, keepdims=True)
        with np.errstate(invalid="ignore"):
            h = np.exp(logh - top)
            h /= np.add.reduce(h, axis=-1, keepdims=True)
    else:
        h = torch.softmax(logh, dim=-1)
    if not bool(xp.isfinite(h).all()):
        raise ValueError("GMR responsibilities are not finite (all weights zero?)")
    numpy = xp is np
    # NumPy: sums over k as batched matrix products (its reductions over a middle axis are
    # several times slower); torch: the broadcast sums.
    mean = (h[:, None, :] @ cond_mean)[:, 0] if numpy else (h[..., None] * cond_mean).sum(1)
    if not with_cov:
        return GMRResult(mean[0] if squeeze else mean, None, h[0] if squeeze else h)
    n_out = mean.shape[-1]
    # sum_k h_k (S_k + m_k m_k^T) - m m^T, as two matrix products over k.
    hm = h[..., None] * cond_mean
    second = (h @ cond_cov.reshape(-1, n_out * n_out)).reshape(-1, n_out, n_out) + (
        hm.transpose(0, 2, 1) @ cond_mean if numpy else
        (hm[..., :, None] * cond_mean[..., None, :]).sum(1))
    cov = second - mean[..., :, None] * mean[..., None, :]
    cov = 0.5 * (cov + cov.swapaxes(-1, -2))
    if squeeze:
        return GMRResult(mean[0], cov[0], h[0])
    return GMRResult(mean, cov, h)
