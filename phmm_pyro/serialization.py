"""State of every fitted component as (tensors, JSON metadata), and back.

The model file (:mod:`phmm_pyro.system`) stores the tensors with safetensors and the
metadata as JSON strings: nothing in a file is ever executed or imported (no pickle, no
``_target_`` instantiation). Each ``*_state`` function returns ``(arrays, meta)``; each
``*_from_state`` rebuilds the object and checks every shape against the metadata.
"""

from __future__ import annotations

import numpy as np
import torch

from .dependency import DEPENDENCY_MODELS, GMMDependency, LinearDependency, NoDependency
from .invariants import InvariantEncoder
from .language import BigramModel, MotionLanguageModel, NaiveBayesLanguageModel, Vocabulary
from .models.thmm import HYPERPARAMETERS, TimeBasedHMM
from .ops.thmm import DTYPE, THMMParams
from .phmm import ParametricHMM

__all__ = ["ModelFileError"]


class ModelFileError(ValueError):
    """A model file is truncated, corrupted, of another version, or inconsistent."""


def _expect(arr, shape, what):
    if tuple(arr.shape) != tuple(shape):
        raise ModelFileError(f"{what}: expected shape {tuple(shape)}, got {tuple(arr.shape)}")
    if arr.dtype.kind == "f" and not np.isfinite(arr).all():
        raise ModelFileError(f"{what}: contains NaN or inf")
    return arr


def _get(arrays, key):
    if key not in arrays:
        raise ModelFileError(f"missing tensor {key!r}")
    return arrays[key]


# tHMM ------------------------------------------------------------------------------------


def thmm_state(m: TimeBasedHMM, prefix: str):
    hyper = {k: getattr(m, k) for k in HYPERPARAMETERS if k not in ("device", "verbose")}
    meta = {"hyper": hyper, "dt": m.dt_, "n_features_in": m.n_features_in_,
            "durations": m.durations_.tolist(), "n_samples": m.n_samples_.tolist(),
            "history": list(map(float, m.history_)), "converged": bool(m.converged_),
            "n_iter": int(m.n_iter_)}
    arrays = {f"{prefix}/{k}": v.detach().cpu().numpy() for k, v in m.params_._asdict().items()}
    return arrays, meta


def thmm_from_state(arrays, meta, prefix: str) -> TimeBasedHMM:
    hyper = dict(meta["hyper"])
    unknown = set(hyper) - set(HYPERPARAMETERS)
    if unknown:
        raise ModelFileError(f"unknown tHMM settings {sorted(unknown)}")
    m = TimeBasedHMM(**hyper, device="cpu")
    m._check_hyper()
    N, K = int(m.n_states), int(m.n_components)
    D = int(meta["n_features_in"]) + 1
    shapes = {"trans": (N, N), "weights": (N, K), "means": (N, K, D), "covs": (N, K, D, D)}
    p = {k: torch.as_tensor(_expect(_get(arrays, f"{prefix}/{k}"), s, f"{prefix}/{k}"),
                            dtype=DTYPE) for k, s in shapes.items()}
    m.params_ = THMMParams(**p)
    m.dt_ = float(meta["dt"])
    m.n_features_in_ = D - 1
    m.durations_ = np.asarray(meta["durations"], dtype=np.float64)
    m.n_samples_ = np.asarray(meta["n_samples"])
    m.history_ = list(meta["history"])
    m.converged_ = bool(meta["converged"])
    m.n_iter_ = int(meta["n_iter"])
    return m


# Dependency models -----------------------------------------------------------------------------

_DEP_ARRAYS = {
    "gmm": ("weights_", "means_", "covs_", "mean_", "std_", "train_resp_", "theta_min_",
            "theta_max_"),
    "linear": ("coef_", "mean_", "std_", "f_mean_", "theta_cov_", "theta_min_", "theta_max_"),
    "none": ("theta_min_", "theta_max_"),
}


def dependency_state(dep, prefix: str):
    kind = {GMMDependency: "gmm", LinearDependency: "linear", NoDependency: "none"}[type(dep)]
    hyper = {"gmm": lambda: {"n_components": dep.n_components, "reg": dep.reg,
                             "max_iter": dep.max_iter, "tol": dep.tol, "seed": dep.seed},
             "linear": lambda: {"alpha": dep.alpha}, "none": dict}[kind]()
    meta = {"kind": kind, "hyper": hyper, "n_theta": dep.n_theta_, "n_f": dep.n_f_,
            "groups": None if getattr(dep, "groups_", None) is None else
            [str(g) for g in dep.groups_]}
    arrays = {f"{prefix}/{a}": np.asarray(getattr(dep, a)) for a in _DEP_ARRAYS[kind]}
    return arrays, meta


def dependency_from_state(arrays, meta, prefix: str):
    kind = meta["kind"]
    if kind not in DEPENDENCY_MODELS:
        raise ModelFileError(f"unknown dependency model {kind!r}")
    dep = DEPENDENCY_MODELS[kind](**meta["hyper"])
    P, M = int(meta["n_theta"]), int(meta["n_f"])
    dep.n_theta_, dep.n_f_ = P, M
    for a in _DEP_ARRAYS[kind]:
        setattr(dep, a, np.asarray(_get(arrays, f"{prefix}/{a}"), dtype=np.float64))
    _expect(dep.theta_min_, (P,), "theta_min")
    _expect(dep.theta_max_, (P,), "theta_max")
    if kind == "gmm":
        K = dep.weights_.shape[0]
        _expect(dep.means_, (K, M + P), "gmm means")
        _expect(dep.covs_, (K, M + P, M + P), "gmm covs")
        _expect(dep.mean_, (M + P,), "gmm mean")
        _expect(dep.std_, (M + P,), "gmm std")
        dep.groups_ = None if meta["groups"] is None else np.asarray(meta["groups"])
        n = 0 if dep.groups_ is None else len(dep.groups_)
        if dep.groups_ is not None:
            _expect(dep.train_resp_, (n, K), "gmm responsibilities")
    elif kind == "linear":
        _expect(dep.coef_, (P, M), "linear coefficients")
        _expect(dep.f_mean_, (M,), "linear intercept")
        _expect(dep.theta_cov_, (P, P), "theta covariance")
    return dep


