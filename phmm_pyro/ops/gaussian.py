"""Gaussian and Gaussian-mixture maths on tensors: log densities, conditioning, GMR.

Gaussian mixture regression (Calinon; Lee & Ott) conditions a mixture over ``[x_in, x_out]``
on ``x_in``::

    h_k(x_in)  ~ w_k N(x_in | mu_k^in, S_k^in,in)
    mu_k(x_in) = mu_k^out + S_k^out,in (S_k^in,in)^-1 (x_in - mu_k^in)
    S_k^out|in = S_k^out,out - S_k^out,in (S_k^in,in)^-1 S_k^in,out
    E[x_out | x_in]   = sum_k h_k mu_k(x_in)
    Cov[x_out | x_in] = sum_k h_k (S_k^out|in + mu_k mu_k^T) - E E^T

Any split of the dimensions into inputs and outputs is allowed; the same functions serve the
tHMM's generation over time and the dependency model's conditioning on theta.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import torch

__all__ = [
    "GMRConditioner",
    "GMRResult",
    "safe_cholesky",
    "mvn_log_prob",
    "gaussian_condition",
    "gmr",
]


def safe_cholesky(cov: torch.Tensor, what: str = "covariance") -> torch.Tensor:
    """Cholesky factor of (a batch of) covariances, with a clear error if one is not PD."""
    L, info = torch.linalg.cholesky_ex(cov)
    if bool((info > 0).any()):
        bad = torch.nonzero(info > 0)[0].tolist()
        raise ValueError(f"{what} at index {bad} is not positive definite")
    return L


def mvn_log_prob(x: torch.Tensor, means: torch.Tensor, covs: torch.Tensor,
                 chol: torch.Tensor | None = None) -> torch.Tensor:
    """Log density of ``x`` under Gaussians; all arguments broadcast.

    Parameters
    ----------
    x : (..., D)
    means : (..., D)
    covs : (..., D, D)
    chol : optional precomputed Cholesky factor of ``covs``.
    """
    if chol is None:
        chol = safe_cholesky(covs)
    D = x.shape[-1]
    diff = x - means
    # Solve L z = diff by broadcasting a triangular solve over the batch.
    shape = torch.broadcast_shapes(chol.shape[:-2], diff.shape[:-1])
    z = torch.linalg.solve_triangular(
        chol.expand(*shape, D, D), diff.expand(*shape, D).unsqueeze(-1), upper=False
    ).squeeze(-1)
    maha = (z * z).sum(-1)
    logdet = 2 * torch.log(torch.diagonal(chol, dim1=-2, dim2=-1)).sum(-1)
    return -0.5 * (maha + logdet + D * math.log(2 * math.pi))


def _index(idx, D, device):
    return torch.as_tensor(list(idx), dtype=torch.long, device=device)


def gaussian_condition(means, covs, in_idx, out_idx, x_in, with_cov: bool = True):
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

    Returns
    -------
    cond_mean : (M, K, O)
    cond_cov : (K, O, O) or None
    log_marginal : (M, K)
        ``log N(x_in | mu_k^in, S_k^in,in)``.
    """
    D = means.shape[-1]
    i = _index(in_idx, D, means.device)
    o = _index(out_idx, D, means.device)
    if len(set(i.tolist()) & set(o.tolist())):
        raise ValueError(f"input and output dimensions overlap: {in_idx} / {out_idx}")
    if x_in.shape[-1] != len(i):
        raise ValueError(f"expected x_in with {len(i)} input dimensions, got {x_in.shape[-1]}")
    mu_i, mu_o = means[:, i], means[:, o]
    s_ii = covs[:, i][:, :, i]
    s_oi = covs[:, o][:, :, i]
    chol = safe_cholesky(s_ii, "input covariance")
    # gain_k = S_oi S_ii^-1, via the Cholesky factor.
    gain = torch.cholesky_solve(s_oi.transpose(-1, -2), chol).transpose(-1, -2)  # (K, O, I)
    diff = x_in[:, None, :] - mu_i[None]  # (M, K, I)
    cond_mean = mu_o[None] + torch.einsum("koi,mki->mko", gain, diff)
    cond_cov = None
    if with_cov:
        s_oo = covs[:, o][:, :, o]
        cond_cov = s_oo - gain @ s_oi.transpose(-1, -2)
        cond_cov = 0.5 * (cond_cov + cond_cov.transpose(-1, -2))
    log_marginal = mvn_log_prob(x_in[:, None, :], mu_i[None], s_ii[None], chol[None])
    return cond_mean, cond_cov, log_marginal


class GMRResult(NamedTuple):
    """Output of :func:`gmr`: ``mean`` (M, O), ``cov`` (M, O, O), ``responsibilities``
    (M, K) (the h_k, summing to one over k)."""

    mean: torch.Tensor
    cov: torch.Tensor
    responsibilities: torch.Tensor


