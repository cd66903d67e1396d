"""The environment posterior of a trained system: calibrated on held-out folds at training
time, stored with the model, used by ``describe(uncertainty=True)``.

Calibration (:func:`calibrate_env_posterior`): the demonstrations of every primitive are
split into ``folds`` folds (:data:`FOLDS`; a primitive with fewer demos: one fold per
demo); for each fold, the dependency models (shared or per primitive)
are refitted on the samples of f of the other folds (a cheap refit of only what the env
posterior depends on the demo through: the tHMMs lambda_bar, fitted on many demos, are
kept), and each held-out demo's env posterior is approximated by a Laplace approximation
(:func:`~phmm_pyro.infer.env_posterior.env_laplace`) under the refitted PHMM, with every
environment feature unknown (the joint posterior) and the words describe would choose
(:func:`describe_words`). Each
feature's temperature is the smallest whose 90 % intervals cover that feature's truth on
90 % of the held-out demos (:func:`~phmm_pyro.infer.env_posterior.choose_temperature`: a
feature's interval depends on its own temperature only).

NUTS samples a tempered likelihood ``p(x | env)^(1/tau)``: one scalar for all features, so
it cannot take per-feature temperatures; given several, it runs at the largest
(:func:`nuts_temperature`: every feature's interval at least as wide as its calibrated
one), and says so in ``"_temperature"``.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Mapping

import numpy as np

from ..errors import QueryError
from ..infer.env_posterior import (
    LEVEL,
    EnvCalibration,
    check_temperature,
    choose_temperature,
    env_laplace,
    laplace_marginals,
)
from ..infer.map import grid_points, score_env
from ..phmm import fit_dependency

__all__ = ["FOLDS", "MAX_PER_PRIMITIVE", "PAD", "calibrate_env_posterior",
           "calibration_from_pieces", "describe_words", "env_box", "fold_phmms", "held_out_pieces", "nuts_temperature", "posterior_summary",
           "with_env_calibration"]

FOLDS = 10
"""Folds of the calibration. Each held-out demo is scored under the dependency refitted
without its fold, so its errors are those of a model fitted on (folds - 1) / folds of the
data: with 3 folds (two thirds) the position and state parametrisations' temperatures came
out 1.6-2x those of 10 folds and varied up to 2x between random splits (coverage on new
demos up to 98 %); with 10 folds they varied at most 1.35x between splits, and the default
model's coverage was the same to +-1 point (docs/design.md, "Calibrating on enough demos"). A refit is cheap: the dependency alone."""

MAX_PER_PRIMITIVE = 25
"""Held-out demos scored per primitive by the calibration (all of them up to this many,
spread over the folds). A temperature is a 90 % quantile of the held-out errors, set by the
largest tenth of them, so it needs many: with 12 per primitive the coverage on new demos
was 94-96 % on average and up to 98 % (docs/design.md, "Calibrating on enough demos"). The
cost is one MAP and one Hessian each."""

PAD = 0.25
"""The prior box of an unknown feature: its training range widened by this fraction on
either side (what ``describe`` searches by default)."""


def env_box(env_ranges: Mapping, name: str, pad: float = PAD) -> tuple[float, float]:
    lo, hi = (float(v) for v in env_ranges.get(name, (0.0, 1.0)))
    if hi <= lo:  # one training value: a box of +-pad around it (of at least 1 unit)
        half = pad * max(abs(lo), 1.0)
        return lo - half, hi + half
    return lo - pad * (hi - lo), hi + pad * (hi - lo)


def fold_phmms(phmms: Mapping, keep: Mapping, sharing: str = "shared",
               holdout=()) -> dict:
    """Copies of the PHMMs with the dependency (and the pooled speed) refitted on the
    samples ``keep[name]`` (index arrays) of each primitive, as the library fitted them
    (``sharing``, ``holdout``); the originals are untouched."""
    first = next(iter(phmms.values()))
    out = {}
    for name, p in phmms.items():
        c = copy.copy(p)
        c.f_, c.theta_ = p.f_[keep[name]], p.theta_[keep[name]]
        c.f_range_ = None
        out[name] = c
    proto = first.dependency
    fit_dependency(out, lambda: copy.deepcopy(proto), sharing=sharing, holdout=holdout)
    return out


def _sequence(lib, d):
    z = lib.encoder.encode(d.t, d.pos)
    return np.column_stack([d.t, z.values])


