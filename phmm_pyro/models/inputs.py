"""Validation of user sequences and the time input of the tHMM."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

__all__ = ["TIME_AXES", "check_sequences", "time_input"]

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
