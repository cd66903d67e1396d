"""What a loaded model must mean: probabilities, covariances, matching primitive names.

The checks run on a rebuilt system (anything with the facade's ``library``,
``language_model``, ``bigram``, ``training_sentences``, ``demo_stats`` and ``demos``) and each
names the part that fails, as :class:`~phmm_pyro.io.errors.ModelFileError`.
"""

from __future__ import annotations

import numpy as np

from .errors import ModelFileError

__all__ = ["check_env_posterior", "check_env_ranges", "check_novelty", "check_pd", "check_ranges_match_demos", "check_probabilities", "check_range",
           "check_semantics"]


def _number(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and bool(np.isfinite(v))


def check_range(r, what: str, positive: bool = False) -> tuple[float, float]:
    """A stored ``[lowest, highest]``: two finite numbers in order (and > 0 with
    ``positive``); what generation clamps and bounds by, so ``[3, 1]`` or ``[NaN, 1]``
    would switch a bound off or turn it inside out."""
    if not isinstance(r, list | tuple) or len(r) != 2 or not all(_number(v) for v in r):
        raise ModelFileError(f"{what}: expected [lowest, highest] as two finite numbers, "
                             f"got {r!r}")
    lo, hi = float(r[0]), float(r[1])
    if lo > hi:
        raise ModelFileError(f"{what}: range [{lo:g}, {hi:g}] is not ordered")
    if positive and lo <= 0:
        raise ModelFileError(f"{what}: range [{lo:g}, {hi:g}] must be positive")
    return lo, hi


def check_env_ranges(env_ranges, env_names) -> None:
    """One ordered, finite training range per environment feature (no more, no fewer)."""
    if not isinstance(env_ranges, dict) or sorted(env_ranges) != sorted(env_names):
        raise ModelFileError(f"environment ranges {sorted(env_ranges or {})!r} do not match "
                             f"the environment features {sorted(env_names)!r}")
    for name, r in env_ranges.items():
        check_range(r, f"training range of environment feature {name!r}")


def check_ranges_match_demos(env_ranges, env_names, demos) -> None:
    """The training ranges are the stored demonstrations' lowest and highest environment
    values (:meth:`~phmm_pyro.system.MotionLanguageSystem.fit` computes both from the same
    demonstrations): an edited range such as ``[1e153, 1e153]`` that passes the order and
    finiteness checks is refused here."""
    envs = [np.asarray(e, dtype=np.float64) for paths in demos.values() for e, _ in paths]
    if not envs or not env_names:
        return
    envs = np.stack(envs)
    for j, name in enumerate(env_names):
        lo, hi = (float(v) for v in env_ranges[name])
        want = float(envs[:, j].min()), float(envs[:, j].max())
        if not np.allclose([lo, hi], want, rtol=1e-9, atol=1e-12):
            raise ModelFileError(f"training range of environment feature {name!r} "
                                 f"[{lo:g}, {hi:g}] is not that of the stored demonstrations "
                                 f"[{want[0]:g}, {want[1]:g}]")


def _host(tensor) -> np.ndarray:
    """A tensor's values on the host (the model may live on any device)."""
    return tensor.detach().cpu().numpy()


def check_probabilities(p, what, axis=-1, sub_stochastic_last=False, tol=1e-6):
    """Refuse values outside [0, 1] or rows (along ``axis``) not summing to one; with
    ``sub_stochastic_last`` the last row may sum to less (an end state's exit)."""
    p = np.asarray(p, dtype=np.float64)
    if not np.isfinite(p).all() or (p < -tol).any() or (p > 1 + tol).any():
        raise ModelFileError(f"{what}: probabilities outside [0, 1]")
    sums = p.sum(axis)
    ok = np.abs(sums - 1.0) <= 1e-6 * max(p.shape[axis], 1)
    if sub_stochastic_last:
        ok[..., -1] = sums[..., -1] <= 1 + 1e-6
    if not ok.all():
        bad = np.argwhere(~ok)[0].tolist()
        raise ModelFileError(f"{what}: row {bad} sums to {float(sums[tuple(bad)]):.6g}, "
                             f"expected 1")


def check_pd(covs, what):
    """Refuse covariances (..., D, D) that are not symmetric positive definite."""
    c = np.asarray(covs, dtype=np.float64)
    if not np.allclose(c, np.swapaxes(c, -1, -2), rtol=1e-8, atol=1e-12):
        raise ModelFileError(f"{what}: covariance not symmetric")
    ev = np.linalg.eigvalsh(c)
    if not (ev > 0).all():
        bad = np.argwhere(~(ev > 0).all(-1))[0].tolist()
        raise ModelFileError(f"{what}: covariance {bad} is not positive definite")


def check_semantics(system) -> None:
    """Meaning checks on a loaded system, each naming the part: probabilities in [0, 1]
    with rows summing to one, positive-definite covariances, and the same primitives in
    the library, the language model, the training sentences and the bounds."""
    lib = system.library
    prims = list(lib.primitives)
    sentences = system.training_sentences
    if not isinstance(sentences, dict) or not all(
            isinstance(v, list) and v and all(isinstance(x, str) and x.strip() for x in v)
            for v in sentences.values()):
        raise ModelFileError("training sentences: expected, per primitive, a list of "
                             "non-empty texts")
    check_env_ranges(system.env_ranges, lib.env_names)
    check_ranges_match_demos(system.env_ranges, lib.env_names, system.demos)
    for other, names in (("language model", list(system.language_model.symbols_)),
                         ("training sentences", list(system.training_sentences)),
                         ("demonstration statistics", list(system.demo_stats))):
        if sorted(names) != sorted(prims):
            raise ModelFileError(f"primitive names differ between the library {sorted(prims)} "
                                 f"and the {other} {sorted(names)}")
    deps = {}
    for name, p in lib.phmms.items():
        par = p.thmm.params_
        check_probabilities(_host(par.trans), f"primitive {name!r} transition matrix",
                             sub_stochastic_last=bool(p.thmm.end_state))
        check_probabilities(_host(par.weights), f"primitive {name!r} mixture weights")
        check_pd(_host(par.covs), f"primitive {name!r} tHMM")
        lo, hi = (_host(r) for r in p.state_duration_range_)
        if not ((lo >= 1 - 1e-9).all() and (hi >= lo).all()):
            raise ModelFileError(f"primitive {name!r}: state duration range invalid")
        deps[id(p.dependency)] = p.dependency
        st = system.demo_stats[name]
        if not isinstance(st, dict):
            raise ModelFileError(f"demonstration statistics of {name!r}: not a mapping")
        vals = [*st["duration"], st["peak_speed"], *st["path_length"]]
        if not all(_number(v) and v > 0 for v in vals):
            raise ModelFileError(f"demonstration statistics of {name!r}: not positive numbers")
        check_range(st["duration"], f"demonstration durations of {name!r}", positive=True)
        check_range(st["path_length"], f"demonstration path lengths of {name!r}",
                    positive=True)
        durs = st.get("durations")  # per stored demo (files before it lack them)
        if durs is not None and (
                len(durs) != len(system.demos.get(name, [])) or not all(
                    _number(v) and v > 0 for v in durs)):
            raise ModelFileError(f"demonstration statistics of {name!r}: durations are not "
                                 "one positive number per stored demonstration")
    for dep in deps.values():
        if getattr(dep, "kind", None) == "gmm":
            check_probabilities(dep.weights_, "dependency GMM weights", axis=0)
            check_pd(dep.covs_, "dependency GMM")
    lm = system.language_model
    for what, logp, axis in (("language model prior P(symbol)", lm.log_prior_, 0),
                             ("language model P(word | symbol)", lm.log_pw_, -1)):
        logp = np.asarray(logp, dtype=np.float64)
        if np.isnan(logp).any() or (logp > 1e-9).any():  # before exp: no overflow
            raise ModelFileError(f"{what}: log-probabilities above 0 or NaN")
        check_probabilities(np.exp(logp), what, axis=axis)
    # the bigram's counts are checked by BigramModel.from_state (sparse: no dense V x V view)
    check_env_posterior(getattr(system, "env_posterior", None), lib.env_names)
    check_novelty(getattr(system, "novelty", None), prims)


def check_env_posterior(calibration, env_names) -> None:
    """A stored environment-posterior calibration: a finite temperature > 0 per feature,
    for features of the model (None: the file has none)."""
    if calibration is None:
        return
    t = getattr(calibration, "temperature", None)
    if not isinstance(t, dict) or not all(_number(v) and v > 0 for v in t.values()):
        raise ModelFileError(f"environment posterior: temperature {t!r} is not a finite "
                             "number > 0 per feature")
    extra = [f for f in calibration.features if f not in env_names]
    if extra:
        raise ModelFileError(f"environment posterior: calibrated for features {extra} the "
                             f"model does not have ({list(env_names)})")


def check_novelty(novelty, primitives) -> None:
    """The novelty calibration (None: none stored): ordered finite ranges, and a finite
    threshold for primitives of the library only (``from_state`` checks the rest)."""
    if novelty is None:
        return
    state = novelty.state_dict()
    for name, r in state["ranges"].items():
        check_range(r, f"novelty range {name!r}")
    thr = state["thresholds"] or {}
    if not set(thr) <= set(primitives) or not all(_number(v) for v in thr.values()):
        raise ModelFileError("novelty thresholds: not one finite number per primitive")