# PHMM --------------------------------------------------------------------------------------


def phmm_state(p: ParametricHMM, prefix: str):
    arrays, tmeta = thmm_state(p.thmm, f"{prefix}/thmm")
    arrays.update({f"{prefix}/f_offset": p.f_offset_.numpy(), f"{prefix}/f": p.f_,
                   f"{prefix}/theta": p.theta_,
                   f"{prefix}/duration_lo": p.state_duration_range_[0].numpy(),
                   f"{prefix}/duration_hi": p.state_duration_range_[1].numpy()})
    meta = {"thmm": tmeta, "adapt": list(p.layout.adapt), "n_adapt_iter": p.n_adapt_iter,
            "relevance": p.relevance, "duration_bound": p.duration_bound,
            "eig_floor": p.eig_floor, "theta_names": p.theta_names}
    return arrays, meta


def phmm_from_state(arrays, meta, prefix: str) -> ParametricHMM:
    thmm = thmm_from_state(arrays, meta["thmm"], f"{prefix}/thmm")
    p = ParametricHMM(thmm, adapt=meta["adapt"], n_adapt_iter=int(meta["n_adapt_iter"]),
                      relevance=float(meta["relevance"]),
                      duration_bound=float(meta["duration_bound"]),
                      eig_floor=float(meta["eig_floor"]), theta_names=meta["theta_names"])
    M = p.layout.size
    f = np.asarray(_get(arrays, f"{prefix}/f"), dtype=np.float64)
    theta = np.asarray(_get(arrays, f"{prefix}/theta"), dtype=np.float64)
    n = f.shape[0]
    p.f_ = _expect(f, (n, M), f"{prefix}/f")
    p.theta_ = _expect(theta, (n, theta.shape[1] if theta.ndim == 2 else -1), f"{prefix}/theta")
    p.f_offset_ = torch.as_tensor(_expect(_get(arrays, f"{prefix}/f_offset"), (M,),
                                          f"{prefix}/f_offset"), dtype=DTYPE)
    N = thmm.n_states
    p.state_duration_range_ = tuple(
        torch.as_tensor(_expect(_get(arrays, f"{prefix}/duration_{k}"), (N,),
                                f"{prefix}/duration_{k}"), dtype=DTYPE) for k in ("lo", "hi"))
    return p


# Language ------------------------------------------------------------------------------------


def language_state(lm, prefix: str):
    kind = "latent" if isinstance(lm, MotionLanguageModel) else "naive"
    hyper = ({"n_latent": lm.n_latent, "n_restarts": lm.n_restarts, "max_iter": lm.max_iter,
              "tol": lm.tol, "smoothing": lm.smoothing, "seed": lm.seed} if kind == "latent"
             else {"alpha": lm.alpha})
    meta = {"kind": kind, "hyper": hyper, "symbols": list(lm.symbols_),
            "vocabulary": list(lm.vocabulary_.words)}
    return {f"{prefix}/log_prior": lm.log_prior_, f"{prefix}/log_pw": lm.log_pw_}, meta


def language_from_state(arrays, meta, prefix: str):
    cls = {"latent": MotionLanguageModel, "naive": NaiveBayesLanguageModel}.get(meta["kind"])
    if cls is None:
        raise ModelFileError(f"unknown language model {meta['kind']!r}")
    lm = cls(**meta["hyper"])
    lm.symbols_ = tuple(meta["symbols"])
    lm.vocabulary_ = Vocabulary(meta["vocabulary"])
    S, V = len(lm.symbols_), len(lm.vocabulary_)
    lm.log_prior_ = _expect(np.asarray(_get(arrays, f"{prefix}/log_prior")), (S,), "log_prior")
    with np.errstate(invalid="ignore"):
        lm.log_pw_ = np.asarray(_get(arrays, f"{prefix}/log_pw"))
    _expect(lm.log_pw_, (S, V), "log P(w | symbol)")
    return lm


def bigram_state(b: BigramModel, prefix: str):
    return ({f"{prefix}/counts": b.counts_},
            {"alpha": b.alpha, "vocabulary": list(b.vocabulary_.words)})


def bigram_from_state(arrays, meta, prefix: str) -> BigramModel:
    counts = np.asarray(_get(arrays, f"{prefix}/counts"), dtype=np.float64)
    try:
        return BigramModel.from_dict({"alpha": meta["alpha"], "vocabulary": {
            "words": meta["vocabulary"]}, "counts": counts})
    except ValueError as e:
        raise ModelFileError(f"bigram: {e}") from e


def encoder_state(enc: InvariantEncoder) -> dict:
    return {"features": enc.features, "smoothing": enc.smoothing, "polyorder": enc.polyorder,
            "moving_fraction": enc.moving_fraction, "ref_distance": enc.ref_distance,
            "min_speed": enc.min_speed}


def encoder_from_state(meta: dict) -> InvariantEncoder:
    try:
        return InvariantEncoder(**meta)
    except (TypeError, ValueError) as e:
        raise ModelFileError(f"invariant encoder settings: {e}") from e
