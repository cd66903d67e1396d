"""The posterior of a motion's unknown environment features under a PHMM: a tempered
Laplace approximation, truncated to the prior box, and its calibration.

The tHMM treats the samples of a motion as independent given the states, so its likelihood
in env is far more peaked than the spread of env across demonstrations warrants (untempered
90 % intervals of the box size covered 3 of 9 held-out demos). The posterior used here is a
normal at the MAP (:func:`~phmm_pyro.infer.map.env_map` or :func:`newton_map`) with
covariance ``T^(1/2) (-H)^-1 T^(1/2)``: ``H`` the Hessian of the log-likelihood there (by
differences of its values in one batched pass), ``T = diag(tau_k)`` one likelihood
temperature per feature (each marginal variance scaled by its own tau_k, the correlation
kept; one feature, or equal taus, is the power posterior
``p(x | env)^(1/tau) U(env; low, high)``'s Laplace approximation), each feature's marginal
truncated to its prior range. Feature k's interval depends on tau_k alone, so the taus are
chosen feature by feature on demonstrations held out of the fit (:func:`choose_temperature`;
the library-level refit is :func:`phmm_pyro.system.uncertainty.calibrate_env_posterior`) and
stored with the model as an :class:`EnvCalibration`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np
from scipy.special import ndtr, ndtri

from .map import grid_points, score_env

__all__ = ["METHODS", "EnvCalibration", "EnvLaplace", "check_temperature", "choose_temperature",
           "coverage", "env_laplace", "laplace_marginals", "newton_map", "truncated_normal",
           "value_hessian"]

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


def _stencil(U, step):
    """Offsets (1 + 2U + 2U(U-1), U): the centre, +-step along each axis, and the four
    diagonal points of each pair of axes."""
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
    return np.array(offsets)


def _derivatives(ll, step):
    """Value, gradient (U,) and Hessian (U, U) from the log-likelihoods ``ll`` at
    :func:`_stencil`'s points (central differences)."""
    U = len(step)
    f0, g, H = ll[0], np.zeros(U), np.zeros((U, U))
    for i in range(U):
        fp, fm = ll[1 + 2 * i], ll[2 + 2 * i]
        g[i] = (fp - fm) / (2 * step[i])
        H[i, i] = (fp - 2 * f0 + fm) / step[i] ** 2
    k = 1 + 2 * U
    for i in range(U):
        for j in range(i + 1, U):
            pp, pm, mp, mm = ll[k:k + 4]
            H[i, j] = H[j, i] = (pp - pm - mp + mm) / (4 * step[i] * step[j])
            k += 4
    return float(f0), g, H


def value_hessian(phmm, sequence, theta_words, env_fixed, at, step) -> np.ndarray:
    """The Hessian (U, U) of the log-likelihood at ``at`` by central differences of its
    values (steps ``step`` (U,)), every stencil point in one batched pass."""
    ll = score_env(phmm, sequence, theta_words, env_fixed, at + _stencil(len(at), step))
    return _derivatives(ll, step)[2]


def newton_map(phmm, sequence, theta_words, env_fixed, low, high, n_grid: int = 9,
               rel_step: float = 1e-3, rel_tol: float = 1e-4, max_iter: int = 30):
    """The MAP (U,) of env in the box, the log-likelihood there and its Hessian, by a
    deterministic batched search: the best point of an ``n_grid``-per-feature grid, then
    trust-region Newton steps on central differences of values (each step one batched
    pass of the fast scoring: no gradients, a few times cheaper on CPU than
    :func:`~phmm_pyro.infer.map.env_map`'s L-BFGS with autograd gradients, and the same
    maximum: tested), bounded to the box, until a step is below ``rel_tol`` of the range."""
    width = high - low
    step = rel_step * width
    U = len(low)
    n = max(2, min(n_grid, int(4096 ** (1 / U))))
    pts = grid_points(low, high, n)
    ll = score_env(phmm, sequence, theta_words, env_fixed, pts)
    x = pts[int(np.argmax(ll))]
    radius = 1.0 / (n - 1)  # in units of the ranges
    stencil = _stencil(U, step)
    f, g, H = _derivatives(score_env(phmm, sequence, theta_words, env_fixed, x + stencil),
                           step)
    for _ in range(max_iter):
        gs, Hs = g * width, H * np.outer(width, width)  # in units of the ranges
        # features held at a bound by a gradient pointing out of the box stay there
        free = ~(((x <= low) & (g < 0)) | ((x >= high) & (g > 0)))
        d = np.zeros(U)
        if not free.any():
            break
        w, v = np.linalg.eigh(-Hs[np.ix_(free, free)])
        if (w > 0).all():  # Newton on a concave patch
            d[free] = v @ ((v.T @ gs[free]) / w)
        else:  # ascent along the gradient where it is not concave
            d[free] = gs[free] / max(np.linalg.norm(gs[free]), 1e-300) * radius
        norm = np.linalg.norm(d)
        if norm > radius:
            d = d * (radius / norm)
        new = np.clip(x + d * width, low, high)
        if (np.abs(new - x) < rel_tol * width).all():
            break
        f2, g2, H2 = _derivatives(score_env(phmm, sequence, theta_words, env_fixed,
                                            new + stencil), step)
        if f2 > f:
            x, f, g, H = new, f2, g2, H2
            radius = min(radius * 2, 1.0)
        else:
            radius /= 4
            if radius < rel_tol:
                break
    return x, f, H


