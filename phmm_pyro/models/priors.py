"""Proper, data-scaled priors of the tHMM's Pyro program, the counterparts of EM-MAP's.

EM-MAP (:mod:`phmm_pyro.infer.em`) maximises, per model,

- ``(a - 1) sum log a_ij`` over the allowed transitions (stay, advance; the last state's
  stay and exit): a Dirichlet(``a = transition_prior``) on each state's two moves;
- ``(w - 1) sum log w_ik``: a Dirichlet(``weight_prior``) on each state's mixture weights;
- nothing on the means (a flat, improper prior);
- ``-0.5 (nu log|S| + tr(Psi S^-1))`` on each covariance S, with ``Psi = covariance_prior
  * diag(Var[o])`` and ``nu = covariance_weight``: the kernel of an inverse-Wishart
  ``IW(df = nu - D - 1, Psi)`` density of S, whose mode given n samples of scatter C is EM's
  M-step ``(Psi + C) / (n + nu)``. It is proper only for ``df > D - 1``, i.e. ``nu > 2 D``;
  EM's default ``nu = 1`` is improper.

:class:`ZooPrior` (built by :func:`zoo_prior`) is the proper prior of the Pyro program: the
same Dirichlets; ``means ~ Normal(data mean, mean_scale * 2 * data std)`` per dimension (a
pseudo-count of ``S / (2 std)^2``, negligible against a state's samples: EM's flat prior is
its limit ``mean_scale -> inf``); covariances ``~ IW(df, Psi)`` with EM's ``Psi`` and
``df = nu - D - 1`` where that is proper, else ``df = D + 2`` (the weakest integer df with a
finite prior mean, which is then ``Psi``), i.e. the MAP counterpart of EM with
``covariance_weight = 2 D + 3``. The covariance site lives on the covariance itself (support
:data:`covariance_matrix`, unconstrained by a Cholesky factor with a log-diagonal, so
``AutoNormal``, ``AutoMultivariateNormal``, ``AutoLaplaceApproximation`` and NUTS apply),
so ``AutoDelta``'s MAP is EM's point where the priors coincide (densities of S, no
Jacobian).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import pyro.distributions as dist
import torch
from torch.distributions import biject_to, constraints, transform_to
from torch.distributions.transforms import Transform

__all__ = ["InverseWishart", "ZooPrior", "covariance_matrix", "proper_df", "zoo_prior"]


class _CovarianceMatrix(constraints._PositiveDefinite):
    """Symmetric positive-definite matrices, with a bijection from R^(D(D+1)/2)."""

    def __repr__(self):
        return "CovarianceMatrix()"


#: The support of :class:`InverseWishart` (``biject_to`` gives :class:`VecToCovariance`).
covariance_matrix = _CovarianceMatrix()


class VecToCovariance(Transform):
    """``u`` (D(D+1)/2,) -> ``S = L L^T``, ``L`` lower triangular with ``L_ii = exp(u_ii)``
    and the other entries of ``u`` below the diagonal (row by row)."""

    domain = constraints.independent(constraints.real, 1)
    codomain = covariance_matrix
    bijective = True

    def __eq__(self, other):
        return isinstance(other, VecToCovariance)

    @staticmethod
    def _dim(m: int) -> int:
        d = int(round((math.sqrt(8 * m + 1) - 1) / 2))
        if d * (d + 1) // 2 != m:
            raise ValueError(f"a vector of {m} entries is no lower triangle")
        return d

    def _call(self, u):
        D = self._dim(u.shape[-1])
        i, j = torch.tril_indices(D, D, device=u.device)
        L = u.new_zeros(*u.shape[:-1], D, D)
        L[..., i, j] = torch.where(i == j, torch.exp(u), u)
        return L @ L.transpose(-1, -2)

    def _inverse(self, s):
        D = s.shape[-1]
        L = torch.linalg.cholesky(s)
        i, j = torch.tril_indices(D, D, device=s.device)
        v = L[..., i, j]
        return torch.where(i == j, torch.log(v), v)

    def log_abs_det_jacobian(self, u, s):
        # exp on the diagonal, then |dS/dL| = 2^D prod_i L_ii^(D - i) (i from 0).
        D = s.shape[-1]
        i, j = torch.tril_indices(D, D, device=u.device)
        power = torch.where(i == j, (D - i).to(u.dtype) + 1.0, torch.zeros_like(u))
        return (power * u).sum(-1) + D * math.log(2.0)

    def forward_shape(self, shape):
        D = self._dim(shape[-1])
        return torch.Size((*shape[:-1], D, D))

    def inverse_shape(self, shape):
        D = shape[-1]
        return torch.Size((*shape[:-2], D * (D + 1) // 2))


@biject_to.register(_CovarianceMatrix)
@transform_to.register(_CovarianceMatrix)
def _to_covariance(constraint):
    return VecToCovariance()


class InverseWishart(dist.TorchDistribution):
    r"""The inverse-Wishart distribution of a (D, D) covariance S:

    .. math:: \log p(S) = \tfrac{df}{2} \log|\Psi| - \tfrac{df D}{2} \log 2
              - \log\Gamma_D(\tfrac{df}{2}) - \tfrac{df + D + 1}{2} \log|S|
              - \tfrac12 \mathrm{tr}(\Psi S^{-1}),

    ``df > D - 1``; mean ``Psi / (df - D - 1)`` (df > D + 1), mode ``Psi / (df + D + 1)``.
    Sampled scale-free by Bartlett's decomposition: ``S = M^T M``, ``M = A^-1 C^T`` with
    ``Psi = C C^T`` and ``A A^T ~ Wishart(df, I)`` (``A`` lower triangular, ``A_ii^2 ~
    chi2(df - i)``, standard normals below the diagonal), positive definite by
    construction whatever the scales of the dimensions.
    """

    arg_constraints = {"df": constraints.positive, "psi": constraints.positive_definite}
    support = covariance_matrix
    has_rsample = False

    def __init__(self, df, psi, validate_args=None):
        self.psi = psi
        D = psi.shape[-1]
        self.df = torch.as_tensor(df, dtype=psi.dtype, device=psi.device).expand(
            psi.shape[:-2])
        if not bool((self.df > D - 1).all()):
            raise ValueError(f"InverseWishart: df must exceed D - 1 = {D - 1} to be proper, "
                             f"got {self.df.min().item()}")
        super().__init__(psi.shape[:-2], psi.shape[-2:], validate_args=validate_args)

    def expand(self, batch_shape, _instance=None):
        batch_shape = torch.Size(batch_shape)
        return InverseWishart(self.df.expand(batch_shape),
                              self.psi.expand(*batch_shape, *self.event_shape),
                              validate_args=False)

    def log_prob(self, value):
        if self._validate_args:
            self._validate_sample(value)
        D = value.shape[-1]
        L = torch.linalg.cholesky(value)
        logdet = 2 * torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)
        c = torch.linalg.cholesky(self.psi)
        psi_logdet = 2 * torch.log(torch.diagonal(c, dim1=-2, dim2=-1)).sum(-1)
        # tr(Psi S^-1) = ||L^-1 C||_F^2 with Psi = C C^T.
        m = torch.linalg.solve_triangular(L, c.expand(*L.shape[:-2], D, D), upper=False)
        df = self.df
        return (0.5 * df * psi_logdet - 0.5 * df * D * math.log(2.0)
                - torch.mvlgamma(0.5 * df, D) - 0.5 * (df + D + 1) * logdet
                - 0.5 * (m ** 2).sum((-1, -2)))

    @torch.no_grad()
    def sample(self, sample_shape=()):
        D = self.event_shape[-1]
        shape = torch.Size(sample_shape) + self.batch_shape
        i = torch.arange(D, dtype=self.psi.dtype, device=self.psi.device)
        diag = torch.distributions.Chi2(self.df[..., None] - i).sample(sample_shape).sqrt()
        below = torch.randn(*shape, D, D, dtype=self.psi.dtype, device=self.psi.device)
        a = torch.tril(below, -1) + torch.diag_embed(diag)
        c = torch.linalg.cholesky(self.psi).expand(*shape, D, D)
        m = torch.linalg.solve_triangular(a, c.transpose(-1, -2), upper=False)
        return m.transpose(-1, -2) @ m

    @property
    def mean(self):
        D = self.event_shape[-1]
        return self.psi / (self.df - D - 1)[..., None, None]


class ZooPrior(NamedTuple):
    """The proper prior of one tHMM's Pyro program (see the module docstring).

    ``transition``, ``weight``: Dirichlet concentrations; ``mean_loc``, ``mean_scale`` (D,):
    the Normal on every state mean; ``psi`` (D, D), ``df``: the inverse-Wishart on every
    covariance."""

    transition: float
    weight: float
    mean_loc: torch.Tensor
    mean_scale: torch.Tensor
    psi: torch.Tensor
    df: float


def proper_df(nu: float, D: int) -> float:
    """The inverse-Wishart df of EM's covariance weight ``nu`` in D dimensions: ``nu - D -
    1`` where proper (``> D - 1``), else ``D + 2``."""
    df = float(nu) - D - 1
    return df if df > D - 1 else float(D + 2)


def zoo_prior(transition: float, weight: float, psi, nu: float, mean, std,
              mean_scale: float = 1.0) -> ZooPrior:
    """:class:`ZooPrior` from EM's prior (``transition``, ``weight``, ``psi`` (D, D), ``nu``)
    and the data's mean and standard deviation per dimension (D,)."""
    psi = torch.as_tensor(psi, dtype=torch.float64)
    mean = torch.as_tensor(mean, dtype=torch.float64, device=psi.device)
    std = torch.as_tensor(std, dtype=torch.float64, device=psi.device)
    if not float(mean_scale) > 0:
        raise ValueError(f"mean_scale must be > 0, got {mean_scale!r}")
    return ZooPrior(float(transition), float(weight), mean,
                    float(mean_scale) * 2 * std.clamp_min(1e-12), psi,
                    proper_df(nu, psi.shape[-1]))
