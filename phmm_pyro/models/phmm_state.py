"""A PHMM's state: ``state_dict`` / ``from_state`` of :class:`~phmm_pyro.models.phmm.
ParametricHMM` (NumPy arrays and JSON-able metadata, every shape checked on the way in)."""

from __future__ import annotations

import numpy as np
import torch

from ..ops.thmm import DTYPE
from ..parametrisation import ThetaDesign
from ..parametrisation.design import pack_theta, unpack_theta
from .thmm import TimeBasedHMM

__all__ = ["phmm_from_state", "phmm_state_dict"]


def _np(x) -> np.ndarray:
    return x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)


def phmm_state_dict(p) -> tuple[dict, dict]:
    """``(arrays, meta)`` of a PHMM (its tHMM under ``thmm/``; not its dependency model).
    Raises for a fitted attribute it does not know, so that a new one cannot be lost."""
    unknown = sorted(k for k in vars(p) if k.endswith("_") and not k.startswith("_")
                     and k not in p.FITTED + p.NOT_STORED)
    if unknown:
        raise RuntimeError(f"ParametricHMM.state_dict does not store {unknown}")
    ta, tmeta = p.thmm.state_dict()
    arrays = {f"thmm/{k}": v for k, v in ta.items()}
    arrays.update(pack_theta(_np(p.theta_)))  # sparse for a large vocabulary
    arrays.update({"f_offset": _np(p.f_offset_), "f": _np(p.f_),
                   "duration_lo": _np(p.state_duration_range_[0]),
                   "duration_hi": _np(p.state_duration_range_[1]),
                   "f_anchor": _np(p.f_anchor_), "f_lo": _np(p.f_range_[0]),
                   "f_hi": _np(p.f_range_[1]), "theta_lo": _np(p.theta_range_[0]),
                   "theta_hi": _np(p.theta_range_[1])})
    if getattr(p, "speed_coef_", None) is not None:
        arrays.update({"speed_coef": _np(p.speed_coef_), "speed_centre": _np(p.speed_centre_),
                       "speed_intercept": _np(p.speed_intercept_)})
    meta = {"thmm": tmeta, "adapt": list(p.layout.adapt), "n_adapt_iter": p.n_adapt_iter,
            "relevance": p.relevance, "duration_bound": p.duration_bound,
            "eig_floor": p.eig_floor, "theta_names": p.theta_names,
            "parametrisation": p.parametrisation, "signed_floor": p.signed_floor,
            "signed_gain": p.signed_gain, "theta_words": p.theta_words, "anchor": p.anchor,
            "speed": p.speed, "path": p.path, "design": p.design.state_dict()}
    if getattr(p, "kinds", None) is not None:
        meta["kinds"] = list(p.kinds)
    return arrays, meta


def phmm_from_state(cls, arrays, meta, device=None):
    """A ``cls`` (ParametricHMM) from :func:`phmm_state_dict`'s output, its tensors on
    ``device`` (default: the CPU); call ``set_dependency`` next. ``ValueError`` naming the
    entry for a wrong shape or value."""
    thmm = TimeBasedHMM.from_state(
        {k[5:]: v for k, v in arrays.items() if k.startswith("thmm/")}, meta["thmm"],
        device=device)
    p = cls(thmm, adapt=meta["adapt"], n_adapt_iter=int(meta["n_adapt_iter"]),
            relevance=float(meta["relevance"]), duration_bound=float(meta["duration_bound"]),
            eig_floor=float(meta["eig_floor"]), theta_names=meta["theta_names"],
            parametrisation=meta["parametrisation"], signed_floor=float(meta["signed_floor"]),
            signed_gain=meta["signed_gain"], theta_words=meta["theta_words"],
            anchor=bool(meta["anchor"]), speed=meta.get("speed", "dependency"),
            kinds=meta.get("kinds"), path=meta.get("path", "free"))  # files before: free
    p.design = ThetaDesign.from_state(meta["design"])
    dev = p.device

    def get(key, shape):
        if key not in arrays:
            raise ValueError(f"missing tensor {key!r}")
        a = np.asarray(arrays[key], dtype=np.float64)
        if a.shape != shape or not np.isfinite(a).all():
            raise ValueError(f"{key}: expected finite values of shape {shape}, got {a.shape}")
        return a

    def tensor(key, shape):
        return torch.as_tensor(get(key, shape), dtype=DTYPE, device=dev)

    M, N = p.layout.size, thmm.n_states
    arrays = unpack_theta(arrays)
    f = np.asarray(arrays.get("f", np.zeros((0, M))))
    theta = np.asarray(arrays.get("theta", np.zeros((0, 0))))
    if theta.ndim != 2:
        raise ValueError(f"theta: expected a 2-d array, got shape {theta.shape}")
    p.f_ = get("f", (f.shape[0], M))
    p.theta_ = get("theta", (f.shape[0], theta.shape[1]))
    p.f_offset_ = tensor("f_offset", (M,))
    p.state_duration_range_ = tuple(tensor(f"duration_{k}", (N,)) for k in ("lo", "hi"))
    P = p.theta_.shape[1]
    p.f_anchor_ = tensor("f_anchor", (M,))
    p.f_range_ = tuple(tensor(f"f_{k}", (M,)) for k in ("lo", "hi"))
    p.theta_range_ = tuple(get(f"theta_{k}", (P,)) for k in ("lo", "hi"))
    if p.speed == "pooled":
        p.speed_coef_ = tensor("speed_coef", (P,))
        p.speed_centre_ = tensor("speed_centre", (P,))
        p.speed_intercept_ = tensor("speed_intercept", (1,))
    return p
