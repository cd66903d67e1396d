"""The pooled speed model of the ``effects`` parametrisation (``speed="pooled"``).

The log speed gain of every primitive is one linear effect of theta's modifiers shared by
the training primitives, with partially pooled intercepts (fitted by
:func:`phmm_pyro.models.phmm.fit_pooled_speed`); at a query it replaces the dependency's
log speed gain while the dependency keeps the log path-length ratio (log duration ratio +
log speed gain). Here: the within-primitive slopes (a ridge solve) and the map
applied at a query.
"""

from __future__ import annotations

import numpy as np
from sklearn.linear_model import Ridge

from ..arrays import cat, namespace

__all__ = ["pooled_speed", "within_primitive_slopes"]


def within_primitive_slopes(X: np.ndarray, y: np.ndarray, ridge: float = 1e-3):
    """Slopes ``beta`` (P,) of ``y ~ X beta`` on within-primitive centred samples X (S, P),
    y (S,), over the columns that vary (the modifiers; the others get 0), with a ridge
    ``ridge`` relative to each column's sum of squares:
    ``(X'X + ridge diag(X'X)) beta = X'y``. Returns ``(beta, modifier indices)``."""
    mods = np.flatnonzero(X.std(0) > 1e-12)
    coef = np.zeros(X.shape[1])
    if mods.size:
        scale = np.sqrt((X[:, mods] ** 2).sum(0))
        fit = Ridge(alpha=float(ridge), fit_intercept=False, solver="cholesky").fit(
            X[:, mods] / scale, y)
        coef[mods] = fit.coef_ / scale
    if not np.isfinite(coef).all():
        raise FloatingPointError("the pooled speed model has non-finite coefficients")
    return coef, mods


def pooled_speed(f, theta, coef, centre, intercept, known=None):
    """f (Q, M) with its log speed gain (column 1) replaced by
    ``intercept + (theta - centre) . coef`` and its log path-length ratio (columns 0 + 1)
    kept. ``known`` (P,) bool: theta's known components (the others sit at ``centre``,
    no effect); None: all known. Torch or NumPy (:mod:`phmm_pyro.parametrisation.arrays`)."""
    xp = namespace(f)
    q = theta if known is None else xp.where(known, theta, centre)
    gain = intercept + (q - centre) @ coef  # (Q,)
    length = f[:, 0] + f[:, 1]
    return cat([(length - gain)[:, None], gain[:, None], f[:, 2:]], 1)