def env_laplace(phmm, sequence, theta_words, env_fixed, low, high, at=None,
                rel_step: float = 1e-3) -> EnvLaplace:
    """The Laplace pieces of one motion's env posterior: the MAP ``at`` (e.g.
    :func:`~phmm_pyro.infer.map.env_map`'s, the grid-seeded L-BFGS that ``describe``
    refines by; default :func:`newton_map`'s, the same maximum, cheaper) and the Hessian of
    the log-likelihood there by central differences of its values (step ``rel_step`` of
    each feature's range, :func:`value_hessian`)."""
    low = np.ravel(np.asarray(low, dtype=np.float64))
    high = np.ravel(np.asarray(high, dtype=np.float64))
    if not (np.isfinite(low).all() and np.isfinite(high).all() and (high > low).all()):
        raise ValueError(f"need a finite box with high > low, got [{low}, {high}]")
    if at is None:
        m, ll, H = newton_map(phmm, sequence, theta_words, env_fixed, low, high,
                              rel_step=rel_step)
    else:
        m = np.clip(np.ravel(np.asarray(at, dtype=np.float64)), low, high)
        ll = float(score_env(phmm, sequence, theta_words, env_fixed, m[None])[0])
        H = value_hessian(phmm, sequence, theta_words, env_fixed, m, rel_step * (high - low))
    if not np.isfinite(H).all():
        H = np.zeros_like(H)  # no usable curvature: the prior box decides
    return EnvLaplace(m, float(ll), H, low, high)


def check_temperature(temperature, n: int) -> np.ndarray:
    """The temperatures (n,) of ``temperature``: one number for every feature or one per
    feature, each finite and > 0 (``ValueError`` naming the value otherwise)."""
    t = np.asarray(temperature, dtype=np.float64)
    if t.ndim == 0:
        t = np.full(n, float(t))
    if t.shape != (n,) or not (np.isfinite(t).all() and (t > 0).all()):
        raise ValueError(f"temperature must be finite and > 0, one number or one per feature "
                         f"({n}), got {temperature!r}")
    return t


def laplace_marginals(lap: EnvLaplace, temperature=1.0, level: float = LEVEL):
    """Per feature ``(map, mean, low, high)``: the central ``level`` interval and mean of
    the marginal of ``N(map, T^(1/2) (-H)^-1 T^(1/2))`` truncated to the feature's prior
    range, ``T = diag(temperature)`` (one number: the same for every feature; or one per
    feature, :func:`check_temperature`): feature k's marginal variance is tau_k times the
    untempered one, whatever the other taus.

    Directions in which the log-likelihood is not concave (a MAP on the edge of the box,
    a flat likelihood) get the curvature that spreads the posterior over the range (the
    eigenvalues of ``-H``, in units of the features' ranges, are floored at 1: a standard
    deviation of at most one range, times ``sqrt(tau_k)``): no NaN, and every value
    inside the box."""
    tau = check_temperature(temperature, len(lap.map))
    width = lap.high - lap.low
    # precision in units of each feature's range, floored, then back
    scaled = -lap.hessian * np.outer(width, width)
    w, v = np.linalg.eigh(scaled)
    w = np.maximum(w, 1.0)
    cov = (v / w) @ v.T * np.outer(width, width)
    sd = np.sqrt(tau * np.clip(np.diag(cov), 1e-300, None))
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


def coverage(pieces, truths, temperature, level: float = LEVEL):
    """``(covered (N, U) bool, width (N, U))`` of the tempered Laplace intervals of motions
    ``pieces`` (EnvLaplace) with true env ``truths`` (N, U), at ``temperature`` (one number
    or one per feature)."""
    truths = np.asarray(truths, dtype=np.float64).reshape(len(pieces), -1)
    cov, wid = np.zeros(truths.shape, bool), np.zeros(truths.shape)
    for n, lap in enumerate(pieces):
        for i, (_, _, lo, hi) in enumerate(laplace_marginals(lap, temperature, level)):
            cov[n, i] = lo <= truths[n, i] <= hi
            wid[n, i] = hi - lo
    return cov, wid


TEMPERATURES = tuple(float(t) for t in np.logspace(0, 4, 49))


