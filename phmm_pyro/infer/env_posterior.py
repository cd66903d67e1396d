"""The posterior of a motion's unknown environment features under a PHMM: a tempered
Laplace approximation, truncated to the prior box, and its calibration.

The tHMM treats the samples of a motion as independent given the states, so its likelihood
in env is far more peaked than the spread of env across demonstrations warrants (untempered
90 % intervals of the box size covered 3 of 9 held-out demos). The posterior used here is
the power posterior ``p(env | x) ~ p(x | env)^(1/tau) U(env; low, high)``, approximated at
its MAP (:func:`zoom_map` or :func:`~phmm_pyro.infer.map.env_map`) by a normal with covariance
``tau * (-H)^-1`` (``H`` the Hessian of the log-likelihood there, by differences of its
values in one batched pass),
each feature's marginal truncated to its prior range. The temperature ``tau`` is chosen on
demonstrations held out of the fit (:func:`choose_temperature`; the library-level refit is
:func:`phmm_pyro.system.uncertainty.calibrate_env_posterior`) and stored with the model as
an :class:`EnvCalibration`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np
from scipy.special import ndtr, ndtri

from .map import grid_points, score_env

__all__ = ["METHODS", "EnvCalibration", "EnvLaplace", "choose_temperature", "coverage",
           "env_laplace", "laplace_marginals", "truncated_normal", "value_hessian",
           "zoom_map"]

METHODS = ("laplace", "nuts")
LEVEL = 0.9


@dataclass(frozen=True)
class EnvLaplace:
    """The untempered pieces of the Laplace approximation of one motion's env posterior
    (they do not depend on the temperature): the MAP (U,), the log-likelihood there, the
    Hessian (U, U) of the log-likelihood at the MAP, and the prior box."""

    map: np.ndarray
    log_likelihood: float
    hessian: np.ndarray
    low: np.ndarray
    high: np.ndarray


def zoom_map(phmm, sequence, theta_words, env_fixed, low, high, n_grid: int = 9,
             n_local: int = 5, rel_tol: float = 1e-3, max_iter: int = 30):
    """The MAP (U,) of the env in the box and the log-likelihood there by a deterministic
    batched search: the best of an ``n_grid``-per-feature grid, then local
    ``n_local``-per-feature grids around the best point, their spacing halved whenever the
    best stays inside (moved otherwise), down to ``rel_tol`` of each range. Each step is one
    batched pass of the fast scoring (no gradients): several times faster than L-BFGS with
    autograd gradients on CPU, and the same maximum (the tests compare them)."""
    width = high - low
    pts = grid_points(low, high, max(2, min(n_grid, int(4096 ** (1 / len(low))))))
    ll = score_env(phmm, sequence, theta_words, env_fixed, pts)
    k = int(np.argmax(ll))
    best, best_ll = pts[k], float(ll[k])
    h = width / (max(n_grid, 2) - 1) / 2
    half = (n_local - 1) // 2
    for _ in range(max_iter):
        if (h < rel_tol * width).all():
            break
        pts = np.clip(best + grid_points(-half * h, half * h, n_local), low, high)
        ll = score_env(phmm, sequence, theta_words, env_fixed, pts)
        k = int(np.argmax(ll))
        if ll[k] > best_ll:
            moved = not np.allclose(pts[k], best)
            best, best_ll = pts[k], float(ll[k])
            edge = np.abs(best - pts.mean(0)) >= half * h * (1 - 1e-9)
            if moved and edge.any():
                continue  # the maximum lies further out: same spacing around the new best
        h = h / 2
    return best, best_ll


def value_hessian(phmm, sequence, theta_words, env_fixed, at, step) -> np.ndarray:
    """The Hessian (U, U) of the log-likelihood at ``at`` by central differences of its
    values (steps ``step`` (U,)), every stencil point in one batched pass."""
    U = len(at)
    offsets = [np.zeros(U)]
    for i in range(U):
        for s in (1, -1):
            e = np.zeros(U)
            e[i] = s * step[i]
            offsets.append(e)
    for i in range(U):
        for j in range(i + 1, U):
            for si, sj in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
                e = np.zeros(U)
                e[i], e[j] = si * step[i], sj * step[j]
                offsets.append(e)
    ll = score_env(phmm, sequence, theta_words, env_fixed, at + np.array(offsets))
    H = np.zeros((U, U))
    f0 = ll[0]
    for i in range(U):
        H[i, i] = (ll[1 + 2 * i] - 2 * f0 + ll[2 + 2 * i]) / step[i] ** 2
    k = 1 + 2 * U
    for i in range(U):
        for j in range(i + 1, U):
            pp, pm, mp, mm = ll[k:k + 4]
            H[i, j] = H[j, i] = (pp - pm - mp + mm) / (4 * step[i] * step[j])
            k += 4
    return H


def env_laplace(phmm, sequence, theta_words, env_fixed, low, high, at=None,
                rel_step: float = 1e-3) -> EnvLaplace:
    """The Laplace pieces of one motion's env posterior: the MAP ``at`` (default
    :func:`zoom_map`; e.g. :func:`~phmm_pyro.infer.map.env_map`'s) and the Hessian of the
    log-likelihood there by central differences of its values (step ``rel_step`` of each
    feature's range, :func:`value_hessian`)."""
    low = np.ravel(np.asarray(low, dtype=np.float64))
    high = np.ravel(np.asarray(high, dtype=np.float64))
    if not (np.isfinite(low).all() and np.isfinite(high).all() and (high > low).all()):
        raise ValueError(f"need a finite box with high > low, got [{low}, {high}]")
    if at is None:
        m, ll = zoom_map(phmm, sequence, theta_words, env_fixed, low, high)
    else:
        m = np.clip(np.ravel(np.asarray(at, dtype=np.float64)), low, high)
        ll = float(score_env(phmm, sequence, theta_words, env_fixed, m[None])[0])
    H = value_hessian(phmm, sequence, theta_words, env_fixed, m, rel_step * (high - low))
    if not np.isfinite(H).all():
        H = np.zeros_like(H)  # no usable curvature: the prior box decides
    return EnvLaplace(m, float(ll), H, low, high)


def laplace_marginals(lap: EnvLaplace, temperature: float = 1.0, level: float = LEVEL):
    """Per feature ``(map, mean, low, high)``: the central ``level`` interval and mean of
    the marginal of ``N(map, temperature * (-H)^-1)`` truncated to the feature's prior range.

    Directions in which the log-likelihood is not concave (a MAP on the edge of the box,
    a flat likelihood) get the curvature that spreads the posterior over the range (the
    eigenvalues of ``-H``, in units of the features' ranges, are floored at 1: a standard
    deviation of at most one range, times ``sqrt(temperature)``): no NaN, and every value
    inside the box."""
    if not temperature > 0 or not np.isfinite(temperature):
        raise ValueError(f"temperature must be finite and > 0, got {temperature!r}")
    width = lap.high - lap.low
    # precision in units of each feature's range, floored, then back
    scaled = -lap.hessian * np.outer(width, width)
    w, v = np.linalg.eigh(scaled)
    w = np.maximum(w, 1.0)
    cov = temperature * (v / w) @ v.T * np.outer(width, width)
    sd = np.sqrt(np.clip(np.diag(cov), 1e-300, None))
    return [(float(lap.map[i]), *truncated_normal(lap.map[i], sd[i], lap.low[i],
                                                  lap.high[i], level))
            for i in range(len(lap.map))]


def truncated_normal(mu, sd, low, high, level: float = LEVEL) -> tuple[float, float, float]:
    """``(mean, lower, upper)`` of ``N(mu, sd^2)`` truncated to [low, high] (mu inside):
    the mean and the central ``level`` interval, computed in the lower tail (the
    distribution is mirrored when mu's standardised bounds lie in the upper one)."""
    a, b = (low - mu) / sd, (high - mu) / sd
    flip = a + b > 0
    if flip:
        a, b = -b, -a
    pa, pb = ndtr(a), ndtr(b)
    z = pb - pa
    if not z > 1e-300:  # the whole mass at mu, to round-off
        return float(mu), float(mu), float(mu)
    q = ndtri(pa + z * np.array([(1 - level) / 2, (1 + level) / 2]))
    m = (np.exp(-a * a / 2) - np.exp(-b * b / 2)) / np.sqrt(2 * np.pi) / z
    if flip:
        q, m = -q[::-1], -m
    lo, hi = np.clip(mu + sd * q, low, high)
    mean = float(np.clip(mu + sd * m, low, high))
    if not np.isfinite([mean, lo, hi]).all():
        return float(mu), float(mu), float(mu)
    return mean, float(lo), float(hi)


def coverage(pieces, truths, temperature: float, level: float = LEVEL):
    """``(covered (N, U) bool, width (N, U))`` of the tempered Laplace intervals of motions
    ``pieces`` (EnvLaplace) with true env ``truths`` (N, U)."""
    truths = np.asarray(truths, dtype=np.float64).reshape(len(pieces), -1)
    cov, wid = np.zeros(truths.shape, bool), np.zeros(truths.shape)
    for n, lap in enumerate(pieces):
        for i, (_, _, lo, hi) in enumerate(laplace_marginals(lap, temperature, level)):
            cov[n, i] = lo <= truths[n, i] <= hi
            wid[n, i] = hi - lo
    return cov, wid


TEMPERATURES = tuple(float(t) for t in np.logspace(0, 4, 49))


def choose_temperature(pieces, truths, level: float = LEVEL, temperatures=TEMPERATURES):
    """The smallest temperature whose ``level`` intervals cover the truth of at least
    ``level`` of the held-out motions, feature by feature (the least covered feature
    decides); the largest given if none does. Returns ``(temperature, coverage (U,), mean
    width (U,))`` at it."""
    if not len(pieces):
        raise ValueError("no held-out motion to calibrate the temperature on")
    for tau in temperatures:
        cov, wid = coverage(pieces, truths, tau, level)
        if cov.mean(0).min() >= level:
            break
    return float(tau), cov.mean(0), wid.mean(0)


@dataclass(frozen=True)
class EnvCalibration:
    """A model's calibrated environment posterior, as stored in the model file.

    ``temperature``: the likelihood temperature tau (finite, > 0); ``method``: how
    ``describe(uncertainty=True)`` computes the posterior (``laplace``); ``level`` the
    interval's; ``features`` the continuous environment features it was calibrated for
    (jointly); ``folds``, ``n_demos``: the held-out folds and how many held-out motions;
    ``coverage`` and ``mean_width``: per feature, on those motions at ``temperature``;
    ``seconds``: the calibration's cost at training time."""

    temperature: float
    method: str = "laplace"
    level: float = LEVEL
    features: list = field(default_factory=list)
    folds: int = 0
    n_demos: int = 0
    coverage: dict = field(default_factory=dict)
    mean_width: dict = field(default_factory=dict)
    seconds: float = 0.0

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d) -> EnvCalibration:
        """From :meth:`to_dict`, checked: ``ValueError`` naming the entry otherwise."""
        if not isinstance(d, dict):
            raise ValueError(f"env_posterior: expected a mapping, got {type(d).__name__}")
        unknown = set(d) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(f"env_posterior: unknown entries {sorted(unknown)}")
        t = d.get("temperature")
        if isinstance(t, bool) or not isinstance(t, int | float) or not np.isfinite(t) \
                or t <= 0:
            raise ValueError(f"env_posterior: temperature must be a finite number > 0, "
                             f"got {t!r}")
        if d.get("method", "laplace") not in METHODS:
            raise ValueError(f"env_posterior: method {d.get('method')!r} is not one of "
                             f"{list(METHODS)}")
        lev = d.get("level", LEVEL)
        if isinstance(lev, bool) or not isinstance(lev, int | float) or not 0 < lev < 1:
            raise ValueError(f"env_posterior: level must be in (0, 1), got {lev!r}")
        return cls(**{**d, "temperature": float(t), "level": float(lev)})