def describe_words(phmm, sequence, candidates, env_fixed, low, high, n_grid: int = 9):
    """The word vector among ``candidates`` (the primitive's training sentences') that
    ``describe`` would pick for a motion with the environment unknown: the best likelihood
    over the candidates and a grid of env values (a slow demo is as well explained by
    "slow" as by a heavy mass; the posterior is calibrated for the words describe uses,
    not for the true ones)."""
    pts = grid_points(low, high, max(2, min(n_grid, int(4096 ** (1 / len(low))))))
    best = [score_env(phmm, sequence, w, env_fixed, pts).max() for w in candidates]
    return candidates[int(np.argmax(best))]


def held_out_pieces(system, dataset, folds: int = FOLDS,
                    max_per_primitive: int = MAX_PER_PRIMITIVE,
                    seed: int = 0) -> tuple[list, np.ndarray, int]:
    """The Laplace pieces of the held-out demos' env posteriors (module docstring):
    ``(pieces, truths (N, U), number of folds)``; every feature of the library unknown."""
    lib = system.library
    names = list(lib.env_names)
    rng = np.random.default_rng(seed)
    low = np.array([env_box(system.env_ranges, n)[0] for n in names])
    high = np.array([env_box(system.env_ranges, n)[1] for n in names])
    split, scored = {}, {}
    for name, p in lib.phmms.items():
        n = len(p.f_)
        order = rng.permutation(n)
        split[name] = np.array_split(order, max(1, min(folds, n)))
        # the demos scored: max_per_primitive of them, taken from the folds in turn
        turns = sorted((i, c, int(j)) for c, part in enumerate(split[name])
                       for i, j in enumerate(part))
        scored[name] = {j for _, _, j in turns[:max_per_primitive]}
    k = max(len(s) for s in split.values())
    candidates = {n: np.unique(p.theta_[:, :len(lib.vocabulary)], axis=0)
                  for n, p in lib.phmms.items()}
    pieces, truths = [], []
    nan_env = np.full(len(names), np.nan)
    for fold in range(k):
        out = {n: [int(j) for j in split[n][fold]] if fold < len(split[n]) else []
               for n in lib.phmms}
        held = {n: [j for j in out[n] if j in scored[n]] for n in lib.phmms}
        if not any(held.values()):
            continue
        keep = {n: np.setdiff1d(np.arange(len(p.f_)), out[n]) for n, p in lib.phmms.items()}
        if any(len(v) < 2 for v in keep.values()):
            keep = {n: (v if len(v) >= 2 else np.arange(len(lib.phmms[n].f_)))
                    for n, v in keep.items()}
        refit = fold_phmms(lib.phmms, keep, lib.sharing, lib.holdout)
        for name in lib.phmms:
            demos = dataset.by_primitive(name)
            for j in held[name]:
                d = demos[j]
                seq = _sequence(lib, d)
                words = describe_words(refit[name], seq, candidates[name], nan_env, low, high)
                lap = env_laplace(refit[name], seq, words, nan_env, low, high)
                pieces.append(lap)
                truths.append([float(d.env[e]) for e in names])
    return pieces, np.array(truths, dtype=np.float64).reshape(len(pieces), len(names)), int(k)


def calibrate_env_posterior(system, dataset, folds: int = FOLDS,
                            max_per_primitive: int = MAX_PER_PRIMITIVE,
                            seed: int = 0, level: float = LEVEL) -> EnvCalibration | None:
    """The likelihood temperature of each feature of the env posterior, calibrated on
    held-out folds (module docstring); None when the model has no environment feature.

    ``max_per_primitive``: held-out demos scored per primitive (spread over the folds; the
    cost is one MAP and one Hessian each)."""
    names = list(system.library.env_names)
    if not names:
        return None
    t0 = time.perf_counter()
    pieces, truths, k = held_out_pieces(system, dataset, folds, max_per_primitive, seed)
    return calibration_from_pieces(names, pieces, truths, k, level,
                                   time.perf_counter() - t0)


def calibration_from_pieces(names, pieces, truths, folds: int, level: float = LEVEL,
                            seconds: float = 0.0) -> EnvCalibration:
    """The :class:`EnvCalibration` of features ``names`` from held-out ``pieces`` and their
    ``truths``: per feature the temperature of
    :func:`~phmm_pyro.infer.env_posterior.choose_temperature`, its coverage and mean width."""
    t0 = time.perf_counter()
    tau, cov, wid = choose_temperature(pieces, truths, level)

    def per(values):
        return dict(zip(names, map(float, values), strict=True))

    return EnvCalibration(per(tau), "laplace", level, list(names), int(folds), len(pieces),
                          per(cov), per(wid), seconds + time.perf_counter() - t0)


