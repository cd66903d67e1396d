"""``none`` (f = 0, the plain tHMM) and ``linear`` (ridge regression, Wilson & Bobick)."""

from __future__ import annotations

import numpy as np
import torch
from sklearn.linear_model import Ridge

from ...ops import gaussian_condition
from .base import DependencyModel, state_array

__all__ = ["LinearDependency", "NoDependency"]


class NoDependency(DependencyModel):
    """``f(theta) = 0``: the parameterised model is the trained tHMM."""

    kind = "none"
    numpy_mean = True

    def _mean(self, theta, given):
        if isinstance(theta, np.ndarray):
            return np.zeros((theta.shape[0], self.n_f_))
        return theta.new_zeros(theta.shape[0], self.n_f_)


class LinearDependency(DependencyModel):
    """Ridge regression ``f = W z + b`` on standardised theta ``z`` (scikit-learn's
    ``Ridge``).

    Marginal queries replace the unknown components of theta by their conditional mean given
    the known ones under a Gaussian fit of the training theta, which is exact for a linear
    model.

    Parameters
    ----------
    alpha : float
        Ridge penalty (on standardised inputs).
    """

    kind = "linear"
    numpy_mean = True
    FITTED = DependencyModel.FITTED + ("mean_", "std_", "f_mean_", "coef_", "theta_cov_")
    ARRAYS = (("mean_", "mean"), ("std_", "std"), ("f_mean_", "f_mean"), ("coef_", "coef"),
              ("theta_cov_", "theta_cov"))

    def __init__(self, alpha: float = 1e-3):
        if alpha < 0:
            raise ValueError(f"alpha must be >= 0, got {alpha}")
        self.alpha = alpha

    def _fit(self, theta, f, groups):
        mean, std = theta.mean(0), theta.std(0)
        std[std < 1e-12] = 1.0
        z = (theta - mean) / std
        ridge = Ridge(alpha=float(self.alpha), solver="cholesky").fit(z, f)
        P = z.shape[1]
        self.mean_, self.std_ = self._tensor(mean), self._tensor(std)
        self.f_mean_ = self._tensor(ridge.intercept_)
        self.coef_ = self._tensor(np.reshape(ridge.coef_, (f.shape[1], P)).T)  # (P, M)
        # A Gaussian over theta for marginal queries.
        self.theta_cov_ = self._tensor(np.cov(theta.T, bias=True).reshape(P, P) +
                                       1e-6 * np.diag(std ** 2))

    def hyperparameters(self) -> dict:
        return {"alpha": float(self.alpha)}

    def _load_state(self, arrays, meta):
        P, M = self.n_theta_, self.n_f_
        for attr, key, shape in (("mean_", "mean", (P,)), ("std_", "std", (P,)),
                                 ("f_mean_", "f_mean", (M,)), ("coef_", "coef", (P, M)),
                                 ("theta_cov_", "theta_cov", (P, P))):
            setattr(self, attr, self._tensor(state_array(arrays, key, shape)))

    def _mean(self, theta, given):
        numpy = isinstance(theta, np.ndarray)
        if len(given) < self.n_theta_:
            theta = self._fill_unknown(theta, given, numpy)
        mean, std, f_mean, coef = (self._fitted(k, numpy)
                                   for k in ("mean_", "std_", "f_mean_", "coef_"))
        return f_mean + ((theta - mean) / std) @ coef

    def _fill_unknown(self, theta, given, numpy: bool = False):
        rest = [i for i in range(self.n_theta_) if i not in given]
        mean = self._fitted("mean_", numpy)
        if not given:
            fill = mean[rest][None].repeat(theta.shape[0], 0) if numpy else \
                mean[rest].expand(theta.shape[0], len(rest))
        else:
            cm, _, _ = gaussian_condition(mean[None], self._fitted("theta_cov_", numpy)[None],
                                          given, rest, theta[:, given], with_cov=False)
            fill = cm[:, 0]
        if numpy:
            out = theta.copy()
            out[:, rest] = fill
            return out
        idx = self._cached(("rest", tuple(given)), lambda: torch.as_tensor(
            rest, dtype=torch.long, device=self.device))
        return theta.index_copy(1, idx, fill)