def gmr(weights, means, covs, in_idx, out_idx, x_in, with_cov: bool = True) -> GMRResult:
    """Gaussian mixture regression: the mixture's conditional mean and covariance.

    Parameters
    ----------
    weights : (K,)  mixture weights (need not be normalised; zeros allowed)
    means : (K, D)
    covs : (K, D, D)
    in_idx, out_idx : input and output dimensions
    x_in : (M, I) or (I,)
    with_cov : bool
        False: the mean and responsibilities only (``cov`` is None; much cheaper for many
        outputs).
    """
    squeeze = x_in.dim() == 1
    x_in = x_in.reshape(1, -1) if squeeze else x_in
    cond_mean, cond_cov, log_marg = gaussian_condition(means, covs, in_idx, out_idx, x_in,
                                                       with_cov)
    logw = torch.log(weights.clamp_min(0))
    logh = logw[None] + log_marg
    # Far outside every component all log_marg are hugely negative; normalise in log space.
    h = torch.softmax(logh, dim=-1)
    if not torch.isfinite(h).all():
        raise ValueError("GMR responsibilities are not finite (all weights zero?)")
    mean = torch.einsum("mk,mko->mo", h, cond_mean)
    if not with_cov:
        return GMRResult(mean[0] if squeeze else mean, None, h[0] if squeeze else h)
    second = cond_cov[None] + cond_mean[..., :, None] * cond_mean[..., None, :]
    cov = torch.einsum("mk,mkab->mab", h, second) - mean[..., :, None] * mean[..., None, :]
    cov = 0.5 * (cov + cov.transpose(-1, -2))
    if squeeze:
        return GMRResult(mean[0], cov[0], h[0])
    return GMRResult(mean, cov, h)


class GMRConditioner:
    """:func:`gmr`'s conditional mean with everything that does not depend on the input
    precomputed once (float64 NumPy): for a fixed mixture queried many times, e.g. a
    dependency model conditioned on theta for every generation query.

    ``mean(x_in)`` equals ``gmr(...).mean`` and ``mean_cov(x_in)`` its mean and covariance
    (``with_cov=True``; tested).
    """

    def __init__(self, weights, means, covs, in_idx, out_idx, with_cov: bool = False):
        w = np.asarray(weights, dtype=np.float64)
        mu = np.asarray(means, dtype=np.float64)
        S = np.asarray(covs, dtype=np.float64)
        i, o = np.asarray(list(in_idx), dtype=int), np.asarray(list(out_idx), dtype=int)
        if set(i.tolist()) & set(o.tolist()):
            raise ValueError(f"input and output dimensions overlap: {in_idx} / {out_idx}")
        s_ii = S[:, i][:, :, i]
        s_oi = S[:, o][:, :, i]
        try:
            chol = np.linalg.cholesky(s_ii)
        except np.linalg.LinAlgError as e:
            raise ValueError("input covariance is not positive definite") from e
        inv = np.linalg.inv(s_ii)
        self.n_in = len(i)
        self.mu_i, self.mu_o = mu[:, i], mu[:, o]
        self.gain = s_oi @ inv  # (K, O, I)
        self.cond_cov = None
        if with_cov:
            c = S[:, o][:, :, o] - self.gain @ np.swapaxes(s_oi, -1, -2)
            self.cond_cov = 0.5 * (c + np.swapaxes(c, -1, -2))
        self.prec_chol = np.linalg.cholesky(inv)  # L with L L^T = S_ii^-1
        with np.errstate(divide="ignore"):
            self.log_norm = (np.log(np.clip(w, 0, None))
                             - np.log(np.diagonal(chol, axis1=1, axis2=2)).sum(1)
                             - 0.5 * len(i) * math.log(2 * math.pi))

    def responsibilities(self, x_in) -> np.ndarray:
        """h_k(x_in), (M, K)."""
        return self._resp(x_in)[0]

    def _resp(self, x_in):
        x = np.atleast_2d(np.asarray(x_in, dtype=np.float64))
        if x.shape[-1] != self.n_in:
            raise ValueError(f"expected x_in with {self.n_in} input dimensions, got "
                             f"{x.shape[-1]}")
        diff = x[:, None, :] - self.mu_i[None]  # (M, K, I)
        z = np.einsum("mki,kij->mkj", diff, self.prec_chol)
        logh = self.log_norm[None] - 0.5 * (z * z).sum(-1)
        logh = logh - logh.max(1, keepdims=True)
        h = np.exp(logh)
        h /= h.sum(1, keepdims=True)
        if not np.isfinite(h).all():
            raise ValueError("GMR responsibilities are not finite (all weights zero?)")
        return h, diff

    def mean(self, x_in) -> np.ndarray:
        """E[x_out | x_in], (M, O)."""
        h, diff = self._resp(x_in)
        cond = self.mu_o[None] + np.einsum("koi,mki->mko", self.gain, diff)
        return np.einsum("mk,mko->mo", h, cond)

    def mean_cov(self, x_in) -> tuple[np.ndarray, np.ndarray]:
        """E[x_out | x_in] (M, O) and Cov[x_out | x_in] (M, O, O)."""
        if self.cond_cov is None:
            raise RuntimeError("built with with_cov=False")
        h, diff = self._resp(x_in)
        cond = self.mu_o[None] + np.einsum("koi,mki->mko", self.gain, diff)
        mean = np.einsum("mk,mko->mo", h, cond)
        second = np.einsum("mk,kab->mab", h, self.cond_cov) + np.einsum(
            "mk,mka,mkb->mab", h, cond, cond)
        cov = second - mean[:, :, None] * mean[:, None, :]
        return mean, 0.5 * (cov + np.swapaxes(cov, -1, -2))
