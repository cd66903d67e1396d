"""The tHMM estimator's state: ``(arrays, meta)`` for the model file and back
(:meth:`~phmm_pyro.models.thmm.TimeBasedHMM.state_dict` / ``from_state``)."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch

from ..ops.thmm import DTYPE, THMMParams
from .inputs import HYPERPARAMETERS

__all__ = ["thmm_from_state", "thmm_state_dict"]


def thmm_state_dict(m) -> tuple[dict, dict]:
    """``(arrays, meta)`` of a fitted :class:`~phmm_pyro.models.thmm.TimeBasedHMM`; raises
    for a fitted attribute (trailing ``_``) not in ``m.FITTED``."""
    m.check_fitted()
    unknown = sorted(k for k in vars(m) if k.endswith("_") and not k.startswith("_")
                     and k not in m.FITTED)
    if unknown:
        raise RuntimeError(f"TimeBasedHMM.state_dict does not store {unknown}; add them "
                           "to FITTED and to state_dict / from_state")
    hyper = {k: getattr(m, k) for k in HYPERPARAMETERS if k not in ("device", "verbose")}
    meta = {"hyper": hyper, "dt": m.dt_, "n_features_in": m.n_features_in_,
            "durations": m.durations_.tolist(), "n_samples": m.n_samples_.tolist(),
            "history": list(map(float, m.history_)), "converged": bool(m.converged_),
            "n_iter": int(m.n_iter_)}
    arrays = {k: v.detach().cpu().numpy() for k, v in m.params_._asdict().items()}
    return arrays, meta


def thmm_from_state(cls, arrays: Mapping, meta: Mapping, device=None):
    """A fitted ``cls`` (TimeBasedHMM) from :func:`thmm_state_dict`'s output, its tensors on
    ``device`` (default: the CPU); ``ValueError`` naming the entry for a wrong shape."""
    hyper = dict(meta["hyper"])
    unknown = set(hyper) - set(HYPERPARAMETERS)
    if unknown:
        raise ValueError(f"unknown tHMM settings {sorted(unknown)}")
    m = cls(**hyper, device="cpu" if device is None else device)
    m._check_hyper()
    N, K = int(m.n_states), int(m.n_components)
    D = int(meta["n_features_in"]) + 1
    shapes = {"trans": (N, N), "weights": (N, K), "means": (N, K, D), "covs": (N, K, D, D)}
    p = {}
    for k, shape in shapes.items():
        if k not in arrays:
            raise ValueError(f"missing tensor {k!r}")
        a = np.asarray(arrays[k])
        if tuple(a.shape) != shape:
            raise ValueError(f"{k}: expected shape {shape}, got {tuple(a.shape)}")
        if not np.isfinite(a).all():
            raise ValueError(f"{k}: contains NaN or inf")
        p[k] = torch.as_tensor(a, dtype=DTYPE, device=m._device())
    m.params_ = THMMParams(**p)
    m.dt_ = float(meta["dt"])
    m.n_features_in_ = D - 1
    m.durations_ = np.asarray(meta["durations"], dtype=np.float64)
    m.n_samples_ = np.asarray(meta["n_samples"])
    m.history_ = list(meta["history"])
    m.converged_ = bool(meta["converged"])
    m.n_iter_ = int(meta["n_iter"])
    return m