def with_env_calibration(system, dataset, calibrate=True):
    """``system`` with ``env_posterior`` set by :func:`calibrate_env_posterior` on the
    ``dataset`` it was fitted on. ``calibrate``: True (``phmm-train``'s default), False
    (``MotionLanguageSystem.fit``'s default: none, and ``describe(uncertainty=True)`` then
    needs ``temperature=``) or a mapping of :func:`calibrate_env_posterior`'s keyword
    arguments (``folds``, ``max_per_primitive``, ``seed``, ``level``)."""
    if calibrate is not False:
        kw = dict(calibrate) if isinstance(calibrate, Mapping) else {}
        system.env_posterior = calibrate_env_posterior(system, dataset, **kw)
    return system


def nuts_temperature(temperatures) -> float:
    """The one temperature NUTS's tempered likelihood runs at for per-feature
    ``temperatures``: the largest (no feature's interval narrower than calibrated)."""
    return float(np.max(temperatures))


def _temperatures(names, calibration, temperature) -> np.ndarray:
    """Per unknown feature: ``temperature`` (one number, or feature -> number) or the
    calibration's."""
    if temperature is None:
        if calibration is None:
            raise QueryError("uncertainty=True needs a calibrated environment posterior, "
                             "and this model has none (trained with env_calibration=false "
                             "or by an older version): retrain, or pass temperature=")
        try:
            return calibration.temperatures(names)
        except ValueError as e:
            raise QueryError(str(e)) from None
    if isinstance(temperature, Mapping):
        missing = [n for n in names if n not in temperature]
        if missing:
            raise QueryError(f"temperature: no value for the unknown feature(s) {missing}")
        temperature = [temperature[n] for n in names]
    try:
        return check_temperature(temperature, len(names))
    except ValueError as e:
        raise QueryError(str(e)) from None


def posterior_summary(phmm, sequence, theta_words, env_names, env, unknown, start,
                      calibration, is_map: bool = True, method: str | None = None,
                      level: float | None = None, temperature=None,
                      num_samples: int = 100, seed: int = 0) -> dict:
    """The env posterior of one motion: feature -> ``{"map", "mean", "low", "high"}`` plus
    ``"_method"``, ``"_temperature"`` (feature -> the temperature used) and ``"_level"``.

    ``start``: the MAP (feature -> value; ``is_map=False``: not one, the MAP is then
    :func:`~phmm_pyro.infer.map.env_map`'s from the box's middle). Laplace (the calibrated
    method) or NUTS (``method="nuts"``, ``num_samples`` draws after as many warm-up steps,
    at :func:`nuts_temperature`), at the stored per-feature temperatures unless
    ``temperature`` (one number, or feature -> number) is given."""
    from ..infer.mcmc import env_posterior_nuts

    names = [n for n in env_names if n not in env]
    if not names:
        raise QueryError("uncertainty=True: every environment feature is given, none is "
                         "unknown (leave one out of env to get its posterior)")
    tau = _temperatures(names, calibration, temperature)
    method = method or (calibration.method if calibration is not None else "laplace")
    level = level or (calibration.level if calibration is not None else LEVEL)
    fixed = np.array([float(env[n]) if n in env else np.nan for n in env_names])
    low = np.array([float(np.min(unknown[n])) for n in names])
    high = np.array([float(np.max(unknown[n])) for n in names])
    lap = env_laplace(phmm, sequence, theta_words, fixed, low, high,
                      [float(start[n]) for n in names] if is_map else None)
    if method == "nuts":
        tau = np.full(len(names), nuts_temperature(tau))
        s = env_posterior_nuts(phmm, sequence, theta_words, low, high,
                               num_samples=num_samples, warmup_steps=num_samples, seed=seed,
                               init=np.clip(lap.map, low + 1e-6 * (high - low),
                                            high - 1e-6 * (high - low)),
                               temperature=float(tau[0]), env_fixed=fixed)
        a = (1 - level) / 2
        rows = [(float(lap.map[i]), float(s[:, i].mean()), float(np.quantile(s[:, i], a)),
                 float(np.quantile(s[:, i], 1 - a))) for i in range(len(names))]
    elif method == "laplace":
        rows = laplace_marginals(lap, tau, level)
    else:
        raise QueryError(f"method={method!r}: expected 'laplace' or 'nuts'")
    out = {n: dict(zip(("map", "mean", "low", "high"), r, strict=True))
           for n, r in zip(names, rows, strict=True)}
    out["_method"], out["_level"] = method, level
    out["_temperature"] = dict(zip(names, map(float, tau), strict=True))
    return out