def choose_temperature(pieces, truths, level: float = LEVEL, temperatures=TEMPERATURES,
                       rel_tol: float = 0.01):
    """Per feature, the smallest temperature whose ``level`` intervals cover that feature's
    truth on at least ``level`` of the held-out motions: the first of the grid
    ``temperatures`` that does, refined by bisection in log tau between it and the grid
    point below until the two are within ``rel_tol`` (the grid's own step, 21 %, put the
    choice up to a tenth of a standard deviation above the smallest; the largest given if
    none covers, the first if it already does). Feature k's interval depends on tau_k
    alone (:func:`laplace_marginals`), so every feature is searched at once and the search
    is exact. Returns ``(temperature (U,), coverage (U,), mean width (U,))``, the last two
    at it."""
    if not len(pieces):
        raise ValueError("no held-out motion to calibrate the temperature on")
    temps = np.asarray(temperatures, dtype=np.float64)
    U = len(pieces[0].map)
    first = np.full(U, len(temps) - 1)  # per feature, the first grid point that covers
    todo = np.ones(U, bool)
    for i, t in enumerate(temps):
        hit = todo & (coverage(pieces, truths, t, level)[0].mean(0) >= level)
        first[hit], todo = i, todo & ~hit
        if not todo.any():
            break
    hi = temps[first]
    # bisect where a grid point below does not cover; elsewhere lo = hi stays put
    lo = np.where((first > 0) & ~todo, temps[np.maximum(first - 1, 0)], hi)
    while (hi / lo).max() > 1 + rel_tol:
        mid = np.sqrt(lo * hi)
        ok = coverage(pieces, truths, mid, level)[0].mean(0) >= level
        hi, lo = np.where(ok, mid, hi), np.where(ok, lo, mid)
    cov, wid = coverage(pieces, truths, hi, level)
    return hi, cov.mean(0), wid.mean(0)


def _temperature_entry(t, features) -> dict:
    """The stored temperature as feature -> tau: a mapping (this version's files), or one
    number (files before per-feature calibration: the same tau for every feature)."""
    def number(v):
        return not isinstance(v, bool) and isinstance(v, int | float) and np.isfinite(v) \
            and v > 0

    if isinstance(t, dict):
        if set(t) != set(features):
            raise ValueError(f"env_posterior: temperature is for features {sorted(t)}, the "
                             f"calibration for {list(features)}")
        bad = {k: v for k, v in t.items() if not number(v)}
        if bad:
            raise ValueError(f"env_posterior: temperature must be a finite number > 0 per "
                             f"feature, got {bad}")
        return {f: float(t[f]) for f in features}
    if not number(t):
        raise ValueError(f"env_posterior: temperature must be a finite number > 0, got {t!r}")
    return {f: float(t) for f in features}


@dataclass(frozen=True)
class EnvCalibration:
    """A model's calibrated environment posterior, as stored in the model file.

    ``temperature``: feature -> its likelihood temperature tau_k (finite, > 0; one number
    given is the same for every feature, as files written before per-feature calibration
    store it); ``method``: how ``describe(uncertainty=True)`` computes the posterior
    (``laplace``); ``level`` the interval's; ``features`` the continuous environment
    features it was calibrated for (all unknown together); ``folds``, ``n_demos``: the
    held-out folds and how many held-out motions; ``coverage`` and ``mean_width``: per
    feature, on those motions at its temperature; ``seconds``: the calibration's cost at
    training time."""

    temperature: dict
    method: str = "laplace"
    level: float = LEVEL
    features: list = field(default_factory=list)
    folds: int = 0
    n_demos: int = 0
    coverage: dict = field(default_factory=dict)
    mean_width: dict = field(default_factory=dict)
    seconds: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "temperature",
                           _temperature_entry(self.temperature, list(self.features)))

    def temperatures(self, names) -> np.ndarray:
        """The temperatures (len(names),) of the features ``names`` (``ValueError`` for a
        feature it was not calibrated for)."""
        missing = [n for n in names if n not in self.temperature]
        if missing:
            raise ValueError(f"env_posterior: no temperature calibrated for {missing} (only "
                             f"for {list(self.temperature)})")
        return np.array([self.temperature[n] for n in names], dtype=np.float64)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d) -> EnvCalibration:
        """From :meth:`to_dict` (or an older file's, with one temperature), checked:
        ``ValueError`` naming the entry otherwise."""
        if not isinstance(d, dict):
            raise ValueError(f"env_posterior: expected a mapping, got {type(d).__name__}")
        unknown = set(d) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(f"env_posterior: unknown entries {sorted(unknown)}")
        if "temperature" not in d:
            raise ValueError("env_posterior: no temperature")
        features = d.get("features", [])
        if not isinstance(features, list) or not features \
                or not all(isinstance(f, str) for f in features):
            raise ValueError(f"env_posterior: features must be a non-empty list of names, got "
                             f"{features!r}")
        if d.get("method", "laplace") not in METHODS:
            raise ValueError(f"env_posterior: method {d.get('method')!r} is not one of "
                             f"{list(METHODS)}")
        lev = d.get("level", LEVEL)
        if isinstance(lev, bool) or not isinstance(lev, int | float) or not 0 < lev < 1:
            raise ValueError(f"env_posterior: level must be in (0, 1), got {lev!r}")
        return cls(**{**d, "level": float(lev)})
