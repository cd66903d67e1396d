"""Validation of user sequences and the time input of the tHMM."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from ..infer.em import BACKENDS

__all__ = ["HYPERPARAMETERS", "TIME_AXES", "check_hyperparameters", "check_sequences",
           "time_input"]

#: The constructor arguments of :class:`TimeBasedHMM` (its ``get_params`` keys).
HYPERPARAMETERS = ("n_states", "n_components", "time_axis", "transition_prior",
                   "covariance_prior", "covariance_weight", "weight_prior", "end_state", "tol",
                   "max_iter", "device", "max_elements", "verbose", "backend")

TIME_AXES = ("absolute", "phase")


def check_sequences(sequences, n_states, where="sequences"):
    """float64 copies of a list of (T, 1+F) arrays, with one clear error for bad input
    (shape, width, NaN/inf, too short for ``n_states``, time not increasing)."""
    if isinstance(sequences, np.ndarray | torch.Tensor) and np.ndim(sequences) == 2:
        sequences = [sequences]
    if not isinstance(sequences, Sequence) or len(sequences) == 0:
        raise ValueError(f"{where}: expected a non-empty list of (T, 1+F) arrays")
    out = []
    width = None
    for i, s in enumerate(sequences):
        a = np.asarray(s.detach().cpu() if isinstance(s, torch.Tensor) else s, dtype=np.float64)
        if a.ndim != 2 or a.shape[1] < 2:
            raise ValueError(f"{where}[{i}]: expected shape (T, 1+F) with time first and "
                             f"F >= 1, got {a.shape}")
        if width is None:
            width = a.shape[1]
        elif a.shape[1] != width:
            raise ValueError(f"{where}[{i}]: has {a.shape[1]} columns, the first had {width}")
        if not np.isfinite(a).all():
            raise ValueError(f"{where}[{i}]: contains NaN or inf")
        if a.shape[0] < n_states:
            raise ValueError(f"{where}[{i}]: has {a.shape[0]} samples, fewer than "
                             f"n_states={n_states}; a left-to-right model cannot reach its "
                             "last state")
        if (np.diff(a[:, 0]) <= 0).any():
            raise ValueError(f"{where}[{i}]: time (column 0) must be strictly increasing")
        out.append(a)
    return out


def time_input(a: np.ndarray, time_axis: str) -> np.ndarray:
    """The sequence as the model observes it: time from 0 (``absolute``) or ``t / T``
    (``phase``) in column 0."""
    a = a.copy()
    a[:, 0] = a[:, 0] - a[0, 0]
    if time_axis == "phase":
        a[:, 0] = a[:, 0] / a[-1, 0]
    return a


def check_hyperparameters(m) -> None:
    """One clear ``ValueError`` for a tHMM estimator's out-of-range hyper-parameter."""
    if int(m.n_states) < 1 or int(m.n_components) < 1:
        raise ValueError(f"n_states and n_components must be >= 1, got {m.n_states}, "
                         f"{m.n_components}")
    if m.time_axis not in TIME_AXES:
        raise ValueError(f"time_axis must be one of {TIME_AXES}, got {m.time_axis!r}")
    if m.transition_prior < 1 or m.weight_prior < 1:
        raise ValueError("transition_prior and weight_prior must be >= 1 (Dirichlet "
                         "concentrations; 1 is the MLE)")
    if m.covariance_prior <= 0 or m.covariance_weight < 0:
        raise ValueError("covariance_prior must be > 0 and covariance_weight >= 0")
    if m.backend is not None and m.backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS} or None, got "
                         f"{m.backend!r}")
